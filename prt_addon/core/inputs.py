"""The checks of ``transfer.bake_transfer``'s inputs: one ``ValueError`` sentence per bad input,
naming the argument and, where it helps, the first bad row.

The Blender layer checks meshes before they get here (``blender.scene_data``), so these are the
core's own guarantees for any caller: finite float64 points, integer triangles and receivers in
range, and an albedo in [0, 1] where interreflection needs one.
"""

from __future__ import annotations

import numpy as np

from . import sh


def checked(positions, normals, triangles, receivers, *, order, samples, kind, bounces, albedo, shells,
            min_bounce_fraction, kinds):
    """The inputs as the bake uses them: ``(order, samples, bounces, shells, positions (V, 3)
    float64, normals (V, 3) float64, triangles (T, 3) int64, receivers (N,) int64, albedo (T, 3)
    float64 or None)``; ``receivers`` None means every vertex, ``albedo`` is read only for
    INTERREFLECTED. Raises ``ValueError`` with one sentence on the first bad input."""
    order = sh._check_order(order)
    samples = _as_int(samples, "samples", 1)
    bounces = _as_int(bounces, "bounces", 0)
    shells = _as_int(shells, "shells", 1)
    if kind not in kinds:
        raise ValueError(f"transfer kind must be one of {', '.join(kinds)}, got {kind!r}")
    pos = _as_points(positions, "positions")
    nrm = _as_points(normals, "normals", pos.shape[0])
    v_count = pos.shape[0]
    tris = np.asarray(triangles)
    if tris.size == 0:
        tris = np.zeros((0, 3), dtype=np.int64)
    if tris.ndim != 2 or tris.shape[1] != 3 or not np.issubdtype(tris.dtype, np.integer):
        raise ValueError(f"triangles must be an integer array of shape (T, 3), got {tris.dtype} {tris.shape}")
    tris = tris.astype(np.int64)
    if tris.size and (tris.min() < 0 or tris.max() >= v_count):
        raise ValueError(f"triangle indices must lie in 0..{v_count - 1}")
    if receivers is None:
        recv = np.arange(v_count, dtype=np.int64)
    else:
        recv = np.asarray(receivers)
        if recv.ndim != 1 or (recv.size and not np.issubdtype(recv.dtype, np.integer)):
            raise ValueError("receivers must be a 1-D array of vertex indices")
        recv = recv.astype(np.int64)
        if recv.size and (recv.min() < 0 or recv.max() >= v_count):
            raise ValueError(f"receiver indices must lie in 0..{v_count - 1}")
    if not (isinstance(min_bounce_fraction, (int, float)) and 0.0 <= min_bounce_fraction < 1.0):
        raise ValueError(f"min_bounce_fraction must be in [0, 1), got {min_bounce_fraction!r}")
    rho = _check_albedo(albedo, tris.shape[0]) if kind == "INTERREFLECTED" else None
    return order, samples, bounces, shells, pos, nrm, tris, recv, rho


def _as_points(a, name: str, rows: int | None = None) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (V, 3), got {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise ValueError(f"{name} must have {rows} rows (one per position), got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr).all(axis=1))[0, 0])
        raise ValueError(f"{name} row {bad} is not finite")
    return arr


def _as_int(value, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_albedo(albedo, tri_count: int) -> np.ndarray:
    if albedo is None:
        raise ValueError("INTERREFLECTED transfer needs a per-triangle albedo (T, 3) or (T,)")
    a = np.asarray(albedo, dtype=np.float64)
    if a.ndim == 1:
        a = np.repeat(a[:, None], 3, axis=1)
    if a.shape != (tri_count, 3):
        raise ValueError(f"albedo must have shape ({tri_count}, 3) or ({tri_count},), got {np.shape(albedo)}")
    if not np.all(np.isfinite(a)) or np.any(a < 0.0) or np.any(a > 1.0):
        bad = int(np.argwhere(~((a >= 0.0) & (a <= 1.0)).all(axis=1))[0, 0])
        raise ValueError(f"albedo of triangle {bad} is {a[bad].tolist()}: it must be finite and in [0, 1]")
    return a
