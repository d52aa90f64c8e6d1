"""The shared shading node group ``"PRT Shade o{order} c{channels} p{points} {window}"``.

It reads the transfer attributes (layout v1) and returns ``albedo · max(0, Σ_i L_i T_i)``: the
distant light (Sun, World, DISTANT Point lights) enters through its ``L0 … L{n²-1}`` vector
inputs; each LOCAL Point light is a sphere light evaluated **in the node tree** at every shading
point from its position, radius, ``Φ = colour·power/(2π)`` and Soft Falloff (value nodes that
``drivers`` keep equal to the light), with the factorisation of ``core/lights.py``:
``L_lm = Φ/max(q, r)² · f_l(sin α) · y_lm(ω̂)``, ``sin α = r/q``, ``q² = d² + s·r²``.

With distance shells (layout v2, ``shells`` K > 1, LOCAL lights present) each light is dotted
with every stored shell and blended by the weights of ``core.shells.shell_weights`` at
``s = d − r`` (docs/local_lights.md 1.3; an Area light: to the sphere enclosing its polygon),
the implicit zero shell (the unshadowed transfer) from ``n·ω̂`` by the addition theorem (``shells.unshadowed_light_dot``). The knots differ per object
(each bake's own diagonal), so they are group inputs set per preview material
(:func:`shell_inputs`); Sun, World and DISTANT lights read ``prt_t*`` only. For INTERREFLECTED
the LOCAL lights keep today's bounce, ``(T − T_∞,direct)·L``, on top of the shells' direct light.
"""

from __future__ import annotations

import math

import bpy
import numpy as np

from ..core import lights as core_lights
from ..core import sh
from ..core import shells as core_shells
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


def group_name(order, channels, n_points, window="none", shells=1, stored=0, kinds=""):
    """The shared group's name; one with distance shells (``shells`` K, ``stored`` attribute sets)
    adds ``s{K}`` (SHADOWED: K − 1 stored) or ``s{K}r`` (INTERREFLECTED: all K stored); one whose
    slots hold Spot or Area lights, or lights with Shadow off (``kinds``, a P/S/A/U/V letter per
    slot, ``scene_lights.SceneLights.slot_kinds``) adds ``k{kinds}``."""
    base = f"{GROUP_PREFIX} o{order} c{channels} p{n_points} {window}"
    if shells > 1 and n_points:
        base += f" s{shells}" + ("r" if stored == shells else "")
    kinds = _kinds(kinds, n_points)
    if kinds.strip("P"):
        base += " k" + kinds
    return base


def _kinds(kinds, n_points) -> str:
    return "".join(kinds)[:n_points].ljust(n_points, "P")


def shell_constant_count(shells: int) -> int:
    """Values the group's shell inputs hold: ``1/R_1``, the K ``log`` knots, the K − 1 ``1/Δ_k``."""
    return 2 * shells


def shell_constants(knots) -> list[float]:
    """``[1/R_1, ℓ_1 … ℓ_K, 1/(ℓ_2 − ℓ_1) … 1/(ℓ_K − ℓ_{K−1})]`` of the knots (K,) (float64
    here; the inputs store them as float32, as ``shell_weights(dtype=np.float32)`` rounds them)."""
    k = [float(v) for v in knots]
    ell = [math.log(v) for v in k]
    return [1.0 / k[0]] + ell + [1.0 / (ell[i + 1] - ell[i]) for i in range(len(k) - 1)]


def shell_input_names(shells: int) -> list[str]:
    return [f"Shells {i}" for i in range(-(-shell_constant_count(shells) // 3))]


def shell_inputs(node, knots) -> None:
    """Set a preview material's group node's shell inputs from its bake's knots."""
    values = shell_constants(knots)
    names = shell_input_names(len(knots))
    values = np.array(values + [0.0] * (3 * len(names) - len(values)), dtype=np.float32)
    for i, name in enumerate(names):
        socket = node.inputs.get(name)
        if socket is not None and not np.array_equal(np.array(socket.default_value, dtype=np.float32),
                                                     values[3 * i: 3 * i + 3]):
            socket.default_value = values[3 * i: 3 * i + 3].tolist()  # only on a change: no update loop


def _shell_weights(g, s, consts, k_count):
    """The node-friendly weights ``w_0 … w_K`` (docs/local_lights.md 1.3) of ``s`` (a socket),
    ``consts`` the sockets/values of :func:`shell_constants`."""
    inv_r1, ell_k, inv_d = consts[0], consts[1:1 + k_count], consts[1 + k_count:]

    def clamp(v):
        return g.math("MINIMUM", g.math("MAXIMUM", v, 0.0), 1.0)

    x = g.math("MINIMUM", g.math("MAXIMUM", s, -core_shells.S_CEIL), core_shells.S_CEIL)
    ell = g.math("LOGARITHM", g.math("MAXIMUM", x, core_shells.S_FLOOR), math.e)
    xr = g.mul(x, inv_r1)
    out = [clamp(g.sub(1.0, xr))]
    rise = clamp(xr)
    for k in range(k_count):
        if k > 0:
            rise = clamp(g.mul(g.sub(ell, ell_k[k - 1]), inv_d[k - 1]))
        if k + 1 < k_count:
            fall = clamp(g.mul(g.sub(ell_k[k + 1], ell), inv_d[k]))
            out.append(g.math("MINIMUM", rise, fall))
        else:
            out.append(rise)
    return out


def _unshadowed_dot(g, normal, ux, uy, uz, f, order):
    """``Σ_l (A_l/π)·f_l·(2l+1)/(4π)·P_l(n·ω̂)`` (``shells.unshadowed_light_dot``) in nodes."""
    a = sh.clamped_cosine_zonal(order) / math.pi * (2 * np.arange(order) + 1) / (4 * math.pi)
    c = g.vec("DOT_PRODUCT", g.vec("NORMALIZE", normal), g.combine(ux, uy, uz), out=1)
    out = g.mul(f[0], float(a[0]))
    p_prev, p = 1.0, c
    for l in range(1, order):
        if float(a[l]) != 0.0:
            out = g.math("MULTIPLY_ADD", g.mul(f[l], float(a[l])), p, out)
        if l + 1 < order:
            p_prev, p = p, g.math("MULTIPLY_ADD", g.mul(c, p), (2.0 * l + 1.0) / (l + 1.0),
                                  g.mul(p_prev, -l / (l + 1.0)))
    return out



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


def _coefficient_sources(g, names, texture):
    """The nodes the coefficients ``names`` (packing order) are read from: Attribute nodes of those
    names, or — a texture bake (``texture``) — Image Texture nodes with the same ``Color`` and
    ``Alpha`` outputs: tile ``names[k]`` of ``texture["image"]`` sampled at the object's UV map
    ``texture["uv_map"]`` times ``texture["tiles"][name]``'s (scale, offset), linear, extended at
    the border, the image Non-Color (``blender.texture``)."""
    if texture is None:
        return [g.new("ShaderNodeAttribute", attribute_type="GEOMETRY", attribute_name=nm, name=nm, label=nm)
                for nm in names]
    uv = g.new("ShaderNodeUVMap")
    uv.uv_map = texture["uv_map"]
    image = bpy.data.images[texture["image"]]
    nodes = []
    for name in names:
        scale, offset = texture["tiles"][name]
        at = g.vec("MULTIPLY_ADD", uv.outputs["UV"], (scale[0], scale[1], 1.0), (offset[0], offset[1], 0.0))
        node = g.new("ShaderNodeTexImage", name=name, label=name, interpolation="Linear", extension="EXTEND")
        node.image = image
        g.tree.links.new(at, node.inputs["Vector"])
        nodes.append(node)
    return nodes


def _same_image(tree, order, channels, texture) -> bool:
    """False when a texture group's tile nodes no longer show ``texture["image"]`` (re-baked)."""
    if texture is None:
        return True
    node = tree.nodes.get(layout.attribute_names(order, channels)[0])
    return node is not None and getattr(node, "image", None) is not None and node.image.name == texture["image"]


def texture_group_name(base: str, texture) -> str:
    """A texture bake's group is its object's own (one image per object): the image in the name."""
    return f"{base} tex {texture['image']}" if texture else base


def build_group(order, channels, n_points, window="none", shells=1, stored=0, kinds="", bounce=False, texture=None):
    """The shared shading node group (created once; rebuilt only if it is incomplete).

    ``shells`` K > 1 and ``stored`` shell attribute sets (K − 1 for SHADOWED, K for
    INTERREFLECTED; layout v2): the LOCAL lights (Point, Spot, Area) are shaded with the distance shells.
    ``kinds`` (a letter per slot): ``S`` slots get the Spot cone factor, ``A`` slots are Area
    lights shaded by their equivalent cap (:func:`_area_slot`); ``U`` (Point) and ``V`` (Spot)
    slots have Shadow off: the unshadowed transfer of the shading normal (:func:`_unshadowed_dot`)
    instead of the baked one.
    ``bounce``: add the near-light bounces (attribute ``prt_bounce``) before the albedo; the
    Point lights then read the direct shells alone (their bounce is ``prt_bounce``).
    ``texture`` (a texture bake, layout v3: ``image``, ``uv_map``, ``tiles``): the coefficients come
    from the image's tiles instead of attributes (:func:`_coefficient_sources`), the shells too."""
    use_shells = shells > 1 and n_points > 0
    kinds = _kinds(kinds, n_points)
    name = group_name(order, channels, n_points, window, shells, stored, kinds) + (" bounce" if bounce else "")
    name = texture_group_name(name, texture)
    tree = bpy.data.node_groups.get(name)
    if tree is not None and tree.get("prt_complete") and _same_image(tree, order, channels, texture):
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
    if use_shells:
        for nm in shell_input_names(shells):  # after the L inputs: write_distant's indices hold
            tree.interface.new_socket(nm, in_out="INPUT", socket_type="NodeSocketVector").default_value = (0.0, 0.0, 0.0)
    g = _Graph(tree)
    gin = g.new("NodeGroupInput")
    gout = g.new("NodeGroupOutput")
    names = layout.attribute_names(order, channels)
    per = len(names) // channels
    attrs = _coefficient_sources(g, names, texture)
    attrs_per_channel = [attrs[c * per:(c + 1) * per] for c in range(channels)]
    shell_attrs = []
    normal = None
    if use_shells:
        names_s = layout.shell_attribute_names(order, stored)
        per_s = layout.attribute_count(order)
        nodes_s = _coefficient_sources(g, names_s, texture)
        shell_attrs = [[nodes_s[j * per_s:(j + 1) * per_s]] for j in range(stored)]
        if stored == shells - 1:
            shell_attrs.append(attrs_per_channel)  # SHADOWED: the ∞ direct shell is prt_t*
        consts = []
        for nm in shell_input_names(shells):
            consts.extend(g.separate(gin.outputs[nm]))
        consts = consts[:shell_constant_count(shells)]
        normal = g.new("ShaderNodeNewGeometry").outputs["Normal"]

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

    def shelled(weights, dist, unit, f):
        """A light's ``Σ L·T`` through the shells at the distance ``dist()`` builds (one channel;
        called after the dot products, so a Point slot's nodes keep their order: golden)."""
        dots = [_transfer_sum(g, weights, sa)[0] for sa in shell_attrs]  # single channel each
        w = _shell_weights(g, dist(), consts, shells)
        blended = g.mul(w[0], _unshadowed_dot(g, normal, *unit, f, order))
        for k in range(shells):
            blended = g.math("MULTIPLY_ADD", w[k + 1], dots[k], blended)
        if stored == shells and not bounce:  # INTERREFLECTED: today's bounce on top, (T − T_∞,direct)·L
            return [g.add(g.sub(part, dots[-1]), blended) for part in _transfer_sum(g, weights, attrs_per_channel)]
        return [blended]

    for j in range(n_points):
        if kinds[j] == "A":
            total = _area_slot(g, j, position, order, attrs_per_channel, total, shelled if use_shells else None)
            continue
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
        u = g.vec("NORMALIZE", d_vec)
        ux, uy, uz = g.separate(u)
        if kinds[j] in "UV":  # Shadow off: no transfer, no shells, no bounce
            if normal is None:
                normal = g.new("ShaderNodeNewGeometry").outputs["Normal"]
            sums = [_unshadowed_dot(g, normal, ux, uy, uz, f, order)]
        else:
            y = _basis(g, ux, uy, uz, order)
            band = sh.band_of(order)
            weights = [g.mul(f[band[i]], y[i]) for i in range(n2)]
            if use_shells:
                sums = shelled(weights, lambda: g.sub(g.math("SQRT", d2), r), (ux, uy, uz), f)
            else:
                sums = _transfer_sum(g, weights, attrs_per_channel)
        reach = g.math("MAXIMUM", d_eff, rad.outputs[0])
        inv2 = g.math("DIVIDE", 1.0, g.mul(reach, reach))
        amp = g.vec("MINIMUM", _scale(g, phi.outputs[0], inv2), (core_lights.AMPLITUDE_MAX,) * 3)
        amp = g.vec("MAXIMUM", amp, (-core_lights.AMPLITUDE_MAX,) * 3)  # a negative power subtracts
        if kinds[j] in "SV":
            amp = _scale(g, amp, _spot_cone(g, j, u, x))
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
    if use_shells:
        tree["prt_shells"] = shells
    return tree


def _area_slot(g, j, position, order, attrs_per_channel, total, shelled=None):
    """Slot ``j``'s Area light (``core.lights.area_local_terms``): a cap of radiance ``L_e`` with
    the 8-vertex polygon's exact solid angle Ω (a fan of Van Oosterom–Strackee triangles) along
    its irradiance vector ``½ Σ_e Θ_e n_e``, one-sided (Ω = 0 on or behind the plane). Without
    shells it takes the whole transfer; with them (``shelled``, ``build_group``'s shell blend) the
    shells at ``s = |c − p| − r``, ``c`` the vertices' mean (the polygon's centroid: a Square or
    Rectangle with its edge midpoints, the equal-area octagon) and ``r`` the largest ``|v_k − c|``.
    Value nodes kept by drivers: ``light{j}_v0 … v7`` (world vertices), ``light{j}_n`` (the
    emitting normal, −Z), ``light{j}_le`` (``c·P/π``) and ``light{j}_area``."""
    verts = [g.new("ShaderNodeCombineXYZ", name=f"light{j}_v{k}", label=f"light {j} vertex {k}")
             for k in range(core_lights.AREA_SLOT_SIDES)]
    normal = g.new("ShaderNodeCombineXYZ", name=f"light{j}_n", label=f"light {j} emitting normal")
    le = g.new("ShaderNodeCombineXYZ", name=f"light{j}_le", label=f"light {j} colour·power/π")
    area = g.new("ShaderNodeValue", name=f"light{j}_area", label=f"light {j} area").outputs[0]
    inv_area = g.math("DIVIDE", g.math("GREATER_THAN", area, core_lights.AREA_MIN * (1.0 - 1e-6)),
                      g.math("MAXIMUM", area, core_lights.AREA_MIN))  # dark below AREA_MIN
    radiance = g.vec("MINIMUM", _scale(g, le.outputs[0], inv_area), (core_lights.AMPLITUDE_MAX,) * 3)
    radiance = g.vec("MAXIMUM", radiance, (-core_lights.AMPLITUDE_MAX,) * 3)
    a = [g.vec("SUBTRACT", v.outputs[0], position) for v in verts]
    ln = [g.vec("LENGTH", v, out=1) for v in a]
    k_count = len(a)
    # irradiance vector: Θ_e / |a_i × a_{i+1}| · (a_i × a_{i+1}) per edge
    vector = None
    dots = []
    for i in range(k_count):
        cr = g.vec("CROSS_PRODUCT", a[i], a[(i + 1) % k_count])
        dt = g.vec("DOT_PRODUCT", a[i], a[(i + 1) % k_count], out=1)
        dots.append(dt)
        cl = g.vec("LENGTH", cr, out=1)
        term = _scale(g, cr, g.math("DIVIDE", g.math("ARCTAN2", cl, dt), cl))
        vector = term if vector is None else g.vec("ADD", vector, term)
    # solid angle: the fan (0, i, i+1), 2·atan2(a_0·(a_i × a_{i+1}), |a_0||a_i||a_{i+1}| + …)
    omega = 0.0
    for i in range(1, k_count - 1):
        det = g.vec("DOT_PRODUCT", a[0], g.vec("CROSS_PRODUCT", a[i], a[i + 1]), out=1)
        d0i = dots[0] if i == 1 else g.vec("DOT_PRODUCT", a[0], a[i], out=1)
        d0j = dots[-1] if i + 1 == k_count - 1 else g.vec("DOT_PRODUCT", a[0], a[i + 1], out=1)
        den = g.mul(g.mul(ln[0], ln[i]), ln[i + 1])
        den = g.math("MULTIPLY_ADD", d0i, ln[i + 1], den)
        den = g.math("MULTIPLY_ADD", d0j, ln[i], den)
        den = g.math("MULTIPLY_ADD", dots[i], ln[0], den)
        omega = g.add(omega, g.math("ARCTAN2", det, den))
    front = g.math("LESS_THAN", g.vec("DOT_PRODUCT", a[0], normal.outputs[0], out=1), 0.0)
    omega = g.mul(g.mul(g.math("ABSOLUTE", omega), 2.0), front)
    f = g.math("MINIMUM", g.mul(omega, 1.0 / (2.0 * math.pi)), 1.0)  # 1 − cos α
    x = g.math("MINIMUM", g.math("SQRT", g.math("MAXIMUM", g.mul(f, g.sub(2.0, f)), 0.0)), 1.0 - 1e-6)
    shape = _cap_shape(g, x, order, [1.0] * order)
    toward = g.math("SIGN", g.vec("DOT_PRODUCT", vector, a[0], out=1))
    ux, uy, uz = g.separate(g.vec("NORMALIZE", _scale(g, vector, toward)))
    y = _basis(g, ux, uy, uz, order)
    band = sh.band_of(order)
    weights = [g.mul(shape[band[i]], y[i]) for i in range(order * order)]
    if shelled is None:
        sums = _transfer_sum(g, weights, attrs_per_channel)
    else:
        def dist():  # |c − p| − r: c the vertices' mean, r the farthest vertex from it
            centre = verts[0].outputs[0]
            for v in verts[1:]:
                centre = g.vec("ADD", centre, v.outputs[0])
            centre = _scale(g, centre, 1.0 / k_count)
            reach = g.vec("LENGTH", g.vec("SUBTRACT", verts[0].outputs[0], centre), out=1)
            for v in verts[1:]:
                reach = g.math("MAXIMUM", reach, g.vec("LENGTH", g.vec("SUBTRACT", v.outputs[0], centre), out=1))
            return g.sub(g.vec("LENGTH", g.vec("SUBTRACT", centre, position), out=1), reach)

        sums = shelled(weights, dist, (ux, uy, uz), shape)
    amp = _scale(g, radiance, g.mul(g.mul(x, x), 2.0 * math.pi))
    return g.vec("MULTIPLY_ADD", amp, _as_vector(g, sums), total)


def _spot_cone(g, j, u, x):
    """Slot ``j``'s Spot cone factor (``core.lights.spot_cone``) in nodes: ``u`` the unit
    direction to the light, ``x = r/max(q, DIST_MIN)`` the cap's ``sin α``; the value nodes
    ``light{j}_axis`` (world −Z) and ``light{j}_cone`` (``cos_half``, ``inv_width`` of
    ``light_shapes.spot_smoothstep_terms``) are kept by drivers. Three smoothsteps at
    ``γ − α/√2, γ, γ + α/√2`` weighted ¼ ½ ¼ (``light_shapes.spot_factor_blurred``)."""
    axis = g.new("ShaderNodeCombineXYZ", name=f"light{j}_axis", label=f"light {j} spot axis")
    cone = g.new("ShaderNodeCombineXYZ", name=f"light{j}_cone", label=f"light {j} cos_half, inv_width")
    cos_half, inv_width = cone.inputs[0], cone.inputs[1]
    cos_half.default_value, inv_width.default_value = -1.0, 1e30  # factor 1 until the drivers run
    cos_g = g.mul(g.vec("DOT_PRODUCT", u, g.vec("NORMALIZE", axis.outputs[0]), out=1), -1.0)
    gamma = g.math("ARCCOSINE", g.math("MINIMUM", g.math("MAXIMUM", cos_g, -1.0), 1.0))
    s = g.mul(g.math("ARCSINE", g.math("MINIMUM", x, 1.0)), 1.0 / math.sqrt(2.0))
    sep = g.separate(cone.outputs[0])

    def smooth(angle):
        t = g.mul(g.sub(g.math("COSINE", angle), sep[0]), sep[1])
        t.node.use_clamp = True
        return g.mul(g.mul(t, t), g.math("MULTIPLY_ADD", t, -2.0, 3.0))

    out = g.mul(smooth(gamma), 0.5)
    out = g.math("MULTIPLY_ADD", smooth(g.sub(gamma, s)), 0.25, out)  # cos is even: |γ − s| needless
    return g.math("MULTIPLY_ADD", smooth(g.math("MINIMUM", g.add(gamma, s), math.pi)), 0.25, out)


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
