"""Baked PRT objects → a glTF 2.0 binary (.glb), through Blender's own glTF exporter (docs/export.md).

Blender's exporter (``bpy.ops.export_scene.gltf``) writes geometry, materials, textures and
``KHR_lights_punctual`` exactly as a plain File › Export › glTF 2.0 would. Two things are added
around it, and both are undone before :func:`export_glb` returns:

* the transfer, rotated into glTF's frame (``core.gltf.to_gltf_coeffs``), as temporary mesh
  attributes ``_PRT_T{k}`` (``_PRT_TR{k}``/``_PRT_TG{k}``/``_PRT_TB{k}`` coloured,
  ``_PRT_S{j}_T{k}`` distance shells) that the exporter's "custom attributes" option carries
  into every primitive with its own vertex split;
* the preview's material copies swapped back to the user's materials (the albedo an engine reads).

The .glb is then given its ``extras``: ``extras.prt`` at the root (format, SH convention, units,
shading), per node and mesh, per light, and the World's coefficients in the scene's. It is
written to a temporary file beside the output and moved into place, so nothing is half-written.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core import gltf as core_gltf
from ..core import lights as core_lights
from ..core import sh, shading
from . import bake, bounce_preview, compat, cpu_preview, layout, materials, scene_lights, settings, texture

ATTRIBUTE_PREFIX = "_PRT_"


class ExportError(ValueError):
    """A bad input to the export: one sentence naming the object or path; nothing was written."""


@dataclass
class ExportReport:
    path: str
    objects: list = field(default_factory=list)
    lights: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


def gltf_attribute_names(names) -> list[str]:
    """Layout attribute names (``prt_t0``, ``prt_s1_t2``) → their glTF names (``_PRT_T0``, ``_PRT_S1_T2``)."""
    return [ATTRIBUTE_PREFIX + str(n)[len("prt_"):].upper() for n in names]


def _check_writable(path: str) -> str:
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    if os.path.isdir(path):
        raise ExportError(f"Output '{path}' is a folder; give the .glb file to write.")
    if not os.path.isdir(folder):
        raise ExportError(f"Output '{path}' cannot be written: its folder '{folder}' does not exist.")
    try:
        fd, probe = tempfile.mkstemp(prefix=".prt_probe.", dir=folder)
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        raise ExportError(f"Output '{path}' cannot be written ({exc.strerror or exc}).") from None
    return path


def resolve_objects(scene, names=None) -> list:
    """The objects to export: ``names`` (each a baked mesh of ``scene``), else every baked mesh."""
    if not names:
        obs = [ob for ob in bake.baked_objects(scene) if ob.visible_get()]
        if not obs:
            raise ExportError(f"Scene '{scene.name}' has no baked PRT object to export; bake first.")
        return sorted(obs, key=lambda ob: ob.name)
    out = []
    for name in names:
        ob = scene.objects.get(name)
        if ob is None:
            raise ExportError(f"Scene '{scene.name}' has no object named '{name}'.")
        if ob.type != "MESH":
            raise ExportError(f"Object '{name}' is a {ob.type.lower()}, not a mesh; only baked meshes are exported.")
        if not layout.has_transfer(ob.data):
            raise ExportError(f"Object '{name}' has no PRT bake; bake it before exporting.")
        if not ob.visible_get():
            raise ExportError(f"Object '{name}' is hidden; Blender's glTF exporter leaves it out, so unhide it.")
        if ob not in out:
            out.append(ob)
    return out


@dataclass
class _Baked:
    ob: object
    meta: dict
    transfer: np.ndarray  # (E, n²) or (E, 3, n²) float32, Blender frame
    shells: object  # (E, J, n²) stored direct shells, or None
    pixels: object = None  # a texture bake's (height, width, 4) float32 image, Blender frame, or None


def _read(scene, obs, warnings) -> list:
    out = []
    for ob in obs:
        try:
            pixels = None
            if layout.is_texture(layout.read_meta(ob.data)):  # the atlas carries the shells too
                transfer, meta = texture.read_transfer(ob.data)
                if ob.data.uv_layers.get(str(meta["uv_map"])) is None:
                    raise ExportError(f"Object '{ob.name}': the UV map '{meta['uv_map']}' its texture bake "
                                      f"reads through is gone; bake it again.")
                pixels, shells = texture.read_image(texture.image_of(ob.data)), None
                groups = []
            else:
                transfer, meta = layout.read_transfer(ob.data)
                shells = None
                groups = layout.stored_shell_attributes(meta)
            if groups:
                read = layout.read_shells(ob.data)
                shells = read[0][:, :len(groups)]
        except layout.LayoutError as exc:
            raise ExportError(f"Object '{ob.name}': {exc}") from None
        stale = bake.staleness(scene, ob, meta)
        if stale:
            warnings.append(f"Object '{ob.name}': the bake is stale ({stale}); exported as baked.")
        if bounce_preview.has_bounce(ob):
            warnings.append(f"Object '{ob.name}': its near-light bounces are not exported (only the transfer is).")
        out.append(_Baked(ob, meta, transfer, shells, pixels))
    return out


def _gltf_packed(values, order) -> np.ndarray:
    """(E, n²) or (E, 3, n²) Blender frame → packed (A, E, 4) float32 in glTF's frame."""
    return layout.pack(core_gltf.to_gltf_coeffs(values, order), order)


class _Temporary:
    """The temporary ``_PRT_*`` attributes and material swaps, undone on exit."""

    def __init__(self, baked):
        self.baked = baked
        self.added = []  # (mesh, name)
        self.slots = []  # (slot, material)
        self.colors = []  # (mesh, active, default)
        self.selection = None

    def __enter__(self):
        try:
            for item in self.baked:
                self._attributes(item)
                for slot in item.ob.material_slots:
                    original = materials.original_material(slot.material)
                    if original is not slot.material and original is not None:
                        self.slots.append((slot, slot.material))
                        slot.material = original
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _attributes(self, item):
        mesh, meta = item.ob.data, item.meta
        if item.pixels is not None or any(m is mesh for m, _a, _d in self.colors):
            return  # a texture bake goes as an atlas (_add_atlases), through its UV map's TEXCOORD
        order, domain = int(meta["order"]), str(meta["domain"])
        attrs = mesh.attributes
        self.colors.append((mesh, attrs.active_color_name, attrs.default_color_name))
        names = layout.attribute_names(order, int(meta["channels"]))
        packed = [_gltf_packed(item.transfer, order)]
        if item.shells is not None:
            names = names + layout.shell_attribute_names(order, item.shells.shape[1])
            packed += [_gltf_packed(item.shells[:, j], order) for j in range(item.shells.shape[1])]
        for name, values in zip(gltf_attribute_names(names), np.concatenate(packed)):
            if attrs.get(name) is not None:
                raise ExportError(f"Mesh '{mesh.name}' has its own attribute '{name}', a name the PRT export "
                                  f"needs; rename it before exporting.")
            attribute = attrs.new(name, "FLOAT_COLOR", domain)
            self.added.append((mesh, name))
            attribute.data.foreach_set("color", values.ravel())

    def __exit__(self, *exc):
        for mesh, name in reversed(self.added):
            attribute = mesh.attributes.get(name)
            if attribute is not None:
                mesh.attributes.remove(attribute)
        for mesh, active, default in self.colors:
            attrs = mesh.attributes
            for key, value in (("active_color_name", active), ("default_color_name", default)):
                if getattr(attrs, key) != value:
                    setattr(attrs, key, value)
        for slot, material in reversed(self.slots):
            slot.material = material
        self.added, self.slots, self.colors = [], [], []
        return False


class _Selection:
    """Select exactly ``obs`` for the exporter's "selected only"; the user's selection is restored."""

    def __init__(self, view_layer, obs):
        self.view_layer, self.obs = view_layer, obs

    def __enter__(self):
        self.before = [ob for ob in self.view_layer.objects if ob.select_get(view_layer=self.view_layer)]
        self.active = self.view_layer.objects.active
        for ob in self.before:
            ob.select_set(False, view_layer=self.view_layer)
        for ob in self.obs:
            ob.select_set(True, view_layer=self.view_layer)
        return self

    def __exit__(self, *exc):
        for ob in self.view_layer.objects:
            ob.select_set(ob in self.before, view_layer=self.view_layer)
        self.view_layer.objects.active = self.active
        return False


def _run_exporter(path: str) -> None:
    """Blender's glTF exporter with its defaults, plus the custom attributes and the lights."""
    try:
        # Colour attributes only where a material reads them (else every prt_t* went along as COLOR_n)
        options = compat.gltf_export_options(export_all_vertex_colors=False)
        result = bpy.ops.export_scene.gltf(filepath=path, export_format="GLB", use_selection=True,
                                           export_attributes=True, export_lights=True, **options)
    except RuntimeError as exc:
        raise ExportError(f"Blender's glTF exporter failed: {str(exc).strip()}") from None
    if "FINISHED" not in result or not os.path.isfile(path):
        raise ExportError("Blender's glTF exporter did not write the file.")


def _lists(array) -> list:
    return np.asarray(array, dtype=np.float64).tolist()


def _window_factors(window: str, order: int) -> list:
    return [1.0] * order if window == "none" else _lists(sh.window_factors(order, window))


def _light_extras(ob, light) -> dict:
    kind = ob.data.type
    if kind == "SUN":
        return {"kind": "sun", "strength": light.strength, "angle": light.angle, "color": _lists(light.color),
                "direction": _lists(core_gltf.to_gltf_points(light.direction))}
    out = {"kind": kind.lower(), "shaded": kind in ("POINT", "SPOT")}
    if kind in ("POINT", "SPOT"):
        out.update(radius=light.radius, power=light.power, color=_lists(light.color),
                   soft_falloff=bool(light.soft_falloff), position=_lists(core_gltf.to_gltf_points(light.position)))
    if kind == "SPOT":  # the cone of core.lights.spot_cone, its axis the node's world −Z (docs/export.md)
        out.update(axis=_lists(core_gltf.to_gltf_points(light.spot_axis)), spot_size=light.spot_size,
                   spot_blend=light.spot_blend)
    return out


def _area_extras(light) -> dict:
    """An Area light for the scene's ``extras.prt.area_lights`` (glTF's frame): its Blender
    parameters, and the polygon, emitting normal, area and radiance its LOCAL shading uses."""
    m = core_gltf.BLENDER_TO_GLTF @ np.asarray(light.matrix_world, dtype=np.float64)[:3]
    matrix = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    out = {"name": light.name, "shape": light.shape, "size": light.size, "size_y": light.size_y,
           "power": light.power, "color": _lists(light.color), "spread": light.spread,
           "matrix": _lists(matrix.T.ravel())}  # column-major, as a glTF node's matrix
    slot = core_lights.area_local_slot(light)
    if slot is not None:
        verts, normal, area = slot.polygon()
        out.update(vertices=_lists(core_gltf.to_gltf_points(verts)),
                   normal=_lists(core_gltf.to_gltf_points(normal / np.linalg.norm(normal))), area=area,
                   radiance=_lists(slot.radiance))
    return out


def _mesh_extras(item) -> dict:
    meta, order = item.meta, int(item.meta["order"])
    names = layout.attribute_names(order, int(meta["channels"]))
    out = {"layout_version": int(meta["layout_version"]), "order": order, "channels": int(meta["channels"]),
           "transfer": str(meta.get("transfer", "")), "bounces": int(meta.get("bounces", 0)),
           "samples": int(meta.get("samples", 0)), "domain": str(meta["domain"]),
           "attributes": gltf_attribute_names(names), "shells": layout.shell_count(meta)}
    if item.shells is not None or (item.pixels is not None and layout.shell_count(meta) > 1):
        out.update(shell_attributes=[gltf_attribute_names(g) for g in layout.stored_shell_attributes(meta)],
                   shell_knots=_lists(layout.shell_knots(meta)))
    if item.pixels is not None:
        out.update(target="TEXTURE", uv_map=str(meta["uv_map"]), texcoord=texcoord_name(item.ob.data, meta))
    return out


def texcoord_name(mesh, meta: dict) -> str:
    """The primitive attribute of a texture bake's UV map: Blender's exporter writes every UV map,
    ``uv_layers[i]`` as ``TEXCOORD_i`` (as ``(u, 1 − v)``)."""
    return f"TEXCOORD_{mesh.uv_layers.find(str(meta['uv_map']))}"


def gltf_atlas(pixels: np.ndarray, meta: dict) -> np.ndarray:
    """A texture bake's image (height, width, 4) float32 → the atlas the .glb holds: every pixel
    of every tile set (transfer channels, stored shells; pads and gutters too) rotated into glTF's
    frame with ``core.gltf.to_gltf_coeffs``, rows flipped so that the first row is glTF's
    ``v = 0`` (glTF's image convention; docs/export.md)."""
    order, size = int(meta["order"]), int(meta["texture_size"])
    names = texture.tile_names(meta)
    per, cell = layout.attribute_count(order), size + 2 * texture.TILE_PAD
    columns, _rows = texture.tile_grid(len(names))
    out = np.array(pixels, dtype=np.float32, copy=True)
    for first in range(0, len(names), per):
        spots = [divmod(k, columns) for k in range(first, first + per)]
        block = np.stack([pixels[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell].reshape(-1, 4) for r, c in spots])
        rotated = _gltf_packed(layout.unpack(block, order, 1), order)
        for (r, c), values in zip(spots, rotated):
            out[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell] = values.reshape(cell, cell, 4)
    return np.ascontiguousarray(out[::-1])


def atlas_tiles(meta: dict) -> dict:
    """Per tile (its glTF name), ``{"scale", "offset"}``: the atlas coordinate of a glTF texcoord
    ``t`` in that tile is ``t · scale + offset`` (0–1 over the atlas, first row at 0)."""
    size, names = int(meta["texture_size"]), texture.tile_names(meta)
    out = {}
    for k, name in enumerate(gltf_attribute_names(names)):
        (sx, sy), (ox, oy) = texture.tile_transform(size, len(names), k)
        out[name] = {"scale": [sx, sy], "offset": [ox, 1.0 - sy - oy]}  # v_glTF = 1 − v_Blender
    return out


#: Atlas precisions (``--atlas``) and their numpy types (docs/export.md, "Texture-target bakes").
ATLAS_PRECISIONS = {"float32": np.float32, "float16": np.float16}
_HALF_MAX = 65504.0


def _add_atlases(doc: dict, binary: bytes, baked, precision: str = "float32") -> bytes:
    """Append each exported texture bake's atlas (RGBA, :func:`gltf_atlas`, in ``precision``) to the
    BIN chunk as a buffer view, described in its mesh's ``extras.prt.atlas``; the new BIN chunk.
    ExportError if a value does not fit a half float."""
    nodes, meshes = doc.get("nodes", []), doc.get("meshes", [])
    by_name = {str(n.get("name")): n for n in nodes}
    chunks, length = [bytes(binary)], len(binary)
    for item in baked:
        node = by_name.get(item.ob.name)
        if item.pixels is None or node is None or "mesh" not in node:
            continue
        extras = meshes[node["mesh"]].get("extras", {}).get("prt")
        if extras is None or "atlas" in extras:
            continue  # left out by the exporter's own selection, or a mesh shared by two objects
        atlas = gltf_atlas(item.pixels, item.meta)
        if precision == "float16" and np.abs(atlas).max() > _HALF_MAX:
            raise ExportError(f"Object '{item.ob.name}': its transfer exceeds the half-float range "
                              f"({_HALF_MAX:g}); export its atlas as float32.")
        data = atlas.astype(ATLAS_PRECISIONS[precision]).tobytes()
        pad = -length % 16
        chunks.append(b"\0" * pad)
        length += pad
        if not doc.get("buffers"):
            doc["buffers"] = [{"byteLength": 0}]
        views = doc.setdefault("bufferViews", [])
        views.append({"buffer": 0, "byteOffset": length, "byteLength": len(data), "name": f"PRT atlas {item.ob.data.name}"})
        chunks.append(data)
        length += len(data)
        height, width = item.pixels.shape[:2]
        meta = item.meta
        extras["atlas"] = {
            "bufferView": len(views) - 1, "width": width, "height": height,
            "component_type": precision,
            "format": f"RGBA {precision} little-endian, row-major, {4 * np.dtype(ATLAS_PRECISIONS[precision]).itemsize} "
                      f"bytes per pixel, first row at texcoord v = 0",
            "texture_size": int(meta["texture_size"]), "tile_pad": texture.TILE_PAD, "gutter": texture.GUTTER,
            "tile_columns": texture.tile_grid(len(texture.tile_names(meta)))[0],
            "tile_rows": texture.tile_grid(len(texture.tile_names(meta)))[1], "tiles": atlas_tiles(meta)}
    if len(chunks) > 1:
        doc["buffers"][0]["byteLength"] = length
    return b"".join(chunks)


def _annotate(doc: dict, scene, baked, light_set, model, window, partial=False) -> list:
    """Add ``extras.prt`` to ``doc`` for ``baked``; returns the lights described. ``partial``: a
    baked object the exporter left out (File › Export's own selection) is skipped, not an error."""
    nodes = doc.get("nodes", [])
    by_name = {str(n.get("name")): i for i, n in enumerate(nodes)}
    meshes = doc.get("meshes", [])
    top_order = max(int(item.meta["order"]) for item in baked)
    for item in baked:
        index = by_name.get(item.ob.name)
        if partial and (index is None or "mesh" not in nodes[index]):
            continue
        if index is None or "mesh" not in nodes[index]:
            raise ExportError(f"Object '{item.ob.name}' is missing from Blender's glTF export.")
        mesh = meshes[nodes[index]["mesh"]]
        wanted = _mesh_extras(item)
        for prim in mesh.get("primitives", []):
            missing = [n for n in ([wanted["texcoord"]] if item.pixels is not None else wanted["attributes"])
                       if n not in prim.get("attributes", {})]
            if missing:
                raise ExportError(f"Object '{item.ob.name}': Blender's glTF exporter left out {missing[0]}.")
        mesh.setdefault("extras", {})["prt"] = wanted
        order = wanted["order"]
        centre = cpu_preview.object_center(item.ob)
        distant = cpu_preview.object_distant(light_set_at(light_set, scene, order), item.ob, model, window)
        shared = cpu_preview.object_distant(light_set_at(light_set, scene, order), item.ob, "LOCAL", window)
        areas = core_lights.project_distant(order, [s for s in light_set_at(light_set, scene, order).spheres
                                                    if core_lights.is_area(s)], center=centre)
        nodes[index].setdefault("extras", {})["prt"] = {
            "center": _lists(core_gltf.to_gltf_points(centre)),
            "distant": _lists(core_gltf.to_gltf_coeffs(distant.T, order).T),
            "shared": _lists(core_gltf.to_gltf_coeffs(shared.T, order).T),
            "areas": _lists(core_gltf.to_gltf_coeffs(areas.T, order).T),
            "window_factors": _window_factors(window, order)}
    lights_ext = doc.get("extensions", {}).get("KHR_lights_punctual", {}).get("lights", [])
    described = {name: light for name, light in zip(light_set[top_order].sphere_names, light_set[top_order].spheres)}
    described.update({s.name: s for s in light_set[top_order].suns})
    exported = []
    for node in nodes:
        ref = node.get("extensions", {}).get("KHR_lights_punctual")
        ob = bpy.data.objects.get(str(node.get("name")))
        if ref is None or ob is None or ob.type != "LIGHT" or ob.name not in described:
            continue
        lights_ext[ref["light"]].setdefault("extras", {})["prt"] = _light_extras(ob, described[ob.name])
        exported.append(ob.name)
    world = light_set[top_order].world
    world = np.zeros((top_order * top_order, 3)) if world is None else world
    areas = [_area_extras(s) for s in light_set[top_order].spheres if core_lights.is_area(s)]
    for gscene in doc.get("scenes", []):
        gscene.setdefault("extras", {})["prt"] = {
            "order": top_order, "world": _lists(core_gltf.to_gltf_coeffs(np.asarray(world).T, top_order).T),
            "distant": _lists(core_gltf.to_gltf_coeffs(light_set[top_order].distant().T, top_order).T),
            "area_lights": areas}
    exported += [a["name"] for a in areas]
    doc.setdefault("extras", {})["prt"] = {
        "format_version": core_gltf.FORMAT_VERSION, "generator": "PRT for Blender",
        "layout_versions": sorted({int(item.meta["layout_version"]) for item in baked}),
        "sh": core_gltf.sh_convention(), "frame": "glTF world frame (Y up); coefficients do not follow node transforms",
        "units": {"length": "metre (1 Blender unit)", "power": "W", "sun_strength": "W/m^2",
                  "radiance": "W/(m^2 sr)", "angle": "radian"},
        "light_model": model, "window": window, "shading": core_gltf.SHADING}
    return exported


def _write_atomic(path: str, data: bytes) -> None:
    """``data`` into ``path`` through a temporary file beside it (a normal file's mode)."""
    fd, tmp = tempfile.mkstemp(prefix=".prt_export.", suffix=os.path.splitext(path)[1], dir=os.path.dirname(path))
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def light_set_at(cache: dict, scene, order: int):
    """``scene_lights.collect`` once per order."""
    if order not in cache:
        cache[order] = scene_lights.collect(scene, order)
    return cache[order]


def export_glb(scene, path: str, names=None, atlas: str = "float32") -> ExportReport:
    """Export the baked objects ``names`` (default: every visible baked mesh) of ``scene``, with
    the lights and the scene camera, to the .glb ``path``; texture bakes' atlases in ``atlas``
    precision (``float32``: exact, or ``float16``). Raises :class:`ExportError` (nothing written, the scene as
    it was) on a bad input; a stale bake is a warning in the report."""
    if atlas not in ATLAS_PRECISIONS:
        raise ExportError(f"Atlas precision '{atlas}' is not one of {', '.join(ATLAS_PRECISIONS)}.")
    if bpy.context.scene != scene:
        raise ExportError(f"Scene '{scene.name}' is not the active scene; make it active to export it.")
    path = _check_writable(path)
    obs = resolve_objects(scene, names)
    report = ExportReport(path, [ob.name for ob in obs])
    baked = _read(scene, obs, report.warnings)
    model, window = settings.light_model_and_window(scene)
    top = max(int(item.meta["order"]) for item in baked)
    cache: dict = {}
    top_set = light_set_at(cache, scene, top)
    lights = scene_lights.light_objects(scene, bpy.context.view_layer)
    report.warnings.extend(top_set.notes)
    if model == "LOCAL":
        report.warnings.extend(
            f"Light '{name}': its Shadow is off, which the preview lights with the unshadowed transfer; "
            f"the file does not say so, so a reader shades it with the baked shadows."
            for name, light in zip(top_set.sphere_names, top_set.spheres) if shading.casts_no_shadow(light))
    fd, raw = tempfile.mkstemp(prefix=".prt_export.", suffix=".glb", dir=os.path.dirname(path))
    os.close(fd)
    try:
        camera = [scene.camera] if scene.camera is not None and scene.camera.visible_get() else []
        with _Temporary(baked), _Selection(bpy.context.view_layer, obs + lights + camera):
            _own_export.append(True)  # the File › Export hook stands aside
            try:
                _run_exporter(raw)
            finally:
                _own_export.pop()
        with open(raw, "rb") as fh:
            doc, binary = core_gltf.read_glb(fh.read())
        report.lights = _annotate(doc, scene, baked, cache, model, window)
        binary = _add_atlases(doc, binary, baked, atlas)
        _write_atomic(path, core_gltf.write_glb(doc, binary))
    except OSError as exc:
        raise ExportError(f"Output '{path}' cannot be written ({exc.strerror or exc}).") from None
    finally:
        if os.path.exists(raw):
            os.remove(raw)
    return report


# --------------------------------------------------------------------------- File › Export › glTF 2.0


_own_export: list = []  # non-empty while export_glb runs Blender's exporter


class GltfExportHook:
    """The PRT part of Blender's own glTF exporter (its user-extension hooks), when the scene's
    ``prt.export_gltf`` is on: before the export, the temporary ``_PRT_*`` attributes and the
    user's materials (and the exporter's custom attributes switched on); after it, the
    ``extras`` written into the file and everything put back. A timer puts things back too,
    should the exporter fail between the two hooks."""

    def __init__(self):
        self.temporary = None
        self.baked = None

    def pre_export_hook(self, export_settings):
        scene = bpy.context.scene
        if (_own_export or not getattr(getattr(scene, "prt", None), "export_gltf", False)
                or self.temporary is not None):
            return
        obs = [ob for ob in bake.baked_objects(scene) if ob.visible_get()]
        if not obs:
            return
        notes: list = []
        try:
            self.baked = _read(scene, obs, notes)
        except ExportError as exc:
            _log(export_settings, "warning", f"PRT: {exc} The PRT transfer is left out.")
            return
        for note in notes:
            _log(export_settings, "warning", f"PRT: {note}")
        export_settings["gltf_attributes"] = True
        self.temporary = _Temporary(self.baked).__enter__()
        if not bpy.app.background:
            bpy.app.timers.register(self._put_back, first_interval=1.0)

    def post_export_hook(self, export_settings):
        if self.temporary is None:
            return
        try:
            self._put_back()
            path = export_settings["gltf_filepath"]
            scene = bpy.context.scene
            model, window = settings.light_model_and_window(scene)
            with open(path, "rb") as fh:
                data = fh.read()
            glb = export_settings.get("gltf_format") == "GLB"
            doc, binary = core_gltf.read_glb(data) if glb else (json.loads(data.decode("utf-8")), b"")
            _annotate(doc, scene, self.baked, {}, model, window, partial=True)
            if glb:
                binary = _add_atlases(doc, binary, self.baked)
            else:
                _drop_texture_extras(doc, self.baked, export_settings)
            _write_atomic(path, core_gltf.write_glb(doc, binary) if glb else json.dumps(doc, indent=1).encode("utf-8"))
        except (ExportError, OSError, ValueError) as exc:
            _log(export_settings, "error", f"PRT: the glTF file has no PRT metadata: {exc}")

    def _put_back(self):
        if self.temporary is not None:
            self.temporary.__exit__(None, None, None)
            self.temporary = None
        return None  # a timer: once


def _drop_texture_extras(doc: dict, baked, export_settings) -> None:
    """A .gltf (not .glb): its buffers are not ours to extend, so texture bakes go without PRT
    metadata, each named in the exporter's log."""
    for node in doc.get("nodes", []):
        item = next((b for b in baked if b.pixels is not None and b.ob.name == node.get("name")), None)
        if item is None or "mesh" not in node:
            continue
        doc["meshes"][node["mesh"]].get("extras", {}).pop("prt", None)
        node.get("extras", {}).pop("prt", None)
        _log(export_settings, "warning", f"PRT: Object '{item.ob.name}' is baked to an image texture, which "
                                         f"only a .glb carries; it is exported without its transfer.")


def _log(export_settings, level: str, message: str) -> None:
    """The exporter's log where it has one (``export_settings["log"]``), else the console."""
    log = export_settings.get("log")
    if log is not None and hasattr(log, level):
        getattr(log, level)(message)
    else:
        print(message)


def draw_export(context, layout) -> None:
    """The PRT option in File › Export › glTF 2.0 (the exporter's panel for add-on extensions)."""
    prt = getattr(context.scene, "prt", None)
    if prt is None:
        return
    header, body = compat.layout_panel(layout, "PRT_gltf_export")
    header.use_property_split = False
    if not compat.gltf_export_hooks():  # Blender 4.2: the exporter cannot carry it (compat)
        header.label(text="PRT: use File › Export › PRT glTF 2.0 (.glb) on this Blender release")
        return
    header.prop(prt, "export_gltf")
    if body is not None:
        body.active = prt.export_gltf
        body.label(text="Transfer as _PRT_* attributes, extras.prt (docs/export.md)")


_DRAW_KEY = "PRT for Blender"


def register():
    registry = compat.gltf_export_draw_registry()
    if registry is not None:
        registry[_DRAW_KEY] = draw_export


def unregister():
    registry = compat.gltf_export_draw_registry()
    if registry is not None:
        registry.pop(_DRAW_KEY, None)
