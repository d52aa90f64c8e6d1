"""The extension as a whole: valid manifest, clean register/unregister, a core without bpy."""

import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
import build_extension  # noqa: E402  (scripts/, on sys.path through conftest.py)


def test_manifest_passes_blenders_validator(tmp_path):
    build_extension.validate(build_extension.stage_source(tmp_path / "src"))


def test_validator_rejects_a_broken_manifest(tmp_path):
    # Guard against a validator call that passes whatever it is given.
    staged = build_extension.stage_source(tmp_path / "src")
    manifest = staged / "blender_manifest.toml"
    manifest.write_text(manifest.read_text().replace('tags = ["Lighting"', 'tags = ["NoSuchTag"'))
    with pytest.raises(SystemExit, match="NoSuchTag"):
        build_extension.validate(staged)


def _footprint():
    """Everything registration can leave behind: PRT classes, properties, handlers."""
    import bpy

    handlers = {
        name: len(getattr(bpy.app.handlers, name))
        for name in dir(bpy.app.handlers)
        if isinstance(getattr(bpy.app.handlers, name), list)
    }
    classes = sorted(n for n in dir(bpy.types) if n.startswith("PRT") or "_PT_prt" in n.lower())
    props = sorted(
        (t.__name__, p)
        for t in (bpy.types.Scene, bpy.types.Object, bpy.types.Mesh, bpy.types.Material,
                  bpy.types.Light, bpy.types.WindowManager)
        for p in ("prt",)
        if hasattr(t, p)
    )
    ops = sorted(dir(bpy.ops.prt)) if hasattr(bpy.ops, "prt") else []
    return handlers, classes, props, ops


def test_register_unregister_repeatedly_leaves_nothing(empty_scene):
    import bpy

    import prt_addon

    before = _footprint()
    for _ in range(3):
        prt_addon.register()
        assert hasattr(bpy.types.Scene, "prt")
        assert bpy.context.scene.prt.order == 4
        prt_addon.unregister()
        assert _footprint() == before


def test_scene_settings_are_saved_with_the_file(addon, tmp_path):
    import bpy

    scene = addon
    scene.prt.order = 6
    scene.prt.samples = 64
    scene.prt.transfer = "INTERREFLECTED"
    path = str(tmp_path / "settings.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    settings = bpy.context.scene.prt
    assert (settings.order, settings.samples, settings.transfer) == (6, 64, "INTERREFLECTED")


def test_core_imports_without_bpy():
    core_modules = sorted(m.name for m in pkgutil.iter_modules([str(ROOT / "prt_addon" / "core")]))
    assert "sh" in core_modules
    code = (
        "import sys; sys.modules['bpy'] = None; sys.modules['mathutils'] = None\n"
        f"import importlib\nfor name in {core_modules!r}:\n"
        "    importlib.import_module('prt_addon.core.' + name)\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr


@pytest.mark.parametrize("path", sorted((ROOT / "prt_addon").rglob("*.py")), ids=lambda p: p.name)
def test_package_uses_relative_imports_only(path):
    text = path.read_text()
    assert "import prt_addon" not in text and "from prt_addon" not in text, path
