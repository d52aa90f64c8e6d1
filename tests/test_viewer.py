"""The three.js viewer (viewer/, issue 15) against Cycles: a screenshot in headless Chromium of the
exported demo scene equals a Cycles render of the Blender preview, from two cameras and lights
(scripts/viewer_compare.py does the work; it also makes the README's picture).

Chromium is Debian's (/usr/bin/chromium), driven by the pinned playwright-core in viewer/
(``scripts/setup_viewer.sh`` installs both). Where either is missing or Chromium cannot start,
the test is skipped with one line saying why.
"""

import math

import pytest


@pytest.mark.slow
def test_viewer_matches_cycles_render_of_the_preview(addon, tmp_path):
    import viewer_compare

    why = viewer_compare.why_unavailable()
    if why:
        pytest.skip(f"viewer test skipped: {why}")
    scene, spec = viewer_compare.demo_baked()  # a new file: the add-on stays registered
    try:
        entries, dragged = viewer_compare.compare(scene, spec, str(tmp_path / "demo.glb"), str(tmp_path),
                                                  drag=(-80, 30))
    except viewer_compare.ViewerUnavailable as exc:
        pytest.skip(f"viewer test skipped: {exc}")
    assert sorted(entries[0]["info"]["meshes"]) == ["Cube", "Floor", "Sphere", "Suzanne"]
    for i, e in enumerate(entries):
        assert e["covered_share"] > 0.3 and e["smooth_share"] > 0.2  # the scene fills the view
        # Both display-encoded (sRGB, 8 bits). 5 %: the bound (Cycles at 16 samples only
        # antialiases: the preview is an emission shader, it adds no lighting noise). Measured
        # 3.6 % and 2.6 %, most of it on silhouettes and shadow edges, antialiased differently.
        assert e["covered"] < 0.05, (i, e["covered"])
        # Where the Cycles image is smooth, both evaluate the same maths and differ by 8-bit
        # rounding: measured 0.24 % and 0.17 %; 0.95 % and 1.08 % with the distance shells left
        # out of the viewer's shader. Bound 0.6 %.
        assert e["smooth"] < 0.006, (i, e["smooth"])
    drag = viewer_compare.drag_check(str(tmp_path / "demo.glb"), str(tmp_path), dragged)
    assert math.dist(drag["before"], drag["after"]) > 0.5  # the mouse moved the light
    # the dragged frame is the frame of a light placed there by URL (up to the 6 digits the URL
    # carries), and no longer the frame of the light where it was
    assert drag["against_placed"] < 0.002 and drag["against_still"] > 0.05, drag
    print("viewer vs Cycles relative RMS (covered, smooth): "
          + ", ".join(f"{100 * e['covered']:.2f} %, {100 * e['smooth']:.2f} %" for e in entries)
          + f"; the drag moved the light {math.dist(drag['before'], drag['after']):.2f} m, its frame against the "
            f"light placed there {100 * drag['against_placed']:.3f} %")
