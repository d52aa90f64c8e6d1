"""Pieces working together: re-baking under a live preview, settings that drive the preview."""

import bpy
import numpy as np

from prt_addon.blender import bake, cpu_preview, layout, preview
from prt_addon.blender import compat  # Blender 4.2–5.x differences


def _red_corner(scene):
    """A red floor and a white wall: an interreflected bake is coloured by the floor's albedo."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=6, y_subdivisions=6, size=2.0)
    floor = bpy.context.active_object
    bpy.ops.mesh.primitive_plane_add(size=2.0, location=(0.0, 1.0, 1.0), rotation=(1.5708, 0, 0))
    wall = bpy.context.active_object
    for ob, rgb in ((floor, (0.9, 0.1, 0.1)), (wall, (0.8, 0.8, 0.8))):
        mat = compat.new_material(f"mat_{ob.name}")
        mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*rgb, 1.0)
        ob.data.materials.append(mat)
    bpy.ops.object.light_add(type="POINT", location=(0.0, -1.0, 2.0))
    scene.prt.order = 3
    scene.prt.samples = 32
    scene.prt.transfer = "INTERREFLECTED"
    scene.prt.bounces = 1
    return floor, wall


def test_rebake_with_the_preview_on_reads_the_users_materials(addon):
    scene = addon
    floor, wall = _red_corner(scene)
    bake.bake_objects(scene, [floor, wall])
    first, _ = layout.read_transfer(wall.data)
    assert first.ndim == 3  # coloured: the floor is red

    scene.prt.preview = True
    assert preview.MATERIAL_KEY in floor.material_slots[0].material.keys()  # a preview copy
    bake.bake_objects(scene, [floor, wall])
    again, _ = layout.read_transfer(wall.data)
    # Same seed, same scene, same albedo: bit-identical. Reading the preview copy's emission
    # instead would fall back to its grey viewport colour and lose the red bounce.
    np.testing.assert_array_equal(again, first)
    assert "viewport display colour" not in scene.prt.last_bake


def test_light_model_window_and_cpu_preview_settings_update_the_preview(addon):
    scene = addon
    floor, wall = _red_corner(scene)
    scene.prt.transfer = "SHADOWED"
    bake.bake_objects(scene, [floor, wall])
    scene.prt.preview = True

    def groups():
        return sorted(g.name for g in bpy.data.node_groups if g.name.startswith("PRT"))

    local = groups()
    scene.prt.light_model = "DISTANT"  # no depsgraph update follows a Python write
    assert groups() != local
    distant = groups()
    scene.prt.window = "HANNING"
    assert groups() != distant and any("hanning" in name.lower() for name in groups())
    scene.prt.cpu_preview = True
    assert cpu_preview.CPU_ATTRIBUTE in floor.data.attributes
    scene.prt.cpu_preview = False
    assert cpu_preview.CPU_ATTRIBUTE not in floor.data.attributes
