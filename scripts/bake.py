"""Headless batch bake of PRT transfer into .blend files.

With the ``bpy`` module::

    python scripts/bake.py IN.blend [IN2.blend ...] -o OUT_DIR [--order N] [--samples S]
        [--transfer T] [--bounces B] [--seed K] [--shells K] [--objects NAME ...] [--json SUMMARY.json]
        [--jobs K] [--shard i/N] [--in-place] [--no-preview] [--strict]
    python scripts/bake.py merge SHARD.npz [SHARD.npz ...] -o OUT.blend [--json SUMMARY.json]

Inside Blender (options after ``--``; with no input after ``--`` the file Blender opened is
baked)::

    blender -b IN.blend -P scripts/bake.py -- -o OUT_DIR [options]

Options left out keep the value saved in each file's ``scene.prt``. Every input is checked
before anything is baked; a bad input or option exits non-zero with one line on stderr and
writes nothing. Outputs are written atomically (a temporary file in the same folder, then
``os.replace``), so a crash never leaves a half-written .blend, and an input is never
overwritten unless ``--in-place`` is given.

``--shard i/N`` (0 ≤ i < N) bakes the i-th of N contiguous slices of the receivers and writes
``OUT_DIR/<name>.shard-i-of-N.npz``; ``merge`` combines all N shards of one input into the
baked .blend, bit-identical to an unsharded bake (per-receiver randomness depends only on the
seed and the receiver's index).

An object that cannot be baked (a topology-changing modifier, a linked duplicate, …) is left
out, named with the reason on stderr and in the summary's ``"skipped"`` list; it still casts
shadows. ``--strict`` refuses such a file instead, before anything is baked. Exit codes: 0 done
(also with objects skipped, unless ``--strict``), 1 an input or the bake failed, or nothing in a
file could be baked, 2 bad command line.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUMMARY_VERSION = 1
#: Set in the environment of ``--jobs`` child processes: the parent has told the checks' notes.
CHILD_ENV = "PRT_BAKE_CHILD"
SHARD_VERSION = 2
BLEND_MAGICS = (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd")  # raw, gzip, zstd


class CLIError(Exception):
    """A user-facing failure: one sentence, an exit code, nothing written."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        raise CLIError(message, 2)


# --------------------------------------------------------------------------- command line


def split_invocation(argv, *, inside_blender: bool, opened_file: str = ""):
    """Return ``(options, opened_file)`` from a full ``sys.argv``.

    Inside Blender the script's options follow ``--`` (Blender's own come before it) and the file
    given to ``blender -b`` is already open; with the module, everything after ``argv[0]`` is ours.
    """
    argv = list(argv)
    if inside_blender:
        options = argv[argv.index("--") + 1:] if "--" in argv else []
        return options, opened_file
    return argv[1:], ""


def _positive_int(name, low, high=None):
    def convert(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if value < low or (high is not None and value > high):
            bound = f"between {low} and {high}" if high is not None else f"at least {low}"
            raise argparse.ArgumentTypeError(f"{name} must be {bound}, got {value}")
        return value

    return convert


def _texel_density(high):
    def convert(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"texel density must be a number (texels per metre), got {text!r}") from None
        if not 0.0 <= value <= high:  # also refuses nan
            raise argparse.ArgumentTypeError(f"texel density must be between 0 (off) and {high:g}, got {text}")
        return value

    return convert


def _transfer(text):
    value = text.upper()
    kinds = addon_settings().TRANSFER_KINDS
    if value not in kinds:
        raise argparse.ArgumentTypeError(
            f"transfer must be one of {', '.join(kinds)}, got {text!r}")
    return value


def _target(text):
    value = text.upper()
    targets = addon_settings().TARGETS
    if value not in targets:
        raise argparse.ArgumentTypeError(f"target must be one of {', '.join(targets)}, got {text!r}")
    return value


def _shard(text):
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"shard must look like i/N (e.g. 0/4), got {text!r}") from None
    if count < 1 or not 0 <= index < count:
        raise argparse.ArgumentTypeError(f"shard i/N needs N ≥ 1 and 0 ≤ i < N, got {text!r}")
    return index, count


def bake_parser() -> argparse.ArgumentParser:
    limits = addon_settings()
    p = _Parser(prog="bake.py", description="Bake PRT transfer into .blend files, headless.")
    p.add_argument("inputs", nargs="*", metavar="IN.blend")
    p.add_argument("-o", "--output", metavar="OUT_DIR", help="folder for the baked files")
    p.add_argument("--order", type=_positive_int("order", 1, limits.MAX_ORDER))
    p.add_argument("--samples", type=_positive_int("samples", 1, limits.MAX_SAMPLES))
    p.add_argument("--transfer", type=_transfer)
    p.add_argument("--bounces", type=_positive_int("bounces", 1, limits.MAX_BOUNCES))
    p.add_argument("--seed", type=_positive_int("seed", 0))
    p.add_argument("--shells", type=_positive_int("shells", 1, limits.MAX_SHELLS),
                   help="distance shells for the Local model's Point lights (1: visibility to infinity)")
    p.add_argument("--target", type=_target, help="VERTEX (colour attributes) or TEXTURE (image textures)")
    p.add_argument("--texture-size", "--texture_size", dest="texture_size",
                   type=_positive_int("texture size", limits.MIN_TEXTURE_SIZE, limits.MAX_TEXTURE_SIZE),
                   help="pixels per side of each object's coefficient tiles (TEXTURE target; with "
                        "--texel-density, the most an object gets)")
    p.add_argument("--texel-density", "--texel_density", dest="texel_density", metavar="D",
                   type=_texel_density(limits.MAX_TEXEL_DENSITY),
                   help="texels per metre: size each object's tiles from its area, size = ceil(D * sqrt(world "
                        "area / UV area)), a multiple of 4, at least 64, at most --texture-size (0: off)")
    p.add_argument("--uv-map", "--uv_map", dest="uv_map", metavar="NAME",
                   help="UV map the TEXTURE target bakes through (default: prt_uv or the active map)")
    p.add_argument("--objects", nargs="+", metavar="NAME", help="mesh objects to bake (default: all visible meshes)")
    p.add_argument("--json", metavar="SUMMARY.json", help="write the figures per file and object")
    p.add_argument("--jobs", type=_positive_int("jobs", 1), default=1, help="files baked in parallel processes")
    p.add_argument("--shard", type=_shard, metavar="i/N", help="bake slice i of N of the receivers into a shard file")
    p.add_argument("--in-place", action="store_true", help="overwrite each input with its bake")
    p.add_argument("--no-preview", dest="preview", action="store_false", help="leave the PRT preview off")
    p.add_argument("--strict", action="store_true",
                   help="exit 1, baking nothing, when an object cannot be baked (a topology-changing modifier, "
                        "a linked duplicate, ...); without it such objects are skipped and listed in the JSON")
    return p


def merge_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bake.py merge", description="Combine the shards of one input into its baked .blend.")
    p.add_argument("shards", nargs="+", metavar="SHARD.npz")
    p.add_argument("-o", "--output", metavar="OUT.blend", required=True)
    p.add_argument("--json", metavar="SUMMARY.json")
    p.add_argument("--no-preview", dest="preview", action="store_false")
    return p


def parse_bake_args(options, *, opened_file: str = "", inside_blender: bool = False):
    """Parse and check the bake options; raise :class:`CLIError` with one sentence if bad.

    ``inside_blender`` with no ``opened_file``: Blender runs the script on an unsaved file."""
    args = bake_parser().parse_args(options)
    if not args.inputs and opened_file:
        args.inputs = [opened_file]
    if not args.inputs and inside_blender:
        raise CLIError("Blender has no saved file open and no input .blend file follows '--': the bake reads "
                       "files from disk, so save the file first and pass it, e.g. "
                       "blender -b shot.blend -P scripts/bake.py -- -o OUT_DIR", 2)
    if not args.inputs:
        raise CLIError("no input .blend file given", 2)
    if args.in_place and args.output:
        raise CLIError("--in-place and -o/--output exclude each other", 2)
    if args.in_place and args.shard:
        raise CLIError("--shard writes shard files into -o OUT_DIR; it cannot be --in-place", 2)
    if not args.in_place and not args.output:
        raise CLIError("give -o OUT_DIR (or --in-place to overwrite the inputs)", 2)
    if args.shard and len(args.inputs) != 1:
        raise CLIError("--shard bakes one input file at a time", 2)
    if args.output and os.path.exists(args.output) and not os.path.isdir(args.output):
        raise CLIError(f"output '{args.output}' exists and is not a folder", 2)
    return args


# --------------------------------------------------------------------------- checks


def check_blend(path: str) -> str:
    """Return the absolute path of an existing .blend file or raise :class:`CLIError`."""
    if not os.path.exists(path):
        raise CLIError(f"input '{path}' does not exist")
    if not os.path.isfile(path):
        raise CLIError(f"input '{path}' is not a file")
    with open(path, "rb") as fh:
        head = fh.read(8)
    if not any(head.startswith(magic) for magic in BLEND_MAGICS):
        raise CLIError(f"input '{path}' is not a .blend file (no Blender header)")
    return os.path.abspath(path)


def _same_file(a: str, b: str) -> bool:
    if os.path.exists(a) and os.path.exists(b):
        return os.path.samefile(a, b)
    return os.path.realpath(a) == os.path.realpath(b)


def plan_outputs(args) -> list:
    """``[(input, output)]``; refuse to overwrite an input and to write two inputs to one file."""
    inputs = [check_blend(path) for path in args.inputs]
    plan = []
    for path in inputs:
        if args.in_place:
            out = path
        elif args.shard:
            stem = os.path.splitext(os.path.basename(path))[0]
            index, count = args.shard
            out = os.path.join(os.path.abspath(args.output), f"{stem}.shard-{index}-of-{count}.npz")
        else:
            out = os.path.join(os.path.abspath(args.output), os.path.basename(path))
            if any(_same_file(out, other) for other in inputs):
                raise CLIError(f"output '{out}' would overwrite an input; choose another -o or pass --in-place")
        if any(_same_file(out, done) for _, done in plan):
            raise CLIError(f"two inputs would both be written to '{out}'")
        plan.append((path, out))
    for folder in sorted({os.path.dirname(out) for _, out in plan}):
        check_writable(folder, f"output folder '{folder}'")
    if args.json:
        json_path = os.path.abspath(args.json)
        if any(_same_file(json_path, p) for p in inputs):
            raise CLIError(f"--json '{args.json}' would overwrite an input")
        check_json_target(args.json)
    return plan


def check_json_target(path: str) -> None:
    """Refuse, before anything is baked, a --json path that is a folder or cannot be written.

    A missing folder is made when the summary is written (as ``-o`` makes its own), so only its
    nearest existing parent must accept a new file."""
    target = os.path.abspath(path)
    if os.path.isdir(target):
        raise CLIError(f"--json '{path}' is a folder; give the file to write")
    check_writable(os.path.dirname(target), f"--json '{path}'")


def check_writable(folder: str, what: str) -> None:
    """Refuse ``what`` unless a file can be created in ``folder`` (or, if it does not exist yet,
    in its nearest existing parent, where it would be made). A real probe file, made and removed:
    root passes ``os.access`` everywhere, and /proc refuses new files anyway."""
    probe_dir = os.path.abspath(folder)
    while not os.path.exists(probe_dir):
        probe_dir = os.path.dirname(probe_dir)
    try:
        fd, probe = tempfile.mkstemp(prefix=".prt_probe.", dir=probe_dir)
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        raise CLIError(f"{what} cannot be written ({exc.strerror or exc})") from None


# --------------------------------------------------------------------------- writing


def atomic_write(path: str, write) -> None:
    """Call ``write(tmp_path)`` for a temporary file beside ``path``, then move it into place."""
    folder = os.path.dirname(os.path.abspath(path)) or "."
    base, ext = os.path.splitext(os.path.basename(path))
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=f".tmp{ext}", dir=folder)
    except OSError as exc:  # name the user's path, not the temporary one
        raise OSError(exc.errno, exc.strerror, path) from None
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; give it a normal file's mode
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_json(path: str, data) -> None:
    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, sort_keys=False)
            fh.write("\n")

    atomic_write(path, write)


def save_blend(path: str) -> None:
    """Save the open file as ``path`` atomically (the open file keeps its own path)."""
    import bpy

    def write(tmp):
        bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True, check_existing=False)
        backup = tmp + "1"
        if os.path.exists(backup):
            os.remove(backup)

    atomic_write(path, write)


def file_digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# --------------------------------------------------------------------------- progress


class ProgressBar:
    """A one-line bar on stderr: percent, rays/s and time left (a line per 10 % when not a tty)."""

    def __init__(self, label: str, stream=None, width: int = 28):
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.perf_counter()
        self.last_step = -1
        self.last_draw = 0.0

    def __call__(self, fraction, rays_per_s=None, *_):
        fraction = min(max(float(fraction), 0.0), 1.0)
        now = time.perf_counter()
        elapsed = now - self.start
        left = elapsed * (1.0 - fraction) / fraction if fraction > 0 else float("nan")
        rate = f"{rays_per_s / 1e6:6.2f} Mrays/s" if rays_per_s else "    -- Mrays/s"
        eta = f"{left:5.1f} s left" if left == left else "   -- s left"
        filled = int(round(self.width * fraction))
        line = f"{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {100 * fraction:5.1f}% {rate} {eta}"
        if self.tty:
            if now - self.last_draw >= 0.1 or fraction >= 1.0:
                self.stream.write("\r" + line)
                self.stream.flush()
                self.last_draw = now
        else:
            step = int(fraction * 10)
            if step > self.last_step:
                self.stream.write(line + "\n")
                self.stream.flush()
                self.last_step = step

    def done(self):
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


# --------------------------------------------------------------------------- Blender side


def addon_settings():
    """``prt_addon.blender.settings``: the settings' limits, defaults and transfer kinds."""
    if ROOT not in sys.path:
        sys.path.insert(0, ROOT)
    from prt_addon.blender import settings

    return settings


def inside_blender() -> bool:
    """True when run by a Blender executable (``blender -b -P``), False with the bpy module."""
    import bpy

    return bool(bpy.app.binary_path)


def load_addon():
    """The PRT package, registered: the installed extension if Blender runs it, else this repo's."""
    import bpy

    scene = getattr(bpy.context, "scene", None)
    settings = getattr(scene, "prt", None) if scene is not None else None
    if settings is not None:  # already registered (an enabled extension inside Blender)
        module = type(settings).__module__
        return __import__(module.rsplit(".blender.", 1)[0], fromlist=["blender"])
    if ROOT not in sys.path:
        sys.path.insert(0, ROOT)
    import prt_addon

    prt_addon.register()
    return prt_addon


_UNCHANGED = []  # the path open_blend opened last, while nothing has changed it since


def open_blend(path: str, *, reuse: bool = False):
    """Open ``path``. ``reuse``: not again when it is the file opened last and still unchanged
    (``check_file`` only reads), which saves a second read of a lone input."""
    import bpy

    if not (reuse and _UNCHANGED == [path]):
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    _UNCHANGED[:] = [path]
    return bpy.context.scene


def _excluded(ob) -> bool:
    settings = getattr(ob, "prt", None)
    return bool(settings is not None and settings.exclude)


def resolve_objects(scene, names, path):
    """The mesh objects to bake in ``scene`` (named, or every visible mesh not excluded from the
    bake with ``object.prt.exclude``, as Bake All Visible); CLIError if none."""
    where = f"scene '{scene.name}' of '{path}'"
    meshes = [o for o in scene.objects if o.type == "MESH"]
    if not meshes:
        raise CLIError(f"{where} has no mesh objects")
    if not names:
        visible = [o for o in meshes if o.visible_get() and not _excluded(o)]
        if not visible:
            raise CLIError(f"{where} has no visible mesh objects that are not excluded from the bake; "
                           f"name them with --objects")
        return visible
    missing = [n for n in names if n not in scene.objects]
    if missing:
        raise CLIError(f"{where} has no object named {', '.join(repr(n) for n in missing)}")
    wrong = [scene.objects[n] for n in names if scene.objects[n].type != "MESH"]
    if wrong:
        raise CLIError(f"object '{wrong[0].name}' in {where} is a {wrong[0].type}, not a mesh")
    return [scene.objects[n] for n in dict.fromkeys(names)]


def effective_settings(scene, args) -> dict:
    """Bake settings: the options given, the rest from the file's ``scene.prt``."""
    prt = scene.prt
    out = {}
    for key in addon_settings().BAKE_DEFAULTS:
        value = getattr(args, key)
        out[key] = getattr(prt, key) if value is None else value
    return out


def _bake_error(exc, path):
    return CLIError(f"{os.path.basename(path)}: {exc}")


def _bake_module(addon):
    from importlib import import_module

    return import_module(f"{addon.__name__}.blender.bake")


def check_bakeable(bake, scene, objects, path, strict: bool) -> list:
    """The ``{"object", "reason"}`` of each of ``objects`` that cannot be baked (``bake.unbakeable``),
    each told on stderr; CLIError when none can, or with ``strict`` when any cannot."""
    _good, skipped = bake.unbakeable(objects, bake.depsgraph_of(scene))
    name = os.path.basename(path)
    if skipped and (strict or len(skipped) == len(objects)):
        why = " ".join(item["reason"] for item in skipped)
        if strict:
            raise CLIError(f"{name}: --strict: {len(skipped)} object(s) cannot be baked, so nothing is baked. {why}")
        raise CLIError(f"{name}: {bake.nothing_bakeable_message(skipped)}")
    if not os.environ.get(CHILD_ENV):
        for item in skipped:
            print(f"bake.py: note: {name}: skipped: {item['reason']}", file=sys.stderr)
    return skipped


def bake_file(addon, path, out, args, label) -> dict:
    """Bake one input into ``out`` (a .blend, or a shard file with ``--shard``); its summary."""
    bake = _bake_module(addon)
    t0 = time.perf_counter()
    scene = open_blend(path, reuse=True)
    _UNCHANGED.clear()  # the bake below changes the open file
    objects = resolve_objects(scene, args.objects, path)
    settings = effective_settings(scene, args)
    for key, value in settings.items():
        setattr(scene.prt, key, value)
    bar = ProgressBar(label)
    try:
        if args.shard:
            entry = bake_shard(bake, scene, objects, args.shard, path, out, bar, partial=not args.strict)
        else:
            report = bake.bake_objects(scene, objects, progress=bar, partial=not args.strict)
            entry = {"objects": [dict(vars(o)) for o in report.objects], "notes": report.notes,
                     "skipped": report.skipped}
            if args.preview:
                scene.prt.preview = True
            save_blend(out)
    except bake.PRTBakeError as exc:
        raise _bake_error(exc, path) from None
    except (OSError, RuntimeError, ValueError) as exc:  # e.g. a full disk or a failed save
        raise CLIError(f"{os.path.basename(path)}: the bake failed ({exc.__class__.__name__}: {exc})") from None
    finally:
        bar.done()
    entry = {"input": path, "output": out, "scene": scene.name, "settings": settings, **entry}
    entry["seconds"] = time.perf_counter() - t0
    entry.setdefault("rays", sum(o["rays"] for o in entry.get("objects", ())))
    return entry


def check_file(addon, path, args) -> "FileWork":
    """Open ``path`` and check its objects and settings before anything is baked; its work.

    Objects that cannot be baked are told on stderr (``check_bakeable``; with ``--strict``, or
    when none can, the run stops here)."""
    t0 = time.perf_counter()
    scene = open_blend(path)
    opened = time.perf_counter() - t0
    objects = resolve_objects(scene, args.objects, path)
    skipped = {item["object"] for item in check_bakeable(_bake_module(addon), scene, objects, path, args.strict)}
    objects = [o for o in objects if o.name not in skipped]
    settings = effective_settings(scene, args)
    if args.shard and settings["transfer"] == "INTERREFLECTED":
        print(f"bake.py: note: {os.path.basename(path)}: INTERREFLECTED bounces need transfer at every "
              f"vertex, so each shard bakes the whole scene (sharding saves no time)", file=sys.stderr)
    passes = {"UNSHADOWED": 0, "SHADOWED": 1}.get(settings["transfer"], 1 + settings["bounces"])
    receivers = sum(receiver_count(addon, o, settings) for o in objects)
    return FileWork(opened, receivers * settings["samples"] * passes)


def receiver_count(addon, obj, settings) -> int:
    """Receivers ``obj`` will bake: its vertices, or on the Image Textures target its texels —
    at most its size² (``texture.planned_size``: the scene's, its own or from the texel density;
    all of them for a UV map that fills the square, as a plane's does)."""
    from importlib import import_module

    texture = import_module(f"{addon.__name__}.blender.texture")
    if texture.object_target(obj, settings) == "TEXTURE":
        return int(texture.planned_size(obj, settings)) ** 2
    return len(obj.data.vertices)


# --------------------------------------------------------------------------- jobs

#: Wall seconds a child process pays besides its bake: interpreter, ``import bpy``, the add-on's
#: registration (measured here, 2 cores: 0.64-0.69 s, the CLI's wall time on a tiny file less
#: the bake's own seconds in its JSON summary; see docs/batch.md).
CHILD_START_SECONDS = 0.7
#: Rays per second one bake casts on all cores (a low estimate of the measured 6-12 Mrays/s).
RAYS_PER_SECOND = 6e6


@dataclass
class FileWork:
    """What one input costs: seconds to open it (paid again to save it) and rays to cast."""

    open_seconds: float
    rays: int


def choose_jobs(requested: int, work, cores: int | None = None) -> tuple[int, float, float]:
    """``(jobs, serial_s, parallel_s)``: the process count to use, never worse than serial.

    The rays already use every core in one process, so they cost the same either way; what
    parallel processes overlap is the single-threaded part of each file (open, read, write,
    save: about three opens), and each child pays ``CHILD_START_SECONDS`` first. Parallel is
    chosen only when the estimate says it is at least 10 % faster; otherwise ``jobs`` is 1.
    """
    cores = max(1, cores or os.cpu_count() or 1)
    rays = sum(w.rays for w in work) / RAYS_PER_SECOND
    serial_parts = [3.0 * w.open_seconds for w in work]
    serial = rays + sum(serial_parts)
    jobs = max(1, min(requested, len(work)))
    if jobs == 1:
        return 1, serial, serial
    lanes = min(jobs, cores)
    per_child = [CHILD_START_SECONDS + part for part in serial_parts]
    parallel = rays + max(max(per_child), sum(per_child) / lanes)
    return (jobs if parallel < 0.9 * serial else 1), serial, parallel


# --------------------------------------------------------------------------- shards


def shard_rows(pieces, index, count):
    """Receiver rows of shard ``index`` of ``count`` per object: contiguous slices of all rows."""
    sizes = np.array([len(p.rows) for p in pieces], dtype=np.int64)
    total = int(sizes.sum())
    lo, hi = index * total // count, (index + 1) * total // count
    starts = np.concatenate([[0], np.cumsum(sizes)])
    out = []
    for piece, a in zip(pieces, starts[:-1]):
        s, e = max(lo - a, 0), min(hi - a, len(piece.rows))
        out.append(piece.rows[s:e] if e > s else piece.rows[:0])
    return out


def _shard_header(path, scene, prepared, index, count):
    """What identifies the bake a shard belongs to (every shard of one bake has the same)."""
    return {"version": SHARD_VERSION, "input": path, "input_sha256": file_digest(path),
            "scene": scene.name, "index": index, "count": count, "settings": prepared.settings,
            "objects": [p.name for p in prepared.arrays.objects],
            "object_rows": [int(len(p.rows)) for p in prepared.arrays.objects]}


def bake_shard(bake, scene, objects, shard, path, out, bar, partial=False) -> dict:
    """Compute this shard's receivers with exactly the inputs ``bake_objects`` uses; write an .npz.

    ``prepare_bake`` + ``compute_bake(rows=...)``: a receiver's values do not depend on the
    other receivers of a call, so the merged rows equal an unsharded bake bit for bit.
    """
    prepared = bake.prepare_bake(scene, objects, partial=partial)
    index, count = shard
    rows = np.concatenate(shard_rows(prepared.arrays.objects, index, count))
    computed = bake.compute_bake(prepared, rows=rows, progress=bar)
    header = _shard_header(path, scene, prepared, index, count)
    header.update(parts=[part.figures() for part in computed.parts], notes=computed.notes,
                  skipped=prepared.skipped)
    payload = {}
    for j, part in enumerate(computed.parts):
        payload.update({f"rows_{j}": part.rows, f"transfer_{j}": part.transfer, f"stderr_{j}": part.stderr})
        if part.shells is not None:
            payload[f"shells_{j}"] = part.shells

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, header=np.array(json.dumps(header)), **payload)

    atomic_write(out, write)
    bar(1.0)
    return {"shard": [index, count], "rows": int(len(rows)), "notes": prepared.notes + computed.notes,
            "skipped": prepared.skipped, "skipped_receivers": sum(p["skipped"] for p in header["parts"]),
            **{key: sum(p[key] for p in header["parts"]) for key in ("rays", "seconds")}}


def _read_shard(path, bake):
    """(header, ComputedBake) of a shard file; CLIError if it is not one this tool wrote."""
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            if header.get("version") != SHARD_VERSION:
                raise CLIError(f"'{path}' is a shard of format {header.get('version')!r}; this tool reads {SHARD_VERSION}")
            parts = [bake.ComputedPart(data[f"rows_{j}"], data[f"transfer_{j}"], data[f"stderr_{j}"], **figures,
                                       shells=data[f"shells_{j}"] if f"shells_{j}" in data.files else None)
                     for j, figures in enumerate(header["parts"])]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CLIError(f"'{path}' is not a PRT shard file ({exc.__class__.__name__})") from None
    return header, bake.ComputedBake(parts, header["notes"])


def merge_shards(args) -> dict:
    """Combine every shard of one input into the baked .blend ``args.output``."""
    for path in args.shards:
        if not os.path.isfile(path):
            raise CLIError(f"shard '{path}' does not exist")
    bake = _bake_module(load_addon())
    shards = [(path,) + _read_shard(path, bake) for path in args.shards]
    first = shards[0][1]
    count = first["count"]
    for path, header, _ in shards:
        for key in ("input_sha256", "count", "settings", "objects", "object_rows", "scene"):
            if header[key] != first[key]:
                raise CLIError(f"shard '{path}' belongs to another bake than '{shards[0][0]}' ({key} differs)")
    seen = {}
    for path, header, _ in shards:
        if header["index"] in seen:
            raise CLIError(f"cannot merge: shard {header['index']} of {count} is given twice "
                           f"('{seen[header['index']]}' and '{path}')")
        seen[header["index"]] = path
    missing = sorted(set(range(count)) - set(seen))
    if missing:
        raise CLIError(f"cannot merge: missing shard(s) {missing} of {count}")
    source = first["input"]
    if not os.path.isfile(source) or file_digest(source) != first["input_sha256"]:
        raise CLIError(f"the shards were baked from '{source}', which is missing or has changed since")
    out = os.path.abspath(args.output)
    if _same_file(out, source):
        raise CLIError(f"output '{args.output}' would overwrite the input '{source}'")
    if os.path.exists(out) and os.path.isdir(out):
        raise CLIError(f"output '{args.output}' is a folder; give the .blend file to write")
    if args.json:
        check_json_target(args.json)

    t0 = time.perf_counter()
    scene = open_blend(source)
    if scene.name != first["scene"]:
        raise CLIError(f"'{source}' opens scene '{scene.name}', but the shards baked scene '{first['scene']}'")
    try:
        prepared = bake.prepare_bake(scene, [scene.objects[n] for n in first["objects"]], settings=first["settings"])
        shards.sort(key=lambda s: s[1]["index"])
        report = bake.commit_bake(scene, prepared, bake.ComputedBake.combine(c for _, _, c in shards))
    except bake.PRTBakeError as exc:
        raise _bake_error(exc, source) from None
    for key, value in first["settings"].items():
        setattr(scene.prt, key, value)
    if args.preview:
        scene.prt.preview = True
    save_blend(out)
    objects = [dict(vars(o)) for o in report.objects]
    return {"input": source, "output": out, "scene": scene.name, "settings": report.settings,
            "shards": count, "objects": objects, "notes": report.notes, "skipped": first.get("skipped", []),
            "rays": report.rays,
            "seconds": time.perf_counter() - t0}


# --------------------------------------------------------------------------- driver


def _child_command(path, args, json_path):
    """The command that bakes one file in its own process (same interpreter or Blender)."""
    options = [path, "-o", args.output] if not args.in_place else [path, "--in-place"]
    for key in addon_settings().BAKE_DEFAULTS:
        value = getattr(args, key)
        if value is not None:
            options += [f"--{key}", str(value)]
    if args.objects:
        options += ["--objects", *args.objects]
    if not args.preview:
        options.append("--no-preview")
    if args.strict:
        options.append("--strict")
    options += ["--json", json_path]
    if inside_blender():
        import bpy

        return [bpy.app.binary_path, "-b", "--factory-startup", "-P", os.path.abspath(__file__), "--", *options]
    return [sys.executable, os.path.abspath(__file__), *options]


def run_parallel(plan, args, jobs: int) -> list:
    """Bake each file in its own process, ``jobs`` at a time; summaries in input order."""
    with tempfile.TemporaryDirectory(prefix="prt-bake-") as tmp:
        def work(item):
            k, (path, _out) = item
            json_path = os.path.join(tmp, f"{k}.json")
            done = subprocess.run(_child_command(path, args, json_path), stdout=subprocess.DEVNULL,
                                  env={**os.environ, CHILD_ENV: "1"})
            if done.returncode != 0 or not os.path.exists(json_path):
                return None
            with open(json_path, encoding="utf-8") as fh:
                return json.load(fh)["files"][0]

        with ThreadPoolExecutor(max_workers=jobs) as pool:
            entries = list(pool.map(work, enumerate(plan)))
    failed = [path for (path, _), e in zip(plan, entries) if e is None]
    if failed:
        raise CLIError(f"the bake of {', '.join(os.path.basename(p) for p in failed)} failed (see above)")
    return entries


def run_bake(args) -> dict:
    plan = plan_outputs(args)
    addon = load_addon()
    t0 = time.perf_counter()
    work = [check_file(addon, path, args) for path, _ in plan]
    jobs, serial, parallel = choose_jobs(args.jobs, work)
    if args.jobs > 1 and len(plan) > 1 and jobs == 1:
        print(f"bake.py: note: --jobs {args.jobs}: baking the {len(plan)} files one after another "
              f"(estimated {serial:.1f} s, against {parallel:.1f} s in {min(args.jobs, len(plan))} "
              f"processes that each start Blender)", file=sys.stderr)
    if jobs > 1:
        files = run_parallel(plan, args, jobs)
    else:
        files = [bake_file(addon, path, out, args, f"[{k + 1}/{len(plan)}] {os.path.basename(path)}")
                 for k, (path, out) in enumerate(plan)]
    return {"version": SUMMARY_VERSION, "tool": "prt-bake", "seconds": time.perf_counter() - t0,
            "jobs": jobs, "files": files}


def main(argv=None) -> int:
    """Entry point for both invocations; returns the exit code."""
    try:
        import bpy

        in_blender = inside_blender()
        options, opened = split_invocation(sys.argv if argv is None else argv, inside_blender=in_blender,
                                           opened_file=bpy.data.filepath if in_blender else "")
        if options and options[0] == "merge":
            args = merge_parser().parse_args(options[1:])
            summary = {"version": SUMMARY_VERSION, "tool": "prt-bake merge", "files": [merge_shards(args)]}
        else:
            args = parse_bake_args(options, opened_file=opened, inside_blender=in_blender)
            summary = run_bake(args)
        if args.json:
            write_json(os.path.abspath(args.json), summary)
        for entry in summary["files"]:
            print(f"baked {entry['input']} → {entry['output']}: {entry['rays']} rays in {entry['seconds']:.1f} s",
                  file=sys.stderr)
        return 0
    except CLIError as exc:
        print(f"bake.py: error: {exc}", file=sys.stderr)
        return exc.code
    except OSError as exc:  # the file system refused a read or write (permissions, full disk)
        print(f"bake.py: error: {exc.strerror or exc}: '{exc.filename}'", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("bake.py: error: interrupted; files already finished are kept, nothing half-written", file=sys.stderr)
        return 130


def run_as_script():
    """What ``-P scripts/bake.py`` and ``python scripts/bake.py`` run: :func:`main`, then exit with
    its code (a zero code lets a Blender executable go on with its command line). The bpy module
    of Blender 4.2 crashes in its own teardown at exit; ``compat.exit_process`` leaves first."""
    code = main()
    if ROOT not in sys.path:
        sys.path.insert(0, ROOT)
    from prt_addon.blender import compat

    if code or compat.exit_crashes():
        compat.exit_process(code)


if __name__ == "__main__":
    run_as_script()
