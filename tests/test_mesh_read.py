"""The fast mesh reads of ``scene_data`` equal the straightforward ones bit for bit.

``scene_data`` reads positions, corners and material indices as attribute data, computes the
loop triangles of triangles and clearly convex quads itself, and tells whether a mesh's corner
normals split by comparing each corner with its vertex's first corner. The references below are
the plain RNA reads and the ``np.unique`` over (vertex, quantised normal) pairs that
``mesh_rows`` used before; every array must be equal to the bit, on meshes whose normals do not
split (flat grid, smooth sphere, custom normals that agree) and on meshes whose normals do
(sharp cube, flat sphere, cylinder with flat caps), with n-gons, several materials, loose
vertices, concave, warped and degenerate quads, and coordinates far from the origin. On the
write side, ``layout.pack`` of a float32 transfer (what a bake hands over, no longer widened to
float64 first) equals the old float64 path's bits.
"""

import bpy
import numpy as np
import pytest

from prt_addon.blender import scene_data as sd


def _rna(collection, name, width, dtype):
    out = np.empty(len(collection) * width, dtype=dtype)
    collection.foreach_get(name, out)
    return out.reshape(-1, width) if width > 1 else out


def reference_rows(mesh) -> sd.MeshRows:
    """``mesh_rows`` as it was: RNA reads of every element and ``np.unique`` over corners."""
    co = _rna(mesh.vertices, "co", 3, np.float32).astype(np.float64)
    verts = _rna(mesh.loops, "vertex_index", 1, np.int32).astype(np.int64)
    tri_loops = _rna(mesh.loop_triangles, "loops", 3, np.int32).astype(np.int64)
    material = _rna(mesh.loop_triangles, "material_index", 1, np.int32).astype(np.int64)
    if mesh.normals_domain == "POINT":
        normals = _rna(mesh.vertex_normals, "vector", 3, np.float32).astype(np.float64)
        used = np.zeros(len(co), dtype=bool)
        used[verts] = True
        normals[~used] = 0.0
        return sd.MeshRows(co, normals, verts[tri_loops].reshape(-1, 3), material,
                           np.arange(len(co), dtype=np.int64), "POINT")
    corner_normals = _rna(mesh.corner_normals, "vector", 3, np.float32)
    keys = np.empty((len(verts), 4), dtype=np.int32)
    keys[:, 0] = verts
    keys[:, 1:] = np.rint(corner_normals * sd.NORMAL_QUANTUM_INV)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    first_verts = verts[first]
    if len(first) == len(np.unique(first_verts)):
        normals = np.zeros_like(co)
        normals[first_verts] = corner_normals[first]
        return sd.MeshRows(co, normals, verts[tri_loops].reshape(-1, 3), material,
                           np.arange(len(co), dtype=np.int64), "POINT")
    inverse = inverse.reshape(-1).astype(np.int64)
    return sd.MeshRows(co[first_verts], corner_normals[first].astype(np.float64),
                       inverse[tri_loops].reshape(-1, 3), material, inverse, "CORNER")


def _same_bits(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def assert_rows_equal(mesh, expect_domain=None):
    ref = reference_rows(mesh)
    got = sd.mesh_rows(mesh)
    for name in ("positions", "normals", "triangles", "material_index", "element_rows"):
        assert _same_bits(getattr(got, name), getattr(ref, name)), f"{mesh.name}: {name} differs"
    assert got.domain == ref.domain
    if expect_domain is not None:
        assert got.domain == expect_domain
    tri = _rna(mesh.loop_triangles, "loops", 3, np.int32)
    assert _same_bits(sd.triangle_corners(mesh), tri)
    co = _rna(mesh.vertices, "co", 3, np.float32)
    verts = _rna(mesh.loops, "vertex_index", 1, np.int32)
    assert _same_bits(sd.mesh_positions(mesh), co) and _same_bits(sd.corner_verts(mesh), verts)
    assert sd.mesh_hash(mesh) == sd._digest(co, verts, mesh.normals_domain.encode())
    assert sd.rows_and_hash(mesh)[1] == sd.mesh_hash(mesh)
    return got


def _object():
    return bpy.context.object


def _mesh_from(name, points, faces):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, p)) for p in points], [], faces)
    mesh.update()
    return mesh


# --------------------------------------------------------------------------- normals do not split


def test_flat_grid_face_normals_do_not_split(empty_scene):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=40, y_subdivisions=30, size=3.0)
    mesh = _object().data
    assert mesh.normals_domain == "FACE"
    assert_rows_equal(mesh, "POINT")


def test_smooth_sphere_point_domain(empty_scene):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12)
    bpy.ops.object.shade_smooth()
    mesh = _object().data
    assert mesh.normals_domain == "POINT"
    assert_rows_equal(mesh, "POINT")


def test_corner_domain_whose_normals_do_not_split(empty_scene):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=6, y_subdivisions=6)
    mesh = _object().data
    mesh.shade_smooth()
    boundary = next(e for e in mesh.edges if sum(e.key in p.edge_keys for p in mesh.polygons) == 1)
    boundary.use_edge_sharp = True  # a sharp edge with one face: corner normals, none split
    mesh.update()
    assert mesh.normals_domain == "CORNER"
    assert_rows_equal(mesh, "POINT")


def test_custom_normals(empty_scene):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=6, y_subdivisions=6)
    mesh = _object().data
    mesh.normals_split_custom_set_from_vertices([(0.0, 0.6, 0.8)] * len(mesh.vertices))
    mesh.update()
    assert mesh.normals_domain == "CORNER"
    assert_rows_equal(mesh)


def test_flat_plane_far_from_the_origin_with_loose_vertices(empty_scene):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=9, y_subdivisions=9, location=(1e5, -3e4, 7.0))
    bpy.ops.object.transform_apply(location=True)
    mesh = _object().data
    mesh.vertices.add(3)
    mesh.vertices[-1].co = (1.0, 2.0, 3.0)
    mesh.update()
    got = assert_rows_equal(mesh, "POINT")
    assert not np.any(got.normals[-3:])


def _coplanar(mesh):
    return sd._coplanar_normals(sd.face_normals(mesh), sd.triangle_faces(mesh), sd.corner_verts(mesh),
                                len(mesh.vertices))


def test_tilted_flat_grid_with_ngons_triangles_and_loose_vertices(empty_scene):
    # One plane, tilted: its face normals share one key but differ in their last bits, so each
    # vertex must take its own first corner's face normal; the n-gons and triangles take the
    # corner → face map of mixed faces, the loose vertex gets no normal.
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=12, y_subdivisions=9, size=3.0, rotation=(0.3, -0.7, 0.2))
    bpy.ops.object.transform_apply(rotation=True)
    grid = _object().data
    n = len(grid.vertices)
    quads = [tuple(p.vertices) for p in grid.polygons]
    points = [tuple(v.co) for v in grid.vertices]
    normal = np.array(grid.polygons[0].normal)
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    ring = [tuple(np.array(points[0]) + 4.0 * u + np.cos(a) * u + np.sin(a) * w) for a in np.arange(7) * 0.9]
    points += ring + [tuple(np.array(points[0]) + 6.0 * w + x) for x in (0 * u, u, w)] + [(5.0, 5.0, 5.0)]
    faces = quads + [tuple(range(n, n + 7)), (n + 7, n + 8, n + 9)]
    mesh = _mesh_from("tilted", points, faces)
    normals = _rna(mesh.polygon_normals, "vector", 3, np.float32)
    assert mesh.normals_domain == "FACE" and len(np.unique(normals, axis=0)) > 1  # the case to test
    assert _coplanar(mesh) is not None  # read without the corner normals
    got = assert_rows_equal(mesh, "POINT")
    assert not np.any(got.normals[-1]) and np.all(np.any(got.normals[:-1] != 0.0, axis=1))


def test_flat_pieces_facing_different_ways_compare_per_corner(empty_scene):
    # Two separate planes at right angles: no vertex's normals split, but the faces' keys differ.
    a = [(x, y, 0.0) for y in range(3) for x in range(3)]
    b = [(5.0, y, z) for z in range(3) for y in range(3)]
    quads = [(r * 3 + c, r * 3 + c + 1, r * 3 + c + 4, r * 3 + c + 3) for r in range(2) for c in range(2)]
    mesh = _mesh_from("two_planes", a + b, quads + [tuple(i + 9 for i in q) for q in quads])
    assert mesh.normals_domain == "FACE" and _coplanar(mesh) is None
    assert_rows_equal(mesh, "POINT")


def test_flat_grid_larger_than_one_quad_block(empty_scene):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=131, y_subdivisions=130)  # 16 900 quads
    mesh = _object().data
    assert len(mesh.polygons) > sd.QUAD_BLOCK and _coplanar(mesh) is not None
    assert_rows_equal(mesh, "POINT")


def test_norms_normal_mask_and_world_transform_equal_the_plain_expressions():
    rng = np.random.default_rng(7)
    count = 70001  # more than two blocks of ``blas.matmul``
    vectors = rng.normal(size=(count, 3)) * 10.0 ** rng.uniform(-3, 3, size=(count, 1))
    vectors[::97] = 0.0
    vectors[5::101, 1:] = 0.0
    assert _same_bits(sd.row_norms(vectors), np.linalg.norm(vectors, axis=1))
    assert _same_bits(sd.has_normal(vectors), np.any(vectors != 0.0, axis=1))
    matrix = np.eye(4)
    matrix[:3, :3] = rng.normal(size=(3, 3))
    matrix[:3, 3] = rng.normal(size=3) * 100.0
    tris = rng.integers(0, count, size=(50, 3))
    rows = sd.MeshRows(vectors, vectors, tris, np.zeros(50, np.int64), np.arange(count), "POINT")
    p, n, t = sd.to_world(rows, matrix)
    linear = matrix[:3, :3]
    assert _same_bits(p, vectors @ linear.T + matrix[:3, 3])
    plain = vectors @ np.linalg.inv(linear)
    length = np.linalg.norm(plain, axis=1)
    ok = length > 1e-12
    plain[ok] /= length[ok, None]
    plain[~ok] = 0.0
    assert _same_bits(n, plain)
    assert np.array_equal(t, tris if np.linalg.det(linear) >= 0 else tris[:, [0, 2, 1]])


# --------------------------------------------------------------------------- normals split


def test_sharp_cube_splits(empty_scene):
    bpy.ops.mesh.primitive_cube_add()
    assert_rows_equal(_object().data, "CORNER")


def test_flat_sphere_with_triangle_fans_splits(empty_scene):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8)
    mesh = _object().data
    assert mesh.normals_domain == "FACE"
    assert_rows_equal(mesh, "CORNER")


def test_cylinder_smooth_side_flat_ngon_caps_and_two_materials(empty_scene):
    bpy.ops.mesh.primitive_cylinder_add(vertices=12)
    ob = _object()
    mesh = ob.data
    for polygon in mesh.polygons:
        polygon.use_smooth = polygon.loop_total == 4
        polygon.material_index = 1 if polygon.loop_total > 4 else 0
    mesh.update()
    assert mesh.normals_domain == "CORNER"
    got = assert_rows_equal(mesh, "CORNER")
    assert set(got.material_index.tolist()) == {0, 1}


def test_smooth_sphere_with_one_sharp_quad_splits_its_four_vertices(empty_scene):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6)
    mesh = _object().data
    mesh.shade_smooth()
    quad = next(p for p in mesh.polygons if p.loop_total == 4)
    for edge in mesh.edges:
        edge.use_edge_sharp = edge.key in quad.edge_keys
    mesh.update()
    got = assert_rows_equal(mesh, "CORNER")
    assert len(got.positions) == len(mesh.vertices) + 4


def test_monkey_sharp_by_angle(empty_scene):
    bpy.ops.mesh.primitive_monkey_add()
    mesh = _object().data
    mesh.set_sharp_from_angle(angle=0.5)
    mesh.update()
    assert_rows_equal(mesh)


# --------------------------------------------------------------------------- quads Blender may flip


@pytest.mark.parametrize("case", ["random", "tiny_far", "degenerate", "concave"])
def test_loop_triangles_of_awkward_quads(empty_scene, case):
    rng = np.random.default_rng(3)
    count = 3000
    points = rng.normal(size=(4 * count, 3))
    if case == "tiny_far":  # float32 spacing near 1e5 is ~0.008: sizes of a few ulps
        points = points * 1e-2 + 1e5
    if case == "degenerate":  # repeated and collinear corners
        points[1::8] = points[0::8]
        points[2::12] = 0.5 * (points[0::12] + points[3::12])
    if case == "concave":  # planar darts: the 0–2 diagonal outside or inside the quad
        points[:, 2] = 0.0
        points[2::4] = 0.1 * points[0::4] + 0.05 * rng.normal(size=(count, 3)) * [1, 1, 0]
    faces = [tuple(range(4 * k, 4 * k + 4)) for k in range(count)]
    mesh = _mesh_from(case, points, faces)
    assert_rows_equal(mesh)
    # Face normals computed before the triangulation (Blender then runs its other flip test).
    other = _mesh_from(case + "_normals_first", points, faces)
    _rna(other.polygon_normals, "vector", 3, np.float32)
    other.update()
    assert_rows_equal(other)


def test_triangles_and_pentagons_as_many_triangles_as_quads_would_make(empty_scene):
    # A pentagon and a triangle: 4 triangles for 2 faces and 8 corners, like two quads; read as
    # quads, corners 0–3 and 4–7 would both be convex, and wrong.
    points = [(0, 0, 0), (2, 0, 0), (3, 1, 0), (1, 2, 0), (-1, 1, 0), (-2, 1, 0), (-2, 2, 0), (-1, 2, 0)]
    mesh = _mesh_from("pentagon_tri", points, [(0, 1, 2, 3, 4), (5, 6, 7)])
    assert_rows_equal(mesh)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=4, y_subdivisions=4)  # and quads beside them
    grid = _object().data
    bm_points = [tuple(v.co) for v in grid.vertices] + [(p[0] + 9, p[1], p[2]) for p in points]
    n = len(grid.vertices)
    faces = [tuple(p.vertices) for p in grid.polygons] + [(n, n + 1, n + 2), tuple(range(n + 3, n + 8))]
    assert_rows_equal(_mesh_from("mixed", bm_points, faces))


def test_a_few_awkward_quads_among_many_are_read_one_by_one(empty_scene, monkeypatch):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=30, y_subdivisions=30)
    mesh = _object().data
    mesh.vertices[40].co.z = 5.0  # warps the four quads around it
    mesh.vertices[41].co = mesh.vertices[42].co  # and makes two of them degenerate
    mesh.update()
    reads = []
    real = sd._get

    def spy(collection, name, width, dtype):
        reads.append(name)
        return real(collection, name, width, dtype)

    monkeypatch.setattr(sd, "_get", spy)
    assert _same_bits(sd.triangle_corners(mesh), _rna(mesh.loop_triangles, "loops", 3, np.int32))
    assert "loops" not in reads  # not the whole triangle list
    monkeypatch.undo()
    assert_rows_equal(mesh)


# --------------------------------------------------------------------------- the write side


def _reference_pack(transfer, order):
    """``layout.pack`` as it was: via float64, zero-padded, a transposed view."""
    t = np.asarray(transfer, dtype=np.float64)
    if t.ndim == 2:
        t = t[:, None, :]
    count, channels, n2 = t.shape
    per_channel = -(-n2 // 4)
    padded = np.zeros((count, channels, per_channel * 4), dtype=np.float32)
    padded[:, :, :n2] = t
    return padded.reshape(count, channels * per_channel, 4).transpose(1, 0, 2)


@pytest.mark.parametrize("order, channels", [(1, 1), (2, 1), (3, 1), (4, 3), (5, 3)])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_pack_and_write_of_float32_equal_the_float64_path(empty_scene, order, channels, dtype):
    from prt_addon.blender import layout

    rng = np.random.default_rng(order)
    bpy.ops.mesh.primitive_cube_add()
    mesh = _object().data
    shape = (8, order * order) if channels == 1 else (8, 3, order * order)
    t = (rng.normal(size=shape) * 10.0 ** rng.integers(-30, 6, size=shape)).astype(dtype)
    packed = layout.pack(t, order)
    assert packed.flags.c_contiguous and _same_bits(packed, np.ascontiguousarray(_reference_pack(t, order)))
    names = layout.write_transfer(mesh, t, {"order": order, "domain": "POINT"})
    stored = [np.empty(32, np.float32) for _ in names]
    for name, values in zip(names, stored):
        mesh.attributes[name].data.foreach_get("color", values)
    assert _same_bits(np.stack(stored), _reference_pack(t.astype(np.float64), order).reshape(len(names), -1))
