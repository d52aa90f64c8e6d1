"""What ``scene.prt``'s settings may be and are by default, and how the preview reads them.

One home for the facts that ``properties`` (the panel), ``bake`` (validation) and
``scripts/bake.py`` (the command line) share. No ``bpy`` here.
"""

from __future__ import annotations

from ..core.transfer import KINDS as TRANSFER_KINDS

MAX_ORDER = 32  # the SH core is exact to at least this order
MAX_SAMPLES = 1 << 16
MAX_BOUNCES = 16
#: Distance shells (docs/local_lights.md): 1 is visibility to infinity (classic PRT).
MAX_SHELLS = 8
#: The bake settings and their defaults, in the order the CLI and the report list them.
BAKE_DEFAULTS = {"order": 4, "samples": 256, "transfer": "SHADOWED", "bounces": 2, "seed": 0, "shells": 3,
                 "target": "VERTEX", "texture_size": 1024, "uv_map": "",
                 "texel_density": 0.0}
#: Geometry attributes one EEVEE material can read: a material reading a 15th fails to compile
#: (measured; docs/shading.md).
EEVEE_MAX_ATTRIBUTES = 14
#: Bake targets (issue 13): per-vertex attributes, or per-texel image textures through a UV map.
TARGETS = ("VERTEX", "TEXTURE")
#: ``scene.prt.texture_size``: pixels per side of each object's coefficient tiles.
TEXTURE_SIZE_DEFAULT, MIN_TEXTURE_SIZE, MAX_TEXTURE_SIZE = 1024, 64, 8192
#: ``scene.prt.texel_density`` (texels per metre; 0 = off, every object at ``texture_size``):
#: sizes each object's image from its area (``texture.object_texture_size``).
MAX_TEXEL_DENSITY = 1e6
#: A texture bake whose images and per-texel working arrays would take more bytes than this
#: is refused before any ray (``texture.bake_bytes``).
TEXTURE_MEMORY_CAP = 4 << 30
#: The UV map a texture bake makes (Lightmap Pack) when an object has no usable one.
PRT_UV = "prt_uv"

__all__ = ["TRANSFER_KINDS", "MAX_ORDER", "MAX_SAMPLES", "MAX_BOUNCES", "MAX_SHELLS", "BAKE_DEFAULTS",
           "EEVEE_MAX_ATTRIBUTES", "TARGETS", "TEXTURE_SIZE_DEFAULT", "MIN_TEXTURE_SIZE", "MAX_TEXTURE_SIZE",
           "MAX_TEXEL_DENSITY",
           "TEXTURE_MEMORY_CAP", "PRT_UV", "light_model_and_window", "cpu_for_all"]


def light_model_and_window(scene) -> tuple[str, str]:
    """(``scene.prt.light_model``, ``scene.prt.window`` in lower case); LOCAL/none without settings."""
    prt = getattr(scene, "prt", None)
    model = str(getattr(prt, "light_model", "LOCAL")) if prt is not None else "LOCAL"
    window = str(getattr(prt, "window", "NONE")).lower() if prt is not None else "none"
    return model, window


def cpu_for_all(scene) -> bool:
    """True when ``scene.prt.cpu_preview`` asks for a live CPU preview of every baked object."""
    prt = getattr(scene, "prt", None)
    return bool(getattr(prt, "cpu_preview", False))
