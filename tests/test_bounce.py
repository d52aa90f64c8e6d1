"""Direct-to-indirect bounce operator (issue 12): construction, series, clustering, furnace (no bpy)."""

import numpy as np

from prt_addon.core import bounce, shells
from test_shells import grid, join  # noqa: F401  (tests/ is on sys.path via conftest's rootdir)


def dense(op):
    m = np.zeros((op.receivers.size, op.n_vertices))
    rows = np.repeat(np.arange(op.receivers.size), np.diff(op.indptr))
    np.add.at(m, (rows, op.indices), op.data.astype(np.float64))
    return m


def test_entries_are_barycentrics_times_albedo_times_weight():
    tris = np.array([[0, 1, 2], [1, 2, 3]])
    op = bounce.build_operator([5], [0, 0], [0, 1], [0.2, 0.5], [0.3, 0.25], 0.5, tris, [0.8, 0.4], 6)
    m = dense(op)
    expect = np.zeros(6)
    expect[[0, 1, 2]] += 0.5 * 0.8 * np.array([0.5, 0.2, 0.3])
    expect[[1, 2, 3]] += 0.5 * 0.4 * np.array([0.25, 0.5, 0.25])
    assert np.allclose(m[0], expect, atol=1e-7)
    assert op.indices.size == 4  # merged duplicates


def random_operator(rng, v=40, hits=600):
    tris = rng.integers(0, v, size=(30, 3))
    rows = rng.integers(0, v, size=hits)
    u = rng.uniform(0, 0.5, hits)
    w = rng.uniform(0, 0.5, hits)
    return bounce.build_operator(np.arange(v), rows, rng.integers(0, 30, hits), u, w, 1.0 / 64, tris,
                                 rng.uniform(0.2, 0.9, 30), v)


def test_series_matches_dense_powers():
    rng = np.random.default_rng(1)
    op = random_operator(rng)
    m = dense(op)
    e = rng.uniform(size=(40, 3))
    expect = m @ e + m @ (m @ e) + m @ (m @ (m @ e))
    assert np.allclose(bounce.bounce_light(op, e, 3), expect, rtol=1e-5, atol=1e-7)


def test_one_cluster_per_vertex_is_exact():
    rng = np.random.default_rng(2)
    op = random_operator(rng)
    e = rng.uniform(size=(40, 3))
    clustered = bounce.ClusteredBounce(op, np.arange(40), bounces=4)
    assert np.allclose(bounce.bounce_light(clustered, e, 4), bounce.bounce_light(op, e, 4), rtol=1e-5, atol=1e-7)


def test_uniform_light_is_exact_for_any_clustering():
    rng = np.random.default_rng(3)
    op = random_operator(rng)
    e = np.ones((40, 1))
    clustered = bounce.ClusteredBounce(op, rng.integers(0, 7, 40), bounces=1)
    assert np.allclose(clustered.apply(e), op.apply(e), rtol=1e-5)


def closed_box(cuts=6):
    """A closed unit cube of six grids, normals inwards."""
    parts = []
    for axis in range(3):
        for side in (0, 1):
            p, n, t = grid(1.0, cuts)
            p = p[:, [0, 1, 2]]
            p[:, 2] = 0.5 if side else -0.5
            n = np.tile([0.0, 0.0, -1.0 if side else 1.0], (p.shape[0], 1))
            perm = [(0, 1, 2), (1, 2, 0), (2, 0, 1)][axis]
            p, n = p[:, np.argsort(perm)], n[:, np.argsort(perm)]
            parts.append((p, n, t))
    return join(*parts)


def test_furnace_inside_a_closed_box():
    """Every ray hits a front face: with E = 1 everywhere, bounce b adds exactly ρ^b."""
    p, n, t = closed_box()
    rho = 0.7
    samples = 64
    recs = list(shells.trace_hits(p, n, t, samples, seed=0))
    assert all(np.all(r["front"]) for r in recs)
    op = bounce.operator_from_hits(recs, np.arange(p.shape[0]), samples, t, np.full(t.shape[0], rho), p.shape[0])
    e = np.ones((p.shape[0], 1))
    for b in (1, 2, 5):
        expect = sum(rho**k for k in range(1, b + 1))
        assert np.allclose(bounce.bounce_light(op, e, b), expect, rtol=1e-5)
        clustered = bounce.ClusteredBounce(op, bounce.cluster_ids(p, n, 0.3), bounces=b)
        assert np.allclose(clustered.apply(e), expect, rtol=1e-4)
        interp = bounce.InterpolatedBounce(clustered, p, n, 0.3)
        assert np.allclose(interp.apply(e), expect, rtol=1e-4)


def test_source_subset_is_exact_for_light_uniform_per_cluster():
    rng = np.random.default_rng(5)
    op = random_operator(rng)
    ids = rng.integers(0, 6, 40)
    full = bounce.ClusteredBounce(op, ids, bounces=3)
    sub = bounce.ClusteredBounce(op, ids, bounces=3, per_cluster=2)
    assert sub.source_vertices.size <= 12
    e = rng.uniform(size=6)[ids][:, None]  # constant within each cluster
    assert np.allclose(sub.apply_sources(e[sub.source_vertices]), full.apply(e), rtol=1e-5)


def open_box(cuts=6):
    """Floor and four walls of a unit box, normals inwards, open at the top."""
    p, n, t = closed_box(cuts)
    # closed_box's sixth part is the top (z = +0.5, normal −z): drop it
    per = (cuts + 1) ** 2
    keep_v = np.ones(p.shape[0], dtype=bool)
    top = [i for i in range(6) if np.allclose(n[i * per], [0, 0, -1])][0]
    keep_v[top * per:(top + 1) * per] = False
    keep_t = keep_v[t].all(axis=1)
    new = np.cumsum(keep_v) - 1
    return p[keep_v], n[keep_v], new[t[keep_t]]


def test_d2i_equals_interreflected_transfer_for_a_distant_light():
    """Same seed, same rays: for one distant light, F-bounces of T·L are (T_inter − T_shadowed)·L
    (the bake's bounce is the same linear operator on transfer vectors), up to F's float32."""
    from prt_addon.core import sh
    from prt_addon.core.transfer import bake_transfer

    p, n, t = open_box()
    order, samples, seed, bounces = 4, 64, 7, 3
    albedo = np.full(t.shape[0], 0.6)
    kw = dict(order=order, samples=samples, seed=seed)
    shadowed = bake_transfer(p, n, t, **kw).transfer
    inter = bake_transfer(p, n, t, kind="INTERREFLECTED", bounces=bounces, albedo=albedo,
                          min_bounce_fraction=0.0, **kw).transfer
    light = sh.sphere_light_coeffs(np.array([0.3, -0.2, 0.9]), 0.3, order, radiance=5.0)
    recs = shells.trace_hits(p, n, t, samples, seed=seed, order=order)
    op = bounce.operator_from_hits(recs, np.arange(p.shape[0]), samples, t, albedo, p.shape[0])
    b = bounce.bounce_light(op, shadowed @ light, bounces)[:, 0]
    expect = (inter - shadowed) @ light
    assert np.max(np.abs(b - expect)) < 1e-5 * np.max(np.abs(expect))
