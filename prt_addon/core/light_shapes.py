"""Spot and Area lights in Blender's units → SH radiance (pure numpy, float64).

Area lights (Square, Rectangle, Disk, Ellipse) are one-sided planar emitters of uniform radiance
``L_e``; their SH at a shading point ``p`` is ``L_lm(p) = L_e ∫_{Ω(polygon)} y_lm(ω) dω``,
computed exactly for polygons after Wang & Ramamoorthi 2018 ("Analytic spherical harmonic
coefficients for polygonal area lights"), written here from the maths:

1. **Zonal basis with axes.** Band ``l`` is spanned by ``2l+1`` zonal harmonics ``P_l(w_d·ω)``
   about well-chosen axes ``w_d``: by the addition theorem ``P_l(w·ω) = 4π/(2l+1) Σ_m y_lm(w)
   y_lm(ω)``, so with ``Y_l[d, m] = y_lm(w_d)`` invertible, ``∫ y_lm = (2l+1)/(4π) Σ_d
   (Y_l⁻¹)[m, d] S_l(w_d)`` where ``S_l(w) = ∫_Ω P_l(w·ω) dω``. One set of ``2n-1`` axes serves
   every band (band ``l`` uses its first ``2l+1``), chosen once per order for conditioning
   (:func:`polygon_axes`).
2. **Boundary integrals.** On the sphere ``Δ P_l(w·ω) = -l(l+1) P_l``, and the surface gradient
   of ``t = w·ω`` is ``w - t ω``; the divergence theorem turns ``S_l`` (``l ≥ 1``) into a sum over
   the polygon's great-arc edges, on which ``(w - tω)·ν = ±w·n_e`` is constant (``n_e`` the
   unit normal of the edge's plane): ``S_l = 1/(l(l+1)) Σ_e (w·n_e) D_e(l)`` with
   ``D_e(l) = ∫_0^{Θ_e} P_l'(u(s)) ds`` and ``u(s) = w·ω_e(s) = A cos s + B sin s``.
   ``S_0`` is the polygon's solid angle (Van Oosterom–Strackee, per fan triangle).
3. **Recurrence over bands** (per edge and axis, no trigonometry inside the loop), with
   ``C(l) = ∫_0^Θ P_l(u) ds``: ``C(0) = Θ``, ``D(0) = 0``, ``D(1) = Θ``,
   ``D(l) = D(l-2) + (2l-1) C(l-1)`` (from ``P_l' = Σ (2k+1) P_k``, ``k = l-1, l-3, …``), and
   from ``d/ds[u' P_k(u)] = -u P_k + (r² - u²) P_k'`` with ``(1-u²) P_k' = k(P_{k-1} - u P_k)``:
   ``J = ∫ u P_{l-1} ds = (-[u' P_{l-1}(u)]_0^Θ - (w·n_e)² D(l-1) + (l-1) C(l-2)) / l`` and
   ``C(l) = ((2l-1) J - (l-1) C(l-2)) / l``. The end values ``u``, ``u'`` are dot products of
   ``w`` with the edge's end vertices and their tangents ``n_e × a``.

All geometry is done in the polygon's own frame (plane ``z = 0``, emitting towards ``+z``), where
the edge-plane normals ``(v_i - p) × (v_{i+1} - p)`` are exact to relative round-off even for a
point a hair above the plane, so grazing points stay accurate.

Spot lights are Point lights (sphere of radius ``shadow_soft_size``, ``lights.point_radiance`` units) whose
radiance along each ray is multiplied by :func:`spot_factor` of the *ray's* direction
(light sample → shading point) against the light's −Z axis — measured against Cycles.

Coefficient arrays are ``(..., n²)`` per unit radiance or ``(..., n², 3)`` with RGB last, as in
:mod:`.lights`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from . import lights, sh

__all__ = [
    "AREA_SHAPES",
    "MAX_STABLE_ORDER",
    "polygon_axes",
    "polygon_sh",
    "polygon_solid_angle",
    "polygon_irradiance",
    "ellipse_polygon",
    "area_light_polygon",
    "area_light_radiance",
    "area_spread_factor",
    "polygon_quadrature",
    "AreaLight",
    "area_light_sh",
    "spot_factor",
    "spot_smoothstep_terms",
    "SpotLight",
    "spot_light_sh",
    "spot_light_sh_centre",
    "spot_factor_blurred",
    "area_light_node_ops",
    "polygon_vector_irradiance",
    "area_light_cap_sh",
]

AREA_SHAPES = ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")
MAX_STABLE_ORDER = 30
"""Highest order verified against solid-angle quadrature: ≤ 1.4e-11 relative to order 20 in
tests/test_area_lights.py, 1.7e-11 at order 30 (docs/light_types.md); not verified beyond."""
DISK_SIDES = 64
"""Default sides of the equal-area polygon standing for a Disk/Ellipse (≤ 5e-7 relative at order 8)."""
_AXIS_SEEDS = 64


# --------------------------------------------------------------------------- axes


@functools.lru_cache(maxsize=None)
def _axes_and_inverses(order: int):
    """``2·order-1`` unit axes and per band ``M_l = (2l+1)/(4π) · Y_l⁻¹`` ((2l+1)², read-only).

    The axes are the best of ``_AXIS_SEEDS`` deterministic random sets (numpy PCG64, seeds 0..63)
    by the worst condition number of any band's ``Y_l`` over its first ``2l+1`` axes.
    """
    best = None
    for seed in range(_AXIS_SEEDS):
        w = np.random.default_rng(seed).normal(size=(2 * order - 1, 3))
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        y = sh.eval_basis(w, order)
        worst = 1.0
        for l in range(1, order):
            worst = max(worst, np.linalg.cond(y[: 2 * l + 1, l * l:(l + 1) ** 2]))
        if best is None or worst < best[0]:
            best = (worst, w, y)
    worst, w, y = best
    inverses = []
    for l in range(order):
        m = (2 * l + 1) / (4.0 * math.pi) * np.linalg.inv(y[: 2 * l + 1, l * l:(l + 1) ** 2])
        m.flags.writeable = False
        inverses.append(m)
    w.flags.writeable = False
    return w, tuple(inverses), float(worst)


def polygon_axes(order: int):
    """``(axes (2n-1, 3), inverses per band, worst condition number)`` used by :func:`polygon_sh`."""
    return _axes_and_inverses(sh._check_order(order))


# --------------------------------------------------------------------------- polygon frame


def _frame(vertices, emit_normal):
    """Orthonormal frame (3, 3 rows u, v, n) of a planar polygon emitting towards ``emit_normal``,
    its origin, and the vertices' 2-D coordinates ordered clockwise about ``n`` (that is,
    right-handed about the direction from a lit point towards the polygon)."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if v.shape[0] < 3 or not np.all(np.isfinite(v)):
        raise ValueError(f"a polygon needs at least 3 finite vertices, got shape {v.shape}")
    n = np.asarray(emit_normal, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(n)) or not np.any(n):
        raise ValueError(f"emit_normal must be a finite non-zero vector, got {emit_normal!r}")
    n = n / np.linalg.norm(n)
    origin = v.mean(axis=0)
    edge = v[1] - v[0]
    edge = edge - n * float(edge @ n)
    if not np.any(edge):
        edge = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        edge = edge - n * float(edge @ n)
    u = edge / np.linalg.norm(edge)
    frame = np.stack([u, np.cross(n, u), n])
    xy = (v - origin) @ frame[:2].T
    area2 = float(np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1]))
    if area2 > 0.0:  # counter-clockwise about n: reverse
        xy = xy[::-1].copy()
    return frame, origin, xy, abs(area2) / 2.0


def _edges(xy, q):
    """Per point (N) and edge (K) geometry from the points' local coordinates ``q`` (N, 3).

    Returns unit vectors to the vertices ``a`` (N, K, 3), unit edge-plane normals ``n`` (N, K, 3),
    edge arc angles ``theta`` (N, K), and fan determinants / norms for the solid angle.
    """
    dx = xy[None, :, 0] - q[:, None, 0]  # (N, K)
    dy = xy[None, :, 1] - q[:, None, 1]
    h = q[:, 2:3]  # (N, 1) height above the plane (> 0 for lit points)
    e = np.stack([dx, dy, np.broadcast_to(-h, dx.shape)], axis=-1)  # p → vertex
    length = np.sqrt(dx * dx + dy * dy + h * h)
    dx1, dy1 = np.roll(dx, -1, axis=1), np.roll(dy, -1, axis=1)
    # (v_i - p) × (v_{i+1} - p) with the plane at z = 0, written so no term cancels:
    cross = np.stack([h * (dy1 - dy), h * (dx - dx1), dx * dy1 - dy * dx1], axis=-1)
    cnorm = np.sqrt(np.einsum("nkc,nkc->nk", cross, cross))
    dot = dx * dx1 + dy * dy1 + h * h
    theta = np.arctan2(cnorm, dot)
    a = e / length[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        nrm = cross / cnorm[..., None]
    nrm = np.nan_to_num(nrm, nan=0.0)
    return a, nrm, theta, dx, dy, h, length


def _solid_angle_local(xy, dx, dy, h, length):
    """Solid angle (N,) of the polygon seen from the points (fan of Van Oosterom–Strackee
    triangles; the determinant ``h · cross2d`` is exact in the plane's frame)."""
    k = xy.shape[0]
    omega = np.zeros(dx.shape[0])
    for i in range(1, k - 1):
        j = i + 1
        det = h[:, 0] * ((xy[i, 0] - xy[0, 0]) * (xy[j, 1] - xy[0, 1]) - (xy[i, 1] - xy[0, 1]) * (xy[j, 0] - xy[0, 0]))
        det = -det  # clockwise about +z is right-handed about -z
        d0i = dx[:, 0] * dx[:, i] + dy[:, 0] * dy[:, i] + h[:, 0] ** 2
        dij = dx[:, i] * dx[:, j] + dy[:, i] * dy[:, j] + h[:, 0] ** 2
        dj0 = dx[:, j] * dx[:, 0] + dy[:, j] * dy[:, 0] + h[:, 0] ** 2
        den = length[:, 0] * length[:, i] * length[:, j] + d0i * length[:, j] + dij * length[:, 0] + dj0 * length[:, i]
        omega += 2.0 * np.arctan2(det, den)
    return omega


def _local_points(points, frame, origin):
    p = np.asarray(points, dtype=np.float64)
    lead = p.shape[:-1]
    if p.shape[-1:] != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"points must be finite with shape (..., 3), got {p.shape}")
    return (p.reshape(-1, 3) - origin) @ frame.T, lead


# --------------------------------------------------------------------------- polygon SH


def polygon_solid_angle(vertices, emit_normal, points) -> np.ndarray:
    """Solid angle [sr] (...,) of a convex planar polygon seen from ``points`` (..., 3); 0 where
    a point is not strictly on the emitting side (``emit_normal``)."""
    frame, origin, xy, _ = _frame(vertices, emit_normal)
    q, lead = _local_points(points, frame, origin)
    lit = q[:, 2] > 0.0
    out = np.zeros(q.shape[0])
    if np.any(lit):
        _, _, _, dx, dy, h, length = _edges(xy, q[lit])
        out[lit] = _solid_angle_local(xy, dx, dy, h, length)
    return out.reshape(lead)


def polygon_irradiance(vertices, emit_normal, points, normals) -> np.ndarray:
    """Lambert's exact irradiance (...,) per unit radiance on surfaces ``normals`` at ``points``
    from the polygon (no horizon clipping: the polygon must lie above each surface):
    ``E = ½ Σ_e Θ_e (n_e · N)`` with the edge normals oriented as in :func:`polygon_sh`."""
    frame, origin, xy, _ = _frame(vertices, emit_normal)
    q, lead = _local_points(points, frame, origin)
    nl = np.asarray(normals, dtype=np.float64).reshape(-1, 3) @ frame.T
    nl = np.broadcast_to(nl, q.shape)
    lit = q[:, 2] > 0.0
    out = np.zeros(q.shape[0])
    if np.any(lit):
        _, nrm, theta, *_ = _edges(xy, q[lit])
        out[lit] = 0.5 * np.einsum("nk,nkc,nc->n", theta, nrm, nl[lit])
    return out.reshape(lead)


def polygon_sh(vertices, emit_normal, points, order: int, chunk: int = 4096) -> np.ndarray:
    """Exact ``∫_{Ω(polygon)} y_lm(ω) dω`` (..., order²) of a convex planar polygon (unit radiance).

    ``vertices`` (K ≥ 3, 3) in either winding; the polygon emits towards ``emit_normal`` only
    (one-sided): a point on or behind its plane gets 0. ``points`` (..., 3). Multiply by the
    radiance ``L_e``. Verified against quadrature to ≤ 1.7e-11 relative up to order
    ``MAX_STABLE_ORDER`` (30), from grazing (height 1e-6 of the size) to 70 sizes away; a very
    thin polygon loses ~ε·ΣΘ_e/Ω (5000:1 seen edge-on: 1e-8 at order 8).
    """
    order = sh._check_order(order)
    frame, origin, xy, _ = _frame(vertices, emit_normal)
    q, lead = _local_points(points, frame, origin)
    out = np.zeros((q.shape[0], order * order))
    lit = np.flatnonzero(q[:, 2] > 0.0)
    axes, inverses, _ = _axes_and_inverses(order)
    axes_local = axes @ frame.T  # (D, 3): the zonal axes in the polygon's frame
    step = max(16, min(int(chunk), 2_000_000 // (xy.shape[0] * axes.shape[0])))  # ≲ 16 MB per temporary
    for a0 in range(0, lit.shape[0], step):
        idx = lit[a0:a0 + step]
        out[idx] = _polygon_rows(xy, q[idx], order, axes_local, inverses)
    return out.reshape(lead + (order * order,))


def _polygon_rows(xy, q, order, axes_local, inverses):
    a, nrm, theta, dx, dy, h, length = _edges(xy, q)
    a1 = np.roll(a, -1, axis=1)
    omega = _solid_angle_local(xy, dx, dy, h, length)
    res = np.empty((q.shape[0], order * order))
    res[:, 0] = omega / math.sqrt(4.0 * math.pi)
    if order == 1:
        return res
    # Per (point, edge, axis): u at both ends, u' at both ends, w·n_e.
    t0 = np.cross(nrm, a)  # tangent at the start (n × a)
    t1 = np.cross(nrm, a1)  # tangent at the end
    u0 = a @ axes_local.T  # (N, K, D)
    u1 = a1 @ axes_local.T
    du0 = t0 @ axes_local.T
    du1 = t1 @ axes_local.T
    wn = nrm @ axes_local.T
    wn2 = wn * wn
    th = theta[..., None]
    # Legendre values at the ends: P_{l-1}, P_{l-2}
    p0_prev, p0 = np.ones_like(u0), u0  # P_0(u0), P_1(u0)
    p1_prev, p1 = np.ones_like(u1), u1
    c_prev2 = np.broadcast_to(th, u0.shape).copy()  # C(0)
    c_prev = du0 - du1  # C(1) = ∫ u ds = u'(0) - u'(Θ)
    d_prev2 = np.zeros_like(u0)  # D(0)
    d_prev = np.broadcast_to(th, u0.shape).copy()  # D(1)
    # band 1: S_1 = ½ Σ_e (w·n_e) D_e(1)
    _band(res, inverses, 1, 0.5 * np.einsum("nkd,nkd->nd", wn, d_prev))
    # state for l = 2: need C(l-1)=c_prev, C(l-2)=c_prev2, D(l-1)=d_prev, D(l-2)=d_prev2,
    # P_{l-1}(u) = p (P_1), P_{l-2} = p_prev (P_0).
    for l in range(2, order):
        boundary = du1 * p1 - du0 * p0  # [u' P_{l-1}(u)]_0^Θ
        j = (-boundary - wn2 * d_prev + (l - 1.0) * c_prev2) / l
        c_new = ((2.0 * l - 1.0) * j - (l - 1.0) * c_prev2) / l
        d_new = d_prev2 + (2.0 * l - 1.0) * c_prev
        _band(res, inverses, l, np.einsum("nkd,nkd->nd", wn, d_new) / (l * (l + 1.0)))
        if l + 1 < order:
            p0_prev, p0 = p0, ((2.0 * l - 1.0) * u0 * p0 - (l - 1.0) * p0_prev) / l  # P_l(u0)
            p1_prev, p1 = p1, ((2.0 * l - 1.0) * u1 * p1 - (l - 1.0) * p1_prev) / l
            c_prev2, c_prev = c_prev, c_new
            d_prev2, d_prev = d_prev, d_new
    return res


def _band(res, inverses, l, s_l):
    """``res[:, band l] = S_l(w_d) · M_lᵀ`` over the band's first ``2l+1`` axes."""
    res[:, l * l:(l + 1) ** 2] = s_l[:, : 2 * l + 1] @ inverses[l].T


# --------------------------------------------------------------------------- Blender area lights


def ellipse_polygon(size_x: float, size_y: float, sides: int = DISK_SIDES) -> np.ndarray:
    """An equal-area regular ``sides``-gon (sides, 2) standing for an ellipse of diameters
    ``size_x``, ``size_y`` centred at 0 (counter-clockwise about +z). Equal area keeps the
    irradiance of a far point exact; the error falls as ``sides⁻⁴``: at order 8, 1e-3 of the
    largest coefficient at 8 sides, 7e-5 at 16, 5e-7 at 64 (default), 3e-8 at 128 (docs/light_types.md)."""
    sides = int(sides)
    if sides < 3:
        raise ValueError(f"an ellipse polygon needs at least 3 sides, got {sides}")
    t = 2.0 * math.pi * np.arange(sides) / sides
    scale = math.sqrt((2.0 * math.pi / sides) / math.sin(2.0 * math.pi / sides))
    return np.stack([0.5 * size_x * scale * np.cos(t), 0.5 * size_y * scale * np.sin(t)], axis=1)


def _shape_extent(shape: str, size: float, size_y: float):
    shape = str(shape).upper()
    if shape not in AREA_SHAPES:
        raise ValueError(f"area light shape must be one of {', '.join(AREA_SHAPES)}, got {shape!r}")
    sy = size if shape in ("SQUARE", "DISK") else size_y
    return shape, float(size), float(sy)


def area_light_polygon(shape: str, size: float, size_y: float = None, matrix_world=None,
                       sides: int = DISK_SIDES):
    """World-space polygon of a Blender Area light: ``(vertices (K, 3), emit_normal (3,), area)``.

    The light lies in its object's local XY plane, ``size`` × ``size_y`` (Square and Disk use
    ``size`` both ways; Disk/Ellipse ``size`` are diameters), and emits towards its local −Z.
    ``matrix_world`` (4×4, may scale) places it; ``area`` is the world-space area of the true
    shape (π/4 · size · size_y for Disk/Ellipse), the one Cycles divides the power by.
    """
    shape, sx, sy = _shape_extent(shape, size, size if size_y is None else size_y)
    if shape in ("SQUARE", "RECTANGLE"):
        xy = np.array([[-0.5 * sx, -0.5 * sy], [0.5 * sx, -0.5 * sy], [0.5 * sx, 0.5 * sy], [-0.5 * sx, 0.5 * sy]])
        local_area = sx * sy
    else:
        xy = ellipse_polygon(sx, sy, sides)
        local_area = math.pi / 4.0 * sx * sy
    m = np.eye(4) if matrix_world is None else np.asarray(matrix_world, dtype=np.float64)
    local = np.c_[xy, np.zeros(len(xy))]
    verts = local @ m[:3, :3].T + m[:3, 3]
    du, dv = m[:3, 0], m[:3, 1]
    normal = np.cross(du, dv)  # the plane's normal (any scale or shear) …
    if float(normal @ m[:3, 2]) > 0.0:  # … turned to the light's −Z side (mirrors included)
        normal = -normal
    area = local_area * float(np.linalg.norm(np.cross(du, dv)))
    return verts, normal, area


def area_light_radiance(power, area, color=1.0) -> np.ndarray:
    """Radiance ``L_e = c·P/(π A)`` [W/(m² sr)] of an Area light of power ``P`` and area ``A``
    (spread 180°), as measured against Cycles; a zero area is treated as 1e-30 m² (finite)."""
    a = max(float(area), 1e-30)
    return np.clip(lights._rgb(color, "colour") * float(power) / (math.pi * a), -lights.AMPLITUDE_MAX,
                   lights.AMPLITUDE_MAX)


def area_spread_factor(cos_theta, spread) -> np.ndarray:
    """Cycles' Area-light ``spread`` attenuation (measured: 0.05 % RMS, spreads 90° and 120°).

    ``cos θ`` is between the light's emitting normal and the ray leaving it (towards the shading
    point). ``g = max(0, 1 - tan θ / tan(s/2)) / K`` with ``K = sin²(s/2) - (s - sin s)/(2 tan(s/2))``
    so that ``∫ g cos θ dω = π`` (the emitted power does not change). ``s = 180°`` gives 1 (and 0
    behind the light); ``s → 0`` stays finite (the beam narrows to the normal, capped at 1e30).
    """
    c = np.asarray(cos_theta, dtype=np.float64)
    s = float(np.clip(spread, 0.0, math.pi))
    front = c > 0.0
    if s >= math.pi:
        return front.astype(np.float64)
    h = 0.5 * s
    if h < 1e-4:  # K → h²/2 · (1 - 2/3) … use the series: K = h²/3 + O(h⁴)
        k = h * h / 3.0
    else:
        k = math.sin(h) ** 2 - (s - math.sin(s)) / (2.0 * math.tan(h))
    k = max(k, 1e-30)
    with np.errstate(divide="ignore", invalid="ignore"):
        tan_t = np.sqrt(np.maximum(0.0, 1.0 - c * c)) / np.where(front, c, 1.0)
    g = np.where(front, np.maximum(0.0, 1.0 - tan_t / max(math.tan(h), 1e-300)), 0.0)
    return np.minimum(g / k, lights.AMPLITUDE_MAX)


def polygon_quadrature(vertices, emit_normal, points, order: int, radiance=None,
                       nodes: int = 24) -> np.ndarray:
    """``∫_{Ω(polygon)} f(ω) y_lm(ω) dω`` (..., order²) by quadrature over the solid angle.

    ``radiance(ω (M, 3)) -> (M,)`` is the radiance arriving from direction ``ω`` (default 1).
    Seen from a point, the polygon is a spherical polygon; it is split into spherical triangles
    ``(c, a_i, a_{i+1})`` about its mean direction ``c``, each the central projection of the flat
    triangle on those unit vectors: ``ω = x/|x|``, ``x = c + u(a_i - c) + uv(a_{i+1} - a_i)``,
    ``dω = det(c, a_i - c, a_{i+1} - a_i) u / |x|³ du dv``, the arcs cut into pieces of at most
    15° (signed: the fan centre ``c`` is the
    nadir when the point's foot is inside the polygon, else the vertices' mean direction). The integrand is smooth even for
    grazing or very thin polygons, so the Gauss–Legendre rule (``nodes``² per triangle) converges
    fast. No recurrence and no boundary integral: it is the tests' independent reference and the
    projection of Area lights with ``spread < 180°``; cost ``N · K · nodes² · order²``.
    """
    order = sh._check_order(order)
    frame, origin, xy, _ = _frame(vertices, emit_normal)
    q, lead = _local_points(points, frame, origin)
    t, w = np.polynomial.legendre.leggauss(nodes)
    t, w = 0.5 * (t + 1.0), 0.5 * w
    uu, vv = (g.reshape(-1) for g in np.meshgrid(t, t, indexing="ij"))
    ww = np.outer(w, w).reshape(-1) * uu
    out = np.zeros((q.shape[0], order * order))
    k = xy.shape[0]
    for n in np.flatnonzero(q[:, 2] > 0.0):
        x0, y0, hgt = q[n]
        e = np.c_[xy[:, 0] - x0, xy[:, 1] - y0, np.full(k, -hgt)]
        a = e / np.linalg.norm(e, axis=1, keepdims=True)
        # fan centre: the nadir when the point's foot is inside the polygon (then the spherical
        # polygon holds it), else the vertices' mean direction (inside a convex spherical polygon)
        cross2 = (xy[:, 0] - x0) * (np.roll(xy[:, 1], -1) - y0) - (xy[:, 1] - y0) * (np.roll(xy[:, 0], -1) - x0)
        if np.all(cross2 < 0.0):
            c = np.array([0.0, 0.0, -1.0])
        else:
            c = a.sum(axis=0)
            c /= np.linalg.norm(c)
        acc = np.zeros(order * order)
        for ai, aj in _arc_pieces(a):
            det = float(np.linalg.det(np.stack([c, ai - c, aj - ai])))
            x = c + uu[:, None] * (ai - c) + (uu * vv)[:, None] * (aj - ai)
            r = np.linalg.norm(x, axis=1)
            om = x / r[:, None]
            f = ww * det / r**3
            if radiance is not None:
                f = f * radiance(om @ frame)
            acc += f @ sh.eval_basis(om @ frame, order)
        out[n] = acc
    return out.reshape(lead + (order * order,))


def _arc_pieces(a, max_angle=math.pi / 12):
    """The polygon's great-arc edges (unit vertex directions ``a`` (K, 3)) cut into pieces of at
    most ``max_angle``, so no fan triangle's chord passes near the origin."""
    pieces = []
    k = a.shape[0]
    for i in range(k):
        p, q = a[i], a[(i + 1) % k]
        angle = math.atan2(float(np.linalg.norm(np.cross(p, q))), float(p @ q))
        m = max(1, math.ceil(angle / max_angle))
        t = np.arange(m + 1) / m
        if m > 1:
            s = math.sin(angle)
            pts = (np.sin((1.0 - t) * angle)[:, None] * p + np.sin(t * angle)[:, None] * q) / s
        else:
            pts = np.stack([p, q])
        pieces.extend(zip(pts[:-1], pts[1:]))
    return pieces


@dataclass
class AreaLight:
    """A Blender Area light: ``matrix_world`` (4×4), shape, size(s) [m], power [W], colour."""

    matrix_world: np.ndarray
    shape: str = "SQUARE"
    size: float = 1.0
    size_y: float = 1.0
    power: float = 1000.0
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    spread: float = math.pi
    name: str = ""
    sides: int = DISK_SIDES

    def __post_init__(self):
        m = np.asarray(self.matrix_world, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise ValueError(f"area light '{self.name}' needs a finite 4x4 matrix_world")
        self.matrix_world = m
        self.shape, self.size, self.size_y = _shape_extent(self.shape, self.size, self.size_y)
        self.size = lights._nonneg(self.size, f"size of light '{self.name}'")
        self.size_y = lights._nonneg(self.size_y, f"size_y of light '{self.name}'")
        self.power = lights._finite(self.power, f"power of light '{self.name}'")
        self.color = lights._rgb(self.color, f"colour of light '{self.name}'")
        self.spread = float(np.clip(lights._finite(self.spread, "spread"), 0.0, math.pi))

    def polygon(self):
        """``(vertices, emit_normal, area)`` in world space (:func:`area_light_polygon`)."""
        return area_light_polygon(self.shape, self.size, self.size_y, self.matrix_world, self.sides)

    @property
    def radiance(self) -> np.ndarray:
        return area_light_radiance(self.power, self.polygon()[2], self.color)


def area_light_sh(light: AreaLight, points, order: int, nodes: int = 16) -> np.ndarray:
    """SH radiance of an Area light at ``points`` (N, 3) → (N, n², 3) (exact for the polygon).

    A light of zero size (or a degenerate matrix) is the limit of a tiny polygon of the same
    power: ``L_lm = c·P/(π) · cos θ_l / r² · y_lm(ω̂)`` — one-sided, finite. ``spread < 180°``
    makes the radiance direction-dependent (:func:`area_spread_factor`): then the projection is
    by :func:`polygon_quadrature` (``nodes``), not in closed form."""
    order = sh._check_order(order)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    verts, normal, area = light.polygon()
    scale = float(np.max(np.abs(verts - verts.mean(axis=0)))) if len(verts) else 0.0
    if area <= 0.0 or not np.any(normal) or scale <= 1e-12 * max(1.0, float(np.max(np.abs(p - verts[0])))):
        return _tiny_area_sh(light, p, order)
    if light.spread < math.pi:
        n_hat = normal / np.linalg.norm(normal)
        unit = polygon_quadrature(verts, normal, p, order, nodes=nodes,
                                  radiance=lambda om: area_spread_factor(-(om @ n_hat), light.spread))
    else:
        unit = polygon_sh(verts, normal, p, order)
    return unit[:, :, None] * light.radiance[None, None, :]


def _tiny_area_sh(light: AreaLight, p, order):
    m = light.matrix_world
    centre = m[:3, 3]
    normal = -m[:3, 2]
    nn = np.linalg.norm(normal)
    normal = normal / nn if nn > 0 else np.array([0.0, 0.0, -1.0])
    d = p - centre  # light → point
    r2 = np.maximum(np.einsum("nk,nk->n", d, d), lights.DIST_MIN**2)
    cos_l = np.maximum(d @ normal, 0.0) / np.sqrt(r2)
    amp = np.clip((light.color * light.power / math.pi)[None, :] * (cos_l / r2)[:, None],
                  -lights.AMPLITUDE_MAX, lights.AMPLITUDE_MAX)
    dirs = -d
    dirs[:, 2] += 1e-300
    dirs[~np.any(dirs, axis=1)] = (0.0, 0.0, 1.0)
    return sh.eval_basis(dirs, order)[:, :, None] * amp[:, None, :]


# --------------------------------------------------------------------------- spot lights


def spot_smoothstep_terms(spot_size, blend):
    """``(cos_half, inv_width)`` with ``t = (cos γ - cos_half) · inv_width`` fed to the smoothstep.

    ``cos_half = cos(spot_size/2)``, ``inv_width = 1/((1 - cos_half) · blend)``; a zero width
    (blend 0 or spot size 0) gives a hard edge, represented by ``inv_width = 1e30`` (finite)."""
    s = float(np.clip(spot_size, 0.0, math.pi))
    b = float(np.clip(blend, 0.0, 1.0))
    cos_half = math.cos(0.5 * s)
    width = (1.0 - cos_half) * b
    return cos_half, (1.0 / width if width > 1e-30 else 1e30)


def spot_factor(direction_light_to_point, axis, spot_size, blend) -> np.ndarray:
    """Cycles' spot cone factor (...,) — measured here to 4e-4 (float32) on a floor.

    ``cos γ = d̂ · â`` with ``d̂`` the unit direction from the light (the emitting sample) to the
    shading point and ``â`` the light's −Z axis in world space; then
    ``t = clamp((cos γ - cos(spot_size/2)) / ((1 - cos(spot_size/2)) · blend), 0, 1)`` and the
    factor is ``3t² - 2t³``. No extra cosine. ``blend = 0`` is a hard edge (``cos γ > cos_half``).
    Node recipe: Vector Math Dot(normalize(d), a) → Subtract cos_half → Multiply inv_width →
    Clamp (Math, Use Clamp) → t·t·(3 - 2t). Finite for every input (zero direction → 0).
    """
    d = np.asarray(direction_light_to_point, dtype=np.float64)
    a = np.asarray(axis, dtype=np.float64)
    a = a / max(float(np.linalg.norm(a)), 1e-300)
    length = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_g = np.where(length > 0.0, (d @ a) / np.where(length > 0.0, length, 1.0), -1.0)
    cos_half, inv_width = spot_smoothstep_terms(spot_size, blend)
    t = np.clip((cos_g - cos_half) * inv_width, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass
class SpotLight:
    """A Blender Spot: a sphere light (:class:`lights.SphereLight` units) with a cone about
    ``axis`` (the light's world −Z), ``spot_size`` (full angle, rad) and ``blend``."""

    position: np.ndarray
    axis: np.ndarray
    spot_size: float = math.radians(45.0)
    blend: float = 0.15
    radius: float = 0.0
    power: float = 1000.0
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    soft_falloff: bool = False
    name: str = ""

    def __post_init__(self):
        a = np.asarray(self.axis, dtype=np.float64).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.any(a):
            raise ValueError(f"spot '{self.name}' has no valid axis {self.axis!r}")
        self.axis = a / np.linalg.norm(a)
        self.spot_size = float(np.clip(lights._finite(self.spot_size, "spot_size"), 0.0, math.pi))
        self.blend = float(np.clip(lights._finite(self.blend, "blend"), 0.0, 1.0))
        self.sphere = lights.SphereLight(self.position, self.radius, self.power, self.color, self.name,
                                         self.soft_falloff)
        self.position = self.sphere.position


def spot_factor_blurred(direction_light_to_point, axis, spot_size, blend, sin_alpha) -> np.ndarray:
    """The cone factor averaged over a light cap of half-angle α (``sin_alpha``), as Cycles' per-ray
    cone does for a Spot with a radius: the uniform disk's angular marginal (a semicircle of
    variance α²/4 and fourth moment α⁴/8) is matched by three angles,
    ``¼ g(γ - α/√2) + ½ g(γ) + ¼ g(γ + α/√2)`` with ``γ`` the centre direction's angle to the axis.
    Node cost: one arccos, two cosines, three smoothsteps (~35 Math nodes). ``sin_alpha = 0`` is
    :func:`spot_factor`."""
    d = np.asarray(direction_light_to_point, dtype=np.float64)
    a = np.asarray(axis, dtype=np.float64)
    a = a / max(float(np.linalg.norm(a)), 1e-300)
    length = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_g = np.where(length > 0.0, (d @ a) / np.where(length > 0.0, length, 1.0), -1.0)
    gamma = np.arccos(np.clip(cos_g, -1.0, 1.0))
    alpha = np.arcsin(np.clip(np.asarray(sin_alpha, dtype=np.float64), 0.0, 1.0))
    cos_half, inv_width = spot_smoothstep_terms(spot_size, blend)

    def g(angle):
        t = np.clip((np.cos(np.clip(angle, 0.0, math.pi)) - cos_half) * inv_width, 0.0, 1.0)
        return t * t * (3.0 - 2.0 * t)

    s = alpha / math.sqrt(2.0)
    return 0.25 * g(np.abs(gamma - s)) + 0.5 * g(gamma) + 0.25 * g(gamma + s)


def spot_light_sh_centre(light: SpotLight, points, order: int, window=None, blur: bool = True) -> np.ndarray:
    """Node-friendly Spot SH (N, n², 3): the sphere light's SH times the cone factor of the
    direction from the light's centre — exact for radius 0. For a finite radius Cycles applies the
    cone per ray (:func:`spot_light_sh`), which blurs the edge by the cap's half-angle α; ``blur``
    (default) models that with :func:`spot_factor_blurred`."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    base = lights.sphere_light_sh(light.sphere, p, order, window)
    d = p - light.position
    if blur and light.radius > 0.0:
        dist = np.sqrt(np.einsum("nk,nk->n", d, d) + float(light.soft_falloff) * light.radius**2)
        f = spot_factor_blurred(d, light.axis, light.spot_size, light.blend,
                                np.minimum(light.radius / np.maximum(dist, lights.DIST_MIN), 1.0))
    else:
        f = spot_factor(d, light.axis, light.spot_size, light.blend)
    return base * f[:, None, None]


def spot_light_sh(light: SpotLight, points, order: int, nodes: int = 24) -> np.ndarray:
    """Spot SH (N, n², 3) as Cycles lights it: radiance ``L_e · spot_factor(−ω)`` over the cap
    (per ray, measured: 0.5 % RMS against a 256-sample bake with r/d = 0.5, against 75 % for the
    centre factor). Product Gauss–Legendre quadrature over the cap, ``nodes`` × ``2·nodes``
    (exact to ~1e-6 for smooth cones; a hard edge converges as 1/nodes). Radius 0 → the centre form."""
    order = sh._check_order(order)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if light.radius <= 0.0:
        return spot_light_sh_centre(light, p, order)
    amp, shape, dirs = lights.sphere_light_terms(light.sphere, p, order)
    # cap half-angle per point, as the sphere model uses it (hard: sin α = r/d; soft: r/√(d²+r²))
    d2 = np.einsum("nk,nk->n", dirs, dirs)
    q = np.sqrt(d2 + float(light.soft_falloff) * light.radius**2)
    x = np.minimum(light.radius / np.maximum(q, lights.DIST_MIN), 1.0)
    cos_a = np.where(x >= 1.0, -1.0, np.sqrt(np.maximum(0.0, (1.0 - x) * (1.0 + x))))  # inside: all round
    t, w = np.polynomial.legendre.leggauss(nodes)
    n_phi = 2 * nodes
    phi = (np.arange(n_phi) + 0.5) * (2.0 * math.pi / n_phi)
    z = cos_a[:, None] + (1.0 - cos_a[:, None]) * 0.5 * (t[None, :] + 1.0)  # (N, nodes)
    wz = (1.0 - cos_a[:, None]) * 0.5 * w[None, :] * (2.0 * math.pi / n_phi)
    st = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    wdir = dirs / np.sqrt(d2)[:, None]
    helper = np.where(np.abs(wdir[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(wdir, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(wdir, u)
    om = (st[:, :, None, None] * (np.cos(phi)[None, None, :, None] * u[:, None, None, :]
                                  + np.sin(phi)[None, None, :, None] * v[:, None, None, :])
          + z[:, :, None, None] * wdir[:, None, None, :])  # (N, nodes, n_phi, 3)
    g = spot_factor(-om, light.axis, light.spot_size, light.blend)  # ray direction is −ω
    weight = g * wz[:, :, None]
    y = sh.eval_basis(om.reshape(-1, 3), order).reshape(om.shape[:3] + (order * order,))
    unit = np.einsum("nab,nabc->nc", weight, y)
    # the cap integral of a unit-radiance cap is 2π I_l; amp·shape = 2π L_e I_l per band
    le = amp / np.maximum(x * x, 1e-300)[:, None] / (2.0 * math.pi)  # L_e (N, 3)
    return unit[:, :, None] * le[:, None, :]


# --------------------------------------------------------------------------- node cost


def area_light_node_ops(order: int, sides: int = 4) -> dict:
    """Scalar operations per shading point and light for the exact polygon projection, counted
    from :func:`_polygon_rows` (a Math node is one; a Vector Math node does three).

    Per vertex 12 (vector, length, normalise); per edge 42 (cross, norm, atan2, two tangents);
    per edge and axis 26 (five dot products, a square) plus 24 per band step ``l ≥ 2``
    (end-point Legendre values, ``J``, ``C``, ``D``, the ``w·n_e D`` sum); the fan's solid angle
    25 per triangle; the per-band ``M_l`` products ``2 Σ (2l+1)²``. ``cap_ops`` is the same for the
    equivalent-cap approximation (:func:`area_light_cap_sh`): solid angle, irradiance vector and a
    Point light's cap (``≈ 6 n`` for the cap factors, ``≈ 3 n²`` for the basis)."""
    n, k = int(order), int(sides)
    d = 2 * n - 1
    exact = 12 * k + 42 * k + k * d * (26 + 24 * max(0, n - 2)) + 25 * max(0, k - 2) \
        + 2 * sum((2 * l + 1) ** 2 for l in range(n))
    cap = 12 * k + 20 * k + 25 * max(0, k - 2) + 12 + 6 * n + 3 * n * n
    return {"order": n, "sides": k, "axes": d, "scalar_ops": exact, "cap_ops": cap}


def polygon_vector_irradiance(vertices, emit_normal, points) -> np.ndarray:
    """Irradiance vector (..., 3) per unit radiance, ``∫_Ω ω dω = ½ Σ_e Θ_e n_e`` (world axes)."""
    frame, origin, xy, _ = _frame(vertices, emit_normal)
    q, lead = _local_points(points, frame, origin)
    out = np.zeros((q.shape[0], 3))
    lit = q[:, 2] > 0.0
    if np.any(lit):
        _, nrm, theta, *_ = _edges(xy, q[lit])
        out[lit] = 0.5 * np.einsum("nk,nkc->nc", theta, nrm) @ frame
    return out.reshape(lead + (3,))


def area_light_cap_sh(light: AreaLight, points, order: int, method: str = "vector") -> np.ndarray:
    """Cheap approximation (N, n², 3) of :func:`area_light_sh`: a cap of uniform radiance ``L_e``.

    ``"vector"``: the cap has the polygon's exact solid angle Ω (``2π(1 - cos α) = Ω``) and points
    along its irradiance vector ``½ Σ Θ_e n_e`` — exact in band 0, exact in direction in band 1.
    ``"centre"``: the cap points at the light's centre with the projected solid angle
    ``A cos θ_l / d²`` (clamped to 2π) — a Point-light-like evaluation plus one dot product.
    ``spread < 180°``: times :func:`area_spread_factor` of the cap's direction.
    Errors against the exact projection and Cycles: docs/light_types.md.
    """
    order = sh._check_order(order)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    verts, normal, area = light.polygon()
    n_hat = normal / np.linalg.norm(normal)
    if method == "vector":
        omega = polygon_solid_angle(verts, normal, p)
        direction = polygon_vector_irradiance(verts, normal, p)
    elif method == "centre":
        centre = light.matrix_world[:3, 3]
        d = centre - p
        r2 = np.einsum("nk,nk->n", d, d)
        cos_l = np.maximum(-(d @ n_hat), 0.0) / np.sqrt(np.maximum(r2, 1e-300))
        omega = np.minimum(area * cos_l / np.maximum(r2, 1e-300), 2.0 * math.pi)
        direction = d
    else:
        raise ValueError(f"method must be 'vector' or 'centre', got {method!r}")
    if light.spread < math.pi:  # the spread factor of the cap's direction (ray leaving the light: −d̂)
        length = np.linalg.norm(direction, axis=1)
        cos_t = -(direction @ n_hat) / np.maximum(length, 1e-300)
        spread = area_spread_factor(cos_t, light.spread)
    else:
        spread = None
    f = np.clip(omega / (2.0 * math.pi), 0.0, 1.0)  # 1 - cos α
    sin_alpha = np.sqrt(np.maximum(f * (2.0 - f), 0.0))
    ok = (omega > 0.0) & np.any(direction != 0.0, axis=1)
    out = np.zeros((p.shape[0], order * order, 3))
    if np.any(ok):
        unit = sh.sphere_light_coeffs(direction[ok], sin_alpha[ok], order)
        out[ok] = unit[:, :, None] * light.radiance[None, None, :]
        if spread is not None:
            out[ok] *= spread[ok, None, None]
    return out
