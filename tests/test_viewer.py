"""The three.js viewer (viewer/, issue 15) against Cycles: a screenshot in headless Chromium of the
exported demo scene equals a Cycles render of the Blender preview, from two cameras and lights.

Chromium is Debian's (/usr/bin/chromium), driven by the pinned playwright-core in viewer/
(``scripts/setup_viewer.sh`` installs both). Where either is missing or Chromium cannot start,
the test is skipped with one line saying why.
"""

import http.server
import json
import math
import os
import shutil
import subprocess
import threading

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VIEWER = os.path.join(ROOT, "viewer")
CHROMIUM = os.environ.get("PRT_CHROMIUM", "/usr/bin/chromium")

#: (camera, target, light) in Blender coordinates; vertical field of view 40°
VIEWS = [((6.0, -6.0, 4.5), (0.0, 0.0, 0.5), (1.2, -0.8, 3.2)),
         ((-5.0, -4.0, 3.0), (0.0, 0.3, 0.4), (-1.8, 1.2, 2.2))]
FOV = 40.0
SIZE = (320, 180)  # scenes.render renders 16:9


def _why_not():
    if not os.path.exists(CHROMIUM):
        return f"{CHROMIUM} is not installed (bash scripts/setup_viewer.sh installs it)"
    if shutil.which("node") is None:
        return "node is not installed"
    if not os.path.isdir(os.path.join(VIEWER, "node_modules", "playwright-core")):
        return "viewer/node_modules is missing (bash scripts/setup_viewer.sh runs npm ci)"
    return None


class _Server(http.server.SimpleHTTPRequestHandler):
    """The repository's viewer/ at /viewer/, the test's .glb at /model.glb."""

    model = ""

    def translate_path(self, path):
        path = path.split("?", 1)[0]
        if path == "/model.glb":
            return self.model
        return os.path.join(ROOT, path.lstrip("/"))

    def log_message(self, *args):
        pass


def _serve(model):
    handler = type("Handler", (_Server,), {"model": model})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def _csv(v):
    return ",".join(f"{x:.6g}" for x in v)


def _png(path):
    import bpy

    image = bpy.data.images.load(str(path))
    w, h = image.size
    px = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(px)
    bpy.data.images.remove(image)
    return px.reshape(h, w, 4)[::-1]  # top row first, as the screenshot


def _place_camera(scene, camera, target):
    from mathutils import Vector

    cam = scene.camera
    cam.location = camera
    cam.rotation_euler = (Vector(target) - Vector(camera)).to_track_quat("-Z", "Y").to_euler()
    cam.data.sensor_fit = "VERTICAL"
    cam.data.angle_y = math.radians(FOV)


@pytest.mark.slow
def test_viewer_matches_cycles_render_of_the_preview(addon, tmp_path):
    why = _why_not()
    if why:
        pytest.skip(f"viewer test skipped: {why}")
    import bpy
    import scenes

    from prt_addon.blender import bake, export_gltf

    spec = scenes.demo_scene(floor_cuts=24)  # a new file: the add-on stays registered
    scene = bpy.context.scene
    obs = [bpy.data.objects[n] for n in spec.receivers + spec.occluders]
    bake.bake_objects(scene, obs, settings={"order": 4, "samples": 64, "transfer": "SHADOWED", "shells": 3})
    model = str(tmp_path / "demo.glb")
    export_gltf.export_glb(scene, model)
    scene.prt.preview = True
    scene.render.film_transparent = True
    scene.render.resolution_x, scene.render.resolution_y = SIZE
    light = bpy.data.objects[spec.light]
    renders, urls = [], []
    server = _serve(model)
    try:
        for i, (camera, target, at) in enumerate(VIEWS):
            _place_camera(scene, camera, target)
            light.location = at
            path = str(tmp_path / f"cycles_{i}.png")
            scenes.render(scene, "CYCLES", path, SIZE[0], cycles_samples=16)
            renders.append(path)
            urls += [f"http://127.0.0.1:{server.server_port}/viewer/?model=/model.glb&width={SIZE[0]}&height={SIZE[1]}"
                     f"&camera={_csv(camera)}&target={_csv(target)}&fov={FOV}&light={_csv(at)}"
                     f"&background=transparent&marker=0", str(tmp_path / f"viewer_{i}.png")]
        done = subprocess.run(["node", os.path.join(VIEWER, "screenshot.mjs"), *urls], capture_output=True,
                              text=True, cwd=VIEWER, timeout=600)
    finally:
        server.shutdown()
    if done.returncode != 0 and "browserType.launch" in done.stderr:
        pytest.skip(f"viewer test skipped: Chromium cannot start ({done.stderr.strip().splitlines()[0]})")
    assert done.returncode == 0, done.stdout + done.stderr
    shots = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    assert all("info" in s for s in shots) and sorted(shots[0]["info"]["meshes"]) == ["Cube", "Floor", "Sphere", "Suzanne"]
    figures = []
    for i, cycles_path in enumerate(renders):
        ours, theirs = _png(tmp_path / f"viewer_{i}.png"), _png(cycles_path)
        assert ours.shape == theirs.shape == (SIZE[1], SIZE[0], 4)
        # pixels fully covered in both images (silhouette pixels are antialiased differently)
        mask = (ours[..., 3] > 0.999) & (theirs[..., 3] > 0.999)
        assert mask.mean() > 0.3  # the scene fills the view in both
        a, b = ours[..., :3][mask], theirs[..., :3][mask]
        rel = float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))
        figures.append(rel)
        # both display-encoded (sRGB, 8 bits); 5 %: the bound (Cycles at 16 samples
        # only antialiases: the preview is an emission shader, so it adds no lighting noise)
        assert rel < 0.05, (i, rel)
        # Most of that is silhouettes and shadow edges, antialiased differently. Where the Cycles
        # image is smooth (its 3×3 neighbourhood spans < 0.05 and is covered in both), the two
        # evaluate the same maths and differ by 8-bit rounding: measured 0.24 % and 0.17 %, and
        # 0.95 % and 1.08 % with the distance shells left out of the viewer; bound 0.6 %.
        smooth = _smooth(theirs) & _covered(ours) & _covered(theirs)
        a, b = ours[..., :3][smooth], theirs[..., :3][smooth]
        rel_smooth = float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))
        figures.append(rel_smooth)
        assert smooth.mean() > 0.2 and rel_smooth < 0.006, (i, rel_smooth)
    print(f"viewer vs Cycles relative RMS (all covered pixels, smooth pixels): "
          f"{', '.join(f'{100 * f:.2f} %' for f in figures)}")


def _neighbours(image):
    return [np.roll(np.roll(image, dy, 0), dx, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]


def _covered(image):
    """Pixels whose 3×3 neighbourhood is fully covered (alpha 1)."""
    return np.logical_and.reduce([n > 0.999 for n in _neighbours(image[..., 3])])


def _smooth(image, spread=0.05):
    lum = image[..., :3].mean(axis=2)
    near = _neighbours(lum)
    return np.maximum.reduce(near) - np.minimum.reduce(near) < spread
