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
    """The repository at /, the compared .glb at /model.glb."""

    model = ""

    def translate_path(self, path):
        path = path.split("?", 1)[0]
        return self.model if path == "/model.glb" else os.path.join(ROOT, path.lstrip("/"))

    def log_message(self, *args):
        pass


def _csv(v) -> str:
    return ",".join(f"{x:.6g}" for x in v)


def viewer_url(port: int, camera, target, light, size=SIZE, fov=FOV) -> str:
    return (f"http://127.0.0.1:{port}/viewer/?model=/model.glb&width={size[0]}&height={size[1]}"
            f"&camera={_csv(camera)}&target={_csv(target)}&fov={fov}&light={_csv(light)}"
            f"&background=transparent&marker=0")


def screenshots(model: str, shots) -> list:
    """Screenshots of the viewer showing ``model``: ``shots`` is [(camera, target, light, out.png)
    or (…, out.png, (dx, dy)): the light dragged by (dx, dy) pixels first]; returns the viewer's
    JSON report per shot. ViewerUnavailable where Chromium cannot start."""
    why = why_unavailable()
    if why:
        raise ViewerUnavailable(why)
    handler = type("Handler", (_Handler,), {"model": os.path.abspath(model)})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        args = []
        for cam, target, light, out, *drag in shots:
            url = viewer_url(server.server_port, cam, target, light)
            args += [url + (f"#drag={drag[0][0]},{drag[0][1]}" if drag else ""), out]
        done = subprocess.run(["node", os.path.join(VIEWER, "screenshot.mjs"), *args], capture_output=True,
                              text=True, cwd=VIEWER, timeout=600)
    finally:
        server.shutdown()
        server.server_close()
    if done.returncode != 0 and "browserType.launch" in done.stderr:
        raise ViewerUnavailable(f"Chromium cannot start ({done.stderr.strip().splitlines()[0]})")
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


def demo_baked(order=4, samples=64, shells=3):
    """The demo scene (floor of 24 cuts) baked; returns (scene, spec). Replaces the open file."""
    import bpy
    import scenes

    from prt_addon.blender import bake

    spec = scenes.demo_scene(floor_cuts=24)
    scene = bpy.context.scene
    obs = [bpy.data.objects[n] for n in spec.receivers + spec.occluders]
    bake.bake_objects(scene, obs, settings={"order": order, "samples": samples, "transfer": "SHADOWED",
                                            "shells": shells})
    return scene, spec


def compare(scene, spec, model: str, folder: str, views=VIEWS, drag=None):
    """Export ``scene`` to ``model``, render the preview with Cycles and screenshot the viewer per
    view into ``folder``; returns per view {"cycles", "viewer", "info", relative_rms…}. With
    ``drag`` (dx, dy) pixels, also the report of the first view with its light dragged by it
    (``viewer_dragged.png``): returns (entries, that report)."""
    import bpy
    import scenes

    from prt_addon.blender import export_gltf

    export_gltf.export_glb(scene, model)
    scene.prt.preview = True
    scene.render.film_transparent = True
    light = bpy.data.objects[spec.light]
    out = []
    for i, (camera, target, at) in enumerate(views):
        place_camera(scene, camera, target)
        light.location = at
        path = os.path.join(folder, f"cycles_{i}.png")
        scenes.render(scene, "CYCLES", path, SIZE[0], cycles_samples=16)
        out.append({"cycles": path, "viewer": os.path.join(folder, f"viewer_{i}.png")})
    shots = [(c, t, a, o["viewer"]) for (c, t, a), o in zip(views, out)]
    if drag is not None:
        shots.append((*views[0], os.path.join(folder, "viewer_dragged.png"), drag))
    reports = screenshots(model, shots)
    for entry, report in zip(out, reports):
        entry["info"] = report.get("info")
        entry.update(relative_rms(read_png(entry["viewer"]), read_png(entry["cycles"])))
    return out if drag is None else (out, reports[-1])


def drag_check(model: str, folder: str, dragged: dict, view=VIEWS[0]) -> dict:
    """After :func:`compare` with ``drag``: show ``view`` with ``light=`` where the drag left the
    light; returns the light before and after, and the relative RMS of the dragged frame against
    that one and against the undragged frame of ``view``."""
    camera, target, _light = view
    placed = os.path.join(folder, "viewer_placed.png")
    screenshots(model, [(camera, target, dragged["light"], placed)])
    image = read_png(dragged["out"])
    return {"before": dragged["before"], "after": dragged["light"],
            "against_placed": relative_rms(image, read_png(placed))["covered"],
            "against_still": relative_rms(image, read_png(os.path.join(folder, "viewer_0.png")))["covered"]}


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
    args = p.parse_args(argv)
    import tempfile

    import prt_addon

    prt_addon.register()
    t0 = time.perf_counter()
    scene, spec = demo_baked(args.order, args.samples)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            entries = compare(scene, spec, os.path.join(tmp, "demo.glb"), tmp)
        except ViewerUnavailable as exc:
            print(f"viewer_compare: {exc}", file=sys.stderr)
            return 1
        os.makedirs(args.out, exist_ok=True)
        _side_by_side(entries, os.path.join(args.out, "viewer_vs_preview.png"))
    figures = {"order": args.order, "samples": args.samples, "size": SIZE, "fov": FOV, "views": VIEWS,
               "relative_rms": [{k: e[k] for k in ("covered", "covered_share", "smooth", "smooth_share")}
                                for e in entries], "seconds": time.perf_counter() - t0}
    with open(os.path.join(args.out, "viewer_figures.json"), "w", encoding="utf-8") as fh:
        json.dump(figures, fh, indent=2)
    for i, e in enumerate(entries):
        print(f"view {i}: relative RMS {100 * e['covered']:.2f} % over covered pixels, "
              f"{100 * e['smooth']:.2f} % over smooth ones")
    return 0


if __name__ == "__main__":
    sys.exit(main())
