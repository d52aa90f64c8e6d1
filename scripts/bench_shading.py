"""Benchmark the per-update cost of the PRT preview (issue 4 speed targets).

* DISTANT model, 4 Point lights, order 4: Python time per update — the core projection alone,
  and the whole handler update (signatures, light collection, projection per baked object,
  socket writes) on a scene with one baked object. Target ≤ 1 ms.
* CPU preview of a 100k-vertex object at order 4 (``core.shading.shade``), 1 and 4 LOCAL lights
  plus the World. Target ≤ 30 ms.
* CPU preview end to end (``--e2e``, issue 16 item 6): a floor of 10k / 100k / 1M vertices at
  order 4 with *CPU Preview* on, 1 LOCAL Point light + World; one light move = set the location,
  ``view_layer.update()`` (the depsgraph handler reads, shades and writes ``prt_shaded``). Large
  meshes finish over ``bpy.app.timers`` steps in the UI; headless the handler blocks, so the
  figure is the whole update. The longest single step (``handlers.stats["max_step_ms"]``) is
  what a viewport would stall for. Target ≤ 30 ms at 100k.
* ``--bounce``: near-light bounces on a 10 660-vertex open box, end to end per light change
  through ``view_layer.update()``. Target ≤ 5 ms for the bounce.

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
sys.path.insert(0, os.path.join(ROOT, "scripts"))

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


def _e2e_scene(bpy, n_side):
    from prt_addon.blender import layout

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.prt.light_model = "LOCAL"
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=n_side - 1, y_subdivisions=n_side - 1, size=10)
    ob = bpy.context.active_object
    n = len(ob.data.vertices)
    rng = np.random.default_rng(0)
    normals = np.tile([0.0, 0.0, 1.0], (n, 1)) + rng.normal(size=(n, 3)) * 0.2
    layout.write_transfer(ob.data, sh.clamped_cosine_coeffs(normals, 4), {"order": 4, "domain": "POINT"})
    mat = bpy.data.materials.new("Paint")
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.8, 0.5, 0.3, 1.0)
    ob.data.materials.append(mat)
    bpy.ops.object.light_add(type="POINT", location=(1.0, 0.5, 2.0))
    lamp = bpy.context.active_object
    lamp.data.energy = 300.0
    world = bpy.data.worlds.new("W")
    scene.world = world
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.1, 0.1, 0.1, 1.0)
    scene.prt.cpu_preview = True
    scene.prt.preview = True
    bpy.context.view_layer.update()
    return scene, ob, lamp, n


def bench_end_to_end(repeat, sides=(100, 316, 1000)):
    """Per size: the light move end to end (blocking, as headless), the core shading of the same
    object alone (``core.shading.shade`` through ``cpu_preview``), and with timers on the
    longest single step (the handler's share plus each ``bpy.app.timers`` step, run by hand:
    background Blender runs no timers)."""
    import bpy

    import prt_addon
    from prt_addon.blender import cpu_preview, layout, scene_lights

    rows = []
    for side in sides:
        prt_addon.register()
        try:
            scene, ob, lamp, n = _e2e_scene(bpy, side)
            state = {"x": 1.0}

            def move():
                state["x"] += 1e-3
                lamp.location.x = state["x"]
                bpy.context.view_layer.update()

            runs = max(3, repeat if n <= 200_000 else repeat // 6)
            end_to_end = median_ms(move, runs)
            assert cpu_preview.stats["writes"] >= runs
            transfer, _ = layout.read_transfer(ob.data)
            light_set = scene_lights.collect(scene, 4)
            spheres, distant, window, m = cpu_preview._inputs(scene, ob, light_set, None)
            positions = cpu_preview._local_positions(ob, "POINT") @ m[:3, :3].T + m[:3, 3]
            core = median_ms(lambda: cpu_preview._irradiance(transfer, positions, spheres, distant, window),
                             runs)
            cpu_preview.use_timers = True
            steps, totals = [], []
            try:
                for _ in range(runs):
                    cpu_preview.stats["max_step_ms"] = 0.0
                    t = time.perf_counter()
                    move()
                    while cpu_preview._timer_step() is not None:
                        pass
                    totals.append(1000.0 * (time.perf_counter() - t))
                    steps.append(cpu_preview.stats["max_step_ms"])
                first = []  # after an undo or load (forget): the mesh is read again, in steps too
                for _ in range(3):
                    cpu_preview.forget()
                    cpu_preview.stats["max_step_ms"] = 0.0
                    move()
                    while cpu_preview._timer_step() is not None:
                        pass
                    first.append(cpu_preview.stats["max_step_ms"])
            finally:
                cpu_preview.use_timers = None
            label = f"{round(n / 1000)}k" if n < 1_000_000 else f"{n / 1e6:.1f}M"
            head = f"CPU preview, {label} vertices, order 4, 1 LOCAL light + World"
            target = 30.0 if 50_000 <= n <= 200_000 else float("inf")
            rows.append((f"{head}: end to end (light move → view_layer.update)", end_to_end, target))
            rows.append((f"{head}: core shading alone", core, target))
            rows.append((f"{head}: with timers, longest step", statistics.median(steps), 50.0))
            rows.append((f"{head}: with timers, until written", statistics.median(totals), float("inf")))
            rows.append((f"{head}: with timers, longest step after undo/load (reads the mesh)",
                         statistics.median(first), 50.0))
        finally:
            prt_addon.unregister()
    return rows


def bench_bounce(repeat, cuts=64, samples=128):
    """Near-light bounces (issue 12): the open box (``cuts`` → 10 660 vertices at 64), an
    INTERREFLECTED bake at order 6 with 3 shells and 8 bounces, the LOCAL preview on. Per light
    change, medians of ``view_layer.update()`` end to end (handler included) with and without the
    bounce write, the write alone, and an update where nothing moved. Target ≤ 5 ms for the bounce."""
    import bpy

    import prt_addon
    import scenes
    from prt_addon.blender import bake, bounce_preview

    prt_addon.register()
    try:
        spec = scenes.open_box_scene(floor_cuts=cuts, wall_cuts=(cuts, cuts // 2))
        scene = bpy.context.scene
        objs = [bpy.data.objects[n] for n in spec.receivers]
        vertices = sum(len(o.data.vertices) for o in objs)
        config = {"transfer": "INTERREFLECTED", "order": 6, "samples": samples, "bounces": 8, "seed": 0}
        prepared = bake.prepare_bake(scene, objs, settings=config)
        prepared.settings["shells"] = 3
        t0 = time.perf_counter()
        computed = bake.compute_bake(prepared)
        t1 = time.perf_counter()
        bake.commit_bake(scene, prepared, computed)
        t2 = time.perf_counter()
        group = scene[bounce_preview.SCENE_KEY]
        op = group[list(group.keys())[0]]
        scene_bytes = sum(len(op[k]) * 4 for k in op.keys() if hasattr(op[k], "__len__"))
        mesh_bytes = sum(8 * len(o.data[bounce_preview.MESH_KEY]["idx"]) for o in objs)
        scene.prt.preview = True
        bpy.context.view_layer.update()
        light = bpy.data.objects[spec.light]
        state = {"x": 0.5}

        def change():
            state["x"] = -state["x"] * 0.999
            light.location.x = state["x"]
            t = time.perf_counter()
            bpy.context.view_layer.update()
            return 1000.0 * (time.perf_counter() - t)

        def medians(n):
            for _ in range(3):
                change()
            ms, bounce_ms, cpu_ms = [], [], []
            for _ in range(n):
                ms.append(change())
                bounce_ms.append(bounce_preview.stats["last_ms"])
                cpu_ms.append(bounce_preview.stats["last_cpu_ms"])
            return statistics.median(ms), statistics.median(bounce_ms), statistics.median(cpu_ms)

        full, write_ms, write_cpu = medians(repeat)
        real = bounce_preview.write
        bounce_preview.write = lambda *a, **k: 0
        try:
            without = medians(repeat)[0]
        finally:
            bounce_preview.write = real

        def still():
            t = time.perf_counter()
            bpy.context.view_layer.update()
            return 1000.0 * (time.perf_counter() - t)

        idle = median_ms(still, repeat)
        tag = f"{vertices} vertices, {samples} rays, {int(op['clusters'])} clusters, {len(op['src_clusters'])} sources"
        print(f"[bounce] {tag}: bake {t1 - t0:.1f} s of which the D2I build {bounce_preview.stats['build_s']:.1f} s "
              f"(re-traced until core.transfer keeps the hits), commit {t2 - t1:.1f} s, "
              f"sidecar {scene_bytes / 1e6:.2f} MB scene + {mesh_bytes / 1e6:.2f} MB meshes")
        return [(f"light change, view_layer.update(), with bounces ({tag})", full, 5.0 + without),
                (f"light change, view_layer.update(), bounce write disabled", without, float("inf")),
                ("bounce write alone (bounce_preview.write: E at sources, all bounces, 4 attributes)", write_ms, 5.0),
                ("bounce write alone, CPU time of its thread (time.thread_time)", write_cpu, 5.0),
                ("view_layer.update(), nothing moved", idle, 1.0)]
    finally:
        prt_addon.unregister()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=30)
    parser.add_argument("--no-blender", action="store_true", help="skip the bpy handler benchmark")
    parser.add_argument("--e2e", action="store_true", help="also the CPU preview end to end (10k/100k/1M)")
    parser.add_argument("--sides", type=int, nargs="*", default=[100, 316, 1000],
                        help="grid sides for --e2e (vertices = side²)")
    parser.add_argument("--bounce", action="store_true", help="only the near-light bounce benchmark")
    parser.add_argument("--cuts", type=int, default=64, help="--bounce: open box floor cuts (64 → 10 660 vertices)")
    parser.add_argument("--samples", type=int, default=128, help="--bounce: rays per vertex")
    args = parser.parse_args(argv)
    if args.bounce:
        rows = bench_bounce(args.repeat, args.cuts, args.samples)
    else:
        rows = bench_core(args.repeat)
    if not args.no_blender and not args.bounce:
        rows += bench_handler(args.repeat)
        if args.e2e:
            rows += bench_end_to_end(args.repeat, tuple(args.sides))
    width = max(len(r[0]) for r in rows)
    print(f"{'case':<{width}}  median ms  target ms  ok")
    for name, ms, target in rows:
        print(f"{name:<{width}}  {ms:9.3f}  {target:9.1f}  {'yes' if ms <= target else 'NO'}")
    print(f"\n(command: .venv/bin/python scripts/bench_shading.py {' '.join(sys.argv[1:] if argv is None else argv)})")


if __name__ == "__main__":
    main()
