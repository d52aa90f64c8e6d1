"""Bake orchestration: scene → core bake → mesh attributes, all or nothing.

Public interface (used by the operators and the batch CLI; keep it stable):

``bake_objects(scene, objects, *, settings=None, progress=None, cancel=None, backend=None)
-> BakeReport``
    Bakes PRT transfer for the MESH objects among ``objects`` (others are ignored and listed in
    ``report.ignored``). Every visible geometry instance of ``scene`` occludes (see
    ``scene_data``). ``settings``: None (use ``scene.prt``), a dict or an object with ``order``,
    ``samples``, ``transfer``, ``bounces``, ``seed``. ``progress(fraction, rays_per_s)`` is
    called at least every 0.25 s during ray casting; ``cancel() -> bool`` is polled and a
    cancel raises ``prt_addon.core.transfer.BakeCancelled``. ``backend``: None (embreex, or
    Blender's BVHTree when embreex is missing — reported), ``"embreex"``, ``"bvhtree"`` or a
    factory ``make(triangle_vertices) -> RayBackend``.
    All or nothing: everything is computed before anything is written; on an error or a cancel
    every object keeps its previous bake byte-identical. Errors raise :class:`PRTBakeError`
    with one sentence naming the object and the cause. On success the JSON of
    ``report.to_dict()`` goes to ``scene.prt.last_bake`` (when the add-on is registered).

``clear_objects(objects) -> list[str]``
    Removes the bake (attributes and metadata) from the MESH objects among ``objects``; returns
    the names of those that had one. Refuses (PRTBakeError, nothing changed) if any of them is
    in Edit Mode or linked from a library.

``write_results(results, config, occluder_hash)``, ``depsgraph_of(scene)``
    The write step and the evaluated depsgraph ``bake_objects`` uses, for callers that run the
    core themselves on ``scene_data.extract`` arrays (the batch CLI's shards).

``staleness(scene, obj, meta) -> str | None``
    Why the stored bake of ``obj`` no longer matches the scene (object moved, mesh changed,
    occluders changed), or None. Uses the hashes stored in ``mesh["prt"]``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field

import bpy
import numpy as np

from ..core import sh
from . import layout, scene_data
from .scene_data import PRTBakeError

__all__ = ["bake_objects", "clear_objects", "staleness", "write_results", "depsgraph_of",
           "resolve_settings", "split_objects", "BakeReport", "ObjectReport", "PRTBakeError"]

TRANSFER_KINDS = ("UNSHADOWED", "SHADOWED", "INTERREFLECTED")
#: Geometry attributes an EEVEE material can read (measured, see DESIGN.md §4).
EEVEE_MAX_ATTRIBUTES = 14
_DEFAULTS = {"order": 4, "samples": 256, "transfer": "SHADOWED", "bounces": 2, "seed": 0}


@dataclass
class ObjectReport:
    """Figures for one baked object. ``rays`` counts rays cast for its receivers."""

    name: str
    domain: str
    vertices: int
    elements: int
    receivers: int
    rays: int
    seconds: float
    rays_per_s: float
    backend: str
    skipped: int
    no_normal: int
    stderr_mean_rel: float
    stderr_max_rel: float
    channels: int


@dataclass
class BakeReport:
    """What a bake did: totals, per-object figures, ignored objects and notes."""

    settings: dict
    objects: list = field(default_factory=list)
    ignored: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    occluders: int = 0
    rays: int = 0
    seconds: float = 0.0
    rays_per_s: float = 0.0
    backend: str = "none"

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


# --------------------------------------------------------------------------- settings/backend


def resolve_settings(scene, settings=None) -> dict:
    """The bake settings as a validated dict (None → ``scene.prt`` or the defaults)."""
    source = settings if settings is not None else getattr(scene, "prt", None)
    out = {}
    for key, default in _DEFAULTS.items():
        value = source.get(key, default) if isinstance(source, dict) else getattr(source, key, default)
        out[key] = value
    try:
        out["order"], out["samples"] = int(out["order"]), int(out["samples"])
        out["bounces"], out["seed"] = int(out["bounces"]), int(out["seed"])
    except (TypeError, ValueError):
        raise PRTBakeError("The bake settings order, samples, bounces and seed must be integers.") from None
    out["transfer"] = str(out["transfer"]).upper()
    from .properties import MAX_ORDER

    if not 1 <= out["order"] <= MAX_ORDER:
        raise PRTBakeError(f"The SH order must be between 1 and {MAX_ORDER}, not {out['order']}.")
    if out["samples"] < 1:
        raise PRTBakeError(f"The sample count must be at least 1, not {out['samples']}.")
    if out["transfer"] not in TRANSFER_KINDS:
        raise PRTBakeError(f"The transfer type must be one of {', '.join(TRANSFER_KINDS)}, not {out['transfer']!r}.")
    if out["bounces"] < 0 or out["seed"] < 0:
        raise PRTBakeError("The bounce count and the seed must not be negative.")
    return out


class _Backends:
    """Backend factory for ``bake_transfer``: embreex first, BVHTree as the reported fallback.

    Backends are cached by triangle content, so baking several objects builds one.
    """

    def __init__(self, choice, notes: list):
        self.choice = choice
        self.notes = notes
        self._cache: dict[bytes, object] = {}

    def _build(self, triangle_vertices):
        from ..core import rays

        if callable(self.choice) and not isinstance(self.choice, str):
            return self.choice(triangle_vertices)
        if self.choice in (None, "embreex"):
            try:
                return rays.make_backend(triangle_vertices)
            except rays.BackendUnavailable as exc:
                if self.choice == "embreex":
                    raise PRTBakeError(f"The embreex ray backend is not available ({exc}).") from None
                self.notes.append("embreex is not installed: rays are cast with Blender's BVHTree "
                                  "(about 15× slower).")
        elif self.choice != "bvhtree":
            raise PRTBakeError(f"Unknown ray backend {self.choice!r}; use 'embreex' or 'bvhtree'.")
        from .bvh_backend import make_bvh_backend

        return make_bvh_backend(triangle_vertices)

    def __call__(self, triangle_vertices):
        tv = np.ascontiguousarray(triangle_vertices)
        key = scene_data._digest(np.array(tv.shape), tv).encode()
        if key not in self._cache:
            self._cache[key] = self._build(tv)
        return self._cache[key]

    def close(self):
        for backend in self._cache.values():
            close = getattr(backend, "close", None)
            if close is not None:
                close()
        self._cache.clear()


def _depsgraph(scene):
    context = bpy.context
    if getattr(context, "scene", None) == scene and getattr(context, "view_layer", None) is not None:
        return context.evaluated_depsgraph_get()
    view_layer = scene.view_layers[0]
    view_layer.update()
    return view_layer.depsgraph


def split_objects(objects):
    """(unique MESH objects in order, names of the other objects)."""
    meshes, ignored, seen = [], [], set()
    for obj in objects:
        if obj is None or obj.name_full in seen:
            continue
        seen.add(obj.name_full)
        (meshes if obj.type == "MESH" else ignored).append(obj if obj.type == "MESH" else obj.name)
    return meshes, ignored


# --------------------------------------------------------------------------- bake


def _apportion(total: int, counts) -> list[int]:
    """Split an integer ``total`` over ``counts`` proportionally (largest remainder, exact sum)."""
    counts = np.asarray(counts, dtype=np.float64)
    if total <= 0 or counts.sum() <= 0:
        return [0] * len(counts)
    exact = total * counts / counts.sum()
    base = np.floor(exact).astype(np.int64)
    extra = np.argsort(-(exact - base), kind="stable")[: total - int(base.sum())]
    base[extra] += 1
    return base.tolist()


def _stat(stats, name, default=0):
    value = getattr(stats, name, default)
    return default if value is None else value


def bake_objects(scene, objects, *, settings=None, progress=None, cancel=None, backend=None) -> BakeReport:
    """Bake and store transfer for the MESH objects in ``objects`` (module docstring).

    Blender data is read before the core runs and written after it returns; while the core runs
    (between its first and last progress calls) nothing here touches Blender data.
    """
    from ..core.transfer import BakeCancelled, bake_transfer

    start = time.perf_counter()
    config = resolve_settings(scene, settings)
    meshes, ignored = split_objects(objects)
    if not meshes:
        listed = f" (ignored: {', '.join(ignored)})" if ignored else ""
        raise PRTBakeError(f"There are no mesh objects to bake{listed}.")
    depsgraph = _depsgraph(scene)
    for obj in meshes:
        scene_data.validate_receiver(obj, depsgraph)
    arrays = scene_data.extract(depsgraph, meshes)
    report = BakeReport(settings=dict(config), ignored=ignored, notes=list(arrays.notes),
                        occluders=len(arrays.occluders))
    if ignored:
        report.notes.append(f"Not meshes, ignored: {', '.join(ignored)}.")
    if config["transfer"] != "UNSHADOWED" and len(arrays.triangles) == 0:
        raise PRTBakeError(f"Object '{meshes[0].name}' has no occluding geometry to cast rays against.")
    backends = _Backends(backend, report.notes)
    rows = arrays.receivers
    try:
        if cancel is not None and cancel():
            raise BakeCancelled("the bake was cancelled")
        if len(rows):
            # One core call for every object: the core's per-call setup is proportional to the
            # scene, and interreflection needs every vertex anyway.
            baked = bake_transfer(
                arrays.positions, arrays.normals, arrays.triangles, order=config["order"],
                samples=config["samples"], kind=config["transfer"], bounces=config["bounces"],
                albedo=arrays.albedo, seed=config["seed"], receivers=rows,
                backend=backends, progress=progress, cancel=cancel)
            transfer, stats, stderr = np.asarray(baked.transfer), baked.stats, baked.stderr
        else:
            transfer, stats, stderr = np.zeros((0, config["order"] ** 2)), None, None
        if cancel is not None and cancel():
            raise BakeCancelled("the bake was cancelled")  # Esc during the last chunk still counts
    finally:
        backends.close()
    with np.errstate(over="ignore"):  # stored as float32; an overflow becomes inf, which the layout refuses
        transfer = transfer.astype(np.float32)
    seconds = float(_stat(stats, "seconds", 0.0))
    total = max(1, len(rows))
    unit_norm = float(np.linalg.norm(sh.clamped_cosine_coeffs(np.array([0.0, 0.0, 1.0]), config["order"])))
    counts = [len(piece.rows) for piece in arrays.objects]
    skipped = _apportion(int(_stat(stats, "skipped_receivers")), counts)
    if config["transfer"] == "SHADOWED":
        # Every receiver that is not skipped casts exactly ``samples`` rays.
        ray_counts = [(c - k) * config["samples"] for c, k in zip(counts, skipped)]
    if config["transfer"] != "SHADOWED" or sum(ray_counts) != int(_stat(stats, "rays")):
        ray_counts = _apportion(int(_stat(stats, "rays")), counts)
    results = []
    for index, piece in enumerate(arrays.objects):
        share = len(piece.rows) / total
        values = scene_data.object_transfer(piece, transfer, rows)
        mean_rel = max_rel = 0.0
        if stderr is not None and len(piece.rows):
            rel = np.asarray(stderr)[np.searchsorted(rows, piece.rows)] / unit_norm
            rel = rel[np.isfinite(rel)]
            if rel.size:
                mean_rel, max_rel = float(rel.mean()), float(rel.max())
        rays = int(ray_counts[index])
        report.objects.append(ObjectReport(
            name=piece.name, domain=piece.domain, vertices=piece.vertices,
            elements=len(piece.element_rows), receivers=len(piece.rows), rays=rays,
            seconds=seconds * share, rays_per_s=float(_stat(stats, "rays_per_s", 0.0)),
            backend=str(_stat(stats, "backend", "none")),
            skipped=int(skipped[index]), no_normal=piece.no_normal,
            stderr_mean_rel=mean_rel, stderr_max_rel=max_rel,
            channels=1 if values.ndim == 2 else values.shape[1]))
        results.append((piece, values, stats))
    del transfer
    channels = max((o.channels for o in report.objects), default=1)
    needed = len(layout.attribute_names(config["order"], channels))
    if needed > EEVEE_MAX_ATTRIBUTES:
        report.notes.append(
            f"Order {config['order']} needs {needed} attributes per mesh, more than the "
            f"{EEVEE_MAX_ATTRIBUTES} an EEVEE material can read; the bake is complete, but EEVEE "
            f"cannot show all of it.")
    if len(arrays.objects) > 1:
        report.notes.append("All objects are baked in one pass: per-object rays, seconds and skipped "
                            "receivers are shares by receiver count; standard errors are per object.")
    _write_all(results, config, arrays.occluder_hash)
    report.rays = int(_stat(stats, "rays"))
    report.seconds = time.perf_counter() - start
    report.rays_per_s = float(_stat(stats, "rays_per_s", 0.0))
    report.backend = str(_stat(stats, "backend", "none"))
    prt = getattr(scene, "prt", None)
    if prt is not None:
        prt.last_bake = report.to_json()
    return report


def _write_all(results, config, occluder_hash) -> None:
    """Write every object's bake; on any failure put every mesh back as it was and raise.

    ``results``: tuples ``(ObjectSlice, storage-domain values, stats-or-None, ...)`` (extra
    items are ignored; ``stats.backend`` names the backend), ``config`` from
    :func:`resolve_settings`. Also used by the batch CLI's shard merge.
    """
    snapshots = [(piece.obj.data, layout.snapshot(piece.obj.data)) for piece, *_ in results]
    written = []
    try:
        for piece, values, stats, *_extra in results:
            meta = {
                "samples": config["samples"], "transfer": config["transfer"],
                "bounces": config["bounces"] if config["transfer"] == "INTERREFLECTED" else 0,
                "seed": config["seed"], "order": config["order"], "domain": piece.domain,
                "backend": str(_stat(stats, "backend", "none")),
                "matrix_hash": piece.matrix_hash, "mesh_hash": piece.mesh_hash,
                "occluder_hash": occluder_hash,
            }
            written.append(piece.obj.data)
            layout.write_transfer(piece.obj.data, values, meta)
    except Exception as exc:
        for mesh, snap in snapshots:
            if mesh in written:
                layout.restore(mesh, snap)
        if isinstance(exc, layout.LayoutError):
            raise PRTBakeError(str(exc)) from None
        raise


def clear_objects(objects) -> list[str]:
    """Remove the bake from the MESH objects in ``objects``; names of those that had one."""
    meshes, _ignored = split_objects(objects)
    for obj in meshes:
        if obj.mode == "EDIT" or obj.data.is_editmode:
            raise PRTBakeError(f"Object '{obj.name}' is in Edit Mode; switch to Object Mode before clearing its bake.")
        if obj.data.library is not None or not obj.data.is_editable:
            raise PRTBakeError(f"Object '{obj.name}': its mesh '{obj.data.name}' is linked from a library and cannot be changed.")
    return [obj.name for obj in meshes if layout.clear_transfer(obj.data)]


def _current_depsgraph(scene):
    """The view layer's depsgraph as last evaluated (no evaluation forced: safe in draw code)."""
    context = bpy.context
    view_layer = getattr(context, "view_layer", None)
    if getattr(context, "scene", None) != scene or view_layer is None:
        view_layer = scene.view_layers[0]
    return view_layer.depsgraph


def staleness(scene, obj, meta) -> str | None:
    """Why ``obj``'s stored bake (``meta`` from ``layout.read_meta``) is stale, or None.

    Reads the depsgraph as last evaluated (cheap, safe in a panel's draw); costs about 0.25 s
    per million occluder vertices (the occluder hash).
    """
    depsgraph = _current_depsgraph(scene)
    evaluated = obj.evaluated_get(depsgraph)
    if meta.get("matrix_hash") != scene_data.matrix_hash(evaluated.matrix_world):
        return "the object moved since the bake"
    if meta.get("mesh_hash") != scene_data.mesh_hash(evaluated.data):
        return "its mesh changed since the bake"
    if meta.get("transfer") != "UNSHADOWED" and meta.get("occluder_hash") != scene_data.occluder_hash(depsgraph):
        return "the objects that shadow it changed since the bake"
    return None


write_results = _write_all
depsgraph_of = _depsgraph
