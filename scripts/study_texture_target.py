"""The Image Textures target (issue 13) on EEVEE and Cycles: which orders each renderer can shade,
how close EEVEE's render is to the stored texels, and the frame time against the vertex target.

EEVEE's sampler limit, measured separately here: a material may bind 32 samplers and EEVEE takes
2 ("uses too many samplers (34/32)" with 32 distinct images; 24 render). The PRT group reads
every tile from one image, so it binds one sampler whatever the order.

The scene is the agreement test's (``tests/test_texture_target.py``): a 4-vertex 4 m plane under a
unit cube, a Point light above. Per order the plane is baked to a ``--size``² texture, the PRT
preview is rendered by EEVEE from an orthographic camera that maps pixel centres onto texel
centres (OpenEXR, 32 bit), and compared with the numpy shading of the stored texels; a shader that
fails to compile renders EEVEE's error colour (magenta) and is reported as such. Cycles is checked
with an EMIT bake of the same preview (its SVM stack is the limit there). Frame times are
software GL here (EGL on the CPU), so only their ratios mean anything.

    python scripts/study_texture_target.py --orders 4 8 12 14 16 --size 64 --json /tmp/texture.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
for _p in (HERE, os.path.dirname(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import prt_addon  # noqa: E402
from prt_addon.blender import bake as prt_bake  # noqa: E402
from prt_addon.blender import compat, cpu_preview, texture  # noqa: E402
from prt_addon.core import shading  # noqa: E402
from scenes import cycles_image_bake as bake_image  # noqa: E402
from tests.test_texture_target import PLANE_SIZE, plane_and_cube, texel_centres  # noqa: E402
from tests.test_preview import point  # noqa: E402


def eevee_render(scene, res, path) -> tuple[np.ndarray, float]:
    scene.render.engine = compat.eevee_engine()
    scene.render.resolution_x = scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    scene.render.filter_size = 0.0
    scene.eevee.taa_render_samples = 1
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = path
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - t0
    img = bpy.data.images.load(path)
    px = np.array(img.pixels[:], dtype=np.float32).reshape(res * res, 4)[:, :3].astype(np.float64)
    bpy.data.images.remove(img)
    return px, seconds


def set_interpolation(ob, mode):
    for slot in ob.material_slots:
        for node in slot.material.node_tree.nodes:
            if node.bl_idname == "ShaderNodeGroup" and node.node_tree is not None:
                for inner in node.node_tree.nodes:
                    if inner.bl_idname == "ShaderNodeTexImage":
                        inner.interpolation = mode


def run(orders, size, samples) -> list[dict]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    prt_addon.register()
    scene = bpy.context.scene
    plane = plane_and_cube(scene, cube_height=0.75)
    bpy.data.objects["Cube"].visible_camera = False  # the camera above sees the floor alone
    point(bpy, (0.6, 0.4, 2.5), radius=0.3, power=500.0)
    bpy.ops.object.camera_add(location=(0.0, 0.0, 5.0), rotation=(0.0, 0.0, 0.0))
    cam = bpy.context.active_object
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = PLANE_SIZE  # the plane fills the frame: pixel (i, j) ↔ texel (i, j)
    scene.camera = cam
    out = []
    tmp = tempfile.mkdtemp()
    print("renders in", tmp)
    for order in orders:
        row = {"order": order}
        for target in ("TEXTURE", "VERTEX"):
            scene.prt.preview = False
            prt_bake.bake_objects(scene, [plane], settings={
                "order": order, "samples": samples, "transfer": "SHADOWED", "shells": 1, "target": target,
                "texture_size": size, "uv_map": ""})
            scene.prt.preview = True
            bpy.context.view_layer.update()
            path = os.path.join(tmp, f"{target}_{order}.exr")
            eevee_render(scene, size, path)  # the first render of a shader compiles it
            px, seconds = eevee_render(scene, size, path)
            row[f"{target.lower()}_eevee_s"] = seconds
            if target != "TEXTURE":
                continue
            linear = px
            # EEVEE's samples of this frame land half a pixel off the pixel centres (a texel
            # checkerboard renders 0.511 / 0.489 with Linear here), so linear filtering mixes each
            # texel with its neighbours (the 64-sample texels are noisy): the exactness of the
            # tiles is checked with Closest, the shipped Linear is reported beside it.
            set_interpolation(plane, "Closest")
            px, _seconds = eevee_render(scene, size, path)
            set_interpolation(plane, "Linear")
            values, _ = texture.read_transfer(plane.data)
            lights = cpu_preview.lights_at({}, scene, order)
            spheres, distant, window, _m = cpu_preview._inputs(scene, plane, lights, None)
            ref = shading.shade(values, 0.8, positions=texel_centres(size), spheres=spheres, distant=distant,
                                window=window)
            np.save(os.path.join(tmp, f"eevee_{order}.npy"), px)
            magenta = bool(np.mean((px[:, 0] > 0.9) & (px[:, 1] < 0.1) & (px[:, 2] > 0.9)) > 0.5)
            row["eevee_compiles"] = not magenta
            row["eevee_vs_texels_rel_rms"] = float(np.sqrt(np.mean((px - ref) ** 2)) / np.sqrt(np.mean(ref ** 2)))
            row["eevee_linear_vs_texels_rel_rms"] = float(np.sqrt(np.mean((linear - ref) ** 2)) / np.sqrt(np.mean(ref ** 2)))
            scene.render.engine = "CYCLES"
            scene.cycles.device = "CPU"
            emit, _covered = bake_image(plane, "EMIT", size)
            row["cycles_compiles"] = bool(np.abs(emit).max() > 0.0)  # an SVM stack overflow bakes black
            row["cycles_vs_texels_rel_rms"] = float(np.sqrt(np.mean((emit - ref) ** 2)) / np.sqrt(np.mean(ref ** 2)))
        print(json.dumps(row), flush=True)
        out.append(row)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--orders", type=int, nargs="+", default=[4, 8, 12, 16])
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--json", metavar="OUT.json")
    args = p.parse_args(argv)
    rows = run(args.orders, args.size, args.samples)
    print("| order | EEVEE compiles | EEVEE vs texels (Closest) | (Linear) | Cycles compiles | Cycles EMIT vs texels "
          "| EEVEE s (texture) | EEVEE s (vertex) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['order']} | {r['eevee_compiles']} | {100 * r['eevee_vs_texels_rel_rms']:.2f} % | "
              f"{100 * r['eevee_linear_vs_texels_rel_rms']:.1f} % | {r['cycles_compiles']} | "
              f"{100 * r['cycles_vs_texels_rel_rms']:.2f} % | {r['texture_eevee_s']:.2f} | {r['vertex_eevee_s']:.2f} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
