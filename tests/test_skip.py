"""The skip rule's hemisphere test (core/skip.py) against its brute-force reference.

The test must be exact: a receiver is skipped only when no triangle vertex lies above its plane
``n·(q − p) > tol``. Every case compares ``HemisphereTest.empty`` with ``empty_brute`` receiver
by receiver, on convex parts (the certified shortcut), non-convex ones (the tree) and mixes.
"""

import numpy as np
import pytest

from prt_addon.core import skip
from prt_addon.core.transfer import bake_transfer

from meshes import closed_uv_sphere, floor, merge, uv_sphere  # scripts/meshes.py

TOL = 1e-5


@pytest.fixture(autouse=True, params=["tree", "convex parts", "as built"])
def path(request, monkeypatch):
    """Every case three times: the tree alone, the tree over the convex parts (found at once),
    and the test as built (small scenes compare with every point)."""
    if request.param != "as built":
        monkeypatch.setattr(skip, "BRUTE_WORK", 0)
        monkeypatch.setattr(skip, "PAIRS_PER_TRIANGLE", 0 if request.param == "convex parts" else 1 << 40)
    return request.param


def _check(p, n, t, normals=None, tol=TOL, receivers=None):
    """Both answers for every receiver (default: every vertex, its own normal); returns them."""
    ids = np.arange(p.shape[0]) if receivers is None else receivers
    nn = (n if normals is None else normals)[ids]
    nn = nn / np.linalg.norm(nn, axis=1)[:, None]
    test = skip.HemisphereTest(p, t, lambda: None)
    got = np.concatenate([test.empty(p[ids[s : s + 500]], nn[s : s + 500], tol, ids[s : s + 500])
                          for s in range(0, ids.size, 500)])
    used = np.unique(t)
    want = skip.empty_brute(p[used], p[ids], nn, tol)
    assert np.array_equal(got, want), np.flatnonzero(got != want)[:10]
    full = np.zeros_like(p)
    full[ids] = nn
    at = np.concatenate([test.empty_at(ids[s : s + 500], full, tol) for s in range(0, ids.size, 500)])
    assert np.array_equal(at, want)  # what the bake calls: its receivers by index, views when consecutive
    return test, got


def test_any_row_of_padded_masks():
    rng = np.random.default_rng(5)
    for width in (8, 16, 64):
        mask = rng.random((300, width)) < 0.02
        mask[:50] = False
        assert np.array_equal(skip._any_row(mask), mask.any(axis=1))


def _ellipsoid(rng, nu, nv):
    p, n, t = closed_uv_sphere(nu, nv, 1.0, (0.0, 0.0, 0.0))
    scale = rng.uniform(0.3, 2.0, size=3)
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q = (p * scale) @ rot.T + rng.uniform(-2, 2, size=3)
    m = (n / scale) @ rot.T
    return q, m / np.linalg.norm(m, axis=1)[:, None], t


def test_a_lone_convex_sphere_is_certified_and_every_vertex_skipped(path):
    p, n, t = closed_uv_sphere(64, 32, 1.0, (0.2, -0.1, 0.3))
    part, _, slack = skip.convex_parts(p, t)
    assert np.all(part == part[0]) and part[0] >= 0 and slack.max() < 1e-9
    test, got = _check(p, n, t)
    assert got.all()
    assert test.with_parts == (path == "convex parts")
    res = bake_transfer(p, n, t, order=3, samples=64)
    assert res.stats.rays == 0 and res.stats.skipped_receivers == p.shape[0]


@pytest.mark.parametrize("seed", range(6))
def test_random_ellipsoids_and_random_normals(seed):
    rng = np.random.default_rng(seed)
    parts = [_ellipsoid(rng, int(rng.integers(6, 40)), int(rng.integers(4, 20))) for _ in range(int(rng.integers(1, 4)))]
    p, n, t = merge(*parts)
    assert (skip.convex_parts(p, t)[0] >= 0).all()
    _check(p, n, t)
    # Normals near and far from the vertices' normal cones: inside, on its rim, outside.
    tilt = n + rng.normal(scale=rng.choice([1e-3, 0.05, 0.5, 3.0]), size=n.shape)
    _check(p, n, t, normals=tilt)


@pytest.mark.parametrize("seed", range(4))
def test_random_non_convex_shapes_fall_back_to_the_tree(seed):
    rng = np.random.default_rng(100 + seed)
    p, n, t = closed_uv_sphere(24, 12, 1.0, (0.0, 0.0, 0.0))
    bumpy = p * rng.uniform(0.8, 1.2, size=(p.shape[0], 1))
    assert not (skip.convex_parts(bumpy, t)[0] >= 0).any()
    _check(bumpy, n, t)
    _check(bumpy, n, t, normals=rng.normal(size=n.shape))


def test_two_spheres_a_floor_under_a_sphere_and_open_spheres():
    two = merge(closed_uv_sphere(48, 24, 1.0, (0, 0, 0)), closed_uv_sphere(48, 24, 1.0, (2.5, 0.3, 0.2)))
    _, got = _check(*two)
    assert 0 < got.sum() < got.size
    _check(*merge(floor(15, 6.0), closed_uv_sphere(32, 16, 0.5, (0.0, 0.0, 1.0))))
    _check(*merge(floor(15, 6.0), closed_uv_sphere(32, 16, 0.5, (0.0, 0.0, 0.5))))  # touching
    _check(*uv_sphere(32, 16, 1.0, (0, 0, 0)))  # poles of repeated vertices: open, not certified
    p, n, t = closed_uv_sphere(32, 16, 1.0, (0, 0, 0))
    _check(p, -n, t[:, ::-1])  # inward: every receiver sees the far side


def test_a_seam_of_split_vertices_is_welded():
    p, n, t = closed_uv_sphere(32, 16, 1.0, (0, 0, 0))
    # Split the vertices of one meridian (as split normals do): triangles west of it use copies.
    meridian = np.flatnonzero((np.abs(p[:, 1]) < 1e-12) & (p[:, 0] > 1e-9))
    copies = {int(v): p.shape[0] + k for k, v in enumerate(meridian)}
    p2, n2 = np.concatenate([p, p[meridian]]), np.concatenate([n, n[meridian]])
    t2 = t.copy()
    west = p[t].mean(axis=1)[:, 1] < 0
    for v, c in copies.items():
        t2[west & (t2 == v).any(axis=1)] = np.where(t2[west & (t2 == v).any(axis=1)] == v, c, t2[west & (t2 == v).any(axis=1)])
    part = skip.convex_parts(p2, t2)[0]
    assert (part >= 0).all()
    _, got = _check(p2, n2, t2)
    assert got.all()


def test_dents_bumps_and_the_tolerance_edge():
    p, n, t = closed_uv_sphere(40, 20, 1.0, (0, 0, 0))
    top = int(np.argmax(p[:, 2]))
    for delta in (-1e-9, 1e-9, -1e-6, 0.4 * TOL, 0.6 * TOL, 2 * TOL):
        q = p.copy()
        q[top] *= 1.0 + delta  # a dent (not convex there any more) or a bump over the others' planes
        _check(q, n, t)
    # A lone triangle exactly tol above a sphere's top receiver (exact binary values): not above;
    # one float step higher: above.
    tol = 0.5
    for z, empty in ((1.5, True), (np.nextafter(1.5, 2.0), False)):
        extra = (np.array([[5.0, 5.0, z], [6.0, 5.0, z], [5.0, 6.0, z]]), np.tile([0.0, 0.0, 1.0], (3, 1)),
                 np.array([[0, 1, 2]]))
        sp = closed_uv_sphere(16, 8, 1.0, (0.0, 0.0, 0.0))
        q, m, tt = merge(sp, extra)
        _, got = _check(q, m, tt, tol=tol, receivers=np.array([0]))
        assert got[0] == empty


def test_spheres_touching_at_a_vertex_and_a_pinched_pair():
    a = closed_uv_sphere(16, 8, 1.0, (0, 0, 0))
    b = closed_uv_sphere(16, 8, 1.0, (0, 0, 2.0))  # a's north pole is b's south pole
    _check(*merge(a, b))
    p, n, t = merge(a, b)  # one vertex for both poles: a pinch, not a 2-manifold
    north, south = int(np.argmax(a[0][:, 2])), a[0].shape[0] + int(np.argmin(b[0][:, 2]))
    t = np.where(t == south, north, t)
    assert not (skip.convex_parts(p, t)[0] >= 0).any()
    _check(p, n, t)


def test_bakes_are_bit_identical_whichever_path_the_test_takes():
    # Every path gives the same skipped set, so the same rays and the same bits.
    p, n, t = merge(floor(12, 5.0), closed_uv_sphere(40, 20, 0.5, (0.0, 0.0, 1.0)),
                    closed_uv_sphere(24, 12, 0.4, (1.5, 0.2, 0.6)))
    res = bake_transfer(p, n, t, order=3, samples=32, seed=2)
    assert res.stats.skipped_receivers > 0 and res.stats.rays > 0
    ref = _REFERENCE.setdefault("bake", res)
    assert res.stats.skipped_receivers == ref.stats.skipped_receivers and res.stats.rays == ref.stats.rays
    assert np.array_equal(res.transfer, ref.transfer) and np.array_equal(res.stderr, ref.stderr)


_REFERENCE = {}  # the first path's bake, compared with the others' in the same session
