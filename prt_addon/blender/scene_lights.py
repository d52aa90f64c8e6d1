"""The scene's own lights and World → core light descriptions (``core/lights.py``).

What counts (so a Cycles or EEVEE render of the same scene is the reference):

* **Point** lights that are visible in the view layer (``visible_get``) and not disabled for
  renders (``hide_render``): a sphere light at the object's world-space location, radius
  ``shadow_soft_size``, power ``energy`` [W], colour ``color``. Radius 0 is the point limit.
  *Shadow* off (``use_shadow``): ``SphereLight.shadow`` False, shaded LOCAL with the unshadowed
  transfer (Point and Spot lights; slot kinds ``U``/``V``).
  **Soft Falloff** (on by default since Blender 4) is modelled: Cycles then lights like a disk
  of radius r facing the receiver, i.e. the cap ``tan α = r/d`` (measured against Cycles: 0.1 %
  at 2 m and 0.24 % at 0.7 m from a 0.5 m light, where the sphere model is 4 % and 11 % off).
* **Sun** lights (same visibility rule): direction = the object's world +Z (a Sun shines down
  its local −Z), strength ``energy`` [W/m²], angular diameter ``angle``.
* **Spot** lights (same visibility rule): a Point light (same position, radius, power, colour
  and Soft Falloff conventions, measured in docs/light_types.md) times its cone about the
  object's world −Z, ``spot_size`` (full angle) and ``spot_blend`` (``core.lights.spot_cone``).
  They take a Point-light slot (in ``spheres``); :attr:`SceneLights.spot_mask` says which.
* **Area** lights (Square, Rectangle, Disk, Ellipse; same visibility rule): ``core.light_shapes.AreaLight``
  from ``matrix_world`` (scale included), ``shape``, ``size``, ``size_y``, power, colour and
  ``spread``, radiance ``c·P/(π A)``, emitting towards −Z. LOCAL: a slot shaded by the equivalent
  cap of its 8-vertex polygon (``core.lights.area_local_sh``), spread taken as 180° (a narrower
  spread is named in the notes); DISTANT: the exact polygon SH at each object's centre.
* The **World**, exactly: its Background node's Color × Strength when both are unlinked; an
  Environment Texture (equirectangular image, optionally behind a Mapping node that only rotates)
  projected to SH. **Any other World** (Sky Texture, gradients, mixes, a linked Strength, other
  projections) is rendered alone by Cycles into an equirectangular image and projected with exact
  solid angles (``world_render``). No World, or an output with nothing linked: black. A strength
  or result that is not finite or reaches ``AMPLITUDE_MAX`` leaves the World out with a note.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from mathutils import Euler

from ..core import lights as core_lights
from . import compat, world_render

ENV_MAX_WIDTH = 512  # larger environment images are box-filtered down before projection

_env_cache: dict = {}


@dataclass
class SceneLights:
    """Light descriptions of one scene at one SH order."""

    order: int
    spheres: list = field(default_factory=list)  # core SphereLight, in sphere_names order
    sphere_names: list = field(default_factory=list)  # object names (driver targets)
    suns: list = field(default_factory=list)
    world: np.ndarray | None = None  # (n², 3) or None
    notes: list = field(default_factory=list)

    @property
    def slot_kinds(self) -> str:
        """One letter per ``spheres`` slot: ``P`` Point, ``S`` Spot (a cone), ``A`` Area; ``U`` and
        ``V`` a Point and a Spot with *Shadow* off (shaded with the unshadowed transfer)."""
        return "".join("A" if core_lights.is_area(s) else ("S" if s.shadow else "V") if s.spot_axis is not None
                       else "P" if s.shadow else "U" for s in self.spheres)

    def distant(self) -> np.ndarray:
        """Sun + World coefficients (n², 3): what every shading point shares."""
        return core_lights.project_distant(self.order, (), self.suns, self.world)


def _counts(ob, view_layer) -> bool:
    try:
        visible = ob.visible_get(view_layer=view_layer) if view_layer is not None else ob.visible_get()
    except (RuntimeError, TypeError):
        visible = not ob.hide_get() and not ob.hide_viewport
    return bool(visible) and not ob.hide_render


def light_objects(scene, view_layer=None):
    """Light objects of ``scene`` that count (visible, enabled), sorted by name."""
    if view_layer is None:
        view_layer = scene.view_layers[0] if len(scene.view_layers) else None
    obs = [ob for ob in scene.objects if ob.type == "LIGHT" and _counts(ob, view_layer)]
    return sorted(obs, key=lambda ob: ob.name)


def evaluated(ob, depsgraph=None):
    """``ob`` as evaluated in ``depsgraph`` (a render's own depsgraph during an animation
    render, where the original's ``matrix_world`` is not updated), or ``ob`` itself."""
    return ob.evaluated_get(depsgraph) if depsgraph is not None else ob


def sphere_light(ob) -> core_lights.SphereLight:
    data = ob.data
    return core_lights.SphereLight(
        position=np.array(ob.matrix_world.translation, dtype=np.float64),
        radius=float(data.shadow_soft_size),
        power=float(data.energy),
        color=np.array(data.color[:3], dtype=np.float64),
        name=ob.name,
        soft_falloff=compat.soft_falloff(data),
        shadow=bool(getattr(data, "use_shadow", True)),
    )


def spot_light(ob) -> core_lights.SphereLight:
    """A Spot: the Point light's sphere plus its cone about the object's world −Z."""
    z = np.array(ob.matrix_world.to_3x3().col[2], dtype=np.float64)
    return replace(sphere_light(ob), spot_axis=-z, spot_size=float(ob.data.spot_size),
                   spot_blend=float(ob.data.spot_blend))


def area_light(ob):
    from ..core.light_shapes import AreaLight

    data = ob.data
    return AreaLight(matrix_world=np.array(ob.matrix_world, dtype=np.float64), shape=data.shape,
                     size=float(data.size), size_y=float(data.size_y), power=float(data.energy),
                     color=np.array(data.color[:3], dtype=np.float64), spread=float(getattr(data, "spread", math.pi)),
                     name=ob.name)


def sun_light(ob) -> core_lights.SunLight:
    data = ob.data
    z = np.array(ob.matrix_world.to_3x3().col[2], dtype=np.float64)
    return core_lights.SunLight(
        direction=z,
        angle=float(data.angle),
        strength=float(data.energy),
        color=np.array(data.color[:3], dtype=np.float64),
        name=ob.name,
    )


def collect(scene, order: int, view_layer=None, depsgraph=None) -> SceneLights:
    """Every PRT light of ``scene`` at SH ``order`` (see module docstring for what counts).

    With ``depsgraph`` the lights' transforms and values are read from their evaluated copies.
    """
    out = SceneLights(order=int(order))
    for original in light_objects(scene, view_layer):
        ob = evaluated(original, depsgraph)
        kind = ob.data.type
        try:
            if kind in ("POINT", "SPOT", "AREA"):
                out.spheres.append({"POINT": sphere_light, "SPOT": spot_light, "AREA": area_light}[kind](ob))
                if kind == "AREA" and out.spheres[-1].spread < math.pi - 1e-6:
                    out.notes.append(f"Area light '{ob.name}': its spread of {math.degrees(out.spheres[-1].spread):.0f}° "
                                     f"is shaded as 180° by the Local preview (Distant projects it exactly).")
                out.sphere_names.append(original.name)
            elif kind == "SUN":
                out.suns.append(sun_light(ob))
            else:
                out.notes.append(f"{kind.title()} light '{ob.name}' is not a PRT light (only Point, Spot, "
                                 f"Area and Sun lights and the World are); it is left out of the preview.")
        except ValueError as exc:
            out.notes.append(f"Light '{ob.name}' is left out: {exc}.")
    out.world = world_sh(scene.world, order, out.notes)
    return out


# --------------------------------------------------------------------------- World


def _background(world):
    tree = getattr(world, "node_tree", None)
    if tree is None:
        return None
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld"]
    output = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    if output is None:
        return None
    surface = output.inputs.get("Surface")
    if surface is None or not surface.is_linked:
        return None
    return surface.links[0].from_node


def _rgb_socket(socket) -> np.ndarray:
    return np.array(socket.default_value[:3], dtype=np.float64)


def world_sh(world, order: int, notes: list | None = None) -> np.ndarray | None:
    """The World's radiance as SH (n², 3), or ``None`` when it is black, absent or unusable.

    Exact for a constant Background and a plain equirectangular Environment Texture (optionally
    behind a rotating Mapping node); any other node tree is rendered by Cycles and projected
    (``world_render``). A strength or result that is not finite, or reaches
    ``core.lights.AMPLITUDE_MAX``, leaves the World out with a note naming it.
    """
    notes = notes if notes is not None else []
    if world is None:
        return None
    if not compat.uses_nodes(world):  # 4.x with Use Nodes off: the World's plain colour
        return _checked(world, lambda: core_lights.world_sh(np.array(world.color[:3]), 1.0, order), notes)
    bg = _background(world)
    if bg is None:
        return None
    strength = 1.0
    if bg.bl_idname == "ShaderNodeBackground" and not bg.inputs["Strength"].is_linked:
        strength = float(bg.inputs["Strength"].default_value)  # < 0 subtracts, as in Cycles
        if not math.isfinite(strength) or abs(strength) >= core_lights.AMPLITUDE_MAX:
            notes.append(f"World '{world.name}': its Background strength {strength:g} is not a usable number "
                         f"(finite, below {core_lights.AMPLITUDE_MAX:g}); the World is left out of the preview.")
            return None
    exact = _checked(world, lambda: _exact_world(world, bg, order, strength, notes), notes)
    if exact is not _RENDER:
        return exact
    if _uses_light_path(world.node_tree):
        notes.append(f"World '{world.name}' uses a Light Path node: its projection is what camera rays see, "
                     f"which may differ from what lights the scene in Cycles.")
    found = world_render.world_projection(world, order, notes)
    if found is None:
        return None
    image, coeffs = found
    if not np.all(np.isfinite(image)) or np.abs(image).max() >= core_lights.AMPLITUDE_MAX:
        return _checked(world, lambda: np.full((order * order, 3), np.inf), notes)
    return _checked(world, lambda: coeffs, notes)


_RENDER = object()  # "not a World this module projects exactly: render it"


def _exact_world(world, bg, order, strength, notes):
    """A constant or plain-environment World's SH, ``None`` when there is nothing to project,
    or ``_RENDER`` for every other node tree."""
    if bg.bl_idname != "ShaderNodeBackground" or bg.inputs["Strength"].is_linked:
        return _RENDER
    color = bg.inputs["Color"]
    if not color.is_linked:
        return core_lights.world_sh(_rgb_socket(color), strength, order)
    source = color.links[0].from_node
    if (source.bl_idname != "ShaderNodeTexEnvironment" or source.image is None
            or source.projection != "EQUIRECTANGULAR"):
        return _RENDER
    rotation = _mapping_rotation(source)
    if rotation is _RENDER:
        return _RENDER
    return _environment_sh(source.image, order, rotation, strength, notes)


def _checked(world, project, notes):
    """``project()`` when it is finite and below ``AMPLITUDE_MAX`` (or ``None`` / ``_RENDER``);
    else ``None`` and a note naming the World."""
    try:
        coeffs = project()
    except ValueError as exc:  # a colour or strength that is not a finite number
        notes.append(f"World '{world.name}' is left out of the preview: {exc}.")
        return None
    if coeffs is None or coeffs is _RENDER or (np.all(np.isfinite(coeffs))
                                               and np.abs(coeffs).max() < core_lights.AMPLITUDE_MAX):
        return coeffs
    notes.append(f"World '{world.name}' gives light that is not finite or reaches {core_lights.AMPLITUDE_MAX:g}; "
                 f"it is left out of the preview.")
    return None


def _uses_light_path(tree, depth=0) -> bool:
    for node in tree.nodes:
        if node.bl_idname == "ShaderNodeLightPath":
            return True
        inner = getattr(node, "node_tree", None)
        if inner is not None and depth < 8 and _uses_light_path(inner, depth + 1):
            return True
    return False


def _mapping_rotation(env_node):
    """The rotation of a Mapping node in front of ``env_node`` (``None``: no rotation), or
    ``_RENDER`` when the vector comes from anything else than Texture Coordinate or a Mapping
    that only rotates."""
    vector = env_node.inputs.get("Vector")
    if vector is None or not vector.is_linked:
        return None
    node = vector.links[0].from_node
    if node.bl_idname == "ShaderNodeTexCoord" and vector.links[0].from_socket.identifier == "Generated":
        return None
    if node.bl_idname != "ShaderNodeMapping" or node.vector_type not in ("POINT", "VECTOR", "TEXTURE"):
        return _RENDER
    inputs = {s.identifier: s for s in node.inputs}
    rot, loc, scale = inputs.get("Rotation"), inputs.get("Location"), inputs.get("Scale")
    source = inputs.get("Vector")
    if (rot is None or any(s is not None and s.is_linked for s in (rot, loc, scale))
            or (loc is not None and node.vector_type == "POINT" and any(v != 0.0 for v in loc.default_value))
            or (scale is not None and any(v != 1.0 for v in scale.default_value))
            or (source is not None and source.is_linked and not (
                source.links[0].from_node.bl_idname == "ShaderNodeTexCoord"
                and source.links[0].from_socket.identifier == "Generated"))):
        return _RENDER
    m = np.array(Euler(rot.default_value[:3], "XYZ").to_matrix(), dtype=np.float64)
    return m.T if node.vector_type == "TEXTURE" else m


def image_pixels(image) -> np.ndarray | None:
    """Linear RGB pixels (H, W, 3) of ``image`` (row 0 at the bottom), or ``None``."""
    w, h = (int(s) for s in image.size)
    if w == 0 or h == 0:
        return None
    px = np.empty(w * h * image.channels, dtype=np.float32)
    image.pixels.foreach_get(px)
    px = px.reshape(h, w, image.channels).astype(np.float64)
    if px.shape[2] < 3:
        px = np.repeat(px[:, :, :1], 3, axis=2)
    rgb = px[:, :, :3]
    if not image.is_float and image.colorspace_settings.name == "sRGB":
        rgb = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    return rgb


def _downsample(rgb: np.ndarray) -> np.ndarray:
    """Box-filter by integer factors until the width is at most ``ENV_MAX_WIDTH``."""
    h, w = rgb.shape[:2]
    f = 1
    while w // f > ENV_MAX_WIDTH:
        f *= 2
    if f == 1:
        return rgb
    hh, ww = h // f, w // f
    if hh == 0:
        return rgb
    # Rows are weighted by their solid angle inside each block so the projection stays unbiased.
    wts = core_lights.equirect_solid_angles(h, w)[: hh * f, : ww * f, None]
    block = (rgb[: hh * f, : ww * f] * wts).reshape(hh, f, ww, f, 3).sum(axis=(1, 3))
    norm = wts.reshape(hh, f, ww, f, 1).sum(axis=(1, 3))
    return block / np.maximum(norm, 1e-300)


def _environment_sh(image, order, rotation, strength, notes):
    key = (image.name_full, tuple(image.size), int(order), None if rotation is None else rotation.tobytes(),
           float(strength), image.is_dirty)
    hit = _env_cache.get(key)
    if hit is not None:
        return hit
    rgb = image_pixels(image)
    if rgb is None:
        notes.append(f"Environment image '{image.name}' has no pixels; the World is left out.")
        return None
    coeffs = core_lights.equirect_sh(_downsample(rgb), order, rotation=rotation, strength=strength)
    _env_cache.clear()
    _env_cache[key] = coeffs
    return coeffs


def signature(scene, view_layer=None, depsgraph=None) -> tuple:
    """A cheap, hashable fingerprint of everything :func:`collect` reads (for change checks)."""
    parts = []
    for original in light_objects(scene, view_layer):
        ob = evaluated(original, depsgraph)
        d = ob.data
        parts.append((ob.name, d.type, bool(getattr(d, "use_shadow", True)), tuple(map(tuple, ob.matrix_world)),
                      float(d.energy), tuple(d.color), float(getattr(d, "shadow_soft_size", 0.0)),
                      float(getattr(d, "angle", 0.0)), compat.soft_falloff(d))
                     + ((float(d.spot_size), float(d.spot_blend)) if d.type == "SPOT" else ())
                     + ((d.shape, float(d.size), float(d.size_y), float(d.spread)) if d.type == "AREA" else ()))
    world = scene.world
    if world is not None:
        parts.append(("world", world.name, world_render.tree_hash(world), world_render.generation))
    return tuple(parts)
