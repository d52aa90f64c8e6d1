"""The three.js viewer (viewer/, issue 15) against Cycles: a screenshot in headless Chromium of the
exported demo scene equals a Cycles render of the Blender preview, from two cameras and lights; the
coloured interreflected transfer, LOCAL and DISTANT, from one; the demo's light turned into a Spot
(shadowed, with shells), then a Spot and an Area light (coloured, DISTANT and LOCAL), from one;
the demo's 4-vertex floor baked to an image texture, from one; and the mouse moves the light
(scripts/viewer_compare.py does the work; it also makes the README's picture).

Chromium is Debian's (/usr/bin/chromium), driven by the pinned playwright-core in viewer/
(``scripts/setup_viewer.sh`` installs both). Where either is missing or Chromium cannot start,
the test is skipped with one line saying why.
"""

import math

import pytest


@pytest.mark.slow
def test_viewer_matches_cycles_render_of_the_preview(addon, tmp_path):
    import viewer_compare as vc

    why = vc.why_unavailable()
    if why:
        pytest.skip(f"viewer test skipped: {why}")
    folder = str(tmp_path)
    scene, spec = vc.demo_baked()  # SHADOWED, 3 shells; a new file: the add-on stays registered
    shadowed = vc.render_views(scene, spec, str(tmp_path / "demo.glb"), folder)
    # the same bake lit by a Spot (its cone per fragment, with the distance shells) from the first view
    vc.make_spot(scene, spec)
    spot = vc.render_views(scene, spec, str(tmp_path / "spot.glb"), folder, vc.VIEWS[:1], "_spot")
    # coloured interreflected transfer without shells (with shells the preview adds near-light
    # bounces, which the export does not carry), in the LOCAL and the DISTANT model; order 3, so
    # that its 3 × 3 attributes stay within EEVEE's 14 and the preview shades per pixel in the
    # node tree (above, it falls back to the CPU preview: per vertex, clamped before interpolation);
    # the floor's Base Color is an image, the glTF material's base colour texture in the viewer
    scene, spec = vc.demo_baked(order=3, transfer="INTERREFLECTED", bounces=1, shells=1, textured=True)
    coloured = vc.render_views(scene, spec, str(tmp_path / "ir.glb"), folder, vc.VIEWS[:1], "_ir")
    scene.prt.light_model = "DISTANT"
    distant = vc.render_views(scene, spec, str(tmp_path / "distant.glb"), folder, vc.VIEWS[:1], "_distant")
    # and lit by the Spot and an Area light: in the DISTANT model (the cone at each object's centre,
    # the Area light's exact polygon there), then LOCAL, where at order 3 the preview evaluates the
    # cone and the Area light's equivalent cap per pixel in the node tree, as the viewer does
    vc.make_spot(scene, spec)
    vc.add_area(scene)
    spot_distant = vc.render_views(scene, spec, str(tmp_path / "spot_d.glb"), folder, vc.VIEWS[:1], "_spot_distant")
    scene.prt.light_model = "LOCAL"
    spot_ir = vc.render_views(scene, spec, str(tmp_path / "spot_ir.glb"), folder, vc.VIEWS[:1], "_spot_ir")
    # the demo's own floor: a 4-vertex plane baked to a 256² image (its UV map made by Lightmap
    # Pack), shaded per fragment from the exported atlas through its TEXCOORD
    scene, spec = vc.demo_baked(floor_texture=256)
    tex = vc.render_views(scene, spec, str(tmp_path / "tex.glb"), folder, vc.VIEWS[:1], "_tex")
    # and its half-float atlas, against the same Cycles image
    from prt_addon.blender import export_gltf

    scene.prt.preview = False
    export_gltf.export_glb(scene, str(tmp_path / "tex16.glb"), atlas="float16")
    half = str(tmp_path / "viewer_tex16_0.png")
    tex.append(dict(tex[0], viewer=half, shot=vc.shot(str(tmp_path / "tex16.glb"), *vc.VIEWS[0], half)))
    entries = shadowed + spot + coloured + distant + spot_distant + spot_ir + tex
    try:
        (dragged,) = vc.compare(entries, [vc.drag_shot(shadowed[0], folder)])
        drag = vc.drag_check(shadowed[0], dragged, folder)
    except vc.ViewerUnavailable as exc:
        pytest.skip(f"viewer test skipped: {exc}")
    assert sorted(entries[0]["info"]["meshes"]) == ["Cube", "Floor", "Sphere", "Suzanne"]
    assert shadowed[0]["info"]["lightKinds"] == ["point"] and spot[0]["info"]["lightKinds"] == ["spot"]
    assert coloured[0]["info"]["lightModel"] == "LOCAL" and distant[0]["info"]["lightModel"] == "DISTANT"
    assert spot_distant[0]["info"]["lightModel"] == "DISTANT" and spot_ir[0]["info"]["lightKinds"] == ["spot"]
    assert spot_ir[0]["info"]["areas"] == ["Panel"] and shadowed[0]["info"]["areas"] == []
    assert tex[0]["info"]["textureMeshes"] == tex[1]["info"]["textureMeshes"] == ["Floor"]
    assert shadowed[0]["info"]["textureMeshes"] == []
    for i, e in enumerate(entries):
        assert e["covered_share"] > 0.3 and e["smooth_share"] > 0.2  # the scene fills the view
        # Both display-encoded (sRGB, 8 bits, Blender's dither off). 5 %: the bound (Cycles
        # at 16 samples only antialiases: the preview is an emission shader, it adds no lighting
        # noise; the viewer supersamples 2×2). Measured 3.0 % and 2.5 % (shadowed), 3.3 % and
        # 2.3 % (coloured and textured, LOCAL and DISTANT), most of it on shadow edges and where
        # one object's silhouette crosses another. Spot: 4.1 % (shadowed, order 4: there the
        # preview is the CPU one, its cone per vertex, the viewer's per fragment); Spot and Area
        # light, coloured: 1.7 % (DISTANT) and 3.3 % (LOCAL). Without the cone in the viewer's
        # shader the first fails this bound; without the Area light the last reads 33 %. The
        # texture floor: 3.2 % (14.4 % with the atlas read upside down within its tiles), the
        # same with its half-float atlas.
        assert e["covered"] < 0.05, (i, e["covered"])
        # Where the Cycles image is smooth, both evaluate the same maths and differ by 8-bit
        # rounding and texture filtering: measured 0.15 % and 0.16 % (shadowed), 0.35 % and
        # 0.25 % (coloured and textured); 0.96 % with the distance shells left out of the
        # viewer's shader. Spot: 0.28 %; Spot and Area light 0.27 % and 0.53 % (±1 level of 8
        # bits on a darker scene outside the cone: the relative figure's denominator is smaller).
        # The texture floor: 0.24 % (11.1 % read upside down), half floats 0.24 %. Bound 0.6 %.
        assert e["smooth"] < 0.006, (i, e["smooth"])
    assert math.dist(drag["before"], drag["after"]) > 0.5  # the mouse moved the light
    # the dragged frame is the frame of a light placed there by URL (up to the 6 digits the URL
    # carries), and no longer the frame of the light where it was
    assert drag["against_placed"] < 0.002 and drag["against_still"] > 0.05, drag
    print("viewer vs Cycles relative RMS (covered, smooth): "
          + ", ".join(f"{100 * e['covered']:.2f} %, {100 * e['smooth']:.2f} %" for e in entries)
          + f"; the drag moved the light {math.dist(drag['before'], drag['after']):.2f} m, its frame against the "
            f"light placed there {100 * drag['against_placed']:.3f} %")
