"""Spot lights (core/light_shapes.py): the cone factor as Cycles evaluates it, its edge cases, the
per-ray projection of a Spot with a radius, and (slow) Cycles DIFFUSE bakes of a floor."""

import math

import numpy as np
import pytest

from prt_addon.core import light_shapes as LS
from prt_addon.core import lights, sh

DOWN = np.array([0.0, 0.0, -1.0])


def smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def test_spot_factor_formula():
    size, blend = math.radians(60.0), 0.3
    gamma = np.radians(np.linspace(0.0, 40.0, 81))
    d = np.stack([np.sin(gamma), np.zeros_like(gamma), -np.cos(gamma)], axis=1) * 3.7  # any length
    ch = math.cos(size / 2)
    ref = smoothstep((np.cos(gamma) - ch) / ((1 - ch) * blend))
    np.testing.assert_allclose(LS.spot_factor(d, DOWN, size, blend), ref, rtol=1e-12, atol=1e-13)
    f = LS.spot_factor(d, DOWN, size, blend)
    assert f[0] == 1.0 and f[-1] == 0.0 and np.all(np.diff(f) <= 0)
    # The node recipe's constants
    cos_half, inv_width = LS.spot_smoothstep_terms(size, blend)
    assert cos_half == pytest.approx(ch) and inv_width == pytest.approx(1 / ((1 - ch) * blend))


@pytest.mark.parametrize("size", [0.0, 1e-9, 1e-4, math.radians(1.0), math.radians(179.9), math.pi, 4.0])
@pytest.mark.parametrize("blend", [0.0, 1e-12, 0.5, 1.0, 1.5, -0.2])
def test_spot_factor_extremes_finite(size, blend):
    rng = np.random.default_rng(1)
    d = np.concatenate([rng.normal(size=(200, 3)), [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1e-300]]])
    f = LS.spot_factor(d, DOWN, size, blend)
    assert np.all(np.isfinite(f)) and np.all((f >= 0) & (f <= 1))
    assert f[-3] == 0.0  # zero direction: dark, not NaN
    if size > 1e-6:
        assert f[-2] == 1.0  # on the axis
    c, w = LS.spot_smoothstep_terms(size, blend)
    assert math.isfinite(c) and math.isfinite(w)


def test_spot_blend_zero_is_a_hard_edge_and_one_a_full_ramp():
    size = math.radians(90.0)
    gamma = np.radians([0.0, 44.9, 45.1, 60.0])
    d = np.stack([np.sin(gamma), 0 * gamma, -np.cos(gamma)], axis=1)
    assert LS.spot_factor(d, DOWN, size, 0.0).tolist() == [1.0, 1.0, 0.0, 0.0]
    ramp = LS.spot_factor(d, DOWN, size, 1.0)
    assert ramp[0] == 1.0 and 0 < ramp[1] < 0.01 and ramp[2] == 0.0


def test_spot_of_zero_radius_is_point_light_times_cone():
    spot = LS.SpotLight((0.2, 0.1, 2.0), DOWN, math.radians(70.0), 0.4, radius=0.0, power=800.0)
    pts = np.random.default_rng(2).uniform(-2, 2, size=(50, 3)) * [1, 1, 0]
    got = LS.spot_light_sh(spot, pts, 5)
    point = lights.sphere_light_sh(lights.SphereLight((0.2, 0.1, 2.0), 0.0, 800.0), pts, 5)
    f = LS.spot_factor(pts - spot.position, DOWN, spot.spot_size, spot.blend)
    np.testing.assert_allclose(got, point * f[:, None, None], rtol=1e-13, atol=1e-300)


def test_spot_with_radius_applies_the_cone_per_ray():
    # Cycles multiplies each ray leaving the light's sphere by the factor of that ray's direction
    # (measured: 0.5 % RMS on a floor at r/d = 0.5, against 75 % for the centre's factor).
    # Independent Monte Carlo over the cap versus the Gauss product rule of spot_light_sh.
    spot = LS.SpotLight((0.0, 0.0, 1.0), DOWN, math.radians(90.0), 0.5, radius=0.5, power=1000.0)
    p = np.array([[0.6, 0.2, 0.0]])
    order = 4
    got = LS.spot_light_sh(spot, p, order, nodes=48)[0, :, 0]
    rng = np.random.default_rng(5)
    d = spot.position - p[0]
    dist = np.linalg.norm(d)
    w = d / dist
    cos_a = math.sqrt(1 - (0.5 / dist) ** 2)
    n = 400_000
    z = 1 - rng.uniform(size=n) * (1 - cos_a)
    phi = rng.uniform(size=n) * 2 * math.pi
    u = np.cross(w, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    st = np.sqrt(1 - z * z)
    om = st[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v) + z[:, None] * w
    le = lights.point_radiance(1000.0, 0.5)[0]
    g = LS.spot_factor(-om, DOWN, spot.spot_size, spot.blend)
    mc = (g[:, None] * sh.eval_basis(om, order)).mean(axis=0) * 2 * math.pi * (1 - cos_a) * le
    assert np.max(np.abs(got - mc)) < 5e-3 * np.abs(got).max()
    centre = LS.spot_light_sh_centre(spot, p, order)[0, :, 0]
    assert np.max(np.abs(centre - got)) > 0.05 * np.abs(got).max()  # the centre form is not it
    # Soft Falloff and a point inside the sphere stay finite
    soft = LS.SpotLight((0.0, 0.0, 1.0), DOWN, math.radians(90.0), 0.5, radius=0.5, soft_falloff=True)
    for q in ([[0.6, 0.2, 0.0]], [[0.0, 0.0, 0.9]], [[0.0, 0.0, 1.0]]):
        assert np.all(np.isfinite(LS.spot_light_sh(soft, q, order)))
        assert np.all(np.isfinite(LS.spot_light_sh(spot, q, order)))


def test_spot_bad_input_messages():
    with pytest.raises(ValueError, match="spot 'S' has no valid axis"):
        LS.SpotLight((0, 0, 1), (0, 0, 0), name="S")
    with pytest.raises(ValueError, match="power of light 'S'"):
        LS.SpotLight((0, 0, 1), DOWN, power=float("nan"), name="S")


# --------------------------------------------------------------------------- Cycles (slow)


def _floor_with_spot(size_deg, blend, radius, height=2.0, soft=False, cuts=40):
    import bpy
    import scenes

    scene = scenes.reset()
    scenes.zero_world(scene)
    floor = scenes.add_grid(scene, "Floor", 6.0, cuts)
    scenes.set_albedo(floor, 0.8)
    data = bpy.data.lights.new("Spot", "SPOT")
    data.energy, data.shadow_soft_size = 1000.0, radius
    data.spot_size, data.spot_blend = math.radians(size_deg), blend
    data.use_soft_falloff = soft
    ob = bpy.data.objects.new("Spot", data)
    ob.location = (0.0, 0.0, height)
    scene.collection.objects.link(ob)
    bpy.context.view_layer.update()
    axis = -np.array(ob.matrix_world)[:3, 2]
    return scene, floor, LS.SpotLight((0.0, 0.0, height), axis, math.radians(size_deg), blend, radius,
                                      1000.0, soft_falloff=soft)


@pytest.mark.slow
@pytest.mark.parametrize("size_deg,blend", [(60.0, 0.3), (60.0, 0.0), (120.0, 1.0), (30.0, 0.15), (170.0, 0.8)])
def test_spot_factor_matches_cycles_on_a_floor(size_deg, blend):
    # Radius 0, aimed straight down: the bake is the point light's E/π times the cone factor.
    # Measured: at most 4.4e-4 off (float32) over the whole floor, inside the cone and the blend.
    import scenes

    scene, floor, spot = _floor_with_spot(size_deg, blend, 0.0)
    got = scenes.cycles_diffuse_bake(scene, [floor], samples=1)["Floor"][:, 0]
    pts = scenes.vertex_positions(floor)
    d = spot.position - pts
    r = np.linalg.norm(d, axis=1)
    point = 1000.0 / (4 * math.pi * r**2) * (d[:, 2] / r) / math.pi
    ref = point * LS.spot_factor(pts - spot.position, spot.axis, spot.spot_size, spot.blend)
    lit = ref > 0.0
    assert np.max(np.abs(got - ref) / point) < 2e-3
    assert np.max(np.abs(got[lit] - ref[lit]) / ref[lit].clip(0.02 * point[lit])) < 0.02


@pytest.mark.slow
def test_spot_with_radius_matches_cycles_per_ray():
    # Radius 0.5 m, 1 m above the floor: the per-ray model is within 0.5 % RMS (256 samples).
    import scenes

    scene, floor, spot = _floor_with_spot(90.0, 0.5, 0.5, height=1.0, cuts=20)
    got = scenes.cycles_diffuse_bake(scene, [floor], samples=256)["Floor"][:, 0]
    pts = scenes.vertex_positions(floor)
    order = 16
    t = sh.clamped_cosine_coeffs(np.tile([0.0, 0.0, 1.0], (len(pts), 1)), order)
    ref = np.einsum("nc,nc->n", t, LS.spot_light_sh(spot, pts, order, nodes=24)[:, :, 0])
    lit = got > 0.05 * got.max()
    err = float(np.sqrt(np.mean(((ref[lit] - got[lit]) / got[lit]) ** 2)))
    assert err < 0.02, err


def test_blurred_centre_factor_tracks_the_per_ray_projection():
    # The node form (Point SH × cone factor averaged over the cap by three angles) against the
    # per-ray quadrature, shaded on a floor at order 6, across the cone's edge: r/d = 0.04 … 0.2.
    pts = np.c_[np.linspace(0.0, 3.0, 61), np.zeros(61), np.zeros(61)]
    t = sh.clamped_cosine_coeffs(np.tile([0.0, 0.0, 1.0], (61, 1)), 6)
    # Measured (max error over the lit floor / peak): r 0.1 (α 2.3°): blurred 0.1 %, plain 2.8 %;
    # r 0.5 (α 11.5°): blurred 5.0 %, plain 20 %.
    for radius, tol in ((0.1, 0.01), (0.5, 0.06)):
        spot = LS.SpotLight((0.0, 0.0, 2.5), DOWN, math.radians(75.0), 0.3, radius=radius, power=1000.0)
        exact = np.einsum("nc,nc->n", t, LS.spot_light_sh(spot, pts, 6, nodes=32)[:, :, 0])
        blur = np.einsum("nc,nc->n", t, LS.spot_light_sh_centre(spot, pts, 6)[:, :, 0])
        sharp = np.einsum("nc,nc->n", t, LS.spot_light_sh_centre(spot, pts, 6, blur=False)[:, :, 0])
        lit = exact > 0.02 * exact.max()
        err_blur = np.max(np.abs(blur - exact)[lit]) / exact.max()
        err_sharp = np.max(np.abs(sharp - exact)[lit]) / exact.max()
        assert err_blur < tol and err_blur < err_sharp / 3, (radius, err_blur, err_sharp)
    # radius 0: the blurred factor is the plain one
    d = np.array([[0.3, 0.0, -1.0]])
    assert LS.spot_factor_blurred(d, DOWN, 1.0, 0.4, 0.0)[0] == pytest.approx(LS.spot_factor(d, DOWN, 1.0, 0.4)[0], rel=1e-12)
