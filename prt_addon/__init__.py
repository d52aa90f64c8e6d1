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


class glTF2ExportUserExtension:  # noqa: N801 - the name Blender's glTF exporter looks up
    """File › Export › glTF 2.0 with the PRT transfer: the exporter calls these hooks for every
    enabled add-on that has this class (``blender.export_gltf.GltfExportHook``)."""

    def __init__(self):
        from .blender.export_gltf import GltfExportHook

        self._hook = GltfExportHook()

    def pre_export_hook(self, export_settings):
        self._hook.pre_export_hook(export_settings)

    def post_export_hook(self, export_settings):
        self._hook.post_export_hook(export_settings)
