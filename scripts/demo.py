"""The demo: build a scene in code, bake it headless, render the PRT preview and the real lighting.

    make demo                 # from a fresh clone: sets up .venv, then runs this
    python scripts/demo.py [--out out] [--order 4] [--samples 256] [--resolution 640]

Writes into ``--out`` (default ``out/``):

* ``demo.blend``        the baked scene (PRT preview on), written by ``scripts/bake.py``;
* ``demo.glb``          the same, exported for engines by ``scripts/export.py`` (``make viewer``);
* ``demo_prt_eevee.png`` an EEVEE render of the PRT preview (materials emit the PRT shading);
* ``demo_cycles.png``    a Cycles path-traced render of the same scene with its real materials;
* ``demo_figures.json`` / ``demo_figures.md``  bake figures per object, render times, and the
  PRT shading's error per vertex against a Cycles DIFFUSE vertex bake of the floor.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for path in (HERE, ROOT):
    if path not in sys.path:
        sys.path.insert(0, path)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import scenes  # noqa: E402


def log(msg):
    print(f"demo: {msg}", file=sys.stderr, flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description="Build, bake and render the PRT demo scene headless.")
    p.add_argument("--out", default=os.path.join(ROOT, "out"))
    p.add_argument("--order", type=int, default=4)
    p.add_argument("--samples", type=int, default=256)
    p.add_argument("--resolution", type=int, default=640, help="render width in pixels")
    p.add_argument("--cycles-samples", type=int, default=32)
    p.add_argument("--texture-size", type=int, default=512, help="the floor's texture size (Image Textures)")
    args = p.parse_args(argv)
    out = os.path.abspath(args.out)
    os.makedirs(os.path.join(out, "demo_source"), exist_ok=True)
    t_start = time.perf_counter()

    log("building the scene (the floor: a plain 4-vertex plane baked to an image texture)")
    spec = scenes.demo_scene(floor_cuts=1)
    import prt_addon

    prt_addon.register()  # the floor's own bake target, saved with the file
    bpy.data.objects["Floor"].prt.target = "TEXTURE"
    source = os.path.join(out, "demo_source", "demo.blend")
    bpy.ops.wm.save_as_mainfile(filepath=source, check_existing=False)
    prt_addon.unregister()

    log(f"baking order {args.order}, {args.samples} samples with scripts/bake.py")
    summary_path = os.path.join(out, "demo_bake.json")
    cmd = [sys.executable, os.path.join(HERE, "bake.py"), source, "-o", out,
           "--order", str(args.order), "--samples", str(args.samples), "--transfer", "SHADOWED",
           "--texture-size", str(args.texture_size),
           "--objects", *spec.receivers, *spec.occluders, "--json", summary_path]
    t0 = time.perf_counter()
    done = subprocess.run(cmd)
    if done.returncode != 0:
        log("the bake failed (see the message above)")
        return done.returncode
    bake_seconds = time.perf_counter() - t0
    with open(summary_path, encoding="utf-8") as fh:
        bake_summary = json.load(fh)

    baked = os.path.join(out, "demo.blend")
    log("exporting out/demo.glb with scripts/export.py (make viewer shows it)")
    done = subprocess.run([sys.executable, os.path.join(HERE, "export.py"), baked, "-o", os.path.join(out, "demo.glb")])
    if done.returncode != 0:
        log("the export failed (see the message above)")
        return done.returncode
    bpy.ops.wm.open_mainfile(filepath=baked, load_ui=False)
    prt_addon.register()
    try:
        scene = bpy.context.scene
        figures = {"bake": bake_summary, "bake_command_seconds": bake_seconds}
        scene.prt.preview = False  # the Cycles DIFFUSE bake needs the real materials
        figures["floor_error"] = floor_error(scene, spec, args.order)
        log("rendering the PRT preview with EEVEE (the first render compiles shaders)")
        scene.prt.preview = True
        figures["eevee_seconds"] = scenes.render(scene, scenes.eevee_engine(), os.path.join(out, "demo_prt_eevee.png"),
                                          args.resolution, 0)
        log("rendering the real lighting with Cycles")
        scene.prt.preview = False
        figures["cycles_seconds"] = scenes.render(scene, "CYCLES", os.path.join(out, "demo_cycles.png"),
                                           args.resolution, args.cycles_samples)
        figures["cycles_samples"] = args.cycles_samples
    finally:
        prt_addon.unregister()
    figures["total_seconds"] = time.perf_counter() - t_start
    with open(os.path.join(out, "demo_figures.json"), "w", encoding="utf-8") as fh:
        json.dump(figures, fh, indent=2)
    with open(os.path.join(out, "demo_figures.md"), "w", encoding="utf-8") as fh:
        fh.write(figures_markdown(figures))
    log(f"done in {figures['total_seconds']:.0f} s: {out}/demo.blend, demo_prt_eevee.png, demo_cycles.png, "
        f"demo_figures.md")
    return 0


def floor_error(scene, spec, order):
    """CPU PRT shading of the baked floor against a Cycles DIFFUSE bake (white, direct): per vertex
    for a vertex bake, per texel (an image bake through the same UV map) for a texture bake."""
    from prt_addon.blender import layout, texture
    from prt_addon.core import lights, shading

    floor = bpy.data.objects["Floor"]
    meta = layout.read_meta(floor.data)
    if layout.is_texture(meta):
        transfer, _ = texture.read_transfer(floor.data)
        size = int(meta["texture_size"])
        tt = texture.object_texels(floor, bpy.context.evaluated_depsgraph_get(), str(meta["uv_map"]), size)
        positions = np.zeros((size * size, 3))
        positions[tt.texels.index] = tt.positions
    else:
        transfer, meta = layout.read_transfer(floor.data)
        if meta["domain"] != "POINT":
            return None
        positions = scenes.vertex_positions(floor)
    light_obj = bpy.data.objects[spec.light]
    light = lights.SphereLight(np.array(light_obj.matrix_world.translation), light_obj.data.shadow_soft_size,
                               light_obj.data.energy, np.array(light_obj.data.color))
    bg = next(n for n in scene.world.node_tree.nodes if n.type == "BACKGROUND")
    world = lights.world_sh(np.array(bg.inputs["Color"].default_value[:3]), bg.inputs["Strength"].default_value,
                            int(meta["order"]))
    pred = shading.shade(transfer.astype(np.float64), 1.0, positions=positions, spheres=[light], distant=world)
    t0 = time.perf_counter()
    if layout.is_texture(meta):
        scenes.diffuse_bake_settings(scene, samples=256)
        truth, covered = scenes.cycles_image_bake(floor, "DIFFUSE", size, samples=256, uv_map=str(meta["uv_map"]))
        inside = np.zeros(size * size, dtype=bool)
        inside[tt.texels.index[tt.texels.centred]] = True  # texel centres on the floor, both baked
        pred, truth = pred[inside & covered], truth[inside & covered]
        samples = 256
    else:
        truth = scenes.cycles_diffuse_bake(scene, [floor], samples=1024)["Floor"]
        samples = 1024
    seconds = time.perf_counter() - t0
    return {"vertices": len(pred), "order": int(meta["order"]), "cycles_samples": samples,
            "target": "TEXTURE" if layout.is_texture(meta) else "VERTEX",
            "cycles_seconds": seconds,
            "relative_rms": float(np.linalg.norm(pred - truth) / np.linalg.norm(truth)),
            "max_relative_to_peak": float(np.max(np.abs(pred - truth)) / np.max(truth))}


def figures_markdown(f):
    lines = ["# Demo figures", "", "| object | vertices | rays | seconds | Mrays/s | backend | skipped | std. error (mean) |",
             "|---|---|---|---|---|---|---|---|"]
    for file in f["bake"]["files"]:
        for o in file["objects"]:
            lines.append(f"| {o['name']} | {o['vertices']} | {o['rays']} | {o['seconds']:.2f} | "
                         f"{o['rays_per_s'] / 1e6:.2f} | {o['backend']} | {o['skipped']} | "
                         f"{_fmt(o.get('stderr_mean_rel'))} |")
    lines += ["", f"Bake command: {f['bake_command_seconds']:.1f} s (process start and file I/O included).",
              f"EEVEE render of the PRT preview: {f['eevee_seconds']:.1f} s; Cycles render "
              f"({f['cycles_samples']} samples): {f['cycles_seconds']:.1f} s; total {f['total_seconds']:.0f} s."]
    e = f.get("floor_error")
    if e:
        what = "texels" if e.get("target") == "TEXTURE" else "vertices"
        lines.append(f"Floor ({e['vertices']} {what}, order {e['order']}): relative RMS "
                     f"{100 * e['relative_rms']:.1f} %, max {100 * e['max_relative_to_peak']:.1f} % of the peak, "
                     f"against a Cycles DIFFUSE {what[:-1]} bake at {e['cycles_samples']} samples.")
    return "\n".join(lines) + "\n"


def _fmt(x):
    return "–" if x is None else f"{100 * x:.2f} %"


if __name__ == "__main__":
    sys.exit(main())
