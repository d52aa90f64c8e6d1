"""Near-light bounces in the preview (issue 12 part 2): bake-side operator, handler, node tree.

The fast tests bake a small box; the slow ones compare the open box at order 6 with Cycles'
DIFFUSE bakes (direct, indirect, total), before and after moving the light without re-baking, and
the Sun-lit box (whose bounces stay in the interreflected transfer: ``prt_bounce`` is zero there).
"""

import math
import os

import bpy
import numpy as np
import pytest

from prt_addon.core import shells as core_shells

D2I = {"transfer": "INTERREFLECTED", "order": 6, "samples": 128, "bounces": 8, "seed": 0}


def bake_d2i(scene, objects, shells=3, **settings):
    from prt_addon.blender import bake

    config = dict(D2I, **settings)
    prepared = bake.prepare_bake(scene, objects, settings=config)
    prepared.settings["shells"] = shells  # until scene.prt.shells exists on this branch
    return bake.commit_bake(scene, prepared, bake.compute_bake(prepared))


def bounce_values(ob):
    attr = ob.data.attributes["prt_bounce"]
    v = np.empty(len(attr.data) * 4, dtype=np.float32)
    attr.data.foreach_get("color", v)
    return v.reshape(-1, 4)[:, :3].astype(np.float64)


def small_box(addon, cuts=(12, 6)):
    import scenes

    spec = scenes.open_box_scene(floor_cuts=cuts[0], wall_cuts=cuts)
    return spec, [bpy.data.objects[n] for n in spec.receivers]


def test_bake_stores_the_operator_and_the_handler_follows_the_light(addon):
    from prt_addon.blender import bounce_preview, handlers, node_group

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake_d2i(scene, objs, order=3)  # 3 + 3 × 3 shell attributes + prt_bounce: EEVEE's GPU path
    group = scene[bounce_preview.SCENE_KEY]
    assert len(group.keys()) == 1
    key = list(group.keys())[0]
    for ob in objs:
        assert ob.data[bounce_preview.MESH_KEY]["key"] == key
        assert bounce_preview.has_bounce(ob)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    name = node_group.group_name(3, 1, 1, "none", 3, 3) + " bounce"
    assert name in bpy.data.node_groups
    tree = bpy.data.node_groups[name]
    assert tree.nodes["prt_bounce"].attribute_name == "prt_bounce"
    first = np.concatenate([bounce_values(ob) for ob in objs])
    assert first.min() >= 0.0 and first.max() > 0.0
    # nothing moved: no write at all
    writes = bounce_preview.stats["writes"]
    bpy.context.view_layer.update()
    bpy.context.view_layer.update()
    assert bounce_preview.stats["writes"] == writes
    # the light moves: new values, the same as a direct evaluation at the new position
    light = bpy.data.objects[spec.light]
    light.location = (-0.9, 1.1, 0.6)
    bpy.context.view_layer.update()
    assert bounce_preview.stats["writes"] == writes + len(objs)
    moved = np.concatenate([bounce_values(ob) for ob in objs])
    assert not np.allclose(moved, first)
    # a Sun adds no near-light bounce (its bounces are in prt_t*)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    scene.collection.objects.link(sun)
    bpy.context.view_layer.update()
    assert np.allclose(np.concatenate([bounce_values(ob) for ob in objs]), moved, atol=1e-7)
    # DISTANT model: Point lights go through prt_t*, the bounce attribute is zero
    scene.prt.light_model = "DISTANT"
    bpy.context.view_layer.update()
    assert np.all(np.concatenate([bounce_values(ob) for ob in objs]) == 0.0)
    assert handlers.stats["calls"] > 0


def test_operator_built_on_the_compute_thread_and_at_commit_for_shards(addon):
    from prt_addon.blender import bake, bounce_preview

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    prepared = bake.prepare_bake(scene, objs, settings=D2I)
    prepared.settings["shells"] = 3
    whole = bake.compute_bake(prepared)
    assert whole.bounce is not None  # built by compute_bake (the modal bake's worker thread)
    bake.commit_bake(scene, prepared, whole)
    key = objs[0].data[bounce_preview.MESH_KEY]["key"]
    rows = prepared.arrays.receivers
    shards = [bake.compute_bake(prepared, rows=rows[: len(rows) // 2]), bake.compute_bake(prepared, rows=rows[len(rows) // 2:])]
    assert all(getattr(c, "bounce", None) is None for c in shards)
    bake.commit_bake(scene, prepared, bake.ComputedBake.combine(shards))  # built at commit: the same operator
    assert objs[0].data[bounce_preview.MESH_KEY]["key"] == key
    assert list(scene[bounce_preview.SCENE_KEY].keys()) == [key]


def test_operator_from_the_bakes_own_hits_equals_the_retrace(addon):
    """The swap point: ``TransferBake.hits``/``shells`` (the contract with core.transfer), made
    here from the reference functions, give the same operator as the re-trace."""
    from types import SimpleNamespace

    from prt_addon.blender import bake, bounce_preview

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    prepared = bake.prepare_bake(scene, objs[:3], settings=D2I)  # the last wall only occludes
    prepared.settings["shells"] = 3
    arrays = prepared.arrays
    retraced = bounce_preview.build(arrays, prepared.settings, 3)
    p, n, t = arrays.positions, arrays.normals, arrays.triangles
    baked_rows = np.flatnonzero(np.any(n != 0.0, axis=1))  # INTERREFLECTED: every triangle vertex
    assert baked_rows.size > arrays.receivers.size
    rows, counts, prim, u, v = [], [], [], [], []
    for rec in core_shells.trace_hits(p, n, t, 128, seed=0, receivers=baked_rows, order=6):
        rows.append(rec["ids"])
        counts.append(rec["front"].sum(axis=1))
        r, s = np.nonzero(rec["front"])
        prim.append(rec["prim"][r, s])
        u.append(rec["u"][r, s])
        v.append(rec["v"][r, s])
    diag = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
    radii = core_shells.shell_radii(diag, 3)
    fake = SimpleNamespace(hits=tuple(np.concatenate(x) for x in (rows, counts, prim, u, v)),
                           shells=core_shells.shell_transfer_reference(p, n, t, 6, 128, radii, seed=0,
                                                                       receivers=arrays.receivers),
                           shell_radii=radii[:-1], shell_top=diag)
    computed = SimpleNamespace(baked=fake)
    from_bake = bounce_preview.build(arrays, prepared.settings, 3, computed)
    for name, value in retraced["scene"].items():
        assert np.allclose(from_bake["scene"][name], value, rtol=1e-6, atol=1e-9), name
    assert np.array_equal(from_bake["idx"], retraced["idx"])


def test_operator_built_in_pieces_is_the_same(addon, monkeypatch):
    from prt_addon.blender import bake, bounce_preview
    from prt_addon.core import bounce as core_bounce

    spec, objs = small_box(addon)
    scenes_ = __import__("scenes")
    scenes_.set_albedo(objs[1], (0.9, 0.2, 0.1))  # coloured: (nnz, 3) data
    prepared = bake.prepare_bake(bpy.context.scene, objs, settings=D2I)
    a = prepared.arrays
    recv = np.flatnonzero(np.any(a.normals != 0.0, axis=1))

    def records():
        return core_shells.trace_hits(a.positions, a.normals, a.triangles, 128, seed=0, receivers=recv, order=6,
                                      chunk_rays=128 * 40)  # many records

    whole = core_bounce.operator_from_hits(records(), recv, 128, a.triangles, a.albedo, len(a.positions))
    monkeypatch.setattr(bounce_preview, "HITS_PER_PIECE", 5000)
    made = []
    real = core_bounce.build_operator
    monkeypatch.setattr(core_bounce, "build_operator", lambda *args: made.append(1) or real(*args))
    pieces = bounce_preview._chunked_operator(records(), recv, 128, a.triangles, a.albedo, len(a.positions))
    assert len(made) > 3 and whole.data.ndim == 2
    for name in ("receivers", "indptr", "indices", "data"):
        assert np.array_equal(getattr(pieces, name), getattr(whole, name)), name


def test_saved_and_reopened_file_shades_the_same(addon, tmp_path):
    from prt_addon.blender import bounce_preview

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake_d2i(scene, objs)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    before = {ob.name: bounce_values(ob) for ob in objs}
    path = str(tmp_path / "d2i.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    for name, values in before.items():
        ob = bpy.data.objects[name]
        ob.data.attributes.remove(ob.data.attributes["prt_bounce"])  # recomputed from the sidecar
    bounce_preview.forget()
    assert bounce_preview.write(scene) == len(before)
    for name, values in before.items():
        assert np.array_equal(bounce_values(bpy.data.objects[name]), values)
    # the light moves after the reload: the handler still follows it
    bpy.data.objects[spec.light].location = (-0.9, 1.1, 0.6)
    bpy.context.view_layer.update()
    after = np.concatenate([bounce_values(bpy.data.objects[n]) for n in before])
    assert not np.allclose(after, np.concatenate(list(before.values())))


def test_undo_and_rebake_without_bounces(addon):
    from prt_addon.blender import bake, bounce_preview, handlers

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake_d2i(scene, objs)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    handlers.on_undo()
    assert not bounce_preview._cache
    bpy.data.objects[spec.light].location = (-0.9, 1.1, 0.6)
    bpy.context.view_layer.update()  # re-checks after the undo, reads the sidecar again
    assert bounce_preview._cache
    # Clear Bake on one object drops its data; a bake without shells drops the rest
    bake.clear_objects([objs[0]])
    assert bounce_preview.MESH_KEY not in objs[0].data and "prt_bounce" not in objs[0].data.attributes
    assert len(scene[bounce_preview.SCENE_KEY].keys()) == 1  # the other objects still use it
    bake.bake_objects(scene, objs, settings=dict(D2I, shells=1))
    assert not any(bounce_preview.MESH_KEY in ob.data for ob in objs)
    assert not any("prt_bounce" in ob.data.attributes for ob in objs)
    assert len(scene[bounce_preview.SCENE_KEY].keys()) == 0
    bpy.context.view_layer.update()
    assert not any(t.name.endswith(" bounce") for t in bpy.data.node_groups)


def test_scene_without_bounces_is_unchanged(addon):
    from prt_addon.blender import bake, bounce_preview

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake.bake_objects(scene, objs, settings=dict(D2I, transfer="SHADOWED"))
    scene.prt.preview = True
    bpy.context.view_layer.update()
    assert bounce_preview.SCENE_KEY not in scene
    assert not any(bounce_preview.MESH_KEY in ob.data or "prt_bounce" in ob.data.attributes for ob in objs)
    assert not any(t.name.endswith(" bounce") for t in bpy.data.node_groups)
    assert bounce_preview.write(scene) == 0


def test_frame_change_follows_an_animated_light(addon):
    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake_d2i(scene, objs)
    scene.prt.preview = True
    light = bpy.data.objects[spec.light]
    light.location = (-0.9, 1.1, 0.6)
    bpy.context.view_layer.update()
    expected = np.concatenate([bounce_values(ob) for ob in objs])
    light.location = (0.5, 0.3, 1.2)
    light.keyframe_insert("location", frame=1)
    light.location = (-0.9, 1.1, 0.6)
    light.keyframe_insert("location", frame=10)
    scene.frame_set(1)
    at_one = np.concatenate([bounce_values(ob) for ob in objs])
    scene.frame_set(10)  # frame_change_post: the evaluated light's position
    assert np.allclose(np.concatenate([bounce_values(ob) for ob in objs]), expected, atol=1e-6)
    assert not np.allclose(at_one, expected)


def test_animation_render_shows_each_frames_bounce(addon, tmp_path):
    """A Cycles animation render (frame_change_post on the render's depsgraph) shows the bounce of
    the frame being rendered: each frame equals a still render with the light standing there."""
    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake_d2i(scene, objs, order=3)  # the GPU path, which reads prt_bounce (order 6 with shells: CPU)
    light = bpy.data.objects[spec.light]
    light.location = (0.5, 0.3, 1.2)
    light.keyframe_insert("location", frame=1)
    light.location = (-0.9, 1.1, 0.6)
    light.keyframe_insert("location", frame=3)
    scene.frame_start, scene.frame_end = 1, 3
    scene.prt.preview = True
    scene.render.engine = "CYCLES"
    scene.cycles.samples, scene.cycles.device = 1, "CPU"
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.render.resolution_percentage = 100
    scene.cycles.filter_width = 0.01
    scene.cycles.use_denoising = False
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    cam.location = (0.0, 0.0, 5.0)
    cam.data.type, cam.data.ortho_scale = "ORTHO", 3.6
    scene.collection.objects.link(cam)
    scene.camera = cam

    def pixels(path):
        img = bpy.data.images.load(path)
        try:
            return np.array(img.pixels[:], dtype=np.float32).reshape(16, 16, 4)[..., :3]
        finally:
            bpy.data.images.remove(img)

    scene.render.filepath = str(tmp_path / "anim_")
    scene.frame_set(2)  # the UI stands on another frame than the ones checked
    bpy.ops.render.render(animation=True)
    for frame in (1, 3):
        scene.frame_set(frame)
        still = str(tmp_path / f"still_{frame}.exr")
        scene.render.filepath = still
        bpy.ops.render.render(write_still=True)
        anim = pixels(str(tmp_path / f"anim_{frame:04d}.exr"))
        assert np.abs(anim - pixels(still)).max() <= 1e-5 * max(1.0, float(anim.max())), frame
        floor = objs[0]
        saved = bounce_values(floor)
        floor.data.attributes["prt_bounce"].data.foreach_set("color", np.zeros(4 * len(saved), np.float32))
        floor.data.update_tag()
        bpy.ops.render.render(write_still=True)
        assert np.abs(anim - pixels(still)).max() > 1e-3  # the bounce is visible in the image


def test_coloured_albedo_gets_one_operator_per_channel(addon):
    import scenes
    from prt_addon.blender import bounce_preview

    spec, objs = small_box(addon)
    scenes.set_albedo(objs[1], (0.9, 0.2, 0.1))
    scene = bpy.context.scene
    report = bake_d2i(scene, objs)
    assert any("one operator per colour channel" in note for note in report.notes)
    op = bounce_preview._operator(objs[0].data[bounce_preview.MESH_KEY]["key"])
    assert op["Qc"].shape[0] == 3 and op["src_alpha"].shape[0] == 3
    scene.prt.preview = True
    bpy.context.view_layer.update()
    floor = bounce_values(objs[0])
    assert floor[:, 0].sum() > floor[:, 2].sum() > 0.0  # the red wall bounces red onto the floor


def test_cpu_preview_adds_the_bounce_before_the_albedo(addon, monkeypatch):
    from prt_addon.blender import bounce_preview, cpu_preview

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake_d2i(scene, objs)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    bpy.data.objects[spec.light].location = (-0.9, 1.1, 0.6)
    bpy.context.view_layer.update()
    floor = objs[0]
    with_bounce = cpu_preview.cpu_shade(scene, floor)
    # the same shading with the bounce term left out (the Point lights still read the direct
    # shells alone, as they do whenever the object has bounces)
    monkeypatch.setattr(bounce_preview, "add_cpu", lambda scene, ob, shaded, *a, **k: shaded)
    plain = cpu_preview.cpu_shade(scene, floor)
    assert np.allclose(with_bounce - plain, 0.8 * bounce_values(floor), atol=1e-5)


def test_node_tree_adds_the_bounce_before_the_albedo(addon):
    """A Cycles EMIT bake of the preview equals the CPU shading ρ·(max(0, Σ L·T) + prt_bounce)."""
    from prt_addon.blender import cpu_preview
    from tests.test_preview import bake as emit_bake
    from tests.test_preview import cycles, rel_err

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake_d2i(scene, objs)
    scene.prt.preview = True
    bpy.data.objects[spec.light].location = (-0.9, 1.1, 0.6)
    bpy.context.view_layer.update()
    floor = objs[0]
    cycles(scene)
    got = emit_bake(bpy, floor)
    with_bounce = cpu_preview.cpu_shade(scene, floor)
    plain = with_bounce - 0.8 * bounce_values(floor)
    assert np.abs(with_bounce - plain).max() > 0.02 * with_bounce.max()
    # the bake's points are inset by ~1.5e-4 of the spacing (tests/test_preview.py)
    assert rel_err(got, with_bounce).max() < 5e-3
    assert rel_err(got, plain).max() > 2e-2


def test_a_lone_plane_and_a_scene_without_occluders(addon):
    """Nothing to bounce off: a zero bounce; nothing casting shadows: no operator at all."""
    import scenes
    from prt_addon.blender import bounce_preview

    scene = bpy.context.scene
    plane = scenes.add_grid(scene, "Plane", 2.0, 6)
    scenes.add_point_light(scene, "Lamp", (0.0, 0.0, 1.0), 0.1, 100.0)
    bake_d2i(scene, [plane])
    scene.prt.preview = True
    bpy.context.view_layer.update()
    assert np.all(bounce_values(plane) == 0.0)
    plane.visible_camera = plane.visible_shadow = False  # receiver only: no triangles occlude
    bpy.context.view_layer.update()
    bake_d2i(scene, [plane])
    assert not bounce_preview.has_bounce(plane)


# --------------------------------------------------------------------------- Cycles (slow)


def _rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.slow
def test_open_box_near_light_bounces_match_cycles(addon):
    """Order 6, K = 3 shells, 256 rays, 8 bounces; Cycles 256 spp (its own indirect noise is
    about 9.6 % there: 4.8 % at 1024 spp, docs/local_lights.md)."""
    import scenes
    from prt_addon.blender import bounce_preview, scene_lights, scene_data

    spec = scenes.open_box_scene()
    scene = bpy.context.scene
    objs = [bpy.data.objects[n] for n in spec.receivers]
    light = bpy.data.objects[spec.light]
    locations = ((0.5, 0.3, 1.2), (-0.9, 1.1, 0.6))
    truth = []
    for location in locations:  # Cycles first: the preview's Emission materials would bake black
        light.location = location
        scene.cycles.seed = 1
        both = scenes.cycles_diffuse_bake(scene, objs, samples=256, indirect=True, bounces=8)
        direct = scenes.cycles_diffuse_bake(scene, objs, samples=256, indirect=False)
        truth.append((np.concatenate([direct[o.name][:, 0] for o in objs]),
                      np.concatenate([both[o.name][:, 0] for o in objs])))
    light.location = locations[0]
    bpy.context.view_layer.update()
    bake_d2i(scene, objs, samples=256)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    # direct light at every vertex from the reference shells (what the node tree computes with
    # the distance-aware transfer), the bounce from the handler's attribute
    depsgraph = bpy.context.evaluated_depsgraph_get()
    arrays = scene_data.extract(depsgraph, objs)
    p, n, t = arrays.positions, arrays.normals, arrays.triangles
    op = bounce_preview._operator(objs[0].data[bounce_preview.MESH_KEY]["key"])
    tr = core_shells.shell_transfer_reference(p, n, t, 6, 256, np.concatenate([op["radii"], [np.inf]]), seed=0)
    rows = np.concatenate([piece.element_rows for piece in arrays.objects])
    from prt_addon.blender import layout

    stored = [layout.read_transfer(ob.data)[0].copy() for ob in objs]
    for location, (g_dir, g_tot) in zip(locations, truth):
        light.location = location
        bpy.context.view_layer.update()  # the handler, no re-bake
        sphere = scene_lights.collect(scene, 6).spheres[0]
        e_d = np.maximum(core_shells.local_shell_sum(tr, p, n, sphere, op["knots"])[:, 0], 0.0)[rows]
        b = np.concatenate([bounce_values(ob)[:, 0] for ob in objs])
        g_ind = g_tot - g_dir
        errs = _rel(e_d, g_dir), _rel(b, g_ind), _rel(e_d + b, g_tot)
        print(f"light at {location}: direct {100 * errs[0]:.1f} %, indirect {100 * errs[1]:.1f} %, "
              f"total {100 * errs[2]:.1f} %, indirect mean ratio {b.mean() / g_ind.mean():.3f}")
        assert errs[0] < 0.2 and errs[1] < 0.2 and errs[2] < 0.2
        assert abs(b.mean() / g_ind.mean() - 1.0) < 0.1
    for ob, before in zip(objs, stored):  # no re-bake
        np.testing.assert_array_equal(layout.read_transfer(ob.data)[0], before)


CYCLES_SUN_SAMPLES = 2048  # Cycles' own noise on the indirect: 5.5 % at 512 samples, ~2.8 % here


@pytest.mark.slow
def test_sun_lit_box_bounces_stay_in_the_interreflected_transfer(addon):
    """A Sun's bounces come from prt_t* (exact for distant light); D2I adds nothing for it."""
    import scenes
    from prt_addon.blender import layout, scene_data
    from prt_addon.core import sh
    from prt_addon.core.transfer import bake_transfer

    strength, angle = 3.0, math.radians(40.0)
    spec, direction = scenes.sun_box_scene(strength=strength, angle=angle)
    scene = bpy.context.scene
    walls = [bpy.data.objects[name] for name in spec.receivers]
    scene.cycles.seed = 1
    both = scenes.cycles_diffuse_bake(scene, walls, samples=CYCLES_SUN_SAMPLES, indirect=True, bounces=8)
    direct = scenes.cycles_diffuse_bake(scene, walls, samples=CYCLES_SUN_SAMPLES, indirect=False)
    bake_d2i(scene, walls, order=8, samples=1024, seed=3)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    assert all(np.all(bounce_values(ob) == 0.0) for ob in walls)
    g_ind = np.concatenate([both[o.name] - direct[o.name] for o in walls])[:, 0]
    arrays = scene_data.extract(bpy.context.evaluated_depsgraph_get(), walls)
    shadowed = bake_transfer(arrays.positions, arrays.normals, arrays.triangles, order=8, samples=1024,
                             seed=3).transfer
    sin_a = math.sin(angle / 2)
    l_sun = sh.sphere_light_coeffs(direction, sin_a, 8, radiance=strength / (math.pi * sin_a**2))
    inter = np.concatenate([layout.read_transfer(ob.data)[0] for ob in walls])
    rows = np.concatenate([piece.element_rows for piece in arrays.objects])
    ours = (inter - shadowed[rows]) @ l_sun
    err = _rel(ours, g_ind)
    print(f"Sun-lit box indirect: {100 * err:.1f} % (Cycles' own noise about 2.8 % at {CYCLES_SUN_SAMPLES} spp)")
    # measured 4.0 % on Blender 5.0.1 and 6.7 % on 4.2.23, whose Cycles bakes this indirect light
    # differently (our bake is the same there; 6.7 % also at 512 spp): 7.5 % holds on every release
    # of the matrix, under tests/test_interreflection_cycles.py's 9 % for the same transfer
    assert err < 0.075


def test_the_eevee_warning_and_the_preview_count_prt_bounce_alike(addon):
    """One count (``preview.attribute_budget``) for the panel's EEVEE_LIMIT warning and the
    preview's CPU fallback, ``prt_bounce`` included: order 4 with 3 shells (Interreflected) and
    bounces needs 4 + 3 × 4 + 1 = 17 attributes in both."""
    from prt_addon.blender import preview, records, warnings

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake_d2i(scene, objs, order=4)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    floor = objs[0]
    assert preview.attribute_budget(floor, 4, 1, 3)[0] == 17
    assert "needs 17 geometry attributes" in records.messages[floor.name]
    found = [w for w in warnings.collect(scene) if w.kind == "EEVEE_LIMIT" and w.object_name == floor.name]
    assert found and "needs 17 attributes" in found[0].message


def test_an_area_light_feeds_the_near_light_bounces(addon):
    """Area lights take the shells, so they feed ``prt_bounce`` like Point lights (before, they
    were left out): adding a panel in the box raises the bounce, moving it changes it, and with
    the Point light at 0 W the bounce is the panel's alone, still lit."""
    from prt_addon.blender import bounce_preview

    spec, objs = small_box(addon)
    scene = bpy.context.scene
    bake_d2i(scene, objs, order=3)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    first = np.concatenate([bounce_values(ob) for ob in objs])
    bpy.ops.object.light_add(type="AREA", location=(0.3, -0.2, 1.5))
    panel = bpy.context.active_object
    panel.data.size, panel.data.energy = 0.6, 400.0
    writes = bounce_preview.stats["writes"]
    bpy.context.view_layer.update()
    assert bounce_preview.stats["writes"] > writes
    with_panel = np.concatenate([bounce_values(ob) for ob in objs])
    assert with_panel.min() >= 0.0 and with_panel.sum() > 1.2 * first.sum()
    panel.location = (-0.6, 0.5, 1.0)
    bpy.context.view_layer.update()
    assert not np.allclose(np.concatenate([bounce_values(ob) for ob in objs]), with_panel)
    bpy.data.objects[spec.light].data.energy = 0.0
    bpy.context.view_layer.update()
    alone = np.concatenate([bounce_values(ob) for ob in objs])
    assert alone.max() > 0.0
