"""Distance-aware transfer ("shells") for local lights near geometry (pure numpy + embreex).

See docs/local_lights.md. The transfer of shell ``k`` counts only occluders nearer than ``R_k``::

    T_k(p) = (1/π) ∫ V_{R_k}(p, ω) max(0, n·ω) y(ω) dω,   V_R(p, ω) = 0 iff a hit at t < R

``R_K = ∞`` is today's shadowed transfer, so Sun, World and the DISTANT model are unchanged. A
sphere light of radius ``r`` at distance ``d`` can only be blocked by occluders nearer than the
nearest point of its sphere, ``s = d − r``, so it is shaded with the shells interpolated at ``s``
(:func:`shell_weights`): linearly in ``log s`` between the stored radii, and linearly in ``s``
from an implicit shell ``R_0 = 0`` that holds the *unshadowed* transfer (nothing can be nearer
than 0; it costs no storage: the node tree evaluates it from the normal, see
:func:`unshadowed_light_dot`).

The shells are nested: for a fixed ray set, ``V_{R}`` is monotone in ``R``, so the estimate of
``T_k`` counts a superset of the occluded rays of ``T_{k-1}``.

:func:`shell_transfer_reference` is the brute-force reference the production bake is tested
against: the bake's own directions (``sampling``), one closest-hit query per ray, the hit distance
from the hit triangle's vertices and barycentrics, and per shell the bake's estimator (control
variate with the analytic unshadowed transfer, blended with the free-ray form by the shell's own
occluded fraction). Its ∞ shell equals ``transfer.bake_transfer(kind="SHADOWED")`` to ~1e-12 where
no boundary nudge applies (see the function).
"""

from __future__ import annotations

import math

import numpy as np

from . import sampling, sh
from .rays import EmbreeBackend

__all__ = [
    "DEFAULT_SHELLS",
    "DEFAULT_INNER_FRACTION",
    "shell_radii",
    "shell_knots",
    "shell_weights",
    "light_shell_distance",
    "blend_shells",
    "local_shell_sum",
    "shell_terms_sum",
    "unshadowed_light_dot",
    "shell_transfer_reference",
    "trace_hits",
    "boundary_nudge",
]

#: Default number of stored shells (the last one is ∞, today's transfer); see docs/local_lights.md.
DEFAULT_SHELLS = 3
#: Smallest finite radius as a fraction of the scene's diagonal (log-spaced from there up to it).
DEFAULT_INNER_FRACTION = 1.0 / 8.0
#: Ray origin offset along the normal, relative to the scene diagonal (= transfer.RAY_OFFSET_REL).
RAY_OFFSET_REL = 1e-5
#: Blend of the estimator's two forms by occluded fraction (= transfer._BLEND_LO/_HI).
_BLEND_LO, _BLEND_HI = 0.4, 0.6
#: Floor of ``s`` inside the logarithm: finite in float32 (log(1e-30) = -69), below any radius.
S_FLOOR = 1e-30
#: ``s`` is clamped to ``±S_CEIL`` first, so ``s / R_1`` never overflows float32 (R_1 ≥ 1e-8 m).
S_CEIL = 1e30


def shell_radii(scene_diagonal: float, count: int = DEFAULT_SHELLS,
                inner_fraction: float = DEFAULT_INNER_FRACTION) -> np.ndarray:
    """Shell radii (count,) float64: ``count − 1`` finite radii log-spaced from
    ``inner_fraction × D`` up to (but below) ``D``, then ``np.inf``.

    No hit can lie farther than the scene diagonal ``D`` from a ray origin inside the scene's
    bounding box, so the ∞ shell *is* the shell of radius ``D``: it is the interpolation knot at
    ``D`` (:func:`shell_knots`), and the finite radii are ``D·f^{(K−k)/(K−1)}`` for
    ``k = 1 … K−1`` (``f = inner_fraction``), evenly spaced in ``log`` with the ∞ shell's knot.
    ``count = 1`` is today's transfer alone: ``[inf]``.
    """
    d = float(scene_diagonal)
    if not math.isfinite(d) or d <= 0.0:
        raise ValueError(f"scene diagonal must be a finite positive number, got {scene_diagonal!r}")
    count = int(count)
    if count < 1:
        raise ValueError(f"shell count must be at least 1, got {count}")
    f = float(inner_fraction)
    if not 0.0 < f < 1.0:
        raise ValueError(f"inner_fraction must lie in (0, 1), got {inner_fraction!r}")
    k = np.arange(1, count)
    finite = d * f ** ((count - k) / (count - 1)) if count > 1 else np.zeros(0)
    return np.concatenate([finite, [np.inf]])


def shell_knots(radii, scene_diagonal: float) -> np.ndarray:
    """Interpolation knots (K,): the finite radii, and ``D`` for the ∞ shell."""
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    if r.size == 0 or not np.isinf(r[-1]) or not np.all(np.isfinite(r[:-1])):
        raise ValueError("radii must end with np.inf and be finite before it")
    knots = r.copy()
    knots[-1] = max(float(scene_diagonal), float(r[-2]) * 2.0 if r.size > 1 else 0.0)
    if np.any(np.diff(knots) <= 0.0) or knots[0] <= 0.0:
        raise ValueError("shell radii must be positive and increasing, and below the scene diagonal")
    return knots


def shell_weights(s, knots, zero_shell: bool = True, dtype=np.float64, scene_diagonal=None) -> np.ndarray:
    """Weights (..., K+1) of the shells at occluder distance ``s`` (any shape; ``s = d − r``).

    ``knots`` (K,) from :func:`shell_knots` (finite, increasing; the last is the ∞ shell's knot,
    the scene diagonal). The radii themselves (ending with ``inf``) are accepted too: the ∞
    shell's knot is then ``scene_diagonal``, or, without it, the next log step after the last
    finite radius (``R_{K−1}²/R_{K−2}``, which is ``D`` for :func:`shell_radii`; needs two finite
    radii). Column 0 is the implicit shell at 0 (the unshadowed transfer), columns
    1..K the stored shells. Piecewise linear, a partition of unity:

    * ``0 ≤ s ≤ R_1``: linear in ``s`` from the unshadowed transfer to ``T_1``
      (``zero_shell=False``: ``T_1`` alone; then column 0 is always 0);
    * ``R_k ≤ s ≤ R_{k+1}``: linear in ``ℓ = log s``;
    * ``s ≥ R_K = D``: ``T_K`` (today's transfer); ``s ≤ 0`` (the point is inside the light,
      or touches it): the unshadowed transfer.

    In node-friendly form, with ``s`` clamped to ``±S_CEIL``, ``ℓ = log(max(s, S_FLOOR))``, ``ℓ_k = log R_k`` and
    ``clamp(x) = min(max(x, 0), 1)``::

        w_0 = clamp(1 − s / R_1)
        w_k = min(clamp(rise_k), clamp((ℓ_{k+1} − ℓ) / (ℓ_{k+1} − ℓ_k)))      k < K
        w_K = clamp(rise_K)
        rise_1 = s / R_1,  rise_k = (ℓ − ℓ_{k−1}) / (ℓ_k − ℓ_{k−1})  (k ≥ 2)

    (K = 1: ``w_1 = clamp(s/R_1)`` with ``R_1 = D``.) Only min, max, log, subtract and divide by
    constants: no NaN for ``s`` = ±inf or any finite value, in float32 as in float64 (``dtype``).
    """
    x = np.clip(np.asarray(s, dtype=dtype), dtype(-S_CEIL), dtype(S_CEIL))
    knots = np.asarray(knots, dtype=np.float64).reshape(-1)
    if knots.size and np.isinf(knots[-1]):
        if scene_diagonal is None:
            if knots.size < 3:
                raise ValueError("radii with fewer than two finite values need scene_diagonal for the ∞ shell's knot")
            scene_diagonal = knots[-2] * knots[-2] / knots[-3]
        knots = shell_knots(knots, scene_diagonal)
    k_count = knots.size
    one, zero = dtype(1.0), dtype(0.0)

    def clamp(v):
        return np.minimum(np.maximum(v, zero), one)

    ell = np.log(np.maximum(x, dtype(S_FLOOR)))
    lk = np.log(knots).astype(dtype)
    inv_r1 = dtype(1.0 / knots[0])
    out = np.empty(x.shape + (k_count + 1,), dtype=dtype)
    rise1 = clamp(x * inv_r1) if zero_shell else np.ones_like(x)
    out[..., 0] = clamp(one - x * inv_r1) if zero_shell else zero
    for k in range(k_count):
        rise = rise1 if k == 0 else clamp((ell - lk[k - 1]) * (one / (lk[k] - lk[k - 1])))
        if k + 1 < k_count:
            fall = clamp((lk[k + 1] - ell) * (one / (lk[k + 1] - lk[k])))
            out[..., k + 1] = np.minimum(rise, fall)
        else:
            out[..., k + 1] = rise
    return out


def light_shell_distance(light_position, light_radius: float, points) -> np.ndarray:
    """``s = d − r`` (N,): distance from each point to the nearest point of the light's sphere
    (≤ 0 inside it)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    d = np.linalg.norm(np.asarray(light_position, dtype=np.float64).reshape(1, 3) - p, axis=1)
    return d - float(light_radius)


def blend_shells(shells, weights, unshadowed=None) -> np.ndarray:
    """Effective transfer (N, n²) = ``w_0 u + Σ_k w_k T_k`` for shells (N, K, n²) and weights
    (N, K+1); ``unshadowed`` (N, n²) is needed where ``w_0 ≠ 0``."""
    t = np.asarray(shells, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    out = np.einsum("nk,nki->ni", w[:, 1:], t)
    if unshadowed is not None:
        out += w[:, :1] * np.asarray(unshadowed, dtype=np.float64)
    elif np.any(w[:, 0] != 0.0):
        raise ValueError("the implicit shell at 0 has weight: pass the unshadowed transfer")
    return out


def unshadowed_light_dot(normals, light_dirs, shape, order: int, unit_vectors: bool = False) -> np.ndarray:
    """``Σ_i u_i(n) L_i`` for a zonal light ``L_lm = shape_l · y_lm(ω̂)`` (amplitude left out),
    by the addition theorem: ``Σ_l (A_l/π)·shape_l·(2l+1)/(4π)·P_l(n·ω̂)`` (N,).

    This is how the node tree gets the implicit zero shell without storing it: one dot product
    ``n·ω̂`` and an order-``n`` Legendre recurrence per light (``A_l`` the clamped-cosine zonal
    factors, ``sh.clamped_cosine_zonal``). ``unit_vectors=True`` skips normalising both inputs.
    """
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(light_dirs, dtype=np.float64).reshape(-1, 3)
    c = np.einsum("ij,ij->i", n, w)
    if not unit_vectors:
        c = c / np.sqrt(np.einsum("ij,ij->i", n, n) * np.einsum("ij,ij->i", w, w))
    f = np.asarray(shape, dtype=np.float64).reshape(-1, order)
    a = sh.clamped_cosine_zonal(order) / math.pi * (2 * np.arange(order) + 1) / (4 * math.pi)
    p_prev, p = np.ones_like(c), c
    out = a[0] * f[:, 0] * p_prev
    for l in range(1, order):
        out += a[l] * f[:, l] * p
        p_prev, p = p, ((2 * l + 1) * c * p - l * p_prev) / (l + 1)
    return out


def local_shell_sum(shells_t, positions, normals, light, knots, zero_shell: bool = True, window=None) -> np.ndarray:
    """``Σ_i L_i T_i(s)`` (N, 3) of one LOCAL light with shells interpolated at its shell
    distance ``s`` — the CPU preview's (and the bounce source's) direct light; the node tree
    computes the same per shading point. Not clamped (clamp the sum over all lights).

    A sphere (Point, Spot) light: its factored SH ``A·f_l·y_lm(ω̂)`` (``lights.sphere_light_terms``)
    and ``s = d − r``; an Area light: its equivalent cap factored the same way and ``s`` to the
    sphere enclosing its polygon (``lights.area_local_terms``; no window, as the node group).
    Then :func:`shell_terms_sum`.
    """
    from . import lights as _lights

    t = np.asarray(shells_t)
    order = int(round(math.sqrt(t.shape[-1])))
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if _lights.is_area(light):
        amp, shape, unit, s = _lights.area_local_terms(light, p, order)
    else:
        amp, shape, dirs = _lights.sphere_light_terms(light, p, order, window)
        dist = np.sqrt(np.einsum("ij,ij->i", dirs, dirs))
        unit = dirs / np.maximum(dist, 1e-300)[:, None]
        s = dist - float(light.radius)
    return shell_terms_sum(t, normals, amp, shape, unit, s, knots, zero_shell)


def shell_terms_sum(shells_t, normals, amp, shape, unit, s, knots, zero_shell: bool = True) -> np.ndarray:
    """``amp · Σ_k w_k(s) (T_k · f_l y_lm(unit))`` (N, 3) for a light factored as
    ``L_lm = amp · shape_l · y_lm(unit)`` (``amp`` (N, 3), ``shape`` (N, order), ``unit`` (N, 3)
    unit vectors) at shell distance ``s`` (N,): one dot product per stored shell, the zero shell
    by :func:`unshadowed_light_dot`, and the weights of :func:`shell_weights` on those K+1
    scalars (cheaper than blending the vectors first)."""
    t = np.asarray(shells_t)
    order = int(round(math.sqrt(t.shape[-1])))
    y = sh.zonal_to_coeffs(shape, unit, order)
    dots = np.matmul(t, y[:, :, None])[:, :, 0]  # (N, K)
    w = shell_weights(s, knots, zero_shell)
    total = np.einsum("nk,nk->n", w[:, 1:], dots)
    if zero_shell:
        total += w[:, 0] * unshadowed_light_dot(normals, unit, shape, order, unit_vectors=True)
    return amp * total[:, None]


# --------------------------------------------------------------------------- reference estimator


def boundary_nudge(positions, unit_normals, triangles, eps: float) -> np.ndarray:
    """Tangential origin offsets (V, 3), as the bake's (docs/bake.md "Boundary nudge"): a vertex on
    an edge not shared by exactly two triangles moves towards the area-weighted centroid of its
    triangles, projected on its tangent plane, by ``min(eps, distance/4)``; others do not move.
    (A vertex on a mesh boundary that touches another surface, e.g. a floor's edge at the foot of
    a wall, otherwise starts its rays on that surface.)"""
    p = np.asarray(positions, dtype=np.float64)
    n = np.asarray(unit_normals, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    boundary = np.zeros(p.shape[0], dtype=bool)
    boundary[uniq[count != 2].ravel()] = True
    a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    cen = (a + b + c) / 3.0
    acc_a = np.zeros(p.shape[0])
    acc_c = np.zeros((p.shape[0], 3))
    for k in range(3):
        np.add.at(acc_a, tris[:, k], area)
        np.add.at(acc_c, tris[:, k], area[:, None] * cen)
    out = np.zeros_like(p)
    has = boundary & (acc_a > 0.0)
    d = acc_c[has] / acc_a[has, None] - p[has]
    d -= np.einsum("ij,ij->i", d, n[has])[:, None] * n[has]
    dist = np.linalg.norm(d, axis=1)
    out[has] = d * np.minimum(0.25, eps / np.where(dist > 0.0, dist, np.inf))[:, None]
    return out


def trace_hits(positions, normals, triangles, samples: int, seed: int = 0, receivers=None,
               order: int = 4, backend=None, chunk_rays: int = 1 << 17, nudge: bool = True):
    """Cast the bake's rays and yield one record per chunk of receivers (a generator).

    Directions are the bake's (``sampling.DirectionSet`` with ``shift_levels(samples, order)``
    levels, per-receiver shifts from ``(seed, vertex index)``), origins ``p + ε n`` with
    ``ε = RAY_OFFSET_REL × diagonal`` in coordinates re-centred on the bounding box, plus the
    bake's tangential nudge of mesh-boundary vertices (:func:`boundary_nudge`, ``nudge=True``;
    re-implemented here, so a boundary origin may differ from the bake's in the last bits and,
    rarely, a grazing ray with it). Each record is a
    dict with ``rows`` (R,) indices into ``receivers``, ``dirs`` (R, S, 3) float64 unit directions
    (the float32 ray is their cast), ``prim`` (R, S) hit triangle (−1 = miss), ``u``, ``v``
    (R, S) float64 barycentrics (hit = (1−u−v)·v0 + u·v1 + v·v2), ``t`` (R, S) hit distance
    (inf for a miss) and ``front`` (R, S) bool: the ray arrives against the hit point's
    interpolated vertex normal (a back-face hit blocks light but reflects none).
    """
    pos = np.asarray(positions, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    recv = np.arange(pos.shape[0]) if receivers is None else np.asarray(receivers, dtype=np.int64)
    used = np.zeros(pos.shape[0], dtype=bool)
    used[tris.ravel()] = True
    used[recv] = True
    lo, hi = pos[used].min(axis=0), pos[used].max(axis=0)
    centre = 0.5 * (lo + hi)
    diag = float(np.linalg.norm(hi - lo))
    eps = RAY_OFFSET_REL * (diag if diag > 0.0 else 1.0)
    length = np.linalg.norm(nrm, axis=1)
    unit = nrm / np.where(length == 0.0, 1.0, length)[:, None]
    rel = pos - centre
    shift = boundary_nudge(rel, unit, tris, eps) if nudge else np.zeros_like(rel)
    own = backend is None
    rb = EmbreeBackend(rel, indices=tris) if own else backend
    vert32 = rel.astype(np.float32).astype(np.float64)
    dirset = sampling.DirectionSet(samples, sampling.shift_levels(samples, order))
    per = max(1, chunk_rays // samples)
    try:
        for a in range(0, recv.size, per):
            rows = np.arange(a, min(recv.size, a + per))
            ids = recv[rows]
            # a receiver without a normal casts its rays about +z (its transfer is 0 anyway:
            # ``degenerate`` below), so every direction stays a unit vector
            n = np.where((length[ids] == 0.0)[:, None], [[0.0, 0.0, 1.0]], unit[ids])
            q, k = sampling.receiver_shifts(seed, ids, dirset.levels)
            frame, _ = sampling.sampling_frames(n, k)
            dirs32, _ = dirset.planar(n, q, k)  # exactly the bake's float32 rays (any row order)
            dirs32 = dirs32.reshape(3, rows.size, samples).transpose(1, 2, 0)
            dirs64 = np.einsum("rij,rsj->rsi", frame, dirset.local[q])
            org = (rel[ids] + eps * n + shift[ids]).astype(np.float32)
            org_k = np.repeat(org, samples, axis=0)
            prim, u, v = rb.intersect(org_k, dirs32.reshape(-1, 3))
            prim = prim.astype(np.int64).reshape(rows.size, samples)
            u = u.astype(np.float64).reshape(rows.size, samples)
            v = v.astype(np.float64).reshape(rows.size, samples)
            hit = prim >= 0
            tri = tris[np.where(hit, prim, 0)]  # (R, S, 3)
            w0 = 1.0 - u - v
            point = (vert32[tri[..., 0]] * w0[..., None] + vert32[tri[..., 1]] * u[..., None]
                     + vert32[tri[..., 2]] * v[..., None])
            t = np.linalg.norm(point - org.astype(np.float64)[:, None, :], axis=2)
            t = np.where(hit, t, np.inf)
            nh = (unit[tri[..., 0]] * w0[..., None] + unit[tri[..., 1]] * u[..., None]
                  + unit[tri[..., 2]] * v[..., None])
            front = hit & (np.einsum("rsi,rsi->rs", nh, dirs64) < 0.0)
            yield {"rows": rows, "ids": ids, "normals": n, "dirs": dirs64, "prim": np.where(hit, prim, -1),
                   "u": np.where(hit, u, 0.0), "v": np.where(hit, v, 0.0), "t": t, "front": front,
                   "degenerate": length[ids] == 0.0}
    finally:
        if own:
            rb.close()


def shell_transfer_reference(positions, normals, triangles, order: int, samples: int, radii, seed: int = 0,
                             receivers=None, backend=None, blend: bool = True) -> np.ndarray:
    """Brute-force shell transfer (N, K, n²) float64 for ``receivers`` (default every vertex).

    ``radii`` (K,) shared, or (N, K) per receiver (e.g. ``d − r`` of one light: the exact
    "occluders nearer than the light" transfer); ``np.inf`` is today's transfer. Per receiver and
    shell, with the rays of :func:`trace_hits`, ``y_j = y(ω_j)`` and ``O_k`` the rays hit at
    ``t < R_k``::

        A_k = u − (1/S) Σ_{j∈O_k} y_j          (control variate: u the exact unshadowed transfer)
        B_k = (1/S) Σ_{j∉O_k} y_j
        T_k = (1 − w_k) A_k + w_k B_k,   w_k = clip((|O_k|/S − 0.4)/0.2, 0, 1)

    (``blend=False``: ``T_k = A_k``.) This is the production bake's estimator, shell by shell;
    at ``R = ∞`` and on receivers away from mesh boundaries that touch other surfaces it matches
    ``bake_transfer(kind="SHADOWED")`` at the same seed to ~1e-12 (the bake sums a basis table
    rounded to a 2^-52-relative grid and rotates it, this reference evaluates the basis at every
    ray; the bake's boundary nudge moves some origins by ≤ ε).
    """
    order = sh._check_order(order)
    pos = np.asarray(positions, dtype=np.float64)
    recv = np.arange(pos.shape[0]) if receivers is None else np.asarray(receivers, dtype=np.int64)
    r = np.asarray(radii, dtype=np.float64)
    per_receiver = r.ndim == 2
    if per_receiver and r.shape[0] != recv.size:
        raise ValueError(f"per-receiver radii must have {recv.size} rows, got {r.shape}")
    k_count = r.shape[-1]
    n_sq = order * order
    out = np.zeros((recv.size, k_count, n_sq))
    for rec in trace_hits(pos, normals, triangles, samples, seed, recv, order, backend):
        rows = rec["rows"]
        y = sh.eval_basis(rec["dirs"].reshape(-1, 3), order).reshape(rows.size, samples, n_sq)
        u = sh.clamped_cosine_coeffs(np.where(rec["degenerate"][:, None], [[0.0, 0.0, 1.0]], rec["normals"]), order)
        total = y.sum(axis=1)
        rr = r[rows] if per_receiver else np.broadcast_to(r, (rows.size, k_count))
        for k in range(k_count):
            occ = rec["t"] < rr[:, k : k + 1]  # (R, S)
            frac = occ.mean(axis=1)
            w = np.clip((frac - _BLEND_LO) / (_BLEND_HI - _BLEND_LO), 0.0, 1.0) if blend else np.zeros_like(frac)
            s_occ = np.einsum("rs,rsi->ri", occ.astype(np.float64), y)
            out[rows, k] = (1.0 - w)[:, None] * u + (w[:, None] * total - s_occ) / samples
        out[rows[rec["degenerate"]]] = 0.0
    return out
