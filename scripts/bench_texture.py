"""Benchmark the Image Textures target (issue 13): texel throughput against raw embreex on the same
rays, the phases' times, peak memory, progress intervals and cancel latency.

The scene is the agreement test's: a 4-vertex 4 m plane under a unit cube (``tests/test_texture_target.py``),
(or, ``--occluder suzanne``, a 3-times subdivided Suzanne), baked SHADOWED at ``--order`` with ``--samples`` rays per texel into a ``--size``² texture through
``bake.prepare_bake`` / ``compute_bake`` / ``commit_bake``. Raw embreex casts the same rays
(``bench_bake.rays_like_the_bake`` on the texel rows, 64k-ray calls on the default backend, all
cores) in the same run; medians of ``--repeats``. Peak memory is ``ru_maxrss`` of this process:
``bake_peak_rss_mb`` once the first bake is written (prepare, rays, image: Blender included), and
``peak_rss_mb`` at the end (the raw-embreex reference and the cancel run too).

    python scripts/bench_texture.py --size 1024 --order 4 --samples 64 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import threading
import time
from types import SimpleNamespace

HERE = os.path.dirname(os.path.abspath(__file__))
for _p in (HERE, os.path.dirname(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import prt_addon  # noqa: E402
from bench_bake import rays_like_the_bake  # noqa: E402
from prt_addon.blender import bake as prt_bake  # noqa: E402
from prt_addon.core.rays import EmbreeBackend  # noqa: E402
from prt_addon.core.transfer import RAY_OFFSET_REL, BakeCancelled  # noqa: E402
import scenes  # noqa: E402
from tests.test_texture_target import plane_and_cube  # noqa: E402


def run(size, order, samples, repeats, occluder="cube") -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    prt_addon.register()
    scene = bpy.context.scene
    plane = plane_and_cube(scene, cube_height=0.75, cube=occluder == "cube")
    if occluder == "suzanne":  # a heavier occluder (62k triangles), where a ray costs embree more
        scenes.add_suzanne(scene, "Suzanne", (0.0, 0.0, 0.8), subdivisions=3)
    config = {"order": order, "samples": samples, "transfer": "SHADOWED", "shells": 1, "target": "TEXTURE",
              "texture_size": size, "uv_map": ""}
    rows = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        prepared = prt_bake.prepare_bake(scene, [plane], settings=config)
        t_prepare = time.perf_counter() - t0
        stamps = []
        computed = prt_bake.compute_bake(prepared, progress=lambda f, r: stamps.append(time.perf_counter()))
        part = computed.parts[0]
        t0 = time.perf_counter()
        prt_bake.commit_bake(scene, prepared, computed)
        t_commit = time.perf_counter() - t0
        bake_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # before the reference rays
        arrays = prepared.arrays
        p, n, t = arrays.positions, arrays.normals, arrays.triangles
        used = np.union1d(np.unique(t.ravel()), arrays.receivers)  # the bake's frame: triangles and receivers
        lo, hi = p[used].min(axis=0), p[used].max(axis=0)
        backend = EmbreeBackend(p[t] - 0.5 * (lo + hi))
        stats = SimpleNamespace(ray_offset=RAY_OFFSET_REL * float(np.linalg.norm(hi - lo)))
        raw_s = raw_rays = 0
        for o, d in rays_like_the_bake(p, n, t, samples, 0, stats, ids=arrays.receivers):
            t1 = time.perf_counter()
            backend.occluded(o, d)
            raw_s += time.perf_counter() - t1
            raw_rays += o.shape[0]
        backend.close()
        gaps = [b - a for a, b in zip(stamps, stamps[1:])]
        rows.append({"prepare_s": t_prepare, "compute_s": part.seconds, "commit_s": t_commit,
                     "rays": part.rays, "texels": int(len(arrays.receivers)), "skipped": part.skipped,
                     "bake_rate": part.rays / part.seconds, "raw_rate": raw_rays / raw_s,
                     "max_progress_gap_s": max(gaps) if gaps else 0.0, "bake_peak_rss_mb": bake_peak})
    # Cancel latency: Esc one second into the compute.
    prepared = prt_bake.prepare_bake(scene, [plane], settings=config)
    asked = []
    timer = threading.Timer(1.0, lambda: asked.append(time.perf_counter()))
    timer.start()
    try:
        prt_bake.compute_bake(prepared, cancel=lambda: bool(asked))
        cancel_s = float("nan")  # finished before the cancel
    except BakeCancelled:
        cancel_s = time.perf_counter() - asked[0]
    timer.cancel()
    out = {key: statistics.median(r[key] for r in rows) for key in rows[0]}
    out.update(ratio=statistics.median(r["bake_rate"] / r["raw_rate"] for r in rows), cancel_s=cancel_s,
               peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
               size=size, order=order, samples=samples, repeats=repeats, occluder=occluder,
               triangles=int(len(prepared.arrays.triangles)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--order", type=int, default=4)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--occluder", choices=("cube", "suzanne"), default="cube")
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    out = run(args.size, args.order, args.samples, args.repeats, args.occluder)
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
