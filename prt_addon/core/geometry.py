"""Mesh topology and the ray-origin nudge of the bake (pure numpy).

Why boundary vertices move and by how much: docs/bake.md, "Geometry: offsets, precision, skips".
"""

from __future__ import annotations

import numpy as np

__all__ = ["boundary_vertices", "surface_nudge"]


def boundary_vertices(tris, v_count: int, poll=None) -> np.ndarray:
    """(V,) bool: vertices on an edge that is not shared by exactly two triangles.

    Around an interior vertex of a manifold fan every neighbour appears in exactly two of its
    triangles, so the XOR of the neighbours' random 64-bit tags over the fan cancels to 0; an
    open or non-manifold edge leaves its tags in (a false 0 has probability ~2^-64). O(T), no
    sort: 0.1 s for 2M triangles.
    """
    rng = np.random.default_rng(0x5EED)
    tag = np.empty(v_count, dtype=np.int64)
    for s in range(0, v_count, 1 << 20):  # drawn in steps (the same stream as at once), polled between
        if poll is not None:
            poll()
        tag[s : s + (1 << 20)] = rng.integers(1, 1 << 62, size=min(1 << 20, v_count - s), dtype=np.int64)
    acc = np.zeros(v_count, dtype=np.int64)
    for s in range(0, tris.shape[0], 1 << 18):  # ~30 ms a step at 2M triangles; poll between
        if poll is not None:
            poll()
        tt = tris[s : s + (1 << 18)]
        for k in range(3):
            np.bitwise_xor.at(acc, tt[:, k], tag[tt[:, (k + 1) % 3]] ^ tag[tt[:, (k + 2) % 3]])
    return acc != 0


def surface_nudge(p, n, tris, reach, poll=None) -> np.ndarray:
    """Tangential origin offsets (V, 3) towards the area-weighted centroid of each boundary
    vertex's triangles, ``min(reach, distance / 4)`` long; vertices inside a mesh (see
    ``boundary_vertices``) do not move."""
    v_count = p.shape[0]
    boundary = boundary_vertices(tris, v_count, poll)
    touching = tris[boundary[tris].any(axis=1)]  # only these triangles matter
    verts, local = np.unique(touching, return_inverse=True)  # their vertices, numbered 0..
    local = local.reshape(-1, 3)
    acc = np.zeros(4 * verts.size)  # per vertex: Σ area, Σ area · centroid (3)
    step = 1 << 16
    lanes = np.arange(4)
    for s in range(0, touching.shape[0], step):
        if poll is not None:
            poll()
        tt = touching[s : s + step]
        a, b, c = p[tt[:, 0]], p[tt[:, 1]], p[tt[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        w = np.empty((tt.shape[0], 4))
        w[:, 0] = area
        w[:, 1:] = (a + b + c) * (area / 3.0)[:, None]
        slot = (local[s : s + step].T[:, :, None] * 4 + lanes).ravel()  # the three corners of every triangle
        acc += np.bincount(slot, weights=np.broadcast_to(w, (3,) + w.shape).ravel(), minlength=4 * verts.size)
    acc = acc.reshape(verts.size, 4)
    keep = (acc[:, 0] > 0.0) & boundary[verts]
    acc, has = acc[keep], verts[keep]
    out = np.zeros((v_count, 3))
    d = acc[:, 1:] / acc[:, :1] - p[has]
    nn = n[has]
    d -= np.einsum("ij,ij->i", d, nn)[:, None] * nn
    dist = np.linalg.norm(d, axis=1)
    scale = np.minimum(0.25, reach / np.where(dist > 0.0, dist, np.inf))
    out[has] = d * scale[:, None]
    return out
