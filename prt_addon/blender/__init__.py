"""The thin Blender layer: properties, operators, panels, node trees and handlers.

Each module listed in ``_MODULES`` may define ``CLASSES`` (registered in order, unregistered in
reverse) and optional ``register()`` / ``unregister()`` hooks run after / before its classes.
"""

import importlib

import bpy

_MODULES = (
    "properties",
    "scene_lights",
    "preview",
    "handlers",
    "operators",
    "ui",
    "export_gltf",
)


def _modules():
    return [importlib.import_module(f"{__package__}.{name}") for name in _MODULES]


def register():
    for module in _modules():
        for cls in getattr(module, "CLASSES", ()):
            bpy.utils.register_class(cls)
        hook = getattr(module, "register", None)
        if hook is not None:
            hook()


def unregister():
    for module in reversed(_modules()):
        hook = getattr(module, "unregister", None)
        if hook is not None:
            hook()
        for cls in reversed(getattr(module, "CLASSES", ())):
            if getattr(cls, "is_registered", False):
                bpy.utils.unregister_class(cls)
