"""The PRT preview on and off: baked objects' materials emit ``albedo · max(0, Σ_i L_i T_i)``.

For every material slot of a baked object the preview makes a copy of the slot's material
(``"<name> PRT <object>"``), rewires the copy's outputs to an Emission of the shared node group
(``node_group``; albedo = the Base Color's link or value, ``materials``) and shows it through an
object-linked slot. The original materials are never edited: turning the preview off restores
every slot's link and material exactly from the record (``records``). When the transfer plus
what the albedo branch reads do not fit EEVEE's attributes, the copy emits the CPU preview's
colour attribute (the irradiance, ``cpu_preview``) times the same albedo source instead. docs/shading.md has the user-facing version.
"""

from __future__ import annotations

import bpy

from ..core import lights as core_lights
from . import (bake, bounce_preview, compat, cpu_preview, drivers, layout, materials, node_group, records, settings,
               texture)
from .materials import MATERIAL_KEY

EMISSION_NODE = "PRT Emission"
CPU_ATTRIBUTE_NODE = "PRT CPU Shaded"  # reads the irradiance the CPU preview writes
CPU_ALBEDO_NODE = "PRT CPU Albedo"  # irradiance × the material's albedo source
CPU_CLAMP_NODE = "PRT CPU Clamp"  # min(·, AMPLITUDE_MAX), as the node group ends
ADDED_SLOT_KEY = "prt_preview_added_slot"


def attribute_budget(ob, order, channels, shell_sets=0) -> tuple[int, int]:
    """(geometry attributes ``ob``'s preview material reads at most, of them not transfer).

    The transfer's attributes, ``shell_sets`` stored distance shells the group reads (LOCAL
    Point lights, layout v2), ``prt_bounce`` when the object has near-light bounces, plus what each material's albedo branch reads (UV maps, colour
    attributes, ``materials.albedo_attributes``), the maximum over the object's slots: EEVEE
    counts per material, and a colour attribute no material reads costs nothing. The one count
    behind both the preview's CPU fallback and the panel's ``EEVEE_LIMIT`` warning.
    """
    others = max((len(materials.albedo_attributes(slot.material)) for slot in ob.material_slots), default=0)
    own = layout.attribute_count(order, channels) + shell_sets * layout.attribute_count(order)
    own += int(bounce_preview.has_bounce(ob))  # prt_bounce, the near-light bounces
    return own + others, others



def texture_budget(ob) -> int:
    """Geometry attributes a texture bake's preview reads: its UV map, plus the albedo branches'."""
    return 1 + max((len(materials.albedo_attributes(slot.material)) for slot in ob.material_slots), default=0)


def _clear_prt_nodes(tree):
    for node in list(tree.nodes):
        if node.name in (node_group.GROUP_NODE, EMISSION_NODE, CPU_ATTRIBUTE_NODE, CPU_ALBEDO_NODE,
                         CPU_CLAMP_NODE):
            tree.nodes.remove(node)


def _wire_preview(material, group, fallback):
    """Rewire ``material`` (a preview copy) so every output shows the PRT shading."""
    tree = material.node_tree
    _clear_prt_nodes(tree)
    source, default = materials.preview_albedo_source(material)
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.name = emission.label = EMISSION_NODE
    emission.inputs["Strength"].default_value = 1.0
    outs = materials.output_nodes(tree)
    if not outs:
        outs = [tree.nodes.new("ShaderNodeOutputMaterial")]
    x = max((n.location.x for n in outs), default=0.0)
    emission.location = (x, 300.0)
    if fallback:
        # The CPU preview stores the irradiance max(0, Σ L_i T_i); the albedo is multiplied here,
        # from the same source the node group's Albedo input gets (texture and all).
        attr = tree.nodes.new("ShaderNodeAttribute")
        attr.name = attr.label = CPU_ATTRIBUTE_NODE
        attr.attribute_type = "GEOMETRY"
        attr.attribute_name = cpu_preview.CPU_ATTRIBUTE
        attr.location = (x - 600.0, 300.0)
        albedo = tree.nodes.new("ShaderNodeVectorMath")
        albedo.name = albedo.label = CPU_ALBEDO_NODE
        albedo.operation = "MULTIPLY"
        albedo.location = (x - 400.0, 300.0)
        tree.links.new(attr.outputs["Color"], albedo.inputs[0])
        clamp = tree.nodes.new("ShaderNodeVectorMath")
        clamp.name = clamp.label = CPU_CLAMP_NODE
        clamp.operation = "MINIMUM"
        clamp.inputs[1].default_value = (core_lights.AMPLITUDE_MAX,) * 3
        clamp.location = (x - 200.0, 300.0)
        tree.links.new(albedo.outputs["Vector"], clamp.inputs[0])
        albedo_input, shaded = albedo.inputs[1], clamp.outputs["Vector"]
    else:
        node = tree.nodes.new("ShaderNodeGroup")
        node.name = node.label = node_group.GROUP_NODE
        node.node_tree = group
        node.location = (x - 200.0, 300.0)
        albedo_input, shaded = node.inputs["Albedo"], node.outputs["Color"]
    if source is not None:
        tree.links.new(source, albedo_input)
    else:
        rgba = default if default is not None else tuple(material.diffuse_color)
        albedo_input.default_value = tuple(max(0.0, min(1.0, float(v))) for v in rgba[:3])
    tree.links.new(shaded, emission.inputs["Color"])
    for out in outs:
        tree.links.new(emission.outputs["Emission"], out.inputs["Surface"])
    return source


def _new_preview_material(ob, original, index):
    if original is not None:
        mat = original.copy()
        if not compat.uses_nodes(original):  # Blender 4.x: renders with its Viewport Display colour
            compat.node_tree(mat)
            principled = next((n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None)
            if principled is not None:
                principled.inputs["Base Color"].default_value = tuple(original.diffuse_color)
    else:
        mat = bpy.data.materials.new("PRT")
        compat.node_tree(mat)  # Blender 4.x makes the tree on request
        principled = next((n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None)
        if principled is not None:
            principled.inputs["Base Color"].default_value = (0.8, 0.8, 0.8, 1.0)
    mat.name = f"{original.name if original else 'No Material'} PRT {ob.name}"
    mat[MATERIAL_KEY] = original.name if original is not None else ""
    mat["prt_preview_object"] = ob.name
    mat["prt_preview_slot"] = index
    return mat


def _enable_object(ob):
    """Show preview materials on ``ob`` (recording the slots first); returns the materials."""
    record = records.record(ob)
    mesh = ob.data
    if record is None:
        added = False
        if len(mesh.materials) == 0:
            mesh.materials.append(None)
            mesh[ADDED_SLOT_KEY] = 1
            added = True
        slots = []
        for index, slot in enumerate(ob.material_slots):
            link = slot.link
            data_mat = mesh.materials[index] if index < len(mesh.materials) else None
            slot.link = "OBJECT"
            obj_mat = slot.material
            original = obj_mat if link == "OBJECT" else data_mat
            preview = _new_preview_material(ob, original, index)
            slot.material = preview
            slots.append({"link": link, "object_material": obj_mat.name if obj_mat else "",
                          "original": original.name if original else "", "preview": preview.name})
        record = {"slots": slots, "added_slot": added}
        records.store_record(ob, record)
    materials = []
    for index, entry in enumerate(record["slots"]):
        mat = bpy.data.materials.get(entry["preview"])
        if mat is None or index >= len(ob.material_slots):
            continue
        ob.material_slots[index].link = "OBJECT"
        if ob.material_slots[index].material != mat:
            ob.material_slots[index].material = mat
        materials.append(mat)
    return materials


def _disable_object(ob) -> None:
    record = records.record(ob)
    if record is None:
        return
    mesh = ob.data
    for index, entry in enumerate(record["slots"]):
        if index >= len(ob.material_slots):
            continue
        slot = ob.material_slots[index]
        slot.link = "OBJECT"
        slot.material = bpy.data.materials.get(entry["object_material"]) if entry["object_material"] else None
        slot.link = entry["link"]
        preview = bpy.data.materials.get(entry["preview"])
        if preview is not None and preview.users == 0:
            bpy.data.materials.remove(preview)
    if record.get("added_slot") and mesh.get(ADDED_SLOT_KEY) and len(mesh.materials) == 1 \
            and mesh.materials[0] is None:
        mesh.materials.clear()  # unlike pop(), clear() also drops the objects' slot (measured)
        del mesh[ADDED_SLOT_KEY]
    del ob[records.RECORD_KEY]
    if cpu_preview.CPU_ATTRIBUTE in mesh.attributes:
        mesh.attributes.remove(mesh.attributes[cpu_preview.CPU_ATTRIBUTE])
    texture.remove_shaded(mesh)  # a texture bake's CPU preview image
    records.messages.pop(ob.name, None)


def _cleanup():
    """Remove orphaned preview materials and unused shading groups (no duplicates left)."""
    for mat in list(bpy.data.materials):
        if MATERIAL_KEY in mat.keys() and mat.users == 0:
            bpy.data.materials.remove(mat)
    for tree in list(bpy.data.node_groups):
        if tree.name.startswith(node_group.GROUP_PREFIX) and tree.users == 0:
            bpy.data.node_groups.remove(tree)


def refresh(scene, cpu_all=False) -> list[str]:
    """Bring the preview in line with the bakes, lights and settings; returns the messages.

    Builds (or reuses) the shared groups, wires the preview materials, points the drivers at
    the current Point lights, writes the distant inputs and the CPU preview. Never duplicates
    groups or nodes: running it twice changes nothing.
    """
    model, window = settings.light_model_and_window(scene)
    cpu_all = cpu_all or settings.cpu_for_all(scene)
    light_sets: dict = {}
    out = []
    for ob in bake.baked_objects(scene):
        try:
            meta = layout.read_meta(ob.data)
            order, channels = int(meta["order"]), int(meta["channels"])
            spec = texture.shading_spec(ob.data, meta)  # a texture bake: its image's tiles, else None
        except (layout.LayoutError, KeyError, TypeError, ValueError) as exc:
            records.messages[ob.name] = str(exc)
            out.append(str(exc))
            continue
        lights = cpu_preview.lights_at(light_sets, scene, order)
        n_points = len(lights.spheres) if model == "LOCAL" else 0
        k_count, stored = layout.preview_shells(meta, n_points)
        shown = _enable_object(ob)
        budget = attribute_budget(ob, order, channels, stored)[0] if spec is None else \
            texture_budget(ob)
        fallback = budget > settings.EEVEE_MAX_ATTRIBUTES
        group = None
        if fallback:
            with_shells = f" with {k_count} distance shells" if stored else ""
            msg = (f"'{ob.name}' at order {order}{with_shells} needs {budget} geometry attributes but EEVEE reads at most "
                   f"{settings.EEVEE_MAX_ATTRIBUTES} per material; its preview uses the CPU path (colour "
                   f"attribute '{cpu_preview.CPU_ATTRIBUTE}').")
            records.messages[ob.name] = msg
            out.append(msg)
        else:
            records.messages.pop(ob.name, None)
            group = node_group.build_group(order, channels, n_points, window, k_count, stored,
                                           lights.slot_kinds if n_points else "",
                                           bounce=bounce_preview.has_bounce(ob), texture=spec)
            drivers.target_lights(group, [scene.objects[name] for name in lights.sphere_names] if n_points else [])
        for mat in shown:
            node = node_group.group_node(mat)
            current = node.node_tree if node is not None else None
            has_cpu = mat.node_tree.nodes.get(CPU_ALBEDO_NODE) is not None  # not in files before 16.3
            if (fallback and not has_cpu) or (not fallback and current is not group):
                _wire_preview(mat, group, fallback)
            if not fallback and stored:
                node_group.shell_inputs(node_group.group_node(mat), layout.shell_knots(meta))
        record = records.record(ob)
        record["fallback"] = bool(fallback)
        records.store_record(ob, record)
        if not fallback and not cpu_all and cpu_preview.CPU_ATTRIBUTE in ob.data.attributes:
            ob.data.attributes.remove(ob.data.attributes[cpu_preview.CPU_ATTRIBUTE])
    for ob in scene.objects:
        if records.record(ob) is not None and (ob.type != "MESH" or not layout.has_transfer(ob.data)):
            _disable_object(ob)
    _cleanup()
    cpu_preview.forget()  # a structural change: the CPU preview reads every mesh afresh
    out.extend(n for ls in light_sets.values() for n in ls.notes)
    cpu_preview.write_distant(scene, light_sets)
    cpu_preview.write_cpu(scene, cpu_all, light_sets)
    return out


def set_enabled(scene, enabled: bool) -> list[str]:
    """Turn the PRT preview on (every baked object emits its PRT shading) or off (restore)."""
    if enabled:
        return refresh(scene)
    for ob in scene.objects:
        _disable_object(ob)
    _cleanup()
    return []


def is_enabled(scene) -> bool:
    return any(records.record(ob) is not None for ob in scene.objects)
