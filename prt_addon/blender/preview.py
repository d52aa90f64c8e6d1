"""The PRT preview: baked objects' materials emit ``albedo · max(0, Σ_i L_i T_i)``.

How it is wired (docs/shading.md has the user-facing version):

* **Preview materials.** For every material slot of a baked object the preview makes a copy of
  the slot's material (``"<name> PRT <object>"``), rewires the copy's outputs to an Emission of the PRT
  node group (albedo = the Principled/Diffuse Base Color's link or value) and shows it through an
  object-linked slot. The original materials are never edited, so turning the preview off
  restores them exactly (the slot's link and material are recorded in ``ob["prt_preview"]``).
* **One shared node group** per (order, channels, Point-light count, window):
  ``"PRT Shade o4 c1 p2 none"``. It reads the transfer attributes (layout v1), and for each
  Point light evaluates the sphere light's SH **in the node tree** at every shading point from
  its world position, radius and ``Φ = colour·power/(2π)``, which drivers copy from the light
  (simple expressions: no Python auto-run needed, right in renders). The factorisation is the
  one of ``core/lights.py``: ``L_lm = Φ/max(q, r)² · f_l(sin α) · y_lm(ω̂)``, ``sin α = r/q``,
  ``q² = d² + s·r²`` with ``s`` = the light's Soft Falloff (a driver too).
* **Distant light** (Sun, World, and Point lights under the DISTANT model) enters through the
  group's ``L0 … L{n²-1}`` vector (RGB) inputs on each preview material, written by ``refresh`` and the
  handlers (the DISTANT projection is per object, at its world bounding-box centre).
* **EEVEE's 14 attributes.** When the transfer attributes plus what the albedo branch reads do
  not fit, the object falls back to the **CPU preview**: the same maths in numpy written to the
  colour attribute ``prt_shaded`` (any order) and emitted from there; a message names the object
  and order. ``refresh(scene, cpu_all=True)`` writes ``prt_shaded`` for every baked object once;
  ``scene.prt.cpu_preview = True`` keeps it live for all of them (Solid mode, exports).
"""

from __future__ import annotations

import math

import bpy
import numpy as np

from ..core import lights as core_lights
from ..core import sh, shading
from . import layout, scene_lights
from .settings import EEVEE_MAX_ATTRIBUTES

GROUP_PREFIX = "PRT Shade"
GROUP_NODE = "PRT Preview"
EMISSION_NODE = "PRT Emission"
CPU_ATTRIBUTE_NODE = "PRT CPU Shaded"
CPU_ATTRIBUTE = "prt_shaded"
RECORD_KEY = "prt_preview"
MATERIAL_KEY = "prt_preview_of"
ADDED_SLOT_KEY = "prt_preview_added_slot"
_DIR_EPS = 1e-15  # lights.py: added to light directions' z so a zero vector has a direction
_BASE_COLOR = {"ShaderNodeBsdfPrincipled": "Base Color", "ShaderNodeBsdfDiffuse": "Color"}

# Object name → message of the last refresh (EEVEE limit fallbacks, missing materials, …).
messages: dict[str, str] = {}


# --------------------------------------------------------------------------- settings


def _settings(scene):
    prt = getattr(scene, "prt", None)
    model = str(getattr(prt, "light_model", "LOCAL")) if prt is not None else "LOCAL"
    window = str(getattr(prt, "window", "NONE")).lower() if prt is not None else "none"
    return model, window


def baked_objects(scene):
    """Mesh objects of ``scene`` whose mesh carries a PRT bake (layout metadata present)."""
    return [ob for ob in scene.objects if ob.type == "MESH" and layout.has_transfer(ob.data)]


# --------------------------------------------------------------------------- node building


class _Graph:
    """Tiny node emitter with constant folding; values are floats or output sockets."""

    def __init__(self, tree):
        self.tree = tree
        self.col = 0
        self.row = 0

    def _place(self, node):
        node.location = (self.col * 180.0, -self.row * 40.0)
        self.row += 1
        if self.row > 60:
            self.row, self.col = 0, self.col + 1
        return node

    def new(self, kind, **props):
        node = self._place(self.tree.nodes.new(kind))
        for key, value in props.items():
            setattr(node, key, value)
        return node

    def _feed(self, socket, value):
        if isinstance(value, (int, float)):
            socket.default_value = float(value)
        else:
            self.tree.links.new(value, socket)

    def math(self, op, a, b=0.0, c=0.0):
        consts = [isinstance(v, (int, float)) for v in (a, b, c)]
        if all(consts):
            return _fold(op, float(a), float(b), float(c))
        if op == "MULTIPLY":
            for x, y in ((a, b), (b, a)):
                if isinstance(x, (int, float)):
                    if x == 0.0:
                        return 0.0
                    if x == 1.0:
                        return y
        if op == "ADD":
            for x, y in ((a, b), (b, a)):
                if isinstance(x, (int, float)) and x == 0.0:
                    return y
        if op == "SUBTRACT" and isinstance(b, (int, float)) and b == 0.0:
            return a
        node = self.new("ShaderNodeMath", operation=op)
        node.use_clamp = False
        for socket, value in zip(node.inputs, (a, b, c)):
            self._feed(socket, value)
        return node.outputs[0]

    def mul(self, a, b):
        return self.math("MULTIPLY", a, b)

    def add(self, a, b):
        return self.math("ADD", a, b)

    def sub(self, a, b):
        return self.math("SUBTRACT", a, b)

    def vec(self, op, a, b=None, c=None, out=0):
        node = self.new("ShaderNodeVectorMath", operation=op)
        for socket, value in zip(node.inputs, (a, b, c)):
            if value is None:
                continue
            if isinstance(value, (tuple, list)):
                socket.default_value = value
            elif isinstance(value, (int, float)):
                socket.default_value = (float(value),) * 3
            else:
                self.tree.links.new(value, socket)
        return node.outputs[out]

    def combine(self, x, y, z):
        node = self.new("ShaderNodeCombineXYZ")
        for socket, value in zip(node.inputs, (x, y, z)):
            self._feed(socket, value)
        return node.outputs[0]

    def separate(self, v):
        node = self.new("ShaderNodeSeparateXYZ")
        self.tree.links.new(v, node.inputs[0])
        return node.outputs[0], node.outputs[1], node.outputs[2]


def _fold(op, a, b, c):
    if op == "MULTIPLY":
        return a * b
    if op == "ADD":
        return a + b
    if op == "SUBTRACT":
        return a - b
    if op == "MULTIPLY_ADD":
        return a * b + c
    if op == "DIVIDE":
        return a / b if b != 0.0 else 0.0
    raise ValueError(op)


def _basis(g: _Graph, x, y, z, order):
    """Real SH basis of a unit vector (sockets x, y, z) as values: same recurrence as ``sh``."""
    out = [0.0] * (order * order)
    qmm = math.sqrt(1.0 / (4.0 * math.pi))
    c_m, s_m = 1.0, 0.0
    for m in range(order):
        if m > 0:
            qmm *= -math.sqrt((2.0 * m + 1.0) / (2.0 * m))
            c_m, s_m = (g.sub(g.mul(x, c_m), g.mul(y, s_m)), g.add(g.mul(x, s_m), g.mul(y, c_m)))
        scale = qmm * (math.sqrt(2.0) if m > 0 else 1.0)
        q2 = q1 = None
        for l in range(m, order):
            if l == m:
                q = scale
            elif l == m + 1:
                q = g.mul(z, math.sqrt(2.0 * m + 3.0) * scale)
            else:
                a = math.sqrt((4.0 * l * l - 1.0) / (l * l - m * m))
                b = math.sqrt(((l - 1.0) ** 2 - m * m) / (4.0 * (l - 1.0) ** 2 - 1.0))
                q = g.math("MULTIPLY_ADD", g.mul(z, a), q1, g.mul(q2, -a * b))
            base = l * (l + 1)
            if m == 0:
                out[base] = q
            else:
                out[base + m] = g.mul(c_m, q)
                out[base - m] = g.mul(s_m, q)
            q2, q1 = q1, q
    return out


def _cap_shape(g: _Graph, x, order, sigma):
    """``f_l`` of ``lights._cap_shape`` in nodes: ``(I_l/x²)·σ_l`` outside, ``(2, 0, …)`` inside."""
    outside = g.math("LESS_THAN", x, 1.0)
    xm = g.math("MINIMUM", x, 1.0)
    c = g.math("SQRT", g.mul(g.sub(1.0, xm), g.add(1.0, xm)))
    inv = g.math("DIVIDE", 1.0, g.add(1.0, c))
    f = [g.math("MULTIPLY_ADD", outside, g.sub(inv, 2.0), 2.0)]
    p_prev, p = 1.0, c
    dp_prev, dp = 0.0, 1.0
    for l in range(1, order):
        f.append(g.mul(outside, g.mul(dp, sigma[l] / (l * (l + 1.0)))))
        if l + 1 < order:
            dp_prev, dp = dp, g.math("MULTIPLY_ADD", p, 2.0 * l + 1.0, dp_prev)
            p_prev, p = p, g.math("MULTIPLY_ADD", g.mul(c, p), (2.0 * l + 1.0) / (l + 1.0),
                                  g.mul(p_prev, -l / (l + 1.0)))
    return f


def group_name(order, channels, n_points, window="none"):
    return f"{GROUP_PREFIX} o{order} c{channels} p{n_points} {window}"


def _transfer_sum(g, weights, attrs_per_channel):
    """``Σ_i w_i T_i`` per channel from the attribute nodes (4 coefficients each)."""
    sums = []
    for attrs in attrs_per_channel:
        total = 0.0
        for k, node in enumerate(attrs):
            w = weights[4 * k: 4 * k + 4] + [0.0] * (4 - len(weights[4 * k: 4 * k + 4]))
            part = 0.0
            if any(not isinstance(v, float) or v != 0.0 for v in w[:3]):
                part = g.vec("DOT_PRODUCT", g.combine(*w[:3]), node.outputs["Color"], out=1)
            if not isinstance(w[3], float) or w[3] != 0.0:
                part = g.math("MULTIPLY_ADD", w[3], node.outputs["Alpha"], part)
            total = g.add(total, part)
        sums.append(total)
    return sums


def _as_vector(g, sums):
    if len(sums) == 1:
        s = sums[0]
        return (s, s, s) if isinstance(s, float) else s
    if all(isinstance(s, float) for s in sums):
        return tuple(sums)
    return g.combine(*sums)


def build_group(order, channels, n_points, window="none"):
    """The shared shading node group (created once; rebuilt only if it is incomplete)."""
    name = group_name(order, channels, n_points, window)
    tree = bpy.data.node_groups.get(name)
    if tree is not None and tree.get("prt_complete"):
        return tree
    if tree is None:
        tree = bpy.data.node_groups.new(name, "ShaderNodeTree")
    tree.nodes.clear()
    tree.interface.clear()
    n2 = order * order
    tree.interface.new_socket("Color", in_out="OUTPUT", socket_type="NodeSocketColor")
    # Every input is a 3-vector so ``inputs.foreach_set`` writes them all in one call (a socket
    # write through RNA costs ~30 µs; the handler's 1 ms budget cannot afford n² of them).
    albedo_socket = tree.interface.new_socket("Albedo", in_out="INPUT", socket_type="NodeSocketVector")
    albedo_socket.default_value = (0.8, 0.8, 0.8)
    for i in range(n2):
        # Vector, not Color: group colour inputs clamp negative values, SH coefficients are signed.
        s = tree.interface.new_socket(f"L{i}", in_out="INPUT", socket_type="NodeSocketVector")
        s.default_value = (0.0, 0.0, 0.0)
        s.min_value, s.max_value = -core_lights.AMPLITUDE_MAX, core_lights.AMPLITUDE_MAX
    g = _Graph(tree)
    gin = g.new("NodeGroupInput")
    gout = g.new("NodeGroupOutput")
    names = layout.attribute_names(order, channels)
    per = len(names) // channels
    attrs = [g.new("ShaderNodeAttribute", attribute_type="GEOMETRY", attribute_name=nm, name=nm, label=nm)
             for nm in names]
    attrs_per_channel = [attrs[c * per:(c + 1) * per] for c in range(channels)]

    # Distant light: Σ_i L_i ⊙ T_i.
    split = {node.name: g.separate(node.outputs["Color"]) + (node.outputs["Alpha"],) for node in attrs}
    total = None
    for i in range(n2):
        k, j = divmod(i, 4)
        comps = [split[attrs_per_channel[c][k].name][j] for c in range(channels)]
        t = comps[0] if channels == 1 else g.combine(*comps)
        total = g.vec("MULTIPLY_ADD", gin.outputs[f"L{i}"], t, total if total is not None else (0.0, 0.0, 0.0))

    # Local sphere lights, evaluated per shading point.
    sigma = list(core_lights._window_factors(window, order)) if window != "none" else [1.0] * order
    if n_points:
        position = g.new("ShaderNodeNewGeometry").outputs["Position"]
    for j in range(n_points):
        pos = g.new("ShaderNodeCombineXYZ", name=f"light{j}_pos", label=f"light {j} position")
        rad = g.new("ShaderNodeValue", name=f"light{j}_radius", label=f"light {j} radius")
        phi = g.new("ShaderNodeCombineXYZ", name=f"light{j}_phi", label=f"light {j} colour·power/2π")
        soft = g.new("ShaderNodeValue", name=f"light{j}_soft", label=f"light {j} soft falloff")
        d_vec = g.vec("ADD", g.vec("SUBTRACT", pos.outputs[0], position), (0.0, 0.0, _DIR_EPS))
        d2 = g.vec("DOT_PRODUCT", d_vec, d_vec, out=1)
        r = rad.outputs[0]
        q = g.math("SQRT", g.math("MULTIPLY_ADD", soft.outputs[0], g.mul(r, r), d2))
        d_eff = g.math("MAXIMUM", q, core_lights.DIST_MIN)
        x = g.math("DIVIDE", rad.outputs[0], d_eff)
        f = _cap_shape(g, x, order, sigma)
        ux, uy, uz = g.separate(g.vec("NORMALIZE", d_vec))
        y = _basis(g, ux, uy, uz, order)
        band = sh.band_of(order)
        weights = [g.mul(f[band[i]], y[i]) for i in range(n2)]
        sums = _transfer_sum(g, weights, attrs_per_channel)
        reach = g.math("MAXIMUM", d_eff, rad.outputs[0])
        inv2 = g.math("DIVIDE", 1.0, g.mul(reach, reach))
        amp = g.vec("MINIMUM", _scale(g, phi.outputs[0], inv2), (core_lights.AMPLITUDE_MAX,) * 3)
        amp = g.vec("MAXIMUM", amp, (-core_lights.AMPLITUDE_MAX,) * 3)  # a negative power subtracts
        total = g.vec("MULTIPLY_ADD", amp, _as_vector(g, sums), total)

    clamped = g.vec("MAXIMUM", total, (0.0, 0.0, 0.0))
    shaded = g.vec("MULTIPLY", clamped, gin.outputs["Albedo"])
    shaded = g.vec("MINIMUM", shaded, (core_lights.AMPLITUDE_MAX,) * 3)
    tree.links.new(shaded, gout.inputs["Color"])
    tree["prt_complete"] = 1
    tree["prt_order"] = order
    tree["prt_points"] = n_points
    return tree


def _scale(g, vector, factor):
    node = g.new("ShaderNodeVectorMath", operation="SCALE")
    g.tree.links.new(vector, node.inputs[0])
    g._feed(node.inputs["Scale"], factor)
    return node.outputs[0]


# --------------------------------------------------------------------------- drivers


_TWO_PI = repr(2.0 * math.pi)


def _drive(tree, path, index, expression, variables):
    fcurve = tree.driver_add(path, index) if index is not None else tree.driver_add(path)
    drv = fcurve.driver
    drv.type = "SCRIPTED"
    while drv.variables:
        drv.variables.remove(drv.variables[0])
    for name, kind, ident, spec in variables:
        var = drv.variables.new()
        var.name = name
        var.type = kind
        target = var.targets[0]
        if kind == "TRANSFORMS":
            target.id = ident
            target.transform_type = spec
            target.transform_space = "WORLD_SPACE"
        else:
            target.id_type = "LIGHT"
            target.id = ident
            target.data_path = spec
    drv.expression = expression
    for mod in list(fcurve.modifiers):
        fcurve.modifiers.remove(mod)


def _driver_targets(tree) -> list[str]:
    return [str(n) for n in tree.get("prt_lights", [])]


def target_lights(tree, light_objects) -> None:
    """Point the group's drivers at ``light_objects`` (one per Point-light slot, in order)."""
    names = [ob.name for ob in light_objects]
    if _driver_targets(tree) == names and tree.animation_data is not None:
        if all(fc.driver.is_valid for fc in tree.animation_data.drivers):
            return
    if tree.animation_data is not None:
        for fc in list(tree.animation_data.drivers):
            tree.driver_remove(fc.data_path, fc.array_index)
    for j, ob in enumerate(light_objects):
        pos = f'nodes["light{j}_pos"].inputs[{{}}].default_value'
        for k, axis in enumerate("XYZ"):
            _drive(tree, pos.format(k), None, "v", [("v", "TRANSFORMS", ob, f"LOC_{axis}")])
        _drive(tree, f'nodes["light{j}_radius"].outputs[0].default_value', None, "r",
               [("r", "SINGLE_PROP", ob.data, "shadow_soft_size")])
        if hasattr(ob.data, "use_soft_falloff"):
            _drive(tree, f'nodes["light{j}_soft"].outputs[0].default_value', None, "s",
                   [("s", "SINGLE_PROP", ob.data, "use_soft_falloff")])
        for k in range(3):
            _drive(tree, f'nodes["light{j}_phi"].inputs[{k}].default_value', None,
                   f"e*c/{_TWO_PI}",
                   [("e", "SINGLE_PROP", ob.data, "energy"), ("c", "SINGLE_PROP", ob.data, f"color[{k}]")])
    tree["prt_lights"] = names


# --------------------------------------------------------------------------- materials


def _output_nodes(tree):
    return [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]


def _albedo_source(tree):
    """(linked output socket or None, RGBA default) of the Base Color feeding the output."""
    shaders = []
    for out in sorted(_output_nodes(tree), key=lambda n: not n.is_active_output):
        surface = out.inputs.get("Surface")
        if surface is not None and surface.is_linked:
            shaders.append(surface.links[0].from_node)
    for shader in shaders:
        name = _BASE_COLOR.get(shader.bl_idname)
        if name is None:
            continue
        socket = shader.inputs[name]
        if socket.is_linked:
            return socket.links[0].from_socket, None
        return None, tuple(socket.default_value)
    return None, None


def _preview_albedo_source(material):
    """The albedo for a preview copy, read from its original (the copy's output is rewired).

    Node names survive ``Material.copy()``, so the original's Base Color link is found again in
    the copy by node name and socket identifier.
    """
    tree = material.node_tree
    original = bpy.data.materials.get(str(material.get(MATERIAL_KEY, "")) or "")
    if original is None or original.node_tree is None:
        principled = next((n for n in tree.nodes if n.bl_idname in _BASE_COLOR), None)
        if principled is None:
            return None, None
        return None, tuple(principled.inputs[_BASE_COLOR[principled.bl_idname]].default_value)
    source, default = _albedo_source(original.node_tree)
    if source is None:
        return None, default
    node = tree.nodes.get(source.node.name)
    match = next((o for o in node.outputs if o.identifier == source.identifier), None) if node else None
    return match, (None if match is not None else tuple(original.diffuse_color))


def _upstream_attributes(socket) -> set:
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


def attribute_budget(order, channels, albedo_socket) -> tuple[int, int]:
    """(attributes the preview reads, EEVEE's limit) for a transfer and an albedo branch."""
    n = layout.attribute_count(order, channels) + len(_upstream_attributes(albedo_socket))
    return n, EEVEE_MAX_ATTRIBUTES


def _clear_prt_nodes(tree):
    for node in list(tree.nodes):
        if node.name in (GROUP_NODE, EMISSION_NODE, CPU_ATTRIBUTE_NODE):
            tree.nodes.remove(node)


def _wire_preview(material, group, fallback):
    """Rewire ``material`` (a preview copy) so every output shows the PRT shading."""
    tree = material.node_tree
    _clear_prt_nodes(tree)
    source, default = _preview_albedo_source(material)
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.name = emission.label = EMISSION_NODE
    emission.inputs["Strength"].default_value = 1.0
    outs = _output_nodes(tree)
    if not outs:
        outs = [tree.nodes.new("ShaderNodeOutputMaterial")]
    x = max((n.location.x for n in outs), default=0.0)
    emission.location = (x, 300.0)
    if fallback:
        attr = tree.nodes.new("ShaderNodeAttribute")
        attr.name = attr.label = CPU_ATTRIBUTE_NODE
        attr.attribute_type = "GEOMETRY"
        attr.attribute_name = CPU_ATTRIBUTE
        attr.location = (x - 200.0, 300.0)
        tree.links.new(attr.outputs["Color"], emission.inputs["Color"])
    else:
        node = tree.nodes.new("ShaderNodeGroup")
        node.name = node.label = GROUP_NODE
        node.node_tree = group
        node.location = (x - 200.0, 300.0)
        if source is not None:
            tree.links.new(source, node.inputs["Albedo"])
        else:
            rgba = default if default is not None else tuple(material.diffuse_color)
            node.inputs["Albedo"].default_value = tuple(max(0.0, min(1.0, float(v))) for v in rgba[:3])
        tree.links.new(node.outputs["Color"], emission.inputs["Color"])
    for out in outs:
        tree.links.new(emission.outputs["Emission"], out.inputs["Surface"])
    return source


def _new_preview_material(ob, original, index):
    if original is not None:
        mat = original.copy()
    else:
        mat = bpy.data.materials.new("PRT")
        if mat.node_tree is None:  # Blender 4.x; Blender 5 materials always have nodes
            mat.use_nodes = True
        principled = next((n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None)
        if principled is not None:
            principled.inputs["Base Color"].default_value = (0.8, 0.8, 0.8, 1.0)
    mat.name = f"{original.name if original else 'No Material'} PRT {ob.name}"
    mat[MATERIAL_KEY] = original.name if original is not None else ""
    mat["prt_preview_object"] = ob.name
    mat["prt_preview_slot"] = index
    return mat


def original_material(material):
    """The user's material behind a preview copy (or ``material`` itself if it is not one).

    Code that reads materials while the preview is on (e.g. the bake's albedo) should go
    through this: a preview copy's output is the PRT emission, not the user's BSDF.
    """
    if material is None or MATERIAL_KEY not in material.keys():
        return material
    name = str(material[MATERIAL_KEY])
    return bpy.data.materials.get(name) if name else None


def _record(ob) -> dict | None:
    import json

    raw = ob.get(RECORD_KEY)
    if not raw:
        return None
    try:
        return json.loads(str(raw))
    except ValueError:
        return None


def _store_record(ob, record):
    import json

    ob[RECORD_KEY] = json.dumps(record)


def _enable_object(ob):
    """Show preview materials on ``ob`` (recording the slots first); returns the materials."""
    record = _record(ob)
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
        _store_record(ob, record)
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
    record = _record(ob)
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
    del ob[RECORD_KEY]
    if CPU_ATTRIBUTE in mesh.attributes:
        mesh.attributes.remove(mesh.attributes[CPU_ATTRIBUTE])
    messages.pop(ob.name, None)


def _cleanup():
    """Remove orphaned preview materials and unused shading groups (no duplicates left)."""
    for mat in list(bpy.data.materials):
        if MATERIAL_KEY in mat.keys() and mat.users == 0:
            bpy.data.materials.remove(mat)
    for tree in list(bpy.data.node_groups):
        if tree.name.startswith(GROUP_PREFIX) and tree.users == 0:
            bpy.data.node_groups.remove(tree)


# --------------------------------------------------------------------------- CPU shading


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


def element_albedo(ob, domain) -> np.ndarray:
    """Per-element linear albedo (E, 3) from the original materials (``scene_data`` rules)."""
    from .scene_data import material_albedo

    mesh = ob.data
    record = _record(ob)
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
    model, window = _settings(scene)
    if light_set is None or light_set.order != order:
        light_set = scene_lights.collect(scene, order, depsgraph=depsgraph)
    domain = str(meta["domain"])
    placed = scene_lights.evaluated(ob, depsgraph)
    distant = object_distant(light_set, placed, model, window)
    spheres = light_set.spheres if model == "LOCAL" else ()
    positions = _world_positions(ob, domain, np.array(placed.matrix_world, dtype=np.float64))
    return shading.shade(transfer, element_albedo(ob, domain), positions=positions,
                         spheres=spheres, distant=distant, window=None if window == "none" else window)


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


# --------------------------------------------------------------------------- public API


def _group_node(mat):
    tree = mat.node_tree
    return tree.nodes.get(GROUP_NODE) if tree is not None else None


def write_distant(scene, light_sets=None, depsgraph=None) -> int:
    """Write the distant inputs of every preview material (Sun, World, DISTANT Point lights).

    Cheap (no node or driver changes): what the handlers call per update. Returns the number
    of materials written.
    """
    model, window = _settings(scene)
    light_sets = {} if light_sets is None else light_sets
    written = 0
    for ob in baked_objects(scene):
        record = _record(ob)
        if record is None:
            continue
        nodes = [n for n in (_group_node(m) for m in _preview_materials(ob)) if n is not None]
        if not nodes:
            continue
        order = int(nodes[0].node_tree.get("prt_order", 0))
        if order < 1:
            continue
        lights = light_sets.get(order)
        if lights is None:
            lights = light_sets[order] = scene_lights.collect(scene, order, depsgraph=depsgraph)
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


def _preview_materials(ob):
    record = _record(ob) or {"slots": []}
    return [m for m in (bpy.data.materials.get(e["preview"]) for e in record["slots"]) if m is not None]


def cpu_for_all(scene) -> bool:
    """True when ``scene.prt.cpu_preview`` asks for a live CPU preview of every baked object."""
    prt = getattr(scene, "prt", None)
    return bool(getattr(prt, "cpu_preview", False))


def write_cpu(scene, cpu_all=False, light_sets=None, depsgraph=None) -> int:
    """Recompute ``prt_shaded`` for fallback objects (or every baked object with ``cpu_all``)."""
    cpu_all = cpu_all or cpu_for_all(scene)
    light_sets = {} if light_sets is None else light_sets
    count = 0
    for ob in baked_objects(scene):
        record = _record(ob)
        if record is None or not (cpu_all or record.get("fallback")):
            continue
        try:
            meta = layout.read_meta(ob.data)
            order = int(meta["order"])
            lights = light_sets.get(order)
            if lights is None:
                lights = light_sets[order] = scene_lights.collect(scene, order, depsgraph=depsgraph)
            write_cpu_preview(ob, cpu_shade(scene, ob, lights, depsgraph), str(meta["domain"]))
            count += 1
        except layout.LayoutError as exc:
            messages[ob.name] = str(exc)
    return count


def refresh(scene, cpu_all=False) -> list[str]:
    """Bring the preview in line with the bakes, lights and settings; returns the messages.

    Builds (or reuses) the shared groups, wires the preview materials, points the drivers at
    the current Point lights, writes the distant inputs and the CPU preview. Never duplicates
    groups or nodes: running it twice changes nothing.
    """
    model, window = _settings(scene)
    cpu_all = cpu_all or cpu_for_all(scene)
    light_sets: dict = {}
    out = []
    for ob in baked_objects(scene):
        try:
            meta = layout.read_meta(ob.data)
            order, channels = int(meta["order"]), int(meta["channels"])
        except (layout.LayoutError, KeyError, TypeError, ValueError) as exc:
            messages[ob.name] = str(exc)
            out.append(str(exc))
            continue
        lights = light_sets.get(order)
        if lights is None:
            lights = light_sets[order] = scene_lights.collect(scene, order)
        n_points = len(lights.spheres) if model == "LOCAL" else 0
        materials = _enable_object(ob)
        budget = max((attribute_budget(order, channels, _preview_albedo_source(m)[0])[0]
                      for m in materials if m.node_tree is not None), default=0)
        fallback = budget > EEVEE_MAX_ATTRIBUTES
        group = None
        if fallback:
            msg = (f"'{ob.name}' at order {order} needs {budget} geometry attributes but EEVEE reads at most "
                   f"{EEVEE_MAX_ATTRIBUTES} per material; its preview uses the CPU path (colour "
                   f"attribute '{CPU_ATTRIBUTE}').")
            messages[ob.name] = msg
            out.append(msg)
        else:
            messages.pop(ob.name, None)
            group = build_group(order, channels, n_points, window)
            target_lights(group, [scene.objects[name] for name in lights.sphere_names] if n_points else [])
        for mat in materials:
            node = _group_node(mat)
            current = node.node_tree if node is not None else None
            has_cpu = mat.node_tree.nodes.get(CPU_ATTRIBUTE_NODE) is not None
            if (fallback and not has_cpu) or (not fallback and current is not group):
                _wire_preview(mat, group, fallback)
        record = _record(ob)
        record["fallback"] = bool(fallback)
        _store_record(ob, record)
        if not fallback and not cpu_all and CPU_ATTRIBUTE in ob.data.attributes:
            ob.data.attributes.remove(ob.data.attributes[CPU_ATTRIBUTE])
    for ob in scene.objects:
        if _record(ob) is not None and (ob.type != "MESH" or not layout.has_transfer(ob.data)):
            _disable_object(ob)
    _cleanup()
    out.extend(n for ls in light_sets.values() for n in ls.notes)
    write_distant(scene, light_sets)
    write_cpu(scene, cpu_all, light_sets)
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
    return any(_record(ob) is not None for ob in scene.objects)


def band_limit_report(scene) -> list[dict]:
    """Per light: the share of its energy the bake's order holds and its ringing (see docs).

    A Point light's cap is measured from the nearest baked object's bounding-box centre (the
    largest cap a typical receiver sees); a Sun's cap is its angular radius. Each entry:
    ``light``, ``kind``, ``order``, ``sin_alpha``, ``energy_share``, ``negative_lobe``,
    ``receiver`` and a one-sentence ``message``.
    """
    _, window = _settings(scene)
    win = None if window == "none" else window
    obs = baked_objects(scene)
    orders = []
    for ob in obs:
        try:
            orders.append(int(layout.read_meta(ob.data)["order"]))
        except (layout.LayoutError, KeyError, TypeError, ValueError):
            continue
    order = max(orders) if orders else int(getattr(scene.prt, "order", 4))
    centres = {ob.name: object_center(ob) for ob in obs}
    out = []
    for light in scene_lights.light_objects(scene):
        kind = light.data.type
        receiver = ""
        if kind == "POINT":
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
