"""Rendered Worlds (``prt_addon.blender.world_render``): cost per order and error against a direct
numerical projection of the same World.

* **Cost**: for each order, the wall time of one World render through the child process (what a
  World change costs before the preview shows it), the same render in this process (what a
  blocking main-thread render would cost), the main-thread steps of the non-blocking path
  (starting the child: the World's .blend copy and the spawn; collecting its result) and the
  projection ``equirect_sh`` (done in the child, timed here).
* **Error**, two Worlds:
  - the linear gradient World (``scenes.gradient_world``), whose SH are known in closed form;
  - a Sky Texture (sun disc off, elevation 35°), against the projection of a 1024 × 512 render at
    64 samples (a direct numerical projection of the node's output at 8–16× the resolution).
  Reported as the largest coefficient error over the largest coefficient, and as the relative RMS
  of the unshadowed irradiance ``Σ L_i T_i`` over 512 normals spread over the sphere (what a
  shading point sees).

    python scripts/study_world_render.py --orders 2,4,6,8,12 --json /tmp/world_render.json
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
from prt_addon.blender import world_render  # noqa: E402
from prt_addon.core import lights, sh  # noqa: E402
from prt_addon.core.sampling import fibonacci_sphere  # noqa: E402

NORMALS = fibonacci_sphere(512)
REFERENCE_HEIGHT = 512
REFERENCE_SAMPLES = 64


def errors(coeffs, ref, order):
    """(max coefficient error / max coefficient, relative RMS of the unshadowed irradiance)."""
    t = sh.clamped_cosine_coeffs(NORMALS, order)
    e, e_ref = t @ coeffs, t @ ref
    return (float(np.abs(coeffs - ref).max() / np.abs(ref).max()),
            float(np.sqrt(np.mean((e - e_ref) ** 2)) / np.sqrt(np.mean(e_ref ** 2))))


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--orders", default="2,4,6,8,12")
    parser.add_argument("--elevation", type=float, default=35.0, help="the Sky's sun elevation [degrees]")
    parser.add_argument("--json", default="")
    args = parser.parse_args(argv)
    orders = [int(o) for o in args.orders.split(",")]
    scene = scenes.reset()
    sky = scenes.sky_world(scene, elevation=math.radians(args.elevation))
    sky.name = "Sky"
    scene.world = None  # the builders edit scene.world: the gradient gets a World of its own
    gradient = scenes.gradient_world(scene)
    gradient.name = "Gradient"
    reference_image, ref_seconds = timed(lambda: world_render.render_equirect(sky, REFERENCE_HEIGHT, REFERENCE_SAMPLES))
    rows = []
    for order in orders:
        height = world_render.image_height(order)
        row = {"order": order, "height": height, "width": 2 * height, "samples": world_render.SAMPLES}
        world_render.forget()
        (image, coeffs), row["child_s"] = timed(lambda: world_render.world_projection(sky, order, [], blocking=True))
        row["collect_ms"] = world_render.stats["last_collect_ms"]
        _, seconds = timed(lambda: lights.equirect_sh(image, order))
        row["project_ms"] = 1000.0 * seconds  # done in the child; what it would cost the main thread
        _, row["in_process_s"] = timed(lambda: world_render.render_equirect(sky, height))
        world_render.forget()
        world_render.world_projection(sky, order, [], blocking=False)  # the UI's path: start, return
        row["start_ms"] = world_render.stats["last_start_ms"]
        world_render.cancel()
        row["sky_coeff"], row["sky_irradiance"] = errors(coeffs, lights.equirect_sh(reference_image, order), order)
        world_render.forget()
        grad = world_render.world_projection(gradient, order, [], blocking=True)[1]
        row["gradient_coeff"], row["gradient_irradiance"] = errors(grad, scenes.gradient_world_sh(order), order)
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"\nreference: {2 * REFERENCE_HEIGHT} x {REFERENCE_HEIGHT} px, {REFERENCE_SAMPLES} samples, "
          f"{ref_seconds:.1f} s in process; Blender {bpy.app.version_string}\n")
    print("| order | image | child process (s) | in process (s) | main thread: start / collect (ms) | projection (ms, in the child) "
          "| Sky: coefficients / irradiance | gradient: coefficients / irradiance |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['order']} | {r['width']} × {r['height']} | {r['child_s']:.2f} | {r['in_process_s']:.2f} "
              f"| {r['start_ms']:.1f} / {r['collect_ms']:.1f} | {r['project_ms']:.1f} "
              f"| {r['sky_coeff']:.1e} / {r['sky_irradiance']:.1e} "
              f"| {r['gradient_coeff']:.1e} / {r['gradient_irradiance']:.1e} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"blender": bpy.app.version_string, "reference": [2 * REFERENCE_HEIGHT, REFERENCE_HEIGHT,
                       REFERENCE_SAMPLES], "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)
