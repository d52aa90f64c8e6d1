"""Operators: ``prt.bake``, ``prt.clear``, ``prt.add_light``, ``prt.subdivide_for_bake`` and the
fixes the panel offers for an object Bake All Visible would skip: ``prt.apply_modifiers``,
``prt.make_single_user``, ``prt.exclude_object``.

``prt.bake`` has two paths, both built on the bake's three phases (``bake.prepare_bake``,
``bake.compute_bake``, ``bake.commit_bake``):

- *invoked* from the UI with a window: modal (:class:`BakeJob`). The scene is read
  (``prepare_bake``) on the main thread in ``invoke``; the rays are cast (``compute_bake``, pure
  numpy, no Blender data) on a worker thread while a timer polls its progress into the status
  bar and the 3D view's header, so the viewport redraws and navigates at full speed; Esc sets
  the cancel flag the core polls. When the worker is done, the timer writes the attributes
  (``commit_bake``) on the main thread.
- *executed* (a script, ``bpy.app.background``, or invoke without a window): blocking
  (``bake_objects``), progress printed to the console.

Both are all-or-nothing: every object is computed before any is written, so an error or a
cancel leaves every object's previous bake and materials untouched. While a modal bake runs,
only navigation and redraw events pass, so nothing can edit the data it will write.
"""

from __future__ import annotations

import math

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty
from mathutils import Vector

from . import bake, export_gltf, scene_data, warnings
from . import compat
from .jobs import BakeJob, ConsoleProgress, format_seconds, unexpected_error

SCOPE_ITEMS = (
    ("SELECTED", "Selected", "The selected mesh objects"),
    ("VISIBLE", "All Visible", "Every visible mesh object in the view layer not excluded from the bake"),
)

TIMER_SECONDS = 0.05  # how often the modal bake polls its worker (progress text, commit when done)

# Events a running bake lets through: view navigation and redraws. Everything else is swallowed
# so that data cannot change (delete, undo, edit) under the bake before it writes.
_PASS_THROUGH = {
    "MOUSEMOVE", "INBETWEEN_MOUSEMOVE", "MIDDLEMOUSE", "WHEELUPMOUSE", "WHEELDOWNMOUSE",
    "WHEELINMOUSE", "WHEELOUTMOUSE", "TRACKPADPAN", "TRACKPADZOOM", "MOUSEROTATE",
    "MOUSESMARTZOOM", "WINDOW_DEACTIVATE", "NDOF_MOTION",
    "NUMPAD_0", "NUMPAD_1", "NUMPAD_2", "NUMPAD_3", "NUMPAD_4", "NUMPAD_5", "NUMPAD_6",
    "NUMPAD_7", "NUMPAD_8", "NUMPAD_9", "NUMPAD_PERIOD", "NUMPAD_PLUS", "NUMPAD_MINUS",
    "NUMPAD_SLASH", "NUMPAD_ASTERIX", "LEFT_SHIFT", "RIGHT_SHIFT", "LEFT_CTRL", "RIGHT_CTRL",
    "LEFT_ALT", "RIGHT_ALT", "OSKEY",
    "TIMER0", "TIMER1", "TIMER2", "TIMER_JOBS", "TIMER_AUTOSAVE", "TIMER_REPORT", "TIMERREGION",
}  # other timers' events go on to their owners

SUBDIVISION_NAME = "PRT Subdivision"  # the Simple Subdivision modifier ``subdivide`` adds and applies

ACTIVE_JOB = None  # the BakeJob of the running modal bake, read by the panel; None when idle


# --- objects -------------------------------------------------------------------------------


def bake_targets(context, scope: str):
    """(mesh objects to bake, names of ignored non-mesh objects) for ``scope``.

    SELECTED: the selected objects. VISIBLE: every object visible in the view layer whose
    ``prt.exclude`` is off. Only MESH objects receive a bake (the attributes live on meshes).
    """
    view_layer = context.view_layer
    if scope == "SELECTED":
        candidates = [ob for ob in context.selected_objects]
    else:
        candidates = [ob for ob in view_layer.objects if ob.visible_get(view_layer=view_layer)]
        candidates = [ob for ob in candidates if not _excluded(ob)]
    meshes = [ob for ob in candidates if ob.type == "MESH"]
    # Selected: every non-mesh is named. All Visible: only the other geometry (it casts shadows
    # but cannot store a bake); nobody expects lights or cameras to be baked.
    ignored = [ob.name for ob in candidates if ob.type != "MESH"
               and (scope == "SELECTED" or ob.type in scene_data.GEOMETRY_TYPES)]
    return meshes, ignored


def _excluded(ob) -> bool:
    settings = getattr(ob, "prt", None)
    return bool(settings is not None and settings.exclude)


def _ignored_message(ignored) -> str:
    shown = ", ".join(f"'{name}'" for name in ignored[:5])
    more = f" and {len(ignored) - 5} more" if len(ignored) > 5 else ""
    return (f"Ignored {len(ignored)} object(s) that are not meshes: {shown}{more} (only meshes store a "
            f"bake; visible curves, text and metaballs still cast shadows)")


def _summary(report) -> str:
    seconds = getattr(report, "seconds", None)
    rays_per_s = getattr(report, "rays_per_s", None)
    backend = getattr(report, "backend", None)
    text = f"Baked {len(report.objects)} object(s)"
    if seconds is not None:
        text += f" in {format_seconds(seconds)}"
    if rays_per_s:
        text += f" ({rays_per_s / 1e6:.2f} Mrays/s"
        text += f", {backend})" if backend else ")"
    skipped = getattr(report, "skipped", ()) or ()
    if skipped:
        text += f"; skipped {len(skipped)} that cannot be baked (named above)"
    return text


def report_notes(operator, report) -> None:
    """The bake's notes (fallbacks, clamped albedo, …) as INFO reports, and one WARNING per
    object a partial bake left out (its sentence: the object, the problem, the fix); the
    panel lists them too."""
    for note in getattr(report, "notes", ()) or ():
        operator.report({"INFO"}, str(note))
    for item in getattr(report, "skipped", ()) or ():
        operator.report({"WARNING"}, f"Skipped: {item['reason']}")


# --- operators ---------------------------------------------------------------------------------


class PRT_OT_bake(bpy.types.Operator):
    """Bake PRT transfer into the mesh attributes (Esc cancels and keeps the previous bake)"""

    bl_idname = "prt.bake"
    bl_label = "Bake PRT"
    bl_options = {"REGISTER", "UNDO"}

    scope: EnumProperty(name="Scope", items=SCOPE_ITEMS, default="SELECTED")

    @classmethod
    def poll(cls, context):
        if ACTIVE_JOB is not None:
            cls.poll_message_set("A PRT bake is already running")
            return False
        if context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object Mode to bake")
            return False
        return context.scene is not None

    def _targets(self, context):
        objects, ignored = bake_targets(context, self.scope)
        if ignored:
            self.report({"INFO"}, _ignored_message(ignored))
        if not objects:
            what = "selected" if self.scope == "SELECTED" else "visible"
            self.report({"ERROR"}, f"There are no {what} mesh objects to bake.")
        return objects

    def execute(self, context):
        objects = self._targets(context)
        if not objects:
            return {"CANCELLED"}
        printer = ConsoleProgress()
        try:
            report = bake.bake_objects(context.scene, objects, progress=printer, partial=self._partial)
        except bake.PRTBakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except Exception as exc:  # noqa: BLE001 - one sentence for the user, traceback to stderr
            self.report({"ERROR"}, unexpected_error(exc))
            return {"CANCELLED"}
        report_notes(self, report)
        self.report({"INFO"}, _summary(report))
        warnings.invalidate()
        return {"FINISHED"}

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        objects = self._targets(context)
        if not objects:
            return {"CANCELLED"}
        job = BakeJob(context.scene, objects, partial=self._partial)
        if not job.prepare():  # the scene cannot be baked: say why, start nothing
            self.report({"ERROR"}, job.error)
            return {"CANCELLED"}
        self._start(context, job, WindowProgress(context))
        return {"RUNNING_MODAL"}

    @property
    def _partial(self) -> bool:
        """All Visible bakes what it can and names the rest; Selected bakes all or nothing."""
        return self.scope == "VISIBLE"

    def _start(self, context, job, ui):
        global ACTIVE_JOB
        self._job, self._ui = job, ui
        ACTIVE_JOB = job
        job.start()
        if ui.window is not None:
            context.window_manager.modal_handler_add(self)
        ui.update(job)

    def _finish(self, context):
        global ACTIVE_JOB
        ACTIVE_JOB = None
        self._ui.end()
        job = self._job
        if job.error is not None:
            self.report({"ERROR"}, job.error)
            return {"CANCELLED"}
        if job.cancelled:
            self.report({"WARNING"}, "PRT bake cancelled; every object keeps its previous bake.")
            return {"CANCELLED"}
        report_notes(self, job.report)
        self.report({"INFO"}, _summary(job.report))
        warnings.invalidate()
        return {"FINISHED"}

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.request_cancel()
            return {"RUNNING_MODAL"}
        if event.type == "TIMER":  # ours or another timer's (an Event does not say): poll, pass it on
            if job.step():
                return self._finish(context)
            self._ui.update(job)
            return {"PASS_THROUGH"}
        if event.type in _PASS_THROUGH:
            return {"PASS_THROUGH"}
        return {"RUNNING_MODAL"}

    def cancel(self, context):
        """Blender is closing the operator (file load, window closed): stop the worker, write nothing."""
        self._job.request_cancel()
        self._job.run_to_end()
        self._finish(context)


class WindowProgress:
    """The modal bake's window side: its timer, the status bar, the 3D view header, the cursor."""

    def __init__(self, context):
        self.window = context.window
        self.window_manager = context.window_manager
        self.workspace = context.workspace
        self.area = context.area
        self.timer = self.window_manager.event_timer_add(TIMER_SECONDS, window=self.window)
        self.window_manager.progress_begin(0, 1000)

    def update(self, job):
        text = job.status()
        self.window_manager.progress_update(int(1000 * job.fraction))
        if self.workspace is not None:
            self.workspace.status_text_set(text)
        if self.area is not None:
            self.area.header_text_set(text)
            self.area.tag_redraw()

    def end(self):
        self.window_manager.event_timer_remove(self.timer)
        self.window_manager.progress_end()
        if self.workspace is not None:
            self.workspace.status_text_set(None)
        if self.area is not None:
            self.area.header_text_set(None)
            self.area.tag_redraw()


class PRT_OT_clear(bpy.types.Operator):
    """Remove the PRT bake (attributes and metadata) from mesh objects"""

    bl_idname = "prt.clear"
    bl_label = "Clear PRT Bake"
    bl_options = {"REGISTER", "UNDO"}

    scope: EnumProperty(name="Scope", items=SCOPE_ITEMS, default="SELECTED")

    @classmethod
    def poll(cls, context):
        return ACTIVE_JOB is None and context.mode == "OBJECT"

    def execute(self, context):
        objects, _ignored = bake_targets(context, self.scope)
        if not objects:
            self.report({"ERROR"}, "There are no mesh objects to clear.")
            return {"CANCELLED"}
        try:
            bake.clear_objects(objects)
        except bake.PRTBakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Cleared the PRT bake of {len(objects)} object(s)")
        return {"FINISHED"}


def scene_bounds(context):
    """World-space (min, max) corners of the visible mesh objects, or None for an empty scene."""
    view_layer = context.view_layer
    lo = Vector((math.inf,) * 3)
    hi = Vector((-math.inf,) * 3)
    found = False
    for ob in view_layer.objects:
        if ob.type != "MESH" or not ob.visible_get(view_layer=view_layer):
            continue
        for corner in ob.bound_box:
            p = ob.matrix_world @ Vector(corner)
            lo = Vector(map(min, lo, p))
            hi = Vector(map(max, hi, p))
            found = True
    return (lo, hi) if found else None


# Irradiance the new light gives the scene's centre, W/m² (like a Sun of strength 3: a well
# exposed scene with the default Filmic/AgX view).
ADD_LIGHT_IRRADIANCE = 3.0


def light_placement(bounds):
    """(location, radius in m, power in W) for a new PRT light over ``bounds``.

    Above the top of the scene by half its size and off to one side, so that it sits outside
    every occluder's bounds and casts readable shadows; radius 5 % of the scene size (PRT is low
    frequency: soft lights suit it); power such that the irradiance P / (4π d²) at the scene's
    centre is ``ADD_LIGHT_IRRADIANCE``.
    """
    if bounds is None:
        lo, hi = Vector((-1.0, -1.0, 0.0)), Vector((1.0, 1.0, 0.0))
    else:
        lo, hi = bounds
    centre = (lo + hi) / 2.0
    size = max((hi - lo).length, 1e-6)
    if bounds is None:
        size = 2.0
    location = Vector((centre.x + 0.25 * size, centre.y - 0.25 * size, hi.z + 0.5 * size))
    radius = 0.05 * size
    distance = (location - centre).length
    power = 4.0 * math.pi * distance * distance * ADD_LIGHT_IRRADIANCE
    return location, radius, power


class PRT_OT_add_light(bpy.types.Operator):
    """Add a Point light sized for the scene, above it and selected, ready to move"""

    bl_idname = "prt.add_light"
    bl_label = "Add PRT Light"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT" and context.scene is not None

    def execute(self, context):
        location, radius, power = light_placement(scene_bounds(context))
        data = bpy.data.lights.new("PRT Light", type="POINT")
        data.shadow_soft_size = radius
        data.energy = power
        if compat.soft_falloff(data) not in warnings.soft_falloff_modelled():
            compat.set_soft_falloff(data, not compat.soft_falloff(data))
        ob = bpy.data.objects.new("PRT Light", data)
        ob.location = location
        collection = context.collection or context.scene.collection
        collection.objects.link(ob)
        for other in context.selected_objects:
            other.select_set(False)
        ob.select_set(True)
        context.view_layer.objects.active = ob
        self.report({"INFO"}, f"Added '{ob.name}': radius {radius:.3g} m, power {power:.3g} W")
        return {"FINISHED"}


def subdivide(ob, levels: int, context=None) -> tuple[int, int]:
    """Subdivide ``ob``'s mesh in place with a Simple Subdivision of ``levels``.

    The bake is stored on the original mesh and refuses modifiers that change the topology, so
    the modifier (``SUBDIVISION_NAME``, Simple: the shape does not change) is added first in the
    stack and applied at once. Returns (vertices before, vertices after).
    """
    before = len(ob.data.vertices)
    modifier = ob.modifiers.new(SUBDIVISION_NAME, "SUBSURF")
    modifier.subdivision_type = "SIMPLE"
    modifier.levels = levels
    modifier.render_levels = levels
    name = modifier.name
    with (context or bpy.context).temp_override(object=ob, active_object=ob):
        bpy.ops.object.modifier_move_to_index(modifier=name, index=0)
        bpy.ops.object.modifier_apply(modifier=name)
    return before, len(ob.data.vertices)


# --- fixes the panel's warnings offer (warnings.FIXES, the coarse mesh's Subdivide) ---------------


class _ObjectFix:
    """An undoable fix for the mesh object ``object_name`` of the scene (the panel's buttons):
    ``fix(context, ob)`` returns what it did, or raises :class:`FixRefused` with nothing changed."""

    bl_options = {"REGISTER", "UNDO"}

    object_name: StringProperty(name="Object", description="The mesh object to fix")

    @classmethod
    def poll(cls, context):
        return ACTIVE_JOB is None and context.mode == "OBJECT"

    def execute(self, context):
        ob = context.scene.objects.get(self.object_name)
        if ob is None or ob.type != "MESH":
            self.report({"ERROR"}, f"'{self.object_name}' is not a mesh object in this scene.")
            return {"CANCELLED"}
        if ob.library is not None or ob.data.library is not None:
            self.report({"ERROR"}, f"'{ob.name}' is linked from a library, so it cannot be changed here.")
            return {"CANCELLED"}
        try:
            done = self.fix(context, ob)
        except FixRefused as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        warnings.invalidate()
        self.report({"INFO"}, done)
        return {"FINISHED"}


class FixRefused(Exception):
    """A fix that cannot be made; one sentence, nothing changed."""


def modifiers_to_apply(ob) -> list[str]:
    """The viewport modifiers of ``ob`` from the top of its stack down to its last one that changes
    the topology (``scene_data.topology_changers``): applied in order, each is first when applied,
    so the result is the evaluated mesh above that point. Deforming modifiers below it stay."""
    changers = set(scene_data.topology_changers(ob))
    shown = [m.name for m in ob.modifiers if m.show_viewport]
    last = max((k for k, name in enumerate(shown) if name in changers), default=-1)
    return shown[: last + 1]


def apply_modifiers(ob, context=None) -> tuple[list[str], int, int]:
    """Apply :func:`modifiers_to_apply` of ``ob`` to its mesh; (their names, vertices before, after).

    Refuses (:class:`FixRefused`, nothing changed) a mesh other objects share, one with shape
    keys (Blender cannot apply a modifier to it), or one without such modifiers."""
    names = modifiers_to_apply(ob)
    if not names:
        raise FixRefused(f"'{ob.name}' has no modifier that changes its topology.")
    if ob.data.users > 1:
        raise FixRefused(f"'{ob.name}' shares its mesh '{ob.data.name}' with other objects, so its modifiers "
                         f"cannot be applied; make it single-user first.")
    if ob.data.shape_keys is not None:
        raise FixRefused(f"'{ob.name}' has shape keys, so Blender cannot apply its modifiers; apply or remove "
                         f"the shape keys first, or exclude it from the bake.")
    before = len(ob.data.vertices)
    with (context or bpy.context).temp_override(object=ob, active_object=ob):
        for k, name in enumerate(names):
            try:
                bpy.ops.object.modifier_apply(modifier=name)
            except RuntimeError as exc:
                done = f" ({', '.join(repr(n) for n in names[:k])} applied before it; Undo reverts them)" if k else ""
                raise FixRefused(f"Blender could not apply '{name}' to '{ob.name}': {str(exc).strip()}{done}.") from None
    return names, before, len(ob.data.vertices)


class PRT_OT_subdivide_for_bake(_ObjectFix, bpy.types.Operator):
    """Subdivide the mesh (Simple, shape unchanged) so it has enough vertices to hold shadows"""

    bl_idname = "prt.subdivide_for_bake"
    bl_label = "Subdivide for PRT"

    levels: IntProperty(name="Levels", description="Subdivision levels (each quadruples the face count)", default=2, min=1, max=6)

    def fix(self, context, ob):
        if ob.data.users > 1:
            raise FixRefused(f"'{ob.name}': its mesh is shared, so it cannot be subdivided in place.")
        try:
            before, after = subdivide(ob, self.levels, context)
        except RuntimeError as exc:
            raise FixRefused(f"'{ob.name}' could not be subdivided: {exc}") from None
        return f"Subdivided '{ob.name}' ({self.levels} levels: {before} → {after} vertices)"


class PRT_OT_apply_modifiers(_ObjectFix, bpy.types.Operator):
    """Apply the modifiers that change the object's topology (and those above them), so it can be baked"""

    bl_idname = "prt.apply_modifiers"
    bl_label = "Apply Modifiers for PRT"

    def fix(self, context, ob):
        names, before, after = apply_modifiers(ob, context)
        shown = ", ".join(f"'{n}'" for n in names)
        return f"Applied {shown} to '{ob.name}' ({before} → {after} vertices); it can be baked now."


class PRT_OT_make_single_user(_ObjectFix, bpy.types.Operator):
    """Give the object its own copy of its mesh (like Object > Relations > Make Single User > Object & Data), so it can be baked"""

    bl_idname = "prt.make_single_user"
    bl_label = "Make Single User for PRT"

    def fix(self, context, ob):
        others = scene_data.shared_mesh_users(ob)
        if not others:
            raise FixRefused(f"'{ob.name}' already has a mesh of its own.")
        old = ob.data
        ob.data = old.copy()
        return (f"'{ob.name}' now has its own mesh '{ob.data.name}' ('{old.name}' stays with "
                f"{', '.join(repr(o) for o in others)}); it can be baked now.")


class PRT_OT_exclude_object(_ObjectFix, bpy.types.Operator):
    """Leave the object out of Bake All Visible (it still casts shadows on the others)"""

    bl_idname = "prt.exclude_object"
    bl_label = "Exclude from PRT Bake"

    def fix(self, context, ob):
        ob.prt.exclude = True
        return f"'{ob.name}' is excluded from Bake All Visible; it still casts shadows on the others."


class PRT_OT_export_glb(bpy.types.Operator):
    """Export the baked objects, their lights and the camera to a .glb with the PRT transfer
    (docs/export.md)"""

    bl_idname = "prt.export_glb"
    bl_label = "PRT glTF 2.0 (.glb)"
    bl_options = {"REGISTER"}

    filepath: StringProperty(subtype="FILE_PATH")  # noqa: F821 - bpy annotations
    filter_glob: StringProperty(default="*.glb", options={"HIDDEN"})  # noqa: F821

    def invoke(self, context, event):
        if not self.filepath:
            stem = bpy.path.display_name_from_filepath(bpy.data.filepath) or "untitled"
            self.filepath = f"{stem}.glb"
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        path = bpy.path.ensure_ext(bpy.path.abspath(self.filepath), ".glb")
        try:
            report = export_gltf.export_glb(context.scene, path)
        except export_gltf.ExportError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for warning in report.warnings:
            self.report({"WARNING"}, warning)
        self.report({"INFO"}, f"Exported {len(report.objects)} PRT object(s) to '{report.path}'.")
        return {"FINISHED"}


def _export_menu(self, context):
    self.layout.operator(PRT_OT_export_glb.bl_idname, text=PRT_OT_export_glb.bl_label)


CLASSES = (PRT_OT_bake, PRT_OT_clear, PRT_OT_add_light, PRT_OT_subdivide_for_bake,
           PRT_OT_apply_modifiers, PRT_OT_make_single_user, PRT_OT_exclude_object, PRT_OT_export_glb)


def register():
    bpy.types.TOPBAR_MT_file_export.append(_export_menu)


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(_export_menu)
    global ACTIVE_JOB
    if ACTIVE_JOB is not None:
        ACTIVE_JOB.request_cancel()
        ACTIVE_JOB.run_to_end()
        ACTIVE_JOB = None
