"""The artist's path: build the linux zip, install it into an isolated user directory, enable,
bake through the installed module, uninstall.

Each Blender session runs in a subprocess because ``BLENDER_USER_RESOURCES`` must be set before
``bpy`` is imported. The subprocess does not see this repository (no ``prt_addon`` on its path),
and an import hook confines ``embreex`` to the user directory, so the bake really uses the wheel
the zip bundled (or, in the no-embreex run, no embreex at all).
"""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
import build_extension  # noqa: E402  (scripts/, on sys.path through conftest.py)

pytestmark = pytest.mark.slow

SESSION = r'''
import importlib.machinery, json, os, sys

USER = os.environ["BLENDER_USER_RESOURCES"]
MODE = sys.argv[2]  # "bundled": embreex only from the user dir; "none": no embreex at all


class ConfineEmbreex:
    """Import embreex only from the extension's own site-packages (or not at all)."""

    def find_spec(self, name, path=None, target=None):
        if name != "embreex" and not name.startswith("embreex."):
            return None
        if MODE == "none":
            raise ModuleNotFoundError(f"No module named {name!r} (hidden by the test)")
        roots = [p for p in sys.path if p.startswith(USER)] if path is None else list(path)
        spec = importlib.machinery.PathFinder.find_spec(name, roots)
        if spec is None:
            raise ModuleNotFoundError(f"No module named {name!r} in {USER}")
        return spec


sys.meta_path.insert(0, ConfineEmbreex())
assert not any(p.rstrip("/").endswith("main") for p in sys.path)

import bpy  # noqa: E402

out = {}
bpy.ops.wm.read_factory_settings(use_empty=True)
out["install"] = sorted(bpy.ops.extensions.package_install_files(
    filepath=sys.argv[1], repo="user_default", enable_on_install=True))
out["enabled"] = sorted(k for k in bpy.context.preferences.addons.keys() if "prt" in k)
import bl_ext.user_default.prt_addon as pkg  # noqa: E402
from bl_ext.user_default.prt_addon.blender import compat, layout, ui  # noqa: E402

out["package_file"] = pkg.__file__
out["embreex_in_panel"] = ui.embreex_available()
if MODE == "bundled":
    import embreex

    out["embreex_file"] = embreex.__file__

scene = bpy.context.scene
scene.prt.order = 3
scene.prt.samples = 16
bpy.ops.mesh.primitive_grid_add(x_subdivisions=12, y_subdivisions=12, size=4.0)
floor = bpy.context.active_object
bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=(0.0, 0.0, 1.0), segments=12, ring_count=6)
bpy.ops.object.shade_smooth()
bpy.ops.prt.add_light()
floor.select_set(True)
out["bake"] = sorted(bpy.ops.prt.bake(scope="VISIBLE"))
transfer, meta = layout.read_transfer(floor.data)
out["transfer_shape"] = list(transfer.shape)
out["transfer_nonzero"] = bool((transfer != 0).any())
out["last_bake"] = json.loads(scene.prt.last_bake)

repos = bpy.context.preferences.extensions.repos
index = next(i for i, r in enumerate(repos) if r.module == "user_default")
site = os.path.join(USER, "extensions", ".local", "lib", f"python{sys.version_info[0]}.{sys.version_info[1]}",
                    "site-packages")
out["wheels_installed"] = sorted(os.listdir(site)) if os.path.isdir(site) else []
out["uninstall"] = sorted(bpy.ops.extensions.package_uninstall(repo_index=index, pkg_id="prt_addon"))
out["wheels_after"] = sorted(os.listdir(site)) if os.path.isdir(site) else []
out["enabled_after"] = sorted(k for k in bpy.context.preferences.addons.keys() if "prt" in k)
out["operator_after"] = hasattr(bpy.types, "PRT_OT_bake")
out["scene_prop_after"] = hasattr(bpy.types.Scene, "prt")
print("RESULT " + json.dumps(out))
compat.exit_process(0)  # the bpy module of 4.2/4.5 crashes or hangs in its own exit
'''


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    zips = build_extension.build_all(("linux-x64",), build_dir=out.parent / "staged", out_dir=out)
    assert [z.name for z in zips] == ["prt_addon-0.1.0-linux_x64.zip"]
    return zips[0]


def _session(tmp_path, zip_path, mode):
    user = tmp_path / "user"
    script = tmp_path / "session.py"
    script.write_text(SESSION)
    env = {k: v for k, v in os.environ.items() if k not in {"PYTHONPATH", "BLENDER_USER_RESOURCES"}}
    env["BLENDER_USER_RESOURCES"] = str(user)
    result = subprocess.run([sys.executable, str(script), str(zip_path), mode], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=300)
    lines = [line for line in result.stdout.splitlines() if line.startswith("RESULT ")]
    assert result.returncode == 0 and lines, f"{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return json.loads(lines[-1][len("RESULT "):]), user, result


def test_every_platform_zip_is_built_and_validated(tmp_path):
    zips = build_extension.build_all(tuple(build_extension.PLATFORMS), build_dir=tmp_path / "staged",
                                     out_dir=tmp_path / "dist")
    assert sorted(z.name for z in zips) == sorted(
        f"prt_addon-0.1.0-{p.replace('-', '_')}.zip" for p in build_extension.PLATFORMS)
    for path in zips:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
        wheels = [n for n in names if n.startswith("wheels/")]
        assert len(wheels) == 2 and {"cp311", "cp313"} == {w.split("-")[2] for w in wheels}
        assert not any(n.startswith(("tests/", "scripts/", "docs/")) or "__pycache__" in n for n in names)
        assert "blender_manifest.toml" in names and "__init__.py" in names


def test_manifest_lists_wheels_above_the_build_table():
    text = build_extension.manifest_with_wheels(
        'id = "x"\n\n# comment\n[build]\npaths = []\n', ["./wheels/a.whl"], ["linux-x64"])
    head, _, tail = text.partition("[build]")
    assert 'platforms = ["linux-x64"]' in head and '"./wheels/a.whl"' in head
    assert "# comment" in head and "paths = []" in tail


def test_installed_zip_enables_bakes_with_the_bundled_embreex_and_uninstalls(tmp_path, linux_zip):
    out, user, _ = _session(tmp_path, linux_zip, "bundled")
    assert out["install"] == ["FINISHED"]
    assert out["enabled"] == ["bl_ext.user_default.prt_addon"]
    assert out["package_file"].startswith(str(user / "extensions" / "user_default" / "prt_addon"))
    assert out["embreex_file"].startswith(str(user / "extensions" / ".local"))  # the bundled wheel
    assert out["embreex_in_panel"] is True
    assert out["bake"] == ["FINISHED"]
    assert out["transfer_nonzero"] and out["transfer_shape"][1] == 9
    assert out["last_bake"]["backend"] == "embreex"
    assert out["uninstall"] == ["FINISHED"]
    assert out["enabled_after"] == [] and not out["operator_after"] and not out["scene_prop_after"]
    assert not (user / "extensions" / "user_default" / "prt_addon").exists()
    assert "embreex" in out["wheels_installed"] and out["wheels_after"] == []  # the wheel goes too


def test_without_embreex_the_installed_addon_bakes_with_bvhtree_and_says_so(tmp_path, linux_zip):
    out, _user, _ = _session(tmp_path, linux_zip, "none")
    assert out["embreex_in_panel"] is False  # the panel shows the BVHTree note
    assert out["bake"] == ["FINISHED"]
    assert out["last_bake"]["backend"] == "bvhtree"
    assert any("BVHTree" in note for note in out["last_bake"]["notes"])
    assert out["transfer_nonzero"]
    assert out["uninstall"] == ["FINISHED"]
