"""CPU PRT shading: ``L_out = albedo · max(0, Σ_i L_i T_i)`` per channel (pure numpy).

The sum over coefficients (and over lights) is clamped, never a single term. Transfer is
``(N, n²)`` (grey) or ``(N, 3, n²)`` (coloured: one transfer vector per RGB channel). Light
radiance coefficients are RGB: ``(n², 3)`` for distant light (Sun, World, or the DISTANT model's
per-object projection) and per shading point for LOCAL sphere lights (see
:func:`.lights.sphere_light_terms`). The result is outgoing radiance (N, 3), the value a Cycles
``EMIT`` bake of the preview reads back; finite for every input (clamped to
``lights.AMPLITUDE_MAX``).
"""

from __future__ import annotations

import numpy as np

from . import lights as _lights
from . import sh

__all__ = ["transfer_order", "shade", "local_sum", "local_shells_sum", "unshadowed_sum", "distant_sum"]


def transfer_order(transfer) -> int:
    """SH order of a transfer array (..., n²); raises if the last axis is not a square."""
    t = np.asarray(transfer)
    n = int(round(np.sqrt(t.shape[-1]))) if t.ndim else 0
    if t.ndim not in (2, 3) or n < 1 or n * n != t.shape[-1] or (t.ndim == 3 and t.shape[1] != 3):
        raise ValueError(f"transfer must have shape (N, n²) or (N, 3, n²), got {t.shape}")
    return n


def _dot(transfer: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``Σ_i w_i T_i`` per point; grey → (N,), coloured → (N, 3)."""
    if transfer.ndim == 2:
        return np.einsum("ni,ni->n", transfer, weights)
    return np.einsum("nci,ni->nc", transfer, weights)


def casts_no_shadow(light) -> bool:
    """A Point or Spot light with Blender's *Shadow* off (``SphereLight.shadow``): it is shaded
    with the unshadowed transfer. (Area lights keep the baked transfer.)"""
    return not _lights.is_area(light) and not getattr(light, "shadow", True)


def unshadowed_sum(positions, normals, spheres, order: int, window=None) -> np.ndarray:
    """``Σ_lights Σ_i u_i(n) L_i(p)`` (N, 3): each sphere light through the unshadowed transfer
    ``u(n)`` (the clamped cosine of the shading normal), by the addition theorem
    (``shells.unshadowed_light_dot``) — no rays, no stored transfer; what the node group does
    for a slot whose light casts no shadow."""
    from . import shells as _shells

    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if n.shape != p.shape:
        raise ValueError(f"{n.shape[0]} normals for {p.shape[0]} positions")
    out = np.zeros((p.shape[0], 3))
    for light in spheres:
        amp, shape, dirs = _lights.sphere_light_terms(light, p, order, window)
        out += amp * _shells.unshadowed_light_dot(n, dirs, shape, order)[:, None]
    return out


def _split_unshadowed(spheres, positions, normals, order, window):
    """(the lights that take the transfer, their unshadowed companions' sum or 0)."""
    free = [light for light in spheres if casts_no_shadow(light)]
    if not free:
        return list(spheres), 0.0
    if normals is None:
        raise ValueError("lights with Shadow off need the shading normals")
    return [light for light in spheres if not casts_no_shadow(light)], unshadowed_sum(positions, normals, free, order,
                                                                                     window)


def local_sum(transfer, positions, spheres, window=None, normals=None) -> np.ndarray:
    """``Σ_lights Σ_i L_i(p) T_i(p)`` for sphere lights evaluated at each point → (N, 3).

    A light with *Shadow* off (:func:`casts_no_shadow`) takes the unshadowed transfer of
    ``normals`` (N, 3, world space) instead of ``transfer``."""
    t = np.asarray(transfer)
    order = transfer_order(t)
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] != t.shape[0]:
        raise ValueError(f"{p.shape[0]} positions for {t.shape[0]} transfer vectors")
    spheres, free = _split_unshadowed(spheres, p, normals, order, window)
    out = np.zeros((t.shape[0], 3)) + free
    for light in spheres:
        if _lights.is_area(light):  # the equivalent cap, RGB per point (no window, as the nodes)
            c = _lights.area_local_sh(light, p, order)
            out += np.einsum("ni,nic->nc", t, c) if t.ndim == 2 else np.einsum("nci,nic->nc", t, c)
            continue
        amp, shape, dirs = _lights.sphere_light_terms(light, p, order, window)
        s = _dot(t, sh.zonal_to_coeffs(shape, dirs, order))
        out += amp * (s[:, None] if s.ndim == 1 else s)
    return out


def local_shells_sum(transfer, shells_t, knots, positions, normals, spheres, window=None,
                     transfer_bounce=True) -> np.ndarray:
    """``local_sum`` with distance shells (N, 3): each LOCAL light (Point, Spot, Area) blended
    over ``shells_t`` (N, K, n², the direct shells, the last ∞) at its shell distance by
    ``core.shells.local_shell_sum`` (the implicit zero shell from ``normals``); when ``transfer``
    holds more than the ∞ direct shell (INTERREFLECTED), the transfer's bounce ``(T − T_∞,direct)·L``
    is added on top unless ``transfer_bounce`` is False (near-light bounces replace it) — the
    node group's maths."""
    from . import shells as _shells

    t = np.asarray(transfer)
    st = np.asarray(shells_t)
    out = np.zeros((t.shape[0], 3))
    extra = t.astype(np.float64) - (st[:, -1].astype(np.float64) if t.ndim == 2 else st[:, None, -1].astype(np.float64))
    bounce = transfer_bounce and bool(np.any(extra != 0.0))
    spheres, free = _split_unshadowed(spheres, positions, normals, transfer_order(t), window)
    out += free  # Shadow off: no shells, no bounce (as the node group)
    for light in spheres:
        out += _shells.local_shell_sum(st, positions, normals, light, knots, window=window)
    if bounce:
        out += local_sum(extra, positions, spheres, window)
    return out


def distant_sum(transfer, coeffs) -> np.ndarray:
    """``Σ_i L_i T_i`` for one distant light vector ``coeffs`` (n², 3) → (N, 3)."""
    t = np.asarray(transfer)
    order = transfer_order(t)
    c = np.asarray(coeffs, dtype=np.float64)
    if c.shape != (order * order, 3):
        raise ValueError(f"distant coefficients must have shape ({order * order}, 3), got {c.shape}")
    if t.ndim == 2:
        return t @ c
    return np.einsum("nci,ic->nc", t, c)


CHUNK = 8192
"""Points shaded per block: keeps the (block, n²) basis in cache (measured ~2-4× faster at 100k)."""


def shade(transfer, albedo=1.0, *, positions=None, spheres=(), distant=None, window=None,
          shells=None, normals=None) -> np.ndarray:
    """Shaded radiance (N, 3): ``albedo · max(0, local_sum + distant_sum)``.

    ``normals`` (N, 3): the shading normals lights with *Shadow* off need (with ``shells`` they
    are the shells' normals).

    ``shells``: None, or ``(shells_t (N, K, n²), knots (K,), normals (N, 3))`` — the LOCAL sphere
    lights then use the distance shells (:func:`local_shells_sum`).

    ``albedo`` is a scalar, RGB (3,) or per point (N, 3); ``spheres`` are LOCAL sphere lights
    (need ``positions``, world space); ``distant`` (n², 3) holds everything projected once.
    ``transfer`` may be float32 (as read from attributes); the sums are accumulated in float64.
    """
    t = np.asarray(transfer)
    if t.dtype not in (np.float32, np.float64):
        t = t.astype(np.float64)
    transfer_order(t)
    n = t.shape[0]
    if len(spheres) and positions is None:
        raise ValueError("LOCAL sphere lights need the shading positions")
    p = None if positions is None else np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if p is not None and len(spheres) and p.shape[0] != n:
        raise ValueError(f"{p.shape[0]} positions for {n} transfer vectors")
    a = np.asarray(albedo, dtype=np.float64)
    per_point = a.ndim == 2
    if not per_point:
        a = np.broadcast_to(a, (3,))
    out = np.zeros((n, 3))
    for lo in range(0, n, CHUNK):
        hi = min(n, lo + CHUNK)
        block = t[lo:hi]
        total = np.zeros((hi - lo, 3))
        if len(spheres) and shells is not None:
            total += local_shells_sum(block, shells[0][lo:hi], shells[1], p[lo:hi],
                                      np.asarray(shells[2])[lo:hi], spheres, window)
        elif len(spheres):
            total += local_sum(block, p[lo:hi], spheres, window,
                               None if normals is None else np.asarray(normals)[lo:hi])
        if distant is not None:
            total += distant_sum(block, distant)
        np.maximum(total, 0.0, out=total)
        total *= a[lo:hi] if per_point else a
        out[lo:hi] = total
    out = np.nan_to_num(out, nan=0.0, posinf=_lights.AMPLITUDE_MAX, neginf=0.0)
    return np.minimum(out, _lights.AMPLITUDE_MAX)
