"""What differs between the Blender releases of the matrix (4.2 LTS, 4.5 LTS, 5.0, 5.3), handled
in ``prt_addon.blender.compat`` and checked here on whichever release runs the suite."""

import os
import subprocess
import sys

import bpy
import numpy as np
import pytest

from prt_addon.blender import compat

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_new_materials_and_worlds_have_node_trees_on_every_release(empty_scene):
    mat = compat.new_material("m")
    assert mat.node_tree is not None and compat.uses_nodes(mat)
    assert any(n.type == "BSDF_PRINCIPLED" for n in mat.node_tree.nodes)
    world = compat.new_world("w")
    assert world.node_tree is not None and any(n.type == "BACKGROUND" for n in world.node_tree.nodes)


def test_node_tree_is_made_on_demand_and_left_alone_when_present(empty_scene):
    mat = bpy.data.materials.new("plain")  # 4.x: no tree yet; 5.x: a tree already
    tree = compat.node_tree(mat)
    assert tree is not None and compat.node_tree(mat) == tree


def test_default_world_gives_a_background_on_a_factory_empty_file(empty_scene):
    world = compat.default_world(empty_scene)
    assert empty_scene.world == world and compat.uses_nodes(world)
    background = [n for n in world.node_tree.nodes if n.type == "BACKGROUND"]
    assert len(background) == 1 and background[0].outputs["Background"].is_linked
    assert compat.default_world(empty_scene) == world  # idempotent, no second World or node


def test_soft_falloff_is_set_where_the_release_has_it(empty_scene):
    light = bpy.data.lights.new("L", "POINT")
    if not compat.has_soft_falloff(light):
        assert compat.set_soft_falloff(light, True) is False and compat.soft_falloff(light) is False
        pytest.skip(f"Blender {bpy.app.version_string} has no Soft Falloff (added in 4.0)")
    for value in (True, False):
        assert compat.set_soft_falloff(light, value) and compat.soft_falloff(light) is value


def test_eevee_engine_id_is_one_this_release_accepts(empty_scene):
    engine = compat.eevee_engine()
    empty_scene.render.engine = engine
    assert empty_scene.render.engine == engine and compat.engine_is_eevee(engine)
    expected = "BLENDER_EEVEE" if compat.version_at_least(5) else "BLENDER_EEVEE_NEXT"
    assert engine == expected


def test_scenes_uses_the_same_engine_id():
    import scenes

    assert scenes.eevee_engine() == compat.eevee_engine()


def test_extensions_api_is_there_from_4_2():
    assert compat.has_extensions_api()
    assert hasattr(bpy.ops.extensions, "package_install_files")


def test_numpy_matches_the_release():
    # Blender ≤ 5.0 ships numpy 1.26, 5.1+ numpy 2.x; the add-on runs on both.
    assert compat.numpy_major() == (2 if compat.version_at_least(5, 1) else 1)
    grid = np.meshgrid(np.arange(2.0), np.arange(2.0), indexing="ij")  # a tuple in numpy 2
    points = np.stack([*grid, np.zeros((2, 2))], -1)
    assert points.shape == (2, 2, 3)


REGISTER_AND_EXIT = """
import sys
sys.path.insert(0, {root!r})
import bpy
import prt_addon
prt_addon.register()  # left registered, as after `-P scripts/bake.py`
print("registered", flush=True)
{tail}
"""


def _run(tail, timeout=120):
    code = REGISTER_AND_EXIT.format(root=ROOT, tail=tail)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("code", [0, 3])
def test_exit_process_leaves_cleanly_with_the_code_after_the_add_on_ran(code):
    done = _run(f"from prt_addon.blender import compat\ncompat.exit_process({code})")
    assert done.returncode == code, done.stderr
    assert "registered" in done.stdout  # flushed before leaving


def test_a_plain_exit_after_the_add_on_ran_is_clean_only_where_compat_says_so():
    from prt_addon.blender import compat

    try:
        done = _run("", timeout=30)
        code = done.returncode
    except subprocess.TimeoutExpired:
        code = "hang"
    if compat.exit_crashes():  # 4.2 segfaults (−11), 4.5 hangs: compat.exit_process is needed
        assert code != 0
    else:
        assert code == 0
