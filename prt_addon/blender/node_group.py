"""The shared shading node group ``"PRT Shade o{order} c{channels} p{points} {window}"``.

It reads the transfer attributes (layout v1) and returns ``albedo · max(0, Σ_i L_i T_i)``: the
distant light (Sun, World, DISTANT Point lights) enters through its ``L0 … L{n²-1}`` vector
inputs; each LOCAL Point light is a sphere light evaluated **in the node tree** at every shading
point from its position, radius, ``Φ = colour·power/(2π)`` and Soft Falloff (value nodes that
``drivers`` keep equal to the light), with the factorisation of ``core/lights.py``:
``L_lm = Φ/max(q, r)² · f_l(sin α) · y_lm(ω̂)``, ``sin α = r/q``, ``q² = d² + s·r²``.
"""

from __future__ import annotations

import math

import bpy

from ..core import lights as core_lights
from ..core import sh
from . import layout

GROUP_PREFIX = "PRT Shade"
GROUP_NODE = "PRT Preview"  # the group node's name inside a preview material
_DIR_EPS = 1e-15  # lights.py: added to light directions' z so a zero vector has a direction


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


def build_group(order, channels, n_points, window="none", bounce=False):
    """The shared shading node group (created once; rebuilt only if it is incomplete).

    ``bounce``: add the near-light bounces (attribute ``prt_bounce``) before the albedo."""
    name = group_name(order, channels, n_points, window) + (" bounce" if bounce else "")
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
    if bounce:  # total = ρ·(max(0, Σ L·T) + prt_bounce)
        clamped = g.vec("ADD", clamped, g.new("ShaderNodeAttribute", attribute_type="GEOMETRY",
                                              attribute_name="prt_bounce", name="prt_bounce").outputs["Color"])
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


def group_node(mat):
    """The PRT group node of a preview material, or None."""
    tree = mat.node_tree
    return tree.nodes.get(GROUP_NODE) if tree is not None else None
