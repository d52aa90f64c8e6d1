"""What gathering bounces from vertices costs the Image Textures target (issue 13).

An Interreflected texel gathers its bounces from the transfer of the *vertices* of the triangles
its rays hit (``core.transfer``: the bake also bakes every triangle vertex). A coarse occluder
therefore bounces coarse light. Here the floor of the agreement test (a 4-vertex 4 m plane, baked
to a ``--size``² texture) sits under a red unit cube lit by a Point light; the cube is the same
shape at every ``--levels`` of simple subdivision (flat faces), only its vertex count changes. Per
level the floor's shading (LOCAL, ``core.shading`` of its texels) is compared with a Cycles
DIFFUSE image bake with direct and indirect light (``--cycles-samples``), and with the finest
level (the vertex-gather error alone, without the band limit), beside the finest level baked with
another seed (the noise floor of that comparison).

    python scripts/study_texture_bounce.py --levels 0 2 4 --order 6 --samples 256 --size 64
"""

from __future__ import annotations

import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
for _p in (HERE, os.path.dirname(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import prt_addon  # noqa: E402
import scenes  # noqa: E402
from prt_addon.blender import bake as prt_bake  # noqa: E402
from prt_addon.blender import cpu_preview, texture  # noqa: E402
from prt_addon.core import shading  # noqa: E402
from tests.test_cycles_agreement import diffuse  # noqa: E402
from tests.test_preview import point  # noqa: E402
from tests.test_texture_target import plane_and_cube, texel_centres  # noqa: E402


def rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


def run(levels, order, samples, size, cycles_samples):
    rows, shaded = [], {}
    truth = None
    finest = max(levels)
    for level, seed in [(level, 0) for level in levels] + [(finest, 1)]:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        prt_addon.register()
        scene = bpy.context.scene
        plane = plane_and_cube(scene, cube=False)
        bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, 0.75))
        cube = bpy.context.active_object
        diffuse(cube, (0.9, 0.1, 0.1))
        if level:
            modifier = cube.modifiers.new("subdivide", "SUBSURF")
            modifier.subdivision_type, modifier.levels = "SIMPLE", level
            bpy.ops.object.modifier_apply(modifier=modifier.name)
        point(bpy, (0.6, 0.4, 2.5), radius=0.3, power=500.0)
        if truth is None:
            scenes.diffuse_bake_settings(scene, samples=cycles_samples, indirect=True)
            truth, _covered = scenes.cycles_image_bake(plane, "DIFFUSE", size, samples=cycles_samples)
        report = prt_bake.bake_objects(scene, [plane], settings={
            "order": order, "samples": samples, "transfer": "INTERREFLECTED", "bounces": 3, "shells": 1,
            "target": "TEXTURE", "texture_size": size, "uv_map": "", "seed": seed})
        values, _ = texture.read_transfer(plane.data)
        spheres, distant, window, _m = cpu_preview._inputs(scene, plane, cpu_preview.lights_at({}, scene, order), None)
        shaded[level, seed] = shading.shade(values, 1.0, positions=texel_centres(size), spheres=spheres, distant=distant,
                                      window=window)
        rows.append({"level": level, "seed": seed, "cube_vertices": len(cube.data.vertices), "rays": report.rays,
                     "vs_cycles": rel_rms(shaded[level, seed], truth)})
        prt_addon.unregister()
    for row in rows:  # the seed-1 row against the seed-0 one is the noise floor of this comparison
        row["vs_finest"] = rel_rms(shaded[row["level"], row["seed"]], shaded[finest, 0])
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--levels", type=int, nargs="+", default=[0, 2, 4])
    p.add_argument("--order", type=int, default=6)
    p.add_argument("--samples", type=int, default=256)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--cycles-samples", type=int, default=512)
    p.add_argument("--json", metavar="OUT.json")
    args = p.parse_args(argv)
    rows = run(args.levels, args.order, args.samples, args.size, args.cycles_samples)
    print("| cube subdivision | seed | cube vertices | vs Cycles (direct + indirect) | vs the finest cube (seed 0) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['level']} | {r['seed']} | {r['cube_vertices']} | {100 * r['vs_cycles']:.1f} % | "
              f"{100 * r['vs_finest']:.2f} % |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
