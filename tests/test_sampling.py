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


def test_tangent_frames_are_orthonormal_and_right_handed_everywhere():
    n = _normals()
    t, b = sampling.tangent_frames(n)
    # float64 round-off: a few ulp.
    for u, v in ((t, t), (b, b)):
        assert np.allclose(np.einsum("ij,ij->i", u, v), 1.0, atol=1e-12)
    assert np.allclose(np.einsum("ij,ij->i", t, b), 0.0, atol=1e-12)
    assert np.allclose(np.einsum("ij,ij->i", t, n), 0.0, atol=1e-12)
    assert np.allclose(np.cross(t, b), n, atol=1e-12)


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
    s1, k = sampling.receiver_shifts(11, ids)
    assert np.unique(s1).size == ids.size and np.all((s1 >= 0) & (s1 < 1))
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


def test_directions_do_not_depend_on_the_internal_blocks():
    n = _normals(13)  # 20 receivers: at 4096 samples the generator works on 8 receivers a block
    ids = np.arange(500, 520)
    together = sampling.cosine_directions(n, ids, 4096, seed=3)
    for r in (0, 7, 8, 19):
        alone = sampling.cosine_directions(n[r : r + 1], ids[r : r + 1], 4096, seed=3)
        assert np.array_equal(alone[0], together[r])
    d = together.astype(np.float64)
    assert np.all(np.abs(np.linalg.norm(d, axis=2) - 1.0) < 1e-6)  # unit to float32 round-off
