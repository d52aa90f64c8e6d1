"""How responsive the UI stays: the modal bake, and the panel's warnings on every redraw.

    .venv/bin/python scripts/bench_modal_bake.py [--cuts 150] [--samples 128] [--repeats 3]

Bakes one scene (a grid floor with ``cuts``² quads under a subdivided Suzanne and a sphere)
``repeats`` times each way and prints medians:

* blocking: ``bake_objects`` called directly (what ``prt.bake`` does from a script);
* modal: ``jobs.BakeJob`` driven the way the operator is: ``start()`` in invoke (reads the
  scene: ``prepare_bake`` on the main thread, then starts the worker), then one ``step()`` per
  timer event, ``TIMER_SECONDS`` of idle main thread in between (where Blender would redraw and
  handle input) while the worker casts the rays; the last ``step()`` writes (``commit_bake``).
  Reported: how long invoke, a timer event during the rays and the final (writing) event hold
  the main thread, that hold summed against the blocking bake, and the wall time against it.
* panel: ``warnings.collect`` (every check, what a redraw would cost without the cache) against
  ``warnings.cached`` when nothing changed (what a redraw costs), on the baked scene.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for path in (HERE, ROOT):
    if path not in sys.path:
        sys.path.insert(0, path)

import bpy  # noqa: E402

import scenes  # noqa: E402


def build(cuts):
    scene = scenes.reset()
    scenes.zero_world(scene)
    floor = scenes.add_grid(scene, "Floor", 6.0, cuts)
    monkey = scenes.add_suzanne(scene, "Suzanne", (0.0, 0.0, 0.8), subdivisions=2)
    sphere = scenes.add_sphere(scene, "Sphere", 0.5, (1.5, 0.5, 0.6), segments=48, rings=24)
    scenes.add_point_light(scene, "Light", (1.0, -1.0, 3.0), 0.4, 800.0)
    bpy.context.view_layer.update()
    return scene, [floor, monkey, sphere]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cuts", type=int, default=150)
    p.add_argument("--samples", type=int, default=128)
    p.add_argument("--order", type=int, default=4)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)

    scene, objects = build(args.cuts)
    import prt_addon
    from prt_addon.blender import bake, jobs, operators

    prt_addon.register()
    try:
        scene.prt.samples, scene.prt.order = args.samples, args.order
        vertices = sum(len(ob.data.vertices) for ob in objects)
        blocking = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            bake.bake_objects(scene, objects)
            blocking.append(time.perf_counter() - t0)
        invoke, polls, commit, held, wall, counts = [], [], [], [], [], []
        for _ in range(args.repeats):
            job = jobs.BakeJob(scene, objects)
            t0 = time.perf_counter()
            job.start()
            durations = [time.perf_counter() - t0]
            while True:
                time.sleep(operators.TIMER_SECONDS)
                s0 = time.perf_counter()
                done = job.step()
                durations.append(time.perf_counter() - s0)
                if done:
                    break
            wall.append(time.perf_counter() - t0)
            if job.error or job.cancelled:
                raise SystemExit(f"error: the modal bake did not finish: {job.error}")
            invoke.append(durations[0])
            polls.append(statistics.median(durations[1:-1]) if len(durations) > 2 else 0.0)
            commit.append(durations[-1])
            held.append(sum(durations))
            counts.append(len(durations) - 1)
        from prt_addon.blender import warnings

        bpy.context.view_layer.update()
        full, reuse = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            warnings.collect(scene)
            full.append(time.perf_counter() - t0)
        warnings.invalidate()
        warnings.cached(scene)
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            warnings.cached(scene)
            reuse.append(time.perf_counter() - t0)
    finally:
        prt_addon.unregister()

    block = statistics.median(blocking)
    print(f"scene: {vertices} vertices, order {args.order}, {args.samples} samples, "
          f"{args.repeats} runs each (medians); timer every {operators.TIMER_SECONDS * 1000:.0f} ms")
    print("| path | figure | value |")
    print("|---|---|---|")
    print(f"| blocking | bake time | {block:.3f} s |")
    print(f"| modal | timer events | {statistics.median(counts):.0f} |")
    print(f"| modal | invoke (prepare_bake, start the worker) holds the main thread | {1000 * statistics.median(invoke):.0f} ms |")
    print(f"| modal | a timer event while the worker casts rays holds it | {1000 * statistics.median(polls):.3f} ms |")
    print(f"| modal | the last timer event (commit_bake) holds it | {1000 * statistics.median(commit):.0f} ms |")
    print(f"| modal | main-thread hold, summed / blocking time | {statistics.median(held) / block:.3f} |")
    print(f"| modal | wall time / blocking time | {statistics.median(wall) / block:.3f} |")
    print(f"| panel | all warning checks (no cache) | {1000 * statistics.median(full):.1f} ms |")
    print(f"| panel | warnings per redraw, nothing changed | {1000 * statistics.median(reuse):.2f} ms |")
    print(f"command: .venv/bin/python scripts/bench_modal_bake.py --cuts {args.cuts} "
          f"--samples {args.samples} --order {args.order} --repeats {args.repeats}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
