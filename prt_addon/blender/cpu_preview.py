"""What the preview writes on every update: distant inputs and the CPU preview.

* ``write_distant``: the ``L0 … L{n²-1}`` inputs of every preview material's group node — Sun,
  World and (DISTANT model) Point lights projected once per object at its world bounding-box
  centre (``object_distant``).
* ``write_cpu``: the same maths as the node group in numpy (``cpu_shade``), written to the
  colour attribute ``prt_shaded`` of the objects whose preview falls back to it (EEVEE's
  attribute limit), or of every baked object when ``scene.prt.cpu_preview`` is on.
"""

from __future__ import annotations

import numpy as np

from ..core import lights as core_lights
from ..core import shading
from . import bake, bounce_preview, layout, materials, node_group, records, scene_lights, settings

CPU_ATTRIBUTE = "prt_shaded"


def lights_at(light_sets: dict, scene, order: int, depsgraph=None):
    """``scene_lights.collect(scene, order)``, once per order for all the objects of one update."""
    lights = light_sets.get(order)
    if lights is None:
        lights = light_sets[order] = scene_lights.collect(scene, order, depsgraph=depsgraph)
    return lights


def _world_positions(ob, domain, matrix=None) -> np.ndarray:
    mesh = ob.data
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3).astype(np.float64)
    if domain == "CORNER":
        idx = np.empty(len(mesh.loops), dtype=np.int32)
        mesh.loops.foreach_get("vertex_index", idx)
        co = co[idx]
    m = np.array(ob.matrix_world, dtype=np.float64) if matrix is None else matrix
    return co @ m[:3, :3].T + m[:3, 3]


def object_center(ob) -> np.ndarray:
    """World-space centre of ``ob``'s bounding box (where DISTANT projects its lights)."""
    m = np.array(ob.matrix_world, dtype=np.float64)
    corners = np.array([tuple(c) for c in ob.bound_box], dtype=np.float64)
    return m[:3, :3] @ corners.mean(axis=0) + m[:3, 3]


def object_distant(scene_light_set, ob, model, window="none") -> np.ndarray:
    """The distant coefficients (n², 3) one object's material receives."""
    win = None if window == "none" else window
    order = scene_light_set.order
    spheres = scene_light_set.spheres if model == "DISTANT" else ()
    return core_lights.project_distant(order, spheres, scene_light_set.suns, scene_light_set.world,
                                       center=object_center(ob), window=win)


def cpu_shade(scene, ob, light_set=None, depsgraph=None) -> np.ndarray:
    """The CPU preview of ``ob`` (E, 3): the same maths as the node group, in float64."""
    transfer, meta = layout.read_transfer(ob.data)
    order = int(meta["order"])
    model, window = settings.light_model_and_window(scene)
    if light_set is None or light_set.order != order:
        light_set = scene_lights.collect(scene, order, depsgraph=depsgraph)
    domain = str(meta["domain"])
    placed = scene_lights.evaluated(ob, depsgraph)
    distant = object_distant(light_set, placed, model, window)
    spheres = light_set.spheres if model == "LOCAL" else ()
    positions = _world_positions(ob, domain, np.array(placed.matrix_world, dtype=np.float64))
    albedo = materials.element_albedo(ob, domain)
    shaded = shading.shade(transfer, albedo, positions=positions,
                           spheres=spheres, distant=distant, window=None if window == "none" else window)
    return bounce_preview.add_cpu(scene, ob, shaded, albedo, light_set, depsgraph)  # near-light bounces


def write_cpu_preview(ob, values, domain) -> None:
    """Store CPU-shaded values (E, 3) in the FLOAT_COLOR attribute ``prt_shaded``."""
    mesh = ob.data
    attr = mesh.attributes.get(CPU_ATTRIBUTE)
    if attr is not None and (attr.domain != domain or attr.data_type != "FLOAT_COLOR"):
        mesh.attributes.remove(attr)
        attr = None
    if attr is None:
        active = mesh.attributes.active_color_name
        attr = mesh.attributes.new(CPU_ATTRIBUTE, "FLOAT_COLOR", domain)
        if active and mesh.attributes.get(active) is not None:
            mesh.attributes.active_color_name = active
    rgba = np.ones((len(values), 4), dtype=np.float32)
    rgba[:, :3] = np.nan_to_num(values, nan=0.0, posinf=core_lights.AMPLITUDE_MAX)
    attr.data.foreach_set("color", rgba.ravel())
    mesh.update_tag()


def write_distant(scene, light_sets=None, depsgraph=None) -> int:
    """Write the distant inputs of every preview material (Sun, World, DISTANT Point lights).

    Cheap (no node or driver changes): what the handlers call per update. Returns the number
    of materials written.
    """
    model, window = settings.light_model_and_window(scene)
    light_sets = {} if light_sets is None else light_sets
    written = 0
    for ob in bake.baked_objects(scene):
        record = records.record(ob)
        if record is None:
            continue
        nodes = [n for n in (node_group.group_node(m) for m in records.preview_materials(ob)) if n is not None]
        if not nodes:
            continue
        order = int(nodes[0].node_tree.get("prt_order", 0))
        if order < 1:
            continue
        lights = lights_at(light_sets, scene, order, depsgraph)
        coeffs = object_distant(lights, scene_lights.evaluated(ob, depsgraph), model, window)
        coeffs = np.clip(np.nan_to_num(coeffs), -core_lights.AMPLITUDE_MAX, core_lights.AMPLITUDE_MAX)
        for node in nodes:
            values = np.empty(3 * len(node.inputs), dtype=np.float32)
            node.inputs.foreach_get("default_value", values)
            values[3:3 + coeffs.size] = coeffs.ravel()
            node.inputs.foreach_set("default_value", values)
            node.id_data.update_tag()
            written += 1
    return written


def write_cpu(scene, cpu_all=False, light_sets=None, depsgraph=None) -> int:
    """Recompute ``prt_shaded`` for fallback objects (or every baked object with ``cpu_all``)."""
    cpu_all = cpu_all or settings.cpu_for_all(scene)
    light_sets = {} if light_sets is None else light_sets
    count = 0
    for ob in bake.baked_objects(scene):
        record = records.record(ob)
        if record is None or not (cpu_all or record.get("fallback")):
            continue
        try:
            meta = layout.read_meta(ob.data)
            order = int(meta["order"])
            lights = lights_at(light_sets, scene, order, depsgraph)
            write_cpu_preview(ob, cpu_shade(scene, ob, lights, depsgraph), str(meta["domain"]))
            count += 1
        except layout.LayoutError as exc:
            records.messages[ob.name] = str(exc)
    return count
