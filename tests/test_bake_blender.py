"""bake_objects / clear_objects on real scenes: transforms, occluder set, backends, all-or-nothing,
cancel, bad inputs, report, staleness and undo."""

import json

import bpy
import numpy as np
import pytest

from prt_addon.blender import bake, layout
from prt_addon.blender import scene_data as sd
from prt_addon.blender.bake import PRTBakeError
from prt_addon.core import sh
from prt_addon.core.transfer import BakeCancelled

SHADOWED = {"order": 3, "samples": 32, "transfer": "SHADOWED", "seed": 3}


def _floor(name="Floor", size=4.0, cuts=3):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=cuts, y_subdivisions=cuts, size=size)
    ob = bpy.context.object
    ob.name = ob.data.name = name
    return ob


def _sphere(name="Ball", location=(0.0, 0.0, 0.8), radius=0.5, jitter=0.0):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=5, radius=radius, location=location)
    ob = bpy.context.object
    ob.name = ob.data.name = name
    if jitter:
        co = sd.mesh_positions(ob.data).astype(np.float64)
        co += np.random.default_rng(11).uniform(-jitter, jitter, co.shape)
        ob.data.vertices.foreach_set("co", co.astype(np.float32).ravel())
    for polygon in ob.data.polygons:
        polygon.use_smooth = True
    ob.data.update()
    return ob


def _state(ob):
    """Everything the bake may write on ``ob``'s mesh, as comparable bytes."""
    snap = layout.snapshot(ob.data)
    return (snap["meta"], [(n, d, v.tobytes()) for n, d, v in snap["attributes"]],
            snap["active"], snap["default"])


def _transfer(ob):
    return layout.read_transfer(ob.data)[0]


# --------------------------------------------------------------------------- basic bakes


def test_unshadowed_bake_is_the_clamped_cosine(addon):
    floor = _floor()
    ball = _sphere()
    report = bake.bake_objects(addon, [floor, ball], settings={"order": 4, "transfer": "UNSHADOWED"})
    assert report.rays == 0
    normals = np.empty(3 * len(ball.data.vertices), np.float32)
    ball.data.vertex_normals.foreach_get("vector", normals)
    expected = sh.clamped_cosine_coeffs(normals.reshape(-1, 3).astype(np.float64), 4)
    # float32 storage of the normals and of the result: 1e-6.
    assert np.allclose(_transfer(ball), expected, atol=1e-6)
    # The flat grid's normals do not split, so it is stored per vertex like the smooth ball.
    assert layout.read_meta(floor.data)["domain"] == "POINT"
    assert layout.read_meta(ball.data)["domain"] == "POINT"


def test_shadowed_bake_matches_the_analytic_cap_under_a_ball(addon):
    floor = _floor(cuts=4)  # 5 × 5 vertices: one at the origin, under the ball
    bpy.ops.mesh.primitive_uv_sphere_add(segments=32, ring_count=16, radius=0.5, location=(0, 0, 0.8))
    report = bake.bake_objects(addon, [floor], settings={**SHADOWED, "samples": 256})
    t = _transfer(floor)
    assert layout.read_meta(floor.data)["domain"] == "POINT"
    vertices = sd.mesh_positions(floor.data)
    centre = np.argmin(np.linalg.norm(vertices, axis=1))
    assert np.linalg.norm(vertices[centre]) < 1e-6
    y00 = sh.clamped_cosine_coeffs(np.array([[0.0, 0.0, 1.0]]), 3)[0, 0]
    # A cap of half-angle α straight overhead hides sin²α of the cosine-weighted hemisphere;
    # sin α = r/d = 0.5/0.8. Tolerance: 3 standard errors (as reported) plus 1 % for the
    # 32-segment polygon standing in for the sphere.
    visible = t[centre, 0] / y00
    stderr = report.objects[0].stderr_max_rel
    assert 0.0 < stderr < 0.2
    assert abs(visible - (1.0 - 0.625 ** 2)) < 3.0 * stderr + 0.01
    assert report.rays > 0 and report.objects[0].backend == "embreex"
    summary = json.loads(addon.prt.last_bake)
    assert summary["rays"] == report.rays and summary["objects"][0]["name"] == "Floor"
    assert summary["settings"]["samples"] == 256


def test_corner_storage_gives_each_corner_its_own_normal(addon):
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.object
    cube.rotation_euler = (0.4, 0.1, -0.3)
    bpy.context.view_layer.update()
    bake.bake_objects(addon, [cube], settings={"order": 3, "transfer": "UNSHADOWED"})
    assert layout.read_meta(cube.data)["domain"] == "CORNER"
    normals = np.empty(3 * len(cube.data.loops), np.float32)
    cube.data.corner_normals.foreach_get("vector", normals)
    world = normals.reshape(-1, 3).astype(np.float64) @ np.array(cube.matrix_world)[:3, :3].T
    # Rotation only: world normals are the rotated corner normals (1e-6: float32 storage).
    assert np.allclose(_transfer(cube), sh.clamped_cosine_coeffs(world, 3), atol=1e-6)


def test_baking_a_subset_gives_bit_identical_values(addon):
    floor = _floor(cuts=4)
    ball = _sphere()
    bake.bake_objects(addon, [floor, ball], settings=SHADOWED)
    together = (_transfer(floor), _transfer(ball))
    bake.bake_objects(addon, [ball], settings=SHADOWED)
    bake.bake_objects(addon, [floor], settings=SHADOWED)
    assert np.array_equal(_transfer(floor), together[0]) and np.array_equal(_transfer(ball), together[1])


def test_per_object_figures_add_up_to_the_totals(addon):
    floor = _floor(cuts=4)
    ball = _sphere()
    bpy.ops.mesh.primitive_cube_add(location=(3.0, 0.0, 0.5), size=0.5)
    box = bpy.context.object
    report = bake.bake_objects(addon, [floor, ball, box], settings=SHADOWED)
    assert sum(o.rays for o in report.objects) == report.rays > 0
    for o in report.objects:
        assert o.rays == (o.receivers - o.skipped) * SHADOWED["samples"]
        assert 0.0 <= o.stderr_mean_rel <= o.stderr_max_rel
    assert report.objects[1].stderr_max_rel > 0.0  # the ball's underside is shadowed by the floor
    assert not any("shares by receiver count" in note for note in report.notes)  # documented, not a note
    assert bake.apportion(10, [1, 1, 1]) == [4, 3, 3] and bake.apportion(0, [5, 2]) == [0, 0]


def test_settings_default_to_scene_prt(addon):
    floor = _floor()
    addon.prt.order = 2
    addon.prt.samples = 8
    addon.prt.transfer = "SHADOWED"
    addon.prt.seed = 5
    report = bake.bake_objects(addon, [floor])
    meta = layout.read_meta(floor.data)
    assert (meta["order"], meta["samples"], meta["transfer"], meta["seed"]) == (2, 8, "SHADOWED", 5)
    assert report.settings["order"] == 2 and layout.read_meta(floor.data)["attributes"] == ["prt_t0"]


def test_bad_settings_are_refused(addon):
    floor = _floor()
    with pytest.raises(PRTBakeError, match="SH order must be between 1 and 32, not 0"):
        bake.bake_objects(addon, [floor], settings={"order": 0})
    with pytest.raises(PRTBakeError, match="transfer type must be one of"):
        bake.bake_objects(addon, [floor], settings={"transfer": "GLOSSY"})
    assert not layout.has_transfer(floor.data)


def test_non_meshes_are_ignored_by_name(addon):
    floor = _floor()
    bpy.ops.object.light_add(type="POINT", location=(0, 0, 2))
    light = bpy.context.object
    bpy.ops.object.text_add()
    text = bpy.context.object
    report = bake.bake_objects(addon, [floor, light, text], settings={"order": 2, "transfer": "UNSHADOWED"})
    assert report.ignored == [light.name, text.name]
    assert [o.name for o in report.objects] == ["Floor"]
    with pytest.raises(PRTBakeError, match=r"no mesh objects to bake \(ignored: Point, Text\)"):
        bake.bake_objects(addon, [light, text])


def test_high_order_is_stored_completely_with_a_note(addon):
    floor = _floor(cuts=2)
    report = bake.bake_objects(addon, [floor], settings={"order": 8, "transfer": "UNSHADOWED"})
    t, meta = layout.read_transfer(floor.data)
    assert t.shape[1] == 64 and len(meta["attributes"]) == 16
    assert np.allclose(t, sh.clamped_cosine_coeffs(np.array([[0.0, 0.0, 1.0]]), 8), atol=1e-6)
    assert any("needs 16 attributes" in note and "EEVEE" in note for note in report.notes)
    report = bake.bake_objects(addon, [floor], settings={"order": 4, "transfer": "UNSHADOWED"})
    assert not any("EEVEE" in note for note in report.notes)


def test_loose_vertices_bake_to_zero(addon):
    mesh = bpy.data.meshes.new("Loose")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0), (3, 3, 3)], [], [(0, 1, 2)])
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    ob = bpy.data.objects.new("Loose", mesh)
    addon.collection.objects.link(ob)
    report = bake.bake_objects(addon, [ob], settings={"order": 2, "transfer": "UNSHADOWED"})
    t = _transfer(ob)
    assert np.array_equal(t[3], np.zeros(4)) and t[0, 0] > 0.28
    assert report.objects[0].no_normal == 1


# --------------------------------------------------------------------------- transforms and occluders


def _bake_receiver(build, settings=SHADOWED):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    _floor(cuts=4)
    _sphere("Blocker", location=(0.6, 0.3, 1.3), radius=0.4)
    ob = build()
    bpy.context.view_layer.update()
    bake.bake_objects(scene, [ob], settings=settings)
    return _transfer(ob)


def _applied(name, matrix, base):
    mesh = base.data.copy()
    mesh.name = name
    mesh.transform(matrix)
    if np.linalg.det(np.array(matrix)[:3, :3]) < 0:
        mesh.flip_normals()
    ob = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(ob)
    bpy.data.objects.remove(base)
    return ob


def test_mirrored_object_bakes_like_the_equivalent_unmirrored_mesh(addon):
    matrix = None

    def mirrored():
        nonlocal matrix
        ob = _sphere("Receiver", location=(0.0, 0.0, 0.0), jitter=0.05)
        ob.location = (-0.3, 0.2, 0.55)
        ob.scale = (-1.0, 1.0, 1.0)
        ob.rotation_euler = (0.0, 0.0, 0.4)
        bpy.context.view_layer.update()
        matrix = ob.matrix_world.copy()
        return ob

    def unmirrored():
        base = _sphere("Receiver", location=(0.0, 0.0, 0.0), jitter=0.05)
        return _applied("Receiver", matrix, base)

    a = _bake_receiver(mirrored)
    b = _bake_receiver(unmirrored)
    # Same rows in the same order and the same seed: the only difference is float round-off in
    # the world positions (≈1e-7 m), which moves each ray by as much; no ray of this scene grazes
    # an edge that closely (the bake is deterministic), so the transfer agrees to float32
    # storage (1e-6; measured 7e-8). A wrong normal or winding would change it by > 1e-2.
    assert np.allclose(a, b, atol=1e-6)
    assert np.ptp(a[:, 0]) > 0.1  # the receiver is really shadowed (not a trivial constant)


def test_parented_object_bakes_like_its_world_placement(addon):
    matrix = None

    def parented():
        nonlocal matrix
        parent = bpy.data.objects.new("Rig", None)
        bpy.context.scene.collection.objects.link(parent)
        parent.location = (0.2, -0.1, 0.3)
        parent.rotation_euler = (0.2, 0.0, 0.7)
        parent.scale = (1.5, 1.5, 1.5)
        ob = _sphere("Receiver", location=(0.0, 0.0, 0.0), jitter=0.05)
        ob.parent = parent
        ob.location = (-0.3, 0.2, 0.2)
        bpy.context.view_layer.update()
        matrix = ob.matrix_world.copy()
        return ob

    def placed():
        ob = _sphere("Receiver", location=(0.0, 0.0, 0.0), jitter=0.05)
        ob.matrix_world = matrix
        return ob

    a = _bake_receiver(parented)
    b = _bake_receiver(placed)
    assert np.allclose(a, b, atol=1e-6)  # tolerance as in the mirrored test (measured 3e-8)


def test_scene_far_from_the_origin_bakes_like_at_the_origin(addon):
    def build(offset):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        floor = _floor(cuts=4)
        ball = _sphere()
        for ob in (floor, ball):
            ob.location.x += offset
        bpy.context.view_layer.update()
        bake.bake_objects(bpy.context.scene, [floor, ball], settings=SHADOWED)
        return _transfer(floor), _transfer(ball)

    near = build(0.0)
    far = build(1e5)  # float32 spacing there is 8 mm: world positions must stay float64
    # Object-space data and float32 matrices are exact at 1e5; the core re-centres in float64,
    # so the rays are the same to ~1e-11 m: agreement to float32 storage (1e-6).
    for a, b in zip(near, far):
        assert np.allclose(a, b, atol=1e-6)
    assert np.ptp(near[0][:, 0]) > 0.05  # the floor is really shadowed


def test_lights_do_not_occlude(addon):
    floor = _floor()
    bake.bake_objects(addon, [floor], settings=SHADOWED)
    before = _transfer(floor)
    for kind, z in (("POINT", 0.5), ("AREA", 1.0), ("SPOT", 1.5), ("SUN", 2.0)):
        bpy.ops.object.light_add(type=kind, location=(0, 0, z))
    bpy.ops.object.camera_add(location=(0, 0, 0.3))
    bpy.ops.object.empty_add(location=(0, 0, 0.2))
    bake.bake_objects(addon, [floor], settings=SHADOWED)
    assert np.array_equal(_transfer(floor), before)


def test_a_flattened_occluder_still_casts_its_shadow(addon):
    floor = _floor(cuts=4)
    bake.bake_objects(addon, [floor], settings=SHADOWED)
    open_sky = _transfer(floor)
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=(0.0, 0.0, 1.0))
    sheet = bpy.context.object
    sheet.scale = (1.0, 1.0, 0.0)  # a 2 × 2 square floating at z = 1
    bpy.context.view_layer.update()
    report = bake.bake_objects(addon, [floor], settings=SHADOWED)
    centre = np.argmin(np.linalg.norm(sd.mesh_positions(floor.data), axis=1))
    # The square subtends a large part of the cosine lobe overhead (more than half of it).
    assert _transfer(floor)[centre, 0] < 0.5 * open_sky[centre, 0]
    assert sheet.name in [name for name in sd.extract(bpy.context.evaluated_depsgraph_get(), [floor]).occluders]
    with pytest.raises(PRTBakeError, match=f"Object '{sheet.name}' has a zero scale"):
        bake.bake_objects(addon, [sheet], settings=SHADOWED)
    assert report.rays > 0


def test_receiver_only_and_instanced_objects_are_reported(addon):
    floor = _floor()
    ball = _sphere()
    ball.visible_shadow = False
    collection = bpy.data.collections.new("Set")
    addon.collection.children.link(collection)
    collection.objects.link(floor)
    instancer = bpy.data.objects.new("Copy", None)
    instancer.instance_type = "COLLECTION"
    instancer.instance_collection = collection
    instancer.location = (10.0, 0.0, 0.0)
    addon.collection.objects.link(instancer)
    report = bake.bake_objects(addon, [floor, ball], settings=SHADOWED)
    assert any("Object 'Ball' is hidden or casts no shadow" in note for note in report.notes)
    assert any("Object 'Floor' is also shown by 1 collection instance" in note for note in report.notes)
    # The ball does not shadow the floor: every floor vertex sees the open sky.
    unshadowed = sh.clamped_cosine_coeffs(np.array([[0.0, 0.0, 1.0]]), 3)[0]
    assert np.allclose(_transfer(floor), unshadowed, atol=1e-6)
    assert layout.has_transfer(ball.data)


def test_nothing_casting_shadows_bakes_the_exact_unshadowed_transfer(addon):
    floor = _floor()
    floor.visible_shadow = False  # the only object, and it casts no shadow: no occluders at all
    report = bake.bake_objects(addon, [floor], settings=SHADOWED)
    assert report.rays == 0
    assert any("Nothing in the scene casts shadows" in note for note in report.notes)
    unshadowed = sh.clamped_cosine_coeffs(np.array([[0.0, 0.0, 1.0]]), 3)[0]
    assert np.allclose(_transfer(floor), unshadowed, atol=1e-6)  # float32 storage


def test_bvhtree_and_embreex_agree(addon):
    floor = _floor(cuts=4)
    ball = _sphere()
    settings = {"order": 3, "samples": 32, "transfer": "SHADOWED", "seed": 1}
    r1 = bake.bake_objects(addon, [floor, ball], settings=settings, backend="embreex")
    a = [_transfer(floor), _transfer(ball)]
    r2 = bake.bake_objects(addon, [floor, ball], settings=settings, backend="bvhtree")
    b = [_transfer(floor), _transfer(ball)]
    assert r1.backend == "embreex" and r2.backend == "bvhtree"
    assert {o.backend for o in r2.objects} == {"bvhtree"}
    assert r1.rays == r2.rays
    # Same rays in float32: both are exact two-sided tests, so visibility can differ only for a
    # ray grazing an edge; we require equality to float32 storage (1e-6) everywhere.
    for x, y in zip(a, b):
        assert np.allclose(x, y, atol=1e-6)


def test_bvhtree_and_embreex_hit_distances_agree():
    """``intersect(with_distance=True)``: the same closest hits and their distance ``t`` (what the
    distance shells mask by) from both backends; ``inf`` on a miss."""
    from prt_addon.blender.bvh_backend import BVHBackend
    from prt_addon.core.rays import EmbreeBackend

    rng = np.random.default_rng(3)
    tv = rng.uniform(-0.6, 0.6, size=(200, 3, 3)) + rng.uniform(-1.5, 1.5, size=(200, 1, 3))
    o = rng.uniform(-0.2, 0.2, size=(500, 3)).astype(np.float32)
    d = rng.normal(size=(500, 3))
    d = (d / np.linalg.norm(d, axis=1)[:, None] * 1.5).astype(np.float32)  # not unit: t in units of |d|
    e = EmbreeBackend(tv, threads=1)
    pe, ue, ve, te = e.intersect(o, d, with_distance=True)
    pb, ub, vb, tb = BVHBackend(tv).intersect(o, d, with_distance=True)
    e.close()
    assert np.array_equal(pe, pb) and (pe >= 0).sum() > 50 and (pe < 0).sum() > 10
    hit = pe >= 0
    assert np.all(np.isinf(te[~hit])) and np.all(np.isinf(tb[~hit]))
    assert np.allclose(te[hit], tb[hit], rtol=1e-5, atol=1e-6)
    point = o[hit] + te[hit, None] * d[hit]
    tri = tv[pe[hit]]
    bary = tri[:, 0] * (1 - ue[hit] - ve[hit])[:, None] + tri[:, 1] * ue[hit, None] + tri[:, 2] * ve[hit, None]
    assert np.allclose(point, bary, atol=1e-5)
    assert len(e.intersect(o, d)) == 3


def test_missing_embreex_falls_back_to_bvhtree_and_says_so(addon, monkeypatch):
    from prt_addon.core import rays

    monkeypatch.setattr(rays, "embreex_available", lambda: False)
    floor = _floor()
    _sphere()
    report = bake.bake_objects(addon, [floor], settings=SHADOWED)
    assert report.backend == "bvhtree" and report.rays > 0
    assert layout.read_meta(floor.data)["backend"] == "bvhtree"
    assert any("BVHTree" in note and "slower" in note for note in report.notes)
    with pytest.raises(PRTBakeError, match="embreex ray backend is not available"):
        bake.bake_objects(addon, [floor], settings=SHADOWED, backend="embreex")


def test_interreflected_bake_brightens_and_stores_its_settings(addon):
    floor = _floor(cuts=4)
    ball = _sphere()
    bake.bake_objects(addon, [floor, ball], settings=SHADOWED)
    shadowed = _transfer(floor)
    report = bake.bake_objects(addon, [floor, ball], settings={**SHADOWED, "transfer": "INTERREFLECTED", "bounces": 2})
    lit = _transfer(floor)
    # Grey albedo 0.8 (no materials): one channel; bounce light adds DC energy where occluded.
    assert lit.shape == shadowed.shape
    assert np.all(lit[:, 0] >= shadowed[:, 0] - 1e-12) and np.any(lit[:, 0] > shadowed[:, 0] + 1e-3)
    meta = layout.read_meta(floor.data)
    assert meta["transfer"] == "INTERREFLECTED" and meta["bounces"] == 2
    assert not any("one pass" in note for note in report.notes)  # documented, not a note


# --------------------------------------------------------------------------- all or nothing


def _five(addon):
    objects = [_sphere(f"Ball{k}", location=(1.2 * k, 0.0, 0.8)) for k in range(5)]
    _floor(size=12.0)
    bake.bake_objects(addon, objects, settings={"order": 2, "transfer": "UNSHADOWED"})
    return objects, [_state(ob) for ob in objects]


def test_validation_error_on_the_third_of_five_changes_none(addon):
    objects, before = _five(addon)
    objects[2].modifiers.new("Array", "ARRAY")
    last = addon.prt.last_bake
    with pytest.raises(PRTBakeError, match="Object 'Ball2': the modifier 'Array' changes its topology"):
        bake.bake_objects(addon, objects, settings=SHADOWED)
    assert [_state(ob) for ob in objects] == before and addon.prt.last_bake == last


def test_error_while_casting_rays_changes_none(addon):
    objects, before = _five(addon)
    from prt_addon.core.rays import make_backend

    class Failing:
        name = "failing"

        def __init__(self, triangle_vertices):
            self.inner = make_backend(triangle_vertices)
            self.calls = 0

        def occluded(self, origins, dirs):
            self.calls += 1
            if self.calls == 2:
                raise RuntimeError("simulated failure in the middle of the ray casting")
            return self.inner.occluded(origins, dirs)

        def intersect(self, origins, dirs, with_distance=False):  # what distance shells cast
            self.calls += 1
            if self.calls == 2:
                raise RuntimeError("simulated failure in the middle of the ray casting")
            return self.inner.intersect(origins, dirs, with_distance=with_distance)

    settings = {**SHADOWED, "samples": 4096}  # enough rays for several chunks
    with pytest.raises(RuntimeError, match="middle of the ray casting"):
        bake.bake_objects(addon, objects, settings=settings, backend=Failing)
    assert [_state(ob) for ob in objects] == before


def test_write_error_on_the_third_of_five_restores_the_first_two(addon, monkeypatch):
    objects, before = _five(addon)
    real = layout.write_transfer
    calls = []

    def failing(mesh, transfer, meta, shells=None):
        calls.append(mesh.name)
        if len(calls) == 3:
            raise layout.LayoutError(f"Mesh '{mesh.name}': simulated write failure.")
        return real(mesh, transfer, meta, shells=shells)

    monkeypatch.setattr(layout, "write_transfer", failing)
    with pytest.raises(PRTBakeError, match="Mesh 'Ball2': simulated write failure"):
        bake.bake_objects(addon, objects, settings=SHADOWED)
    assert calls == ["Ball0", "Ball1", "Ball2"]
    assert [_state(ob) for ob in objects] == before


def test_cancel_changes_none(addon):
    objects, before = _five(addon)
    last = addon.prt.last_bake
    polls = []

    def cancel():
        polls.append(1)
        return len(polls) >= 3  # the first polls pass, so the core is mid-bake when it flips

    with pytest.raises(BakeCancelled):
        bake.bake_objects(addon, objects, settings={**SHADOWED, "samples": 4096}, cancel=cancel)
    assert len(polls) >= 3
    assert [_state(ob) for ob in objects] == before and addon.prt.last_bake == last


def test_cancel_requested_during_the_last_chunk_still_cancels(addon):
    objects, before = _five(addon)
    cancelled = []

    def progress(fraction, rays_per_s=0.0):
        if fraction >= 1.0:
            cancelled.append(True)  # Esc arrives as the core reports its end

    with pytest.raises(BakeCancelled):
        bake.bake_objects(addon, objects, settings=SHADOWED, progress=progress, cancel=lambda: bool(cancelled))
    assert cancelled and [_state(ob) for ob in objects] == before


def test_progress_is_monotonic_and_reaches_one(addon):
    floor = _floor(cuts=4)
    ball = _sphere()
    seen = []
    bake.bake_objects(addon, [floor, ball], settings=SHADOWED, progress=lambda f, r=0.0: seen.append(f))
    assert seen and seen[-1] == pytest.approx(1.0)
    assert all(b >= a - 1e-12 for a, b in zip(seen, seen[1:]))


# --------------------------------------------------------------------------- bad inputs


def _assert_refused(addon, objects, pattern):
    before = [_state(ob) for ob in objects if ob.type == "MESH"]
    with pytest.raises(PRTBakeError, match=pattern):
        bake.bake_objects(addon, objects, settings=SHADOWED)
    assert [_state(ob) for ob in objects if ob.type == "MESH"] == before


def test_bad_inputs_name_the_object_and_write_nothing(addon):
    floor = _floor()
    twin = bpy.data.objects.new("Twin", floor.data)
    addon.collection.objects.link(twin)
    _assert_refused(addon, [floor], r"Object 'Floor' shares its mesh 'Floor' with 'Twin'")
    bpy.data.objects.remove(twin)
    empty = bpy.data.objects.new("Nothing", bpy.data.meshes.new("Nothing"))
    addon.collection.objects.link(empty)
    _assert_refused(addon, [floor, empty], r"Object 'Nothing' has an empty mesh")
    ball = _sphere()
    co = sd.mesh_positions(ball.data)
    bad = co.copy()
    bad[0, 2] = np.inf
    ball.data.vertices.foreach_set("co", bad.ravel())
    _assert_refused(addon, [floor, ball], r"Object 'Ball' has non-finite or overflowing vertex coordinates")
    ball.data.vertices[0].co.z = float("inf")  # Blender clamps this to FLT_MAX, still refused
    assert np.isfinite(sd.mesh_positions(ball.data)[0, 2])
    _assert_refused(addon, [floor, ball], r"Object 'Ball' has non-finite or overflowing")
    ball.data.vertices.foreach_set("co", co.ravel())
    bpy.context.view_layer.objects.active = ball
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        _assert_refused(addon, [floor, ball], r"Object 'Ball' is in Edit Mode")
        with pytest.raises(PRTBakeError, match="Object 'Ball' is in Edit Mode"):
            bake.clear_objects([ball])
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    assert not layout.has_transfer(floor.data) and not layout.has_transfer(ball.data)


def test_nan_in_an_occluder_is_refused_naming_it(addon):
    floor = _floor()
    ball = _sphere()
    ball.data.vertices[0].co.x = float("nan")
    _assert_refused(addon, [floor], r"Object 'Ball' has non-finite or overflowing vertex coordinates")


def test_library_linked_object_is_refused(addon, tmp_path):
    _sphere("LibBall")
    path = str(tmp_path / "lib.blend")
    bpy.data.libraries.write(path, {bpy.data.objects["LibBall"]})
    bpy.data.objects.remove(bpy.data.objects["LibBall"])
    with bpy.data.libraries.load(path, link=True) as (_src, dst):
        dst.objects = ["LibBall"]
    linked = dst.objects[0]
    addon.collection.objects.link(linked)
    floor = _floor()
    _assert_refused(addon, [floor, linked], r"Object 'LibBall': its mesh 'LibBall' is linked from")
    with pytest.raises(PRTBakeError, match="linked from a library"):
        bake.clear_objects([linked])


# --------------------------------------------------------------------------- clear, staleness, undo


def test_clear_objects(addon):
    floor = _floor()
    ball = _sphere()
    bake.bake_objects(addon, [floor, ball], settings={"order": 2, "transfer": "UNSHADOWED"})
    assert bake.clear_objects([floor, ball]) == ["Floor", "Ball"]
    assert not layout.has_transfer(floor.data) and not layout.has_transfer(ball.data)
    assert not [a.name for a in floor.data.attributes if a.name.startswith("prt_")]
    assert bake.clear_objects([floor]) == []


def test_staleness_follows_object_mesh_and_occluder_changes(addon):
    floor = _floor()
    ball = _sphere()
    bake.bake_objects(addon, [floor, ball], settings=SHADOWED)
    assert bake.staleness(addon, floor, layout.read_meta(floor.data)) is None
    bpy.ops.object.light_add(type="POINT", location=(0, 0, 3))
    bpy.context.object.location.x = 1.0
    bpy.context.view_layer.update()
    assert bake.staleness(addon, floor, layout.read_meta(floor.data)) is None  # lights don't matter
    ball.location.x += 0.25
    bpy.context.view_layer.update()
    assert "moved" in bake.staleness(addon, ball, layout.read_meta(ball.data))
    assert "casts shadows on it" in bake.staleness(addon, floor, layout.read_meta(floor.data))
    ball.location.x -= 0.25
    floor.data.vertices[0].co.z += 0.1
    floor.data.update()
    bpy.context.view_layer.update()
    assert "mesh changed" in bake.staleness(addon, floor, layout.read_meta(floor.data))


def test_undo_and_redo_after_bake(addon):
    """Headless undo works with the bpy module once steps are pushed (ed.undo_push)."""
    floor = _floor()
    bpy.ops.ed.undo_push(message="before bake")
    bake.bake_objects(addon, [floor], settings=SHADOWED)
    baked = _transfer(bpy.data.objects["Floor"])
    bpy.ops.ed.undo_push(message="PRT bake")
    assert bpy.ops.ed.undo() == {"FINISHED"}
    assert not layout.has_transfer(bpy.data.objects["Floor"].data)
    assert bpy.ops.ed.redo() == {"FINISHED"}
    assert np.array_equal(_transfer(bpy.data.objects["Floor"]), baked)


# --------------------------------------------------------------------------- the three phases


class _NoBlender:
    """Stands in for ``bpy.data``, ``bpy.context`` and ``bpy.ops``: any use raises."""

    def __init__(self, name):
        self._name = name

    def __getattr__(self, attr):
        raise AssertionError(f"compute_bake used bpy.{self._name}.{attr}")


def test_compute_bake_touches_no_blender_data(addon, monkeypatch):
    import threading

    floor = _floor(cuts=4)
    ball = _sphere()
    reference = bake.bake_objects(addon, [floor, ball], settings=SHADOWED)
    expected = [_transfer(floor).tobytes(), _transfer(ball).tobytes()]
    bake.clear_objects([floor, ball])
    prepared = bake.prepare_bake(addon, [floor, ball], settings=SHADOWED)
    # Every Blender ID the preparation saw is freed (touching one raises ReferenceError), and
    # bpy.data / bpy.context / bpy.ops raise on any use; the computation runs on another thread.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with pytest.raises(ReferenceError):
        prepared.arrays.objects[0].obj.name
    out = {}
    with monkeypatch.context() as guard:
        for name in ("data", "context", "ops"):
            guard.setattr(bpy, name, _NoBlender(name))

        def work():
            try:
                out["computed"] = bake.compute_bake(prepared)
            except BaseException as exc:  # noqa: BLE001 - handed to the main thread's assertion
                out["error"] = exc

        worker = threading.Thread(target=work)
        worker.start()
        worker.join(60.0)
    assert "error" not in out, out.get("error")
    (part,) = out["computed"].parts
    assert part.rays == reference.rays > 0
    got = [sd.object_transfer(piece, part.transfer, part.rows).tobytes() for piece in prepared.arrays.objects]
    assert got == expected  # bit for bit what the blocking bake stored


def test_shards_of_rows_combine_into_the_same_bake(addon):
    floor = _floor(cuts=4)
    ball = _sphere()
    bpy.ops.mesh.primitive_cube_add(location=(1.5, 0.0, 0.5), size=0.5)
    box = bpy.context.object
    objects = [floor, ball, box]
    reference = bake.bake_objects(addon, objects, settings=SHADOWED)
    expected = [_transfer(ob).tobytes() for ob in objects]
    bake.bake_objects(addon, objects, settings={"order": 2, "transfer": "UNSHADOWED"})
    before = [_state(ob) for ob in objects]
    last = addon.prt.last_bake
    prepared = bake.prepare_bake(addon, objects, settings=SHADOWED)
    assert [_state(ob) for ob in objects] == before  # preparing changes nothing
    receivers = prepared.arrays.receivers
    # Three interleaved, unsorted subsets: a receiver's values must not depend on its company.
    shards = [bake.compute_bake(prepared, rows=receivers[k::3][::-1]) for k in range(3)]
    with pytest.raises(PRTBakeError, match="does not cover every receiver"):
        bake.commit_bake(addon, prepared, bake.ComputedBake.combine(shards[:2]))
    with pytest.raises(PRTBakeError, match="does not cover every receiver"):
        bake.commit_bake(addon, prepared, bake.ComputedBake.combine(shards + shards[:1]))
    assert [_state(ob) for ob in objects] == before and addon.prt.last_bake == last
    with pytest.raises(PRTBakeError, match="must be receiver rows"):
        bake.compute_bake(prepared, rows=[len(prepared.arrays.positions) + 5])
    report = bake.commit_bake(addon, prepared, bake.ComputedBake.combine(shards))
    assert [_transfer(ob).tobytes() for ob in objects] == expected
    assert report.rays == reference.rays == sum(o.rays for o in report.objects)
    assert sum(o.skipped for o in report.objects) == sum(o.skipped for o in reference.objects)
    for o, r in zip(report.objects, reference.objects):
        assert o.rays == (o.receivers - o.skipped) * SHADOWED["samples"]
        assert (o.stderr_mean_rel, o.stderr_max_rel) == (r.stderr_mean_rel, r.stderr_max_rel)
    assert json.loads(addon.prt.last_bake)["rays"] == reference.rays


def test_commit_refuses_an_object_deleted_after_preparing(addon):
    floor = _floor()
    ball = _sphere()
    bake.bake_objects(addon, [floor, ball], settings={"order": 2, "transfer": "UNSHADOWED"})
    before = _state(floor)
    prepared = bake.prepare_bake(addon, [floor, ball], settings=SHADOWED)
    computed = bake.compute_bake(prepared)
    bpy.data.objects.remove(ball)
    with pytest.raises(PRTBakeError, match="Object 'Ball' was deleted during the bake; nothing was written."):
        bake.commit_bake(addon, prepared, computed)
    assert _state(floor) == before


def test_shells_go_through_the_bake_phases_and_the_report(addon):
    """``shells`` from the settings to the core, the layout (version 2) and the report; a K = 1
    bake is version 1 with no shell keys; an UNSHADOWED one has no shells whatever K."""
    floor, ball = _floor(cuts=4), _sphere()
    report = bake.bake_objects(addon, [floor, ball], settings={**SHADOWED, "shells": 3})
    meta = layout.read_meta(floor.data)
    assert meta["layout_version"] == 2 and meta["shells"] == 3 and len(meta["shell_radii"]) == 2
    assert report.shells == 3 and report.shell_radii == list(meta["shell_radii"]) and report.shell_top == meta["shell_top"]
    assert json.loads(addon.prt.last_bake)["settings"]["shells"] == 3
    shells_t, radii, top = layout.read_shells(floor.data)
    assert shells_t.shape[1] == 3 and np.array_equal(shells_t[:, -1], layout.read_transfer(floor.data)[0])
    assert np.all(shells_t[:, 0, 0] >= shells_t[:, -1, 0] - 1e-6)  # nearer shells see less occlusion
    one = bake.bake_objects(addon, [floor, ball], settings={**SHADOWED, "shells": 1})
    meta1 = layout.read_meta(floor.data)
    assert meta1["layout_version"] == 1 and "shells" not in meta1 and one.shells == 1
    assert not [a.name for a in floor.data.attributes if a.name.startswith("prt_s")]
    bake.bake_objects(addon, [floor], settings={**SHADOWED, "transfer": "UNSHADOWED", "shells": 3})
    assert layout.read_meta(floor.data)["layout_version"] == 1
    with pytest.raises(PRTBakeError, match="distance shells must be between 1 and 8"):
        bake.bake_objects(addon, [floor], settings={**SHADOWED, "shells": 9})
