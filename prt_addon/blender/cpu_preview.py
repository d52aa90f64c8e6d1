"""What the preview writes on every update: distant inputs and the CPU preview.

* ``write_distant``: the ``L0 … L{n²-1}`` inputs of every preview material's group node — Sun,
  World and (DISTANT model) Point lights projected once per object at its world bounding-box
  centre (``object_distant``).
* ``write_cpu``: the same maths as the node group in numpy, up to the albedo: the irradiance
  ``max(0, Σ_i L_i T_i)`` (``cpu_irradiance``) written to the colour attribute ``prt_shaded``
  of the objects whose preview falls back to it (EEVEE's attribute limit), or of every baked
  object when ``scene.prt.cpu_preview`` is on. The fallback material multiplies it by the
  material's albedo source (``preview``), so textures show as on the GPU path. Reads are cached
  per object, unchanged objects skipped, large meshes finished over timer steps (below).
"""

from __future__ import annotations

import time

import bpy
import numpy as np

from ..core import lights as core_lights
from ..core import shading
from . import (bake, bounce_preview, layout, materials, node_group, records, scene_data, scene_lights, settings,
               texture)

CPU_ATTRIBUTE = "prt_shaded"


def lights_at(light_sets: dict, scene, order: int, depsgraph=None):
    """``scene_lights.collect(scene, order)``, once per order for all the objects of one update."""
    lights = light_sets.get(order)
    if lights is None:
        lights = light_sets[order] = scene_lights.collect(scene, order, depsgraph=depsgraph)
    return lights


def _read_co(mesh, out) -> None:
    """Vertex positions into ``out`` (float32, V·3): the ``position`` attribute's ``foreach_get``
    is a copy (1.4 ms at 1M vertices), ``vertices.foreach_get("co")`` goes item by item (31 ms)."""
    position = mesh.attributes.get("position")
    if position is not None and position.data_type == "FLOAT_VECTOR" and position.domain == "POINT":
        position.data.foreach_get("vector", out)
    else:
        mesh.vertices.foreach_get("co", out)


def receiver_mesh(ob, depsgraph=None):
    """The mesh whose first ``len(ob.data.vertices)`` vertices are where ``ob`` was baked: its
    evaluated mesh when it is baked through its subdivision (those vertices on the limit surface,
    ``scene_data.subdivided``), else ``ob.data``. The node tree shades the evaluated surface, so
    the CPU preview evaluates the lights there too."""
    if scene_data.subdivision_modifier(ob) is None:
        return ob.data
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    evaluated = ob.evaluated_get(depsgraph).data
    return evaluated if scene_data.subdivided(ob, evaluated) else ob.data


def _receiver_co(ob, depsgraph=None) -> np.ndarray:
    """Object-space positions (V, 3) float32 of ``ob``'s base vertices where they were baked."""
    mesh = receiver_mesh(ob, depsgraph)
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    _read_co(mesh, co)
    return co.reshape(-1, 3)[:len(ob.data.vertices)]


def _local_positions(ob, domain, depsgraph=None) -> np.ndarray:
    mesh = ob.data
    co = _receiver_co(ob, depsgraph).astype(np.float64)
    if domain == "CORNER":
        idx = np.empty(len(mesh.loops), dtype=np.int32)
        mesh.loops.foreach_get("vertex_index", idx)
        co = co[idx]
    return co


def object_center(ob) -> np.ndarray:
    """World-space centre of ``ob``'s bounding box (where DISTANT projects its lights)."""
    m = np.array(ob.matrix_world, dtype=np.float64)
    corners = np.array([tuple(c) for c in ob.bound_box], dtype=np.float64)
    return m[:3, :3] @ corners.mean(axis=0) + m[:3, 3]


def object_distant(scene_light_set, ob, model, window="none") -> np.ndarray:
    """The distant coefficients (n², 3) one object's material receives."""
    win = None if window == "none" else window
    order = scene_light_set.order
    spheres = scene_light_set.spheres if model == "DISTANT" else ()
    return core_lights.project_distant(order, spheres, scene_light_set.suns, scene_light_set.world,
                                       center=object_center(ob), window=win)


def _inputs(scene, ob, light_set, depsgraph):
    """(spheres, distant (n², 3), window, placed matrix) ``ob``'s CPU preview shades with."""
    model, window = settings.light_model_and_window(scene)
    placed = scene_lights.evaluated(ob, depsgraph)
    distant = object_distant(light_set, placed, model, window)
    spheres = tuple(light_set.spheres) if model == "LOCAL" else ()
    return spheres, distant, None if window == "none" else window, np.array(placed.matrix_world, dtype=np.float64)


def _local_normals(ob, domain, depsgraph=None) -> np.ndarray:
    """Object-space normals (E, 3) float64 of the storage domain (what the zero shell needs),
    of the surface ``receiver_mesh`` gives."""
    if domain == "CORNER":
        mesh = ob.data
        nrm = np.empty(len(mesh.loops) * 3, dtype=np.float32)
        mesh.corner_normals.foreach_get("vector", nrm)
    else:
        mesh = receiver_mesh(ob, depsgraph)
        nrm = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.vertex_normals.foreach_get("vector", nrm)
    return nrm.reshape(-1, 3)[:len(ob.data.vertices) if domain != "CORNER" else None].astype(np.float64)


def _to_world_normals(local_normals, matrix) -> np.ndarray:
    """Unit world-space normals: object-space normals times the inverse transpose of ``matrix``."""
    n = local_normals @ np.linalg.inv(matrix[:3, :3])
    length = np.linalg.norm(n, axis=1)
    return n / np.where(length > 0.0, length, 1.0)[:, None]


def _shell_inputs(ob, meta):
    """(direct shells (E, K, n²), knots) of a LOCAL shells bake (layout v2), or None."""
    if layout.shell_count(meta) <= 1:
        return None
    shells_t, _radii, _top = layout.read_shells(ob.data)
    return shells_t, layout.shell_knots(meta)


def _local_part(transfer, shells, positions, normals, spheres, window, bounce) -> np.ndarray:
    """``Σ L·T`` of the LOCAL sphere lights (N, 3), through the distance shells when baked.

    With near-light bounces (``bounce``) the lights read the direct shells alone: their bounce
    is ``prt_bounce`` (``bounce_preview``), not the interreflected transfer's."""
    if shells is None:
        return shading.local_sum(transfer, positions, spheres, window, normals)
    return shading.local_shells_sum(transfer, shells[0], shells[1], positions, normals, spheres, window,
                                    transfer_bounce=not bounce)


def _irradiance(transfer, positions, spheres, distant, window) -> np.ndarray:
    """``min(max(0, Σ_i L_i T_i), AMPLITUDE_MAX)`` (E, 3): ``core.shading.shade`` at albedo 1."""
    return shading.shade(transfer, 1.0, positions=positions, spheres=spheres, distant=distant, window=window)


def _clamped(total) -> np.ndarray:
    """``shading.shade``'s ending at albedo 1: clamp at 0, finite, at most AMPLITUDE_MAX."""
    np.maximum(total, 0.0, out=total)
    return np.minimum(np.nan_to_num(total, nan=0.0, posinf=core_lights.AMPLITUDE_MAX, neginf=0.0),
                      core_lights.AMPLITUDE_MAX)


def cpu_irradiance(scene, ob, light_set=None, depsgraph=None) -> np.ndarray:
    """What the CPU preview stores in ``prt_shaded`` for ``ob`` (E, 3), in float64.

    The irradiance ``max(0, Σ_i L_i T_i)`` before albedo (RGB for coloured transfer): the
    preview material multiplies it by the material's own albedo source (``preview``), texture
    and all, exactly as the node group does on the GPU path. Reads the mesh afresh (no cache).
    """
    transfer, meta = layout.read_transfer(ob.data)
    order = int(meta["order"])
    if light_set is None or light_set.order != order:
        light_set = scene_lights.collect(scene, order, depsgraph=depsgraph)
    spheres, distant, window, matrix = _inputs(scene, ob, light_set, depsgraph)
    domain = str(meta["domain"])
    positions = _local_positions(ob, domain, depsgraph) @ matrix[:3, :3].T + matrix[:3, 3]
    shells = _shell_inputs(ob, meta) if spheres else None
    if not spheres:
        return _irradiance(transfer, positions, (), distant, window)
    needs_normals = shells is not None or any(shading.casts_no_shadow(s) for s in spheres)
    normals = _to_world_normals(_local_normals(ob, domain, depsgraph), matrix) if needs_normals else None
    bounce = bounce_preview.has_bounce(ob)
    total = shading.distant_sum(transfer, distant) + _local_part(
        transfer, shells, positions, normals, spheres, window, bounce)
    return bounce_preview.add_cpu(scene, ob, _clamped(total), 1.0, light_set, depsgraph)


_texels: dict = {}  # object name → ((image, texture size, world matrix), texture.TextureTexels)


def texture_irradiance(scene, ob, light_set=None, depsgraph=None):
    """What the CPU preview writes for a texture bake (layout v3): the irradiance
    ``max(0, Σ_i L_i T_i)`` (K, 3) at the K covered texels (world positions now, distance shells
    when baked) and those texels (``texture.TextureTexels``, rasterised once per placement)."""
    transfer, meta = texture.read_transfer(ob.data)
    order, size = int(meta["order"]), int(meta["texture_size"])
    if light_set is None or light_set.order != order:
        light_set = scene_lights.collect(scene, order, depsgraph=depsgraph)
    spheres, distant, window, matrix = _inputs(scene, ob, light_set, depsgraph)
    key = (str(meta["image"]), size, matrix.tobytes())
    cached = _texels.get(ob.name_full)
    if cached is None or cached[0] != key:
        graph = depsgraph if depsgraph is not None else bake.depsgraph_of(scene)
        cached = _texels[ob.name_full] = (key, texture.object_texels(ob, graph, str(meta["uv_map"]), size))
    tt = cached[1]
    index = tt.texels.index
    shells = None
    if spheres and layout.shell_count(meta) > 1:
        shells_t, _radii, _top = texture.read_shells(ob.data)
        shells = (shells_t[index], layout.shell_knots(meta), tt.normals)
    return shading.shade(transfer[index], 1.0, positions=tt.positions, spheres=spheres, distant=distant,
                         window=window, shells=shells), tt


def cpu_shade(scene, ob, light_set=None, depsgraph=None) -> np.ndarray:
    """What the CPU preview shows for an untextured ``ob`` (E, 3): ``cpu_irradiance`` times the
    albedo the bake reads (``materials.element_albedo``; an image's mean, so only a reference)."""
    meta = layout.read_meta(ob.data)
    irradiance = cpu_irradiance(scene, ob, light_set, depsgraph)
    return np.minimum(irradiance * materials.element_albedo(ob, str(meta["domain"])), core_lights.AMPLITUDE_MAX)


def _cpu_attribute(mesh, domain):
    attr = mesh.attributes.get(CPU_ATTRIBUTE)
    if attr is not None and (attr.domain != domain or attr.data_type != "FLOAT_COLOR"):
        mesh.attributes.remove(attr)
        attr = None
    if attr is None:
        active = mesh.attributes.active_color_name
        attr = mesh.attributes.new(CPU_ATTRIBUTE, "FLOAT_COLOR", domain)
        if active and mesh.attributes.get(active) is not None:
            mesh.attributes.active_color_name = active
    return attr


def _store(mesh, rgba_flat, domain) -> None:
    _cpu_attribute(mesh, domain).data.foreach_set("color", rgba_flat)
    mesh.update_tag()


def write_distant(scene, light_sets=None, depsgraph=None) -> int:
    """Write the distant inputs of every preview material (Sun, World, DISTANT Point lights).

    Cheap (no node or driver changes): what the handlers call per update. Returns the number
    of materials written.
    """
    model, window = settings.light_model_and_window(scene)
    light_sets = {} if light_sets is None else light_sets
    written = 0
    for ob in bake.baked_objects(scene):
        record = records.record(ob)
        if record is None:
            continue
        nodes = [n for n in (node_group.group_node(m) for m in records.preview_materials(ob)) if n is not None]
        if not nodes:
            continue
        order = int(nodes[0].node_tree.get("prt_order", 0))
        if order < 1:
            continue
        lights = lights_at(light_sets, scene, order, depsgraph)
        coeffs = object_distant(lights, scene_lights.evaluated(ob, depsgraph), model, window)
        coeffs = np.clip(np.nan_to_num(coeffs), -core_lights.AMPLITUDE_MAX, core_lights.AMPLITUDE_MAX)
        for node in nodes:
            values = np.empty(3 * len(node.inputs), dtype=np.float32)
            node.inputs.foreach_get("default_value", values)
            values[3:3 + coeffs.size] = coeffs.ravel()
            node.inputs.foreach_set("default_value", values)
            node.id_data.update_tag()
            written += 1
    return written


# --------------------------------------------------------------------------- live CPU preview
#
# Per object a cache (``_Entry``) holds what a light move does not change: the transfer as read
# (float32), the local positions, the world positions of the last placement and the RGBA output
# buffer that ``foreach_set`` writes. It is keyed by the mesh's pointer, element count and bake
# metadata, so a re-bake, an undo or a load (``forget``) reads afresh. An object whose inputs
# (lights, World, placement) equal those of its last write is skipped. The work of one update is
# a generator per object that yields between chunks: headless, during renders and for small
# meshes it runs to the end inside the handler; in the UI, what does not fit ``STEP_MS`` carries
# on in ``bpy.app.timers`` steps (a newer update restarts it with the newer lights).

STEP_MS = 30.0  # longest stretch of CPU-preview work per handler call or timer step
CHUNK = 16384  # elements shaded between two time checks
use_timers = None  # None: whenever Blender runs with a UI (bpy.app.background is False)
stats = {"steps": 0, "max_step_ms": 0.0, "reads": 0, "writes": 0, "skips": 0}


class _Entry:
    """What a light move does not change: the transfer as stored (``layout.pack``'s (A, E, 4)
    float32; unpacked chunk by chunk), the local positions (float32), the distant sum and the
    RGBA buffer ``foreach_set`` writes."""

    __slots__ = ("key", "packed", "order", "channels", "local", "rgba", "written", "distant", "distant_sum",
                 "shells", "normals")

    def __init__(self, key, packed, order, channels, local, shells=None, normals=None):
        self.key, self.packed, self.order, self.channels, self.local = key, packed, order, channels, local
        self.shells, self.normals = shells, normals  # distance shells (and knots), object-space normals
        self.written = self.distant = self.distant_sum = None
        self.rgba = np.ones((packed.shape[1], 4), dtype=np.float32)

    def transfer(self, lo, hi) -> np.ndarray:
        # float64: the same values, and numpy's mixed-type sums are ~3× slower
        return layout.unpack(self.packed[:, lo:hi], self.order, self.channels).astype(np.float64)


_cache: dict = {}  # object name → _Entry
_pending: list = []  # generators of the update in progress (timers)


def forget(name=None) -> None:
    """Drop the cached reads of object ``name`` (or of all; after re-bake, undo, load)."""
    if name is None:
        _cache.clear()
        _texels.clear()
        _pending.clear()
        if bpy.app.timers.is_registered(_timer_step):
            bpy.app.timers.unregister(_timer_step)
    else:
        _cache.pop(name, None)
        _texels.pop(name, None)


_PROBES = 16  # transfer values sampled into the key: a re-bake with the same metadata shows too


def _key(ob, meta) -> tuple:
    mesh = ob.data
    names = meta.get("attributes") or ()
    first = mesh.attributes.get(str(names[0])) if len(names) else None
    probes = ()
    if first is not None and len(first.data):
        data = first.data
        probes = tuple(tuple(data[int(i)].color) for i in np.linspace(0, len(data) - 1, _PROBES))
    return (mesh.as_pointer(), mesh.name_full, len(mesh.vertices), len(mesh.loops),
            tuple(sorted((k, str(v)) for k, v in meta.items())), probes)


def _entry(ob, key, meta):
    """The cached reads of ``ob`` under ``key``; read afresh, one attribute per step, when they
    differ (``layout.read_transfer``'s checks, without its whole-array unpack)."""
    entry = _cache.get(ob.name_full)
    if entry is not None and entry.key == key:
        return entry
    name, mesh = ob.name_full, ob.data
    order, channels, domain = int(meta["order"]), int(meta["channels"]), str(meta["domain"])
    names = layout.attribute_names(order, channels)
    count = layout.domain_size(mesh, domain)
    if [str(n) for n in meta.get("attributes", ())] != names or count != meta.get("count", count):
        raise layout.LayoutError(f"Mesh '{mesh.name}': the PRT metadata does not match the mesh; bake it again.")
    packed = np.empty((len(names), count, 4), dtype=np.float32)
    local = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    for slot in range(len(names) + 1):
        ob = bpy.data.objects.get(name)
        if ob is None or _key(ob, layout.read_meta(ob.data)) != key:
            return None  # changed while it was read
        if slot == len(names):
            local[:] = _receiver_co(ob).ravel()  # the depsgraph of now: this may run in a later step
            yield
            break
        attribute = ob.data.attributes.get(names[slot])
        if attribute is None or attribute.data_type != "FLOAT_COLOR" or attribute.domain != domain:
            raise layout.LayoutError(f"Mesh '{mesh.name}': PRT attribute '{names[slot]}' is missing or altered; "
                                     f"bake it again.")
        attribute.data.foreach_get("color", packed[slot].ravel())
        yield
    local = local.reshape(-1, 3)
    if domain == "CORNER":
        idx = np.empty(len(ob.data.loops), dtype=np.int32)
        ob.data.loops.foreach_get("vertex_index", idx)
        local = local[idx]
    shells = _shell_inputs(ob, meta)
    normals = _local_normals(ob, domain) if shells is not None else None  # the zero shell needs them
    entry = _cache[name] = _Entry(key, packed, order, channels, local, shells, normals)
    stats["reads"] += 1
    return entry


def _signature(spheres, distant, window, matrix) -> tuple:
    lights = tuple((s.matrix_world.tobytes(), s.shape, s.size, s.size_y, s.power, tuple(s.color), s.spread)
                   if core_lights.is_area(s) else
                   (tuple(s.position), s.radius, s.power, tuple(s.color), s.soft_falloff, s.shadow)
                   + (() if s.spot_axis is None else (tuple(s.spot_axis), s.spot_size, s.spot_blend)) for s in spheres)
    return lights, distant.tobytes(), window, matrix.tobytes()


def _object_job(scene, ob, light_set, depsgraph):
    """Shade ``ob`` into its cached buffer, yielding between chunks; True when it wrote."""
    meta = layout.read_meta(ob.data)
    spheres, distant, window, matrix = _inputs(scene, ob, light_set, depsgraph)
    sig = _signature(spheres, distant, window, matrix)
    name, key, domain = ob.name_full, _key(ob, meta), str(meta["domain"])
    has_attribute = CPU_ATTRIBUTE in ob.data.attributes
    bounce = bool(spheres) and bounce_preview.has_bounce(ob)
    entry = yield from _entry(ob, key, meta)  # ob is not used after a yield: it may be gone by then
    if entry is None:
        return False  # changed while it was read: a later update redoes it
    if entry.written == sig and has_attribute:
        stats["skips"] += 1
        return False
    count = len(entry.rgba)
    rotation, offset = matrix[:3, :3].T, matrix[:3, 3]
    shells = entry.shells if spheres else None
    needs_normals = shells is not None or any(shading.casts_no_shadow(s) for s in spheres)
    if needs_normals and entry.normals is None:  # a light with Shadow off: read them once, in a step
        ob = bpy.data.objects.get(name)
        if ob is None or _key(ob, layout.read_meta(ob.data)) != key:
            return False
        entry.normals = _local_normals(ob, domain)
        yield
    # With LOCAL lights the distant part (World, Suns) rarely changes when a light moves: its
    # sum Σ L_i T_i is kept per object and only the local part is shaded again.
    keep = bool(spheres)
    if keep and (entry.distant is None or not np.array_equal(entry.distant, distant)):
        part = np.empty((count, 3))  # kept only once complete (a newer update may cut in)
        for lo in range(0, count, CHUNK):
            hi = min(count, lo + CHUNK)
            part[lo:hi] = shading.distant_sum(entry.transfer(lo, hi), distant)
            yield
        entry.distant, entry.distant_sum = distant, part
    for lo in range(0, count, CHUNK):
        hi = min(count, lo + CHUNK)
        transfer = entry.transfer(lo, hi)
        if keep:
            positions = entry.local[lo:hi].astype(np.float64) @ rotation + offset
            part = None if shells is None else (shells[0][lo:hi], shells[1])
            normals = _to_world_normals(entry.normals[lo:hi], matrix) if needs_normals else None
            total = _local_part(transfer, part, positions, normals, spheres, window, bounce)
            total += entry.distant_sum[lo:hi]
            entry.rgba[lo:hi, :3] = _clamped(total)
        else:
            entry.rgba[lo:hi, :3] = _irradiance(transfer, None, (), distant, window)
        yield
    ob = bpy.data.objects.get(name)
    if ob is None or _cache.get(name) is not entry or _key(ob, layout.read_meta(ob.data)) != key:
        return False  # deleted, re-baked or undone in between: a later update redoes it
    if bounce:  # the near-light bounces, added before the material's albedo as in the node group
        entry.rgba[:, :3] = bounce_preview.add_cpu(scene, ob, entry.rgba[:, :3].astype(np.float64), 1.0,
                                                   light_set, depsgraph)
    _store(ob.data, entry.rgba.ravel(), domain)
    entry.written = sig
    stats["writes"] += 1
    return True


def _run(jobs, budget_ms) -> tuple[int, bool]:
    """Advance ``jobs`` (a list, consumed) for ``budget_ms`` (None: to the end) → (writes, done)."""
    start = time.perf_counter()
    written, piece = 0, 0.0
    while jobs:
        before = time.perf_counter()
        try:
            next(jobs[0])
        except StopIteration as stop:
            jobs.pop(0)
            written += bool(stop.value)
        except (layout.LayoutError, ReferenceError) as exc:
            jobs.pop(0)
            if not isinstance(exc, ReferenceError):
                records.messages[getattr(exc, "name", "") or "CPU preview"] = str(exc)
        now = time.perf_counter()
        piece = max(piece, now - before)  # stop before a piece like the longest so far would overrun
        if budget_ms is not None and jobs and 1000.0 * (now - start + piece) > budget_ms:
            break
    ms = 1000.0 * (time.perf_counter() - start)
    stats["steps"] += 1
    stats["max_step_ms"] = max(stats["max_step_ms"], ms)
    return written, not jobs


def _timer_step():
    _run(_pending, STEP_MS)
    return 0.0 if _pending else None


def _timers_wanted(blocking) -> bool:
    if blocking:
        return False
    wanted = (not bpy.app.background) if use_timers is None else bool(use_timers)
    return wanted and not bpy.app.is_job_running("RENDER")


def write_cpu(scene, cpu_all=False, light_sets=None, depsgraph=None, blocking=True) -> int:
    """Recompute ``prt_shaded`` for fallback objects (or every baked object with ``cpu_all``).

    ``blocking=False`` (the depsgraph handler in the UI) does at most ``STEP_MS`` of work here
    and the rest in timer steps; otherwise every object is finished before returning. Returns
    the objects written (so far).
    """
    cpu_all = cpu_all or settings.cpu_for_all(scene)
    light_sets = {} if light_sets is None else light_sets
    jobs = []
    written = 0
    for ob in bake.baked_objects(scene):
        record = records.record(ob)
        if record is None or not (cpu_all or record.get("fallback")):
            continue
        try:
            meta = layout.read_meta(ob.data)
            if layout.is_texture(meta):  # never a fallback: shaded when every object is asked for
                if cpu_all:
                    order = int(meta["order"])
                    irradiance, tt = texture_irradiance(scene, ob, lights_at(light_sets, scene, order, depsgraph),
                                                        depsgraph)
                    texture.write_shaded(ob.data, irradiance, tt.texels)
                    written += 1
                continue
            order = int(meta["order"])
            lights = lights_at(light_sets, scene, order, depsgraph)
            jobs.append(_guard(ob.name, _object_job(scene, ob, lights, depsgraph)))
        except (layout.LayoutError, KeyError, TypeError, ValueError) as exc:
            records.messages[ob.name] = str(exc)
    _pending.clear()  # a newer update supersedes what a timer had left
    timers = _timers_wanted(blocking)
    count, done = _run(jobs, STEP_MS if timers else None)
    written += count
    if not done:
        _pending.extend(jobs)
        if not bpy.app.timers.is_registered(_timer_step):
            bpy.app.timers.register(_timer_step, first_interval=0.0)
    return written


def _guard(name, job):
    """``job`` with its LayoutError naming the object (for ``records.messages``)."""
    try:
        return (yield from job)
    except layout.LayoutError as exc:
        exc.name = name
        raise


def pending() -> bool:
    """True while timer steps still have CPU-preview work to do."""
    return bool(_pending)


def finish() -> int:
    """Run what timers still have to do, now (tests, scripts); returns the objects written."""
    return _run(_pending, None)[0]
