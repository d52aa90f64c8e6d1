"""Real spherical harmonics, exact and stable at any order (pure numpy, float64).

Convention (pinned by tests, identical to the classic ``SHEval`` code's):

* index ``i = l*(l+1) + m`` (0-based); order ``n`` means bands ``l = 0 .. n-1``, ``n*n`` coefficients;
* real, orthonormal over the unit sphere, Condon–Shortley phase included, so
  ``y_1^{-1} = -0.4886 y``, ``y_1^0 = 0.4886 z``, ``y_1^1 = -0.4886 x``;
* ``m > 0`` carries ``cos(m φ)``, ``m < 0`` carries ``sin(|m| φ)``, with ``φ`` measured from +x
  towards +y and ``θ`` from +z.

Evaluation uses the normalised associated-Legendre recurrences on ``z = cos θ`` and the
polynomials ``x^m``-style ``C_m = sin^m θ cos mφ``, ``S_m = sin^m θ sin mφ`` built from ``x`` and
``y`` directly: no factorials, no ``atan2``, no division by ``sin θ``, so the poles are exact and
nothing overflows at high order.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = [
    "n_coeffs",
    "band_of",
    "eval_basis",
    "zonal_to_coeffs",
    "clamped_cosine_zonal",
    "clamped_cosine_coeffs",
    "cap_zonal",
    "sphere_light_coeffs",
    "rotation_matrix",
    "rotate",
    "zyz_rotate",
    "window_factors",
    "window",
]


# --------------------------------------------------------------------------- validation


def _check_order(order) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise ValueError(f"SH order must be an integer, got {order!r}")
    if order < 1:
        raise ValueError(f"SH order must be at least 1, got {order}")
    return int(order)


def _unit_columns(directions, what: str = "direction"):
    """Unit vectors as contiguous columns ``(x, y, z, lead_shape)``; raise on bad input.

    Each vector is first divided by its largest component, so neither huge (1e300) nor tiny
    (1e-300) finite vectors overflow or underflow.
    """
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim == 0 or d.shape[-1] != 3:
        raise ValueError(f"{what}s must have shape (..., 3), got {d.shape}")
    lead = d.shape[:-1]
    flat = d.reshape(-1, 3)
    x, y, z = (np.array(flat[:, k]) for k in range(3))
    scale = np.maximum(np.abs(x), np.abs(y))
    np.maximum(scale, np.abs(z), out=scale)  # NaN propagates, inf stays inf
    if not np.all(np.isfinite(scale)):
        bad = np.unravel_index(int(np.argmax(~np.isfinite(scale))), lead)
        raise ValueError(f"{what} at index {tuple(int(i) for i in bad)} is not finite")
    if np.any(scale == 0.0):
        bad = np.unravel_index(int(np.argmax(scale == 0.0)), lead)
        raise ValueError(f"{what} at index {tuple(int(i) for i in bad)} has zero length")
    for c in (x, y, z):
        c /= scale  # a division: the reciprocal of a subnormal scale would overflow
    inv = x * x
    inv += y * y
    inv += z * z
    np.sqrt(inv, out=inv)
    np.divide(1.0, inv, out=inv)
    for c in (x, y, z):
        c *= inv
    return x, y, z, lead


def n_coeffs(order: int) -> int:
    """Number of coefficients of an order-``order`` SH vector: ``order**2``."""
    return _check_order(order) ** 2


def band_of(order: int) -> np.ndarray:
    """Band ``l`` of every coefficient index ``0 .. order²-1`` (int array)."""
    order = _check_order(order)
    return np.repeat(np.arange(order), 2 * np.arange(order) + 1)


# --------------------------------------------------------------------------- basis


def eval_basis(directions, order: int) -> np.ndarray:
    """Real SH basis ``y_i(ω)`` for directions of shape (..., 3) → array (..., order²).

    Directions need not be unit length; a zero-length or non-finite direction raises
    ``ValueError``. The result is float64; for 2-D input it is laid out column-major
    (coefficient-major in memory), which numpy handles transparently.
    """
    order = _check_order(order)
    x, y, z, lead = _unit_columns(directions)
    return _basis_rows(x, y, z, order).T.reshape(lead + (order * order,))


_BLOCK = 32768  # directions per block: the recurrence's temporaries stay in the CPU cache


def _basis_rows(x: np.ndarray, y: np.ndarray, z: np.ndarray, order: int) -> np.ndarray:
    """SH values of unit vectors as rows: (order², M), contiguous per coefficient.

    Evaluated in blocks of ``_BLOCK`` directions, which measured 1.4–2× faster than whole-array
    passes once M exceeds the cache (the values are identical).
    """
    out = np.empty((order * order, x.shape[0]), dtype=np.float64)
    for a in range(0, x.shape[0], _BLOCK):
        b = a + _BLOCK
        _basis_block(x[a:b], y[a:b], z[a:b], order, out[:, a:b])
    return out


def _basis_block(x, y, z, order: int, out) -> None:
    """``_basis_rows`` for one block, written into ``out`` (order², m)."""
    # Q_l^m(z) = normalised P_l^m / sin^m θ, with the √2 of real harmonics folded in for m > 0.
    # Q_m^m is a constant: sqrt(1/4π) Π_k -sqrt((2k+1)/(2k)) (the sign is Condon–Shortley).
    qmm = math.sqrt(1.0 / (4.0 * math.pi))
    c_m = np.ones_like(x)  # sin^m θ cos mφ
    s_m = np.zeros_like(x)  # sin^m θ sin mφ
    for m in range(order):
        if m > 0:
            qmm *= -math.sqrt((2.0 * m + 1.0) / (2.0 * m))
            c_m, s_m = x * c_m - y * s_m, x * s_m + y * c_m
        scale = qmm * (math.sqrt(2.0) if m > 0 else 1.0)
        q2 = q1 = None
        for l in range(m, order):
            if l == m:
                q = np.full_like(x, scale)
            elif l == m + 1:
                q = z * (math.sqrt(2.0 * m + 3.0) * scale)
            else:
                a = math.sqrt((4.0 * l * l - 1.0) / (l * l - m * m))
                b = math.sqrt(((l - 1.0) ** 2 - m * m) / (4.0 * (l - 1.0) ** 2 - 1.0))
                q = z * q1
                q -= b * q2
                q *= a
            base = l * (l + 1)
            if m == 0:
                out[base] = q
            else:
                np.multiply(c_m, q, out=out[base + m])
                np.multiply(s_m, q, out=out[base - m])
            q2, q1 = q1, q


def zonal_to_coeffs(zonal, axes, order: int) -> np.ndarray:
    """Coefficients of a function zonal about ``axes`` (..., 3).

    ``zonal`` holds the Funk–Hecke factors ``g_l = 2π ∫ g(t) P_l(t) dt`` per band, shape
    (order,) or (..., order) broadcast against the axes; the result is ``g_l · y_lm(axis)``.
    """
    order = _check_order(order)
    x, y, z, lead = _unit_columns(axes)
    zonal = np.asarray(zonal, dtype=np.float64)
    if zonal.shape[-1] != order:
        raise ValueError(f"zonal factors must have {order} bands, got shape {zonal.shape}")
    factors = np.broadcast_to(zonal, lead + (order,)).reshape(-1, order).T  # (order, M)
    return _zonal_product(factors, x, y, z, lead, order)


def _zonal_product(factors, x, y, z, lead, order: int) -> np.ndarray:
    """``factors[l] · y_lm`` for band factors as rows (order, M) → (..., order²)."""
    rows = _basis_rows(x, y, z, order)
    for l in range(order):
        rows[l * l:(l + 1) * (l + 1)] *= factors[l]
    return rows.T.reshape(lead + (order * order,))


# --------------------------------------------------------------------------- transfer


def clamped_cosine_zonal(order: int) -> np.ndarray:
    """``A_l = 2π ∫_0^1 t P_l(t) dt``: π, 2π/3, π/4, 0, -π/24, … (odd l > 1 are exactly 0).

    For even ``l ≥ 2``, ``A_l = 2π (-1)^(l/2-1) / ((l+2)(l-1)) · C(l, l/2) / 2^l`` (Ramamoorthi
    & Hanrahan 2001), with the central binomial term built by its ratio recurrence.
    """
    order = _check_order(order)
    a = np.zeros(order)
    a[0] = math.pi
    if order > 1:
        a[1] = 2.0 * math.pi / 3.0
    central = 1.0  # C(l, l/2) / 2^l
    for l in range(2, order, 2):
        central *= (l - 1.0) / l
        a[l] = 2.0 * math.pi * (-1.0) ** (l // 2 - 1) / ((l + 2.0) * (l - 1.0)) * central
    return a


def clamped_cosine_coeffs(normals, order: int) -> np.ndarray:
    """Exact unshadowed diffuse transfer ``T_i = (1/π) ∫ max(0, n·ω) y_i(ω) dω`` → (..., order²).

    Albedo is kept out. With uniform unit radiance (``L_0 = √(4π)``) the shaded value is 1.
    """
    return zonal_to_coeffs(clamped_cosine_zonal(order) / math.pi, normals, order)


def _check_sin_alpha(sin_alpha) -> np.ndarray:
    x = np.asarray(sin_alpha, dtype=np.float64)
    if np.any(~np.isfinite(x)):
        raise ValueError("sin_alpha must be finite (use a value >= 1 for a point inside the light)")
    if np.any(x < 0.0):
        raise ValueError("sin_alpha must be non-negative")
    return x


def cap_zonal(sin_alpha, order: int) -> np.ndarray:
    """``I_l = ∫_{cos α}^1 P_l(t) dt`` for a cap of half-angle α given ``sin α`` → (..., order).

    Stable forms (no cancellation for tiny caps): ``I_0 = x²/(1+c)``, ``I_l = x² P_l'(c)/(l(l+1))``
    with ``x = sin α``, ``c = cos α = √((1-x)(1+x))``. ``sin α ≥ 1`` is the whole sphere
    (the point is inside the light): ``I_0 = 2`` and every other band 0.
    """
    order = _check_order(order)
    x = _check_sin_alpha(sin_alpha)
    return _cap_rows(x.ravel(), order).T.reshape(x.shape + (order,))


def _cap_rows(x: np.ndarray, order: int) -> np.ndarray:
    """``cap_zonal`` for a flat array of checked ``sin α`` values, as rows (order, M)."""
    inside = x >= 1.0
    any_inside = bool(np.any(inside))
    if any_inside:
        x = np.where(inside, 0.0, x)
    c = np.sqrt((1.0 - x) * (1.0 + x))
    x2 = x * x
    out = np.empty((order, x.shape[0]))
    np.divide(x2, 1.0 + c, out=out[0])
    # P_l(c) and P_l'(c) by the forward recurrences, stable on [0, 1].
    p_prev, p = np.ones_like(c), c  # P_0, P_1
    dp_prev, dp = np.zeros_like(c), np.ones_like(c)  # P_0', P_1'
    for l in range(1, order):
        np.multiply(x2, dp, out=out[l])
        out[l] *= 1.0 / (l * (l + 1.0))
        if l + 1 < order:
            # P'_{l+1} = P'_{l-1} + (2l+1) P_l ;  (l+1) P_{l+1} = (2l+1) c P_l - l P_{l-1}
            dp_prev, dp = dp, dp_prev + (2.0 * l + 1.0) * p
            p_prev, p = p, ((2.0 * l + 1.0) / (l + 1.0)) * c * p - (l / (l + 1.0)) * p_prev
    if any_inside:
        out[:, inside] = 0.0
        out[0, inside] = 2.0
    return out


def sphere_light_coeffs(directions, sin_alpha, order: int, radiance=1.0) -> np.ndarray:
    """Exact SH projection of a spherical-cap light → (..., order²).

    ``directions`` (..., 3) point from the shading point to the light centre (any length);
    ``sin_alpha = r/d`` (broadcast against the directions) gives the cap's half-angle; values
    ``≥ 1`` mean the point is inside the light, which then fills the whole sphere (only l = 0).
    ``radiance`` (≥ 0, broadcast) is the light's surface radiance ``L_e``:
    ``L_lm = 2π L_e I_l(cos α) y_lm(ω̂)``.
    """
    order = _check_order(order)
    radiance = np.asarray(radiance, dtype=np.float64)
    if np.any(~np.isfinite(radiance)) or np.any(radiance < 0.0):
        raise ValueError("radiance must be finite and non-negative")
    x_dir, y_dir, z_dir, lead = _unit_columns(directions)
    sin_alpha = np.broadcast_to(_check_sin_alpha(sin_alpha), lead).ravel()
    factors = _cap_rows(sin_alpha, order)
    factors *= (2.0 * math.pi) * np.broadcast_to(radiance, lead).ravel()
    return _zonal_product(factors, x_dir, y_dir, z_dir, lead, order)


# --------------------------------------------------------------------------- rotation


def rotation_matrix(rotation, order: int) -> np.ndarray:
    """Block-diagonal (order², order²) matrix ``D`` with ``(D c)`` the coefficients of ``f∘R⁻¹``.

    ``D_ij = ∫ y_i(R ω) y_j(ω) dω``, computed exactly (to round-off) by a product quadrature —
    Gauss–Legendre in ``cos θ`` with ``order`` nodes and ``2·order`` uniform steps in ``φ`` —
    which integrates every product of two order-``order`` harmonics exactly. Works for any
    orthogonal matrix (rotations and reflections).
    """
    order = _check_order(order)
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3):
        raise ValueError(f"rotation must be a 3x3 matrix, got shape {r.shape}")
    if not np.all(np.isfinite(r)) or np.max(np.abs(r @ r.T - np.eye(3))) > 1e-6:
        raise ValueError("rotation must be an orthogonal 3x3 matrix (R Rᵀ = I within 1e-6)")
    nodes, weights = np.polynomial.legendre.leggauss(order)
    n_phi = 2 * order
    phi = (np.arange(n_phi) + 0.5) * (2.0 * math.pi / n_phi)
    st = np.sqrt(np.maximum(0.0, 1.0 - nodes * nodes))
    dirs = np.stack(
        [
            np.outer(st, np.cos(phi)).ravel(),
            np.outer(st, np.sin(phi)).ravel(),
            np.repeat(nodes, n_phi),
        ],
        axis=1,
    )
    w = np.repeat(weights, n_phi) * (2.0 * math.pi / n_phi)
    y = eval_basis(dirs, order)
    y_rot = eval_basis(dirs @ r.T, order)
    full = (y_rot * w[:, None]).T @ y
    mask = band_of(order)[:, None] == band_of(order)[None, :]
    return np.where(mask, full, 0.0)


def rotate(coeffs, rotation, order: int) -> np.ndarray:
    """Rotate SH vectors (..., order²) by a 3x3 rotation: returns coefficients of ``f∘R⁻¹``.

    So ``Σ rotate(c, R)_i y_i(R ω) = Σ c_i y_i(ω)`` for every direction ω.
    """
    order = _check_order(order)
    c = np.asarray(coeffs, dtype=np.float64)
    if c.shape[-1:] != (order * order,):
        raise ValueError(f"coefficients must have shape (..., {order * order}), got {c.shape}")
    return c @ rotation_matrix(rotation, order).T


@functools.lru_cache(maxsize=None)
def _y_from_z(order: int):
    """Per band, ``J_l = D_l(X)`` for ``X = R_x(90°)`` (which maps y to z): then
    ``R_y(β) = Xᵀ R_z(β) X`` and ``D(R_y(β)) = Jᵀ D(R_z(β)) J``. Exact to round-off (quadrature)."""
    full = rotation_matrix(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]), order)
    blocks = tuple(np.array(full[l * l : (l + 1) ** 2, l * l : (l + 1) ** 2]) for l in range(order))
    for b in blocks:
        b.flags.writeable = False
    return blocks


def _rotate_about_z(v, cos_a, sin_a, order: int) -> None:
    """In place: ``v ← D(R_z(α)) v`` for rows ``v`` (R, order²) and per-row ``cos α``, ``sin α``.

    Band l mixes the pair ``(l, −m), (l, m)`` by ``cos mα``, ``sin mα`` (multiples by the
    Chebyshev recurrence, so only ``cos α`` and ``sin α`` are needed; elementwise, so every row
    is computed on its own)."""
    cm, sm = np.ones_like(cos_a), np.zeros_like(sin_a)
    for m in range(1, order):
        cm, sm = cm * cos_a - sm * sin_a, sm * cos_a + cm * sin_a
        for l in range(m, order):
            neg, pos = l * (l + 1) - m, l * (l + 1) + m
            a, b = v[:, neg].copy(), v[:, pos]
            v[:, neg] = cm * a + sm * b
            v[:, pos] = cm * b - sm * a


def zyz_rotate(coeffs, angles, order: int) -> np.ndarray:
    """Rows ``coeffs`` (R, order²) times ``D(R_z(α) R_y(β) R_z(γ))``, one rotation per row.

    ``angles = (cos α, sin α, cos β, sin β, cos γ, sin γ)``, each (R,). So for the rotation ``F``
    of a row, ``y(F ω) = D(F) y(ω)`` and ``Σ y(F ω_j) = zyz_rotate(Σ y(ω_j))``. The two z turns of
    each factor are 2 × 2 mixes and ``R_y`` is ``Jᵀ R_z J`` (``_y_from_z``): about 2·Σ(2l+1)²
    multiply-adds a row, against a dense (order², order²) product. Every row is computed on its
    own (no BLAS reduction across rows), so a row's result does not depend on the batch.
    """
    order = _check_order(order)
    v = np.array(coeffs, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != order * order:
        raise ValueError(f"coefficients must have shape (R, {order * order}), got {v.shape}")
    ca, sa, cb, sb, cg, sg = (np.asarray(a, dtype=np.float64) for a in angles)
    jay = _y_from_z(order)
    _rotate_about_z(v, cg, sg, order)
    v = _per_band(v, jay, "rk,ik->ri")  # J
    _rotate_about_z(v, cb, sb, order)
    v = _per_band(v, jay, "rk,ki->ri")  # Jᵀ
    _rotate_about_z(v, ca, sa, order)
    return v


def _per_band(v, mats, subscripts):
    """Rows ``v`` (R, order²) times one dense matrix per band (``einsum``, elementwise per row)."""
    out = np.empty_like(v)
    for l, j in enumerate(mats):
        a, b = l * l, (l + 1) ** 2
        np.einsum(subscripts, v[:, a:b], j, out=out[:, a:b])
    return out


# --------------------------------------------------------------------------- windowing


def window_factors(order: int, kind: str = "hanning", width: float | None = None) -> np.ndarray:
    """Per-band ringing-suppression factors ``σ_l`` (shape (order,), σ_0 = 1).

    ``kind``: ``"none"`` (all 1), ``"hanning"`` ``σ_l = (1 + cos(π l / w)) / 2``, ``"lanczos"``
    ``σ_l = sinc(l / w)``; both are 0 from ``l = w`` on. ``width`` ``w`` defaults to ``order``,
    so the last kept band is attenuated but not removed. Windowing trades sharpness for less
    negative light (the lobes of a small light truncated to low order).
    """
    order = _check_order(order)
    w = float(order if width is None else width)
    if not math.isfinite(w) or w <= 0.0:
        raise ValueError(f"window width must be a positive number, got {width!r}")
    t = np.arange(order) / w
    kind = str(kind).lower()
    if kind == "none":
        return np.ones(order)
    if kind == "hanning":
        f = 0.5 * (1.0 + np.cos(np.pi * np.minimum(t, 1.0)))
    elif kind == "lanczos":
        f = np.sinc(np.minimum(t, 1.0))
    else:
        raise ValueError(f"unknown window kind {kind!r} (use 'none', 'hanning' or 'lanczos')")
    return np.where(t < 1.0, f, 0.0)


def window(coeffs, order: int, kind: str = "hanning", width: float | None = None) -> np.ndarray:
    """Apply ``window_factors`` per band to SH vectors of shape (..., order²)."""
    order = _check_order(order)
    c = np.asarray(coeffs, dtype=np.float64)
    if c.shape[-1:] != (order * order,):
        raise ValueError(f"coefficients must have shape (..., {order * order}), got {c.shape}")
    return c * window_factors(order, kind, width)[band_of(order)]
