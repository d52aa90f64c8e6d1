"""Ray-casting backends behind one small, duck-typed interface (pure numpy + embreex).

A *RayBackend* is any object with

* ``name: str`` — ``"embreex"`` here, ``"bvhtree"`` for the Blender fallback in
  ``prt_addon/blender/bvh_backend.py``;
* ``occluded(origins, dirs) -> (K,) bool`` — True where the ray from ``origins[k]`` along
  ``dirs[k]`` hits any triangle at a distance ``t ≥ 0`` (embree's ``tnear`` is 0, so a surface
  through the origin may count: callers offset their origins);
* ``intersect(origins, dirs, with_distance=False) -> (prim, u, v)`` — the closest hit: ``prim``
  (K,) int32 triangle index into the ``triangle_vertices`` the backend was built from (``-1`` =
  miss), ``u``, ``v`` (K,) float32 barycentrics, the hit point being ``(1-u-v)·v0 + u·v1 + v·v2``;
  with ``with_distance=True`` also ``t`` (K,) float32, the hit's distance along the ray in units of
  the direction's length (``inf`` on a miss): ``(prim, u, v, t)``. The distance-aware transfer
  (``core.shells``, ``bake_transfer(shells=K)``) masks hits by it.
* optionally ``hit_distance(origins, dirs) -> t`` — the same closest hit's ``t`` alone (``inf``
  on a miss), ``t < inf`` exactly where ``intersect`` finds a hit: what the distance shells need
  when no hit record is kept (embreex's ``DISTANCE`` query returns nothing else, so it skips the
  barycentrics and ids). ``bake_transfer`` falls back to ``intersect(..., with_distance=True)``.

A backend may set ``concurrent = True`` when its calls release the GIL and may run in a worker
thread; ``bake_transfer`` then prepares the next chunk of rays while one is being cast.

Inputs are float32 arrays of shape (K, 3) (any strides); directions need not be unit length but
are unit length when they come from ``core.sampling``. Triangles are two-sided for both queries
(what a back-face hit *means* is decided by the caller, see ``core.transfer``).

``bake_transfer`` builds its backend through a *factory* ``make(triangle_vertices) -> RayBackend``
so that it can hand the factory scene coordinates re-centred in float64 before the float32 cast
(this keeps precision at coordinates far from the origin). ``make_backend`` is such a factory.

embreex semantics (checked on a one-triangle scene): ``EmbreeScene.run(o, d, query='OCCLUDED')``
returns the blocking geometry's id (≥ 0) or -1; ``run(o, d, output=1)`` returns a dict with
``primID``, ``geomID`` (-1 on a miss), ``u``, ``v`` (``u`` weights the second vertex), ``tfar`` and
``Ng``. Each call is one thread and releases the GIL; the scene's BVH is built inside the first
call, which holds the GIL, unless ``EmbreeBackend.commit`` built it before through embree's C API
(``core.embree_native``, which releases it).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import embree_native
from .embree_native import shared_handover_available

__all__ = ["RayBackend", "EmbreeBackend", "make_backend", "BackendUnavailable", "shared_handover_available"]

#: Rays per embreex call; batches larger than this are split over the thread pool.
EMBREE_CHUNK = 16384
#: Triangles per embree geometry when embreex copies the mesh (the fallback to shared buffers, see
#: ``EmbreeBackend``): about 0.1 s a piece here, so a caller polling between pieces stays
#: responsive.
BUILD_CHUNK = 1 << 17


#: embreex's start value of ``tfar`` (what a missed ray keeps), as float32.
_NO_HIT = np.float32(1e37)


class BackendUnavailable(RuntimeError):
    """The requested ray backend cannot be used on this system (e.g. embreex is not installed)."""


class RayBackend:
    """Documentation of the interface; backends need not inherit from it."""

    name: str = "abstract"

    def occluded(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def intersect(self, origins: np.ndarray, dirs: np.ndarray, with_distance: bool = False):  # pragma: no cover
        raise NotImplementedError


def _check_triangles(triangle_vertices) -> np.ndarray:
    tv = np.asarray(triangle_vertices)
    if tv.ndim != 3 or tv.shape[1:] != (3, 3):
        raise ValueError(f"triangle vertices must have shape (T, 3, 3), got {tv.shape}")
    if tv.shape[0] == 0:
        raise ValueError("a ray backend needs at least one triangle")
    tv = np.ascontiguousarray(tv, dtype=np.float32)
    if not np.all(np.isfinite(tv)):
        bad = int(np.argwhere(~np.isfinite(tv).all(axis=(1, 2)))[0, 0])
        raise ValueError(f"triangle {bad} has a non-finite vertex coordinate")
    return tv


def one_ray():
    """One float32 ray (origin, direction) for a backend's warm-up query."""
    return np.zeros((1, 3), dtype=np.float32), np.array([[0.0, 0.0, 1.0]], dtype=np.float32)


def _check_rays(origins, dirs):
    # float32 (K, 3), any strides: embreex reads strided buffers, so a transposed view of planar
    # storage is cast without a copy.
    o = np.asarray(origins, dtype=np.float32)
    d = np.asarray(dirs, dtype=np.float32)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise ValueError(f"ray origins and directions must both be (K, 3), got {o.shape} and {d.shape}")
    return o, d


class EmbreeBackend:
    """embreex scene over a triangle soup; batches run in chunks on a thread pool.

    embreex releases the GIL inside ``EmbreeScene.run``, so ``threads`` chunks (default
    ``os.cpu_count()``) proceed in parallel. Results do not depend on the thread count.
    """

    name = "embreex"
    #: Calls may run in a worker thread while the caller computes (embreex releases the GIL).
    concurrent = True

    def __init__(self, triangle_vertices, threads: int | None = None, chunk: int = EMBREE_CHUNK,
                 indices=None, poll=None, shared: bool | None = None):
        """``triangle_vertices`` (T, 3, 3); or, with ``indices`` (T, 3), shared vertices (V, 3).

        The mesh goes to embree as shared numpy buffers (``handover == "shared"``, see
        ``core.embree_native``) unless ``shared`` is False (default: ``embree_native.ENABLED``) or
        embreex's objects do not have the expected layout; otherwise embreex copies it element by
        element (``"copied"``, holding the GIL) in pieces of ``BUILD_CHUNK`` triangles, with
        ``poll()`` (when given) called between pieces so a caller can report progress or cancel
        by raising. The BVH is built by ``commit()``, or inside the first query.
        """
        try:
            from embreex import rtcore, rtcore_scene
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise BackendUnavailable(
                "embreex is not installed; install it or use the BVHTree backend"
            ) from exc
        if indices is None:
            tv = _check_triangles(triangle_vertices)
            verts, idx = tv.reshape(-1, 3), np.arange(3 * tv.shape[0], dtype=np.int64).reshape(-1, 3)
        else:
            verts = np.ascontiguousarray(triangle_vertices, dtype=np.float32)
            idx = np.asarray(indices)
            if verts.ndim != 2 or verts.shape[1] != 3 or idx.ndim != 2 or idx.shape[1] != 3 or idx.shape[0] == 0:
                raise ValueError(f"need (V, 3) vertices and (T >= 1, 3) indices, got {verts.shape} and {idx.shape}")
            bad = ~np.isfinite(verts).all(axis=1)
            if idx.min() < 0 or idx.max() >= verts.shape[0] or (bad.any() and bad[idx].any()):
                raise ValueError("triangle indices must address finite vertices")
        self.triangle_count = idx.shape[0]
        if poll is not None:
            poll()
        self._device = rtcore.EmbreeDevice()
        self._scene = rtcore_scene.EmbreeScene(self._device)
        if shared is None:
            shared = embree_native.ENABLED
        self._native = embree_native.native_handles(self._scene, self._device) if shared else None
        self._buffers = embree_native.share_mesh(self._native, verts, idx) if self._native else None
        if self._buffers is not None:
            self.handover = "shared"
            self._base = np.zeros(1, dtype=np.int64)
        else:
            self.handover = "copied"
            self._native = None
            self._scene = rtcore_scene.EmbreeScene(self._device)
            self._copy(verts, idx, poll)
        self.threads = max(1, int(threads or os.cpu_count() or 1))
        self.chunk = max(1, int(chunk))
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def _copy(self, verts, idx, poll):
        """embreex's own hand-over, in pieces of ``BUILD_CHUNK`` triangles with ``poll()`` between."""
        from embreex import mesh_construction

        count = idx.shape[0]
        self._meshes = []
        # Piece g starts at triangle base[g]; embree reports (geomID = g, primID within the piece).
        self._base = np.arange(0, count, BUILD_CHUNK, dtype=np.int64)
        used = None
        for s in range(0, count, BUILD_CHUNK):
            if poll is not None:
                poll()
            e = min(count, s + BUILD_CHUNK)
            if count <= BUILD_CHUNK:
                # One piece: all vertices as they are (embree ignores unreferenced ones).
                mesh = mesh_construction.TriangleMesh(self._scene, verts, idx.astype(np.int32))
            else:
                # Only the vertices this piece uses (marked in O(V), no sort).
                if used is None:
                    used = np.zeros(verts.shape[0], dtype=bool)
                piece = idx[s:e]
                used[:] = False
                used[piece] = True
                local = np.cumsum(used, dtype=np.int64) - 1
                mesh = mesh_construction.TriangleMesh(self._scene, np.ascontiguousarray(verts[used]),
                                                      local[piece].astype(np.int32))
            self._meshes.append(mesh)

    def commit(self) -> None:
        """Build the BVH now (embree otherwise builds it inside the first query, holding the GIL).
        With shared buffers the build runs through embree's C API with the GIL released."""
        if self._scene.is_committed:
            return
        if self._native is not None:
            embree_native.commit_scene(self._native)
            self._scene.is_committed = 1
        else:
            self._scene.run(*one_ray(), query="OCCLUDED")

    def close(self) -> None:
        """Shut the thread pool down (also done when the backend is garbage-collected)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self):
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    def _spans(self, k: int):
        step = self.chunk
        if self._pool is not None and k < step * self.threads:
            step = max(1024, -(-k // self.threads))  # keep every thread busy on mid-sized batches
        return [(s, min(k, s + step)) for s in range(0, k, step)]

    def _map(self, fn, k: int):
        spans = self._spans(k)
        if self._pool is None or len(spans) == 1:
            for s, e in spans:
                fn(s, e)
        else:
            for f in [self._pool.submit(fn, s, e) for s, e in spans]:
                f.result()

    def occluded(self, origins, dirs) -> np.ndarray:
        o, d = _check_rays(origins, dirs)
        out = np.empty(o.shape[0], dtype=bool)

        def work(s, e):
            # query='OCCLUDED' returns the blocking geometry's id (>= 0) when blocked, -1 when free.
            out[s:e] = self._scene.run(o[s:e], d[s:e], query="OCCLUDED") != -1

        self._map(work, o.shape[0])
        return out

    def hit_distance(self, origins, dirs) -> np.ndarray:
        """(K,) float32 distance of the closest hit along each ray, ``inf`` on a miss."""
        o, d = _check_rays(origins, dirs)
        out = np.empty(o.shape[0], dtype=np.float32)

        def work(s, e):
            # query='DISTANCE' returns tfar, left at its start value 1e37 on a miss.
            t = self._scene.run(o[s:e], d[s:e], query="DISTANCE")
            out[s:e] = np.where(t < _NO_HIT, t, np.float32(np.inf))

        self._map(work, o.shape[0])
        return out

    def intersect(self, origins, dirs, with_distance: bool = False):
        """Closest hits ``(prim, u, v)``, or ``(prim, u, v, t)`` with ``with_distance`` (embreex's
        ``tfar``, ``inf`` on a miss)."""
        o, d = _check_rays(origins, dirs)
        k = o.shape[0]
        prim = np.empty(k, dtype=np.int32)
        u = np.empty(k, dtype=np.float32)
        v = np.empty(k, dtype=np.float32)
        t = np.empty(k, dtype=np.float32) if with_distance else None

        def work(s, e):
            res = self._scene.run(o[s:e], d[s:e], output=1)
            geom = res["geomID"]
            hit = geom >= 0
            prim[s:e] = np.where(hit, self._base[np.where(hit, geom, 0)] + res["primID"], -1)
            u[s:e] = res["u"]
            v[s:e] = res["v"]
            if t is not None:
                t[s:e] = np.where(hit, res["tfar"], np.float32(np.inf))

        self._map(work, k)
        miss = prim < 0
        u[miss] = 0.0
        v[miss] = 0.0
        return (prim, u, v, t) if with_distance else (prim, u, v)


def embreex_available() -> bool:
    """True if embreex imports here (a wheel for another platform or Python may be found but fail)."""
    try:
        from embreex import mesh_construction, rtcore_scene  # noqa: F401
    except ImportError:
        return False
    return True


def make_backend(triangle_vertices, prefer: str = "embreex", threads: int | None = None):
    """Build a RayBackend over ``triangle_vertices`` (T, 3, 3).

    Only ``"embreex"`` lives in the core; raises ``BackendUnavailable`` with a clear message when
    embreex is not importable (the Blender layer then supplies its BVHTree backend).
    """
    if prefer != "embreex":
        raise BackendUnavailable(
            f"the core only provides the 'embreex' ray backend, not {prefer!r}; "
            "the Blender layer supplies 'bvhtree'"
        )
    return EmbreeBackend(triangle_vertices, threads=threads)
