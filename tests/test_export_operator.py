"""File › Export › PRT glTF 2.0 (.glb): the operator that exports the PRT transfer on every release
(Blender 4.2's glTF exporter cannot carry it through its extension hooks, ``compat.gltf_export_hooks``)."""

import bpy
import pytest

from test_export import _lit_scene, read_glb


def test_the_export_operator_writes_the_prt_file_and_reports(addon, tmp_path):
    _lit_scene(addon, shells=1)
    out = tmp_path / "scene"  # the operator adds the extension, as Blender's exporters do
    assert bpy.ops.prt.export_glb(filepath=str(out)) == {"FINISHED"}
    doc, binary = read_glb(tmp_path / "scene.glb")
    assert doc["extras"]["prt"]["format_version"] == 1 and binary
    names = {node.get("name") for node in doc["nodes"]}
    assert {"Floor", "Ball", "Cube", "Lamp"} <= names
    meshes = {mesh["name"]: mesh for mesh in doc["meshes"]}
    assert all(any(k.startswith("_PRT_T") for k in p["attributes"]) for m in meshes.values()
               for p in m["primitives"])


def test_the_export_operator_refuses_with_one_sentence_and_writes_nothing(addon, tmp_path):
    import scenes

    scenes.add_grid(addon, "Unbaked", 2.0, 2)  # nothing baked in the scene
    with pytest.raises(RuntimeError, match=r"^Error: .*\.\n?$") as info:
        bpy.ops.prt.export_glb(filepath=str(tmp_path / "none.glb"))
    assert "\n" not in str(info.value).strip()
    assert not list(tmp_path.iterdir())


def test_the_export_menu_has_the_operator(addon):
    from prt_addon.blender import operators

    assert operators._export_menu in bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()
