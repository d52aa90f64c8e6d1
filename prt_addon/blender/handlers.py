"""Every persistent handler of the add-on: the live PRT preview and the panel's warning cache.

* ``depsgraph_update_post`` and ``frame_change_post``: when the preview is on and something the
  preview reads changed (a light's transform, power, colour, radius, angle or visibility; the
  World; a baked object's transform or bake), write the distant inputs (Sun, World, DISTANT
  Point lights, once per baked object at its centre) and the CPU preview; when the *structure*
  changed (lights added/removed/hidden, a bake's order or layout, the light model) rebuild
  through ``preview.refresh``. LOCAL Point lights need no Python: drivers carry them.
* The CPU preview (``cpu_preview.write_cpu``) in a depsgraph update does at most
  ``cpu_preview.STEP_MS`` of work and leaves the rest to ``bpy.app.timers`` steps when Blender
  has a UI; frame changes (animation renders) block and finish any pending step first.
* ``load_post``: forget everything cached (no references survive a file load), clear the
  keyframes earlier versions left on the node groups' drivers (``drivers.repair``) and re-sync.
* ``undo_post`` / ``redo_post``: forget the cache so the next update re-checks.
* A World that is rendered to be projected (``world_render``: any World but a constant or a plain
  environment image) renders in a child process; when it lands, ``world_render.on_ready`` calls
  :func:`on_world_ready`, which re-syncs every previewing scene (the World's signature carries
  ``world_render.generation``).
* The panel's warnings (``warnings.cached``): every depsgraph update tells them whether geometry
  changed (``warnings.note_updates``); load, undo and redo drop them (``warnings.invalidate``).

Re-entrancy: writing node inputs or attributes inside a handler triggers another update; a
module flag drops nested calls and the signature check drops the follow-up call. Nothing is
cached but names and numbers. During a render (``bpy.app.is_job_running('RENDER')``) only values
are written — never nodes, drivers or materials — so the render thread sees no structural edits.
"""

from __future__ import annotations

import time

import bpy
from bpy.app.handlers import persistent

from . import (bake, bounce_preview, cpu_preview, drivers, layout, node_group, preview, scene_lights, settings, warnings,
               world_render)

_busy = False
_state: dict = {}  # scene name → (structure signature, value signature)
stats = {"calls": 0, "skipped": 0, "writes": 0, "rebuilds": 0, "last_ms": 0.0}


def _bake_signature(scene) -> tuple:
    parts = []
    for ob in bake.baked_objects(scene):
        meta = ob.data.get(layout.META_KEY)
        get = meta.get if meta is not None and hasattr(meta, "get") else (lambda k, d=None: d)
        parts.append((ob.name, ob.data.name, get("order"), get("channels"), get("domain"),
                      tuple(str(a) for a in (get("attributes") or ())), get("mesh_hash"),
                      len(ob.material_slots), bounce_preview.signature(ob)))
    return tuple(parts)


def _signatures(scene, depsgraph=None):
    """(structure, point-light values, Sun/World values, baked-object transforms)."""
    lights = scene_lights.signature(scene, depsgraph=depsgraph)
    model, window = settings.light_model_and_window(scene)
    structure = (model, window, settings.cpu_for_all(scene), _bake_signature(scene),
                 tuple((p[0], p[1], p[2]) for p in lights if p[0] != "world"))  # name, type, Shadow
    local = ("POINT", "SPOT", "AREA")  # in drivers under LOCAL
    points = tuple(p for p in lights if p[0] != "world" and p[1] in local)
    distant = tuple(p for p in lights if p[0] == "world" or p[1] not in local)
    objects = tuple((ob.name, tuple(map(tuple, scene_lights.evaluated(ob, depsgraph).matrix_world)))
                    for ob in bake.baked_objects(scene))
    return structure, points, distant, objects


def forget(*_args) -> None:
    """Drop every cached signature and CPU-preview read (after load, undo, redo, or unregister)."""
    _state.clear()
    cpu_preview.forget()
    bounce_preview.forget()


def sync(scene, force: bool = False, depsgraph=None, blocking: bool = True) -> str:
    """Bring ``scene``'s preview up to date; returns what was done ("skip", "values", "rebuild").

    ``depsgraph`` (the one a handler receives) is where light and object transforms are read:
    during an animation render it is the render's own, whose frame the originals do not show.
    ``blocking=False`` (depsgraph updates in the UI) lets a large CPU preview finish in timer
    steps (``cpu_preview.write_cpu``); frame changes and renders always finish here.
    """
    global _busy
    if _busy or scene is None or getattr(scene, "prt", None) is None or not scene.prt.preview:
        return "off"
    _busy = True
    start = time.perf_counter()
    try:
        stats["calls"] += 1
        if blocking and cpu_preview.pending():
            cpu_preview.finish()  # a frame change or render must not see a half-done timer job
        new = _signatures(scene, depsgraph)
        key = scene.name_full
        old = _state.get(key)
        if not force and old is not None and old == new:
            stats["skipped"] += 1
            return "skip"
        if force or old is None or old[0] != new[0] or not preview.is_enabled(scene):
            if bpy.app.is_job_running("RENDER"):
                return "deferred"
            preview.refresh(scene)
            bounce_preview.write(scene, {}, depsgraph)
            stats["rebuilds"] += 1
            done = "rebuild"
        else:
            # LOCAL Point lights live in drivers: only Sun/World changes need the distant inputs.
            local = settings.light_model_and_window(scene)[0] == "LOCAL"
            light_sets: dict = {}
            done = "skip"
            if not local or old[2] != new[2]:
                cpu_preview.write_distant(scene, light_sets, depsgraph)
                done = "values"
            if cpu_preview.write_cpu(scene, False, light_sets, depsgraph, blocking=blocking):
                done = "values"
            if (old[1] != new[1] or old[3] != new[3]) and bounce_preview.write(scene, light_sets, depsgraph):
                done = "values"  # near-light bounces follow the Point lights
            stats["writes" if done == "values" else "skipped"] += 1
        _state[key] = _signatures(scene, depsgraph)
        return done
    finally:
        stats["last_ms"] = 1000.0 * (time.perf_counter() - start)
        _busy = False


@persistent
def on_depsgraph_update(scene, depsgraph=None):
    sync(scene, depsgraph=depsgraph, blocking=False)
    if depsgraph is not None:
        warnings.note_updates(depsgraph)


@persistent
def on_frame_change(scene, depsgraph=None):
    done = sync(scene, depsgraph=depsgraph)
    if done == "values" and depsgraph is not None:
        # The depsgraph was evaluated before this handler ran; re-evaluate the values just
        # written so this frame shows them (an animation render reads them right after).
        depsgraph.update()


@persistent
def on_load(*_args):
    forget()
    for tree in bpy.data.node_groups:
        if tree.name.startswith(node_group.GROUP_PREFIX):
            drivers.repair(tree)  # drivers saved by versions that kept Blender's default keyframes
    for scene in bpy.data.scenes:
        if getattr(scene, "prt", None) is not None and scene.prt.preview:
            sync(scene, force=True)
    warnings.invalidate()


@persistent
def on_undo(*_args):
    forget()
    warnings.invalidate()


def on_world_ready():
    """A rendered World landed (``world_render.poll``): bring every previewing scene up to date."""
    for scene in bpy.data.scenes:
        if getattr(scene, "prt", None) is not None and scene.prt.preview:
            sync(scene, blocking=False)


_HANDLERS = (
    ("depsgraph_update_post", on_depsgraph_update),
    ("frame_change_post", on_frame_change),
    ("load_post", on_load),
    ("undo_post", on_undo),
    ("redo_post", on_undo),
)


def _ours(fn) -> bool:
    return getattr(fn, "__module__", None) == __name__


def register():
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        for old in [h for h in lst if _ours(h) and h.__name__ == fn.__name__]:
            lst.remove(old)
        lst.append(fn)
    world_render.on_ready[:] = [f for f in world_render.on_ready if getattr(f, "__name__", "") != "on_world_ready"]
    world_render.on_ready.append(on_world_ready)
    warnings.invalidate()


def unregister():
    for name, _fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        for old in [h for h in lst if _ours(h)]:
            lst.remove(old)
    world_render.on_ready[:] = [f for f in world_render.on_ready if getattr(f, "__name__", "") != "on_world_ready"]
    world_render.cancel()
    forget()
    warnings.invalidate()
