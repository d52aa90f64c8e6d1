"""Reusable test, report and demo scenes built in code with ``bpy``, plus a Cycles ground truth.

Every builder starts from a factory-empty file, zeroes the World (a new World in Blender 5 has a
0.05 grey background), turns Soft Falloff off on Point lights (docs/shading.md units) and returns a
:class:`SceneSpec` naming what it built. Meshes are smooth-shaded grids, spheres and Suzannes so
``mesh.normals_domain == 'POINT'`` and a POINT colour attribute holds one value per vertex.

Units: metres; a Point light's ``power`` is in watts, its ``radius`` is ``shadow_soft_size``.

Import from tests and scripts with ``sys.path`` holding ``scripts/`` (``from scenes import ...``)
or as ``scripts.scenes`` from the repository root.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import bpy  # first: the bpy module makes bmesh and mathutils importable
import bmesh  # noqa: E402
import numpy as np

try:  # what differs between Blender releases (4.2 LTS … 5.x) lives in the add-on's compat
    from prt_addon.blender import compat
except ImportError:  # run from scripts/ without the repository root on sys.path
    import os as _os
    import sys as _sys

    _sys.path.insert(0, _os.path.dirname(_os.path.dirname(_os.path.abspath(__file__))))
    from prt_addon.blender import compat

__all__ = [
    "SceneSpec",
    "reset",
    "zero_world",
    "add_grid",
    "add_sphere",
    "add_suzanne",
    "add_cube",
    "add_point_light",
    "add_camera",
    "set_albedo",
    "select_only",
    "shadow_scene",
    "suzanne_scene",
    "box_scene",
    "demo_scene",
    "BUILDERS",
    "vertex_positions",
    "vertex_normals",
    "cycles_diffuse_bake",
    "sky_world",
    "gradient_world",
    "gradient_world_sh",
]


@dataclass
class SceneSpec:
    """What a builder made: the receivers (meshes to bake and compare) and the light."""

    name: str
    receivers: list = field(default_factory=list)  # object names, in a stable order
    occluders: list = field(default_factory=list)  # object names that only cast shadows
    light: str = ""
    camera: str = ""


# --------------------------------------------------------------------------- primitives


def reset() -> bpy.types.Scene:
    """Load factory settings with an empty file and return the scene."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def zero_world(scene, color=(0.0, 0.0, 0.0), strength=1.0) -> bpy.types.World:
    """Give ``scene`` a World whose Background is ``color`` × ``strength`` (black by default)."""
    world = compat.default_world(scene)  # 4.x: no World, or one without nodes, until asked
    background = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    background.inputs["Color"].default_value = (*color, 1.0)
    background.inputs["Strength"].default_value = strength
    world.color = color
    return world


def sky_world(scene, elevation=0.5, rotation=0.0, strength=1.0, sun_disc=False) -> bpy.types.World:
    """Give ``scene`` a physical Sky Texture World (``compat.physical_sky_type``), sun disc off
    by default; ``elevation``/``rotation`` of the sun in radians."""
    world = zero_world(scene, (1.0, 1.0, 1.0), strength)
    tree = world.node_tree
    sky = tree.nodes.new("ShaderNodeTexSky")
    sky.sky_type = compat.physical_sky_type()
    sky.sun_disc = bool(sun_disc)
    sky.sun_elevation = float(elevation)
    sky.sun_rotation = float(rotation)
    tree.links.new(sky.outputs["Color"], next(n for n in tree.nodes if n.type == "BACKGROUND").inputs["Color"])
    return world


#: The gradient World of :func:`gradient_world`: radiance (R, G, B) = 1 + GRADIENT · (z, x, y).
GRADIENT = 0.5


def gradient_world(scene) -> bpy.types.World:
    """A World whose radiance is linear in the direction ω = (x, y, z): R = 1 + ½z, G = 1 + ½x,
    B = 1 + ½y (Texture Coordinate → Separate XYZ → Math → Combine Color). Its SH are bands 0
    and 1 only, in closed form (:func:`gradient_world_sh`)."""
    world = zero_world(scene, (1.0, 1.0, 1.0))
    tree = world.node_tree
    coords = tree.nodes.new("ShaderNodeTexCoord")
    split = tree.nodes.new("ShaderNodeSeparateXYZ")
    join = tree.nodes.new("ShaderNodeCombineColor")
    tree.links.new(coords.outputs["Generated"], split.inputs["Vector"])
    for axis, channel in (("Z", 0), ("X", 1), ("Y", 2)):
        ramp = tree.nodes.new("ShaderNodeMath")
        ramp.operation = "MULTIPLY_ADD"
        ramp.inputs[1].default_value, ramp.inputs[2].default_value = GRADIENT, 1.0
        tree.links.new(split.outputs[axis], ramp.inputs[0])
        tree.links.new(ramp.outputs["Value"], join.inputs[channel])
    tree.links.new(join.outputs["Color"], next(n for n in tree.nodes if n.type == "BACKGROUND").inputs["Color"])
    return world


def gradient_world_sh(order) -> np.ndarray:
    """Exact SH (n², 3) of :func:`gradient_world`: ``L_00 = √(4π)``; ``∫ ½ ω_k y_1m dω`` gives
    ``±½ √(4π/3)`` on band 1 (``y_1^{-1} = −c·y``, ``y_1^0 = c·z``, ``y_1^1 = −c·x``)."""
    out = np.zeros((order * order, 3))
    out[0] = math.sqrt(4.0 * math.pi)
    if order > 1:
        b = GRADIENT * math.sqrt(4.0 * math.pi / 3.0)
        out[2, 0], out[3, 1], out[1, 2] = b, -b, -b
    return out


def _link(scene, name, bm, location=(0.0, 0.0, 0.0), smooth=True) -> bpy.types.Object:
    for face in bm.faces:
        face.smooth = smooth
    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    scene.collection.objects.link(obj)
    return obj


def add_grid(scene, name, size, cuts, location=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0)):
    """A square grid of side ``size`` with ``cuts`` × ``cuts`` quads, normal +z before rotation."""
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=cuts, y_segments=cuts, size=size / 2.0)
    obj = _link(scene, name, bm, location)
    obj.rotation_euler = rotation
    return obj


def add_sphere(scene, name, radius, location, segments=24, rings=12):
    """A smooth UV sphere."""
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=segments, v_segments=rings, radius=radius)
    return _link(scene, name, bm, location)


def add_suzanne(scene, name, location, scale=1.0, subdivisions=0):
    """Blender's monkey head, smooth-shaded, optionally subdivided (each level ×4 faces)."""
    bm = bmesh.new()
    bmesh.ops.create_monkey(bm)
    for _ in range(subdivisions):
        bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=1, use_grid_fill=True, smooth=1.0)
    bmesh.ops.scale(bm, vec=(scale, scale, scale), verts=bm.verts)
    return _link(scene, name, bm, location)


def add_cube(scene, name, size, location):
    """A flat-shaded cube (an occluder only: its normals split, so it is not a POINT receiver)."""
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=size)
    return _link(scene, name, bm, location, smooth=False)


def add_point_light(scene, name, location, radius, power, color=(1.0, 1.0, 1.0)):
    """A Point light of ``power`` W and radius ``radius`` m with Soft Falloff off."""
    light = bpy.data.lights.new(name, "POINT")
    light.energy = power
    light.shadow_soft_size = radius
    light.color = color
    compat.set_soft_falloff(light, False)  # no such property before Blender 4.0
    obj = bpy.data.objects.new(name, light)
    obj.location = location
    scene.collection.objects.link(obj)
    return obj


def add_camera(scene, name, location, target, lens=35.0):
    """A camera at ``location`` looking at ``target``; made the scene camera."""
    from mathutils import Vector

    cam = bpy.data.cameras.new(name)
    cam.lens = lens
    obj = bpy.data.objects.new(name, cam)
    obj.location = location
    direction = Vector(target) - Vector(location)
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(obj)
    scene.camera = obj
    return obj


def set_albedo(obj, albedo) -> bpy.types.Material:
    """Give ``obj`` one Principled material with Base Color ``albedo`` (RGB or grey)."""
    rgb = (albedo,) * 3 if np.isscalar(albedo) else tuple(albedo)
    mat = compat.new_material(f"{obj.name}_albedo")
    bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (*rgb, 1.0)
    bsdf.inputs["Roughness"].default_value = 1.0
    if "Specular IOR Level" in bsdf.inputs:
        bsdf.inputs["Specular IOR Level"].default_value = 0.0
    mat.diffuse_color = (*rgb, 1.0)
    obj.data.materials.clear()
    obj.data.materials.append(mat)
    return mat


def select_only(objects) -> None:
    """Select exactly ``objects`` in the view layer; the first becomes active (none: no active)."""
    for ob in bpy.context.view_layer.objects:
        ob.select_set(False)
    for ob in objects:
        ob.select_set(True)
    bpy.context.view_layer.objects.active = objects[0] if objects else None


# --------------------------------------------------------------------------- scenes


def shadow_scene(*, floor_size=6.0, floor_cuts=24, sphere_radius=0.5, sphere_height=1.0,
                 sphere_segments=24, light_height=2.5, light_radius=0.5, light_power=1000.0,
                 albedo=0.8) -> SceneSpec:
    """The classic case: a floor under a sphere occluder, a sphere light above, World black.

    The floor (the receiver) is centred at the origin; the sphere sits at ``sphere_height`` and
    the light at ``light_height`` straight above it.
    """
    scene = reset()
    zero_world(scene)
    floor = add_grid(scene, "Floor", floor_size, floor_cuts)
    sphere = add_sphere(scene, "Sphere", sphere_radius, (0.0, 0.0, sphere_height),
                        segments=sphere_segments, rings=max(4, sphere_segments // 2))
    for obj in (floor, sphere):
        set_albedo(obj, albedo)
    light = add_point_light(scene, "Light", (0.0, 0.0, light_height), light_radius, light_power)
    cam = add_camera(scene, "Camera", (5.0, -5.0, 4.0), (0.0, 0.0, 0.5))
    bpy.context.view_layer.update()  # world matrices of the new objects
    return SceneSpec("shadow", [floor.name], [sphere.name], light.name, cam.name)


def suzanne_scene(*, floor_size=4.0, floor_cuts=20, subdivisions=0, light_location=(1.0, -1.5, 3.0),
                  light_radius=0.4, light_power=800.0, albedo=0.8) -> SceneSpec:
    """A self-shadowing model: Suzanne resting on a floor, a sphere light above and in front."""
    scene = reset()
    zero_world(scene)
    floor = add_grid(scene, "Floor", floor_size, floor_cuts)
    monkey = add_suzanne(scene, "Suzanne", (0.0, 0.0, 0.75), subdivisions=subdivisions)
    monkey.rotation_euler = (math.radians(-20.0), 0.0, 0.0)
    for obj in (floor, monkey):
        set_albedo(obj, albedo)
    light = add_point_light(scene, "Light", light_location, light_radius, light_power)
    cam = add_camera(scene, "Camera", (0.0, -5.0, 2.5), (0.0, 0.0, 0.6))
    bpy.context.view_layer.update()  # world matrices of the new objects
    return SceneSpec("suzanne", [monkey.name, floor.name], [], light.name, cam.name)


def box_scene(*, size=2.0, cuts=10, light_height=2.6, light_offset=0.4, light_radius=0.3,
              light_power=600.0, albedo=0.8) -> SceneSpec:
    """An interreflection box: floor and four walls facing inwards, open at the top.

    The light hangs above the opening, off-centre, so part of the box is lit directly and the
    rest only by bounce light. Each wall is its own smooth grid (POINT domain).
    """
    scene = reset()
    zero_world(scene)
    h = size / 2.0
    walls = [
        add_grid(scene, "BoxFloor", size, cuts, (0.0, 0.0, 0.0)),
        add_grid(scene, "WallPosX", size, cuts, (h, 0.0, h), (0.0, -math.pi / 2, 0.0)),
        add_grid(scene, "WallNegX", size, cuts, (-h, 0.0, h), (0.0, math.pi / 2, 0.0)),
        add_grid(scene, "WallPosY", size, cuts, (0.0, h, h), (math.pi / 2, 0.0, 0.0)),
        add_grid(scene, "WallNegY", size, cuts, (0.0, -h, h), (-math.pi / 2, 0.0, 0.0)),
    ]
    for obj in walls:
        set_albedo(obj, albedo)
    light = add_point_light(scene, "Light", (light_offset, -light_offset, light_height),
                            light_radius, light_power)
    cam = add_camera(scene, "Camera", (0.0, -4.5, 4.5), (0.0, 0.0, 0.6))
    bpy.context.view_layer.update()  # world matrices of the new objects
    return SceneSpec("box", [w.name for w in walls], [], light.name, cam.name)


def sun_box_scene(*, cuts=10, albedo=0.8, strength=3.0, angle=math.radians(40.0),
                  direction=(0.45, -0.3, 0.84)):
    """:func:`box_scene` lit by a Sun (``strength``, ``angle``, shining along ``−direction``)
    instead of its Point light: the interreflection tests' scene. Returns (spec, unit direction)."""
    from mathutils import Vector

    spec = box_scene(cuts=cuts, albedo=albedo)
    scene = bpy.context.scene
    bpy.data.objects.remove(bpy.data.objects[spec.light])
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    sun = bpy.data.lights.new("Sun", "SUN")
    sun.energy, sun.angle = strength, angle
    obj = bpy.data.objects.new("Sun", sun)
    obj.rotation_euler = Vector(d.tolist()).to_track_quat("Z", "Y").to_euler()  # shines along -Z
    scene.collection.objects.link(obj)
    bpy.context.view_layer.update()
    spec.light = ""
    return spec, d


def demo_scene(*, floor_size=8.0, floor_cuts=48, light_location=(1.2, -0.8, 3.2),
               light_radius=0.5, light_power=1500.0, world_strength=0.15) -> SceneSpec:
    """The demo: a floor, a sphere, a Suzanne and a cube, one Point light and a dim grey World."""
    scene = reset()
    zero_world(scene, color=(0.6, 0.7, 1.0), strength=world_strength)
    floor = add_grid(scene, "Floor", floor_size, floor_cuts)
    sphere = add_sphere(scene, "Sphere", 0.6, (-1.2, 0.6, 0.6), segments=32, rings=16)
    monkey = add_suzanne(scene, "Suzanne", (0.9, 0.9, 0.75), subdivisions=1)
    cube = add_cube(scene, "Cube", 0.9, (0.6, -1.3, 0.45))
    set_albedo(floor, 0.8)
    set_albedo(sphere, (0.8, 0.3, 0.25))
    set_albedo(monkey, (0.3, 0.55, 0.8))
    set_albedo(cube, (0.85, 0.75, 0.3))
    light = add_point_light(scene, "Light", light_location, light_radius, light_power)
    cam = add_camera(scene, "Camera", (6.0, -6.0, 4.5), (0.0, 0.0, 0.5), lens=40.0)
    bpy.context.view_layer.update()  # world matrices of the new objects
    return SceneSpec("demo", [floor.name, sphere.name, monkey.name], [cube.name], light.name,
                     cam.name)


BUILDERS = {
    "shadow": shadow_scene,
    "suzanne": suzanne_scene,
    "box": box_scene,
    "demo": demo_scene,
}


# --------------------------------------------------------------------------- arrays


def vertex_positions(obj) -> np.ndarray:
    """World-space vertex positions of a mesh object, (V, 3) float64."""
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    m = np.array(obj.matrix_world, dtype=np.float64)
    return co @ m[:3, :3].T + m[:3, 3]


def vertex_normals(obj) -> np.ndarray:
    """World-space unit vertex normals of a mesh object, (V, 3) float64."""
    mesh = obj.data
    n = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertex_normals.foreach_get("vector", n)
    n = n.reshape(-1, 3)
    m = np.array(obj.matrix_world, dtype=np.float64)[:3, :3]
    n = n @ np.linalg.inv(m)  # inverse transpose, applied to row vectors
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# --------------------------------------------------------------------------- ground truth


def diffuse_bake_settings(scene, *, samples, indirect=False, bounces=8) -> None:
    """Cycles settings of a ground-truth DIFFUSE bake: CPU, no denoising or clamping, the direct
    pass (and the indirect one with ``indirect``), the colour pass off (a white surface), margin 0."""
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = int(samples)
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = bounces if indirect else 0
    scene.cycles.diffuse_bounces = bounces if indirect else 0
    scene.cycles.glossy_bounces = 0
    scene.cycles.transmission_bounces = 0
    scene.cycles.transparent_max_bounces = 0
    scene.cycles.sample_clamp_direct = 0.0
    scene.cycles.sample_clamp_indirect = 0.0
    if hasattr(scene.cycles, "use_light_tree"):
        scene.cycles.use_light_tree = True
    bake = scene.render.bake
    bake.use_pass_direct = True
    bake.use_pass_indirect = bool(indirect)
    bake.use_pass_color = False
    bake.margin = 0


def cycles_diffuse_bake(scene, objects, *, samples, indirect=False, bounces=8,
                        attribute="cycles_gt") -> dict:
    """Cycles DIFFUSE vertex-colour bake of ``objects`` with the colour pass off.

    With the colour pass off Cycles returns the outgoing radiance of a white diffuse surface,
    ``(1/π) ∫ L V max(0, n·ω) dω``, which is exactly PRT's ``Σ L_i T_i`` (albedo left out).
    ``indirect=True`` adds the indirect pass (interreflections with each hit surface's albedo).
    Returns ``{name: (V, 3) float64}`` per POINT, the attribute is removed afterwards.
    """
    diffuse_bake_settings(scene, samples=samples, indirect=indirect, bounces=bounces)
    scene.render.bake.target = "VERTEX_COLORS"
    out = {}
    view_layer = bpy.context.view_layer
    view_layer.update()  # objects linked since the last update cannot be selected before it
    for obj in objects:
        mesh = obj.data
        if attribute in mesh.color_attributes:
            mesh.color_attributes.remove(mesh.color_attributes[attribute])
        attr = mesh.color_attributes.new(attribute, "FLOAT_COLOR", "POINT")
        mesh.color_attributes.active_color = attr
        for other in view_layer.objects:
            other.select_set(other is obj)
        view_layer.objects.active = obj
        bpy.ops.object.bake(type="DIFFUSE", pass_filter=_pass_filter(indirect),
                            target="VERTEX_COLORS")
        values = np.empty(len(mesh.vertices) * 4, dtype=np.float32)
        mesh.color_attributes[attribute].data.foreach_get("color", values)
        out[obj.name] = values.reshape(-1, 4)[:, :3].astype(np.float64)
        mesh.color_attributes.remove(mesh.color_attributes[attribute])
    return out


def cycles_image_bake(obj, kind, size, samples=1, uv_map=None):
    """Cycles bake of ``obj`` into a ``size``² float image through ``uv_map`` (default: its
    active-render UV map) → ((size², 3) float64, (size²,) bool coverage: alpha 1 where a triangle
    was baked, margin 0). ``kind``: a ``bpy.ops.object.bake`` type (``EMIT`` reads what the
    material's nodes compute; ``DIFFUSE`` with the scene's pass settings)."""
    scene = bpy.context.scene
    scene.render.bake.target = "IMAGE_TEXTURES"
    scene.render.bake.margin = 0
    scene.cycles.samples = samples
    image = bpy.data.images.new("_bake_target", size, size, alpha=True, float_buffer=True)
    image.colorspace_settings.name = "Non-Color"
    image.pixels.foreach_set(np.zeros(size * size * 4, dtype=np.float32))
    mesh = obj.data
    render_uv = next((layer.name for layer in mesh.uv_layers if layer.active_render), None)
    if uv_map is not None:
        mesh.uv_layers[uv_map].active_render = True
    added = []
    for slot in obj.material_slots:
        nt = compat.node_tree(slot.material)
        node = nt.nodes.new("ShaderNodeTexImage")
        node.image = image
        nt.nodes.active = node
        added.append((nt, node))
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    try:
        bpy.ops.object.bake(type=kind)
        px = np.empty(size * size * 4, dtype=np.float32)
        image.pixels.foreach_get(px)
    finally:
        for nt, node in added:
            nt.nodes.remove(node)
        bpy.data.images.remove(image)
        if render_uv is not None:
            mesh.uv_layers[render_uv].active_render = True
    px = px.reshape(-1, 4).astype(np.float64)
    return px[:, :3], px[:, 3] > 0.5


def _pass_filter(indirect):
    return {"DIRECT", "INDIRECT"} if indirect else {"DIRECT"}


# --------------------------------------------------------------------------- renders


def eevee_engine() -> str:
    """EEVEE's engine id in this Blender (``BLENDER_EEVEE_NEXT`` in 4.2–4.5, ``BLENDER_EEVEE`` in 5.x)."""
    return compat.eevee_engine()


def render(scene, engine, path, resolution, cycles_samples=32) -> float:
    """Render the scene camera to the PNG ``path`` (16:9, Standard view, so the image is the plain
    sRGB encoding; Cycles on the CPU without denoising); returns seconds."""
    scene.render.engine = engine
    scene.render.resolution_x = resolution
    scene.render.resolution_y = resolution * 9 // 16
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.view_settings.view_transform = "Standard"
    scene.render.filepath = path
    if engine == "CYCLES":
        scene.cycles.device = "CPU"
        scene.cycles.samples = cycles_samples
        scene.cycles.use_denoising = False
        scene.cycles.max_bounces = 4
    else:
        scene.eevee.taa_render_samples = 8
    bpy.context.view_layer.update()
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - t0


# --------------------------------------------------------------------------- issue 12: local lights


def open_box_scene(*, size=4.0, height=2.0, floor_cuts=40, wall_cuts=(40, 20),
                   light_location=(0.5, 0.3, 1.2), light_radius=0.25, light_power=300.0,
                   albedo=0.8) -> SceneSpec:
    """Issue 12's open box: a ``size`` × ``size`` floor (``floor_cuts``² quads) and three walls
    ``height`` high (``wall_cuts`` = (along, up) quads) at x = ±size/2 and y = +size/2, facing
    inwards, open at y = −size/2 and at the top; a Point light inside, below the rim; World black.
    """
    scene = reset()
    zero_world(scene)
    h = size / 2.0
    along, up = wall_cuts

    def wall(name, location, rotation, up_is_x):
        bm = bmesh.new()
        if up_is_x:  # local x ends up vertical (rotations about y)
            bmesh.ops.create_grid(bm, x_segments=up, y_segments=along, size=h)
            bmesh.ops.scale(bm, vec=(height / size, 1.0, 1.0), verts=bm.verts)
        else:  # local y ends up vertical (rotation about x)
            bmesh.ops.create_grid(bm, x_segments=along, y_segments=up, size=h)
            bmesh.ops.scale(bm, vec=(1.0, height / size, 1.0), verts=bm.verts)
        obj = _link(scene, name, bm, location)
        obj.rotation_euler = rotation
        return obj

    objs = [
        add_grid(scene, "BoxFloor", size, floor_cuts),
        wall("WallPosX", (h, 0.0, height / 2), (0.0, -math.pi / 2, 0.0), True),
        wall("WallNegX", (-h, 0.0, height / 2), (0.0, math.pi / 2, 0.0), True),
        wall("WallPosY", (0.0, h, height / 2), (math.pi / 2, 0.0, 0.0), False),
    ]
    for obj in objs:
        set_albedo(obj, albedo)
    light = add_point_light(scene, "Light", light_location, light_radius, light_power)
    cam = add_camera(scene, "Camera", (0.0, -7.0, 4.0), (0.0, 0.5, 0.6))
    bpy.context.view_layer.update()  # world matrices of the new objects
    return SceneSpec("open_box", [o.name for o in objs], [], light.name, cam.name)


BUILDERS["open_box"] = open_box_scene
