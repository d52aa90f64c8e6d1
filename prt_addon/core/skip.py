"""The skip rule's exact hemisphere test: which receivers have no geometry above their plane.

A receiver none of whose triangle vertices lies above the plane ``n·(q − p) = tol`` (``tol`` =
half the ray offset) cannot be hit by any of its rays, so the bake gives it the exact unshadowed
transfer and casts none (docs/bake.md, "Skip rule"). ``HemisphereTest`` answers that question
for blocks of receivers; ``empty_brute`` is the same answer by brute force, for the tests.
"""

from __future__ import annotations

import math

import numpy as np

from .sampling import fibonacci_sphere

__all__ = ["HemisphereTest", "empty_brute"]


def empty_brute(points, p, n, tol) -> np.ndarray:
    """(R,) bool: True where no row of ``points`` (Q, 3) has ``n·q > n·p + tol`` (receivers ``p``,
    unit normals ``n``, both (R, 3)). O(R·Q): the reference the tests hold ``HemisphereTest`` to."""
    points, p, n = (np.asarray(a, dtype=np.float64) for a in (points, p, n))
    base = np.einsum("ij,ij->i", n, p) + tol
    out = np.ones(p.shape[0], dtype=bool)
    for s in range(0, p.shape[0], 256):
        out[s : s + 256] = ~(n[s : s + 256] @ points.T > base[s : s + 256, None]).any(axis=1)
    return out


class HemisphereTest:
    """Exact test: does any point of ``geo`` lie above a receiver's plane ``n·(q − p) = tol``?

    Built once per bake over the triangle vertices, queried per block of receivers (``empty``).
    Receivers that see one of the geometry's 64 extreme points above their plane are settled first
    (one matrix product). For the rest, points are Morton-sorted into an implicit binary tree of
    AABBs (built with the test, while the ray backend is built): the top level (≤ 64 boxes) is a
    matrix product, below it only undecided (receiver, box) pairs descend. A pair is dropped when the box
    lies wholly below the plane; a receiver is settled as soon as one real point (a box's first
    point, or a leaf's points) lies above it.
    """

    LEAF_BITS = 3

    def __init__(self, geo, poll):
        self.poll = poll
        # The geometry's extreme points along 64 spread directions are real points, so a receiver
        # that sees one of them above its plane is settled at once.
        spread = fibonacci_sphere(64)
        best_val = np.full(spread.shape[0], -np.inf)
        best_idx = np.zeros(spread.shape[0], dtype=np.int64)
        for s in range(0, geo.shape[0], 1 << 16):
            poll()
            proj = spread @ geo[s : s + (1 << 16)].T  # (64, chunk)
            arg = proj.argmax(axis=1)
            val = proj[np.arange(spread.shape[0]), arg]
            better = val > best_val
            best_val[better], best_idx[better] = val[better], arg[better] + s
        self.reps = geo[np.unique(best_idx)]
        poll()
        # The tree: nearly every scene has receivers it must settle (the top of an object).
        lo, hi = geo.min(axis=0), geo.max(axis=0)
        span = np.where(hi > lo, hi - lo, 1.0)
        cell = np.minimum(((geo - lo) / span * 1023.0).astype(np.uint64), np.uint64(1023))
        code = np.zeros(geo.shape[0], dtype=np.uint64)
        for axis in range(3):  # interleave 10 bits per axis (Morton order)
            x = cell[:, axis]
            for shift, mask in ((16, 0x030000FF), (8, 0x0300F00F), (4, 0x030C30C3), (2, 0x09249249)):
                x = (x | (x << np.uint64(shift))) & np.uint64(mask)
            code |= x << np.uint64(axis)
            poll()
        g = self.points = geo[np.argsort(code)]
        count = self.count = g.shape[0]
        leaf = self.LEAF_BITS
        self.top_bits = max(leaf, int(math.ceil(math.log2(max(count, 1)))) - 6)  # ≤ 64 top boxes
        levels = {}
        for k in range(leaf, self.top_bits + 1):
            poll()
            starts = np.arange(0, count, 1 << k)
            lo_k, hi_k = np.minimum.reduceat(g, starts, axis=0), np.maximum.reduceat(g, starts, axis=0)
            levels[k] = (0.5 * (lo_k + hi_k), 0.5 * (hi_k - lo_k), g[starts])
        self.levels = levels

    def empty(self, p, n, tol) -> np.ndarray:
        """(R,) bool: True where no point lies above the receiver's plane (receivers ``p``, unit ``n``)."""
        base = np.einsum("ij,ij->i", n, p) + tol
        has = (n @ self.reps.T > base[:, None]).any(axis=1)
        rest = np.flatnonzero(~has)
        if rest.size == 0:
            return ~has
        g, count, leaf, top_bits, levels = self.points, self.count, self.LEAF_BITS, self.top_bits, self.levels
        centre_t, half_t, _ = levels[top_bits]
        ub = n[rest] @ centre_t.T + np.abs(n[rest]) @ half_t.T  # (R', top) bounds of n·q per box
        pr, node = np.nonzero(ub > base[rest, None])
        pr = rest[pr]
        for k in range(top_bits, leaf - 1, -1):
            if pr.size == 0:
                break
            self.poll()
            if k < top_bits:
                centre_k, half_k, first_k = levels[k]
                nv = n[pr]
                above = np.einsum("ij,ij->i", nv, first_k[node]) > base[pr]
                has[pr[above]] = True
                ub = np.einsum("ij,ij->i", nv, centre_k[node]) + np.einsum("ij,ij->i", np.abs(nv), half_k[node])
                keep = (ub > base[pr]) & ~has[pr]
                pr, node = pr[keep], node[keep]
            if k == leaf:
                idx = (node[:, None] << k) + np.arange(1 << k)[None, :]
                valid = idx < count
                pts = g[np.minimum(idx, count - 1)]
                above = (np.einsum("ijk,ik->ij", pts, n[pr]) > base[pr][:, None]) & valid
                has[pr[above.any(axis=1)]] = True
            else:
                child = np.concatenate([node << 1, (node << 1) + 1])
                cpr = np.concatenate([pr, pr])
                ok = ((child << (k - 1)) < count) & ~has[cpr]
                pr, node = cpr[ok], child[ok]
        return ~has
