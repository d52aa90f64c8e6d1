"""The GPU/driver preview against the numpy maths (Cycles EMIT bakes), material restore, fallback.

Cycles' vertex-colour bake evaluates each vertex slightly inside its triangles (measured here:
offsets ~1.5e-4 of the grid spacing), so the reference is the core shading at the positions
Cycles actually bakes (read back by an EMIT bake of the Position), with a transfer field that is
affine in position (barycentric interpolation reproduces it exactly). Against the plain
per-vertex CPU preview the same bakes agree to ~4e-4 (the inset alone).
"""

import math

import numpy as np
import pytest

from prt_addon.blender import cpu_preview, materials, node_group, records, warnings
from prt_addon.blender import compat  # Blender 4.2–5.x differences
from prt_addon.core import sh, shading



def grid(bpy, subdiv=12, size=4.0, name="Floor"):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=subdiv, y_subdivisions=subdiv, size=size)
    ob = bpy.context.active_object
    ob.name = name
    return ob


def affine_transfer(order, seed=0, scale=0.05):
    """A transfer field affine in position: T(p) = clamped_cosine(+z) + p·A.

    Barycentric interpolation reproduces an affine field exactly, so the transfer Cycles reads
    at its bake points (slightly inside each triangle) is T(p_bake) with no interpolation error.
    """
    rng = np.random.default_rng(seed)
    base = sh.clamped_cosine_coeffs([0.0, 0.0, 1.0], order)
    a = rng.normal(size=(3, order * order)) * scale * np.abs(base).max()

    def field(p):
        return base[None, :] + np.asarray(p, dtype=np.float64) @ a

    return field


def vertex_positions(ob):
    me = ob.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    m = np.array(ob.matrix_world)
    return co.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def write_affine(ob, order, seed=0):
    from prt_addon.blender import layout

    field = affine_transfer(order, seed)
    layout.write_transfer(ob.data, field(vertex_positions(ob)), {"order": order, "domain": "POINT"})
    return field


def material(bpy, ob, rgb=(0.8, 0.5, 0.3), name="Paint"):
    mat = compat.new_material(name)
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = tuple(rgb) + (1.0,)
    ob.data.materials.append(mat)
    return mat


def point(bpy, loc, radius=0.2, power=300.0, color=(1.0, 1.0, 1.0), soft=False):
    bpy.ops.object.light_add(type="POINT", location=loc)
    ob = bpy.context.active_object
    ob.data.shadow_soft_size = radius
    ob.data.energy = power
    ob.data.color = color
    compat.set_soft_falloff(ob.data, soft)
    return ob


def world(bpy, scene, rgb=(0.0, 0.0, 0.0), strength=1.0):
    w = compat.new_world("World")
    scene.world = w
    bg = w.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = tuple(rgb) + (1.0,)
    bg.inputs["Strength"].default_value = strength
    return w


def cycles(scene, samples=1):
    scene.render.engine = "CYCLES"
    scene.cycles.samples = samples
    scene.cycles.device = "CPU"
    scene.render.bake.target = "VERTEX_COLORS"


def bake(bpy, ob, kind="EMIT", **kw):
    """Cycles bake of ``ob`` to a FLOAT_COLOR POINT attribute → (V, 3) float64."""
    me = ob.data
    attr = me.attributes.get("_bake")
    if attr is None:
        attr = me.attributes.new("_bake", "FLOAT_COLOR", "POINT")
    me.attributes.active_color = attr
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.bake(type=kind, **kw)
    out = np.empty(len(me.vertices) * 4, dtype=np.float32)
    attr.data.foreach_get("color", out)
    return out.reshape(-1, 4)[:, :3].astype(np.float64)


def bake_positions(bpy, ob):
    """World positions where Cycles' vertex-colour bake evaluates each vertex (slightly inset)."""
    mat = compat.new_material("_position")
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    nt.links.new(geo.outputs["Position"], em.inputs["Color"])
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    me = ob.data
    added = len(me.materials) == 0
    if added:
        me.materials.append(mat)
        keep = None
    else:
        keep = me.materials[0]
        me.materials[0] = mat
    try:
        return bake(bpy, ob)
    finally:
        if added:
            me.materials.pop()
        else:
            me.materials[0] = keep
        bpy.data.materials.remove(mat)


def rel_err(got, ref, floor=1e-3):
    """Per-value relative error, with a floor of ``floor`` × the largest reference value."""
    ref = np.asarray(ref)
    return np.abs(np.asarray(got) - ref) / np.maximum(np.abs(ref), floor * np.abs(ref).max())


# --------------------------------------------------------------------------- fixtures


LIGHTS3 = [((0.5, 0.3, 1.5), 0.3, 300.0, (1.0, 0.9, 0.7)),
           ((-1.0, 0.5, 0.7), 0.0, 50.0, (0.4, 0.6, 1.0)),
           ((1.0, -1.2, 0.45), 0.8, 100.0, (1.0, 0.2, 0.2), True)]  # Soft Falloff on


def preview_scene(bpy, scene, order, model, n_lights, with_world=True, subdiv=12, sun=False):
    cycles(scene)
    scene.prt.light_model = model
    scene.prt.order = order
    ob = grid(bpy, subdiv)
    field = write_affine(ob, order)
    material(bpy, ob)
    lights = [point(bpy, *spec) for spec in LIGHTS3[:n_lights]]
    world(bpy, scene, (0.1, 0.2, 0.3) if with_world else (0.0, 0.0, 0.0))
    if sun:
        bpy.ops.object.light_add(type="SUN", rotation=(0.4, 0.2, 0.0))
        bpy.context.active_object.data.energy = 2.0
        bpy.context.active_object.data.angle = 0.2
    return ob, field, lights


def reference(bpy, scene, ob, field, pb):
    """Core shading at Cycles' bake points ``pb`` with the affine transfer."""
    from prt_addon.blender import scene_lights

    ls = scene_lights.collect(scene, int(ob.data["prt"]["order"]))
    model = scene.prt.light_model
    return shading.shade(field(pb), materials.element_albedo(ob, "POINT"), positions=pb,
                         spheres=ls.spheres if model == "LOCAL" else (),
                         distant=cpu_preview.object_distant(ls, ob, model))


# --------------------------------------------------------------------------- node maths = numpy maths


@pytest.mark.slow
@pytest.mark.parametrize("order", [2, 3, 4, 5, 6, 7])
@pytest.mark.parametrize("model", ["LOCAL", "DISTANT"])
@pytest.mark.parametrize("n_lights", [1, 3])
def test_emit_bake_equals_numpy(addon, order, model, n_lights):
    import bpy

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, order, model, n_lights, with_world=n_lights == 3,
                                 sun=(n_lights == 3 and order == 4))
    pb = bake_positions(bpy, ob)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    got = bake(bpy, ob)
    ref = reference(bpy, scene, ob, field, pb)
    assert ref.max() > 0.05
    # Issue 4 asks 1e-4 relative; measured ≤ 4.1e-6 over all 24 cases (float32 node maths and
    # attributes vs float64), so 2e-5 is asserted. Floor 1e-3 of the peak for values near a zero
    # of the clamped sum.
    err = rel_err(got, ref)
    print(f"order {order} {model} {n_lights} light(s): max relative error {err.max():.2e}")
    assert err.max() < 2e-5, f"max relative error {err.max():.2e}"
    # Against the per-vertex CPU preview the inset bake points alone move values by a few 1e-3
    cpu = cpu_preview.cpu_shade(scene, ob)
    # (inset ~1.5e-4 of the spacing times the shading gradient).
    assert rel_err(got, cpu).max() < 5e-3


def test_moving_a_light_updates_without_rebake(addon):
    import bpy

    from prt_addon.blender import layout, preview

    scene = addon
    for model in ("LOCAL", "DISTANT"):
        scene.prt.preview = False
        for o in list(bpy.data.objects):
            bpy.data.objects.remove(o)
        ob, field, (lamp,) = preview_scene(bpy, scene, 4, model, 1, subdiv=6)
        pb = bake_positions(bpy, ob)
        scene.prt.preview = True
        bpy.context.view_layer.update()
        before = bake(bpy, ob)
        stored = layout.read_transfer(ob.data)[0].copy()
        lamp.location = (-1.2, -0.8, 1.1)
        lamp.data.energy = 500.0
        bpy.context.view_layer.update()
        after = bake(bpy, ob)
        ref = reference(bpy, scene, ob, field, pb)
        assert rel_err(after, ref).max() < 1e-4, model
        assert np.abs(after - before).max() > 0.1 * before.max(), model
        np.testing.assert_array_equal(layout.read_transfer(ob.data)[0], stored)  # no re-bake
        assert preview.is_enabled(scene)


def test_animated_light_per_frame(addon):
    import bpy

    scene = addon
    for model in ("LOCAL", "DISTANT"):
        scene.prt.preview = False
        for o in list(bpy.data.objects):
            bpy.data.objects.remove(o)
        ob, field, (lamp,) = preview_scene(bpy, scene, 3, model, 1, subdiv=6)
        pb = bake_positions(bpy, ob)
        lamp.location = (1.5, 0.0, 1.0)
        lamp.keyframe_insert("location", frame=1)
        lamp.location = (-1.5, 0.5, 2.0)
        lamp.keyframe_insert("location", frame=11)
        scene.prt.preview = True
        values = []
        for frame in (1, 6, 11):
            scene.frame_set(frame)
            got = bake(bpy, ob)
            assert rel_err(got, reference(bpy, scene, ob, field, pb)).max() < 1e-4, (model, frame)
            values.append(got)
        assert np.abs(values[0] - values[2]).max() > 0.1 * values[0].max()


# --------------------------------------------------------------------------- materials


def tree_snapshot(tree):
    nodes = []
    for n in sorted(tree.nodes, key=lambda n: n.name):
        ins = []
        for s in n.inputs:
            v = getattr(s, "default_value", None)
            ins.append((s.identifier, tuple(v) if hasattr(v, "__len__") else v))
        nodes.append((n.name, n.bl_idname, tuple(n.location), tuple(ins)))
    links = sorted((l.from_node.name, l.from_socket.identifier, l.to_node.name, l.to_socket.identifier)
                   for l in tree.links)
    return nodes, links


def scene_snapshot(bpy):
    return {
        "materials": sorted(m.name for m in bpy.data.materials),
        "groups": sorted(g.name for g in bpy.data.node_groups),
        "slots": {o.name: [(s.link, s.material.name if s.material else None) for s in o.material_slots]
                  for o in bpy.data.objects},
        "mesh_mats": {m.name: [x.name if x else None for x in m.materials] for m in bpy.data.meshes},
        "trees": {m.name: tree_snapshot(m.node_tree) for m in bpy.data.materials if m.node_tree},
        "attrs": {m.name: sorted(a.name for a in m.attributes) for m in bpy.data.meshes},
    }


def test_toggle_restores_materials_exactly_and_never_duplicates(addon):
    import bpy

    from prt_addon.blender import preview

    scene = addon
    ob, _, _ = preview_scene(bpy, scene, 4, "LOCAL", 2, subdiv=4)
    # A second object sharing the mesh (linked duplicate) and one with no material at all.
    twin = ob.copy()
    scene.collection.objects.link(twin)
    twin.location.x = 5
    bare = grid(bpy, 3, name="Bare")
    write_affine(bare, 4)
    # An object-linked slot with its own material.
    ob.material_slots[0].link = "OBJECT"
    ob.material_slots[0].material = bpy.data.materials.new("ObjectLevel")
    snap = scene_snapshot(bpy)
    for _ in range(2):
        scene.prt.preview = True
        preview.refresh(scene)
        bpy.context.view_layer.update()
        groups = [g for g in bpy.data.node_groups if g.name.startswith(node_group.GROUP_PREFIX)]
        assert len(groups) == 1
        for o in (ob, twin, bare):
            mats = [s.material for s in o.material_slots]
            assert all(m is not None and preview.MATERIAL_KEY in m.keys() for m in mats)
            for m in mats:
                names = [n.name for n in m.node_tree.nodes]
                assert names.count(node_group.GROUP_NODE) == 1 and names.count(preview.EMISSION_NODE) == 1
        previews = [m for m in bpy.data.materials if preview.MATERIAL_KEY in m.keys()]
        assert len(previews) == 3
        scene.prt.preview = False
        assert scene_snapshot(bpy) == snap


def test_rebake_with_another_order_switches_group(addon):
    import bpy

    from prt_addon.blender import handlers

    scene = addon
    ob, _, _ = preview_scene(bpy, scene, 3, "LOCAL", 1, subdiv=4)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    write_affine(ob, 5, seed=3)
    handlers.sync(scene)
    groups = [g.name for g in bpy.data.node_groups if g.name.startswith(node_group.GROUP_PREFIX)]
    assert groups == [node_group.group_name(5, 1, 1)]
    node = ob.material_slots[0].material.node_tree.nodes[node_group.GROUP_NODE]
    assert node.node_tree.name == groups[0]


def test_albedo_follows_base_color_link(addon):
    import bpy

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, 3, "LOCAL", 1, subdiv=4)
    mat = ob.data.materials[0]
    rgb = mat.node_tree.nodes.new("ShaderNodeRGB")
    rgb.outputs[0].default_value = (0.2, 0.9, 0.4, 1.0)
    mat.node_tree.links.new(rgb.outputs[0], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    pb = bake_positions(bpy, ob)
    scene.prt.preview = True
    got = bake(bpy, ob)
    ref = reference(bpy, scene, ob, field, pb)
    # element_albedo reads the linked node's colour only through the viewport colour (scene_data
    # rules), so rescale the reference to the RGB node's value.
    ref = ref / preview_albedo(ob) * np.array([0.2, 0.9, 0.4])
    assert rel_err(got, ref).max() < 1e-4
    node = ob.material_slots[0].material.node_tree.nodes["PRT Preview"]
    assert node.inputs["Albedo"].is_linked


def preview_albedo(ob):
    return materials.element_albedo(ob, "POINT")


def test_eevee_limit_falls_back_to_cpu_with_message(addon):
    import bpy

    from prt_addon.blender import preview

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, 8, "LOCAL", 1, subdiv=6)  # 64 coefficients: 16 attributes
    msgs = preview.set_enabled(scene, True)
    assert any("'Floor'" in m and "order 8" in m and "CPU" in m for m in msgs), msgs
    assert records.messages["Floor"] == next(m for m in msgs if "'Floor'" in m)
    scene.prt.preview = True  # the property turns the handlers' live updates on
    mat = ob.material_slots[0].material
    assert mat.node_tree.nodes.get(node_group.GROUP_NODE) is None
    attr = ob.data.attributes[cpu_preview.CPU_ATTRIBUTE]
    vals = np.empty(len(attr.data) * 4, dtype=np.float32)
    attr.data.foreach_get("color", vals)
    np.testing.assert_allclose(vals.reshape(-1, 4)[:, :3], cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)
    # The CPU path follows a moved light through the handler.
    lamp = next(o for o in scene.objects if o.type == "LIGHT")
    lamp.location = (-1.0, -1.0, 1.0)
    bpy.context.view_layer.update()
    attr.data.foreach_get("color", vals)
    np.testing.assert_allclose(vals.reshape(-1, 4)[:, :3], cpu_preview.cpu_irradiance(scene, ob), rtol=1e-6)
    # Order 7 (13 attributes) fits — until the albedo branch reads two UV-mapped images.
    scene.prt.preview = False
    write_affine(ob, 7)
    assert not [m for m in preview.set_enabled(scene, True) if "'Floor'" in m]
    preview.set_enabled(scene, False)
    nt = ob.data.materials[0].node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = "Other"
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    nt.links.new(uv.outputs[0], tex.inputs["Vector"])
    tex2 = nt.nodes.new("ShaderNodeTexImage")
    nt.links.new(tex.outputs["Color"], mix.inputs[6])
    nt.links.new(tex2.outputs["Color"], mix.inputs[7])
    nt.links.new(mix.outputs[2], nt.nodes["Principled BSDF"].inputs["Base Color"])
    msgs = preview.set_enabled(scene, True)
    assert any("'Floor' at order 7 needs 15" in m for m in msgs), msgs


def test_extreme_lights_give_finite_node_output(addon):
    import bpy

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, 6, "LOCAL", 0, with_world=False, subdiv=4)
    verts = vertex_positions(ob)
    cases = [dict(loc=tuple(verts[5]), radius=0.0, power=1000.0),      # at a vertex, point light
             dict(loc=tuple(verts[5] + [0, 0, 0.1]), radius=0.5, power=100.0),  # vertex inside
             dict(loc=(0.0, 0.0, 1e6), radius=1.0, power=1e6),          # very far
             dict(loc=(0.3, 0.2, 1.0), radius=1e-9, power=1e30),        # tiny and huge
             dict(loc=(0.3, 0.2, 1.0), radius=0.2, power=0.0),          # off
             dict(loc=(0.3, 0.2, 1.0), radius=0.2, power=100.0, color=(0, 0, 0))]
    lamp = point(bpy, (0, 0, 1))
    scene.prt.preview = True
    for case in cases:
        lamp.location = case["loc"]
        lamp.data.shadow_soft_size = case["radius"]
        lamp.data.energy = case["power"]
        lamp.data.color = case.get("color", (1, 1, 1))
        bpy.context.view_layer.update()
        got = bake(bpy, ob)
        cpu = cpu_preview.cpu_shade(scene, ob)
        assert np.all(np.isfinite(got)) and np.all(got >= 0), case
        assert np.all(np.isfinite(cpu.astype(np.float32))), case
        if case["power"] == 0.0 or case.get("color") == (0, 0, 0):
            assert not np.any(got) and not np.any(cpu)
    # Very far light: 1e6 m, power 1e6 W → a delta of irradiance E = P/(4π d²) ≈ 8e-8 from +z;
    # the nodes keep these tiny values to float32 precision.
    lamp.location, lamp.data.shadow_soft_size, lamp.data.energy = (0, 0, 1e6), 1.0, 1e6
    lamp.data.color = (1, 1, 1)
    bpy.context.view_layer.update()
    got = bake(bpy, ob)
    e = 1e6 / (4 * math.pi * 1e12)
    t = field(vertex_positions(ob))
    expect = np.maximum(t @ (e * sh.eval_basis([0, 0, 1.0], 6)), 0)[:, None] * materials.element_albedo(ob, "POINT")
    assert rel_err(got, expect).max() < 2e-3  # 2e-3: the inset bake points (module docstring)


def test_band_limit_report(addon):
    import bpy

    scene = addon
    preview_scene(bpy, scene, 4, "LOCAL", 2, subdiv=4, sun=True)
    rows = warnings.band_limit_report(scene)
    assert {r["light"] for r in rows} == {o.name for o in scene.objects if o.type == "LIGHT"}
    for r in rows:
        assert 0.0 <= r["energy_share"] <= 1.0 and r["negative_lobe"] <= 0.0
        assert r["light"] in r["message"] and "order 4" in r["message"]
    small = next(r for r in rows if r["kind"] == "POINT" and r["sin_alpha"] == 0.0)
    assert small["energy_share"] < 1e-6


@pytest.mark.slow
def test_eevee_render_matches_cpu_at_pixels(addon, tmp_path):
    """EEVEE (headless, software GL) shows the PRT preview: EXR pixels vs numpy at pixel centres."""
    import bpy

    from prt_addon.blender import scene_lights

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, 4, "LOCAL", 2, subdiv=8)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    scene.render.engine = compat.eevee_engine()
    res = 32
    scene.render.resolution_x = scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    scene.render.filter_size = 0.0
    scene.eevee.taa_render_samples = 1
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    bpy.ops.object.camera_add(location=(0.0, 0.0, 5.0), rotation=(0.0, 0.0, 0.0))
    cam = bpy.context.active_object
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = 4.0  # the 4 m floor fills the frame: pixel (i, j) ↔ world (x, y)
    scene.camera = cam
    scene.render.filepath = str(tmp_path / "eevee.exr")
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(scene.render.filepath)
    px = np.array(img.pixels[:], dtype=np.float32).reshape(res, res, 4)[..., :3]
    c = (np.arange(res) + 0.5) / res * 4.0 - 2.0
    x, y = np.meshgrid(c, c)
    p = np.column_stack([x.ravel(), y.ravel(), np.zeros(res * res)])
    ls = scene_lights.collect(scene, 4)
    ref = shading.shade(field(p), materials.element_albedo(ob, "POINT")[0], positions=p, spheres=ls.spheres,
                        distant=cpu_preview.object_distant(ls, ob, "LOCAL")).reshape(res, res, 3)
    inner = slice(2, res - 2)  # away from the frame edge
    err = rel_err(px[inner, inner], ref[inner, inner])
    # Measured: max 9.4e-4, median 3.5e-4 — EEVEE's render buffers are half floats
    # (2^-11 ≈ 4.9e-4 relative); a wrong coefficient or unit would be off by > 1e-2.
    assert err.max() < 2e-3, err.max()


@pytest.mark.slow
@pytest.mark.parametrize("order,window", [(3, "none"), (2, "hanning")])
def test_coloured_transfer_and_window_in_nodes(addon, order, window):
    import bpy

    from prt_addon.blender import layout

    scene = addon
    ob, _, _ = preview_scene(bpy, scene, order, "LOCAL", 2, with_world=True)
    scene.prt.window = window.upper()
    fields = [affine_transfer(order, seed=s) for s in (1, 2, 3)]
    p = vertex_positions(ob)
    layout.write_transfer(ob.data, np.stack([f(p) * (0.6 + 0.2 * k) for k, f in enumerate(fields)], axis=1),
                          {"order": order, "domain": "POINT"})
    assert int(ob.data["prt"]["channels"]) == 3
    pb = bake_positions(bpy, ob)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    assert node_group.group_name(order, 3, 2, window) in bpy.data.node_groups
    got = bake(bpy, ob)
    from prt_addon.blender import scene_lights

    ls = scene_lights.collect(scene, order)
    tc = np.stack([f(pb) * (0.6 + 0.2 * k) for k, f in enumerate(fields)], axis=1)
    win = None if window == "none" else window
    ref = shading.shade(tc, materials.element_albedo(ob, "POINT"), positions=pb, spheres=ls.spheres,
                        distant=cpu_preview.object_distant(ls, ob, "LOCAL", window), window=win)
    assert rel_err(got, ref).max() < 1e-4  # as test_emit_bake_equals_numpy


def test_spot_and_area_lights_take_slots_and_are_not_left_out(addon):
    import bpy

    from prt_addon.blender import preview

    scene = addon
    ob, _, _ = preview_scene(bpy, scene, 3, "LOCAL", 1, subdiv=4)
    bpy.ops.object.light_add(type="AREA", location=(0, 0, 2))
    bpy.context.active_object.name = "Panel"
    bpy.ops.object.light_add(type="SPOT", location=(0, 0, 2))
    bpy.context.active_object.name = "Cone"
    msgs = preview.set_enabled(scene, True)
    assert not any("left out" in m for m in msgs), msgs
    assert node_group.group_name(3, 1, 3, kinds="SAP") in bpy.data.node_groups  # Cone, Panel, Point


def test_original_material_lookup(addon):
    import bpy

    scene = addon
    ob, _, _ = preview_scene(bpy, scene, 2, "LOCAL", 1, subdiv=3)
    paint = ob.data.materials[0]
    scene.prt.preview = True
    shown = ob.material_slots[0].material
    assert shown is not paint and materials.original_material(shown) is paint
    assert materials.original_material(paint) is paint


@pytest.mark.slow
@pytest.mark.parametrize("model", ["LOCAL", "DISTANT"])
def test_animation_render_has_right_values_per_frame(addon, tmp_path, model):
    """A Cycles animation render (its own depsgraph per frame) shows each frame's lights."""
    import bpy

    from prt_addon.blender import scene_lights

    scene = addon
    ob, field, (lamp,) = preview_scene(bpy, scene, 3, model, 1, subdiv=8)
    lamp.location = (1.5, 0.0, 1.0)
    lamp.keyframe_insert("location", frame=1)
    lamp.location = (-1.5, 0.5, 2.0)
    lamp.keyframe_insert("location", frame=3)
    scene.frame_start, scene.frame_end = 1, 3
    scene.prt.preview = True
    res = 16
    scene.render.resolution_x = scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    scene.cycles.filter_width = 0.01  # no pixel filter: a pixel is its centre's value
    scene.cycles.use_denoising = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    bpy.ops.object.camera_add(location=(0.0, 0.0, 5.0))
    cam = bpy.context.active_object
    cam.data.type, cam.data.ortho_scale = "ORTHO", 4.0
    scene.camera = cam
    scene.render.filepath = str(tmp_path / "frame_")
    scene.frame_set(2)  # the UI stands on another frame than the one being rendered
    bpy.ops.render.render(animation=True)
    c = (np.arange(res) + 0.5) / res * 4.0 - 2.0
    x, y = np.meshgrid(c, c)
    p = np.column_stack([x.ravel(), y.ravel(), np.zeros(res * res)])
    frames = []
    for frame in (1, 2, 3):
        img = bpy.data.images.load(str(tmp_path / f"frame_{frame:04d}.exr"))
        px = np.array(img.pixels[:], dtype=np.float32).reshape(res, res, 4)[..., :3]
        scene.frame_set(frame)
        ls = scene_lights.collect(scene, 3)
        ref = shading.shade(field(p), materials.element_albedo(ob, "POINT")[0], positions=p,
                            spheres=ls.spheres if model == "LOCAL" else (),
                            distant=cpu_preview.object_distant(ls, ob, model)).reshape(res, res, 3)
        # Measured ≤ 2.5e-6 (float32); with stale lights (the bug this guards) the error is > 1.
        assert rel_err(px[2:-2, 2:-2], ref[2:-2, 2:-2]).max() < 1e-4, frame
        frames.append(px)
    assert np.abs(frames[0] - frames[2]).max() > 0.1 * frames[0].max()


def test_corner_domain_transfer_flat_cube(addon):
    """A flat-shaded mesh stores transfer per face corner; the preview reads it the same way."""
    import bpy

    from prt_addon.blender import layout

    scene = addon
    cycles(scene)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, 0.5))
    ob = bpy.context.active_object
    bpy.ops.object.shade_flat()
    me = ob.data
    assert me.normals_domain != "POINT"
    field = affine_transfer(4)
    corners = np.array([loop.vertex_index for loop in me.loops])
    layout.write_transfer(me, field(vertex_positions(ob)[corners]), {"order": 4, "domain": "CORNER"})
    material(bpy, ob)
    point(bpy, (0.8, 0.6, 2.0), 0.3, 300.0)
    world(bpy, scene, (0.1, 0.1, 0.1))
    scene.prt.preview = True
    bpy.context.view_layer.update()
    target = me.attributes.new("_corner_bake", "FLOAT_COLOR", "CORNER")
    me.attributes.active_color = target
    for other in bpy.context.view_layer.objects:
        other.select_set(other is ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.bake(type="EMIT")
    got = np.empty(len(me.loops) * 4, dtype=np.float32)
    target.data.foreach_get("color", got)
    cpu = cpu_preview.cpu_shade(scene, ob)
    assert cpu.shape == (24, 3)
    # Measured 1.6e-4 (the inset bake points, module docstring).
    assert rel_err(got.reshape(-1, 4)[:, :3], cpu).max() < 2e-3


# --------------------------------------------------------------------------- drivers pass values through


def _lit_floor(bpy, scene, lights, scale=1.0, centre=(0.0, 0.0, 0.0), size=4.0, subdiv=8):
    """A floor and Point lights ``(location, radius, power, colour[, soft])`` at ``scale``: sizes,
    locations and radii × scale, powers × scale², the transfer a function of the unscaled position,
    so the shading equals that of the scene at scale 1."""
    from prt_addon.blender import layout

    cycles(scene)
    scene.prt.order = 4
    ob = grid(bpy, subdiv, size=size * scale)
    ob.location = tuple(scale * c for c in centre)
    bpy.context.view_layer.update()
    field = affine_transfer(4)
    layout.write_transfer(ob.data, field(vertex_positions(ob) / scale), {"order": 4, "domain": "POINT"})
    material(bpy, ob)
    for loc, radius, power, color, *soft in lights:
        point(bpy, tuple(scale * c for c in loc), scale * radius, scale * scale * power, color, *soft)
    world(bpy, scene)
    return ob, field


def _emit_image(bpy, ob, size=12):
    """Cycles EMIT bake of what ``ob``'s materials show into a float image → (size², 3).

    Image bakes evaluate at the pixels' UV points exactly; a vertex bake's points move into the
    triangles by about 0.1 mm (measured), too much for scenes at millimetre scale.
    """
    scene = bpy.context.scene
    image = bpy.data.images.new("_emit", size, size, float_buffer=True)
    added = []
    for slot in ob.material_slots:
        tree = slot.material.node_tree
        node = tree.nodes.new("ShaderNodeTexImage")
        node.image = image
        tree.nodes.active = node
        added.append((tree, node))
    for other in bpy.context.view_layer.objects:
        other.select_set(other is ob)
    bpy.context.view_layer.objects.active = ob
    scene.render.bake.target = "IMAGE_TEXTURES"
    try:
        bpy.ops.object.bake(type="EMIT", margin=0)
        pixels = np.empty(size * size * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
    finally:
        scene.render.bake.target = "VERTEX_COLORS"
        for tree, node in added:
            tree.nodes.remove(node)
        bpy.data.images.remove(image)
    return pixels.reshape(-1, 4)[:, :3].astype(np.float64)


def _read_back(bpy, scene, ob, field, scale=1.0):
    """(the preview's EMIT image bake, the core shading at the same points) of ``ob``."""
    from prt_addon.blender import scene_lights

    user = ob.data.materials[0]
    probe = compat.new_material("_position")
    nt = probe.node_tree
    nt.nodes.clear()
    emission = nt.nodes.new("ShaderNodeEmission")
    nt.links.new(nt.nodes.new("ShaderNodeNewGeometry").outputs["Position"], emission.inputs["Color"])
    nt.links.new(emission.outputs["Emission"], nt.nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    ob.data.materials[0] = probe
    points = _emit_image(bpy, ob)
    ob.data.materials[0] = user
    bpy.data.materials.remove(probe)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    got = _emit_image(bpy, ob)
    ls = scene_lights.collect(scene, 4)
    albedo = np.tile(materials.element_albedo(ob, "POINT")[0], (len(points), 1))
    ref = shading.shade(field(points / scale), albedo, positions=points, spheres=ls.spheres,
                        distant=cpu_preview.object_distant(ls, ob, "LOCAL"))
    return got, ref


def _driver_keyframes(bpy):
    return sum(len(fc.keyframe_points) for tree in bpy.data.node_groups
               if tree.name.startswith(node_group.GROUP_PREFIX) and tree.animation_data
               for fc in tree.animation_data.drivers)


@pytest.mark.parametrize("power", [1e-9, 1e-3, 1.0, 1e9])
def test_dim_and_bright_lights_read_back_exactly(addon, power):
    # Blender's default driver keyframes (0, 0), (1, 1) snapped colour·power/2π below ~1e-4 to 0.
    import bpy

    ob, field = _lit_floor(bpy, addon, [((0.5, 0.3, 1.5), 0.3, power, (1.0, 0.9, 0.7))])
    got, ref = _read_back(bpy, addon, ob, field)
    assert ref.max() > 0.0
    assert rel_err(got, ref).max() < 1e-4, power
    assert _driver_keyframes(bpy) == 0


def test_a_tiny_radius_reads_back(addon):
    # A 1 µm light 3 µm above a floor of 8 µm (sin α up to 1/3): a radius below 1e-4 read 0.
    import bpy

    scale = 2e-6
    ob, field = _lit_floor(bpy, addon, [((0.5, 0.3, 1.5), 0.5, 300.0, (1.0, 1.0, 1.0))], scale)
    lamp = next(o for o in addon.objects if o.type == "LIGHT")
    assert lamp.data.shadow_soft_size == pytest.approx(1e-6)
    got, ref = _read_back(bpy, addon, ob, field, scale)
    assert rel_err(got, ref).max() < 1e-4
    lamp.data.shadow_soft_size = 0.0  # the radius matters here: the point limit is far off
    bpy.context.view_layer.update()
    assert rel_err(_emit_image(bpy, ob), ref).max() > 1e-3  # measured 9e-3


@pytest.mark.parametrize("x", [1.00005, 0.99995])
def test_a_light_coordinate_next_to_one_reads_back(addon, x):
    # Between the keyframes (0, 0) and (1, 1) x = 0.99995 snapped to 1 (beyond them Blender
    # extrapolates, so 1.00005 read right); a radius-0 light 2 cm over a 20 cm floor makes the
    # 50 µm visible.
    import bpy

    ob, field = _lit_floor(bpy, addon, [((x, 0.0, 0.02), 0.0, 1.0, (1.0, 1.0, 1.0))],
                           centre=(1.0, 0.0, 0.0), size=0.2)
    got, ref = _read_back(bpy, addon, ob, field)
    assert rel_err(got, ref).max() < 1e-4
    lamp = next(o for o in addon.objects if o.type == "LIGHT")
    lamp.location.x = 1.0
    bpy.context.view_layer.update()
    assert rel_err(_emit_image(bpy, ob), ref).max() > 1e-3


def test_a_scene_at_millimetre_scale_reads_back_like_at_metre_scale(addon):
    # The artist scene: modelled in mm, powers scaled by the square, black in EEVEE/Cycles.
    import bpy

    values = {}
    for scale in (1.0, 1e-3, 1e-4):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        ob, field = _lit_floor(bpy, scene, LIGHTS3, scale)
        got, ref = _read_back(bpy, scene, ob, field, scale)
        assert rel_err(got, ref).max() < 1e-4, scale
        values[scale] = got
    for scale in (1e-3, 1e-4):
        assert rel_err(values[scale], values[1.0]).max() < 1e-3, scale


def test_drivers_saved_with_keyframes_are_repaired_on_refresh_and_on_load(addon, tmp_path):
    # Files saved by versions before the fix carry the keyframes on every driver.
    import bpy

    from prt_addon.blender import preview

    ob, field = _lit_floor(bpy, addon, [((0.5, 0.3, 1.5), 0.3, 1e-6, (1.0, 1.0, 1.0))])
    _, ref = _read_back(bpy, addon, ob, field)
    for tree in bpy.data.node_groups:
        for fc in tree.animation_data.drivers:
            fc.keyframe_points.insert(0.0, 0.0)
            fc.keyframe_points.insert(1.0, 1.0)
    bpy.context.view_layer.update()
    assert _driver_keyframes(bpy) > 0
    assert rel_err(_emit_image(bpy, ob), ref).max() > 0.5  # what such a file showed: black
    path = str(tmp_path / "old.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)

    preview.refresh(addon)
    bpy.context.view_layer.update()
    assert _driver_keyframes(bpy) == 0
    assert rel_err(_emit_image(bpy, ob), ref).max() < 1e-4

    bpy.ops.wm.open_mainfile(filepath=path)
    assert _driver_keyframes(bpy) == 0  # load_post repaired them
    ob = bpy.context.scene.objects["Floor"]
    assert rel_err(_emit_image(bpy, ob), ref).max() < 1e-4


# --------------------------------------------------------------------------- textures on the CPU path


def _textured_floor(bpy, scene, order, size=8, seed=3):
    """A floor at ``order`` whose Base Color is a high-contrast image texture (UV-mapped), lit
    by a DISTANT Point light and the World: Σ L_i T_i is then linear in the transfer, so the
    per-vertex CPU irradiance interpolates to exactly what the node group computes per pixel."""
    cycles(scene)
    scene.prt.light_model = "DISTANT"
    ob = grid(bpy, 6)
    write_affine(ob, order)
    mat = material(bpy, ob, name="Tiles")
    image = bpy.data.images.new("tiles", size, size)
    rng = np.random.default_rng(seed)
    rgba = np.ones((size * size, 4), dtype=np.float32)
    rgba[:, :3] = rng.uniform(0.05, 0.95, size=(size * size, 3))
    image.pixels.foreach_set(rgba.ravel())
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = image
    tex.interpolation = "Closest"
    mat.node_tree.links.new(tex.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    point(bpy, (0.5, 0.3, 3.0), 0.3, 500.0)
    world(bpy, scene, (0.2, 0.2, 0.2))
    return ob, tex


def test_textured_material_cpu_and_gpu_paths_agree_per_pixel_at_order_8(addon):
    """Issue 16 item 3: the CPU path stores the irradiance and its material multiplies it by the
    Base Color's own source, so a textured floor at order 8 (too many attributes for EEVEE, CPU
    path) reads back in Cycles pixel for pixel as the node group (GPU path) shades it. Before,
    the CPU path baked the image's *mean* into ``prt_shaded``, tens of per cent off per texel."""
    import bpy

    from prt_addon.blender import preview

    scene = addon
    ob, tex = _textured_floor(bpy, scene, 8)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    mat = ob.material_slots[0].material
    assert records.record(ob)["fallback"]
    albedo = mat.node_tree.nodes[preview.CPU_ALBEDO_NODE]
    assert albedo.inputs[1].links[0].from_node.name == tex.name  # the copy's own texture node
    cpu = _emit_image(bpy, ob, size=16)
    # The GPU path of the same material: Cycles evaluates the order-8 node group (EEVEE cannot).
    preview._wire_preview(mat, node_group.build_group(8, 1, 0, "none"), False)
    cpu_preview.write_distant(scene)
    gpu = _emit_image(bpy, ob, size=16)
    assert gpu.min() > 0.0 and np.ptp(gpu) > 0.2  # lit everywhere, the texture's contrast shows
    np.testing.assert_allclose(cpu, gpu, rtol=2e-5, atol=1e-7)  # float32 round-off


def test_cpu_preview_attribute_is_the_irradiance_before_albedo(addon):
    """``prt_shaded`` holds ``max(0, Σ L_i T_i)``, not the image-mean-shaded colour."""
    import bpy

    scene = addon
    ob, _tex = _textured_floor(bpy, scene, 8)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    attr = ob.data.attributes[cpu_preview.CPU_ATTRIBUTE]
    vals = np.empty(len(attr.data) * 4, dtype=np.float32)
    attr.data.foreach_get("color", vals)
    stored = vals.reshape(-1, 4)[:, :3]
    irradiance = cpu_preview.cpu_irradiance(scene, ob)
    np.testing.assert_allclose(stored, irradiance, rtol=1e-6)
    mean = materials.element_albedo(ob, "POINT")  # the image's mean: what the old path baked in
    np.testing.assert_allclose(cpu_preview.cpu_shade(scene, ob), irradiance * mean, rtol=1e-12)
    assert np.abs(stored - irradiance * mean).max() > 0.1


# --------------------------------------------------------------------------- distance shells (layout v2)


SHELL_KNOTS = np.array([0.4, 1.1, 3.0])  # radii 0.4, 1.1 and the ∞ shell's knot D = 3


def write_affine_shells(ob, order, kind="SHADOWED"):
    """Affine fields for the transfer and each direct shell (version 2 layout)."""
    from prt_addon.blender import layout

    p = vertex_positions(ob)
    fields = [affine_transfer(order, seed, scale=0.3) for seed in (11, 12, 13)]  # shells 0, 1, ∞
    transfer = affine_transfer(order, 14)
    meta = {"order": order, "domain": "POINT", "transfer": kind, "shells": 3,
            "shell_radii": SHELL_KNOTS[:2].tolist(), "shell_top": float(SHELL_KNOTS[2])}
    if kind == "SHADOWED":
        stored = np.stack([fields[0](p), fields[1](p)], axis=1)
        layout.write_transfer(ob.data, fields[2](p), meta, shells=stored)
        return fields[2], fields
    layout.write_transfer(ob.data, transfer(p), meta, shells=np.stack([f(p) for f in fields], axis=1))
    return transfer, fields


def shells_floor(bpy, scene, order, kind):
    """(grid, its transfer field, its shell fields): a LOCAL Cycles scene with a World and a
    12×12 floor written by :func:`write_affine_shells`."""
    cycles(scene)
    scene.prt.light_model = "LOCAL"
    ob = grid(bpy, 12)
    field, fields = write_affine_shells(ob, order, kind)
    material(bpy, ob)
    world(bpy, scene, (0.1, 0.2, 0.3))
    return ob, field, fields


def shells_read_back(bpy, scene, ob, field, fields, order):
    """(the preview's group, its EMIT read-back, ``shading.shade(shells=…)`` at the bake points)
    of a floor written by :func:`write_affine_shells` (normals +z)."""
    from prt_addon.blender import scene_lights

    pb = bake_positions(bpy, ob)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    group = node_group.group_node(ob.material_slots[0].material).node_tree
    got = bake(bpy, ob)
    ls = scene_lights.collect(scene, order)
    shells_pb = np.stack([f(pb) for f in fields], axis=1)
    ref = shading.shade(field(pb), materials.element_albedo(ob, "POINT"), positions=pb, spheres=ls.spheres,
                        distant=cpu_preview.object_distant(ls, ob, "LOCAL"),
                        shells=(shells_pb, SHELL_KNOTS, np.tile([0.0, 0.0, 1.0], (pb.shape[0], 1))))
    return group, got, ref


@pytest.mark.slow
@pytest.mark.parametrize("kind,order", [("SHADOWED", 4), ("INTERREFLECTED", 3)])
def test_shell_nodes_equal_numpy_at_every_edge(addon, kind, order):
    """The group with distance shells (Cycles EMIT read-back) equals ``shading.shade(shells=…)``
    in float64, for lights with the shading point inside them (r > d), touching (d → 0 − r),
    at a shell radius exactly (s = R_1 at the grid's centre), between knots, and far away
    (d → ∞, the ∞ shell alone): finite everywhere, continuous (no jump larger than the maths').
    INTERREFLECTED stores its ∞ direct shell too (4 + 3 × 4 = 16 attributes at order 4, beyond
    EEVEE's 14: order 3 here)."""
    import bpy

    scene = addon
    ob, field, fields = shells_floor(bpy, scene, order, kind)
    specs = [((0.3, 0.2, 0.05), 0.3, 20.0),                 # r > d near (0.3, 0.2): s < 0
             ((0.0, 0.0, 0.4 + 0.1), 0.1, 40.0),            # s = R_1 exactly above the centre
             ((-1.2, 0.8, 1.6), 0.2, 300.0),               # between knots
             ((5e3, -3e3, 4e3), 0.5, 3e8)]                  # far: the ∞ shell only
    for spec in specs:
        point(bpy, *spec)
    group, got, ref = shells_read_back(bpy, scene, ob, field, fields, order)
    assert group.get("prt_shells") == 3 and " s3" in group.name
    assert np.all(np.isfinite(got)) and ref.max() > 0.05
    err = rel_err(got, ref)
    print(f"{kind}: shells nodes vs numpy, max relative error {err.max():.2e}")
    assert err.max() < 1e-4
    # the per-vertex CPU preview: the bake's inset points alone (the lights touching the grid
    # have steep gradients), 7.4e-3 measured
    cpu = cpu_preview.cpu_shade(scene, ob)
    assert rel_err(got, cpu).max() < 1.5e-2


def test_cached_cpu_preview_with_shells_equals_the_uncached_irradiance(addon):
    """The CPU preview's cached, chunked path (``write_cpu``) shades LOCAL Point lights through
    the distance shells exactly as ``cpu_irradiance`` (read afresh), before and after a move."""
    import bpy

    import scenes
    from prt_addon.blender import bake

    spec = scenes.open_box_scene(floor_cuts=8, wall_cuts=(8, 4))
    scene = bpy.context.scene
    scene.prt.order, scene.prt.samples, scene.prt.shells = 3, 16, 3
    scene.prt.cpu_preview = True
    objects = [bpy.data.objects[n] for n in spec.receivers]
    bake.bake_objects(scene, objects)
    from prt_addon.blender import layout

    assert all(layout.shell_count(layout.read_meta(ob.data)) == 3 for ob in objects)
    scene.prt.preview = True
    light = bpy.data.objects[spec.light]
    for location in (tuple(light.location), (0.4, -0.6, 0.7)):
        light.location = location
        bpy.context.view_layer.update()
        cpu_preview.write_cpu(scene, blocking=True)
        for ob in objects:
            attr = ob.data.attributes[cpu_preview.CPU_ATTRIBUTE]
            vals = np.empty(len(attr.data) * 4, dtype=np.float32)
            attr.data.foreach_get("color", vals)
            ref = cpu_preview.cpu_irradiance(scene, ob)
            np.testing.assert_allclose(vals.reshape(-1, 4)[:, :3], ref, rtol=1e-5, atol=1e-7)
            assert ref.max() > 0.0
