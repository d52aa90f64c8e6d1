"""Preview handlers: exact registration, skip when nothing changed, re-entrancy, load/undo."""

import bpy
import numpy as np
import pytest

from prt_addon.blender import cpu_preview, node_group
from tests.test_preview import bake, point, preview_scene, rel_err

NAMES = ("depsgraph_update_post", "frame_change_post", "load_post", "undo_post", "redo_post")


def handler_lists():
    return {n: list(getattr(bpy.app.handlers, n)) for n in NAMES}


def test_register_unregister_leave_nothing_behind(empty_scene):
    import prt_addon
    from prt_addon.blender import handlers

    before = handler_lists()
    for _ in range(2):  # registering twice must not add twice
        prt_addon.register()
        now = handler_lists()
        for n in NAMES:
            ours = [h for h in now[n] if getattr(h, "__module__", "") == handlers.__name__]
            assert len(ours) == 1, n
        prt_addon.unregister()
        assert handler_lists() == before


def update():
    """``view_layer.update()`` (which runs depsgraph_update_post) → what the handler did."""
    from prt_addon.blender import handlers

    before = dict(handlers.stats)
    bpy.context.view_layer.update()
    delta = {k: handlers.stats[k] - before[k] for k in ("skipped", "writes", "rebuilds")}
    return [k for k, v in delta.items() if v] or ["none"]


def test_skip_when_nothing_changed_and_values_path(addon):
    from prt_addon.blender import handlers

    scene = addon
    preview_scene(bpy, scene, 3, "DISTANT", 1, subdiv=4)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    assert handlers.sync(scene) == "skip"
    assert update() in (["skipped"], ["none"])
    lamp = next(o for o in scene.objects if o.type == "LIGHT")
    lamp.location.z += 0.5
    assert "writes" in update()  # DISTANT: the per-object projection is rewritten
    assert handlers.sync(scene) == "skip"
    rebuilds = handlers.stats["rebuilds"]
    scene.prt.light_model = "LOCAL"  # the property's update syncs: the group changes
    assert handlers.stats["rebuilds"] == rebuilds + 1
    assert handlers.sync(scene) == "skip"
    lamp.location.z += 0.5
    assert "writes" not in update()  # LOCAL: drivers carry Point lights, no Python work
    assert handlers.sync(scene) == "skip"
    scene.world.node_tree.nodes["Background"].inputs["Strength"].default_value = 3.0
    assert "writes" in update()  # the World is distant light in both models


def test_reentrant_call_is_dropped(addon, monkeypatch):
    from prt_addon.blender import handlers

    scene = addon
    preview_scene(bpy, scene, 2, "DISTANT", 1, subdiv=3)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    inner = []
    real = cpu_preview.write_distant

    def nested(*a, **k):
        inner.append(handlers.sync(scene))
        return real(*a, **k)

    monkeypatch.setattr(cpu_preview, "write_distant", nested)
    next(o for o in scene.objects if o.type == "LIGHT").location.x += 1.0
    assert "writes" in update()
    assert inner == ["off"]  # the nested call returned at once
    assert not handlers._busy


def test_adding_hiding_deleting_lights_updates_shading(addon):
    scene = addon
    ob, field, (lamp,) = preview_scene(bpy, scene, 3, "LOCAL", 1, subdiv=4, with_world=False)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    one = bake(bpy, ob)
    second = point(bpy, (-1.0, 1.0, 1.0), power=200.0)
    bpy.context.view_layer.update()
    two = bake(bpy, ob)
    assert np.all(two >= one - 1e-6) and (two - one).max() > 0.05
    assert node_group.group_name(3, 1, 2) in bpy.data.node_groups
    second.hide_render = True
    bpy.context.view_layer.update()
    np.testing.assert_allclose(bake(bpy, ob), one, rtol=1e-5, atol=1e-7)
    bpy.data.objects.remove(lamp)
    second.hide_render = False
    bpy.context.view_layer.update()
    cpu = cpu_preview.cpu_shade(scene, ob)
    assert rel_err(bake(bpy, ob), cpu).max() < 5e-3  # inset bake points, see test_preview
    bpy.data.objects.remove(second)
    bpy.context.view_layer.update()
    assert not np.any(bake(bpy, ob))  # no lights, black World: black
    assert [g.name for g in bpy.data.node_groups if g.name.startswith(node_group.GROUP_PREFIX)] == \
        [node_group.group_name(3, 1, 0)]


def test_deleting_a_baked_object_while_live(addon):
    from prt_addon.blender import handlers, preview

    scene = addon
    ob, _, _ = preview_scene(bpy, scene, 3, "DISTANT", 1, subdiv=4)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    bpy.data.objects.remove(ob)
    bpy.context.view_layer.update()
    assert handlers.sync(scene) in ("skip", "rebuild")
    preview.set_enabled(scene, False)
    assert not [m for m in bpy.data.materials if preview.MATERIAL_KEY in m.keys()]
    assert not [g for g in bpy.data.node_groups if g.name.startswith(node_group.GROUP_PREFIX)]


def test_undo_and_load_forget_the_cache(addon):
    from prt_addon.blender import handlers

    scene = addon
    preview_scene(bpy, scene, 2, "LOCAL", 1, subdiv=3)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    assert handlers._state
    handlers.on_undo()
    assert not handlers._state
    assert handlers.sync(scene) == "rebuild"  # re-checked from scratch, nothing stale used


@pytest.mark.slow
@pytest.mark.parametrize("model", ["LOCAL", "DISTANT"])
def test_save_reload_with_and_without_addon(empty_scene, tmp_path, model):
    import prt_addon
    from prt_addon.blender import handlers

    prt_addon.register()
    try:
        scene = empty_scene
        ob, _, (lamp,) = preview_scene(bpy, scene, 4, model, 1, subdiv=5)
        scene.prt.preview = True
        bpy.context.view_layer.update()
        saved = bake(bpy, ob)
        path = str(tmp_path / "prt.blend")
        bpy.ops.wm.save_as_mainfile(filepath=path)

        # With the add-on: the preview is live again after loading (load_post re-syncs).
        bpy.ops.wm.open_mainfile(filepath=path)
        scene = bpy.context.scene
        ob = scene.objects["Floor"]
        np.testing.assert_allclose(bake(bpy, ob), saved, rtol=1e-6, atol=1e-9)
        assert handlers._state  # synced from load_post, no stale state from before the load
        scene.objects["Point"].location = (-1.0, 1.0, 1.2)
        bpy.context.view_layer.update()
        moved = bake(bpy, ob)
        assert np.abs(moved - saved).max() > 0.1 * saved.max()
        assert rel_err(moved, cpu_preview.cpu_shade(scene, ob)).max() < 5e-3  # inset, see test_preview
    finally:
        prt_addon.unregister()

    # Without the add-on: the file opens and renders the last saved state.
    bpy.ops.wm.open_mainfile(filepath=path)
    ob = bpy.context.scene.objects["Floor"]
    assert not hasattr(bpy.context.scene, "prt")
    np.testing.assert_allclose(bake(bpy, ob), saved, rtol=1e-6, atol=1e-9)


def test_hiding_a_light_in_the_viewport_removes_it(addon):
    scene = addon
    ob, _, (lamp,) = preview_scene(bpy, scene, 3, "LOCAL", 1, subdiv=4, with_world=False)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    lit = bake(bpy, ob)
    assert lit.max() > 0.05
    lamp.hide_set(True)  # the eye icon (view-layer visibility)
    bpy.context.view_layer.update()
    assert not np.any(bake(bpy, ob))
    assert node_group.group_name(3, 1, 0) in bpy.data.node_groups
    lamp.hide_set(False)
    lamp.hide_viewport = True  # disabled in viewports (monitor icon)
    bpy.context.view_layer.update()
    assert not np.any(bake(bpy, ob))
    lamp.hide_viewport = False
    bpy.context.view_layer.update()
    np.testing.assert_allclose(bake(bpy, ob), lit, rtol=1e-6, atol=1e-9)


def test_live_cpu_preview_for_every_object(addon):
    scene = addon
    ob, _, (lamp,) = preview_scene(bpy, scene, 4, "LOCAL", 1, subdiv=4)
    scene.prt.cpu_preview = True
    scene.prt.preview = True
    bpy.context.view_layer.update()

    def stored():
        a = ob.data.attributes[cpu_preview.CPU_ATTRIBUTE]
        v = np.empty(len(a.data) * 4, dtype=np.float32)
        a.data.foreach_get("color", v)
        return v.reshape(-1, 4)[:, :3]

    np.testing.assert_allclose(stored(), cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)
    lamp.location = (1.0, -1.0, 0.8)
    bpy.context.view_layer.update()
    np.testing.assert_allclose(stored(), cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)
    assert ob.material_slots[0].material.node_tree.nodes.get(node_group.GROUP_NODE) is not None  # GPU too
    scene.prt.cpu_preview = False  # its update syncs the preview
    assert cpu_preview.CPU_ATTRIBUTE not in ob.data.attributes


# --------------------------------------------------------------------------- CPU preview end to end


def _stored(ob):
    a = ob.data.attributes[cpu_preview.CPU_ATTRIBUTE]
    v = np.empty(len(a.data) * 4, dtype=np.float32)
    a.data.foreach_get("color", v)
    return v.reshape(-1, 4)[:, :3]


def _cpu_scene(addon, n=2):
    """``n`` floors at order 4 with *CPU Preview* on, one LOCAL Point light and the World."""
    from tests.test_preview import grid, write_affine

    scene = addon
    ob, _, (lamp,) = preview_scene(bpy, scene, 4, "LOCAL", 1, subdiv=16)
    others = []
    for k in range(1, n):
        other = grid(bpy, 8, name=f"Floor{k}")
        other.location = (5.0 * k, 0.0, 0.0)
        bpy.context.view_layer.update()
        write_affine(other, 4, seed=k)
        others.append(other)
    scene.prt.cpu_preview = True
    scene.prt.preview = True
    bpy.context.view_layer.update()
    return scene, [ob] + others, lamp


def test_light_moves_read_each_mesh_once_and_skip_unchanged_objects(addon, monkeypatch):
    """Issue 16 item 6: a light move reads no transfer (the cache holds it; before, every update
    read every attribute and the albedo of every polygon), and an object whose inputs did not
    change is not written again; a re-bake, an undo or a load reads afresh."""
    from prt_addon.blender import handlers, layout

    scene, (floor, other), lamp = _cpu_scene(addon)
    reads = []
    real = layout.read_transfer
    monkeypatch.setattr(layout, "read_transfer", lambda mesh: reads.append(mesh.name) or real(mesh))
    for k in range(3):
        lamp.location.x += 0.1
        bpy.context.view_layer.update()
        for ob in (floor, other):
            np.testing.assert_allclose(_stored(ob), cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)
    reads.clear()
    before = cpu_preview.stats["reads"]
    lamp.location.x += 0.1
    bpy.context.view_layer.update()
    assert reads == [] and cpu_preview.stats["reads"] == before
    # Moving one floor: with a LOCAL light only that floor's inputs changed.
    written = dict(cpu_preview.stats)
    other.location.y += 0.5
    bpy.context.view_layer.update()
    assert cpu_preview.stats["writes"] - written["writes"] == 1
    assert cpu_preview.stats["skips"] - written["skips"] == 1
    np.testing.assert_allclose(_stored(other), cpu_preview.cpu_irradiance(scene, other), rtol=1e-6)
    # A re-bake with the very same metadata (only the values differ) is read afresh (the cache
    # key samples the transfer; the handler's signatures cannot see such a change).
    from tests.test_preview import write_affine

    write_affine(floor, 4, seed=7)
    bpy.context.view_layer.update()
    before = cpu_preview.stats["reads"]
    assert cpu_preview.write_cpu(scene) == 1  # Floor1 unchanged: skipped
    assert cpu_preview.stats["reads"] == before + 1
    np.testing.assert_allclose(_stored(floor), cpu_preview.cpu_irradiance(scene, floor), rtol=1e-6)
    handlers.on_undo()
    lamp.location.x += 0.1
    bpy.context.view_layer.update()
    assert cpu_preview.stats["reads"] == before + 3  # both floors afresh
    for ob in (floor, other):
        np.testing.assert_allclose(_stored(ob), cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)


def test_large_meshes_finish_over_timer_steps_and_frame_changes_block(addon, monkeypatch):
    """With timers (the UI) a light move does at most ``STEP_MS`` of work in the handler and
    the rest in ``bpy.app.timers`` steps, the attribute written whole at the end; a newer move
    restarts the job; a frame change (renders) finishes every pending job before returning."""
    from prt_addon.blender import handlers

    scene, (floor, other), lamp = _cpu_scene(addon)
    monkeypatch.setattr(cpu_preview, "use_timers", True)
    monkeypatch.setattr(cpu_preview, "CHUNK", 32)
    monkeypatch.setattr(cpu_preview, "STEP_MS", 0.0)  # one chunk per step
    before = _stored(floor).copy()
    lamp.location = (0.3, -0.4, 1.5)
    bpy.context.view_layer.update()
    assert cpu_preview.pending() and bpy.app.timers.is_registered(cpu_preview._timer_step)
    np.testing.assert_array_equal(_stored(floor), before)  # nothing half-written
    steps = 0
    while cpu_preview._timer_step() is not None:
        steps += 1
        if steps == 3:  # a newer move supersedes the job in progress
            lamp.location = (-0.6, 0.2, 1.2)
            bpy.context.view_layer.update()
    assert steps > len(floor.data.vertices) // 32 and not cpu_preview.pending()
    for ob in (floor, other):
        np.testing.assert_allclose(_stored(ob), cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)
    cpu_preview.forget()  # also drops the (background: never run) timer
    assert not bpy.app.timers.is_registered(cpu_preview._timer_step)
    # Frame changes block: an animated light is right on every frame, nothing left pending.
    lamp.location = (0.0, 0.0, 1.0)
    lamp.keyframe_insert("location", frame=1)
    lamp.location = (1.0, 1.0, 2.0)
    lamp.keyframe_insert("location", frame=9)
    for frame in (3, 7):
        scene.frame_set(frame)
        assert not cpu_preview.pending()
        np.testing.assert_allclose(_stored(floor), cpu_preview.cpu_irradiance(scene, floor), rtol=1e-6)
    assert handlers.sync(scene) in ("skip", "values")
