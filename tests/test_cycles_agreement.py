"""The PRT preview against Cycles itself (the renderer the artist compares with).

Ground-truth scenes use a **Diffuse BSDF**: Cycles' Principled BSDF puts a specular layer over
its diffuse one (IOR 1.5: F0 = 4 %), which measured 3–4 % darker than Base Color × irradiance/π
here, while PRT treats Base Color as the diffuse albedo. Soft Falloff is off and the World is
zeroed (a new World in Blender 5 is 0.05 grey) unless the World is the light under test.
"""

import math

import bpy
import numpy as np
import pytest

from prt_addon.blender import cpu_preview
from prt_addon.blender import compat  # Blender 4.2–5.x differences
from prt_addon.core import sh
from tests.test_preview import bake, cycles, grid, point, world


def diffuse(ob, rgb=(0.8, 0.8, 0.8)):
    mat = compat.new_material("Diffuse")
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = tuple(rgb) + (1.0,)
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    ob.data.materials.append(mat)
    return mat


def direct_diffuse(scene, ob):
    b = scene.render.bake
    b.use_pass_direct, b.use_pass_indirect, b.use_pass_color = True, False, True
    return bake(bpy, ob, "DIFFUSE")


def unshadowed(ob, order):
    from prt_addon.blender import layout

    n = len(ob.data.vertices)
    layout.write_transfer(ob.data, sh.clamped_cosine_coeffs(np.tile([0.0, 0.0, 1.0], (n, 1)), order),
                          {"order": order, "domain": "POINT"})


def rel_rms(got, ref):
    return float(np.sqrt(np.mean((got - ref) ** 2)) / np.sqrt(np.mean(ref**2)))


@pytest.mark.slow
@pytest.mark.parametrize("light", ["point", "point_soft_near", "sun", "world"])
def test_units_match_cycles(addon, light):
    scene = addon
    cycles(scene, samples=16)
    ob = grid(bpy, 10, size=4.0)
    diffuse(ob, (0.8, 0.6, 0.4))
    # Order 16: the SH truncation of the clamped cosine against these lights is ≤ 0.3 % (measured:
    # 0.8 % at order 8), so what remains is units and Cycles' sample noise (~0.3 %).
    unshadowed(ob, 16)
    world(bpy, scene)
    if light == "point":
        point(bpy, (0.3, 0.2, 2.0), radius=0.5, power=500.0)
    elif light == "point_soft_near":
        # Soft Falloff on, 0.7 m above the floor: Cycles is 18 % darker than a hard sphere here
        # (11 % relative RMS); the disk model agrees to 0.24 %.
        point(bpy, (0.3, 0.2, 0.7), radius=0.5, power=500.0, soft=True)
    elif light == "sun":
        bpy.ops.object.light_add(type="SUN", rotation=(0.5, 0.3, 0.0))
        bpy.context.active_object.data.energy = 3.0
    else:
        world(bpy, scene, (0.3, 0.5, 0.7), 1.5)
    ref = direct_diffuse(scene, ob)
    cpu = cpu_preview.cpu_shade(scene, ob)
    err = float(np.sqrt(np.mean(((cpu - ref) / ref) ** 2)))
    print(f"{light}: per-vertex relative RMS vs Cycles {100 * err:.2f} %")
    assert err < 0.02


def occluder_scene(scene):
    cycles(scene, samples=64)
    floor = grid(bpy, 24, size=4.0)
    diffuse(floor)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.4, location=(0.0, 0.0, 0.8), segments=32, ring_count=16)
    bpy.ops.object.shade_smooth()
    world(bpy, scene)
    point(bpy, (0.2, 0.1, 2.5), radius=0.5, power=1000.0)
    return floor


@pytest.mark.slow
def test_shadowed_order6_agrees_with_cycles_and_local_beats_distant(addon):
    from prt_addon.blender import bake as prt_bake
    scene = addon
    floor = occluder_scene(scene)
    ref = direct_diffuse(scene, floor)
    prt_bake.bake_objects(scene, [floor], settings={"order": 6, "samples": 256, "transfer": "SHADOWED"})
    errs = {}
    for model in ("LOCAL", "DISTANT"):
        scene.prt.light_model = model
        errs[model] = rel_rms(cpu_preview.cpu_shade(scene, floor), ref)
    print(f"order 6 relative RMS vs Cycles DIFFUSE: LOCAL {100 * errs['LOCAL']:.1f} %, "
          f"DISTANT {100 * errs['DISTANT']:.1f} %")
    # Measured here: LOCAL 10.0 %, DISTANT 74 % (the floor's centre is a poor stand-in for a
    # light 2.5 m above a 4 m floor). The error is band-limiting of the shadow (umbra filled in,
    # grazing vertices), not units: without the occluder the same setup agrees to 1.4 %.
    assert errs["LOCAL"] < 0.12
    assert errs["DISTANT"] > 3 * errs["LOCAL"]
    # The GPU preview shows the same values (EMIT bake of the node setup).
    scene.prt.light_model = "LOCAL"
    scene.prt.preview = True
    bpy.context.view_layer.update()
    emit = bake(bpy, floor)
    assert rel_rms(emit, cpu_preview.cpu_shade(scene, floor)) < 1e-3


@pytest.mark.slow
def test_environment_texture_with_mapping_rotation_matches_cycles(addon):
    from prt_addon.blender import layout

    scene = addon
    cycles(scene, samples=64)
    floor = grid(bpy, 6, size=4.0)
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, location=(10.0, 0.0, 0.0))
    ball = bpy.context.active_object
    order = 8
    for ob in (floor, ball):
        diffuse(ob)
        normals = np.array([v.normal for v in ob.data.vertices])
        layout.write_transfer(ob.data, sh.clamped_cosine_coeffs(normals, order), {"order": order, "domain": "POINT"})
    nt = world(bpy, scene).node_tree
    h, w = 32, 64
    img = bpy.data.images.new("env", w, h, float_buffer=True)
    u = (np.arange(w) + 0.5) / w
    el = ((np.arange(h) + 0.5) / h - 0.5) * math.pi
    px = np.ones((h, w, 4), np.float32)
    px[..., 0] = 1 + 0.8 * np.cos(2 * math.pi * u)[None, :] * np.cos(el)[:, None]
    px[..., 1] = 1 + 0.8 * np.sin(2 * math.pi * u)[None, :]
    px[..., 2] = 1 + 0.9 * np.sin(el)[:, None]
    img.pixels.foreach_set(px.ravel())
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = img
    mapping = nt.nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.3, 0.5, 0.9)
    nt.links.new(nt.nodes.new("ShaderNodeTexCoord").outputs["Generated"], mapping.inputs["Vector"])
    nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    nt.links.new(env.outputs["Color"], nt.nodes["Background"].inputs["Color"])
    for ob in (floor, ball):
        err = rel_rms(cpu_preview.cpu_shade(scene, ob), direct_diffuse(scene, ob))
        print(f"{ob.name}: environment relative RMS vs Cycles {100 * err:.2f} %")
        # Measured 0.7 % (floor) and 1.2 % (sphere; 64-sample noise of an image World); with the
        # Mapping rotation applied the wrong way round the same check gives 27 % and 43 %.
        assert err < 0.02
