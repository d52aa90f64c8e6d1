"""Headless batch bake of PRT transfer into .blend files.

With the ``bpy`` module::

    python scripts/bake.py IN.blend [IN2.blend ...] -o OUT_DIR [--order N] [--samples S]
        [--transfer T] [--bounces B] [--seed K] [--objects NAME ...] [--json SUMMARY.json]
        [--jobs K] [--shard i/N] [--in-place] [--no-preview]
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
seed and the receiver's index). Exit codes: 0 done, 1 an input or the bake failed, 2 bad
command line.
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

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TRANSFERS = ("UNSHADOWED", "SHADOWED", "INTERREFLECTED")
SUMMARY_VERSION = 1
SHARD_VERSION = 1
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


def _transfer(text):
    value = text.upper()
    if value not in TRANSFERS:
        raise argparse.ArgumentTypeError(
            f"transfer must be one of {', '.join(TRANSFERS)}, got {text!r}")
    return value


def _shard(text):
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"shard must look like i/N (e.g. 0/4), got {text!r}") from None
    if count < 1 or not 0 <= index < count:
        raise argparse.ArgumentTypeError(f"shard i/N needs N ≥ 1 and 0 ≤ i < N, got {text!r}")
    return index, count


def bake_parser(max_order: int = 32) -> argparse.ArgumentParser:
    p = _Parser(prog="bake.py", description="Bake PRT transfer into .blend files, headless.")
    p.add_argument("inputs", nargs="*", metavar="IN.blend")
    p.add_argument("-o", "--output", metavar="OUT_DIR", help="folder for the baked files")
    p.add_argument("--order", type=_positive_int("order", 1, max_order))
    p.add_argument("--samples", type=_positive_int("samples", 1, 1 << 16))
    p.add_argument("--transfer", type=_transfer)
    p.add_argument("--bounces", type=_positive_int("bounces", 1, 16))
    p.add_argument("--seed", type=_positive_int("seed", 0))
    p.add_argument("--objects", nargs="+", metavar="NAME", help="mesh objects to bake (default: all visible meshes)")
    p.add_argument("--json", metavar="SUMMARY.json", help="write the figures per file and object")
    p.add_argument("--jobs", type=_positive_int("jobs", 1), default=1, help="files baked in parallel processes")
    p.add_argument("--shard", type=_shard, metavar="i/N", help="bake slice i of N of the receivers into a shard file")
    p.add_argument("--in-place", action="store_true", help="overwrite each input with its bake")
    p.add_argument("--no-preview", dest="preview", action="store_false", help="leave the PRT preview off")
    return p


def merge_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bake.py merge", description="Combine the shards of one input into its baked .blend.")
    p.add_argument("shards", nargs="+", metavar="SHARD.npz")
    p.add_argument("-o", "--output", metavar="OUT.blend", required=True)
    p.add_argument("--json", metavar="SUMMARY.json")
    p.add_argument("--no-preview", dest="preview", action="store_false")
    return p


def parse_bake_args(options, *, opened_file: str = "", max_order: int = 32):
    """Parse and check the bake options; raise :class:`CLIError` with one sentence if bad."""
    args = bake_parser(max_order).parse_args(options)
    if not args.inputs and opened_file:
        args.inputs = [opened_file]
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
    if args.json:
        json_path = os.path.abspath(args.json)
        if any(_same_file(json_path, p) for p in inputs):
            raise CLIError(f"--json '{args.json}' would overwrite an input")
        if not os.path.isdir(os.path.dirname(json_path)):
            raise CLIError(f"folder of --json '{args.json}' does not exist")
    return plan


# --------------------------------------------------------------------------- writing


def atomic_write(path: str, write) -> None:
    """Call ``write(tmp_path)`` for a temporary file beside ``path``, then move it into place."""
    folder = os.path.dirname(os.path.abspath(path)) or "."
    os.makedirs(folder, exist_ok=True)
    base, ext = os.path.splitext(os.path.basename(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=f".tmp{ext}", dir=folder)
    os.close(fd)
    try:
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
