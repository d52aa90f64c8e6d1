"""The SH core against closed forms and independent references (scipy, mpmath, quadrature)."""

import math

import mpmath
import numpy as np
import pytest
from scipy import special

from prt_addon.core import sh

RNG = np.random.default_rng(1234)


def random_dirs(n, rng=RNG):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def sphere_quadrature(n_theta, n_phi):
    """Gauss–Legendre in cos θ × uniform φ: exact for band-limited products up to the degrees."""
    z, wz = np.polynomial.legendre.leggauss(n_theta)
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    s = np.sqrt(1 - z * z)
    dirs = np.stack([np.outer(s, np.cos(phi)).ravel(), np.outer(s, np.sin(phi)).ravel(),
                     np.repeat(z, n_phi)], axis=1)
    return dirs, np.repeat(wz, n_phi) * 2 * np.pi / n_phi


def seed_sheval3(d):
    """The classic hard-coded order-3 SHEval, transcribed term by term."""
    x, y, z = d.T
    out = np.empty((len(d), 9))
    z2 = z * z
    out[:, 0] = 0.2820947917738781
    out[:, 2] = 0.4886025119029199 * z
    out[:, 6] = 0.9461746957575601 * z2 + -0.3153915652525201
    c0, s0 = x, y
    a = -0.48860251190292
    out[:, 3] = a * c0
    out[:, 1] = a * s0
    b = -1.092548430592079 * z
    out[:, 7] = b * c0
    out[:, 5] = b * s0
    c1 = x * c0 - y * s0
    s1 = x * s0 + y * c0
    c = 0.5462742152960395
    out[:, 8] = c * c1
    out[:, 4] = c * s1
    return out


# ----------------------------------------------------------------------------- basis


def test_order3_equals_seed_polynomial():
    d = random_dirs(2000)
    # 1e-14: its constants carry 16 significant digits; values are O(1).
    assert np.max(np.abs(sh.eval_basis(d, 3) - seed_sheval3(d))) <= 1e-14


def test_unnormalised_directions_are_normalised():
    d = random_dirs(50)
    scales = np.exp(RNG.uniform(-600, 600, size=(50, 1)))  # 1e-260 .. 1e260, all finite
    np.testing.assert_allclose(sh.eval_basis(d * scales, 6), sh.eval_basis(d, 6), atol=1e-14)


@pytest.mark.parametrize("order", [1, 2, 5, 16, 32])
def test_orthonormal_by_exact_quadrature(order):
    dirs, w = sphere_quadrature(order + 1, 2 * order + 2)
    y = sh.eval_basis(dirs, order)
    gram = (y * w[:, None]).T @ y
    # 1e-12: products of two order-32 harmonics summed over ~2k nodes; round-off is ~1e-14.
    assert np.max(np.abs(gram - np.eye(order * order))) <= 1e-12


def test_addition_theorem_to_band_40():
    order = 41
    a, b = random_dirs(200), random_dirs(200)
    ya, yb = sh.eval_basis(a, order), sh.eval_basis(b, order)
    cosines = np.sum(a * b, axis=1)
    bands = sh.band_of(order)
    for l in range(order):
        lhs = np.sum((ya * yb)[:, bands == l], axis=1)
        rhs = (2 * l + 1) / (4 * np.pi) * special.eval_legendre(l, cosines)
        # 1e-12 absolute; the sums are O((2l+1)/4π) ≤ 6.5.
        assert np.max(np.abs(lhs - rhs)) <= 1e-12, l


def test_agrees_with_scipy_to_band_40():
    order = 41
    d = random_dirs(300)
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    phi = np.arctan2(d[:, 1], d[:, 0])
    ours = sh.eval_basis(d, order)
    for l in range(order):
        for m in range(-l, l + 1):
            y = special.sph_harm_y(l, abs(m), theta, phi)  # complex, Condon–Shortley included
            ref = y.real if m == 0 else math.sqrt(2) * (y.real if m > 0 else y.imag)
            # 1e-11: scipy's own accuracy at l = 40 is a few 1e-13 on values up to ~2.6.
            assert np.max(np.abs(ours[:, l * (l + 1) + m] - ref)) <= 1e-11, (l, m)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_poles_are_exact(sign):
    order = 33
    y = sh.eval_basis(np.array([[0.0, 0.0, 5.0 * sign]]), order)[0]
    for l in range(order):
        for m in range(-l, l + 1):
            expected = sign ** l * math.sqrt((2 * l + 1) / (4 * math.pi)) if m == 0 else 0.0
            assert abs(y[l * (l + 1) + m] - expected) <= 1e-13


def test_high_order_stays_finite_and_normalised():
    order = 96  # far past where factorial-based code overflows (170!) or loses all digits
    dirs, w = sphere_quadrature(order + 1, 2 * order + 2)
    y = sh.eval_basis(dirs, order)
    assert np.all(np.isfinite(y))
    norms = np.einsum("k,ki,ki->i", w, y, y)
    assert np.max(np.abs(norms - 1)) <= 1e-11


# ----------------------------------------------------------------------------- clamped cosine


def test_clamped_cosine_against_hemisphere_quadrature():
    order = 16
    normals = random_dirs(20)
    ours = sh.clamped_cosine_coeffs(normals, order)
    # Quadrature in each normal's frame over the upper hemisphere only: the integrand
    # max(0, n·ω) y_i(ω) is then a polynomial, integrated exactly by Gauss–Legendre on [0, 1].
    t, wt = np.polynomial.legendre.leggauss(order + 2)
    t, wt = (t + 1) / 2, wt / 2
    n_phi = 2 * order + 2
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    s = np.sqrt(1 - t * t)
    local = np.stack([np.outer(s, np.cos(phi)).ravel(), np.outer(s, np.sin(phi)).ravel(),
                      np.repeat(t, n_phi)], axis=1)
    w = np.repeat(wt, n_phi) * 2 * np.pi / n_phi
    for n, row in zip(normals, ours):
        a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        frame = np.stack([a, np.cross(n, a), n], axis=1)  # columns: tangent, bitangent, normal
        world = local @ frame.T
        ref = (sh.eval_basis(world, order) * (w * local[:, 2])[:, None]).sum(axis=0) / np.pi
        assert np.max(np.abs(row - ref)) <= 1e-12


def test_clamped_cosine_zonal_closed_forms():
    a = sh.clamped_cosine_zonal(12)
    np.testing.assert_allclose(a[:3], [np.pi, 2 * np.pi / 3, np.pi / 4], rtol=1e-15)
    assert a[4] == pytest.approx(-np.pi / 24, rel=1e-15)
    assert np.all(a[3::2] == 0.0)  # odd bands above 1 vanish exactly


def test_white_furnace_is_exactly_one():
    t = sh.clamped_cosine_coeffs(random_dirs(1000), 8)
    light = np.zeros(64)
    light[0] = math.sqrt(4 * math.pi)  # uniform unit radiance
    np.testing.assert_allclose(t @ light, 1.0, rtol=0, atol=2e-16)


# ----------------------------------------------------------------------------- sphere lights


def reference_cap(x, order):
    """I_l(c) = (P_{l-1}(c) - P_{l+1}(c)) / (2l+1) in 80-digit arithmetic (cancellation is harmless)."""
    with mpmath.workdps(80):
        xm = mpmath.mpf(float(x))
        c = mpmath.sqrt((1 - xm) * (1 + xm))
        out = [1 - c]
        for l in range(1, order):
            out.append((mpmath.legendre(l - 1, c) - mpmath.legendre(l + 1, c)) / (2 * l + 1))
        return np.array([float(v) for v in out])


@pytest.mark.parametrize("x", [1e-12, 1e-8, 1e-4, 0.01, 0.3, 0.9, 1 - 1e-12])
def test_cap_zonal_against_high_precision(x):
    order = 32
    ours = sh.cap_zonal(x, order)
    ref = reference_cap(x, order)
    # Relative to each band's own magnitude; 1e-10 leaves margin over float64 round-off of
    # the stable forms (a few ulps times the Legendre recurrence depth).
    rel = np.abs(ours - ref) / np.abs(ref)
    assert np.max(rel) <= 1e-10, (np.argmax(rel), np.max(rel))


@pytest.mark.parametrize("x", [1.0, 2.0, 1e300])
def test_inside_the_light_fills_the_sphere(x):
    z = sh.cap_zonal(x, 8)
    assert z[0] == 2.0 and np.all(z[1:] == 0.0)
    coeffs = sh.sphere_light_coeffs([0.0, 0.0, 1.0], x, 8, radiance=3.0)
    # the whole sphere at radiance 3: L_00 = 3·√(4π), every other coefficient 0
    assert coeffs[0] == pytest.approx(3 * math.sqrt(4 * math.pi), rel=1e-15)
    assert np.all(coeffs[1:] == 0.0)


def test_tiny_lights_do_not_collapse():
    for x in [1e-12, 1e-9, 1e-6]:
        l00 = sh.sphere_light_coeffs([[0.0, 0.0, 1.0]], x, 4)[0, 0]
        expected = 2 * math.pi * x * x / 2 / math.sqrt(4 * math.pi)
        assert l00 == pytest.approx(expected, rel=1e-9)


def test_left_continuity_up_to_sin_alpha_one():
    # The cap approaches the hemisphere smoothly from below: |dI_l/dc| = |P_l(c)| ≤ 1 and
    # c = sqrt(1 - x²), so a step of 1e-12 in x near 1 moves c by ~1.4e-6 at most.
    near = sh.cap_zonal(1 - 1e-12, 16)
    hemisphere = reference_cap(1.0, 16)
    assert np.max(np.abs(near - hemisphere)) <= 2e-6
    # At sin α = 1 the point touches the light: inside from there on (documented jump from the
    # hemisphere to the full sphere, as the geometry itself jumps).


def test_sphere_light_irradiance_converges_to_closed_form():
    # Irradiance from a cap of half-angle α centred on the normal is π L sin²α; transfer carries
    # 1/π, so T·L → L sin²α as the order grows. The truncated clamped cosine rings at its own
    # peak (its bands fall like l^-2), so the error shrinks slowly: measured 1.0e-2 at order 12
    # and 4.3e-4 at order 96 for the tiniest light. A wrong normalisation would stay off by a
    # constant factor at every order.
    for x in [1e-6, 0.2, 0.7, 0.999]:
        errors = []
        for order in (12, 48, 96):
            light = sh.sphere_light_coeffs([[0.0, 0.0, 1.0]], x, order, radiance=2.0)
            t = sh.clamped_cosine_coeffs([[0.0, 0.0, 1.0]], order)
            errors.append(abs(float(t[0] @ light[0]) / (2.0 * x * x) - 1.0))
        assert errors[2] <= 1e-3 and errors[2] < errors[0], (x, errors)


def test_sphere_light_direction_and_broadcasting():
    dirs = random_dirs(10)
    xs = np.linspace(0.05, 0.95, 10)
    radiance = np.linspace(0.5, 5.0, 10)
    batch = sh.sphere_light_coeffs(dirs * 7.0, xs, 6, radiance)
    for i in range(10):
        one = sh.sphere_light_coeffs(dirs[i], xs[i], 6, radiance[i])
        np.testing.assert_allclose(batch[i], one, rtol=1e-14, atol=1e-16)


# ----------------------------------------------------------------------------- rotation


def random_rotation(rng=RNG):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@pytest.mark.parametrize("order", [1, 3, 6, 10, 12])
def test_rotate_equals_evaluating_at_rotated_directions(order):
    c = RNG.normal(size=(4, order * order))
    r = random_rotation()
    rotated = sh.rotate(c, r, order)
    w = random_dirs(100)
    f = c @ sh.eval_basis(w, order).T
    g = rotated @ sh.eval_basis(w @ r.T, order).T
    assert np.max(np.abs(f - g)) <= 1e-10


def test_rotation_composition_and_inverse():
    order = 10
    c = RNG.normal(size=order * order)
    r1, r2 = random_rotation(), random_rotation()
    both = sh.rotate(sh.rotate(c, r1, order), r2, order)
    np.testing.assert_allclose(both, sh.rotate(c, r2 @ r1, order), atol=1e-11)
    np.testing.assert_allclose(sh.rotate(sh.rotate(c, r1, order), r1.T, order), c, atol=1e-11)


def test_z_rotation_keeps_zonal_vectors():
    order = 10
    zonal = sh.zonal_to_coeffs(RNG.normal(size=order), [0.0, 0.0, 1.0], order)
    a = 0.7
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    np.testing.assert_allclose(sh.rotate(zonal, rz, order), zonal, atol=1e-12)


def test_rotating_a_sphere_light_moves_it():
    order = 8
    r = random_rotation()
    d = np.array([0.3, -0.4, 0.8])
    moved = sh.rotate(sh.sphere_light_coeffs(d, 0.4, order), r, order)
    np.testing.assert_allclose(moved, sh.sphere_light_coeffs(r @ d, 0.4, order), atol=1e-12)


# ----------------------------------------------------------------------------- windowing


@pytest.mark.parametrize("kind", ["hanning", "lanczos"])
def test_window_factors_shape(kind):
    f = sh.window_factors(8, kind)
    assert f[0] == 1.0 and np.all(np.diff(f) < 0) and np.all(f > 0) and np.all(f <= 1)
    assert np.all(sh.window_factors(8, kind, width=4)[4:] == 0.0)


@pytest.mark.parametrize("kind", ["hanning", "lanczos"])
def test_window_reduces_ringing_of_a_small_light(kind):
    order = 6
    light = sh.sphere_light_coeffs([0.0, 0.0, 1.0], 0.05, order)
    dirs, _ = sphere_quadrature(64, 128)
    y = sh.eval_basis(dirs, order)
    raw = y @ light
    win = y @ sh.window(light, order, kind)
    # the truncated cap has negative lobes; windowing makes them smaller relative to the peak
    assert raw.min() < -0.05 * raw.max()
    assert win.min() / win.max() > 0.5 * raw.min() / raw.max()
    # the DC term (total power) is untouched
    assert sh.window(light, order, kind)[0] == light[0]


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "call",
    [
        lambda: sh.eval_basis([[0.0, 0.0, 0.0]], 3),
        lambda: sh.eval_basis([[np.nan, 0.0, 1.0]], 3),
        lambda: sh.eval_basis([[np.inf, 0.0, 1.0]], 3),
        lambda: sh.eval_basis([[1.0, 0.0]], 3),
        lambda: sh.eval_basis([[1.0, 0.0, 0.0]], 0),
        lambda: sh.eval_basis([[1.0, 0.0, 0.0]], 2.5),
        lambda: sh.clamped_cosine_coeffs([[1.0, 0.0, 0.0]], -1),
        lambda: sh.sphere_light_coeffs([[1.0, 0.0, 0.0]], 0.1, 3, radiance=-1.0),
        lambda: sh.sphere_light_coeffs([[1.0, 0.0, 0.0]], -0.1, 3),
        lambda: sh.sphere_light_coeffs([[1.0, 0.0, 0.0]], np.nan, 3),
        lambda: sh.rotate(np.zeros(9), np.eye(3) * 2, 3),
        lambda: sh.rotate(np.zeros(8), np.eye(3), 3),
        lambda: sh.window(np.zeros(9), 3, "boxcar"),
    ],
)
def test_bad_input_raises_value_error(call):
    with pytest.raises(ValueError):
        call()


def test_zero_direction_message_names_the_problem():
    with pytest.raises(ValueError, match=r"index \(1,\) has zero length"):
        sh.eval_basis([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], 2)


def test_no_nan_or_inf_for_finite_extremes():
    dirs = np.array([[1e-300, 0, 0], [1e300, 1e300, -1e300], [0, 0, -1e-320], [1, 1e-300, 0]])
    for order in (1, 2, 20):
        assert np.all(np.isfinite(sh.eval_basis(dirs, order)))
        assert np.all(np.isfinite(sh.clamped_cosine_coeffs(dirs, order)))
        for x in (0.0, 1e-300, 1e-12, 0.5, 1.0, 1e300):
            assert np.all(np.isfinite(sh.sphere_light_coeffs(dirs, x, order, radiance=1e200)))


# ----------------------------------------------------------------------------- segment sums


def _segments(rng, total, count):
    """``count`` segment lengths summing to ``total``; the first, sixth and last are empty."""
    cuts = np.sort(rng.integers(0, total + 1, size=count - 4))
    inner = np.diff(np.concatenate([[0], cuts, [total]]))
    return np.concatenate([[0], inner[:4], [0], inner[4:], [0]])



@pytest.mark.parametrize("order", [1, 2, 4, 8, 16])
def test_zyz_rotate_equals_the_rotation_matrix_of_each_row(order):
    rng = np.random.default_rng(order)
    alpha, beta, gamma = rng.uniform(-np.pi, np.pi, (3, 6))
    beta[0], beta[1] = 0.0, np.pi  # the poles: no gimbal trouble, the angles are given as cos/sin
    v = rng.normal(size=(6, order * order))
    angles = (np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta), np.cos(gamma), np.sin(gamma))
    got = sh.zyz_rotate(v, angles, order)

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    def ry(b):
        return np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])

    for r in range(6):
        ref = sh.rotation_matrix(rz(alpha[r]) @ ry(beta[r]) @ rz(gamma[r]), order) @ v[r]
        # Independent reference (quadrature); round-off grows with the order (1.1e-14 at 16).
        assert np.max(np.abs(got[r] - ref)) < 1e-13
        alone = sh.zyz_rotate(v[r : r + 1], tuple(a[r : r + 1] for a in angles), order)
        assert np.array_equal(alone[0], got[r])  # a row does not depend on the batch
