"""The transfer bake core: analytic cases, invariances, convergence, interreflection, control.

Scenes are built as numpy arrays here (no bpy); the embreex backend casts the rays.
"""

import math
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from embreex import rtcore, rtcore_scene

from prt_addon.core import embree_native, rays, sampling, scheduler, sh, transfer
from prt_addon.core.rays import BackendUnavailable, EmbreeBackend, make_backend
from prt_addon.core.transfer import BakeCancelled, bake_transfer

from meshes import floor, merge, quad_grid, uv_sphere  # scripts/meshes.py, on sys.path through conftest.py

Y00 = 0.5 / math.sqrt(math.pi)


# --------------------------------------------------------------------------- scene builders


def box(n=6, size=1.0, top=True, hole=0):
    """Axis-aligned box centred at the origin, faces as grids with inward normals.

    ``top=False`` leaves the top face off (an open box); ``hole=k`` removes the k×k centre cells'
    triangles of the top face (a nearly closed box).
    """
    h = size / 2
    faces = [  # (origin, du, dv) with du × dv the inward normal
        ((-h, -h, -h), (size, 0, 0), (0, size, 0)),  # bottom, +z
        ((-h, -h, h), (0, size, 0), (size, 0, 0)),  # top, -z
        ((-h, -h, -h), (0, size, 0), (0, 0, size)),  # x = -h, +x
        ((h, -h, -h), (0, 0, size), (0, size, 0)),  # x = +h, -x
        ((-h, -h, -h), (0, 0, size), (size, 0, 0)),  # y = -h, +y
        ((-h, h, -h), (size, 0, 0), (0, 0, size)),  # y = +h, -y
    ]
    parts = []
    for i, (o, du, dv) in enumerate(faces):
        p, nn, t = quad_grid(n, o, du, dv)
        assert np.dot(nn[0], -np.asarray(o)) > 0  # inward
        if i == 1:
            if not top:
                continue
            if hole:
                cells = n - 1
                lo = (cells - hole) // 2
                i0, j0 = np.divmod(np.arange(cells * cells), cells)
                inside = (i0 >= lo) & (i0 < lo + hole) & (j0 >= lo) & (j0 < lo + hole)
                t = t[~np.concatenate([inside, inside])]
        parts.append((p, nn, t))
    return merge(*parts)


def shadow_scene(n_floor=20, size=4.0):
    """A floor under a sphere occluder (the shape of the report's shadow scene, scripts/scenes.py)."""
    return merge(floor(n_floor, size), uv_sphere(24, 12, 0.5, (0.0, 0.0, 1.0)))


def half_hemisphere_transfer(order, normal_axis=2, n_q=48):
    """(1/π) ∫_{z>0, x<0} z · y_i dω by Gauss–Legendre in θ ∈ [0, π/2] and φ ∈ [π/2, 3π/2].

    The integrand is analytic in (θ, φ) on that patch, so 48² nodes reach round-off.
    """
    x, w = np.polynomial.legendre.leggauss(n_q)
    th = (x + 1) * math.pi / 4
    wth = w * math.pi / 4
    ph = math.pi / 2 + (x + 1) * math.pi / 2
    wph = w * math.pi / 2
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    wt = (np.outer(wth, wph) * np.sin(TH)).ravel()
    return (sh.eval_basis(d, order) * (wt * d[:, 2])[:, None]).sum(axis=0) / math.pi


def wall_scene(count=40, delta=0.01, extent=100.0):
    """Receivers on the floor a distance ``delta`` beside a huge wall x = 0 (z ∈ [0, extent]).

    Returns positions, normals, triangles and the receiver indices (the floor receivers).
    """
    wall = quad_grid(2, (0.0, -extent, 0.0), (0.0, 2 * extent, 0.0), (0.0, 0.0, extent))
    ground = quad_grid(2, (-extent, -extent, 0.0), (extent, 0.0, 0.0), (0.0, 2 * extent, 0.0))
    ys = np.linspace(-1.0, 1.0, count)
    rp = np.stack([np.full(count, -delta), ys, np.zeros(count)], 1)
    rn = np.tile([0.0, 0.0, 1.0], (count, 1))
    p, n, t = merge(wall, ground)
    start = p.shape[0]
    return np.concatenate([p, rp]), np.concatenate([n, rn]), t, np.arange(start, start + count)


# --------------------------------------------------------------------------- analytic cases


def test_unoccluded_receiver_equals_clamped_cosine_at_16_samples():
    # A tiny triangle far away above the horizon: rays are cast (nothing is skipped) but none hit.
    fl = floor(8, 2.0)
    speck = (np.array([[100.0, 0.0, 100.0], [100.01, 0.0, 100.0], [100.0, 0.01, 100.0]]),
             np.tile([0.0, 0.0, 1.0], (3, 1)), np.array([[0, 1, 2]]))
    p, n, t = merge(fl, speck)
    recv = np.arange(fl[0].shape[0])
    res = bake_transfer(p, n, t, order=4, samples=16, receivers=recv)
    assert res.stats.skipped_receivers == 0 and res.stats.rays == recv.size * 16
    assert np.all(res.visibility == 1.0)
    assert np.max(np.abs(res.transfer - sh.clamped_cosine_coeffs(n[recv], 4))) < 1e-6


def test_centre_of_a_closed_sphere_has_zero_transfer():
    p, n, t = uv_sphere(32, 16, 1.0, (0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    centre_n = rng.normal(size=(5, 3))
    pc = np.zeros((5, 3)) + rng.normal(scale=0.05, size=(5, 3))
    P = np.concatenate([p, pc])
    N = np.concatenate([n, centre_n])
    recv = np.arange(p.shape[0], p.shape[0] + 5)
    for samples in (1, 16, 256):
        res = bake_transfer(P, N, t, order=6, samples=samples, receivers=recv)
        assert np.all(res.visibility == 0.0)  # not a single ray leaks through the shell
        assert np.all(res.transfer == 0.0)  # and the free-ray form makes the transfer exactly 0


def test_inside_of_a_closed_box_sees_nothing():
    # Six separate face grids meeting at edges and corners: every vertex of the inside, including
    # the corner and edge vertices (nudged into their own face), is fully occluded — no ray slips
    # through a seam — and its transfer is exactly zero.
    p, n, t = box(9, 2.0, top=True)
    res = bake_transfer(p, n, t, order=4, samples=256)
    assert res.stats.skipped_receivers == 0
    assert np.all(res.visibility == 0.0) and np.all(res.transfer == 0.0)


def test_degenerate_triangles_and_duplicate_vertices_stay_finite():
    fl = floor(6, 2.0)
    extra = np.array([[0, 0, 0.5], [0, 0, 0.5], [1e-9, 0, 0.5],  # duplicate vertex, needle
                      [0.3, 0.3, 0.6], [0.3, 0.30000001, 0.6], [0.9, 0.3, 0.6]])  # sliver
    p = np.concatenate([fl[0], extra])
    n = np.concatenate([fl[1], np.tile([0.0, 0.0, -1.0], (6, 1))])
    v = fl[0].shape[0]
    t = np.concatenate([fl[2], [[v, v + 1, v + 2], [v, v, v + 1], [v + 3, v + 4, v + 5]]])  # zero-area too
    for kw in (dict(), dict(kind="INTERREFLECTED", bounces=2, albedo=np.full(t.shape[0], 0.5))):
        res = bake_transfer(p, n, t, order=4, samples=64, **kw)
        assert np.all(np.isfinite(res.transfer)) and np.all(np.isfinite(res.stderr))
        assert res.stats.rays > 0


def test_flipped_normals_and_non_manifold_edges():
    # A closed sphere whose normals point inwards: every vertex looks into the sphere and gets
    # exactly zero (not the outside's unshadowed light).
    p, n, t = uv_sphere(24, 12, 0.5, (0.0, 0.0, 0.0))
    flipped = bake_transfer(p, -n, t, order=4, samples=64)
    assert flipped.stats.skipped_receivers == 0 and np.all(flipped.transfer == 0.0)
    # Three fins sharing one edge (a non-manifold edge) on a floor: finite everywhere, and the
    # floor's vertices between the fins are shadowed.
    fins = [quad_grid(4, (0.0, 0.0, 0.0), (c, s_, 0.0), (0.0, 0.0, 1.0))
            for c, s_ in ((1.0, 0.0), (-0.5, 0.866), (-0.5, -0.866))]
    p, n, t = merge(floor(9, 3.0), *fins)
    res = bake_transfer(p, n, t, order=3, samples=64)
    assert np.all(np.isfinite(res.transfer)) and res.visibility[:81].min() < 0.9


def test_floor_beside_a_big_wall_matches_half_hemisphere_visibility():
    p, n, t, recv = wall_scene(count=40)
    for order, samples in ((4, 64), (4, 1024), (16, 256)):
        exact = half_hemisphere_transfer(order)
        res = bake_transfer(p, n, t, order=order, samples=samples, receivers=recv, seed=1)
        err = np.linalg.norm(res.transfer - exact, axis=1)
        # Each receiver within 3 of its standard errors (the i.i.d. estimate; the lattice does
        # better, so this is conservative) ...
        assert np.all(err <= 3 * res.stderr), (order, samples, (err / res.stderr).max())
        # ... and no bias: the mean over 40 independent shifts within 3 standard errors of a mean.
        mean_err = np.linalg.norm(res.transfer.mean(axis=0) - exact)
        assert mean_err <= 3 * math.sqrt(np.mean(res.stderr**2) / recv.size)
        assert abs(res.visibility.mean() - 0.5) < 0.02  # a binomial mean of 40 × 64 rays: σ = 0.01


def test_floor_edge_at_the_foot_of_a_wall_sees_the_free_half_space():
    # The floor's last row of vertices lies on the wall's plane x = 0 (a floor meeting a wall, two
    # walls meeting in a corner). Offsetting along the normal alone leaves those origins on the
    # wall, where hits at distance 0 count or not by round-off; the tangential nudge gives the
    # limit from inside the floor: the wall blocks ω_x > 0, the other half is free.
    extent = 100.0
    wall = quad_grid(2, (0.0, -extent, 0.0), (0.0, 2 * extent, 0.0), (0.0, 0.0, extent))
    ground = quad_grid(41, (-1.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 2.0, 0.0))
    p, n, t = merge(ground, wall)
    edge = np.flatnonzero(np.isclose(p[:, 0], 0.0) & (np.arange(p.shape[0]) < ground[0].shape[0]))
    edge = edge[np.abs(p[edge, 1]) < 0.9]  # away from the floor's own corners
    exact = half_hemisphere_transfer(4)
    res = bake_transfer(p, n, t, order=4, samples=256, receivers=edge)
    assert edge.size >= 30
    assert abs(res.visibility.mean() - 0.5) < 0.02
    assert np.all(np.linalg.norm(res.transfer - exact, axis=1) <= 3 * res.stderr)


@pytest.mark.parametrize("scale", [1e-4, 1e4])
def test_scaling_the_scene_changes_nothing_beyond_float32_round_off(scale):
    p, n, t = shadow_scene()
    base = bake_transfer(p, n, t, order=4, samples=64, seed=3)
    scaled = bake_transfer(p * scale, n, t, order=4, samples=64, seed=3)
    # Same rays relative to the geometry: the same rays are blocked, and the coefficients agree to
    # float64 round-off of the blend (no ray's outcome flips).
    assert np.array_equal(base.visibility, scaled.visibility)
    assert np.max(np.abs(base.transfer - scaled.transfer)) < 1e-12
    assert scaled.stats.ray_offset == pytest.approx(base.stats.ray_offset * scale)


def test_model_far_from_the_origin_has_no_acne_and_no_leaks():
    p, n, t = shadow_scene()
    base = bake_transfer(p, n, t, order=4, samples=64, seed=3)
    far = bake_transfer(p + np.array([1e5, -3e4, 2e3]), n, t, order=4, samples=64, seed=3)
    # float32 spacing at 1e5 is 8e-3 (a tenth of a floor cell): without re-centring the floor
    # would shadow itself. Re-centred in float64 the bake is the same as at the origin.
    assert np.array_equal(base.visibility, far.visibility)
    assert np.max(np.abs(base.transfer - far.transfer)) < 1e-12
    floor_rows = np.arange(400)
    lit = base.visibility[floor_rows] == 1.0
    assert lit.sum() >= 10  # parts of the floor's outer ring see nothing: exact clamped cosine there
    assert np.max(np.abs(far.transfer[floor_rows[lit]] - sh.clamped_cosine_coeffs(n[floor_rows[lit]], 4))) < 1e-12


def test_lone_convex_object_bakes_with_zero_rays():
    p, n, t = uv_sphere(32, 16, 0.7, (3.0, -2.0, 5.0))
    res = bake_transfer(p, n, t, order=5, samples=128)
    assert res.stats.rays == 0 and res.stats.skipped_receivers == p.shape[0]
    assert np.allclose(res.transfer, sh.clamped_cosine_coeffs(n, 5), rtol=0, atol=1e-15)
    # The skip rule is exact, not a guess: a concave shape (open box) gets rays everywhere.
    bp, bn, bt = box(4, 1.0, top=False)
    res_box = bake_transfer(bp, bn, bt, order=3, samples=16)
    assert res_box.stats.skipped_receivers == 0 and res_box.stats.rays == bp.shape[0] * 16


def test_skip_rule_matches_brute_force():
    # A floor with a sphere resting on it: receivers are skipped exactly when no triangle vertex
    # is above their (offset) tangent plane, checked here by brute force over all vertices.
    p, n, t = merge(floor(12, 3.0), uv_sphere(20, 10, 0.5, (0.3, 0.2, 0.5)))
    res = bake_transfer(p, n, t, order=2, samples=8)
    eps = res.stats.ray_offset
    above = np.einsum("rk,rqk->rq", n, p[None, :, :] - p[:, None, :]) > 0.5 * eps
    expected = ~above.any(axis=1)
    assert res.stats.skipped_receivers == int(expected.sum()) > 0
    assert np.all(res.visibility[expected] == 1.0)


# --------------------------------------------------------------------------- convergence


def test_rms_error_falls_at_least_as_fast_as_inverse_sqrt_samples():
    p, n, t = shadow_scene(n_floor=16, size=2.5)
    recv = np.arange(16 * 16)
    ref = bake_transfer(p, n, t, order=4, samples=16384, receivers=recv, seed=99).transfer
    rms = {}
    for s in (16, 64, 256, 1024):
        est = bake_transfer(p, n, t, order=4, samples=s, receivers=recv, seed=1).transfer
        rms[s] = math.sqrt(np.mean((est - ref) ** 2))
    # S^-0.5 from 16 to 1024 is a factor 8; the reference's own error (16384 rays) is part of
    # the 1024 figure, which makes the check conservative.
    assert rms[16] / rms[1024] >= 8.0, rms
    assert rms[16] > rms[64] > rms[256] > rms[1024], rms


# --------------------------------------------------------------------------- orders and samples


def test_lower_orders_are_prefixes_of_higher_orders():
    p, n, t = shadow_scene(12, 3.0)
    high = bake_transfer(p, n, t, order=16, samples=64, seed=2)
    for order in (1, 2, 5):
        low = bake_transfer(p, n, t, order=order, samples=64, seed=2)
        # Same rays, same blend weights; only the basis evaluation differs (order-16 recurrences
        # agree with order-k ones to ~1e-13).
        assert np.max(np.abs(low.transfer - high.transfer[:, : order * order])) < 1e-12
    assert np.all(np.isfinite(high.transfer))


def test_one_sample_and_4096_samples():
    p, n, t, recv = wall_scene(count=400)
    exact = half_hemisphere_transfer(3)
    one = bake_transfer(p, n, t, order=3, samples=1, receivers=recv)
    assert np.all(np.isfinite(one.transfer))
    # At one ray a receiver gets its unshadowed transfer (ray free) or zero (ray blocked); the
    # free fraction over 400 receivers is binomial(400, 1/2): within 4 sigma = 0.1 of 1/2.
    un = sh.clamped_cosine_coeffs(n[recv], 3)
    free = one.visibility == 1.0
    assert np.array_equal(one.transfer[free], un[free]) and np.all(one.transfer[~free] == 0.0)
    assert abs(free.mean() - 0.5) < 0.1
    # DC (the occlusion) is unbiased even at one ray: 4 sigma of the binomial mean.
    assert abs(one.transfer[:, 0].mean() - exact[0]) < 4 * Y00 * 0.5 / math.sqrt(400)
    many = bake_transfer(p, n, t, order=3, samples=4096, receivers=recv[:8])
    err = np.linalg.norm(many.transfer - exact, axis=1) / np.linalg.norm(exact)
    assert err.max() < 0.01  # measured ~2e-3; 1/sqrt(4096) = 1.6 % would be i.i.d.


# --------------------------------------------------------------------------- interreflection


def _box_bake(bounces, albedo_value, **kw):
    p, n, t = box(6, 1.0, top=False)
    alb = np.full((t.shape[0], 3), albedo_value) if np.isscalar(albedo_value) else albedo_value
    return p, n, t, bake_transfer(p, n, t, order=3, samples=64, kind="INTERREFLECTED", bounces=bounces,
                                  albedo=alb, seed=4, **kw)


def test_albedo_zero_reproduces_shadowed_exactly():
    p, n, t = box(6, 1.0, top=False)
    shadowed = bake_transfer(p, n, t, order=3, samples=64, seed=4)
    _, _, _, zero = _box_bake(3, 0.0)
    assert np.array_equal(zero.transfer, shadowed.transfer) and zero.stats.bounces_done == 0
    # A vanishing albedo runs the full interreflection path (closest-hit queries, stored hits):
    # its direct part is the same as the shadowed bake's, and the bounces add ~albedo.
    _, _, _, tiny = _box_bake(3, 1e-9)
    assert tiny.stats.bounces_done == 1  # the first bounce is 1e-9 of the energy: stop
    assert np.max(np.abs(tiny.transfer - shadowed.transfer)) < 1e-8


def test_each_bounce_adds_nonnegative_energy_shrinking_by_the_albedo():
    totals = [_box_bake(b, 0.8, min_bounce_fraction=0.0)[3] for b in range(0, 5)]
    incs = [totals[b].transfer - totals[b - 1].transfer for b in range(1, 5)]
    assert totals[4].stats.bounces_done == 4
    prev_max = np.max(totals[0].transfer[:, 0])
    for inc in incs:
        dc = inc[:, 0]  # the response to uniform white light (positive), up to √(4π)
        assert dc.min() >= 0.0 and dc.max() > 0.0
        # A bounce is an albedo-weighted average over a fraction of the hemisphere of the
        # previous bounce: its maximum is at most 0.8 × the previous maximum.
        assert dc.max() <= 0.8 * prev_max + 1e-15
        prev_max = dc.max()


def test_coloured_albedo_gives_three_channels_each_equal_to_a_grey_bake():
    p, n, t = box(5, 1.0, top=False)
    col = np.tile([0.2, 0.5, 0.8], (t.shape[0], 1))
    res = bake_transfer(p, n, t, order=3, samples=32, kind="INTERREFLECTED", bounces=3, albedo=col,
                        min_bounce_fraction=0.0)
    assert res.transfer.shape == (p.shape[0], 3, 9) and res.stats.channels == 3
    for c, a in enumerate((0.2, 0.5, 0.8)):
        grey = bake_transfer(p, n, t, order=3, samples=32, kind="INTERREFLECTED", bounces=3,
                             albedo=np.full(t.shape[0], a), min_bounce_fraction=0.0)
        assert grey.transfer.shape == (p.shape[0], 9) and grey.stats.channels == 1
        assert np.max(np.abs(res.transfer[:, c] - grey.transfer)) < 1e-14


def test_back_face_hits_shadow_but_reflect_nothing():
    fl = floor(6, 1.0)
    for facing_down, expect_light in ((True, True), (False, False)):
        o, du, dv = (-2.0, -2.0, 0.5), (4.0, 0.0, 0.0), (0.0, 4.0, 0.0)
        roof = quad_grid(3, o, dv, du) if facing_down else quad_grid(3, o, du, dv)
        p, n, t = merge(fl, roof)
        recv = np.arange(fl[0].shape[0])
        shadowed = bake_transfer(p, n, t, order=2, samples=32, receivers=recv)
        inter = bake_transfer(p, n, t, order=2, samples=32, receivers=recv, kind="INTERREFLECTED",
                              bounces=1, albedo=np.full(t.shape[0], 0.5))
        extra = inter.transfer[:, 0] - shadowed.transfer[:, 0]
        if expect_light:
            assert extra.min() > 0.0
        else:
            assert np.all(extra == 0.0)


def test_nearly_closed_bright_box_converges_and_stops_at_the_bounce_limit():
    p, n, t = box(7, 1.0, top=True, hole=2)
    res = bake_transfer(p, n, t, order=3, samples=64, kind="INTERREFLECTED", bounces=12,
                        albedo=np.full(t.shape[0], 0.99))
    e = np.array(res.stats.bounce_energy)
    assert res.stats.bounces_done == 12 and e.size == 12  # each bounce still adds > 1e-3
    assert np.all(np.isfinite(res.transfer))
    # Geometric decay: the per-bounce energy ratio is at most the albedo (no blow-up) ...
    assert np.all(e[1:] > 0) and np.all(e[1:] / e[:-1] <= 1.0)
    # ... and the total is bounded by the direct light times Σ 0.99^b.
    direct = bake_transfer(p, n, t, order=3, samples=64)
    assert res.transfer[:, 0].sum() <= direct.transfer[:, 0].sum() * sum(0.99**b for b in range(13))
    # The stop rule: with the default 1e-3 threshold a dark box stops early.
    dark = bake_transfer(p, n, t, order=3, samples=64, kind="INTERREFLECTED", bounces=12,
                         albedo=np.full(t.shape[0], 0.1))
    assert dark.stats.bounces_done < 12


def test_recasting_bounces_equals_stored_hits(monkeypatch):
    p, n, t = box(5, 1.0, top=False)
    kw = dict(order=3, samples=32, kind="INTERREFLECTED", bounces=2, albedo=np.full(t.shape[0], 0.7))
    stored = bake_transfer(p, n, t, **kw)
    monkeypatch.setattr(transfer, "HIT_STORE_BYTES", 0)
    recast = bake_transfer(p, n, t, **kw)
    assert stored.stats.hits_stored and not recast.stats.hits_stored
    assert recast.stats.rays == 3 * stored.stats.rays
    assert np.array_equal(stored.transfer, recast.transfer)


# --------------------------------------------------------------------------- determinism


def test_bake_is_bit_identical_for_a_seed_and_changes_with_it():
    p, n, t = shadow_scene(12, 3.0)
    a = bake_transfer(p, n, t, order=4, samples=32, seed=5)
    b = bake_transfer(p, n, t, order=4, samples=32, seed=5)
    c = bake_transfer(p, n, t, order=4, samples=32, seed=6)
    assert np.array_equal(a.transfer, b.transfer)
    assert not np.array_equal(a.transfer, c.transfer)


def test_shards_threads_and_chunking_give_bit_identical_rows(monkeypatch):
    p, n, t = shadow_scene(16, 3.0)
    full = bake_transfer(p, n, t, order=4, samples=32, seed=8)
    shards = [np.arange(k, p.shape[0], 3) for k in range(3)]
    merged = np.empty_like(full.transfer)
    for rows in shards:
        merged[rows] = bake_transfer(p, n, t, order=4, samples=32, seed=8, receivers=rows).transfer
    assert np.array_equal(merged, full.transfer)
    perm = np.random.default_rng(1).permutation(p.shape[0])[:100]
    sub = bake_transfer(p, n, t, order=4, samples=32, seed=8, receivers=perm,
                        backend=lambda tv: EmbreeBackend(tv, threads=1, chunk=1000))
    assert np.array_equal(sub.transfer, full.transfer[perm])
    monkeypatch.setattr(scheduler, "MAX_CHUNK_RAYS", 1 << 12)
    monkeypatch.setattr(scheduler, "MIN_CHUNK_RAYS", 64)
    small_chunks = bake_transfer(p, n, t, order=4, samples=32, seed=8)
    assert np.array_equal(small_chunks.transfer, full.transfer)


def test_set_up_in_steps_gives_bit_identical_bakes(monkeypatch):
    """The whole-array set-up (normals, bounds, re-centring) runs in steps of ``_SETUP_ROWS`` rows
    with progress between them (4 M texel rows); steps of 7 rows give the same bits as one step,
    for shadowed transfer with shells and interreflection over a subset of receivers."""
    p, n, t = shadow_scene(12, 3.0)
    n[5] = 0.0  # a degenerate normal among the steps
    rows = np.arange(0, p.shape[0], 3)
    alb = np.full(t.shape[0], 0.5)
    cases = [dict(order=3, samples=16, seed=3, shells=3),
             dict(order=3, samples=16, seed=3, receivers=rows, kind="INTERREFLECTED", bounces=1, albedo=alb)]
    whole = [bake_transfer(p, n, t, **kw) for kw in cases]
    monkeypatch.setattr(transfer, "_SETUP_ROWS", 7)
    stamps = []
    steps = [bake_transfer(p, n, t, progress=lambda f, r: stamps.append(f), **kw) for kw in cases]
    for a, b in zip(whole, steps):
        assert np.array_equal(a.transfer, b.transfer) and np.array_equal(a.stderr, b.stderr)
        assert a.stats.ray_offset == b.stats.ray_offset
    assert np.array_equal(whole[0].shells, steps[0].shells)
    assert stamps and stamps[-1] == 1.0


def test_interreflected_shards_are_bit_identical():
    p, n, t = box(5, 1.0, top=False)
    kw = dict(order=3, samples=32, kind="INTERREFLECTED", bounces=2, albedo=np.full(t.shape[0], 0.6), seed=2)
    full = bake_transfer(p, n, t, **kw)
    rows = np.arange(0, p.shape[0], 4)
    assert np.array_equal(bake_transfer(p, n, t, receivers=rows, **kw).transfer, full.transfer[rows])


def test_backend_instance_in_world_space_matches_the_recentred_factory():
    p, n, t = shadow_scene(12, 3.0)
    via_factory = bake_transfer(p, n, t, order=3, samples=32)
    via_instance = bake_transfer(p, n, t, order=3, samples=32, backend=make_backend(p[t]))
    assert via_instance.stats.backend == "embreex"
    # World vs re-centred float32 coordinates near the origin: a handful of grazing rays may flip.
    assert np.mean(via_factory.visibility != via_instance.visibility) < 0.01
    assert np.sqrt(np.mean((via_factory.transfer - via_instance.transfer) ** 2)) < 1e-3


# --------------------------------------------------------------------------- ray backend


def _closest_hits(tv, o, d):
    """Brute-force Möller–Trumbore closest hit (float64): prim (-1 = miss), u, v."""
    e1, e2 = tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0]
    prim = np.full(o.shape[0], -1)
    best = np.full(o.shape[0], np.inf)
    uu, vv = np.zeros(o.shape[0]), np.zeros(o.shape[0])
    for k in range(tv.shape[0]):
        pv = np.cross(d, e2[k])
        det = pv @ e1[k]
        tvec = o - tv[k, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.einsum("ij,ij->i", tvec, pv) / det
            qv = np.cross(tvec, e1[k])
            v = np.einsum("ij,ij->i", qv, d) / det
            t = (qv @ e2[k]) / det
        ok = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < best)
        prim[ok], best[ok], uu[ok], vv[ok] = k, t[ok], u[ok], v[ok]
    return prim, uu, vv


@pytest.mark.parametrize("handover", ["shared", "copied"])
def test_embree_backend_matches_brute_force_in_pieces_and_threads(monkeypatch, handover):
    if handover == "copied":  # embreex's own copy, in several geometries: ids must map back
        monkeypatch.setattr(embree_native, "ENABLED", False)
        monkeypatch.setattr(rays, "BUILD_CHUNK", 7)
    rng = np.random.default_rng(4)
    tv = rng.uniform(-1, 1, size=(40, 3, 3))
    o = rng.uniform(-2, 2, size=(3000, 3))
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    prim_ref, u_ref, v_ref = _closest_hits(tv, o, d)
    for backend in (EmbreeBackend(tv, threads=1), EmbreeBackend(tv.reshape(-1, 3), threads=2, chunk=256,
                                                                 indices=np.arange(120).reshape(40, 3))):
        assert backend.handover == handover
        prim, u, v = backend.intersect(o.astype(np.float32), d.astype(np.float32))
        occ = backend.occluded(o.astype(np.float32), d.astype(np.float32))
        agree = prim == prim_ref
        # float32 vs float64: only rays grazing an edge within ~1e-6 may disagree.
        assert agree.mean() > 0.999 and (prim >= 0).sum() > 200
        assert np.array_equal(occ, prim >= 0)
        assert np.allclose(u[agree & (prim >= 0)], u_ref[agree & (prim >= 0)], atol=1e-4)
        assert np.allclose(v[agree & (prim >= 0)], v_ref[agree & (prim >= 0)], atol=1e-4)
        assert np.all(u[prim < 0] == 0) and backend.name == "embreex"
        backend.close()


def test_make_backend_refuses_unknown_backends_clearly():
    with pytest.raises(BackendUnavailable, match="only provides the 'embreex'"):
        make_backend(np.zeros((1, 3, 3)), prefer="optix")
    with pytest.raises(ValueError, match="non-finite"):
        make_backend(np.full((1, 3, 3), np.nan))


# --------------------------------------------------------------------------- control and input


def test_cancel_is_honoured_within_half_a_second_and_progress_is_regular():
    p, n, t = shadow_scene(120, 4.0)  # 14 400 floor receivers
    calls = []
    state = {"flipped": None}

    def progress(fraction, rate):
        calls.append((time.perf_counter(), fraction, rate))
        if fraction > 0.0 and state["flipped"] is None:
            state["flipped"] = time.perf_counter()  # the user presses Esc while rays are cast

    def cancel():
        return state["flipped"] is not None

    with pytest.raises(BakeCancelled):
        bake_transfer(p, n, t, order=4, samples=512, progress=progress, cancel=cancel)
    assert time.perf_counter() - state["flipped"] <= 0.5  # the stated bound
    assert 0.0 < calls[-1][1] < 1.0  # it stopped before the end
    # Progress while running (7.4 M rays: 0.2 s on a quiet machine at 40 Mrays/s, about a second
    # under load): at least every 0.25 s from the call on (the gaps include the call to the first
    # report, so a bake that only reported at its end would fail past 0.25 s), fractions
    # non-decreasing within [0, 1], ending at 1.
    done = []
    t_call = time.perf_counter()
    res = bake_transfer(p, n, t, order=4, samples=512, progress=lambda f, r: done.append((time.perf_counter(), f, r)))
    gaps = np.diff([t_call] + [stamp for stamp, _, _ in done])
    assert len(done) >= 1 and gaps.max() <= 0.25
    fr = [f for _, f, _ in done]
    assert fr == sorted(fr) and fr[-1] == 1.0 and 0.0 <= fr[0]
    assert done[-1][2] > 0 and res.stats.rays_per_s > 0


def test_cancel_while_the_backend_is_built_stops_its_worker(monkeypatch):
    p, n, t = shadow_scene(120, 4.0)
    state = {"cancel": False}
    nudge = transfer.surface_nudge

    def nudge_then_cancel(*args, **kwargs):  # the embree scene is being built on a worker now
        state["cancel"] = True
        return nudge(*args, **kwargs)

    monkeypatch.setattr(transfer, "surface_nudge", nudge_then_cancel)
    before = threading.active_count()
    t0 = time.perf_counter()
    with pytest.raises(BakeCancelled):
        bake_transfer(p, n, t, order=4, samples=256, cancel=lambda: state["cancel"])
    assert time.perf_counter() - t0 <= 0.5  # the stated bound holds during the set-up too
    # The bake does not wait for a BVH build in progress (embree cannot stop it); the worker and
    # embree's pool are gone once it ends (milliseconds here; 1 s allows for a loaded machine).
    deadline = time.perf_counter() + 1.0
    while threading.active_count() != before and time.perf_counter() < deadline:
        time.sleep(0.01)
    assert threading.active_count() == before


def test_cancel_during_a_long_bvh_build_returns_at_once(monkeypatch):
    # A BVH build that takes 1 s (a stand-in for 2M+ triangles): the cancel is honoured within
    # the 0.5 s bound, and the built backend is closed by the worker afterwards.
    built = []
    commit = rays.EmbreeBackend.commit

    def slow_commit(self):
        time.sleep(1.0)
        commit(self)
        built.append(self)

    monkeypatch.setattr(rays.EmbreeBackend, "commit", slow_commit)
    p, n, t = shadow_scene(20, 3.0)
    t0 = time.perf_counter()
    with pytest.raises(BakeCancelled):
        bake_transfer(p, n, t, order=3, samples=16, cancel=lambda: time.perf_counter() - t0 > 0.2)
    assert time.perf_counter() - t0 <= 0.2 + 0.5
    deadline = time.perf_counter() + 3.0
    while not (built and built[0]._pool is None) and time.perf_counter() < deadline:
        time.sleep(0.02)
    assert built and built[0]._pool is None  # closed by the worker when its build ended


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.update(positions=np.array([[np.nan, 0, 0]] * 3)), "positions row 0 is not finite"),
        (lambda a: a.update(triangles=np.array([[0, 1, 7]])), "triangle indices"),
        (lambda a: a.update(triangles=np.array([[0.0, 1.0, 2.0]])), "integer array"),
        (lambda a: a.update(kind="GLOSSY"), "transfer kind"),
        (lambda a: a.update(samples=0), "samples"),
        (lambda a: a.update(order=0), "order"),
        (lambda a: a.update(receivers=np.array([5])), "receiver indices"),
        (lambda a: a.update(kind="INTERREFLECTED", bounces=1), "needs a per-triangle albedo"),
        (lambda a: a.update(kind="INTERREFLECTED", bounces=1, albedo=np.array([1.5])), "albedo of triangle 0"),
        (lambda a: a.update(normals=np.zeros((2, 3))), "normals must have 3 rows"),
    ],
)
def test_bad_input_gets_a_clear_message(change, message):
    args = dict(positions=np.eye(3), normals=np.tile([0.0, 0.0, 1.0], (3, 1)), triangles=np.array([[0, 1, 2]]))
    change(args)
    with pytest.raises(ValueError, match=message):
        bake_transfer(args.pop("positions"), args.pop("normals"), args.pop("triangles"),
                      **{"order": 2, "samples": 4, **args})


def test_zero_normals_get_zero_transfer_and_are_counted():
    p, n, t = shadow_scene(6, 2.0)
    n = n.copy()
    n[[0, 5]] = 0.0
    res = bake_transfer(p, n, t, order=3, samples=16)
    assert res.stats.degenerate_receivers == 2
    assert np.all(res.transfer[[0, 5]] == 0.0) and np.all(np.isfinite(res.transfer))


def test_empty_and_repeated_receiver_lists():
    p, n, t = shadow_scene(6, 2.0)
    none = bake_transfer(p, n, t, order=3, samples=16, receivers=np.array([], dtype=np.int64))
    assert none.transfer.shape == (0, 9) and none.stats.rays == 0
    twice = bake_transfer(p, n, t, order=3, samples=16, receivers=np.array([7, 3, 7]))
    once = bake_transfer(p, n, t, order=3, samples=16, receivers=np.array([3, 7]))
    assert np.array_equal(twice.transfer[[0, 2]], once.transfer[[1, 1]])
    assert np.array_equal(twice.transfer[1], once.transfer[0])


def test_unshadowed_needs_no_rays_and_no_backend():
    p, n, t = shadow_scene(6, 2.0)

    def no_backend(tv):
        raise AssertionError("UNSHADOWED must not build a ray backend")

    res = bake_transfer(p, n, t, order=4, samples=64, kind="UNSHADOWED", backend=no_backend)
    assert res.stats.rays == 0 and res.stats.backend == "none"
    assert np.allclose(res.transfer, sh.clamped_cosine_coeffs(n, 4), rtol=0, atol=1e-15)


def test_local_basis_table_sums_are_exact_in_any_order():
    # The bake sums a receiver's occluded basis values with a matrix product; on the table's grid
    # every partial sum is a float64, so any order (BLAS blocking, chunk size) gives the same bits.
    local = sampling.local_directions(256, 4)
    table, totals = sampling.local_basis_table(local, 4)
    exact = sh.eval_basis(local.reshape(-1, 3), 4).reshape(table.shape)
    assert np.max(np.abs(table - exact)) < 1e-13  # the grid step is 2^-44 here
    rng = np.random.default_rng(0)
    mask = (rng.random((300, 256)) < 0.4).astype(np.float64)
    by_blas = mask @ table[3]
    for perm in (rng.permutation(256), np.arange(256)[::-1]):
        sequential = np.zeros((300, 16))
        for j in perm:
            sequential += mask[:, j : j + 1] * table[3, j]
        assert np.array_equal(sequential, by_blas)
    assert np.array_equal(np.ones((1, 256)) @ table[3], totals[3:4])


def test_shared_and_copied_handovers_give_the_same_bits(monkeypatch):
    # Shared buffers through embree's C API (what runs here: embreex's objects have the layout
    # embree_native.native_handles checks) and embreex's element-by-element copy build the same
    # scene: same hits, and bakes equal to the bit (the copy chosen by the module's switch).
    assert rays.shared_handover_available()
    p, n, t = shadow_scene(30, 3.0)
    rng = np.random.default_rng(8)
    o = rng.uniform(-2, 2, size=(20000, 3)).astype(np.float32)
    d = rng.normal(size=(20000, 3)).astype(np.float32)
    shared = EmbreeBackend(p, indices=t)
    shared.commit()
    copied = EmbreeBackend(p, indices=t, shared=False)
    assert (shared.handover, copied.handover) == ("shared", "copied")
    assert np.array_equal(shared.occluded(o, d), copied.occluded(o, d))
    for a, b in zip(shared.intersect(o, d), copied.intersect(o, d)):
        assert np.array_equal(a, b)
    shared.close()
    copied.close()
    albedo = np.full(t.shape[0], 0.7)
    for kind in ("SHADOWED", "INTERREFLECTED"):
        res_shared = bake_transfer(p, n, t, order=3, samples=32, seed=4, kind=kind, bounces=2, albedo=albedo)
        monkeypatch.setattr(embree_native, "ENABLED", False)
        assert not rays.shared_handover_available()
        res_copied = bake_transfer(p, n, t, order=3, samples=32, seed=4, kind=kind, bounces=2, albedo=albedo)
        monkeypatch.setattr(embree_native, "ENABLED", True)
        assert res_shared.stats.rays == res_copied.stats.rays > 0
        assert np.array_equal(res_shared.transfer, res_copied.transfer)
        assert np.array_equal(res_shared.stderr, res_copied.stderr)


def test_native_handles_refuse_what_does_not_match_the_layout():
    device, other = rtcore.EmbreeDevice(), rtcore.EmbreeDevice()
    scene = rtcore_scene.EmbreeScene(device)
    scene_ptr, device_ptr = embree_native.native_handles(scene, device)
    assert scene_ptr and device_ptr and scene.is_committed == 0  # the probe leaves the flag as it was
    assert embree_native.native_handles(scene, other) is None  # not this scene's device object
    assert embree_native.native_handles(other, device) is None  # not a scene (object size differs)


def test_environment_switch_turns_the_shared_hand_over_off():
    code = ("from prt_addon.core import embree_native, rays; import numpy as np; "
            "b = rays.EmbreeBackend(np.eye(3)[None]); "
            "print(embree_native.ENABLED, embree_native.shared_handover_available(), b.handover)")
    env = dict(os.environ, PRT_EMBREE_SHARED="0")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert out.stdout.split() == ["False", "False", "copied"]
