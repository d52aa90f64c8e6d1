"""What differs between the Blender releases the add-on supports (4.2 LTS … 5.x), in one place.

Every version-dependent branch of the add-on, its tests and its scripts goes through here; none
compares ``bpy.app.version`` anywhere else. Each helper tests for the feature itself (a property,
an enum item, an operator) rather than for a version number, so a release that back-ports or
drops something is handled by what it has. docs/compat.md lists each difference.

- node trees on demand: in 4.x a new Material or World has no node tree until ``use_nodes``
  is set; in 5.x both always have one (``use_nodes`` is deprecated there).
- Soft Falloff (``Light.use_soft_falloff``, Point/Spot lights) exists from 4.0 only.
- the default World: ``read_factory_settings(use_empty=True)`` leaves ``scene.world`` empty or
  nodeless depending on the release.
- the panorama camera: its type (Equirectangular, …) and latitude/longitude ranges are properties
  of the Camera in 4.x/5.x builds that have them there, of its Cycles settings (``camera.cycles``)
  in releases that keep them in the Cycles add-on.
- the Sky Texture's physical model: ``NISHITA`` in 4.x, ``MULTIPLE_SCATTERING`` (and
  ``SINGLE_SCATTERING``) in 5.x.
- EEVEE's engine id: ``BLENDER_EEVEE_NEXT`` in 4.2–4.5, ``BLENDER_EEVEE`` in 5.x.
- the extensions API: ``bpy.ops.extensions`` and ``preferences.extensions`` (4.2+ only).
- the glTF exporter's options: ``export_all_vertex_colors`` is not in every release
  (:func:`gltf_export_options`); its panel for add-on extensions, a dict of draw functions
  drawn in collapsible ``layout.panel`` sections (:func:`gltf_export_draw_registry`,
  :func:`layout_panel`).
- numpy 1.26 (Blender ≤ 5.0) against numpy 2.x (5.1+): see :func:`numpy_major`.
- the bpy *module* of 4.2 crashes (SIGSEGV, exit −11) and that of 4.5 hangs at interpreter exit
  once a registered property callback has kept ``bpy`` alive: see :func:`exit_crashes` and
  :func:`exit_process`.
"""

from __future__ import annotations

import os
import sys

import bpy
import numpy as np

__all__ = [
    "VERSION",
    "version_at_least",
    "node_tree",
    "uses_nodes",
    "new_material",
    "new_world",
    "has_soft_falloff",
    "soft_falloff",
    "set_soft_falloff",
    "default_world",
    "set_equirectangular",
    "physical_sky_type",
    "eevee_engine",
    "engine_is_eevee",
    "has_extensions_api",
    "numpy_major",
    "gltf_export_options",
    "gltf_export_draw_registry",
    "gltf_export_hooks",
    "layout_panel",
    "exit_crashes",
    "exit_process",
]

#: The running Blender's (major, minor, patch), for messages and the rare check no feature test
#: can answer. Prefer the feature tests below.
VERSION: tuple = tuple(bpy.app.version)


def version_at_least(major: int, minor: int = 0, patch: int = 0) -> bool:
    """True when the running Blender is at least ``major.minor.patch``."""
    return VERSION >= (major, minor, patch)


# --------------------------------------------------------------------------- node trees

#: 4.x: Materials and Worlds may render without their node tree (``use_nodes`` off). 5.x always
#: uses the tree, and reading ``use_nodes`` there is deprecated (removed in 6.0).
_NODES_OPTIONAL = not version_at_least(5)


def node_tree(idblock):
    """The node tree of a Material or World, created on demand.

    Blender 4.x makes a new Material's or World's tree only when ``use_nodes`` is switched on;
    5.x always has one. The tree is switched on where it is off (4.x ``use_nodes = False``).
    Returns ``idblock.node_tree`` (never ``None`` for a Material or World).
    """
    if getattr(idblock, "node_tree", None) is None or (_NODES_OPTIONAL and not idblock.use_nodes):
        idblock.use_nodes = True
    return idblock.node_tree


def new_material(name: str):
    """A new Material that has its node tree (Principled BSDF → Material Output) in every release."""
    material = bpy.data.materials.new(name)
    node_tree(material)
    return material


def new_world(name: str):
    """A new World that has its node tree (Background → World Output) in every release."""
    world = bpy.data.worlds.new(name)
    node_tree(world)
    return world


def uses_nodes(idblock) -> bool:
    """Whether renders use ``idblock``'s node tree (4.x: ``use_nodes`` and a tree; 5.x: a tree)."""
    if getattr(idblock, "node_tree", None) is None:
        return False
    return bool(idblock.use_nodes) if _NODES_OPTIONAL else True


# --------------------------------------------------------------------------- lights


def has_soft_falloff(light) -> bool:
    """Whether this release's ``light`` (a Light datablock) has the Soft Falloff toggle (4.0+)."""
    return hasattr(light, "use_soft_falloff")


def soft_falloff(light) -> bool:
    """The light's Soft Falloff; ``False`` where the release has none (hard inverse square)."""
    return bool(getattr(light, "use_soft_falloff", False))


def set_soft_falloff(light, value: bool) -> bool:
    """Set Soft Falloff where the release has it; returns whether it was set."""
    if not has_soft_falloff(light):
        return False
    light.use_soft_falloff = bool(value)
    return True


# --------------------------------------------------------------------------- World


def default_world(scene, name: str = "World"):
    """``scene.world`` with a node tree, made when the scene has none.

    A factory-empty file has no World in some releases and a nodeless one in others; this gives
    every release the same starting point: a World whose tree holds a Background node.
    """
    world = scene.world
    if world is None:
        world = bpy.data.worlds.new(name)
        scene.world = world
    tree = node_tree(world)
    if not any(n.type == "BACKGROUND" for n in tree.nodes):
        background = tree.nodes.new("ShaderNodeBackground")
        output = next((n for n in tree.nodes if n.type == "OUTPUT_WORLD"), None)
        if output is None:
            output = tree.nodes.new("ShaderNodeOutputWorld")
        tree.links.new(background.outputs["Background"], output.inputs["Surface"])
    return world


def set_equirectangular(camera) -> None:
    """Make the Camera datablock ``camera`` a full-sphere equirectangular panorama (Cycles).

    The panorama settings live on the Camera itself where it has ``panorama_type``, else on its
    Cycles settings (``camera.cycles``, the Cycles add-on's property group). The full range is
    set explicitly: latitude ±90°, longitude ±180°.
    """
    camera.type = "PANO"
    holder = camera if hasattr(camera, "panorama_type") else camera.cycles
    holder.panorama_type = "EQUIRECTANGULAR"
    half_pi = 0.5 * np.pi
    holder.latitude_min, holder.latitude_max = -half_pi, half_pi
    holder.longitude_min, holder.longitude_max = -np.pi, np.pi


def physical_sky_type() -> str:
    """The Sky Texture's physical (Nishita) model: ``MULTIPLE_SCATTERING`` in 5.x, ``NISHITA`` in 4.x."""
    items = bpy.types.ShaderNodeTexSky.bl_rna.properties["sky_type"].enum_items.keys()
    return next(e for e in ("MULTIPLE_SCATTERING", "NISHITA", "HOSEK_WILKIE") if e in items)


# --------------------------------------------------------------------------- render engines


def _engine_items() -> list:
    return bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items.keys()


def eevee_engine() -> str:
    """EEVEE's engine id: ``BLENDER_EEVEE_NEXT`` in 4.2–4.5, ``BLENDER_EEVEE`` in 5.x."""
    items = _engine_items()
    return next(e for e in ("BLENDER_EEVEE_NEXT", "BLENDER_EEVEE") if e in items)


def engine_is_eevee(engine: str) -> bool:
    """Whether ``engine`` (a ``scene.render.engine`` value) is EEVEE in any release."""
    return engine in ("BLENDER_EEVEE", "BLENDER_EEVEE_NEXT")


# --------------------------------------------------------------------------- extensions


def has_extensions_api() -> bool:
    """Whether this Blender installs extensions (``bpy.ops.extensions``, 4.2+)."""
    prefs = getattr(bpy.context, "preferences", None)
    return (hasattr(bpy.ops, "extensions") and prefs is not None
            and hasattr(prefs, "extensions"))


# --------------------------------------------------------------------------- glTF exporter


def gltf_export_options(**wanted) -> dict:
    """The ``bpy.ops.export_scene.gltf`` options of ``wanted`` that this release's exporter has."""
    known = bpy.ops.export_scene.gltf.get_rna_type().properties.keys()
    return {key: value for key, value in wanted.items() if key in known}


def gltf_export_draw_registry():
    """The glTF exporter's dict of add-on draw functions (``exporter_extension_layout_draw``), or None."""
    try:
        import io_scene_gltf2
    except ImportError:
        return None
    registry = getattr(io_scene_gltf2, "exporter_extension_layout_draw", None)
    return registry if isinstance(registry, dict) else None


def gltf_export_hooks() -> bool:
    """Whether the glTF exporter calls an add-on's ``glTF2ExportUserExtension.pre_export_hook`` and
    ``post_export_hook`` (after the file is written), which the PRT option of File › Export ›
    glTF 2.0 needs: 4.3 and later. Blender 4.2's exporter has module-level callbacks instead and
    calls the last one before it writes the file, so there the PRT export is its own operator
    (``prt.export_glb``, File › Export › PRT glTF 2.0)."""
    global _GLTF_HOOKS
    if _GLTF_HOOKS is None:
        try:
            import io_scene_gltf2
            with open(io_scene_gltf2.__file__, encoding="utf-8") as fh:
                _GLTF_HOOKS = "'post_export_hook'" in fh.read()
        except (ImportError, OSError, TypeError):
            _GLTF_HOOKS = False
    return _GLTF_HOOKS


_GLTF_HOOKS = None


def layout_panel(layout, idname: str):
    """(header, body) of a collapsible ``layout.panel`` (body None while closed); a plain box
    where the release has no ``layout.panel``."""
    if hasattr(layout, "panel"):
        return layout.panel(idname, default_closed=False)
    box = layout.box()
    return box, box


# --------------------------------------------------------------------------- numpy


def numpy_major() -> int:
    """numpy's major version: 1 with Blender ≤ 5.0 (numpy 1.26), 2 with 5.1+ (numpy 2.x).

    The add-on's own numpy code is written to run on both (no ``np.trapz``, no list + tuple
    of ``np.meshgrid``, no ``copy=False`` meaning "copy if needed").
    """
    return int(np.__version__.split(".")[0])


# --------------------------------------------------------------------------- process exit


def exit_crashes() -> bool:
    """Whether this process would crash or hang in Blender's own teardown when Python exits.

    Only the ``bpy`` *module* (no Blender executable: ``bpy.app.binary_path`` is empty) of
    Blender 4.x does (measured: 4.2.23 segfaults, 4.5.18 deadlocks; 5.0.1 and 5.3.1 exit
    cleanly): it runs its shutdown (``WM_exit``) from the bpy module's ``m_free``, and a
    registered property ``update``/``get``/``set`` callback — every add-on has them — holds a
    reference to ``bpy`` through its module globals that RNA never releases, even after
    ``unregister()``. The module is then never freed, Python finalizes, and the C++ static
    destructors run on a Blender that was never shut down: in 4.2 they free the Python UI
    classes of each editor (``SpaceType::~SpaceType`` → ``bpy_class_free`` →
    ``PyGILState_Ensure`` with no interpreter), in 4.5 one waits forever on a condition variable
    of a thread that was never stopped. Blender 5.0+ shut down before Python finalizes; a
    Blender executable (``blender -b … -P``) always does.
    """
    return not bpy.app.binary_path and VERSION < (5, 0, 0)


def exit_process(code: int = 0):
    """End the process with ``code``: ``sys.exit`` normally; where :func:`exit_crashes`, flush
    the standard streams and leave through ``os._exit`` before the crashing teardown (the data
    this process wrote is already saved and closed, which is all that teardown would add)."""
    code = int(code or 0)
    if exit_crashes():
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed stream has nothing left to write
                pass
        os._exit(code)
    sys.exit(code)
