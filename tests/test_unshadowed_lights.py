"""Point and Spot lights with *Shadow* off (issue 14 item 4): shaded under the Local model with the
unshadowed transfer of the shading normal — the clamped cosine, by the addition theorem — in the
node group, on the CPU and in numpy alike; against Cycles with the light's shadow off."""

import math

import numpy as np
import pytest

from prt_addon.core import lights, sh, shading


def test_unshadowed_sum_is_the_clamped_cosine_transfer_dotted_with_the_light():
    """``Σ_i u_i(n) L_i`` with ``u`` the clamped-cosine transfer (``sh.clamped_cosine_coeffs``) and
    ``L`` the light's explicit SH: the addition-theorem form equals it to rounding (1e-12 of the
    largest value)."""
    rng = np.random.default_rng(4)
    points = rng.normal(size=(40, 3))
    normals = rng.normal(size=(40, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    for light in (lights.SphereLight((0.2, 0.1, 2.0), 0.4, 300.0, (1.0, 0.8, 0.6), shadow=False),
                  lights.SphereLight((0.0, 0.0, 2.0), 0.1, 500.0, spot_axis=(0.0, 0.3, -1.0), spot_size=1.2,
                                     spot_blend=0.4, shadow=False)):
        for order in (2, 5, 8):
            got = shading.unshadowed_sum(points, normals, [light], order)
            coeffs = lights.sphere_light_sh(light, points, order)  # (N, n², 3)
            ref = np.einsum("ni,nic->nc", sh.clamped_cosine_coeffs(normals, order), coeffs)
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_local_sum_ignores_the_transfer_for_a_light_without_shadow():
    rng = np.random.default_rng(5)
    order = 4
    points = rng.normal(size=(30, 3))
    normals = np.tile([0.0, 0.0, 1.0], (30, 1))
    free = lights.SphereLight((0.3, 0.0, 3.0), 0.5, 400.0, shadow=False)
    shadowed = lights.SphereLight((-1.0, 0.5, 2.0), 0.2, 200.0)
    transfer = rng.normal(size=(30, order * order))  # anything: the free light must not read it
    got = shading.local_sum(transfer, points, [free, shadowed], normals=normals)
    ref = shading.unshadowed_sum(points, normals, [free], order) + shading.local_sum(transfer, points, [shadowed])
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="Shadow off need the shading normals"):
        shading.local_sum(transfer, points, [free])


@pytest.mark.parametrize("shells", [False, True])
def test_nodes_equal_numpy_and_toggling_shadow_rebuilds(addon, shells):
    """A Point and a Spot with Shadow off beside an ordinary Point light: the node group's EMIT
    read-back equals the numpy shading (the affine transfer fields of tests/test_preview.py,
    measured ≤ 1e-5 relative there; 1e-4 asserted), with and without distance shells, and the CPU
    preview equals numpy at the vertices; turning the shadow back on rebuilds the group and
    shades with the transfer again."""
    import bpy

    from prt_addon.blender import cpu_preview, materials, node_group, scene_lights
    from tests.test_preview import SHELL_KNOTS, bake, bake_positions, point, preview_scene, vertex_positions
    from tests.test_preview import write_affine_shells

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, 4, "LOCAL", 1, subdiv=8)
    fields = None
    if shells:
        field, fields = write_affine_shells(ob, 4)
    free = point(bpy, (-0.8, 0.4, 1.2), 0.3, 200.0, (0.5, 0.8, 1.0))
    free.data.use_shadow = False
    bpy.ops.object.light_add(type="SPOT", location=(0.6, -0.5, 1.5))
    spot = bpy.context.active_object
    spot.data.energy, spot.data.spot_size, spot.data.use_shadow = 400.0, math.radians(80.0), False
    pb = bake_positions(bpy, ob)  # before the preview swaps the materials

    def shade_at(points):
        ls = scene_lights.collect(scene, 4)
        normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
        extra = None if not shells else (np.stack([f(points) for f in fields], axis=1), SHELL_KNOTS, normals)
        return shading.shade(field(points), materials.element_albedo(ob, "POINT"), positions=points,
                             spheres=ls.spheres, distant=cpu_preview.object_distant(ls, ob, "LOCAL"),
                             shells=extra, normals=normals)

    def groups():
        return {t.name for t in bpy.data.node_groups if t.name.startswith(node_group.GROUP_PREFIX)}

    scene.prt.preview = True
    bpy.context.view_layer.update()
    kinds = scene_lights.collect(scene, 4).slot_kinds
    assert sorted(kinds) == ["P", "U", "V"] and any(f" k{kinds}" in name for name in groups())
    got, ref = bake(bpy, ob), shade_at(pb)
    assert ref.max() > 0.05
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * ref.max())
    if not shells:  # the CPU preview's path (float32 attributes: 1e-5)
        cpu = cpu_preview.cpu_shade(scene, ob)
        np.testing.assert_allclose(cpu, shade_at(vertex_positions(ob)), rtol=1e-4, atol=1e-5 * cpu.max())
    free.data.use_shadow = spot.data.use_shadow = True
    bpy.context.view_layer.update()  # the handler rebuilds: the slots' kinds changed
    kinds = scene_lights.collect(scene, 4).slot_kinds
    assert sorted(kinds) == ["P", "P", "S"] and any(f" k{kinds}" in name for name in groups())
    again = bake(bpy, ob)
    np.testing.assert_allclose(again, shade_at(pb), rtol=1e-4, atol=1e-4 * ref.max())
    assert np.abs(again - got).max() > 0.01 * ref.max()  # the transfer differs from the clamped cosine


@pytest.mark.slow
def test_shadow_off_on_a_floor_under_a_sphere_matches_cycles(addon):
    """``scenes.shadow_scene`` with its Point light's Shadow off: Cycles lights the floor through
    the sphere. The preview (SHADOWED bake, order 6) takes the unshadowed transfer for that light:
    relative RMS against Cycles' DIFFUSE bake (128 samples) within 2.5 % (the unshadowed order-6
    figure is 1.4 %, docs/light_types.md; Cycles' noise ~0.8 %). With the shadow it would be
    the ~13 % shadowed figure, so the test tells them apart."""
    import bpy
    import scenes

    from prt_addon.blender import bake as prt_bake
    from tests.test_preview import bake as emit_bake
    from tests.test_preview import cycles

    import prt_addon

    prt_addon.unregister()  # shadow_scene loads factory settings: register again on its file
    spec = scenes.shadow_scene()
    prt_addon.register()
    scene = bpy.context.scene
    floor = bpy.data.objects[spec.receivers[0]]
    light = bpy.data.objects[spec.light]
    light.data.use_shadow = False
    prt_bake.bake_objects(scene, [floor], settings={"order": 6, "samples": 256, "transfer": "SHADOWED",
                                                    "seed": 0, "shells": 1})
    truth = scenes.cycles_diffuse_bake(scene, [floor], samples=128)[floor.name]
    cycles(scene)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    got = emit_bake(bpy, floor) / 0.8
    err = float(np.linalg.norm(got - truth) / np.linalg.norm(truth))
    print(f"Shadow off, order 6, floor under a sphere vs Cycles: {100 * err:.2f} % relative RMS")
    assert err < 0.025


def test_live_cpu_preview_follows_a_light_without_shadow(addon):
    """CPU Preview on (the cached, stepped path): ``prt_shaded`` equals the uncached irradiance for
    a Spot with Shadow off, moved, and after its Shadow is turned back on."""
    import bpy

    from tests.test_preview import point, preview_scene
    from tests.test_spot_preview import live_cpu_case

    ob, _, _ = preview_scene(bpy, addon, 4, "LOCAL", 0, subdiv=8)
    point(bpy, (0.5, 0.3, 1.5), 0.3, 300.0)
    bpy.ops.object.light_add(type="SPOT", location=(0.4, -0.3, 1.2))
    spot = bpy.context.active_object
    spot.data.energy, spot.data.spot_size, spot.data.use_shadow = 300.0, math.radians(70.0), False
    live_cpu_case(bpy, addon, ob, spot, (0.3, -0.2, 0.0), lambda: setattr(spot.data, "use_shadow", True))
