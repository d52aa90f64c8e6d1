"""Direction sets: cosine density, low discrepancy, robust frames, shift determinism."""

import numpy as np
import pytest

from prt_addon.core import sampling, sh


def _normals(count=500, seed=3):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(count, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    # The poles, the equator and near-pole normals are where naive frames break.
    special = np.array(
        [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [1e-12, 0, -1], [0, -1e-9, 1]],
        dtype=np.float64,
    )
    special /= np.linalg.norm(special, axis=1)[:, None]
    return np.concatenate([special, n])


def _rz(c, s):
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _ry(c, s):
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def test_sampling_frames_are_rotations_that_carry_the_normal_everywhere():
    n = _normals()
    k = np.random.default_rng(1).integers(0, 65536, n.shape[0])
    frame, (cp, sp, cb, sb, cg, sg) = sampling.sampling_frames(n, k)
    # float64 round-off: a few ulp, also at the poles and next to them.
    assert np.allclose(np.einsum("rji,rjk->rik", frame, frame), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(frame), 1.0, atol=1e-12)
    assert np.allclose(frame[:, :, 2], n, atol=1e-12)
    # The angles are the frame's: F = R_z(φ) R_y(β) R_z(γ), and γ + φ is the angular shift.
    rebuilt = _rz(cp, sp) @ _ry(cb, sb) @ _rz(cg, sg)
    assert np.allclose(rebuilt, frame, atol=1e-12)
    theta = 2.0 * np.pi * k / 65536.0
    assert np.allclose(cg * cp - sg * sp, np.cos(theta), atol=1e-12)
    assert np.allclose(sg * cp + cg * sp, np.sin(theta), atol=1e-12)


def test_local_sums_turned_by_the_frame_are_the_sums_of_the_directions():
    # The identity the bake's sums rest on: Σ y(F ℓ_j) = D(F) Σ y(ℓ_j) (sh.zyz_rotate), checked
    # against the basis evaluated at the float32 directions themselves; their rounding (6e-8)
    # bounds the difference (measured 1.3e-6 over 64 directions at order 8).
    n = _normals(60)
    ids = np.arange(n.shape[0]) + 40
    dirset = sampling.DirectionSet(64, 4)
    q, k = sampling.receiver_shifts(9, ids, 4)
    planar, angles = dirset.planar(n, q, k)  # unsorted q: one run per receiver, same values
    d = planar.reshape(3, n.shape[0], 64).transpose(1, 2, 0).astype(np.float64)
    for order in (4, 8):
        local = sh.eval_basis(dirset.local[q], order).sum(axis=1)
        direct = sh.eval_basis(d.reshape(-1, 3), order).reshape(n.shape[0], 64, -1).sum(axis=1)
        assert np.max(np.abs(sh.zyz_rotate(local, angles, order) - direct)) < 1e-5
    by_set, q_sorted, k_sorted = dirset.shifts_by_set(ids, seed=9)
    assert np.array_equal(q_sorted, q[by_set]) and np.all(np.diff(q_sorted) >= 0)
    sorted_planar, _ = dirset.planar(n[by_set], q_sorted, k_sorted)
    assert np.array_equal(sorted_planar.reshape(3, -1, 64), planar.reshape(3, -1, 64)[:, by_set])


def test_directions_are_unit_and_above_the_surface():
    n = _normals()
    d = sampling.cosine_directions(n, np.arange(n.shape[0]), 64, seed=0).astype(np.float64)
    assert d.shape == (n.shape[0], 64, 3)
    assert np.allclose(np.linalg.norm(d, axis=2), 1.0, atol=1e-6)  # float32 storage
    assert np.all(np.einsum("rsk,rk->rs", d, n) > 0.0)


def test_density_is_cosine_weighted():
    # Under the density cos/π the mean of y_i is the clamped-cosine transfer; the shifted lattice
    # reaches it at ~S^-1: measured 2.5e-3 mean, 5.4e-3 worst relative error at 1024 samples on
    # random normals at order 4, far below the 1/sqrt(S) = 3 % of an i.i.d. set.
    n = _normals(300)
    d = sampling.cosine_directions(n, np.arange(n.shape[0]), 1024, seed=7)
    mean = sh.eval_basis(d, 4).mean(axis=1)
    exact = sh.clamped_cosine_coeffs(n, 4)
    rel = np.linalg.norm(mean - exact, axis=1) / np.linalg.norm(exact[0])
    assert rel.mean() < 4e-3
    assert rel.max() < 1e-2


def test_lattice_is_low_discrepancy_compared_with_random():
    # Star discrepancy proxy: the worst error of anchored-box counts over a grid of boxes.
    s = 1024
    pts = sampling.fibonacci_lattice(s)
    rng = np.random.default_rng(0)
    rnd = rng.random((s, 2))
    edges = np.linspace(0.05, 1.0, 20)

    def worst(p):
        return max(abs(np.mean((p[:, 0] < a) & (p[:, 1] < b)) - a * b) for a in edges for b in edges)

    assert worst(pts) < 0.25 * worst(rnd)


def test_shifts_depend_only_on_seed_and_receiver_index():
    n = _normals(193)  # 7 special normals + 193 random ones
    ids = np.arange(1000, 1200)
    full = sampling.cosine_directions(n, ids, 32, seed=11)
    perm = np.random.default_rng(5).permutation(200)
    part = sampling.cosine_directions(n[perm[:37]], ids[perm[:37]], 32, seed=11)
    assert np.array_equal(part, full[perm[:37]])  # bit-identical for any subset and order
    other_seed = sampling.cosine_directions(n, ids, 32, seed=12)
    assert not np.any(np.all(other_seed == full, axis=(1, 2)))
    q, k = sampling.receiver_shifts(11, ids)
    assert np.all((q >= 0) & (q < sampling.SHIFT_LEVELS)) and np.unique(q).size == sampling.SHIFT_LEVELS
    assert np.unique(q * 65536 + k).size >= ids.size - 1  # shifts are (almost surely) distinct
    with pytest.raises(ValueError, match="receiver ids"):
        sampling.cosine_directions(n, ids[:10], 32, seed=11)


def test_hash_uniform_is_uniform():
    u = sampling.hash_uniform(0, np.arange(100000))
    hist = np.histogram(u, bins=10, range=(0, 1))[0]
    # Binomial counts of 10 000 have a standard deviation of 95; 5 sigma.
    assert np.all(np.abs(hist - 10000) < 475)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "8"])
def test_bad_sample_counts_are_refused(bad):
    with pytest.raises(ValueError, match="sample count"):
        sampling.fibonacci_lattice(bad)


def test_shift_levels_bound_the_local_table():
    assert sampling.shift_levels(256, 4) == sampling.SHIFT_LEVELS
    for samples, order in ((4096, 8), (16384, 16), (65536, 16)):
        levels = sampling.shift_levels(samples, order)
        assert levels >= 1 and (levels == 1 or levels * samples * order**2 <= sampling.TABLE_ELEMENTS)
    local = sampling.local_directions(64, 8)
    assert local.shape == (8, 64, 3)
    assert np.allclose(np.linalg.norm(local, axis=2), 1.0, atol=1e-15) and local[..., 2].min() >= 2.4e-4


def test_directions_do_not_depend_on_the_internal_blocks():
    n = _normals(13)  # 20 receivers: at 4096 samples the generator works on 8 receivers a block
    ids = np.arange(500, 520)
    together = sampling.cosine_directions(n, ids, 4096, seed=3)
    for r in (0, 7, 8, 19):
        alone = sampling.cosine_directions(n[r : r + 1], ids[r : r + 1], 4096, seed=3)
        assert np.array_equal(alone[0], together[r])
    d = together.astype(np.float64)
    assert np.all(np.abs(np.linalg.norm(d, axis=2) - 1.0) < 1e-6)  # unit to float32 round-off


def test_fibonacci_sphere_is_the_spherical_lattice():
    v = sampling.fibonacci_sphere(64)
    assert v.shape == (64, 3) and np.allclose(np.linalg.norm(v, axis=1), 1.0, rtol=0, atol=1e-15)
    k = np.arange(64) + 0.5
    assert np.array_equal(v[:, 2], 1.0 - 2.0 * k / 64.0)
    assert abs(v.mean(axis=0)).max() < 1e-2  # spread evenly
