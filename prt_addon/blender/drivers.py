"""Drivers that copy each LOCAL Point or Spot light into its slot of a shading node group.

Simple expressions of the light's world location, ``shadow_soft_size``, ``use_soft_falloff``,
``energy`` and ``color``, and for a Spot its world −Z (``matrix_world`` column 2) and the two
smoothstep constants of ``spot_size`` and ``spot_blend``: no Python auto-run is needed, and
renders see them.
"""

from __future__ import annotations

import math

from . import compat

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
        var.type = "SINGLE_PROP" if kind == "OBJECT_PROP" else kind
        target = var.targets[0]
        if kind == "TRANSFORMS":
            target.id = ident
            target.transform_type = spec
            target.transform_space = "WORLD_SPACE"
        elif kind == "OBJECT_PROP":
            target.id_type = "OBJECT"
            target.id = ident
            target.data_path = spec
        else:
            target.id_type = "LIGHT"
            target.id = ident
            target.data_path = spec
    drv.expression = expression
    _pass_through(fcurve)


def _pass_through(fcurve) -> bool:
    """Make a driver F-curve return its driver's value unchanged; True if anything was removed.

    Blender gives a new driver F-curve two keyframes, (0, 0) and (1, 1) (earlier versions a
    Generator modifier), and maps the driver's value through their curve, which snaps a value
    within about 1e-4 of 0 or 1 onto the key: a 0.4 mW light read 0, and so did a radius below
    0.1 mm or a whole scene modelled in millimetres. Without keyframes and modifiers the F-curve
    passes the value through.
    """
    changed = len(fcurve.keyframe_points) > 0 or len(fcurve.modifiers) > 0
    fcurve.keyframe_points.clear()
    for mod in list(fcurve.modifiers):
        fcurve.modifiers.remove(mod)
    return changed


def repair(tree) -> int:
    """Clear the keyframes that files saved by earlier versions keep on ``tree``'s drivers.

    Returns the number of F-curves changed (0 for a tree this version made).
    """
    anim = tree.animation_data
    return sum(_pass_through(fc) for fc in anim.drivers) if anim is not None else 0


def _driver_targets(tree) -> list[str]:
    return [str(n) for n in tree.get("prt_lights", [])]


def target_lights(tree, light_objects) -> None:
    """Point the group's drivers at ``light_objects`` (one per Point-light slot, in order)."""
    names = [ob.name for ob in light_objects]
    if _driver_targets(tree) == names and tree.animation_data is not None:
        if all(fc.driver.is_valid for fc in tree.animation_data.drivers):
            repair(tree)
            return
    if tree.animation_data is not None:
        for fc in list(tree.animation_data.drivers):
            tree.driver_remove(fc.data_path, fc.array_index)
    for j, ob in enumerate(light_objects):
        if tree.nodes.get(f"light{j}_area") is not None:
            _area_drivers(tree, j, ob)
            continue
        pos = f'nodes["light{j}_pos"].inputs[{{}}].default_value'
        for k, axis in enumerate("XYZ"):
            _drive(tree, pos.format(k), None, "v", [("v", "TRANSFORMS", ob, f"LOC_{axis}")])
        _drive(tree, f'nodes["light{j}_radius"].outputs[0].default_value', None, "r",
               [("r", "SINGLE_PROP", ob.data, "shadow_soft_size")])
        if compat.has_soft_falloff(ob.data):
            _drive(tree, f'nodes["light{j}_soft"].outputs[0].default_value', None, "s",
                   [("s", "SINGLE_PROP", ob.data, "use_soft_falloff")])
        for k in range(3):
            _drive(tree, f'nodes["light{j}_phi"].inputs[{k}].default_value', None,
                   f"e*c/{_TWO_PI}",
                   [("e", "SINGLE_PROP", ob.data, "energy"), ("c", "SINGLE_PROP", ob.data, f"color[{k}]")])
        if tree.nodes.get(f"light{j}_axis") is not None and ob.data.type == "SPOT":
            _spot_drivers(tree, j, ob)
    tree["prt_lights"] = names


_QUAD = "h < 2"  # Light.shape as a driver reads it: SQUARE 0, RECTANGLE 1, DISK 4, ELLIPSE 5
_USES_Y = "h == 1 or h == 5"


def _area_drivers(tree, j, ob) -> None:
    """Slot ``j``'s Area light: its 8 world vertices (corners and edge midpoints of a Square or
    Rectangle, the equal-area octagon of a Disk or Ellipse, ``light_shapes.ellipse_polygon``),
    the emitting normal −Z, ``c·P/π`` and the area ``A`` (the nodes divide: ``L_e = c·P/(π A)``,
    ``light_shapes.area_light_radiance``), all from
    ``matrix_world``, ``shape``, ``size``, ``size_y``, ``energy`` and ``color``."""
    from ..core.lights import AREA_SLOT_SIDES

    data = ob.data
    size, size_y, shape = (("s", "SINGLE_PROP", data, "size"), ("w", "SINGLE_PROP", data, "size_y"),
                           ("h", "SINGLE_PROP", data, "shape"))
    n = AREA_SLOT_SIDES
    octagon = math.sqrt((2.0 * math.pi / n) / math.sin(2.0 * math.pi / n))
    for k in range(n):
        t = 2.0 * math.pi * k / n
        cu, su = round(math.cos(t), 12), round(math.sin(t), 12)
        qu, qv = (cu / max(abs(cu), abs(su)), su / max(abs(cu), abs(su)))  # the square's ring
        eu, ev = octagon * math.cos(t), octagon * math.sin(t)
        expr = (f"t + 0.5*s*({qu!r} if {_QUAD} else {eu!r})*x"
                f" + 0.5*(w if {_USES_Y} else s)*({qv!r} if {_QUAD} else {ev!r})*y")
        for i in range(3):
            _drive(tree, f'nodes["light{j}_v{k}"].inputs[{i}].default_value', None, expr,
                   [("t", "OBJECT_PROP", ob, f"matrix_world[3][{i}]"), ("x", "OBJECT_PROP", ob, f"matrix_world[0][{i}]"),
                    ("y", "OBJECT_PROP", ob, f"matrix_world[1][{i}]"), size, size_y, shape])
    for i in range(3):
        _drive(tree, f'nodes["light{j}_n"].inputs[{i}].default_value', None, "-z",
               [("z", "OBJECT_PROP", ob, f"matrix_world[2][{i}]")])
    cols = [(f"{c}{i}", "OBJECT_PROP", ob, f"matrix_world[{k}][{i}]") for c, k in (("a", 0), ("b", 1)) for i in range(3)]
    cross = "sqrt((a1*b2-a2*b1)*(a1*b2-a2*b1) + (a2*b0-a0*b2)*(a2*b0-a0*b2) + (a0*b1-a1*b0)*(a0*b1-a1*b0))"
    area = f"s*(w if {_USES_Y} else s)*(1 if {_QUAD} else pi/4)*{cross}"  # a driver expression holds 255 bytes
    _drive(tree, f'nodes["light{j}_area"].outputs[0].default_value', None, area, [size, size_y, shape] + cols)
    for i in range(3):
        _drive(tree, f'nodes["light{j}_le"].inputs[{i}].default_value', None, "e*c/pi",
               [("e", "SINGLE_PROP", data, "energy"), ("c", "SINGLE_PROP", data, f"color[{i}]")])


def _spot_drivers(tree, j, ob) -> None:
    """Slot ``j``'s Spot: the axis −Z (``matrix_world[2]`` is the Z column in an RNA path) and
    ``light_shapes.spot_smoothstep_terms`` (``inv_width = 1e30`` for a hard edge)."""
    for k in range(3):
        _drive(tree, f'nodes["light{j}_axis"].inputs[{k}].default_value', None, "-z",
               [("z", "OBJECT_PROP", ob, f"matrix_world[2][{k}]")])
    size = ("s", "SINGLE_PROP", ob.data, "spot_size")
    _drive(tree, f'nodes["light{j}_cone"].inputs[0].default_value', None, "cos(s/2)", [size])
    _drive(tree, f'nodes["light{j}_cone"].inputs[1].default_value', None, "1/max((1-cos(s/2))*b, 1e-30)",
           [size, ("b", "SINGLE_PROP", ob.data, "spot_blend")])
