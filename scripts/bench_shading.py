"""Benchmark the per-update cost of the PRT preview (issue 4 speed targets).

* DISTANT model, 4 Point lights, order 4: Python time per update — the core projection alone,
  and the whole handler update (signatures, light collection, projection per baked object,
  socket writes) on a scene with one baked object. Target ≤ 1 ms.
* CPU preview of a 100k-vertex object at order 4 (``core.shading.shade``), 1 and 4 LOCAL lights
  plus the World. Target ≤ 30 ms.

Run: ``.venv/bin/python scripts/bench_shading.py [--repeat N]``. Prints medians over N runs.
"""

import argparse
import os
import statistics
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from prt_addon.core import lights, sh, shading  # noqa: E402


def median_ms(fn, repeat):
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(1000.0 * (time.perf_counter() - t))
    return statistics.median(times)


def four_lights():
    return [lights.SphereLight((1.0 + k, 0.5 * k, 2.0), radius=0.1 * (k + 1), power=100.0 * (k + 1),
                               color=(1.0, 0.9, 0.8)) for k in range(4)]


def bench_core(repeat):
    rows = []
    spheres = four_lights()
    world = lights.world_sh((0.1, 0.1, 0.1), 1.0, 4)
    rows.append(("DISTANT projection, 4 lights, order 4 (core)",
                 median_ms(lambda: lights.project_distant(4, spheres, (), world, center=(0, 0, 0)), repeat), 1.0))
    n = 100_000
    rng = np.random.default_rng(0)
    pos = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), np.zeros(n)])
    normals = np.tile([0.0, 0.0, 1.0], (n, 1)) + rng.normal(size=(n, 3)) * 0.2
    t = sh.clamped_cosine_coeffs(normals, 4).astype(np.float32)
    albedo = np.full((n, 3), 0.8)
    for k in (1, 4):
        rows.append((f"CPU preview, 100k vertices, order 4, {k} LOCAL light(s) + World",
                     median_ms(lambda: shading.shade(t, albedo, positions=pos, spheres=spheres[:k], distant=world),
                               repeat), 30.0))
    rows.append(("CPU preview, 100k vertices, order 4, DISTANT (all lights projected)",
                 median_ms(lambda: shading.shade(t, albedo, distant=world), repeat), 30.0))
    return rows


def bench_handler(repeat):
    import bpy

    import prt_addon
    from prt_addon.blender import handlers, layout

    bpy.ops.wm.read_factory_settings(use_empty=True)
    prt_addon.register()
    try:
        scene = bpy.context.scene
        scene.prt.light_model = "DISTANT"
        bpy.ops.mesh.primitive_grid_add(x_subdivisions=20, y_subdivisions=20, size=4)
        ob = bpy.context.active_object
        n = len(ob.data.vertices)
        layout.write_transfer(ob.data, sh.clamped_cosine_coeffs(np.tile([0, 0, 1.0], (n, 1)), 4),
                              {"order": 4, "domain": "POINT"})
        lamps = []
        for k in range(4):
            bpy.ops.object.light_add(type="POINT", location=(1.0 + k, 0.5 * k, 2.0))
            lamps.append(bpy.context.active_object)
        scene.prt.preview = True
        bpy.context.view_layer.update()
        state = {"z": 2.0}

        def handler_only():
            state["z"] += 1e-3
            lamps[0].location.z = state["z"]
            lamps[0].matrix_world.translation.z = state["z"]
            t = time.perf_counter()
            handlers.sync(scene)
            return 1000.0 * (time.perf_counter() - t)

        for _ in range(3):
            handler_only()
        per = [handler_only() for _ in range(repeat)]
        assert handlers.stats["writes"] > 0
        return [("DISTANT handler update, 4 lights, order 4, 1 object (Python)", statistics.median(per), 1.0)]
    finally:
        prt_addon.unregister()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=30)
    parser.add_argument("--no-blender", action="store_true", help="skip the bpy handler benchmark")
    args = parser.parse_args(argv)
    rows = bench_core(args.repeat)
    if not args.no_blender:
        rows += bench_handler(args.repeat)
    width = max(len(r[0]) for r in rows)
    print(f"{'case':<{width}}  median ms  target ms  ok")
    for name, ms, target in rows:
        print(f"{name:<{width}}  {ms:9.3f}  {target:9.1f}  {'yes' if ms <= target else 'NO'}")
    print(f"\n(command: .venv/bin/python scripts/bench_shading.py --repeat {args.repeat})")


if __name__ == "__main__":
    main()
