"""Partial bakes (issue 16 item 2): one object that cannot be baked never blocks the others.

Bake All Visible bakes every object it can and names each one it left out (the object, the
problem, the fix); the skipped object is left as it was and still casts shadows; Bake
Selected of an object that cannot be baked still refuses. The batch CLI's side is in
test_batch.py; the panel's warnings and fix operators are further down.
"""

import json
import time

import bpy
import numpy as np
import pytest

from prt_addon.blender import bake, jobs, layout, scene_data

import scenes  # noqa: E402  (scripts/scenes.py, on sys.path through conftest.py)


_select = scenes.select_only


def _mesh_state(ob):
    """What a bake could change on ``ob``: its layout-owned attributes and metadata (raw bytes),
    its mesh's vertices, its modifiers and its materials."""
    snap = layout.snapshot(ob.data)
    return (snap["meta"], snap["active"], snap["default"],
            [(n, d, v.tobytes()) for n, d, v in snap["attributes"]],
            scene_data.mesh_positions(ob.data).tobytes(), ob.data.name,
            [(m.name, m.type, m.show_viewport) for m in ob.modifiers],
            [s.material.name if s.material else "" for s in ob.material_slots])


@pytest.fixture
def mixed(addon):
    """A floor under a Suzanne with an Array modifier (a topology change the bake cannot store), a
    ball beside it, and two linked duplicates (Twin, Twin.R) sharing one mesh; a Point light
    above. Order 3, 32 samples."""
    scene = addon
    scene.prt.order, scene.prt.samples, scene.prt.shells = 3, 32, 1
    floor = scenes.add_grid(scene, "Floor", 4.0, 12)
    monkey = scenes.add_suzanne(scene, "Suzanne", (0.0, 0.0, 0.9), scale=0.5)
    ball = scenes.add_sphere(scene, "Ball", 0.3, (1.2, 0.0, 0.5), segments=12, rings=6)
    twin = scenes.add_sphere(scene, "Twin", 0.2, (-1.2, 0.8, 0.4), segments=8, rings=4)
    twin_r = bpy.data.objects.new("Twin.R", twin.data)
    twin_r.location = (-1.2, -0.8, 0.4)
    scene.collection.objects.link(twin_r)
    scenes.add_point_light(scene, "Light", (0.3, -0.4, 3.0), 0.3, 500.0)
    bpy.context.view_layer.update()
    # Suzanne gets a bake first, so "left as it was" is about real attributes, not their absence.
    _select([monkey])
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    monkey.modifiers.new("Array", "ARRAY")  # two copies side by side: 507 → 1014 vertices
    bpy.context.view_layer.update()
    _select([])
    return scene, floor, monkey, ball, twin, twin_r


def test_bake_all_visible_bakes_what_it_can_and_names_the_rest(mixed, capfd):
    scene, floor, monkey, ball, twin, twin_r = mixed
    before = {ob.name: _mesh_state(ob) for ob in (monkey, twin, twin_r)}
    capfd.readouterr()
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    out = capfd.readouterr().out
    assert layout.has_transfer(floor.data) and layout.has_transfer(ball.data)
    assert not layout.has_transfer(twin.data)
    data = json.loads(scene.prt.last_bake)
    assert [o["name"] for o in data["objects"]] == ["Floor", "Ball"]
    reasons = {item["object"]: item["reason"] for item in data["skipped"]}
    assert sorted(reasons) == ["Suzanne", "Twin", "Twin.R"]
    # One sentence per object: the object, the problem, the fix.
    assert reasons["Suzanne"].startswith("Object 'Suzanne': the modifier 'Array' changes its topology")
    assert "apply the modifier" in reasons["Suzanne"]
    assert reasons["Twin"].startswith("Object 'Twin' shares its mesh 'Twin' with 'Twin.R'")
    assert "Make Single User" in reasons["Twin"]
    for reason in reasons.values():
        assert f"Skipped: {reason}" in out  # each is in the operator's report
    assert "Baked 2 object(s)" in out and "skipped 3" in out
    for ob in (monkey, twin, twin_r):  # left exactly as they were: the old bake byte for byte
        assert _mesh_state(ob) == before[ob.name]


def test_a_skipped_object_still_casts_its_evaluated_shadow(mixed):
    """Skipped or excluded, Suzanne occludes through its evaluated (arrayed) triangles: the
    floor's bake is bit-identical either way, and differs from one without Suzanne."""
    scene, floor, monkey, ball, twin, twin_r = mixed
    for ob in (twin, twin_r):
        ob.prt.exclude = True
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    assert [s["object"] for s in json.loads(scene.prt.last_bake)["skipped"]] == ["Suzanne"]
    skipped, _ = layout.read_transfer(floor.data)
    monkey.prt.exclude = True
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    assert json.loads(scene.prt.last_bake)["skipped"] == []
    excluded, _ = layout.read_transfer(floor.data)
    assert skipped.tobytes() == excluded.tobytes()
    depsgraph = bake.depsgraph_of(scene)
    arrays = scene_data.extract(depsgraph, [floor])
    evaluated_tris = len(monkey.evaluated_get(depsgraph).data.loop_triangles)
    assert evaluated_tris == 2 * len(monkey.data.loop_triangles)  # both copies occlude
    assert "Suzanne" in arrays.occluders
    monkey.hide_set(True)  # now it casts nothing
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    unshadowed, _ = layout.read_transfer(floor.data)
    # The DC coefficient under Suzanne drops by its shadow; 1e-3 is far above float32 round-off
    # (the floor's DC is about 0.28) and far below the shadow (a sizeable share of it).
    assert np.max(unshadowed[:, 0] - skipped[:, 0]) > 1e-3


def test_bake_selected_of_an_object_that_cannot_be_baked_still_refuses(mixed, capfd):
    scene, floor, monkey, ball, twin, twin_r = mixed
    before = _mesh_state(monkey)
    last = scene.prt.last_bake
    _select([monkey])
    capfd.readouterr()
    with pytest.raises(RuntimeError, match=r"Object 'Suzanne': the modifier 'Array' changes its topology"):
        bpy.ops.prt.bake(scope="SELECTED")
    assert _mesh_state(monkey) == before and scene.prt.last_bake == last
    _select([monkey, floor])  # Selected is all or nothing: the floor is not baked either
    with pytest.raises(RuntimeError, match="Suzanne"):
        bpy.ops.prt.bake(scope="SELECTED")
    assert not layout.has_transfer(floor.data)


def test_nothing_bakeable_refuses_with_every_sentence(mixed):
    scene, floor, monkey, ball, twin, twin_r = mixed
    for ob in (floor, ball):
        ob.prt.exclude = True
    with pytest.raises(RuntimeError, match=r"None of the 3 mesh objects can be baked\. Object 'Suzanne'.*"
                                           r"Object 'Twin' shares.*Object 'Twin.R' shares"):
        bpy.ops.prt.bake(scope="VISIBLE")
    with pytest.raises(bake.PRTBakeError, match=r"^Object 'Suzanne': the modifier"):  # one: its own sentence
        bake.prepare_bake(scene, [monkey], partial=True)


def test_the_modal_job_bakes_partially_too(mixed):
    scene, floor, monkey, ball, twin, twin_r = mixed
    job = jobs.BakeJob(scene, [floor, monkey, ball, twin], partial=True)
    job.start()
    deadline = time.monotonic() + 60.0
    while not job.step() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert job.error is None and job.report is not None
    assert [o.name for o in job.report.objects] == ["Floor", "Ball"]
    assert [s["object"] for s in job.report.skipped] == ["Suzanne", "Twin"]


# --------------------------------------------------------------------------- the panel beforehand


def _draw_panel():
    from test_ui import _draw  # the panel drawn headless with the strict recording layout

    return _draw()


def test_the_panel_lists_what_would_be_skipped_with_its_fixes(mixed):
    from prt_addon.blender import warnings

    scene, floor, monkey, ball, twin, twin_r = mixed
    found = {(w.kind, w.object_name): w for w in warnings.collect(scene)}
    topology = found[("TOPOLOGY", "Suzanne")]
    assert topology.message.startswith("Object 'Suzanne': the modifier 'Array' changes its topology")
    assert topology.message.endswith(warnings.SKIPPED_SUFFIX) and topology.fixes == ("APPLY", "EXCLUDE")
    for name in ("Twin", "Twin.R"):
        assert found[("SHARED", name)].fixes == ("SINGLE_USER", "EXCLUDE")
        assert "Make Single User" in found[("SHARED", name)].message
    assert not [w for w in found.values() if w.object_name in ("Floor", "Ball") and w.fixes]
    layout = _draw_panel()
    text = layout.text().replace("\n", " ")
    assert "Object 'Suzanne': the modifier 'Array' changes its topology" in text
    buttons = [(idname, label, values["object_name"]) for idname, label, values in layout.operators()
               if "object_name" in values]
    assert ("prt.apply_modifiers", "Apply Modifiers", "Suzanne") in buttons
    assert ("prt.exclude_object", "Exclude", "Suzanne") in buttons
    assert ("prt.make_single_user", "Make Single User", "Twin") in buttons
    assert ("prt.make_single_user", "Make Single User", "Twin.R") in buttons
    # An excluded object is not baked by Bake All Visible, so nothing is said about it.
    monkey.prt.exclude = True
    assert ("TOPOLOGY", "Suzanne") not in {(w.kind, w.object_name) for w in warnings.collect(scene)}


def test_the_panel_shows_what_the_last_bake_skipped(mixed):
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    text = _draw_panel().text().replace("\n", " ")
    assert "Skipped: Object 'Suzanne': the modifier 'Array' changes its topology" in text


@pytest.mark.parametrize("idname", ["apply_modifiers", "make_single_user", "exclude_object"])
def test_fix_operators_are_undoable(addon, idname):
    assert getattr(bpy.ops.prt, idname).get_rna_type().bl_rna  # registered
    cls = getattr(bpy.types, f"PRT_OT_{idname}")
    assert cls.bl_options >= {"REGISTER", "UNDO"}


def test_apply_fixes_the_topology_and_the_object_bakes(mixed, capfd):
    scene, floor, monkey, ball, twin, twin_r = mixed
    deform = monkey.modifiers.new("Wave", "WAVE")  # deforming, below the Array: it stays
    bpy.context.view_layer.update()
    capfd.readouterr()
    assert bpy.ops.prt.apply_modifiers(object_name="Suzanne") == {"FINISHED"}
    assert "Applied 'Array' to 'Suzanne' (507 → 1014 vertices); it can be baked now." in capfd.readouterr().out
    assert [m.name for m in monkey.modifiers] == [deform.name]
    _select([monkey])
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    assert layout.read_transfer(monkey.data)[0].shape[0] == 1014


def test_apply_refuses_a_shared_mesh_and_shape_keys_and_changes_nothing(mixed):
    scene, floor, monkey, ball, twin, twin_r = mixed
    twin.modifiers.new("Array", "ARRAY")
    with pytest.raises(RuntimeError, match=r"'Twin' shares its mesh 'Twin' with other objects, so its modifiers "
                                           r"cannot be applied; make it single-user first\."):
        bpy.ops.prt.apply_modifiers(object_name="Twin")
    assert len(twin.modifiers) == 1 and len(twin.data.vertices) == 8 * 3 + 2
    monkey.shape_key_add(name="Basis")
    before = _mesh_state(monkey)
    with pytest.raises(RuntimeError, match=r"'Suzanne' has shape keys, so Blender cannot apply its modifiers"):
        bpy.ops.prt.apply_modifiers(object_name="Suzanne")
    assert _mesh_state(monkey) == before
    with pytest.raises(RuntimeError, match=r"'Ball' has no modifier that changes its topology\."):
        bpy.ops.prt.apply_modifiers(object_name="Ball")
    with pytest.raises(RuntimeError, match=r"'Nope' is not a mesh object in this scene\."):
        bpy.ops.prt.exclude_object(object_name="Nope")


def test_make_single_user_and_exclude_clear_the_warnings_and_the_bake_takes_them(mixed, capfd):
    from prt_addon.blender import warnings

    scene, floor, monkey, ball, twin, twin_r = mixed
    capfd.readouterr()
    assert bpy.ops.prt.make_single_user(object_name="Twin") == {"FINISHED"}
    out = capfd.readouterr().out
    assert f"'Twin' now has its own mesh '{twin.data.name}' ('Twin' stays with 'Twin.R')" in out
    assert twin.data != twin_r.data and twin_r.data.users == 1
    assert bpy.ops.prt.exclude_object(object_name="Suzanne") == {"FINISHED"}
    assert "'Suzanne' is excluded from Bake All Visible; it still casts shadows" in capfd.readouterr().out
    assert monkey.prt.exclude
    assert not [w for w in warnings.collect(scene) if w.fixes]
    with pytest.raises(RuntimeError, match=r"'Twin' already has a mesh of its own\."):
        bpy.ops.prt.make_single_user(object_name="Twin")
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    assert json.loads(scene.prt.last_bake)["skipped"] == []
    assert all(layout.has_transfer(ob.data) for ob in (floor, ball, twin, twin_r))


# --------------------------------------------------------------------------- baking through a subdivision


def _evaluated_positions(ob):
    bpy.context.view_layer.update()
    return scene_data.mesh_positions(ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).data).copy()


def test_a_subdivision_writes_the_base_vertices_first_on_the_limit_surface(empty_scene):
    """What the bake through a subdivision rests on: Blender's Subdivision Surface and Multires
    write the V base vertices first, in order, placed on the limit surface ("Use Limit Surface",
    on by default), so they do not move with the level."""
    monkey = scenes.add_suzanne(empty_scene, "Suzanne", (0.0, 0.0, 0.0))
    base = len(monkey.data.vertices)
    modifier = monkey.modifiers.new("Subdivision", "SUBSURF")
    assert modifier.use_limit_surface
    at = {}
    for level in (1, 2, 3):
        modifier.levels = level
        at[level] = _evaluated_positions(monkey)[:base]
    # float32 positions of a head 2 m wide: 1e-6 m is a few units of the last place; measured 0.0
    assert np.abs(at[1] - at[3]).max() <= 1e-6 and np.abs(at[2] - at[3]).max() <= 1e-6
    assert np.abs(at[3] - scene_data.mesh_positions(monkey.data)).max() > 0.05  # moved onto the surface
    monkey.modifiers.remove(modifier)
    multires = monkey.modifiers.new("Multires", "MULTIRES")
    with bpy.context.temp_override(object=monkey, active_object=monkey):
        for _ in range(2):
            bpy.ops.object.multires_subdivide(modifier=multires.name, mode="CATMULL_CLARK")
    assert np.abs(_evaluated_positions(monkey)[:base] - at[2]).max() <= 1e-5  # measured 2.4e-7
    # In order: on a flat grid each interior and edge vertex stays where it is (corners round off).
    grid = scenes.add_grid(empty_scene, "Grid", 2.0, 4)
    flat = scene_data.mesh_positions(grid.data).copy()
    grid.modifiers.new("Subdivision", "SUBSURF").levels = 2
    moved = np.abs(_evaluated_positions(grid)[: len(flat)] - flat).max(axis=1)
    corners = np.flatnonzero(moved > 1e-6)
    assert len(corners) == 4 and np.allclose(np.abs(flat[corners, :2]), 1.0)


def test_bake_all_visible_bakes_a_subdivided_suzanne_at_its_base_vertices(addon, capfd):
    from prt_addon.blender import warnings

    scene = addon
    scene.prt.order, scene.prt.samples = 3, 32
    scenes.add_grid(scene, "Floor", 4.0, 8)
    monkey = scenes.add_suzanne(scene, "Suzanne", (0.0, 0.0, 0.9), scale=0.5)
    monkey.modifiers.new("Subdivision", "SUBSURF").levels = 2
    scenes.add_point_light(scene, "Light", (0.3, -0.4, 3.0), 0.3, 500.0)
    bpy.context.view_layer.update()
    positions = scene_data.mesh_positions(monkey.data).tobytes()
    assert not [w for w in warnings.collect(scene) if w.object_name == "Suzanne" and w.fixes]
    capfd.readouterr()
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    assert ("Object 'Suzanne' is baked through its modifier 'Subdivision': at its 507 base vertices placed on "
            "the subdivided surface (7958 vertices occlude)") in capfd.readouterr().out
    data = json.loads(scene.prt.last_bake)
    assert data["skipped"] == [] and [o["name"] for o in data["objects"]] == ["Floor", "Suzanne"]
    transfer, meta = layout.read_transfer(monkey.data)
    assert transfer.shape == (507, 9) and meta["domain"] == "POINT" and np.all(np.isfinite(transfer))
    assert scene_data.mesh_positions(monkey.data).tobytes() == positions and len(monkey.modifiers) == 1
    assert not [w for w in warnings.collect(scene) if w.kind == "STALE"]  # its hashes are the evaluated mesh's


def test_bake_through_a_subdivision_against_the_applied_mesh():
    """The study's figures (scripts/study_subdivision_bake.py): Suzanne, level 2, order 4, a Point
    light. Measured (seeded, the same on Blender 5.0.1 and 5.3.1): at 512 spp 22.5 % relative RMS
    of the shaded result on the evaluated mesh through the modifier against the applied mesh's
    bake, 32.5 % for the cage baked with the modifier off, noise floor 0.8 %; at 128 spp 22.6 %,
    32.9 % and 2.4 %. The error is the interpolation of 507 vertices' transfer across 7958 (the
    shading is linear in the transfer), not noise."""
    import study_subdivision_bake

    figures = study_subdivision_bake.measure(levels=2, order=4, samples=128)
    assert (figures["base_vertices"], figures["evaluated_vertices"]) == (507, 7958)
    # The same points, normals and rows: the same rays and the same transfer to the bit.
    assert figures["rel_rms_base_vertices"] == 0.0
    assert figures["noise_floor"] < 0.03  # measured 2.4 %: the error below is not noise
    assert figures["rel_rms"] < 0.25  # measured 22.6 %; 2.4 points above it for Blender releases (4.2, 4.5) not measured here
    assert figures["rel_rms"] < 0.8 * figures["cage_rel_rms"]  # the limit surface helps: 22.6 against 32.9


def test_the_cpu_preview_lights_a_subdivided_object_at_its_limit_positions(addon):
    """The node tree shades the evaluated surface; the CPU preview must light the base vertices
    where they were baked, on the limit surface, not at the cage's corners. A light 0.35 m off a
    subdivided cube's corner: the cage corner is 0.4 m nearer it than the limit point."""
    from prt_addon.blender import cpu_preview, scene_lights
    from prt_addon.core import shading

    scene = addon
    scene.prt.order, scene.prt.samples, scene.prt.shells = 3, 32, 1
    scene.prt.light_model = "LOCAL"
    bpy.ops.mesh.primitive_cube_add(size=2.0)
    cube = bpy.context.object
    bpy.ops.object.shade_smooth()
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 2
    scenes.add_point_light(scene, "Light", (1.2, 1.2, 1.2), 0.05, 50.0)
    bpy.context.view_layer.update()
    bake.bake_objects(scene, [cube])
    transfer, _ = layout.read_transfer(cube.data)
    light_set = scene_lights.collect(scene, 3)
    matrix = np.array(cube.matrix_world, dtype=np.float64)
    limit = _evaluated_positions(cube)[: len(cube.data.vertices)].astype(np.float64)
    cage = scene_data.mesh_positions(cube.data).astype(np.float64)

    def lit(local):
        world = local @ matrix[:3, :3].T + matrix[:3, 3]
        return np.maximum(shading.local_sum(transfer, world, tuple(light_set.spheres)), 0.0)

    got = cpu_preview.cpu_irradiance(scene, cube, light_set)
    # float64 sums of the same terms in another order: 1e-9 relative
    np.testing.assert_allclose(got, lit(limit), rtol=1e-9, atol=1e-12)
    assert np.abs(lit(cage) - lit(limit)).max() > 0.3 * np.abs(lit(limit)).max()  # what the fix changes
    scene.prt.cpu_preview = True  # the live path: cached reads, written by the handler
    scene.prt.preview = True
    bpy.context.view_layer.update()
    cpu_preview.finish()
    stored = np.empty(len(cube.data.vertices) * 4, dtype=np.float32)
    cube.data.attributes[cpu_preview.CPU_ATTRIBUTE].data.foreach_get("color", stored)
    # float32 storage of values up to ~10: 1e-6 relative
    np.testing.assert_allclose(stored.reshape(-1, 4)[:, :3], lit(limit), rtol=1e-6, atol=1e-6)


def test_the_texture_target_bakes_through_a_subdivision_as_the_applied_mesh(addon):
    """With the texture target a subdivided object is baked at the texels of its subdivided
    surface, through the UV map as the modifier interpolates it: the same image, to the bit, as
    a bake of the same object with the modifier applied (the same triangles, UVs and texels)."""
    from prt_addon.blender import texture

    scene = addon
    scene.prt.order, scene.prt.samples, scene.prt.target, scene.prt.texture_size = 3, 32, "TEXTURE", 64
    scenes.add_grid(scene, "Floor", 4.0, 1)  # occludes only: the cube is the one baked
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, 0.8))
    cube = bpy.context.object
    bpy.ops.object.shade_smooth()
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 2
    bpy.context.view_layer.update()
    report = bake.bake_objects(scene, [cube])
    assert any(f"Object '{cube.name}' is baked through its modifier 'Subdivision' into its image" in n
               for n in report.notes)
    through, meta = texture.read_transfer(cube.data)
    # The cube's own map is fine on the cage but leaves the 0–1 square once the modifier smooths
    # it (UV Smooth: Keep Boundaries), and the texels are rasterised from the smoothed UVs.
    assert meta["domain"] == "TEXTURE" and meta["uv_map"] == "prt_uv" and np.any(through != 0.0)
    assert texture.uv_problem_sentence(cube, cube.data, "UVMap", 64) is None
    with bpy.context.temp_override(object=cube, active_object=cube, selected_objects=[cube]):
        bpy.ops.object.modifier_apply(modifier="Subdivision")
    bpy.context.view_layer.update()
    bake.bake_objects(scene, [cube])
    applied, _ = texture.read_transfer(cube.data)
    assert through.shape == applied.shape and np.array_equal(through, applied)
