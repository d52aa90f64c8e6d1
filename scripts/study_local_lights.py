"""Issue 12 study: distance-aware transfer (shells) and near-light bounces against Cycles.

    python scripts/study_local_lights.py --part direct        # shells × orders, open box + shadow scene
    python scripts/study_local_lights.py --part bounce        # D2I on the open box, order 6
    python scripts/study_local_lights.py --part timing        # D2I apply time and memory (~10k vertices)
    python scripts/study_local_lights.py --part handler       # one light change at ~10k vertices, isolated
    python scripts/study_local_lights.py --part sun           # D2I vs interreflected transfer, Sun-lit box
    python scripts/study_local_lights.py --part mixed         # finite shells at a lower order than the ∞ shell
    python scripts/study_local_lights.py --part rays          # intersect vs occluded: same hits? throughput
    python scripts/study_local_lights.py --part all
    python scripts/study_local_lights.py --part tables        # fill docs/local_lights.md's tables

Results are printed and merged into ``docs/local_lights_results.json``; docs/local_lights.md
quotes them. Errors are report.py's: relative RMS ``‖p − g‖/‖g‖`` over the receivers' vertices,
against Cycles' DIFFUSE vertex bake with the colour pass off (direct: ``Σ L_i T_i``; indirect:
(direct + indirect) − direct bakes). World black, Soft Falloff off (scenes.py).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for path in (HERE, ROOT):
    if path not in sys.path:
        sys.path.insert(0, path)

import bpy  # noqa: E402,F401
import numpy as np  # noqa: E402

import report  # noqa: E402
import scenes  # noqa: E402
from prt_addon.core import bounce, lights, sh, shading, shells  # noqa: E402
from prt_addon.core.transfer import bake_transfer  # noqa: E402

OUT = os.path.join(ROOT, "docs", "local_lights_results.json")
ORDERS = (4, 6, 8)
COUNTS = (2, 3, 4, 6)
FRACTIONS = (1 / 2, 1 / 4, 1 / 8, 1 / 16, 1 / 32)
BOX_LIGHTS = {"A": (0.5, 0.3, 1.2), "B": (-0.9, 1.1, 0.6)}
SHADOW_LIGHTS = {"A": (0.0, 0.0, 2.5), "B": (1.2, -0.6, 2.2)}


def log(msg):
    print(msg, flush=True)


def move_light(spec, location):
    bpy.data.objects[spec.light].location = location
    bpy.context.view_layer.update()


def truth(spec, samples, indirect=False, bounces=8, seed=1):
    bpy.context.scene.cycles.seed = seed
    t0 = time.perf_counter()
    vals, _ = report.cycles_truth(spec, samples, indirect, bounces, seed)
    return vals[:, 0], time.perf_counter() - t0


def diag_of(arrays):
    p = arrays.positions
    return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))


def configs(diag):
    """(name, radii (K,), zero_shell) of every shell configuration studied."""
    out = [("today (K=1)", np.array([np.inf]), False), ("K=1 + zero shell", np.array([np.inf]), True)]
    for k in COUNTS:
        for f in FRACTIONS:
            r = shells.shell_radii(diag, k, f)
            out.append((f"K={k} f=1/{round(1 / f)}", r, True))
            if f == 1 / 8:
                out.append((f"K={k} f=1/8 no zero shell", r, False))
    return out


def shade_white(t_eff, points, light):
    """PRT's Σ L_i T_i (clamped) for a white receiver: what Cycles' bake returns."""
    return shading.shade(t_eff, 1.0, positions=points, spheres=[light])[:, 0]


def direct_study(scene_name, samples, truth_samples, results):
    if scene_name == "open_box":
        spec = scenes.open_box_scene()
        positions = BOX_LIGHTS
    else:
        spec = scenes.shadow_scene(floor_cuts=40)
        positions = SHADOW_LIGHTS
    arrays = report.Arrays(spec)
    recv = arrays.receivers
    pts, nrm = arrays.positions[recv], arrays.normals[recv]
    diag = diag_of(arrays)
    base = report.SceneLight(spec).sphere
    light_objs, truths = {}, {}
    for key, loc in positions.items():
        move_light(spec, loc)
        truths[key], secs = truth(spec, truth_samples)
        light_objs[key] = lights.SphereLight(np.array(loc), base.radius, base.power, base.color)
        log(f"[{scene_name}] Cycles direct, light {key} at {loc}: {secs:.1f} s")
    if scene_name == "open_box":
        move_light(spec, positions["A"])
        t2, _ = truth(spec, truth_samples, seed=2)
        noise = float(np.linalg.norm(t2 - truths["A"]) / np.linalg.norm(truths["A"]) / math.sqrt(2))
        log(f"  Cycles own noise at {truth_samples} spp: {100 * noise:.2f} %")
        results.setdefault("noise", {})[f"{scene_name}_direct_{truth_samples}"] = noise
    cfgs = configs(diag)
    # one trace: every configuration's radii and each light's exact s = d − r as columns
    cols, index = [], {}
    for name, r, _ in cfgs:
        key = tuple(r.tolist())
        if key not in index:
            index[key] = list(range(len(cols), len(cols) + len(r)))
            cols.extend(r.tolist())
    s_of = {k: shells.light_shell_distance(l.position, l.radius, pts) for k, l in light_objs.items()}
    radii = np.tile(np.array(cols), (len(recv), 1))
    exact_col, at_d_col = {}, {}
    for k, s in s_of.items():
        exact_col[k] = radii.shape[1]
        at_d_col[k] = radii.shape[1] + 1
        radii = np.concatenate([radii, s[:, None], s[:, None] + light_objs[k].radius], axis=1)
    t0 = time.perf_counter()
    tr = shells.shell_transfer_reference(arrays.positions, arrays.normals, arrays.triangles, max(ORDERS), samples,
                                         radii, seed=0, receivers=recv)
    log(f"  reference bake, {radii.shape[1]} shell columns, {len(recv)} receivers × {samples} rays: "
        f"{time.perf_counter() - t0:.1f} s")
    u_full = sh.clamped_cosine_coeffs(nrm, max(ORDERS))
    rows = []
    for order in ORDERS:
        n2 = order * order
        for key, light in light_objs.items():
            g = truths[key]
            row = {"order": order, "light": key}
            p_exact = shade_white(tr[:, exact_col[key], :n2], pts, light)
            row["exact (occluders nearer than d − r)"] = report.errors(p_exact, g)[0]
            p_at_d = shade_white(tr[:, at_d_col[key], :n2], pts, light)
            row["exact (occluders nearer than d)"] = report.errors(p_at_d, g)[0]
            for name, r, zero in cfgs:
                c = index[tuple(r.tolist())]
                knots = shells.shell_knots(r, diag)
                w = shells.shell_weights(s_of[key], knots, zero_shell=zero)
                t_eff = shells.blend_shells(tr[:, c, :n2], w, u_full[:, :n2])
                row[name] = report.errors(shade_white(t_eff, pts, light), g)[0]
            rows.append(row)
            best = min((v, k) for k, v in row.items() if k not in ("order", "light"))
            log(f"  order {order} light {key}: today {100 * row['today (K=1)']:.1f} %, exact "
                f"{100 * row['exact (occluders nearer than d − r)']:.1f} %, K=3 f=1/8 {100 * row['K=3 f=1/8']:.1f} %, "
                f"best {best[1]} {100 * best[0]:.1f} %")
    if scene_name == "open_box":
        knots = shells.shell_knots(shells.shell_radii(diag, shells.DEFAULT_SHELLS), diag)
        c = index[tuple(shells.shell_radii(diag, shells.DEFAULT_SHELLS).tolist())]
        maps = {}
        for key, light in light_objs.items():
            today = shade_white(tr[:, index[(math.inf,)][0], :36], pts, light)
            w = shells.shell_weights(s_of[key], knots)
            ours = shade_white(shells.blend_shells(tr[:, c, :36], w, u_full[:, :36]), pts, light)
            maps[key] = (truths[key], today, ours)
        floor_maps(arrays, maps, os.path.join(ROOT, "docs", "images", "local_lights_floor.png"))
    results.setdefault("direct", {})[scene_name] = {
        "vertices": int(len(recv)), "samples": samples, "truth_samples": truth_samples, "diagonal": diag,
        "lights": {k: list(v) for k, v in positions.items()}, "rows": rows}


def floor_maps(arrays, maps, path):
    """Floor of the open box: Cycles, today's transfer and the default shells, order 6, per light."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a, b = arrays.slices["BoxFloor"]
    xy = arrays.positions[a:b, :2]
    fig, axes = plt.subplots(len(maps), 3, figsize=(11, 3.6 * len(maps)))
    for i, (key, (g, today, ours)) in enumerate(maps.items()):
        vmax = float(np.percentile(g[a:b], 99))
        for j, (title, val) in enumerate((("Cycles", g), ("today (∞)", today),
                                          (f"{shells.DEFAULT_SHELLS} shells", ours))):
            ax = axes[i, j]
            err = report.errors(val, g)[0]
            im = ax.scatter(xy[:, 0], xy[:, 1], c=val[a:b], s=9, marker="s", vmin=0, vmax=vmax, cmap="inferno")
            ax.set_title(f"light {key}: {title}" + ("" if j == 0 else f", {100 * err:.1f} % (box)"), fontsize=9)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
        fig.colorbar(im, ax=axes[i].tolist(), shrink=0.8, label="Σ L T (white floor)")
    fig.suptitle("Open box floor, order 6, 512 rays; walls at x = ±2 and y = +2 (top of each panel)", fontsize=10)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def shells_plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, scene_name in zip(axes, ("open_box", "shadow")):
        res = results["direct"].get(scene_name)
        if not res:
            continue
        for order, colour in zip(ORDERS, ("C0", "C1", "C2")):
            for light, style in (("A", "-"), ("B", ":")):
                row = next(r for r in res["rows"] if r["order"] == order and r["light"] == light)
                ks = [1] + list(COUNTS)
                ys = [row["today (K=1)"]] + [row[f"K={k} f=1/8"] for k in COUNTS]
                ax.plot(ks, [100 * y for y in ys], style, color=colour, marker="o",
                        label=f"order {order}, light {light}")
                ax.axhline(100 * row["exact (occluders nearer than d − r)"], color=colour, ls=style, lw=0.6)
        ax.set_xlabel("stored shells K (1 = today; radii D/8 … D, log-spaced)")
        ax.set_ylabel("relative RMS vs Cycles direct [%]")
        ax.set_title(f"{scene_name} (thin lines: exact cut at d − r)", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _direct_light_all(arrays, tr_shells, radii, diag, light, order):
    """Clamped direct ``E_d`` (V,) at every vertex from the shells (the default model)."""
    n2 = order * order
    e = shells.local_shell_sum(tr_shells[:, :, :n2], arrays.positions, arrays.normals, light,
                               shells.shell_knots(radii, diag))
    return np.maximum(e[:, 0], 0.0)


def bounce_study(samples, truth_samples, count, fraction, results, bounces=8):
    spec = scenes.open_box_scene()
    arrays = report.Arrays(spec)
    v_count = arrays.positions.shape[0]
    diag = diag_of(arrays)
    radii = shells.shell_radii(diag, count, fraction)
    order = 6
    t0 = time.perf_counter()
    recs = list(shells.trace_hits(arrays.positions, arrays.normals, arrays.triangles, samples, seed=0, order=order))
    F = bounce.operator_from_hits(recs, np.arange(v_count), samples, arrays.triangles, arrays.albedo[:, 0], v_count)
    t_build = time.perf_counter() - t0
    del recs
    tr = shells.shell_transfer_reference(arrays.positions, arrays.normals, arrays.triangles, order, samples,
                                         radii, seed=0)
    base = report.SceneLight(spec).sphere
    clustered = {cell: bounce.ClusteredBounce(F, bounce.cluster_ids(arrays.positions, arrays.normals, cell), bounces)
                 for cell in (0.1, 0.2, 0.4)}
    ids, cell_b = bounce.cluster_for_budget(arrays.positions, arrays.normals, v_count)
    clustered[round(cell_b, 4)] = bounce.ClusteredBounce(F, ids, bounces)
    subsets = {k: bounce.ClusteredBounce(F, ids, bounces, per_cluster=k) for k in (1, 4, 8)}
    interp = bounce.InterpolatedBounce(subsets[4], arrays.positions, arrays.normals, cell_b)
    log(f"  budget clustering: cell {cell_b:.3f} m, {int(ids.max()) + 1} clusters")
    # today's interreflected transfer, shaded LOCAL at each receiver (the 56 % / 73 %)
    kw = dict(order=order, samples=samples, seed=0)
    inter = bake_transfer(arrays.positions, arrays.normals, arrays.triangles, kind="INTERREFLECTED",
                          bounces=bounces, albedo=arrays.albedo[:, 0], min_bounce_fraction=1e-4, **kw).transfer
    shadowed = bake_transfer(arrays.positions, arrays.normals, arrays.triangles, **kw).transfer
    rows = []
    for key, loc in BOX_LIGHTS.items():
        move_light(spec, loc)
        g_dir, _ = truth(spec, truth_samples)
        g_tot, secs = truth(spec, truth_samples, indirect=True, bounces=bounces)
        g_ind = g_tot - g_dir
        if key == "A":
            g_tot2, _ = truth(spec, truth_samples, indirect=True, bounces=bounces, seed=2)
            noise = float(np.linalg.norm(g_tot2 - g_tot) / np.linalg.norm(g_ind) / math.sqrt(2))
            results.setdefault("noise", {})[f"open_box_indirect_{truth_samples}"] = noise
            log(f"  Cycles indirect noise at {truth_samples} spp: {100 * noise:.2f} % of the indirect")
        light = lights.SphereLight(np.array(loc), base.radius, base.power, base.color)
        e_d = _direct_light_all(arrays, tr, radii, diag, light, order)
        row = {"light": key, "cycles_seconds": secs,
               "direct": report.errors(e_d, g_dir)[0]}
        b = bounce.bounce_light(F, e_d, bounces)[:, 0]
        row["indirect exact F"] = report.errors(b, g_ind)[0]
        row["total exact F"] = report.errors(e_d + b, g_tot)[0]
        row["indirect with Cycles' direct as E"] = report.errors(bounce.bounce_light(F, g_dir, bounces)[:, 0], g_ind)[0]
        row["indirect mean ratio"] = float(b.mean() / g_ind.mean())
        pts = arrays.positions
        t_inter = shade_white(inter, pts, light)
        t_shad = shade_white(shadowed, pts, light)
        row["today interreflected transfer: total"] = report.errors(t_inter, g_tot)[0]
        row["today interreflected transfer: bounced part"] = report.errors(t_inter - t_shad, g_ind)[0]
        for cell, cb in clustered.items():
            bc = cb.apply(e_d)[:, 0]
            row[f"indirect clustered {cell} m ({cb.c_count} clusters)"] = report.errors(bc, g_ind)[0]
            row[f"total clustered {cell} m"] = report.errors(e_d + bc, g_tot)[0]
            row[f"clustered {cell} m vs exact F"] = report.errors(bc, b)[0]
        for k, cb in subsets.items():
            bc = cb.apply(e_d)[:, 0]  # reads e_d only at cb.source_vertices
            row[f"indirect budget clusters, E at {k}/cluster ({cb.source_vertices.size} vertices)"] = \
                report.errors(bc, g_ind)[0]
            row[f"total budget clusters, E at {k}/cluster"] = report.errors(e_d + bc, g_tot)[0]
        bi = interp.apply(e_d)[:, 0]
        row["indirect interpolated clusters, E at 4/cluster"] = report.errors(bi, g_ind)[0]
        row["total interpolated clusters, E at 4/cluster"] = report.errors(e_d + bi, g_tot)[0]
        row["interpolated vs exact F"] = report.errors(bi, b)[0]
        rows.append(row)
        log(f"[bounce] light {key}: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in row.items()
                                                 if isinstance(v, float) and k != "cycles_seconds"))
    results["bounce"] = {"vertices": v_count, "samples": samples, "truth_samples": truth_samples,
                         "bounces": bounces, "order": order, "shells": count, "inner_fraction": fraction,
                         "build_seconds": t_build, "nnz": int(F.indices.size), "F_bytes": F.nbytes,
                         "clustered_bytes": {str(c): cb.nbytes for c, cb in clustered.items()}, "rows": rows}


def timing_study(results, bounces=8):
    rows = []
    for cuts, samples in ((40, 128), (40, 256), (40, 512), (64, 128), (64, 256)):
        spec = scenes.open_box_scene(floor_cuts=cuts, wall_cuts=(cuts, cuts // 2))
        arrays = report.Arrays(spec)
        v = arrays.positions.shape[0]
        t0 = time.perf_counter()
        recs = shells.trace_hits(arrays.positions, arrays.normals, arrays.triangles, samples, seed=0, order=6)
        F = bounce.operator_from_hits(recs, np.arange(v), samples, arrays.triangles, arrays.albedo[:, 0], v)
        t_build = time.perf_counter() - t0
        e = np.random.default_rng(0).uniform(size=(v, 3))
        row = {"vertices": v, "samples": samples, "nnz": int(F.indices.size), "F_MB": F.nbytes / 2**20,
               "build_s": t_build}

        def best(fn, n=7):
            ts = []
            for _ in range(n):
                t1 = time.perf_counter()
                fn()
                ts.append(time.perf_counter() - t1)
            return float(np.median(ts))

        row["exact_1_bounce_rgb_ms"] = 1e3 * best(lambda: F.apply(e))
        if samples == 128:
            diag = diag_of(arrays)
            radii = shells.shell_radii(diag, shells.DEFAULT_SHELLS)
            knots = shells.shell_knots(radii, diag)
            fake = np.random.default_rng(1).normal(size=(v, len(radii), 36))
            light = report.SceneLight(spec).sphere
            row["E_d_order6_K3_one_light_ms"] = 1e3 * best(
                lambda: shells.local_shell_sum(fake, arrays.positions, arrays.normals, light, knots))
        ids, cell_b = bounce.cluster_for_budget(arrays.positions, arrays.normals, v)
        cb = bounce.ClusteredBounce(F, ids, bounces)
        row["budget_cell_m"] = cell_b
        row["budget_clusters"] = cb.c_count
        row["budget_MB"] = cb.nbytes / 2**20
        row["budget_all_bounces_rgb_ms"] = 1e3 * best(lambda: cb.apply(e), 15)
        if samples == 128:
            sub = bounce.ClusteredBounce(F, ids, bounces, per_cluster=4)
            src = sub.source_vertices
            fake_src = fake[src]

            def handler():  # one light change: E_d at the source vertices, then every bounce
                e_src = np.maximum(shells.local_shell_sum(fake_src, arrays.positions[src], arrays.normals[src],
                                                          light, knots), 0.0)
                return sub.apply_sources(e_src)

            row["handler_sources"] = int(src.size)
            interp = bounce.InterpolatedBounce(sub, arrays.positions, arrays.normals, cell_b)
            row["interpolated_MB"] = interp.nbytes / 2**20

            def handler_interp():
                e_src = np.maximum(shells.local_shell_sum(fake_src, arrays.positions[src], arrays.normals[src],
                                                          light, knots), 0.0)
                return interp.apply_sources(e_src)

            row["handler_interpolated_rgb_ms"] = 1e3 * best(handler_interp, 15)
            row["handler_E_at_4_per_cluster_plus_bounces_rgb_ms"] = 1e3 * best(handler, 15)
        row["exact_8_bounces_rgb_ms"] = 1e3 * best(lambda: bounce.bounce_light(F, e, bounces), 3)
        for cell in (0.2, 0.4):
            t1 = time.perf_counter()
            cb = bounce.ClusteredBounce(F, bounce.cluster_ids(arrays.positions, arrays.normals, cell), bounces)
            row[f"clustered_{cell}_build_s"] = time.perf_counter() - t1
            row[f"clustered_{cell}_clusters"] = cb.c_count
            row[f"clustered_{cell}_MB"] = cb.nbytes / 2**20
            row[f"clustered_{cell}_all_bounces_rgb_ms"] = 1e3 * best(lambda: cb.apply(e))
        rows.append(row)
        log("[timing] " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
    results["timing"] = rows


def mixed_study(samples, truth_samples, results):
    """Finite shells stored as differences from the ∞ shell at a lower order ``n'``:
    ``T_eff = T_∞ + w_0 (u − T_∞) + Σ_k w_k trunc_{n'}(T_k − T_∞)`` (the zero shell at full order,
    it is analytic). Storage ``n² + (K−1)·n'²``."""
    out = {}
    for scene_name in ("open_box", "shadow"):
        spec = scenes.open_box_scene() if scene_name == "open_box" else scenes.shadow_scene(floor_cuts=40)
        positions = BOX_LIGHTS if scene_name == "open_box" else SHADOW_LIGHTS
        arrays = report.Arrays(spec)
        recv = arrays.receivers
        pts, nrm = arrays.positions[recv], arrays.normals[recv]
        diag = diag_of(arrays)
        radii = shells.shell_radii(diag, shells.DEFAULT_SHELLS)
        knots = shells.shell_knots(radii, diag)
        tr = shells.shell_transfer_reference(arrays.positions, arrays.normals, arrays.triangles, 8, samples, radii,
                                             seed=0, receivers=recv)
        u8 = sh.clamped_cosine_coeffs(nrm, 8)
        base = report.SceneLight(spec).sphere
        rows = []
        for key, loc in positions.items():
            move_light(spec, loc)
            g, _ = truth(spec, truth_samples)
            light = lights.SphereLight(np.array(loc), base.radius, base.power, base.color)
            w = shells.shell_weights(shells.light_shell_distance(light.position, light.radius, pts), knots)
            for n_full, n_low in ((4, 4), (4, 3), (5, 5), (5, 3), (5, 2), (6, 6), (6, 4), (6, 3), (6, 2),
                                  (8, 8), (8, 4), (8, 3)):
                n2, m2 = n_full * n_full, n_low * n_low
                t_inf = tr[:, -1, :n2]
                t_eff = t_inf + w[:, :1] * (u8[:, :n2] - t_inf)
                for k in range(len(radii) - 1):
                    delta = tr[:, k, :n2] - t_inf
                    delta[:, m2:] = 0.0
                    t_eff = t_eff + w[:, k + 1 : k + 2] * delta
                attrs = -(-n2 // 4) + (len(radii) - 1) * -(-m2 // 4)
                rows.append({"light": key, "order": n_full, "shell_order": n_low, "attributes": attrs,
                             "rms": report.errors(shade_white(t_eff, pts, light), g)[0]})
        out[scene_name] = rows
        log(f"[mixed] {scene_name}: " + ", ".join(f"{r['light']} o{r['order']}/{r['shell_order']} "
                                                  f"({r['attributes']} attrs) {100 * r['rms']:.1f} %" for r in rows))
    results["mixed"] = out


def rays_study(results, samples=256):
    """``intersect`` vs ``occluded`` on the bake's rays of the ~10k-vertex box: same blocked set?
    and raw throughput of each (two alternating runs each)."""
    from prt_addon.core import sampling
    from prt_addon.core.rays import EmbreeBackend

    spec = scenes.open_box_scene(floor_cuts=64, wall_cuts=(64, 32))
    arrays = report.Arrays(spec)
    p = arrays.positions - arrays.positions.mean(axis=0)
    n = arrays.normals
    rb = EmbreeBackend(p, indices=arrays.triangles)
    try:
        ids = np.arange(p.shape[0])
        dirset = sampling.DirectionSet(samples)
        q, k = sampling.receiver_shifts(0, ids)
        dirs, _ = dirset.planar(n, q, k)
        dirs = np.ascontiguousarray(dirs.T)
        org = np.repeat((p + 1e-5 * diag_of(arrays) * n).astype(np.float32), samples, axis=0)
        rb.occluded(org[:1024], dirs[:1024])
        row = {"rays": int(org.shape[0]), "load_average": os.getloadavg()[0]}
        rates = {"occluded": [], "intersect": []}
        blocked = hit = None
        for _ in range(2):
            t0 = time.perf_counter()
            blocked = rb.occluded(org, dirs)
            rates["occluded"].append(org.shape[0] / (time.perf_counter() - t0) / 1e6)
            t0 = time.perf_counter()
            hit = rb.intersect(org, dirs)[0] >= 0
            rates["intersect"].append(org.shape[0] / (time.perf_counter() - t0) / 1e6)
        row["occluded_Mrays_s"] = rates["occluded"]
        row["intersect_Mrays_s"] = rates["intersect"]
        row["blocked_differ"] = int(np.count_nonzero(blocked != hit))
    finally:
        rb.close()
    log(f"[rays] {row}")
    results["rays"] = row


def handler_study(results, bounces=8, repeats=41):
    """One light change at ~10k vertices, timed in isolation: the direct light at the interpolated
    operator's source vertices (K = 3 shells, order 6, one light) and every bounce."""
    spec = scenes.open_box_scene(floor_cuts=64, wall_cuts=(64, 32))
    arrays = report.Arrays(spec)
    v = arrays.positions.shape[0]
    recs = shells.trace_hits(arrays.positions, arrays.normals, arrays.triangles, 128, seed=0, order=6)
    F = bounce.operator_from_hits(recs, np.arange(v), 128, arrays.triangles, arrays.albedo[:, 0], v)
    ids, cell = bounce.cluster_for_budget(arrays.positions, arrays.normals, v)
    dense = bounce.ClusteredBounce(F, ids, bounces, per_cluster=4)
    interp = bounce.InterpolatedBounce(dense, arrays.positions, arrays.normals, cell)
    src = dense.source_vertices
    diag = diag_of(arrays)
    knots = shells.shell_knots(shells.shell_radii(diag, shells.DEFAULT_SHELLS), diag)
    t_src = np.random.default_rng(1).normal(size=(src.size, shells.DEFAULT_SHELLS, 36))
    light = report.SceneLight(spec).sphere
    p_src, n_src = arrays.positions[src], arrays.normals[src]
    e_src = np.random.default_rng(2).uniform(size=(src.size, 3))

    def med(fn):
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return 1e3 * float(np.median(ts))

    row = {"vertices": v, "sources": int(src.size), "clusters": int(dense.c_count),
           "direct_at_sources_ms": med(lambda: shells.local_shell_sum(t_src, p_src, n_src, light, knots)),
           "interpolated_apply_ms": med(lambda: interp.apply_sources(e_src)),
           "dense_apply_ms": med(lambda: dense.apply_sources(e_src)),
           "load_average": os.getloadavg()[0]}
    row["light_change_interpolated_ms"] = row["direct_at_sources_ms"] + row["interpolated_apply_ms"]
    log("[handler] " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
    results["handler"] = row


def sun_study(results, samples=1024, truth_samples=512, bounces=8):
    strength, angle = 3.0, math.radians(40.0)
    spec, direction = scenes.sun_box_scene(strength=strength, angle=angle)
    scene = bpy.context.scene
    walls = [bpy.data.objects[n] for n in spec.receivers]
    scene.cycles.seed = 1
    both = scenes.cycles_diffuse_bake(scene, walls, samples=truth_samples, indirect=True, bounces=bounces)
    direct = scenes.cycles_diffuse_bake(scene, walls, samples=truth_samples, indirect=False)
    g_ind = np.concatenate([both[o.name] - direct[o.name] for o in walls])[:, 0]
    g_dir = np.concatenate([direct[o.name] for o in walls])[:, 0]
    arrays = report.Arrays(spec)
    p, n, t = arrays.positions, arrays.normals, arrays.triangles
    order = 8
    sin_a = math.sin(angle / 2)
    l_sun = sh.sphere_light_coeffs(direction, sin_a, order, radiance=strength / (math.pi * sin_a**2))
    kw = dict(order=order, samples=samples, seed=3)
    inter = bake_transfer(p, n, t, kind="INTERREFLECTED", bounces=bounces, albedo=np.full(t.shape[0], 0.8),
                          min_bounce_fraction=1e-4, **kw).transfer
    shadowed = bake_transfer(p, n, t, **kw).transfer
    e_d = np.maximum(shadowed @ l_sun, 0.0)
    ours_ind_prt = (inter - shadowed) @ l_sun
    recs = shells.trace_hits(p, n, t, samples, seed=3, order=order)
    F = bounce.operator_from_hits(recs, np.arange(p.shape[0]), samples, t, np.full(t.shape[0], 0.8), p.shape[0])
    b = bounce.bounce_light(F, e_d, bounces)[:, 0]
    row = {"vertices": int(p.shape[0]), "samples": samples, "truth_samples": truth_samples,
           "direct": report.errors(e_d, g_dir)[0],
           "interreflected transfer indirect": report.errors(ours_ind_prt, g_ind)[0],
           "D2I indirect": report.errors(b, g_ind)[0],
           "D2I vs interreflected transfer": report.errors(b, ours_ind_prt)[0],
           "D2I mean ratio": float(b.mean() / g_ind.mean()),
           "interreflected mean ratio": float(ours_ind_prt.mean() / g_ind.mean())}
    for cell in (0.2, 0.4):
        cb = bounce.ClusteredBounce(F, bounce.cluster_ids(p, n, cell), bounces)
        row[f"D2I clustered {cell} m indirect"] = report.errors(cb.apply(e_d)[:, 0], g_ind)[0]
    ids, cell_b = bounce.cluster_for_budget(p, n, p.shape[0])
    cb = bounce.ClusteredBounce(F, ids, bounces)
    row[f"D2I budget clustering ({cell_b:.3f} m, {cb.c_count} clusters) indirect"] = report.errors(
        cb.apply(e_d)[:, 0], g_ind)[0]
    sub = bounce.ClusteredBounce(F, ids, bounces, per_cluster=4)
    interp = bounce.InterpolatedBounce(sub, p, n, cell_b)
    row["D2I interpolated, E at 4/cluster, indirect"] = report.errors(interp.apply(e_d)[:, 0], g_ind)[0]
    log("[sun] " + ", ".join(f"{k} {v:.4g}" for k, v in row.items()))
    results["sun"] = row


def _pct(v):
    return f"{100 * v:.1f}"


def tables(results) -> dict:
    """The markdown tables docs/local_lights.md quotes, from the results file."""
    out = {}
    for scene_name, tag in (("open_box", "DIRECT_BOX_TABLE"), ("shadow", "DIRECT_SHADOW_TABLE")):
        res = results.get("direct", {}).get(scene_name)
        if not res:
            continue
        rows = res["rows"]
        keys = [k for k in rows[0] if k not in ("order", "light")]
        lines = ["| transfer | " + " | ".join(f"order {r['order']}, {r['light']}" for r in rows) + " |",
                 "|---|" + "---|" * len(rows)]
        for k in keys:
            name = f"**{k}** (default)" if k == "K=3 f=1/8" else k
            lines.append(f"| {name} | " + " | ".join(_pct(r[k]) for r in rows) + " |")
        out[tag] = "\n".join(lines)
    b = results.get("bounce")
    if b:
        keys = [k for k in b["rows"][0] if k not in ("light", "cycles_seconds")]
        lines = ["| quantity (relative RMS vs Cycles unless stated) | light A | light B (moved, no re-bake) |",
                 "|---|---|---|"]
        for k in keys:
            vals = [r[k] for r in b["rows"]]
            cell = [f"{v:.3f}" if "ratio" in k else f"{_pct(v)} %" for v in vals]
            lines.append(f"| {k} | " + " | ".join(cell) + " |")
        out["BOUNCE_TABLE"] = "\n".join(lines)
        out["BOUNCE_NOISE"] = _pct(results["noise"][f"open_box_indirect_{b['truth_samples']}"])
    sun = results.get("sun")
    if sun:
        lines = ["| quantity | value |", "|---|---|"]
        for k, v in sun.items():
            if k in ("vertices", "samples", "truth_samples"):
                continue
            lines.append(f"| {k} | " + (f"{v:.3f}" if "ratio" in k else f"{_pct(v)} %") + " |")
        out["SUN_TABLE"] = "\n".join(lines)
    t = results.get("timing")
    if t:
        cols = [("vertices", "vertices", "{}"), ("samples", "rays", "{}"), ("nnz", "F entries", "{:,}"),
                ("F_MB", "F [MB]", "{:.1f}"), ("build_s", "trace + build F [s]", "{:.1f}"),
                ("exact_1_bounce_rgb_ms", "exact F, 1 bounce [ms]", "{:.0f}"),
                ("budget_clusters", "clusters", "{}"), ("budget_MB", "Q [MB]", "{:.1f}"),
                ("budget_all_bounces_rgb_ms", "clustered, all 8 bounces [ms]", "{:.2f}"),
                ("clustered_0.2_clusters", "0.2 m clusters", "{}"),
                ("clustered_0.2_all_bounces_rgb_ms", "0.2 m: all bounces [ms]", "{:.1f}"),
                ("E_d_order6_K3_one_light_ms", "E_d all vertices, 1 light, o6 K3 [ms]", "{:.1f}"),
                ("handler_E_at_4_per_cluster_plus_bounces_rgb_ms", "light change, clustered [ms]", "{:.1f}"),
                ("interpolated_MB", "interpolated [MB]", "{:.2f}"),
                ("handler_interpolated_rgb_ms", "light change, interpolated [ms]", "{:.1f}")]
        lines = ["| " + " | ".join(c[1] for c in cols) + " |", "|" + "---|" * len(cols)]
        for r in t:
            lines.append("| " + " | ".join(c[2].format(r[c[0]]) if c[0] in r else "–" for c in cols) + " |")
        out["TIMING_TABLE"] = "\n".join(lines)
        big = next((r for r in t if r["vertices"] > 10000 and "E_d_order6_K3_one_light_ms" in r), None)
        if big:
            out["HANDLER_ED"] = f"{big['E_d_order6_K3_one_light_ms']:.1f}"
            out["HANDLER_SOURCES"] = f"{big.get('handler_sources', 0):,}"
            out["HANDLER_TOTAL"] = f"{big.get('handler_E_at_4_per_cluster_plus_bounces_rgb_ms', float('nan')):.1f}"
            out["HANDLER_INTERP"] = f"{big.get('handler_interpolated_rgb_ms', float('nan')):.1f}"
    mixed = results.get("mixed")
    if mixed and "open_box" in mixed:
        combos = sorted({(r["order"], r["shell_order"], r["attributes"]) for r in mixed["open_box"]},
                        key=lambda c: (c[0], -c[1]))
        lines = ["| ∞ shell order | finite shells' order | attributes (K = 3) | open box A | open box B | shadow A | shadow B |",
                 "|---|---|---|---|---|---|---|"]
        for o, m, a in combos:
            cells = []
            for sc in ("open_box", "shadow"):
                for lt in ("A", "B"):
                    r = next((x for x in mixed.get(sc, []) if x["order"] == o and x["shell_order"] == m
                              and x["light"] == lt), None)
                    cells.append(f"{_pct(r['rms'])} %" if r else "–")
            lines.append(f"| {o} | {m} | {a} | " + " | ".join(cells) + " |")
        out["MIXED_TABLE"] = "\n".join(lines)
    h = results.get("handler")
    if h:
        out["ISO_DIRECT"] = f"{h['direct_at_sources_ms']:.2f}"
        out["ISO_INTERP"] = f"{h['interpolated_apply_ms']:.2f}"
        out["ISO_TOTAL"] = f"{h['light_change_interpolated_ms']:.1f}"
        out["ISO_DENSE"] = f"{h['dense_apply_ms']:.1f}"
        out["ISO_LOAD"] = f"{h['load_average']:.1f}"
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--part", default="all", choices=["direct", "bounce", "timing", "handler", "sun", "mixed", "rays", "all", "tables"])
    ap.add_argument("--samples", type=int, default=512)
    ap.add_argument("--truth", type=int, default=1024, help="Cycles samples per vertex")
    ap.add_argument("--scenes", default="open_box,shadow")
    ap.add_argument("--shells", type=int, default=shells.DEFAULT_SHELLS)
    ap.add_argument("--inner", type=float, default=shells.DEFAULT_INNER_FRACTION)
    args = ap.parse_args(argv)
    results = {}
    if os.path.exists(OUT):
        with open(OUT, encoding="utf-8") as fh:
            results = json.load(fh)
    if args.part == "tables":  # print them and fill docs/local_lights.md between its markers
        doc_path = os.path.join(ROOT, "docs", "local_lights.md")
        with open(doc_path, encoding="utf-8") as fh:
            doc = fh.read()
        for tag, text in tables(results).items():
            print(f"{tag}:\n{text}\n")
            block = "\n" in text
            pattern = re.compile(rf"<!-- BEGIN {tag} -->.*?<!-- END {tag} -->", re.S)
            fill = f"<!-- BEGIN {tag} -->\n{text}\n<!-- END {tag} -->" if block else \
                f"<!-- BEGIN {tag} -->{text}<!-- END {tag} -->"
            doc = pattern.sub(lambda _m, f=fill: f, doc)
        with open(doc_path, "w", encoding="utf-8") as fh:
            fh.write(doc)
        return 0
    parts = ["direct", "bounce", "timing", "handler", "sun", "mixed", "rays"] if args.part == "all" else [args.part]
    for part in parts:
        t0 = time.perf_counter()
        if part == "direct":
            for name in args.scenes.split(","):
                direct_study(name, args.samples, args.truth, results)
        elif part == "bounce":
            bounce_study(args.samples, args.truth, args.shells, args.inner, results)
        elif part == "timing":
            timing_study(results)
        elif part == "handler":
            handler_study(results)
        elif part == "rays":
            rays_study(results)
        elif part == "mixed":
            mixed_study(args.samples, args.truth, results)
        else:
            sun_study(results)
        results.setdefault("commands", {})[part] = "python scripts/study_local_lights.py " + " ".join(
            argv if argv is not None else sys.argv[1:])
        log(f"{part}: {time.perf_counter() - t0:.0f} s")
        with open(OUT, "w", encoding="utf-8") as fh:
            json.dump(results, fh, indent=1)
    if "direct" in results:
        shells_plot(results, os.path.join(ROOT, "docs", "images", "local_lights_shells.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
