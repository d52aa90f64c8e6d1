"""Attribute layout v1: packing order, replace-not-duplicate, save/reload bit-exactness, versions."""

import bpy
import numpy as np
import pytest

from prt_addon.blender import layout


def _cube():
    bpy.ops.mesh.primitive_cube_add()
    return bpy.context.object


def _random_transfer(count, order, channels=1, seed=0):
    rng = np.random.default_rng(seed)
    shape = (count, order * order) if channels == 1 else (count, 3, order * order)
    # Spread over many binades and both signs so a lossy path (sRGB, half floats) would show.
    return rng.normal(size=shape) * 10.0 ** rng.integers(-30, 6, size=shape)


def _prt_attributes(mesh):
    return sorted(a.name for a in mesh.attributes if a.name.startswith("prt_"))


def test_packing_order_is_four_coefficients_per_attribute_in_rgba(empty_scene):
    mesh = _cube().data
    order = 3  # 9 coefficients → prt_t0, prt_t1, prt_t2 (last holds one value and 3 zeros)
    t = np.tile(np.arange(9, dtype=np.float64), (8, 1)) + 100.0 * np.arange(8)[:, None]
    names = layout.write_transfer(mesh, t, {"order": order, "domain": "POINT"})
    assert names == ["prt_t0", "prt_t1", "prt_t2"]
    for k, name in enumerate(names):
        attribute = mesh.attributes[name]
        assert (attribute.data_type, attribute.domain) == ("FLOAT_COLOR", "POINT")
        values = np.empty(32, dtype=np.float32)
        attribute.data.foreach_get("color", values)
        values = values.reshape(8, 4)
        for j in range(4):
            i = 4 * k + j
            expected = t[:, i] if i < 9 else np.zeros(8)
            assert np.array_equal(values[:, j], expected.astype(np.float32)), (name, j)


def test_three_channel_names_are_channel_major(empty_scene):
    assert layout.attribute_names(2, 3) == ["prt_tr0", "prt_tg0", "prt_tb0"]
    assert layout.attribute_names(3, 3) == [
        "prt_tr0", "prt_tr1", "prt_tr2", "prt_tg0", "prt_tg1", "prt_tg2", "prt_tb0", "prt_tb1", "prt_tb2"]
    mesh = _cube().data
    t = _random_transfer(8, 3, channels=3)
    layout.write_transfer(mesh, t, {"order": 3, "domain": "POINT"})
    values = np.empty(32, dtype=np.float32)
    mesh.attributes["prt_tg1"].data.foreach_get("color", values)  # green channel, coeffs 4..7
    assert np.array_equal(values.reshape(8, 4), t[:, 1, 4:8].astype(np.float32))


@pytest.mark.parametrize("domain,channels", [("POINT", 1), ("CORNER", 3)])
def test_save_reload_round_trip_is_bit_exact(empty_scene, tmp_path, domain, channels):
    ob = _cube()
    count = 8 if domain == "POINT" else 24
    t = _random_transfer(count, 4, channels, seed=channels)
    meta = {"order": 4, "domain": domain, "samples": 64, "transfer": "SHADOWED", "bounces": 0,
            "seed": 7, "matrix_hash": "abc", "mesh_hash": "def", "occluder_hash": "0123"}
    layout.write_transfer(ob.data, t, meta)
    path = str(tmp_path / "roundtrip.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    back, meta_back = layout.read_transfer(bpy.data.objects["Cube"].data)
    expected = t.astype(np.float32)
    assert back.dtype == np.float32 and back.shape == expected.shape
    assert np.array_equal(back.view(np.uint32), expected.view(np.uint32))  # bit for bit
    for key, value in meta.items():
        assert meta_back[key] == value
    assert meta_back["layout_version"] == 1  # no distance shells: exactly version 1
    assert meta_back["channels"] == channels and meta_back["count"] == count


def test_rewrite_replaces_and_never_duplicates(empty_scene):
    mesh = _cube().data
    layout.write_transfer(mesh, _random_transfer(8, 4, 3), {"order": 4, "domain": "POINT"})
    assert len(_prt_attributes(mesh)) == 12
    layout.write_transfer(mesh, _random_transfer(8, 4, 3, seed=1), {"order": 4, "domain": "POINT"})
    assert len(_prt_attributes(mesh)) == 12
    t = _random_transfer(24, 2)
    layout.write_transfer(mesh, t, {"order": 2, "domain": "CORNER"})
    assert _prt_attributes(mesh) == ["prt_t0"]
    assert mesh.attributes["prt_t0"].domain == "CORNER"
    back, meta = layout.read_transfer(mesh)
    assert np.array_equal(back, t.astype(np.float32)) and meta["attributes"] == ["prt_t0"]


def test_colour_attribute_selection_is_kept(empty_scene):
    mesh = _cube().data
    mesh.color_attributes.new("Col", "BYTE_COLOR", "CORNER")
    mesh.attributes.active_color_name = "Col"
    mesh.attributes.default_color_name = "Col"
    layout.write_transfer(mesh, _random_transfer(8, 3), {"order": 3, "domain": "POINT"})
    assert mesh.attributes.active_color_name == "Col"
    assert mesh.attributes.default_color_name == "Col"
    bare = bpy.data.meshes.new("bare")
    bare.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    layout.write_transfer(bare, _random_transfer(3, 2), {"order": 2, "domain": "POINT"})
    # A bake must not become what the viewport shows or Cycles bakes into as "the" colour.
    assert not bare.attributes.active_color_name.startswith("prt_")
    assert not bare.attributes.default_color_name.startswith("prt_")


def test_other_layout_version_is_refused_with_a_message(empty_scene):
    mesh = _cube().data
    layout.write_transfer(mesh, _random_transfer(8, 2), {"order": 2, "domain": "POINT"})
    mesh["prt"]["layout_version"] = 4  # 3 is the texture target now (issue 13)
    with pytest.raises(layout.LayoutError, match=r"Mesh 'Cube' was baked with attribute layout version 4"):
        layout.read_transfer(mesh)
    del mesh["prt"]["layout_version"]
    with pytest.raises(layout.LayoutError, match="version None"):
        layout.read_meta(mesh)


def test_bad_writes_change_nothing(empty_scene):
    mesh = _cube().data
    t = _random_transfer(8, 3)
    layout.write_transfer(mesh, t, {"order": 3, "domain": "POINT"})
    before = layout.snapshot(mesh)
    with pytest.raises(layout.LayoutError, match="does not fit order 3 on 8 point"):
        layout.write_transfer(mesh, _random_transfer(7, 3), {"order": 3, "domain": "POINT"})
    with pytest.raises(layout.LayoutError, match="does not fit order 2"):
        layout.write_transfer(mesh, t, {"order": 2, "domain": "POINT"})
    bad = t.copy()
    bad[3, 4] = np.nan
    with pytest.raises(layout.LayoutError, match="NaN or infinite"):
        layout.write_transfer(mesh, bad, {"order": 3, "domain": "POINT"})
    big = t.copy()
    big[0, 0] = 1e39  # finite in float64, infinite in float32
    with pytest.raises(layout.LayoutError, match="NaN or infinite"):
        layout.write_transfer(mesh, big, {"order": 3, "domain": "POINT"})
    after = layout.snapshot(mesh)
    assert before["meta"] == after["meta"]
    for (n0, d0, v0), (n1, d1, v1) in zip(before["attributes"], after["attributes"]):
        assert (n0, d0) == (n1, d1) and np.array_equal(v0.view(np.uint32), v1.view(np.uint32))


def test_foreign_attribute_with_a_layout_name_is_refused(empty_scene):
    mesh = _cube().data
    mesh.attributes.new("prt_t0", "FLOAT", "POINT")
    with pytest.raises(layout.LayoutError, match="own FLOAT attribute 'prt_t0'"):
        layout.write_transfer(mesh, _random_transfer(8, 2), {"order": 2, "domain": "POINT"})
    assert mesh.attributes["prt_t0"].data_type == "FLOAT" and not layout.has_transfer(mesh)


def test_clear_and_has_transfer(empty_scene):
    mesh = _cube().data
    assert not layout.has_transfer(mesh) and not layout.clear_transfer(mesh)
    layout.write_transfer(mesh, _random_transfer(8, 4), {"order": 4, "domain": "POINT"})
    assert layout.has_transfer(mesh)
    assert layout.clear_transfer(mesh)
    assert not layout.has_transfer(mesh) and _prt_attributes(mesh) == []
    with pytest.raises(layout.LayoutError, match="Mesh 'Cube' has no PRT bake"):
        layout.read_transfer(mesh)


def test_altered_attributes_are_detected(empty_scene):
    mesh = _cube().data
    layout.write_transfer(mesh, _random_transfer(8, 3), {"order": 3, "domain": "POINT"})
    mesh.attributes.remove(mesh.attributes["prt_t1"])
    with pytest.raises(layout.LayoutError, match="'prt_t1' is missing or altered"):
        layout.read_transfer(mesh)


def test_snapshot_restore_is_byte_identical(empty_scene):
    mesh = _cube().data
    t = _random_transfer(8, 3)
    layout.write_transfer(mesh, t, {"order": 3, "domain": "POINT", "seed": 3})
    snap = layout.snapshot(mesh)
    layout.write_transfer(mesh, _random_transfer(24, 4, 3), {"order": 4, "domain": "CORNER"})
    layout.restore(mesh, snap)
    back, meta = layout.read_transfer(mesh)
    assert np.array_equal(back.view(np.uint32), t.astype(np.float32).view(np.uint32))
    assert meta["seed"] == 3 and _prt_attributes(mesh) == ["prt_t0", "prt_t1", "prt_t2"]


# --------------------------------------------------------------------------- version 2: distance shells


def _shell_meta(kind="SHADOWED", shells=3):
    return {"order": 3, "domain": "POINT", "transfer": kind, "shells": shells,
            "shell_radii": [0.5, 1.25], "shell_top": 4.0}


@pytest.mark.parametrize("kind,channels", [("SHADOWED", 1), ("INTERREFLECTED", 3)])
def test_version_2_shells_round_trip_bit_exact(empty_scene, tmp_path, kind, channels):
    mesh = _cube().data
    t = _random_transfer(8, 3, channels)
    stored = 2 if kind == "SHADOWED" else 3  # SHADOWED: the ∞ direct shell is prt_t*
    rng = np.random.default_rng(5)
    shells = rng.normal(size=(8, stored, 9)).astype(np.float32)
    if kind == "SHADOWED":
        shells_all = np.concatenate([shells, t.astype(np.float32)[:, None]], axis=1)
    else:
        shells_all = shells
    names = layout.write_transfer(mesh, t, _shell_meta(kind), shells=shells)
    assert names == layout.attribute_names(3, channels)  # prt_t* as in version 1
    path = str(tmp_path / "shells.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    mesh = bpy.data.objects["Cube"].data
    meta = layout.read_meta(mesh)
    assert meta["layout_version"] == 2 and meta["shells"] == 3 and meta["shell_top"] == 4.0
    assert list(meta["shell_radii"]) == [0.5, 1.25]
    assert list(meta["shell_attributes"]) == [f"prt_s{j}_t{k}" for j in range(stored) for k in range(3)]
    back, _ = layout.read_transfer(mesh)
    assert np.array_equal(back, t.astype(np.float32))
    got, radii, top = layout.read_shells(mesh)
    assert np.array_equal(got.view(np.uint32), shells_all.view(np.uint32)) and got.shape == (8, 3, 9)
    assert list(radii) == [0.5, 1.25] and top == 4.0
    assert np.array_equal(layout.shell_knots(meta), [0.5, 1.25, 4.0])
    # clear removes the shell attributes as well
    assert layout.clear_transfer(mesh)
    assert _prt_attributes(mesh) == [] and not layout.has_transfer(mesh)


def test_version_1_files_still_read_and_have_no_shells(empty_scene):
    mesh = _cube().data
    t = _random_transfer(8, 3)
    # what earlier versions wrote: version 1 metadata, no shell keys, prt_t* only
    layout.write_transfer(mesh, t, {"order": 3, "domain": "POINT", "shells": 3, "shell_radii": [1.0, 2.0],
                                    "shell_top": 4.0})  # shell keys without shells are dropped
    meta = layout.read_meta(mesh)
    assert meta["layout_version"] == 1 and "shells" not in meta and "shell_radii" not in meta
    assert layout.read_shells(mesh) is None and layout.shell_count(meta) == 1 and layout.shell_knots(meta) is None
    assert np.array_equal(layout.read_transfer(mesh)[0], t.astype(np.float32))


def test_shells_rewrite_never_duplicates_and_bad_shells_change_nothing(empty_scene):
    mesh = _cube().data
    shells = np.zeros((8, 2, 9), np.float32)
    layout.write_transfer(mesh, _random_transfer(8, 3), _shell_meta(), shells=shells)
    assert len(_prt_attributes(mesh)) == 9
    layout.write_transfer(mesh, _random_transfer(8, 3), {"order": 3, "domain": "POINT"})  # a K = 1 re-bake
    assert _prt_attributes(mesh) == ["prt_t0", "prt_t1", "prt_t2"]
    before = layout.snapshot(mesh)
    with pytest.raises(layout.LayoutError, match="distance shells of shape"):
        layout.write_transfer(mesh, _random_transfer(8, 3), _shell_meta(), shells=np.zeros((8, 5, 9)))
    with pytest.raises(layout.LayoutError, match="NaN"):
        layout.write_transfer(mesh, _random_transfer(8, 3), _shell_meta(), shells=np.full((8, 2, 9), np.nan))
    after = layout.snapshot(mesh)
    assert [a[0] for a in after["attributes"]] == [a[0] for a in before["attributes"]]
