"""Baking through a Subdivision Surface against baking the applied mesh (issue 16, item 2).

Suzanne of ``scenes.suzanne_scene`` (a floor, a Point light) gets a Subdivision Surface of
``--levels``. Two SHADOWED bakes with the same settings and the same occluders (the floor and the
subdivided Suzanne):

* **through**: the add-on's bake of Suzanne with its modifier on — transfer at its base vertices
  placed on the limit surface, stored on the base mesh; the modifier interpolates it to the
  evaluated vertices (read back from the evaluated mesh's attributes);
* **applied**: a copy of Suzanne with the modifier applied, baked at every evaluated vertex;
* **cage** (what an artist got before, turning the modifier off to bake): the base mesh baked
  as it is, at its own vertices and normals, then shown through the modifier.

Each is shaded at the evaluated vertices with the Point light (LOCAL, ``core.shading.shade``,
albedo 1). Printed (and written to ``--json``): the relative RMS ``‖a − b‖ / ‖b‖`` of through
against applied over all evaluated vertices and over the base vertices alone (the same points,
normals and rows: zero unless the base vertices are not the evaluated mesh's first ones), the
same for cage, the noise floor (applied against applied with another seed), the vertex counts and
the bake times.

    python scripts/study_subdivision_bake.py --levels 2 --order 4 --samples 512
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

import scenes  # noqa: E402
from prt_addon.blender import bake, layout, scene_data, scene_lights  # noqa: E402
from prt_addon.core import shading  # noqa: E402


def _evaluated_transfer(ob, depsgraph, meta) -> np.ndarray:
    """(V_eval, n²) the stored transfer as the modifier interpolates it to the evaluated vertices."""
    mesh = ob.evaluated_get(depsgraph).data
    names = [str(n) for n in meta["attributes"]]
    packed = np.empty((len(names), len(mesh.vertices), 4), dtype=np.float32)
    for slot, name in enumerate(names):
        mesh.attributes[name].data.foreach_get("color", packed[slot].ravel())
    return layout.unpack(packed, int(meta["order"]), int(meta["channels"]))


def _rel_rms(a, b) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def measure(levels=2, order=4, samples=512, seed=0) -> dict:
    """The figures of the module docstring, in a fresh file (registers the add-on if needed)."""
    import prt_addon

    scenes.suzanne_scene()
    scene = bpy.context.scene
    registered = getattr(scene, "prt", None) is not None
    if not registered:
        prt_addon.register()
    try:
        return _measure(scene, levels, order, samples, seed)
    finally:
        if not registered:
            prt_addon.unregister()


def _measure(scene, levels, order, samples, seed) -> dict:
    monkey = bpy.data.objects["Suzanne"]
    modifier = monkey.modifiers.new("Subdivision", "SUBSURF")
    modifier.levels = modifier.render_levels = levels
    applied = monkey.copy()
    applied.data = monkey.data.copy()
    applied.name = "Suzanne.applied"
    scene.collection.objects.link(applied)
    with bpy.context.temp_override(object=applied, active_object=applied):
        bpy.ops.object.modifier_apply(modifier=modifier.name)
    settings = {"order": order, "samples": samples, "transfer": "SHADOWED", "bounces": 0, "seed": seed, "shells": 1}

    def baked(ob, other, **changes):
        other.hide_set(True)  # the other copy neither occludes nor is baked
        ob.hide_set(False)
        report = bake.bake_objects(scene, [ob], settings={**settings, **changes})
        other.hide_set(False)
        return report

    modifier.show_viewport = False
    baked(monkey, applied)
    modifier.show_viewport = True
    depsgraph = bake.depsgraph_of(scene)
    t_cage = _evaluated_transfer(monkey, depsgraph, layout.read_meta(monkey.data))
    through = baked(monkey, applied)
    depsgraph = bake.depsgraph_of(scene)
    evaluated = monkey.evaluated_get(depsgraph).data
    t_through = _evaluated_transfer(monkey, depsgraph, layout.read_meta(monkey.data))
    matrix = np.array(monkey.matrix_world, dtype=np.float64)
    positions = scene_data.mesh_positions(evaluated).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    if not np.allclose(scene_data.mesh_positions(applied.data), scene_data.mesh_positions(evaluated), atol=1e-6):
        raise RuntimeError("the applied copy's vertices are not the evaluated mesh's, in order")
    reference = baked(applied, monkey)
    t_applied, _ = layout.read_transfer(applied.data)
    baked(applied, monkey, seed=seed + 1)
    t_other_seed, _ = layout.read_transfer(applied.data)
    spheres = scene_lights.collect(scene, order).spheres

    def shaded(transfer):
        return shading.shade(transfer.astype(np.float64), 1.0, positions=positions, spheres=spheres)

    e_through, e_applied, e_seed = shaded(t_through), shaded(t_applied), shaded(t_other_seed)
    base = len(monkey.data.vertices)
    return {
        "levels": levels, "order": order, "samples": samples, "seed": seed,
        "base_vertices": base, "evaluated_vertices": len(evaluated.vertices),
        "rel_rms": _rel_rms(e_through, e_applied),
        "rel_rms_base_vertices": _rel_rms(e_through[:base], e_applied[:base]),
        "cage_rel_rms": _rel_rms(shaded(t_cage), e_applied),
        "noise_floor": _rel_rms(e_seed, e_applied),
        "through_seconds": through.seconds, "applied_seconds": reference.seconds,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--levels", type=int, default=2)
    p.add_argument("--order", type=int, default=4)
    p.add_argument("--samples", type=int, default=512)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    figures = measure(args.levels, args.order, args.samples, args.seed)
    print(f"Suzanne, Subdivision Surface level {figures['levels']} ({figures['base_vertices']} → "
          f"{figures['evaluated_vertices']} vertices), order {figures['order']}, {figures['samples']} spp, Point light")
    print(f"  through the modifier against the applied mesh: {100 * figures['rel_rms']:.2f} % relative RMS "
          f"({100 * figures['rel_rms_base_vertices']:.2f} % at the base vertices)")
    print(f"  the cage baked with the modifier off, shown through it: {100 * figures['cage_rel_rms']:.2f} %")
    print(f"  noise floor (applied, another seed): {100 * figures['noise_floor']:.2f} %")
    print(f"  bake time: {figures['through_seconds']:.2f} s through, {figures['applied_seconds']:.2f} s applied")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(figures, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
