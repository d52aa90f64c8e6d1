"""A RayBackend on ``mathutils.bvhtree.BVHTree``: the fallback when embreex is not importable.

Same interface as ``prt_addon.core.rays`` (``name``, ``occluded``, ``intersect``; float32 (K, 3)
inputs; two-sided triangles; barycentrics ``hit = (1-u-v)·v0 + u·v1 + v·v2``). One ray per
Python call, single-threaded: roughly 15× slower than embreex, so the bake reports
``backend = "bvhtree"`` whenever this is used. ``make_bvh_backend`` is a factory with the
signature ``bake_transfer`` expects (``make(triangle_vertices) -> RayBackend``).
"""

from __future__ import annotations

import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree


class BVHBackend:
    """Ray queries against a triangle soup (T, 3, 3) with Blender's BVHTree."""

    name = "bvhtree"

    def __init__(self, triangle_vertices):
        tv = np.ascontiguousarray(triangle_vertices, dtype=np.float64)
        if tv.ndim != 3 or tv.shape[1:] != (3, 3) or tv.shape[0] == 0:
            raise ValueError(f"triangle vertices must have shape (T, 3, 3) with T > 0, got {tv.shape}")
        if not np.all(np.isfinite(tv)):
            raise ValueError("a triangle has a non-finite vertex coordinate")
        self.triangle_count = tv.shape[0]
        self._tv = tv
        vertices = tv.reshape(-1, 3).tolist()
        polygons = np.arange(len(vertices)).reshape(-1, 3).tolist()
        self._tree = BVHTree.FromPolygons(vertices, polygons, all_triangles=True, epsilon=0.0)

    def close(self) -> None:
        """Nothing to release (kept for symmetry with the embreex backend)."""

    def _cast(self, origins, dirs):
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(dirs, dtype=np.float32)
        if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
            raise ValueError(f"ray origins and directions must both be (K, 3), got {o.shape} and {d.shape}")
        prim = np.full(o.shape[0], -1, dtype=np.int32)
        hits = np.zeros((o.shape[0], 3), dtype=np.float64)
        cast = self._tree.ray_cast
        for k, (origin, direction) in enumerate(zip(o.tolist(), d.tolist())):
            location, _normal, index, _distance = cast(Vector(origin), Vector(direction))
            if index is not None:
                prim[k] = index
                hits[k] = location
        return prim, hits

    def occluded(self, origins, dirs) -> np.ndarray:
        """(K,) bool: the ray hits a triangle at some distance > 0."""
        return self._cast(origins, dirs)[0] >= 0

    def hit_distance(self, origins, dirs) -> np.ndarray:
        """(K,) float32 distance of the closest hit along each ray, ``inf`` on a miss."""
        return self.intersect(origins, dirs, with_distance=True)[3]

    def intersect(self, origins, dirs, with_distance: bool = False):
        """Closest hit: (prim (K,) int32, -1 = miss; u, v (K,) float32 barycentrics), and with
        ``with_distance`` its distance ``t`` (K,) float32 along the ray (``inf`` on a miss)."""
        prim, hits = self._cast(origins, dirs)
        t = None
        if with_distance:
            o = np.asarray(origins, dtype=np.float32).astype(np.float64)
            d = np.asarray(dirs, dtype=np.float32).astype(np.float64)
            length = np.sqrt(np.einsum("ij,ij->i", d, d))
            dist = np.sqrt(np.einsum("ij,ij->i", hits - o, hits - o)) / np.where(length > 0.0, length, 1.0)
            t = np.where(prim >= 0, dist, np.inf).astype(np.float32)
        u = np.zeros(prim.shape[0], dtype=np.float32)
        v = np.zeros(prim.shape[0], dtype=np.float32)
        hit = prim >= 0
        if np.any(hit):
            tri = self._tv[prim[hit]]
            e1, e2, rel = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], hits[hit] - tri[:, 0]
            d00, d01, d11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
            d20, d21 = (rel * e1).sum(1), (rel * e2).sum(1)
            denom = d00 * d11 - d01 * d01
            denom = np.where(denom > 0.0, denom, 1.0)
            bu = np.clip((d11 * d20 - d01 * d21) / denom, 0.0, 1.0)
            bv = np.clip((d00 * d21 - d01 * d20) / denom, 0.0, 1.0)
            over = bu + bv > 1.0
            total = np.where(over, bu + bv, 1.0)
            u[hit] = bu / total
            v[hit] = bv / total
        return (prim, u, v, t) if with_distance else (prim, u, v)


def make_bvh_backend(triangle_vertices) -> BVHBackend:
    """Factory for ``bake_transfer(backend=...)``: a BVHBackend over (T, 3, 3) triangles."""
    return BVHBackend(triangle_vertices)
