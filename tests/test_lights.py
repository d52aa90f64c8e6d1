"""Light units and SH projections (core/lights.py) against closed forms, plus issue 7 extremes."""

import math

import numpy as np
import pytest

from prt_addon.core import lights, sh

RNG = np.random.default_rng(7)


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def test_sphere_light_equals_sh_core_formula():
    # The factorisation A·f_l·y_lm must be the core's 2π L_e I_l y_lm with L_e = cP/(4π²r²).
    light = lights.SphereLight((0.3, -0.2, 2.0), radius=0.4, power=750.0, color=(1.0, 0.5, 0.25))
    pts = RNG.normal(size=(50, 3))
    got = lights.sphere_light_sh(light, pts, 6)
    d = light.position - pts
    x = light.radius / np.linalg.norm(d, axis=1)
    le = lights.point_radiance(750.0, 0.4, (1.0, 0.5, 0.25))
    ref = sh.sphere_light_coeffs(d, x, 6)[:, :, None] * le[None, None, :]
    # float64 round-off of the two algebraically equal forms.
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_point_light_irradiance_and_point_limit():
    # Radius 0: a delta of irradiance P/(4π d²) at distance d: L_lm = c·P/(4π d²) y_lm(ω̂).
    p = np.array([[0.0, 0.0, 0.0]])
    light = lights.SphereLight((0.0, 0.0, 2.0), radius=0.0, power=1000.0)
    got = lights.sphere_light_sh(light, p, 5)[0, :, 0]
    ref = 1000.0 / (4 * math.pi * 4.0) * sh.eval_basis([0.0, 0.0, 1.0], 5)
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    # A facing receiver's irradiance from a finite sphere is exactly L_e π sin²α = P/(4π d²):
    # the l=0 part of f is I_0/x², so the total emitted solid-angle flux is finite and right.
    for r in (1e-9, 1e-3 * 2.0, 0.5, 1.9):
        big = lights.SphereLight((0.0, 0.0, 2.0), radius=r, power=1000.0)
        c00 = lights.sphere_light_sh(big, p, 1)[0, 0, 0]
        x = r / 2.0
        flux_exact = lights.point_radiance(1000.0, r)[0] * 2 * math.pi * (1 - math.sqrt(1 - x * x)) if r > 1e-6 \
            else 1000.0 / (4 * math.pi * 4.0)
        # Relative 1e-9: the textbook 1-√(1-x²) loses digits at x = 1e-3; the core does not.
        assert c00 * math.sqrt(4 * math.pi) == pytest.approx(flux_exact, rel=1e-9)


@pytest.mark.parametrize("radius_over_d", [0.0, 1e-9, 1e-3, 0.5, 1.0 - 1e-12, 1.0, 2.0])
def test_sphere_light_extremes_finite(radius_over_d):
    d = 3.0
    for power in (0.0, 1.0, 1e30):
        for color in ((0, 0, 0), (1, 1, 1)):
            light = lights.SphereLight((0.0, 0.0, d), radius=radius_over_d * d, power=power, color=color)
            c = lights.sphere_light_sh(light, [[0, 0, 0], [0, 0, d], [1e6, 0, 0]], 8)
            assert np.all(np.isfinite(c)) and np.all(np.isfinite(c.astype(np.float32)))
            if power == 0.0 or color == (0, 0, 0):
                assert not np.any(c)


def test_sphere_light_continuous_in_radius_and_distance():
    pts = np.array([[0.0, 0.0, 0.0]])
    base = lights.sphere_light_sh(lights.SphereLight((0, 0, 1.0), radius=0.0), pts, 7)
    tiny = lights.sphere_light_sh(lights.SphereLight((0, 0, 1.0), radius=1e-9), pts, 7)
    # Radius 1e-9 of the distance differs from the point limit by O(x²) = 1e-18.
    np.testing.assert_allclose(tiny, base, rtol=1e-12)
    # Approaching contact from outside (x → 1⁻) the cap tends to the hemisphere I_l(0); the
    # difference is O(cos α) = O(√(2(1-x))) ≈ 1.4e-5 here, so 1e-4 of the l=0 term.
    near = lights.sphere_light_sh(lights.SphereLight((0, 0, 1.0), radius=1.0 - 1e-10), pts, 7)
    hemi = 2 * math.pi * sh.cap_zonal(np.array([1.0 - 1e-15]), 7)[0] * lights.point_radiance(1000.0, 1.0)[0]
    ref = hemi[sh.band_of(7)] * sh.eval_basis([0, 0, 1.0], 7)
    np.testing.assert_allclose(near[0, :, 0], ref, rtol=1e-4, atol=1e-4 * abs(ref[0]))


def test_inside_light_is_uniform_radiance():
    # A receiver inside the sphere sees L_e everywhere: only L_00 = L_e √(4π), even at the centre.
    for pos in ((0, 0, 0.1), (0, 0, 0.0)):
        light = lights.SphereLight(pos, radius=0.5, power=200.0, color=(0.2, 1.0, 0.0))
        c = lights.sphere_light_sh(light, [[0, 0, 0]], 5)[0]
        le = lights.point_radiance(200.0, 0.5, (0.2, 1.0, 0.0))
        np.testing.assert_allclose(c[0], le * math.sqrt(4 * math.pi), rtol=1e-12)
        assert not np.any(c[1:])


def test_receiver_at_radius_zero_light_is_finite():
    light = lights.SphereLight((1.0, 2.0, 3.0), radius=0.0, power=1e6)
    c = lights.sphere_light_sh(light, [[1.0, 2.0, 3.0]], 6)
    assert np.all(np.isfinite(c.astype(np.float32)))
    assert c[0, 0, 0] > 0


def test_far_light_falls_off_as_inverse_square():
    pts = np.zeros((1, 3))
    near = lights.sphere_light_sh(lights.SphereLight((0, 0, 1.0), radius=0.0), pts, 3)
    far = lights.sphere_light_sh(lights.SphereLight((0, 0, 1e6), radius=0.1), pts, 3)
    np.testing.assert_allclose(far * 1e12, near, rtol=1e-12)


@pytest.mark.parametrize("angle", [0.0, math.radians(0.526), math.radians(30.0), math.pi])
def test_sun_normalisation(angle):
    s = 3.5
    sun = lights.SunLight(unit([0.3, -0.4, 1.0]), angle=angle, strength=s, color=(1.0, 0.5, 0.0))
    c = lights.sun_sh(sun, 6)
    x = min(math.sin(angle / 2), 1 - 1e-12)
    # Total ∫ L dω of a cap of radiance S/(π x²): 2 S (1 - cos α)/x²; point limit: S.
    total = s if x == 0 else s / (math.pi * x * x) * 2 * math.pi * (x * x / (1 + math.sqrt(1 - x * x)))
    np.testing.assert_allclose(c[0] * math.sqrt(4 * math.pi), [total, total / 2, 0.0], rtol=1e-12)
    if angle == 0.0:
        # A delta of irradiance S towards the sun.
        np.testing.assert_allclose(c[:, 0], s * sh.eval_basis(sun.direction, 6), rtol=1e-12)


def test_sun_irradiance_on_facing_surface_converges_to_strength():
    # Σ T_i L_i = E/π for a receiver facing a 30° sun, at high order (truncation error ~ n^-1.5;
    # at order 40 it is below 0.5 %).
    sun = lights.SunLight([0, 0, 1.0], angle=math.radians(30), strength=2.0)
    order = 40
    t = sh.clamped_cosine_coeffs([0, 0, 1.0], order)
    e = math.pi * float(t @ lights.sun_sh(sun, order)[:, 0])
    assert e == pytest.approx(2.0, rel=5e-3)


def test_world_constant_shades_to_its_colour():
    c = lights.world_sh((0.2, 0.4, 0.6), 2.0, 5)
    n = RNG.normal(size=(20, 3))
    v = sh.clamped_cosine_coeffs(n, 5) @ c
    np.testing.assert_allclose(v, np.tile([0.4, 0.8, 1.2], (20, 1)), rtol=1e-12)


def test_equirect_weights_and_constant_image():
    w = lights.equirect_solid_angles(32, 64)
    assert w.sum() == pytest.approx(4 * math.pi, rel=1e-13)
    img = np.ones((32, 64, 4)) * [0.5, 1.0, 2.0, 1.0]
    c = lights.equirect_sh(img, 4)
    np.testing.assert_allclose(c[0], np.array([0.5, 1.0, 2.0]) * math.sqrt(4 * math.pi), rtol=1e-13)
    # Midpoint rule in elevation: the zonal l=2 leak is O(1/H²) ≈ 1e-3 of L_00 at H = 32.
    assert np.abs(c[1:]).max() < 2e-3 * c[0].max()


def test_equirect_recovers_a_basis_function_and_mapping_rotation():
    h, w = 96, 192
    dirs = lights.equirect_directions(h, w).reshape(-1, 3)
    order = 4
    target = np.zeros(order * order)
    target[[2, 5, 7, 10]] = [1.0, -0.5, 0.25, 0.3]
    img = np.repeat((sh.eval_basis(dirs, order) @ target).reshape(h, w, 1), 3, axis=2)
    c = lights.equirect_sh(img, order)
    # Quadrature error of the midpoint rule on a degree-3 function: below 1e-3 at 96 rows.
    np.testing.assert_allclose(c[:, 0], target, atol=1e-3)
    # A Mapping node rotation R looks the image up at R·ω: L(ω) = E(R ω).
    a = math.radians(35.0)
    rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
    rot = rot @ np.array([[1, 0, 0], [0, math.cos(0.4), -math.sin(0.4)], [0, math.sin(0.4), math.cos(0.4)]])
    got = lights.equirect_sh(img, order, rotation=rot)[:, 0]
    ref = np.linalg.lstsq(sh.eval_basis(dirs, order), sh.eval_basis(dirs @ rot.T, order) @ target, rcond=None)[0]
    np.testing.assert_allclose(got, ref, atol=2e-3)


def test_equirect_directions_follow_blender_mapping():
    # Blender/Cycles: u = 1/2 - atan2(y, x)/(2π), v = 1/2 + elevation/π (verified by an EMIT bake).
    d = lights.equirect_directions(8, 16)
    u = (np.arange(16) + 0.5) / 16
    np.testing.assert_allclose((0.5 - np.arctan2(d[3, :, 1], d[3, :, 0]) / (2 * math.pi)) % 1.0, u, atol=1e-12)
    v = (np.arange(8) + 0.5) / 8
    np.testing.assert_allclose(0.5 + np.arcsin(d[:, 0, 2]) / math.pi, v, atol=1e-12)


def test_project_distant_sums_lights_at_centre():
    a = lights.SphereLight((0, 0, 3.0), radius=0.2, power=100.0)
    b = lights.SphereLight((2, 0, 1.0), radius=0.0, power=50.0, color=(1, 0, 0))
    sun = lights.SunLight([0, 1.0, 1.0], angle=0.1, strength=1.0)
    world = lights.world_sh(0.05, 1.0, 4)
    got = lights.project_distant(4, [a, b], [sun], world, center=(0.5, 0.0, 0.0))
    ref = (lights.sphere_light_sh(a, [[0.5, 0, 0]], 4)[0] + lights.sphere_light_sh(b, [[0.5, 0, 0]], 4)[0]
           + lights.sun_sh(sun, 4) + world)
    np.testing.assert_allclose(got, ref, rtol=1e-13)


def test_band_limit_figures():
    # Large caps are held almost entirely; a point light is not resolved by any order.
    assert lights.band_limit(0.95, 8).energy_share > 0.9
    assert lights.band_limit(0.0, 8).energy_share < 1e-20
    shares = [lights.band_limit(0.2, n).energy_share for n in range(1, 10)]
    assert all(b > a for a, b in zip(shares, shares[1:]))
    # Independent check by Gauss–Legendre quadrature of the truncated profile's square
    # (∫ L_n² dω = 2π ∫ L_n(t)² dt) over the cap's ∫ 1 dω = 2π (1 - cos α); exact to round-off.
    x, n = 0.2, 6
    t, w = np.polynomial.legendre.leggauss(64)
    il = sh.cap_zonal(np.array([x]), n)[0]
    prof = np.polynomial.legendre.legval(t, (2 * np.arange(n) + 1) / 2 * il)
    share = np.sum(w * prof**2) / (1 - math.sqrt(1 - x * x))
    assert lights.band_limit(x, n).energy_share == pytest.approx(share, rel=1e-10)
    assert lights.band_limit(0.2, 400).energy_share == pytest.approx(1.0, abs=1e-2)
    # A small light at order 4 rings with a negative lobe of -15 % .. -50 % of its peak (DESIGN);
    # a Hanning window reduces it.
    lobe = lights.band_limit(0.05, 4).negative_lobe
    assert -0.5 <= lobe <= -0.15
    assert lights.band_limit(0.05, 4, window="hanning").negative_lobe > lobe
    assert lights.band_limit(1.0, 4).energy_share == 1.0


def test_bad_light_input_messages():
    with pytest.raises(ValueError, match="Lamp"):
        lights.SphereLight((0, 0, float("nan")), name="Lamp")
    with pytest.raises(ValueError, match="radius of light 'Lamp'"):
        lights.SphereLight((0, 0, 0), radius=-1.0, name="Lamp")
    with pytest.raises(ValueError, match="sun 'S'"):
        lights.SunLight((0, 0, 0), name="S")


def test_soft_falloff_is_a_disk_facing_the_receiver():
    # Soft Falloff: a disk of radius r facing the receiver, i.e. the cap tan α = r/d. That is
    # exactly a hard sphere light of the same radius and power at distance q = √(d² + r²).
    pts = RNG.normal(size=(30, 3)) * 0.5
    soft = lights.SphereLight((0.2, 0.1, 0.9), radius=0.6, power=400.0, soft_falloff=True)
    got = lights.sphere_light_sh(soft, pts, 6)
    for k, p in enumerate(pts):
        v = soft.position - p
        d = np.linalg.norm(v)
        hard = lights.SphereLight(p + v / d * math.hypot(d, 0.6), radius=0.6, power=400.0)
        np.testing.assert_allclose(got[k], lights.sphere_light_sh(hard, p[None], 6)[0], rtol=1e-10,
                                   atol=1e-12 * np.abs(got[k]).max())
    # The cap grows to a hemisphere as d → 0 (α = 45° at d = r); only d = 0 exactly counts as
    # inside (x = 1). Finite throughout.
    for d in (0.6, 1e-3, 0.0):
        c = lights.sphere_light_sh(soft, soft.position[None] - [0, 0, d], 3)[0]
        assert np.all(np.isfinite(c)) and c[0, 0] > 0


def test_negative_power_subtracts_linearly_and_stays_finite():
    # Blender allows negative light power (Cycles then subtracts light): the SH is exactly the
    # negative of the positive light's, and the amplitude cap holds on both sides, so even
    # -1e38 stays finite in float32.
    pts = [[0.0, 0.0, 0.0], [0.5, 0.2, 0.1], [0.0, 0.0, 2.0]]
    pos = lights.SphereLight((0.0, 0.0, 2.0), radius=0.3, power=80.0, color=(1.0, 0.5, 0.2))
    neg = lights.SphereLight((0.0, 0.0, 2.0), radius=0.3, power=-80.0, color=(1.0, 0.5, 0.2))
    np.testing.assert_array_equal(lights.sphere_light_sh(neg, pts, 5), -lights.sphere_light_sh(pos, pts, 5))
    sun = lights.SunLight([0.0, 0.3, 1.0], angle=0.1, strength=-2.0)
    np.testing.assert_array_equal(lights.sun_sh(sun, 4), -lights.sun_sh(lights.SunLight([0.0, 0.3, 1.0], angle=0.1, strength=2.0), 4))
    for radius in (0.0, 1e-9, 0.3, 5.0):
        huge = lights.SphereLight((0.0, 0.0, 2.0), radius=radius, power=-1e38)
        c = lights.sphere_light_sh(huge, pts, 6).astype(np.float32)
        assert np.all(np.isfinite(c)) and c[0, 0, 0] < 0
    with pytest.raises(ValueError, match="power of light 'Lamp' must be a finite number"):
        lights.SphereLight((0, 0, 0), power=float("nan"), name="Lamp")


def test_negative_world_strength_subtracts_linearly():
    # As for lights: Cycles subtracts a negative Background strength; so does the projection.
    np.testing.assert_array_equal(lights.world_sh((0.2, 0.3, 0.4), -0.5, 3), -lights.world_sh((0.2, 0.3, 0.4), 0.5, 3))
    image = RNG.uniform(size=(8, 16, 3))
    np.testing.assert_allclose(lights.equirect_sh(image, 3, strength=-2.0), -lights.equirect_sh(image, 3, strength=2.0),
                               rtol=1e-15)
