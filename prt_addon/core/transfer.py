"""Per-vertex SH transfer: UNSHADOWED, SHADOWED and INTERREFLECTED (pure numpy + a RayBackend).

Transfer (albedo kept out) is ``T_i(p) = (1/π) ∫ V(p,ω) max(0, n·ω) y_i(ω) dω``; shading is
``L_out = ρ · max(0, Σ L_i T_i)``. This module holds the estimator and the bake's passes over
chunks of rays; the estimator, the interreflection bounces, the ray offsets and the skip rule are
explained in docs/bake.md. Its helpers live beside it: ``core.sampling`` (directions and the local
basis table), ``core.geometry`` (boundary vertices, the origin nudge), ``core.skip`` (which
receivers need no rays), ``core.progress`` (progress and cancel), ``core.rays`` and
``core.embree_native`` (the ray backends).

SHADOWED, per receiver with occluded fraction ``p`` of its ``S`` cosine-weighted rays::

    T = (1 − w)·(u − Σ_occluded y/S) + w·Σ_free y/S,   w = clip((p − 0.4) / 0.2, 0, 1)

``u`` the unshadowed transfer (``sh.clamped_cosine_coeffs``): exact when nothing is hit, exactly
zero when everything is. The sums are taken in the receiver's local frame and turned once
(``sh.zyz_rotate``).

Distance-aware transfer (``shells=K > 1``, docs/local_lights.md): the same rays, cast as closest-hit
queries with the hit distance ``t``; shell ``k`` applies the estimator above to the mask
``hit & (t < R_k)``, with ``R = core.shells.shell_radii(D, K)`` and ``D`` the diagonal of the
bake's bounding box (the one the ray offset uses). The last shell (``R = ∞``) is the plain ``hit``
mask, so ``transfer`` is bit-identical to a ``K = 1`` bake, which keeps occlusion queries.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import blas, inputs, sampling, scheduler, sh
from . import shells as _shells
from .embree_native import shared_handover_available
from .geometry import surface_nudge
from .progress import BakeCancelled, ProgressClock
from .rays import EmbreeBackend, one_ray
from .skip import HemisphereTest

__all__ = [
    "KINDS",
    "BakeStats",
    "TransferBake",
    "BakeCancelled",
    "bake_transfer",
    "RAY_OFFSET_REL",
    "HIT_STORE_BYTES",
    "chunk_memory_bound",
    "unshadowed_norm",
]

KINDS = ("UNSHADOWED", "SHADOWED", "INTERREFLECTED")

#: Ray-origin offset along the normal, as a fraction of the scene's bounding-box diagonal.
RAY_OFFSET_REL = 1e-5
#: Receivers per block of the skip test (run during the first pass, see ``_first_chunks``).
SKIP_BLOCK = 1024
#: Float64 elements per bounce-gather sub-batch (32 MB).
GATHER_ELEMENTS = 1 << 22
#: Occluded fractions between which the estimator blends its two forms (see module docstring).
_BLEND_LO, _BLEND_HI = 0.4, 0.6
#: A chunk with fewer occluded rays than this fraction sums the table rows of its occluded rays
#: (``_occluded_sums``) instead of multiplying its whole mask by the table: the same exact sums.
SPARSE_FRACTION = 0.05
#: Progress weight of a bounce over stored hits, relative to casting the rays.
_STORED_BOUNCE_COST = 0.15
#: Interreflection keeps first-pass hits up to this many bytes, else re-casts per bounce.
HIT_STORE_BYTES = 1 << 30
#: Rays per embreex call for the default backend: 4 calls per full chunk over 2 threads, each
#: taking and giving back the GIL (docs/bake.md, "Backends": 32k and 128k are no faster).
_EMBREE_CHUNK = 1 << 16
#: Rows per step of the whole-array set-up over positions (bounds, offsets): progress and
#: cancel are polled between steps (a texture bake has millions of receiver rows).
_SETUP_ROWS = 1 << 18


@dataclass
class BakeStats:
    """What a bake did. Times in seconds; errors relative to the unoccluded transfer's norm."""

    kind: str  #: the transfer kind baked
    order: int
    samples: int  #: rays per receiver
    backend: str  #: "embreex", "bvhtree", … or "none" when no ray was needed
    receivers: int  #: rows returned
    skipped_receivers: int = 0  #: receivers the skip rule gave exact unshadowed transfer, no rays
    degenerate_receivers: int = 0  #: receivers with a zero-length normal (zero transfer)
    baked_vertices: int = 0  #: vertices baked (INTERREFLECTED also bakes every triangle vertex)
    rays: int = 0  #: rays cast, re-cast bounces included
    seconds: float = 0.0
    rays_per_s: float = 0.0
    stderr_mean_rel: float = 0.0  #: mean over receivers of the direct transfer's standard error
    stderr_max_rel: float = 0.0  #: its maximum
    bounces_done: int = 0
    bounce_energy: list = field(default_factory=list)  #: per bounce, its uniform-light energy / total so far
    channels: int = 1  #: 1 (grey albedo or no bounces) or 3
    chunk_memory_bytes: int = 0  #: bound on one chunk's temporaries (``chunk_memory_bound``)
    ray_offset: float = 0.0  #: ε, the origin offset along the normal (world units)
    hits_stored: bool = False  #: interreflection kept first-pass hits (else re-cast per bounce)
    shells: int = 1  #: distance shells baked (1: visibility to infinity only)


@dataclass
class TransferBake:
    """Per receiver: ``transfer`` (N, n²) or (N, 3, n²) float64; ``stderr`` (N,) absolute
    standard error of the direct transfer vector; ``visibility`` (N,) fraction of unoccluded
    rays (1 for skipped receivers, 0 for degenerate ones) — ambient occlusion for free.

    Distance shells (``bake_transfer(shells=K)``, K > 1; None otherwise): ``shells`` (N, K, n²)
    float64, the *direct* (single-channel, no bounces) transfer counting only occluders nearer
    than each radius, in radius order, the last the ∞ shell (for SHADOWED equal to ``transfer``);
    ``shell_radii`` (K − 1,) the finite radii (world units); ``shell_top`` the bake's bounding-box
    diagonal ``D`` (the ∞ shell's interpolation knot, ``core.shells.shell_knots``; set whenever
    rays could be cast).

    ``hits`` (``keep_hits=True``): the first pass's front-face hit records, ``(rows, counts, prim,
    u, v)``: ``rows`` (M,) int64 the *baked vertices* as indices into ``positions``, ascending
    (the sorted unique receivers; for INTERREFLECTED every triangle vertex as well, since those
    are baked too); ``counts`` (M,) int64 front-face hits of each row's rays (0 for rows that cast
    none: skipped, degenerate); ``prim`` int32, ``u``, ``v`` float32 (sum(counts),) the hits,
    row after row, each row's in its ray order (a ray weighs ``1/samples``; hit point
    ``(1−u−v)·v0 + u·v1 + v·v2`` of triangle ``prim``). Back-face hits block but are not listed.
    """

    transfer: np.ndarray
    stats: BakeStats
    stderr: np.ndarray | None = None
    visibility: np.ndarray | None = None
    shells: np.ndarray | None = None
    shell_radii: np.ndarray | None = None
    shell_top: float | None = None
    hits: tuple | None = None


def chunk_memory_bound(order: int, samples: int, shells: int = 1) -> int:
    """Peak bytes of one bake's temporaries (not counting inputs and the (N, n²) output).

    About 160 bytes per ray of a chunk of at most ``max(scheduler.MAX_CHUNK_RAYS, samples)`` rays: four
    chunks' float32 origins, directions and blocked flags (25 B a ray each: three being cast, one
    being summed, with its float64 mask), or, for interreflection (cast one chunk at a time), one
    chunk's hit records and their float64 temporaries; plus two gather sub-batches of
    ``GATHER_ELEMENTS`` float64 (or one receiver's rays when that is larger) and the local basis
    table with its column of ones (levels × samples × (order² + 1) float64, ``sampling.shift_levels``
    keeping levels × samples × order² within ``sampling.TABLE_ELEMENTS``). With ``shells``
    K > 1, 16 bytes per ray and extra shell more (the hit distances and each shell's mask and
    float64 weights).
    """
    chunk = max(scheduler.MAX_CHUNK_RAYS, samples)
    gather = max(GATHER_ELEMENTS, 3 * samples * order * order)
    table = sampling.shift_levels(samples, order) * samples * (order * order + 1)
    return int(160 * chunk + 16 * (max(1, shells) - 1) * chunk + 2 * 8 * gather + 8 * table)


def unshadowed_norm(order: int) -> float:
    """Euclidean norm of ``clamped_cosine_coeffs(n, order)``, the same for every unit normal."""
    return float(np.linalg.norm(sh.clamped_cosine_coeffs(np.array([0.0, 0.0, 1.0]), order)))


# --------------------------------------------------------------------------- helpers


def _segment_sums(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Sum consecutive row segments of ``values`` (K, ...) of lengths ``counts`` (R,) → (R, ...).

    Each segment is reduced on its own (``np.add.reduceat``), so a receiver's sum does not depend
    on which other receivers share the batch.
    """
    out = np.zeros((counts.shape[0],) + values.shape[1:], dtype=np.float64)
    nz = counts > 0
    if np.any(nz):
        starts = (np.cumsum(counts) - counts)[nz]
        out[nz] = np.add.reduceat(values, starts, axis=0)
    return out


class _Chunk(NamedTuple):
    """One chunk of rays: baked-vertex rows, (K, 3) float32 directions and origins, and per row
    its local direction set ``q`` and frame ``angles`` (``sampling.DirectionSet.planar``)."""

    rows: np.ndarray
    dirs: np.ndarray
    org: np.ndarray
    q: np.ndarray
    angles: tuple


def _receiver_batches(counts: np.ndarray, per_ray: int):
    """Split receivers into consecutive groups whose rays × ``per_ray`` stay near GATHER_ELEMENTS."""
    limit = max(1, GATHER_ELEMENTS // max(1, per_ray))
    csum = np.cumsum(counts)
    s, r = 0, counts.shape[0]
    while s < r:
        offset = csum[s - 1] if s else 0
        e = int(np.searchsorted(csum, offset + limit, side="right"))
        e = min(r, max(e, s + 1))
        yield s, e
        s = e


# --------------------------------------------------------------------------- the bake


def bake_transfer(
    positions,
    normals,
    triangles,
    *,
    order,
    samples,
    kind="SHADOWED",
    bounces=0,
    albedo=None,
    seed=0,
    receivers=None,
    backend=None,
    progress=None,
    cancel=None,
    min_bounce_fraction=1e-3,
    shells=1,
    keep_hits=False,
) -> TransferBake:
    """Bake SH transfer for ``receivers`` (indices into ``positions``; default all).

    ``positions``/``normals`` (V, 3) world-space; ``triangles`` (T, 3) vertex indices: every
    triangle occludes. ``order`` SH bands, ``samples`` rays per receiver, ``kind`` one of
    ``KINDS``, ``bounces`` interreflection bounces, ``albedo`` (T, 3) or (T,) in [0, 1] per
    triangle (INTERREFLECTED only), ``seed`` selects the per-receiver shifts.

    ``backend``: None (embreex), a factory ``make(triangle_vertices (T,3,3) float64) -> backend``
    (given re-centred coordinates — preferred), or a backend instance built over the world-space
    triangles. ``progress(fraction, rays_per_s)`` is called at least every
    ``scheduler.PROGRESS_INTERVAL`` s of work; ``cancel()`` is polled between chunks (each about
    ``scheduler.TARGET_CHUNK_SECONDS``) and a True raises ``BakeCancelled``.

    ``shells`` K ≥ 1 distance shells (see the module docstring and ``TransferBake``); 1 is the
    classic bake (visibility to infinity, occlusion queries). Shells need rays: an UNSHADOWED bake,
    or one with no triangles, returns ``shells=None`` whatever K. ``keep_hits`` returns the first
    pass's front-face hits (``TransferBake.hits``; they are kept in memory whatever their size).

    Returns ``TransferBake``: transfer (N, n²), or (N, 3, n²) for interreflection with non-grey
    albedo, float64, in receiver order.
    """
    clock = ProgressClock(progress, cancel, scheduler.PROGRESS_INTERVAL)
    order, samples, bounces, shells, pos, nrm, tris, recv, rho = inputs.checked(
        positions, normals, triangles, receivers, order=order, samples=samples, kind=kind, bounces=bounces,
        albedo=albedo, shells=shells, min_bounce_fraction=min_bounce_fraction, kinds=KINDS)
    clock.tick()
    job = _Bake(pos, nrm, tris, recv, order, samples, kind, bounces, rho, seed, clock, min_bounce_fraction,
                shells, bool(keep_hits))
    return job.run(backend)


class _Bake:
    """One bake: the validated inputs, the per-vertex state and the passes over chunks of rays.

    Rows of the state arrays are *baked vertices* ``bake_ids`` (sorted vertex indices): the
    receivers, plus every triangle vertex when bounces need them.
    """

    def __init__(self, pos, nrm, tris, recv, order, samples, kind, bounces, rho, seed, clock, min_fraction,
                 shells=1, keep_hits=False):
        self.pos, self.tris, self.recv = pos, tris, recv
        self.order, self.samples, self.kind, self.seed = order, samples, kind, seed
        self.n_sq = order * order
        self.clock, self.min_fraction = clock, min_fraction
        v_count = pos.shape[0]
        length = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
        degenerate = length == 0.0
        clock.tick()  # each step over every row: ~0.1 s at 4 M rows (a 2048² texture)
        self.unit = np.empty_like(nrm)
        for s in range(0, v_count, _SETUP_ROWS):  # element-wise: the same bits as at once
            np.divide(nrm[s : s + _SETUP_ROWS], np.where(degenerate[s : s + _SETUP_ROWS], 1.0,
                                                       length[s : s + _SETUP_ROWS])[:, None],
                      out=self.unit[s : s + _SETUP_ROWS])
            clock.tick()

        self.rho, self.bounces = rho, bounces
        self.do_bounce = rho is not None and bounces > 0 and tris.shape[0] > 0 and float(rho.max()) > 0.0
        self.colour = self.do_bounce and not bool(np.all((rho[:, 0] == rho[:, 1]) & (rho[:, 1] == rho[:, 2])))
        self.channels = 3 if self.colour else 1
        self.stats = BakeStats(
            kind=kind, order=order, samples=samples, backend="none", receivers=int(recv.size),
            channels=self.channels, chunk_memory_bytes=chunk_memory_bound(order, samples, shells),
        )
        # Shells need rays (an unshadowed bake, or one without triangles, has one exact shell).
        self.k_shells = shells if kind != "UNSHADOWED" and tris.shape[0] > 0 else 1
        self.stats.shells = self.k_shells
        self.keep_hits = keep_hits
        self.shell_top = None
        self.radii32 = None

        self.in_tris = np.zeros(v_count, dtype=bool)
        self.in_tris[tris.ravel()] = True
        wanted = np.zeros(v_count, dtype=bool)
        wanted[recv] = True
        if self.do_bounce:
            wanted |= self.in_tris
        self.wanted = wanted
        clock.tick()
        self.bake_ids = np.flatnonzero(wanted)  # sorted, unique
        # the baked row of each receiver (the identity, without a search, when they are the same)
        same = self.bake_ids.size == recv.size and np.array_equal(self.bake_ids, recv)
        self.recv_at = np.arange(recv.size) if same else np.searchsorted(self.bake_ids, recv)
        clock.tick()
        m_count = self.bake_ids.size
        self.stats.baked_vertices = int(m_count)
        self.stats.degenerate_receivers = int(np.count_nonzero(degenerate[recv]))
        self.ok = ~degenerate[self.bake_ids]
        self.direct = None  # (M, n²), see _start_direct
        self.finite = None  # (M, K − 1, n²) the finite shells' direct transfer (K > 1)
        self.stderr = np.zeros(m_count)
        self.visible = np.where(self.ok, 1.0, 0.0)
        clock.tick()
        self.passes = scheduler.RayPasses(clock, samples)  # chunk sizes, worker threads, waits
        self.hit_store = []
        self.rb = None
        self.building = None  # future of the default backend while a worker builds it
        self._stop = threading.Event()
        self.own_backend = False

    # ----------------------------------------------------------------- driver

    def run(self, backend) -> TransferBake:
        ready = hasattr(backend, "occluded") and hasattr(backend, "intersect")
        if not (backend is None or ready or callable(backend)):
            raise ValueError("backend must be None, a RayBackend or a factory taking triangle vertices")
        if self.kind == "UNSHADOWED" or self.tris.shape[0] == 0:
            self._start_direct()
            if self.kind != "UNSHADOWED":
                self.stats.skipped_receivers = int(np.count_nonzero(self.ok[self.recv_at]))
            return self._finish(self.direct)
        try:
            self._set_up_frame()
            self._set_up_rays(backend)
            self._plan()
            self._run_pass(self._first_chunks(), self.do_bounce or self.keep_hits, self._on_direct,
                           with_t=self.k_shells > 1)
            total = self.direct
            if self.do_bounce:
                total = total.copy() if not self.colour else np.repeat(total[:, None, :], 3, axis=1)
                if self.active.size:
                    self._bounce(total)
        finally:
            self._stop.set()  # a backend still being handed over on a worker stops at its next piece
            building, ahead = self.building, self.passes.executor
            if building is not None and not building.done():
                # Stopped (cancel or error) while embree builds its BVH, which cannot be
                # interrupted (0.5 s at 2M triangles): return now, the worker closes the backend
                # when the build ends.
                building.add_done_callback(_close_built_backend)
                ahead.shutdown(wait=False, cancel_futures=True)
            else:
                if ahead is not None:
                    ahead.shutdown(wait=True)
                if self.own_backend:
                    if self.rb is None and building is not None and building.exception() is None:
                        self.rb = building.result()
                    if self.rb is not None:
                        self.rb.close()
        return self._finish(total)

    def _finish(self, total) -> TransferBake:
        stats, clock = self.stats, self.clock
        where = self.recv_at
        clock.tick()
        stats.seconds = time.perf_counter() - clock.t0
        stats.rays = int(clock.rays)
        stats.rays_per_s = stats.rays / stats.seconds if stats.seconds > 0 else 0.0
        if stats.rays:
            stats.backend = str(getattr(self.rb, "name", type(self.rb).__name__))
        rel = self.stderr[where] / unshadowed_norm(self.order)
        clock.tick()
        finite = rel[np.isfinite(rel)]
        stats.stderr_mean_rel = float(finite.mean()) if finite.size else float("nan")
        stats.stderr_max_rel = float(finite.max()) if finite.size else float("nan")
        clock.tick()
        if clock.progress is not None:
            clock.progress(1.0, stats.rays_per_s)
        extra = {"shell_top": self.shell_top, "hits": self._hit_records() if self.keep_hits else None}
        if self.k_shells > 1:
            extra["shell_radii"] = self.radii.copy()
            extra["shells"] = np.concatenate([self.finite[where], self.direct[where][:, None, :]], axis=1)
        if np.array_equal(where, np.arange(self.bake_ids.size)):  # every row, in order: no copies
            return TransferBake(transfer=total, stats=stats, stderr=self.stderr, visibility=self.visible, **extra)
        return TransferBake(transfer=total[where], stats=stats, stderr=self.stderr[where],
                            visibility=self.visible[where], **extra)

    def _hit_records(self):
        """``TransferBake.hits`` from the stored first-pass records (chunks in cast order)."""
        m_count = self.bake_ids.size
        counts = np.zeros(m_count, dtype=np.int64)
        if not self.hit_store:
            empty = np.zeros(0, dtype=np.float32)
            return self.bake_ids.copy(), counts, np.zeros(0, dtype=np.int32), empty, empty.copy()
        rows = np.concatenate([r for r, _ in self.hit_store])
        per = np.concatenate([h[0] for _, h in self.hit_store]).astype(np.int64)
        prim = np.concatenate([h[1] for _, h in self.hit_store])
        u = np.concatenate([h[2] for _, h in self.hit_store])
        v = np.concatenate([h[3] for _, h in self.hit_store])
        starts = np.cumsum(per) - per
        order = np.argsort(rows, kind="stable")
        sorted_counts = per[order]
        new_starts = np.cumsum(sorted_counts) - sorted_counts
        take = np.repeat(starts[order] - new_starts, sorted_counts) + np.arange(int(sorted_counts.sum()))
        counts[rows[order]] = sorted_counts
        return self.bake_ids.copy(), counts, prim[take], u[take], v[take]

    # ----------------------------------------------------------------- set-up

    def _set_up_frame(self):
        """Scene centre and ray offset ε (the core re-centres in float64 before any float32 cast)."""
        pos = self.pos
        used = self.in_tris | self.wanted
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for s in range(0, pos.shape[0], _SETUP_ROWS):  # min and max are exact: the same bounds as at once
            block = pos[s : s + _SETUP_ROWS][used[s : s + _SETUP_ROWS]]
            if block.shape[0]:
                lo, hi = np.minimum(lo, block.min(axis=0)), np.maximum(hi, block.max(axis=0))
            self.clock.tick()
        self.centre = 0.5 * (lo + hi)
        diag = float(np.linalg.norm(hi - lo))
        self.eps = RAY_OFFSET_REL * (diag if diag > 0.0 else 1.0)
        self.stats.ray_offset = self.eps
        self.shell_top = diag if diag > 0.0 else 1.0
        if self.k_shells > 1:
            self.radii = _shells.shell_radii(self.shell_top, self.k_shells)[:-1]
            self.radii32 = self.radii.astype(np.float32)  # compared with embree's float32 t
        self.clock.tick()

    def _set_up_rays(self, backend):
        """Backend, ray origins (offset and nudged), the direction set, its basis table and the
        skip test.

        The default embree backend is handed over and its BVH built on a worker thread (which
        only watches for a stop request); progress and cancel stay on this thread. With shared
        buffers (``embree_native.shared_handover_available``) both steps release the GIL and the nudge
        and tables are computed meanwhile. embreex's own copy holds the GIL for long stretches,
        so then this thread waits first: every numpy call that gives the GIL up would wait for a
        whole piece (docs/bake.md, "Hand-over and BVH build").
        """
        pos, tris, clock = self.pos, self.tris, self.clock
        self.own_backend = backend is None
        centred = np.empty_like(pos)  # pos − centre, one copy for the BVH, origins, nudge, skip test
        for s in range(0, pos.shape[0], _SETUP_ROWS):
            np.subtract(pos[s : s + _SETUP_ROWS], self.centre, out=centred[s : s + _SETUP_ROWS])
            clock.tick()
        if backend is None:
            shift = self.centre
            ahead = self.passes.start_executor()  # EmbreeBackend is concurrent
            self.building = ahead.submit(self._build_embree, centred)
            if not shared_handover_available():
                self.rb = self.passes.wait(self.building)
        elif hasattr(backend, "occluded") and hasattr(backend, "intersect"):
            shift = np.zeros(3)  # a ready backend was built over world-space triangles
            self.rb = backend
        else:
            shift = self.centre
            self.rb = backend(pos[tris] - shift)
        clock.tick()
        if not self.own_backend and getattr(self.rb, "concurrent", False):
            # The next chunk's rays are generated (and the last one's accumulated) while the
            # backend casts, when it runs outside the GIL; otherwise strictly in turn. Its first
            # query may build an acceleration structure: start it now, during the nudge.
            self.passes.start_executor().submit(self.rb.occluded, *one_ray())
        self.rel_pos = centred if shift is self.centre else pos - shift
        self.nudge = surface_nudge(centred, self.unit, tris, self.eps, clock.tick)
        clock.tick()
        self.tri_unit = self.unit[tris] if self.do_bounce or self.keep_hits else None  # (T, 3, 3), front-face test
        self.dirset = sampling.DirectionSet(self.samples, sampling.shift_levels(self.samples, self.order))
        ytab, self.yall = sampling.local_basis_table(self.dirset.local, self.order)
        # A column of ones after the basis: the product then also counts each receiver's
        # occluded rays (exactly: integers), in place of a reduction over the mask.
        self.ytab = np.concatenate([ytab, np.ones(ytab.shape[:2] + (1,))], axis=2)
        self.hemi = HemisphereTest(centred, tris, clock.tick)
        # Every row starts as its unshadowed transfer (what a skipped row keeps, and the blend's
        # ``u``), computed here while embree may still be building its BVH on the worker.
        self._start_direct()
        if self.rb is None:
            self.rb = self.passes.wait(self.building)

    def _start_direct(self):
        """Direct transfer of every baked vertex as the unshadowed clamped cosine (no rays)."""
        m_count = self.bake_ids.size
        self.direct = np.zeros((m_count, self.n_sq))
        for s in range(0, m_count, 1 << 16):
            rows = np.flatnonzero(self.ok[s : s + (1 << 16)]) + s
            if rows.size:
                self.direct[rows] = sh.clamped_cosine_coeffs(self.unit[self.bake_ids[rows]], self.order)
            self.clock.tick()

    def _build_embree(self, vertices):
        """Worker: the default backend, with its BVH built by a first query."""

        def poll():
            if self._stop.is_set():
                raise BakeCancelled("the bake was cancelled")

        rb = EmbreeBackend(vertices, indices=self.tris, poll=poll, chunk=_EMBREE_CHUNK)
        try:
            rb.commit()
        except BaseException:
            rb.close()
            raise
        return rb

    def _plan(self):
        """Size the progress bar and decide whether hits are stored, before the skip test runs.

        Receivers with a usable normal are the candidates; the skip test settles them block by
        block during the first pass (``_first_chunks``), where a skipped receiver advances the
        bar by its share. Hits are stored when every candidate's would fit in ``HIT_STORE_BYTES``.
        """
        samples = self.samples
        self.candidates = np.flatnonzero(self.ok)
        self.clock.tick()
        self.active = self.candidates[:0]  # rows that got rays, known after the first pass
        self.store_ok = self.keep_hits or (self.do_bounce and self.candidates.size * samples * 12 <= HIT_STORE_BYTES)
        self.stats.hits_stored = bool(self.store_ok)
        self.bounce_units = self.bounces * (_STORED_BOUNCE_COST if self.store_ok else 1.0) if self.do_bounce else 0.0
        self.clock.total = max(1.0, self.candidates.size * samples * (1.0 + self.bounce_units))
        self.recv_rows = np.bincount(self.recv_at, minlength=self.bake_ids.size)
        self.clock.tick()
        if self.k_shells > 1:
            self.finite = np.zeros((self.bake_ids.size, self.k_shells - 1, self.n_sq))

    def _first_chunks(self):
        """Row chunks of the first pass: the skip rule, applied per block of candidates as the
        rays of earlier chunks are cast. A skipped row gets the exact unshadowed transfer."""
        clock, samples, cand, test = self.clock, self.samples, self.candidates, self.hemi
        parts, pending = [], cand[:0]
        for s in range(0, cand.size, SKIP_BLOCK):
            rows = cand[s : s + SKIP_BLOCK]
            ids = self.bake_ids[rows]
            empty = test.empty_at(ids, self.unit, 0.5 * self.eps)  # its points: pos − centre
            skip = rows[empty]
            if skip.size:  # ``direct`` holds their unshadowed transfer already (``_start_direct``)
                if self.finite is not None:
                    self.finite[skip] = self.direct[skip][:, None, :]
                self.stats.skipped_receivers += int(self.recv_rows[skip].sum())
                clock.advance(skip.size * samples * (1.0 + self.bounce_units), 0)
            parts.append(rows[~empty])
            pending = np.concatenate([pending, parts[-1]])
            while pending.size and (pending.size * samples >= self.passes.chunk_rays
                                    or s + SKIP_BLOCK >= cand.size):
                take = self.passes.rows_per_chunk()
                yield pending[:take]
                pending = pending[take:]
        self.active = np.concatenate(parts) if parts else cand[:0]

    # ----------------------------------------------------------------- one chunk

    def _prepare(self, rows):
        """One chunk's rays: float32 origins (offset and nudged) and directions, each a (K, 3) view
        of planar storage. Rows are reordered by local direction set, so that every set's receivers
        are one run in the chunk's arrays."""
        by_set, q, k = self.dirset.shifts_by_set(self.bake_ids[rows], self.seed)
        rows = rows[by_set]
        ids = self.bake_ids[rows]
        n = self.unit[ids]
        planar, angles = self.dirset.planar(n, q, k)
        origin = (self.rel_pos[ids] + self.eps * n + self.nudge[ids]).astype(np.float32)
        # Planar too: each component broadcast along a receiver's rays (0.13 ms for 262k rays,
        # against 0.8 ms for a ``np.repeat`` of 12-byte rows), cast as a (K, 3) strided view.
        org = np.empty((3, rows.size, self.samples), dtype=np.float32)
        org[...] = origin.T[:, :, None]
        return _Chunk(rows, planar.T, org.reshape(3, -1).T, q, angles)

    def _cast(self, job, with_hits, with_t=False):
        """(K,) bool: the ray was blocked; front-face hit records when bounces need them; the hit
        distances (K,) float32 (``inf`` on a miss) when shells need them (else None)."""
        rb = self.rb
        if not with_hits:
            if not with_t:
                return np.asarray(rb.occluded(job.org, job.dirs), dtype=bool), None, None
            if hasattr(rb, "hit_distance"):
                t = np.asarray(rb.hit_distance(job.org, job.dirs), dtype=np.float32)
                return t < np.float32(np.inf), None, t
            prim, _u, _v, t = rb.intersect(job.org, job.dirs, with_distance=True)
            return prim >= 0, None, t
        t = None
        if with_t:
            prim, u, v, t = rb.intersect(job.org, job.dirs, with_distance=True)
        else:
            prim, u, v = rb.intersect(job.org, job.dirs)
        blocked = prim >= 0
        hit = np.flatnonzero(blocked)
        ph, uh, vh = prim[hit], u[hit].astype(np.float64), v[hit].astype(np.float64)
        w0 = np.maximum(0.0, 1.0 - uh - vh)
        tu = self.tri_unit
        nh = tu[ph, 0] * w0[:, None] + tu[ph, 1] * uh[:, None] + tu[ph, 2] * vh[:, None]
        front = np.einsum("ij,ij->i", nh, job.dirs[hit].astype(np.float64)) < 0.0
        fh = hit[front]
        counts = np.bincount(fh // self.samples, minlength=job.rows.size)
        return blocked, (counts, prim[fh], u[fh], v[fh]), t

    def _on_direct(self, job, result):
        """Direct transfer of one chunk: blend of the control-variate and free-ray forms.

        The occluded rays' basis sum is taken in each receiver's local frame, one matrix product
        per local set (exact: see ``sampling.local_basis_table``); the free rays' is the set's total
        minus it. The blend is turned into the receiver's frame once (``sh.zyz_rotate``)."""
        blocked, hits, t = result
        rows, samples, order, k_count, n_sq = job.rows, self.samples, self.order, self.k_shells, self.n_sq
        # Σ_occluded y(ℓ) in the local frame, and (last column, ``ytab``'s ones) the count of
        # occluded rays: (R, K, n² + 1), shell-major within each receiver (one rotation).
        occ_n = self._occluded_sums(blocked.reshape(rows.size, samples), t, job.q)
        occ, n_occ = occ_n[..., :n_sq], occ_n[..., n_sq]  # (R, K, n²), (R, K)
        frac = n_occ / samples
        w = np.clip((frac - _BLEND_LO) / (_BLEND_HI - _BLEND_LO), 0.0, 1.0)
        total = self.yall[job.q]  # Σ_all y(ℓ)
        # T = (1 − w)(u − Σ_occ/S) + w Σ_free/S = (1 − w) u + (w Σ_all − Σ_occ)/S, u the
        # unshadowed transfer (the rows' start value, ``_start_direct``): exactly u when nothing
        # is hit, exactly 0 when everything is.
        unshadowed = self.direct[rows]
        if k_count == 1:
            # ``occ`` contiguous, as the stderr's reductions below have always read it.
            w, frac, occ = w[:, 0], frac[:, 0], np.ascontiguousarray(occ[:, 0])
            local = (w[:, None] * total - occ) / samples
            turned = sh.zyz_rotate(local, job.angles, order)
            unshadowed *= (1.0 - w)[:, None]
            turned += unshadowed
            self.direct[rows] = turned
        else:
            local = (w[:, :, None] * total[:, None, :] - occ) / samples
            angles = tuple(np.repeat(a, k_count) for a in job.angles)
            turned = sh.zyz_rotate(local.reshape(-1, n_sq), angles, order).reshape(rows.size, k_count, n_sq)
            shells = (1.0 - w)[:, :, None] * unshadowed[:, None, :] + turned
            self.direct[rows] = shells[:, -1]
            self.finite[rows] = shells[:, :-1]
            w, frac, occ = w[:, -1], frac[:, -1], np.ascontiguousarray(occ[:, -1])  # the ∞ shell's, for visibility and stderr
        free = total - occ
        self.visible[rows] = 1.0 - frac
        if samples > 1:
            y2 = self.n_sq / (4.0 * math.pi)  # Σ_i y_i(ω)² for every ω; norms are frame-free
            var_a = frac * y2 - np.einsum("ij,ij->i", occ, occ) / samples**2
            var_b = (1.0 - frac) * y2 - np.einsum("ij,ij->i", free, free) / samples**2
            var = (1.0 - w) ** 2 * np.maximum(var_a, 0.0) + w**2 * np.maximum(var_b, 0.0)
            self.stderr[rows] = np.sqrt(var / (samples - 1))
        else:
            n_inf = n_occ[:, -1]  # the ∞ shell's
            self.stderr[rows] = np.where((n_inf > 0) & (n_inf < samples), np.inf, 0.0)
        if hits is not None and self.store_ok:
            self.hit_store.append((rows, hits))

    def _occluded_sums(self, mask, t, q):
        """(R, K, n² + 1): per receiver and shell, the sum of ``ytab`` rows (basis and a one) of
        its local set ``q`` over the rays the shell's mask marks: ``mask`` (R, S) the blocked
        rays for the ∞ shell (the last), ``mask & (t < R_k)`` for finite shell ``k`` (``t`` the
        (R·S,) hit distances, None when K = 1).

        Every partial sum of table values is exact (``sampling.local_basis_table``), so any
        order gives the same bits: a matrix product per local set, or, when few rays are
        occluded, the occluded rays' rows gathered and summed per receiver (plus 0.0: a sum
        that is exactly zero is +0 either way)."""
        r_count, samples = mask.shape
        k_count, width = self.k_shells, self.ytab.shape[2]
        flat = mask.reshape(-1)
        if np.count_nonzero(flat) < SPARSE_FRACTION * flat.size:
            hit = np.flatnonzero(flat)
            row = hit // samples
            vals = self.ytab.reshape(-1, width)[q[row] * samples + (hit - row * samples)]
            out = np.empty((r_count, k_count, width))
            near = t[hit] if k_count > 1 else None
            for k in range(k_count):
                sel = None if k == k_count - 1 else near < self.radii32[k]
                v, r = (vals, row) if sel is None else (vals[sel], row[sel])
                out[:, k] = _segment_sums(v, np.bincount(r, minlength=r_count))
            out += 0.0
            return out
        if k_count > 1:
            # One (R, K, S) stack of masks: the finite shells' ``hit & (t < R_k)``, then the ∞
            # shell's ``hit``. A local set's rows are then one contiguous (rows·K, S) block.
            dist = t.reshape(r_count, samples)
            masks = np.empty((r_count, k_count, samples), dtype=bool)
            for k in range(k_count - 1):
                np.less(dist, self.radii32[k], out=masks[:, k])
                masks[:, k] &= mask
            masks[:, k_count - 1] = mask
        else:
            masks = mask[:, None, :]
        out = np.empty((r_count, k_count, width))
        weights = masks.astype(np.float64).reshape(r_count * k_count, samples)
        out_rows = out.reshape(r_count * k_count, width)
        cuts = np.searchsorted(q, np.arange(self.dirset.levels + 1)) * k_count  # rows are sorted by set
        # In blocks small enough that OpenBLAS keeps each product on this thread (its worker
        # threads would spin against embree's on these cores, docs/bake.md, "Measured"); the
        # sums are exact in any blocking.
        for level in range(self.dirset.levels):
            a, e = cuts[level], cuts[level + 1]
            blas.matmul(weights[a:e], self.ytab[level], out=out_rows[a:e])
        return out

    # ----------------------------------------------------------------- passes

    def _run_pass(self, chunks, with_hits, on_result, with_t=False):
        """One pass over ``chunks`` (``scheduler.RayPasses.run``): hit records are the larger
        part of the chunk memory bound, so a pass that gathers them keeps one chunk in flight."""
        self.passes.run(chunks, self._prepare, lambda job: self._cast(job, with_hits, with_t), on_result,
                        one_ahead=with_hits)

    def _bounce(self, total):
        """Add interreflection bounces into ``total`` (docs/bake.md, "Transfer types")."""
        direct, samples, n_sq, rho, stats = self.direct, self.samples, self.n_sq, self.rho, self.stats
        colour, channels = self.colour, self.channels
        m_count = direct.shape[0]
        vpos = np.full(self.pos.shape[0], -1, dtype=np.int64)
        vpos[self.bake_ids] = np.arange(m_count)
        tri_rows = vpos[self.tris]  # every triangle vertex is baked in this mode
        grey = rho[:, 0]
        energy_total = float(direct[:, 0].sum())
        prev = direct
        self.passes.unit_cost = _STORED_BOUNCE_COST if self.store_ok else 1.0
        for b in range(1, self.bounces + 1):
            new = np.zeros((m_count, channels, n_sq) if colour else (m_count, n_sq))

            def gather(rows, hits, prev=prev, new=new):
                counts, prim, u, v = hits
                offs = np.concatenate([[0], np.cumsum(counts)])
                for s, e in _receiver_batches(counts, 3 * channels * n_sq):
                    a, z = int(offs[s]), int(offs[e])
                    if z == a:
                        continue
                    p, uu, vv = prim[a:z], u[a:z].astype(np.float64), v[a:z].astype(np.float64)
                    w0 = np.maximum(0.0, 1.0 - uu - vv)
                    tv = tri_rows[p]
                    shape = (-1,) + (1,) * (prev.ndim - 1)
                    val = (prev[tv[:, 0]] * w0.reshape(shape) + prev[tv[:, 1]] * uu.reshape(shape)
                           + prev[tv[:, 2]] * vv.reshape(shape))
                    if colour:
                        val = (val[:, None, :] if val.ndim == 2 else val) * rho[p][:, :, None]
                    else:
                        val = val * grey[p][:, None]
                    new[rows[s:e]] = _segment_sums(val, counts[s:e]) / samples

            if self.store_ok:
                for rows, hits in self.hit_store:
                    gather(rows, hits)
                    self.clock.advance(rows.size * samples * _STORED_BOUNCE_COST, 0)
            else:
                self._run_pass(self.passes.chunks(self.active), True, lambda job, result: gather(job.rows, result[1]))
            energy = float(np.max(new[..., 0].reshape(m_count, -1).sum(axis=0)))
            total += new
            stats.bounces_done = b
            stats.bounce_energy.append(energy / energy_total if energy_total > 0 else 0.0)
            if energy <= self.min_fraction * energy_total:
                break
            energy_total += energy
            prev = new


def _close_built_backend(future):
    """Done-callback of a backend build the bake stopped waiting for."""
    if not future.cancelled() and future.exception() is None:
        future.result().close()
