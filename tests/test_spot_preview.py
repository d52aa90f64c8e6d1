"""Spot lights in the preview (issue 14 item 1): read from the scene, evaluated per shading point in
the node group (drivers: axis and the smoothstep constants), projected once for DISTANT, the same
maths on the CPU path, re-aimed without a re-bake, and (slow) against a Cycles DIFFUSE bake."""

import math

import numpy as np
import pytest

from prt_addon.blender import cpu_preview, layout, node_group, scene_lights
from prt_addon.core import light_shapes, lights, sh
from tests.test_preview import (bake, bake_positions, cycles, grid, material, point, preview_scene, reference,
                                rel_err, world)


def spot(bpy, loc, rotation=(0.0, 0.0, 0.0), size=math.radians(60.0), blend=0.3, radius=0.1, power=500.0,
         color=(1.0, 1.0, 1.0), soft=False, name="Cone"):
    bpy.ops.object.light_add(type="SPOT", location=loc, rotation=rotation)
    ob = bpy.context.active_object
    ob.name = name
    d = ob.data
    d.spot_size, d.spot_blend, d.shadow_soft_size, d.energy, d.color = size, blend, radius, power, color
    if hasattr(d, "use_soft_falloff"):
        d.use_soft_falloff = soft
    return ob


def test_scene_lights_reads_a_spot_as_a_point_light_with_a_cone(addon):
    import bpy

    ob = spot(bpy, (0.5, -0.2, 2.0), rotation=(0.3, 0.0, 0.0), soft=True)
    bpy.context.view_layer.update()
    ls = scene_lights.collect(addon, 4)
    assert ls.notes == [] and ls.slot_kinds == "S" and ls.sphere_names == ["Cone"]
    s = ls.spheres[0]
    np.testing.assert_allclose(s.spot_axis, -np.array(ob.matrix_world.col[2][:3]), atol=1e-7)
    assert s.spot_size == pytest.approx(math.radians(60.0)) and s.spot_blend == pytest.approx(0.3)
    assert s.radius == pytest.approx(0.1) and s.soft_falloff and s.power == pytest.approx(500.0)
    # the core factor is light_shapes' blurred factor with the cap's sin α
    p = np.random.default_rng(0).uniform(-2, 2, (40, 3)) * [1, 1, 0]
    ref = light_shapes.spot_light_sh_centre(
        light_shapes.SpotLight(s.position, s.spot_axis, s.spot_size, s.spot_blend, s.radius, s.power,
                               s.color, True), p, 4)
    np.testing.assert_allclose(lights.sphere_light_sh(s, p, 4), ref, rtol=1e-10, atol=1e-12)


def _spot_scene(bpy, scene, order, model, shells=False):
    ob, field, _ = preview_scene(bpy, scene, order, model, 0, subdiv=12)
    lamp = spot(bpy, (0.3, 0.2, 1.2), rotation=(0.35, -0.2, 0.0), size=math.radians(70.0), blend=0.4, radius=0.15)
    point(bpy, (-1.0, 0.5, 0.7), 0.0, 50.0, (0.4, 0.6, 1.0))  # a Point slot next to the Spot slot
    world(bpy, scene, (0.05, 0.05, 0.05))
    return ob, field, lamp


@pytest.mark.parametrize("model", ["LOCAL", "DISTANT"])
def test_spot_nodes_equal_numpy_and_reaiming_needs_no_rebake(addon, model):
    """Cycles EMIT read-back of the node group = ``shading.shade`` (float32 nodes vs float64),
    before and after the Spot is re-aimed (rotation only): no re-bake, the preview follows."""
    import bpy

    scene = addon
    ob, field, lamp = _spot_scene(bpy, scene, 4, model)
    pb = bake_positions(bpy, ob)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    if model == "LOCAL":
        names = [t.name for t in bpy.data.node_groups if t.name.startswith(node_group.GROUP_PREFIX)]
        assert names == [node_group.group_name(4, 1, 2, kinds="SP")], names  # "Cone" < "Point"
    before = bake(bpy, ob)
    ref = reference(bpy, scene, ob, field, pb)
    assert ref.max() > 0.05
    err = rel_err(before, ref)
    print(f"{model}: max relative error {err.max():.2e}")
    assert err.max() < 1e-4
    stored = layout.read_transfer(ob.data)[0].copy()
    lamp.rotation_euler = (-0.4, 0.3, 0.0)
    bpy.context.view_layer.update()
    after = bake(bpy, ob)
    ref2 = reference(bpy, scene, ob, field, pb)
    assert rel_err(after, ref2).max() < 1e-4
    assert np.abs(after - before).max() > 0.1 * before.max()
    np.testing.assert_array_equal(layout.read_transfer(ob.data)[0], stored)
    # the CPU preview shades the same maths (per vertex; the bake points are inset by ~1e-4)
    assert rel_err(after, cpu_preview.cpu_shade(scene, ob)).max() < 5e-3


def test_spot_cone_in_nodes_matches_numpy_across_sizes_and_blends(addon):
    """Extremes through the node tree: spot size 1° … 180°, blend 0 and 1, radius 0 and large
    (1.3, not 1.5: bake points at exactly d = r fall either side of the inside switch in float32):
    finite, and the node factor equals ``lights.spot_cone``."""
    import bpy

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, 3, "LOCAL", 0, subdiv=8)
    lamp = spot(bpy, (0.0, 0.0, 1.0))
    world(bpy, scene)
    pb = bake_positions(bpy, ob)
    scene.prt.preview = True
    worst = 0.0
    for size, blend, radius in [(math.radians(1.0), 0.0, 0.0), (math.radians(1.0), 1.0, 0.05),
                                (math.pi, 0.0, 0.1), (math.pi, 1.0, 0.5), (math.radians(90.0), 0.0, 0.0),
                                (math.radians(90.0), 1.0, 3.0), (math.radians(45.0), 0.5, 1.3)]:
        lamp.data.spot_size, lamp.data.spot_blend, lamp.data.shadow_soft_size = size, blend, radius
        bpy.context.view_layer.update()
        got = bake(bpy, ob)
        assert np.all(np.isfinite(got))
        ref = reference(bpy, scene, ob, field, pb)
        if ref.max() > 0:
            # a hard edge (blend 0) may fall either side of a bake point in float32: count those out
            err = rel_err(got, ref, floor=1e-2)
            bad = np.mean(err > 1e-3)
            worst = max(worst, float(np.median(err)))
            assert bad < (0.05 if blend == 0.0 else 1e-9), (size, blend, radius, err.max())
    assert worst < 1e-4


def test_distant_spot_uses_the_cone_at_the_object_centre():
    spot_light = lights.SphereLight((0.0, 0.0, 2.0), 0.1, 400.0, spot_axis=(0.0, 0.0, -1.0),
                                    spot_size=math.radians(40.0), spot_blend=0.2)
    plain = lights.SphereLight((0.0, 0.0, 2.0), 0.1, 400.0)
    centre = np.array([0.7, 0.0, 0.0])  # 19.3° off the axis: in the blend
    f = lights.spot_cone(spot_light, (spot_light.position - centre)[None])[0]
    assert 0.0 < f < 1.0
    np.testing.assert_allclose(lights.project_distant(4, [spot_light, plain], center=centre),
                               lights.project_distant(4, [plain], center=centre) * (1.0 + f), rtol=1e-12)


@pytest.mark.parametrize("size", [1e-6, math.radians(1.0), math.radians(179.99), math.pi])
@pytest.mark.parametrize("blend", [0.0, 1.0])
def test_spot_extremes_finite_on_the_cpu(size, blend):
    p = np.concatenate([np.random.default_rng(3).normal(size=(50, 3)), [[0.0, 0.0, 2.0], [0.0, 0.0, 2.0 + 1e-9]]])
    for radius in (0.0, 0.1, 1e4):
        s = lights.SphereLight((0.0, 0.0, 2.0), radius, -300.0, spot_axis=(0, 0, -1), spot_size=size, spot_blend=blend)
        for soft in (False, True):
            s.soft_falloff = soft
            assert np.all(np.isfinite(lights.sphere_light_sh(s, p, 5)))
            assert np.all(np.isfinite(lights.project_distant(5, [s], center=p[-1])))


SAMPLES = 1024


@pytest.mark.slow
def test_spot_aimed_down_matches_cycles_inside_the_cone_and_at_the_blend(addon):
    """An unoccluded floor (transfer: the clamped cosine of +z, order 7) under a Spot aimed straight
    down: the preview's EMIT read-back against Cycles' DIFFUSE bake (colour off) where the cone
    factor exceeds 0.02 (inside the cone and across the blend)."""
    import bpy

    import scenes

    scene = addon
    order = 7
    cycles(scene)
    scene.prt.light_model = "LOCAL"
    scene.prt.order = order
    ob = grid(bpy, 40, 6.0)
    n = len(ob.data.vertices)
    layout.write_transfer(ob.data, np.tile(sh.clamped_cosine_coeffs([0.0, 0.0, 1.0], order), (n, 1)),
                          {"order": order, "domain": "POINT"})
    material(bpy, ob, (1.0, 1.0, 1.0))
    lamp = spot(bpy, (0.0, 0.0, 2.5), size=math.radians(75.0), blend=0.3, radius=0.1, power=1000.0)
    world(bpy, scene)
    ref = scenes.cycles_diffuse_bake(scene, [ob], samples=SAMPLES)[ob.name]
    cycles(scene)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    got = bake(bpy, ob)
    pos = np.array([ob.matrix_world @ v.co for v in ob.data.vertices])
    s = scene_lights.collect(scene, order).spheres[0]
    f = lights.spot_cone(s, s.position[None] - pos)
    inside = f > 0.02
    rel = np.abs(got[:, 0] - ref[:, 0])[inside] / ref[inside, 0]
    core = f[inside] > 0.98
    for lo, hi in ((0.02, 0.1), (0.1, 0.3), (0.3, 0.7), (0.7, 0.98), (0.98, 1.01)):
        sel = (f[inside] >= lo) & (f[inside] < hi)
        if sel.any():
            print(f"  f in [{lo}, {hi}): {sel.sum()} vertices, max {rel[sel].max():.4f}, "
                  f"RMS {np.sqrt(np.mean(rel[sel] ** 2)):.4f}, signed mean {np.mean((got[:, 0] - ref[:, 0])[inside][sel] / ref[inside, 0][sel]):+.4f}")
    print(f"spot vs Cycles, order {order}: {inside.sum()} vertices, max {rel.max():.4f}, RMS "
          f"{np.sqrt(np.mean(rel ** 2)):.4f}; core max {rel[core].max():.4f}, blend max {rel[~core].max():.4f}")
    # Measured (1024 samples): f ≥ 0.1 max 1.9 % (core, the order-7 truncation of a near-point
    # light) and ≤ 1.4 % across the blend; the outer tail f in [0.02, 0.1) reads 2.7 % low on
    # average, max 4.7 %: the three-angle blur of the cone edge (light_shapes.spot_factor_blurred
    # is 3.8 % under the per-ray projection at f = 0.045, 0.05 % at f = 0.23), not Cycles noise.
    body = f[inside] >= 0.1
    assert rel[body].max() < 0.02
    assert np.sqrt(np.mean(rel ** 2)) < 0.015
    assert rel.max() < 0.06
    assert lamp.data.type == "SPOT"


def shells_case(bpy, scene, add_light, kinds):
    """A SHADOWED 3-shell floor (order 4) lit by ``add_light()`` and a Point light, read back:
    the group (named ``… s3 k{kinds}``) equals ``shading.shade(shells=…)``."""
    from tests.test_preview import shells_floor, shells_read_back

    ob, field, fields = shells_floor(bpy, scene, 4, "SHADOWED")
    add_light()
    point(bpy, (-1.2, 0.8, 1.6), 0.2, 300.0)
    group, got, ref = shells_read_back(bpy, scene, ob, field, fields, 4)
    assert " s3" in group.name and group.name.endswith(f" k{kinds}")
    assert np.all(np.isfinite(got)) and ref.max() > 0.05
    err = rel_err(got, ref)
    print(f"{kinds} with shells: nodes vs numpy, max relative error {err.max():.2e}")
    assert err.max() < 1e-4


def test_spot_with_distance_shells_nodes_equal_numpy(addon):
    """A Spot takes the Point light's distance shells: the group with shells (Cycles EMIT
    read-back) equals ``shading.shade(shells=…)``, whose sphere-light terms carry the cone."""
    import bpy

    shells_case(bpy, addon, lambda: spot(bpy, (0.3, -0.2, 0.6), rotation=(0.4, 0.2, 0.0), size=math.radians(80.0),
                                         blend=0.5, radius=0.2, power=200.0), "SP")


@pytest.mark.parametrize("model", ["LOCAL", "DISTANT"])
def test_live_cpu_preview_follows_a_reaimed_spot(addon, model):
    """CPU Preview on: re-aiming the Spot (rotation only) or changing its cone rewrites
    ``prt_shaded`` through the depsgraph handler, equal to the uncached irradiance; no re-bake."""
    import bpy

    ob, _, lamp = _spot_scene(bpy, addon, 4, model)
    live_cpu_case(bpy, addon, ob, lamp, (-0.5, 0.1, 0.0), lambda: setattr(lamp.data, "spot_size", math.radians(20.0)))


def live_cpu_case(bpy, scene, ob, lamp, rotation, change):
    """CPU Preview on: ``prt_shaded`` equals the uncached irradiance after the handler ran, before
    and after rotating ``lamp`` to ``rotation`` and after ``change()``; the transfer is untouched."""
    from tests.test_handlers import _stored

    scene.prt.cpu_preview = True
    scene.prt.preview = True
    bpy.context.view_layer.update()
    stored_t = layout.read_transfer(ob.data)[0].copy()
    first = _stored(ob).copy()
    np.testing.assert_allclose(first, cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)
    lamp.rotation_euler = rotation
    bpy.context.view_layer.update()
    second = _stored(ob).copy()
    np.testing.assert_allclose(second, cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)
    assert np.abs(second - first).max() > 0.05 * first.max()
    change()
    bpy.context.view_layer.update()
    np.testing.assert_allclose(_stored(ob), cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)
    assert np.abs(_stored(ob) - second).max() > 0.0
    np.testing.assert_array_equal(layout.read_transfer(ob.data)[0], stored_t)
