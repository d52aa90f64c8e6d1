"""Benchmark the transfer bake: throughput vs raw embreex, sample efficiency, memory, skip test.

Run from the repository root::

    .venv/bin/python scripts/bench_bake.py            # all three parts
    .venv/bin/python scripts/bench_bake.py --parts a  # throughput only (a, b, c or any mix)
    .venv/bin/python scripts/bench_bake.py --parts s  # the skip test (needs the bpy module)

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
    order 4, 256 samples, shadowed) the skip test's own time (``skip.HemisphereTest`` built and
    queried as the bake does) against the ray time it saves (receivers skipped × samples × the
    bake's own seconds per ray on that scene) and against the bake's ray time. Medians of
    ``--repeats`` runs.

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


def rays_like_the_bake(p, n, t, samples, seed, stats, chunk=1 << 18):
    """Yield (origins, dirs) float32 chunks: the rays ``bake_transfer`` casts (same recipe)."""
    used = np.unique(t.ravel())
    lo, hi = p[used].min(axis=0), p[used].max(axis=0)
    centre = 0.5 * (lo + hi)
    eps = RAY_OFFSET_REL * float(np.linalg.norm(hi - lo))
    assert math.isclose(eps, stats.ray_offset)
    dirset = sampling.DirectionSet(samples, sampling.shift_levels(samples, 4))
    ids = np.arange(p.shape[0])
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


def skip_test_seconds(p, n, t, recv, eps):
    """The bake's skip test on its own: built over the triangle vertices, queried per block."""
    used = np.zeros(p.shape[0], dtype=bool)
    used[t.ravel()] = True
    used[recv] = True
    centre = 0.5 * (p[used].min(axis=0) + p[used].max(axis=0))
    unit = n / np.where(np.linalg.norm(n, axis=1) > 0, np.linalg.norm(n, axis=1), 1.0)[:, None]
    ok = recv[np.any(n[recv] != 0.0, axis=1)]
    t0 = time.perf_counter()
    test = skip.HemisphereTest(p - centre, t, lambda: None)
    skipped = 0
    for s in range(0, ok.size, transfer.SKIP_BLOCK):
        ids = ok[s : s + transfer.SKIP_BLOCK]
        skipped += int(test.empty(p[ids] - centre, unit[ids], 0.5 * eps, ids).sum())
    return time.perf_counter() - t0, skipped


def part_s_scenes(repeats=3, samples=256):
    """Per report scene: the skip test's seconds and the ray seconds it saves (medians)."""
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
            res = bake_transfer(p, n, t, order=4, samples=samples, receivers=recv)
            per_ray.append(res.stats.seconds / max(res.stats.rays, 1))
            seconds, skipped = skip_test_seconds(p, n, t, recv, res.stats.ray_offset)
            own.append(seconds)
            assert skipped == res.stats.skipped_receivers
        own_s, ray_s = statistics.median(own), statistics.median(per_ray)
        saved, cast = skipped * samples * ray_s, res.stats.rays * ray_s
        rows.append({"scene": name, "vertices": p.shape[0], "receivers": recv.size, "skipped": skipped,
                     "own": own_s, "saved": saved, "share": own_s / saved if saved > 0 else float("inf"),
                     "of_bake": own_s / cast if cast > 0 else float("inf")})
    return rows


# --------------------------------------------------------------------------- report


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default="abc", help="which parts to run (any of a, b, c, s)")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repeats for part a")
    ap.add_argument("--child-c", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child_c:
        part_c_child()
        return
    print(f"command: {os.path.relpath(sys.executable)} scripts/bench_bake.py --parts {args.parts}"
          f" --repeats {args.repeats}  (cpu_count={os.cpu_count()},"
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
                  f" skipped; skip test / ray time saved | {r['own'] * 1e3:.1f} ms / {r['saved'] * 1e3:.0f} ms"
                  f" = **{r['share']:.1%}** ({r['of_bake']:.1%} of the bake's own ray time) | ≤ 10 % |")
        print(f"| (s) load average at the end | {os.getloadavg()[0]:.2f} | |")


if __name__ == "__main__":
    main()
