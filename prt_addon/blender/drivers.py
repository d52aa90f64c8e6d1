"""Drivers that copy each LOCAL Point light into its slot of a shading node group.

Simple expressions of the light's world location, ``shadow_soft_size``, ``use_soft_falloff``,
``energy`` and ``color``: no Python auto-run is needed, and renders see them.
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
    tree["prt_lights"] = names
