"""Texels as bake receivers: triangles rasterised in UV space (pure numpy, vectorised).

Texel ``(x, y)`` of a ``size × size`` image covers ``[x, x+1] × [y, y+1]`` in pixel units
(``uv · size``), its centre at ``(x + ½, y + ½)``; row ``y = 0`` is the bottom of the image, as in
Blender's ``Image.pixels`` and UV space. Rasterisation is **conservative**: a texel is covered
when its square overlaps a triangle (separating-axis test: the triangle's three edge normals and
the two axes). Each covered texel is claimed by exactly one triangle — the one nearest to its
centre in UV space (distance 0 when the centre lies inside), ties to the lowest triangle index —
and gets that triangle's barycentrics of

* its centre, exactly, when the centre lies inside (or on the edge of) the claiming triangle;
* otherwise the point of the triangle nearest to its centre (the texel *straddles* an edge),
  moved towards the centroid by ``INSET`` of the way, so that its ray origin lies strictly inside
  its own triangle and never inside a neighbouring wall.

Positions and normals are the barycentric blend of the triangle's corner values: smooth or flat
shading is whatever the corner normals say. Texels no triangle overlaps are not returned (never
baked). :func:`gutter_sources` fills gutters around the covered texels for filtering.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Texels", "rasterise", "interpolate", "gutter_sources", "uv_problems", "UVProblems", "INSET",
           "CANDIDATES_PER_BATCH", "triangle_areas", "size_for_density", "SMALLEST_DENSITY_SIZE", "SIZE_STEP"]

#: Fraction of the way from an edge texel's nearest triangle point to the centroid it is moved
#: (barycentric, so scale-free): keeps clamped ray origins strictly inside their triangle.
INSET = 1e-3
#: Candidate (texel, triangle) pairs examined per vectorised batch (bounds the temporaries:
#: about 200 bytes a pair).
CANDIDATES_PER_BATCH = 1 << 21
#: A size from a texel density is at least this and a multiple of ``SIZE_STEP`` (:func:`size_for_density`).
SMALLEST_DENSITY_SIZE, SIZE_STEP = 64, 4
#: Barycentric tolerance of "the centre lies inside" (float64 round-off on a shared edge).
_INSIDE_TOL = 1e-12


@dataclass
class Texels:
    """Covered texels of one rasterisation, sorted by ``index``.

    ``index`` (K,) int64 ``y · size + x``; ``triangle`` (K,) int64 the claiming triangle;
    ``bary`` (K, 3) float64 barycentrics in it (all ≥ 0, sum 1); ``centred`` (K,) bool: True when
    ``bary`` is the exact centre (the centre lies in the triangle), False for a clamped edge texel.
    """

    size: int
    index: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    centred: np.ndarray

    @property
    def xy(self) -> tuple[np.ndarray, np.ndarray]:
        return self.index % self.size, self.index // self.size

    def __len__(self) -> int:
        return int(self.index.size)


def _as_uv(uv) -> np.ndarray:
    arr = np.asarray(uv, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (3, 2):
        raise ValueError(f"uv must have shape (T, 3, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("uv must be finite")
    return arr


def _barycentric(p, a, b, c):
    """Barycentrics (..., 3) of 2-D points ``p`` in triangles ``a, b, c`` (zero-area → NaN)."""
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[..., 0] * v1[..., 1] - v1[..., 0] * v0[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        w1 = (v2[..., 0] * v1[..., 1] - v1[..., 0] * v2[..., 1]) / den
        w2 = (v0[..., 0] * v2[..., 1] - v2[..., 0] * v0[..., 1]) / den
    return np.stack([1.0 - w1 - w2, w1, w2], axis=-1)


def _closest_on_segment(p, a, b):
    ab = b - a
    denom = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(denom > 0, denom, 1.0), 0.0, 1.0)
    return t


def _nearest_bary(p, a, b, c, bary):
    """Barycentrics of the point of each triangle nearest to ``p`` (rows where ``bary`` is outside)."""
    best = np.full(p.shape[0], np.inf)
    out = np.empty_like(bary)
    for (i, j), (pa, pb) in (((0, 1), (a, b)), ((1, 2), (b, c)), ((2, 0), (c, a))):
        t = _closest_on_segment(p, pa, pb)
        q = pa + t[:, None] * (pb - pa)
        d = np.einsum("ij,ij->i", p - q, p - q)
        better = d < best
        best = np.where(better, d, best)
        w = np.zeros_like(bary)
        w[:, i], w[:, j] = 1.0 - t, t
        out[better] = w[better]
    return out, np.sqrt(best)


def _candidates(lo, hi):
    """(pair triangle, texel x, texel y) for every texel of each triangle's pixel bbox [lo, hi]."""
    w = hi[:, 0] - lo[:, 0] + 1
    h = hi[:, 1] - lo[:, 1] + 1
    n = np.maximum(w, 0) * np.maximum(h, 0)
    tri = np.repeat(np.arange(lo.shape[0]), n)
    start = np.cumsum(n) - n
    local = np.arange(int(n.sum())) - np.repeat(start, n)
    ww = np.repeat(w, n)
    return tri, lo[tri, 0] + local % ww, lo[tri, 1] + local // ww


def _bands(tris, lo, hi):
    """Each triangle's pixel bbox ``[lo, hi]`` cut into bands of whole rows of at most
    ``CANDIDATES_PER_BATCH`` texels (one band for a small triangle): (triangle, band lo, band hi)."""
    w = hi[:, 0] - lo[:, 0] + 1
    h = hi[:, 1] - lo[:, 1] + 1
    rows = np.maximum(1, CANDIDATES_PER_BATCH // np.maximum(w, 1))
    count = -(-h // rows)
    band = np.repeat(np.arange(tris.size), count)
    k = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    blo = lo[band].copy()
    bhi = hi[band].copy()
    blo[:, 1] = lo[band, 1] + k * rows[band]
    bhi[:, 1] = np.minimum(hi[band, 1], blo[:, 1] + rows[band] - 1)
    return tris[band], blo, bhi


def _overlaps(a, b, c, x, y):
    """Square ``[x, x+1] × [y, y+1]`` overlaps triangle ``a b c`` (pixel units; bbox overlap given).

    Separating axes of a convex pair in 2-D: the two axes (the bbox test, implied by the caller)
    and each triangle edge's normal: the square's corner farthest towards the triangle's inside
    must lie strictly inside the edge's line (a square that only touches is not covered)."""
    ok = np.ones(x.shape[0], dtype=bool)
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    sign = np.where(area >= 0.0, 1.0, -1.0)
    for p, q in ((a, b), (b, c), (c, a)):
        # inward normal of edge p→q for a counter-clockwise triangle, flipped for clockwise ones
        nx, ny = -(q[:, 1] - p[:, 1]) * sign, (q[:, 0] - p[:, 0]) * sign
        cx = x + (nx > 0)  # the square's corner farthest along the normal
        cy = y + (ny > 0)
        ok &= (cx - p[:, 0]) * nx + (cy - p[:, 1]) * ny > 0.0
    return ok


def rasterise(uv, size: int, *, poll=None) -> Texels:
    """Conservative rasterisation of triangles ``uv`` (T, 3, 2) into a ``size × size`` grid.

    UVs outside [0, 1] are clipped to the grid (the Blender layer refuses them beforehand).
    ``poll()`` is called between batches (progress, cancel). Zero-area UV triangles claim nothing.
    """
    size = int(size)
    if size < 1:
        raise ValueError(f"size must be a positive integer, got {size}")
    uv = _as_uv(uv)
    px = uv * size
    lo = np.clip(np.floor(px.min(axis=1)).astype(np.int64), 0, size - 1)
    hi = np.clip(np.ceil(px.max(axis=1)).astype(np.int64) - 1, 0, size - 1)
    area2 = ((px[:, 1, 0] - px[:, 0, 0]) * (px[:, 2, 1] - px[:, 0, 1])
             - (px[:, 2, 0] - px[:, 0, 0]) * (px[:, 1, 1] - px[:, 0, 1]))
    live = np.flatnonzero(np.abs(area2) > 1e-12 * max(1.0, float(size)) ** 2)
    band_tri, band_lo, band_hi = _bands(live, lo[live], hi[live])
    counts = (band_hi - band_lo + 1).prod(axis=1)
    found = []
    s = 0
    while s < band_tri.size:  # batches of bands whose candidates fit CANDIDATES_PER_BATCH
        csum = np.cumsum(counts[s:])
        e = s + max(1, int(np.searchsorted(csum, CANDIDATES_PER_BATCH, side="right")))
        local_tri, x, y = _candidates(band_lo[s:e], band_hi[s:e])
        t = band_tri[s:e][local_tri]
        a, b, c = px[t, 0], px[t, 1], px[t, 2]
        keep = _overlaps(a, b, c, x, y)
        t, x, y, a, b, c = t[keep], x[keep], y[keep], a[keep], b[keep], c[keep]
        centre = np.column_stack([x + 0.5, y + 0.5])
        bary = _barycentric(centre, a, b, c)
        inside = np.all(bary >= -_INSIDE_TOL, axis=1)
        dist = np.zeros(t.size)
        out = ~inside
        if np.any(out):
            near, d = _nearest_bary(centre[out], a[out], b[out], c[out], bary[out])
            bary[out] = near * (1.0 - INSET) + INSET / 3.0
            dist[out] = d
        bary[inside] = np.clip(bary[inside], 0.0, None)
        bary[inside] /= bary[inside].sum(axis=1, keepdims=True)
        found.append((y * size + x, t, bary, inside, dist))
        s = e
        if poll is not None:
            poll()
    if not found:
        empty = np.zeros(0, dtype=np.int64)
        return Texels(size, empty, empty.copy(), np.zeros((0, 3)), np.zeros(0, dtype=bool))
    index, tri, bary, inside, dist = (np.concatenate(parts) for parts in zip(*found))
    # One claim per texel: nearest triangle first, then the lowest triangle index.
    order = np.lexsort((tri, dist, index))
    index, tri, bary, inside = index[order], tri[order], bary[order], inside[order]
    first = np.ones(index.size, dtype=bool)
    first[1:] = index[1:] != index[:-1]
    return Texels(size, index[first], tri[first], bary[first], inside[first])


def interpolate(texels: Texels, corner_values) -> np.ndarray:
    """(K, C) barycentric blend of per-corner values (T, 3, C) at each texel's point."""
    values = np.asarray(corner_values, dtype=np.float64)
    return np.einsum("kj,kjc->kc", texels.bary, values[texels.triangle])


def triangle_areas(corners) -> np.ndarray:
    """(T,) areas of triangles ``corners`` (T, 3, 2) in the plane or (T, 3, 3) in space."""
    c = np.asarray(corners, dtype=np.float64)
    d1, d2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    if c.shape[-1] == 2:
        return 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    return 0.5 * np.linalg.norm(np.cross(d1, d2), axis=1)


def size_for_density(world_area: float, uv_area: float, density: float, largest: int) -> int:
    """Pixels per side that give at least ``density`` texels per metre over a surface of
    ``world_area`` m² whose UV islands cover ``uv_area`` of the unit square.

    A ``size``² image puts ``size² · uv_area`` texels on ``world_area``, so its density is
    ``size · sqrt(uv_area / world_area)``: the size is ``ceil(density · sqrt(world_area /
    uv_area))`` rounded up to a multiple of ``SIZE_STEP``, at least ``SMALLEST_DENSITY_SIZE``,
    never above ``largest`` (which wins over both). No UV area: ``largest``.
    """
    largest = int(largest)
    if not uv_area > 0.0 or not np.isfinite(world_area) or world_area < 0.0:
        return largest
    need = float(density) * np.sqrt(float(world_area) / float(uv_area))
    # 1e-9 of a texel: 64 · sqrt(4 / 1) is 128, not 128.00000000000003 after round-off
    size = int(np.ceil(need - 1e-9))
    size = -(-size // SIZE_STEP) * SIZE_STEP
    return min(largest, max(SMALLEST_DENSITY_SIZE, size))


@dataclass
class UVProblems:
    """What is wrong with a UV layout for baking: triangle indices of each kind (sorted)."""

    outside: np.ndarray      #: a corner outside [0, 1]
    zero_area: np.ndarray    #: no UV area while the 3-D triangle has some
    overlapping: np.ndarray  #: a texel centre lies strictly inside this and another triangle

    def any(self) -> bool:
        return bool(self.outside.size or self.zero_area.size or self.overlapping.size)


def uv_problems(uv, size: int, areas3d=None) -> UVProblems:
    """The triangles whose UVs cannot hold a bake at ``size`` (see :class:`UVProblems`).

    Overlap is judged at texel centres strictly inside triangles (shared edges do not count), so
    it is what the bake would see: two triangles that would want the same texel. ``areas3d``
    (T,) world-space areas: a UV triangle without area is only a problem when this is > 0.
    """
    uv = _as_uv(uv)
    outside = np.flatnonzero(np.any((uv < 0.0) | (uv > 1.0), axis=(1, 2)))
    flat = triangle_areas(uv) <= 1e-14
    if areas3d is not None:
        flat &= np.asarray(areas3d) > 0.0
    zero = np.flatnonzero(flat)
    px = np.clip(uv, 0.0, 1.0) * size
    lo = np.clip(np.ceil(px.min(axis=1) - 0.5).astype(np.int64), 0, size - 1)
    hi = np.clip(np.floor(px.max(axis=1) - 0.5).astype(np.int64), 0, size - 1)
    live = np.flatnonzero(~flat & np.all(hi >= lo, axis=1))
    band_tri, band_lo, band_hi = _bands(live, lo[live], hi[live])
    counts = (band_hi - band_lo + 1).prod(axis=1)
    parts, s = [], 0
    while s < band_tri.size:  # batches of at most CANDIDATES_PER_BATCH texel centres
        e = s + max(1, int(np.searchsorted(np.cumsum(counts[s:]), CANDIDATES_PER_BATCH, side="right")))
        tri_local, x, y = _candidates(band_lo[s:e], band_hi[s:e])
        t = band_tri[s:e][tri_local]
        bary = _barycentric(np.column_stack([x + 0.5, y + 0.5]), px[t, 0], px[t, 1], px[t, 2])
        strict = np.all(bary > 1e-9, axis=1)
        parts.append(((y * size + x)[strict], t[strict]))
        s = e
    index = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, dtype=np.int64)
    t = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, dtype=np.int64)
    order = np.argsort(index, kind="stable")
    index, t = index[order], t[order]
    twice = np.flatnonzero(index[1:] == index[:-1])
    overlapping = np.unique(np.concatenate([t[twice], t[twice + 1]]))
    return UVProblems(outside, zero, overlapping)


def gutter_sources(covered: np.ndarray, steps: int) -> np.ndarray:
    """(H, W) int64: for each texel, the flat index ``y·W + x`` of the covered texel whose value it
    shows (itself when covered), or −1; ``steps`` rings of gutter grow around ``covered`` (H, W).

    Each step gives every still-empty texel the source of its first covered 8-neighbour (in a
    fixed order: edge neighbours before diagonal ones), so gutters copy real values — linear
    filtering and mipmaps at island borders blend like with like, never with black. Works on
    the index map alone, so any number of coefficient planes is then one gather.
    """
    have = np.array(covered, dtype=bool)
    h, w = have.shape
    source = np.where(have, np.arange(h * w, dtype=np.int64).reshape(h, w), -1)
    shifts = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))
    for _ in range(int(steps)):
        padded = np.pad(source, 1, constant_values=-1)
        grown = source.copy()
        for dy, dx in shifts:
            near = padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            take = (grown < 0) & (near >= 0)
            grown[take] = near[take]
        if np.array_equal(grown, source):
            break
        source = grown
    return source
