"""Scene → arrays: storage domain and dedup, world-space transforms, occluder set, albedo,
modifiers and bad inputs."""

import os

import bpy
import numpy as np
import pytest

from prt_addon.blender import materials
from prt_addon.blender import scene_data as sd
from prt_addon.blender.scene_data import PRTBakeError


def _depsgraph():
    return bpy.context.evaluated_depsgraph_get()


def _link(name, mesh, location=(0, 0, 0)):
    ob = bpy.data.objects.new(name, mesh)
    ob.location = location
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _smooth_sphere(name="Sphere", location=(0, 0, 0), jitter=0.0):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=6, radius=0.5, location=location)
    ob = bpy.context.object
    ob.name = ob.data.name = name
    if jitter:
        rng = np.random.default_rng(5)
        co = sd.mesh_positions(ob.data).astype(np.float64)
        co += rng.uniform(-jitter, jitter, co.shape)
        ob.data.vertices.foreach_set("co", co.astype(np.float32).ravel())
    for polygon in ob.data.polygons:
        polygon.use_smooth = True
    ob.data.update()
    return ob


def _flat_cube(name="Cube", location=(0, 0, 0)):
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=location)
    ob = bpy.context.object
    ob.name = ob.data.name = name
    return ob


def _extract(objects):
    return sd.extract(_depsgraph(), objects)


# --------------------------------------------------------------------------- domain and dedup


def test_smooth_sphere_uses_point_domain_one_row_per_vertex(empty_scene):
    ob = _smooth_sphere()
    assert ob.data.normals_domain == "POINT"
    arrays = _extract([ob])
    piece = arrays.objects[0]
    assert piece.domain == "POINT"
    assert len(piece.element_rows) == len(ob.data.vertices) == len(piece.rows)
    assert np.array_equal(arrays.receivers, piece.rows)


def test_sharp_cube_uses_corner_domain_deduplicated(empty_scene):
    ob = _flat_cube()
    assert ob.data.normals_domain == "FACE"
    piece = _extract([ob]).objects[0]
    assert piece.domain == "CORNER"
    assert len(piece.element_rows) == 24  # one value per face corner is stored
    assert len(piece.rows) == 24          # 8 vertices × 3 face normals: every corner distinct


def test_flat_plane_whose_normals_do_not_split_is_stored_per_vertex(empty_scene):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=3, y_subdivisions=2)
    ob = bpy.context.object
    assert ob.data.normals_domain == "FACE"
    piece = _extract([ob]).objects[0]
    assert piece.domain == "POINT"
    assert len(piece.element_rows) == len(piece.rows) == len(ob.data.vertices)


def test_cylinder_with_smooth_side_and_flat_caps_dedups_corners(empty_scene):
    n = 8
    bpy.ops.mesh.primitive_cylinder_add(vertices=n)
    ob = bpy.context.object
    mesh = ob.data
    for polygon in mesh.polygons:
        polygon.use_smooth = polygon.loop_total == 4  # the side quads smooth, the n-gon caps flat
    mesh.update()
    assert mesh.normals_domain == "CORNER"
    piece = _extract([ob]).objects[0]
    assert piece.domain == "CORNER"
    assert len(piece.element_rows) == len(mesh.loops) == 6 * n
    # Each of the 2n rim vertices has one smooth side normal and one cap normal: 4n rays per
    # sample instead of 6n.
    assert len(piece.rows) == 4 * n


def test_dedup_rows_carry_the_corner_normals(empty_scene):
    ob = _flat_cube()
    arrays = _extract([ob])
    piece = arrays.objects[0]
    corner_normals = np.empty(3 * len(ob.data.loops), np.float32)
    ob.data.corner_normals.foreach_get("vector", corner_normals)
    corner_normals = corner_normals.reshape(-1, 3)
    verts = sd.corner_verts(ob.data)
    co = sd.mesh_positions(ob.data)
    assert np.allclose(arrays.normals[piece.element_rows], corner_normals, atol=1e-7)
    assert np.allclose(arrays.positions[piece.element_rows], co[verts], atol=1e-7)


def test_loose_vertices_get_no_row_and_are_counted(empty_scene):
    mesh = bpy.data.meshes.new("withloose")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0), (5, 5, 5), (6, 5, 5)], [(3, 4)], [(0, 1, 2)])
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    mesh.update()
    ob = _link("Loose", mesh)
    piece = _extract([ob]).objects[0]
    assert piece.domain == "POINT"
    assert list(piece.element_rows[3:]) == [-1, -1] and np.all(piece.element_rows[:3] >= 0)
    assert piece.no_normal == 2 and len(piece.rows) == 3
    values = sd.object_transfer(piece, np.ones((3, 4)))
    assert np.array_equal(values[3:], np.zeros((2, 4))) and np.array_equal(values[:3], np.ones((3, 4)))


# --------------------------------------------------------------------------- transforms


def _world_reference(ob):
    """A copy of ``ob``'s mesh with its world matrix applied to the data (normals recomputed)."""
    mesh = ob.data.copy()
    mesh.transform(ob.matrix_world)
    if ob.matrix_world.determinant() < 0:
        mesh.flip_normals()
    mesh.update()
    return mesh


def _triangle_normals(positions, triangles):
    p = positions[triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


@pytest.mark.parametrize("scale", [(-1.0, 1.0, 1.0), (2.0, 0.5, 3.0), (-1.5, 2.0, -0.5)])
def test_mirrored_and_nonuniform_scale_give_world_normals_of_the_applied_mesh(empty_scene, scale):
    ob = _flat_cube()
    ob.rotation_euler = (0.3, -0.7, 1.1)
    ob.scale = scale
    bpy.context.view_layer.update()
    arrays = _extract([ob])
    piece = arrays.objects[0]
    reference = _world_reference(ob)
    ref_normals = np.empty(3 * len(reference.loops), np.float32)
    reference.corner_normals.foreach_get("vector", ref_normals)
    ref_normals = ref_normals.reshape(-1, 3)
    # Flat faces: the inverse-transpose normal equals the face normal of the transformed mesh
    # exactly up to float32 storage of the reference (1e-6).
    got = arrays.normals[piece.element_rows]
    if ob.matrix_world.determinant() < 0:
        corner_order = np.empty(len(reference.loops), np.int32)
        reference.loops.foreach_get("vertex_index", corner_order)
        # flip_normals reverses each face's corners; compare (vertex, normal) pairs instead.
        def pairs(verts, normals):
            table = np.column_stack([verts, np.round(np.asarray(normals, np.float64), 4)])
            return table[np.lexsort(table.T[::-1])]

        ref = pairs(corner_order, ref_normals)
        mine = pairs(sd.corner_verts(ob.data), got)
        assert np.array_equal(ref[:, 0], mine[:, 0]) and np.allclose(ref[:, 1:], mine[:, 1:], atol=2e-4)
    else:
        assert np.allclose(got, ref_normals, atol=1e-6)
    # Winding agrees with the outward normals (the core may rely on it).
    tri_n = _triangle_normals(arrays.positions, arrays.triangles)
    row_n = arrays.normals[arrays.triangles[:, 0]]
    assert np.all(np.einsum("ij,ij->i", tri_n, row_n) > 0.999)
    bpy.data.meshes.remove(reference)


def test_parenting_uses_the_full_world_matrix(empty_scene):
    parent = bpy.data.objects.new("Parent", None)
    bpy.context.scene.collection.objects.link(parent)
    parent.location = (1.0, 2.0, 3.0)
    parent.rotation_euler = (0.0, 0.0, 0.5)
    parent.scale = (2.0, 2.0, 2.0)
    child = _smooth_sphere("Child")
    child.parent = parent
    child.location = (0.5, 0.0, 0.0)
    bpy.context.view_layer.update()
    arrays = _extract([child])
    piece = arrays.objects[0]
    m = np.array(child.matrix_world)
    co = sd.mesh_positions(child.data).astype(np.float64)
    expected = co @ m[:3, :3].T + m[:3, 3]
    assert np.allclose(arrays.positions[piece.element_rows], expected, atol=1e-6)
    normals = np.empty(3 * len(child.data.vertices), np.float32)
    child.data.vertex_normals.foreach_get("vector", normals)
    # Uniform scale and rotation: normals rotate only (1e-6 = float32 storage of the input).
    rot = m[:3, :3] / 2.0
    assert np.allclose(arrays.normals[piece.element_rows], normals.reshape(-1, 3) @ rot.T, atol=1e-6)


def test_instanced_collection_occludes_at_each_instance(empty_scene):
    collection = bpy.data.collections.new("Props")
    bpy.context.scene.collection.children.link(collection)
    cube = bpy.data.objects.new("Prop", bpy.data.meshes.new("Prop"))
    cube.data.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    collection.objects.link(cube)
    bpy.context.view_layer.layer_collection.children["Props"].exclude = True
    for k, (x, sx) in enumerate([(10.0, 1.0), (20.0, -1.0)]):
        empty = bpy.data.objects.new(f"Inst{k}", None)
        empty.instance_type = "COLLECTION"
        empty.instance_collection = collection
        empty.location = (x, 0.0, 0.0)
        empty.scale = (sx, 1.0, 1.0)
        bpy.context.scene.collection.objects.link(empty)
    floor = _flat_cube("Floor")
    arrays = _extract([floor])
    assert sorted(arrays.occluders) == ["Floor", "Prop", "Prop"]
    assert len(arrays.triangles) == 12 + 2
    props = arrays.triangles[arrays.positions[arrays.triangles[:, 0], 0] > 5.0]
    xs = sorted(arrays.positions[props].reshape(-1, 3)[:, 0].round(6).tolist())
    assert xs == [10.0, 10.0, 11.0, 19.0, 20.0, 20.0]
    tri_n = _triangle_normals(arrays.positions, props)
    assert np.allclose(tri_n, [[0, 0, 1], [0, 0, 1]], atol=1e-6)  # winding fixed on the mirrored one


def test_lights_cameras_empties_never_occlude(empty_scene):
    floor = _flat_cube("Floor")
    before = _extract([floor])
    hash_before = sd.occluder_hash(_depsgraph())
    bpy.ops.object.light_add(type="POINT", location=(0, 0, 1))
    bpy.ops.object.light_add(type="AREA", location=(0, 0, 2))
    bpy.ops.object.camera_add(location=(0, 0, 3))
    bpy.ops.object.empty_add(type="CUBE", location=(0, 0, 4))
    after = _extract([floor])
    assert after.occluders == ["Floor"]
    assert np.array_equal(before.positions, after.positions)
    assert np.array_equal(before.triangles, after.triangles)
    assert sd.occluder_hash(_depsgraph()) == hash_before


def test_text_and_curves_occlude_as_meshes(empty_scene):
    floor = _flat_cube("Floor")
    bpy.ops.object.text_add(location=(0, 0, 2))
    arrays = _extract([floor])
    assert "Text" in arrays.occluders
    assert len(arrays.triangles) > 12


def test_hidden_and_shadowless_objects_do_not_occlude(empty_scene):
    floor = _flat_cube("Floor")
    hidden = _flat_cube("Hidden", location=(0, 0, 2))
    hidden.hide_set(True)
    shadowless = _flat_cube("Shadowless", location=(0, 0, 4))
    shadowless.visible_shadow = False
    arrays = _extract([floor])
    assert arrays.occluders == ["Floor"]


def test_occluder_hash_tracks_moves_of_occluders(empty_scene):
    floor = _flat_cube("Floor")
    other = _flat_cube("Other", location=(0, 0, 2))
    h0 = sd.occluder_hash(_depsgraph())
    assert _extract([floor]).occluder_hash == h0
    other.location.z = 2.5
    bpy.context.view_layer.update()
    assert sd.occluder_hash(_depsgraph()) != h0


# --------------------------------------------------------------------------- modifiers


def test_deforming_modifier_is_baked_where_it_renders(empty_scene):
    ob = _smooth_sphere()
    modifier = ob.modifiers.new("Deform", "SIMPLE_DEFORM")
    modifier.deform_method = "TAPER"
    modifier.factor = 0.8
    depsgraph = _depsgraph()
    sd.validate_receiver(ob, depsgraph)
    arrays = sd.extract(depsgraph, [ob])
    evaluated = sd.mesh_positions(ob.evaluated_get(depsgraph).data)
    original = sd.mesh_positions(ob.data)
    assert not np.allclose(evaluated, original, atol=1e-3)
    assert np.allclose(arrays.positions[arrays.objects[0].element_rows], evaluated, atol=1e-6)


def test_topology_changing_modifier_on_a_baked_object_is_refused(empty_scene):
    ob = _flat_cube()
    ob.modifiers.new("Mirror", "MIRROR").use_axis = (True, False, False)
    with pytest.raises(PRTBakeError, match=r"Object 'Cube': the modifier 'Mirror' changes its "
                                           r"topology \(8 → 16 vertices\)"):
        sd.validate_receiver(ob, _depsgraph())


def test_a_subdivision_of_a_flat_shaded_mesh_is_refused_with_the_smooth_shading_fix(empty_scene):
    ob = _flat_cube()  # its normals split at every edge: no one normal per base vertex
    ob.modifiers.new("Subdivision", "SUBSURF")
    with pytest.raises(PRTBakeError, match=r"Object 'Cube': the modifier 'Subdivision' subdivides a mesh that is "
                                           r"not smooth-shaded .*shade it smooth \(Object > Shade Smooth\)"):
        sd.validate_receiver(ob, _depsgraph())


def test_topology_changing_modifier_on_an_occluder_occludes_evaluated(empty_scene):
    floor = _flat_cube("Floor")
    wall = _flat_cube("Wall", location=(0, 0, 3))
    array = wall.modifiers.new("Array", "ARRAY")
    array.count = 3
    arrays = _extract([floor])
    assert len(arrays.triangles) == 12 + 3 * 12


# --------------------------------------------------------------------------- albedo


def _material(name, color=None, image=None):
    material = bpy.data.materials.new(name)
    tree = material.node_tree
    if tree is None:
        material.use_nodes = True
        tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    if color is not None:
        bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    if image is not None:
        tex = tree.nodes.new("ShaderNodeTexImage")
        tex.image = image
        tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    return material


def test_albedo_from_materials(empty_scene):
    notes = []
    assert np.allclose(materials.material_albedo(None, notes), 0.8)
    assert np.allclose(materials.material_albedo(_material("Red", (0.9, 0.1, 0.2)), notes), (0.9, 0.1, 0.2), atol=1e-6)
    assert notes == []
    hot = materials.material_albedo(_material("Hot", (1.5, -0.2, 0.5)), notes)
    assert np.allclose(hot, (1.0, 0.0, 0.5), atol=1e-6)
    assert len(notes) == 1 and "Material 'Hot'" in notes[0] and "clamped" in notes[0]


def test_albedo_from_an_image_texture_is_its_mean(empty_scene):
    pixels = np.array([[0.0, 0.2, 1.0, 1.0], [1.0, 0.4, 0.0, 1.0]], dtype=np.float32)
    linear = bpy.data.images.new("lin", 2, 1, float_buffer=True)
    linear.pixels.foreach_set(pixels.ravel())
    notes = []
    got = materials.material_albedo(_material("Tex", image=linear), notes)
    assert np.allclose(got, pixels[:, :3].mean(axis=0), atol=1e-6)
    assert "mean of image 'lin'" in notes[0]
    srgb = bpy.data.images.new("srgb", 2, 1)
    srgb.pixels.foreach_set(np.array([[0.5, 0.5, 0.5, 1.0], [1.0, 1.0, 1.0, 1.0]], np.float32).ravel())
    got = materials.material_albedo(_material("Tex2", image=srgb), notes)
    # sRGB 0.5 (stored as a byte: 128/255) is linear 0.2158; the mean with white is 0.6079.
    decoded = ((128 / 255 + 0.055) / 1.055) ** 2.4
    assert np.allclose(got, (decoded + 1.0) / 2.0, atol=1e-4)


def test_albedo_from_another_node_falls_back_with_a_note(empty_scene):
    material = _material("Ramp")
    tree = material.node_tree
    ramp = tree.nodes.new("ShaderNodeValToRGB")
    bsdf = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    tree.links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    material.diffuse_color = (0.3, 0.4, 0.5, 1.0)
    notes = []
    assert np.allclose(materials.material_albedo(material, notes), (0.3, 0.4, 0.5), atol=1e-6)
    assert "viewport display colour" in notes[0] and "'Ramp'" in notes[0]


def test_several_materials_give_per_triangle_albedo(empty_scene):
    ob = _flat_cube()
    ob.data.materials.append(_material("A", (0.1, 0.2, 0.3)))
    ob.data.materials.append(_material("B", (0.7, 0.6, 0.5)))
    for polygon in ob.data.polygons:
        polygon.material_index = polygon.index % 2
    ob.data.update()
    arrays = _extract([ob])
    tri_material = np.empty(len(ob.data.loop_triangles), np.int32)
    ob.data.loop_triangles.foreach_get("material_index", tri_material)
    expected = np.where(tri_material[:, None] == 0, [0.1, 0.2, 0.3], [0.7, 0.6, 0.5])
    assert np.allclose(arrays.albedo, expected, atol=1e-6)


def test_no_material_is_grey(empty_scene):
    ob = _flat_cube()
    assert np.allclose(_extract([ob]).albedo, 0.8)


# --------------------------------------------------------------------------- bad inputs


def test_shared_mesh_is_refused_with_a_single_user_hint(empty_scene):
    ob = _flat_cube()
    twin = _link("Twin", ob.data, location=(3, 0, 0))
    assert sd.shared_mesh_users(ob) == ["Twin"]
    with pytest.raises(PRTBakeError, match=r"Object 'Cube' shares its mesh 'Cube' with 'Twin'.*Make Single User"):
        sd.validate_receiver(ob, _depsgraph())
    assert twin.data == ob.data


def test_empty_mesh_and_faceless_mesh_are_refused(empty_scene):
    empty = _link("Nothing", bpy.data.meshes.new("Nothing"))
    with pytest.raises(PRTBakeError, match="Object 'Nothing' has an empty mesh"):
        sd.validate_receiver(empty, _depsgraph())
    edges = bpy.data.meshes.new("Edges")
    edges.from_pydata([(0, 0, 0), (1, 0, 0)], [(0, 1)], [])
    wire = _link("Wire", edges)
    with pytest.raises(PRTBakeError, match="Object 'Wire' has no faces"):
        sd.validate_receiver(wire, _depsgraph())


def test_non_finite_coordinates_are_refused_for_receivers_and_occluders(empty_scene):
    ob = _flat_cube()
    ob.data.vertices[3].co.x = float("nan")
    with pytest.raises(PRTBakeError, match=r"Object 'Cube' has non-finite or overflowing vertex coordinates"):
        sd.validate_receiver(ob, _depsgraph())
    floor = _flat_cube("Floor", location=(5, 0, 0))
    with pytest.raises(PRTBakeError, match=r"Object 'Cube' has non-finite or overflowing"):
        _extract([floor])


def test_edit_mode_is_refused(empty_scene):
    ob = _flat_cube()
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        with pytest.raises(PRTBakeError, match="Object 'Cube' is in Edit Mode"):
            sd.validate_receiver(ob, _depsgraph())
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")


def test_library_linked_mesh_is_refused(empty_scene, tmp_path):
    _flat_cube("LibCube")
    path = str(tmp_path / "lib.blend")
    bpy.data.libraries.write(path, {bpy.data.objects["LibCube"]})
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(path, link=True) as (_src, dst):
        dst.objects = ["LibCube"]
    linked = dst.objects[0]
    bpy.context.scene.collection.objects.link(linked)
    with pytest.raises(PRTBakeError, match=r"Object 'LibCube': its mesh 'LibCube' is linked from '.*lib\.blend'"):
        sd.validate_receiver(linked, _depsgraph())
    assert os.path.exists(path)
