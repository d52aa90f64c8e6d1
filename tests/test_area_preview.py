"""Area lights in the preview (issue 14 item 2): read from the scene; LOCAL in the node group as the
equivalent cap of the 8-vertex polygon (drivers: vertices, normal, radiance); DISTANT the exact
polygon SH at the object's centre; the CPU path the same maths; rotating needs no re-bake."""

import math

import numpy as np
import pytest

from prt_addon.blender import cpu_preview, layout, materials, node_group, scene_lights
from prt_addon.core import light_shapes, lights, shading
from tests.test_preview import (bake, bake_positions, point, preview_scene, reference, rel_err, shells_floor,
                                shells_read_back, world)


def area(bpy, loc, rotation=(0.0, 0.0, 0.0), shape="SQUARE", size=1.0, size_y=0.5, power=300.0,
         color=(1.0, 0.9, 0.8), name="Panel", scale=(1.0, 1.0, 1.0)):
    bpy.ops.object.light_add(type="AREA", location=loc, rotation=rotation)
    ob = bpy.context.active_object
    ob.name = name
    ob.scale = scale
    d = ob.data
    d.shape, d.size, d.size_y, d.energy, d.color = shape, size, size_y, power, color
    return ob


SHAPES = ["SQUARE", "RECTANGLE", "DISK", "ELLIPSE"]


def test_scene_lights_reads_area_lights(addon):
    import bpy

    ob = area(bpy, (0.2, 0.1, 1.5), (0.3, 0.1, 0.0), "ELLIPSE", 1.2, 0.6, scale=(1.5, 1.0, 1.0))
    bpy.context.view_layer.update()
    ls = scene_lights.collect(addon, 4)
    assert ls.notes == [] and ls.slot_kinds == "A" and ls.sphere_names == ["Panel"]
    a = ls.spheres[0]
    assert a.shape == "ELLIPSE" and a.size == pytest.approx(1.2) and a.size_y == pytest.approx(0.6)
    assert a.polygon()[2] == pytest.approx(math.pi / 4 * 1.2 * 0.6 * 1.5, rel=1e-6)
    ob.data.spread = math.radians(90.0)
    assert any("spread" in n for n in scene_lights.collect(addon, 4).notes)


@pytest.mark.parametrize("shape,model", [(s, "LOCAL") for s in SHAPES] + [("DISK", "DISTANT"), ("RECTANGLE", "DISTANT")])
def test_area_nodes_equal_numpy_and_rotating_needs_no_rebake(addon, shape, model):
    import bpy

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, 4, model, 0, subdiv=12)
    lamp = area(bpy, (0.3, 0.2, 0.9), (0.35, -0.2, 0.3), shape, 1.0, 0.6, scale=(1.2, 0.8, 1.0))
    point(bpy, (-1.0, 0.5, 0.7), 0.0, 50.0, (0.4, 0.6, 1.0))
    world(bpy, scene, (0.05, 0.05, 0.05))
    pb = bake_positions(bpy, ob)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    names = [t.name for t in bpy.data.node_groups if t.name.startswith(node_group.GROUP_PREFIX)]
    assert names == [node_group.group_name(4, 1, 2, kinds="AP") if model == "LOCAL" else node_group.group_name(4, 1, 0)]
    before = bake(bpy, ob)
    ref = reference(bpy, scene, ob, field, pb)
    err = rel_err(before, ref)
    print(f"{shape} {model}: nodes vs numpy, max relative error {err.max():.2e}")
    assert ref.max() > 0.05 and err.max() < 1e-4
    stored = layout.read_transfer(ob.data)[0].copy()
    lamp.rotation_euler = (-0.5, 0.3, 1.0)
    bpy.context.view_layer.update()
    after = bake(bpy, ob)
    assert rel_err(after, reference(bpy, scene, ob, field, pb)).max() < 1e-4
    assert np.abs(after - before).max() > (0.1 if model == "LOCAL" else 0.05) * before.max()  # DISTANT: at the centre
    np.testing.assert_array_equal(layout.read_transfer(ob.data)[0], stored)
    assert rel_err(after, cpu_preview.cpu_shade(scene, ob)).max() < 5e-3


def test_distant_area_is_the_exact_polygon_at_the_centre():
    a = light_shapes.AreaLight(np.eye(4) @ np.diag([1.0, 1.0, 1.0, 1.0]) + np.pad(np.array([[0, 0, 0, 0.2], [0, 0, 0, 0], [0, 0, 0, 2.0]]), ((0, 1), (0, 0))),
                               "DISK", 1.0, 1.0, 500.0)
    c = np.array([0.3, -0.1, 0.0])
    np.testing.assert_allclose(lights.project_distant(5, [a], center=c), light_shapes.area_light_sh(a, c[None], 5)[0],
                               rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("size", [0.0, 1e-9, 1e4])
@pytest.mark.parametrize("power", [-300.0, 300.0])
def test_area_extremes_finite_on_the_cpu(size, power):
    p = np.concatenate([np.random.default_rng(3).normal(size=(50, 3)), [[0.0, 0.0, 2.0], [0.3, 0.1, 2.0]]])
    m = np.eye(4)
    m[:3, 3] = (0.0, 0.0, 2.0)  # points 50, 51: in the light's plane (and at its centre)
    for shape in SHAPES:
        a = light_shapes.AreaLight(m, shape, size, 0.5 * size, power)
        c = lights.area_local_sh(a, p, 5)
        assert np.all(np.isfinite(c)) and np.all(c[-2:] == 0.0)
        assert np.all(np.isfinite(lights.project_distant(5, [a], center=p[0])))


def test_area_extremes_finite_through_the_nodes(addon):
    """Size 0 and 1e4 m, negative power, the receiver in the light's plane: finite node output
    equal to numpy (both 0 where the light is degenerate or edge-on)."""
    import bpy

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, 3, "LOCAL", 0, subdiv=8)
    lamp = area(bpy, (0.0, 0.0, 1.0))
    world(bpy, scene, (0.1, 0.1, 0.1))
    pb = bake_positions(bpy, ob)
    scene.prt.preview = True
    for size, power, z in [(0.0, 300.0, 1.0), (1e4, 300.0, 1.0), (1.0, -300.0, 1.0), (1.0, 300.0, 0.0),
                           (1e4, 300.0, 0.0)]:
        lamp.data.size, lamp.data.energy, lamp.location.z = size, power, z
        bpy.context.view_layer.update()
        got = bake(bpy, ob)
        assert np.all(np.isfinite(got)), (size, power, z)
        ref = reference(bpy, scene, ob, field, pb)
        np.testing.assert_allclose(got, ref, rtol=1e-3, atol=1e-6 * max(1.0, ref.max()), err_msg=str((size, power, z)))


# Every shape at 1 m² (docs/light_types.md: where order 6 holds the shadow as it holds a Point light's)
EQUAL_AREA = {"SQUARE": (1.0, 1.0), "RECTANGLE": (math.sqrt(2.0), math.sqrt(0.5)),
              "DISK": (2.0 / math.sqrt(math.pi), 2.0 / math.sqrt(math.pi)),
              "ELLIPSE": (2.0 * math.sqrt(2.0 / math.pi), math.sqrt(2.0 / math.pi))}


def unlit_shadow_scene():
    """``scenes.shadow_scene`` without its Point light, the add-on registered on it: (scene, floor)."""
    import bpy
    import prt_addon
    import scenes

    prt_addon.unregister()  # shadow_scene loads factory settings: register again on its file
    spec = scenes.shadow_scene()
    prt_addon.register()
    bpy.data.objects.remove(bpy.data.objects[spec.light])
    return bpy.context.scene, bpy.data.objects[spec.receivers[0]]


def preview_error(bpy, scene, floor, truth) -> float:
    """Relative RMS of the preview's EMIT read-back of ``floor`` (albedo 0.8 taken out) against
    Cycles' ``truth``."""
    from tests.test_preview import bake as emit_bake
    from tests.test_preview import cycles

    cycles(scene)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    got = emit_bake(bpy, floor) / 0.8
    return float(np.linalg.norm(got - truth) / np.linalg.norm(truth))


@pytest.mark.slow
def test_area_lights_on_a_floor_under_a_sphere_match_cycles_at_order_6(addon):
    """``scenes.shadow_scene`` with its Point light replaced by each Area shape (1 m², 2.5 m up,
    tilted (0.15, 0.1, 0.3) rad, 1000 W), SHADOWED order 6, 256 rays: the node group's EMIT
    read-back (albedo out) against Cycles' DIFFUSE bake (128 samples), relative RMS over the floor."""
    import bpy
    import scenes

    from prt_addon.blender import bake as prt_bake

    scene, floor = unlit_shadow_scene()
    prt_bake.bake_objects(scene, [floor], settings={"order": 6, "samples": 256, "transfer": "SHADOWED",
                                                    "seed": 0, "shells": 1})
    lamp = area(bpy, (0.0, 0.0, 2.5), (0.15, 0.1, 0.3), power=1000.0, color=(1.0, 1.0, 1.0))
    errors = {}
    for shape, (sx, sy) in EQUAL_AREA.items():
        lamp.data.shape, lamp.data.size, lamp.data.size_y = shape, sx, sy
        scene.prt.preview = False
        bpy.context.view_layer.update()
        truth = scenes.cycles_diffuse_bake(scene, [floor], samples=128)[floor.name]
        errors[shape] = preview_error(bpy, scene, floor, truth)
    print("area lights, order 6, floor under a sphere vs Cycles (relative RMS):",
          {k: f"{100 * e:.1f} %" for k, e in errors.items()})
    assert all(e < 0.15 for e in errors.values()), errors


def test_area_with_distance_shells_nodes_equal_numpy(addon):
    """With distance shells an Area light takes them at its enclosing sphere's distance, nodes and
    CPU alike (more cases: :func:`test_area_shell_nodes_equal_numpy`)."""
    import bpy

    from tests.test_spot_preview import shells_case

    shells_case(bpy, addon, lambda: area(bpy, (0.3, -0.2, 0.6), (0.4, 0.2, 0.0), "DISK", 0.8), "AP")


@pytest.mark.parametrize("model", ["LOCAL", "DISTANT"])
def test_live_cpu_preview_follows_a_rotated_area_light(addon, model):
    import bpy

    from tests.test_spot_preview import live_cpu_case

    ob, _, _ = preview_scene(bpy, addon, 4, model, 0, subdiv=12)
    lamp = area(bpy, (0.3, 0.2, 0.9), (0.35, -0.2, 0.3), "RECTANGLE", 1.0, 0.6)
    live_cpu_case(bpy, addon, ob, lamp, (-0.6, 0.3, 1.0), lambda: setattr(lamp.data, "shape", "ELLIPSE"))


@pytest.mark.slow
@pytest.mark.parametrize("kind,order,shape", [("SHADOWED", 4, "RECTANGLE"), ("INTERREFLECTED", 3, "DISK")])
def test_area_shell_nodes_equal_numpy(addon, kind, order, shape):
    """Area lights with distance shells: the group (Cycles EMIT read-back) equals
    ``shading.shade(shells=…)`` (the CPU maths, ``core.shells.local_shell_sum``) in float64 to
    1e-4 relative, as the Point lights' shells test (float32 nodes; 5.1e-5 and 2.0e-5 measured):
    a light whose enclosing sphere holds part of the grid (s < 0 there), one between the knots,
    one beyond the ∞ shell's knot (s > D = 3 m: the ∞ shell alone), and a Point light beside
    them; INTERREFLECTED with its bounce on top."""
    import bpy

    scene = addon
    ob, field, fields = shells_floor(bpy, scene, order, kind)
    area(bpy, (0.3, 0.2, 0.15), (0.2, -0.1, 0.0), shape, 0.8, 0.5, 200.0, name="Near")
    area(bpy, (-1.2, 0.8, 1.6), (0.6, 0.3, 0.2), shape, 1.0, 0.6, 600.0, name="Mid")
    area(bpy, (4.0, -3.0, 3.5), (-0.4, -0.5, 0.3), shape, 1.0, 0.6, 6e3, name="Far")
    point(bpy, (0.5, -0.4, 0.7), 0.1, 40.0)
    group, got, ref = shells_read_back(bpy, scene, ob, field, fields, order)
    assert group.get("prt_shells") == 3 and " s3" in group.name and " kAAAP" in group.name
    assert np.all(np.isfinite(got)) and ref.max() > 0.05
    err = rel_err(got, ref)
    print(f"{kind} {shape}: Area shells nodes vs numpy, max relative error {err.max():.2e}")
    assert err.max() < 1e-4
    # the shells matter here: the whole transfer instead of them gives another picture
    ls = scene_lights.collect(scene, order)
    pb = bake_positions(bpy, ob)
    plain = shading.shade(field(pb), materials.element_albedo(ob, "POINT"), positions=pb, spheres=ls.spheres,
                          distant=cpu_preview.object_distant(ls, ob, "LOCAL"))
    assert rel_err(plain, ref).max() > 1e-2


def test_area_light_under_a_ceiling_matches_cycles_with_shells(addon):
    """The artist trial's worst case, small: a 4 m floor, a ceiling 2.5 m up, a 0.8 m Area panel
    0.2 m under it facing down (500 W), SHADOWED order 4, 256 rays. Without shells (the ∞ shell:
    what Area lights took before) the ceiling blocks the panel: 97.8 % off Cycles' DIFFUSE bake
    (direct, 64 samples; relative RMS over the floor). With the default 3 shells the panel is
    only occluded by what lies in front of its enclosing sphere: 97.8 % → 7.0 % measured (2 s);
    the bound 15 % leaves room for Cycles' noise and the shells' log interpolation (the ceiling falls
    between two knots, so part of it still counts, as for a Point light: docs/local_lights.md)."""
    import bpy
    import prt_addon
    import scenes

    from prt_addon.blender import bake as prt_bake

    prt_addon.unregister()  # reset loads factory settings: register again on its file
    scene = scenes.reset()
    prt_addon.register()
    scenes.zero_world(scene)
    floor = scenes.add_grid(scene, "Floor", 4.0, 16)
    ceiling = scenes.add_grid(scene, "Ceiling", 4.0, 2, location=(0.0, 0.0, 2.5), rotation=(math.pi, 0.0, 0.0))
    for ob in (floor, ceiling):
        scenes.set_albedo(ob, 0.8)
    area(bpy, (0.0, 0.0, 2.3), (0.0, 0.0, 0.0), "SQUARE", 0.8, 0.8, 500.0, (1.0, 1.0, 1.0))
    bpy.context.view_layer.update()
    scene.prt.preview = False
    truth = scenes.cycles_diffuse_bake(scene, [floor], samples=64)[floor.name]
    errors = {}
    for count in (1, 3):
        scene.prt.preview = False
        prt_bake.bake_objects(scene, [floor], settings={"order": 4, "samples": 256, "transfer": "SHADOWED",
                                                        "seed": 0, "shells": count})
        errors[count] = preview_error(bpy, scene, floor, truth)
    print("Area panel under a ceiling vs Cycles (relative RMS), by shells:",
          {k: f"{100 * e:.1f} %" for k, e in errors.items()})
    assert errors[1] > 0.9 and errors[3] < 0.15, errors
