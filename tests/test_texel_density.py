"""Image sizes from a texel density (issue 13, items 2 and 5): ``scene.prt.texel_density`` sizes
each object's tiles from its world-space area through its UV map's coverage, never above
``scene.prt.texture_size``; ``object.prt.texture_size`` overrides; the panel, the memory cap, the
bake and the CLI use the same size (``texture.object_texture_size``).

Planes come from ``primitive_plane_add``: one quad whose UV map is the whole 0–1 square.
"""

import bpy
import numpy as np
import pytest

from prt_addon.blender import bake as prt_bake
from prt_addon.blender import layout, texture
from prt_addon.blender.scene_data import PRTBakeError
from prt_addon.blender.settings import TEXTURE_MEMORY_CAP
from test_batch import blend_dir, run  # noqa: F401  (blend_dir is a fixture)
from test_ui import _draw


def plane(name, size, location=(0.0, 0.0, 0.0)):
    bpy.ops.mesh.primitive_plane_add(size=size, location=location)
    ob = bpy.context.active_object
    ob.name = name
    return ob


def config(density=64.0, texture_size=8192, order=4, transfer="SHADOWED", **more):
    return dict({"order": order, "samples": 8, "transfer": transfer, "shells": 1, "target": "TEXTURE",
                 "texture_size": texture_size, "uv_map": "", "texel_density": density}, **more)


def test_a_two_metre_plane_at_64_texels_per_metre_gets_128(addon):
    ob = plane("Floor", 2.0)
    assert texture.object_texture_size(ob, "UVMap", config(64.0)) == 128  # 64 · sqrt(4 m² / 1)
    ob.scale = (2.0, 1.0, 1.0)  # world space: 8 m² → 64 · sqrt(8) = 181.02 → 184
    bpy.context.view_layer.update()
    assert texture.object_texture_size(ob, "UVMap", config(64.0), bpy.context.evaluated_depsgraph_get()) == 184
    # half the UV square covered: the same 8 m² on 0.5 → 64 · 4 = 256
    for loop in ob.data.uv_layers["UVMap"].uv:
        loop.vector = (loop.vector[0] * 0.5, loop.vector[1])
    assert texture.object_texture_size(ob, "UVMap", config(64.0)) == 256


def test_off_cap_and_override(addon):
    ob = plane("Floor", 2.0)
    assert texture.object_texture_size(ob, "UVMap", config(0.0, texture_size=1000)) == 1000  # off: as asked
    assert texture.object_texture_size(ob, "UVMap", config(1000.0, texture_size=512)) == 512  # never above
    assert texture.object_texture_size(ob, "UVMap", config(1.0)) == 64  # at least 64
    assert texture.object_texture_size(ob, None, config(64.0, texture_size=300)) == 300  # no map yet: the most
    ob.prt.texture_size = 96  # the object's own size wins over the density and the scene's size
    assert texture.object_texture_size(ob, "UVMap", config(64.0, texture_size=64)) == 96
    ob.prt.texture_size = 32
    with pytest.raises(PRTBakeError, match=r"^Object 'Floor': its Texture Size \(object.prt.texture_size\) "
                                           r"must be 0 \(the scene's\) or between 64 and 8192 pixels, not 32\.$"):
        texture.object_texture_size(ob, "UVMap", config(64.0))


def test_memory_figures_and_the_cap_use_the_per_object_size(addon):
    small, big = plane("Small", 2.0), plane("Big", 8.0, (10.0, 0.0, 0.0))
    figures = texture.memory_figures(config(16.0, order=16), [small, big])
    # 16 · sqrt(4) = 32 → 64 (the floor); 16 · sqrt(64) = 128
    assert figures == [("Small", 64, texture.bake_bytes(64, 16)), ("Big", 128, texture.bake_bytes(128, 16))]
    # order 16 at 8192² is over the cap for one object; at these sizes it is far under it
    assert texture.bake_bytes(8192, 16) > TEXTURE_MEMORY_CAP
    depsgraph = bpy.context.evaluated_depsgraph_get()
    plans = texture.plan(bpy.context.scene, config(16.0, order=16), [small, big], depsgraph)
    assert [(p.obj.name, p.uv_map, p.make, p.size) for p in plans] == [("Small", "UVMap", False, 64),
                                                                      ("Big", "UVMap", False, 128)]
    with pytest.raises(PRTBakeError, match=r"'Small' \(8192²\), 'Big' \(8192²\) at order 16 would need .*"
                                           r"Texel Density \(scene.prt.texel_density\)"):
        texture.plan(bpy.context.scene, config(0.0, order=16), [small, big], depsgraph)
    big.prt.texture_size = 8192  # an override is counted as it is
    with pytest.raises(PRTBakeError, match=r"'Small' \(64²\), 'Big' \(8192²\) at order 16"):
        texture.plan(bpy.context.scene, config(16.0, order=16), [small, big], depsgraph)
    assert len(bpy.data.images) == 0 and all(not layout.has_transfer(o.data) for o in (small, big))


def test_the_panel_shows_each_selected_objects_size_and_memory(addon):
    scene = addon
    small, big = plane("Small", 2.0), plane("Big", 8.0, (10.0, 0.0, 0.0))
    scene.prt.target, scene.prt.texel_density, scene.prt.order, scene.prt.texture_size = "TEXTURE", 16.0, 4, 2048
    for ob in (small, big):
        ob.select_set(True)
    labels = _draw().labels()
    # the scene's default Shadowed transfer with 3 shells stores 3 coefficient sets a texel
    mb_small, mb_big = (texture.bake_bytes(s, 4, 3) / 2**20 for s in (64, 128))
    assert f"Small: 64² px, up to {mb_small:.0f} MB" in labels
    assert f"Big: 128² px, up to {mb_big:.0f} MB" in labels
    assert f"Selected: up to {mb_small + mb_big:.0f} MB of the 4 GB cap" in labels
    scene.prt.texel_density = 0.0  # off: every object at the scene's size
    assert f"Big: 2048² px, up to {texture.bake_bytes(2048, 4, 3) / 2**20:.0f} MB" in _draw().labels()


def test_a_bake_at_a_density_gives_each_object_its_own_image_size(addon):
    scene = addon
    small, big = plane("Small", 2.0), plane("Big", 4.0, (0.0, 0.0, -1.0))
    made = plane("Made", 2.0, (5.0, 0.0, 0.0))
    made.data.uv_layers.remove(made.data.uv_layers["UVMap"])  # PRT makes prt_uv, then sizes it
    report = prt_bake.bake_objects(scene, [small, big, made], settings=config(40.0, texture_size=512, order=2))
    assert {o.name for o in report.objects} == {"Small", "Big", "Made"}
    sizes = {}
    for ob in (small, big, made):
        meta = layout.read_meta(ob.data)
        sizes[ob.name] = meta["texture_size"]
        assert tuple(texture.image_of(ob.data).size) == texture.image_shape(meta["texture_size"], meta["tiles"])
    # 40 · sqrt(4) = 80; 40 · sqrt(16) = 160; the made map covers less of the square, so more
    assert sizes["Small"] == 80 and sizes["Big"] == 160
    uv = np.array([loop.uv[:] for loop in made.data.uv_layers["prt_uv"].data])
    cover = 0.5 * abs(np.dot(uv[:, 0], np.roll(uv[:, 1], -1)) - np.dot(uv[:, 1], np.roll(uv[:, 0], -1)))  # shoelace
    want = int(np.ceil(40.0 * np.sqrt(4.0 / cover) / 4 - 1e-9)) * 4
    assert sizes["Made"] == want and 80 < want <= 512


@pytest.mark.slow
def test_cli_texel_density_sizes_the_floor_from_its_area(blend_dir, tmp_path):  # noqa: F811
    source = blend_dir / "shadow.blend"
    done = run(source, "-o", tmp_path, "--order", "2", "--samples", "8", "--shells", "1", "--target", "TEXTURE",
               "--texture-size", "512", "--texel-density", "12", "--objects", "Floor", "--jobs", "1")
    assert done.returncode == 0, done.stderr
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "shadow.blend"))
    floor = bpy.data.objects["Floor"]
    mesh = floor.data
    m = np.array(floor.matrix_world)
    co = np.array([v.co[:] for v in mesh.vertices]) @ m[:3, :3].T
    uv_layer = mesh.uv_layers[layout.read_meta(mesh)["uv_map"]]
    world = cover = 0.0
    for poly in mesh.polygons:  # fan areas of each (planar) face, in space and in UV
        p = co[list(poly.vertices)]
        q = np.array([uv_layer.data[i].uv[:] for i in poly.loop_indices])
        for k in range(1, len(p) - 1):
            world += 0.5 * np.linalg.norm(np.cross(p[k] - p[0], p[k + 1] - p[0]))
            d1, d2 = q[k] - q[0], q[k + 1] - q[0]
            cover += 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
    want = max(64, int(np.ceil(12.0 * np.sqrt(world / cover) / 4 - 1e-9)) * 4)
    assert layout.read_meta(mesh)["texture_size"] == want and want < 512
    done = run(source, "-o", tmp_path / "bad", "--target", "TEXTURE", "--texel-density", "-1")
    assert done.returncode != 0 and "texel density must be between 0 (off) and" in done.stderr


def test_the_cli_plans_its_jobs_with_each_objects_size(addon):
    import bake as cli  # scripts/bake.py
    import prt_addon

    floor = plane("Floor", 4.0)
    settings = {"target": "TEXTURE", "texture_size": 1024, "uv_map": "", "texel_density": 32.0}
    assert cli.receiver_count(prt_addon, floor, settings) == 128 ** 2  # 32 · sqrt(16 m² / 1)
    floor.prt.texture_size = 80
    assert cli.receiver_count(prt_addon, floor, settings) == 80 ** 2
