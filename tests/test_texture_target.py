"""The Image Textures bake target (issue 13): texels baked, stored in one packed float image,
shaded by the preview through the UV map, and checked against Cycles' own image bakes.

Scenes: a 4-vertex plane (``primitive_plane_add``: its UV map spans 0–1) under a unit cube.
Cycles reads images back with ``bake.target = 'IMAGE_TEXTURES'``, margin 0, one sample per
pixel for EMIT (the preview's node values) and many for DIFFUSE (the real light).
"""

import bpy
import numpy as np
import pytest

from prt_addon.blender import bake as prt_bake
from prt_addon.blender import cpu_preview, layout, texture
from prt_addon.blender.scene_data import PRTBakeError
from tests.test_cycles_agreement import diffuse, rel_rms
from tests.test_preview import cycles, point, world

from scenes import cycles_image_bake as bake_image  # noqa: E402  (scripts/scenes.py)

PLANE_SIZE = 4.0


def plane_and_cube(scene, cube_height=0.5, cube=True):
    world(bpy, scene)
    bpy.ops.mesh.primitive_plane_add(size=PLANE_SIZE)
    plane = bpy.context.active_object
    plane.name = "Floor"
    diffuse(plane)
    if cube:
        bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, cube_height))
        diffuse(bpy.context.active_object)
    return plane


def settings(order=4, samples=64, size=64, **more):
    return dict({"order": order, "samples": samples, "transfer": "SHADOWED", "shells": 1, "target": "TEXTURE",
                 "texture_size": size, "uv_map": ""}, **more)


def texel_centres(size):
    """World positions of the plane's texel centres (its UV map is the 0–1 square on ±2 m)."""
    c = (np.arange(size) + 0.5) / size * PLANE_SIZE - PLANE_SIZE / 2
    x, y = np.meshgrid(c, c)
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(size * size)])


def direct_diffuse_image(scene, ob, size, samples):
    b = scene.render.bake
    b.use_pass_direct, b.use_pass_indirect, b.use_pass_color = True, False, True
    return bake_image(ob, "DIFFUSE", size, samples)


# --------------------------------------------------------------------------- storage


def test_texture_bake_stores_one_packed_image_and_reads_back_bit_exact(addon, tmp_path):
    scene = addon
    plane = plane_and_cube(scene)
    report = prt_bake.bake_objects(scene, [plane], settings=settings(order=5, size=64))
    obj = report.objects[0]
    assert obj.domain == "TEXTURE" and obj.elements == 64 * 64 and obj.rays == 64 * 64 * 64 - 64 * obj.skipped
    meta = layout.read_meta(plane.data)
    assert meta["layout_version"] == layout.TEXTURE_VERSION and meta["uv_map"] == "UVMap"
    assert meta["tiles"] == 7 and meta["texture_size"] == 64  # ceil(25 / 4)
    assert not [a for a in plane.data.attributes if layout.TRANSFER_NAME.match(a.name)]
    image = texture.image_of(plane.data)
    assert image.packed_file is not None and image.is_float and image.colorspace_settings.name == "Non-Color"
    assert not image.use_half_precision and image.alpha_mode == "CHANNEL_PACKED"
    assert tuple(image.size) == texture.image_shape(64, 7)
    values, _ = texture.read_transfer(plane.data)
    # Under the resting cube the floor is black; far from it, unshadowed (T_00 = √π/2/π·… > 0).
    centre = values[32 * 64 + 32, 0]
    corner = values[0, 0]
    assert abs(centre) < 0.02 and corner > 0.25
    path = str(tmp_path / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    again, meta2 = texture.read_transfer(bpy.data.objects["Floor"].data)
    np.testing.assert_array_equal(again, values)  # OpenEXR full float: bit-exact
    assert meta2["image"] == meta["image"]


def test_rebake_replaces_image_and_clear_removes_it(addon):
    scene = addon
    plane = plane_and_cube(scene)
    prt_bake.bake_objects(scene, [plane], settings=settings(order=3, size=64))
    first = texture.image_of(plane.data).name
    prt_bake.bake_objects(scene, [plane], settings=settings(order=4, size=128))
    assert [im.name for im in bpy.data.images] == [texture.image_of(plane.data).name]
    assert first not in bpy.data.images or texture.image_of(plane.data).name == first
    assert layout.read_meta(plane.data)["texture_size"] == 128
    # Back to the vertex target: attributes again, the image gone.
    prt_bake.bake_objects(scene, [plane], settings=settings(order=3, target="VERTEX"))
    assert len(bpy.data.images) == 0 and layout.read_meta(plane.data)["layout_version"] == 1
    prt_bake.bake_objects(scene, [plane], settings=settings(order=3))
    assert len(bpy.data.images) == 1
    assert prt_bake.clear_objects([plane]) == ["Floor"]
    assert len(bpy.data.images) == 0 and not layout.has_transfer(plane.data)


def test_tiles_pad_and_gutters_never_show_black(addon):
    scene = addon
    plane = plane_and_cube(scene, cube=False)
    # A UV island that leaves a gutter: shrink the plane's UVs to the middle half.
    uv = plane.data.uv_layers["UVMap"]
    for loop in uv.uv:
        loop.vector = 0.25 + 0.5 * np.array(loop.vector)
    prt_bake.bake_objects(scene, [plane], settings=settings(order=2, size=64))
    pixels = texture.read_image(texture.image_of(plane.data))
    values, _ = texture.read_transfer(plane.data)
    y00 = values[:, 0].reshape(64, 64)
    island = y00[16:48, 16:48]
    # Unshadowed plane: every island texel is the clamped cosine's T_00 (exact: control variate).
    assert np.allclose(island, island[0, 0], rtol=1e-6)
    # The gutter rings copy it; beyond them, zero.
    assert np.allclose(y00[16 - texture.GUTTER:48 + texture.GUTTER, 12], island[0, 0], rtol=1e-6)
    assert y00[16 - texture.GUTTER - 1, 30] == 0.0
    # The tile padding repeats the tile's border (tile 0 at the image's bottom-left corner).
    assert np.array_equal(pixels[: texture.TILE_PAD, texture.TILE_PAD:texture.TILE_PAD + 64],
                          np.repeat(pixels[texture.TILE_PAD:texture.TILE_PAD + 1, texture.TILE_PAD:texture.TILE_PAD + 64],
                                    texture.TILE_PAD, axis=0))


def test_tile_pixels_pads_each_tile_as_numpy_edge_padding():
    """Tiles are padded in place in the image (no per-tile copy): bit for bit what ``np.pad``'s
    "edge" mode gives, corners included, for 5 tiles of random values on a partly covered grid."""
    from prt_addon.core import texels as core_texels

    size, tiles = 16, 5
    rng = np.random.default_rng(4)
    index = np.sort(rng.choice(size * size, 150, replace=False))
    tx = core_texels.Texels(size, index, np.zeros(150, np.int64), np.full((150, 3), 1 / 3), np.ones(150, bool))
    packed = rng.standard_normal((tiles, 150, 4)).astype(np.float32)
    image = texture.tile_pixels(packed, tx)
    source = core_texels.gutter_sources(np.isin(np.arange(size * size), index).reshape(size, size),
                                        texture.GUTTER).ravel()
    columns, _rows = texture.tile_grid(tiles)
    cell = size + 2 * texture.TILE_PAD
    for k in range(tiles):
        plane = np.zeros((size * size, 4), np.float32)
        plane[source >= 0] = packed[k][np.searchsorted(index, source[source >= 0])]
        want = np.pad(plane.reshape(size, size, 4), ((texture.TILE_PAD,) * 2, (texture.TILE_PAD,) * 2, (0, 0)),
                      mode="edge")
        row, column = divmod(k, columns)
        assert np.array_equal(image[row * cell:(row + 1) * cell, column * cell:(column + 1) * cell], want)
    assert image.shape[:2] == texture.image_shape(size, tiles)[::-1]


# --------------------------------------------------------------------------- bad input


def test_bad_input_one_sentence_nothing_written(addon):
    scene = addon
    plane = plane_and_cube(scene)
    with pytest.raises(PRTBakeError, match="texture size must be between 64 and 8192"):
        prt_bake.bake_objects(scene, [plane], settings=settings(size=32))
    with pytest.raises(PRTBakeError, match=r"'Floor' \(8192²\) at order 16 would need .* GB .*Texture Size"):
        prt_bake.bake_objects(scene, [plane], settings=settings(order=16, size=8192))
    with pytest.raises(PRTBakeError, match="'Floor' has no UV map named 'nope'"):
        prt_bake.bake_objects(scene, [plane], settings=settings(uv_map="nope"))
    with pytest.raises(PRTBakeError, match="'Floor' bakes to an image texture, which does not hold the near-light "
                                           "bounces of Interreflected transfer with distance shells yet; set Shells to 1"):
        prt_bake.bake_objects(scene, [plane], settings=settings(transfer="INTERREFLECTED", shells=3))
    bad = plane.data.uv_layers.new(name="bad")
    for loop in bad.uv:  # the face collapsed to one UV point
        loop.vector = (0.3, 0.3)
    with pytest.raises(PRTBakeError, match=r"^Object 'Floor': UV map 'bad' has 1 face\(s\) with zero UV area"):
        prt_bake.bake_objects(scene, [plane], settings=settings(uv_map="bad"))
    out = plane.data.uv_layers.new(name="out")
    for loop in out.uv:
        loop.vector = (loop.vector[0] * 1.5, loop.vector[1])
    with pytest.raises(PRTBakeError, match=r"Object 'Floor': UV map 'out' has 1 face\(s\) outside the 0–1 UV square"):
        prt_bake.bake_objects(scene, [plane], settings=settings(uv_map="out"))
    assert not layout.has_transfer(plane.data) and len(bpy.data.images) == 0
    assert [u.name for u in plane.data.uv_layers] == ["UVMap", "bad", "out"]


def test_overlapping_active_uv_makes_prt_uv_and_leaves_the_users_map(addon):
    scene = addon
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    cube = bpy.context.active_object
    cube.name = "Box"
    uv = cube.data.uv_layers.active
    for k, loop in enumerate(uv.uv):  # every face on the same square: all overlap
        loop.vector = ((0.1, 0.1), (0.9, 0.1), (0.9, 0.9), (0.1, 0.9))[k % 4]
    kept = np.array([tuple(loop.vector) for loop in uv.uv])
    sentence = texture.uv_problem_sentence(cube, cube.data, uv.name, 64)
    assert sentence == ("Object 'Box': UV map 'UVMap' has 6 overlapping face(s); clear the UV Map setting to let "
                        "PRT make 'prt_uv' by Lightmap Pack, or fix the map.")
    with pytest.raises(PRTBakeError, match=r"^Object 'Box': UV map 'UVMap' has 6 overlapping face\(s\)"):
        prt_bake.bake_objects(scene, [cube], settings=settings(uv_map="UVMap"))
    scene.prt.make_uv = False  # no permission to add prt_uv: refused, nothing added
    with pytest.raises(PRTBakeError, match=r"^Object 'Box' has no usable UV map \('UVMap' overlaps or leaves 0–1\), "
                                           r"and making 'prt_uv' is not allowed"):
        prt_bake.bake_objects(scene, [cube], settings=settings(order=2))
    assert [u.name for u in cube.data.uv_layers] == ["UVMap"] and not layout.has_transfer(cube.data)
    scene.prt.make_uv = True
    report = prt_bake.bake_objects(scene, [cube], settings=settings(order=2))
    assert any("made 'prt_uv' by Lightmap Pack" in n for n in report.notes)
    assert layout.read_meta(cube.data)["uv_map"] == "prt_uv"
    assert cube.data.uv_layers.active.name == "UVMap"
    uv = cube.data.uv_layers["UVMap"]  # adding a layer reallocates them: fetch it again
    np.testing.assert_array_equal(np.array([tuple(loop.vector) for loop in uv.uv]), kept)
    assert texture.uv_problem_sentence(cube, cube.data, "prt_uv", 64) is None


# --------------------------------------------------------------------------- shading


@pytest.mark.parametrize("order", [3, 6])
def test_preview_samples_the_tiles(addon, order):
    """The node group's Image Texture tiles give back the texel values: the EMIT bake of the
    preview (one sample at each pixel centre, where bilinear filtering returns the texel itself)
    equals the numpy shading of the stored transfer at the texel centres.

    Order 6 is the highest whose LOCAL preview Cycles compiles in Blender 5.0.1 (order 7 runs out
    of its SVM stack, as the vertex group does at order 8; 5.3.1 compiles order 14, measured 0.13 %
    there at order 12): ``scripts/study_texture_target.py`` measures EEVEE to order 16."""
    scene = addon
    cycles(scene)
    plane = plane_and_cube(scene, cube_height=0.8)
    point(bpy, (0.6, 0.4, 2.5), radius=0.3, power=500.0)
    size = 64
    prt_bake.bake_objects(scene, [plane], settings=settings(order=order, samples=16, size=size))
    values, _ = texture.read_transfer(plane.data)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    emit, covered = bake_image(plane, "EMIT", size)
    assert covered.all()
    from prt_addon.core import shading
    spheres, distant, window, _matrix = cpu_preview._inputs(scene, plane, cpu_preview.lights_at({}, scene, order), None)
    ref = shading.shade(values, 0.8, positions=texel_centres(size), spheres=spheres, distant=distant, window=window)
    # Measured at order 12: 0.13 % relative RMS (at most 0.3 % of the peak), following the texel-to-texel
    # noise of the 16-sample bake rather than any shift: Cycles' bake lands near, not exactly on,
    # pixel centres. A half-texel shift of the tile UVs measures 3.1 %, a wrong tile far more.
    err = rel_rms(emit, ref)
    print(f"order {order} texture preview against numpy shading of its texels: {100 * err:.2f} %")
    assert err < 0.005


@pytest.mark.slow
def test_order8_texture_agrees_with_cycles_and_beats_vertices(addon):
    """Issue 13's figure: on the 4-vertex plane under a unit cube, lit by a Point light.

    The vertex target is read back through Cycles' EMIT bake of its preview (at order 8 the CPU
    preview's attribute). The texture target is read as its preview shades it, the numpy shading
    of the stored texels at the texel centres: ``test_preview_samples_the_tiles`` pins the node
    path to it (0.03 %), and on 5.3.1 the Cycles EMIT read-back of this order-8 preview measured
    the same figure, 13.8 %; Cycles in Blender 5.0.1 cannot compile an order-8 LOCAL group (SVM
    stack), so the read-back through nodes is not what this test relies on."""
    from prt_addon.core import shading

    scene = addon
    cycles(scene)
    plane = plane_and_cube(scene, cube_height=0.75)
    point(bpy, (0.6, 0.4, 2.5), radius=0.3, power=500.0)
    size, order = 64, 8
    ref, covered = direct_diffuse_image(scene, plane, size, samples=256)
    assert covered.all()
    errs = {}
    prt_bake.bake_objects(scene, [plane], settings=settings(order=order, samples=256, size=size))
    values, _ = texture.read_transfer(plane.data)
    spheres, distant, window, _m = cpu_preview._inputs(scene, plane, cpu_preview.lights_at({}, scene, order), None)
    shaded = shading.shade(values, 0.8, positions=texel_centres(size), spheres=spheres, distant=distant, window=window)
    errs["TEXTURE"] = rel_rms(shaded, ref)
    prt_bake.bake_objects(scene, [plane], settings=settings(order=order, samples=256, size=size, target="VERTEX"))
    scene.prt.preview = True
    bpy.context.view_layer.update()
    emit, _ = bake_image(plane, "EMIT", size)
    errs["VERTEX"] = rel_rms(emit, ref)
    print(f"order 8 relative RMS vs Cycles DIFFUSE image: texture {100 * errs['TEXTURE']:.1f} %, "
          f"vertex {100 * errs['VERTEX']:.1f} %")
    # Measured on 5.3.1: texture 13.8 %, vertex 55.7 % (its 4 vertices hold no shadow). The
    # texture's error is order 8's band limit: 1024 rays per texel give 13.6 %, order 12 gives
    # 8.8 %; Cycles' own noise at 256 samples is 0.7 % (against 1024). Bound: 16 %.
    assert errs["TEXTURE"] < 0.16
    assert errs["VERTEX"] > 3 * errs["TEXTURE"]


def test_shards_of_texels_merge_bit_identical_to_one_bake(addon):
    """Texel (x, y) gets the same random shift in any subset of receivers (shards)."""
    scene = addon
    plane = plane_and_cube(scene)
    config = settings(order=4, samples=32, size=64)
    whole = prt_bake.bake_objects(scene, [plane], settings=config)
    assert whole.objects[0].receivers == 64 * 64
    values, _ = texture.read_transfer(plane.data)
    prepared = prt_bake.prepare_bake(scene, [plane], settings=config)
    rows = prepared.arrays.receivers
    parts = [prt_bake.compute_bake(prepared, rows=rows[k::3]) for k in range(3)]
    prt_bake.commit_bake(scene, prepared, prt_bake.ComputedBake.combine(parts))
    merged, _ = texture.read_transfer(plane.data)
    np.testing.assert_array_equal(merged, values)
    assert len(bpy.data.images) == 1


def test_texel_and_vertex_at_the_same_point_agree_within_noise(addon):
    """A texture texel and a vertex of a vertex-target grid, both at the same world point, get the
    same estimator: they agree within their standard errors."""
    scene = addon
    plane = plane_and_cube(scene, cube_height=0.8)
    size = 64
    prt_bake.bake_objects(scene, [plane], settings=settings(order=4, samples=256, size=size))
    values, _ = texture.read_transfer(plane.data)
    # A grid whose vertices sit on texel centres x, y = 4, 12, …, 60.
    ids = np.arange(4, size, 8)
    c = (ids + 0.5) / size * PLANE_SIZE - PLANE_SIZE / 2
    n = len(ids)
    verts = [(float(c[i]), float(c[j]), 0.0) for j in range(n) for i in range(n)]
    faces = [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i) for j in range(n - 1) for i in range(n - 1)]
    mesh = bpy.data.meshes.new("Grid")
    mesh.from_pydata(verts, [], faces)
    grid = bpy.data.objects.new("Grid", mesh)
    scene.collection.objects.link(grid)
    plane.hide_set(True)  # the grid replaces the plane as a receiver (the cube alone occludes)
    plane.hide_render = True
    report = prt_bake.bake_objects(scene, [grid], settings=settings(order=4, samples=256, target="VERTEX"))
    t_vertex, _ = layout.read_transfer(grid.data)
    co = np.array([v.co for v in grid.data.vertices])
    x = np.rint((co[:, 0] + PLANE_SIZE / 2) / PLANE_SIZE * size - 0.5).astype(int)
    y = np.rint((co[:, 1] + PLANE_SIZE / 2) / PLANE_SIZE * size - 0.5).astype(int)
    texel = values[y * size + x]
    # The grid's vertices are at the texel centres to float32 round-off.
    np.testing.assert_allclose(texel_centres(size)[y * size + x][:, :2], co[:, :2], atol=1e-5)
    diff = np.linalg.norm(texel - t_vertex, axis=1)
    # Each side's standard error is reported per receiver (mean of the vertex bake's, relative
    # to the unshadowed norm); two independent estimates differ by √2 σ on average: allow 5 σ.
    from prt_addon.core.transfer import unshadowed_norm
    sigma = report.objects[0].stderr_max_rel * unshadowed_norm(4)
    assert np.all(diff <= 5 * np.sqrt(2) * sigma + 1e-6)
    assert np.sum(diff > 1e-9) > 10  # shadowed texels differ by noise only (not bit-equal: other shifts)


def test_cube_seams_show_no_dark_lines(addon):
    """Across the UV seams of a flat-shaded cube, bilinear filtering anywhere inside a face reads
    no black and no face it does not touch in UV space: edge texels are clamped into their own
    triangle (its normal, not the neighbouring face's) and gutters copy their own island. (Faces
    joined by a UV edge blend over one texel there, as any texture does.)"""
    from prt_addon.blender import scene_data
    from prt_addon.core import sh

    scene = addon
    world(bpy, scene)
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    cube = bpy.context.active_object
    size = 64
    # A lone convex cube: every texel is skipped by the hemisphere test, so its transfer is the
    # exact clamped cosine of its face normal (control variate), and any mix-up shows exactly.
    prt_bake.bake_objects(scene, [cube], settings=settings(order=3, size=size))
    values, meta = texture.read_transfer(cube.data)
    assert meta["uv_map"] == "UVMap"
    mesh = cube.data
    face_normals = np.array([tuple(p.normal) for p in mesh.polygons])
    faces = sh.clamped_cosine_coeffs(face_normals, 3).astype(np.float32)
    # Which face each texel's value is (−1: none, i.e. zero beyond the gutters).
    dist = np.linalg.norm(values[:, None, :] - faces[None], axis=2)
    face_of = np.where(dist.min(axis=1) < 1e-6, dist.argmin(axis=1), -1).reshape(size, size)
    zero = np.all(values == 0.0, axis=1).reshape(size, size)
    assert np.all((face_of >= 0) | zero)  # every texel is exactly one face's value, or empty
    # Faces joined in UV space (a shared UV edge or corner: no seam there) may blend where they meet.
    uv_loops = texture._uv_corners(mesh, "UVMap")
    corners = [{tuple(np.round(uv_loops[i], 6)) for i in poly.loop_indices} for poly in mesh.polygons]
    touching = [{g for g in range(len(corners)) if corners[f] & corners[g]} for f in range(len(corners))]
    assert any(len(t) < len(corners) for t in touching)  # seams exist: some faces do not touch in UV
    uv = texture._triangle_uvs(mesh, "UVMap")
    tri_faces = scene_data._get(mesh.loop_triangle_polygons, "value", 1, np.int32)
    w = np.random.default_rng(0).dirichlet((1.0, 1.0, 1.0), size=300)
    for t in range(len(uv)):
        # Bilinear filtering at a point reads the 2 × 2 texels around it (texel centres at integers).
        p = (w @ uv[t]) * size - 0.5
        x0, y0 = np.floor(p[:, 0]).astype(int), np.floor(p[:, 1]).astype(int)
        allowed = np.array(sorted(touching[tri_faces[t]]))
        for dx in (0, 1):
            for dy in (0, 1):
                read = face_of[np.clip(y0 + dy, 0, size - 1), np.clip(x0 + dx, 0, size - 1)]
                assert np.all(read >= 0), f"triangle {t} reads black"
                assert np.all(np.isin(read, allowed)), f"triangle {t} reads a face it does not touch in UV"


# --------------------------------------------------------------------------- batch CLI

from tests.test_batch import blend_dir, run  # noqa: E402,F401  (the CLI runner and its tiny files)


def _texture_bakes(path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return {o.name: texture.read_transfer(o.data) for o in bpy.data.objects
            if o.type == "MESH" and layout.has_transfer(o.data)}


@pytest.mark.slow
def test_cli_texture_target_and_shards_merge_bit_identically(blend_dir, tmp_path):
    source = blend_dir / "shadow.blend"
    common = ["--order", "3", "--samples", "16", "--shells", "1", "--target", "TEXTURE", "--texture-size", "64",
              "--objects", "Floor"]
    done = run(source, "-o", tmp_path / "single", *common)
    assert done.returncode == 0, done.stderr
    shards = []
    for i in range(2):
        done = run(source, "-o", tmp_path / "shards", "--shard", f"{i}/2", *common)
        assert done.returncode == 0, done.stderr
        shards.append(tmp_path / "shards" / f"shadow.shard-{i}-of-2.npz")
    done = run("merge", *shards, "-o", tmp_path / "merged.blend")
    assert done.returncode == 0, done.stderr
    single, merged = _texture_bakes(tmp_path / "single" / "shadow.blend"), _texture_bakes(tmp_path / "merged.blend")
    assert set(single) == set(merged) == {"Floor"}
    (a, meta_a), (b, meta_b) = single["Floor"], merged["Floor"]
    assert np.array_equal(a.view(np.uint32), b.view(np.uint32))  # bit for bit
    assert meta_a["layout_version"] == 3 and meta_a["texture_size"] == 64 and meta_a["uv_map"] == "prt_uv"
    done = run(source, "-o", tmp_path / "bad", *common[:-2], "--texture-size", "32")
    assert done.returncode != 0 and "texture size must be between 64 and 8192" in done.stderr


def test_a_texture_floor_gets_no_coarse_mesh_or_eevee_warning(addon):
    from prt_addon.blender import warnings

    scene = addon
    plane = plane_and_cube(scene)
    point(bpy, (0.6, 0.4, 2.5), radius=0.3, power=500.0)
    scene.prt.order = 10
    plane.select_set(True)
    bpy.context.view_layer.update()
    assert ("COARSE", "Floor") in [(w.kind, w.object_name) for w in warnings.collect(scene)]
    plane.prt.target = "TEXTURE"
    bpy.context.view_layer.update()
    kinds = [(w.kind, w.object_name) for w in warnings.collect(scene)]
    assert ("COARSE", "Floor") not in kinds and ("EEVEE_LIMIT", "Floor") not in kinds


def test_operators_bake_and_clear_with_the_scene_target(addon):
    scene = addon
    plane = plane_and_cube(scene)
    scene.prt.target, scene.prt.texture_size, scene.prt.order, scene.prt.samples = "TEXTURE", 64, 3, 16
    for ob in scene.objects:
        ob.select_set(ob == plane)
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    assert layout.read_meta(plane.data)["layout_version"] == layout.TEXTURE_VERSION
    scene.prt.preview = True  # the preview shows it (GPU path: one UV map read, no CPU fallback)
    assert [n.name for n in plane.material_slots[0].material.node_tree.nodes if n.name == "PRT Preview"]
    assert bpy.ops.prt.clear(scope="SELECTED") == {"FINISHED"}
    assert not layout.has_transfer(plane.data) and len(bpy.data.images) == 0


def test_both_targets_in_one_bake_and_one_preview(addon):
    scene = addon
    plane = plane_and_cube(scene)
    cube = bpy.data.objects["Cube"]
    point(bpy, (0.6, 0.4, 2.5), radius=0.3, power=500.0)
    plane.prt.target = "TEXTURE"  # the scene's target stays VERTEX: the cube bakes per vertex
    report = prt_bake.bake_objects(scene, [plane, cube], settings=settings(order=3, target="VERTEX"))
    assert [(o.name, o.domain) for o in report.objects] == [("Floor", "TEXTURE"), ("Cube", "CORNER")]
    assert layout.read_meta(plane.data)["layout_version"] == layout.TEXTURE_VERSION
    assert layout.read_meta(cube.data)["layout_version"] == 1 and layout.read_transfer(cube.data)[0].shape == (24, 9)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    from prt_addon.blender import node_group
    trees = {ob.name: node_group.group_node(ob.material_slots[0].material).node_tree for ob in (plane, cube)}
    assert trees["Floor"] is not trees["Cube"] and "tex" in trees["Floor"].name and "tex" not in trees["Cube"].name
    assert any(n.bl_idname == "ShaderNodeTexImage" for n in trees["Floor"].nodes)
    assert not any(n.bl_idname == "ShaderNodeTexImage" for n in trees["Cube"].nodes)


def test_interreflection_bleeds_colour_into_three_tile_sets(addon):
    """Interreflected (1 shell): texels gather the hit triangles' vertex transfer; a red cube
    bleeds red onto the floor, stored as three tile sets the preview reads per channel."""
    from prt_addon.core import shading

    scene = addon
    cycles(scene)
    plane = plane_and_cube(scene, cube=False)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, 0.75))
    diffuse(bpy.context.active_object, (0.9, 0.1, 0.1))
    point(bpy, (0.6, 0.4, 2.5), radius=0.3, power=500.0)
    size, order = 64, 3
    report = prt_bake.bake_objects(scene, [plane], settings=settings(order=order, samples=64, size=size,
                                                                     transfer="INTERREFLECTED", bounces=2))
    assert report.objects[0].channels == 3
    meta = layout.read_meta(plane.data)
    assert meta["channels"] == 3 and meta["tiles"] == 3 * 3 and meta["bounces"] == 2
    values, _ = texture.read_transfer(plane.data)
    assert values.shape == (size * size, 3, order * order)
    under = (32 * size + 32)  # the texel under the cube's centre: lit only by the red bounce
    assert values[under, 0, 0] > 3 * values[under, 1, 0] > 0.0
    assert np.isclose(values[under, 1, 0], values[under, 2, 0], rtol=1e-6)  # green = blue (red cube, grey floor)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    emit, _ = bake_image(plane, "EMIT", size)
    spheres, distant, window, _m = cpu_preview._inputs(scene, plane, cpu_preview.lights_at({}, scene, order), None)
    ref = shading.shade(values, 0.8, positions=texel_centres(size), spheres=spheres, distant=distant, window=window)
    # The three tile sets are read per channel (measured 0.03 % as for one channel).
    assert rel_rms(emit, ref) < 0.005


def test_distance_shells_are_stored_as_tiles_and_shaded_by_the_preview(addon):
    """Shells = 3 (SHADOWED): the two finite shells follow the transfer's tiles in the image, and
    the preview's LOCAL Point light blends them exactly as ``core.shading`` does."""
    from prt_addon.core import shading

    scene = addon
    cycles(scene)
    plane = plane_and_cube(scene, cube_height=0.75)
    point(bpy, (0.6, 0.4, 2.5), radius=0.3, power=500.0)
    size, order = 64, 2
    prt_bake.bake_objects(scene, [plane], settings=settings(order=order, samples=64, size=size, shells=3))
    meta = layout.read_meta(plane.data)
    assert meta["shells"] == 3 and meta["tiles"] == 3 and meta["transfer_tiles"] == 1
    assert list(meta["shell_attributes"]) == ["prt_s0_t0", "prt_s1_t0"]
    values, _ = texture.read_transfer(plane.data)
    shells_t, radii, top = texture.read_shells(plane.data)
    assert shells_t.shape == (size * size, 3, order * order) and len(radii) == 2
    np.testing.assert_array_equal(shells_t[:, -1], values)  # SHADOWED: the ∞ shell is the transfer
    # Near the cube the nearest shell misses occluders the ∞ one counts.
    assert np.max(np.abs(shells_t[:, 0] - shells_t[:, -1])) > 0.05
    scene.prt.preview = True
    bpy.context.view_layer.update()
    emit, _ = bake_image(plane, "EMIT", size)
    spheres, distant, window, _m = cpu_preview._inputs(scene, plane, cpu_preview.lights_at({}, scene, order), None)
    normals = np.tile([0.0, 0.0, 1.0], (size * size, 1))
    ref = shading.shade(values, 0.8, positions=texel_centres(size), spheres=spheres, distant=distant, window=window,
                        shells=(shells_t, layout.shell_knots(meta), normals))
    no_shells = shading.shade(values, 0.8, positions=texel_centres(size), spheres=spheres, distant=distant)
    effect, err = rel_rms(no_shells, ref), rel_rms(emit, ref)
    print(f"shells change the shading by {100 * effect:.2f} %; preview against numpy: {100 * err:.3f} %")
    # Measured: the shells change it by 0.66 % here (the cube sits between light and floor); the
    # preview matches numpy to 0.03 % as in the tile test, so the bound (0.2 %) tells them apart.
    assert effect > 0.004
    assert err < 0.002


def test_editing_the_uv_map_makes_the_texture_bake_stale(addon):
    scene = addon
    plane = plane_and_cube(scene)
    prt_bake.bake_objects(scene, [plane], settings=settings(order=2))
    bpy.context.view_layer.update()
    meta = layout.read_meta(plane.data)
    assert prt_bake.staleness(scene, plane, meta) is None
    uv = plane.data.uv_layers["UVMap"]
    uv.uv[0].vector = (0.1, 0.0)
    plane.data.update()
    bpy.context.view_layer.update()
    assert prt_bake.staleness(scene, plane, meta) == "its UV map 'UVMap' changed"


def test_cpu_preview_writes_a_shaded_image_and_moves_with_the_light(addon):
    """CPU Preview on: a texture bake's irradiance per texel goes to 'PRT Shaded <mesh>' (through
    the bake's UV map), equal to core.shading at the texel centres; a light move rewrites it; the
    preview off removes it."""
    from prt_addon.core import shading

    scene = addon
    plane = plane_and_cube(scene, cube_height=0.75)
    light = point(bpy, (0.6, 0.4, 2.5), radius=0.3, power=500.0)
    size, order = 64, 4
    prt_bake.bake_objects(scene, [plane], settings=settings(order=order, samples=32, size=size, shells=3))
    scene.prt.cpu_preview = True
    scene.prt.preview = True
    bpy.context.view_layer.update()
    cpu_preview.write_cpu(scene)

    def shaded():
        image = texture.shaded_image(plane.data)
        assert image is not None and tuple(image.size) == (size, size)
        return texture.read_image(image).reshape(-1, 4)[:, :3].astype(np.float64)

    def expected():
        values, meta = texture.read_transfer(plane.data)
        shells_t, _r, _t = texture.read_shells(plane.data)
        spheres, distant, window, _m = cpu_preview._inputs(scene, plane, cpu_preview.lights_at({}, scene, order), None)
        normals = np.tile([0.0, 0.0, 1.0], (size * size, 1))
        return shading.shade(values, 1.0, positions=texel_centres(size), spheres=spheres, distant=distant,
                             window=window, shells=(shells_t, layout.shell_knots(meta), normals))

    # float32 image against float64 shading: 1e-6 relative.
    np.testing.assert_allclose(shaded(), expected(), rtol=1e-5, atol=1e-6)
    before = shaded()
    light.location = (-0.8, 0.2, 2.0)
    bpy.context.view_layer.update()
    cpu_preview.write_cpu(scene)
    after = shaded()
    assert rel_rms(after, before) > 0.05
    np.testing.assert_allclose(after, expected(), rtol=1e-5, atol=1e-6)
    scene.prt.preview = False
    assert texture.shaded_image(plane.data) is None
