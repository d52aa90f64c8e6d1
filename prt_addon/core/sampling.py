"""Cosine-weighted, low-discrepancy hemisphere direction sets (pure numpy).

Every receiver uses the same Fibonacci lattice of ``S`` points, ``(frac(j/φ), (j + ½)/S)``,
``j = 0..S-1`` (``φ`` the golden ratio; the first coordinate sets the radius, the second the
azimuth), shifted per receiver (Cranley–Patterson rotation) and mapped to the hemisphere about the
receiver's normal by Malley's method (uniform disc → project up), so the density is ``cos θ / π``.
On the floor-under-a-sphere benchmark it gives 15 % lower RMS error than an R2 lattice at 64–1024
samples.

The shift depends only on ``(seed, receiver global index)``. Its radial part takes one of
``levels`` values ``q / levels`` (16 by default, ``shift_levels``) and its angular part one of
65536 rotations about the normal, folded into the receiver's frame. So every receiver's
directions are its frame ``F`` times one of ``levels`` fixed *local* direction sets
(``local_directions``): the bake evaluates the SH basis once per local set and sums it per
receiver with one matrix product, then turns the sum into the receiver's frame with
``sh.zyz_rotate``. The frame is ``F = R_z(φ) R_y(β) R_z(θ − φ)`` with ``(φ, β)`` the normal's
spherical angles and ``θ`` the angular shift; all its cosines and sines come from the normal's
components and a fixed table, so no per-receiver transcendental depends on batch length. Any
chunking, thread count or receiver subset gives bit-identical directions for a receiver.
"""

from __future__ import annotations

import math

import numpy as np

from . import sh

__all__ = [
    "fibonacci_lattice",
    "fibonacci_sphere",
    "shift_levels",
    "receiver_shifts",
    "local_directions",
    "sampling_frames",
    "DirectionSet",
    "cosine_directions",
    "hash_uniform",
    "local_basis_table",
]

_GOLDEN = (1.0 + math.sqrt(5.0)) / 2.0
_ANGLE_BITS = 16
_ANGLES = 2.0 * math.pi * np.arange(1 << _ANGLE_BITS) / float(1 << _ANGLE_BITS)
_COS_TABLE = np.cos(_ANGLES)
_SIN_TABLE = np.sin(_ANGLES)
_MASK64 = (1 << 64) - 1
#: Radial shift levels (see ``shift_levels``).
SHIFT_LEVELS = 16
#: Largest local basis table, levels × samples × order² float64 (64 MB).
TABLE_ELEMENTS = 1 << 23


def fibonacci_lattice(samples: int) -> np.ndarray:
    """The ``samples``-point Fibonacci lattice ``(frac(j/φ), (j + ½)/S)`` in ``[0, 1)²`` → (S, 2)."""
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"sample count must be a positive integer, got {samples!r}")
    j = np.arange(int(samples), dtype=np.float64)
    u1 = j / _GOLDEN
    return np.stack([u1 - np.floor(u1), (j + 0.5) / samples], axis=1)


def fibonacci_sphere(count: int) -> np.ndarray:
    """``count`` unit vectors spread evenly over the whole sphere → (count, 3) float64: point
    ``k + ½`` of the spherical Fibonacci lattice, ``z = 1 − 2(k + ½)/count`` and azimuth
    ``π(1 + √5)(k + ½)``."""
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    angle = math.pi * (1.0 + math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(angle), r * np.sin(angle), z], axis=1)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on uint64 arrays (wrap-around arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def _hash(seed: int, ids) -> np.ndarray:
    ids = np.asarray(ids, dtype=np.int64).astype(np.uint64)
    s = _splitmix64(np.array([int(seed) & _MASK64], dtype=np.uint64))[0]
    return _splitmix64(ids ^ s)


def hash_uniform(seed: int, ids) -> np.ndarray:
    """Uniform float64 in ``[0, 1)`` from ``(seed, id)`` only (53 bits of a SplitMix64 hash)."""
    h = _hash(seed, ids)
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def shift_levels(samples: int, order: int = 1) -> int:
    """Radial shift levels for a bake: ``SHIFT_LEVELS``, halved while the local basis table
    (levels × samples × order²) would pass ``TABLE_ELEMENTS`` (down to 1 at 16k samples, order 16)."""
    levels = SHIFT_LEVELS
    while levels > 1 and levels * samples * order * order > TABLE_ELEMENTS:
        levels //= 2
    return levels


def receiver_shifts(seed: int, ids, levels: int = SHIFT_LEVELS):
    """Per-receiver Cranley–Patterson shift: ``(q (R,) radial level in [0, levels), k (R,) angle
    index)``; the radius coordinate is shifted by ``q / levels``, the azimuth by ``k / 65536``."""
    h = _hash(seed, ids)
    q = ((h >> np.uint64(11)).astype(np.float64) * (levels / 9007199254740992.0)).astype(np.int64)
    k = (_splitmix64(h) & np.uint64((1 << _ANGLE_BITS) - 1)).astype(np.int64)
    return np.minimum(q, levels - 1), k


def local_directions(samples: int, levels: int = SHIFT_LEVELS) -> np.ndarray:
    """The ``levels`` shifted lattices on the hemisphere about +z → (levels, S, 3) float64.

    ``u = frac(u_j + q/levels)`` sets the radius ``√u`` of the disc point (clamped to
    ``1 − 2⁻²⁴``, so every direction has ``z ≥ 2.4e-4``), the azimuth is ``2π (j + ½)/S``.
    """
    lat = fibonacci_lattice(samples)
    u = lat[None, :, 0] + (np.arange(levels) / levels)[:, None]
    u = np.minimum(u - np.floor(u), 1.0 - 2.0**-24)
    r = np.sqrt(u)
    phi = 2.0 * math.pi * lat[:, 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1.0 - u)], axis=-1)


def sampling_frames(normals: np.ndarray, k):
    """Per receiver the frame ``F = R_z(φ) R_y(β) R_z(θ − φ)`` → ``(F (R, 3, 3), angles)``.

    ``F``'s third column is the unit normal ``(sin β cos φ, sin β sin φ, cos β)``; ``θ = 2πk/65536``
    turns the tangents about it. ``angles = (cos φ, sin φ, cos β, sin β, cos γ, sin γ)`` with
    ``γ = θ − φ``, for ``sh.zyz_rotate``. At the poles ``φ = 0``. Only products, sums and one
    square root per receiver: each row is computed on its own.
    """
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    rho = np.sqrt(x * x + y * y)
    pole = rho == 0.0
    safe = np.where(pole, 1.0, rho)
    cp, sp = np.where(pole, 1.0, x / safe), np.where(pole, 0.0, y / safe)
    cb, sb = z, rho
    ct, st = _COS_TABLE[k], _SIN_TABLE[k]
    cg, sg = ct * cp + st * sp, st * cp - ct * sp
    # M = R_y(β) R_z(γ), then F = R_z(φ) M.
    m0 = np.stack([cb * cg, -cb * sg, sb], axis=1)
    m1 = np.stack([sg, cg, np.zeros_like(cg)], axis=1)
    m2 = np.stack([-sb * cg, sb * sg, cb], axis=1)
    frame = np.stack([cp[:, None] * m0 - sp[:, None] * m1, sp[:, None] * m0 + cp[:, None] * m1, m2], axis=1)
    return frame, (cp, sp, cb, sb, cg, sg)


class DirectionSet:
    """The directions of a bake: ``levels`` local lattices of ``samples`` points, turned per
    receiver into its frame (``planar``)."""

    def __init__(self, samples: int, levels: int = SHIFT_LEVELS):
        self.samples, self.levels = int(samples), int(levels)
        self.local = local_directions(self.samples, self.levels)  # (levels, S, 3) float64
        self._local32 = np.ascontiguousarray(self.local.transpose(0, 2, 1), dtype=np.float32)  # (levels, 3, S)

    def shifts_by_set(self, ids, seed: int):
        """``(order, q, k)``: receivers ``ids`` ordered by local set (stable), and their shifts
        (``receiver_shifts``) in that order, ready for ``planar``."""
        q, k = receiver_shifts(seed, ids, self.levels)
        order = np.argsort(q, kind="stable")
        return order, q[order], k[order]

    def planar(self, normals, q, k):
        """Directions of receivers with unit ``normals`` and shifts ``(q, k)`` →
        ``(dirs (3, R·S) float32, angles)``: row c of ``dirs`` holds component c of every ray,
        receiver after receiver; ``angles`` are the frames' (``sampling_frames``). Receivers
        sorted by ``q`` are turned a run of equal ``q`` at a time (any order gives the same
        values, only more slowly)."""
        n = np.asarray(normals, dtype=np.float64)
        q = np.asarray(q)
        if n.ndim != 2 or n.shape[1] != 3 or q.shape != (n.shape[0],) or np.shape(k) != q.shape:
            raise ValueError(f"need (R, 3) normals and (R,) shifts, got {n.shape} and {q.shape}")
        frame, angles = sampling_frames(n, k)
        frame32 = frame.astype(np.float32)
        r_count = n.shape[0]
        out = np.empty((3, r_count, self.samples), dtype=np.float32)
        cuts = np.concatenate([[0], np.flatnonzero(np.diff(q)) + 1, [r_count]])
        for a, e in zip(cuts[:-1], cuts[1:]):
            local = self._local32[q[a]]  # (3, S): this run's local set
            for c in range(3):  # ω_c = F_c0 ℓ_x + F_c1 ℓ_y + F_c2 ℓ_z
                np.einsum("ks,rk->rs", local, frame32[a:e, c], out=out[c, a:e])
        return out.reshape(3, -1), angles


def cosine_directions(normals: np.ndarray, ids, samples: int, seed: int, levels: int = SHIFT_LEVELS) -> np.ndarray:
    """Cosine-weighted directions about unit ``normals`` (R, 3) → float32 (R, S, 3).

    ``ids`` (R,) are the receivers' global indices (they select the shift). Every direction has
    ``n·ω ≥ 2.4e-4`` up to float32 round-off of the frame.
    """
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 3 or np.shape(ids) != (n.shape[0],):
        raise ValueError(f"need (R, 3) normals and (R,) receiver ids, got {n.shape} and {np.shape(ids)}")
    dirset = DirectionSet(samples, levels)
    by_set, q, k = dirset.shifts_by_set(ids, seed)
    dirs, _ = dirset.planar(n[by_set], q, k)
    out = np.empty((n.shape[0], dirset.samples, 3), dtype=np.float32)
    out[by_set] = dirs.reshape(3, n.shape[0], -1).transpose(1, 2, 0)
    return out


def local_basis_table(local, order):
    """``y`` of every local direction (levels, S, n²), rounded to a grid on which sums are exact,
    and each set's total (levels, n²).

    ``|y_lm| ≤ √((2l+1)/4π)``, so any partial sum of a set's values is below
    ``2^e = S·√((2·order−1)/4π)`` in magnitude; on a grid of ``2^(e−52)`` (6e-14 at 256 samples,
    order 4) every such sum is a float64, so a matrix product adds them exactly in any order —
    a receiver's sum does not depend on how BLAS blocks its chunk.
    """
    levels, samples = local.shape[:2]
    y = sh.eval_basis(local.reshape(-1, 3), order).reshape(levels, samples, -1)
    bound = samples * math.sqrt((2 * order - 1) / (4.0 * math.pi))
    step = 2.0 ** (math.ceil(math.log2(bound)) - 52)
    y = np.round(y / step) * step
    return y, y.sum(axis=1)
