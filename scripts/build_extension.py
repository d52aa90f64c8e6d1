"""Build and validate the extension zip(s) with Blender's own ``blender_ext.py``.

The repository keeps ``blender_manifest.toml`` at its top level beside the ``prt_addon/``
package; an extension wants both in one folder, so the source is staged first. Then the embreex
wheels for every supported platform and Python (cp311 for Blender 4.2–5.0, cp313 for 5.1+) are
downloaded with pip into ``wheels/`` of the staged source and listed in its manifest
(``wheels = [...]``, ``platforms = [...]``); ``blender_ext.py build --split-platforms`` makes one
zip per platform, each zip is validated, and the zips land in ``dist/``. numpy is not bundled:
Blender ships it.

    python scripts/build_extension.py                      # all four platforms
    python scripts/build_extension.py --platform linux-x64 # one platform
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "prt_addon"
MANIFEST = ROOT / "blender_manifest.toml"
DIST = ROOT / "dist"
WHEEL_CACHE = ROOT / "build" / "wheels"

EMBREEX = "embreex==4.4.0.post1"
PYTHONS = ("3.11", "3.13")
# Blender platform → pip platform tags that embreex 4.4.0.post1's wheels carry (pip does not
# widen --platform to older compatible tags, so the tags are listed).
PLATFORMS = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_13_0_arm64", "macosx_12_0_arm64", "macosx_11_0_arm64"),
    "macos-x64": ("macosx_13_0_x86_64", "macosx_12_0_x86_64", "macosx_10_9_x86_64"),
}


def blender_ext_cli() -> Path:
    """Path of ``blender_ext.py`` inside the installed bpy wheel."""
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise SystemExit("error: the bpy module is not installed (run `make venv`)")
    hits = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not hits:
        raise SystemExit("error: blender_ext.py was not found inside the bpy wheel")
    return hits[-1]


def valid_tags_file() -> Path:
    """Blender's own list of extension tags (what Blender passes to the tool when it runs it)."""
    hits = sorted(blender_ext_cli().parents[3].glob("modules/_bpy_internal/extensions/tags.py"))
    if not hits:
        raise SystemExit("error: Blender's tags list was not found inside the bpy wheel")
    return hits[-1]


def stage_source(dest: Path) -> Path:
    """Copy the package and the manifest into ``dest`` (emptied first); return ``dest``."""
    dest = Path(dest)
    if dest.exists():
        shutil.rmtree(dest)
    shutil.copytree(PACKAGE, dest, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copy2(MANIFEST, dest / "blender_manifest.toml")
    return dest


def run_blender_ext(*args: str) -> subprocess.CompletedProcess:
    """Run ``blender_ext.py`` with this Python; output captured as text."""
    return subprocess.run(
        [sys.executable, str(blender_ext_cli()), *args], capture_output=True, text=True
    )


def validate(path: Path) -> None:
    """Validate a staged source folder or a built zip; raise SystemExit with the tool's words."""
    result = run_blender_ext("validate", "--valid-tags", str(valid_tags_file()), str(path))
    if result.returncode != 0:
        raise SystemExit(f"error: {path} does not validate:\n{result.stdout}{result.stderr}")


def download_wheels(platform: str, python: str, cache: Path = WHEEL_CACHE) -> Path:
    """The embreex wheel for a Blender ``platform`` and ``python`` ("3.11"), downloaded once."""
    target = Path(cache) / platform / python
    hits = sorted(target.glob("embreex-*.whl"))
    if not hits:
        target.mkdir(parents=True, exist_ok=True)
        tags = [arg for tag in PLATFORMS[platform] for arg in ("--platform", tag)]
        result = subprocess.run(
            [sys.executable, "-m", "pip", "download", EMBREEX, "--only-binary=:all:", "--no-deps",
             *tags, "--python-version", python, "--dest", str(target), "--quiet"],
            capture_output=True, text=True,
        )
        hits = sorted(target.glob("embreex-*.whl"))
        if result.returncode != 0 or not hits:
            raise SystemExit(
                f"error: pip could not download {EMBREEX} for {platform}, Python {python}:\n"
                f"{result.stdout}{result.stderr}")
    if len(hits) != 1:
        raise SystemExit(f"error: {target} holds {len(hits)} embreex wheels, expected one")
    return hits[0]


def manifest_with_wheels(text: str, wheels: list[str], platforms: list[str]) -> str:
    """``text`` with top-level ``platforms`` and ``wheels`` lists (before the first table).

    TOML keys after a ``[table]`` header belong to that table, so the lists go above it.
    """
    text = re.sub(r"(?m)^(platforms|wheels)\s*=.*$\n?", "", text)
    block = "platforms = [{}]\nwheels = [\n{}]\n\n".format(
        ", ".join(f'"{p}"' for p in platforms), "".join(f'  "{w}",\n' for w in wheels))
    table = re.search(r"(?m)^(?:#.*\n)*\[", text)  # the first table and the comment above it
    at = table.start() if table else len(text)
    return text[:at] + block + text[at:]


def add_wheels(staged: Path, platforms, cache: Path = WHEEL_CACHE) -> list[Path]:
    """Copy the wheels for ``platforms`` into ``staged/wheels`` and list them in its manifest."""
    wheel_dir = Path(staged) / "wheels"
    wheel_dir.mkdir(exist_ok=True)
    copied = []
    for platform in platforms:
        for python in PYTHONS:
            wheel = download_wheels(platform, python, cache)
            copied.append(Path(shutil.copy2(wheel, wheel_dir / wheel.name)))
    manifest = Path(staged) / "blender_manifest.toml"
    manifest.write_text(manifest_with_wheels(
        manifest.read_text(), [f"./wheels/{w.name}" for w in copied], list(platforms)))
    return copied


def build(staged: Path, out_dir: Path) -> list[Path]:
    """``blender_ext.py build --split-platforms`` of ``staged`` into ``out_dir``; the zips made."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    started = time.time() - 1.0  # file mtimes may be coarser than the clock
    result = run_blender_ext("build", "--source-dir", str(staged), "--output-dir", str(out_dir),
                             "--split-platforms", "--valid-tags", str(valid_tags_file()))
    if result.returncode != 0:
        raise SystemExit(f"error: blender_ext.py build failed:\n{result.stdout}{result.stderr}")
    made = sorted(p for p in out_dir.glob("*.zip") if p.stat().st_mtime >= started)
    if not made:
        raise SystemExit(f"error: blender_ext.py build wrote no zip:\n{result.stdout}{result.stderr}")
    return made


def build_all(platforms=tuple(PLATFORMS), build_dir: Path = ROOT / "build" / "extension",
              out_dir: Path = DIST, cache: Path = WHEEL_CACHE) -> list[Path]:
    """Stage, add wheels, build one zip per platform, validate each; return the zips."""
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown:
        raise SystemExit(f"error: unknown platform(s) {unknown}; choose from {sorted(PLATFORMS)}")
    staged = stage_source(build_dir)
    add_wheels(staged, platforms, cache)
    validate(staged)
    out_dir = Path(out_dir)
    for old in out_dir.glob("*.zip") if out_dir.exists() else ():
        old.unlink()
    zips = build(staged, out_dir)
    for path in zips:
        validate(path)
    return zips


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--validate-only", action="store_true", help="stage and validate the source, build nothing")
    parser.add_argument("--build-dir", type=Path, default=ROOT / "build" / "extension")
    parser.add_argument("--platform", action="append", choices=sorted(PLATFORMS),
                        help="build only this platform (repeatable); default: all four")
    parser.add_argument("--out-dir", type=Path, default=DIST, help="where the zips go (emptied of zips first)")
    args = parser.parse_args(argv)
    if args.validate_only:
        staged = stage_source(args.build_dir)
        validate(staged)
        print(f"validated {staged}")
        return 0
    zips = build_all(tuple(args.platform or PLATFORMS), args.build_dir, args.out_dir)
    for path in zips:
        print(f"built and validated {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
