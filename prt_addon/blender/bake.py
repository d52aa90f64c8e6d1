"""Bake orchestration: scene → core bake → mesh attributes, all or nothing, in three phases.

``prepare_bake`` reads the scene (main thread), ``compute_bake`` casts the rays (numpy and the
ray backend only, no ``bpy``: safe on a worker thread, and on any subset of receivers — a
shard), ``commit_bake`` writes every object or none (main thread); ``bake_objects`` is the
three in a row. The operators and the batch CLI all go through them; docs/blender_bake.md
documents the API, its threads and its figures.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field

import bpy
import numpy as np

from ..core import rays
from ..core import transfer as core_transfer
from . import bounce_preview, layout, scene_data, texture
from .bvh_backend import make_bvh_backend
from .scene_data import PRTBakeError
from .settings import (BAKE_DEFAULTS, EEVEE_MAX_ATTRIBUTES, MAX_ORDER, MAX_SHELLS, MAX_TEXEL_DENSITY, MAX_TEXTURE_SIZE,
                       MIN_TEXTURE_SIZE, TARGETS, TRANSFER_KINDS)

__all__ = ["bake_objects", "prepare_bake", "unbakeable", "compute_bake", "commit_bake", "clear_objects", "baked_objects", "staleness",
           "depsgraph_of", "resolve_settings", "split_objects", "apportion", "PreparedBake",
           "ComputedPart", "ComputedBake", "BakeReport", "ObjectReport", "PRTBakeError"]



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
    #: objects a partial bake left out, ``{"object": name, "reason": one sentence}`` each
    skipped: list = field(default_factory=list)
    occluders: int = 0
    rays: int = 0
    seconds: float = 0.0
    rays_per_s: float = 0.0
    backend: str = "none"
    #: distance shells baked (``settings["shells"]`` when rays were cast, else 1), their finite
    #: radii and the bake's diagonal D (None without shells)
    shells: int = 1
    shell_radii: list | None = None
    shell_top: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


# --------------------------------------------------------------------------- settings/backend


def resolve_settings(scene, settings=None) -> dict:
    """The bake settings as a validated dict (None → ``scene.prt`` or the defaults)."""
    source = settings if settings is not None else getattr(scene, "prt", None)
    out = {}
    for key, default in BAKE_DEFAULTS.items():
        value = source.get(key, default) if isinstance(source, dict) else getattr(source, key, default)
        out[key] = value
    try:
        out["order"], out["samples"] = int(out["order"]), int(out["samples"])
        out["bounces"], out["seed"] = int(out["bounces"]), int(out["seed"])
        out["shells"], out["texture_size"] = int(out["shells"]), int(out["texture_size"])
    except (TypeError, ValueError):
        raise PRTBakeError("The bake settings order, samples, bounces, seed, shells and texture_size must be "
                           "integers.") from None
    try:
        out["texel_density"] = float(out["texel_density"])
    except (TypeError, ValueError):
        raise PRTBakeError(f"The texel density must be a number of texels per metre, not "
                           f"{out['texel_density']!r}.") from None
    if not 0.0 <= out["texel_density"] <= MAX_TEXEL_DENSITY:  # also refuses NaN
        raise PRTBakeError(f"The texel density must be between 0 (off) and {MAX_TEXEL_DENSITY:g} texels per "
                           f"metre, not {out['texel_density']}.")
    out["transfer"] = str(out["transfer"]).upper()
    out["target"], out["uv_map"] = str(out["target"]).upper(), str(out["uv_map"] or "")
    if out["target"] not in TARGETS:
        raise PRTBakeError(f"The bake target must be one of {', '.join(TARGETS)}, not {out['target']!r}.")
    if not MIN_TEXTURE_SIZE <= out["texture_size"] <= MAX_TEXTURE_SIZE:
        raise PRTBakeError(f"The texture size must be between {MIN_TEXTURE_SIZE} and {MAX_TEXTURE_SIZE} pixels, "
                           f"not {out['texture_size']}.")
    if not 1 <= out["order"] <= MAX_ORDER:
        raise PRTBakeError(f"The SH order must be between 1 and {MAX_ORDER}, not {out['order']}.")
    if out["samples"] < 1:
        raise PRTBakeError(f"The sample count must be at least 1, not {out['samples']}.")
    if out["transfer"] not in TRANSFER_KINDS:
        raise PRTBakeError(f"The transfer type must be one of {', '.join(TRANSFER_KINDS)}, not {out['transfer']!r}.")
    if out["bounces"] < 0 or out["seed"] < 0:
        raise PRTBakeError("The bounce count and the seed must not be negative.")
    if not 1 <= out["shells"] <= MAX_SHELLS:
        raise PRTBakeError(f"The number of distance shells must be between 1 and {MAX_SHELLS}, not {out['shells']}.")
    return out


def _ray_backend(choice, notes: list):
    """What ``compute_bake`` hands ``bake_transfer`` as its ``backend`` (``choice`` as checked by
    :func:`prepare_bake`).

    embreex: None, so the core builds it itself from shared vertices, polling progress and
    cancel between pieces. BVHTree (asked for, or embreex missing — reported): its factory.
    """
    if callable(choice) and not isinstance(choice, str):
        return lambda triangle_vertices: choice(triangle_vertices)  # a class too is a factory
    if choice == "bvhtree":
        return make_bvh_backend
    if rays.embreex_available():
        return None
    if choice == "embreex":
        raise PRTBakeError("The embreex ray backend is not available (embreex does not import).")
    notes.append("embreex is not installed: rays are cast with Blender's BVHTree (about 15× slower).")
    return make_bvh_backend


def depsgraph_of(scene):
    """The evaluated depsgraph of ``scene`` (the context's when it shows ``scene``)."""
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


def apportion(total: int, counts) -> list[int]:
    """Split an integer ``total`` over ``counts`` proportionally (largest remainder, exact sum)."""
    counts = np.asarray(counts, dtype=np.float64)
    if total <= 0 or counts.sum() <= 0:
        return [0] * len(counts)
    exact = total * counts / counts.sum()
    base = np.floor(exact).astype(np.int64)
    extra = np.argsort(-(exact - base), kind="stable")[: total - int(base.sum())]
    base[extra] += 1
    return base.tolist()


@dataclass
class PreparedBake:
    """What :func:`compute_bake` needs, read from the scene by :func:`prepare_bake`.

    ``arrays.objects[k].obj`` is the Blender object; only :func:`commit_bake` touches it.
    ``seconds``: time the preparation took.
    """

    settings: dict
    arrays: scene_data.SceneArrays
    ignored: list
    notes: list
    backend: object = None
    seconds: float = 0.0
    skipped: list = field(default_factory=list)  # see BakeReport.skipped
    #: objects baked to an image texture: index in ``arrays.objects`` → ``texture.TextureTexels``
    textures: dict = field(default_factory=dict)


@dataclass
class ComputedPart:
    """Transfer of some receiver rows from one core call, with that call's figures.

    ``rows`` (N,) int64 sorted rows of ``PreparedBake.arrays``; ``transfer`` (N, n²) or
    (N, 3, n²) float32; ``stderr`` (N,) absolute standard error of each row's direct transfer;
    ``rays`` cast, ``skipped`` receivers that needed no rays, core ``seconds``, ``backend`` name.
    Distance shells (``shells`` > 1 in the settings, when rays were cast): ``shells`` (N, K, n²)
    float32 the direct transfer per shell (``core.transfer.TransferBake.shells``), ``shell_radii``
    the K − 1 finite radii and ``shell_top`` the bake's diagonal ``D``; None otherwise.
    """

    rows: np.ndarray
    transfer: np.ndarray
    stderr: np.ndarray
    rays: int = 0
    skipped: int = 0
    seconds: float = 0.0
    backend: str = "none"
    shells: np.ndarray | None = None
    shell_radii: list | None = None
    shell_top: float | None = None

    def figures(self) -> dict:
        """The scalar fields as a JSON-ready dict (``ComputedPart(rows, transfer, stderr, **it)``;
        ``shells`` is an array, stored beside them)."""
        return {"rays": self.rays, "skipped": self.skipped, "seconds": self.seconds, "backend": self.backend,
                "shell_radii": self.shell_radii, "shell_top": self.shell_top}


@dataclass
class ComputedBake:
    """The result of :func:`compute_bake` (one part) or of several combined (a shard merge)."""

    parts: list
    notes: list = field(default_factory=list)

    @classmethod
    def combine(cls, computed) -> ComputedBake:
        """One bake from several computed over disjoint rows; notes kept once each, in order."""
        computed = list(computed)
        notes = list(dict.fromkeys(note for c in computed for note in c.notes))
        return cls([part for c in computed for part in c.parts], notes)

    @property
    def seconds(self) -> float:
        return float(sum(part.seconds for part in self.parts))


def unbakeable(objects, depsgraph) -> tuple[list, list[dict]]:
    """(the MESH ``objects`` that can be baked, ``{"object", "reason"}`` for each that cannot).

    The reason is the sentence :func:`scene_data.validate_receiver` gives (the object, the
    problem, the fix). Reads only: nothing is changed.
    """
    good, skipped = [], []
    for obj in objects:
        try:
            scene_data.validate_receiver(obj, depsgraph)
        except PRTBakeError as exc:
            skipped.append({"object": obj.name, "reason": str(exc)})
        else:
            good.append(obj)
    return good, skipped


def nothing_bakeable_message(skipped) -> str:
    """The sentence(s) when no object of a partial bake can be baked."""
    if len(skipped) == 1:
        return skipped[0]["reason"]
    return f"None of the {len(skipped)} mesh objects can be baked. " + " ".join(s["reason"] for s in skipped)


def prepare_bake(scene, objects, *, settings=None, backend=None, partial=False) -> PreparedBake:
    """Settings, validation, extraction and hashes for baking ``objects`` (main thread).

    ``partial``: an object that cannot be baked (a topology-changing modifier, a linked
    duplicate, …: :func:`unbakeable`) is left out and named in ``skipped`` instead of refusing
    the bake; it still casts shadows on the others when it is visible. Without it, or when no
    object is left, raises :class:`PRTBakeError` (one sentence per object); changes no Blender data.
    """
    start = time.perf_counter()
    config = resolve_settings(scene, settings)
    if isinstance(backend, str) and backend not in ("embreex", "bvhtree"):
        raise PRTBakeError(f"Unknown ray backend {backend!r}; use 'embreex' or 'bvhtree'.")
    meshes, ignored = split_objects(objects)
    if not meshes:
        listed = f" (ignored: {', '.join(ignored)})" if ignored else ""
        raise PRTBakeError(f"There are no mesh objects to bake{listed}.")
    depsgraph = depsgraph_of(scene)
    skipped = []
    if partial:
        meshes, skipped = unbakeable(meshes, depsgraph)
        if not meshes:
            raise PRTBakeError(nothing_bakeable_message(skipped))
    else:
        for obj in meshes:
            scene_data.validate_receiver(obj, depsgraph)
    plans = texture.plan(scene, config, meshes, depsgraph)  # refuses what a texture bake cannot do, nothing changed
    made_notes: list = []
    if texture.make_missing_uvs(plans, made_notes):
        depsgraph = depsgraph_of(scene)
        texture.check_made_uvs(plans, depsgraph, config)
    arrays = scene_data.extract(depsgraph, meshes, {p.obj.name_full: p.uv_map for p in plans},
                                albedo_used=config["transfer"] == "INTERREFLECTED")
    textures = texture.add_texel_receivers(arrays, plans, depsgraph)
    notes = list(arrays.notes) + made_notes
    if config["transfer"] != "UNSHADOWED" and len(arrays.triangles) == 0:
        notes.append("Nothing in the scene casts shadows, so the bake is the exact unshadowed "
                     "transfer (no rays were cast).")
    if ignored:
        notes.append(f"Not meshes, ignored: {', '.join(ignored)}.")
    return PreparedBake(config, arrays, ignored, notes, backend, time.perf_counter() - start,
                        skipped=skipped, textures=textures)


def compute_bake(prepared: PreparedBake, *, rows=None, progress=None, cancel=None) -> ComputedBake:
    """Cast the rays for ``prepared`` (all receivers, or the receiver ``rows``); no bpy access.

    ``rows``: receiver rows of ``prepared.arrays``, any order (what a shard computes); a
    receiver's values are bit-identical whatever the subset, since the core's randomness depends
    only on the seed and the row. ``progress(fraction, rays_per_s)`` and ``cancel() -> bool`` as
    for :func:`bake_objects`; a cancel (also one requested during the last chunk) raises
    ``BakeCancelled``.
    """
    config, arrays = prepared.settings, prepared.arrays
    receivers = arrays.receivers
    if rows is not None:
        receivers = np.unique(np.asarray(rows, dtype=np.int64))
        if not np.all(np.isin(receivers, arrays.receivers)):
            raise PRTBakeError("The rows to compute must be receiver rows of the prepared bake.")
    notes: list = []
    part = ComputedPart(receivers, np.zeros((0, config["order"] ** 2), np.float32), np.zeros(0))
    if cancel is not None and cancel():
        raise core_transfer.BakeCancelled("the bake was cancelled")
    if len(receivers):
        # One core call for every object: the core's per-call setup is proportional to the
        # scene, and interreflection needs every vertex anyway.
        baked = core_transfer.bake_transfer(
            arrays.positions, arrays.normals, arrays.triangles, order=config["order"],
            samples=config["samples"], kind=config["transfer"], bounces=config["bounces"],
            albedo=arrays.albedo, seed=config["seed"], receivers=receivers, shells=config["shells"],
            backend=_ray_backend(prepared.backend, notes), progress=progress, cancel=cancel)
        stats = baked.stats
        with np.errstate(over="ignore"):  # stored as float32; an overflow becomes inf, which the layout refuses
            transfer = np.asarray(baked.transfer).astype(np.float32)
            shells = None if baked.shells is None else np.asarray(baked.shells).astype(np.float32)
        part = ComputedPart(receivers, transfer, np.asarray(baked.stderr, dtype=np.float64),
                            rays=int(stats.rays), skipped=int(stats.skipped_receivers),
                            seconds=float(stats.seconds), backend=str(stats.backend), shells=shells,
                            shell_radii=None if shells is None else [float(r) for r in baked.shell_radii],
                            shell_top=None if shells is None else float(baked.shell_top))
    if cancel is not None and cancel():
        raise core_transfer.BakeCancelled("the bake was cancelled")  # Esc during the last chunk still counts
    # The D2I operator, on this thread, by a re-trace (bounce_preview._first_pass): the bake's own
    # hits would do (``keep_hits``), but shards build it at commit, and both must agree to the bit.
    return bounce_preview.attach(ComputedBake([part], notes), prepared, rows)


def _joined(computed: ComputedBake, prepared: PreparedBake):
    """(rows, transfer, stderr, shells) of every part, sorted by row; refuses gaps and overlaps.

    ``shells`` is None or ``(array (N, K, n²), radii, top)``; every part must agree on them."""
    arrays = prepared.arrays
    parts = [p for p in computed.parts if len(p.rows)]
    with_shells = {p.shells is not None for p in parts}
    if len(with_shells) > 1 or len({(tuple(p.shell_radii or ()), p.shell_top) for p in parts}) > 1:
        raise PRTBakeError("The computed parts disagree on the distance shells; nothing was written.")
    shells = None
    if len(parts) == 1:  # one compute_bake call: its rows are sorted already, no copy
        rows, transfer, stderr = parts[0].rows, parts[0].transfer, parts[0].stderr
        shells = parts[0].shells
    elif parts:
        rows = np.concatenate([p.rows for p in parts])
        order = np.argsort(rows, kind="stable")
        transfer = np.concatenate([p.transfer for p in parts])[order]
        stderr = np.concatenate([p.stderr for p in parts])[order]
        if parts[0].shells is not None:
            shells = np.concatenate([p.shells for p in parts])[order]
        rows = rows[order]
    else:
        coefficients = prepared.settings["order"] ** 2
        rows, transfer, stderr = np.zeros(0, np.int64), np.zeros((0, coefficients), np.float32), np.zeros(0)
    if not np.array_equal(rows, arrays.receivers):
        raise PRTBakeError("The computed transfer does not cover every receiver of the bake exactly once; "
                           "nothing was written.")
    if shells is not None:
        shells = (shells, list(parts[0].shell_radii), float(parts[0].shell_top))
    return rows, transfer, stderr, shells


def _object_figures(config, pieces, parts) -> list[tuple[int, int, float]]:
    """(rays, skipped, seconds) per object: each part's totals shared by its receivers per object.

    Shares use the largest remainder, so they sum to the exact totals; for SHADOWED an object's
    rays are exactly ``(receivers − skipped) × samples``.
    """
    out = np.zeros((len(pieces), 3))
    for part in parts:
        counts = [int(np.count_nonzero(np.isin(piece.rows, part.rows))) for piece in pieces]
        skipped = apportion(part.skipped, counts)
        rays = [(c - k) * config["samples"] for c, k in zip(counts, skipped)]
        if config["transfer"] != "SHADOWED" or sum(rays) != part.rays:
            rays = apportion(part.rays, counts)
        share = np.asarray(counts, dtype=np.float64) / max(1, len(part.rows))
        out += np.column_stack([rays, skipped, part.seconds * share])
    return [(int(r), int(k), float(s)) for r, k, s in out]


def _exists(obj) -> bool:
    try:
        return obj.data is not None
    except ReferenceError:  # the object was removed from the file
        return False


def commit_bake(scene, prepared: PreparedBake, computed: ComputedBake) -> BakeReport:
    """Write ``computed`` to the objects of ``prepared`` (main thread, all or nothing); the report.

    ``computed`` must cover every receiver exactly once: one :func:`compute_bake` result, or
    several joined with :meth:`ComputedBake.combine` (the batch CLI's shard merge). Sets
    ``scene.prt.last_bake``.
    """
    start = time.perf_counter()
    config, arrays = prepared.settings, prepared.arrays
    for piece in arrays.objects:
        if not _exists(piece.obj):
            raise PRTBakeError(f"Object '{piece.name}' was deleted during the bake; nothing was written.")
    rows, transfer, stderr, shells = _joined(computed, prepared)
    parts = computed.parts
    rays = int(sum(p.rays for p in parts))
    seconds = computed.seconds
    backend = ", ".join(sorted({p.backend for p in parts if p.backend != "none"})) or "none"
    rays_per_s = rays / seconds if seconds > 0 else 0.0
    report = BakeReport(settings=dict(config), ignored=list(prepared.ignored), skipped=list(prepared.skipped),
                        notes=list(dict.fromkeys(prepared.notes + computed.notes)),
                        occluders=len(arrays.occluders), rays=rays, rays_per_s=rays_per_s, backend=backend)
    if shells is not None:
        report.shells, report.shell_radii, report.shell_top = int(shells[0].shape[1]), list(shells[1]), shells[2]
    unit_norm = core_transfer.unshadowed_norm(config["order"])
    results = []
    for index, (piece, (obj_rays, skipped, obj_seconds)) in enumerate(
            zip(arrays.objects, _object_figures(config, arrays.objects, parts))):
        values = scene_data.object_transfer(piece, transfer, rows)
        mean_rel = max_rel = 0.0
        if len(piece.rows):
            same = len(piece.rows) == len(rows) and np.array_equal(piece.rows, rows)
            rel = (stderr if same else stderr[np.searchsorted(rows, piece.rows)]) / unit_norm
            rel = rel[np.isfinite(rel)]
            if rel.size:
                mean_rel, max_rel = float(rel.mean()), float(rel.max())
        report.objects.append(ObjectReport(
            name=piece.name, domain=piece.domain, vertices=piece.vertices,
            elements=len(piece.element_rows), receivers=len(piece.rows), rays=obj_rays,
            seconds=obj_seconds, rays_per_s=rays_per_s, backend=backend, skipped=skipped,
            no_normal=piece.no_normal, stderr_mean_rel=mean_rel, stderr_max_rel=max_rel,
            channels=1 if values.ndim == 2 else values.shape[1]))
        stored = None
        if shells is not None:
            # SHADOWED: the ∞ direct shell is the transfer itself; INTERREFLECTED keeps it too,
            # since the transfer then holds the bounces (docs/architecture.md, layout v2).
            keep = shells[0] if config["transfer"] == "INTERREFLECTED" else shells[0][:, :-1]
            stored = (scene_data.object_transfer(piece, keep, rows), shells[1], shells[2])
        if index in prepared.textures:  # a texture bake: its texels and shells go to one image
            stored = texture.TextureResult(prepared.textures[index], stored)
        results.append((piece, values, stored))
    del transfer
    channels = max((o.channels for o, (piece, _v, _s) in zip(report.objects, results)
                    if piece.domain != "TEXTURE"), default=1)
    needed = layout.attribute_count(config["order"], channels)
    if shells is not None:
        needed = layout.attribute_count(config["order"], channels) + layout.attribute_count(config["order"]) * (
            shells[0].shape[1] - (0 if config["transfer"] == "INTERREFLECTED" else 1))
    if needed > EEVEE_MAX_ATTRIBUTES and len(prepared.textures) < len(results):
        report.notes.append(
            f"Order {config['order']}{_shells_phrase(shells)} needs {needed} attributes per mesh, more than the "
            f"{EEVEE_MAX_ATTRIBUTES} an EEVEE material can read; the bake is complete, but EEVEE "
            f"cannot show all of it.")
    bounce = bounce_preview.built(scene, prepared, computed)  # near-light bounces (D2I), before any write
    _write_all(results, config, arrays.occluder_hash, backend)
    report.notes.extend(bounce_preview.store(scene, prepared, bounce))
    report.seconds = prepared.seconds + seconds + time.perf_counter() - start
    prt = getattr(scene, "prt", None)
    if prt is not None:
        prt.last_bake = report.to_json()
    return report


def bake_objects(scene, objects, *, settings=None, progress=None, cancel=None, backend=None,
                 partial=False) -> BakeReport:
    """Bake and store transfer for the MESH objects in ``objects``; the :class:`BakeReport`.

    Other objects are ignored (``report.ignored``); every visible geometry instance of
    ``scene`` occludes (``scene_data``). ``settings``: None (``scene.prt``), a dict or an object
    with ``order``, ``samples``, ``transfer``, ``bounces``, ``seed``. ``progress(fraction,
    rays_per_s)`` is called during ray casting at least every ``core.scheduler.PROGRESS_INTERVAL``
    s (0.1 s); ``cancel() -> bool`` is polled and a cancel raises ``core.transfer.BakeCancelled``.
    ``backend``: None (embreex, or Blender's BVHTree when embreex is missing — reported),
    ``"embreex"``, ``"bvhtree"`` or a factory ``make(triangle_vertices) -> RayBackend``.

    ``partial``: leave out the objects that cannot be baked, named in ``report.skipped``
    (:func:`prepare_bake`). All or nothing for the rest: on an error or a cancel every object
    keeps its previous bake byte-identical.
    Errors raise :class:`PRTBakeError` with one sentence naming the object and the cause. On
    success the report's JSON goes to ``scene.prt.last_bake`` (when the add-on is registered).
    """
    prepared = prepare_bake(scene, objects, settings=settings, backend=backend, partial=partial)
    return commit_bake(scene, prepared, compute_bake(prepared, progress=progress, cancel=cancel))


def _shells_phrase(shells) -> str:
    return "" if shells is None else f" with {shells[0].shape[1]} distance shells"


def _write_all(results, config, occluder_hash, backend: str) -> None:
    """Write every ``(ObjectSlice, storage-domain values, stored shells, texels or None)``; on any
    failure put every mesh back (and remove the images this bake made).

    A texture bake (``stored`` a ``texture.TextureResult``) writes a new image; the images the
    meshes had before are removed only once every object is written."""
    snapshots = [(piece.obj.data, layout.snapshot(piece.obj.data), texture.image_of(piece.obj.data))
                 for piece, _values, _shells in results]
    written, made = [], []
    try:
        for piece, values, stored in results:
            meta = {
                "samples": config["samples"], "transfer": config["transfer"],
                "bounces": config["bounces"] if config["transfer"] == "INTERREFLECTED" else 0,
                "seed": config["seed"], "order": config["order"], "domain": piece.domain,
                "backend": backend, "matrix_hash": piece.matrix_hash, "mesh_hash": piece.mesh_hash,
                "occluder_hash": occluder_hash,
            }
            written.append(piece.obj.data)
            if isinstance(stored, texture.TextureResult):
                texture.write_bake(piece, values, stored, config, meta)
                made.append(texture.image_of(piece.obj.data))
                continue
            if stored is not None:
                meta.update(shells=config["shells"], shell_radii=stored[1], shell_top=stored[2])
            layout.write_transfer(piece.obj.data, values, meta, shells=None if stored is None else stored[0])
    except Exception as exc:
        for image in made:
            bpy.data.images.remove(image)
        for mesh, snap, _image in snapshots:
            if mesh in written:
                layout.restore(mesh, snap)
        if isinstance(exc, layout.LayoutError):
            raise PRTBakeError(str(exc)) from None
        raise
    for mesh, _snap, image in snapshots:  # the replaced images
        if image is not None and texture.image_of(mesh) != image:
            bpy.data.images.remove(image)


def clear_objects(objects) -> list[str]:
    """Remove the bake from the MESH objects in ``objects``; names of those that had one.

    Refuses (PRTBakeError, nothing changed) if any of them is in Edit Mode or linked from a library.
    """
    meshes, _ignored = split_objects(objects)
    for obj in meshes:
        if obj.mode == "EDIT" or obj.data.is_editmode:
            raise PRTBakeError(f"Object '{obj.name}' is in Edit Mode; switch to Object Mode before clearing its bake.")
        if obj.data.library is not None or not obj.data.is_editable:
            raise PRTBakeError(f"Object '{obj.name}': its mesh '{obj.data.name}' is linked from a library and cannot be changed.")
    bounce_preview.drop([obj.data for obj in meshes])
    for obj in meshes:
        texture.remove_shaded(obj.data)
    return [obj.name for obj in meshes if texture.remove_image(obj.data) | layout.clear_transfer(obj.data)]


def baked_objects(scene):
    """Mesh objects of ``scene`` whose mesh carries a PRT bake (layout metadata present)."""
    return [ob for ob in scene.objects if ob.type == "MESH" and layout.has_transfer(ob.data)]


def _current_depsgraph(scene):
    """The view layer's depsgraph as last evaluated (no evaluation forced: safe in draw code)."""
    context = bpy.context
    view_layer = getattr(context, "view_layer", None)
    if getattr(context, "scene", None) != scene or view_layer is None:
        view_layer = scene.view_layers[0]
    return view_layer.depsgraph


#: ``staleness``'s answer for a moved object (the panel adds advice for a linked duplicate).
MOVED = "it moved"


def staleness(scene, obj, meta, depsgraph=None, occluders_now=None) -> str | None:
    """Why ``obj``'s stored bake (``meta`` from ``layout.read_meta``) is stale, or None.

    Compares the hashes the bake stored (``scene_data.matrix_hash`` of the world matrix,
    ``mesh_hash`` of the evaluated mesh, ``occluder_hash`` of every occluding instance; one the
    metadata lacks is not compared) with the same hashes now, in ``depsgraph`` (default: the
    view layer's as last evaluated — no evaluation forced, safe in a panel's draw). The occluder
    hash costs about 0.06 s per million occluder vertices (docs/blender_bake.md,
    "Measured"): a caller checking several objects
    passes it once as ``occluders_now``. An unshadowed bake casts no rays, so only its own
    object and mesh matter.
    """
    if depsgraph is None:
        depsgraph = _current_depsgraph(scene)
    evaluated = obj.evaluated_get(depsgraph)
    stored = meta.get("matrix_hash")
    if stored is not None and stored != scene_data.matrix_hash(evaluated.matrix_world):
        return MOVED
    stored = meta.get("mesh_hash")
    if stored is not None and stored != scene_data.mesh_hash(evaluated.data):
        return "its mesh changed"
    stored = meta.get("uv_hash")  # a texture bake: the UV map it was baked through
    if stored is not None and stored != texture.uv_hash(evaluated.data, str(meta.get("uv_map"))):
        return f"its UV map '{meta.get('uv_map')}' changed"
    stored = meta.get("occluder_hash")
    if meta.get("transfer") == "UNSHADOWED" or stored is None:
        return None
    if occluders_now is None:
        occluders_now = scene_data.occluder_hash(depsgraph)
    if stored != occluders_now:
        return "an object that casts shadows on it moved, changed, appeared or vanished"
    return None

