"""Benchmark the transfer bake: throughput vs raw embreex, sample efficiency, memory, skip test.

Run from the repository root::

    .venv/bin/python scripts/bench_bake.py            # all three parts
    .venv/bin/python scripts/bench_bake.py --parts a  # throughput only (a, b, c or any mix)
    .venv/bin/python scripts/bench_bake.py --parts s  # the skip test (needs the bpy module)
    .venv/bin/python scripts/bench_bake.py --parts k  # distance shells: 3-shell bake vs raw intersect
    .venv/bin/python scripts/bench_bake.py --parts e --million-cuts 0 --compare-root /tmp/before  # operator
    .venv/bin/python scripts/bench_bake.py --parts m --repeats 7 --compare-root /tmp/before  # 1M prepare_bake

(a) A shadowed order-4, 256-sample bake of a ~100k-vertex scene (floor + spheres + a box) against
    raw ``EmbreeBackend.occluded`` on the same rays (same origins, directions and chunks), both
    timed in the same run on all cores; runs are interleaved and medians reported. The bake is
    CPU-bound on 2 cores, so the CPU-time ratio (also printed) bounds the wall-clock one and
    moves less with the load of other jobs. Raw embree runs as fast with 16k- as with 64k-ray
    calls (the bake uses 64k), so the default backend is the reference.
(b) RMS transfer error at equal rays per receiver against a 32768-sample reference on a floor
    under a sphere at order 4: a naive estimator (uniform sphere directions, one shared set for
    all vertices, no control variate; its below-horizon directions count in its budget) against
    this bake (cosine Fibonacci lattice, per-receiver shift, blended control variate).
(c) Peak resident memory (``resource.getrusage``) of a 1M-vertex order-4 256-sample shadowed bake,
    run in a fresh subprocess.

(s) The skip test: a lone closed 256 × 128-segment UV sphere (32k vertices, order 4, 1024
    samples, zero rays) against the same sphere's receivers beside a second sphere; and per scene
    of the report (``scripts/scenes.py``: shadow, demo, suzanne, box, as the report builds them,
    order 4, 256 samples, shadowed) the skip test's own CPU time (``skip.HemisphereTest`` built
    and queried as the bake does; median of 21 runs) against the CPU time of the rays it saves
    (receivers skipped × samples × the bake's own CPU seconds per ray on that scene) and against
    the bake's. Medians of ``--repeats`` runs.

(e) End to end, in a child process with bpy (``--compare-root DIR`` runs the same child with the
    ``prt_addon`` of DIR right after, for before/after figures): ``bpy.ops.prt.bake()`` and its
    phases on a ~100k-vertex flat floor under a sphere, order 4, 256 samples, with shells = 1
    against raw ``EmbreeBackend.occluded`` (the issue's comparison) and at the scene's default
    distance shells against raw ``hit_distance`` (the closest-hit queries that bake casts), both in
    every repeat, on the same rays; then ``scripts/bake.py`` as a subprocess.

(m) Only part (e)'s last step: ``prepare_bake`` of a 1M-vertex flat grid and its parts, CPU time
    (``time.process_time``), in the same children (``--compare-root`` too).

(k) Distance shells (issue 12): the scene of (a), a shadowed order-4, 256-sample bake with
    ``shells=3`` against raw ``EmbreeBackend.intersect(..., with_distance=True)`` (closest hits
    with their distance, what the shells need) on the same rays, same run, interleaved, medians.

Prints a Markdown table and the command line.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from prt_addon.core import sampling, sh, skip, transfer  # noqa: E402
from prt_addon.core.rays import EmbreeBackend  # noqa: E402
from prt_addon.core.transfer import RAY_OFFSET_REL, bake_transfer  # noqa: E402

from meshes import closed_uv_sphere, floor, merge, uv_sphere  # noqa: E402  (scripts/meshes.py, beside this file)


# --------------------------------------------------------------------------- scenes


def throughput_scene():
    """~100k vertices: a 250² floor, four 96×48 spheres and a 120×60 sphere floating above."""
    parts = [floor(250, 8.0)]
    for cx, cy in ((-2, -2), (2, -2), (-2, 2), (2, 2)):
        parts.append(uv_sphere(96, 48, 0.8, (cx, cy, 0.8)))
    parts.append(uv_sphere(120, 60, 1.0, (0.0, 0.0, 2.2)))
    return merge(*parts)


def efficiency_scene(n_floor=25):
    """The report's shadow scene (``scripts/scenes.py``): a 6 m floor of 24 × 24 quads under a
    sphere of radius 0.5 at height 1 (24 segments, 12 rings)."""
    return merge(floor(n_floor, 6.0), uv_sphere(24, 13, 0.5, (0.0, 0.0, 1.0)))


# --------------------------------------------------------------------------- (a) throughput


def rays_like_the_bake(p, n, t, samples, seed, stats, chunk=1 << 18, ids=None):
    """Yield (origins, dirs) float32 chunks: the rays ``bake_transfer`` casts (same recipe) for the
    receiver rows ``ids`` (default: every row)."""
    ids = np.arange(p.shape[0]) if ids is None else np.asarray(ids)
    used = np.union1d(np.unique(t.ravel()), ids)
    lo, hi = p[used].min(axis=0), p[used].max(axis=0)
    centre = 0.5 * (lo + hi)
    eps = RAY_OFFSET_REL * float(np.linalg.norm(hi - lo))
    assert math.isclose(eps, stats.ray_offset)
    dirset = sampling.DirectionSet(samples, sampling.shift_levels(samples, 4))
    step = max(1, chunk // samples)
    for s in range(0, ids.size, step):
        by_set, q, k = dirset.shifts_by_set(ids[s : s + step], seed)  # as the bake orders a chunk
        r = ids[s : s + step][by_set]
        d = dirset.planar(n[r], q, k)[0].T  # (K, 3) view of planar storage
        o = np.repeat((p[r] - centre + eps * n[r]).astype(np.float32), samples, axis=0)
        yield o, d


def part_a(repeats=3):
    p, n, t = throughput_scene()
    samples = 256
    backend = EmbreeBackend(p[t] - 0.5 * (p.min(0) + p.max(0)))
    rows = []
    for _ in range(repeats):
        c0 = time.process_time()
        res = bake_transfer(p, n, t, order=4, samples=samples, seed=0)
        bake_cpu = time.process_time() - c0
        raw_s, raw_cpu, raw_rays = 0.0, 0.0, 0
        for o, d in rays_like_the_bake(p, n, t, samples, 0, res.stats):
            t0, c0 = time.perf_counter(), time.process_time()
            backend.occluded(o, d)
            raw_s += time.perf_counter() - t0
            raw_cpu += time.process_time() - c0
            raw_rays += o.shape[0]
        rows.append((res.stats.rays / res.stats.seconds, raw_rays / raw_s, res.stats,
                     (raw_cpu / raw_rays) / (bake_cpu / res.stats.rays)))
    bake_rate = statistics.median(r[0] for r in rows)
    raw_rate = statistics.median(r[1] for r in rows)
    ratios = [r[0] / r[1] for r in rows]
    st = rows[0][2]
    return {
        "vertices": p.shape[0],
        "triangles": t.shape[0],
        "rays": st.rays,
        "skipped": st.skipped_receivers,
        "bake_rate": bake_rate,
        "raw_rate": raw_rate,
        "ratio": statistics.median(ratios),
        "ratios": ratios,
        "threads": backend.threads,
        "cpu_ratio": statistics.median(r[3] for r in rows),
    }


def part_k(repeats=3, shells=3):
    """(k): a ``shells``-shell bake against raw closest-hit queries with distance, same rays."""
    p, n, t = throughput_scene()
    samples = 256
    backend = EmbreeBackend(p[t] - 0.5 * (p.min(0) + p.max(0)))
    rows = []
    for _ in range(repeats):
        c0 = time.process_time()
        res = bake_transfer(p, n, t, order=4, samples=samples, seed=0, shells=shells)
        bake_cpu = time.process_time() - c0
        raw_s, raw_cpu, raw_rays = 0.0, 0.0, 0
        for o, d in rays_like_the_bake(p, n, t, samples, 0, res.stats):
            t0, c0 = time.perf_counter(), time.process_time()
            backend.intersect(o, d, with_distance=True)
            raw_s += time.perf_counter() - t0
            raw_cpu += time.process_time() - c0
            raw_rays += o.shape[0]
        rows.append((res.stats.rays / res.stats.seconds, raw_rays / raw_s,
                     (raw_cpu / raw_rays) / (bake_cpu / res.stats.rays)))
    backend.close()
    ratios = [r[0] / r[1] for r in rows]
    return {"vertices": p.shape[0], "rays": res.stats.rays, "shells": shells,
            "bake_rate": statistics.median(r[0] for r in rows), "raw_rate": statistics.median(r[1] for r in rows),
            "ratio": statistics.median(ratios), "ratios": ratios, "cpu_ratio": statistics.median(r[2] for r in rows)}


# --------------------------------------------------------------------------- (b) sample efficiency


def seed_estimator(p, n, t, recv, order, count, seed=0):
    """A naive estimator: one shared set of ``count`` uniform sphere directions for all vertices,
    ``T = (4π/N) Σ V max(0, n·ω) y(ω) / π``, no control variate."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(count, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    y = sh.eval_basis(d, order)  # (N, n²)
    used = np.unique(t.ravel())
    centre = 0.5 * (p[used].min(0) + p[used].max(0))
    eps = RAY_OFFSET_REL * float(np.linalg.norm(p[used].max(0) - p[used].min(0)))
    backend = EmbreeBackend(p[t] - centre)
    out = np.zeros((recv.size, order * order))
    for s in range(0, recv.size, 256):
        r = recv[s : s + 256]
        cos = n[r] @ d.T  # (R, N)
        up = cos > 0.0
        o = np.repeat((p[r] - centre + eps * n[r]).astype(np.float32), count, axis=0)
        dirs = np.tile(d.astype(np.float32), (r.size, 1))
        vis = ~backend.occluded(o, dirs).reshape(r.size, count)
        w = np.where(up & vis, cos, 0.0) * (4.0 / count)  # (4π/N)·cos/π
        out[s : s + r.size] = w @ y
    return out


def part_b(counts=(64, 256)):
    p, n, t = efficiency_scene()
    recv = np.arange(25 * 25)
    ref = bake_transfer(p, n, t, order=4, samples=32768, receivers=recv, seed=12345).transfer
    rows = []
    for c in counts:
        # The naive estimator's error depends on its one shared set: root-mean-square over three draws.
        seed_rms = math.sqrt(np.mean([np.mean((seed_estimator(p, n, t, recv, 4, c, seed=k) - ref) ** 2)
                                      for k in range(3)]))
        ours = bake_transfer(p, n, t, order=4, samples=c, receivers=recv, seed=1).transfer
        ours_rms = math.sqrt(np.mean((ours - ref) ** 2))
        rows.append((c, seed_rms, ours_rms, seed_rms / ours_rms))
    return rows


# --------------------------------------------------------------------------- (c) memory


def part_c_child():
    import resource

    from prt_addon.core.transfer import BakeCancelled

    p, n, t = merge(floor(1000, 20.0), uv_sphere(64, 32, 1.0, (0.0, 0.0, 1.5)))
    stamps = []
    t0 = time.perf_counter()
    res = bake_transfer(p, n, t, order=4, samples=256, seed=0,
                        progress=lambda f, r: stamps.append(time.perf_counter()))
    dt = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB
    gap = float(np.max(np.diff([t0] + stamps)))
    # Cancel once a third is done: how long until BakeCancelled arrives.
    flip = {}

    def progress(fraction, rate):
        if fraction >= 1 / 3 and "t" not in flip:
            flip["t"] = time.perf_counter()

    try:
        bake_transfer(p, n, t, order=4, samples=256, seed=0, progress=progress, cancel=lambda: "t" in flip)
        latency = float("nan")
    except BakeCancelled:
        latency = time.perf_counter() - flip["t"]
    print(f"{p.shape[0]} {res.stats.rays} {dt:.3f} {rss} {res.stats.chunk_memory_bytes} {gap:.3f} {latency:.3f}")


def part_c():
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child-c"], capture_output=True,
                         text=True, check=True).stdout.split()
    return {"vertices": int(out[0]), "rays": int(out[1]), "seconds": float(out[2]), "rss": int(out[3]),
            "bound": int(out[4]), "gap": float(out[5]), "latency": float(out[6])}


# --------------------------------------------------------------------------- (s) the skip test


def part_s_spheres(repeats=3):
    """Median seconds of the lone sphere's bake and of the same receivers beside a second sphere."""
    lone = closed_uv_sphere(256, 128, 1.0, (0.0, 0.0, 0.0))
    pair = merge(lone, closed_uv_sphere(256, 128, 1.0, (3.0, 0.0, 0.0)))
    recv = np.arange(lone[0].shape[0])
    times = {"lone": [], "pair": []}
    rays = {}
    for _ in range(repeats):
        for name, (p, n, t) in (("lone", lone), ("pair", pair)):
            res = bake_transfer(p, n, t, order=4, samples=1024, receivers=recv)
            times[name].append(res.stats.seconds)
            rays[name] = res.stats.rays
    lone_s, pair_s = statistics.median(times["lone"]), statistics.median(times["pair"])
    return {"vertices": recv.size, "lone": lone_s, "pair": pair_s, "ratio": lone_s / pair_s, "rays": rays}


def skip_test_seconds(p, n, t, recv, eps, inner=21):
    """The bake's skip test on its own, built over the triangle vertices and queried per block:
    the median CPU time (``time.process_time``: this process's threads, less moved by other
    jobs' load than the wall clock) of ``inner`` runs, and the receivers it skips."""
    used = np.zeros(p.shape[0], dtype=bool)
    used[t.ravel()] = True
    used[recv] = True
    centre = 0.5 * (p[used].min(axis=0) + p[used].max(axis=0))
    unit = n / np.where(np.linalg.norm(n, axis=1) > 0, np.linalg.norm(n, axis=1), 1.0)[:, None]
    ok = recv[np.any(n[recv] != 0.0, axis=1)]
    times = []
    for _ in range(inner):
        c0 = time.process_time()
        test = skip.HemisphereTest(p - centre, t, lambda: None)
        skipped = 0
        for s in range(0, ok.size, transfer.SKIP_BLOCK):
            ids = ok[s : s + transfer.SKIP_BLOCK]
            if hasattr(test, "empty_at"):  # as the bake calls it (an older prt_addon: as it did)
                skipped += int(test.empty_at(ids, unit, 0.5 * eps).sum())
            else:
                skipped += int(test.empty(p[ids] - centre, unit[ids], 0.5 * eps, ids).sum())
        times.append(time.process_time() - c0)
    return statistics.median(times), skipped


def part_s_scenes(repeats=3, samples=256):
    """Per report scene: the skip test's CPU seconds and the CPU seconds of the rays it saves
    (receivers skipped × samples × the bake's CPU seconds per ray on that scene), medians."""
    import bpy  # only this part needs Blender's module

    import prt_addon
    import scenes
    from prt_addon.blender import bake

    rows = []
    for name in ("shadow", "demo", "suzanne", "box"):
        spec = scenes.BUILDERS[name]()
        prt_addon.register()
        try:
            objects = [bpy.data.objects[o] for o in spec.receivers + spec.occluders]
            settings = {"transfer": "SHADOWED", "order": 4, "samples": samples}
            arrays = bake.prepare_bake(bpy.context.scene, objects, settings=settings).arrays
        finally:
            prt_addon.unregister()
        p, n, t, recv = arrays.positions, arrays.normals, arrays.triangles, arrays.receivers
        own, per_ray, skipped = [], [], 0
        for _ in range(repeats):
            c0 = time.process_time()
            res = bake_transfer(p, n, t, order=4, samples=samples, receivers=recv)
            per_ray.append((time.process_time() - c0) / max(res.stats.rays, 1))
            seconds, skipped = skip_test_seconds(p, n, t, recv, res.stats.ray_offset)
            own.append(seconds)
            assert skipped == res.stats.skipped_receivers
        own_s, ray_s = statistics.median(own), statistics.median(per_ray)
        saved, cast = skipped * samples * ray_s, res.stats.rays * ray_s
        rows.append({"scene": name, "vertices": p.shape[0], "receivers": recv.size, "skipped": skipped,
                     "own": own_s, "saved": saved, "share": own_s / saved if saved > 0 else float("inf"),
                     "of_bake": own_s / cast if cast > 0 else float("inf")})
    return rows
# --------------------------------------------------------------------------- (e) end to end


def e_scene(bpy, floor_cuts=315, sphere_segments=64):
    """The issue's shape: a flat-shaded grid floor (``floor_cuts``² quads, ~100k vertices whose
    normals do not split) under a smooth UV sphere; both selected, order 4, 256 samples."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=floor_cuts, y_subdivisions=floor_cuts, size=8.0)
    floor_ob = bpy.context.object
    bpy.ops.mesh.primitive_uv_sphere_add(segments=sphere_segments, ring_count=sphere_segments // 2,
                                         radius=1.0, location=(0.0, 0.0, 1.2))
    bpy.ops.object.shade_smooth()
    sphere = bpy.context.object
    for ob in (floor_ob, sphere):
        ob.select_set(True)
    return bpy.context.scene, [floor_ob, sphere]


def _timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def part_e_child(out_path, repeats, blend_dir, million_cuts, million_only="0"):
    """In a fresh process with bpy: the operator, its phases and raw embreex, interleaved; load
    and save of the saved scene; ``prepare_bake`` of a 1M-vertex grid and its parts."""
    import contextlib
    import io
    import json

    import bpy

    import prt_addon
    from prt_addon.blender import bake, scene_data

    repeats, million_cuts = int(repeats), int(million_cuts)
    prt_addon.register()
    result = {}
    if not int(million_only):  # part m: only the 1M-vertex prepare_bake below
        scene, objects = e_scene(bpy)
        scene.prt.order, scene.prt.samples, scene.prt.transfer = 4, 256, "SHADOWED"
        prepared = bake.prepare_bake(scene, objects)
        arrays = prepared.arrays
        p, n, t = arrays.positions, arrays.normals, arrays.triangles
        backend = EmbreeBackend(p[t] - 0.5 * (p.min(0) + p.max(0)))
        stats = type("Stats", (), {"ray_offset": RAY_OFFSET_REL * float(np.linalg.norm(
            p[np.unique(t.ravel())].max(0) - p[np.unique(t.ravel())].min(0)))})
        # The scene's default bake has distance shells (closest-hit queries, raw reference
        # ``hit_distance``); the comparison is the classic bake (shells = 1) against raw
        # occlusion. Both, interleaved in every repeat.
        default_shells = int(scene.prt.shells)
        runs = {default_shells: [], 1: []}
        for _ in range(repeats):
            for shells in runs:
                scene.prt.shells = shells
                c0 = time.process_time()  # every thread of the process: moves less with other jobs' load
                with contextlib.redirect_stdout(io.StringIO()):  # the operator's console progress
                    _, op_s = _timed(bpy.ops.prt.bake)
                op_cpu = time.process_time() - c0
                report = json.loads(scene.prt.last_bake)
                prep, prep_s = _timed(bake.prepare_bake, scene, objects)
                computed, compute_s = _timed(bake.compute_bake, prep)
                _, commit_s = _timed(bake.commit_bake, scene, prep, computed)
                cast = backend.occluded if shells == 1 else backend.hit_distance
                raw_s, raw_cpu, raw_rays = 0.0, 0.0, 0
                for o, d in rays_like_the_bake(p, n, t, 256, 0, stats):
                    t0, c0 = time.perf_counter(), time.process_time()
                    cast(o, d)
                    raw_s += time.perf_counter() - t0
                    raw_cpu += time.process_time() - c0
                    raw_rays += o.shape[0]
                rays = int(report["rays"])
                runs[shells].append({"op": op_s, "prepare": prep_s, "compute": compute_s, "commit": commit_s,
                                     "core": computed.seconds, "rays": rays, "raw_rate": raw_rays / raw_s,
                                     "op_rate": rays / op_s, "core_rate": rays / computed.seconds,
                                     "cpu_ratio": (raw_cpu / raw_rays) / (op_cpu / rays)})
        scene.prt.shells = default_shells
        result.update({"vertices": int(sum(len(o.data.vertices) for o in objects)), "triangles": int(len(t)),
                       "runs": runs[1], "shells": default_shells, "runs_shells": runs[default_shells]})
        # The CLI's inputs: this scene and a near-empty one (one cube, order 1, 1 sample, UNSHADOWED).
        if blend_dir:
            loads, saves = [], []
            path = os.path.join(blend_dir, "e.blend")
            bpy.ops.wm.save_as_mainfile(filepath=path, check_existing=False)
            for _ in range(3):
                _, s_load = _timed(bpy.ops.wm.open_mainfile, filepath=path, load_ui=False)
                _, s_save = _timed(bpy.ops.wm.save_as_mainfile, filepath=os.path.join(blend_dir, "copy.blend"),
                                   copy=True, check_existing=False)
                loads.append(s_load)
                saves.append(s_save)
            result["load"], result["save"] = statistics.median(loads), statistics.median(saves)
            bpy.ops.wm.read_factory_settings(use_empty=True)
            bpy.ops.mesh.primitive_cube_add()
            scene = bpy.context.scene
            scene.prt.order, scene.prt.samples, scene.prt.transfer = 1, 1, "UNSHADOWED"
            bpy.ops.wm.save_as_mainfile(filepath=os.path.join(blend_dir, "tiny.blend"), check_existing=False)
    # prepare_bake of a 1M-vertex flat grid (normals do not split), and its parts timed alone.
    if million_cuts:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.mesh.primitive_grid_add(x_subdivisions=million_cuts, y_subdivisions=million_cuts, size=20.0)
        grid = bpy.context.object
        scene = bpy.context.scene
        depsgraph = bake.depsgraph_of(scene)
        mesh = grid.evaluated_get(depsgraph).data
        matrix = np.array(grid.matrix_world)
        parts = {}

        def part(name, fn, *args):  # CPU time of the process: moves less with other jobs' load
            c0 = time.process_time()
            value, seconds = _timed(fn, *args)
            parts.setdefault(name, []).append(time.process_time() - c0)
            if name == "prepare_bake":
                parts.setdefault("prepare_bake wall", []).append(seconds)
            return value

        for _ in range(repeats):
            part("prepare_bake", bake.prepare_bake, scene, [grid])
            part("validate_receiver", scene_data.validate_receiver, grid, depsgraph)
            co = part("mesh_positions", scene_data.mesh_positions, mesh)
            verts = part("corner_verts", scene_data.corner_verts, mesh)
            if hasattr(scene_data, "triangle_corners"):  # this branch
                part("triangle_corners", scene_data.triangle_corners, mesh, co, verts)
                rows = part("mesh_rows (with triangle_corners)", scene_data.mesh_rows, mesh, co, verts)
                part("mesh_hash", scene_data.mesh_hash, mesh, co, verts)
            else:  # before: mesh_rows reads everything itself
                part("loop_triangles.loops", scene_data._get, mesh.loop_triangles, "loops", 3, np.int32)
                rows = part("mesh_rows (with the reads)", scene_data.mesh_rows, mesh)
                part("mesh_hash", scene_data.mesh_hash, mesh)
            part("to_world", scene_data.to_world, rows, matrix)
            part("extract (all reads, rows, to_world, hash)", scene_data.extract, depsgraph, [grid])
            part("occluder_hash (staleness)", scene_data.occluder_hash, depsgraph)
        result["million"] = {"vertices": len(grid.data.vertices), "domain": grid.data.normals_domain,
                             "stored": rows.domain, "parts": {k: statistics.median(v) for k, v in parts.items()}}
    with open(out_path, "w") as fh:
        json.dump(result, fh)


def _run_child(root, args):
    """``part_e_child`` in a fresh interpreter with the ``prt_addon`` of ``root``."""
    code = ("import sys; sys.path[:0] = [{!r}, {!r}, {!r}]; import bench_bake; bench_bake.part_e_child(*sys.argv[1:])"
            .format(root, ROOT, os.path.join(ROOT, "scripts")))
    subprocess.run([sys.executable, "-c", code, *args], check=True, stdout=subprocess.DEVNULL)


def _wall(cmd, repeats):
    """Median wall time of a subprocess (process start included)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def part_e(repeats=3, compare_root=None, million_cuts=999, million_only=False):
    """(e) end to end: ``bpy.ops.prt.bake()`` and its phases against raw embreex on the same rays
    (in a child process with bpy), then ``scripts/bake.py`` as a subprocess. ``compare_root``: a
    checkout (or ``git archive``) of another version whose ``prt_addon`` runs the same child
    right after, for before/after figures in one run."""
    import json
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, root in (("this", ROOT), ("compare", compare_root)):
            if root is None:
                continue
            path = os.path.join(tmp, f"{label}.json")
            _run_child(os.path.abspath(root), [path, str(repeats), tmp if label == "this" and not million_only else "",
                                               str(million_cuts), str(int(million_only))])
            with open(path) as fh:
                out[label] = json.load(fh)
        if million_only:
            return out
        cli = [sys.executable, os.path.join(ROOT, "scripts", "bake.py")]
        summary = os.path.join(tmp, "summary.json")
        out["cli"] = {
            "python": _wall([sys.executable, "-c", "pass"], repeats),
            "import_bpy": _wall([sys.executable, "-c", "import bpy"], repeats),
            "tiny": _wall(cli + [os.path.join(tmp, "tiny.blend"), "-o", os.path.join(tmp, "out")], repeats),
            "scene": _wall(cli + [os.path.join(tmp, "e.blend"), "-o", os.path.join(tmp, "out"),
                                  "--json", summary], repeats),
        }
        with open(summary) as fh:
            files = json.load(fh)["files"][0]
        out["cli"]["file_seconds"] = files["seconds"]
        out["cli"]["bake_seconds"] = sum(o["seconds"] for o in files["objects"])
    return out


def _print_e(e, repeats):
    def med(result, key):
        return statistics.median(r[key] for r in result["runs"])

    for label, both in ((k, e[k]) for k in ("this", "compare") if k in e):
        tagged = [("", "runs", "occluded", "≥ 85 %")] if both.get("runs") else []
        if both.get("runs_shells"):
            tagged.append((f", {both['shells']} shells", "runs_shells", "closest-hit `hit_distance`", ""))
        for extra, key, query, target in tagged:
            tag = ("(e" if label == "this" else "(e, compare") + extra + ")"
            result = {"runs": both[key]}
            raw = med(result, "raw_rate")
            ratios = [r["op_rate"] / r["raw_rate"] for r in result["runs"]]
            print(f"| {tag} scene | {both['vertices']} vertices, {both['triangles']} triangles,"
                  f" {result['runs'][0]['rays'] / 1e6:.1f} M rays, order 4, 256 samples | ~100k vertices |")
            print(f"| {tag} `bpy.ops.prt.bake()` (median of {repeats}) | {med(result, 'op'):.3f} s,"
                  f" {med(result, 'op_rate') / 1e6:.2f} Mrays/s | |")
            print(f"| {tag} phases: prepare / compute (core) / commit | {med(result, 'prepare'):.3f} /"
                  f" {med(result, 'compute'):.3f} ({med(result, 'core'):.3f}) / {med(result, 'commit'):.3f} s | |")
            print(f"| {tag} raw embreex {query}, same rays | {raw / 1e6:.2f} Mrays/s | |")
            print(f"| {tag} operator / raw (runs {', '.join(f'{r:.0%}' for r in ratios)}) |"
                  f" **{statistics.median(ratios):.0%}** | {target} |")
            print(f"| {tag} CPU time per ray, raw / operator (load-independent) | {med(result, 'cpu_ratio'):.0%} | |")
            print(f"| {tag} core (compute_bake's rays/s) / raw | {med(result, 'core_rate') / raw:.0%} | |")
        result = both
        million = result.get("million")
        if million:
            tag = "(m)" if label == "this" else "(m, compare)"
            parts = million["parts"]
            total = parts.pop("prepare_bake")
            wall = parts.pop("prepare_bake wall", float("nan"))
            per_m = total / (million["vertices"] / 1e6)
            print(f"| {tag} `prepare_bake`, {million['vertices'] / 1e6:.2f} M-vertex grid ({million['domain']}"
                  f" normals, stored {million['stored']}), CPU time (median of {repeats}) | **{total:.3f} s**"
                  f" ({per_m:.3f} s per M vertices; wall {wall:.3f} s) | ≤ 0.3 s per M |")
            print(f"| {tag} its parts, each timed alone (CPU) | "
                  f"{', '.join(f'{k} {v * 1e3:.0f} ms' for k, v in parts.items())} | |")
    if "cli" not in e:
        return
    cli = e["cli"]
    print(f"| (e) CLI `scripts/bake.py` on the scene, process start included | {cli['scene']:.2f} s"
          f" (file {cli['file_seconds']:.2f} s: open, bake {cli['bake_seconds']:.2f} s, save) | |")
    print(f"| (e) CLI fixed costs: near-empty bake (one cube, UNSHADOWED, order 1) | {cli['tiny']:.2f} s | |")
    print(f"| (e) of which: Python start / `import bpy` (with start) | {cli['python']:.2f} s /"
          f" {cli['import_bpy']:.2f} s | |")
    this = e["this"]
    if "load" in this:
        print(f"| (e) open / save of the scene's .blend (in process) | {this['load']:.3f} s /"
              f" {this['save']:.3f} s | |")


# --------------------------------------------------------------------------- report


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default="abc", help="which parts to run (any of a, b, c, e, k, m, s)")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repeats for part a")
    ap.add_argument("--child-c", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--compare-root", metavar="DIR",
                    help="part e: also run the child with the prt_addon of DIR (e.g. a git archive of main)")
    ap.add_argument("--million-cuts", type=int, default=999,
                    help="part e: grid subdivisions of the prepare_bake timing (999: 1M vertices; 0: skip)")
    args = ap.parse_args(argv)
    if args.child_c:
        part_c_child()
        return
    print(f"command: {os.path.relpath(sys.executable)} scripts/bench_bake.py --parts {args.parts}"
          f" --repeats {args.repeats}"
          + (f" --million-cuts {args.million_cuts}" + (f" --compare-root {args.compare_root}" if args.compare_root else "")
             if "e" in args.parts or "m" in args.parts else "")
          + f"  (cpu_count={os.cpu_count()},"
          f" load average {os.getloadavg()[0]:.2f} at the start)\n")
    print("| measurement | value | target |")
    print("| --- | --- | --- |")
    if "a" in args.parts:
        a = part_a(args.repeats)
        print(f"| (a) scene | {a['vertices']} vertices, {a['triangles']} triangles, {a['rays'] / 1e6:.1f} M rays"
              f" ({a['skipped']} receivers skipped), {a['threads']} threads | ~100k vertices |")
        print(f"| (a) bake throughput (median of {args.repeats}) | {a['bake_rate'] / 1e6:.2f} Mrays/s | |")
        print(f"| (a) raw embreex occluded, same rays | {a['raw_rate'] / 1e6:.2f} Mrays/s | |")
        print(f"| (a) bake / raw (median; runs {', '.join(f'{r:.0%}' for r in a['ratios'])}) | "
              f"**{a['ratio']:.0%}** | ≥ 80 % |")
        print(f"| (a) CPU time per ray, raw / bake (load-independent) | {a['cpu_ratio']:.0%} | |")
    if "b" in args.parts:
        for c, seed_rms, ours_rms, gain in part_b():
            print(f"| (b) RMS error at {c} rays/receiver: naive / this bake | {seed_rms:.2e} / {ours_rms:.2e}"
                  f" = **{gain:.1f}×** | ≥ 3× |")
    if "c" in args.parts:
        c = part_c()
        print(f"| (c) {c['vertices'] / 1e6:.2f} M-vertex order-4 256-sample bake | {c['rays'] / 1e6:.0f} M rays in"
              f" {c['seconds']:.1f} s | |")
        print(f"| (c) peak RSS (chunk bound {c['bound'] / 2**20:.0f} MiB) | **{c['rss'] / 2**30:.2f} GiB** | < 2 GB |")
        print(f"| (c) longest gap between progress calls | {c['gap']:.2f} s | ≤ 0.25 s |")
        print(f"| (c) cancel (at one third) to BakeCancelled | {c['latency']:.2f} s | ≤ 0.5 s |")
    if "s" in args.parts:
        sp = part_s_spheres(args.repeats)
        print(f"| (s) lone {sp['vertices']}-vertex sphere, order 4, 1024 samples ({sp['rays']['lone']} rays)"
              f" | {sp['lone']:.2f} s | |")
        print(f"| (s) the same receivers beside a second sphere ({sp['rays']['pair'] / 1e6:.1f} M rays)"
              f" | {sp['pair']:.2f} s | |")
        print(f"| (s) lone / beside a second (median of {args.repeats}) | **{sp['ratio']:.2f}** | < 0.2 |")
        for r in part_s_scenes(args.repeats):
            print(f"| (s) {r['scene']}: {r['vertices']} vertices, {r['skipped']} of {r['receivers']} receivers"
                  f" skipped; skip test / ray time saved (CPU) | {r['own'] * 1e3:.2f} ms / {r['saved'] * 1e3:.2f} ms"
                  f" = **{r['share']:.1%}** ({r['of_bake']:.1%} of the bake's own ray time) | ≤ 10 % |")
        print(f"| (s) load average at the end | {os.getloadavg()[0]:.2f} | |")
    if "k" in args.parts:
        k = part_k(args.repeats)
        print(f"| (k) {k['shells']}-shell bake, {k['vertices']} vertices, {k['rays'] / 1e6:.1f} M rays (median of"
              f" {args.repeats}) | {k['bake_rate'] / 1e6:.2f} Mrays/s | |")
        print(f"| (k) raw embreex intersect with distance, same rays | {k['raw_rate'] / 1e6:.2f} Mrays/s | |")
        print(f"| (k) shells bake / raw intersect (median; runs {', '.join(f'{r:.0%}' for r in k['ratios'])}) | "
              f"**{k['ratio']:.0%}** | ≥ 85 % |")
        print(f"| (k) CPU time per ray, raw intersect / shells bake (load-independent) | {k['cpu_ratio']:.0%} | |")
    if "e" in args.parts or "m" in args.parts:
        _print_e(part_e(args.repeats, args.compare_root, args.million_cuts, million_only="e" not in args.parts),
                 args.repeats)


if __name__ == "__main__":
    main()
