"""Light descriptions in Blender's units → SH radiance coefficients (pure numpy, float64).

Conventions (measured against Cycles; docs/shading.md):

* A **sphere light** (Blender Point light) of power ``P`` [W], radius ``r`` [m] and colour ``c``
  has surface radiance ``L_e = c·P / (4π² r²)``. Seen from a point at distance ``d`` it is a cap
  with ``sin α = r/d``, and ``L_lm = 2π L_e I_l(cos α) y_lm(ω̂)``. Because
  ``2π L_e · x² = c·P / (2π d²)`` with ``x = r/d``, we write ``L_lm = A · f_l · y_lm(ω̂)`` with
  the *amplitude* ``A = Φ / max(d, r)²``, ``Φ = c·P/(2π)``, and the *shape*
  ``f_l = I_l / x²`` outside the light (``f_l → 1/2`` as ``r → 0``: the point-light limit, finite)
  or ``f = (2, 0, 0, …)`` inside it (``d ≤ r``: the whole sphere glows with ``L_e``).
  The GPU node tree (``blender/preview.py``) evaluates exactly this factorisation.
* A **Sun** of strength ``S`` (irradiance on a facing surface, W/m²) and angular diameter
  ``angle`` is a cap of half-angle ``angle/2`` at infinity, normalised so a facing surface
  receives exactly ``S``: ``L_lm = 2 S c · f_l · y_lm(ω̂)`` with ``ω̂`` pointing *to* the sun.
* A **negative** power, Sun strength or World strength (Blender allows them) subtracts light,
  linearly, as Cycles does; the shading's clamp of the sum keeps the result non-negative.
* The **World** colour ``c`` at strength ``S`` is uniform radiance ``c·S``: ``L_00 = c S √(4π)``.
* An **equirectangular environment** image follows Blender's Environment Texture mapping
  (``u = 1/2 - atan2(ω_y, ω_x)/(2π)``, ``v = atan2(ω_z, √(ω_x²+ω_y²))/π + 1/2``, row 0 at the
  bottom), projected with exact per-pixel solid angles ``Δφ · (sin θ_top - sin θ_bottom)``
  (elevation θ).

All SH maths is delegated to :mod:`.sh`. Coefficient arrays are ``(..., n², 3)`` (RGB last).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import sh

__all__ = [
    "DIST_MIN",
    "AMPLITUDE_MAX",
    "SphereLight",
    "SunLight",
    "point_radiance",
    "point_amplitude_factor",
    "sphere_light_terms",
    "spot_cone",
    "is_area",
    "area_local_slot",
    "area_local_sh",
    "sphere_light_sh",
    "sun_sh",
    "world_sh",
    "equirect_directions",
    "equirect_solid_angles",
    "equirect_sh",
    "project_distant",
    "band_limit",
    "BandLimit",
]

DIST_MIN = 1e-9
"""Smallest light distance [m] used: a receiver exactly at a radius-0 light sees it from 1 nm."""
AMPLITUDE_MAX = 1e30
"""Cap on ``|A|`` (the amplitude) so float32 (GPU, attributes) never overflows to inf."""
_DZ = 1e-15
"""Added to the z of every light direction so a zero vector has a defined direction (+z)."""
_X_MIN = 1e-12
"""Below this ``sin α`` the cap shape equals the point limit to double precision."""


def _rgb(value, what: str) -> np.ndarray:
    c = np.asarray(value, dtype=np.float64)
    if c.ndim == 0:
        c = np.full(3, float(c))
    c = c.reshape(-1)[:3]
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"{what} must be a finite RGB triple, got {value!r}")
    return np.maximum(c, 0.0)


def _nonneg(value, what: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f"{what} must be a finite number >= 0, got {value!r}")
    return v


def _finite(value, what: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return v


@dataclass
class SphereLight:
    """A Blender Point light as a sphere light; ``position`` in world space [m]."""

    position: np.ndarray
    radius: float = 0.0
    power: float = 1000.0
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    name: str = ""
    soft_falloff: bool = False
    spot_axis: np.ndarray | None = None
    """A Blender Spot: its world −Z (unit); ``None`` for a Point light (no cone)."""
    spot_size: float = math.pi
    spot_blend: float = 0.0
    shadow: bool = True
    """Blender's *Shadow* (``use_shadow``); ``False``: shaded LOCAL with the unshadowed transfer
    (``shading.unshadowed_sum``), as Cycles lights with it through every occluder."""

    def __post_init__(self):
        self.shadow = bool(self.shadow)
        p = np.asarray(self.position, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"light '{self.name}' has a non-finite position {self.position!r}")
        self.position = p
        self.radius = _nonneg(self.radius, f"radius of light '{self.name}'")
        self.power = _finite(self.power, f"power of light '{self.name}'")  # < 0 subtracts, as in Cycles
        self.color = _rgb(self.color, f"colour of light '{self.name}'")
        if self.spot_axis is not None:
            a = np.asarray(self.spot_axis, dtype=np.float64).reshape(-1)
            if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.any(a):
                raise ValueError(f"spot '{self.name}' has no valid axis {self.spot_axis!r}")
            self.spot_axis = a / np.linalg.norm(a)
            self.spot_size = float(np.clip(_finite(self.spot_size, f"spot size of '{self.name}'"), 0.0, math.pi))
            self.spot_blend = float(np.clip(_finite(self.spot_blend, f"spot blend of '{self.name}'"), 0.0, 1.0))

    @property
    def amplitude_factor(self) -> np.ndarray:
        """``Φ = c·P/(2π)`` (RGB), the numerator of the amplitude ``A = Φ/max(d, r)²``."""
        return point_amplitude_factor(self.power, self.color)


@dataclass
class SunLight:
    """A Blender Sun; ``direction`` points from the scene *towards* the sun (world space)."""

    direction: np.ndarray
    angle: float = 0.0
    strength: float = 1.0
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    name: str = ""

    def __post_init__(self):
        d = np.asarray(self.direction, dtype=np.float64).reshape(-1)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.any(d):
            raise ValueError(f"sun '{self.name}' has no valid direction {self.direction!r}")
        self.direction = d / np.linalg.norm(d)
        self.angle = min(_nonneg(self.angle, f"angle of sun '{self.name}'"), math.pi)
        self.strength = _finite(self.strength, f"strength of sun '{self.name}'")  # < 0 subtracts
        self.color = _rgb(self.color, f"colour of sun '{self.name}'")


def point_radiance(power, radius, color=1.0) -> np.ndarray:
    """Surface radiance ``L_e = c·P/(4π² r²)`` [W/(m² sr)] of a Point light (inf for r = 0)."""
    with np.errstate(divide="ignore"):
        return _rgb(color, "colour") * float(power) / (4.0 * math.pi**2 * float(radius) ** 2)


def point_amplitude_factor(power, color=1.0) -> np.ndarray:
    """``Φ = c·P/(2π)`` [W/sr]: ``A = Φ/d²`` is the light's SH amplitude at distance ``d``."""
    return _rgb(color, "colour") * (float(power) / (2.0 * math.pi))


def _cap_shape(x: np.ndarray, order: int) -> np.ndarray:
    """``f_l = I_l(x)/x²`` outside (clamped at the point limit), ``(2, 0, …)`` inside (x ≥ 1)."""
    inside = x >= 1.0
    xs = np.clip(x, _X_MIN, 1.0 - 1e-16)
    shape = sh.cap_zonal(xs, order) / (xs * xs)[..., None]
    if np.any(inside):
        shape[inside] = sh.cap_zonal(np.ones(1), order)[0]
    return shape


def sphere_light_terms(light: SphereLight, points, order: int, window=None):
    """Factored SH of a sphere light seen from ``points`` (N, 3).

    Returns ``(amplitude (N, 3), shape (N, order), directions (N, 3))`` with
    ``L_lm = amplitude · shape_l · y_lm(direction)``. ``window`` (a kind such as ``"hanning"``, or
    per-band factors) multiplies the shape per band. Finite for every input: radius 0, a
    receiver at the light centre, inside the light, at 1e6 distance, power 0.
    """
    order = sh._check_order(order)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    amp, shape, dirs = _terms(light.position[None, :] - p, np.full(n, light.radius),
                              np.broadcast_to(light.amplitude_factor, (n, 3)), order, window,
                              np.full(n, float(light.soft_falloff)))
    if light.spot_axis is not None:
        amp = amp * spot_cone(light, dirs)[:, None]
    return amp, shape, dirs


AREA_SLOT_SIDES = 8
"""A LOCAL Area light's polygon in the node group: 8 vertices (a Square or Rectangle with its
edge midpoints, a Disk or Ellipse as the equal-area octagon, docs/light_types.md)."""


AREA_MIN = 1e-12
"""A LOCAL Area light of less area [m²] (under 1 µm across) is dark in the preview, nodes and CPU
alike (DISTANT takes the point limit, ``light_shapes.area_light_sh``)."""


def is_area(light) -> bool:
    """True for a ``light_shapes.AreaLight`` (a LOCAL slot shaded by its equivalent cap)."""
    return hasattr(light, "shape") and hasattr(light, "matrix_world")


def area_local_slot(light):
    """The Area light a LOCAL slot shades: ``light`` with its 8-vertex polygon (a Square or
    Rectangle keeps its 4 corners) and spread 180°; ``None`` when its area is under
    :data:`AREA_MIN` (dark)."""
    from dataclasses import replace

    slot = replace(light, sides=AREA_SLOT_SIDES, spread=math.pi)
    return slot if slot.polygon()[2] >= AREA_MIN else None  # else: float noise times a huge radiance


def area_local_sh(light, points, order: int) -> np.ndarray:
    """What the node group evaluates for a LOCAL Area light (N, n², 3): the equivalent cap
    (``light_shapes.area_light_cap_sh``, exact solid angle along the irradiance vector) of its
    8-vertex polygon, spread taken as 180° (``scene_lights`` names a narrower one)."""
    from .light_shapes import area_light_cap_sh

    slot = area_local_slot(light)
    if slot is None:
        return np.zeros((np.asarray(points).reshape(-1, 3).shape[0], order * order, 3))
    return area_light_cap_sh(slot, points, order)


def spot_cone(light: SphereLight, dirs) -> np.ndarray:
    """A Spot's cone factor (M,) for directions ``dirs`` (M, 3) from the shading points to the
    light: ``light_shapes.spot_factor_blurred`` with the cap's ``sin α = r/max(q, DIST_MIN)``
    (``q² = d² + s·r²``, as :func:`_terms`), what the node group evaluates per shading point
    (docs/light_types.md). 1 for a Point light."""
    from .light_shapes import spot_factor_blurred

    dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    if light.spot_axis is None:
        return np.ones(dirs.shape[0])
    d2 = np.einsum("nk,nk->n", dirs, dirs)
    q = np.sqrt(d2 + float(light.soft_falloff) * light.radius * light.radius)
    x = light.radius / np.maximum(q, DIST_MIN)
    return spot_factor_blurred(-dirs, light.spot_axis, light.spot_size, light.spot_blend, np.minimum(x, 1.0))


def _terms(dirs, radius, phi, order, window, soft=0.0):
    """Shared core of the sphere-light factorisation for M (light, point) pairs.

    ``soft`` (0 or 1 per pair) is Blender's Soft Falloff: the light then acts as a disk of radius
    r facing the receiver, which from the receiver is the cap ``tan α = r/d``: ``q² = d² + r²``
    takes the place of ``d²`` (``sin α = r/q``, amplitude ``Φ/q²``), and it is never "inside".
    """
    dirs = np.array(dirs, dtype=np.float64)
    dirs[:, 2] += _DZ
    d2 = np.einsum("nk,nk->n", dirs, dirs)
    q = np.sqrt(d2 + soft * radius * radius)
    d_eff = np.maximum(q, DIST_MIN)
    x = radius / d_eff
    shape = _cap_shape(x, order)
    if window is not None:
        shape = shape * _window_factors(window, order)
    reach = np.maximum(d_eff, radius)
    amp = np.clip(phi / (reach * reach)[:, None], -AMPLITUDE_MAX, AMPLITUDE_MAX)
    return amp, shape, dirs


def _window_factors(window, order: int) -> np.ndarray:
    if isinstance(window, str):
        return sh.window_factors(order, window)
    w = np.asarray(window, dtype=np.float64)
    if w.shape != (order,):
        raise ValueError(f"window factors must have {order} bands, got shape {w.shape}")
    return w


def sphere_light_sh(light: SphereLight, points, order: int, window=None) -> np.ndarray:
    """SH radiance of a sphere light at ``points`` (N, 3) → (N, n², 3)."""
    amp, shape, dirs = sphere_light_terms(light, points, order, window)
    y = sh.zonal_to_coeffs(shape, dirs, order)
    return y[:, :, None] * amp[:, None, :]


def sun_sh(sun: SunLight, order: int, window=None) -> np.ndarray:
    """SH radiance of a Sun → (n², 3); a surface facing it receives irradiance ``S·c`` exactly."""
    order = sh._check_order(order)
    x = np.array([min(math.sin(sun.angle / 2.0), 1.0 - 1e-12)])
    shape = _cap_shape(x, order)[0]
    if window is not None:
        shape = shape * _window_factors(window, order)
    y = sh.zonal_to_coeffs(shape, sun.direction, order)
    return y[:, None] * (2.0 * sun.strength * sun.color)[None, :]


def world_sh(color, strength: float, order: int) -> np.ndarray:
    """Uniform World radiance ``c·S`` → (n², 3) (only ``L_00 = c S √(4π)`` is non-zero)."""
    order = sh._check_order(order)
    out = np.zeros((order * order, 3))
    out[0] = _rgb(color, "World colour") * _finite(strength, "World strength") * math.sqrt(4 * math.pi)
    return out


def equirect_directions(height: int, width: int) -> np.ndarray:
    """World directions of pixel centres (H, W, 3); row 0 is the bottom row (v = 0)."""
    v = (np.arange(height) + 0.5) / height
    u = (np.arange(width) + 0.5) / width
    elev = (v - 0.5) * math.pi
    az = (0.5 - u) * 2.0 * math.pi  # u = 1/2 - atan2(y, x)/(2π)  ⇒  az = atan2(y, x)
    ce = np.cos(elev)[:, None]
    return np.stack(
        [ce * np.cos(az)[None, :], ce * np.sin(az)[None, :], np.broadcast_to(np.sin(elev)[:, None], (height, width))],
        axis=-1,
    )


def equirect_solid_angles(height: int, width: int) -> np.ndarray:
    """Exact solid angle [sr] of every pixel (H, W); they sum to 4π."""
    edges = np.sin((np.arange(height + 1) / height - 0.5) * math.pi)
    return np.broadcast_to((np.diff(edges) * (2.0 * math.pi / width))[:, None], (height, width))


def equirect_sh(image, order: int, rotation=None, strength: float = 1.0) -> np.ndarray:
    """Project an equirectangular radiance image (H, W, ≥3; row 0 at the bottom) → (n², 3).

    ``rotation`` is the 3×3 rotation ``R`` of a Mapping node in front of the texture: the World
    radiance is ``L(ω) = E(R ω)``, so the image's coefficients are rotated by ``Rᵀ``.
    """
    order = sh._check_order(order)
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] < 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"environment image must have shape (H, W, 3 or 4), got {img.shape}")
    rgb = np.nan_to_num(img[:, :, :3], nan=0.0, posinf=0.0, neginf=0.0)
    h, w = rgb.shape[:2]
    weights = equirect_solid_angles(h, w)
    y = sh.eval_basis(equirect_directions(h, w).reshape(-1, 3), order)
    coeffs = y.T @ (rgb.reshape(-1, 3) * weights.reshape(-1, 1)) * _finite(strength, "World strength")
    if rotation is not None:
        coeffs = sh.rotate(coeffs.T, np.asarray(rotation, dtype=np.float64).T, order).T
    return coeffs


def project_distant(order: int, spheres=(), suns=(), world=None, center=(0.0, 0.0, 0.0), window=None):
    """Classic PRT projection of all lights at one point ``center`` → (n², 3).

    ``world`` is an (n², 3) array (from :func:`world_sh` or :func:`equirect_sh`) or ``None``.
    """
    order = sh._check_order(order)
    out = np.zeros((order * order, 3))
    c = np.asarray(center, dtype=np.float64).reshape(3)
    areas = [light for light in spheres if is_area(light)]
    spheres = [light for light in spheres if not is_area(light)]
    if areas:
        from dataclasses import replace

        from .light_shapes import DISK_SIDES, area_light_sh

        for light in areas:  # exact polygon (64-gon Disk/Ellipse, spread by quadrature) at the centre
            out += area_light_sh(replace(light, sides=DISK_SIDES), c[None], order)[0]
    if len(spheres):
        pos = np.array([light.position for light in spheres])
        radius = np.array([light.radius for light in spheres])
        phi = np.array([light.amplitude_factor for light in spheres])
        soft = np.array([float(light.soft_falloff) for light in spheres])
        amp, shape, dirs = _terms(pos - c, radius, phi, order, window, soft)  # all lights at once
        for i, light in enumerate(spheres):
            if light.spot_axis is not None:  # a Spot: its cone factor at the centre
                amp[i] *= spot_cone(light, dirs[i:i + 1])[0]
        out += sh.zonal_to_coeffs(shape, dirs, order).T @ amp
    for sun in suns:
        out += sun_sh(sun, order, window)
    if world is not None:
        out += np.asarray(world, dtype=np.float64)
    return out


@dataclass
class BandLimit:
    """How well order ``n`` holds a cap light (see :func:`band_limit`)."""

    energy_share: float
    """Share of the cap's L² energy ``∫ L²`` that bands ``l < n`` hold (1 = exact)."""
    negative_lobe: float
    """Most negative radiance of the truncated cap, as a fraction of its peak (0 = no ringing)."""


def band_limit(sin_alpha: float, order: int, window=None) -> BandLimit:
    """Band-limit figure of a cap of half-angle α (``sin α = r/d``; a Sun: ``sin(angle/2)``).

    The cap's indicator has ``∫ L² dω = 2π I_0`` and band ``l`` holds ``π (2l+1) I_l²`` of it, so
    ``energy_share = Σ_{l<n} (2l+1) f_l² x² / (2 f_0)`` with ``f_l = I_l / x²`` (stable for tiny
    caps; tends to 0 for a point light, which no finite order resolves). ``negative_lobe`` is
    ``min_t L_n(t) / max_t L_n(t)`` of the reconstructed zonal profile
    ``L_n(t) = Σ_l (2l+1)/2 · I_l · σ_l · P_l(t)``.
    """
    order = sh._check_order(order)
    x = float(sin_alpha)
    if not math.isfinite(x) or x < 0:
        raise ValueError(f"sin_alpha must be a finite number >= 0, got {sin_alpha!r}")
    if x >= 1.0:
        return BandLimit(1.0, 0.0)
    xs = max(x, _X_MIN)
    f = _cap_shape(np.array([xs]), order)[0]
    sigma = np.ones(order) if window is None else _window_factors(window, order)
    l = np.arange(order)
    share = float(np.sum((2 * l + 1) * (f * sigma) ** 2) * xs * xs / (2.0 * f[0]))
    t = np.linspace(-1.0, 1.0, 2049)
    profile = np.polynomial.legendre.legval(t, (2 * l + 1) / 2.0 * f * sigma)
    peak = float(np.max(profile))
    lobe = float(min(0.0, np.min(profile)) / peak) if peak > 0 else 0.0
    return BandLimit(min(share, 1.0), lobe)
