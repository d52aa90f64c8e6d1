"""Robustness (issue 7): geometry, transforms, instancing, a 1M-vertex mesh, unwritable paths,
live-preview edits, reloads and undo, other layout versions.

Cases already pinned elsewhere are listed in docs/robustness.md; this file holds the rest.
Scenes are tiny and sample counts low; only the 1M-vertex test is marked slow.
"""

import os
import subprocess
import sys

import bpy
import numpy as np
import pytest

from prt_addon.blender import bake, cpu_preview, jobs, layout, node_group
from prt_addon.blender import compat  # Blender 4.2–5.x differences
from prt_addon.blender import scene_data as sd
from prt_addon.blender.bake import PRTBakeError
from prt_addon.core import lights, sh, shading
from prt_addon.core.transfer import BakeCancelled

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.path.join(ROOT, "scripts") not in sys.path:
    sys.path.insert(0, os.path.join(ROOT, "scripts"))  # scripts/scenes.py: shared test scenes

SHADOWED = {"order": 3, "samples": 32, "transfer": "SHADOWED", "seed": 5}
UP = np.array([[0.0, 0.0, 1.0]])
DOWN = np.array([[0.0, 0.0, -1.0]])


def _mesh_object(scene, name, verts, faces, smooth=True):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(map(int, f)) for f in faces])
    for polygon in mesh.polygons:
        polygon.use_smooth = smooth
    mesh.update()
    ob = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(ob)
    return ob


def _unwelded_quads(n, size, z=0.0, down=False):
    """An n × n floor of quads that share no vertex (every seam vertex duplicated)."""
    step = size / n
    verts, faces = [], []
    for i in range(n):
        for j in range(n):
            x, y = -size / 2 + i * step, -size / 2 + j * step
            k = len(verts)
            verts += [(x, y, z), (x + step, y, z), (x + step, y + step, z), (x, y + step, z)]
            faces.append((k, k + 3, k + 2, k + 1) if down else (k, k + 1, k + 2, k + 3))
    return verts, faces


def _speck(scene, name, location):
    """A tiny far sphere: inside every floor vertex's hemisphere (so rays are cast), but it
    subtends ~1e-5 sr at a grazing angle, so no ray of these tests hits it."""
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=1, radius=0.05, location=location)
    ob = bpy.context.object
    ob.name = name
    return ob


def _sphere(name, location, radius=0.5, scale=(1.0, 1.0, 1.0)):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6, radius=radius, location=location)
    ob = bpy.context.object
    ob.name = ob.data.name = name
    ob.scale = scale
    for polygon in ob.data.polygons:
        polygon.use_smooth = True
    ob.data.update()
    return ob


def _transfer(ob):
    return layout.read_transfer(ob.data)[0]


def _state(ob):
    """Everything a bake may write on ``ob``'s mesh, as comparable bytes."""
    snap = layout.snapshot(ob.data)
    return (snap["meta"], [(n, d, v.tobytes()) for n, d, v in snap["attributes"]],
            snap["active"], snap["default"])


# --------------------------------------------------------------------------- geometry


def test_duplicate_and_coincident_vertices_and_faces_see_the_open_sky(addon):
    # Three coincident floors: unwelded quads (every seam vertex duplicated), an exact copy of
    # them (z-fighting duplicate faces) and a copy facing down (a "double-sided" plane made of
    # two opposite faces). Every ray origin lies on several coincident triangles; with no offset
    # (or one that ignores coincident geometry) the seams and duplicates shadow themselves.
    # Nothing else is hit (the specks subtend ~1e-5 sr at grazing angles), so the control
    # variate makes every value the exact clamped cosine: tolerance 1e-6 = float32 storage.
    scene = addon
    floors = [_mesh_object(scene, name, *_unwelded_quads(4, 2.0, down=down))
              for name, down in (("Seams", False), ("Copy", False), ("Under", True))]
    _speck(scene, "SpeckUp", (40.0, 0.0, 0.3))
    _speck(scene, "SpeckDown", (-40.0, 0.0, -0.3))
    bpy.context.view_layer.update()
    report = bake.bake_objects(scene, floors, settings=SHADOWED)
    assert all(o.rays > 0 and o.skipped == 0 for o in report.objects)  # rays really cast
    up, down = sh.clamped_cosine_coeffs(UP, 3)[0], sh.clamped_cosine_coeffs(DOWN, 3)[0]
    for ob, expected in zip(floors, (up, up, down)):
        t = _transfer(ob)
        assert t.shape == (64, 9)
        assert np.max(np.abs(t - expected)) < 1e-6, ob.name


def test_zero_area_and_needle_triangles(addon):
    # A floor grid with a zero-area triangle lying on one of its edges (three collinear points,
    # two of them floor vertices), a needle (1e-6 wide, 1 long) floating above it and a lone
    # zero-area triangle far off. Blender gives zero-area faces a fallback normal; nothing may
    # be NaN or inf (a naive normal x / |x| is NaN on them), in SHADOWED and INTERREFLECTED
    # (hit barycentrics on slivers), and the floor vertices away from the needle stay exact
    # (1e-6, float32 storage).
    scene = addon
    n = 5
    verts = [(x, y, 0.0) for x in np.linspace(-1, 1, n) for y in np.linspace(-1, 1, n)]
    faces = [(i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1)
             for i in range(n - 1) for j in range(n - 1)]
    k = len(verts)
    verts += [(-0.75, -1.0, 0.0),                                  # k: on the edge 0 - n
              (0.0, 0.0, 0.6), (1.0, 0.0, 0.6), (0.5, 1e-6, 0.6),  # k+1..k+3: needle
              (5.0, 5.0, 0.0), (6.0, 5.0, 0.0), (7.0, 5.0, 0.0)]   # k+4..k+6: lone zero area
    faces += [(0, k, n), (k + 1, k + 2, k + 3), (k + 4, k + 5, k + 6)]
    ob = _mesh_object(scene, "Degenerate", verts, faces)
    _speck(scene, "Speck", (40.0, 0.0, 0.3))
    bpy.context.view_layer.update()
    for settings in (SHADOWED, dict(SHADOWED, transfer="INTERREFLECTED", bounces=2)):
        report = bake.bake_objects(scene, [ob], settings=settings)
        t = _transfer(ob)
        assert np.all(np.isfinite(t)), settings["transfer"]
        assert report.objects[0].rays > 0
        pos = np.array(verts)
        far = (np.arange(len(verts)) < n * n) & (np.hypot(pos[:, 0] - 0.5, pos[:, 1]) > 0.8)
        assert far.sum() >= 10
        assert np.max(np.abs(t[far] - sh.clamped_cosine_coeffs(UP, 3)[0])) < 1e-6


def test_flipped_normals_of_a_closed_cube_look_inside_and_see_nothing(addon):
    # Normals flipped inwards (a common modelling slip): every corner looks into the closed cube
    # and is fully occluded — exactly zero, not the outside's clamped cosine. A bake that
    # trusted the winding or culled back faces would light them.
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    cube = bpy.context.object
    cube.data.flip_normals()
    bpy.context.view_layer.update()
    report = bake.bake_objects(addon, [cube], settings=SHADOWED)
    assert report.objects[0].domain == "CORNER" and report.objects[0].rays > 0
    assert np.all(_transfer(cube) == 0.0)


def test_single_sided_plane_shadows_the_same_from_behind(addon):
    # A plane over the floor facing up (the floor sees its back) or down: a single-sided plane
    # still blocks light from both sides, so the floor's shadowed transfer is bit-identical
    # (same rays, same hits) and really shadowed under it.
    scene = addon
    floor = _mesh_object(scene, "Floor", *_unwelded_quads(4, 3.0))
    results = []
    for down in (False, True):
        lid = _mesh_object(scene, "Lid", *_unwelded_quads(1, 1.5, z=0.8, down=down))
        bpy.context.view_layer.update()
        bake.bake_objects(scene, [floor], settings=SHADOWED)
        results.append(_transfer(floor))
        bpy.data.objects.remove(lid)
    assert np.array_equal(results[0], results[1])
    centre = np.argmin(np.linalg.norm(sd.mesh_positions(floor.data), axis=1))
    # The 1.5-wide lid 0.8 above the centre vertex covers about half of its cosine lobe
    # (a disc of equal area: r²/(r² + h²) = 0.53), so a third is a safe margin.
    assert results[0][centre, 0] < 0.66 * sh.clamped_cosine_coeffs(UP, 3)[0, 0]


# --------------------------------------------------------------------------- transforms


def test_non_uniform_scale_bakes_the_normals_of_the_scaled_surface(addon):
    # Smooth normals under scale (3, 1, 0.3) and a rotation transform with the inverse transpose
    # (what Blender shades with). UNSHADOWED transfer is exact, so it must equal the clamped
    # cosine of those normals to float32 storage (1e-6); rotating normals with the matrix
    # itself is off by > 0.1 here.
    ob = _sphere("Blob", (0.0, 0.0, 0.0), scale=(3.0, 1.0, 0.3))
    ob.rotation_euler = (0.4, -0.2, 0.9)
    bpy.context.view_layer.update()
    bake.bake_objects(addon, [ob], settings={"order": 3, "transfer": "UNSHADOWED"})
    local = np.empty(3 * len(ob.data.vertices), np.float32)
    ob.data.vertex_normals.foreach_get("vector", local)
    m3 = np.array(ob.matrix_world)[:3, :3]
    world = local.reshape(-1, 3).astype(np.float64) @ np.linalg.inv(m3)
    world /= np.linalg.norm(world, axis=1, keepdims=True)
    t = _transfer(ob)
    assert np.max(np.abs(t - sh.clamped_cosine_coeffs(world, 3))) < 1e-6
    naive = local.reshape(-1, 3) @ m3.T
    naive /= np.linalg.norm(naive, axis=1, keepdims=True)
    assert np.max(np.abs(t - sh.clamped_cosine_coeffs(naive, 3))) > 0.1


def test_non_uniformly_scaled_occluder_casts_the_shadow_of_its_scaled_shape(addon):
    # A sphere squashed to a disc-like ellipsoid (3, 3, 0.1) over the floor against the same
    # ellipsoid with the scale applied to its mesh: the floor's transfer agrees to float32
    # storage (1e-6; the rows and rays are the same, only world positions differ by ~1e-7).
    # A bake that ignored the scale would see a 0.5-radius ball instead (changes > 0.05).
    def floor_under(apply):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        floor = _mesh_object(scene, "Floor", *_unwelded_quads(4, 4.0))
        blob = _sphere("Blob", (0.3, 0.0, 0.7), scale=(3.0, 3.0, 0.1))
        if apply:
            bpy.context.view_layer.update()
            blob.data.transform(np.diag([3.0, 3.0, 0.1, 1.0]))
            blob.scale = (1.0, 1.0, 1.0)
        bpy.context.view_layer.update()
        bake.bake_objects(scene, [floor], settings=SHADOWED)
        return _transfer(floor)

    scaled, applied = floor_under(False), floor_under(True)
    assert np.allclose(scaled, applied, atol=1e-6)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    floor = _mesh_object(bpy.context.scene, "Floor", *_unwelded_quads(4, 4.0))
    _sphere("Blob", (0.3, 0.0, 0.7))
    bpy.context.view_layer.update()
    bake.bake_objects(bpy.context.scene, [floor], settings=SHADOWED)
    assert np.max(np.abs(_transfer(floor) - scaled)) > 0.05


# --------------------------------------------------------------------------- live edits, reloads, undo


def _shadow_scene(scene, light=True):
    """A floor (4 × 4 quads) under a ball, a grey material on each, a Point light above."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=5, y_subdivisions=5, size=3.0)
    floor = bpy.context.object
    floor.name = "Floor"
    ball = _sphere("Ball", (0.2, 0.0, 0.8), radius=0.4)
    for ob, rgb in ((floor, (0.8, 0.8, 0.8)), (ball, (0.6, 0.3, 0.2))):
        mat = compat.new_material(f"{ob.name}Paint")
        mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = rgb + (1.0,)
        ob.data.materials.append(mat)
    if light:
        bpy.ops.object.light_add(type="POINT", location=(0.5, 0.5, 2.5))
        bpy.context.object.data.shadow_soft_size = 0.3
    scene.prt.order, scene.prt.samples, scene.prt.seed = 3, 16, 5
    bpy.context.view_layer.update()
    bpy.ops.ed.undo_push(message="scene built")  # the first step: later ones can be undone
    return floor, ball


def _materials(ob):
    return [slot.material.name if slot.material else None for slot in ob.material_slots]


def _gate_compute(monkeypatch):
    """Hold ``compute_bake`` (on the worker) at its first progress report until ``gate`` is set."""
    import threading

    gate, reached = threading.Event(), threading.Event()
    real = bake.compute_bake

    def gated(prepared, *, progress=None, **kw):
        def wait(fraction, rays_per_s=0.0):
            progress(fraction, rays_per_s)
            if not reached.is_set():
                reached.set()
                assert gate.wait(30.0)

        return real(prepared, progress=wait, **kw)

    monkeypatch.setattr(bake, "compute_bake", gated)
    return gate, reached


def test_reloading_the_file_while_the_bake_computes_writes_nothing(addon, tmp_path, monkeypatch):
    # The modal bake's worker holds the prepared scene while the user opens a file (the same one,
    # so every name still exists). The commit must notice that its objects are gone and write
    # nothing — not raise ReferenceError, and not write into the new file's same-named objects.
    floor, ball = _shadow_scene(addon)
    path = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    gate, reached = _gate_compute(monkeypatch)
    job = jobs.BakeJob(bpy.context.scene, [floor, ball], settings={"order": 3, "samples": 256})
    job.start()
    assert reached.wait(30.0) and job.computing, job.error
    bpy.ops.wm.open_mainfile(filepath=path)
    gate.set()
    job.run_to_end()
    assert job.done and job.report is None
    assert job.error is not None and "was deleted during the bake; nothing was written" in job.error
    assert not any(layout.has_transfer(ob.data) for ob in bpy.data.objects if ob.type == "MESH")


def test_undo_and_redo_of_a_preview_toggle(addon):
    from prt_addon.blender import preview

    scene = addon
    floor, ball = _shadow_scene(scene)
    user = {ob.name: _materials(ob) for ob in (floor, ball)}
    assert bpy.ops.prt.bake("EXEC_DEFAULT", True, scope="VISIBLE") == {"FINISHED"}
    baked = {ob.name: _state(ob) for ob in (floor, ball)}
    scene.prt.preview = True
    bpy.context.view_layer.update()
    bpy.ops.ed.undo_push(message="PRT preview on")
    live = {n: _materials(bpy.data.objects[n]) for n in user}
    assert all(live[n] != user[n] for n in user)  # the preview copies are in the slots
    bpy.ops.ed.undo()
    bpy.context.view_layer.update()  # the handlers run on the restored data
    scene = bpy.context.scene
    assert not scene.prt.preview and not preview.is_enabled(scene)
    for name in user:  # memfile undo reloads the data: look objects up again by name
        ob = bpy.data.objects[name]
        assert _materials(ob) == user[name] and _state(ob) == baked[name]
    assert not [m for m in bpy.data.materials if preview.MATERIAL_KEY in m.keys()]
    bpy.ops.ed.redo()
    bpy.context.view_layer.update()
    scene = bpy.context.scene
    assert scene.prt.preview and preview.is_enabled(scene)
    assert {n: _materials(bpy.data.objects[n]) for n in user} == live
    ball = bpy.data.objects["Ball"]
    assert np.all(np.isfinite(cpu_preview.cpu_shade(scene, ball))) and cpu_preview.cpu_shade(scene, ball).max() > 0


def test_clear_with_the_preview_on_then_undo_and_redo(addon):
    scene = addon
    floor, ball = _shadow_scene(scene)
    user = _materials(ball)
    assert bpy.ops.prt.bake("EXEC_DEFAULT", True, scope="VISIBLE") == {"FINISHED"}
    scene.prt.preview = True
    bpy.context.view_layer.update()
    bpy.ops.ed.undo_push(message="PRT preview on")
    baked, live = _state(ball), _materials(ball)
    for ob in bpy.context.view_layer.objects:
        ob.select_set(ob.name == "Ball")
    assert bpy.ops.prt.clear("EXEC_DEFAULT", True) == {"FINISHED"}
    bpy.context.view_layer.update()
    ball = bpy.data.objects["Ball"]
    # Cleared: no bake, and the user's material is back (a preview material would read
    # attributes that no longer exist and render black).
    assert not layout.has_transfer(ball.data) and _materials(ball) == user
    assert layout.has_transfer(bpy.data.objects["Floor"].data)
    bpy.ops.ed.undo()
    bpy.context.view_layer.update()
    ball = bpy.data.objects["Ball"]
    assert _state(ball) == baked and _materials(ball) == live
    bpy.ops.ed.redo()
    bpy.context.view_layer.update()
    ball = bpy.data.objects["Ball"]
    assert not layout.has_transfer(ball.data) and _materials(ball) == user


# --------------------------------------------------------------------------- other layout versions


@pytest.mark.parametrize("version", [0, 4, None])  # 3 is the texture target (issue 13)
def test_a_file_baked_with_another_layout_version_is_refused_with_a_message(addon, tmp_path, version):
    # A file whose 'Ball' was baked with layout version 0 or 4 (or before versioning: no key)
    # is loaded and the preview turned on: nothing raises, the ball keeps the user's material
    # (its bake cannot be read), the floor's preview works, the panel says what is wrong and
    # how to fix it, and re-baking replaces the old bake with a version-1 one bit-identical to
    # a fresh bake (version 2: the default bake has distance shells).
    from prt_addon.blender import preview, warnings
    from tests.test_ui import _draw

    floor, ball = _shadow_scene(addon)
    bake.bake_objects(addon, [floor, ball])
    fresh = _state(ball)
    if version is None:
        del ball.data["prt"]["layout_version"]
    else:
        ball.data["prt"]["layout_version"] = version
    path = str(tmp_path / "old.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    floor, ball = bpy.data.objects["Floor"], bpy.data.objects["Ball"]
    user = _materials(ball)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    bpy.data.objects["Point"].location.x += 0.5
    bpy.context.view_layer.update()
    assert _materials(ball) == user
    assert preview.is_enabled(scene) and _materials(floor) != ["FloorPaint"]
    assert np.all(np.isfinite(cpu_preview.cpu_shade(scene, floor)))
    with pytest.raises(layout.LayoutError, match=f"Mesh 'Ball' was baked with attribute layout version {version}"):
        layout.read_transfer(ball.data)
    messages = [w.message for w in warnings.collect(scene)]
    assert any(f"Mesh 'Ball' was baked with attribute layout version {version}" in m and "bake it again" in m
               for m in messages), messages
    assert f"layout version {version}" in _draw().text()
    bake.bake_objects(scene, [floor, ball])
    assert layout.read_meta(ball.data)["layout_version"] == layout.LAYOUT_VERSION == 2
    assert _state(ball)[1] == fresh[1]  # the same attributes, byte for byte


# --------------------------------------------------------------------------- instancing


def test_collection_instances_elsewhere_are_told_and_the_offered_fix_bakes_each(addon):
    # 'Tile' is baked under a ball; a collection instance shows it 20 m away, where nothing
    # shadows it, but it displays the same (shadowed) bake. The bake report and the panel say
    # so and offer the fix; an instance at the tile's own placement shows a right bake and is
    # not flagged; after the fix (instances made real and single-user) each copy bakes its own
    # transfer: the far one exactly the open sky (1e-6, float32 storage; the ball subtends
    # ~1e-3 sr 2° above its horizon, so none of its 512 rays hits it).
    from prt_addon.blender import warnings
    from tests.test_ui import _draw

    scene = addon
    props = bpy.data.collections.new("Props")
    scene.collection.children.link(props)
    tile = _mesh_object(scene, "Tile", *_unwelded_quads(3, 2.0))
    scene.collection.objects.unlink(tile)
    props.objects.link(tile)
    _sphere("Ball", (0.0, 0.0, 0.7), radius=0.4)
    here = bpy.data.objects.new("Here", None)
    there = bpy.data.objects.new("There", None)
    for empty, x in ((here, 0.0), (there, 20.0)):
        empty.instance_type = "COLLECTION"
        empty.instance_collection = props
        empty.location = (x, 0.0, 0.0)
        scene.collection.objects.link(empty)
    bpy.context.view_layer.update()

    report = bake.bake_objects(scene, [tile], settings=SHADOWED)
    told = [n for n in report.notes if "collection instance" in n]
    assert told == [sd.instanced_message("Tile", 1)]  # 'There' only: 'Here' shows it in place
    assert "placed elsewhere" in told[0] and "Make Instances Real" in told[0] and "Make Single User" in told[0]
    found = [w for w in warnings.collect(scene) if w.kind == "INSTANCED"]
    assert [(w.object_name, w.message) for w in found] == [("Tile", told[0])]
    assert "Make Instances Real" in _draw().text()
    assert np.ptp(_transfer(tile)[:, 0]) > 0.05  # the tile itself is shadowed

    # The offered fix: instances made real, then single-user; each baked on its own.
    bpy.data.objects.remove(here)
    for ob in bpy.context.view_layer.objects:
        ob.select_set(ob == there)
    bpy.context.view_layer.objects.active = there
    bpy.ops.object.duplicates_make_real()
    copy = next(ob for ob in bpy.context.selected_objects if ob.type == "MESH")
    bpy.ops.object.make_single_user(object=True, obdata=True)
    bpy.context.view_layer.update()
    report = bake.bake_objects(scene, [tile, copy], settings=SHADOWED)
    assert not [n for n in report.notes if "collection instance" in n]
    assert not [w for w in warnings.collect(scene) if w.kind == "INSTANCED"]
    assert np.max(np.abs(_transfer(copy) - sh.clamped_cosine_coeffs(UP, 3)[0])) < 1e-6
    assert np.ptp(_transfer(tile)[:, 0]) > 0.05


# --------------------------------------------------------------------------- a 1M-vertex mesh


def _rss() -> int:
    """Resident set size of this process in bytes (Linux /proc)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class _PeakRSS:
    """Samples the RSS every 5 ms on a thread; ``stop()`` → peak rise in bytes above the start.
    A chunk lives ≥ 0.08 s (``TARGET_CHUNK_SECONDS``), so its peak is seen."""

    def __init__(self):
        import threading

        self.base = self.peak = _rss()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, _rss())
            self._stop.wait(0.005)

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        return max(self.peak, _rss()) - self.base


@pytest.mark.slow
def test_a_million_vertex_mesh_keeps_its_memory_bound_and_cancels(addon):
    # 1 000 000 vertices (2M triangles) under a ball, 16 rays each: 16M rays. A bake that held
    # all rays at once would need 16M × 160 B ≈ 2.4 GB on top of its inputs.
    #   memory: the rise of resident memory while computing is at most the core's chunk bound
    #   (``chunk_memory_bound``: 104 MiB here) + 128 B per triangle (embree's copy of the mesh
    #   and its BVH; with bounces also the core's (T, 3, 3) float64 corner normals, 72 B)
    #   + 256 B per vertex (the (N, 4) float64 transfer, its stderr and the per-vertex float64
    #   work arrays): 590 MiB allowed, 190 MiB measured at 41d3608 (330 MiB before it);
    #   cancel: requested at the first progress report, it raises BakeCancelled and writes
    #   nothing; progress: then a full run reports monotonically up to exactly 1.
    from prt_addon.core.transfer import chunk_memory_bound

    scene = addon
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=999, y_subdivisions=999, size=4.0)
    grid = bpy.context.object
    _sphere("Ball", (0.0, 0.0, 0.8))
    bpy.context.view_layer.update()
    assert len(grid.data.vertices) == 1_000_000
    settings = {"order": 2, "samples": 16, "transfer": "SHADOWED", "seed": 1}
    prepared = bake.prepare_bake(scene, [grid], settings=settings)

    asked = []
    with pytest.raises(BakeCancelled):
        bake.compute_bake(prepared, progress=lambda f, r=0.0: asked.append(f), cancel=lambda: bool(asked))
    assert asked and not layout.has_transfer(grid.data)

    fractions = []
    peak = _PeakRSS()
    computed = bake.compute_bake(prepared, progress=lambda f, r=0.0: fractions.append(f))
    rise = peak.stop()
    triangles = len(prepared.arrays.triangles)
    bound = chunk_memory_bound(2, 16) + 128 * triangles + 256 * len(grid.data.vertices)
    assert rise <= bound, (rise / 2**20, bound / 2**20)
    assert len(fractions) >= 3 and fractions[-1] == 1.0 and np.all(np.diff(fractions) >= 0.0)
    report = bake.commit_bake(scene, prepared, computed)
    assert report.rays == 16_000_000
    t = _transfer(grid)
    assert t.shape == (1_000_000, 4) and np.all(np.isfinite(t))
    # The ball's shadow is there: under it a vertex loses sin²α = (0.5 / 0.8)² = 39 % of its
    # cosine lobe (16 rays resolve that to a sixteenth).
    assert t[:, 0].min() < 0.75 * t[:, 0].max()


def _slow_embree_pieces(monkeypatch):
    """Hand meshes to embree through embreex's copy (the fallback to shared buffers) in pieces of
    256 triangles, 0.2 s each; the list of pieces handed over."""
    import time

    from embreex import mesh_construction

    from prt_addon.core import embree_native, rays

    monkeypatch.setattr(rays, "BUILD_CHUNK", 256)
    monkeypatch.setattr(embree_native, "ENABLED", False)  # embreex's own copy
    pieces = []
    real = mesh_construction.TriangleMesh

    def slow(*args, **kwargs):
        pieces.append(time.monotonic())
        time.sleep(0.2)
        return real(*args, **kwargs)

    monkeypatch.setattr(mesh_construction, "TriangleMesh", slow)
    return pieces


def _after_the_hand_over_settles(pieces) -> int:
    """The number of pieces handed over once no new piece came for 0.5 s (a worker left running
    after the cancel would go on to all of them)."""
    import time

    seen = -1
    while seen != len(pieces):
        seen = len(pieces)
        time.sleep(0.5)
    return seen


# An Esc as soon as the mesh hand-over to embree has begun (about 2 100 triangles in 9 pieces
# of 0.2 s: a stand-in for the ~2 s hand-over of 2M triangles) must stop it within a piece or
# two, whether the hand-over runs on the calling thread (polled between pieces) or on a worker
# the caller waits for while polling: at most 4 of the 9 pieces (a margin of > 0.4 s for this
# loaded machine). A hand-over that is not polled goes through all 9 first (the Blender layer
# did that until 112a401: ~3 s on 2M triangles without progress or cancel).


def _grid_under_a_ball_arrays(n=33):
    s = np.linspace(-1.0, 1.0, n)
    p = np.stack([*np.meshgrid(s, s, indexing="ij"), np.zeros((n, n))], -1).reshape(-1, 3)  # numpy 2: a tuple
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    # one tetrahedron above the grid so that rays are needed (a lone plane needs none)
    top = np.array([[0.0, 0.0, 0.5], [0.3, 0.0, 0.8], [0.0, 0.3, 0.8], [-0.3, -0.3, 0.8]])
    q = len(p)
    tet = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]) + q
    normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (n * n, 1)), top - top.mean(axis=0)])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return np.concatenate([p, top]), normals, np.concatenate([tris, tet])


def test_core_bake_stops_the_embree_hand_over_on_cancel(monkeypatch):
    from prt_addon.core.transfer import bake_transfer

    pieces = _slow_embree_pieces(monkeypatch)
    p, n, tris = _grid_under_a_ball_arrays()
    assert len(tris) == 2052  # 9 pieces of 256
    with pytest.raises(BakeCancelled):
        bake_transfer(p, n, tris, order=2, samples=4, cancel=lambda: bool(pieces))
    assert 1 <= _after_the_hand_over_settles(pieces) <= 4


def test_blender_bake_stops_the_embree_hand_over_on_cancel(addon, monkeypatch):
    # The same Esc through the Blender layer (what the modal operator's worker runs); nothing
    # is written.
    pieces = _slow_embree_pieces(monkeypatch)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=32, y_subdivisions=32, size=2.0)
    grid = bpy.context.object
    _sphere("Ball", (0.0, 0.0, 0.8))
    bpy.context.view_layer.update()
    with pytest.raises(BakeCancelled):
        bake.bake_objects(addon, [grid], settings=SHADOWED, cancel=lambda: bool(pieces))
    assert not layout.has_transfer(grid.data)
    assert 1 <= _after_the_hand_over_settles(pieces) <= 4


# --------------------------------------------------------------------------- paths that cannot be written


def _cli(*args):
    return subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "bake.py"), *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


def _error_lines(done):
    return [ln for ln in done.stderr.splitlines() if ln.startswith("bake.py: error:")]


@pytest.fixture
def small_blend(tmp_path):
    """A saved floor-under-a-ball file and a regular file 'blocker' to put paths under.
    (Tests run as root here, so permissions cannot make a folder unwritable; a path through a
    regular file, or under /proc, cannot be written by anyone.)"""
    import scenes

    scenes.shadow_scene(floor_cuts=4, sphere_segments=8)
    path = tmp_path / "shadow.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    (tmp_path / "blocker").write_text("a file, not a folder\n")
    return path


def _files(folder):
    return sorted(os.path.relpath(os.path.join(base, f), folder)
                  for base, _dirs, names in os.walk(folder) for f in names)


@pytest.mark.parametrize("where", ["under_a_file", "proc"])
def test_batch_output_folder_that_cannot_be_written(small_blend, tmp_path, where):
    # Refused before anything is baked: exit code 1, one line naming the folder and the OS's
    # reason, no traceback, the input untouched and no file left anywhere.
    out = tmp_path / "blocker" / "out" if where == "under_a_file" else "/proc/prt_robustness_out"
    before = small_blend.read_bytes()
    done = _cli(small_blend, "-o", out, "--samples", "4")
    assert done.returncode == 1, done.stderr
    lines = _error_lines(done)
    assert len(lines) == 1 and "cannot be written" in lines[0] and str(out) in lines[0], done.stderr
    assert "Traceback" not in done.stderr
    assert small_blend.read_bytes() == before
    assert _files(tmp_path) == ["blocker", "shadow.blend"]


def test_batch_summary_path_that_cannot_be_written_is_refused_before_baking(small_blend, tmp_path):
    # The summary belongs to the bake: a --json path that cannot be written is found before
    # anything is baked, and the message names the user's path (not a temporary file).
    out = tmp_path / "out"
    done = _cli(small_blend, "-o", out, "--samples", "4", "--json", "/proc/prt_summary.json")
    assert done.returncode != 0 and "Traceback" not in done.stderr
    lines = _error_lines(done)
    assert len(lines) == 1 and "/proc/prt_summary.json" in lines[0], done.stderr
    assert not out.exists() or _files(out) == []  # all or nothing: no baked file without its summary


def test_failed_save_with_the_preview_live_changes_nothing(addon):
    # Saving the open file to a path that cannot be written fails in Blender itself
    # (RuntimeError); the add-on adds no save handler that could leave the preview half
    # swapped: the bake and the preview materials are exactly as before.
    from prt_addon.blender import preview

    floor, ball = _shadow_scene(addon)
    bake.bake_objects(addon, [floor, ball])
    addon.prt.preview = True
    bpy.context.view_layer.update()
    before = [(_state(ob), _materials(ob)) for ob in (floor, ball)]
    with pytest.raises(RuntimeError, match="(?i)cannot|error|fail"):
        bpy.ops.wm.save_as_mainfile(filepath="/proc/prt_robustness.blend")
    bpy.context.view_layer.update()
    assert [(_state(ob), _materials(ob)) for ob in (floor, ball)] == before
    assert preview.is_enabled(addon)


# --------------------------------------------------------------------------- orders at the limits


@pytest.mark.parametrize("order", [1, 2, 32])
def test_lowest_and_highest_orders_bake_store_and_shade(addon, order):
    # Order 1 (one coefficient, zero-padded into one attribute), 2, and the highest the settings
    # allow (32: 1024 coefficients in 256 attributes, far beyond EEVEE's 14). Each is stored
    # completely; the preview says when EEVEE cannot show it and falls back to the CPU path,
    # which stays right: a plane under a Point light of radius 0.4 at height 1.5 (the light
    # is wholly above every vertex's horizon, so the exact irradiance is the point-light
    # E = P cos θ / (4π d²)); with the unshadowed transfer L_out = ρ E / π. At order 32 the SH
    # truncation of the clamped cosine against this light leaves < 2e-4 of it; orders 1 and 2
    # are band-limited by design (order 1 keeps only the mean), so there the CPU preview is
    # checked against the core's shading of the same coefficients.
    from prt_addon.blender import preview
    from prt_addon.blender.settings import MAX_ORDER

    assert MAX_ORDER == 32
    scene = addon
    plane = _mesh_object(scene, "Plane", *_unwelded_quads(2, 1.0))
    mat = compat.new_material("Grey")
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.5, 0.5, 0.5, 1.0)
    plane.data.materials.append(mat)
    bpy.ops.object.light_add(type="POINT", location=(0.2, 0.1, 1.5))
    lamp = bpy.context.object
    lamp.data.shadow_soft_size, lamp.data.energy = 0.4, 100.0
    compat.set_soft_falloff(lamp.data, False)
    scene.prt.order = order
    bpy.context.view_layer.update()
    report = bake.bake_objects(scene, [plane], settings={"order": order, "transfer": "UNSHADOWED"})
    t, meta = layout.read_transfer(plane.data)
    assert t.shape == (16, order * order) and len(meta["attributes"]) == layout.attribute_count(order)
    assert np.max(np.abs(t - sh.clamped_cosine_coeffs(UP, order)[0])) < 1e-6
    assert any("EEVEE" in n for n in report.notes) == (order == 32)
    messages = preview.set_enabled(scene, True)
    assert any("'Plane'" in m and "CPU" in m for m in messages) == (order == 32), messages
    scene.prt.preview = True
    bpy.context.view_layer.update()
    shaded = cpu_preview.cpu_shade(scene, plane)
    assert np.all(np.isfinite(shaded)) and np.all(shaded >= 0.0)
    p = np.array([v.co for v in plane.data.vertices], dtype=np.float64)
    to_light = np.array(lamp.location) - p
    d = np.linalg.norm(to_light, axis=1)
    exact = 0.5 * (100.0 * (to_light[:, 2] / d) / (4 * np.pi * d**2)) / np.pi
    # Every order: the CPU preview is the core's shading of the stored transfer (1e-6: float32).
    light = lights.SphereLight(tuple(lamp.location), radius=0.4, power=100.0)
    core = shading.shade(t.astype(np.float64), 0.5, positions=p, spheres=[light])
    np.testing.assert_allclose(shaded, core, rtol=1e-6)
    if order == 32:
        rel = np.abs(shaded[:, 0] - exact) / exact
        assert rel.max() < 2e-4  # measured 4.4e-5
        attr = plane.data.attributes[cpu_preview.CPU_ATTRIBUTE]
        vals = np.empty(len(attr.data) * 4, dtype=np.float32)
        attr.data.foreach_get("color", vals)
        np.testing.assert_allclose(0.5 * vals.reshape(-1, 4)[:, :3], shaded, rtol=1e-6)  # irradiance × albedo 0.5


def _cpu_attribute(ob):
    attr = ob.data.attributes[cpu_preview.CPU_ATTRIBUTE]
    vals = np.empty(len(attr.data) * 4, dtype=np.float32)
    attr.data.foreach_get("color", vals)
    return vals.reshape(-1, 4)[:, :3]


def test_deleting_the_light_then_a_baked_object_under_the_distant_live_preview(addon):
    # Complements tests/test_handlers.py (LOCAL light deletion, DISTANT object deletion) on the
    # paths those do not take: the DISTANT model with the live CPU preview of every object,
    # whose values are read back here without a render. Deleting the only light makes the
    # floor exactly black (no World: nothing else lights it) and zeroes the group's distant
    # inputs; deleting the baked ball while live raises nothing, leaves the floor's preview
    # consistent, and turning the preview off leaves no PRT material behind.
    from prt_addon.blender import handlers, preview

    scene = addon
    floor, ball = _shadow_scene(scene)
    bake.bake_objects(scene, [floor, ball])
    scene.prt.light_model = "DISTANT"
    scene.prt.cpu_preview = True
    scene.prt.preview = True
    bpy.context.view_layer.update()
    lit = _cpu_attribute(floor)
    assert lit.max() > 0.0 and np.allclose(lit, cpu_preview.cpu_irradiance(scene, floor), rtol=1e-6)
    bpy.data.objects.remove(bpy.data.objects["Point"])
    bpy.context.view_layer.update()
    assert not np.any(_cpu_attribute(floor)) and not np.any(_cpu_attribute(ball))
    node = node_group.group_node(floor.material_slots[0].material)
    distant = np.empty(3 * len(node.inputs), dtype=np.float32)
    node.inputs.foreach_get("default_value", distant)
    assert not np.any(distant[3:])
    bpy.ops.object.light_add(type="POINT", location=(0.5, 0.5, 2.5))
    bpy.context.object.data.shadow_soft_size = 0.3
    bpy.context.view_layer.update()
    np.testing.assert_allclose(_cpu_attribute(floor), lit, rtol=1e-5)  # the same light again
    bpy.data.objects.remove(ball)
    bpy.context.view_layer.update()
    assert handlers.sync(scene) in ("skip", "values", "rebuild")
    np.testing.assert_allclose(_cpu_attribute(floor), cpu_preview.cpu_irradiance(scene, floor), rtol=1e-6)
    preview.set_enabled(scene, False)
    assert _materials(floor) == ["FloorPaint"]
    assert not [m for m in bpy.data.materials if preview.MATERIAL_KEY in m.keys()]


def test_linked_duplicate_made_after_the_bake_is_told_and_the_fix_bakes_each(addon):
    # Alt+D after baking: 'Twin' shares the ball's mesh, so it shows the ball's bake 2 m away.
    # The panel says so with the fix (a plain "stale, bake again" would lead to a refusal); the
    # bake refuses with the same hint and writes nothing; once single-user each is baked for
    # its own place (the twin, away from the floor's centre, gets different transfer).
    from prt_addon.blender import warnings

    scene = addon
    floor, ball = _shadow_scene(scene)
    bake.bake_objects(scene, [floor, ball], settings=SHADOWED)
    twin = bpy.data.objects.new("Twin", ball.data)
    scene.collection.objects.link(twin)
    twin.location = (1.2, 0.0, 0.3)
    bpy.context.view_layer.update()
    found = {(w.kind, w.object_name): w.message for w in warnings.collect(scene)}
    assert "shares its mesh 'Ball' with 'Ball'" in found[("STALE", "Twin")]
    assert "Make Single User" in found[("STALE", "Twin")]
    assert "shares" not in found.get(("STALE", "Ball"), "")  # the ball's own bake is for its place
    before = _state(ball)
    with pytest.raises(PRTBakeError, match=r"Object 'Ball' shares its mesh 'Ball' with 'Twin'.*Make Single User"):
        bake.bake_objects(scene, [floor, ball, twin], settings=SHADOWED)
    assert _state(ball) == before
    twin.data = ball.data.copy()
    bpy.context.view_layer.update()
    bake.bake_objects(scene, [floor, ball, twin], settings=SHADOWED)
    assert not [w for w in warnings.collect(scene) if "shares" in w.message]
    assert np.max(np.abs(_transfer(twin) - _transfer(ball))) > 0.05


# --------------------------------------------------------------------------- negative lights


@pytest.mark.parametrize("model", ["LOCAL", "DISTANT"])
def test_a_negative_power_light_subtracts_in_the_nodes_and_on_the_cpu_alike(addon, model):
    # Blender allows a negative Point light power and Cycles subtracts its light (measured here
    # with DIFFUSE bakes: −100 W takes away what +100 W adds, to sampling noise). The preview
    # does the same, linearly: the node tree (read back by a Cycles EMIT bake) and the CPU
    # shading agree (5e-3: Cycles' inset bake points, see tests/test_preview.py), the CPU
    # shading is linear in the power. Before, the nodes subtracted while the CPU path dropped the light
    # (0.43 apart on a peak of 2.4), and a power of −1e38 would overflow the nodes to −inf.
    from prt_addon.blender import scene_lights
    from tests.test_preview import bake as emit_bake
    from tests.test_preview import preview_scene, rel_err

    scene = addon
    ob, field, (lamp, dimmer) = preview_scene(bpy, scene, 3, model, 2, with_world=False, subdiv=4)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    shaded = {}
    for sign in (1.0, 0.0, -1.0):
        dimmer.data.energy = sign * 50.0
        bpy.context.view_layer.update()
        shaded[sign] = cpu_preview.cpu_shade(scene, ob)
    cpu = shaded[-1.0]
    assert rel_err(emit_bake(bpy, ob), cpu).max() < 5e-3
    ls = scene_lights.collect(scene, 3)
    assert sorted(s.power for s in ls.spheres) == sorted((lamp.data.energy, -50.0))
    # Linear where the clamp is inactive: L(−P) = 2 L(0) − L(+P) (1e-9: float64 round-off);
    # a preview that dropped the light would give L(−P) = L(0).
    lit = (shaded[1.0] > 0) & (cpu > 0)
    assert lit.mean() > 0.5
    np.testing.assert_allclose(cpu[lit], (2 * shaded[0.0] - shaded[1.0])[lit], rtol=1e-9, atol=1e-12)
    assert np.abs(cpu - shaded[0.0]).max() > 0.05
    dimmer.data.energy = -1e38
    bpy.context.view_layer.update()
    got = emit_bake(bpy, ob)
    assert np.all(np.isfinite(got)) and np.all(got >= 0.0)
    assert np.all(np.isfinite(cpu_preview.cpu_shade(scene, ob)))
