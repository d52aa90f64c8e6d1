"""Regressions of the transfer bake found on real meshes."""

import numpy as np

from prt_addon.core import geometry, transfer
from prt_addon.core.rays import make_backend


def _suzanne():
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add()
    mesh = bpy.context.active_object.data
    mesh.calc_loop_triangles()
    positions = np.array([v.co[:] for v in mesh.vertices], dtype=np.float64)
    normals = np.array([v.normal[:] for v in mesh.vertices], dtype=np.float64)
    tris = np.array([t.vertices[:] for t in mesh.loop_triangles], dtype=np.int64)
    return positions, normals, tris


def test_folded_smooth_mesh_has_no_false_black_vertices():
    # Suzanne's chin and eyelids fold sharply under smooth normals. A tangential origin nudge
    # applied to interior vertices slipped their origins under the neighbouring faces: 15 of
    # 507 vertices baked to exactly zero while up to 65 % of their hemisphere is open sky.
    positions, normals, tris = _suzanne()
    baked = transfer.bake_transfer(positions, normals, tris, order=3, samples=256, kind="SHADOWED")
    black = np.flatnonzero(np.asarray(baked.visibility) == 0.0)
    eps = baked.stats.ray_offset
    backend = make_backend(positions[tris])
    rng = np.random.default_rng(7)
    dirs = rng.normal(size=(2048, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    open_sky = []
    for v in black:
        n = normals[v] / np.linalg.norm(normals[v])
        hemi = dirs[dirs @ n > 0.0].astype(np.float32)
        origin = np.repeat((positions[v] + eps * n)[None].astype(np.float32), len(hemi), axis=0)
        open_sky.append(1.0 - backend.occluded(origin, hemi).mean())
    backend.close()
    # A truly enclosed vertex (the head's rim inside the eyeballs) sees nothing from the plain
    # offset origin either; 5 % leaves room for grazing rays at the rim.
    assert len(black) < 50 and max(open_sky, default=0.0) < 0.05, (len(black), max(open_sky, default=0.0))


def test_boundary_vertices():
    # a 3x3 grid of quads: the 12 perimeter vertices are on the boundary, the 4 inner ones not
    idx = np.arange(16).reshape(4, 4)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    grid = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])
    boundary = geometry.boundary_vertices(grid, 16)
    assert sorted(np.flatnonzero(~boundary)) == [5, 6, 9, 10]
    # a closed tetrahedron has no boundary; a third triangle on one edge makes it non-manifold
    tet = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]])
    assert not geometry.boundary_vertices(tet, 4).any()
    fin = np.vstack([tet, [[0, 1, 4]]])
    assert set(np.flatnonzero(geometry.boundary_vertices(fin, 5))) == {0, 1, 4}


def test_boundary_vertices_past_the_tag_steps():
    """Tags are drawn in steps of 2²⁰ vertices (progress between them, a texture bake has
    millions of rows): a grid whose vertices straddle a step boundary is read the same, and the
    tags are the same stream as one draw."""
    idx = np.arange(16).reshape(4, 4) + (1 << 20) - 6  # rows 2²⁰ − 6 … 2²⁰ + 9
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    grid = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])
    polls = []
    boundary = geometry.boundary_vertices(grid, (1 << 20) + 10, poll=lambda: polls.append(1))
    assert sorted(np.flatnonzero(~boundary[idx.ravel()])) == [5, 6, 9, 10]
    assert not boundary[: idx.min()].any() and len(polls) >= 2
    whole = np.random.default_rng(0x5EED).integers(1, 1 << 62, size=(1 << 20) + 10, dtype=np.int64)
    rng = np.random.default_rng(0x5EED)
    steps = np.concatenate([rng.integers(1, 1 << 62, size=1 << 20, dtype=np.int64),
                            rng.integers(1, 1 << 62, size=10, dtype=np.int64)])
    assert np.array_equal(whole, steps)
