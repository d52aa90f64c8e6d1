"""Render the pictures of docs/artist.md headless, through the artist's own path.

    .venv/bin/python scripts/render_readme_images.py [--out docs/images] [--resolution 480]

Builds the demo scene (``scripts/scenes.py``), presses the panel's Subdivide button for every
mesh the coarse-mesh warning names (the demo's 8-vertex cube), bakes with the operator the
panel's buttons call (``bpy.ops.prt.bake(scope='VISIBLE')``), turns ``scene.prt.preview`` on and
renders:

* ``before_after.png``  Unshadowed transfer (what shading without PRT's shadows gives) next to
  the Shadowed bake, both the PRT preview rendered by EEVEE;
* ``light_moved.png``   the same bake with the light in two places: the shadows follow, no re-bake;
* ``prt_vs_cycles.png`` the PRT preview of an Interreflected bake (EEVEE) next to Cycles path
  tracing of the scene's real materials (direct and indirect light);
* ``texture_target.png`` the demo with its floor a plain 4-vertex plane, order 8: the Color
  Attributes target (four vertices hold no shadow), the Image Textures target (the floor's
  texels hold the cube's contact shadow) and Cycles;
* ``figures.json``      settings, bake figures and render times of this run.

The first EEVEE render compiles shaders (about 30 s here); the later ones take a few seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for path in (HERE, ROOT):
    if path not in sys.path:
        sys.path.insert(0, path)

import bpy  # noqa: E402

import scenes  # noqa: E402


def log(msg):
    print(f"render_readme_images: {msg}", file=sys.stderr, flush=True)


def side_by_side(left, right, titles, path, *more):
    """PNGs next to each other (``left``, ``right``, then ``more``) with a caption over each
    (matplotlib, 150 dpi)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    images = [plt.imread(p) for p in (left, right, *more)]
    height, width = images[0].shape[:2]
    count = len(images)
    fig, axes = plt.subplots(1, count, figsize=(count * width / 150, height / 150 + 0.35), dpi=150)
    for ax, image, title in zip(axes, images, titles):
        ax.imshow(image)
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    fig.subplots_adjust(left=0.005, right=0.995, bottom=0.005, top=0.92, wspace=0.01)
    fig.savefig(path)
    plt.close(fig)


def bake(scene, transfer, order, samples) -> dict:
    scene.prt.transfer = transfer
    scene.prt.order = order
    scene.prt.samples = samples
    result = bpy.ops.prt.bake(scope="VISIBLE")
    if result != {"FINISHED"}:
        raise SystemExit(f"error: the {transfer} bake did not finish ({result})")
    bpy.context.view_layer.update()
    return json.loads(scene.prt.last_bake)


def texture_pictures(args, raw, out, figures) -> None:
    """``texture_target.png``: the demo on a 4-vertex floor at order 8, per vertex, per texel,
    and Cycles (the same scene as ``make demo``)."""
    import prt_addon

    spec = scenes.demo_scene(floor_cuts=1)
    prt_addon.register()
    try:
        scene = bpy.context.scene
        eevee = scenes.eevee_engine()
        floor = bpy.data.objects["Floor"]
        scene.prt.texture_size = args.texture_size
        renders = figures["renders"]
        for target in ("VERTEX", "TEXTURE"):
            floor.prt.target = target
            log(f"4-vertex floor, {target} target, Shadowed order 8")
            figures[f"floor_{target.lower()}_bake"] = bake(scene, "SHADOWED", 8, args.samples)
            scene.prt.preview = True
            renders[f"floor_{target.lower()}"] = scenes.render(
                scene, eevee, os.path.join(raw, f"floor_{target.lower()}.png"), args.resolution, 0)
            scene.prt.preview = False
        renders["floor_cycles"] = scenes.render(scene, "CYCLES", os.path.join(raw, "floor_cycles.png"),
                                                args.resolution, args.cycles_samples)
        figures["floor_light"] = spec.light
    finally:
        prt_addon.unregister()
    side_by_side(os.path.join(raw, "floor_vertex.png"), os.path.join(raw, "floor_texture.png"),
                 ["Color Attributes: 4 floor vertices, order 8",
                  f"Image Textures: {args.texture_size}² texels, order 8",
                  f"Cycles path tracing ({args.cycles_samples} samples)"],
                 os.path.join(out, "texture_target.png"), os.path.join(raw, "floor_cycles.png"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "images"))
    p.add_argument("--order", type=int, default=4)
    p.add_argument("--samples", type=int, default=256)
    p.add_argument("--resolution", type=int, default=480, help="render width in pixels")
    p.add_argument("--bounces", type=int, default=2, help="bounces of the Interreflected bake")
    p.add_argument("--cycles-samples", type=int, default=64)
    p.add_argument("--texture-size", type=int, default=512, help="the 4-vertex floor's image (texture_target.png)")
    args = p.parse_args(argv)
    out = os.path.abspath(args.out)
    raw = os.path.join(ROOT, "build", "readme_renders")  # single renders; only the pairs are kept
    os.makedirs(raw, exist_ok=True)
    os.makedirs(out, exist_ok=True)
    t_start = time.perf_counter()

    spec = scenes.demo_scene()
    import prt_addon

    prt_addon.register()
    figures = {"order": args.order, "samples": args.samples, "resolution": args.resolution,
               "cycles_samples": args.cycles_samples, "renders": {}}
    try:
        scene = bpy.context.scene
        eevee = scenes.eevee_engine()
        light = bpy.data.objects[spec.light]

        from prt_addon.blender import warnings

        coarse = [w for w in warnings.collect(scene) if w.kind == "COARSE"]
        figures["coarse_fixed"] = [w.message for w in coarse]
        for w in coarse:  # what the panel's Subdivide button does
            log(f"panel warning: {w.message}")
            bpy.ops.prt.subdivide_for_bake(object_name=w.object_name, levels=w.levels)

        log("baking Unshadowed (Bake All Visible)")
        figures["unshadowed_bake"] = bake(scene, "UNSHADOWED", args.order, args.samples)
        scene.prt.preview = True
        log("rendering the Unshadowed preview with EEVEE (the first render compiles shaders)")
        figures["renders"]["unshadowed"] = scenes.render(scene, eevee, os.path.join(raw, "unshadowed.png"), args.resolution, 0)

        log(f"baking Shadowed, order {args.order}, {args.samples} samples")
        figures["shadowed_bake"] = bake(scene, "SHADOWED", args.order, args.samples)
        figures["renders"]["shadowed"] = scenes.render(scene, eevee, os.path.join(raw, "shadowed.png"), args.resolution, 0)

        start = light.location.copy()
        light.location = (-start.x - 0.6, start.y + 0.4, start.z - 0.6)
        figures["renders"]["moved"] = scenes.render(scene, eevee, os.path.join(raw, "moved.png"), args.resolution, 0)
        light.location = start

        log(f"baking Interreflected ({args.bounces} bounces) for the comparison with Cycles")
        scene.prt.bounces = args.bounces
        figures["interreflected_bake"] = bake(scene, "INTERREFLECTED", args.order, args.samples)
        figures["renders"]["interreflected"] = scenes.render(scene, eevee, os.path.join(raw, "interreflected.png"),
                                                      args.resolution, 0)

        log(f"rendering the real materials with Cycles ({args.cycles_samples} samples)")
        scene.prt.preview = False
        figures["renders"]["cycles"] = scenes.render(scene, "CYCLES", os.path.join(raw, "cycles.png"),
                                              args.resolution, args.cycles_samples)
        figures["warnings_after"] = [w.message for w in warnings.collect(scene)]
    finally:
        prt_addon.unregister()

    shadowed = f"PRT, Shadowed (order {args.order}, {args.samples} rays per vertex)"
    side_by_side(os.path.join(raw, "unshadowed.png"), os.path.join(raw, "shadowed.png"),
                 ["Unshadowed: no shadows", shadowed], os.path.join(out, "before_after.png"))
    side_by_side(os.path.join(raw, "shadowed.png"), os.path.join(raw, "moved.png"),
                 ["Light where it was baked", "Light moved: no re-bake"], os.path.join(out, "light_moved.png"))
    side_by_side(os.path.join(raw, "interreflected.png"), os.path.join(raw, "cycles.png"),
                 [f"PRT in EEVEE (interreflected, order {args.order})",
                  f"Cycles path tracing ({args.cycles_samples} samples)"],
                 os.path.join(out, "prt_vs_cycles.png"))
    texture_pictures(args, raw, out, figures)
    figures["total_seconds"] = time.perf_counter() - t_start
    with open(os.path.join(out, "figures.json"), "w", encoding="utf-8") as fh:
        json.dump(figures, fh, indent=2)
    log(f"done in {figures['total_seconds']:.0f} s: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
