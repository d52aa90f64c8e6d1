"""Render the README's picture of a light inside a room: PRT in EEVEE next to Cycles.

    .venv/bin/python scripts/render_local_lights.py [--out docs/images] [--resolution 480]

Builds the open box of ``scripts/scenes.open_box_scene`` (a floor and three walls, a Point light
inside, below the rim), bakes it the way the panel's button does (``bpy.ops.prt.bake``,
Interreflected, order 3 so that the transfer, its 3 distance shells and the bounce attribute fit
EEVEE's 14 attributes), moves the light to a second place with no re-bake, and renders:

* the classic bake (1 shell: visibility to infinity) in EEVEE, the light moved;
* the bake with 3 distance shells and near-light bounces in EEVEE, the light moved;
* Cycles path tracing of the real materials, the light moved (direct and indirect light).

into ``local_lights_eevee_vs_cycles.png``, and the times into ``local_lights_figures.json``.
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

MOVED = (-0.9, 1.0, 0.7)  # the light's second place, inside the box


def panels(paths, titles, out):
    """PNGs side by side with a caption over each (matplotlib, 150 dpi)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    images = [plt.imread(p) for p in paths]
    height, width = images[0].shape[:2]
    fig, axes = plt.subplots(1, len(images), figsize=(len(images) * width / 150, height / 150 + 0.35), dpi=150)
    for ax, image, title in zip(axes, images, titles):
        ax.imshow(image)
        ax.set_title(title, fontsize=7)
        ax.axis("off")
    fig.subplots_adjust(left=0.005, right=0.995, bottom=0.005, top=0.9, wspace=0.01)
    fig.savefig(out)
    plt.close(fig)


def bake(scene, shells, args) -> dict:
    scene.prt.transfer, scene.prt.order, scene.prt.samples = "INTERREFLECTED", args.order, args.samples
    scene.prt.bounces, scene.prt.shells = args.bounces, shells
    if bpy.ops.prt.bake(scope="VISIBLE") != {"FINISHED"}:
        raise SystemExit("error: the bake did not finish")
    bpy.context.view_layer.update()
    return json.loads(scene.prt.last_bake)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "images"))
    p.add_argument("--order", type=int, default=3)
    p.add_argument("--samples", type=int, default=256)
    p.add_argument("--bounces", type=int, default=4)
    p.add_argument("--resolution", type=int, default=480)
    p.add_argument("--cycles-samples", type=int, default=128)
    p.add_argument("--exposure", type=float, default=-2.5, help="view exposure (a 300 W lamp in a 4 m box)")
    args = p.parse_args(argv)
    out = os.path.abspath(args.out)
    raw = os.path.join(ROOT, "build", "readme_renders")
    os.makedirs(raw, exist_ok=True)
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    spec = scenes.open_box_scene(floor_cuts=40, wall_cuts=(40, 20))
    import prt_addon

    prt_addon.register()
    figures = {"order": args.order, "samples": args.samples, "bounces": args.bounces, "renders": {}}
    try:
        scene = bpy.context.scene
        scene.view_settings.exposure = args.exposure  # the same for every render
        eevee = scenes.eevee_engine()
        light = bpy.data.objects[spec.light]
        baked_at = tuple(light.location)
        for shells, name in ((1, "classic"), (3, "shells")):
            light.location = baked_at
            figures[f"{name}_bake"] = bake(scene, shells, args)
            scene.prt.preview = True
            light.location = MOVED  # moved after the bake: no re-bake
            bpy.context.view_layer.update()
            figures["renders"][name] = scenes.render(scene, eevee, os.path.join(raw, f"box_{name}.png"),
                                                     args.resolution, 0)
            scene.prt.preview = False
        figures["renders"]["cycles"] = scenes.render(scene, "CYCLES", os.path.join(raw, "box_cycles.png"),
                                                     args.resolution, args.cycles_samples)
    finally:
        prt_addon.unregister()
    panels([os.path.join(raw, f"box_{n}.png") for n in ("classic", "shells", "cycles")],
           ["PRT in EEVEE, classic (visibility to infinity)",
            f"PRT in EEVEE, 3 distance shells + near-light bounces (order {args.order})",
            f"Cycles path tracing ({args.cycles_samples} samples)"],
           os.path.join(out, "local_lights_eevee_vs_cycles.png"))
    figures["total_seconds"] = time.perf_counter() - t0
    with open(os.path.join(out, "local_lights_figures.json"), "w", encoding="utf-8") as fh:
        json.dump(figures, fh, indent=2)
    print(f"render_local_lights: done in {figures['total_seconds']:.0f} s: {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
