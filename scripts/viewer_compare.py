"""The three.js viewer (viewer/) against a Cycles render of the Blender preview, from the same views.

    .venv/bin/python scripts/viewer_compare.py [--out docs/images] [--order 4] [--samples 64]

Builds the demo scene (``scenes.demo_scene``, a coarser floor), bakes it, exports it with
``export_gltf.export_glb``, renders the PRT preview with Cycles from each view and takes a
screenshot of the viewer in headless Chromium (``viewer/screenshot.mjs``, playwright-core) with the
same camera, field of view and light. It prints the relative RMS difference of the display-encoded
images (all pixels covered in both; and the smooth ones, away from silhouettes and shadow edges)
and writes ``viewer_vs_preview.png`` (the viewer left, Cycles right, one row per view) and
``viewer_figures.json`` into ``--out``. tests/test_viewer.py runs the same comparison.
"""

from __future__ import annotations

import argparse
import http.server
import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for _path in (HERE, ROOT):
    if _path not in sys.path:
        sys.path.insert(0, _path)

import numpy as np  # noqa: E402

VIEWER = os.path.join(ROOT, "viewer")
CHROMIUM = os.environ.get("PRT_CHROMIUM", "/usr/bin/chromium")
#: (camera, target, light) in Blender coordinates
VIEWS = [((6.0, -6.0, 4.5), (0.0, 0.0, 0.5), (1.2, -0.8, 3.2)),
         ((-5.0, -4.0, 3.0), (0.0, 0.3, 0.4), (-1.8, 1.2, 2.2))]
FOV = 40.0  # vertical, degrees
SIZE = (320, 180)  # scenes.render renders 16:9


class ViewerUnavailable(RuntimeError):
    """Chromium, node or the viewer's npm packages are missing, or Chromium cannot start."""


def why_unavailable() -> str | None:
    """Why the viewer cannot be driven here, or None."""
    if not os.path.exists(CHROMIUM):
        return f"{CHROMIUM} is not installed (bash scripts/setup_viewer.sh installs it)"
    if shutil.which("node") is None:
        return "node is not installed"
    if not os.path.isdir(os.path.join(VIEWER, "node_modules", "playwright-core")):
        return "viewer/node_modules is missing (bash scripts/setup_viewer.sh runs npm ci)"
    return None


class _Handler(http.server.SimpleHTTPRequestHandler):
    """The repository at /, and the compared .glb files at /model{i}.glb."""

    models: dict = {}

    def translate_path(self, path):
        path = path.split("?", 1)[0]
        return self.models.get(path) or os.path.join(ROOT, path.lstrip("/"))

    def log_message(self, *args):
        pass


def _csv(v) -> str:
    return ",".join(f"{x:.6g}" for x in v)


def shot(model, camera, target, light, out, drag=None, size=SIZE, extra="", pixel_ratio=2) -> dict:
    """One screenshot: the viewer showing ``model`` from ``camera`` (looking at ``target``) with its
    first light at ``light`` (Blender coordinates), written to ``out``; ``drag`` (dx, dy) pixels the
    light is dragged by first; ``extra`` more URL parameters; rendered at ``pixel_ratio`` × ``size``
    (2: 2×2 supersampling, the viewer's antialiasing)."""
    return {"model": os.path.abspath(model), "camera": camera, "target": target, "light": light, "out": out,
            "drag": drag, "size": size, "extra": f"&pixelRatio={pixel_ratio}{extra}"}


def screenshots(shots) -> list:
    """Take ``shots`` (:func:`shot`) in one Chromium session; returns the viewer's JSON report per
    shot. ViewerUnavailable where Chromium cannot start."""
    why = why_unavailable()
    if why:
        raise ViewerUnavailable(why)
    paths = sorted({s["model"] for s in shots})
    models = {f"/model{i}.glb": path for i, path in enumerate(paths)}
    route = {path: name for name, path in models.items()}
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), type("Handler", (_Handler,), {"models": models}))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        args = []
        for s in shots:
            url = (f"http://127.0.0.1:{server.server_port}/viewer/?model={route[s['model']]}"
                   f"&width={s['size'][0]}&height={s['size'][1]}&camera={_csv(s['camera'])}"
                   f"&target={_csv(s['target'])}&fov={FOV}&light={_csv(s['light'])}"
                   f"&background=transparent&marker=0&ui=0{s['extra']}")
            args += [url + (f"#drag={s['drag'][0]},{s['drag'][1]}" if s["drag"] else ""), s["out"]]
        done = subprocess.run(["node", os.path.join(VIEWER, "screenshot.mjs"), *args], capture_output=True,
                              text=True, cwd=VIEWER, timeout=600)
    finally:
        server.shutdown()
        server.server_close()
    if done.returncode == 3:  # screenshot.mjs: Chromium cannot start, said in one line
        raise ViewerUnavailable(done.stderr.strip().splitlines()[-1].removeprefix("screenshot.mjs: "))
    if done.returncode != 0:
        raise RuntimeError(f"viewer/screenshot.mjs failed: {done.stdout}{done.stderr}")
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


def place_camera(scene, camera, target, fov=FOV) -> None:
    """The scene camera at ``camera`` looking at ``target`` (up +Z), vertical field of view ``fov``."""
    from mathutils import Vector

    cam = scene.camera
    cam.location = camera
    cam.rotation_euler = (Vector(target) - Vector(camera)).to_track_quat("-Z", "Y").to_euler()
    cam.data.sensor_fit = "VERTICAL"
    cam.data.angle_y = math.radians(fov)


def read_png(path) -> np.ndarray:
    """(H, W, 4) float32 in [0, 1], top row first, the stored (display-encoded) values."""
    import bpy

    image = bpy.data.images.load(str(path))
    w, h = image.size
    px = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(px)
    bpy.data.images.remove(image)
    return px.reshape(h, w, 4)[::-1]


def _neighbours(image):
    return [np.roll(np.roll(image, dy, 0), dx, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]


def relative_rms(ours, theirs) -> dict:
    """Relative RMS of RGB over the pixels covered (alpha 1) in both images, and over the smooth
    ones (3×3 neighbourhood covered in both and spanning < 0.05 in the reference's luminance)."""
    covered = (ours[..., 3] > 0.999) & (theirs[..., 3] > 0.999)
    around = np.logical_and.reduce(_neighbours(covered))
    near = _neighbours(theirs[..., :3].mean(axis=2))
    smooth = around & (np.maximum.reduce(near) - np.minimum.reduce(near) < 0.05)

    def rms(mask):
        a, b = ours[..., :3][mask], theirs[..., :3][mask]
        return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))

    return {"covered": rms(covered), "covered_share": float(covered.mean()),
            "smooth": rms(smooth), "smooth_share": float(smooth.mean())}


def texture_floor(floor, size=256) -> None:
    """Give ``floor`` (a grid in the xy plane) planar UVs and a Base Color image of smooth colour
    waves (sRGB bytes, low frequency: mipmapping and texel filtering barely differ on it)."""
    import bpy

    mesh = floor.data
    co = np.array([v.co for v in mesh.vertices])
    lo, hi = co.min(axis=0), co.max(axis=0)
    uv = (co[:, :2] - lo[:2]) / (hi[:2] - lo[:2])
    idx = np.array([loop.vertex_index for loop in mesh.loops])
    layer = mesh.uv_layers.new(name="UVMap")
    layer.data.foreach_set("uv", uv[idx].astype(np.float32).ravel())
    t = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(t, t)
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., 0] = 0.55 + 0.35 * np.sin(2 * np.pi * u)
    rgba[..., 1] = 0.55 + 0.35 * np.cos(2 * np.pi * v)
    rgba[..., 2] = 0.5
    image = bpy.data.images.new("waves", size, size)
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    tree = floor.material_slots[0].material.node_tree
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.image = image
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])


def demo_baked(order=4, samples=64, shells=3, transfer="SHADOWED", bounces=0, textured=False, floor_texture=0):
    """The demo scene (floor of 24 cuts; ``textured``: its Base Color an image) baked; returns
    (scene, spec). ``floor_texture``: the floor a 4-vertex plane baked to an image of that size
    (the Image Textures target, as in `make demo`). Replaces the open file."""
    import bpy
    import scenes

    from prt_addon.blender import bake

    spec = scenes.demo_scene(floor_cuts=1 if floor_texture else 24)
    if textured:
        texture_floor(bpy.data.objects["Floor"])
    if floor_texture:
        bpy.data.objects["Floor"].prt.target = "TEXTURE"
    scene = bpy.context.scene
    obs = [bpy.data.objects[n] for n in spec.receivers + spec.occluders]
    bake.bake_objects(scene, obs, settings={"order": order, "samples": samples, "transfer": transfer,
                                            "shells": shells, "bounces": bounces,
                                            "texture_size": floor_texture or 64})
    return scene, spec


def make_spot(scene, spec, location=VIEWS[0][2], aim=(-0.3, 0.2, 0.0), size=70.0, blend=0.25) -> None:
    """Turn the demo's light into a Spot at ``location`` aimed at ``aim`` (spot size ``size``
    degrees, ``blend``), its radius and power kept: the cone's edge crosses the floor and the
    objects. The preview is switched off; :func:`render_views` switches it on again."""
    import bpy
    from mathutils import Vector

    scene.prt.preview = False
    light = bpy.data.objects[spec.light]
    light.data.type = "SPOT"
    data = light.data
    data.spot_size, data.spot_blend = math.radians(size), blend
    light.location = location
    light.rotation_euler = (Vector(aim) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    bpy.context.view_layer.update()


def add_area(scene, name="Panel", location=(-2.2, -1.6, 1.6), aim=(-0.6, 0.2, 0.4), size=(1.2, 0.6),
             power=300.0):
    """A Rectangle Area light at ``location`` facing ``aim``. The preview is switched off;
    :func:`render_views` switches it on again."""
    import bpy
    from mathutils import Vector

    scene.prt.preview = False
    data = bpy.data.lights.new(name, "AREA")
    data.shape, (data.size, data.size_y), data.energy, data.color = "RECTANGLE", size, power, (1.0, 0.8, 0.6)
    ob = bpy.data.objects.new(name, data)
    ob.location = location
    ob.rotation_euler = (Vector(aim) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(ob)
    bpy.context.view_layer.update()


def render_views(scene, spec, model: str, folder: str, views=VIEWS, tag="") -> list:
    """Export ``scene`` to ``model`` and render the PRT preview with Cycles per view into ``folder``;
    returns per view {"cycles", "viewer", "shot"} (the viewer's :func:`shot`, not yet taken)."""
    import bpy
    import scenes

    from prt_addon.blender import export_gltf

    export_gltf.export_glb(scene, model)
    scene.prt.preview = True
    scene.render.film_transparent = True
    scene.render.dither_intensity = 0.0  # Blender dithers 8-bit output by ±1 level by default
    light = bpy.data.objects[spec.light]
    out = []
    for i, (camera, target, at) in enumerate(views):
        place_camera(scene, camera, target)
        light.location = at
        path = os.path.join(folder, f"cycles{tag}_{i}.png")
        scenes.render(scene, "CYCLES", path, SIZE[0], cycles_samples=16)
        viewer = os.path.join(folder, f"viewer{tag}_{i}.png")
        out.append({"cycles": path, "viewer": viewer, "shot": shot(model, camera, target, at, viewer)})
    return out


def compare(entries, extra_shots=()) -> list:
    """Screenshot the viewer for ``entries`` (:func:`render_views`, any number of calls) and
    ``extra_shots`` in one Chromium session; adds "info" and the relative RMS figures to each
    entry and returns the reports of ``extra_shots``."""
    reports = screenshots([e["shot"] for e in entries] + list(extra_shots))
    for entry, report in zip(entries, reports):
        entry["info"] = report.get("info")
        entry.update(relative_rms(read_png(entry["viewer"]), read_png(entry["cycles"])))
    return reports[len(entries):]


def drag_shot(entry: dict, folder: str, drag=(-80, 30)) -> dict:
    """A :func:`shot` of ``entry``'s view with its light dragged by ``drag`` pixels first."""
    s = entry["shot"]
    return shot(s["model"], s["camera"], s["target"], s["light"], os.path.join(folder, "viewer_dragged.png"), drag=drag)


def drag_check(entry: dict, dragged: dict, folder: str) -> dict:
    """After :func:`compare` with a :func:`drag_shot` of ``entry`` (its report ``dragged``): the
    same view with ``light=`` where the drag left the light. Returns the light before and after, and
    the relative RMS of the dragged frame against that one and against ``entry``'s undragged one."""
    s = entry["shot"]
    placed = os.path.join(folder, "viewer_placed.png")
    screenshots([shot(s["model"], s["camera"], s["target"], dragged["light"], placed)])
    image = read_png(dragged["out"])
    return {"before": dragged["before"], "after": dragged["light"],
            "against_placed": relative_rms(image, read_png(placed))["covered"],
            "against_still": relative_rms(image, read_png(entry["viewer"]))["covered"]}


def _side_by_side(entries, path) -> None:
    """The viewer (left) next to Cycles (right), one row per view, on a dark grey background."""
    import bpy

    rows = []
    for e in entries:
        pair = [read_png(e["viewer"]), read_png(e["cycles"])]
        rows.append(np.concatenate([p[..., :3] * p[..., 3:] + 0.12 * (1 - p[..., 3:]) for p in pair], axis=1))
    img = np.concatenate(rows, axis=0)
    h, w = img.shape[:2]
    image = bpy.data.images.new("viewer_vs_preview", w, h, alpha=True)
    rgba = np.concatenate([img, np.ones((h, w, 1))], axis=2)[::-1].astype(np.float32)
    image.pixels.foreach_set(rgba.ravel())
    image.filepath_raw = path
    image.file_format = "PNG"
    image.save()
    bpy.data.images.remove(image)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="The viewer against a Cycles render of the preview.")
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "images"))
    p.add_argument("--order", type=int, default=4)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--bench", type=int, default=20, help="frames timed per size (0: none)")
    args = p.parse_args(argv)
    import tempfile

    import prt_addon

    prt_addon.register()
    t0 = time.perf_counter()
    scene, spec = demo_baked(args.order, args.samples)
    with tempfile.TemporaryDirectory() as tmp:
        model = os.path.join(tmp, "demo.glb")
        try:
            entries = render_views(scene, spec, model, tmp)
            bench = [shot(model, *VIEWS[0], os.path.join(tmp, f"bench_{w}.png"), size=(w, h), extra=f"&bench={args.bench}",
                          pixel_ratio=1)
                     for w, h in ((SIZE, (960, 540)) if args.bench else ())]
            timed = compare(entries, bench)
        except ViewerUnavailable as exc:
            print(f"viewer_compare: {exc}", file=sys.stderr)
            return 1
        os.makedirs(args.out, exist_ok=True)
        _side_by_side(entries, os.path.join(args.out, "viewer_vs_preview.png"))
        frame_ms = {f"{b['size'][0]}x{b['size'][1]}": r["info"]["frameMs"] for b, r in zip(bench, timed)}
    figures = {"order": args.order, "samples": args.samples, "size": SIZE, "fov": FOV, "views": VIEWS,
               "relative_rms": [{k: e[k] for k in ("covered", "covered_share", "smooth", "smooth_share")}
                                for e in entries], "frame_ms": frame_ms, "seconds": time.perf_counter() - t0}
    with open(os.path.join(args.out, "viewer_figures.json"), "w", encoding="utf-8") as fh:
        json.dump(figures, fh, indent=2)
    for i, e in enumerate(entries):
        print(f"view {i}: relative RMS {100 * e['covered']:.2f} % over covered pixels, "
              f"{100 * e['smooth']:.2f} % over smooth ones")
    for size, ms in frame_ms.items():
        print(f"viewer frame at {size} pixels: {ms:.0f} ms (this Chromium renders WebGL in software)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
