"""The "PRT" tab of the 3D viewport's sidebar (N panel).

One panel, top to bottom: bake settings, the bake buttons (or the running bake's progress),
the preview toggle and Add PRT Light, the active object's exclusion, the last bake's figures and
the ray backend in use, the band-limit figure per light (``warnings.band_limit_report``), and
the warnings (``warnings.cached``; a coarse mesh gets a one-click Subdivide button).
"""

from __future__ import annotations

import json
import math
import textwrap

import bpy

from ..core.rays import embreex_available
from . import bake, jobs, operators, texture, warnings
from .scene_data import PRTBakeError
from .settings import TEXTURE_MEMORY_CAP

WRAP_PIXELS_PER_CHAR = 7.0  # rough width of a UI character at 1× scale, for wrapping labels
DEFAULT_WRAP = 40


def last_bake(scene) -> dict:
    """The last bake's figures (``scene.prt.last_bake`` JSON), {} if none or unreadable."""
    text = scene.prt.last_bake
    if not text:
        return {}
    try:
        data = json.loads(text)
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}


def bake_figures(data: dict) -> list[tuple[str, str]]:
    """(label, value) rows for the panel from the last-bake JSON (``bake.BakeReport.to_dict``)."""
    if not data:
        return []
    objects = [o for o in data.get("objects", ()) if isinstance(o, dict)]
    settings = data.get("settings", {})
    rows = []
    if settings:
        rows.append(("Settings", f"{settings.get('transfer', '?').title()}, order {settings.get('order', '?')}, "
                                 f"{settings.get('samples', '?')} spp"))
    rows.append(("Time", jobs.format_seconds(float(data.get("seconds", 0.0)))))
    rays_per_s = float(data.get("rays_per_s", 0.0))
    rows.append(("Rays/s", f"{rays_per_s / 1e6:.2f} M" if rays_per_s > 0 else "no rays"))
    rows.append(("Backend", str(data.get("backend", "none"))))
    rows.append(("Objects", str(len(objects))))
    skipped = sum(int(o.get("skipped", 0)) for o in objects)
    receivers = sum(int(o.get("receivers", 0)) for o in objects)
    rows.append(("Skipped receivers", f"{skipped} of {receivers}"))
    measured = [o for o in objects if math.isfinite(float(o.get("stderr_mean_rel", math.nan)))
                and int(o.get("rays", 0)) > 0]
    if measured:
        worst = [float(o.get("stderr_max_rel", 0.0)) for o in measured]
        weights = [max(1, int(o.get("receivers", 0))) for o in measured]
        mean = sum(float(o["stderr_mean_rel"]) * w for o, w in zip(measured, weights)) / sum(weights)
        rows.append(("Standard error", f"{100.0 * mean:.1f}% mean, {100.0 * max(worst):.1f}% max"))
    return rows


def _wrap(context, text: str) -> list[str]:
    region = getattr(context, "region", None)
    width = getattr(region, "width", 0) or 0
    scale = getattr(getattr(context, "preferences", None), "system", None)
    scale = getattr(scale, "ui_scale", 1.0) or 1.0
    chars = int(width / (WRAP_PIXELS_PER_CHAR * scale)) - 2 if width else DEFAULT_WRAP
    return textwrap.wrap(text, max(chars, 16)) or [""]


def draw_wrapped(layout, context, text: str, icon: str = "NONE"):
    col = layout.column(align=True)
    for i, line in enumerate(_wrap(context, text)):
        col.label(text=line, icon=icon if i == 0 else "BLANK1")


class PRT_PT_panel(bpy.types.Panel):
    bl_label = "PRT"
    bl_idname = "PRT_PT_panel"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRT"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        settings = scene.prt
        layout.use_property_split = True
        layout.use_property_decorate = False

        job = operators.ACTIVE_JOB
        col = layout.column()
        col.enabled = job is None
        col.prop(settings, "order")
        col.prop(settings, "transfer")
        sub = col.column()
        sub.enabled = settings.transfer != "UNSHADOWED"
        sub.prop(settings, "samples")
        sub = col.column()
        sub.enabled = settings.transfer == "INTERREFLECTED"
        sub.prop(settings, "bounces")
        sub = col.column()
        sub.enabled = settings.transfer != "UNSHADOWED"
        sub.prop(settings, "shells")
        col.prop(settings, "target")
        sub = col.column()
        sub.enabled = settings.target == "TEXTURE" or _any_texture_override(context)
        sub.prop(settings, "texture_size")
        sub.prop(settings, "texel_density")
        sub.prop(settings, "uv_map")
        sub.prop(settings, "make_uv")
        if sub.enabled:
            draw_texture_memory(sub, context, scene)
        col.prop(settings, "light_model")
        col.prop(settings, "window")
        col.prop(settings, "cpu_preview")
        col.prop(settings, "seed")

        layout.separator()
        if job is not None:
            box = layout.box()
            box.progress(factor=job.fraction, type="BAR", text=jobs.progress_text(
                job.fraction, job.rays_per_s, job.seconds_left))
            box.label(text="Esc cancels and keeps the previous bake", icon="CANCEL")
        else:
            col = layout.column(align=True)
            col.operator("prt.bake", text="Bake Selected", icon="RENDER_STILL").scope = "SELECTED"
            col.operator("prt.bake", text="Bake All Visible", icon="SCENE_DATA").scope = "VISIBLE"
            col.operator("prt.clear", text="Clear Bake", icon="TRASH").scope = "SELECTED"

        row = layout.row(align=True)
        row.prop(settings, "preview", toggle=True, icon="SHADING_RENDERED")
        row.operator("prt.add_light", text="Add PRT Light", icon="LIGHT_POINT")

        ob = context.active_object
        if ob is not None and ob.type == "MESH" and hasattr(ob, "prt"):
            layout.prop(ob.prt, "exclude")
            layout.prop(ob.prt, "target", text="Object Target")
            row = layout.row()
            row.enabled = ob.prt.target == "TEXTURE" or (ob.prt.target == "SCENE" and settings.target == "TEXTURE")
            row.prop(ob.prt, "texture_size", text="Object Texture Size")

        draw_last_bake(layout, context, scene)
        draw_lights(layout, context, scene)
        draw_warnings(layout, context, scene)


#: Objects the panel lists one by one in the texture memory figures (the rest are summed).
_MEMORY_LINES = 4


def draw_texture_memory(layout, context, scene) -> None:
    """Each selected texture object's size and memory (``texture.memory_figures``, the figures
    the memory cap checks), and their total."""
    try:
        config = bake.resolve_settings(scene)
        figures = texture.memory_figures(config, context.selected_objects, context.evaluated_depsgraph_get())
    except PRTBakeError as exc:
        layout.label(text=str(exc), icon="ERROR")
        return
    if not figures:
        layout.label(text="No selected object bakes to a texture")
        return
    for name, size, nbytes in figures[:_MEMORY_LINES]:
        layout.label(text=f"{name}: {size}² px, up to {nbytes / 2**20:.0f} MB")
    if len(figures) > _MEMORY_LINES:
        layout.label(text=f"… and {len(figures) - _MEMORY_LINES} more")
    total = sum(f[2] for f in figures)
    layout.label(text=f"Selected: up to {total / 2**20:.0f} MB of the {TEXTURE_MEMORY_CAP / 2**30:.0f} GB cap")


def _any_texture_override(context) -> bool:
    ob = context.active_object
    return ob is not None and hasattr(ob, "prt") and ob.prt.target == "TEXTURE"


def draw_last_bake(layout, context, scene):
    """The last bake's figures and notes, and which ray backend bakes use."""
    data = last_bake(scene)
    box = layout.box()
    box.label(text="Last Bake", icon="INFO")
    rows = bake_figures(data)
    if not rows:
        box.label(text="No bake yet")
    for name, value in rows:
        split = box.split(factor=0.4)
        split.label(text=name)
        split.label(text=value)
    for note in data.get("notes", ()) or ():
        draw_wrapped(box, context, str(note), icon="INFO")
    for item in data.get("skipped", ()) or ():  # objects a Bake All Visible left out
        if isinstance(item, dict):
            draw_wrapped(box, context, f"Skipped: {item.get('reason', item.get('object', '?'))}", icon="ERROR")
    if not embreex_available():
        box.label(text="embreex not found: bakes use", icon="ERROR")
        box.label(text="Blender's BVHTree (about 15× slower)", icon="BLANK1")


def draw_lights(layout, context, scene):
    """Per light: the share of its energy the order holds, and its ringing."""
    rows = warnings.band_limit_report(scene)
    if not rows:
        return
    box = layout.box()
    box.label(text=f"Band Limit at Order {rows[0]['order']}", icon="LIGHT")
    for row in rows:
        split = box.split(factor=0.5)
        split.label(text=str(row["light"]))
        text = f"{100.0 * float(row['energy_share']):.0f}% held"
        lobe = float(row["negative_lobe"])
        if lobe < -0.005:
            text += f", ringing {100.0 * lobe:.0f}%"
        split.label(text=text)


def draw_warnings(layout, context, scene):
    """Every warning, wrapped; a coarse mesh gets its Subdivide button, an object Bake All
    Visible would skip its fixes (``warnings.FIXES``)."""
    found, up_to_date = warnings.cached(scene, context.view_layer)
    if not up_to_date:
        _redraw_later()
    if not found:
        return
    box = layout.box()
    box.alert = True
    box.label(text="Warnings", icon="ERROR")
    for item in found:
        draw_wrapped(box, context, item.message, icon="DOT")
        if item.kind == "COARSE":
            op = box.operator("prt.subdivide_for_bake", text=f"Subdivide '{item.object_name}'", icon="MOD_SUBSURF")
            op.object_name = item.object_name
            op.levels = item.levels
        if item.fixes:
            row = box.row(align=True)
            for key in item.fixes:
                idname, label, icon = warnings.FIXES[key]
                row.operator(idname, text=label, icon=icon).object_name = item.object_name


def _redraw_sidebars():
    for window in getattr(bpy.context.window_manager, "windows", ()):
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()
    return None  # a one-shot timer


def _redraw_later():
    """Redraw the sidebars once the throttled warning checks are due (GUI only)."""
    if not bpy.app.background and not bpy.app.timers.is_registered(_redraw_sidebars):
        bpy.app.timers.register(_redraw_sidebars, first_interval=warnings.CACHE_SECONDS)


def unregister():
    if bpy.app.timers.is_registered(_redraw_sidebars):
        bpy.app.timers.unregister(_redraw_sidebars)


CLASSES = (PRT_PT_panel,)
