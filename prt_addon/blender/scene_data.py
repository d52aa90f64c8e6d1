"""Evaluated scene → world-space arrays for the core bake (positions, normals, triangles, albedo).

What goes in (decided here, documented in docs/blender_bake.md):

* **Occluders**: every visible instance in the evaluated depsgraph whose object evaluates to a
  mesh (MESH, CURVE, SURFACE, FONT, META), modifiers applied, instanced collections included,
  at its world matrix. Lights, cameras, empties and other types never occlude. Objects whose
  ``visible_shadow`` is off (Object > Visibility > Ray Visibility > Shadow) do not occlude.
* **Rows**: one row per vertex for a mesh whose ``normals_domain`` is ``'POINT'``; otherwise one
  row per distinct (vertex, corner normal) pair, so a sharp cube bakes 24 rows (stored on its 24
  corners). When no vertex has more than one distinct normal (a flat-shaded plane) the mesh is
  stored per vertex after all (``'POINT'``): same values, a quarter of the storage.
  Triangles index rows. Normals go to world space with the inverse-transpose of the matrix;
  a mirrored (negative determinant) instance also has its triangle winding flipped, so the
  winding still agrees with the normals.
* **Receivers**: the rows of the objects being baked. A row without a normal (a loose vertex
  or one used only by degenerate faces) receives nothing: its transfer is zero.
* **Baked meshes**: the bake is stored on the original mesh, so its evaluated mesh must keep
  the original topology: deforming modifiers (Armature, Displace, shape keys, …) are baked where
  they are rendered; a modifier that changes the topology (Mirror, Array, …) is refused with a
  message naming it. One exception: when the only such modifier is a Subdivision Surface or
  Multires (:func:`subdivision_modifier`) on a mesh that evaluates smooth (one normal per
  vertex), the evaluated mesh's first V vertices are the V base vertices on the subdivided
  surface (the limit surface with "Use Limit Surface"; Blender's subdivision writes the
  vertex-vertices first, in order: ``tests/test_partial_bake.py`` checks it). The bake's
  receivers are those V rows, with the evaluated mesh's positions and normals there, and its
  triangles occlude; the bake is stored per base vertex and the modifier interpolates it.
* **Albedo** per triangle (linear RGB in [0, 1]): the material's Principled BSDF (or Diffuse
  BSDF) Base Color default value; a Base Color linked to an Image Texture is the mean of the
  image's pixels (sRGB images decoded to linear); anything else falls back to the material's
  viewport display colour with a note; no material is 0.8 grey. Values outside [0, 1] are
  clamped with a warning.

Units: Blender units; positions/normals float64, triangles int64.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace

import bpy
import numpy as np

from ..core import blas
from .materials import DEFAULT_ALBEDO, material_albedo

GEOMETRY_TYPES = frozenset({"MESH", "CURVE", "SURFACE", "FONT", "META"})
#: Topology-changing modifiers baked through (module docstring, "Baked meshes").
SUBDIVISION_MODIFIERS = frozenset({"SUBSURF", "MULTIRES"})
DEFORM_ONLY_MODIFIERS = frozenset({
    "ARMATURE", "CAST", "CORRECTIVE_SMOOTH", "CURVE", "DATA_TRANSFER", "DISPLACE", "HOOK",
    "LAPLACIANDEFORM", "LAPLACIANSMOOTH", "LATTICE", "MESH_CACHE", "MESH_DEFORM", "NORMAL_EDIT",
    "SHRINKWRAP", "SIMPLE_DEFORM", "SMOOTH", "SURFACE_DEFORM", "UV_PROJECT", "UV_WARP",
    "VERTEX_WEIGHT_EDIT", "VERTEX_WEIGHT_MIX", "VERTEX_WEIGHT_PROXIMITY", "WARP", "WAVE",
    "WEIGHTED_NORMAL",
})


#: Corner normals of one vertex closer than 1/NORMAL_QUANTUM_INV per component share a row
#: (Blender's face normals of one flat plane differ in the last float32 bit).
NORMAL_QUANTUM_INV = 65536.0
#: World coordinates beyond this are treated as overflowed (Blender clamps ``co = inf`` to FLT_MAX).
MAX_COORDINATE = 1e20


def _bad_coordinates(*arrays) -> bool:
    # One pass each: the largest magnitude is NaN (never <= the bound) if any value is NaN.
    return any(np.size(a) and not np.abs(a).max() <= MAX_COORDINATE for a in arrays)


def _non_finite_message(name: str) -> str:
    return (f"Object '{name}' has non-finite or overflowing vertex coordinates or transform "
            f"(NaN, infinity or beyond ±{MAX_COORDINATE:.0e}); fix them before baking.")


class PRTBakeError(Exception):
    """A bake that cannot run; the message is one sentence naming the object and the cause."""


# --------------------------------------------------------------------------- mesh reading


def _get(collection, name, width, dtype):
    out = np.empty(len(collection) * width, dtype=dtype)
    collection.foreach_get(name, out)
    return out.reshape(-1, width) if width > 1 else out


def _attribute(mesh, name, count, width, dtype, prop):
    """The values of the attribute ``name`` as ``(count, width)`` (or ``(count,)``), or None when
    the mesh has no such attribute of that size. Attribute data is read with one memory copy;
    the same values through ``MeshVertex``/``MeshLoop`` RNA cost 30–250 ms per million elements."""
    attribute = mesh.attributes.get(name)
    if attribute is None or len(attribute.data) != count:
        return None
    out = np.empty(count * width, dtype=dtype)
    attribute.data.foreach_get(prop, out)
    return out.reshape(-1, width) if width > 1 else out


def mesh_positions(mesh) -> np.ndarray:
    """(V, 3) float32 local vertex positions."""
    out = _attribute(mesh, "position", len(mesh.vertices), 3, np.float32, "vector")
    return out if out is not None else _get(mesh.vertices, "co", 3, np.float32)


def corner_verts(mesh) -> np.ndarray:
    """(L,) int32 vertex index of each face corner."""
    out = _attribute(mesh, ".corner_vert", len(mesh.loops), 1, np.int32, "value")
    return out if out is not None else _get(mesh.loops, "vertex_index", 1, np.int32)


def triangle_faces(mesh) -> np.ndarray:
    """(T,) int32 face of each loop triangle (reading it computes the triangulation)."""
    return _get(mesh.loop_triangle_polygons, "value", 1, np.int32)


def face_normals(mesh) -> np.ndarray:
    """(P, 3) float32 face normals."""
    return _get(mesh.polygon_normals, "vector", 3, np.float32)


def triangle_materials(mesh, faces=None) -> np.ndarray:
    """(T,) int32 material index of each loop triangle (its face's); ``faces``:
    :func:`triangle_faces` when the caller has read it."""
    faces = triangle_faces(mesh) if faces is None else faces
    material = _attribute(mesh, "material_index", len(mesh.polygons), 1, np.int32, "value")
    if material is None:  # no attribute: every face uses slot 0
        return np.zeros(len(faces), dtype=np.int32)
    return material[faces]


#: At most this share of a mesh's triangles is read one by one from ``loop_triangles`` by
#: :func:`triangle_corners` (n-gons, quads that are not clearly convex); more, and all are read.
ITEMWISE_TRIANGLES = 1 / 64
#: A quad is split on its 0–2 diagonal without asking Blender when both of Blender's flip tests
#: say so by more than this share of their scale (float32 round-off is ~1e-7 of it).
QUAD_MARGIN = 1e-4


#: Quads per block of :func:`_convex_quads`: its ~80 temporaries stay in the CPU cache.
QUAD_BLOCK = 16384


def _convex_quads(columns, corners, normals) -> np.ndarray:
    """:func:`_convex_quad_block` over blocks of :data:`QUAD_BLOCK` quads (each quad's value is
    computed alone: the same bits in any blocking)."""
    count = len(normals)
    if count <= QUAD_BLOCK:
        return _convex_quad_block(columns, corners, normals)
    out = np.empty(count, dtype=bool)
    for s in range(0, count, QUAD_BLOCK):
        block = slice(s, s + QUAD_BLOCK)
        out[block] = _convex_quad_block(columns, [c[block] for c in corners], normals[block])
    return out


def _convex_quad_block(columns, corners, normals) -> np.ndarray:
    """(Q,) True where Blender keeps a quad's 0–2 split whichever of its two tests it runs.

    ``columns``: the x, y, z float32 columns of the vertex positions; ``corners``: four (Q,)
    arrays of vertex indices; ``normals`` (Q, 3) face normals. Blender triangulates a quad
    ``0 1 2 3`` as ``(0 1 2), (0 2 3)`` unless ``is_quad_flip_v3_first_third_fast`` (or, when face
    normals are cached, ``..._with_normal``; ``BLI_math_geom``) finds the 0–2 diagonal
    degenerate. Both tests are evaluated here with a margin for float32 round-off, so an
    ambiguous quad is not claimed either way.
    """
    v1, v2, v3, v4 = ([c[k] for c in columns] for k in corners)
    d12, d13, d14 = ([a - b for a, b in zip(v, v1)] for v in (v2, v3, v4))

    def cross(a, b):
        return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]

    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    s12, s13, s14 = (np.sqrt(dot(d, d)) for d in (d12, d13, d14))
    # Without the normal: flipped when cross(d12, d13) · cross(d14, d13) > 0.
    keep = dot(cross(d12, d13), cross(d14, d13)) < -QUAD_MARGIN * (s12 * s13) * (s14 * s13)
    # With the normal: flipped when (v4 − v1)·t ≥ 0 or (v2 − v1)·t ≤ 0, t = (v3 − v1) × n.
    tangent = cross(d13, tuple(np.ascontiguousarray(normals.T)))
    reach = np.sqrt(np.maximum(np.maximum(dot(v1, v1), dot(v2, v2)), dot(v4, v4))) + s12 + s14
    margin = QUAD_MARGIN * reach * s13
    keep &= dot(d14, tangent) < -margin
    keep &= dot(d12, tangent) > margin
    return keep


def _triangles_per_face(faces, face_count: int, corner_count: int):
    """(P,) int32 loop triangles of each face (a face of k corners has k − 2), or None when
    ``faces`` does not triangulate ``corner_count`` corners that way."""
    per_face = np.bincount(faces, minlength=face_count).astype(np.int32)
    return per_face if int(per_face.sum()) + 2 * face_count == corner_count else None


def triangle_corners(mesh, co=None, verts=None, faces=None, normals=None) -> np.ndarray:
    """(T, 3) int32 face-corner indices of each loop triangle, equal to ``loop_triangles.loops``.

    Triangles and clearly convex quads are split as Blender splits them (see
    :func:`_convex_quads`); the triangles of other faces are read from ``loop_triangles``, one by
    one when they are few (reading all of them costs ~0.22 s per million vertices). ``co``,
    ``verts``, ``faces``, ``normals``: :func:`mesh_positions`, :func:`corner_verts`,
    :func:`triangle_faces` and :func:`face_normals` when the caller has read them.
    """
    faces = triangle_faces(mesh) if faces is None else faces
    co = mesh_positions(mesh) if co is None else co
    verts = corner_verts(mesh) if verts is None else verts
    count = len(faces)
    per_face = _triangles_per_face(faces, len(mesh.polygons), len(verts))
    if count == 0 or per_face is None:
        return _get(mesh.loop_triangles, "loops", 3, np.int32)
    first_tri = np.cumsum(per_face, dtype=np.int32) - per_face
    start = first_tri + 2 * np.arange(len(per_face), dtype=np.int32)  # first corner of each face
    out = np.empty((count, 3), dtype=np.int32)
    every = bool(np.all(per_face == 2))  # all quads (a triangle and a pentagon also make 2 × P)
    if every:  # (0 1 2), (0 2 3); then verts is (P, 4)
        pairs = out.reshape(-1, 2, 3)
        pairs[:] = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
        pairs += start[:, None, None]
        unknown = np.zeros(count, dtype=bool)
    else:  # a fan (0, j+1, j+2) for triangle j of its face: right for triangles and quads
        base = start[faces]
        out[:, 0] = base
        np.subtract(np.arange(count, dtype=np.int32), first_tri[faces], out=out[:, 1])
        out[:, 1] += base + 1
        out[:, 2] = out[:, 1] + 1
        unknown = per_face[faces] > 2  # n-gons: Blender's polyfill
    quads = np.arange(len(per_face)) if every else np.flatnonzero(per_face == 2)
    if len(quads):
        normals = face_normals(mesh) if normals is None else normals
        if every:  # one contiguous index array per corner: faster gathers
            corners = np.ascontiguousarray(verts.reshape(-1, 4).T)
        else:
            corners = [verts[start[quads] + k] for k in range(4)]
        columns = [np.ascontiguousarray(co[:, k]) for k in range(3)]
        unsure = quads[~_convex_quads(columns, corners, normals if every else normals[quads])]
        unknown[first_tri[unsure]] = True
        unknown[first_tri[unsure] + 1] = True
    rest = np.flatnonzero(unknown)
    if len(rest) > ITEMWISE_TRIANGLES * count:
        return _get(mesh.loop_triangles, "loops", 3, np.int32)
    if len(rest):
        triangles = mesh.loop_triangles
        out[rest] = [triangles[int(t)].loops[:] for t in rest]
    return out


def storage_domain(mesh) -> str:
    """'POINT' when ``normals_domain`` is 'POINT', else 'CORNER' (``mesh_rows`` may still pick
    'POINT' for a mesh whose corner normals turn out not to split)."""
    return "POINT" if mesh.normals_domain == "POINT" else "CORNER"


@dataclass
class MeshRows:
    """A mesh in local space as bake rows (see module docstring)."""

    positions: np.ndarray       # (R, 3) float64
    normals: np.ndarray         # (R, 3) float64, unit or zero
    triangles: np.ndarray       # (T, 3) int64 row indices
    material_index: np.ndarray  # (T,) int64
    element_rows: np.ndarray    # (E,) int64: storage element (vertex or corner) → row
    domain: str


def _first_corners(verts: np.ndarray, vertex_count: int) -> np.ndarray:
    """(V,) the lowest corner index of each vertex (``len(verts)`` for a vertex without corners)."""
    first = np.full(vertex_count, len(verts), dtype=np.int64)
    np.minimum.at(first, verts, np.arange(len(verts), dtype=np.int64))
    return first


def mesh_rows(mesh, co=None, verts=None) -> MeshRows:
    """Rows of ``mesh``: vertices (POINT) or distinct (vertex, corner normal) pairs (CORNER).

    ``co`` and ``verts``: :func:`mesh_positions` and :func:`corner_verts` of ``mesh`` when the
    caller has read them already.
    """
    co32 = mesh_positions(mesh) if co is None else co
    verts32 = corner_verts(mesh) if verts is None else verts
    faces = triangle_faces(mesh)
    flat = mesh.normals_domain == "FACE"
    normals32 = face_normals(mesh) if flat else None
    tri_loops = triangle_corners(mesh, co32, verts32, faces, normals32)
    co = co32.astype(np.float64)
    material = triangle_materials(mesh, faces).astype(np.int64)
    domain = storage_domain(mesh)
    if domain == "POINT":
        normals = _get(mesh.vertex_normals, "vector", 3, np.float32).astype(np.float64)
        used = np.zeros(len(co), dtype=bool)
        used[verts32] = True
        normals[~used] = 0.0
        return MeshRows(co, normals, verts32[tri_loops].astype(np.int64), material,
                        np.arange(len(co), dtype=np.int64), domain)
    if flat:
        normals = _coplanar_normals(normals32, faces, verts32, len(co))
        if normals is not None:
            return MeshRows(co, normals, verts32[tri_loops].astype(np.int64), material,
                            np.arange(len(co), dtype=np.int64), "POINT")
    corner_normals = _get(mesh.corner_normals, "vector", 3, np.float32)
    keys = np.empty((3, len(verts32)), dtype=np.int32)  # one contiguous row per component
    keys.T[:] = _normal_keys(corner_normals)
    first = _first_corners(verts32, len(co))
    of_first = first[verts32]  # each corner's vertex's first corner
    if all(np.array_equal(k, k[of_first]) for k in keys):
        # Every corner of a vertex has its first corner's normal: the normals do not actually
        # split (e.g. a flat-shaded plane), so the mesh is stored per vertex, with the normal
        # of each vertex's first corner (what the distinct-pairs path below would pick).
        return MeshRows(co, _first_corner_normals(corner_normals, first, len(verts32)),
                        verts32[tri_loops].astype(np.int64), material,
                        np.arange(len(co), dtype=np.int64), "POINT")
    del of_first
    pairs = np.empty((len(verts32), 4), dtype=np.int32)
    pairs[:, 0] = verts32
    pairs[:, 1:] = keys.T
    del keys
    _, first, inverse = np.unique(pairs, axis=0, return_index=True, return_inverse=True)
    del pairs
    inverse = inverse.reshape(-1).astype(np.int64)
    return MeshRows(co[verts32[first]], corner_normals[first].astype(np.float64),
                    inverse[tri_loops], material, inverse, domain)


def _normal_keys(normals: np.ndarray) -> np.ndarray:
    """Quantised normals: equal keys (to ~1.5e-5 per component) share a row."""
    return np.rint(normals * NORMAL_QUANTUM_INV)


def _first_corner_normals(normals: np.ndarray, first: np.ndarray, corner_count: int) -> np.ndarray:
    """(V, 3) float64 ``normals[first]``, zero for a vertex without corners (``first`` past the end)."""
    used = first < corner_count
    if used.all():
        return normals[first].astype(np.float64)
    out = np.zeros((len(first), 3))  # loose vertices: no normal
    out[used] = normals[first[used]]
    return out


def _coplanar_normals(normals, faces, verts, vertex_count: int):
    """Per-vertex normals of a FACE-domain mesh whose faces all share one quantised normal (a
    flat plane), or None for any other mesh (its corner normals are compared instead).

    A FACE-domain mesh's corner normals are its face normals, one copy per corner (Blender's
    ``Mesh::corner_normals``), so when every face has the same key no vertex's normals split, and
    each vertex takes the normal of its first corner's face: the corner path's result, without
    reading and quantising one normal per corner.
    """
    if not len(normals):
        return None
    # Rounding is monotonic, so every key is equal when the extremes' keys are (a NaN's never is).
    lo, hi = (np.array([f(c) for c in normals.T]) for f in (np.min, np.max))  # per column: fast
    if not np.array_equal(_normal_keys(lo), _normal_keys(hi)):
        return None
    per_face = _triangles_per_face(faces, len(normals), len(verts))
    if per_face is None:
        return None
    first = _first_corners(verts, vertex_count)
    if np.all(per_face == 2):  # all quads: corner c is on face c // 4
        face_of = first // 4
    else:
        face_of = np.repeat(np.arange(len(normals), dtype=np.int64), per_face + 2)[np.minimum(first, len(verts) - 1)]
    face_of[first >= len(verts)] = len(normals)  # a vertex without corners
    return _first_corner_normals(normals, face_of, len(normals))


def row_norms(vectors: np.ndarray) -> np.ndarray:
    """(N,) ``np.linalg.norm(vectors, axis=1)`` of (N, 3) float64 vectors, to the bit (its sum of
    three squares is ``(x² + y²) + z²``; ``tests/test_mesh_read.py`` compares), without its two
    (N, 3) temporaries."""
    x, y, z = vectors.T
    out = x * x
    out += y * y
    out += z * z
    return np.sqrt(out, out=out)


def has_normal(normals: np.ndarray) -> np.ndarray:
    """(N,) True where a row of (N, 3) ``normals`` is not all zero (``np.any(normals != 0, axis=1)``)."""
    x, y, z = normals.T
    out = x != 0.0
    out |= y != 0.0
    out |= z != 0.0
    return out


def to_world(rows: MeshRows, matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World positions, unit world normals (zero stays zero; all zero for a singular matrix) and
    triangles (winding flipped for a mirroring matrix)."""
    m = np.asarray(matrix, dtype=np.float64).reshape(4, 4)
    linear, offset = m[:3, :3], m[:3, 3]
    positions = blas.matmul(rows.positions, linear.T)  # one thread: the whole product's bits
    positions += offset
    if np.linalg.matrix_rank(linear) < 3:
        # A flattened instance (zero scale on an axis) still occludes but has no defined
        # normals: its rows get zero normals, hence zero transfer if anything samples them.
        return positions, np.zeros_like(positions), rows.triangles
    normals = blas.matmul(rows.normals, np.linalg.inv(linear))
    length = row_norms(normals)
    ok = length > 1e-12
    if ok.all():
        normals /= length[:, None]
    else:
        normals[ok] /= length[ok, None]
        normals[~ok] = 0.0
    triangles = rows.triangles if np.linalg.det(linear) >= 0 else rows.triangles[:, [0, 2, 1]]
    return positions, normals, triangles


# --------------------------------------------------------------------------- hashes


def _digest(*parts) -> str:
    h = hashlib.blake2b(digest_size=8)
    for part in parts:
        h.update(part if isinstance(part, bytes) else np.ascontiguousarray(part))  # no copy
    return h.hexdigest()


def matrix_hash(matrix) -> str:
    """Hash of a 4×4 world matrix (float32 bytes)."""
    return _digest(np.asarray(matrix, dtype=np.float32).reshape(4, 4))


def mesh_hash(mesh, co=None, verts=None) -> str:
    """Hash of a mesh's positions, corner→vertex map and normals domain (cheap: no normals).

    ``co`` and ``verts``: :func:`mesh_positions` and :func:`corner_verts` of ``mesh`` when the
    caller has read them already.
    """
    co = mesh_positions(mesh) if co is None else co
    verts = corner_verts(mesh) if verts is None else verts
    return _digest(co, verts, mesh.normals_domain.encode())


def rows_and_hash(mesh) -> tuple[MeshRows, str]:
    """``(mesh_rows(mesh), mesh_hash(mesh))``, reading the positions and corners once."""
    co, verts = mesh_positions(mesh), corner_verts(mesh)
    return mesh_rows(mesh, co, verts), mesh_hash(mesh, co, verts)


def same_placement(matrix, other) -> bool:
    """True when two world matrices agree to float32 round-off (1e-6 of their largest entry)."""
    a = np.asarray(matrix, dtype=np.float64).reshape(4, 4)
    b = np.asarray(other, dtype=np.float64).reshape(4, 4)
    return bool(np.abs(a - b).max() <= 1e-6 * max(1.0, np.abs(b).max()))


def instanced_message(name: str, count: int) -> str:
    """The sentence for a baked object that collection instances show at other placements."""
    return (f"Object '{name}' is also shown by {count} collection instance(s) placed elsewhere, "
            f"which display this same bake with the shadows of '{name}' at its own place; to bake "
            f"each, make them real (Object > Apply > Make Instances Real) and single-user "
            f"(Object > Relations > Make Single User > Object & Data).")


def _instance_key(instance) -> str:
    ob = instance.object
    key = ob.original.name_full if ob.original is not None else ob.name_full
    return f"{key}|{tuple(instance.persistent_id) if instance.is_instance else ()}"


def _occluding(instance) -> bool:
    ob = instance.object
    return ob.type in GEOMETRY_TYPES and getattr(ob, "visible_shadow", True)


def _skipped(mesh, matrix) -> bool:
    """An instance that cannot occlude: no mesh or no vertices."""
    return mesh is None or len(mesh.vertices) == 0


def occluder_hash(depsgraph) -> str:
    """Hash over every occluding instance (key, world matrix, evaluated mesh) of ``depsgraph``.

    The same value is stored as ``occluder_hash`` in each baked mesh's metadata, so a later call
    that differs means an occluder moved, changed, appeared or vanished.
    """
    entries = []
    for instance in depsgraph.object_instances:
        if not _occluding(instance):
            continue
        matrix = np.array(instance.matrix_world, dtype=np.float64)
        with _evaluated_mesh(instance.object) as mesh:
            if _skipped(mesh, matrix):
                continue
            entries.append((_instance_key(instance), matrix_hash(instance.matrix_world), mesh_hash(mesh)))
    entries.sort()
    return _digest("\n".join("|".join(e) for e in entries).encode())


class _evaluated_mesh:
    """Context manager: the evaluated mesh of an evaluated object (to_mesh for curves etc., and
    for a mesh in Edit Mode: its evaluated ``.data`` is an edit-mesh wrapper that reads as 0
    vertices, so it would silently cast no shadow)."""

    def __init__(self, ob):
        self.ob = ob
        self.temporary = False

    def __enter__(self):
        original = self.ob.original
        in_edit_mode = original is not None and original.type == "MESH" and original.data.is_editmode
        if self.ob.type == "MESH" and not in_edit_mode:
            return self.ob.data
        try:
            mesh = self.ob.to_mesh()
        except RuntimeError:
            return None
        self.temporary = mesh is not None
        return mesh

    def __exit__(self, *exc):
        if self.temporary:
            self.ob.to_mesh_clear()
        return False


# --------------------------------------------------------------------------- validation


def _changing_modifiers(obj) -> list:
    return [m for m in obj.modifiers if m.show_viewport and m.type not in DEFORM_ONLY_MODIFIERS]


def topology_changers(obj) -> list[str]:
    """Names of ``obj``'s viewport modifiers that may change its topology (not deform-only)."""
    return [m.name for m in _changing_modifiers(obj)]


def subdivision_modifier(obj):
    """The one Subdivision Surface or Multires modifier of ``obj`` when it is its only viewport
    modifier that may change the topology, else None."""
    changers = _changing_modifiers(obj)
    return changers[0] if len(changers) == 1 and changers[0].type in SUBDIVISION_MODIFIERS else None


def subdivided(obj, evaluated_mesh) -> bool:
    """True when ``obj`` is baked through its subdivision: :func:`subdivision_modifier`, and its
    evaluated mesh has more vertices than its own with one normal per vertex (the base vertices
    first); :func:`topology_problem` has let it through."""
    return (subdivision_modifier(obj) is not None and len(evaluated_mesh.vertices) > len(obj.data.vertices)
            and evaluated_mesh.normals_domain == "POINT")


def shared_mesh_users(obj) -> list[str]:
    """Names of the other objects that use ``obj``'s mesh (linked duplicates)."""
    return sorted(o.name for o in bpy.data.objects if o.data == obj.data and o != obj)


def shared_mesh_problem(obj) -> str | None:
    """The sentence for a MESH object whose mesh other objects use too (linked duplicates), or None."""
    if obj.data.users <= 1:  # the common case, without a pass over every object of the file
        return None
    others = shared_mesh_users(obj)
    if not others:
        return None
    return (f"Object '{obj.name}' shares its mesh '{obj.data.name}' with {', '.join(repr(o) for o in others)}, "
            f"so one bake cannot be right for both; make it single-user first "
            f"(Object > Relations > Make Single User > Object & Data).")


def topology_problem(obj, depsgraph) -> str | None:
    """The sentence for a MESH object whose evaluated mesh has another topology than its own
    (a Subdivision, Mirror, Array… modifier), so a bake cannot be stored on it; else None."""
    mesh = obj.data
    evaluated = obj.evaluated_get(depsgraph).data
    same = (len(evaluated.vertices) == len(mesh.vertices) and len(evaluated.loops) == len(mesh.loops)
            and len(evaluated.polygons) == len(mesh.polygons)
            and np.array_equal(corner_verts(evaluated), corner_verts(mesh)))
    if same or subdivided(obj, evaluated):
        return None
    modifier = subdivision_modifier(obj)
    if modifier is not None and len(evaluated.vertices) > len(mesh.vertices):
        return (f"Object '{obj.name}': the modifier '{modifier.name}' subdivides a mesh that is not "
                f"smooth-shaded (its normals split at edges or faces), and PRT bakes through a "
                f"subdivision only with one normal per vertex; shade it smooth (Object > Shade Smooth), "
                f"or apply the modifier or turn it off in the viewport before baking.")
    names = topology_changers(obj) or [m.name for m in obj.modifiers if m.show_viewport]
    what = (f"the modifier{'s' if len(names) > 1 else ''} {', '.join(repr(n) for n in names)} "
            f"change{'' if len(names) > 1 else 's'}") if names else "its evaluation changes"
    return (f"Object '{obj.name}': {what} its topology ({len(mesh.vertices)} → "
            f"{len(evaluated.vertices)} vertices), so the bake could not be stored on its mesh; "
            f"apply the modifier or turn it off in the viewport before baking.")


def validate_receiver(obj, depsgraph) -> None:
    """Raise PRTBakeError if the bake of ``obj`` (a MESH object) could not be stored correctly."""
    mesh = obj.data
    if obj.mode == "EDIT" or mesh.is_editmode:
        raise PRTBakeError(f"Object '{obj.name}' is in Edit Mode; switch to Object Mode before baking.")
    if obj.library is not None or mesh.library is not None or not mesh.is_editable:
        source = (mesh.library or obj.library)
        where = f" from '{source.filepath}'" if source is not None else ""
        raise PRTBakeError(
            f"Object '{obj.name}': its mesh '{mesh.name}' is linked{where} and cannot store the "
            f"bake; make it local first (Object > Relations > Make Local).")
    problem = shared_mesh_problem(obj)
    if problem:
        raise PRTBakeError(problem)
    if len(mesh.vertices) == 0:
        raise PRTBakeError(f"Object '{obj.name}' has an empty mesh; there is nothing to bake.")
    if len(mesh.polygons) == 0:
        raise PRTBakeError(f"Object '{obj.name}' has no faces, so it has no surface to bake.")
    if _bad_coordinates(mesh_positions(mesh), np.array(obj.matrix_world)):
        raise PRTBakeError(_non_finite_message(obj.name))
    problem = topology_problem(obj, depsgraph)
    if problem:
        raise PRTBakeError(problem)
    if np.linalg.matrix_rank(np.array(obj.matrix_world)[:3, :3]) < 3:
        raise PRTBakeError(f"Object '{obj.name}' has a zero scale on some axis; fix its scale before baking.")


# --------------------------------------------------------------------------- extraction


@dataclass
class ObjectSlice:
    """Where one baked object's storage elements sit in the scene rows."""

    name: str
    obj: object                  # the original bpy Object
    domain: str                  # 'POINT' | 'CORNER'
    element_rows: np.ndarray     # (E,) int64 global row per storage element
    rows: np.ndarray             # (R,) int64 the object's distinct global rows (sorted)
    no_normal: int               # rows without a normal (zero transfer)
    matrix_hash: str
    mesh_hash: str
    extra_instances: int = 0     # collection instances at other placements showing this bake
    occludes: bool = True
    vertices: int = 0            # vertices of the original mesh


@dataclass
class SceneArrays:
    """World-space bake input: all rows occlude through ``triangles``; ``receivers`` get transfer."""

    positions: np.ndarray        # (V, 3) float64
    normals: np.ndarray          # (V, 3) float64 (zero where a row has no normal)
    triangles: np.ndarray        # (T, 3) int64
    albedo: np.ndarray           # (T, 3) float64 linear RGB in [0, 1]
    receivers: np.ndarray        # (N,) int64 sorted rows that get transfer
    objects: list                # ObjectSlice per baked object, in the order given
    occluders: list              # names of occluding objects/instances
    occluder_hash: str
    notes: list = field(default_factory=list)



def object_transfer(piece: ObjectSlice, transfer: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """Storage-domain values of ``piece`` from ``transfer`` given for sorted ``rows``.

    ``rows`` defaults to ``piece.rows``. Elements without a normal (``element_rows == -1``) get
    zero transfer.
    """
    transfer = np.asarray(transfer)
    rows = piece.rows if rows is None else np.asarray(rows)
    if len(rows) == len(piece.element_rows) == len(transfer) and np.array_equal(piece.element_rows, rows):
        return transfer  # one value per element, in order (one object stored per vertex)
    out = np.zeros((len(piece.element_rows),) + transfer.shape[1:], dtype=transfer.dtype)
    valid = piece.element_rows >= 0
    if len(rows) == 0 or not np.any(valid):
        return out
    lo, hi = int(rows[0]), int(rows[-1])
    lookup = np.full(hi - lo + 1, -1, dtype=np.int64)
    lookup[rows - lo] = np.arange(len(rows))
    wanted = piece.element_rows[valid] - lo
    inside = (wanted >= 0) & (wanted <= hi - lo)
    index = np.full(len(wanted), -1, dtype=np.int64)
    index[inside] = lookup[wanted[inside]]
    targets = np.flatnonzero(valid)[index >= 0]
    out[targets] = transfer[index[index >= 0]]
    return out


def _stored_rows(rows: MeshRows, obj, mesh, notes: list, uv_maps: dict) -> MeshRows:
    """The rows of ``obj``'s evaluated ``mesh`` that receive and store its bake: all of them, or
    for a bake through a subdivision (:func:`subdivided`) the first V, its V base vertices on the
    subdivided surface (a note says so). ``uv_maps``: the objects baked to an image texture (name
    → UV map), whose texels on the subdivided surface receive instead (``texture``)."""
    if not subdivided(obj, mesh):
        return rows
    base = len(obj.data.vertices)  # rows.domain is POINT: subdivided() asks for POINT normals
    modifier = subdivision_modifier(obj)
    uv_map = uv_maps.get(obj.name_full)
    if uv_map is not None:
        notes.append(f"Object '{obj.name}' is baked through its modifier '{modifier.name}' into its image: "
                     f"at the texels of the subdivided surface ({len(mesh.vertices)} vertices), through the "
                     f"UV map '{uv_map}' as the modifier interpolates it.")
    else:
        notes.append(f"Object '{obj.name}' is baked through its modifier '{modifier.name}': at its {base} base "
                     f"vertices placed on the subdivided surface ({len(mesh.vertices)} vertices occlude); the "
                     f"modifier interpolates the bake.")
    return replace(rows, element_rows=rows.element_rows[:base])


def _joined(parts, empty_shape, dtype) -> np.ndarray:
    """``np.concatenate(parts)``; the one part itself when there is one (no copy)."""
    if len(parts) == 1:
        return parts[0]
    return np.concatenate(parts) if parts else np.zeros(empty_shape, dtype=dtype)


def _sorted_unique(parts) -> np.ndarray:
    """``np.unique`` of the concatenated int64 ``parts``, without the sort when already increasing."""
    if not parts:
        return np.zeros(0, dtype=np.int64)
    joined = np.concatenate(parts)
    if np.all(joined[1:] > joined[:-1]):
        return joined
    return np.unique(joined)


def extract(depsgraph, objects, uv_maps: dict | None = None, albedo_used: bool = True) -> SceneArrays:
    """Collect occluders and the rows of ``objects`` (MESH objects, validated) from ``depsgraph``;
    ``uv_maps`` names the UV map of each object baked to an image texture (for its notes).
    ``albedo_used`` False (a bake without bounces): materials are not read, and the albedo is
    ``DEFAULT_ALBEDO`` everywhere, so no albedo note tells of a value nothing uses."""
    uv_maps = uv_maps or {}
    wanted = {obj.name_full: obj for obj in objects}
    positions, normals, triangles, albedo = [], [], [], []
    occluders, notes, digests = [], [], []
    found: dict[str, tuple] = {}
    extra: dict[str, int] = {}
    rows_cache: dict[int, tuple] = {}
    albedo_cache: dict[str, np.ndarray] = {}
    count = 0

    def add_rows(rows: MeshRows, matrix, name: str, table: np.ndarray, occludes: bool):
        nonlocal count
        p, n, t = to_world(rows, matrix)
        if _bad_coordinates(p, n):
            raise PRTBakeError(_non_finite_message(name))
        start = count
        positions.append(p)
        normals.append(n)
        if occludes and len(t):
            triangles.append(t + start if start else t)
            if len(table) == 1:  # one slot (or none): a broadcast, not a gather
                albedo.append(np.empty((len(t), 3)))
                albedo[-1][:] = table[0]
            else:
                albedo.append(table[np.clip(rows.material_index, 0, len(table) - 1)])
        count += len(p)
        return start

    def slot_table(ob) -> np.ndarray:
        if not albedo_used:
            return np.full((1, 3), DEFAULT_ALBEDO)
        table = []
        for slot in ob.material_slots:
            material = slot.material
            key = material.name_full if material is not None else ""
            if key not in albedo_cache:
                albedo_cache[key] = material_albedo(material, notes)
            table.append(albedo_cache[key])
        return np.array(table) if table else np.full((1, 3), DEFAULT_ALBEDO)

    for instance in depsgraph.object_instances:
        if not _occluding(instance):
            continue
        ob = instance.object
        original = ob.original
        matrix = np.array(instance.matrix_world, dtype=np.float64)
        own = (not instance.is_instance and ob.type == "MESH" and original is not None
               and original.name_full in wanted)
        name = original.name if original is not None else ob.name
        if (instance.is_instance and original is not None and original.name_full in wanted
                and not same_placement(matrix, original.matrix_world)):
            extra[original.name_full] = extra.get(original.name_full, 0) + 1
        with _evaluated_mesh(ob) as mesh:
            if _skipped(mesh, matrix):
                continue
            key = mesh.as_pointer() if ob.type == "MESH" else None
            if key is not None and key in rows_cache:
                rows, digest = rows_cache[key]
            else:
                rows, digest = rows_and_hash(mesh)
                if key is not None:
                    rows_cache[key] = (rows, digest)
            start = add_rows(rows, matrix, name, slot_table(ob), True)
            if own:
                stored = _stored_rows(rows, original, mesh, notes, uv_maps)
        occluders.append(name)
        digests.append((_instance_key(instance), matrix_hash(matrix), digest))
        if own:
            found[original.name_full] = (start, stored, matrix, digest, True)

    for key, obj in wanted.items():
        if key in found:
            continue
        with _evaluated_mesh(obj.evaluated_get(depsgraph)) as mesh:
            rows, digest = rows_and_hash(mesh)
            matrix = np.array(obj.matrix_world, dtype=np.float64)
            start = add_rows(rows, matrix, obj.name, np.full((1, 3), DEFAULT_ALBEDO), False)
            found[key] = (start, _stored_rows(rows, obj, mesh, notes, uv_maps), matrix, digest, False)
        notes.append(f"Object '{obj.name}' is hidden or casts no shadow: it is baked as a receiver only.")

    pieces, receivers = [], []
    all_normals = _joined(normals, (0, 3), np.float64)
    for obj in objects:
        start, rows, matrix, digest, occludes = found[obj.name_full]
        # POINT: one row per element (all of them, or a subdivision's base vertices, first);
        # CORNER: every row is some corner's.
        count = len(rows.element_rows) if rows.domain == "POINT" else len(rows.positions)
        local = np.arange(count, dtype=np.int64) + start
        normal = has_normal(all_normals[start : start + len(local)])
        element_rows = rows.element_rows + start
        every = bool(normal.all())  # the usual case: no masking needed
        if not every:
            element_rows = np.where(normal[rows.element_rows], element_rows, -1)
        receivers.append(local if every else local[normal])
        n_extra = extra.get(obj.name_full, 0)
        if n_extra:
            notes.append(instanced_message(obj.name, n_extra))
        pieces.append(ObjectSlice(obj.name, obj, rows.domain, element_rows, receivers[-1],
                                  0 if every else int((~normal).sum()), matrix_hash(matrix), digest, n_extra,
                                  occludes, len(obj.data.vertices)))
    digests.sort()
    return SceneArrays(
        positions=_joined(positions, (0, 3), np.float64),
        normals=all_normals,
        triangles=_joined(triangles, (0, 3), np.int64),
        albedo=_joined(albedo, (0, 3), np.float64),
        receivers=_sorted_unique(receivers),
        objects=pieces,
        occluders=occluders,
        occluder_hash=_digest("\n".join("|".join(e) for e in digests).encode()),
        notes=notes,
    )
