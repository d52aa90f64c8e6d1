"""CPU shading (core/shading.py): the dot product, the clamp of the sum, LOCAL vs DISTANT."""

import math

import numpy as np
import pytest

from prt_addon.core import lights, sh, shading

RNG = np.random.default_rng(11)


def floor(n=64, order=4):
    pos = np.column_stack([RNG.uniform(-2, 2, n), RNG.uniform(-2, 2, n), np.zeros(n)])
    t = sh.clamped_cosine_coeffs(np.tile([0.0, 0.0, 1.0], (n, 1)), order)
    return pos, t


def test_local_equals_full_coefficient_dot_product():
    pos, t = floor(order=5)
    ls = [lights.SphereLight((0.5, 0.2, 1.5), radius=0.3, power=300.0, color=(1, 0.8, 0.6)),
          lights.SphereLight((-1.0, 0.0, 0.2), radius=0.0, power=20.0)]
    got = shading.shade(t, (0.5, 0.6, 0.7), positions=pos, spheres=ls)
    coeffs = sum(lights.sphere_light_sh(l, pos, 5) for l in ls)
    ref = np.maximum(np.einsum("ni,nic->nc", t, coeffs), 0) * [0.5, 0.6, 0.7]
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)


def test_unshadowed_point_light_matches_lambert_at_high_order():
    # A radius-0 light straight above: E = P/(4π d²), L_out = ρ E/π. The SH truncation of the
    # clamped cosine against a delta converges slowly (~n^-1.5), so compare with a finite light of
    # radius 0.3 d whose exact facing irradiance is also P/(4π d²), at order 24 (error < 0.2 %).
    pos = np.zeros((1, 3))
    order = 24
    t = sh.clamped_cosine_coeffs([[0, 0, 1.0]], order)
    light = lights.SphereLight((0, 0, 2.0), radius=0.6, power=1000.0)
    got = shading.shade(t, 0.8, positions=pos, spheres=[light])[0, 0]
    assert got == pytest.approx(0.8 * 1000.0 / (4 * math.pi * 4.0) / math.pi, rel=2e-3)


def test_clamp_is_applied_to_the_sum_not_to_terms():
    order = 2
    t = np.array([[1.0, -1.0, 0.0, 0.0]])
    d = np.zeros((4, 3))
    d[0] = 2.0  # term 0: +2
    d[1] = 1.5  # term 1: -1.5 → sum 0.5 (per-term clamping would give 2)
    np.testing.assert_allclose(shading.shade(t, 1.0, distant=d), [[0.5, 0.5, 0.5]])
    d[1] = 3.0  # sum -1 → 0
    np.testing.assert_allclose(shading.shade(t, 1.0, distant=d), [[0.0, 0.0, 0.0]])


def test_coloured_transfer_is_per_channel_grey():
    pos, t = floor(order=3)
    tc = np.stack([t, 0.5 * t, RNG.normal(size=t.shape) * 0.1 + t], axis=1)
    light = lights.SphereLight((0.0, 0.0, 1.0), radius=0.2, power=100.0, color=(0.3, 0.6, 0.9))
    dist = lights.world_sh((0.1, 0.2, 0.3), 1.0, 3)
    got = shading.shade(tc, 0.9, positions=pos, spheres=[light], distant=dist)
    for ch in range(3):
        grey = shading.shade(tc[:, ch], 0.9, positions=pos, spheres=[light], distant=dist)[:, ch]
        np.testing.assert_allclose(got[:, ch], grey, rtol=1e-13)


def test_distant_equals_local_for_far_light_and_differs_for_near():
    pos, t = floor(order=4)
    far = lights.SphereLight((0, 0, 1e4), radius=100.0, power=1e9)
    local = shading.shade(t, 1.0, positions=pos, spheres=[far])
    dist = shading.shade(t, 1.0, distant=lights.project_distant(4, [far], center=(0, 0, 0)))
    # At 1e4 m the light is the same from every point within 2 m to ~4e-4.
    np.testing.assert_allclose(dist, local, rtol=1e-3)
    near = lights.SphereLight((1.5, 1.5, 0.5), radius=0.1, power=100.0)
    local = shading.shade(t, 1.0, positions=pos, spheres=[near])
    dist = shading.shade(t, 1.0, distant=lights.project_distant(4, [near], center=(0, 0, 0)))
    assert np.abs(dist - local).max() > 0.3 * local.max()


def test_extreme_lights_never_give_nan_or_inf():
    pos, t = floor(16, order=6)
    pos[0] = (0.0, 0.0, 0.5)  # a vertex exactly at the light centre
    for radius in (0.0, 1e-9, 5e-4, 0.5, 2.0):
        for power in (0.0, 1e-3, 1e38):
            light = lights.SphereLight((0.0, 0.0, 0.5), radius=radius, power=power)
            out = shading.shade(t, 1.0, positions=pos, spheres=[light]).astype(np.float32)
            assert np.all(np.isfinite(out)) and np.all(out >= 0)


def test_bad_shapes_are_refused_with_a_message():
    with pytest.raises(ValueError, match="shape"):
        shading.shade(np.zeros((4, 5)), 1.0)
    with pytest.raises(ValueError, match="positions"):
        shading.shade(np.zeros((4, 4)), 1.0, spheres=[lights.SphereLight((0, 0, 1))])


@pytest.mark.parametrize("order", [2, 3, 4, 6, 8])
def test_light_behind_the_surface_is_dark_not_negative(order):
    # A light straight below a floor: the exact answer is 0. The band-limited clamped cosine
    # leaks Σ_l (-1)^l (2l+1) A_l / Σ_l (2l+1) A_l of the mirrored light: 5.9 % at orders 3–4,
    # 1.9 % at 7–8, and a negative sum (clamped to 0) at orders 2, 5, 6 — a property of SH
    # truncation, not of the light code; the clamp keeps it non-negative.
    pos, t = floor(8, order=order)
    below = lights.SphereLight((0.0, 0.0, -1.0), radius=0.01, power=100.0)
    above = lights.SphereLight((0.0, 0.0, 1.0), radius=0.01, power=100.0)
    c = np.zeros((1, 3))
    dark = shading.shade(t[:1], 1.0, positions=c, spheres=[below])
    lit = shading.shade(t[:1], 1.0, positions=c, spheres=[above])
    assert np.all(dark >= 0) and dark.max() <= 0.065 * lit.max()
    a = sh.clamped_cosine_zonal(order)
    l = np.arange(order)
    leak = max(0.0, np.sum((-1.0) ** l * (2 * l + 1) * a) / np.sum((2 * l + 1) * a))
    # The light is small (sin α = 0.01): its bands differ from a point's by O(l² α²) < 1e-3.
    assert dark.max() == pytest.approx(leak * lit.max(), rel=0.02, abs=1e-12)
