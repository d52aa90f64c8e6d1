"""The PRT sidebar panel draws in every state: no bake, baking, baked, stale.

Headless there is no window, so no real ``UILayout`` can be made. The panel's ``draw`` is
called with the real ``bpy.context`` and a recording layout that behaves like a strict
UILayout: every method, keyword and attribute is checked against UILayout's RNA, ``prop``
fails on a property the data does not have (Blender would draw an error there), ``operator``
fails on an unknown operator and returns a stand-in of the operator's properties that refuses
unknown or wrongly typed ones.
"""

import json

import bpy
import pytest

from prt_addon.blender import jobs, operators, ui, warnings
from test_operators import _ball, _gated_compute, _grid  # tests/ is on the path: same scene helpers


class _OperatorProperties:
    """Accepts only the properties the operator really has, with values of the right kind."""

    def __init__(self, idname):
        self._rna = getattr(getattr(bpy.ops, idname.split(".")[0]), idname.split(".")[1]).get_rna_type()
        self._values = {}

    def __setattr__(self, name, value):
        if name.startswith("_"):
            return object.__setattr__(self, name, value)
        prop = self._rna.properties.get(name)
        assert prop is not None, f"operator has no property {name!r}"
        if prop.type == "ENUM":
            assert value in {item.identifier for item in prop.enum_items}, f"{name}={value!r} not an item"
        elif prop.type == "INT":
            assert isinstance(value, int) and prop.hard_min <= value <= prop.hard_max
        elif prop.type == "STRING":
            assert isinstance(value, str)
        self._values[name] = value


_UI = bpy.types.UILayout.bl_rna


def _check_call(name, kw):
    """The keyword arguments must be parameters of UILayout's real function ``name``."""
    params = {p.identifier for p in _UI.functions[name].parameters}
    unknown = set(kw) - params
    assert not unknown, f"UILayout.{name} has no parameter(s) {sorted(unknown)}"
    if "icon" in kw:
        assert kw["icon"] in _ICONS, f"unknown icon {kw['icon']!r}"


class RecordingLayout:
    """A UILayout stand-in that records every call (kind, text/prop/operator, extras).

    Every method and keyword it accepts is checked against ``bpy.types.UILayout``'s RNA, and so
    is every attribute set on it."""

    def __init__(self, root=None):
        object.__setattr__(self, "calls", [] if root is None else root.calls)
        for name, value in (("enabled", True), ("active", True), ("alert", False),
                            ("use_property_split", False), ("use_property_decorate", True)):
            setattr(self, name, value)

    def __setattr__(self, name, value):
        assert name in _UI.properties, f"UILayout has no attribute {name!r}"
        object.__setattr__(self, name, value)

    def _child(self, kind, kw):
        _check_call(kind, kw)
        self.calls.append((kind,))
        return RecordingLayout(self)

    def row(self, **kw):
        return self._child("row", kw)

    def column(self, **kw):
        return self._child("column", kw)

    def box(self, **kw):
        return self._child("box", kw)

    def split(self, **kw):
        assert 0.0 <= kw.get("factor", 0.0) <= 1.0
        return self._child("split", kw)

    def separator(self, **kw):
        _check_call("separator", kw)
        self.calls.append(("separator",))

    def label(self, **kw):
        _check_call("label", kw)
        self.calls.append(("label", kw.get("text", "")))

    def prop(self, data, prop, **kw):
        _check_call("prop", kw)
        assert data.bl_rna.properties.get(prop) is not None, f"{data!r} has no property {prop!r}"
        self.calls.append(("prop", prop, self.enabled))

    def operator(self, idname, **kw):
        _check_call("operator", kw)
        props = _OperatorProperties(idname)  # raises for an unknown operator
        self.calls.append(("operator", idname, kw.get("text", ""), props))
        return props

    def progress(self, **kw):
        _check_call("progress", kw)
        assert 0.0 <= kw.get("factor", 0.0) <= 1.0 and kw.get("type", "BAR") in {"BAR", "RING"}
        self.calls.append(("progress", kw.get("factor", 0.0), kw.get("text", "")))

    # queries

    def labels(self):
        return [c[1] for c in self.calls if c[0] == "label"]

    def operators(self):
        return [(c[1], c[2], c[3]._values) for c in self.calls if c[0] == "operator"]

    def text(self):
        return "\n".join(self.labels())


_ICONS = set(bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys())


def _draw(context=None):
    panel = type("PanelSelf", (), {})()  # a Panel cannot be made outside Blender: a stand-in self
    panel.layout = RecordingLayout()
    warnings.invalidate()
    ui.PRT_PT_panel.draw(panel, context or bpy.context)
    return panel.layout


@pytest.fixture
def scene(addon):
    addon.prt.samples = 16
    addon.prt.order = 3
    floor = _grid("Floor", size=4.0, cuts=16)
    ball = _ball("Ball", (0.0, 0.0, 0.8))
    assert bpy.ops.prt.add_light() == {"FINISHED"}
    for ob in (floor, ball):
        ob.select_set(True)
    bpy.context.view_layer.objects.active = floor
    return addon, floor, ball


def test_panel_is_registered_in_the_sidebar_tab(scene):
    assert ui.PRT_PT_panel.is_registered
    assert (ui.PRT_PT_panel.bl_space_type, ui.PRT_PT_panel.bl_region_type, ui.PRT_PT_panel.bl_category) == (
        "VIEW_3D", "UI", "PRT")


def test_draw_without_a_bake(scene):
    layout = _draw()
    props = [c[1] for c in layout.calls if c[0] == "prop"]
    for name in ("order", "samples", "transfer", "bounces", "shells", "light_model", "seed", "preview", "exclude"):
        assert name in props
    ops = layout.operators()
    assert ("prt.bake", "Bake Selected", {"scope": "SELECTED"}) in ops
    assert ("prt.bake", "Bake All Visible", {"scope": "VISIBLE"}) in ops
    assert ("prt.clear", "Clear Bake", {"scope": "SELECTED"}) in ops
    assert ("prt.add_light", "Add PRT Light", {}) in ops
    assert "No bake yet" in layout.labels()
    assert "Band Limit at Order 3" in layout.labels()
    assert "Warnings" not in layout.labels()
    bounces = [c for c in layout.calls if c[0] == "prop" and c[1] == "bounces"]
    assert bounces[0][2] is False  # greyed out unless the transfer is interreflected


def test_draw_while_baking_shows_progress_instead_of_buttons(scene, monkeypatch):
    import prt_addon.core.scheduler as scheduler

    # a bake of a few ms: make the core report after every chunk of ≤ 1024 rays, and hold the
    # worker at its first progress call mid-way, so that the job is really caught mid-way
    # (see tests/test_operators.py)
    monkeypatch.setattr(scheduler, "PROGRESS_INTERVAL", 0.0)
    monkeypatch.setattr(scheduler, "MAX_CHUNK_RAYS", 1024)
    monkeypatch.setattr(scheduler, "MIN_CHUNK_RAYS", 1024)
    gate, reached = _gated_compute(monkeypatch)
    sc, floor, ball = scene
    sc.prt.samples = 256
    job = jobs.BakeJob(sc, [floor, ball])
    operators.ACTIVE_JOB = job
    try:
        job.start()
        assert reached.wait(30.0)
        job.step()
        assert not job.done
        layout = _draw()
        progress = [c for c in layout.calls if c[0] == "progress"]
        assert len(progress) == 1 and progress[0][1] == job.fraction
        assert progress[0][2].startswith("PRT bake ")
        assert not any(idname == "prt.bake" for idname, _t, _v in layout.operators())
        assert any("Esc cancels" in text for text in layout.labels())
        settings = [c for c in layout.calls if c[0] == "prop" and c[1] == "order"]
        assert settings[0][2] is False  # settings are locked while a bake runs
    finally:
        job.request_cancel()
        gate.set()
        job.run_to_end()
        operators.ACTIVE_JOB = None
    assert job.cancelled


def test_draw_after_a_bake_shows_its_figures(scene):
    sc, *_ = scene
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    data = json.loads(sc.prt.last_bake)
    layout = _draw()
    labels = layout.labels()
    assert "No bake yet" not in labels
    for name in ("Time", "Rays/s", "Backend", "Skipped receivers", "Standard error"):
        assert name in labels
    assert data["backend"] in labels
    receivers = sum(o["receivers"] for o in data["objects"])
    skipped = sum(o["skipped"] for o in data["objects"])
    assert 0 < skipped < receivers  # the ball's top sees no geometry: no rays needed there
    assert f"{skipped} of {receivers}" in labels
    assert "Warnings" not in labels


def test_draw_with_a_stale_bake_lists_the_warning(scene):
    _sc, _floor, ball = scene
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    ball.location.x += 0.3
    bpy.context.view_layer.update()
    text = _draw().text()
    assert "Warnings" in text
    assert "The bake of 'Ball' is stale" in text.replace("\n", " ")


def test_coarse_mesh_warning_offers_the_subdivide_button(scene):
    _grid("Ground", size=10.0, cuts=1, location=(0.0, 0.0, -0.05))
    layout = _draw()
    subdivide = [(t, v) for idname, t, v in layout.operators() if idname == "prt.subdivide_for_bake"]
    assert subdivide and subdivide[0][1]["object_name"] == "Ground" and subdivide[0][1]["levels"] >= 1


def test_missing_embreex_is_said_in_the_panel(scene, monkeypatch):
    monkeypatch.setattr(ui, "embreex_available", lambda: False)
    assert "embreex not found: bakes use" in _draw().labels()
    monkeypatch.setattr(ui, "embreex_available", lambda: True)
    assert "embreex not found: bakes use" not in _draw().labels()


def test_a_broken_last_bake_record_draws_as_no_bake(scene):
    sc, *_ = scene
    sc.prt.last_bake = "{not json"
    assert "No bake yet" in _draw().labels()


def test_band_limit_row_per_light(scene):
    sc, *_ = scene
    layout = _draw()
    labels = layout.labels()
    assert "Band Limit at Order 3" in labels and "PRT Light" in labels
    held = [t for t in labels if t.endswith("% held") or "% held," in t]
    assert len(held) == 1
    sc.prt.order = 8
    held8 = [t for t in _draw().labels() if "% held" in t]
    assert int(held8[0].split("%")[0]) > int(held[0].split("%")[0])  # more bands hold more


def test_long_messages_wrap():
    lines = ui._wrap(bpy.context, "word " * 40)
    assert len(lines) > 1 and all(len(line) <= ui.DEFAULT_WRAP for line in lines)
