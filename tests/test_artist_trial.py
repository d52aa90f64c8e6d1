"""Regressions found by trying the add-on on artists' scenes (scripts/trial_scenes.py, the issue
of the trial): each test failed before its fix."""

import bpy
import numpy as np
import pytest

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


def test_a_lamp_inside_a_wall_is_named_even_with_shells(addon):
    """A Point light pushed into a 0.3 m thick wall: Cycles lights nothing outside the wall,
    while the shells (which count an occluder this near the light only in part) let about half of
    it through (measured: floor mean 1.2 against Cycles' 0). With shells the enclosure warning
    was silenced for Point lights, so nothing said so; a lamp in the middle of a room is not
    named."""
    from prt_addon.blender import warnings

    scenes.shadow_scene(floor_cuts=8)
    scene = bpy.context.scene
    assert scene.prt.shells > 1 and scene.prt.light_model == "LOCAL"  # the defaults
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(1.5, 0.0, 1.0))
    bpy.context.active_object.name = "Wall"
    bpy.context.active_object.scale = (0.3, 3.0, 2.0)
    light = scene.objects["Light"]
    light.data.shadow_soft_size = 0.05
    light.location = (1.5, 0.0, 1.0)
    bpy.context.view_layer.update()
    found = [w for w in warnings.collect(scene) if w.kind == "LIGHT_INSIDE"]
    assert [w.object_name for w in found] == ["Light"]
    assert "inside 'Wall'" in found[0].message and "move the light out" in found[0].message
    light.data.shadow_soft_size = 0.5  # the sphere pokes out of both faces: not inside any more
    bpy.context.view_layer.update()
    assert "LIGHT_INSIDE" not in [w.kind for w in warnings.collect(scene)]
    light.data.shadow_soft_size = 0.05
    light.location = (-0.5, 0.0, 2.5)  # in the open, above the sphere
    bpy.context.view_layer.update()
    assert "LIGHT_INSIDE" not in [w.kind for w in warnings.collect(scene)]



def test_the_cli_inside_blender_on_an_unsaved_file_says_so():
    """``blender -b -P scripts/bake.py -- -o out`` with no file: it said only "no input .blend
    file given", which reads as a wrong command line when the artist meant the open scene."""
    import bake as cli

    options, opened = cli.split_invocation(["blender", "-b", "-P", "bake.py", "--", "-o", "out"],
                                           inside_blender=True, opened_file="")
    with pytest.raises(cli.CLIError) as info:
        cli.parse_bake_args(options, opened_file=opened, inside_blender=True)
    assert info.value.code == 2
    assert "no saved file open" in str(info.value) and "save the file first" in str(info.value)
    with pytest.raises(cli.CLIError, match="no input .blend file given"):  # the bpy module: unchanged
        cli.parse_bake_args(["-o", "out"])


def test_a_subdivided_object_on_the_texture_target_is_not_said_to_be_baked_at_its_base_vertices(addon):
    """Its texels lie on the subdivided surface (the evaluated mesh through its UV map); the
    report said it was baked "at its 266 base vertices … the modifier interpolates the bake",
    which holds for Color Attributes only."""
    scenes.shadow_scene(floor_cuts=4)
    scene = bpy.context.scene
    sphere = scene.objects["Sphere"]
    sphere.modifiers.new("Subdivision", "SUBSURF")
    settings = {"order": 2, "samples": 8, "transfer": "SHADOWED", "shells": 1, "texture_size": 64}
    notes = bake.bake_objects(scene, [sphere], settings=dict(settings, target="VERTEX")).notes
    assert any("base vertices" in n for n in notes)  # Color Attributes: true, and said
    notes = bake.bake_objects(scene, [sphere], settings=dict(settings, target="TEXTURE")).notes
    assert not any("base vertices" in n for n in notes), notes
    assert any("prt_uv" in n for n in notes)  # the bake itself is reported as before


def test_the_cli_estimates_a_texture_objects_texels_not_its_vertices(addon):
    """``--jobs`` plans from the rays each file will cast. A 4-vertex floor on the Image
    Textures target bakes up to Texture Size² texels: counted as 4 receivers, a folder whose
    bakes took 37 s was estimated at 1.5 s."""
    import bake as cli
    import prt_addon

    bpy.ops.mesh.primitive_plane_add(size=4.0)
    floor = bpy.context.active_object
    settings = {"target": "VERTEX", "texture_size": 256}
    assert cli.receiver_count(prt_addon, floor, settings) == 4
    assert cli.receiver_count(prt_addon, floor, dict(settings, target="TEXTURE")) == 256 ** 2
    floor.prt.target = "TEXTURE"  # the object's own target wins over the scene's
    assert cli.receiver_count(prt_addon, floor, settings) == 256 ** 2


def test_a_shadowed_bake_does_not_report_a_textured_materials_mean_albedo(addon):
    """A floor with an image texture, Shadowed bake: the report said "albedo is the mean of image
    'Tiles'", which reads as if the texture were flattened; only bounces use an albedo (the
    preview multiplies by the texture itself). Interreflected still says it."""
    from prt_addon.blender import compat

    scenes.shadow_scene(floor_cuts=4)
    scene = bpy.context.scene
    floor = scene.objects["Floor"]
    image = bpy.data.images.new("Tiles", 8, 8)
    material = floor.data.materials[0]
    tree = compat.node_tree(material)
    node = tree.nodes.new("ShaderNodeTexImage")
    node.image = image
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    tree.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    settings = {"order": 2, "samples": 8, "shells": 1}
    notes = bake.bake_objects(scene, [floor], settings=dict(settings, transfer="SHADOWED")).notes
    assert not any("Tiles" in n for n in notes), notes
    notes = bake.bake_objects(scene, [floor], settings=dict(settings, transfer="INTERREFLECTED")).notes
    assert any("albedo is the mean of image 'Tiles'" in n for n in notes), notes


def test_export_of_a_scene_with_a_texture_target_object(addon, tmp_path):
    """The export and the texture target came in separately: a scene with one Image Textures
    object could not be exported at all ("… read it with blender.texture.read_transfer"). Now
    both objects go out with their PRT data: the vertex object as attributes, the texture object
    as its atlas (tests/test_export.py checks the atlas's values), alone as well as together."""
    from prt_addon.blender import export_gltf
    from prt_addon.core import gltf as core_gltf

    scenes.shadow_scene(floor_cuts=4)
    scene = bpy.context.scene
    floor, sphere = scene.objects["Floor"], scene.objects["Sphere"]
    settings = {"order": 2, "samples": 8, "transfer": "SHADOWED", "shells": 1, "texture_size": 64}
    bake.bake_objects(scene, [sphere], settings=settings)
    floor.prt.target = "TEXTURE"
    bake.bake_objects(scene, [floor], settings=settings)
    for name, names in (("mixed.glb", None), ("floor.glb", ["Floor"])):
        report = export_gltf.export_glb(scene, str(tmp_path / name), names=names)
        assert sorted(report.objects) == (["Floor", "Sphere"] if names is None else ["Floor"])
        with open(tmp_path / name, "rb") as fh:
            doc, _binary = core_gltf.read_glb(fh.read())
        meshes = {doc["meshes"][n["mesh"]]["name"]: doc["meshes"][n["mesh"]] for n in doc["nodes"] if "mesh" in n}
        by_node = {n["name"]: doc["meshes"][n["mesh"]]["name"] for n in doc["nodes"] if "mesh" in n}
        floor_mesh = meshes[by_node["Floor"]]
        assert floor_mesh["extras"]["prt"]["target"] == "TEXTURE" and "atlas" in floor_mesh["extras"]["prt"]
        if names is None:
            assert "_PRT_T0" in meshes[by_node["Sphere"]]["primitives"][0]["attributes"]


def test_an_area_light_in_a_room_is_shaded_with_the_shells_and_not_warned(addon):
    """The trial interior's Area panel under the ceiling lit nothing (98 % off Cycles) while Area
    lights took no distance shells; now they do, so with the default shells the panel in a room
    is no longer named, like the Point light beside it. Without shells the advice to bake with
    shells holds for it too."""
    from prt_addon.blender import warnings

    scenes.shadow_scene(floor_cuts=4)
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_cube_add(size=8.0, location=(0.0, 0.0, 3.9))
    room = bpy.context.active_object
    room.data.flip_normals()  # a room: its faces look inwards
    bpy.ops.object.light_add(type="AREA", location=(0.0, 0.0, 3.0))
    panel = bpy.context.active_object
    bpy.context.view_layer.update()
    found = {w.object_name: w.message for w in warnings.collect(scene) if w.kind == "LIGHT_INSIDE"}
    assert panel.name not in found and "Light" not in found  # both shaded with the shells
    scene.prt.shells = 1  # without shells, the old advice (shells) is the right one for every type
    warnings.invalidate()
    found = {w.object_name: w.message for w in warnings.collect(scene) if w.kind == "LIGHT_INSIDE"}
    assert "2 or more Shells" in found[panel.name] and "Point, Spot or Area light" in found[panel.name]
