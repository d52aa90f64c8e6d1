"""Small triangle meshes as numpy arrays ``(positions (V,3), normals (V,3), triangles (T,3))``.

Pure numpy, no bpy: the scene pieces of the transfer tests and of ``bench_bake.py``.
"""

from __future__ import annotations

import math

import numpy as np


def quad_grid(n, origin, du, dv):
    """(n × n) vertex grid spanning origin + s·du + t·dv, s, t ∈ [0, 1]; normal du × dv."""
    s = np.linspace(0.0, 1.0, n)
    S, T = np.meshgrid(s, s, indexing="ij")
    p = np.asarray(origin, float) + S.reshape(-1, 1) * np.asarray(du, float) + T.reshape(-1, 1) * np.asarray(dv, float)
    nrm = np.cross(du, dv).astype(float)
    nrm /= np.linalg.norm(nrm)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tri = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return p, np.tile(nrm, (n * n, 1)), tri


def floor(n=20, size=4.0, z=0.0):
    h = size / 2
    return quad_grid(n, (-h, -h, z), (size, 0, 0), (0, size, 0))


def uv_sphere(nu=32, nv=16, r=0.5, centre=(0.0, 0.0, 1.0), inward=False):
    th = np.linspace(0.0, math.pi, nv)
    ph = np.linspace(0.0, 2 * math.pi, nu, endpoint=False)
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    nrm = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    p = nrm * r + np.asarray(centre, float)
    idx = np.arange(nv * nu).reshape(nv, nu)
    nxt = np.roll(idx, -1, axis=1)
    a, b, c, d = idx[:-1].ravel(), nxt[:-1].ravel(), nxt[1:].ravel(), idx[1:].ravel()
    tri = np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)])
    if inward:
        nrm, tri = -nrm, tri[:, ::-1]
    return p, nrm, tri


def closed_uv_sphere(nu=32, nv=16, r=0.5, centre=(0.0, 0.0, 1.0)):
    """A UV sphere as Blender builds it: ``nu`` segments, ``nv`` rings of faces, one vertex at
    each pole (``nu·(nv − 1) + 2`` vertices), closed, outward normals."""
    th = math.pi * np.arange(1, nv) / nv
    ph = 2 * math.pi * np.arange(nu) / nu
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    nrm = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]])
    p = nrm * r + np.asarray(centre, float)
    idx = np.arange(1, 1 + (nv - 1) * nu).reshape(nv - 1, nu)
    nxt = np.roll(idx, -1, axis=1)
    a, b, c, d = idx[:-1].ravel(), nxt[:-1].ravel(), nxt[1:].ravel(), idx[1:].ravel()
    south = p.shape[0] - 1
    tri = np.concatenate([np.stack([np.zeros(nu, int), idx[0], nxt[0]], 1), np.stack([a, d, c], 1),
                          np.stack([a, c, b], 1), np.stack([np.full(nu, south), nxt[-1], idx[-1]], 1)])
    return p, nrm, tri


def merge(*parts):
    ps, ns, ts, off = [], [], [], 0
    for p, n, t in parts:
        ps.append(p)
        ns.append(n)
        ts.append(t + off)
        off += p.shape[0]
    return np.concatenate(ps), np.concatenate(ns), np.concatenate(ts)
