"""PRT for Blender: precomputed radiance transfer baked into mesh attributes.

The package is both the installed extension and an importable library. ``prt_addon.core`` is
pure numpy (no ``bpy``); the Blender layer in ``prt_addon.blender`` is imported only by
``register()`` so that the core works outside Blender.
"""

bl_info = {  # read only by legacy add-on loaders; the extension manifest is authoritative
    "name": "PRT for Blender",
    "blender": (4, 2, 0),
    "category": "Lighting",
}


def register():
    from . import blender

    blender.register()


def unregister():
    from . import blender

    blender.unregister()
