"""Error against run time: PRT bakes and shading measured against Cycles ground truth.

    python scripts/report.py            # full report → docs/report/ (report.md, *.png, results.json)
    python scripts/report.py --quick    # tiny scene, < 1 min → --out (default out/report-quick)
    python scripts/report.py --light-types   # only the light-type scenes → docs/report/light_types.md

Ground truth is a Cycles DIFFUSE vertex-colour bake with the colour pass off at
high samples: per vertex ``(1/π) ∫ L V max(0, n·ω) dω`` (direct only, or direct + indirect for
the interreflection box), which is exactly PRT's ``Σ L_i T_i`` with the albedo left out.

Errors, over the receiving vertices of a scene (all channels):

* relative RMS ``= ‖p − g‖₂ / ‖g‖₂``;
* max error ``= max |p − g| / max g`` (relative to the brightest vertex).

Sweeps: SH order 2–8, samples 16–1024, light radius, light model (LOCAL / DISTANT), windowing.
Baselines: a naive estimator (uniform sphere directions, one direction set shared by every
vertex, no control variate — implemented here only, as a baseline), the DISTANT model, and
Cycles itself at the same sample counts. Per-frame update time is the CPU time to project the
light and shade every receiving vertex (the work a light move costs); storage is the FLOAT_COLOR
attributes of layout v1 (``ceil(n²/4)`` attributes, 16 bytes each per vertex).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for path in (HERE, ROOT):
    if path not in sys.path:
        sys.path.insert(0, path)

import bpy  # noqa: E402  (the bpy module must be imported before bmesh/mathutils users)
import numpy as np  # noqa: E402

import scenes  # noqa: E402
from prt_addon.blender import compat, layout, scene_lights  # noqa: E402
from prt_addon.blender.settings import EEVEE_MAX_ATTRIBUTES  # noqa: E402
from prt_addon.core import lights, sh, shading, shells  # noqa: E402
from prt_addon.core.rays import make_backend  # noqa: E402
from prt_addon.core.transfer import bake_transfer  # noqa: E402

PLOTS = ("error_vs_order_and_samples.png", "error_vs_cost.png", "error_vs_radius.png")  # key plot first


# --------------------------------------------------------------------------- scene arrays


class Arrays:
    """World-space geometry of every mesh in the scene, and which rows are receivers."""

    def __init__(self, spec: scenes.SceneSpec):
        self.spec = spec
        positions, normals, triangles, albedo = [], [], [], []
        self.slices = {}
        offset = 0
        meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
        order = spec.receivers + [o.name for o in meshes if o.name not in spec.receivers]
        for name in order:
            obj = bpy.data.objects[name]
            p = scenes.vertex_positions(obj)
            mesh = obj.data
            mesh.calc_loop_triangles()
            tri = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
            mesh.loop_triangles.foreach_get("vertices", tri)
            tri = tri.reshape(-1, 3)
            if np.linalg.det(np.array(obj.matrix_world)[:3, :3]) < 0:
                tri = tri[:, ::-1]
            positions.append(p)
            normals.append(scenes.vertex_normals(obj))
            triangles.append(tri + offset)
            albedo.append(np.tile(_albedo(obj), (len(tri), 1)))
            self.slices[name] = (offset, offset + len(p))
            offset += len(p)
        self.positions = np.concatenate(positions)
        self.normals = np.concatenate(normals)
        self.triangles = np.concatenate(triangles)
        self.albedo = np.concatenate(albedo)
        self.receivers = np.concatenate([np.arange(*self.slices[n]) for n in spec.receivers])

    @property
    def triangle_vertices(self):
        return self.positions[self.triangles]


def _albedo(obj) -> np.ndarray:
    mats = [m for m in obj.data.materials if m is not None]
    if not mats or mats[0].node_tree is None:
        return np.full(3, 0.8)
    bsdf = next((n for n in mats[0].node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    return np.array(bsdf.inputs["Base Color"].default_value[:3]) if bsdf else np.full(3, 0.8)


# --------------------------------------------------------------------------- lights and shading


class SceneLight:
    """The scene's Point light as a core sphere light, and the World's constant colour."""

    def __init__(self, spec):
        obj = bpy.data.objects[spec.light]
        light = obj.data
        self.sphere = lights.SphereLight(np.array(obj.matrix_world.translation), light.shadow_soft_size,
                                         light.energy, np.array(light.color), light.name)
        self.radius = float(light.shadow_soft_size)
        bg = next(n for n in bpy.context.scene.world.node_tree.nodes if n.type == "BACKGROUND")
        self.world_color = np.array(bg.inputs["Color"].default_value[:3])
        self.world_strength = float(bg.inputs["Strength"].default_value)


def shade(arrays, transfer, light, order, model="LOCAL", window=None, shell_data=None):
    """PRT outgoing radiance of a white surface per receiver, ``max(0, Σ L_i T_i)`` → (R, 3).

    LOCAL evaluates the sphere light at every vertex; DISTANT projects it once per object at the
    centre of the object's bounding box (classic PRT). The World is distant light in both.
    ``shell_data``: ``(direct shells (R, K, n²), knots)`` from ``bake_shells`` — the LOCAL
    light then sees only the occluders in front of it (distance shells).
    """
    points = arrays.positions[arrays.receivers]
    t = transfer[..., : order * order]
    world = lights.world_sh(light.world_color, light.world_strength, order)
    if model == "LOCAL":
        extra = None
        if shell_data is not None:
            extra = (shell_data[0], shell_data[1], arrays.normals[arrays.receivers])
        return shading.shade(t, 1.0, positions=points, spheres=[light.sphere], distant=world,
                             window=window, shells=extra)
    out = np.empty((len(points), 3))
    start = 0
    for name in arrays.spec.receivers:
        a, b = arrays.slices[name]
        p = arrays.positions[a:b]
        centre = 0.5 * (p.min(axis=0) + p.max(axis=0))
        coeffs = lights.project_distant(order, spheres=[light.sphere], world=world, center=centre,
                                        window=window)
        out[start:start + b - a] = shading.shade(t[start:start + b - a], 1.0, distant=coeffs)
        start += b - a
    return out


def errors(pred, truth):
    """(relative RMS, max error relative to the brightest truth value)."""
    rel_rms = float(np.linalg.norm(pred - truth) / max(np.linalg.norm(truth), 1e-300))
    rel_max = float(np.max(np.abs(pred - truth)) / max(float(np.max(truth)), 1e-300))
    return rel_rms, rel_max


def update_time(arrays, transfer, light, order, model, repeats=7):
    """Median seconds of one light update: project the light, shade every receiver."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        shade(arrays, transfer, light, order, model)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def storage_bytes(order, channels=1):
    attrs = layout.attribute_count(order, channels)
    return attrs, 16 * attrs


# --------------------------------------------------------------------------- estimators


def bake_ours(arrays, order, samples, kind="SHADOWED", bounces=0, seed=0):
    t0 = time.perf_counter()
    albedo = arrays.albedo if kind == "INTERREFLECTED" else None
    result = bake_transfer(arrays.positions, arrays.normals, arrays.triangles, order=order,
                           samples=samples, kind=kind, bounces=bounces, albedo=albedo, seed=seed,
                           receivers=arrays.receivers)
    seconds = time.perf_counter() - t0
    transfer = np.asarray(result.transfer)
    if transfer.shape[0] != len(arrays.receivers):  # a bake of every vertex (interreflection)
        transfer = transfer[arrays.receivers]
    return transfer, seconds


def bake_shells(arrays, order, samples, kind="SHADOWED", bounces=0, count=shells.DEFAULT_SHELLS, seed=0):
    """A bake with ``count`` distance shells: (transfer, (direct shells, knots), seconds)."""
    t0 = time.perf_counter()
    albedo = arrays.albedo if kind == "INTERREFLECTED" else None
    result = bake_transfer(arrays.positions, arrays.normals, arrays.triangles, order=order,
                           samples=samples, kind=kind, bounces=bounces, albedo=albedo, seed=seed,
                           receivers=arrays.receivers, shells=count)
    seconds = time.perf_counter() - t0
    transfer, direct = np.asarray(result.transfer), np.asarray(result.shells)
    if transfer.shape[0] != len(arrays.receivers):  # a bake of every vertex (interreflection)
        transfer = transfer[arrays.receivers]
    if direct.shape[0] != len(arrays.receivers):
        direct = direct[arrays.receivers]
    knots = shells.shell_knots(np.append(result.shell_radii, np.inf), result.shell_top)
    return transfer, (direct, knots), seconds


def bake_seed_estimator(arrays, order, samples, seed=0, backend=None):
    """A naive estimator: uniform sphere, one shared direction set, no control variate.

    ``T_i ≈ (4π / S) Σ_j V(ω_j) max(0, n·ω_j) y_i(ω_j) / π`` with the same S directions for every
    vertex; the ray origin is offset along the normal by 1e-4 of the scene's size.
    """
    t0 = time.perf_counter()
    backend = backend or make_backend(arrays.triangle_vertices)
    rng = np.random.default_rng(seed)
    z = rng.uniform(-1.0, 1.0, samples)
    phi = rng.uniform(0.0, 2.0 * math.pi, samples)
    s = np.sqrt(1.0 - z * z)
    dirs = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
    y = sh.eval_basis(dirs, order)  # (S, n²)
    pts = arrays.positions[arrays.receivers]
    nrm = arrays.normals[arrays.receivers]
    eps = 1e-4 * float(np.ptp(arrays.positions, axis=0).max())
    out = np.empty((len(pts), order * order))
    step = max(1, 200_000 // samples)
    for a in range(0, len(pts), step):
        p, n = pts[a:a + step], nrm[a:a + step]
        cos = n @ dirs.T  # (B, S)
        origins = np.repeat(p + eps * n, samples, axis=0).astype(np.float32)
        rays = np.tile(dirs, (len(p), 1)).astype(np.float32)
        free = ~backend.occluded(origins, rays).reshape(len(p), samples)
        weight = np.where(free & (cos > 0.0), cos, 0.0) * (4.0 / samples)
        out[a:a + step] = weight @ y
    return out, time.perf_counter() - t0


# --------------------------------------------------------------------------- Cycles


def cycles_truth(spec, samples, indirect=False, bounces=4, seed=0):
    scene = bpy.context.scene
    scene.cycles.seed = seed
    objs = [bpy.data.objects[n] for n in spec.receivers]
    t0 = time.perf_counter()
    vals = scenes.cycles_diffuse_bake(scene, objs, samples=samples, indirect=indirect,
                                      bounces=bounces)
    seconds = time.perf_counter() - t0
    return np.concatenate([vals[n] for n in spec.receivers]), seconds


def set_light_radius(spec, radius):
    bpy.data.objects[spec.light].data.shadow_soft_size = radius


# --------------------------------------------------------------------------- sweeps


def run(config, out_dir, log=print):
    results = {"config": config, "scenes": {}}
    for scene_name in config["scenes"]:
        kwargs = config["scene_kwargs"].get(scene_name, {})
        spec = scenes.BUILDERS[scene_name](**kwargs)
        arrays = Arrays(spec)
        light = SceneLight(spec)
        indirect = scene_name in ("box", "open_box")
        kind = "INTERREFLECTED" if indirect else "SHADOWED"
        bounces = config["bounces"] if indirect else 0
        res = {"vertices": int(len(arrays.receivers)), "triangles": int(len(arrays.triangles)),
               "kind": kind, "bounces": bounces}
        log(f"[{scene_name}] {res['vertices']} receiving vertices, {res['triangles']} triangles")
        truth, t_truth = cycles_truth(spec, config["truth_samples"], indirect, config["bounces"], seed=1)
        truth2, _ = cycles_truth(spec, config["truth_samples"], indirect, config["bounces"], seed=2)
        res["truth"] = {"samples": config["truth_samples"], "seconds": t_truth,
                        "self_rel_rms": errors(truth2, truth)[0] / math.sqrt(2.0)}
        log(f"  Cycles truth {config['truth_samples']} spp: {t_truth:.2f} s, own noise "
            f"{100 * res['truth']['self_rel_rms']:.2f} %")

        # order sweep at fixed samples: both light models, windowing, storage, update time
        rows = []
        for order in config["orders"]:
            transfer, t_bake = bake_ours(arrays, order, config["samples"], kind, bounces)
            channels = 1 if transfer.ndim == 2 else 3
            attrs, nbytes = storage_bytes(order, channels)
            row = {"order": order, "samples": config["samples"], "bake_s": t_bake,
                   "attributes": attrs, "bytes_per_vertex": nbytes,
                   "eevee_fits": attrs <= EEVEE_MAX_ATTRIBUTES}
            for model in ("LOCAL", "DISTANT"):
                pred = shade(arrays, transfer, light, order, model)
                row[f"{model.lower()}_rms"], row[f"{model.lower()}_max"] = errors(pred, truth)
                row[f"{model.lower()}_update_s"] = update_time(arrays, transfer, light, order, model)
            pred = shade(arrays, transfer, light, order, "LOCAL", window="hanning")
            row["hanning_rms"], row["hanning_max"] = errors(pred, truth)
            _t, shell_data, row["shells_bake_s"] = bake_shells(arrays, order, config["samples"], kind, bounces)
            row["shells"] = shells.DEFAULT_SHELLS
            row["shells_rms"], row["shells_max"] = errors(
                shade(arrays, transfer, light, order, "LOCAL", shell_data=shell_data), truth)
            if indirect:
                shadowed, _ = bake_ours(arrays, order, config["samples"], "SHADOWED", 0)
                row["shadowed_only_rms"], _ = errors(shade(arrays, shadowed, light, order), truth)
            rows.append(row)
            log(f"  order {order}: LOCAL {100 * row['local_rms']:.1f} % (max {100 * row['local_max']:.1f} %), "
                f"LOCAL with {row['shells']} shells {100 * row['shells_rms']:.1f} %, DISTANT {100 * row['distant_rms']:.1f} %, bake {t_bake:.2f} s")
        res["orders"] = rows

        # samples sweep at the report order: ours vs a naive estimator vs Cycles at matched samples
        order = config["sweep_order"]
        reference, _ = bake_ours(arrays, order, config["reference_samples"], kind, bounces, seed=7)
        ref_shade = shade(arrays, reference, light, order)
        rows = []
        for samples in config["samples_sweep"]:
            transfer, t_bake = bake_ours(arrays, order, samples, kind, bounces)
            pred = shade(arrays, transfer, light, order)
            row = {"samples": samples, "order": order, "ours_bake_s": t_bake}
            row["ours_rms"], row["ours_max"] = errors(pred, truth)
            row["ours_noise_rms"], _ = errors(pred, ref_shade)
            if not indirect:
                seedt, t_seed = bake_seed_estimator(arrays, order, samples)
                pred = shade(arrays, seedt, light, order)
                row["seed_bake_s"] = t_seed
                row["seed_rms"], row["seed_max"] = errors(pred, truth)
                row["seed_noise_rms"], _ = errors(pred, ref_shade)
            cyc, t_cyc = cycles_truth(spec, samples, indirect, config["bounces"], seed=3)
            row["cycles_s"] = t_cyc
            row["cycles_rms"], row["cycles_max"] = errors(cyc, truth)
            rows.append(row)
            log(f"  {samples} samples: ours {100 * row['ours_rms']:.1f} % (noise {100 * row['ours_noise_rms']:.2f} %), "
                + (f"naive {100 * row['seed_rms']:.1f} % (noise {100 * row['seed_noise_rms']:.2f} %), " if not indirect else "")
                + f"Cycles {100 * row['cycles_rms']:.1f} % in {t_cyc:.2f} s")
        res["samples"] = rows

        # light radius sweep (transfer does not depend on the light: bake once per order)
        if scene_name in config["radius_scenes"]:
            base_radius = light.radius
            transfers = {o: bake_ours(arrays, o, config["samples"], kind, bounces)[0]
                         for o in config["radius_orders"]}
            rows = []
            for radius in config["radii"]:
                set_light_radius(spec, radius)
                lt = SceneLight(spec)
                truth_r, _ = cycles_truth(spec, config["truth_samples"], indirect, config["bounces"], seed=1)
                for o, transfer in transfers.items():
                    row = {"radius": radius, "order": o}
                    for model in ("LOCAL", "DISTANT"):
                        row[f"{model.lower()}_rms"], row[f"{model.lower()}_max"] = errors(
                            shade(arrays, transfer, lt, o, model), truth_r)
                    row["hanning_rms"], _ = errors(shade(arrays, transfer, lt, o, "LOCAL", "hanning"), truth_r)
                    rows.append(row)
                log(f"  radius {radius}: " + ", ".join(
                    f"order {r['order']} {100 * r['local_rms']:.1f} %" for r in rows if r["radius"] == radius))
            set_light_radius(spec, base_radius)
            res["radius"] = rows
        results["scenes"][scene_name] = res
    if config.get("light_types", {}).get("in_report", True):
        t0 = time.perf_counter()
        results["light_types"] = run_light_types(config, log)
        write_light_types(results["light_types"], out_dir, config["command"], time.perf_counter() - t0)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "results.json"), "w", encoding="utf-8") as fh:
        json.dump(results, fh, indent=1)
    plots = make_plots(results, out_dir)
    write_markdown(results, out_dir, plots)
    return results


# --------------------------------------------------------------------------- light types

#: The light-type scenes (issue 14): ``scenes.shadow_scene`` with its Point light replaced by each
#: type 2.5 m above the floor's centre (1000 W), or by a Sky Texture World alone.
LIGHT_TYPES = {
    "spot": {"type": "SPOT", "spot_size": math.radians(75.0), "spot_blend": 0.3, "radius": 0.1},
    "area_square": {"type": "AREA", "shape": "SQUARE", "size": 1.0},
    "area_disk": {"type": "AREA", "shape": "DISK", "size": 2.0 / math.sqrt(math.pi)},  # 1 m², as the square
    "sky_world": {"type": "WORLD", "elevation": math.radians(35.0)},
}
AREA_ROTATION = (0.15, 0.1, 0.3)  # tilted, as in docs/light_types.md


def light_type_scene(case, floor_cuts):
    """``shadow_scene`` lit by the light type ``case`` only (a key of ``LIGHT_TYPES``)."""
    what = LIGHT_TYPES[case]
    spec = scenes.shadow_scene(floor_cuts=floor_cuts)
    scene = bpy.context.scene
    bpy.data.objects.remove(bpy.data.objects[spec.light])
    if what["type"] == "WORLD":
        scenes.sky_world(scene, elevation=what["elevation"])
        spec.light = ""
    else:
        data = bpy.data.lights.new(case, what["type"])
        data.energy = 1000.0
        if what["type"] == "SPOT":
            data.spot_size, data.spot_blend, data.shadow_soft_size = what["spot_size"], what["spot_blend"], what["radius"]
            compat.set_soft_falloff(data, False)
        else:
            data.shape, data.size = what["shape"], what["size"]
        ob = bpy.data.objects.new(case, data)
        ob.location = (0.0, 0.0, 2.5)
        if what["type"] == "AREA":
            ob.rotation_euler = AREA_ROTATION
        scene.collection.objects.link(ob)
        spec.light = ob.name
    bpy.context.view_layer.update()
    return spec


def shade_scene_lights(arrays, transfer, light_set, model):
    """``max(0, Σ L_i T_i)`` per receiver for the scene's own lights (``scene_lights.collect``):
    LOCAL per vertex (the preview's forms), DISTANT once per object at its centre."""
    order = light_set.order
    t = transfer[..., : order * order]
    points = arrays.positions[arrays.receivers]
    if model == "LOCAL":
        return shading.shade(t, 1.0, positions=points, spheres=light_set.spheres, distant=light_set.distant())
    out = np.empty((len(points), 3))
    start = 0
    for name in arrays.spec.receivers:
        a, b = arrays.slices[name]
        p = arrays.positions[a:b]
        coeffs = lights.project_distant(order, light_set.spheres, light_set.suns, light_set.world,
                                        center=0.5 * (p.min(axis=0) + p.max(axis=0)))
        out[start:start + b - a] = shading.shade(t[start:start + b - a], 1.0, distant=coeffs)
        start += b - a
    return out


def run_light_types(config, log=print):
    """Each light type against Cycles on the floor under a sphere, SHADOWED, per order."""
    cfg = config["light_types"]
    out = {"config": cfg, "cases": {}}
    for case in cfg["cases"]:
        spec = light_type_scene(case, cfg["floor_cuts"])
        arrays = Arrays(spec)
        truth, t_truth = cycles_truth(spec, cfg["truth_samples"], seed=1)
        truth2, _ = cycles_truth(spec, cfg["truth_samples"], seed=2)
        res = {"vertices": int(len(arrays.receivers)), "truth_seconds": t_truth,
               "truth_noise": errors(truth2, truth)[0] / math.sqrt(2.0), "orders": []}
        for order in cfg["orders"]:
            transfer, t_bake = bake_ours(arrays, order, cfg["samples"])
            t0 = time.perf_counter()
            light_set = scene_lights.collect(bpy.context.scene, order)  # a Sky World renders here
            row = {"order": order, "bake_s": t_bake, "lights_s": time.perf_counter() - t0}
            for model in ("LOCAL", "DISTANT"):
                row[f"{model.lower()}_rms"], row[f"{model.lower()}_max"] = errors(
                    shade_scene_lights(arrays, transfer, light_set, model), truth)
            res["orders"].append(row)
            log(f"  [{case}] order {order}: LOCAL {_pct(row['local_rms'])}, DISTANT {_pct(row['distant_rms'])}")
        out["cases"][case] = res
    return out


def light_types_lines(lt):
    cfg = lt["config"]
    lines = [f"## Light types: floor under a sphere ({cfg['floor_cuts']}² quads), SHADOWED, {cfg['samples']} samples", "",
             "`scenes.shadow_scene` with its Point light replaced by each type 2.5 m above the floor's centre "
             "(1000 W; Spot 75°, blend 0.3, radius 0.1 m aimed down; Square 1 m and Disk of 1 m², tilted "
             f"{AREA_ROTATION} rad), or lit by a Sky Texture World alone (sun disc off, elevation 35°, "
             "rendered and projected by `world_render`). Lights come from `scene_lights.collect` and are "
             "shaded as the preview shades them. Cycles truth: DIFFUSE direct at "
             f"{cfg['truth_samples']} samples.", "",
             "| light | vertices | Cycles noise | order | LOCAL rel. RMS | LOCAL max | DISTANT rel. RMS | lights [s] |",
             "|---|---|---|---|---|---|---|---|"]
    for case, res in lt["cases"].items():
        for r in res["orders"]:
            lines.append(f"| {case} | {res['vertices']} | {_pct(res['truth_noise'])} | {r['order']} | "
                         f"{_pct(r['local_rms'])} | {_pct(r['local_max'])} | {_pct(r['distant_rms'])} | "
                         f"{r['lights_s']:.2f} |")
    return lines + [""]


def write_light_types(lt, out_dir, command, seconds):
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "light_types.json"), "w", encoding="utf-8") as fh:
        json.dump(lt, fh, indent=1)
    head = ["# PRT light types against Cycles", "",
            f"Generated by `{command}` in {seconds:.0f} s on this machine (Blender {bpy.app.version_string}); "
            "errors as in report.md: relative RMS `‖p−g‖/‖g‖` and max error `max|p−g| / max g`.", ""]
    with open(os.path.join(out_dir, "light_types.md"), "w", encoding="utf-8") as fh:
        fh.write("\n".join(head + light_types_lines(lt)))


# --------------------------------------------------------------------------- output


def make_plots(results, out_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results["scenes"])
    colours = dict(zip(names, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    files = []

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    ax = axes[0]
    for name in names:
        rows = results["scenes"][name]["orders"]
        o = [r["order"] for r in rows]
        ax.plot(o, [100 * r["local_rms"] for r in rows], "o-", color=colours[name], label=f"{name} LOCAL")
        ax.plot(o, [100 * r["distant_rms"] for r in rows], "x--", color=colours[name], alpha=0.6,
                label=f"{name} DISTANT")
    _dress(ax, "SH order n (attributes: ⌈n²/4⌉)", "relative RMS error vs Cycles [%]",
           f"Error vs order ({results['config']['samples']} samples)")
    ax = axes[1]
    for name in names:
        rows = results["scenes"][name]["samples"]
        s = [r["samples"] for r in rows]
        ax.loglog(s, [100 * r["ours_noise_rms"] for r in rows], "o-", color=colours[name], label=f"{name} ours")
        if "seed_noise_rms" in rows[0]:
            ax.loglog(s, [100 * r["seed_noise_rms"] for r in rows], "s:", color=colours[name], alpha=0.6,
                      label=f"{name} naive estimator")
    _dress(ax, "rays per vertex", "relative RMS noise vs converged PRT [%]",
           f"Estimator noise (order {results['config']['sweep_order']})", which="both")
    fig.tight_layout()
    files.append(_save(fig, out_dir, "error_vs_order_and_samples.png"))

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    ax = axes[0]
    for name in names:
        rows = results["scenes"][name]["samples"]
        ax.loglog([r["ours_bake_s"] for r in rows], [100 * r["ours_rms"] for r in rows], "o-",
                  color=colours[name], label=f"{name} PRT")
        if "seed_rms" in rows[0]:
            ax.loglog([r["seed_bake_s"] for r in rows], [100 * r["seed_rms"] for r in rows], "s:",
                      color=colours[name], alpha=0.6, label=f"{name} naive est.")
        ax.loglog([r["cycles_s"] for r in rows], [100 * r["cycles_rms"] for r in rows], "^--",
                  color=colours[name], alpha=0.8, label=f"{name} Cycles")
    _dress(ax, "bake time [s] (16 … 1024 samples)", "relative RMS error vs Cycles truth [%]", "Error vs bake time",
           which="both", fontsize=6)
    ax = axes[1]
    for name in names:
        rows = results["scenes"][name]["orders"]
        for model, style in (("local", "o-"), ("distant", "x--")):
            ax.plot([1000 * r[f"{model}_update_s"] for r in rows], [100 * r[f"{model}_rms"] for r in rows],
                    style, color=colours[name], label=f"{name} {model.upper()}")
    _dress(ax, "per-frame update time, CPU [ms] (orders 2 … 8)", "relative RMS error [%]",
           "Error vs per-frame update", which="both", fontsize=6)
    ax = axes[2]
    for name in names:
        rows = results["scenes"][name]["orders"]
        ax.plot([r["bytes_per_vertex"] for r in rows], [100 * r["local_rms"] for r in rows], "o-",
                color=colours[name], label=name)
    limit = 16 * EEVEE_MAX_ATTRIBUTES
    ax.axvline(limit, color="grey", ls=":")
    ax.text(limit, ax.get_ylim()[1] * 0.9, " EEVEE limit", fontsize=7, color="grey")
    _dress(ax, "storage [bytes per vertex]", "relative RMS error (LOCAL) [%]", "Error vs storage")
    fig.tight_layout()
    files.append(_save(fig, out_dir, "error_vs_cost.png"))

    radius_scenes = [n for n in names if "radius" in results["scenes"][n]]
    if radius_scenes:
        fig, axes = plt.subplots(1, len(radius_scenes), figsize=(5.5 * len(radius_scenes), 4.2), squeeze=False)
        for ax, name in zip(axes[0], radius_scenes):
            rows = results["scenes"][name]["radius"]
            for o in sorted({r["order"] for r in rows}):
                sel = [r for r in rows if r["order"] == o]
                ax.plot([r["radius"] for r in sel], [100 * r["local_rms"] for r in sel], "o-", label=f"order {o} LOCAL")
                ax.plot([r["radius"] for r in sel], [100 * r["hanning_rms"] for r in sel], ":", alpha=0.7,
                        label=f"order {o} Hanning")
            ax.set_xscale("log")
            _dress(ax, "light radius [m]", "relative RMS error [%]", f"{name}: error vs light radius",
                   which="both")
        fig.tight_layout()
        files.append(_save(fig, out_dir, "error_vs_radius.png"))
    plt.close("all")
    return files


def _dress(ax, xlabel, ylabel, title, which="major", fontsize=7):
    """Axis labels, title, a light grid and the legend of one plot."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which=which)
    ax.legend(fontsize=fontsize)


def _save(fig, out_dir, name):
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=110)
    return name


def _pct(x):
    return f"{100 * x:.1f} %"


def _row(rows, **match):
    return next((r for r in rows if all(r.get(k) == v for k, v in match.items())), None)


def summary_lines(results):
    """The key figures: defaults, estimator against a naive one, the reference order sweep."""
    cfg = results["config"]
    scenes_ = results["scenes"]
    lines = ["## Summary", ""]
    default_order, default_samples = 4, 256
    lines += [f"Defaults (`scene.prt`): order {default_order} ({storage_bytes(default_order)[0]} attributes, "
              f"{storage_bytes(default_order)[1]} bytes per vertex), {default_samples} samples.", "",
              f"| scene | vertices | rel. RMS at the defaults, 1 shell | noise part (vs converged PRT) "
              f"| order 4, 3 shells, {cfg['samples']} samples | order 8, {cfg['samples']} samples "
              "| bake at the defaults [s] |",
              "|---|---|---|---|---|---|---|"]
    for name, res in scenes_.items():
        s = _row(res["samples"], samples=default_samples, order=default_order)
        o8 = _row(res["orders"], order=8)
        o4 = _row(res["orders"], order=4)
        if s is None:
            continue
        lines.append(f"| {name} | {res['vertices']} | {_pct(s['ours_rms'])} | {_pct(s['ours_noise_rms'])} | "
                     f"{_pct(o4['shells_rms']) if o4 and 'shells_rms' in o4 else '–'} | "
                     f"{_pct(o8['local_rms']) if o8 else '–'} | {s['ours_bake_s']:.2f} |")
    lines.append("")
    ratios = []
    for name, res in scenes_.items():
        for n in (64, 256):
            r = _row(res["samples"], samples=n)
            if r is not None and "seed_noise_rms" in r and r["ours_noise_rms"] > 0:
                ratios.append(f"{name} {n} rays: {r['seed_noise_rms'] / r['ours_noise_rms']:.1f}×")
    if ratios:
        lines += [f"Estimator noise, a naive estimator over ours at equal rays (order {cfg['sweep_order']}): "
                  + "; ".join(ratios) + ".", ""]
    shadow = scenes_.get("shadow")
    if shadow:
        design = {2: 30, 3: 16, 4: 13, 6: 8, 8: 6}
        cells = [(o, _row(shadow["orders"], order=o)) for o in design]
        cells = [(o, r) for o, r in cells if r is not None]
        if cells:
            lines += ["Reference figures (floor under a sphere occluder, light radius 0.5 at height 2.5, "
                      "LOCAL) against this run's `shadow` scene:", "",
                      "| order | " + " | ".join(str(o) for o, _ in cells) + " |",
                      "|---|" + "---|" * len(cells),
                      "| reference | " + " | ".join(f"{design[o]} %" for o, _ in cells) + " |",
                      "| this report | " + " | ".join(_pct(r["local_rms"]) for _, r in cells) + " |", ""]
    return lines


def write_markdown(results, out_dir, plots):
    cfg = results["config"]
    lines = ["# PRT error against run time", "",
             f"Generated by `{cfg['command']}` in {cfg.get('seconds', 0):.0f} s on this machine "
             f"(Blender {bpy.app.version_string}). Errors are against a Cycles DIFFUSE vertex bake at "
             f"{cfg['truth_samples']} samples (colour pass off, World as built, Soft Falloff off): relative "
             "RMS `‖p−g‖/‖g‖` and max error `max|p−g| / max g` over the receiving vertices.", ""]
    lines += summary_lines(results)
    if "light_types" in results:
        lines += light_types_lines(results["light_types"])
    for name in plots:
        lines += [f"![{name}]({name})", ""]
    for scene_name, res in results["scenes"].items():
        lines += [f"## {scene_name}: {res['vertices']} receiving vertices, {res['triangles']} triangles, "
                  f"{res['kind']}" + (f" ({res['bounces']} bounces)" if res["bounces"] else ""), "",
                  f"Cycles truth: {res['truth']['samples']} samples in {res['truth']['seconds']:.2f} s; its own "
                  f"noise (two seeds) is {_pct(res['truth']['self_rel_rms'])} relative RMS.", "",
                  f"### SH order at {cfg['samples']} samples", "",
                  "| order | attributes | bytes/vertex | EEVEE | bake [s] | LOCAL rel. RMS | LOCAL max | "
                  "LOCAL, 3 shells | LOCAL + Hanning | DISTANT rel. RMS | DISTANT max | update LOCAL [ms] | update DISTANT [ms] |"
                  + (" SHADOWED only |" if res["bounces"] else ""),
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if res["bounces"] else "")]
        for r in res["orders"]:
            lines.append(
                f"| {r['order']} | {r['attributes']} | {r['bytes_per_vertex']} | {'yes' if r['eevee_fits'] else 'no (CPU preview)'} "
                f"| {r['bake_s']:.2f} | {_pct(r['local_rms'])} | {_pct(r['local_max'])} "
                f"| {_pct(r['shells_rms']) if 'shells_rms' in r else '–'} | {_pct(r['hanning_rms'])} "
                f"| {_pct(r['distant_rms'])} | {_pct(r['distant_max'])} | {1000 * r['local_update_s']:.2f} "
                f"| {1000 * r['distant_update_s']:.2f} |"
                + (f" {_pct(r['shadowed_only_rms'])} |" if res["bounces"] else ""))
        lines += ["", f"### Samples at order {cfg['sweep_order']} (noise = against a {cfg['reference_samples']}-sample PRT bake)", "",
                  "| samples | PRT bake [s] | PRT rel. RMS | PRT max | PRT noise | naive est. bake [s] | naive est. rel. RMS "
                  "| naive est. noise | Cycles [s] | Cycles rel. RMS | Cycles max |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in res["samples"]:
            seed = (f"{r['seed_bake_s']:.2f} | {_pct(r['seed_rms'])} | {_pct(r['seed_noise_rms'])}"
                    if "seed_rms" in r else "– | – | –")
            lines.append(f"| {r['samples']} | {r['ours_bake_s']:.2f} | {_pct(r['ours_rms'])} | {_pct(r['ours_max'])} "
                         f"| {_pct(r['ours_noise_rms'])} | {seed} | {r['cycles_s']:.2f} | {_pct(r['cycles_rms'])} "
                         f"| {_pct(r['cycles_max'])} |")
        if "radius" in res:
            lines += ["", f"### Light radius ({cfg['samples']} samples)", "",
                      "| radius [m] | order | LOCAL rel. RMS | LOCAL max | LOCAL + Hanning | DISTANT rel. RMS |",
                      "|---|---|---|---|---|---|"]
            for r in res["radius"]:
                lines.append(f"| {r['radius']} | {r['order']} | {_pct(r['local_rms'])} | {_pct(r['local_max'])} "
                             f"| {_pct(r['hanning_rms'])} | {_pct(r['distant_rms'])} |")
        lines.append("")
    with open(os.path.join(out_dir, "report.md"), "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines))


# --------------------------------------------------------------------------- configurations


def full_config():
    return {
        "scenes": ["shadow", "demo", "suzanne", "box", "open_box"],
        "scene_kwargs": {"shadow": {"floor_cuts": 64}, "demo": {"floor_cuts": 80},
                         "suzanne": {"floor_cuts": 48, "subdivisions": 2}, "box": {"cuts": 24},
                         "open_box": {}},
        "orders": [2, 3, 4, 5, 6, 7, 8],
        "samples": 512,
        "sweep_order": 4,
        "samples_sweep": [16, 32, 64, 128, 256, 512, 1024],
        "reference_samples": 8192,
        "truth_samples": 4096,
        "bounces": 3,
        "radius_scenes": ["shadow"],
        "radius_orders": [2, 4, 6, 8],
        "radii": [0.05, 0.1, 0.25, 0.5, 1.0],
        "light_types": light_types_config(),
    }


def light_types_config():
    return {"cases": list(LIGHT_TYPES), "floor_cuts": 32, "orders": [2, 4, 6, 8], "samples": 512,
            "truth_samples": 1024}


def quick_config():
    return {
        "scenes": ["shadow"],
        "scene_kwargs": {"shadow": {"floor_cuts": 10, "sphere_segments": 12}},
        "orders": [2, 4, 6],
        "samples": 64,
        "sweep_order": 4,
        "samples_sweep": [16, 64, 256],
        "reference_samples": 2048,
        "truth_samples": 512,
        "bounces": 2,
        "radius_scenes": [],
        "radius_orders": [],
        "radii": [],
        # only with --light-types: the quick report stays within its minute
        "light_types": {"cases": ["area_square", "sky_world"], "floor_cuts": 10, "orders": [2, 6], "samples": 64,
                        "truth_samples": 128, "in_report": False},
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a tiny scene in under a minute")
    p.add_argument("--out", help="output folder (default docs/report, or out/report-quick with --quick)")
    p.add_argument("--light-types", action="store_true",
                   help="only the light-type scenes (Spot, Area square and disk, Sky World) → light_types.md")
    args = p.parse_args(argv)
    config = quick_config() if args.quick else full_config()
    out = args.out or os.path.join(ROOT, "out/report-quick" if args.quick else "docs/report")
    config["command"] = "python scripts/report.py" + (" --quick" if args.quick else "")
    t0 = time.perf_counter()

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    if args.light_types:
        command = config["command"] + " --light-types"
        lt = run_light_types(config, log)
        write_light_types(lt, out, command, time.perf_counter() - t0)
        log(f"light types written to {out} in {time.perf_counter() - t0:.1f} s")
        return 0

    config["seconds"] = 0.0
    results = run(config, out, log)
    config["seconds"] = time.perf_counter() - t0
    write_markdown(results, out, [f for f in PLOTS if os.path.exists(os.path.join(out, f))])
    with open(os.path.join(out, "results.json"), "w", encoding="utf-8") as fh:
        json.dump(results, fh, indent=1)
    log(f"report written to {out} in {config['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
