"""Near-light bounces: direct-to-indirect transfer (Hašan, Pellacini, Bala 2006), pure numpy.

Conventions (those of Cycles' DIFFUSE bake with the colour pass off, and of PRT's ``Σ L_i T_i``):
``E(p) = (1/π) ∫ L_in(p, ω) max(0, n·ω) dω`` is the outgoing radiance of a *white* diffuse
surface at ``p`` (irradiance / π); a surface of albedo ``ρ`` leaves ``L_out = ρ E``. The light
arriving at ``p`` from a surface point ``h`` is ``L_out(h) = ρ(h) (E_d(h) + B(h))`` with ``E_d`` the
direct and ``B`` the indirect part, so with the bake's cosine-weighted rays (density ``cos θ/π``,
so every ray weighs ``1/S``)::

    B(p) = (1/π) ∫ ρ(h) (E_d + B)(h(p, ω)) max(0, n·ω) dω
         ≈ Σ_j (1/S) ρ(tri_j) Σ_{q ∈ tri_j} β_q(j) (E_d + B)(q)          front-face hits only
         =: (F (E_d + B))(p),   F_pq = (1/S) Σ_{j: q ∈ tri_j} ρ(tri_j) β_q(j)

(``β`` the hit's barycentrics; a back-face hit blocks but reflects nothing, as in the bake.) So
``B = F E + F(F E) + …`` (the Neumann series, ``bounces`` terms), and the shaded total is
``ρ(p)·(E_d(p) + B(p))``: ``F`` holds the *hit's* albedo, the receiver's is applied at shading,
like the transfer's. ``E_d`` is the clamped direct sum ``max(0, Σ_i L_i T_i)`` at every vertex,
from its own distance-aware transfer (``core.shells``), so a light near a wall lights that wall
correctly and the wall bounces what it receives.

Two forms of ``F``:

* :class:`BounceOperator` — exact, CSR (``indptr``, ``indices``, ``data``), duplicates merged;
  applied with one gather and ``np.add.reduceat`` (no scipy).
* :class:`ClusteredBounce` — the sources merged into spatial clusters (voxels of a given size,
  split by the normal's dominant axis), every bounce after the first at cluster resolution, and the
  whole series folded into one dense (N, C) float32 matrix ``Q = G Σ_{j<b} H^j``: at run time
  ``B = Q · (A E)``, one ``bincount`` per channel and one matrix product, however many bounces.
  ``A`` averages a cluster's vertices weighted by how much light they send (column sums of
  ``F``), so a light that is uniform over a cluster is exact.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BounceOperator", "ClusteredBounce", "build_operator", "operator_from_hits", "bounce_light",
           "cluster_ids", "cluster_for_budget",
           "InterpolatedBounce"]


class BounceOperator:
    """Sparse ``F`` (N receivers × V source vertices) in CSR form.

    ``receivers`` (N,) vertex index of each row; ``indptr`` (N+1,) int64, ``indices`` (nnz,)
    int32 source vertices, ``data`` (nnz,) or (nnz, 3) float32 (coloured albedo).
    """

    def __init__(self, receivers, indptr, indices, data, n_vertices: int):
        self.receivers = np.asarray(receivers, dtype=np.int64)
        self.indptr = np.asarray(indptr, dtype=np.int64)
        self.indices = np.asarray(indices, dtype=np.int32)
        self.data = np.asarray(data, dtype=np.float32)
        self.n_vertices = int(n_vertices)
        counts = np.diff(self.indptr)
        self._rows_nz = np.flatnonzero(counts > 0)
        self._starts = self.indptr[:-1][self._rows_nz]

    @property
    def nbytes(self) -> int:
        return int(self.indptr.nbytes + self.indices.nbytes + self.data.nbytes + self.receivers.nbytes)

    def apply(self, values) -> np.ndarray:
        """``F x`` for per-vertex values (V, c) → (N, c) float64 (c = 3 for RGB)."""
        x = np.asarray(values, dtype=np.float32)
        if x.ndim == 1:
            x = x[:, None]
        d = self.data if self.data.ndim == 2 else self.data[:, None]
        out = np.zeros((self.receivers.size, x.shape[1]))
        if self._starts.size:
            prod = x[self.indices] * d
            out[self._rows_nz] = np.add.reduceat(prod, self._starts, axis=0)
        return out


def build_operator(receivers, recv_rows, prim, u, v, weight, triangles, albedo, n_vertices: int) -> BounceOperator:
    """``F`` from first-pass front-face hits.

    ``receivers`` (N,) vertex ids of the rows; per hit: ``recv_rows`` (H,) row in ``receivers``,
    ``prim`` (H,) hit triangle, ``u``, ``v`` (H,) barycentrics (weights of the triangle's 2nd and
    3rd vertex), ``weight`` (H,) or scalar, the estimator's weight of the ray (``1/S`` for the
    bake's cosine-weighted rays); ``triangles`` (T, 3); ``albedo`` (T,) grey or (T, 3) RGB per
    triangle. Entries to the same (receiver, source vertex) are summed.
    """
    tris = np.asarray(triangles, dtype=np.int64)
    rows = np.asarray(recv_rows, dtype=np.int64)
    prim = np.asarray(prim, dtype=np.int64)
    uu = np.asarray(u, dtype=np.float64)
    vv = np.asarray(v, dtype=np.float64)
    w = np.broadcast_to(np.asarray(weight, dtype=np.float64), rows.shape)
    rho = np.asarray(albedo, dtype=np.float64)
    colour = rho.ndim == 2 and not np.all((rho[:, 0] == rho[:, 1]) & (rho[:, 1] == rho[:, 2]))
    if rho.ndim == 2 and not colour:
        rho = rho[:, 0]
    bary = np.stack([np.maximum(0.0, 1.0 - uu - vv), uu, vv], axis=1)  # (H, 3)
    src = tris[prim].ravel()
    row3 = np.repeat(rows, 3)
    coef = (bary * w[:, None]).ravel()
    if colour:
        coef = coef[:, None] * np.repeat(rho[prim], 3, axis=0)
    else:
        coef = coef * np.repeat(rho[prim], 3)
    keep = (coef != 0.0) if coef.ndim == 1 else np.any(coef != 0.0, axis=1)
    src, row3, coef = src[keep], row3[keep], coef[keep]
    key = row3 * np.int64(n_vertices) + src
    uniq, inv = np.unique(key, return_inverse=True)
    if coef.ndim == 1:
        data = np.bincount(inv, weights=coef, minlength=uniq.size)
    else:
        data = np.stack([np.bincount(inv, weights=coef[:, c], minlength=uniq.size) for c in range(3)], axis=1)
    urow = uniq // n_vertices
    indptr = np.zeros(len(receivers) + 1, dtype=np.int64)
    np.cumsum(np.bincount(urow, minlength=len(receivers)), out=indptr[1:])
    return BounceOperator(receivers, indptr, (uniq % n_vertices).astype(np.int32), data, n_vertices)


def operator_from_hits(records, receivers, samples: int, triangles, albedo, n_vertices: int) -> BounceOperator:
    """``F`` from :func:`.shells.trace_hits` records (front-face hits, weight ``1/S``)."""
    rows, prim, u, v = [], [], [], []
    for rec in records:
        r, s = np.nonzero(rec["front"])
        rows.append(rec["rows"][r])
        prim.append(rec["prim"][r, s])
        u.append(rec["u"][r, s])
        v.append(rec["v"][r, s])
    cat = np.concatenate
    return build_operator(receivers, cat(rows), cat(prim), cat(u), cat(v), 1.0 / samples, triangles, albedo, n_vertices)


def _scatter(op, rows_values) -> np.ndarray:
    full = np.zeros((op.n_vertices, rows_values.shape[1]))
    full[op.receivers] = rows_values
    return full


def bounce_light(F, direct, bounces: int) -> np.ndarray:
    """Indirect light ``B = F E + F(F E) + …`` (``bounces`` terms) at ``F``'s receivers → (N, c).

    ``direct`` (V, c) (or (V,)) is ``E_d`` at every vertex (clamped ≥ 0), in the convention above;
    the receivers' total is ``E_d + B`` and the shaded radiance ``ρ (E_d + B)``. Bounce ``b ≥ 2``
    needs ``B`` at the source vertices: sources that are not receivers of ``F`` bounce only
    direct light. A :class:`ClusteredBounce` applies its precomputed series instead (its own
    bounce count).
    """
    e = np.asarray(direct, dtype=np.float64)
    if e.ndim == 1:
        e = e[:, None]
    if isinstance(F, (ClusteredBounce, InterpolatedBounce)):
        return F.apply(e)
    total = np.zeros((F.receivers.size, e.shape[1]))
    prev = e
    for _ in range(int(bounces)):
        b = F.apply(prev)
        total += b
        prev = _scatter(F, b)
    return total


def cluster_ids(positions, normals, cell: float) -> np.ndarray:
    """(V,) cluster id: voxel of side ``cell`` × the normal's dominant signed axis (6 classes)."""
    p = np.asarray(positions, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    axis = np.argmax(np.abs(n), axis=1)
    sign = n[np.arange(n.shape[0]), axis] > 0
    cls = axis * 2 + sign
    g = np.floor((p - p.min(axis=0)) / float(cell)).astype(np.int64)
    key = ((g[:, 0] * 100003 + g[:, 1]) * 100003 + g[:, 2]) * 6 + cls
    _, ids = np.unique(key, return_inverse=True)
    return ids.astype(np.int64)


def cluster_for_budget(positions, normals, receivers: int, max_entries: float = 4e6):
    """``(ids, cell)``: :func:`cluster_ids` with the smallest cell (doubling from 1/256 of the
    bounding-box diagonal) whose ``receivers × clusters`` dense matrix holds at most
    ``max_entries`` float32 (4e6 = 16 MB: measured ~2 ms per RGB apply here)."""
    p = np.asarray(positions, dtype=np.float64)
    cell = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0))) / 256.0 or 1.0
    while True:
        ids = cluster_ids(p, normals, cell)
        if receivers * (int(ids.max()) + 1) <= max_entries:
            return ids, cell
        cell *= 2.0


class ClusteredBounce:
    """``B ≈ Q (A E)``: sources merged into clusters, the bounce series folded into ``Q``.

    ``G`` (N, C) = ``F``'s columns summed per cluster (exact for the first bounce where ``E`` is
    uniform over each cluster); ``A`` (C, V) averages a cluster's vertices weighted by their column
    sums of ``F`` (how much light each sends); ``H = A_R G`` (C, C) is the cluster-to-cluster
    bounce, ``A_R`` the average over the receivers' rows. ``Q = G Σ_{j<bounces} H^j`` (N, C)
    float32. Needs ``F.receivers`` to hold every source vertex for bounces ≥ 2.

    ``per_cluster`` (optional): the cluster averages read the direct light at only that many
    vertices per cluster (those that send the most light, their weights renormalised), so the
    handler evaluates ``E`` at ``source_vertices`` (M ≤ per_cluster × C) instead of every vertex.
    """

    def __init__(self, F: BounceOperator, clusters, bounces: int, per_cluster: int | None = None):
        clusters = np.asarray(clusters, dtype=np.int64)
        c_count = int(clusters.max()) + 1
        self.clusters = clusters
        n = F.receivers.size
        if F.data.ndim == 2:
            raise NotImplementedError("ClusteredBounce handles grey albedo; use one operator per channel")
        grey = F.data
        rows = np.repeat(np.arange(n), np.diff(F.indptr))
        g = np.zeros((n, c_count))
        np.add.at(g, (rows, clusters[F.indices]), grey)
        send = np.bincount(F.indices, weights=grey, minlength=F.n_vertices)  # Σ_p F_pq
        csum = np.bincount(clusters, weights=send, minlength=c_count)
        count = np.bincount(clusters, minlength=c_count).astype(np.float64)
        # weight of vertex q in its cluster's average: its share of what the cluster sends
        # (uniform where the cluster sends nothing)
        alpha = np.where(csum[clusters] > 0, send / np.where(csum[clusters] > 0, csum[clusters], 1.0),
                         1.0 / count[clusters])
        self.alpha = alpha
        if per_cluster is None:
            src = np.arange(F.n_vertices)
        else:
            order = np.lexsort((-alpha, clusters))  # by cluster, most-sending first
            first = np.searchsorted(clusters[order], np.arange(c_count))
            rank = np.arange(order.size) - first[clusters[order]]
            src = np.sort(order[rank < int(per_cluster)])
        w_src = alpha[src]
        norm = np.bincount(clusters[src], weights=w_src, minlength=c_count)
        self.source_vertices = src
        self.src_clusters = clusters[src]
        self.src_alpha = w_src / np.where(norm > 0, norm, 1.0)[self.src_clusters]
        # H = A_R G with A_R the same weighted average over receiver rows
        rcl = clusters[F.receivers]
        h = np.zeros((c_count, c_count))
        np.add.at(h, rcl, alpha[F.receivers][:, None] * g)
        series = np.eye(c_count)
        term = np.eye(c_count)
        for _ in range(int(bounces) - 1):
            term = term @ h
            series += term
        self.Q = (g @ series).astype(np.float32)
        self.c_count = c_count
        self.bounces = int(bounces)
        self.receivers = F.receivers

    @property
    def nbytes(self) -> int:
        return int(self.Q.nbytes + self.source_vertices.nbytes + self.src_clusters.nbytes + self.src_alpha.nbytes)

    def apply_sources(self, direct_at_sources) -> np.ndarray:
        """``B`` (N, c) from the direct light (M, c) at ``source_vertices``: one bincount per channel
        and one (N, C) × (C, c) product, for all the bounces."""
        e = np.asarray(direct_at_sources, dtype=np.float64)
        if e.ndim == 1:
            e = e[:, None]
        a = np.empty((self.c_count, e.shape[1]), dtype=np.float32)
        for c in range(e.shape[1]):
            a[:, c] = np.bincount(self.src_clusters, weights=self.src_alpha * e[:, c], minlength=self.c_count)
        return (self.Q @ a).astype(np.float64)

    def apply(self, direct) -> np.ndarray:
        """``B`` (N, c) from the direct light (V, c) at every vertex."""
        e = np.asarray(direct, dtype=np.float64)
        return self.apply_sources(e[self.source_vertices])


class InterpolatedBounce:
    """:class:`ClusteredBounce` evaluated at cluster level and interpolated to the receivers.

    ``B_c = (R Q) a`` (C, c) with ``R`` the plain average over each cluster's receivers, then per
    receiver an inverse-square-distance blend of the ``k`` nearest cluster centroids of the same
    normal class (``w ∝ 1/(|p − c|² + (cell/2)²)``): a (C, C) product and an (N, k) gather per
    light change, whatever N. Indirect light is smooth; the interpolation adds its error (stated
    in docs/local_lights.md).
    """

    def __init__(self, clustered: ClusteredBounce, positions, normals, cell: float, k: int = 4):
        p = np.asarray(positions, dtype=np.float64)[clustered.receivers]
        n = np.asarray(normals, dtype=np.float64)[clustered.receivers]
        cl = clustered.clusters[clustered.receivers]
        c_count = clustered.c_count
        count = np.bincount(cl, minlength=c_count).astype(np.float64)
        inv = 1.0 / np.where(count > 0, count, 1.0)
        qc = np.zeros((c_count, c_count))
        np.add.at(qc, cl, clustered.Q.astype(np.float64))
        self.Qc = (qc * inv[:, None]).astype(np.float32)
        centre = np.stack([np.bincount(cl, weights=p[:, j], minlength=c_count) for j in range(3)], axis=1)
        centre *= inv[:, None]
        axis = np.argmax(np.abs(n), axis=1)
        cls = axis * 2 + (n[np.arange(n.shape[0]), axis] > 0)
        ccls = np.full(c_count, -1)
        ccls[cl] = cls
        k = int(min(k, c_count))
        idx = np.empty((p.shape[0], k), dtype=np.int32)
        wts = np.empty((p.shape[0], k), dtype=np.float32)
        h2 = (0.5 * float(cell)) ** 2
        for a in range(0, p.shape[0], 4096):
            d2 = ((p[a:a + 4096, None, :] - centre[None, :, :]) ** 2).sum(axis=2)
            d2 = np.where(ccls[None, :] == cls[a:a + 4096, None], d2, np.inf)
            part = np.argpartition(d2, k - 1, axis=1)[:, :k]
            dd = np.take_along_axis(d2, part, axis=1)
            w = np.where(np.isfinite(dd), 1.0 / (dd + h2), 0.0)
            own = np.argmin(d2, axis=1)
            w_sum = w.sum(axis=1, keepdims=True)
            bad = w_sum[:, 0] <= 0
            part[bad, 0], w[bad, 0], w_sum[bad] = own[bad], 1.0, 1.0
            idx[a:a + 4096], wts[a:a + 4096] = part, w / w_sum
        self.idx, self.wts = idx, wts
        self.inner = clustered
        self.receivers = clustered.receivers
        self.source_vertices = clustered.source_vertices

    @property
    def nbytes(self) -> int:
        return int(self.Qc.nbytes + self.idx.nbytes + self.wts.nbytes + self.source_vertices.nbytes
                   + self.inner.src_clusters.nbytes + self.inner.src_alpha.nbytes)

    def apply_sources(self, direct_at_sources) -> np.ndarray:
        e = np.asarray(direct_at_sources, dtype=np.float64)
        if e.ndim == 1:
            e = e[:, None]
        inner = self.inner
        a = np.empty((inner.c_count, e.shape[1]), dtype=np.float32)
        for c in range(e.shape[1]):
            a[:, c] = np.bincount(inner.src_clusters, weights=inner.src_alpha * e[:, c], minlength=inner.c_count)
        bc = self.Qc @ a  # (C, c)
        return np.einsum("nk,nkc->nc", self.wts, bc[self.idx]).astype(np.float64)

    def apply(self, direct) -> np.ndarray:
        return self.apply_sources(np.asarray(direct, dtype=np.float64)[self.source_vertices])
