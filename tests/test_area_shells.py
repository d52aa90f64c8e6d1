"""Distance shells for LOCAL Area lights (no bpy): the factored equivalent cap, its shell distance
(the sphere enclosing the polygon) and the shells' effect."""

import math

import numpy as np
import pytest

from prt_addon.core import light_shapes, lights, sh, shading, shells
from prt_addon.core.transfer import bake_transfer
from tests.test_shells import ORDER, _bake_knots, grid, join, one_receiver_with_plate


def area(height, size=1.0, size_y=None, shape="SQUARE", power=200.0, tilt=0.0, name="A"):
    """An Area light at (0.1, −0.05, height) facing down (−Z local is world −Z), tilted about X."""
    c, s = math.cos(tilt), math.sin(tilt)
    m = np.array([[1, 0, 0, 0.1], [0, c, -s, -0.05], [0, s, c, height], [0, 0, 0, 1.0]])
    return light_shapes.AreaLight(m, shape, size, size if size_y is None else size_y, power, name=name)


@pytest.mark.parametrize("shape, size_y", [("SQUARE", None), ("RECTANGLE", 0.4), ("DISK", None), ("ELLIPSE", 0.3)])
def test_factored_cap_is_the_equivalent_cap(shape, size_y):
    """``area_local_terms`` recombined equals ``light_shapes.area_light_cap_sh`` of the 8-vertex
    slot (``sphere_light_coeffs`` in one piece): 1e-12 relative (the same cap, factored as
    ``L_e·2πx² · I_l(x)/x²``; only round-off differs)."""
    rng = np.random.default_rng(3)
    light = area(1.0, 0.8, size_y, shape, tilt=0.3)
    pts = rng.uniform(-1.5, 1.5, size=(60, 3)) * [1, 1, 0.6]
    amp, shape_l, unit, _s = lights.area_local_terms(light, pts, ORDER)
    assert np.allclose(np.linalg.norm(unit, axis=1), 1.0, rtol=0, atol=1e-12)
    got = sh.zonal_to_coeffs(shape_l, unit, ORDER)[:, :, None] * amp[:, None, :]
    ref = light_shapes.area_light_cap_sh(lights.area_local_slot(light), pts, ORDER)
    assert np.count_nonzero(np.abs(ref).sum(axis=(1, 2))) > 20  # lit and unlit points both
    assert np.max(np.abs(got - ref)) <= 1e-12 * np.max(np.abs(ref))
    assert np.array_equal(lights.area_local_sh(light, pts, ORDER), got)


def test_shell_distance_is_to_the_enclosing_sphere():
    """``s = |c − p| − r``: centroid of the 8-vertex polygon (the light's centre for every shape)
    and its largest vertex distance (a Square's half-diagonal, a Rectangle's too; a Disk's
    equal-area octagon's circumradius ``ρ·√(π/(2√2))``, an Ellipse's along its long axis)."""
    p = np.array([[0.1, -0.05, -2.0], [3.1, -0.05, 1.0]])
    octagon = math.sqrt(math.pi / (2.0 * math.sqrt(2.0)))
    for shape, size, size_y, r in (("SQUARE", 1.0, None, math.sqrt(0.5)), ("RECTANGLE", 1.0, 0.4, math.hypot(0.5, 0.2)),
                                   ("DISK", 0.6, None, 0.3 * octagon), ("ELLIPSE", 0.6, 0.2, 0.3 * octagon)):
        *_, s = lights.area_local_terms(area(1.0, size, size_y, shape, tilt=0.7), p, ORDER)
        assert np.allclose(s, [3.0 - r, 3.0 - r], rtol=0, atol=1e-12), shape
    # a dark slot (area under AREA_MIN) keeps a finite distance and has no light
    amp, shape_l, unit, s = lights.area_local_terms(area(1.0, 1e-7), p, ORDER)
    assert np.all(amp == 0.0) and np.all(np.isfinite(s)) and np.all(np.isfinite(shape_l))


def test_sphere_path_of_local_shell_sum_is_unchanged_bit_for_bit():
    """The generalised ``local_shell_sum`` shades a sphere light exactly as before: the old body
    written out here (sphere_light_terms → unit direction, ``d − r``, dots, weights)."""
    rng = np.random.default_rng(4)
    pts = rng.uniform(-1, 1, size=(40, 3))
    nrm = rng.normal(size=(40, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    tr = rng.normal(size=(40, 3, 16))
    knots = shells.shell_knots(shells.shell_radii(3.0, 3), 3.0)
    light = lights.SphereLight(position=(0.2, 0.1, 0.5), radius=0.3, power=50.0, spot_axis=(0, 0, -1.0),
                               spot_size=1.2, spot_blend=0.3)
    amp, shape, dirs = lights.sphere_light_terms(light, pts, 4, "hanning")
    dist = np.sqrt(np.einsum("ij,ij->i", dirs, dirs))
    unit = dirs / np.maximum(dist, 1e-300)[:, None]
    dots = np.matmul(tr, sh.zonal_to_coeffs(shape, unit, 4)[:, :, None])[:, :, 0]
    w = shells.shell_weights(dist - light.radius, knots)
    total = np.einsum("nk,nk->n", w[:, 1:], dots) + w[:, 0] * shells.unshadowed_light_dot(nrm, unit, shape, 4, True)
    assert np.array_equal(shells.local_shell_sum(tr, pts, nrm, light, knots, window="hanning"), amp * total[:, None])


def test_area_shell_sum_equals_the_blended_transfer_shading():
    """Random shells: ``local_shell_sum`` of an Area light = ``local_sum`` of the transfer blended
    at the light's ``s`` (``blend_shells``, zero shell the clamped cosine): 1e-10 relative (the
    addition theorem against the stored coefficients; round-off only)."""
    rng = np.random.default_rng(5)
    pts = rng.uniform(-1, 1, size=(40, 3)) * [1, 1, 0.4]
    nrm = rng.normal(size=(40, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    tr = rng.normal(size=(40, 3, 25))
    knots = shells.shell_knots(shells.shell_radii(3.0, 3), 3.0)
    light = area(0.9, 0.7, 0.3, "RECTANGLE", tilt=0.4)
    *_, s = lights.area_local_terms(light, pts, 5)
    t_eff = shells.blend_shells(tr, shells.shell_weights(s, knots), sh.clamped_cosine_coeffs(nrm, 5))
    expect = shading.local_sum(t_eff, pts, [light])
    got = shells.local_shell_sum(tr, pts, nrm, light, knots)
    assert np.max(np.abs(expect)) > 0
    assert np.allclose(got, expect, rtol=1e-10, atol=1e-12 * np.max(np.abs(expect)))


def test_area_light_occluder_beyond_it_does_not_shadow_and_one_between_does():
    """The production shells: a plate 3 m above the receiver, the Area light 1 m above it (the
    plate beyond the light: unshadowed, to 1e-6 — the finite shells are exactly the clamped
    cosine there, the ∞ shell has no weight); the plate at 0.5 m, the light at 2 m: under 5 %
    of the free light (the plate covers the whole cap; 5 % leaves room for the 256-ray noise)."""
    for plate, height, beyond in ((3.0, 1.0, True), (0.5, 2.0, False)):
        p, n, t = one_receiver_with_plate(plate, plate=4.0)
        baked = bake_transfer(p, n, t, order=ORDER, samples=256, seed=1, shells=3, receivers=np.array([0]))
        knots = _bake_knots(baked)
        u = sh.clamped_cosine_coeffs(n[:1], ORDER)
        light = area(height, 0.4)
        lit = shells.local_shell_sum(baked.shells, p[:1], n[:1], light, knots)[0, 0]
        free = shells.local_shell_sum(np.repeat(u[:, None], 3, axis=1), p[:1], n[:1], light, knots)[0, 0]
        today = shading.local_sum(baked.transfer, p[:1], [light])[0, 0]
        assert free > 0
        if beyond:
            assert abs(lit - free) < 1e-6 * free and today < 0.8 * lit
        else:
            assert lit < 0.05 * free


def test_area_light_shading_is_monotone_in_an_occluder_s_distance():
    """Nested shells (the reference estimator, shared radii): with a plate moved from beyond the
    light down to just above the receiver, the Area light's shells-shaded light only falls
    (1e-9 relative slack for round-off), and the plate beyond it changes nothing (1e-9)."""
    light = area(1.5, 0.5)
    radii = np.array([0.3, 0.6, 1.2, np.inf])
    knots = shells.shell_knots(radii, 6.0)
    out = []
    for plate in (4.0, 2.5, 1.0, 0.7, 0.4):
        p, n, t = one_receiver_with_plate(plate, plate=4.0)
        tr = shells.shell_transfer_reference(p, n, t, ORDER, 256, radii, seed=2, receivers=np.array([0]))
        out.append(shells.local_shell_sum(tr, p[:1], n[:1], light, knots)[0, 0])
    assert abs(out[1] - out[0]) <= 1e-9 * out[0]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(out, out[1:]))
    assert out[-1] < 0.1 * out[0]


def test_local_shells_sum_shades_areas_with_shells_and_bounce_on_top():
    """``shading.local_shells_sum`` with an Area light: its shells sum, plus — for a transfer
    with more than the ∞ direct shell (INTERREFLECTED) — ``(T − T_∞)·L`` on top, dropped with
    ``transfer_bounce=False``; exact (the same functions, summed in the same order)."""
    rng = np.random.default_rng(6)
    pts = rng.uniform(-1, 1, size=(30, 3)) * [1, 1, 0.4]
    nrm = np.tile([0.0, 0.0, 1.0], (30, 1))
    st = rng.normal(size=(30, 3, 16))
    t = st[:, -1] + 0.1 * rng.normal(size=(30, 16))
    knots = shells.shell_knots(shells.shell_radii(3.0, 3), 3.0)
    light = area(1.0, 0.5)
    direct = shells.local_shell_sum(st, pts, nrm, light, knots)
    assert np.allclose(shading.local_shells_sum(st[:, -1], st, knots, pts, nrm, [light]), direct, rtol=0, atol=0)
    with_bounce = shading.local_shells_sum(t, st, knots, pts, nrm, [light])
    assert np.allclose(with_bounce, direct + shading.local_sum(t - st[:, -1], pts, [light]), rtol=1e-12, atol=1e-14)
    assert np.allclose(shading.local_shells_sum(t, st, knots, pts, nrm, [light], transfer_bounce=False), direct,
                       rtol=0, atol=0)
