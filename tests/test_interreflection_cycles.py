"""Interreflected transfer against Cycles: the indirect light inside an open box (slow, bpy).

Scene: ``scripts/scenes.py``'s open box (a floor and four inward-facing walls, 2 m, albedo 0.8,
World black) lit by a Sun instead of its Point light. A Sun is the same cap of half-angle
``angle/2`` at every point, so PRT's one-light-for-all-points assumption holds and the comparison
measures the transfer, not the light model (a Point light 0.6 m above the rim would be seen at very
different angles from a receiver and from the wall that bounces light to it).

Light units (docs/shading.md): a Sun of strength S is irradiance S on a surface facing it, i.e. a cap of
radiance ``S / (π sin²(angle/2))``. Cycles' DIFFUSE vertex bake with the colour pass off returns
``Σ L_i T_i`` (albedo of the receiver left out); indirect = (direct + indirect) − direct.
"""

import math

import numpy as np
import pytest

from prt_addon.core import sh
from prt_addon.core.transfer import bake_transfer

pytestmark = pytest.mark.slow

ORDER = 8
SUN_STRENGTH = 3.0
SUN_ANGLE = math.radians(40.0)
SUN_DIR = np.array([0.45, -0.3, 0.84])
SUN_DIR /= np.linalg.norm(SUN_DIR)


def _mesh_arrays(objects):
    """World-space positions, unit normals and loop-triangle indices of ``objects``, concatenated."""
    ps, ns, ts, off = [], [], [], 0
    for obj in objects:
        mesh = obj.data
        v = len(mesh.vertices)
        co = np.empty(v * 3)
        mesh.vertices.foreach_get("co", co)
        nr = np.empty(v * 3)
        mesh.vertex_normals.foreach_get("vector", nr)
        mesh.calc_loop_triangles()
        tri = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", tri)
        m = np.array(obj.matrix_world)
        p = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
        n = nr.reshape(-1, 3) @ np.linalg.inv(m[:3, :3])
        ps.append(p)
        ns.append(n / np.linalg.norm(n, axis=1, keepdims=True))
        ts.append(tri.reshape(-1, 3) + off)
        off += v
    return np.concatenate(ps), np.concatenate(ns), np.concatenate(ts)


def test_open_box_indirect_light_matches_cycles():
    import bpy

    import scenes

    spec, _ = scenes.sun_box_scene(strength=SUN_STRENGTH, angle=SUN_ANGLE, direction=SUN_DIR)
    scene = bpy.context.scene
    walls = [bpy.data.objects[name] for name in spec.receivers]

    # Cycles: 512 samples per vertex, 8 diffuse bounces. Its indirect noise is 5.5 % relative RMS
    # (measured: two seeds differ by 7.8 % RMS, / √2); ours at 1024 rays is 0.5 % the same way.
    scene.cycles.seed = 1
    both = scenes.cycles_diffuse_bake(scene, walls, samples=512, indirect=True, bounces=8)
    direct = scenes.cycles_diffuse_bake(scene, walls, samples=512, indirect=False)
    cycles_ind = np.concatenate([both[o.name] - direct[o.name] for o in walls])[:, 0]

    p, n, t = _mesh_arrays(walls)
    albedo = np.full(t.shape[0], 0.8)
    kw = dict(order=ORDER, samples=1024, seed=3)
    inter = bake_transfer(p, n, t, kind="INTERREFLECTED", bounces=8, albedo=albedo, min_bounce_fraction=1e-4, **kw)
    shadowed = bake_transfer(p, n, t, **kw)
    sin_a = math.sin(SUN_ANGLE / 2)
    light = sh.sphere_light_coeffs(SUN_DIR, sin_a, ORDER, radiance=SUN_STRENGTH / (math.pi * sin_a**2))
    ours_ind = (inter.transfer - shadowed.transfer) @ light
    ours_direct = shadowed.transfer @ light
    cycles_direct = np.concatenate([direct[o.name] for o in walls])[:, 0]

    # Units and geometry on the direct light first: measured 1.7 % RMS of the brightest direct
    # value (order-8 truncation of the 40° sun at the shadow edges, Cycles noise); allow 4 %.
    scale = cycles_direct.max()
    assert np.sqrt(np.mean((ours_direct - cycles_direct) ** 2)) < 0.04 * scale

    # Indirect: relative RMS over all 605 box vertices, measured 5.6 % and 5.9 % (two seed pairs),
    # i.e. Cycles' own 5.5 % noise plus ~1 % of model error (vertex interpolation of bounce light,
    # order-8 light); allow 9 %.
    rel_rms = np.sqrt(np.mean((ours_ind - cycles_ind) ** 2)) / np.sqrt(np.mean(cycles_ind**2))
    print(f"indirect relative RMS vs Cycles: {rel_rms:.3f}; mean ratio {ours_ind.mean() / cycles_ind.mean():.3f}")
    assert rel_rms < 0.09
    # And no systematic bias in the total bounce energy (measured ratio 0.997; noise of a mean over
    # 605 correlated vertices is well under 1 %): within 3 %.
    assert abs(ours_ind.mean() / cycles_ind.mean() - 1.0) < 0.03
