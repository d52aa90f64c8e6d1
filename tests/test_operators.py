"""prt.bake / prt.clear / prt.add_light / prt.subdivide_for_bake through bpy.ops and the modal job.

Headless there is no window, so Blender never drives a modal operator: the invoke path falls
back to the blocking bake (tested through ``bpy.ops``), and the modal logic (worker thread,
timer polls, Esc, commit) is tested by calling the operator's own ``modal`` method with stand-in
events and a recording progress UI instead of the window's status bar. What stays untested here is Blender
delivering real timer and key events to the operator.
"""

import math
import threading
import time
import types

import bpy
import numpy as np
import pytest

from prt_addon.blender import jobs, layout, operators, warnings
from prt_addon.blender import compat  # Blender 4.2–5.x differences

import scenes  # noqa: E402  (scripts/scenes.py, on sys.path through conftest.py)


def _grid(name, size=4.0, cuts=12, location=(0.0, 0.0, 0.0)):
    return scenes.add_grid(bpy.context.scene, name, size, cuts, location)


def _ball(name, location, radius=0.4):
    return scenes.add_sphere(bpy.context.scene, name, radius, location, segments=12, rings=6)


def _material(ob, color):
    mat = compat.new_material(f"{ob.name}-mat")
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*color, 1.0)
    ob.data.materials.append(mat)
    return mat


def _material_signature(ob):
    """Everything about an object's materials (every slot, both links) a bake or preview could touch."""
    out = []
    for slot in ob.material_slots:
        for mat in {slot.material, ob.data.materials[slot.slot_index]} - {None}:
            nodes = sorted((n.name, n.bl_idname, str(getattr(n, "node_tree", None))) for n in mat.node_tree.nodes)
            links = sorted((l.from_node.name, l.from_socket.identifier, l.to_node.name, l.to_socket.identifier)
                           for l in mat.node_tree.links)
            out.append((slot.link, mat.name, tuple(nodes), tuple(links)))
    return sorted(out)


_select = scenes.select_only


@pytest.fixture
def five(addon, monkeypatch):
    """Five small balls over a floor (the floor only casts shadows), a light above.

    The core reports progress by time (every 0.1 s) in chunks sized by time; these bakes take a
    few milliseconds, so the tests make it report after every chunk of at most 1024 rays, which
    gives the modal bake dozens of progress calls.
    """
    import prt_addon.core.scheduler as scheduler

    monkeypatch.setattr(scheduler, "PROGRESS_INTERVAL", 0.0)
    monkeypatch.setattr(scheduler, "MAX_CHUNK_RAYS", 1024)
    monkeypatch.setattr(scheduler, "MIN_CHUNK_RAYS", 1024)
    scene = addon
    scene.prt.samples = 128
    scene.prt.order = 3
    _grid("Ground", size=8.0, cuts=8, location=(2.2, 0.0, 0.0))
    objects = [_ball(f"Ball{i}", (1.1 * i, 0.0, 0.5 + 0.3 * (i % 2))) for i in range(5)]
    for i, ob in enumerate(objects):
        _material(ob, (0.2 * i, 0.5, 0.8))
    bpy.ops.prt.add_light()
    _select(objects)
    return scene, objects


def _state(objects):
    return [(layout.snapshot(ob.data), _material_signature(ob)) for ob in objects]


def _assert_same_state(before, after):
    for (snap_a, mats_a), (snap_b, mats_b) in zip(before, after):
        assert snap_a["meta"] == snap_b["meta"]
        assert (snap_a["active"], snap_a["default"]) == (snap_b["active"], snap_b["default"])
        assert [(n, d) for n, d, _ in snap_a["attributes"]] == [(n, d) for n, d, _ in snap_b["attributes"]]
        for (_, _, va), (_, _, vb) in zip(snap_a["attributes"], snap_b["attributes"]):
            assert va.tobytes() == vb.tobytes()  # byte-identical, not just close
        assert mats_a == mats_b


def test_exec_bakes_selected_meshes_and_prints_progress(five, capfd):
    scene, objects = five
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    out = capfd.readouterr().out
    assert "PRT bake 100%" in out  # the blocking path prints progress to the console
    assert "Baked 5 object(s)" in out
    for ob in objects:
        transfer, meta = layout.read_transfer(ob.data)
        assert meta["order"] == 3 and meta["samples"] == 128
        assert transfer.shape == (len(ob.data.vertices), 9)
        assert np.all(np.isfinite(transfer)) and np.any(transfer != 0.0)
    assert '"objects"' in scene.prt.last_bake


def test_invoke_headless_falls_back_to_the_blocking_bake(five):
    _scene, objects = five
    assert bpy.app.background
    assert bpy.ops.prt.bake("INVOKE_DEFAULT", scope="SELECTED") == {"FINISHED"}
    assert all(layout.has_transfer(ob.data) for ob in objects)
    assert operators.ACTIVE_JOB is None


def test_visible_scope_skips_excluded_objects_and_ignores_lights_quietly(five, capfd):
    _scene, objects = five
    objects[1].prt.exclude = True
    _select([])
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    assert [layout.has_transfer(ob.data) for ob in objects] == [True, False, True, True, True]
    assert "not meshes" not in capfd.readouterr().out  # lights are never announced as ignored


def test_non_mesh_objects_are_ignored_with_a_message(five, capfd):
    _scene, objects = five
    curve = bpy.data.objects.new("Path", bpy.data.curves.new("Path", "CURVE"))
    bpy.context.scene.collection.objects.link(curve)
    _select([objects[0], curve])
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    assert "Ignored 1 object(s) that are not meshes: 'Path'" in capfd.readouterr().out
    assert layout.has_transfer(objects[0].data)


def test_nothing_to_bake_is_one_sentence(five):
    _select([bpy.data.objects["PRT Light"]])
    with pytest.raises(RuntimeError) as info:
        bpy.ops.prt.bake(scope="SELECTED")
    message = str(info.value)
    assert "There are no selected mesh objects to bake." in message
    assert "Traceback" not in message


def _rebake(five, order=4):
    """The five baked once, then the order changed (a new bake would replace every attribute);
    (scene, objects, their state before the new bake)."""
    scene, objects = five
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    scene.prt.order = order
    return scene, objects, _state(objects)


def test_error_on_third_of_five_changes_none(five):
    scene, objects, before = _rebake(five)
    objects[2].data.vertices[0].co.x = math.nan
    with pytest.raises(RuntimeError) as info:
        bpy.ops.prt.bake(scope="SELECTED")
    assert "Ball2" in str(info.value) and "non-finite" in str(info.value)
    _assert_same_state(before, _state(objects))


def test_unexpected_failure_writing_the_third_object_changes_none(five, monkeypatch):
    scene, objects, before = _rebake(five)
    real = layout.write_transfer
    calls = []

    def failing(mesh, transfer, meta, shells=None):
        calls.append(mesh.name)
        if len(calls) == 3:
            raise MemoryError("out of memory writing the attributes")
        return real(mesh, transfer, meta, shells=shells)

    monkeypatch.setattr(layout, "write_transfer", failing)
    with pytest.raises(RuntimeError) as info:
        bpy.ops.prt.bake(scope="SELECTED")
    assert calls == ["Ball0", "Ball1", "Ball2"]  # two written, then the failure: both put back
    message = str(info.value)
    assert "failed unexpectedly (MemoryError: out of memory writing the attributes); nothing was written." in message
    assert "Traceback" not in message
    _assert_same_state(before, _state(objects))


def test_unexpected_failure_in_the_rays_changes_none(five, monkeypatch):
    scene, objects, before = _rebake(five)
    import prt_addon.core.transfer as transfer

    real = transfer.bake_transfer

    def failing(*args, progress=None, **kw):
        def exploding(fraction, rays_per_s=0.0):
            if fraction > 0.5:
                raise MemoryError("out of memory in the ray cast")
            progress(fraction, rays_per_s)

        return real(*args, progress=exploding, **kw)

    monkeypatch.setattr(transfer, "bake_transfer", failing)
    with pytest.raises(RuntimeError, match="MemoryError: out of memory in the ray cast"):
        bpy.ops.prt.bake(scope="SELECTED")
    _assert_same_state(before, _state(objects))


# --- the modal path ----------------------------------------------------------------------------


class _RecordingUI:
    """Stands in for WindowProgress: records what the status bar and header would show."""

    window = None

    def __init__(self):
        self.timer = object()
        self.texts = []
        self.ended = False

    def update(self, job):
        self.texts.append(job.status())

    def end(self):
        self.ended = True


class _Op:
    """A stand-in ``self`` for PRT_OT_bake's methods (an Operator cannot be made outside Blender)."""

    _start = operators.PRT_OT_bake._start
    _finish = operators.PRT_OT_bake._finish
    modal = operators.PRT_OT_bake.modal

    def __init__(self):
        self.reports = []

    def report(self, kind, message):
        self.reports.append((set(kind), message))


class _Event:
    """A stand-in event that only has what ``bpy.types.Event`` has (reading more fails)."""

    _FIELDS = set(bpy.types.Event.bl_rna.properties.keys())

    def __init__(self, kind, value="PRESS"):
        self._values = {"type": kind, "value": value}

    def __getattr__(self, name):
        assert name in self._FIELDS, f"bpy.types.Event has no attribute {name!r}"
        return self._values.get(name)


def _event(kind, op=None):
    return _Event(kind)


def _modal_op(scene, objects):
    """The operator's modal state as invoke leaves it (the scene prepared, the worker started)."""
    op = _Op()
    op._start(bpy.context, jobs.BakeJob(scene, objects), _RecordingUI())
    return op


def _drive(op, timeout=60.0):
    """Timer events, TIMER_SECONDS apart as Blender sends them, until the bake is over; the results."""
    results = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        results.append(op.modal(bpy.context, _event("TIMER", op)))
        if results[-1] != {"PASS_THROUGH"}:
            return results
        time.sleep(operators.TIMER_SECONDS)
    raise AssertionError(f"the modal bake did not end within {timeout} s")


def _gated_compute(monkeypatch):
    """Make ``compute_bake`` wait at its first progress call between 0 and 1 until ``gate`` is set;
    ``reached`` is set when it gets there: the test then looks at the job while the rays are
    certainly being cast on the worker thread."""
    from prt_addon.blender import bake

    gate, reached = threading.Event(), threading.Event()
    real = bake.compute_bake

    def gated(prepared, *, progress=None, **kw):
        def wait(fraction, rays_per_s=0.0):
            progress(fraction, rays_per_s)
            if 0.0 < fraction < 1.0:
                reached.set()
                assert gate.wait(30.0)

        return real(prepared, progress=wait, **kw)

    monkeypatch.setattr(bake, "compute_bake", gated)
    return gate, reached


def test_modal_bake_computes_on_a_worker_and_finishes(five, monkeypatch):
    scene, objects = five
    gate, reached = _gated_compute(monkeypatch)
    op = _modal_op(scene, objects)
    assert operators.ACTIVE_JOB is op._job
    assert reached.wait(30.0)
    results = []
    for _ in range(2):  # the worker is held mid-bake: each timer event returns at once
        results.append(op.modal(bpy.context, _event("TIMER", op)))
        assert results[-1] == {"PASS_THROUGH"} and op._job.computing
        assert op.modal(bpy.context, _event("MOUSEMOVE")) == {"PASS_THROUGH"}  # navigation goes on
        assert op.modal(bpy.context, _event("X")) == {"RUNNING_MODAL"}  # data edits are held off
    assert not any(layout.has_transfer(ob.data) for ob in objects)  # nothing written while computing
    gate.set()
    results += _drive(op)
    assert results[-1] == {"FINISHED"}
    assert len(results) >= 3
    assert op._ui.ended and operators.ACTIVE_JOB is None
    fractions = [float(t.split("%")[0].split()[-1]) for t in op._ui.texts]
    assert fractions == sorted(fractions) and 0.0 <= fractions[0] < 100.0
    assert all("Esc to cancel" in t for t in op._ui.texts)
    assert any("Baked 5 object(s)" in m for _k, m in op.reports)
    assert all(layout.has_transfer(ob.data) for ob in objects)


def test_modal_bake_matches_the_blocking_bake_bit_for_bit(five):
    scene, objects = five
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    blocking = [layout.read_transfer(ob.data)[0] for ob in objects]
    scene.prt.order = 2
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}  # a different bake in between
    scene.prt.order = 3
    op = _modal_op(scene, objects)
    assert _drive(op)[-1] == {"FINISHED"}
    for ob, reference in zip(objects, blocking):
        assert layout.read_transfer(ob.data)[0].tobytes() == reference.tobytes()


@pytest.mark.parametrize("preview", [False, True])
def test_esc_mid_bake_leaves_previous_bake_and_materials_byte_identical(five, preview, monkeypatch):
    scene, objects = five
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    scene.prt.preview = preview  # with the preview on, the slots show the PRT preview materials
    bpy.context.view_layer.update()
    if preview:
        assert all(" PRT " in ob.material_slots[0].material.name for ob in objects)
    scene.prt.order = 5
    before = _state(objects)
    gate, reached = _gated_compute(monkeypatch)
    op = _modal_op(scene, objects)
    assert reached.wait(30.0)
    assert op.modal(bpy.context, _event("TIMER", op)) == {"PASS_THROUGH"}
    assert 0.0 < op._job.fraction < 1.0  # really mid-bake
    assert op.modal(bpy.context, _event("ESC", op)) == {"RUNNING_MODAL"}
    gate.set()
    result = _drive(op)[-1]
    assert result == {"CANCELLED"}
    assert op._job.cancelled and op._job.error is None
    assert any("cancelled" in m for _k, m in op.reports)
    _assert_same_state(before, _state(objects))
    assert operators.ACTIVE_JOB is None


def test_esc_after_the_rays_before_the_write_changes_nothing(five):
    scene, objects, before = _rebake(five)
    op = _modal_op(scene, objects)
    deadline = time.monotonic() + 60.0
    while op._job.computing and time.monotonic() < deadline:  # no timer event: nothing committed
        time.sleep(0.01)
    assert not op._job.computing and not op._job.done
    assert op.modal(bpy.context, _event("ESC", op)) == {"RUNNING_MODAL"}
    assert _drive(op)[-1] == {"CANCELLED"} and op._job.cancelled
    _assert_same_state(before, _state(objects))


def test_the_worker_casts_rays_while_the_main_thread_is_free(five, monkeypatch):
    scene, objects = five
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    blocking = [layout.read_transfer(ob.data)[0].tobytes() for ob in objects]
    scene.prt.order = 2
    bpy.ops.prt.bake(scope="SELECTED")
    scene.prt.order = 3
    gate, reached = _gated_compute(monkeypatch)
    op = _modal_op(scene, objects)
    assert reached.wait(30.0)
    assert op.modal(bpy.context, _event("TIMER", op)) == {"PASS_THROUGH"}
    job = op._job
    assert job.computing and not job.done  # the core runs; the main thread is free
    assert op.modal(bpy.context, _event("TIMER", op)) == {"PASS_THROUGH"}  # returns at once
    assert layout.read_meta(objects[0].data)["order"] == 2  # nothing written while the core runs
    gate.set()
    assert _drive(op)[-1] == {"FINISHED"}
    assert [layout.read_transfer(ob.data)[0].tobytes() for ob in objects] == blocking


def test_esc_while_the_worker_computes_changes_nothing(five, monkeypatch):
    scene, objects, before = _rebake(five)
    gate, reached = _gated_compute(monkeypatch)
    op = _modal_op(scene, objects)
    assert reached.wait(30.0)
    op.modal(bpy.context, _event("TIMER", op))
    assert op._job.computing
    assert op.modal(bpy.context, _event("ESC", op)) == {"RUNNING_MODAL"}
    gate.set()
    result = _drive(op)[-1]
    assert result == {"CANCELLED"} and op._job.cancelled
    _assert_same_state(before, _state(objects))


def test_run_to_end_waits_for_the_worker(five, monkeypatch):
    scene, objects = five
    gate, reached = _gated_compute(monkeypatch)
    job = jobs.BakeJob(scene, objects)
    job.start()
    assert reached.wait(30.0)
    assert not job.step() and job.computing
    gate.set()
    job.run_to_end()
    assert job.done and job.error is None and not job.cancelled
    assert all(layout.has_transfer(ob.data) for ob in objects)


def test_job_reports_bake_errors_as_one_sentence(five):
    scene, objects = five
    objects[3].data.vertices[0].co.y = math.nan  # RNA clamps inf to FLT_MAX; NaN gets through
    assert math.isnan(objects[3].data.vertices[0].co.y)
    op = _modal_op(scene, objects)
    assert op._job.done and not op._job.computing  # refused while preparing: no worker started
    result = _drive(op)[-1]
    assert result == {"CANCELLED"}
    kinds, message = op.reports[-1]
    assert kinds == {"ERROR"} and "Ball3" in message and message.count(".") <= 2
    assert not any(layout.has_transfer(ob.data) for ob in objects)


def test_an_error_in_the_worker_is_one_sentence_and_changes_nothing(five, monkeypatch):
    scene, objects, before = _rebake(five)
    import prt_addon.core.transfer as transfer

    def failing(*args, **kw):
        raise MemoryError("out of memory in the ray cast")

    monkeypatch.setattr(transfer, "bake_transfer", failing)
    op = _modal_op(scene, objects)
    assert _drive(op)[-1] == {"CANCELLED"}
    kinds, message = op.reports[-1]
    assert kinds == {"ERROR"} and "MemoryError: out of memory in the ray cast" in message
    assert "Traceback" not in message and not op._job.cancelled
    _assert_same_state(before, _state(objects))


def test_poll_refuses_a_second_bake_while_one_runs(five):
    scene, objects = five
    op = _modal_op(scene, objects)
    assert not bpy.ops.prt.bake.poll()
    op._job.request_cancel()
    _drive(op)
    assert bpy.ops.prt.bake.poll()


def test_time_left_estimate():
    assert jobs.progress_text(0.25, 2.5e6, 30.0) == "PRT bake 25% · 2.50 Mrays/s · 30 s left"
    assert jobs.format_seconds(185) == "3 min 05 s"
    assert jobs.format_seconds(0.42) == "0.42 s"
    job = jobs.BakeJob(None, [])
    job.started = 0.0
    job.fraction = 0.0
    assert math.isinf(job.seconds_left)


# --- undo ----------------------------------------------------------------------------------------


def test_undo_after_bake_restores_previous_bake_and_redo_reapplies(five):
    scene, objects = five
    names = [ob.name for ob in objects]
    assert bpy.ops.prt.bake("EXEC_DEFAULT", True, scope="SELECTED") == {"FINISHED"}
    first = [layout.read_transfer(bpy.data.objects[n].data)[0].tobytes() for n in names]
    scene.prt.order = 2
    bpy.ops.ed.undo_push(message="order 2")
    assert bpy.ops.prt.bake("EXEC_DEFAULT", True, scope="SELECTED") == {"FINISHED"}
    assert layout.read_meta(bpy.data.objects[names[0]].data)["order"] == 2
    bpy.ops.ed.undo()
    # memfile undo reloads the data: look objects up again by name
    assert [layout.read_transfer(bpy.data.objects[n].data)[0].tobytes() for n in names] == first
    bpy.ops.ed.redo()
    assert layout.read_meta(bpy.data.objects[names[0]].data)["order"] == 2


def test_undo_and_redo_with_the_preview_on(five):
    scene, objects = five
    names = [ob.name for ob in objects]
    assert bpy.ops.prt.bake("EXEC_DEFAULT", True, scope="SELECTED") == {"FINISHED"}
    scene.prt.preview = True
    bpy.context.view_layer.update()
    bpy.ops.ed.undo_push(message="preview on")
    first = [layout.read_transfer(bpy.data.objects[n].data)[0].tobytes() for n in names]
    scene.prt.order = 2
    assert bpy.ops.prt.bake("EXEC_DEFAULT", True, scope="SELECTED") == {"FINISHED"}
    bpy.context.view_layer.update()
    bpy.ops.ed.undo()
    bpy.context.view_layer.update()  # the preview's handlers run on the restored data
    assert [layout.read_transfer(bpy.data.objects[n].data)[0].tobytes() for n in names] == first
    assert all(" PRT " in bpy.data.objects[n].material_slots[0].material.name for n in names)
    bpy.ops.ed.redo()
    bpy.context.view_layer.update()
    assert layout.read_meta(bpy.data.objects[names[0]].data)["order"] == 2
    assert bpy.context.scene.prt.preview


def test_undo_of_the_first_bake_removes_it(five):
    _scene, objects = five
    names = [ob.name for ob in objects]
    bpy.ops.ed.undo_push(message="before bake")
    assert bpy.ops.prt.bake("EXEC_DEFAULT", True, scope="SELECTED") == {"FINISHED"}
    bpy.ops.ed.undo()
    assert not any(layout.has_transfer(bpy.data.objects[n].data) for n in names)


# --- clear, add light, subdivide ---------------------------------------------------------------


def test_clear_removes_the_bake_of_selected_only(five):
    _scene, objects = five
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    _select(objects[:2])
    assert bpy.ops.prt.clear() == {"FINISHED"}
    assert [layout.has_transfer(ob.data) for ob in objects] == [False, False, True, True, True]
    assert not any(a.name.startswith("prt_t") for a in objects[0].data.attributes)


def test_clear_with_nothing_selected_is_an_error(five):
    _select([])
    with pytest.raises(RuntimeError, match="There are no mesh objects to clear."):
        bpy.ops.prt.clear()


def test_add_light_is_sized_for_the_scene_and_selected(addon):
    floor = _grid("Floor", size=20.0, cuts=4)
    ball = _ball("Ball", (0.0, 0.0, 1.0))
    assert bpy.ops.prt.add_light() == {"FINISHED"}
    light = bpy.context.active_object
    assert light.type == "LIGHT" and light.data.type == "POINT" and light.select_get()
    assert not floor.select_get() and not ball.select_get()
    lo, hi = operators.scene_bounds(bpy.context)
    size = (hi - lo).length
    assert light.data.shadow_soft_size == pytest.approx(0.05 * size, rel=1e-6)
    assert light.location.z > hi.z  # above everything: outside every occluder's bounds
    centre = (lo + hi) / 2.0
    irradiance = light.data.energy / (4.0 * math.pi * (light.location - centre).length ** 2)
    assert irradiance == pytest.approx(operators.ADD_LIGHT_IRRADIANCE, rel=1e-5)  # float32 energy
    assert light.data.use_soft_falloff in warnings.soft_falloff_modelled()


def test_add_light_in_an_empty_scene(addon):
    assert bpy.ops.prt.add_light() == {"FINISHED"}
    light = bpy.context.active_object
    assert math.isfinite(light.data.energy) and light.data.energy > 0
    assert light.data.shadow_soft_size == pytest.approx(0.1)


def test_subdivide_for_bake_adds_vertices_and_keeps_the_shape(addon):
    plane = _grid("Plane", size=10.0, cuts=1)
    assert len(plane.data.vertices) == 4
    lo_before = [tuple(c) for c in plane.bound_box]
    assert bpy.ops.prt.subdivide_for_bake(object_name="Plane", levels=2) == {"FINISHED"}
    assert len(plane.data.vertices) == 25  # (2² + 1)² for a quad at 2 Simple levels
    assert len(plane.modifiers) == 0  # applied: the bake refuses topology-changing modifiers
    # Simple subdivision only interpolates: same bounds to float32 round-off (1 ulp at 5 m ≈ 5e-7)
    assert np.allclose([tuple(c) for c in plane.bound_box], lo_before, rtol=0, atol=2e-6)
    assert all(v.co.z == 0.0 for v in plane.data.vertices)
    with pytest.raises(RuntimeError, match="'Nope' is not a mesh object in this scene."):
        bpy.ops.prt.subdivide_for_bake(object_name="Nope")


def test_window_progress_uses_real_blender_calls_and_cleans_up():
    """The window side of the modal bake, with a recording context (no window headless).

    Every call it makes is checked to exist on Blender's real types, so a typo cannot hide
    behind the stand-ins."""
    calls = []

    class Recorder:
        def __init__(self, kind):
            self.kind = kind

        def __getattr__(self, name):
            rna = {"wm": bpy.types.WindowManager, "workspace": bpy.types.WorkSpace, "area": bpy.types.Area}[self.kind]
            assert name in rna.bl_rna.functions or hasattr(rna, name), f"{rna.__name__} has no {name}"

            def call(*args, **kw):
                calls.append((self.kind, name, args))
                return "timer" if name == "event_timer_add" else None

            return call

    context = types.SimpleNamespace(window="window", window_manager=Recorder("wm"),
                                    workspace=Recorder("workspace"), area=Recorder("area"))
    ui = operators.WindowProgress(context)
    job = jobs.BakeJob(None, [])
    job.started, job.fraction, job.rays_per_s = 0.0, 0.5, 2e6
    ui.update(job)
    ui.end()
    names = [(kind, name) for kind, name, _ in calls]
    assert names == [
        ("wm", "event_timer_add"), ("wm", "progress_begin"),
        ("wm", "progress_update"), ("workspace", "status_text_set"), ("area", "header_text_set"), ("area", "tag_redraw"),
        ("wm", "event_timer_remove"), ("wm", "progress_end"), ("workspace", "status_text_set"),
        ("area", "header_text_set"), ("area", "tag_redraw"),
    ]
    assert calls[2][2] == (500,)
    assert calls[3][2][0].startswith("PRT bake 50% · 2.00 Mrays/s")
    assert calls[6][2] == ("timer",)
    assert calls[8][2] == (None,) and calls[9][2] == (None,)  # status bar and header cleared
