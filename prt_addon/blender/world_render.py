"""Any World node tree → radiance image → SH, through a Cycles render of the World alone (issue 14).

``scene_lights`` projects a constant World and a plain equirectangular Environment Texture
exactly; every other World (a Sky Texture, a gradient, a mix of Backgrounds, a linked Strength, a
mirror-ball image) is rendered here and projected by ``core.lights.equirect_sh`` with exact pixel
solid angles:

* **What is rendered**: a full-sphere equirectangular panorama (Cycles, CPU) from a camera at the
  origin of a scene that holds the World and nothing else, with a box pixel filter, so each pixel
  is the World's mean radiance over the pixel. The camera is turned so pixel (row, column) looks
  along ``core.lights.equirect_directions`` (row 0 at the bottom, the Environment Texture's
  convention). The render happens in a **separate process** (a child ``blender -b``, or the bpy
  module's Python) that loads a copy of the World written with ``bpy.data.libraries.write``: the
  user's file, scenes, World and Render Result are never touched. The child also projects the
  image (``equirect_sh`` costs 16 ms at order 8 and 0.4 s at order 12 here: too long for the UI's
  thread).
* **Size from the order**: height ``16 · order`` px (at least 32), width twice that. The pixel box
  attenuates band ``l`` by about ``1 − (π l / H)² / 24``: below 0.4 % at the highest band.
* **Samples**: 16 per pixel (a camera ray sees the World directly; the only noise is the World's
  variation inside a pixel, docs/light_types.md measures it).
* **Cache**: on :func:`tree_hash` (node types, their properties and input values, links, node
  groups inside, images by name and state) and the order, so the World is re-rendered exactly
  when it changes.
* **Never blocking the UI**: with a UI (not ``bpy.app.background``, no render job running) a
  change starts the child and returns at once; a ``bpy.app.timers`` poll every
  ``POLL_SECONDS`` collects the image and calls the ``on_ready`` callbacks (the handlers re-sync
  the preview). Meanwhile the World's previous projection is shown, or none for a new World.
  Headless and during renders the caller waits for the child.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core import lights as core_lights
from . import compat

PX_PER_ORDER = 16
MIN_HEIGHT = 32
SAMPLES = 16
POLL_SECONDS = 0.1
#: Camera rotation (XYZ Euler, radians) that makes Cycles' equirectangular image follow
#: ``core.lights.equirect_directions`` (measured: a World showing its own direction renders
#: back the directions to the pixel filter's spread).
CAMERA_ROTATION = (0.5 * math.pi, 0.0, -0.5 * math.pi)
CHILD_TIMEOUT = 600.0

#: Callables ``f()`` told when a rendered World lands (set by ``handlers``).
on_ready: list = []
#: Bumped whenever a render lands or fails, so change checks (``scene_lights.signature``) see it.
generation = 0
stats = {"renders": 0, "last_seconds": 0.0, "last_start_ms": 0.0, "last_collect_ms": 0.0}

_results: dict = {}  # (tree hash, order) → (image (H, W, 3), SH (n², 3)), or an error sentence
_latest: dict = {}  # (World name, order) → its most recent result (shown while a newer one renders)
_MAX_IMAGES = 8


def image_height(order: int) -> int:
    """Rows of the equirectangular render for SH ``order`` (columns: twice as many)."""
    return max(MIN_HEIGHT, PX_PER_ORDER * int(order))


# --------------------------------------------------------------------------- the World's hash

_BASE_NODE = None


def _base_node_properties() -> frozenset:
    global _BASE_NODE
    if _BASE_NODE is None:
        _BASE_NODE = frozenset(bpy.types.ShaderNode.bl_rna.properties.keys()) - {"mute"}
    return _BASE_NODE


def _pointer(value, depth):
    if value is None:
        return None
    if isinstance(value, bpy.types.NodeTree):
        return ("tree", _tree_key(value, depth + 1))
    if isinstance(value, bpy.types.Image):
        return ("image", value.name_full, value.filepath, bool(value.is_dirty), tuple(value.size),
                value.colorspace_settings.name, value.source)
    if isinstance(value, bpy.types.ID):
        return (type(value).__name__, value.name_full)
    return _struct(value, depth + 1, frozenset())


def _struct(value, depth, skip) -> tuple:
    """Every RNA property of ``value`` as plain Python (pointers and collections to depth 4)."""
    if depth > 4:
        return ()
    out = []
    for prop in value.bl_rna.properties:
        key = prop.identifier
        if key in skip or key == "rna_type":
            continue
        item = getattr(value, key, None)
        if prop.type == "POINTER":
            out.append((key, _pointer(item, depth)))
        elif prop.type == "COLLECTION":
            out.append((key, tuple(_struct(x, depth + 1, frozenset()) for x in item)))
        elif getattr(prop, "is_array", False) or getattr(prop, "array_length", 0):
            out.append((key, tuple(np.asarray(item, dtype=np.float64).ravel().tolist())))
        else:
            out.append((key, item))
    return tuple(out)


def _socket(socket, depth):
    value = getattr(socket, "default_value", None)
    if value is not None and not isinstance(value, (bool, int, float, str)):
        value = (_pointer(value, depth) if isinstance(value, bpy.types.ID)
                 else tuple(np.asarray(value, dtype=np.float64).ravel().tolist()))
    return (socket.identifier, bool(socket.is_linked), value)


def _tree_key(tree, depth=0) -> tuple:
    if depth > 8:  # a group nested this deep is hashed by name only
        return (tree.name_full,)
    skip = _base_node_properties()
    nodes = tuple((n.bl_idname, n.name, _struct(n, 1, skip),
                   tuple(_socket(s, depth) for s in n.inputs), tuple(_socket(s, depth) for s in n.outputs))
                  for n in sorted(tree.nodes, key=lambda n: n.name))
    links = tuple(sorted((lk.from_node.name, lk.from_socket.identifier, lk.to_node.name, lk.to_socket.identifier,
                          bool(getattr(lk, "is_muted", False))) for lk in tree.links))
    return nodes, links


def tree_hash(world) -> str:
    """A digest of everything in ``world`` that its render depends on (its node tree, or its
    colour when it has none)."""
    tree = getattr(world, "node_tree", None)
    key = (world.name_full, compat.uses_nodes(world), tuple(world.color),
           _tree_key(tree) if tree is not None else ())
    return hashlib.sha1(repr(key).encode()).hexdigest()


# --------------------------------------------------------------------------- the render itself


def render_equirect(world, height: int, samples: int = SAMPLES, path: str | None = None) -> np.ndarray:
    """Render ``world`` alone as an equirectangular radiance image (H, 2H, 3), row 0 at the bottom,
    in *this* process (the child calls it; it adds and removes a scene, a camera and an image)."""
    height = int(height)
    own_dir = None
    if path is None:
        own_dir = tempfile.mkdtemp(prefix="prt_world_")
        path = os.path.join(own_dir, "world.exr")
    scene = bpy.data.scenes.new("PRT World Render")
    camera = bpy.data.cameras.new("PRT World Camera")
    rig = bpy.data.objects.new("PRT World Camera", camera)
    image = None
    try:
        scene.world = world
        compat.set_equirectangular(camera)
        scene.collection.objects.link(rig)
        scene.camera = rig
        rig.rotation_euler = CAMERA_ROTATION
        render = scene.render
        render.engine = "CYCLES"
        render.resolution_x, render.resolution_y, render.resolution_percentage = 2 * height, height, 100
        render.use_compositing = False
        render.use_sequencer = False
        render.film_transparent = False
        render.filepath = path
        settings = render.image_settings
        settings.file_format = "OPEN_EXR"
        settings.color_depth = "32"
        settings.color_mode = "RGB"
        cycles = scene.cycles
        cycles.device = "CPU"
        cycles.samples = int(samples)
        cycles.use_adaptive_sampling = False
        cycles.use_denoising = False
        cycles.pixel_filter_type = "BOX"
        cycles.filter_width = 1.0
        cycles.sample_clamp_direct = 0.0
        cycles.sample_clamp_indirect = 0.0
        scene.view_settings.view_transform = "Standard"
        scene.view_settings.exposure = 0.0
        bpy.ops.render.render(write_still=True, scene=scene.name)
        image = bpy.data.images.load(path)
        w, h = (int(s) for s in image.size)
        px = np.empty(w * h * image.channels, dtype=np.float32)
        image.pixels.foreach_get(px)
        return px.reshape(h, w, image.channels)[:, :, :3].astype(np.float64)
    finally:
        if image is not None:
            bpy.data.images.remove(image)
        bpy.data.objects.remove(rig)
        bpy.data.cameras.remove(camera)
        bpy.data.scenes.remove(scene)
        if own_dir is not None:
            shutil.rmtree(own_dir, ignore_errors=True)


def child_main(argv) -> None:
    """Entry of the child process: ``BLEND WORLD OUT.npz ORDER SAMPLES`` → ``image``, ``coeffs``."""
    blend, name, out, order, samples = argv[:5]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(blend, link=False) as (_src, dst):
        dst.worlds = [name]
    world = dst.worlds[0]
    if hasattr(world, "cycles_visibility"):
        world.cycles_visibility.camera = True  # the copy only: the panorama must see it
    image = render_equirect(world, image_height(int(order)), int(samples))
    np.savez(out, image=image.astype(np.float32), coeffs=core_lights.equirect_sh(image, int(order)))
    sys.stdout.flush()
    compat.exit_process(0)


def _child_command(args) -> list:
    package_dir = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = (f"import sys; sys.path.insert(0, {os.path.dirname(package_dir)!r}); "
            f"from {os.path.basename(package_dir)}.blender import world_render; "
            f"world_render.child_main(sys.argv[sys.argv.index('--') + 1:])")
    if bpy.app.binary_path:
        return [bpy.app.binary_path, "-b", "--factory-startup", "--python-exit-code", "1",
                "--python-expr", code, "--", *args]
    return [sys.executable, "-c", code, "--", *args]


@dataclass
class _Job:
    key: tuple
    world_name: str
    folder: str
    proc: subprocess.Popen
    started: float = field(default_factory=time.perf_counter)

    @property
    def out(self) -> str:
        return os.path.join(self.folder, "world.npz")


_job: _Job | None = None
_wanted: dict = {}  # key → World name, the newest request while a job runs


def _start(world, key) -> _Job:
    """Write the World to a temporary .blend and start the child (main thread: milliseconds)."""
    t0 = time.perf_counter()
    folder = tempfile.mkdtemp(prefix="prt_world_")
    blend = os.path.join(folder, "world.blend")
    bpy.data.libraries.write(blend, {world}, path_remap="ABSOLUTE", fake_user=True)
    args = [blend, world.name, os.path.join(folder, "world.npz"), str(key[1]), str(SAMPLES)]
    with open(os.path.join(folder, "stderr.txt"), "wb") as err:  # a file: a full pipe would stall the child
        proc = subprocess.Popen(_child_command(args), stdout=subprocess.DEVNULL, stderr=err,
                                stdin=subprocess.DEVNULL)
    stats["last_start_ms"] = 1000.0 * (time.perf_counter() - t0)
    return _Job(key, world.name, folder, proc)


def _collect(job: _Job) -> None:
    """Store the finished ``job``'s image (or why it failed) and forget the job."""
    global generation
    t0 = time.perf_counter()
    try:
        if job.proc.returncode == 0 and os.path.exists(job.out):
            with np.load(job.out) as data:
                result = (data["image"].astype(np.float64), data["coeffs"])
        else:
            with open(os.path.join(job.folder, "stderr.txt"), "rb") as fh:
                err = fh.read()[-4000:].decode(errors="replace")
            tail = " ".join(err.strip().splitlines()[-2:])[-300:]
            result = f"the Cycles render failed (exit {job.proc.returncode}{': ' + tail if tail else ''})"
    finally:
        shutil.rmtree(job.folder, ignore_errors=True)
    if len(_results) >= _MAX_IMAGES:
        _results.pop(next(iter(_results)))
    _results[job.key] = result
    if not isinstance(result, str):
        _latest[(job.world_name, job.key[1])] = result
    stats["renders"] += 1
    stats["last_seconds"] = time.perf_counter() - job.started
    stats["last_collect_ms"] = 1000.0 * (time.perf_counter() - t0)
    generation += 1


def _wait(job: _Job) -> None:
    try:
        job.proc.wait(timeout=CHILD_TIMEOUT)
    except subprocess.TimeoutExpired:
        job.proc.kill()
        job.proc.wait()
    _collect(job)


def poll() -> float | None:
    """Collect a finished render and start the newest waiting one; returns the timer's next
    interval (``None`` when nothing is left to watch). Never waits."""
    global _job
    if _job is not None and _job.proc.poll() is not None:
        done, _job = _job, None
        _collect(done)
        _start_wanted()
        for callback in list(on_ready):
            callback()
    return POLL_SECONDS if _job is not None else None


def _start_wanted() -> None:
    global _job
    while _wanted and _job is None:
        key, name = _wanted.popitem()
        _wanted.clear()  # only the newest request matters
        world = bpy.data.worlds.get(name)
        if world is not None and key not in _results and tree_hash(world) == key[0]:
            _job = _start(world, key)
    _watch()


def _watch() -> None:
    """Make sure a running render is polled (a persistent timer: a file load keeps it)."""
    if _job is not None and not bpy.app.timers.is_registered(poll):
        bpy.app.timers.register(poll, first_interval=POLL_SECONDS, persistent=True)


def pending() -> bool:
    """Whether a World render is running or waiting."""
    return _job is not None or bool(_wanted)


def finish() -> None:
    """Wait for the running render (and any waiting one) and collect it."""
    global _job
    while _job is not None:
        done, _job = _job, None
        _wait(done)
        _start_wanted()


def cancel() -> None:
    """Stop the running render (its child process) and drop the waiting ones (unregister)."""
    global _job
    _wanted.clear()
    job, _job = _job, None
    if job is not None:
        job.proc.kill()
        job.proc.wait()
        shutil.rmtree(job.folder, ignore_errors=True)


def forget() -> None:
    """Drop the cached results (a finished render still lands when collected)."""
    _results.clear()
    _latest.clear()


def should_block() -> bool:
    """Headless, or while Blender renders (a frame must show its own World): wait for the render."""
    return bool(bpy.app.background) or bool(bpy.app.is_job_running("RENDER"))


def world_projection(world, order: int, notes: list, blocking: bool | None = None):
    """(radiance image (H, 2H, 3), its SH (n², 3)) of the rendered World at SH ``order``, or ``None``.

    Cached per :func:`tree_hash` and order. ``blocking=None`` decides by :func:`should_block`;
    without blocking a new World starts rendering in the background and its previous result (or
    ``None``) is returned with a note saying so.
    """
    global _job
    key = (tree_hash(world), int(order))
    found = _results.get(key)
    if found is None:
        if blocking if blocking is not None else should_block():
            finish()  # a running render (perhaps this one) first
            if key not in _results:
                _wait(_start(world, key))
            found = _results.get(key)
        else:
            _wanted.pop(key, None)
            _wanted[key] = world.name  # the newest request last
            if _job is None:
                _start_wanted()
            _watch()
            notes.append(f"World '{world.name}' is being rendered for its projection; "
                         + ("its previous projection is shown meanwhile." if (world.name, key[1]) in _latest
                            else "it lights the preview once the render is done (a second or two)."))
            return _latest.get((world.name, key[1]))
    if isinstance(found, str):
        notes.append(f"World '{world.name}' is left out of the preview: {found}.")
        return None
    return found
