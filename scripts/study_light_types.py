"""Spot and Area lights on the floor-under-a-sphere scene: SH shading against Cycles.

For each light type the Point light of ``scenes.shadow_scene`` is replaced (same place: 2.5 m
above the floor's centre), the floor's SHADOWED transfer is baked with
``prt_addon.core.transfer.bake_transfer`` on the scene's arrays, the light is projected per floor
vertex (LOCAL) with ``prt_addon.core.light_shapes`` and shaded ``max(0, Σ L_i T_i)``; Cycles
DIFFUSE bakes (direct, colour off: the same quantity) of the same floor with and without the sphere
are the ground truth. Relative RMS errors (``‖a-b‖/‖b‖`` over the floor's vertices) are printed
as a Markdown table and written to ``--json``.

    python scripts/study_light_types.py --order 6 --samples 256 --cycles-samples 128 \\
        --json /tmp/light_types.json

Also ``--distance-sweep`` prints the equivalent-cap approximation's error against the exact
projection and against Cycles as a function of distance over size (no occluder).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
for _p in (HERE, os.path.dirname(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import scenes  # noqa: E402
from prt_addon.core import lights, sh  # noqa: E402
from prt_addon.core import light_shapes as LS  # noqa: E402
from prt_addon.core.transfer import bake_transfer  # noqa: E402

HEIGHT = 2.5
POWER = 1000.0
AREA_ROTATION = (0.15, 0.1, 0.3)
AREA_SIZES = {  # (size, size_y) [m]: "half" = 1 m (× 0.5 m); "equal" = every shape 1 m²
    "half": {"SQUARE": (1.0, 1.0), "RECTANGLE": (1.0, 0.5), "DISK": (1.0, 1.0), "ELLIPSE": (1.0, 0.5)},
    "equal": {"SQUARE": (1.0, 1.0), "RECTANGLE": (math.sqrt(2.0), math.sqrt(0.5)),
              "DISK": (2.0 / math.sqrt(math.pi),) * 2, "ELLIPSE": (2.0 * math.sqrt(2.0 / math.pi), math.sqrt(2.0 / math.pi))},
}
SIZES = AREA_SIZES["half"]
SPOT = {"spot_size": math.radians(75.0), "spot_blend": 0.3, "radius": 0.1}
CASES = ("POINT", "SPOT", "SQUARE", "RECTANGLE", "DISK", "ELLIPSE")


def rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))


def mesh_arrays(names):
    """World positions, normals and triangles of the named meshes, concatenated in that order."""
    pos, nrm, tri, off = [], [], [], 0
    for name in names:
        obj = bpy.data.objects[name]
        mesh = obj.data
        mesh.calc_loop_triangles()
        t = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", t)
        pos.append(scenes.vertex_positions(obj))
        nrm.append(scenes.vertex_normals(obj))
        tri.append(t.reshape(-1, 3) + off)
        off += len(pos[-1])
    return np.concatenate(pos), np.concatenate(nrm), np.concatenate(tri)


def replace_light(spec, case):
    """Swap the scene's Point light for ``case``; returns the core light description."""
    scene = bpy.context.scene
    bpy.data.objects.remove(bpy.data.objects[spec.light])
    kind = "POINT" if case == "POINT" else "SPOT" if case == "SPOT" else "AREA"
    data = bpy.data.lights.new("Light", kind)
    data.energy = POWER
    if hasattr(data, "use_soft_falloff"):
        data.use_soft_falloff = False
    ob = bpy.data.objects.new("Light", data)
    ob.location = (0.0, 0.0, HEIGHT)
    if kind == "POINT":
        data.shadow_soft_size = 0.5
    elif kind == "SPOT":
        data.shadow_soft_size = SPOT["radius"]
        data.spot_size, data.spot_blend = SPOT["spot_size"], SPOT["spot_blend"]
    else:
        data.shape, (data.size, data.size_y) = case, SIZES[case]
        ob.rotation_euler = AREA_ROTATION
    scene.collection.objects.link(ob)
    bpy.context.view_layer.update()
    spec.light = ob.name
    m = np.array(ob.matrix_world)
    if kind == "POINT":
        return lights.SphereLight(m[:3, 3], 0.5, POWER)
    if kind == "SPOT":
        return LS.SpotLight(m[:3, 3], -m[:3, 2], data.spot_size, data.spot_blend, data.shadow_soft_size, POWER)
    return LS.AreaLight(m, case, *SIZES[case], power=POWER)


def project(light, pts, order, approx=False):
    """(N, n²) grey SH of the light at the points: exact, or the node-friendly approximation."""
    if isinstance(light, lights.SphereLight):
        return lights.sphere_light_sh(light, pts, order)[:, :, 0]
    if isinstance(light, LS.SpotLight):
        f = LS.spot_light_sh_centre if approx else LS.spot_light_sh
        return f(light, pts, order)[:, :, 0]
    if approx:
        return LS.area_light_cap_sh(light, pts, order, "vector")[:, :, 0]
    return LS.area_light_sh(light, pts, order)[:, :, 0]


def run_case(case, order, samples, cycles_samples):
    spec = scenes.shadow_scene()
    light = replace_light(spec, case)
    floor = bpy.data.objects[spec.receivers[0]]
    pos, nrm, tri = mesh_arrays(spec.receivers + spec.occluders)
    n_floor = len(floor.data.vertices)
    recv = np.arange(n_floor)
    t0 = time.perf_counter()
    shadowed = np.asarray(bake_transfer(pos, nrm, tri, order=order, samples=samples, receivers=recv).transfer)
    t_bake = time.perf_counter() - t0
    unshadowed = sh.clamped_cosine_coeffs(nrm[:n_floor], order)
    pts = pos[:n_floor]
    t0 = time.perf_counter()
    exact = project(light, pts, order)
    t_exact = time.perf_counter() - t0
    t0 = time.perf_counter()
    approx = project(light, pts, order, approx=True)
    t_approx = time.perf_counter() - t0
    gt_shadow = scenes.cycles_diffuse_bake(bpy.context.scene, [floor], samples=cycles_samples)[floor.name][:, 0]
    bpy.data.objects.remove(bpy.data.objects[spec.occluders[0]])
    gt_free = scenes.cycles_diffuse_bake(bpy.context.scene, [floor], samples=cycles_samples)[floor.name][:, 0]

    def shade(t, coeffs):
        return np.maximum(np.einsum("nc,nc->n", t, coeffs), 0.0)

    row = {
        "case": case,
        "shadowed_exact": rel_rms(shade(shadowed, exact), gt_shadow),
        "shadowed_approx": rel_rms(shade(shadowed, approx), gt_shadow),
        "unshadowed_exact": rel_rms(shade(unshadowed, exact), gt_free),
        "unshadowed_approx": rel_rms(shade(unshadowed, approx), gt_free),
        "seconds_bake": t_bake,
        "ms_projection_exact": 1e3 * t_exact,
        "ms_projection_approx": 1e3 * t_approx,
        "vertices": n_floor,
    }
    if case == "SPOT":
        # The issue's Spot target: inside the cone and at the blend, unoccluded floor, order 6
        # and (to separate the SH truncation of the clamped cosine) order 16.
        d = pts - light.position
        f = LS.spot_factor(d, light.axis, light.spot_size, light.blend)
        inside = f > 0.02
        sharp = LS.spot_light_sh_centre(light, pts, order, blur=False)[:, :, 0]
        for name, coeffs in (("exact", exact), ("approx", approx), ("centre_unblurred", sharp)):
            v = shade(unshadowed, coeffs)
            rel = np.abs(v[inside] - gt_free[inside]) / gt_free[inside]
            row[f"cone_max_rel_{name}"] = float(np.max(rel))
            row[f"cone_rms_rel_{name}"] = float(np.sqrt(np.mean(rel**2)))
        hi = 16
        t16 = sh.clamped_cosine_coeffs(nrm[:n_floor], hi)
        v16 = shade(t16, project(light, pts, hi))
        rel16 = np.abs(v16[inside] - gt_free[inside]) / gt_free[inside]
        row["cone_max_rel_exact_order16"] = float(np.max(rel16))
        row["cone_rms_rel_exact_order16"] = float(np.sqrt(np.mean(rel16**2)))
        core = f > 0.999
        row["core_max_rel_exact"] = float(np.max(np.abs(shade(unshadowed, exact)[core] - gt_free[core]) / gt_free[core]))
        row["cone_vertices"] = int(inside.sum())
    return row


def distance_sweep(order, cycles_samples, sides_list=(8, 64)):
    """Equivalent-cap error vs distance/size on an unoccluded floor (Cycles and exact SH)."""
    rows = []
    for shape in ("SQUARE", "DISK"):
        for ratio in (0.25, 0.5, 1.0, 2.0, 4.0):
            scene = scenes.reset()
            scenes.zero_world(scene)
            floor = scenes.add_grid(scene, "Floor", 6.0, 24)
            scenes.set_albedo(floor, 0.8)
            data = bpy.data.lights.new("Area", "AREA")
            data.energy, data.shape, data.size = POWER, shape, 1.0
            ob = bpy.data.objects.new("Area", data)
            ob.location, ob.rotation_euler = (0.0, 0.0, ratio), AREA_ROTATION
            scene.collection.objects.link(ob)
            bpy.context.view_layer.update()
            gt = scenes.cycles_diffuse_bake(scene, [floor], samples=cycles_samples)["Floor"][:, 0]
            pts = scenes.vertex_positions(floor)
            t = sh.clamped_cosine_coeffs(np.tile([0.0, 0.0, 1.0], (len(pts), 1)), order)
            m = np.array(ob.matrix_world)
            row = {"shape": shape, "distance_over_size": ratio}
            for sides in sides_list if shape == "DISK" else (4,):
                light = LS.AreaLight(m, shape, 1.0, power=POWER, sides=sides)
                exact = np.einsum("nc,nc->n", t, LS.area_light_sh(light, pts, order)[:, :, 0])
                cap = np.einsum("nc,nc->n", t, LS.area_light_cap_sh(light, pts, order, "vector")[:, :, 0])
                centre = np.einsum("nc,nc->n", t, LS.area_light_cap_sh(light, pts, order, "centre")[:, :, 0])
                tag = "" if shape != "DISK" else f"_{sides}"
                row[f"exact_vs_cycles{tag}"] = rel_rms(np.maximum(exact, 0), gt)
                row[f"cap_vs_cycles{tag}"] = rel_rms(np.maximum(cap, 0), gt)
                row[f"cap_vs_exact{tag}"] = rel_rms(cap, exact)
                row[f"centre_vs_cycles{tag}"] = rel_rms(np.maximum(centre, 0), gt)
            rows.append(row)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}))
    return rows


def eevee_node_cost(n_nodes, resolution=64):
    """Seconds for EEVEE's first render (shader compile) and a second one of a plane whose
    emission is a chain of ``n_nodes`` Math nodes fed by the position (not constant-folded)."""
    scene = scenes.reset()
    scenes.zero_world(scene)
    plane = scenes.add_grid(scene, "Plane", 2.0, 4)
    mat = bpy.data.materials.new("Chain")
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    emit = nt.nodes.new("ShaderNodeEmission")
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    sep = nt.nodes.new("ShaderNodeSeparateXYZ")
    nt.links.new(geo.outputs["Position"], sep.inputs[0])
    prev = sep.outputs[0]
    ops = ("MULTIPLY_ADD", "SINE", "MULTIPLY", "ADD")
    for i in range(n_nodes):
        node = nt.nodes.new("ShaderNodeMath")
        node.operation = ops[i % len(ops)]
        nt.links.new(prev, node.inputs[0])
        nt.links.new(sep.outputs[1 + i % 2], node.inputs[1])
        if len(node.inputs) > 2:
            node.inputs[2].default_value = 0.1
        prev = node.outputs[0]
    nt.links.new(prev, emit.inputs["Strength"])
    nt.links.new(emit.outputs[0], out.inputs["Surface"])
    plane.data.materials.append(mat)
    scenes.add_camera(scene, "Camera", (0.0, -3.0, 3.0), (0.0, 0.0, 0.0))
    times = []
    for k in range(2):
        times.append(scenes.render(scene, scenes.eevee_engine(), f"/tmp/prt_eevee_cost_{n_nodes}_{k}.png", resolution))
    return {"math_nodes": n_nodes, "first_render_s": times[0], "second_render_s": times[1]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--order", type=int, default=6)
    ap.add_argument("--samples", type=int, default=256, help="transfer rays per vertex")
    ap.add_argument("--cycles-samples", type=int, default=128)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--distance-sweep", action="store_true")
    ap.add_argument("--area-sizes", choices=sorted(AREA_SIZES), default="half")
    ap.add_argument("--eevee-cost", default="", help="comma-separated Math-node counts to time in EEVEE")
    ap.add_argument("--json", default="")
    args = ap.parse_args(argv)
    if args.eevee_cost:
        res = [eevee_node_cost(int(n)) for n in args.eevee_cost.split(",")]
        for r in res:
            print(json.dumps(r))
        return res
    global SIZES
    SIZES = AREA_SIZES[args.area_sizes]
    out = {"area_sizes": SIZES, "order": args.order, "samples": args.samples, "cycles_samples": args.cycles_samples,
           "node_ops": {f"order{n}": LS.area_light_node_ops(n, 4) for n in (4, 6, 8)}}
    rows = [run_case(c, args.order, args.samples, args.cycles_samples) for c in args.cases.split(",") if c]
    out["cases"] = rows
    print(f"order {args.order}, {args.samples} rays, Cycles {args.cycles_samples} samples; relative RMS vs Cycles DIFFUSE")
    print("| light | shadowed exact | shadowed approx | unshadowed exact | unshadowed approx |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['case']} | {100 * r['shadowed_exact']:.1f} % | {100 * r['shadowed_approx']:.1f} % | "
              f"{100 * r['unshadowed_exact']:.2f} % | {100 * r['unshadowed_approx']:.2f} % |")
    for r in rows:
        if r["case"] == "SPOT":
            print(f"Spot inside cone+blend ({r['cone_vertices']} vertices), max (RMS) relative error: "
                  f"per-ray exact {100 * r['cone_max_rel_exact']:.2f} ({100 * r['cone_rms_rel_exact']:.2f}) %, "
                  f"blurred centre factor {100 * r['cone_max_rel_approx']:.2f} ({100 * r['cone_rms_rel_approx']:.2f}) %, "
                  f"plain centre factor {100 * r['cone_max_rel_centre_unblurred']:.2f} "
                  f"({100 * r['cone_rms_rel_centre_unblurred']:.2f}) %, per-ray exact at order 16 "
                  f"{100 * r['cone_max_rel_exact_order16']:.2f} ({100 * r['cone_rms_rel_exact_order16']:.2f}) %; "
                  f"full-cone core max {100 * r['core_max_rel_exact']:.2f} %")
    if args.distance_sweep:
        out["distance_sweep"] = distance_sweep(args.order, args.cycles_samples)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
