"""Texels as receivers (core.texels): conservative UV rasterisation, claims, interpolation, gutters.

Pure numpy; each assertion would fail for a rasteriser that misplaced, double-claimed or dropped
texels.
"""

import numpy as np
import pytest

from prt_addon.core import texels


def _random_triangles(rng, count, scale=0.3):
    """Random non-degenerate UV triangles inside [0, 1]², some tiny, some large, both windings."""
    centre = rng.uniform(0.2, 0.8, size=(count, 1, 2))
    spread = scale * rng.uniform(0.02, 1.0, size=(count, 1, 1))
    uv = np.clip(centre + spread * rng.uniform(-1, 1, size=(count, 3, 2)), 0.0, 1.0)
    return uv


def _grid_triangles(cells):
    """A cells × cells quad grid over [0, 1]², two triangles a quad (a shared-edge mesh)."""
    g = np.linspace(0.0, 1.0, cells + 1)
    tris = []
    for j in range(cells):
        for i in range(cells):
            a, b, c, d = (g[i], g[j]), (g[i + 1], g[j]), (g[i + 1], g[j + 1]), (g[i], g[j + 1])
            tris.append([a, b, c])
            tris.append([a, c, d])
    return np.array(tris)


def _uv_area(uv):
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    return 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def test_centres_inside_get_exact_barycentrics():
    rng = np.random.default_rng(1)
    uv = _random_triangles(rng, 40)
    size = 64
    tx = texels.rasterise(uv, size)
    x, y = tx.xy
    centre = np.column_stack([(x + 0.5) / size, (y + 0.5) / size])
    # The barycentric blend of the UV corners must give back the centre itself (float64
    # round-off: 1e-12 of a unit UV square).
    back = texels.interpolate(tx, uv)
    assert tx.centred.sum() > 500
    np.testing.assert_allclose(back[tx.centred], centre[tx.centred], atol=1e-12)
    # And any per-corner quantity (here a 3-D affine map of the UV) interpolates exactly there.
    m = rng.normal(size=(2, 3))
    corner_pos = uv @ m + np.array([1.0, -2.0, 3.0])
    np.testing.assert_allclose(texels.interpolate(tx, corner_pos)[tx.centred],
                               centre[tx.centred] @ m + np.array([1.0, -2.0, 3.0]), atol=1e-12)


def test_no_texel_claimed_twice_and_claims_sorted():
    rng = np.random.default_rng(2)
    tx = texels.rasterise(_random_triangles(rng, 60), 48)
    assert np.all(np.diff(tx.index) > 0)  # strictly increasing: unique
    tx = texels.rasterise(_grid_triangles(7), 50)  # shared edges everywhere, texel centres on some
    assert np.all(np.diff(tx.index) > 0)
    # A grid covering [0, 1]² covers every texel, exactly once.
    assert len(tx) == 50 * 50


def test_covered_count_matches_area_within_boundary():
    # Disjoint triangles (one per cell of a coarse lattice, so none overlap).
    rng = np.random.default_rng(3)
    cells = 5
    base = np.stack(np.meshgrid(np.arange(cells), np.arange(cells)), axis=-1).reshape(-1, 1, 2)
    uv = (base + rng.uniform(0.05, 0.95, size=(cells * cells, 3, 2))) / cells
    for size in (64, 256):
        tx = texels.rasterise(uv, size)
        area_px = _uv_area(uv).sum() * size * size
        d = uv * size
        perimeter = np.linalg.norm(d - np.roll(d, 1, axis=1), axis=2).sum()
        centred = int(tx.centred.sum())
        # Texel centres inside ≈ area, off by at most the texels the boundary crosses (each
        # boundary pixel step of length 1 crosses at most 2 texels; +3 per triangle for corners).
        bound = 2.0 * perimeter + 3 * len(uv)
        assert abs(centred - area_px) <= bound
        # Conservative coverage adds the straddling texels, no more than the boundary's count.
        straddling = len(tx) - centred
        assert 0 < straddling <= bound
        # … and those straddling texels do overlap their triangle: every claimed texel's square
        # intersects the claiming triangle (checked by its clamped point lying in that square,
        # up to the inset towards the centroid).
        x, y = tx.xy
        p = texels.interpolate(tx, d)
        slack = texels.INSET * np.abs(d).max() * 2 + 1e-9
        assert np.all((p[:, 0] >= x - slack) & (p[:, 0] <= x + 1 + slack))
        assert np.all((p[:, 1] >= y - slack) & (p[:, 1] <= y + 1 + slack))


def test_clamped_points_lie_strictly_inside_their_triangle():
    rng = np.random.default_rng(4)
    uv = _random_triangles(rng, 30)
    tx = texels.rasterise(uv, 40)
    edge = ~tx.centred
    assert edge.sum() > 100
    assert np.all(tx.bary[edge] > 0.0)  # strictly inside: the inset towards the centroid
    np.testing.assert_allclose(tx.bary.sum(axis=1), 1.0, atol=1e-12)
    # The centre of a straddling texel lies outside its triangle (else it would be centred).
    x, y = tx.xy
    size = tx.size
    centre = np.column_stack([(x + 0.5) / size, (y + 0.5) / size])[edge]
    t = uv[tx.triangle[edge]]
    b = texels._barycentric(centre, t[:, 0], t[:, 1], t[:, 2])
    assert np.all(b.min(axis=1) < 0.0)


def test_nearest_triangle_claims_a_straddling_texel():
    # Two triangles sharing the diagonal of [0,1]²: texel centres on the diagonal belong to the
    # lower-index triangle; every texel is claimed by the one containing its centre.
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=float)
    tx = texels.rasterise(uv, 16)
    x, y = tx.xy
    assert len(tx) == 256 and tx.centred.all()
    assert np.all(tx.triangle[x > y] == 0) and np.all(tx.triangle[x < y] == 1)
    assert np.all(tx.triangle[x == y] == 0)


def test_uncovered_texels_are_not_returned_and_flat_or_smooth_normals():
    uv = np.array([[[0.1, 0.1], [0.4, 0.1], [0.1, 0.4]]])
    size = 32
    tx = texels.rasterise(uv, size)
    x, y = tx.xy
    # Nothing far from the triangle's UV bbox (one texel of conservative slack).
    assert x.min() >= int(0.1 * size) - 1 and y.max() <= int(0.4 * size) + 1
    assert np.all(x + y <= (0.5 * size) + 1)
    # Flat: equal corner normals give that normal everywhere; smooth: the barycentric blend.
    flat = np.tile(np.array([0.0, 0.0, 1.0]), (1, 3, 1))
    # (barycentrics summing to 1 within float64 round-off, 2.2e-16)
    np.testing.assert_allclose(texels.interpolate(tx, flat), np.tile([0.0, 0.0, 1.0], (len(tx), 1)), atol=1e-15)
    smooth = np.array([[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]])
    np.testing.assert_allclose(texels.interpolate(tx, smooth), tx.bary, atol=1e-15)


def test_zero_area_triangles_claim_nothing_and_are_reported():
    uv = np.array([[[0.2, 0.2], [0.5, 0.5], [0.8, 0.8]], [[0.1, 0.1], [0.3, 0.1], [0.1, 0.3]]])
    tx = texels.rasterise(uv, 32)
    assert np.all(tx.triangle == 1)
    problems = texels.uv_problems(uv, 32, areas3d=np.array([1.0, 1.0]))
    assert problems.zero_area.tolist() == [0] and problems.overlapping.size == 0


def test_uv_problems_finds_overlap_and_out_of_range_but_not_shared_edges():
    grid = _grid_triangles(4)
    assert not texels.uv_problems(grid, 64).any()
    shifted = grid.copy()
    shifted[5] += 0.05  # one triangle slid over its neighbours
    problems = texels.uv_problems(shifted, 64)
    assert 5 in problems.overlapping and problems.overlapping.size >= 2
    out = grid.copy()
    out[3, 0] = (-0.1, 0.5)
    assert texels.uv_problems(out, 64).outside.tolist() == [3]


def test_gutters_copy_covered_texels_and_keep_covered_ones():
    rng = np.random.default_rng(5)
    values = rng.normal(size=(20, 20, 4))
    covered = np.zeros((20, 20), dtype=bool)
    covered[5:10, 5:10] = True
    src = texels.gutter_sources(covered, 2)
    flat = values.reshape(-1, 4)
    # Covered texels are their own source; two rings grow, nothing beyond.
    np.testing.assert_array_equal(src[covered], np.flatnonzero(covered.ravel()))
    assert (src[3:12, 3:12] >= 0).all() and src[2, 5] == -1 and src[12, 12] == -1
    # Every gutter texel copies a covered texel within 2 rings (Chebyshev distance ≤ 2).
    ys, xs = np.nonzero(src >= 0)
    sy, sx = np.divmod(src[ys, xs], 20)
    assert covered[sy, sx].all() and np.max(np.maximum(abs(sy - ys), abs(sx - xs))) <= 2
    # The corner gutter texel copies the corner value exactly; a constant field stays constant.
    np.testing.assert_array_equal(flat[src[4, 4]], values[5, 5])
    ones = np.ones(400)
    assert np.all(ones[src[src >= 0]] == 1.0)


def test_rasterise_bad_input():
    with pytest.raises(ValueError, match="shape"):
        texels.rasterise(np.zeros((3, 2)), 8)
    with pytest.raises(ValueError, match="size"):
        texels.rasterise(np.zeros((1, 3, 2)), 0)
    with pytest.raises(ValueError, match="finite"):
        texels.rasterise(np.full((1, 3, 2), np.nan), 8)


def test_batches_give_the_same_result(monkeypatch):
    rng = np.random.default_rng(6)
    uv = _random_triangles(rng, 50)
    whole = texels.rasterise(uv, 64)
    monkeypatch.setattr(texels, "CANDIDATES_PER_BATCH", 100)
    pieces = texels.rasterise(uv, 64)
    for name in ("index", "triangle", "bary", "centred"):
        np.testing.assert_array_equal(getattr(whole, name), getattr(pieces, name))


def test_large_triangles_are_rasterised_in_bands(monkeypatch):
    """A triangle bigger than a batch is cut into row bands: the same texels as in one piece."""
    uv = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], [[0.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
                   [[0.2, 0.7], [0.25, 0.7], [0.2, 0.75]]])
    whole = texels.rasterise(uv, 96)
    monkeypatch.setattr(texels, "CANDIDATES_PER_BATCH", 500)  # 5 rows of 96 texels a band
    banded = texels.rasterise(uv, 96)
    for name in ("index", "triangle", "bary", "centred"):
        np.testing.assert_array_equal(getattr(whole, name), getattr(banded, name))
    assert len(banded) == 96 * 96
    # The overlap finder cuts its centres into the same bands.
    grid = _grid_triangles(4)
    grid[5] += 0.05
    small = texels.uv_problems(grid, 96).overlapping
    monkeypatch.setattr(texels, "CANDIDATES_PER_BATCH", 1 << 21)
    np.testing.assert_array_equal(small, texels.uv_problems(grid, 96).overlapping)
    assert small.size >= 2


# --------------------------------------------------------------------------- sizes from a texel density


def test_triangle_areas_in_the_plane_and_in_space():
    flat = np.array([[[0.0, 0.0], [2.0, 0.0], [0.0, 3.0]], [[0.0, 0.0], [0.0, 3.0], [2.0, 0.0]]])
    np.testing.assert_array_equal(texels.triangle_areas(flat), [3.0, 3.0])  # either winding
    tilted = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.0, 2.0, 0.0]]])
    assert texels.triangle_areas(tilted)[0] == pytest.approx(np.sqrt(2.0), rel=1e-15)  # ½·|(1,0,1)|·2


def test_size_for_density_of_a_two_metre_square_with_a_full_uv_square():
    assert texels.size_for_density(4.0, 1.0, 64.0, 8192) == 128  # 64 · sqrt(4 / 1)
    assert texels.size_for_density(4.0, 1.0, 64.5, 8192) == 132  # 129 → the next multiple of 4


def test_size_for_density_is_the_smallest_multiple_of_4_that_reaches_the_density():
    rng = np.random.default_rng(3)
    for world, uv, density in zip(rng.uniform(0.01, 400.0, 200), rng.uniform(0.05, 1.0, 200),
                                  rng.uniform(1.0, 300.0, 200)):
        size = texels.size_for_density(world, uv, density, 1 << 20)
        assert size % 4 == 0 and size >= 64

        def reached(s):
            return s * np.sqrt(uv / world) >= density * (1 - 1e-12)  # round-off of the product

        assert reached(size)
        assert size == 64 or not reached(size - 4)


def test_size_for_density_floor_cap_and_no_uv_area():
    assert texels.size_for_density(1e-4, 1.0, 64.0, 8192) == 64  # 0.64 texels → at least 64
    assert texels.size_for_density(100.0, 0.5, 64.0, 1024) == 908  # 64·sqrt(200) ≈ 905.1 → 908 ≤ 1024
    assert texels.size_for_density(100.0, 0.5, 64.0, 900) == 900  # never above what was asked
    assert texels.size_for_density(4.0, 0.0, 64.0, 512) == 512  # no UV area: the size asked
