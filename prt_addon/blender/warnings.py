"""Warnings that help: what would make a PRT bake look wrong, found before the artist wonders.

``collect(scene, view_layer)`` returns a list of :class:`PRTWarning` (kind, one-sentence message,
object name, and for a coarse mesh the suggested subdivision levels). Kinds:

- ``STALE``: a baked object, or an occluder it saw, moved or its mesh changed since the bake —
  compared against the hashes the bake stored in ``mesh["prt"]`` with ``scene_data``'s hash
  functions (``bake.staleness``).
- ``COARSE``: a mesh whose vertices are spaced wider than 1/16 of the scene's size, too few to
  hold a shadow (transfer lives at the vertices and is interpolated in between); the operator
  ``prt.subdivide_for_bake`` is the one-click fix.
- ``LIGHT_INSIDE``: a light that geometry surrounds (≥ 90 % of 64 directions from it hit
  something, tested only for lights inside the occluders' joint bounding box); PRT's visibility
  reaches past the light to infinity, so in a closed room the light's contribution goes dark.
  With distance shells a Point or Spot light is named only when it is inside a closed mesh
  (those directions hit the backs of faces): its light leaks through in part.
- ``SOFT_FALLOFF``: a Point light whose Soft Falloff setting the projection does not model
  (``soft_falloff_modelled``; today both settings are modelled, so it stays silent).
- ``UNSUPPORTED_LIGHT``: a light setting the PRT preview leaves out (light linking, Shadow off on
  an Area or Sun light or under the Distant model,
  an IES texture or another light node tree, an Area light's spread below 180°, Diffuse ray
  visibility off, a light portal).
- ``LEFT_OUT``: what else in the scene Cycles renders and PRT does not model, one message each:
  emissive meshes, shadow catchers, holdouts, a mesh's Diffuse ray visibility under
  interreflected transfer, the World's Diffuse ray visibility, a World volume.
- ``SETTINGS``: a baked object whose bake used other settings than the panel shows now.
- ``INSTANCED``: a baked object that collection instances show at other placements: they all
  display its one bake, whose shadows are those of the object's own place.
- ``TOPOLOGY``: an object Bake All Visible would bake whose modifiers change its topology
  (``scene_data.topology_problem``): the bake skips it. Fixes (``PRTWarning.fixes``): Apply
  the modifiers (``prt.apply_modifiers``) or Exclude it (``prt.exclude_object``).
- ``SHARED``: such an object that shares its mesh with other objects (a linked duplicate,
  ``scene_data.shared_mesh_problem``): the bake skips it. Fixes: Make Single User
  (``prt.make_single_user``) or Exclude. (A baked linked duplicate that moved is a ``STALE``
  warning with the same fixes instead.)
- ``EEVEE_LIMIT``: the bake's attributes plus the UV maps and colour attributes the material
  reads exceed EEVEE's 14 geometry attributes per material (4 coefficients each); counted by
  ``preview.attribute_budget``, the same count that sends the preview to the CPU path.

``collect`` runs every check; ``cached`` (what the panel draws) redoes the O(vertices) ones
only after geometry changed (see ``note_updates``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Vector

from ..core import lights as core_lights
from ..core.sampling import fibonacci_sphere
from . import (bake, compat, cpu_preview, layout, materials, preview, scene_data, scene_lights, settings,
               texture)

COARSE_FRACTION = 1.0 / 16.0  # vertex spacing above this fraction of the scene size is too coarse
TARGET_FRACTION = 1.0 / 48.0  # spacing the suggested subdivision aims at
MAX_SUGGESTED_LEVELS = 6
CACHE_SECONDS = 0.5
ENCLOSURE_RAYS = 64  # directions tested from a light inside the occluders' joint bounds
ENCLOSED_FRACTION = 0.9  # a light whose directions hit geometry this often is enclosed


#: The fixes a warning can offer, each a button in the panel: (operator, label, icon).
FIXES = {
    "APPLY": ("prt.apply_modifiers", "Apply Modifiers", "MODIFIER"),
    "SINGLE_USER": ("prt.make_single_user", "Make Single User", "USER"),
    "EXCLUDE": ("prt.exclude_object", "Exclude", "HIDE_ON"),
}


@dataclass(frozen=True)
class PRTWarning:
    kind: str
    message: str
    object_name: str = ""
    levels: int = 0
    fixes: tuple = ()  # keys of FIXES, offered as buttons for ``object_name``


def _view_layer(scene, view_layer):
    if view_layer is not None:
        return view_layer
    if bpy.context.scene == scene and bpy.context.view_layer is not None:
        return bpy.context.view_layer
    return scene.view_layers[0]


def scene_depsgraph(scene, view_layer):
    """The evaluated depsgraph of ``view_layer`` (updated)."""
    depsgraph = view_layer.depsgraph
    depsgraph.update()
    return depsgraph


def visible_objects(scene, view_layer=None):
    layer = _view_layer(scene, view_layer)
    return [ob for ob in layer.objects if ob.visible_get(view_layer=layer)]


def world_bounds(ob):
    """World-space axis-aligned (min, max) of an object's bounding box."""
    corners = [ob.matrix_world @ Vector(c) for c in ob.bound_box]
    lo = Vector((min(c.x for c in corners), min(c.y for c in corners), min(c.z for c in corners)))
    hi = Vector((max(c.x for c in corners), max(c.y for c in corners), max(c.z for c in corners)))
    return lo, hi


def scene_size(objects) -> float:
    """Diagonal of the world bounds of ``objects`` (m); 0 when there are none."""
    boxes = [world_bounds(ob) for ob in objects]
    if not boxes:
        return 0.0
    lo = np.min([np.array(b[0]) for b in boxes], axis=0)
    hi = np.max([np.array(b[1]) for b in boxes], axis=0)
    return float(np.linalg.norm(hi - lo))


# --- stale bake ------------------------------------------------------------------------------


def stale_warnings(scene, meshes, depsgraph):
    """A STALE warning per baked object of ``meshes`` whose bake ``bake.staleness`` finds stale."""
    out = []
    occluders_now = None
    for ob in meshes:
        if not layout.has_transfer(ob.data):
            continue
        try:
            meta = layout.read_meta(ob.data)
        except layout.LayoutError as exc:
            out.append(PRTWarning("STALE", str(exc), ob.name))
            continue
        if (occluders_now is None and depsgraph is not None and meta.get("occluder_hash") is not None
                and meta.get("transfer") != "UNSHADOWED"):
            occluders_now = scene_data.occluder_hash(depsgraph)
        reason = bake.staleness(scene, ob, meta, depsgraph, occluders_now)
        others = scene_data.shared_mesh_users(ob) if reason == bake.MOVED and ob.data.users > 1 else []
        if others:
            # A linked duplicate showing a bake made for another placement: "bake again" alone
            # would be refused (one mesh cannot hold two bakes), so say what to do first.
            out.append(PRTWarning("STALE", shared_bake_message(ob, others), ob.name,
                                  fixes=("SINGLE_USER", "EXCLUDE")))
        elif reason:
            out.append(PRTWarning("STALE", f"The bake of '{ob.name}' is stale: {reason}; bake again.", ob.name))
    return out


def shared_bake_message(ob, others) -> str:
    """The sentence for a linked duplicate that shows a bake made where another user of its mesh is."""
    names = ", ".join(repr(o) for o in others)
    return (f"'{ob.name}' shares its mesh '{ob.data.name}' with {names} and shows a bake made "
            f"for another placement; make it single-user (Object > Relations > Make Single User > "
            f"Object & Data) and bake it again.")


# --- objects Bake All Visible would skip ----------------------------------------------------

#: Said after the bake's own sentence for an object Bake All Visible will leave out.
SKIPPED_SUFFIX = " Until then Bake All Visible skips it (it still casts shadows)."


def skipped_warnings(receivers, depsgraph, told=frozenset()):
    """TOPOLOGY and SHARED warnings, with their fixes, for the ``receivers`` (the meshes Bake All
    Visible bakes) that it would skip; the sentences are the bake's own. ``told``: names that
    already have a STALE warning about their shared mesh (no second warning for them)."""
    out = []
    if depsgraph is None:
        return out
    for ob in receivers:
        if ob.data.is_editmode:
            continue
        shared = scene_data.shared_mesh_problem(ob)
        if shared and ob.name not in told:
            out.append(PRTWarning("SHARED", shared + SKIPPED_SUFFIX, ob.name, fixes=("SINGLE_USER", "EXCLUDE")))
        topology = scene_data.topology_problem(ob, depsgraph)
        if topology:
            out.append(PRTWarning("TOPOLOGY", topology + SKIPPED_SUFFIX, ob.name, fixes=("APPLY", "EXCLUDE")))
    return out


# --- coarse mesh -----------------------------------------------------------------------------


def _evaluated_mesh_counts(ob, depsgraph):
    """(vertex count, world-space area in m²) of the evaluated mesh."""
    evaluated = ob.evaluated_get(depsgraph) if depsgraph is not None else ob
    mesh = evaluated.data if evaluated.type == "MESH" else None
    if mesh is None or len(mesh.polygons) == 0:
        return 0, 0.0
    areas = np.empty(len(mesh.polygons), dtype=np.float64)
    mesh.polygons.foreach_get("area", areas)
    scale = abs(ob.matrix_world.to_3x3().determinant()) ** (2.0 / 3.0)
    return len(mesh.vertices), float(areas.sum()) * scale


def suggested_levels(spacing: float, size: float) -> int:
    """Simple-subdivision levels (each halves the spacing) to bring ``spacing`` to the target."""
    target = TARGET_FRACTION * size
    if spacing <= target:
        return 0
    return int(min(MAX_SUGGESTED_LEVELS, math.ceil(math.log2(spacing / target))))


def _texture_target(ob) -> bool:
    """True when ``ob`` is (or will be, by its settings) baked to an image texture."""
    meta = ob.data.get(layout.META_KEY) if layout.has_transfer(ob.data) else None
    if meta is not None:
        return meta.get("layout_version") == layout.TEXTURE_VERSION
    scene = bpy.context.scene
    return texture.object_target(ob, {"target": getattr(getattr(scene, "prt", None), "target", "VERTEX")}) == "TEXTURE"


def coarse_warnings(meshes, size, depsgraph=None):
    out = []
    if size <= 0.0:
        return out
    for ob in meshes:
        if _texture_target(ob):
            continue  # texels hold the shadows, whatever the vertex count
        count, area = _evaluated_mesh_counts(ob, depsgraph)
        if count == 0 or area <= 0.0:
            continue
        spacing = math.sqrt(area / count)
        if spacing > COARSE_FRACTION * size:
            levels = max(1, suggested_levels(spacing, size))
            out.append(PRTWarning(
                "COARSE",
                f"'{ob.name}' has {count} vertices over {area:.3g} m² (one every {spacing:.3g} m), "
                f"too few to hold shadows; subdivide it ({levels} levels suggested).",
                ob.name, levels))
    return out


# --- lights ----------------------------------------------------------------------------------


_DIRECTIONS = fibonacci_sphere(ENCLOSURE_RAYS)
_PASS_LIMIT = 8
_enclosure_cache: dict = {}  # (scene, light name, position, geometry generation) → (fraction, names)


def enclosure(scene, depsgraph, point) -> tuple[float, list[str]]:
    """(share of directions from ``point`` that hit geometry, names of the objects hit).

    ``ENCLOSURE_RAYS`` rays through ``scene.ray_cast`` (Blender's own BVH of the evaluated
    meshes, cached by Blender until the geometry changes).
    """
    distances, hit, _back = _enclosure_rays(scene, depsgraph, point)
    return _enclosed_by(distances, hit)


def _enclosure_rays(scene, depsgraph, point) -> tuple[np.ndarray, list, np.ndarray]:
    """Per direction: the distance to the first shadow-casting hit (``inf`` for a miss), the
    name of the object hit (None for a miss), and whether the ray hit the back of a face."""
    origin = Vector(point)
    distances, hit = np.full(len(_DIRECTIONS), np.inf), [None] * len(_DIRECTIONS)
    back = np.zeros(len(_DIRECTIONS), dtype=bool)
    for k, d in enumerate(_DIRECTIONS):
        direction = Vector(d)
        start = origin
        for _ in range(_PASS_LIMIT):  # objects that cast no shadow (Ray Visibility) are passed through
            found, location, normal, _index, ob, _matrix = scene.ray_cast(depsgraph, start, direction)
            if not found or getattr(ob, "visible_shadow", True):
                break
            start = location + direction * (1e-5 * max(1.0, location.length))
        if found:
            distances[k] = (location - origin).length
            hit[k] = ob.original.name if ob.original is not None else ob.name
            back[k] = normal.dot(direction) > 0.0
    return distances, hit, back


def _enclosed_by(distances, hit, back=None) -> tuple[float, list[str]]:
    """(share of directions hitting geometry — only the backs of faces when ``back`` (the third
    item of :func:`_enclosure_rays`) is given —, the names hit, most first)."""
    counted = np.isfinite(distances) if back is None else back
    names: dict = {}
    for name in np.asarray(hit, dtype=object)[counted]:
        names[name] = names.get(name, 0) + 1
    return float(np.mean(counted)), sorted(names, key=lambda n: -names[n])


def shells_make_enclosure_moot(scene, receivers=()) -> bool:
    """True when Point lights are shaded with distance shells: the Local light model, and every
    baked receiver has 2 or more shells (none baked yet: ``scene.prt.shells`` ≥ 2). Then a Point
    light is shadowed only by what lies between it and the surface, so an enclosing room is lit."""
    model, _window = settings.light_model_and_window(scene)
    if model != "LOCAL":
        return False
    counts = []
    for ob in receivers:
        if ob.type == "MESH" and layout.has_transfer(ob.data):
            try:
                counts.append(layout.shell_count(layout.read_meta(ob.data)))
            except layout.LayoutError:
                counts.append(1)
    if counts:
        return min(counts) > 1
    return int(getattr(getattr(scene, "prt", None), "shells", 1)) > 1


def light_inside_warnings(scene, lights, occluders, depsgraph, receivers=()):
    """Lights that geometry surrounds in ≥ ``ENCLOSED_FRACTION`` of all directions.

    Only a light inside the occluders' joint bounding box can be surrounded (outside it, a whole
    half-space of directions is free), so only those lights cast rays. Point and Spot lights are
    left out when distance shells shade them (:func:`shells_make_enclosure_moot`): with shells the
    warning holds for Area lights, the Distant model and bakes with 1 shell only. Such a Point or
    Spot light is still named when it is *inside* a closed mesh: ≥ ``ENCLOSED_FRACTION`` of the
    directions hit the back of a face, beyond the light's radius (a lamp inside a wall): the
    shells count so near an occluder only in part, and its light leaks through.
    """
    out = []
    moot = shells_make_enclosure_moot(scene, receivers)
    boxes = [world_bounds(ob) for ob in occluders if getattr(ob, "visible_shadow", True)]
    if not boxes or depsgraph is None:
        return out
    lo = [min(b[0][i] for b in boxes) for i in range(3)]
    hi = [max(b[1][i] for b in boxes) for i in range(3)]
    for light in lights:
        if light.data.type == "SUN":
            continue
        p = light.matrix_world.translation
        if not all(lo[i] < p[i] < hi[i] for i in range(3)):
            continue
        key = (scene.name_full, light.name, tuple(round(c, 9) for c in p), _state["generation"])
        if key not in _enclosure_cache:
            if len(_enclosure_cache) > 256:  # a light being dragged leaves a trail of positions
                _enclosure_cache.clear()
            _enclosure_cache[key] = _enclosure_rays(scene, depsgraph, p)
        distances, hit, back = _enclosure_cache[key]
        inside = moot and light.data.type in ("POINT", "SPOT")
        if inside:
            # Shells count only what lies in front of the light, but an occluder much nearer to
            # the light than to the surface falls between two shells and counts in part: a lamp
            # inside a wall or a closed shade leaks (Cycles: nothing gets through).
            radius = float(getattr(light.data, "shadow_soft_size", 0.0))
            fraction, names = _enclosed_by(distances, hit, back & (distances > radius))
        else:
            fraction, names = _enclosed_by(distances, hit)
        if fraction < ENCLOSED_FRACTION:
            continue
        shown = ", ".join(f"'{n}'" for n in names[:3])
        if inside:
            why = (f"is inside {shown} ({100.0 * fraction:.0f}% of the directions from it hit the inside of "
                   f"its faces): the distance shells count an occluder this near the light only in part, so "
                   f"PRT lets part of its light through to the surfaces outside (Cycles lets none through); "
                   f"move the light out of it.")
        else:
            why = (f"is enclosed by {shown} ({100.0 * fraction:.0f}% of the directions from it hit geometry): "
                   f"PRT's shadows reach past the light, so surfaces with geometry behind the light get nothing "
                   f"from it (a light in a closed room lights nothing); move it out or open the enclosure — "
                   + (f"or use a Point or Spot light instead: Area lights take no distance shells, while Point and "
                      f"Spot lights under the Local model with 2 or more Shells count only what lies in front of "
                      f"them." if moot and light.data.type == "AREA" else
                      f"or, for a Point or Spot light, use the Local light model and bake with 2 or more Shells, "
                      f"which count only what lies in front of the light."))
        out.append(PRTWarning("LIGHT_INSIDE", f"Light '{light.name}' {why}", light.name))
    return out


def soft_falloff_modelled() -> frozenset:
    """The Soft Falloff settings the light projection models.

    Both, when ``core.lights.SphereLight`` carries ``soft_falloff`` (Soft Falloff on is modelled
    as a disk facing the receiver, off as a sphere: see ``scene_lights``); otherwise off only.
    """
    fields = getattr(core_lights.SphereLight, "__dataclass_fields__", {})
    return frozenset({False, True}) if "soft_falloff" in fields else frozenset({False})


def soft_falloff_warnings(lights):
    modelled = soft_falloff_modelled()
    out = []
    for light in lights:
        data = light.data
        if data.type != "POINT" or not compat.has_soft_falloff(data):
            continue
        if bool(data.use_soft_falloff) not in modelled:
            state = "on" if data.use_soft_falloff else "off"
            want = "off" if data.use_soft_falloff else "on"
            out.append(PRTWarning(
                "SOFT_FALLOFF",
                f"Point light '{light.name}' has Soft Falloff {state}, which PRT does not model; "
                f"turn it {want} so Cycles and the PRT preview agree (1–11 % apart near the light).",
                light.name))
    return out


def _light_tree_has(data, idname) -> bool:
    return compat.uses_nodes(data) and any(n.bl_idname == idname for n in data.node_tree.nodes)


def _light_nodes_used(data) -> bool:
    """A light's node tree does more than its default Emission (an IES texture, a texture, a
    linked strength or colour). Blender 5.3 gives every light a default tree."""
    if not compat.uses_nodes(data):
        return False
    nodes = data.node_tree.nodes
    return (any(n.type not in {"EMISSION", "OUTPUT_LIGHT"} for n in nodes)
            or any(sock.is_linked for n in nodes if n.type == "EMISSION" for sock in n.inputs))


def unsupported_light_warnings(lights, model="LOCAL"):
    """What a light has that PRT does not model (every light type is a PRT light): light linking,
    shadows turned off (except LOCAL Point and Spot lights: the unshadowed transfer), an IES texture or another light node tree, an Area light's spread under
    180°, Diffuse ray visibility off, an Area light used as a portal."""
    out = []
    for light in lights:
        data = light.data
        left = []
        link = getattr(light, "light_linking", None)
        if link is not None and (link.receiver_collection is not None or link.blocker_collection is not None):
            left.append("its light linking (it lights and is shadowed by every object)")
        if not getattr(data, "use_shadow", True) and (model != "LOCAL" or data.type not in ("POINT", "SPOT")):
            # LOCAL Point and Spot lights with Shadow off take the unshadowed transfer
            left.append("Shadow turned off (PRT shadows it as baked"
                        + (" under the Distant model)" if data.type in ("POINT", "SPOT") else ")"))
        if _light_tree_has(data, "ShaderNodeTexIES"):
            left.append("its IES texture (PRT lights with the bare light)")
        elif _light_nodes_used(data):
            left.append("its node tree (textures and linked values are not evaluated)")
        if not getattr(light, "visible_diffuse", True):
            left.append("its Diffuse ray visibility being off (PRT still lights diffuse surfaces with it)")
        if data.type == "AREA" and bool(getattr(getattr(data, "cycles", None), "is_portal", False)):
            left.append("its use as a portal (Cycles does not emit from a portal; PRT lights with it)")
        if data.type == "AREA" and float(getattr(data, "spread", math.pi)) < math.pi - 1e-6:
            left.append(f"its spread of {math.degrees(float(data.spread)):.0f}° (the Local preview shades 180°; "
                        f"Distant projects it exactly)")
        if left:
            out.append(PRTWarning(
                "UNSUPPORTED_LIGHT",
                f"{data.type.title()} light '{light.name}': PRT leaves out " + "; ".join(left) + ".",
                light.name))
    return out


def left_out_warnings(scene, meshes):
    """One LEFT_OUT warning per thing the scene really uses that PRT does not model: emissive
    meshes (named together), shadow catchers, holdouts, meshes with Diffuse ray visibility off
    when the transfer is interreflected, and the World's Diffuse ray visibility and volume."""
    out = []
    emits: dict = {}  # material name → emits (a material shared by many objects is read once)

    def emitting(material):
        key = material.name_full if material is not None else ""
        if key not in emits:
            emits[key] = materials.material_emits(material)
        return emits[key]

    emissive = [ob.name for ob in meshes if any(emitting(slot.material) for slot in ob.material_slots)]
    if emissive:
        out.append(PRTWarning("LEFT_OUT", f"Emissive {_names(emissive)}: PRT does not light other objects with "
                              f"emission (only lights and the World are PRT lights).", emissive[0]))
    checks = (("is_shadow_catcher", True, "shadow catcher", "PRT shades it as an ordinary surface"),
              ("is_holdout", True, "holdout", "the PRT preview shows it shaded"))
    for attr, value, what, why in checks:
        names = [ob.name for ob in meshes if bool(getattr(ob, attr, False)) == value]
        if names:
            out.append(PRTWarning("LEFT_OUT", f"{_names(names)} {'is a' if len(names) == 1 else 'are'} "
                                  f"{what}{'' if len(names) == 1 else 's'}: {why}.", names[0]))
    if str(getattr(getattr(scene, "prt", None), "transfer", "")) == "INTERREFLECTED":
        names = [ob.name for ob in meshes if not getattr(ob, "visible_diffuse", True)]
        if names:
            out.append(PRTWarning("LEFT_OUT", f"{_names(names)}: Diffuse ray visibility off is left out; "
                                  f"PRT's interreflections still bounce off {'it' if len(names) == 1 else 'them'}.",
                                  names[0]))
    world = scene.world
    if world is not None:
        visibility = getattr(world, "cycles_visibility", None)
        if visibility is not None and not visibility.diffuse:
            out.append(PRTWarning("LEFT_OUT", f"World '{world.name}': its Diffuse ray visibility is off, so it "
                                  f"does not light Cycles' diffuse surfaces; PRT lights with it.", world.name))
        if compat.uses_nodes(world) and any(
                n.bl_idname == "ShaderNodeOutputWorld" and n.inputs.get("Volume") is not None
                and n.inputs["Volume"].is_linked for n in world.node_tree.nodes):
            out.append(PRTWarning("LEFT_OUT", f"World '{world.name}': its volume is left out (PRT projects "
                                  f"its surface only).", world.name))
    return out


def _names(names) -> str:
    shown = ", ".join(f"'{n}'" for n in names[:3])
    return shown + (f" and {len(names) - 3} more" if len(names) > 3 else "")


# --- settings changed since the bake -----------------------------------------------------------


_SETTINGS = (("order", "order"), ("transfer", "transfer"), ("samples", "samples"), ("bounces", "bounces"),
             ("seed", "seed"))


def settings_warnings(scene, meshes):
    """Baked objects whose bake used other settings than the panel shows now (one line each)."""
    prt = scene.prt
    out = []
    for ob in meshes:
        if not layout.has_transfer(ob.data):
            continue
        meta = ob.data[layout.META_KEY]
        baked = {key: meta.get(key) for key, _ in _SETTINGS}
        if baked.get("transfer") == "UNSHADOWED":
            baked.pop("samples"), baked.pop("seed")
        if baked.get("transfer") != "INTERREFLECTED":
            baked.pop("bounces")
        changed = [f"{name} {baked[key]} → {getattr(prt, key)}" for key, name in _SETTINGS
                   if key in baked and baked[key] is not None and str(baked[key]) != str(getattr(prt, key))]
        # Shells are baked only where rays were cast (not UNSHADOWED, not without occluders).
        if baked.get("transfer") != "UNSHADOWED" and meta.get("backend", "none") != "none":
            had = layout.shell_count({"layout_version": meta.get("layout_version"), "shells": meta.get("shells", 1)})
            if had != int(getattr(prt, "shells", had)):
                changed.append(f"shells {had} → {int(prt.shells)}")
        if changed:
            out.append(PRTWarning(
                "SETTINGS", f"'{ob.name}' was baked with other settings ({', '.join(changed)}); bake "
                f"again to use the new ones.", ob.name))
    return out


# --- EEVEE attribute limit -------------------------------------------------------------------


def max_order_fitting(other_attributes: int, channels: int = 1) -> int:
    """Highest order whose transfer fits EEVEE beside ``other_attributes`` attributes (0 if none)."""
    free = settings.EEVEE_MAX_ATTRIBUTES - other_attributes
    slots = (free // channels) * layout.COEFFS_PER_ATTRIBUTE
    return int(math.isqrt(max(slots, 0)))


def eevee_limit_warnings(scene, meshes):
    out = []
    model, _window = settings.light_model_and_window(scene)
    points = model == "LOCAL" and any(ob.type == "LIGHT" and ob.data.type == "POINT" for ob in scene.objects)
    for ob in meshes:
        mesh = ob.data
        order, channels, stored, with_shells = int(scene.prt.order), 1, 0, ""
        if _texture_target(ob):
            continue  # an image texture: one UV map, no attribute limit
        if layout.has_transfer(mesh):
            meta = mesh[layout.META_KEY]
            order = int(meta.get("order", order))
            channels = int(meta.get("channels", 1))
            meta_dict = meta.to_dict() if hasattr(meta, "to_dict") else dict(meta)
            k_count, stored = layout.preview_shells(meta_dict, int(points))
            with_shells = f" with {k_count} distance shells" if stored else ""
        needed, other = preview.attribute_budget(ob, order, channels, stored)
        if needed > settings.EEVEE_MAX_ATTRIBUTES:
            fit = max_order_fitting(other, channels + stored)
            out.append(PRTWarning(
                "EEVEE_LIMIT",
                f"'{ob.name}' at order {order}{with_shells} needs {needed} attributes ({other} read by its material) but EEVEE "
                f"reads at most {settings.EEVEE_MAX_ATTRIBUTES} per material; the preview falls back to the "
                f"slower CPU path (order ≤ {fit} fits).",
                ob.name))
    return out


# --- band limit ------------------------------------------------------------------------------


def band_limit_report(scene) -> list[dict]:
    """Per light: the share of its energy the bake's order holds and its ringing (see docs).

    A Point light's cap is measured from the nearest baked object's bounding-box centre (the
    largest cap a typical receiver sees); a Sun's cap is its angular radius. Each entry:
    ``light``, ``kind``, ``order``, ``sin_alpha``, ``energy_share``, ``negative_lobe``,
    ``receiver`` and a one-sentence ``message``.
    """
    _, window = settings.light_model_and_window(scene)
    win = None if window == "none" else window
    obs = bake.baked_objects(scene)
    orders = []
    for ob in obs:
        try:
            orders.append(int(layout.read_meta(ob.data)["order"]))
        except (layout.LayoutError, KeyError, TypeError, ValueError):
            continue
    order = max(orders) if orders else int(getattr(scene.prt, "order", 4))
    centres = {ob.name: cpu_preview.object_center(ob) for ob in obs}
    out = []
    for light in scene_lights.light_objects(scene):
        kind = light.data.type
        receiver = ""
        if kind in ("POINT", "SPOT"):  # a Spot's cap is its sphere's
            p = np.array(light.matrix_world.translation)
            r = float(light.data.shadow_soft_size)
            if centres:
                receiver, c = min(centres.items(), key=lambda kv: np.linalg.norm(kv[1] - p))
                d = float(np.linalg.norm(c - p))
            else:
                d = 1.0
            x = 1.0 if d <= r else r / d
        elif kind == "SUN":
            x = math.sin(float(light.data.angle) / 2.0)
        else:
            continue
        fig = core_lights.band_limit(x, order, window=win)
        where = f" at '{receiver}'" if receiver else ""
        msg = (f"Light '{light.name}'{where}: order {order} holds {100 * fig.energy_share:.1f} % of its energy, "
               f"ringing {100 * fig.negative_lobe:.0f} % of its peak")
        if fig.negative_lobe < -0.1:
            msg += "; a larger light or a higher order rings less"
        out.append({"light": light.name, "kind": kind, "order": order, "sin_alpha": x,
                    "energy_share": fig.energy_share, "negative_lobe": fig.negative_lobe,
                    "receiver": receiver, "message": msg + "."})
    return out


# --- all of them -----------------------------------------------------------------------------


def _groups(scene, view_layer):
    layer = _view_layer(scene, view_layer)
    objects = visible_objects(scene, layer)
    meshes = [ob for ob in objects if ob.type == "MESH"]
    occluders = [ob for ob in objects if ob.type in scene_data.GEOMETRY_TYPES]
    lights = [ob for ob in objects if ob.type == "LIGHT"]
    receivers = [ob for ob in meshes if not (getattr(ob, "prt", None) and ob.prt.exclude)]
    return layer, meshes, occluders, lights, receivers


def _geometry_warnings(scene, meshes, occluders, receivers, depsgraph):
    """The checks that read every vertex (stale hashes, topology, coarse areas) or every instance."""
    stale = stale_warnings(scene, meshes, depsgraph)
    told = frozenset(w.object_name for w in stale if w.fixes)
    return (stale + skipped_warnings(receivers, depsgraph, told) + instanced_warnings(depsgraph)
            + coarse_warnings(receivers, scene_size(occluders), depsgraph))


def instanced_warnings(depsgraph):
    """Baked meshes that collection instances display at another placement than the baked one."""
    if depsgraph is None:
        return []
    counts: dict = {}
    for instance in depsgraph.object_instances:
        if not instance.is_instance:
            continue
        ob = instance.object.original or instance.object
        if ob.type != "MESH" or not layout.has_transfer(ob.data):
            continue
        if not scene_data.same_placement(instance.matrix_world, ob.matrix_world):
            counts[ob.name] = counts.get(ob.name, 0) + 1
    return [PRTWarning("INSTANCED", scene_data.instanced_message(name, n), name)
            for name, n in sorted(counts.items())]


def _light_warnings(scene, occluders, lights, receivers, depsgraph):
    """The checks that follow lights: bounds, a few rays per light (cached per light position
    and geometry state), light settings and attribute counts."""
    return (light_inside_warnings(scene, lights, occluders, depsgraph, receivers) + soft_falloff_warnings(lights)
            + unsupported_light_warnings(lights, settings.light_model_and_window(scene)[0]) + left_out_warnings(scene, [ob for ob in occluders if ob.type == "MESH"])
            + settings_warnings(scene, receivers)
            + eevee_limit_warnings(scene, receivers))


def _order(found):
    rank = {kind: i for i, kind in enumerate(KINDS)}
    return sorted(found, key=lambda w: rank[w.kind])


KINDS = ("STALE", "SETTINGS", "TOPOLOGY", "SHARED", "INSTANCED", "COARSE", "LIGHT_INSIDE", "SOFT_FALLOFF",
         "UNSUPPORTED_LIGHT", "LEFT_OUT", "EEVEE_LIMIT")


def collect(scene, view_layer=None, depsgraph=None):
    """Every warning for the visible objects of ``scene``, in a stable order (``KINDS``).

    ``depsgraph``: the evaluated depsgraph of ``view_layer`` (fetched when omitted).
    """
    layer, meshes, occluders, lights, receivers = _groups(scene, view_layer)
    if depsgraph is None:
        depsgraph = scene_depsgraph(scene, layer)
    _state["generation"] += 1  # a full check: no cached enclosure either
    return _order(_geometry_warnings(scene, meshes, occluders, receivers, depsgraph)
                  + _light_warnings(scene, occluders, lights, receivers, depsgraph))


# What the panel draws from. The geometry checks cost O(vertices) (about 0.4 s for 500k
# vertices here), so they are redone only when a depsgraph update touched geometry or a
# transform of a geometry object (``note_updates``, from a depsgraph handler), when the set of
# visible objects or their bakes changed, or on ``invalidate()`` — and at most once per
# ``CACHE_SECONDS`` while such updates keep coming (an object being dragged). The light checks
# are redone on every call.
_state = {"dirty": True, "generation": 0}
_geometry: dict = {}  # scene name → (time, structure key, geometry warnings)


def _structure_key(meshes, occluders, receivers, scene):
    bakes = []
    for ob in meshes:
        meta = ob.data.get(layout.META_KEY) if layout.has_transfer(ob.data) else None
        get = meta.get if meta is not None and hasattr(meta, "get") else (lambda k, d=None: d)
        bakes.append((ob.name, ob.data.name, get("matrix_hash"), get("mesh_hash"), get("occluder_hash")))
    return (tuple(ob.name for ob in occluders), tuple(ob.name for ob in receivers), tuple(bakes),
            int(scene.prt.order))


def cached(scene, view_layer=None, depsgraph=None):
    """The warnings for the panel: ``collect`` with the geometry checks reused while nothing
    relevant changed. Returns (warnings, up_to_date) — False while a throttled refresh is due."""
    layer, meshes, occluders, lights, receivers = _groups(scene, view_layer)
    key = _structure_key(meshes, occluders, receivers, scene)
    now = time.monotonic()
    hit = _geometry.get(scene.name_full)
    fresh = hit is not None and hit[1] == key and not _state["dirty"]
    throttled = hit is not None and not fresh and now - hit[0] < CACHE_SECONDS
    if depsgraph is None:
        depsgraph = layer.depsgraph
    if fresh or throttled:
        geometry = hit[2]
    else:
        depsgraph.update()
        _state["generation"] += 1
        _enclosure_cache.clear()
        geometry = _geometry_warnings(scene, meshes, occluders, receivers, depsgraph)
        _geometry[scene.name_full] = (now, key, geometry)
        _state["dirty"] = False
    light = _light_warnings(scene, occluders, lights, receivers, depsgraph)
    return _order(geometry + light), not throttled


_GEOMETRY_IDS = ("Mesh", "Curve", "TextCurve", "MetaBall", "Collection", "Scene")


def note_updates(depsgraph) -> None:
    """Mark the geometry checks due if ``depsgraph``'s updates moved or changed any geometry."""
    for update in depsgraph.updates:
        block = update.id
        if isinstance(block, bpy.types.Object):
            shows_geometry = block.type in scene_data.GEOMETRY_TYPES or block.instance_type == "COLLECTION"
            if shows_geometry and (update.is_updated_transform or update.is_updated_geometry):
                _state["dirty"] = True
                return
        elif type(block).__name__ in _GEOMETRY_IDS and update.is_updated_geometry:
            _state["dirty"] = True
            return


def invalidate(*_args):
    """Forget every cached result (after a bake, a load, an undo)."""
    _geometry.clear()
    _enclosure_cache.clear()
    _state["dirty"] = True
