"""Where albedo is read, for the bake and the preview alike.

A preview copy of a material (``"<name> PRT <object>"``, ``MATERIAL_KEY`` naming its original)
outputs the PRT emission, so everything that reads a material goes through
``original_material``: the bake's albedo (``material_albedo``, also with the preview on), the
CPU preview's (``element_albedo``) and the preview's own Base Color wiring
(``preview_albedo_source``). Albedo is a Principled (or Diffuse) BSDF's Base Color: its value,
the mean of an Image Texture linked to it, else the viewport display colour (docs/blender_bake.md).
"""

from __future__ import annotations

import bpy
import numpy as np

from . import compat, records

MATERIAL_KEY = "prt_preview_of"  # on a preview copy: the name of its original ("" for none)
DEFAULT_ALBEDO = 0.8  # no material: 0.8 grey, Blender's default
#: The shader nodes whose colour input is the albedo, and that input's name.
BASE_COLOR_INPUTS = {"ShaderNodeBsdfPrincipled": "Base Color", "ShaderNodeBsdfDiffuse": "Color"}


def original_material(material):
    """The user's material behind a preview copy (or ``material`` itself if it is not one).

    Code that reads materials while the preview is on (e.g. the bake's albedo) should go
    through this: a preview copy's output is the PRT emission, not the user's BSDF.
    """
    if material is None or MATERIAL_KEY not in material.keys():
        return material
    name = str(material[MATERIAL_KEY])
    return bpy.data.materials.get(name) if name else None


def output_nodes(tree):
    return [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]


def base_color_source(tree):
    """(linked output socket or None, RGBA default) of the Base Color feeding the output."""
    shaders = []
    for out in sorted(output_nodes(tree), key=lambda n: not n.is_active_output):
        surface = out.inputs.get("Surface")
        if surface is not None and surface.is_linked:
            shaders.append(surface.links[0].from_node)
    for shader in shaders:
        name = BASE_COLOR_INPUTS.get(shader.bl_idname)
        if name is None:
            continue
        socket = shader.inputs[name]
        if socket.is_linked:
            return socket.links[0].from_socket, None
        return None, tuple(socket.default_value)
    return None, None


_EMITTERS = {"ShaderNodeEmission": ("Color", "Strength"),
             "ShaderNodeBsdfPrincipled": ("Emission Color", "Emission Strength")}


def _emits(node, depth=0) -> bool:
    pair = _EMITTERS.get(node.bl_idname)
    if pair is not None:
        color, strength = (node.inputs.get(k) for k in pair)
        if color is None or strength is None:
            return False
        lit = strength.is_linked or float(strength.default_value) != 0.0
        coloured = color.is_linked or any(float(v) != 0.0 for v in color.default_value[:3])
        return lit and coloured
    if depth > 16:
        return False
    return any(s.type == "SHADER" and s.is_linked and _emits(s.links[0].from_node, depth + 1)
               for s in node.inputs)


def material_emits(material) -> bool:
    """Whether the user's ``material`` (a preview copy's original) emits light: an Emission
    shader or a Principled BSDF's emission with non-zero strength and colour, anywhere in the
    shader feeding its active output."""
    material = original_material(material)
    if material is None or not compat.uses_nodes(material):
        return False
    for out in sorted(output_nodes(material.node_tree), key=lambda n: not n.is_active_output)[:1]:
        surface = out.inputs.get("Surface")
        if surface is not None and surface.is_linked:
            return _emits(surface.links[0].from_node)
    return False


def preview_albedo_source(material):
    """The albedo for a preview copy, read from its original (the copy's output is rewired).

    Node names survive ``Material.copy()``, so the original's Base Color link is found again in
    the copy by node name and socket identifier.
    """
    tree = material.node_tree
    original = bpy.data.materials.get(str(material.get(MATERIAL_KEY, "")) or "")
    if original is None or original.node_tree is None:
        principled = next((n for n in tree.nodes if n.bl_idname in BASE_COLOR_INPUTS), None)
        if principled is None:
            return None, None
        return None, tuple(principled.inputs[BASE_COLOR_INPUTS[principled.bl_idname]].default_value)
    source, default = base_color_source(original.node_tree)
    if source is None:
        return None, default
    node = tree.nodes.get(source.node.name)
    match = next((o for o in node.outputs if o.identifier == source.identifier), None) if node else None
    return match, (None if match is not None else tuple(original.diffuse_color))


def attributes_read(socket) -> set:
    """Geometry attributes a branch reads (what EEVEE counts): UV maps, colour/named attributes."""
    seen, names, stack = set(), set(), [socket.node] if socket is not None else []
    while stack:
        node = stack.pop()
        if node.name in seen:
            continue
        seen.add(node.name)
        kind = node.bl_idname
        if kind == "ShaderNodeAttribute" and node.attribute_type == "GEOMETRY":
            names.add(("attr", node.attribute_name))
        elif kind == "ShaderNodeVertexColor":
            names.add(("attr", node.layer_name))
        elif kind == "ShaderNodeUVMap":
            names.add(("uv", node.uv_map))
        elif kind == "ShaderNodeTexCoord":
            names.add(("uv", ""))
        elif kind.startswith("ShaderNodeTex") and kind not in ("ShaderNodeTexCoord",):
            vector = node.inputs.get("Vector")
            if vector is not None and not vector.is_linked and kind == "ShaderNodeTexImage":
                names.add(("uv", ""))
        elif kind in ("ShaderNodeNormalMap", "ShaderNodeTangent"):
            names.add(("uv", getattr(node, "uv_map", "")))
        for inp in node.inputs:
            for link in inp.links:
                stack.append(link.from_node)
    return names


def albedo_attributes(material) -> set:
    """Geometry attributes the albedo branch of ``material`` (or of its original) reads.

    What a preview material reads besides the transfer (or ``prt_shaded``): the Base Color's
    upstream nodes, found in the user's material (node names survive ``Material.copy()``).
    """
    material = original_material(material)
    if material is None or material.node_tree is None:
        return set()
    return attributes_read(base_color_source(material.node_tree)[0])


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def image_mean_color(image) -> np.ndarray | None:
    """Mean linear RGB of an image's pixels, or None if it has no pixels."""
    width, height = image.size[:]
    channels = image.channels
    if width * height == 0 or channels < 3:
        return None
    pixels = np.empty(width * height * channels, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    rgb = pixels.reshape(-1, channels)[:, :3].astype(np.float64)
    if not image.is_float and image.colorspace_settings.name == "sRGB":
        rgb = _srgb_to_linear(rgb)
    return rgb.mean(axis=0)


_BASE_COLOR_INPUTS = {"ShaderNodeBsdfPrincipled": "Base Color", "ShaderNodeBsdfDiffuse": "Color"}


def material_albedo(material, notes: list | None = None) -> np.ndarray:
    """Linear RGB albedo in [0, 1] of ``material`` (None → 0.8 grey); appends notes/warnings.

    A PRT preview copy stands for the user's material behind it (its output is the PRT
    emission, not the BSDF), so re-baking with the preview on reads the same albedo.
    """
    notes = notes if notes is not None else []
    material = original_material(material)
    if material is None:
        return np.full(3, DEFAULT_ALBEDO)
    rgb = None
    tree = material.node_tree
    output = tree.get_output_node("ALL") if tree is not None else None
    surface = output.inputs.get("Surface") if output is not None else None
    shader = surface.links[0].from_node if surface is not None and surface.is_linked else None
    socket_name = BASE_COLOR_INPUTS.get(shader.bl_idname) if shader is not None else None
    if socket_name is not None:
        socket = shader.inputs[socket_name]
        if not socket.is_linked:
            rgb = np.array(socket.default_value[:3], dtype=np.float64)
        else:
            source = socket.links[0].from_node
            if source.bl_idname == "ShaderNodeTexImage" and source.image is not None:
                rgb = image_mean_color(source.image)
                if rgb is None:
                    notes.append(f"Material '{material.name}': image '{source.image.name}' has no "
                                 f"pixels; its viewport display colour is used as albedo.")
                else:
                    notes.append(f"Material '{material.name}': albedo is the mean of image "
                                 f"'{source.image.name}'.")
            else:
                notes.append(f"Material '{material.name}': Base Color comes from a "
                             f"'{source.name}' node; its viewport display colour is used as albedo.")
    elif tree is not None:
        notes.append(f"Material '{material.name}' has no Principled or Diffuse BSDF at its output; "
                     f"its viewport display colour is used as albedo.")
    if rgb is None:
        rgb = np.array(material.diffuse_color[:3], dtype=np.float64)
    if not np.all(np.isfinite(rgb)):
        notes.append(f"Material '{material.name}' has a non-finite albedo; 0.8 grey is used.")
        return np.full(3, DEFAULT_ALBEDO)
    clamped = np.clip(rgb, 0.0, 1.0)
    if np.any(clamped != rgb):
        notes.append(f"Material '{material.name}' has albedo {tuple(round(float(x), 4) for x in rgb)} "
                     f"outside [0, 1]; it is clamped for the bake.")
    return clamped


def element_albedo(ob, domain) -> np.ndarray:
    """Per-element linear albedo (E, 3) from the original materials (``material_albedo``)."""
    mesh = ob.data
    record = records.record(ob)
    originals = []
    for index, slot in enumerate(ob.material_slots):
        if record is not None and index < len(record["slots"]):
            name = record["slots"][index]["original"]
            originals.append(bpy.data.materials.get(name) if name else None)
        else:
            originals.append(slot.material)
    table = np.array([material_albedo(m) for m in originals] or [material_albedo(None)])
    poly_mat = np.zeros(len(mesh.polygons), dtype=np.int32)
    mesh.polygons.foreach_get("material_index", poly_mat)
    poly_mat = np.clip(poly_mat, 0, len(table) - 1)
    loop_poly = np.repeat(np.arange(len(mesh.polygons)), [p.loop_total for p in mesh.polygons]) \
        if len(mesh.polygons) else np.zeros(0, dtype=np.int64)
    loop_albedo = table[poly_mat[loop_poly]] if len(loop_poly) else np.zeros((0, 3))
    if domain == "CORNER":
        return loop_albedo
    out = np.tile(table[0], (len(mesh.vertices), 1))
    idx = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", idx)
    out[idx] = loop_albedo
    return out
