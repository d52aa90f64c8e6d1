"""Shared fixtures. Tests run headless against the ``bpy`` module in one process."""

import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = os.path.join(ROOT, "scripts")  # the shared scene builders (scenes.py) and the tools
for _path in (SCRIPTS, ROOT):
    if _path not in sys.path:
        sys.path.insert(0, _path)


@pytest.fixture
def empty_scene():
    """A factory-empty Blender file (World zeroed is up to the test); returns the scene."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


@pytest.fixture
def addon(empty_scene):
    """The add-on registered on an empty file; unregistered afterwards."""
    import prt_addon

    prt_addon.register()
    try:
        yield empty_scene
    finally:
        prt_addon.unregister()


def pytest_sessionfinish(session, exitstatus):
    session.config.stash[_EXIT_STATUS] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """Leave with pytest's own status where the bpy module crashes at exit (Blender 4.2; see
    ``compat.exit_crashes``), after pytest has printed and written everything."""
    if "bpy" in sys.modules:
        from prt_addon.blender import compat

        if compat.exit_crashes():
            compat.exit_process(config.stash.get(_EXIT_STATUS, 0))


_EXIT_STATUS = pytest.StashKey[int]()
