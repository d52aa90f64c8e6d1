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
    """A floor under a Suzanne with a Subdivision Surface, a ball beside it, and two linked
    duplicates (Twin, Twin.R) sharing one mesh; a Point light above. Order 3, 32 samples."""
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
    modifier = monkey.modifiers.new("Subdivision", "SUBSURF")
    modifier.levels = 1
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
    assert reasons["Suzanne"].startswith("Object 'Suzanne': the modifier 'Subdivision' changes its topology")
    assert "apply the modifier" in reasons["Suzanne"]
    assert reasons["Twin"].startswith("Object 'Twin' shares its mesh 'Twin' with 'Twin.R'")
    assert "Make Single User" in reasons["Twin"]
    for reason in reasons.values():
        assert f"Skipped: {reason}" in out  # each is in the operator's report
    assert "Baked 2 object(s)" in out and "skipped 3" in out
    for ob in (monkey, twin, twin_r):  # left exactly as they were: the old bake byte for byte
        assert _mesh_state(ob) == before[ob.name]


def test_a_skipped_object_still_casts_its_evaluated_shadow(mixed):
    """Skipped or excluded, Suzanne occludes through its evaluated (subdivided) triangles: the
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
    assert evaluated_tris > 4 * len(monkey.data.loop_triangles) - 1  # level 1: 4× the triangles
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
    with pytest.raises(RuntimeError, match=r"Object 'Suzanne': the modifier 'Subdivision' changes its topology"):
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
