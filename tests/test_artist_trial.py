"""Regressions found by trying the add-on on artists' scenes (scripts/trial_scenes.py, the issue
of the trial): each test failed before its fix."""

import bpy
import numpy as np

import scenes
from prt_addon.blender import bake


def _sphere_transfer(scene):
    prepared = bake.prepare_bake(scene, [scene.objects["Sphere"]],
                                 settings={"order": 3, "samples": 32, "transfer": "SHADOWED", "shells": 1})
    return prepared, bake.compute_bake(prepared).parts[0].transfer


def test_an_object_in_edit_mode_still_casts_its_shadow(addon):
    """A file saved in Edit Mode, baked by the CLI: the object in Edit Mode is skipped as a
    receiver, but it is in the scene and must shadow the others. Its evaluated mesh is an edit
    mesh wrapper that reads as 0 vertices through ``.data``, so it used to be left out of the
    occluders silently (the sphere above the floor was baked unshadowed: 0 rays)."""
    scene = addon
    scenes.shadow_scene(floor_cuts=8)
    scene = bpy.context.scene
    _, reference = _sphere_transfer(scene)
    scenes.select_only([scene.objects["Floor"]])
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        prepared, transfer = _sphere_transfer(scene)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    assert "Floor" in prepared.arrays.occluders
    # Same geometry, same rays, same seed: the bake equals the one with the floor in Object
    # Mode to float32 round-off (the positions come through another read of the same mesh).
    np.testing.assert_allclose(transfer, reference, atol=1e-6)
