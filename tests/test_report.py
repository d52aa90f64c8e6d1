"""The error report ``scripts/report.py``: its baseline estimator, its metrics, and ``--quick``."""

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = os.path.join(ROOT, "scripts")
if SCRIPTS not in sys.path:
    sys.path.insert(0, SCRIPTS)

import report  # noqa: E402
import scenes  # noqa: E402
from prt_addon.core import sh  # noqa: E402


def test_error_metrics_follow_their_definitions():
    truth = np.array([[1.0], [2.0], [0.0], [4.0]])
    pred = truth + np.array([[0.5], [0.0], [0.5], [-1.0]])
    rel_rms, rel_max = report.errors(pred, truth)
    assert rel_rms == pytest.approx(math.sqrt(0.25 + 0.25 + 1.0) / math.sqrt(1 + 4 + 16), rel=1e-12)
    assert rel_max == pytest.approx(1.0 / 4.0, rel=1e-12)
    assert report.errors(truth, truth) == (0.0, 0.0)


def test_storage_counts_layout_attributes():
    # layout v1: ceil(n²/4) FLOAT_COLOR attributes of 16 bytes per vertex, per channel
    assert report.storage_bytes(2) == (1, 16)
    assert report.storage_bytes(4) == (4, 64)
    assert report.storage_bytes(7) == (13, 208)
    assert report.storage_bytes(8) == (16, 256)
    assert report.storage_bytes(3, channels=3) == (9, 144)


def test_seed_estimator_is_the_unbiased_uniform_sphere_estimate(empty_scene):
    """On a lone floor nothing occludes, so the naive estimator must scatter around the exact
    clamped cosine with the i.i.d. standard error of a uniform-sphere estimate."""
    floor = scenes.add_grid(empty_scene, "Floor", 2.0, 1)
    import bpy

    bpy.context.view_layer.update()
    spec = scenes.SceneSpec("floor", [floor.name])
    arrays = report.Arrays(spec)
    order, samples = 3, 4096
    est, _ = report.bake_seed_estimator(arrays, order, samples, seed=3)
    exact = sh.clamped_cosine_coeffs(arrays.normals[arrays.receivers], order)
    # one shared direction set: every vertex of a flat floor gets the same estimate
    assert np.allclose(est, est[0], atol=1e-12)
    # i.i.d. uniform sphere: the per-coefficient variance of (4/S) Σ max(0,cos) y_i is at most
    # (16/S) E[cos² y_i²] ≤ (16/S) · max y_i² / 6 (E[max(0,cos)²] = 1/6); 4 sigma
    ymax2 = np.max(sh.eval_basis(np.array([[0, 0, 1.0], [1.0, 0, 0], [0.6, 0.0, 0.8]]), order) ** 2)
    sigma = math.sqrt(16.0 / samples * max(ymax2, 0.5) / 6.0)
    assert np.max(np.abs(est[0] - exact[0])) < 4 * sigma
    # and it is a noisy estimate, not the exact value (no control variate in the baseline)
    assert np.max(np.abs(est[0] - exact[0])) > 1e-6


@pytest.mark.slow
def test_quick_report_writes_the_table_and_a_plot_in_under_a_minute(tmp_path):
    out = tmp_path / "quick"
    start = time.perf_counter()
    done = subprocess.run([sys.executable, os.path.join(SCRIPTS, "report.py"), "--quick", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    seconds = time.perf_counter() - start
    assert done.returncode == 0, done.stderr
    assert seconds < 60.0, seconds  # the bound for --quick (it takes a few seconds here)
    md = (out / "report.md").read_text()
    assert "| order | attributes |" in md and "| samples | PRT bake [s] |" in md
    for order in (2, 4, 6):
        assert f"\n| {order} | " in md
    pngs = sorted(p for p in os.listdir(out) if p.endswith(".png"))
    assert pngs and all((out / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert all(f"]({p})" in md for p in pngs)  # every plot is shown in the table's page
    results = json.loads((out / "results.json").read_text())
    rows = results["scenes"]["shadow"]["orders"]
    for r in rows:
        assert 0.0 < r["local_rms"] < 1.0 and math.isfinite(r["local_max"])
    # the error falls from order 2 to 6 (band limit), and our estimator beats the naive one
    assert rows[-1]["local_rms"] < rows[0]["local_rms"]
    for r in results["scenes"]["shadow"]["samples"]:
        assert r["ours_noise_rms"] < r["seed_noise_rms"]


@pytest.mark.parametrize("case", list(report.LIGHT_TYPES))
def test_light_type_scenes_hold_exactly_their_light(case):
    """Each light-type scene is the floor under a sphere lit by that one light (or the Sky World
    alone), as ``scene_lights`` reads it for the preview."""
    import bpy

    from prt_addon.blender import scene_lights, world_render

    spec = report.light_type_scene(case, floor_cuts=4)
    assert spec.receivers == ["Floor"] and spec.occluders == ["Sphere"]
    lights_ = [ob for ob in bpy.context.scene.objects if ob.type == "LIGHT"]
    want = report.LIGHT_TYPES[case]
    if want["type"] == "WORLD":
        assert lights_ == []
        sky = next(n for n in bpy.context.scene.world.node_tree.nodes if n.type == "TEX_SKY")
        assert not sky.sun_disc and sky.sun_elevation == pytest.approx(want["elevation"])
        return
    assert [ob.name for ob in lights_] == [spec.light]
    ob = lights_[0]
    assert ob.data.type == want["type"] and ob.data.energy == 1000.0
    assert tuple(ob.location) == pytest.approx((0.0, 0.0, 2.5))
    renders = world_render.stats["renders"]
    light_set = scene_lights.collect(bpy.context.scene, 2)
    assert light_set.slot_kinds == ("S" if want["type"] == "SPOT" else "A") and not np.any(light_set.world)
    assert world_render.stats["renders"] == renders  # the zeroed World is exact: nothing rendered
    if want["type"] == "SPOT":
        np.testing.assert_allclose(light_set.spheres[0].spot_axis, (0.0, 0.0, -1.0), atol=1e-12)  # aimed down
    else:
        assert light_set.spheres[0].shape == want["shape"]
