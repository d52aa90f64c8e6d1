"""The skip rule's exact hemisphere test: which receivers have no geometry above their plane.

A receiver none of whose triangle vertices lies above the plane ``n·(q − p) = tol`` (``tol`` =
half the ray offset) cannot be hit by any of its rays, so the bake gives it the exact unshadowed
transfer and casts none (docs/bake.md, "Skip rule"). ``HemisphereTest`` answers that question
for blocks of receivers; ``empty_brute`` is the same answer by brute force, for the tests.

Most of the tree search's work is near the receiver, where boxes of points straddle its plane;
on a convex object that is every box down to the leaves. ``convex_parts`` therefore certifies the
closed convex parts of the mesh: a receiver that is a vertex of one, its normal in that vertex's
normal cone, has the whole part below its plane, and only the rest of the geometry is searched.
"""

from __future__ import annotations

import math

import numpy as np

from .blas import GEMM_ELEMENTS
from .geometry import boundary_vertices
from .sampling import fibonacci_sphere

__all__ = ["HemisphereTest", "convex_parts", "empty_brute"]


def empty_brute(points, p, n, tol) -> np.ndarray:
    """(R,) bool: True where no row of ``points`` (Q, 3) has ``n·q > n·p + tol`` (receivers ``p``,
    unit normals ``n``, both (R, 3)). O(R·Q): the reference the tests hold ``HemisphereTest`` to."""
    points, p, n = (np.asarray(a, dtype=np.float64) for a in (points, p, n))
    base = np.einsum("ij,ij->i", n, p) + tol
    out = np.ones(p.shape[0], dtype=bool)
    for s in range(0, p.shape[0], 256):
        out[s : s + 256] = ~(n[s : s + 256] @ points.T > base[s : s + 256, None]).any(axis=1)
    return out


#: Relative margin of the vertex tests: a neighbour counts as below a plane when it is lower by
#: more than this times its distance (round-off is about 1e-15 of it); tangent normals and flat
#: vertices fall back to the tree.
GUARD = 1e-12
#: Largest sine of a fold the wrong way that still counts as flat (a quad's diagonal).
FLAT = 1e-10
#: Receivers × points up to which the undecided receivers of a block are compared with every
#: point (one matrix product, a few milliseconds at most) rather than through the tree, which a
#: small scene then never builds.
BRUTE_WORK = 1 << 21
#: Geometry of more points builds its tree with the test (while the ray backend is built).
EAGER_TREE_POINTS = 1 << 14
#: The convex parts are found once the tree search has visited this many (receiver, box) pairs
#: per triangle (finding them costs about as much as that many pairs): a scene whose search is
#: cheap never pays for them, one whose convex parts make it slow pays about twice the least.
PAIRS_PER_TRIANGLE = 4


def _components(tris, count):
    """Connected components of the triangles over shared vertices → (count,) root per vertex
    (hooking and pointer jumping, O(T) per round, about log(T) rounds)."""
    root = np.arange(count, dtype=tris.dtype)
    a, b = np.concatenate([tris[:, 0], tris[:, 1]]), np.concatenate([tris[:, 1], tris[:, 2]])
    while True:
        ra, rb = root[a], root[b]
        if np.array_equal(ra, rb):
            return root
        np.minimum.at(root, np.maximum(ra, rb), np.minimum(ra, rb))
        while True:
            nxt = root[root]
            if np.array_equal(nxt, root):
                break
            root = nxt


def _pair(w, w_count):
    """Directed edges of triangles ``w`` and their reverses: ``(v, x, y, lone, rev)``, edge
    ``3t + j`` running ``v → x`` in triangle t with ``y`` its third vertex; ``rev`` the edge
    running ``x → v`` (itself when there is none, or more than one), ``lone`` those edges."""
    v = w.ravel()
    x = np.roll(w, -1, axis=1).ravel()
    y = np.roll(w, -2, axis=1).ravel()
    edges = np.arange(v.size)
    ukey = np.minimum(v, x) * w_count + np.maximum(v, x)
    order = np.argsort(ukey, kind="stable")
    sk = ukey[order]
    starts = np.concatenate([[0], np.flatnonzero(sk[1:] != sk[:-1]) + 1])
    sizes = np.diff(np.concatenate([starts, [v.size]]))
    pairs = starts[sizes == 2]
    e1, e2 = order[pairs], order[pairs + 1]
    opposite = v[e1] == x[e2]
    rev = edges.copy()
    rev[e1[opposite]], rev[e2[opposite]] = e2[opposite], e1[opposite]
    return v, x, y, np.flatnonzero(rev == edges), rev


def convex_parts(points, triangles, poll=lambda: None):
    """Closed convex parts of a triangle mesh → ``(part, links, slack)``: ``part`` (V,) the part
    of each vertex (its component's root) or -1.

    A connected part (vertices of equal coordinates welded, zero-length triangles left out) is
    certified when it is a closed oriented 2-manifold — every directed edge once, its reverse
    once, and every vertex's ring of triangles one cycle — that is locally convex: every edge
    folds the same way by more than ``GUARD`` (the far vertex of the neighbouring triangle
    strictly below the triangle's plane), and every vertex's neighbours lie strictly below the
    plane of its summed triangle normals and wind once around it. A closed, connected, locally
    convex surface bounds a convex body (van Heijenoort, "On locally convex manifolds", Comm.
    Pure Appl. Math. 5, 1952), whose tangent cone at a vertex is spanned by its edges. Folds the
    wrong way by a sine below ``FLAT`` count as flat; ``slack`` (per part) bounds how far they
    can lift a point above a tangent plane: their sines summed, times the part's diagonal.

    ``links = (welded (V,), starts, neighbours)``: ``welded[i]`` the vertex that stands for
    vertex ``i`` (the first of equal coordinates on a seam, else ``i``), and the neighbours of
    such a vertex ``w`` are ``neighbours[starts[w]:starts[w + 1]]``.
    """
    points = np.asarray(points, dtype=np.float64)
    v_count = points.shape[0]
    part = np.full(v_count, -1, dtype=np.int64)
    tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    empty_links = (np.arange(v_count), np.zeros(v_count + 1, dtype=np.int64), np.zeros(0, dtype=np.int64))
    if tris.shape[0] < 4:
        return part, empty_links, np.zeros(v_count)
    # Vertices of equal coordinates are one where the mesh is open (split normals leave seams):
    # elsewhere a vertex's triangles close around it already. Not welding is never wrong, only a
    # missed part: parts are certified one by one, and the tree searches all the others.
    welded = np.arange(v_count)
    seam = np.flatnonzero(boundary_vertices(tris, v_count, poll))
    if seam.size:
        rows = np.ascontiguousarray(points[seam]).view(np.dtype((np.void, 24))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        welded[seam] = seam[first][inverse.ravel()]
    w = welded[tris]
    w = w[(w[:, 0] != w[:, 1]) & (w[:, 1] != w[:, 2]) & (w[:, 2] != w[:, 0])]
    poll()
    # A cheap first cut, in pieces: a vertex whose triangles are all coplanar (the summed normal
    # as long as the normals' lengths summed: a floor's, a flat face's) is not strictly convex.
    summed = np.zeros((v_count, 3))
    lengths = np.zeros(v_count)
    step = 1 << 20
    for s in range(0, w.shape[0], step):
        poll()
        tt = w[s : s + step]
        cr = np.cross(points[tt[:, 1]] - points[tt[:, 0]], points[tt[:, 2]] - points[tt[:, 0]])
        corners = tt.ravel()
        for k in range(3):
            summed[:, k] += np.bincount(corners, np.repeat(cr[:, k], 3), minlength=v_count)
        lengths += np.bincount(corners, np.repeat(np.sqrt(np.einsum("ij,ij->i", cr, cr)), 3), minlength=v_count)
    flat = ~(np.sqrt(np.einsum("ij,ij->i", summed, summed)) < (1.0 - 1e-9) * lengths)
    w = w[~flat[w].any(axis=1)]
    if w.shape[0] < 4:
        return part, empty_links, np.zeros(v_count)
    w_count = v_count
    root = _components(w, w_count)
    tri_root = root[w[:, 0]]
    bad = np.zeros(w_count, dtype=bool)  # per component root: not certified

    # Directed edges e = 3t + j: v = w[t, j] → x = w[t, j+1], and y = w[t, j+2] the third
    # vertex; around v the triangle's link edge runs x → y. Each must meet its reverse exactly
    # once (a closed, oriented, edge-manifold part); the parts that do not are left out first.
    poll()
    lone = _pair(w, w_count)[3]
    bad[tri_root[lone // 3]] = True
    keep = ~bad[tri_root]
    if not keep.any():
        return part, empty_links, np.zeros(v_count)
    w, tri_root = w[keep], tri_root[keep]
    v, x, y, _, rev = _pair(w, w_count)
    edges = np.arange(v.size)
    tri_of = edges // 3
    poll()

    # Edge folds: across the edge v → x, the other triangle's far vertex d lies below this one's
    # plane (above, for an inward-oriented part: the sign of its volume says which). ``bend`` is
    # the sine of the fold's angle; a quad's diagonal is flat up to round-off (1e-14 measured on
    # UV spheres), so a fold up to FLAT the wrong way counts, and its part's ``slack`` bounds what
    # those folds can lift a point above a tangent plane.
    q = points
    a, b, c = q[v], q[x], q[y]
    d = q[y[rev]]  # the third vertex of the reverse edge's triangle
    eb, ec = b - a, c - a
    cross = np.cross(eb, ec)
    volume = np.bincount(tri_root, np.einsum("ij,ij->i", q[w[:, 0]], cross[0::3]), minlength=w_count)
    outward = np.where(volume < 0.0, -1.0, 1.0)  # per component root
    len_b = np.sqrt(np.einsum("ij,ij->i", eb, eb))
    side = np.linalg.norm(np.cross(eb, d - a), axis=1)  # |b − a| · distance of d from the edge
    scale = np.sqrt(np.einsum("ij,ij->i", cross, cross)) * side / np.where(len_b > 0.0, len_b, 1.0)
    fold = outward[tri_root[tri_of]] * np.einsum("ij,ij->i", d - a, cross)
    bend = fold / np.where(scale > 0.0, scale, 1.0)
    bad[tri_root[tri_of[(scale == 0.0) | ~(bend < FLAT)]]] = True
    poll()
    slack = np.bincount(tri_root[tri_of], np.maximum(bend, 0.0), minlength=w_count)
    inside = np.unique(w)
    lo, hi = np.zeros((w_count, 3)), np.zeros((w_count, 3))
    lo[root[inside]], hi[root[inside]] = q[inside], q[inside]
    np.minimum.at(lo, root[inside], q[inside])
    np.maximum.at(hi, root[inside], q[inside])
    slack *= np.linalg.norm(hi - lo, axis=1)
    outward = outward[root]  # per welded vertex

    # Rings: one cycle per vertex (pointer jumping the map from a triangle to the next one
    # around v, across the edge y → v), neighbours strictly below the plane of the summed
    # triangle normals, winding once around it.
    poll()
    degree = np.bincount(v, minlength=w_count)
    nxt = rev[3 * tri_of + (edges + 2) % 3]
    low = edges
    for _ in range(int(math.ceil(math.log2(max(2, int(degree.max()))))) + 1):
        low = np.minimum(low, low[nxt])
        nxt = nxt[nxt]
    cycles = np.bincount(v[low == edges], minlength=w_count)
    bad[root[(cycles != 1) & (degree > 0)]] = True
    axis = np.stack([np.bincount(v, cross[:, k], minlength=w_count) for k in range(3)], axis=1)
    axis *= outward[:, None]
    length = np.sqrt(np.einsum("ij,ij->i", axis, axis))
    unit = axis / np.where(length > 0.0, length, 1.0)[:, None]
    bad[root[(length == 0.0) & (degree > 0)]] = True
    uv = unit[v]
    hb, hc = np.einsum("ij,ij->i", eb, uv), np.einsum("ij,ij->i", ec, uv)
    bad[root[v[~(hb < -GUARD * len_b)]]] = True
    pb, pc = eb - hb[:, None] * uv, ec - hc[:, None] * uv
    turn = np.arctan2(np.einsum("ij,ij->i", np.cross(pb, pc), uv), np.einsum("ij,ij->i", pb, pc))
    winding = np.bincount(v, turn, minlength=w_count)
    bad[root[(np.abs(np.abs(winding) - 2.0 * math.pi) > math.pi) & (degree > 0)]] = True

    ok = ~bad[root]
    label = np.where(ok & (degree > 0), root, -1)
    part[:] = label[welded]
    by_v = np.argsort(v, kind="stable")
    starts = np.concatenate([[0], np.cumsum(degree)])
    return part, (welded, starts, x[by_v]), slack


#: The 64 spread directions of the extreme points (``HemisphereTest``).
SPREAD = fibonacci_sphere(64)
_SPREAD_ROWS = np.arange(SPREAD.shape[0])
#: Points per chunk of the extreme-point search: a (64, 3) × (3, chunk) product within
#: ``blas.GEMM_ELEMENTS``, so OpenBLAS keeps it on the calling thread.
EXTREME_CHUNK = GEMM_ELEMENTS // (3 * 64)


def _any_row(mask: np.ndarray) -> np.ndarray:
    """``mask.any(axis=1)`` of a C-contiguous (R, 8k) bool array, 8 columns per uint64 compare."""
    words = mask.view(np.uint64)
    out = words[:, 0] != 0
    for k in range(1, words.shape[1]):
        out |= words[:, k] != 0
    return out


class HemisphereTest:
    """Exact test: does any triangle vertex lie above a receiver's plane ``n·(q − p) = tol``?

    Built once per bake, queried per block of receivers (``empty``). Receivers that see one of
    the geometry's 64 extreme points above their plane are settled first (one matrix product).
    Receivers that are vertices of a certified convex part (``convex_parts``) with their normal
    in the vertex's normal cone (every neighbour strictly below the plane through the vertex)
    have that whole part below their plane, which lies ``tol > 0`` higher (the parts are found
    once the search has done ``PAIRS_PER_TRIANGLE`` per triangle without them). The rest are
    compared with every point when that is small work (``BRUTE_WORK``); otherwise points are
    sorted by part, then in Morton order, into an implicit binary tree of AABBs: the top
    level (≤ 64 boxes) is a matrix product, below it only undecided (receiver, box) pairs
    descend. A pair is dropped when the box lies wholly below the plane or holds only points of
    the receiver's own certified part; a receiver is settled as soon as one real point (a box's
    first point, or a leaf's points) lies above it.
    """

    LEAF_BITS = 3

    def __init__(self, points, triangles, poll):
        """``points`` (V, 3) float64 vertices (re-centred), ``triangles`` (T, 3) indices into them:
        the geometry is every vertex of a triangle."""
        self.poll = poll
        self.all_points = points
        in_tris = np.zeros(points.shape[0], dtype=bool)
        in_tris[np.asarray(triangles).ravel()] = True
        geo = points if in_tris.all() else points[in_tris]  # usually every vertex: no copy
        # The geometry's extreme points along 64 spread directions are real points, so a receiver
        # that sees one of them above its plane is settled at once. In chunks that keep OpenBLAS
        # on this thread: its woken workers cost a small scene's whole test (1–30 ms).
        best_val = np.full(SPREAD.shape[0], -np.inf)
        best_idx = np.zeros(SPREAD.shape[0], dtype=np.int64)
        step = EXTREME_CHUNK
        for s in range(0, geo.shape[0], step):
            if s:
                poll()
            proj = SPREAD @ geo[s : s + step].T  # (64, chunk)
            arg = proj.argmax(axis=1)
            val = proj[_SPREAD_ROWS, arg]
            if not s:  # the first chunk: nothing to compare with yet
                best_val, best_idx = val, arg
                continue
            better = val > best_val
            best_val[better], best_idx[better] = val[better], arg[better] + s
        reps = np.unique(best_idx)
        # Padded to 8 with repeats (which change no answer): a receiver's 8 booleans
        # are then one uint64, tested at once (``_any_row``).
        self.reps_t = np.ascontiguousarray(geo[np.resize(reps, 8 * -(-reps.size // 8))].T)
        self.geo, self.count, self.triangles = geo, geo.shape[0], triangles
        self.levels, self.with_parts, self.work = None, False, 0
        self.budget = PAIRS_PER_TRIANGLE * max(1, np.asarray(triangles).shape[0])
        if self.count > EAGER_TREE_POINTS:  # built now, while the ray backend is built
            self._build_tree(in_tris)

    def _build_tree(self, in_tris=None, with_parts=False):
        """The tree of boxes, over the convex parts when ``with_parts`` (see the class docstring)."""
        poll, points, triangles, geo = self.poll, self.all_points, self.triangles, self.geo
        if in_tris is None:
            in_tris = np.zeros(points.shape[0], dtype=bool)
            in_tris[np.asarray(triangles).ravel()] = True
        poll()
        if with_parts:
            self.part, self.links, self.slack = convex_parts(points, triangles, poll)
        else:
            self.part = np.full(points.shape[0], -1, dtype=np.int64)
        self.with_parts = with_parts
        poll()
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
        label = self.part[in_tris]
        self.convex = bool((label >= 0).any())
        by = np.lexsort((code, label)) if self.convex else np.argsort(code)
        g = self.points = geo[by]
        label = label[by]
        count = self.count = g.shape[0]
        leaf = self.LEAF_BITS
        self.top_bits = max(leaf, int(math.ceil(math.log2(max(count, 1)))) - 6)  # ≤ 64 top boxes
        levels, owner = {}, {}
        for k in range(leaf, self.top_bits + 1):
            poll()
            starts = np.arange(0, count, 1 << k)
            lo_k, hi_k = np.minimum.reduceat(g, starts, axis=0), np.maximum.reduceat(g, starts, axis=0)
            levels[k] = (0.5 * (lo_k + hi_k), 0.5 * (hi_k - lo_k), g[starts])
            if self.convex:  # the box's part when all its points are in one certified part, else -2
                l_lo, l_hi = np.minimum.reduceat(label, starts), np.maximum.reduceat(label, starts)
                owner[k] = np.where((l_lo == l_hi) & (l_lo >= 0), l_lo, -2)
        self.levels, self.owner = levels, owner

    def own_part(self, ids, n, tol) -> np.ndarray:
        """(R,) the certified convex part wholly below each receiver's plane, or -3: ``ids``
        vertex indices with unit normals ``n``, every neighbour strictly below the tangent plane,
        and the part's ``slack`` within a quarter of ``tol``."""
        out = np.full(ids.shape[0], -3, dtype=np.int64)
        part = self.part[ids]
        cand = np.flatnonzero((part >= 0) & (self.slack[np.maximum(part, 0)] <= 0.25 * tol))
        if cand.size == 0:
            return out
        welded, starts, nbr = self.links
        wv = welded[ids[cand]]
        deg = starts[wv + 1] - starts[wv]
        rows = np.repeat(np.arange(cand.size), deg)
        first = np.repeat(starts[wv] - np.cumsum(deg) + deg, deg) + np.arange(rows.size)
        pts = self.all_points
        e = pts[nbr[first]] - pts[ids[cand]][rows]
        dot = np.einsum("ij,ij->i", e, n[cand][rows])
        fine = dot < -GUARD * np.linalg.norm(e, axis=1)
        worst = np.ones(cand.size, dtype=bool)
        np.logical_and.at(worst, rows, fine)
        out[cand[worst]] = part[cand[worst]]
        return out

    def empty_at(self, ids, normals, tol) -> np.ndarray:
        """:meth:`empty` of the receivers that are the points ``ids`` of the test's own
        ``points``, with unit normals ``normals[ids]`` (consecutive ids are read as views)."""
        ids = np.asarray(ids)
        if ids.size > 1 and np.all(np.diff(ids) == 1):
            rows = slice(int(ids[0]), int(ids[-1]) + 1)
            return self.empty(self.all_points[rows], normals[rows], tol, ids)
        return self.empty(self.all_points[ids], normals[ids], tol, ids)

    def empty(self, p, n, tol, ids=None) -> np.ndarray:
        """(R,) bool: True where no point lies above the receiver's plane (receivers ``p``, unit
        ``n``; ``ids`` their vertex indices, which lets a convex part's own vertices skip it)."""
        base = np.einsum("ij,ij->i", n, p) + tol
        has = _any_row(n @ self.reps_t > base[:, None])
        rest = np.flatnonzero(~has)
        if rest.size == 0:
            return ~has
        if rest.size * self.count <= BRUTE_WORK:  # small enough to compare with every point
            has[rest] = (n[rest] @ self.geo.T > base[rest, None]).any(axis=1)
            return ~has
        if self.levels is None:
            self._build_tree()
        g, count, leaf, top_bits, levels = self.points, self.count, self.LEAF_BITS, self.top_bits, self.levels
        own = None
        if self.convex and ids is not None:
            own = np.full(p.shape[0], -3, dtype=np.int64)
            own[rest] = self.own_part(np.asarray(ids)[rest], n[rest], tol)
        centre_t, half_t, _ = levels[top_bits]
        ub = n[rest] @ centre_t.T + np.abs(n[rest]) @ half_t.T  # (R', top) bounds of n·q per box
        pr, node = np.nonzero(ub > base[rest, None])
        pr = rest[pr]
        if own is not None:
            keep = self.owner[top_bits][node] != own[pr]
            pr, node = pr[keep], node[keep]
        for k in range(top_bits, leaf - 1, -1):
            if pr.size == 0:
                break
            self.poll()
            self.work += pr.size
            if not self.with_parts and self.work > self.budget:
                # The search costs more than finding the convex parts would: find them (once)
                # and answer this block again over them.
                self._build_tree(with_parts=True)
                return self.empty(p, n, tol, ids)
            if k < top_bits:
                centre_k, half_k, first_k = levels[k]
                nv = n[pr]
                above = np.einsum("ij,ij->i", nv, first_k[node]) > base[pr]
                has[pr[above]] = True
                ub = np.einsum("ij,ij->i", nv, centre_k[node]) + np.einsum("ij,ij->i", np.abs(nv), half_k[node])
                keep = (ub > base[pr]) & ~has[pr]
                if own is not None:
                    keep &= self.owner[k][node] != own[pr]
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
