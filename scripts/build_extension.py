"""Build and validate the extension zip(s) with Blender's own ``blender_ext.py``.

The repository keeps ``blender_manifest.toml`` at its top level beside the ``prt_addon/``
package; an extension wants both in one folder, so the source is staged first.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "prt_addon"
MANIFEST = ROOT / "blender_manifest.toml"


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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--validate-only", action="store_true", help="stage and validate the source, build nothing")
    parser.add_argument("--build-dir", type=Path, default=ROOT / "build" / "extension")
    args = parser.parse_args(argv)
    staged = stage_source(args.build_dir)
    validate(staged)
    print(f"validated {staged}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
