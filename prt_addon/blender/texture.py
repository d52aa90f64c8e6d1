"""The Image Textures bake target (issue 13): UV maps, texels as receivers, coefficient images.

Per object baked to a texture: the UV map (:func:`resolve_uv_map`), its texels as world-space
receiver points (:func:`object_texels`, rasterised by ``core.texels``), and one float image
holding the coefficients as RGBA tiles (:func:`tile_pixels`, :func:`write_image`). The layout
(layout version 3, ``docs/architecture.md``) is:

* tile ``k`` holds coefficients ``4k … 4k+3`` in ``(r, g, b, a)``, as attribute ``prt_t{k}`` of
  the vertex layout; ``ceil(n²/4)`` tiles, three sets of them (red, then green, then blue, as
  ``prt_tr*``, ``prt_tg*``, ``prt_tb*``) for coloured interreflected transfer;
* tile ``k`` sits at column ``k % columns``, row ``k // columns`` of a grid, each cell
  ``size + 2·TILE_PAD`` pixels wide, the tile's texel ``(x, y)`` at pixel
  ``(column·cell + TILE_PAD + x, row·cell + TILE_PAD + y)`` (row 0 at the bottom, as UVs);
* texels no triangle covers copy the nearest covered texel for ``GUTTER`` rings (UV island
  gutters), and each tile's outer ``TILE_PAD`` pixels repeat its border, so linear filtering
  and mipmaps never pull in black or a neighbouring tile;
* float32, packed into the .blend as OpenEXR (full float: bit-exact after save and reload,
  ``tests/test_texture_target.py``), colour space Non-Color, alpha Channel Packed.

A shader reads coefficient tile ``k`` at UV ``uv`` from image pixel coordinates
``origin_k + TILE_PAD + uv · size`` (:func:`tile_transform`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import texels as core_texels
from . import layout, scene_data
from .scene_data import PRTBakeError
from .settings import MAX_TEXTURE_SIZE, MIN_TEXTURE_SIZE, PRT_UV, TEXTURE_MEMORY_CAP

__all__ = ["TILE_PAD", "GUTTER", "TextureTexels", "resolve_uv_map", "object_texels", "tile_grid",
           "image_shape", "bake_bytes", "tile_pixels", "read_tiles", "write_image", "remove_image", "read_shells",
           "TextureResult", "tile_names",
           "tile_transform", "IMAGE_PREFIX", "TexturePlan", "object_texture_size", "planned_size", "memory_sets",
           "memory_figures"]

#: Pixels around each tile repeating its border (≥ 2: bilinear filtering and two mip levels).
TILE_PAD = 4
#: Rings of UV-island gutter filled from the nearest covered texel.
GUTTER = 4
IMAGE_PREFIX = "PRT "
#: Working bytes per texel and coefficient of a bake (the float64 transfer the core returns,
#: its float32 copy and the packing): used to refuse a bake before any ray.
_BYTES_PER_COEFFICIENT = 8 + 4 + 4


def tile_grid(tiles: int) -> tuple[int, int]:
    """(columns, rows) of the tile grid: as square as possible, columns ≥ rows."""
    columns = max(1, math.ceil(math.sqrt(tiles)))
    return columns, max(1, math.ceil(tiles / columns))


def image_shape(size: int, tiles: int) -> tuple[int, int]:
    """(width, height) in pixels of an image of ``tiles`` tiles of ``size``²."""
    columns, rows = tile_grid(tiles)
    cell = size + 2 * TILE_PAD
    return columns * cell, rows * cell


def bake_bytes(size: int, order: int, sets: int = 1) -> int:
    """Upper bound on one object's bytes: its float32 RGBA image of ``sets`` coefficient sets (the
    transfer's channels plus the stored distance shells) and the per-texel working arrays (every
    texel covered)."""
    tiles = sets * layout.attribute_count(order)
    width, height = image_shape(size, tiles)
    return int(width * height * 16 + size * size * sets * order * order * _BYTES_PER_COEFFICIENT)


def memory_sets(config) -> int:
    """Coefficient sets per texel that :func:`bake_bytes` counts for a bake of ``config``: the
    transfer and its K − 1 stored distance shells (one set without rays)."""
    return 1 if config["transfer"] == "UNSHADOWED" else max(1, int(config["shells"]))


def check_memory(objects_sizes, order: int, sets: int = 1) -> None:
    """Refuse (PRTBakeError) a bake whose ``(name, size)`` objects would exceed the memory cap."""
    total = sum(bake_bytes(size, order, sets) for _name, size in objects_sizes)
    if total > TEXTURE_MEMORY_CAP:
        names = ", ".join(f"'{n}' ({s}²)" for n, s in objects_sizes)
        raise PRTBakeError(
            f"The texture bake of {names} at order {order} would need {total / 2**30:.1f} GB for its "
            f"images and texels, more than the {TEXTURE_MEMORY_CAP / 2**30:.0f} GB cap; lower the "
            f"Texture Size (scene.prt.texture_size), the Texel Density (scene.prt.texel_density), "
            f"an object's own Texture Size (object.prt.texture_size) or the order.")


# --------------------------------------------------------------------------- UV maps


def _uv_corners(mesh, name: str) -> np.ndarray:
    layer = mesh.uv_layers.get(name)
    out = np.empty(len(mesh.loops) * 2, dtype=np.float32)
    layer.uv.foreach_get("vector", out)
    return out.reshape(-1, 2).astype(np.float64)


def uv_hash(mesh, name: str) -> str | None:
    """Hash of UV map ``name`` of ``mesh`` (None when it has no such map): a texture bake stores
    it, so that editing the map makes the bake stale (``bake.staleness``)."""
    if mesh.uv_layers.get(name) is None:
        return None
    return scene_data._digest(_uv_corners(mesh, name).astype(np.float32))


def _triangle_uvs(mesh, name: str, tri_loops=None) -> np.ndarray:
    tri_loops = scene_data.triangle_corners(mesh) if tri_loops is None else tri_loops
    return _uv_corners(mesh, name)[tri_loops]


def _face_count(mesh, triangles) -> int:
    faces = scene_data._get(mesh.loop_triangle_polygons, "value", 1, np.int32)
    return int(np.unique(faces[triangles]).size)


def uv_problem_sentence(obj, mesh, name: str, size: int) -> str | None:
    """One sentence on what stops UV map ``name`` of ``obj`` holding a bake at ``size``, or None."""
    tri_loops = scene_data.triangle_corners(mesh)
    uv = _triangle_uvs(mesh, name, tri_loops)
    co = scene_data.mesh_positions(mesh).astype(np.float64)[scene_data.corner_verts(mesh)[tri_loops]]
    areas = core_texels.triangle_areas(co)
    problems = core_texels.uv_problems(uv, size, areas)
    fix = (f"; clear the UV Map setting to let PRT make '{PRT_UV}' by Lightmap Pack, or fix the map"
           if name != PRT_UV else "; fix the map or remove it so that PRT makes a new one")
    if problems.outside.size:
        return (f"Object '{obj.name}': UV map '{name}' has {_face_count(mesh, problems.outside)} face(s) "
                f"outside the 0–1 UV square{fix}.")
    if problems.zero_area.size:
        return (f"Object '{obj.name}': UV map '{name}' has {_face_count(mesh, problems.zero_area)} face(s) "
                f"with zero UV area (a collapsed island){fix}.")
    if problems.overlapping.size:
        return (f"Object '{obj.name}': UV map '{name}' has {_face_count(mesh, problems.overlapping)} "
                f"overlapping face(s){fix}.")
    return None


def uv_mesh(obj, depsgraph=None):
    """The mesh whose UVs the texels are rasterised from (:func:`object_texels`): the evaluated
    one, where a modifier (a Subdivision Surface smooths UVs) may have moved them; ``obj.data``
    without a depsgraph."""
    return obj.data if depsgraph is None else obj.evaluated_get(depsgraph).data


def resolve_uv_map(obj, requested: str, size, *, create: bool = True, depsgraph=None) -> tuple[str, bool]:
    """(name of the UV map ``obj`` bakes through, True when it must be made by Lightmap Pack).

    ``requested`` (``scene.prt.uv_map``): that map, which must exist and be usable. Empty:
    ``prt_uv`` if present, else the active map when it is usable, else a new ``prt_uv``
    (``create``; otherwise refused). A map is usable when its UVs on :func:`uv_mesh` are, at
    ``size`` pixels: a number, or a function of the map's name (:func:`object_texture_size`).
    Changes nothing; raises PRTBakeError with one sentence.
    """
    mesh, uvs = obj.data, uv_mesh(obj, depsgraph)
    size_of = size if callable(size) else (lambda _name: size)
    if requested:
        if mesh.uv_layers.get(requested) is None:
            raise PRTBakeError(f"Object '{obj.name}' has no UV map named '{requested}'.")
        problem = uv_problem_sentence(obj, uvs, requested, size_of(requested))
        if problem:
            raise PRTBakeError(problem)
        return requested, False
    if mesh.uv_layers.get(PRT_UV) is not None:
        problem = uv_problem_sentence(obj, uvs, PRT_UV, size_of(PRT_UV))
        if problem:
            raise PRTBakeError(problem)
        return PRT_UV, False
    active = mesh.uv_layers.active
    if active is not None and uv_problem_sentence(obj, uvs, active.name, size_of(active.name)) is None:
        return active.name, False
    if not create:
        why = "has no UV map" if active is None else f"has no usable UV map ('{active.name}' overlaps or leaves 0–1)"
        raise PRTBakeError(f"Object '{obj.name}' {why}, and making '{PRT_UV}' is not allowed; turn on Make "
                           f"prt_uv (scene.prt.make_uv) or add a UV map.")
    return PRT_UV, True


def make_prt_uv(obj) -> None:
    """Add ``prt_uv`` to ``obj``'s mesh by Lightmap Pack (the user's maps and active map kept)."""
    mesh = obj.data
    previous = mesh.uv_layers.active_index if mesh.uv_layers.active is not None else -1
    layer = mesh.uv_layers.new(name=PRT_UV, do_init=False)
    if layer is None:
        raise PRTBakeError(f"Object '{obj.name}' cannot take another UV map (Blender's limit is 8).")
    mesh.uv_layers.active = layer
    view_layer = bpy.context.view_layer
    was_active, was_mode = view_layer.objects.active, obj.mode
    selected = [o for o in view_layer.objects if o.select_get()]
    try:
        for o in selected:
            o.select_set(False)
        obj.select_set(True)
        view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
        bpy.ops.mesh.select_all(action="SELECT")
        bpy.ops.uv.lightmap_pack(PREF_CONTEXT="ALL_FACES", PREF_PACK_IN_ONE=True, PREF_MARGIN_DIV=0.2)
        bpy.ops.object.mode_set(mode="OBJECT")
    finally:
        if obj.mode != was_mode:
            bpy.ops.object.mode_set(mode=was_mode)
        obj.select_set(False)
        for o in selected:
            o.select_set(True)
        view_layer.objects.active = was_active
        if previous >= 0:
            mesh.uv_layers.active_index = previous


# --------------------------------------------------------------------------- texels


@dataclass
class TextureTexels:
    """One object's texels as receivers: rasterisation, world positions and unit normals."""

    name: str
    uv_map: str
    texels: core_texels.Texels
    positions: np.ndarray  # (K, 3) float64 world
    normals: np.ndarray    # (K, 3) float64 unit (zero where the blend vanished)
    uv_hash: str = ""      # ``uv_hash`` of the map at bake time


def object_texels(obj, depsgraph, uv_map: str, size: int) -> TextureTexels:
    """The texels of ``obj``'s evaluated mesh through ``uv_map`` at ``size`` (world space)."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.data
    co = scene_data.mesh_positions(mesh).astype(np.float64)
    verts = scene_data.corner_verts(mesh)
    tri_loops = scene_data.triangle_corners(mesh, co.astype(np.float32), verts).astype(np.int64)
    corner_normals = scene_data._get(mesh.corner_normals, "vector", 3, np.float32).astype(np.float64)
    corners = scene_data.MeshRows(co[verts], corner_normals, tri_loops, np.zeros(len(tri_loops), np.int64),
                                  np.arange(len(verts), dtype=np.int64), "CORNER")
    positions, normals, triangles = scene_data.to_world(corners, evaluated.matrix_world)
    uv = _uv_corners(mesh, uv_map)[triangles]
    tx = core_texels.rasterise(uv, size)
    p = core_texels.interpolate(tx, positions[triangles])
    n = core_texels.interpolate(tx, normals[triangles])
    length = np.linalg.norm(n, axis=1)
    n = np.where(length[:, None] > 1e-12, n / np.where(length > 1e-12, length, 1.0)[:, None], 0.0)
    return TextureTexels(obj.name, uv_map, tx, p, n, uv_hash(mesh, uv_map))


# --------------------------------------------------------------------------- images


def tile_pixels(packed: np.ndarray, tx: core_texels.Texels) -> np.ndarray:
    """(height, width, 4) float32 image of per-texel coefficients ``packed`` (tiles, K, 4) as
    ``layout.pack`` makes them, tile after tile."""
    size = tx.size
    tiles = packed.shape[0]
    width, height = image_shape(size, tiles)
    columns, _rows = tile_grid(tiles)
    covered = np.zeros(size * size, dtype=bool)
    covered[tx.index] = True
    source = core_texels.gutter_sources(covered.reshape(size, size), GUTTER).ravel()
    filled = source >= 0
    where = np.searchsorted(tx.index, source[filled])  # row of each shown texel in ``values``
    image = np.zeros((height, width, 4), dtype=np.float32)
    cell, pad = size + 2 * TILE_PAD, TILE_PAD
    plane = np.zeros((size * size, 4), dtype=np.float32)
    for k in range(tiles):
        plane[:] = 0.0
        plane[filled] = packed[k][where]
        row, column = divmod(k, columns)
        tile = image[row * cell:(row + 1) * cell, column * cell:(column + 1) * cell]  # a view: filled in place
        tile[pad:pad + size, pad:pad + size] = plane.reshape(size, size, 4)
        # the border repeated outwards, rows then columns (corners from the corner texel), as np.pad's "edge"
        tile[:pad, pad:pad + size] = tile[pad, pad:pad + size]
        tile[pad + size:, pad:pad + size] = tile[pad + size - 1, pad:pad + size]
        tile[:, :pad] = tile[:, pad:pad + 1]
        tile[:, pad + size:] = tile[:, pad + size - 1:pad + size]
    return image


def read_tiles(pixels: np.ndarray, size: int, tiles: int, first: int, count: int) -> np.ndarray:
    """Tiles ``first … first + count − 1`` of an image of ``tiles`` on every texel, as
    ``layout.pack`` made them: (count, size², 4) float32 (:func:`tile_pixels` backwards)."""
    columns, _rows = tile_grid(tiles)
    cell = size + 2 * TILE_PAD
    packed = np.empty((count, size * size, 4), dtype=np.float32)
    for k in range(count):
        row, column = divmod(first + k, columns)
        y0, x0 = row * cell + TILE_PAD, column * cell + TILE_PAD
        packed[k] = pixels[y0:y0 + size, x0:x0 + size].reshape(-1, 4)
    return packed


def tile_transform(size: int, tiles: int, k: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """(scale, offset) in image UV of tile ``k``: image UV = uv · scale + offset."""
    width, height = image_shape(size, tiles)
    columns, _rows = tile_grid(tiles)
    row, column = divmod(k, columns)
    cell = size + 2 * TILE_PAD
    return ((size / width, size / height),
            ((column * cell + TILE_PAD) / width, (row * cell + TILE_PAD) / height))


def write_image(name: str, pixels: np.ndarray, *, pack: bool = True):
    """A new float image ``name`` (a free name is chosen) holding ``pixels``, packed (``pack``;
    else the caller packs it, having dropped ``pixels``); returned."""
    height, width = pixels.shape[:2]
    image = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
    image.colorspace_settings.name = "Non-Color"
    image.alpha_mode = "CHANNEL_PACKED"
    image.pixels.foreach_set(np.ascontiguousarray(pixels, dtype=np.float32).ravel())
    image.use_half_precision = False  # else EEVEE samples it as half floats (Blender's default)
    image.file_format = "OPEN_EXR"
    image.use_fake_user = True  # the bake is the mesh's data: kept whether or not a material shows it
    if pack:
        image.pack()
    return image


def image_of(mesh):
    """The coefficient image of ``mesh``'s texture bake, or None."""
    meta = mesh.get(layout.META_KEY)
    name = meta.get("image") if meta is not None and hasattr(meta, "get") else None
    return bpy.data.images.get(str(name)) if name else None


def remove_image(mesh) -> bool:
    """Remove the coefficient image of ``mesh``'s texture bake; True if there was one."""
    image = image_of(mesh)
    if image is None:
        return False
    bpy.data.images.remove(image)
    return True


def read_image(image) -> np.ndarray:
    """(height, width, 4) float32 pixels of ``image``."""
    width, height = image.size
    out = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(out)
    return out.reshape(height, width, 4)


# --------------------------------------------------------------------------- the bake's side


def object_target(obj, config) -> str:
    """'VERTEX' or 'TEXTURE': ``obj.prt.target`` unless 'SCENE', else the bake's ``target``."""
    own = str(getattr(getattr(obj, "prt", None), "target", "SCENE"))
    return own if own in ("VERTEX", "TEXTURE") else str(config.get("target", "VERTEX"))


def object_texture_size(obj, uv_map, config, depsgraph=None) -> int:
    """Pixels per side of ``obj``'s tiles when it bakes through UV map ``uv_map``: the one home of
    this figure (the bake, the memory cap, the panel and the CLI all ask here).

    ``obj.prt.texture_size`` when set (> 0: the object's own size, as asked); else, with a texel
    density ``config["texel_density"]`` > 0 (texels per metre), ``core.texels.size_for_density``
    of the world-space area of :func:`uv_mesh` and the area its UV map covers — ``ceil(density ·
    sqrt(world area / UV area))``, a multiple of 4, at least 64, never above
    ``config["texture_size"]``; else (or without that map yet) ``config["texture_size"]``.
    Raises PRTBakeError for an object's own size outside 64–8192.
    """
    own = int(getattr(getattr(obj, "prt", None), "texture_size", 0) or 0)
    if own:
        if not MIN_TEXTURE_SIZE <= own <= MAX_TEXTURE_SIZE:
            raise PRTBakeError(f"Object '{obj.name}': its Texture Size (object.prt.texture_size) must be 0 (the "
                               f"scene's) or between {MIN_TEXTURE_SIZE} and {MAX_TEXTURE_SIZE} pixels, not {own}.")
        return own
    largest = int(config["texture_size"])
    density = float(config.get("texel_density", 0.0) or 0.0)
    mesh = uv_mesh(obj, depsgraph)
    if density <= 0.0 or not uv_map or mesh.uv_layers.get(uv_map) is None:
        return largest
    evaluated = obj if depsgraph is None else obj.evaluated_get(depsgraph)
    m = np.asarray(evaluated.matrix_world, dtype=np.float64).reshape(4, 4)
    tri_loops = scene_data.triangle_corners(mesh)
    co = scene_data.mesh_positions(mesh).astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    world = core_texels.triangle_areas(co[scene_data.corner_verts(mesh)[tri_loops]]).sum()
    uv = core_texels.triangle_areas(_triangle_uvs(mesh, uv_map, tri_loops)).sum()
    return core_texels.size_for_density(world, uv, density, largest)


def _first_choice(obj, requested: str):
    """The UV map :func:`resolve_uv_map` tries first for ``obj`` (None: a ``prt_uv`` to be made)."""
    layers = obj.data.uv_layers
    if requested:
        return requested
    if layers.get(PRT_UV) is not None:
        return PRT_UV
    return layers.active.name if layers.active is not None else None


def planned_size(obj, config, depsgraph=None) -> int:
    """:func:`object_texture_size` through the map ``obj`` would first try (``config["texture_size"]``,
    the most it can get, when it has none yet): what the panel shows before the bake."""
    return object_texture_size(obj, _first_choice(obj, str(config.get("uv_map") or "")), config, depsgraph)


def memory_figures(config, objects, depsgraph=None) -> list[tuple[str, int, int]]:
    """``(name, size, bytes)`` of each of ``objects`` that bakes to a texture under ``config``:
    its :func:`planned_size` and :func:`bake_bytes` as the memory cap counts them (the panel's
    figures, before the bake)."""
    order, sets = int(config["order"]), memory_sets(config)
    out = []
    for obj in objects:
        if obj.type == "MESH" and object_target(obj, config) == "TEXTURE":
            size = planned_size(obj, config, depsgraph)
            out.append((obj.name, size, bake_bytes(size, order, sets)))
    return out


@dataclass
class TexturePlan:
    """One object baked to a texture: its UV map, whether PRT makes it (``prt_uv``), its size."""

    obj: object
    uv_map: str
    make: bool
    size: int


def plan(scene, config, meshes, depsgraph=None) -> list[TexturePlan]:
    """A :class:`TexturePlan` per object of ``meshes`` baked to a texture, validated.

    Refuses, before anything is changed or any ray cast: interreflection with distance shells
    (near-light bounces, which the texture target does not hold), a bake over the memory cap (at
    each object's :func:`object_texture_size`), a missing or unusable UV map. Interreflection with
    one shell is baked: a texel's bounces gather the hit triangle's *vertex* transfer (the core
    bakes every triangle vertex for them). An object whose ``prt_uv`` is still to be made is
    planned (and its memory counted) at the scene's size, the most it can get; it is sized from
    the new map by :func:`check_made_uvs`.
    """
    chosen = [obj for obj in meshes if object_target(obj, config) == "TEXTURE"]
    if not chosen:
        return []
    if config["transfer"] == "INTERREFLECTED" and int(config["shells"]) > 1:
        raise PRTBakeError(
            f"Object '{chosen[0].name}' bakes to an image texture, which does not hold the near-light "
            f"bounces of Interreflected transfer with distance shells yet; set Shells to 1 or use the "
            f"Color Attributes target.")
    order, sets = int(config["order"]), memory_sets(config)
    # before the UV maps' (costlier) checks: a bake far over the cap is refused at once
    check_memory([(obj.name, planned_size(obj, config, depsgraph)) for obj in chosen], order, sets)
    create = bool(getattr(getattr(scene, "prt", None), "make_uv", True))
    plans = []
    for obj in chosen:
        def size_of(name, obj=obj):
            return object_texture_size(obj, name, config, depsgraph)
        name, make = resolve_uv_map(obj, config["uv_map"], size_of, create=create, depsgraph=depsgraph)
        plans.append(TexturePlan(obj, name, make, size_of(None if make else name)))
    check_memory([(p.obj.name, p.size) for p in plans], order, sets)
    return plans


def make_missing_uvs(plans, notes: list) -> bool:
    """Make ``prt_uv`` where the plan says so (main thread); True if any was made."""
    made = [p.obj for p in plans if p.make]
    for obj in made:
        make_prt_uv(obj)
        notes.append(f"Object '{obj.name}' had no usable UV map: PRT made '{PRT_UV}' by Lightmap Pack.")
    return bool(made)


def check_made_uvs(plans, depsgraph, config) -> None:
    """Size every ``prt_uv`` just made from its own area (:func:`object_texture_size`, never more
    than planned), and refuse, removing every ``prt_uv`` just made, when one is unusable on its
    evaluated mesh (a Subdivision Surface that smooths UVs can push a packed island out of the
    0–1 square)."""
    for p in plans:
        if not p.make:
            continue
        p.size = min(p.size, object_texture_size(p.obj, p.uv_map, config, depsgraph))
        problem = uv_problem_sentence(p.obj, uv_mesh(p.obj, depsgraph), p.uv_map, p.size)
        if problem:
            for other in plans:
                layer = other.obj.data.uv_layers.get(PRT_UV) if other.make else None
                if layer is not None:
                    other.obj.data.uv_layers.remove(layer)
            raise PRTBakeError(f"{problem[:-1]} once its modifiers are applied; set the Subdivision "
                               f"Surface's UV Smooth to Keep Corners or None, or apply the modifier.")


def add_texel_receivers(arrays, plans, depsgraph) -> dict:
    """Append the texels of the planned objects to ``arrays`` as receiver rows (no triangles
    use them, so they occlude nothing) and turn those objects' slices into texel slices.

    A texture object's vertices still occlude but receive nothing; its slice's ``rows`` and
    ``element_rows`` become its texel rows (−1 for a texel without a normal), ``domain``
    'TEXTURE'. Returns ``{object index in arrays.objects: TextureTexels}``, whose positions and
    normals are then views of ``arrays``' rows (one copy of them: 200 MB at 2048²).
    """
    if not plans:
        return {}
    index_of = {piece.obj.name_full: k for k, piece in enumerate(arrays.objects)}
    positions, normals = [arrays.positions], [arrays.normals]
    count = len(arrays.positions)
    receivers = np.zeros(count, dtype=bool)
    receivers[arrays.receivers] = True
    out = {}
    added = []
    for p in plans:
        k = index_of[p.obj.name_full]
        piece = arrays.objects[k]
        receivers[piece.rows] = False
        tt = object_texels(p.obj, depsgraph, p.uv_map, p.size)
        rows = np.arange(count, count + len(tt.texels), dtype=np.int64)
        has_normal = np.any(tt.normals != 0.0, axis=1)
        count += len(rows)
        positions.append(tt.positions)
        normals.append(tt.normals)
        added.append(rows[has_normal])
        piece.domain = "TEXTURE"
        piece.element_rows = np.where(has_normal, rows, -1)
        piece.rows = rows[has_normal]
        piece.no_normal = int((~has_normal).sum())
        out[k] = (tt, rows[0] if rows.size else count)
    arrays.positions = np.concatenate(positions)
    arrays.normals = np.concatenate(normals)
    arrays.receivers = np.concatenate([np.flatnonzero(receivers)] + added)
    del positions, normals
    for k, (tt, start) in out.items():
        end = start + len(tt.texels)
        tt.positions, tt.normals = arrays.positions[start:end], arrays.normals[start:end]
        out[k] = tt
    return out


@dataclass
class TextureResult:
    """What ``bake.commit_bake`` hands :func:`write_bake` for one texture object: its texels and
    the distance shells to store (``(values (K, J, n²), radii, top)``, or None)."""

    texels: TextureTexels
    shells: tuple | None = None


def write_bake(piece, values, result: TextureResult, config, meta: dict) -> None:
    """Store one object's texel transfer ``values`` (K, n²) or (K, 3, n²) — and its stored
    distance shells — as a new coefficient image and the mesh's layout-v3 metadata, replacing its
    attributes; the previous image (if any) is left for the caller to remove once every object is
    written (``bake._write_all``: all or nothing)."""
    order, tt = int(config["order"]), result.texels
    channels = 1 if values.ndim == 2 else values.shape[1]
    packed = [layout.pack(values, order)]
    record = dict(meta, uv_map=tt.uv_map, uv_hash=tt.uv_hash, texture_size=tt.texels.size, tile_pad=TILE_PAD, texels=len(tt.texels),
                  channels=channels, transfer_tiles=len(packed[0]))
    if result.shells is not None:
        stored, radii, top = result.shells
        packed += [layout.pack(stored[:, j], order) for j in range(stored.shape[1])]
        record.update(shells=int(config["shells"]), shell_radii=[float(r) for r in radii], shell_top=float(top),
                      shell_attributes=layout.shell_attribute_names(order, stored.shape[1]))
    packed = packed[0] if len(packed) == 1 else np.concatenate(packed)  # one set: no copy
    tiles = len(packed)
    pixels = tile_pixels(packed, tt.texels)
    del packed  # before Blender's copy of the image (268 MB at 2048², order 4)
    mesh = piece.obj.data
    if not np.all(np.isfinite(pixels)):
        raise PRTBakeError(f"Mesh '{mesh.name}': the transfer holds NaN or infinite values.")
    image = write_image(f"{IMAGE_PREFIX}{mesh.name}", pixels, pack=False)
    del pixels  # Blender holds them now: not beside the packed file's buffers too
    try:
        image.pack()
        columns, rows = tile_grid(tiles)
        layout.write_texture_meta(mesh, dict(record, image=image.name, tiles=tiles, tile_columns=columns,
                                             tile_rows=rows))
    except BaseException:
        bpy.data.images.remove(image)
        raise


def tile_names(meta: dict) -> list[str]:
    """Every tile's name in image order: the transfer's (as its attributes would be named), then
    the stored shells' (``shell_attributes``)."""
    return layout.attribute_names(int(meta["order"]), int(meta["channels"])) + \
        [str(n) for n in (meta.get("shell_attributes") or ())]


def read_transfer(mesh) -> tuple[np.ndarray, dict]:
    """(transfer of every texel (size², n²) or (size², 3, n²) float32, row ``y·size + x``, meta)
    of ``mesh``'s texture bake; LayoutError if it has none or its image is gone or altered."""
    meta = layout.read_meta(mesh)
    if not layout.is_texture(meta):
        raise layout.LayoutError(f"Mesh '{mesh.name}' is not baked to an image texture.")
    image, size, tiles = _checked_image(mesh, meta)
    order, channels = int(meta["order"]), int(meta["channels"])
    count = channels * layout.attribute_count(order)
    return layout.unpack(read_tiles(read_image(image), size, tiles, 0, count), order, channels), meta


def read_shells(mesh):
    """The distance shells of ``mesh``'s texture bake, as ``layout.read_shells`` for attributes:
    ``(shells (size², K, n²) float32, radii (K − 1,), shell_top)``, the last the ∞ (direct) one;
    None without shells."""
    transfer, meta = read_transfer(mesh)
    k_count = layout.shell_count(meta)
    if k_count < 2:
        return None
    image, size, tiles = _checked_image(mesh, meta)
    order, per = int(meta["order"]), layout.attribute_count(int(meta["order"]))
    groups = layout.stored_shell_attributes(meta)
    pixels = read_image(image)
    out = np.empty((size * size, k_count, order * order), dtype=np.float32)
    first = int(meta["transfer_tiles"])
    for j in range(len(groups)):
        out[:, j] = layout.unpack(read_tiles(pixels, size, tiles, first + j * per, per), order, 1)
    if len(groups) == k_count - 1:
        out[:, -1] = transfer  # SHADOWED: the ∞ direct shell is the transfer
    return out, np.array([float(r) for r in meta["shell_radii"]]), float(meta["shell_top"])


def _checked_image(mesh, meta: dict):
    """(image, size, tiles) of a texture bake; LayoutError if the image is gone or resized."""
    image = image_of(mesh)
    size = int(meta["texture_size"])
    tiles = len(tile_names(meta))
    if int(meta.get("tiles", -1)) != tiles or image is None or tuple(image.size) != image_shape(size, tiles):
        raise layout.LayoutError(f"Mesh '{mesh.name}': its PRT image '{meta.get('image')}' is missing or "
                                 f"resized; bake it again.")
    return image, size, tiles


def shading_spec(mesh, meta: dict) -> dict | None:
    """What ``node_group.build_group(texture=…)`` needs for ``mesh``'s texture bake (image name,
    UV map, per tile its (scale, offset)); None for an attribute bake. LayoutError if the image
    is gone or resized."""
    if not layout.is_texture(meta):
        return None
    image, size, tiles = _checked_image(mesh, meta)
    return {"image": image.name, "uv_map": str(meta["uv_map"]),
            "tiles": {name: tile_transform(size, tiles, k) for k, name in enumerate(tile_names(meta))}}


# --------------------------------------------------------------------------- the CPU preview's image

SHADED_PREFIX = "PRT Shaded "


def shaded_image(mesh):
    """The CPU preview's shaded image of ``mesh``'s texture bake (``PRT Shaded <mesh>``), or None."""
    return bpy.data.images.get(SHADED_PREFIX + mesh.name)


def write_shaded(mesh, irradiance: np.ndarray, tx: core_texels.Texels):
    """Write the CPU preview's irradiance per covered texel (K, 3) into ``PRT Shaded <mesh>``, a
    ``size``² float image through the bake's UV map (gutters as for the coefficients; not packed:
    it is remade from the bake); returns the image."""
    size = tx.size
    rgba = np.zeros((1, len(tx), 4), dtype=np.float32)
    rgba[0, :, :3] = irradiance
    rgba[0, :, 3] = 1.0
    tile = tile_pixels(rgba, tx)[TILE_PAD:TILE_PAD + size, TILE_PAD:TILE_PAD + size]
    image = shaded_image(mesh)
    if image is None or tuple(image.size) != (size, size):
        if image is not None:
            bpy.data.images.remove(image)
        image = bpy.data.images.new(SHADED_PREFIX + mesh.name, size, size, alpha=True, float_buffer=True)
        image.colorspace_settings.name = "Non-Color"
        image.use_half_precision = False
    image.pixels.foreach_set(np.ascontiguousarray(tile).ravel())
    image.update()
    return image


def remove_shaded(mesh) -> None:
    image = shaded_image(mesh)
    if image is not None:
        bpy.data.images.remove(image)
