"""Scene settings at ``scene.prt`` (saved with the .blend file)."""

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import handlers, preview
from .settings import (BAKE_DEFAULTS, MAX_BOUNCES, MAX_ORDER, MAX_SAMPLES, MAX_SHELLS, MAX_TEXEL_DENSITY,
                       MAX_TEXTURE_SIZE, MIN_TEXTURE_SIZE, PRT_UV, TEXTURE_SIZE_DEFAULT)


def _preview_update(self, context):
    preview.set_enabled(self.id_data, self.preview)


def _shading_update(self, context):
    """A setting the preview reads changed: bring the preview up to date (no-op when off)."""
    handlers.sync(self.id_data)


#: The bake targets, as Cycles' bake Target (the scene's setting; an object adds "Scene").
TARGET_ITEMS = (
    ("VERTEX", "Color Attributes", "Per vertex, in mesh attributes: detail follows the mesh density"),
    ("TEXTURE", "Image Textures",
     "Per texel of a float image through a UV map: shadows independent of the mesh density, "
     "and any order on EEVEE's GPU path"),
)


class PRTSceneSettings(bpy.types.PropertyGroup):
    order: IntProperty(
        name="Order",
        description=(
            "SH order n (number of bands); n² coefficients per vertex. Higher orders hold "
            "sharper shadows but cost more storage and per-frame work. Order 4 (16 coefficients) "
            "fits EEVEE's attribute limit with room to spare"
        ),
        default=BAKE_DEFAULTS["order"],
        min=1,
        max=MAX_ORDER,
    )
    samples: IntProperty(
        name="Samples",
        description=(
            "Rays per receiving vertex for shadowed and interreflected transfer. Noise falls "
            "as 1/sqrt(samples); bake time grows linearly"
        ),
        default=BAKE_DEFAULTS["samples"],
        min=1,
        max=MAX_SAMPLES,
    )
    transfer: EnumProperty(
        name="Transfer",
        description="What the bake captures",
        items=(
            ("UNSHADOWED", "Unshadowed", "Clamped cosine only: exact, no rays, no shadows"),
            ("SHADOWED", "Shadowed", "Soft shadows from every visible mesh, by ray casts"),
            ("INTERREFLECTED", "Interreflected", "Shadows plus diffuse bounce light between surfaces"),
        ),
        default=BAKE_DEFAULTS["transfer"],
    )
    bounces: IntProperty(
        name="Bounces",
        description="Diffuse bounces for interreflected transfer (stops early when a bounce adds almost nothing)",
        default=BAKE_DEFAULTS["bounces"],
        min=1,
        max=MAX_BOUNCES,
    )
    shells: IntProperty(
        name="Shells",
        description=(
            "Distance shells of the shadowed transfer: how far occluders are counted, so a Point "
            "light is shadowed only by what lies between it and the surface (a lamp inside a room "
            "is not shadowed by the wall behind it). 1 = visibility to infinity, the classic PRT. "
            "Only the Local light model's Point lights use them (Sun, World and the Distant model "
            "read the infinite shell), but they are baked whatever the model, so it can be "
            "switched after the bake. Each shell beyond the first stores as much as the transfer "
            "itself (EEVEE reads 14 attributes: order 4 with 3 shells fits, higher orders use the "
            "CPU preview)"
        ),
        default=BAKE_DEFAULTS["shells"],
        min=1,
        max=MAX_SHELLS,
    )
    target: EnumProperty(
        name="Target",
        description="Where the bake is stored, as Cycles' bake Target (an object may override it)",
        items=TARGET_ITEMS,
        default="VERTEX",
    )
    texture_size: IntProperty(
        name="Texture Size",
        description=(
            "Pixels per side of each object's coefficient tiles (Image Textures target); an image "
            "holds ceil(order²/4) tiles of this size plus a gutter"
        ),
        default=TEXTURE_SIZE_DEFAULT,
        min=MIN_TEXTURE_SIZE,
        max=MAX_TEXTURE_SIZE,
    )
    texel_density: FloatProperty(
        name="Texel Density",
        description=(
            "Texels per metre (Image Textures target): each object's tiles get the smallest size, "
            "a multiple of 4 and at least 64, that gives this density over its surface through its "
            "UV map, size = ceil(density × sqrt(world area / UV area)), never above Texture Size. "
            "0: every object at Texture Size"
        ),
        default=BAKE_DEFAULTS["texel_density"],
        min=0.0,
        max=MAX_TEXEL_DENSITY,
        soft_max=1024.0,
    )
    uv_map: StringProperty(
        name="UV Map",
        description=(
            f"UV map the Image Textures target bakes through. Empty: '{PRT_UV}' if the object has "
            f"one, else its active UV map when that has no overlaps, else a new '{PRT_UV}' made "
            "by Lightmap Pack (a UV map you made is never edited)"
        ),
        default="",
    )
    make_uv: BoolProperty(
        name="Make prt_uv",
        description=(
            f"Image Textures: when an object has no usable UV map, add '{PRT_UV}' to it by Lightmap "
            "Pack (off: such an object is refused)"
        ),
        default=True,
    )
    light_model: EnumProperty(
        name="Light Model",
        description="How Point lights are projected to SH",
        items=(
            ("LOCAL", "Local", "Evaluate each sphere light at every shading point (exact for sphere lights)"),
            ("DISTANT", "Distant", "Classic PRT: one projection per object per frame at its centre"),
        ),
        default="LOCAL",
        update=_shading_update,
    )
    window: EnumProperty(
        name="Window",
        description=(
            "Per-band ringing suppression of the lights' SH: removes the negative lobes a small "
            "light has at low order, but blurs it (the error report measures it as a net loss, "
            "so it is off by default)"
        ),
        items=(
            ("NONE", "None", "Exact band-limited lights"),
            ("HANNING", "Hanning", "σ_l = (1 + cos(π l / n)) / 2"),
            ("LANCZOS", "Lanczos", "σ_l = sinc(l / n)"),
        ),
        default="NONE",
        update=_shading_update,
    )
    cpu_preview: BoolProperty(
        name="CPU Preview",
        description=(
            "Also write the PRT shading into the colour attribute 'prt_shaded' of every baked "
            "object, kept live (for Solid mode, exports and orders above EEVEE's limit)"
        ),
        default=False,
        update=_shading_update,
    )
    seed: IntProperty(
        name="Seed",
        description="Random seed of the ray directions; the same seed gives a bit-identical bake",
        default=BAKE_DEFAULTS["seed"],
        min=0,
    )
    export_gltf: BoolProperty(
        name="PRT Transfer",
        description=(
            "File › Export › glTF 2.0 adds the baked PRT transfer as _PRT_* vertex attributes, the "
            "lights' radius and power, the World's SH and the metadata in extras (docs/export.md)"
        ),
        default=True,
    )
    preview: BoolProperty(
        name="PRT Preview",
        description="Baked objects' materials output the PRT shading, in every render engine",
        default=False,
        update=_preview_update,
    )
    last_bake: StringProperty(
        name="Last Bake",
        description="Figures of the last bake (JSON)",
        default="",
    )


class PRTObjectSettings(bpy.types.PropertyGroup):
    exclude: BoolProperty(
        name="Exclude from Bake All",
        description=(
            "Bake All Visible skips this object (it keeps any bake it has). It still casts "
            "shadows on the others while it is visible"
        ),
        default=False,
    )
    target: EnumProperty(
        name="Target",
        description="Where this object's bake is stored",
        items=(("SCENE", "Scene", "The scene's bake target"),) + TARGET_ITEMS,
        default="SCENE",
    )
    texture_size: IntProperty(
        name="Texture Size",
        description=(
            "This object's own pixels per side of its coefficient tiles (Image Textures target), "
            f"{MIN_TEXTURE_SIZE} to {MAX_TEXTURE_SIZE}, whatever the scene's Texture Size and Texel "
            "Density say. 0: from the scene"
        ),
        default=0,
        min=0,
        max=MAX_TEXTURE_SIZE,
    )


CLASSES = (PRTSceneSettings, PRTObjectSettings)


def register():
    bpy.types.Scene.prt = PointerProperty(type=PRTSceneSettings)
    bpy.types.Object.prt = PointerProperty(type=PRTObjectSettings)


def unregister():
    del bpy.types.Object.prt
    del bpy.types.Scene.prt
