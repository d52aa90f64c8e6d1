"""Scenes an artist would make (not the ones the features were designed on), baked at the
panel's default settings through the public interface, and their error against Cycles.

    python scripts/trial_scenes.py [--out DIR] [--scenes interior mm km lowpoly] [--cycles-samples S]

Each scene is built the way an artist builds it: operators for primitives and modifiers,
object scale left unapplied, Soft Falloff left as Blender's default (on), lights of the
scene's size. It is saved to ``DIR/<name>.blend`` (the batch CLI's inputs), baked with
``bpy.ops.prt.bake(scope="VISIBLE")`` at the defaults (order 4, 256 samples, Shadowed,
3 shells, Local), and each baked receiver's CPU preview (``cpu_preview.cpu_shade``, the
irradiance the preview multiplies by the material's colour) is compared with a Cycles DIRECT
diffuse vertex bake with the colour pass off (``scenes.cycles_diffuse_bake``): the relative
RMS over the receiver's vertices, ``sqrt(mean(Δ²)) / sqrt(mean(ref²))``, all three channels.

The figures go to stdout as a Markdown table (docs/artist.md, "Tried on artists' scenes").
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for _p in (os.path.join(ROOT, "scripts"), ROOT):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import bpy  # noqa: E402
import bmesh  # noqa: E402
import numpy as np  # noqa: E402

import scenes  # noqa: E402
from prt_addon.blender import compat, layout  # noqa: E402


def _active():
    return bpy.context.view_layer.objects.active


def _diffuse(ob, rgb=(0.8, 0.8, 0.8), image=None):
    """A Diffuse BSDF (the Cycles ground truth's material, tests/test_cycles_agreement.py),
    its colour from ``image`` through an Image Texture when given."""
    mat = compat.new_material(f"{ob.name}_mat")
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (*rgb, 1.0)
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    if image is not None:
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = image
        nt.links.new(tex.outputs["Color"], bsdf.inputs["Color"])
    ob.data.materials.clear()
    ob.data.materials.append(mat)
    return mat


def _checker(name, size=64):
    img = bpy.data.images.new(name, size, size)
    y, x = np.mgrid[0:size, 0:size]
    on = ((x // 8 + y // 8) % 2).astype(np.float32)
    rgba = np.ones((size, size, 4), np.float32)
    rgba[..., 0] = 0.3 + 0.5 * on
    rgba[..., 1] = 0.25 + 0.4 * on
    rgba[..., 2] = 0.2 + 0.3 * on
    img.pixels.foreach_set(rgba.ravel())
    img.pack()
    return img


def _grid(name, x_cuts, y_cuts, size, location=(0, 0, 0), rotation=(0, 0, 0), scale=(1, 1, 1)):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=x_cuts, y_subdivisions=y_cuts, size=size,
                                    location=location, rotation=rotation)
    ob = _active()
    ob.name = ob.data.name = name
    ob.scale = scale  # left unapplied, as artists do
    bpy.ops.object.shade_smooth()
    return ob


def _point(name, location, radius, power, soft=True):
    bpy.ops.object.light_add(type="POINT", location=location)
    ob = _active()
    ob.name = name
    ob.data.energy, ob.data.shadow_soft_size = power, radius
    compat.set_soft_falloff(ob.data, soft)
    return ob


def _area(name, location, size, power, shape="SQUARE", rotation=(0, 0, 0)):
    bpy.ops.object.light_add(type="AREA", location=location, rotation=rotation)
    ob = _active()
    ob.name = name
    ob.data.energy, ob.data.size, ob.data.shape = power, size, shape
    return ob


def _sun(name, rotation, strength, angle_deg):
    bpy.ops.object.light_add(type="SUN", rotation=rotation)
    ob = _active()
    ob.name = name
    ob.data.energy, ob.data.angle = strength, math.radians(angle_deg)
    return ob


def _start(name):
    scene = scenes.reset()
    scenes.zero_world(scene)
    scene.name = name
    return scene


# --------------------------------------------------------------------------- scenes


def interior():
    """A 4 × 5 × 2.6 m room: floor (textured), four walls, a ceiling with a 1.2 × 1.2 m skylight
    (faces deleted), a table (bevelled top, one leg mirrored in x and y: modifiers the artist
    applies with the panel's button), a shelf of three boxes (Array), an Area light under the
    ceiling, a Point lamp over the table, a Sky World seen through the skylight."""
    scene = _start("interior")
    scenes.sky_world(scene, elevation=0.6, strength=0.5)
    floor = _grid("Floor", 40, 50, 1.0, scale=(4.0, 5.0, 1.0))
    _diffuse(floor, image=_checker("FloorTiles"))
    walls = [
        _grid("WallE", 26, 50, 1.0, (2.0, 0, 1.3), (0, -math.pi / 2, 0), (2.6, 5.0, 1.0)),
        _grid("WallW", 26, 50, 1.0, (-2.0, 0, 1.3), (0, math.pi / 2, 0), (2.6, 5.0, 1.0)),
        _grid("WallN", 40, 26, 1.0, (0, 2.5, 1.3), (math.pi / 2, 0, 0), (4.0, 2.6, 1.0)),
        _grid("WallS", 40, 26, 1.0, (0, -2.5, 1.3), (-math.pi / 2, 0, 0), (4.0, 2.6, 1.0)),
    ]
    ceiling = _grid("Ceiling", 40, 50, 1.0, (0, 0, 2.6), (math.pi, 0, 0), (4.0, 5.0, 1.0))
    bm = bmesh.new()
    bm.from_mesh(ceiling.data)
    hole = [f for f in bm.faces if abs(f.calc_center_median().x * 4.0 - 0.8) < 0.6
            and abs(f.calc_center_median().y * 5.0 - 1.2) < 0.6]
    bmesh.ops.delete(bm, geom=hole, context="FACES")
    bm.to_mesh(ceiling.data)
    bm.free()
    for ob in walls + [ceiling]:
        _diffuse(ob, (0.75, 0.72, 0.65))
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(-0.3, -0.4, 0.75))
    top = _active()
    top.name = "TableTop"
    top.scale = (1.2, 0.8, 0.04)
    top.modifiers.new("Bevel", "BEVEL").width = 0.01
    _diffuse(top, (0.5, 0.3, 0.15))
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.25, -0.05, 0.365))
    leg = _active()
    leg.name = "TableLeg"
    leg.scale = (0.05, 0.05, 0.73)
    mirror = leg.modifiers.new("Mirror", "MIRROR")
    mirror.use_axis = (True, True, False)
    mirror.mirror_object = top
    _diffuse(leg, (0.5, 0.3, 0.15))
    bpy.ops.mesh.primitive_cube_add(size=0.4, location=(1.6, 1.4, 0.2))
    box = _active()
    box.name = "Boxes"
    box.modifiers.new("Array", "ARRAY").count = 3
    _diffuse(box, (0.3, 0.45, 0.6))
    _area("Panel", (-0.8, 0.8, 2.5), 0.8, 120.0)
    _point("Lamp", (-0.3, -0.4, 1.5), 0.08, 40.0)
    for ob in (top, leg, box):  # what the panel's Apply Modifiers button does
        bpy.ops.prt.apply_modifiers(object_name=ob.name)
    return scene, [floor.name, *[w.name for w in walls], ceiling.name]


def millimetre():
    """A product shot at millimetre scale: a 50 mm Suzanne on a 0.4 m sweep, an Area softbox
    and a Point fill a few decimetres away, powers scaled by the square of the size."""
    scene = _start("mm")
    floor = _grid("Sweep", 40, 40, 0.4)
    _diffuse(floor)
    bpy.ops.mesh.primitive_monkey_add(size=0.05, location=(0.0, 0.0, 0.022))
    monkey = _active()
    monkey.name = "Product"
    monkey.rotation_euler = (math.radians(-20.0), 0.0, math.radians(15.0))
    monkey.modifiers.new("Subsurf", "SUBSURF").levels = 1  # baked through (smooth-shaded)
    bpy.ops.object.shade_smooth()
    _diffuse(monkey, (0.7, 0.2, 0.2))
    # A 1 m scene's 300 W at 2 m → 0.4 m scene: × (0.12)² ≈ 4.3 W
    _area("Softbox", (0.08, -0.1, 0.2), 0.1, 4.0, rotation=(math.radians(30), math.radians(15), 0))
    _point("Fill", (-0.12, -0.08, 0.1), 0.01, 0.5)
    return scene, [floor.name, monkey.name]


def kilometre():
    """A 2 km terrain (hills from a few sines, 60 × 60 quads), a Sun low in the sky, a faint
    grey World."""
    scene = _start("km")
    scenes.zero_world(scene, (0.5, 0.6, 0.8), 0.3)
    terrain = _grid("Terrain", 60, 60, 2000.0)
    mesh = terrain.data
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    x, y = co[:, 0] / 1000.0, co[:, 1] / 1000.0
    co[:, 2] = 120.0 * np.sin(2.5 * x + 0.3) * np.cos(2.0 * y) + 60.0 * np.sin(5.0 * y + 1.0 * x)
    mesh.vertices.foreach_set("co", co.ravel())
    mesh.update()
    _diffuse(terrain, (0.35, 0.4, 0.25))
    _sun("Sun", (math.radians(65.0), 0.0, math.radians(30.0)), 3.0, 3.0)
    return scene, [terrain.name]


def lowpoly():
    """The texture target on a 4-vertex floor (the vertex target cannot hold its shadow) with
    a vertex-target sphere on it: mixed targets in one scene."""
    scene = _start("lowpoly")
    bpy.ops.mesh.primitive_plane_add(size=4.0)
    floor = _active()
    floor.name = "Floor"
    _diffuse(floor)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=(0.0, 0.0, 0.8))
    bpy.ops.object.shade_smooth()
    ball = _active()
    ball.name = "Ball"
    _diffuse(ball, (0.2, 0.5, 0.8))
    _point("Light", (0.3, 0.2, 2.5), 0.4, 800.0)
    floor.prt.target = "TEXTURE"  # Object Target; the scene's stays Color Attributes
    return scene, [floor.name, ball.name]


BUILDERS = {"interior": interior, "mm": millimetre, "km": kilometre, "lowpoly": lowpoly}


def rel_rms(got, ref) -> float:
    with np.errstate(invalid="ignore", divide="ignore"):  # a light that lights nothing here: NaN, left out
        return float(np.sqrt(np.mean((got - ref) ** 2)) / np.sqrt(np.mean(ref ** 2)))


def measure(name, out_dir, cycles_samples):
    scene, receivers = BUILDERS[name]()
    path = os.path.join(out_dir, f"{name}.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    t0 = time.perf_counter()
    result = bpy.ops.prt.bake(scope="VISIBLE")
    seconds = time.perf_counter() - t0
    if result != {"FINISHED"}:
        raise SystemExit(f"trial_scenes: the bake of {name!r} returned {result}")
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(out_dir, f"{name}_baked.blend"))
    objs = [scene.objects[n] for n in receivers]
    total = _compare(scene, objs, cycles_samples)
    parts = {}
    lights = [o for o in scene.objects if o.type == "LIGHT"]
    background = _background(scene)
    strength = background.inputs["Strength"].default_value if background is not None else 0.0
    sources = [o.name for o in lights] + (["World"] if strength > 0.0 else [])
    if len(sources) > 1:  # each light alone (the others hidden, the World's strength 0)
        for source in sources:
            for o in lights:
                o.hide_render = o.hide_viewport = o.name != source
            if background is not None:
                background.inputs["Strength"].default_value = strength if source == "World" else 0.0
            bpy.context.view_layer.update()
            parts[source] = _compare(scene, objs, cycles_samples)
    return {"scene": name, "seconds": seconds, "total": total, "parts": parts}


def _background(scene):
    if scene.world is None or scene.world.node_tree is None:
        return None
    return next((n for n in scene.world.node_tree.nodes if n.type == "BACKGROUND"), None)


#: Pixels per side of the images a texture-target object is compared through (its preview read
#: at their centres, whatever the bake's Texture Size).
COMPARE_SIZE = 128


def _texture_images(scene, ob, cycles_samples):
    """(preview, Cycles) (texels, 3) of a texture-target object through its bake's UV map: the
    preview's EMIT bake (irradiance × the material's colour) against Cycles' direct DIFFUSE bake
    with the colour pass on, over the texels both cover."""
    uv_map = layout.read_meta(ob.data)["uv_map"]
    was = scene.prt.preview
    bake = scene.render.bake
    bake.use_pass_direct, bake.use_pass_indirect, bake.use_pass_color = True, False, True
    scene.render.engine = "CYCLES"
    scene.prt.preview = False
    bpy.context.view_layer.update()
    ref, covered = scenes.cycles_image_bake(ob, "DIFFUSE", COMPARE_SIZE, cycles_samples, uv_map=uv_map)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    got, shown = scenes.cycles_image_bake(ob, "EMIT", COMPARE_SIZE, 1, uv_map=uv_map)
    scene.prt.preview = was
    bpy.context.view_layer.update()
    both = covered & shown
    return got[both], ref[both]


def _compare(scene, objs, cycles_samples):
    """{receiver: (vertices or texels, relative RMS)} and "all": the CPU preview's irradiance
    against Cycles' direct diffuse bake (colour pass off: irradiance / π of a white surface);
    texture-target objects through :func:`_texture_images`."""
    from prt_addon.blender import cpu_preview

    vertex = [ob for ob in objs if layout.read_meta(ob.data).get("target", "VERTEX") != "TEXTURE"]
    shaded = {ob.name: cpu_preview.cpu_irradiance(scene, ob) for ob in vertex}
    ref = scenes.cycles_diffuse_bake(scene, vertex, samples=cycles_samples)
    for ob in objs:
        if ob not in vertex:
            shaded[ob.name], ref[ob.name] = _texture_images(scene, ob, cycles_samples)
    out = {ob.name: (len(ref[ob.name]), rel_rms(shaded[ob.name], ref[ob.name])) for ob in objs}
    got = np.concatenate([shaded[ob.name] for ob in objs])
    want = np.concatenate([ref[ob.name] for ob in objs])
    out["all"] = (len(want), rel_rms(got, want))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "trial"))
    parser.add_argument("--scenes", nargs="+", default=["interior", "mm", "km", "lowpoly"], choices=sorted(BUILDERS))
    parser.add_argument("--cycles-samples", type=int, default=256)
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    import prt_addon

    prt_addon.register()
    results = [measure(name, args.out, args.cycles_samples) for name in args.scenes]
    print("\n| scene | receiver | vertices | bake (s) | all lights | " + "each light alone |")
    print("|---|---|---|---|---|---|")
    for r in results:
        for obj, (n, err) in r["total"].items():
            alone = ", ".join(f"{src} {100 * part[obj][1]:.0f} %" for src, part in r["parts"].items()
                              if np.isfinite(part[obj][1]))
            print(f"| {r['scene']} | {obj} | {n} | {r['seconds']:.1f} | {100 * err:.1f} % | {alone} |")

if __name__ == "__main__":
    main()
