"""Area lights (core/light_shapes.py): exact polygon SH against brute-force quadrature, the
Blender conventions (shapes, units, one-sided emission, spread) and, marked slow, Cycles itself."""

import math

import numpy as np
import pytest

from prt_addon.core import light_shapes as LS
from prt_addon.core import sh

UP = np.array([0.0, 0.0, 1.0])


def plane(xy):
    xy = np.asarray(xy, dtype=float)
    return np.c_[xy, np.zeros(len(xy))]


SQUARE = plane([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
TRIANGLE = plane([[0.0, 0.0], [1.0, 0.0], [0.2, 0.7]])
PENTAGON = plane([[0.0, -0.6], [0.7, -0.2], [0.5, 0.5], [-0.3, 0.6], [-0.6, 0.0]])  # irregular, convex
THIN = plane([[-0.5, -1e-4], [0.5, -1e-4], [0.5, 1e-4], [-0.5, 1e-4]])  # 5000 : 1

POINTS = {
    "above": [0.0, 0.0, 1.0],
    "near": [0.3, -0.2, 0.05],
    "far": [40.0, 25.0, 30.0],
    "oblique": [2.0, 1.0, 0.1],
    "grazing_inside": [0.1, 0.2, 1e-3],
    "grazing_outside": [0.7, 0.2, 1e-4],
    "hair_above": [0.2, 0.1, 1e-6],
}


def rel_err(got, ref):
    return float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))


@pytest.mark.parametrize("name,poly", [("square", SQUARE), ("triangle", TRIANGLE), ("pentagon", PENTAGON)])
@pytest.mark.parametrize("where", list(POINTS))
def test_polygon_sh_matches_solid_angle_quadrature(name, poly, where):
    # The reference shares no maths with the recurrence: Gauss–Legendre over the spherical
    # triangles of the polygon (central projection, smooth integrand). Measured worst over these
    # 21 cases: 1.3e-12 (order 3), 2.1e-12 (8), 8.7e-12 (16), 1.4e-11 (20).
    p = np.array([POINTS[where]])
    for order, tol in ((1, 1e-10), (3, 1e-10), (8, 1e-10), (16, 1e-9), (20, 1e-8)):
        got = LS.polygon_sh(poly, UP, p, order)[0]
        ref = LS.polygon_quadrature(poly, UP, p, order, nodes=48)[0]
        assert rel_err(got, ref) < tol, (name, where, order, rel_err(got, ref))


def test_very_thin_polygon():
    # A 5000:1 sliver: the boundary terms (∝ Σ Θ_e) cancel to a solid angle ~1e-4 of them, so the
    # recurrence keeps ~1e-12 relative above it and ~1e-8 (order 8) seen edge-on from 1e-6 above
    # its plane; 3e-7 at order 20 there. Stated in docs/light_types.md.
    for where, tol8 in (("above", 1e-10), ("near", 1e-10), ("oblique", 1e-8), ("hair_above", 1e-7)):
        p = np.array([POINTS[where]])
        got = LS.polygon_sh(THIN, UP, p, 8)[0]
        ref = LS.polygon_quadrature(THIN, UP, p, 8, nodes=48)[0]
        assert rel_err(got, ref) < tol8, (where, rel_err(got, ref))


def test_surface_integral_with_scipy_dblquad():
    # Independent of both: scipy's adaptive dblquad on the light's surface, Jacobian cos θ_l / r².
    integrate = pytest.importorskip("scipy.integrate")
    rect = plane([[-0.6, -0.25], [0.6, -0.25], [0.6, 0.25], [-0.6, 0.25]])
    p = np.array([0.4, -0.3, 0.7])
    got = LS.polygon_sh(rect, UP, p[None], 3)[0]
    for i in range(9):
        def f(y, x, i=i):
            d = np.array([x, y, 0.0]) - p
            r = math.sqrt(d @ d)
            return sh.eval_basis(d, 3)[i] * p[2] / r**3
        val, _ = integrate.dblquad(f, -0.6, 0.6, -0.25, 0.25, epsabs=1e-13, epsrel=1e-12)
        assert got[i] == pytest.approx(val, rel=1e-9, abs=1e-12)


def test_solid_angle_and_irradiance_closed_forms():
    # A rectangle a × b centred under a point at distance d: Ω = 4 asin(ab / √((a²+4d²)(b²+4d²))).
    a, b, d = 1.2, 0.5, 0.8
    rect = plane([[-a / 2, -b / 2], [a / 2, -b / 2], [a / 2, b / 2], [-a / 2, b / 2]])
    omega = LS.polygon_solid_angle(rect, UP, [[0.0, 0.0, d]])
    assert omega == pytest.approx(4 * math.asin(a * b / math.sqrt((a * a + 4 * d * d) * (b * b + 4 * d * d))), rel=1e-14)
    # l = 0 is the solid angle; l = 1 is the irradiance vector: E(n) = √(4π/3) · (n · (y_1 coefficients)).
    p = np.array([[0.3, 0.1, 0.9]])
    c = LS.polygon_sh(rect, UP, p, 2)[0]
    assert c[0] * math.sqrt(4 * math.pi) == pytest.approx(LS.polygon_solid_angle(rect, UP, p)[0], rel=1e-14)
    # n·ω = (−n_y y_1,−1 + n_z y_1,0 − n_x y_1,1)/√(3/4π): a receiver facing down, light below.
    n = np.array([0.2, -0.1, -1.0]) / math.sqrt(1.05)
    e_sh = (-n[1] * c[1] + n[2] * c[2] - n[0] * c[3]) / math.sqrt(3 / (4 * math.pi))
    assert LS.polygon_irradiance(rect, UP, p, n[None])[0] == pytest.approx(e_sh, rel=1e-12)


def test_one_sided_and_winding():
    p_front = np.array([[0.1, 0.2, 0.5]])
    ref = LS.polygon_sh(SQUARE, UP, p_front, 6)
    np.testing.assert_array_equal(LS.polygon_sh(SQUARE[::-1], UP, p_front, 6), ref)  # winding is irrelevant
    assert not np.any(LS.polygon_sh(SQUARE, UP, [[0.1, 0.2, -0.5]], 6))  # behind the emitting side
    assert not np.any(LS.polygon_sh(SQUARE, UP, [[0.1, 0.2, 0.0], [3.0, 0.0, 0.0]], 6))  # in its plane
    assert not np.any(LS.polygon_sh(SQUARE, -UP, p_front, 6))  # flipped emitter
    back = LS.polygon_sh(SQUARE, -UP, [[0.1, 0.2, -0.5]], 6)[0]
    # mirror symmetry z → −z: y_lm(x, y, −z) = (−1)^(l+m) y_lm(x, y, z)
    l, m = sh.band_of(6), np.concatenate([np.arange(-k, k + 1) for k in range(6)])
    np.testing.assert_allclose(back, ref[0] * (-1.0) ** (l + m), rtol=1e-12, atol=1e-15)


def test_continuous_towards_the_plane():
    # Approaching the plane above the polygon, the spherical polygon tends to the hemisphere
    # (a cap of 90°); outside the polygon it tends to zero.
    order = 6
    hemi = 2 * math.pi * sh.cap_zonal(np.array([1.0 - 1e-16]), order)[0][sh.band_of(order)] * sh.eval_basis(-UP, order)
    for h in (1e-3, 1e-6, 1e-9):
        c = LS.polygon_sh(SQUARE, UP, [[0.05, -0.1, h]], order)[0]
        assert np.max(np.abs(c - hemi)) < 5 * h * 10
        out = LS.polygon_sh(SQUARE, UP, [[1.5, 0.3, h]], order)[0]
        assert np.max(np.abs(out)) < 10 * h
        assert np.all(np.isfinite(c)) and np.all(np.isfinite(out))


def test_rotation_covariance_and_vectorisation():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    pts = rng.uniform(-1.0, 1.0, size=(200, 3)) + [0.0, 0.0, 1.2]
    order = 7
    ref = LS.polygon_sh(PENTAGON, UP, pts, order)
    got = LS.polygon_sh(PENTAGON @ q.T + [1.0, 2.0, 3.0], q @ UP, pts @ q.T + [1.0, 2.0, 3.0], order, chunk=37)
    np.testing.assert_allclose(got, sh.rotate(ref, q, order), rtol=1e-9, atol=1e-12)
    one = np.stack([LS.polygon_sh(PENTAGON, UP, p[None], order)[0] for p in pts[:5]])
    np.testing.assert_allclose(ref[:5], one, rtol=1e-13, atol=1e-15)


def test_far_light_is_a_point_of_its_area():
    # From 1e3 sizes away the polygon is a point of solid angle A cos θ_l / r².
    p = np.array([[600.0, -300.0, 800.0]])
    order = 5
    d = -p[0]
    r = np.linalg.norm(d)
    ref = 1.0 * (p[0, 2] / r) / r**2 * sh.eval_basis(d, order)
    np.testing.assert_allclose(LS.polygon_sh(SQUARE, UP, p, order)[0], ref, rtol=2e-6, atol=2e-6 * abs(ref[0]))


def test_disk_polygon_error_vs_sides():
    # On the axis a disk is a spherical cap (tan α = R/h): the equal-area K-gon converges as K⁻⁴.
    order, h, radius = 8, 0.5, 0.5
    x = radius / math.hypot(radius, h)
    cap = 2 * math.pi * sh.cap_zonal(np.array([x]), order)[0][sh.band_of(order)] * sh.eval_basis(-UP, order)
    errs = []
    for k in (8, 16, 32, 64):
        poly = plane(LS.ellipse_polygon(1.0, 1.0, k))
        errs.append(rel_err(LS.polygon_sh(poly, UP, [[0.0, 0.0, h]], order)[0], cap))
    assert errs[-1] < 5e-7  # 64 sides, the default
    for a, b in zip(errs, errs[1:]):
        assert 12 < a / b < 20  # ×16 per doubling


def test_blender_area_shapes():
    m = np.eye(4)
    m[:3, 3] = (1.0, 2.0, 3.0)
    for shape, area in (("SQUARE", 4.0), ("RECTANGLE", 2.0), ("DISK", math.pi), ("ELLIPSE", math.pi / 2)):
        verts, normal, a = LS.area_light_polygon(shape, 2.0, 1.0, m)
        assert a == pytest.approx(area, rel=1e-14)
        np.testing.assert_allclose(normal / np.linalg.norm(normal), [0.0, 0.0, -1.0])  # emits along −Z
        assert np.allclose(verts[:, 2], 3.0)
        if shape in ("DISK", "ELLIPSE"):  # equal-area polygon
            xy = verts[:, :2] - (1.0, 2.0)
            poly_area = 0.5 * abs(np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1]))
            assert poly_area == pytest.approx(area, rel=1e-12)
    # Object scale scales the light, and the power is spread over the scaled area.
    ms = np.diag([2.0, 3.0, 1.0, 1.0])
    assert LS.area_light_polygon("SQUARE", 1.0, 1.0, ms)[2] == pytest.approx(6.0)
    light = LS.AreaLight(ms, "SQUARE", 1.0, power=60.0, color=(1.0, 0.5, 0.0))
    np.testing.assert_allclose(light.radiance, np.array([1.0, 0.5, 0.0]) * 60.0 / (math.pi * 6.0))


def test_area_light_irradiance_is_power_over_pi_area():
    # A facing receiver d below a tiny square of power P receives E = L_e A / d² = P/(π d²), read
    # from band 1 (E = n·(irradiance vector), n·ω = y_1,0 / √(3/4π) for n = +z).
    for size in (1e-3, 0.0):  # 0: the point limit used for a zero-size light
        m = np.eye(4)
        m[:3, 3] = (0.0, 0.0, 2.0)
        light = LS.AreaLight(m, "SQUARE", size, power=100.0)
        c = LS.area_light_sh(light, [[0.0, 0.0, 0.0]], 2)[0, :, 0]
        assert c[2] / math.sqrt(3 / (4 * math.pi)) == pytest.approx(100.0 / (math.pi * 4.0), rel=1e-6)


@pytest.mark.parametrize("size", [0.0, 1e-12, 1e4])
def test_area_light_extremes_finite(size):
    m = np.eye(4)
    m[:3, 3] = (0.3, 0.0, 1.0)
    pts = [[0.0, 0.0, 0.0], [0.3, 0.0, 1.0], [5.0, 0.0, 1.0], [0.0, 0.0, 3.0], [1e6, 0.0, 0.0]]
    for power in (0.0, -50.0, 1e30):
        for shape in LS.AREA_SHAPES:
            light = LS.AreaLight(m, shape, size, size * 0.5, power=power)
            c = LS.area_light_sh(light, pts, 6)
            assert np.all(np.isfinite(c)) and np.all(np.isfinite(c.astype(np.float32)))
            assert not np.any(c[3])  # above the light: behind its emitting side
            if power == 0.0:
                assert not np.any(c)
            if power < 0.0:
                assert c[0, 0, 0] < 0.0


@pytest.mark.parametrize("spread_deg", [180.0, 120.0, 90.0, 30.0, 1.0, 1e-3, 0.0])
def test_spread_keeps_power(spread_deg):
    s = math.radians(spread_deg)
    t, w = np.polynomial.legendre.leggauss(400)
    half = min(s / 2, math.pi / 2)
    if half == 0.0:
        assert np.all(np.isfinite(LS.area_spread_factor(np.array([1.0, 0.5]), s)))
        return
    theta = 0.5 * half * (t + 1)
    g = LS.area_spread_factor(np.cos(theta), s)
    power = 2 * math.pi * np.sum(0.5 * half * w * g * np.cos(theta) * np.sin(theta))
    assert power == pytest.approx(math.pi, rel=1e-6)
    assert LS.area_spread_factor(np.array([-0.5, 0.0]), s).tolist() == [0.0, 0.0]


def test_spread_180_equals_closed_form_and_narrow_spread_quadrature():
    m = np.eye(4)
    m[:3, 3] = (0.0, 0.0, 1.0)
    pts = np.array([[0.0, 0.0, 0.0], [0.4, 0.3, 0.0], [2.0, 0.0, 0.0]])
    wide = LS.AreaLight(m, "SQUARE", 0.8, power=100.0)
    ref = LS.area_light_sh(wide, pts, 5)
    quad = LS.polygon_quadrature(*wide.polygon()[:2], pts, 5, nodes=32) * wide.radiance[0]
    np.testing.assert_allclose(ref[:, :, 0], quad, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    narrow = LS.AreaLight(m, "SQUARE", 0.8, power=100.0, spread=math.radians(60.0))
    c = LS.area_light_sh(narrow, pts, 5, nodes=32)
    assert np.all(np.isfinite(c))
    # 2 m off to the side the ray leaves the light at ~63° > 30°: dark; right under it brighter
    assert abs(c[2, 0, 0]) < 1e-3 * abs(c[0, 0, 0]) and c[0, 0, 0] > ref[0, 0, 0]


def test_axes_conditioning_and_cost():
    for order, worst in ((4, 20.0), (8, 40.0), (16, 300.0), (20, 600.0)):
        axes, inverses, cond = LS.polygon_axes(order)
        assert axes.shape == (2 * order - 1, 3) and cond < worst
        assert len(inverses) == order
    ops = LS.area_light_node_ops(6, 4)
    assert ops["axes"] == 11 and ops["scalar_ops"] > 1000


# --------------------------------------------------------------------------- Cycles (slow)


@pytest.mark.slow
@pytest.mark.parametrize("shape", LS.AREA_SHAPES)
def test_area_units_match_cycles(shape):
    # Cycles DIFFUSE bake (colour pass off: Σ L_i T_i) of an unoccluded floor under a tilted Area
    # light of 1000 W, 1 m (× 0.5 m): measured 0.07–0.2 % relative RMS at 256 samples.
    import bpy
    import scenes

    scene = scenes.reset()
    scenes.zero_world(scene)
    floor = scenes.add_grid(scene, "Floor", 4.0, 16)
    scenes.set_albedo(floor, 0.8)
    data = bpy.data.lights.new("Area", "AREA")
    data.energy, data.shape, data.size, data.size_y = 1000.0, shape, 1.0, 0.5
    ob = bpy.data.objects.new("Area", data)
    ob.location, ob.rotation_euler = (0.2, 0.1, 1.0), (0.3, 0.2, 0.5)
    scene.collection.objects.link(ob)
    bpy.context.view_layer.update()
    got = scenes.cycles_diffuse_bake(scene, [floor], samples=128)["Floor"][:, 0]
    light = LS.AreaLight(np.array(ob.matrix_world), shape, 1.0, 0.5, power=1000.0, sides=256)
    verts, normal, _ = light.polygon()
    pts = scenes.vertex_positions(floor)
    ref = light.radiance[0] * LS.polygon_irradiance(verts, normal, pts, np.tile(UP, (len(pts), 1))) / math.pi
    err = float(np.sqrt(np.mean(((got - ref) / ref) ** 2)))
    assert err < 0.01, err
    ob.rotation_euler = (0.3 + math.pi, 0.2, 0.5)  # now emitting upwards: the floor is dark
    bpy.context.view_layer.update()
    assert not np.any(scenes.cycles_diffuse_bake(scene, [floor], samples=4)["Floor"])


def test_equivalent_cap_keeps_solid_angle_and_irradiance_direction():
    m = np.eye(4)
    m[:3, :3] = [[0.9, 0.0, 0.2], [0.0, 1.0, 0.0], [-0.2, 0.0, 0.9]] / np.linalg.norm([0.9, 0.2])
    m[:3, 3] = (0.3, -0.2, 1.0)
    light = LS.AreaLight(m, "RECTANGLE", 1.0, 0.5, power=200.0)
    pts = np.random.default_rng(4).uniform(-2, 2, size=(40, 3)) * [1, 1, 0]
    exact = LS.area_light_sh(light, pts, 4)[:, :, 0]
    cap = LS.area_light_cap_sh(light, pts, 4)[:, :, 0]
    np.testing.assert_allclose(cap[:, 0], exact[:, 0], rtol=1e-12)  # band 0: the solid angle
    v_exact, v_cap = exact[:, [3, 1, 2]], cap[:, [3, 1, 2]]  # (−x, −y, z)-ordered band 1
    cosang = np.einsum("nk,nk->n", v_exact, v_cap) / np.linalg.norm(v_exact, axis=1) / np.linalg.norm(v_cap, axis=1)
    np.testing.assert_allclose(cosang, 1.0, atol=1e-12)  # band 1: the irradiance direction
    behind = LS.area_light_cap_sh(light, [[0.3, -0.2, 3.0]], 4)
    assert not np.any(behind)
    # far away, both approximations agree with the exact projection
    far = np.array([[30.0, 10.0, -20.0]])
    for method in ("vector", "centre"):
        c = LS.area_light_cap_sh(light, far, 4, method)[0, :, 0]
        e = LS.area_light_sh(light, far, 4)[0, :, 0]
        assert rel_err(c, e) < 1e-3


def test_mirrored_light_still_emits_along_its_minus_z():
    m = np.diag([-1.0, 1.0, 1.0, 1.0])  # negative scale on x: a mirror
    m[:3, 3] = (0.0, 0.0, 1.0)
    verts, normal, area = LS.area_light_polygon("RECTANGLE", 1.0, 0.5, m)
    assert normal[2] < 0 and area == pytest.approx(0.5)
    light = LS.AreaLight(m, "RECTANGLE", 1.0, 0.5, power=10.0)
    assert LS.area_light_sh(light, [[0.0, 0.0, 0.0]], 2)[0, 0, 0] > 0
    assert not np.any(LS.area_light_sh(light, [[0.0, 0.0, 2.0]], 2))


def test_cap_with_spread_is_right_far_from_the_light():
    m = np.eye(4)
    m[:3, 3] = (0.0, 0.0, 4.0)
    light = LS.AreaLight(m, "SQUARE", 1.0, power=100.0, spread=math.radians(120.0))
    pts = np.c_[np.linspace(-3, 3, 13), np.zeros(13), np.zeros(13)]
    t = sh.clamped_cosine_coeffs(np.tile(UP, (13, 1)), 6)
    exact = np.einsum("nc,nc->n", t, LS.area_light_sh(light, pts, 6)[:, :, 0])
    cap = np.einsum("nc,nc->n", t, LS.area_light_cap_sh(light, pts, 6)[:, :, 0])
    # measured 2.6 % on this line (1 % over a 6 m floor grid, docs/light_types.md)
    assert np.sqrt(np.mean((cap - exact) ** 2) / np.mean(exact**2)) < 0.04
