"""Distance shells against Cycles (issue 12): a Point light inside the open box, moved without a
re-bake. Slow (Cycles bakes; about a minute)."""

import numpy as np
import pytest


def _rel_rms(got, ref):
    return float(np.linalg.norm(got - ref) / np.linalg.norm(ref))


@pytest.mark.slow
def test_open_box_direct_light_with_shells_matches_cycles_before_and_after_moving_the_light(addon):
    """``scripts/scenes.open_box_scene`` (coarser grids), order 6, SHADOWED, 256 rays: the CPU
    preview's direct light (the node group's maths, ``tests/test_preview.py``) against Cycles'
    direct DIFFUSE bake, relative RMS over every vertex, light A and light B (moved, no re-bake).
    With 3 shells ≤ 20 % (measured 4.9 / 5.0 %); visibility to infinity (1 shell) is far off
    (measured 44.8 / 55.1 %). At order 4 the node group (EMIT read-back) likewise (7.0 / 7.1 %)."""
    import bpy
    import prt_addon
    import scenes

    from prt_addon.blender import bake, cpu_preview, layout

    prt_addon.unregister()  # open_box_scene loads factory settings: register again on its file
    spec = scenes.open_box_scene(floor_cuts=20, wall_cuts=(20, 10))
    prt_addon.register()
    scene = bpy.context.scene
    objects = [bpy.data.objects[n] for n in spec.receivers]
    light = bpy.data.objects[spec.light]
    errors = {}
    truth = {}
    for shells in (1, 3):
        bake.bake_objects(scene, objects, settings={"order": 6, "samples": 256, "transfer": "SHADOWED",
                                                    "seed": 0, "shells": shells})
        assert layout.shell_count(layout.read_meta(objects[0].data)) == shells
        for tag, where in (("A", (0.5, 0.3, 1.2)), ("B", (-0.9, 1.1, 0.6))):
            light.location = where
            bpy.context.view_layer.update()
            if tag not in truth:
                baked = scenes.cycles_diffuse_bake(scene, objects, samples=256)
                truth[tag] = np.concatenate([baked[o.name] for o in objects])
            ours = np.concatenate([cpu_preview.cpu_shade(scene, o) for o in objects]) / 0.8  # albedo out
            errors[shells, tag] = _rel_rms(ours, truth[tag])
    print("open box, order 6, direct light vs Cycles (relative RMS):",
          {f"K={k} light {t}": f"{100 * e:.1f} %" for (k, t), e in errors.items()})
    assert errors[3, "A"] <= 0.20 and errors[3, "B"] <= 0.20
    assert errors[1, "A"] > 0.3 and errors[1, "B"] > 0.3

    # Order 4 fits EEVEE with its 3 shells (12 attributes): the node group itself, read back by a
    # Cycles EMIT bake of the preview, before and after moving the light.
    from tests.test_preview import bake as emit_bake
    from tests.test_preview import cycles

    from prt_addon.blender import node_group

    bake.bake_objects(scene, objects, settings={"order": 4, "samples": 256, "transfer": "SHADOWED",
                                                "seed": 0, "shells": 3})
    scene.prt.preview = True
    bpy.context.view_layer.update()
    for ob in objects:
        assert node_group.group_node(ob.material_slots[0].material).node_tree.get("prt_shells") == 3
    cycles(scene)
    nodes = {}
    for tag, where in (("A", (0.5, 0.3, 1.2)), ("B", (-0.9, 1.1, 0.6))):
        light.location = where
        bpy.context.view_layer.update()
        got = np.concatenate([emit_bake(bpy, o) for o in objects]) / 0.8
        cpu = np.concatenate([cpu_preview.cpu_shade(scene, o) for o in objects]) / 0.8
        nodes[tag] = (_rel_rms(got, truth[tag]), _rel_rms(got, cpu))
    print("order 4 node group (EMIT) vs Cycles, and vs the CPU preview:",
          {t: f"{100 * e:.1f} % / {100 * c:.2f} %" for t, (e, c) in nodes.items()})
    for err, vs_cpu in nodes.values():
        assert err <= 0.20 and vs_cpu < 0.01
