"""Any World node tree (issue 14 item 3): rendered alone by Cycles into an equirectangular image in a
child process, projected with exact solid angles, cached on the tree's hash, never blocking the UI;
the Sky Texture on a floor under a sphere against Cycles' own bake."""

import math
import time

import bpy
import numpy as np
import pytest

import scenes
from prt_addon.blender import compat, scene_lights, world_render
from prt_addon.core import lights


def _sky(scene, elevation=0.5):
    return scenes.sky_world(scene, elevation=elevation)


def _background(world):
    return next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")


def test_image_size_follows_the_order():
    assert [world_render.image_height(n) for n in (1, 2, 4, 6, 8)] == [32, 32, 64, 96, 128]


def test_tree_hash_follows_what_renders(empty_scene):
    world = _sky(empty_scene)
    tree = world.node_tree
    sky = next(n for n in tree.nodes if n.type == "TEX_SKY")
    base = world_render.tree_hash(world)
    sky.location = (300.0, 40.0)  # layout only: same render
    assert world_render.tree_hash(world) == base
    seen = {base}
    for change in (lambda: setattr(sky, "sun_elevation", 0.3), lambda: setattr(sky, "sun_rotation", 1.0),
                   lambda: setattr(sky, "sun_disc", True), lambda: setattr(sky, "sky_type", "PREETHAM"),
                   lambda: setattr(_background(world).inputs["Strength"], "default_value", 2.0),
                   lambda: tree.links.remove(_background(world).inputs["Color"].links[0])):
        change()
        h = world_render.tree_hash(world)
        assert h not in seen
        seen.add(h)
    ramp = tree.nodes.new("ShaderNodeValToRGB")
    h = world_render.tree_hash(world)
    ramp.color_ramp.elements[0].position = 0.25  # a node's inner data (a colour ramp's stops)
    assert world_render.tree_hash(world) != h


def test_gradient_world_matches_its_closed_form_and_leaves_the_file_alone(empty_scene):
    """The linear gradient World's SH are known exactly (``scenes.gradient_world_sh``): the render's
    projection checks the camera's orientation and the radiance scale. Measured 2.3e-4 of the
    largest coefficient at order 4 (the pixel box filter and the 16-sample jitter); bound 2e-3.
    A camera turned by one pixel gives ~5e-2, a mirrored axis 0.4."""
    world = scenes.gradient_world(empty_scene)
    counts = {k: len(getattr(bpy.data, k)) for k in ("scenes", "objects", "cameras", "images", "worlds")}
    before = world_render.stats["renders"]
    notes = []
    got = scene_lights.world_sh(world, 4, notes)
    ref = scenes.gradient_world_sh(4)
    err = np.abs(got - ref).max() / np.abs(ref).max()
    print(f"gradient World, order 4: max error {err:.2e} of the largest coefficient")
    assert notes == [] and err < 2e-3
    assert world_render.stats["renders"] == before + 1
    assert {k: len(getattr(bpy.data, k)) for k in counts} == counts  # nothing added to the user's file
    assert "Render Result" not in bpy.data.images
    np.testing.assert_array_equal(scene_lights.world_sh(world, 4), got)  # cached: no second render
    assert world_render.stats["renders"] == before + 1


def _env_world(scene, mapping=None, projection="EQUIRECTANGULAR"):
    world = compat.default_world(scene)
    tree = world.node_tree
    img = bpy.data.images.new("env", 8, 4, float_buffer=True)
    img.pixels.foreach_set(np.linspace(0.1, 1.0, 8 * 4 * 4, dtype=np.float32))
    env = tree.nodes.new("ShaderNodeTexEnvironment")
    env.image, env.projection = img, projection
    tree.links.new(env.outputs["Color"], _background(world).inputs["Color"])
    if mapping is not None:
        node = tree.nodes.new("ShaderNodeMapping")
        for name, value in mapping.items():
            node.inputs[name].default_value = value
        tree.links.new(tree.nodes.new("ShaderNodeTexCoord").outputs["Generated"], node.inputs["Vector"])
        tree.links.new(node.outputs["Vector"], env.inputs["Vector"])
    return world


def test_what_is_exact_and_what_is_rendered(empty_scene, monkeypatch):
    """Constant Worlds and plain (or only rotated) equirectangular images stay exact; every other
    World goes to the render (here a stand-in image of known constant radiance)."""
    rendered = []

    def fake(world, order, notes, blocking=None):
        rendered.append(world.name)
        image = np.full((world_render.image_height(order), 2 * world_render.image_height(order), 3), 0.25)
        return image, lights.equirect_sh(image, order)

    monkeypatch.setattr(world_render, "world_projection", fake)
    scene = empty_scene
    exact = {"constant": lambda: scenes.zero_world(scene, (0.2, 0.3, 0.4), 2.0),
             "image": lambda: _env_world(scene),
             "rotated image": lambda: _env_world(scene, {"Rotation": (0.3, 0.2, 0.1)})}
    mix = lambda: _mix_world(scene)  # noqa: E731
    render = {"sky": lambda: _sky(scene), "gradient": lambda: scenes.gradient_world(scene), "mix": mix,
              "scaled image": lambda: _env_world(scene, {"Scale": (2.0, 1.0, 1.0)}),
              "mirror ball": lambda: _env_world(scene, projection="MIRROR_BALL"),
              "linked strength": lambda: _linked_strength(_sky(scene), 1.5)}
    for name, make in {**exact, **render}.items():
        scene.world = None
        for w in list(bpy.data.worlds):
            bpy.data.worlds.remove(w)
        world = make()
        rendered.clear()
        notes = []
        got = scene_lights.world_sh(world, 3, notes)
        assert bool(rendered) == (name in render), name
        assert notes == [] and got is not None and np.all(np.isfinite(got)), (name, notes)
        if name in render:  # the stand-in: a uniform 0.25 World (the pixel-centre quadrature of a
            # 32-row image leaves 4e-4 of L_00 in band 2; its band 0 is exact)
            np.testing.assert_allclose(got[0], 0.25 * math.sqrt(4 * math.pi), rtol=1e-12)
            np.testing.assert_allclose(got[1:], 0.0, atol=1e-3 * got[0, 0])


def _mix_world(scene):
    world = _sky(scene)
    tree = world.node_tree
    second = tree.nodes.new("ShaderNodeBackground")
    mix = tree.nodes.new("ShaderNodeMixShader")
    output = next(n for n in tree.nodes if n.type == "OUTPUT_WORLD")
    tree.links.new(_background(world).outputs[0], mix.inputs[1])
    tree.links.new(second.outputs[0], mix.inputs[2])
    tree.links.new(mix.outputs[0], output.inputs["Surface"])
    return world


def _linked_strength(world, value):
    tree = world.node_tree
    node = tree.nodes.new("ShaderNodeValue")
    node.outputs[0].default_value = value
    tree.links.new(node.outputs[0], _background(world).inputs["Strength"])
    return world


def test_async_render_never_blocks_and_reports_when_done(empty_scene):
    """Without blocking (the UI): the call returns at once with a note, the child renders, a poll
    collects it and tells ``on_ready``; every main-thread step stays under 50 ms (measured: start
    2–5 ms — the World's .blend copy and the spawn —, poll < 0.1 ms, collect 1–2 ms). A World that
    changes meanwhile keeps showing its previous projection."""
    world = _sky(empty_scene, 0.4)
    world_render.forget()
    told = []
    world_render.on_ready.append(lambda: told.append(True))
    try:
        notes = []
        t0 = time.perf_counter()
        assert world_render.world_projection(world, 3, notes, blocking=False) is None
        assert 1000.0 * (time.perf_counter() - t0) < 50.0 and world_render.stats["last_start_ms"] < 50.0
        assert world_render.pending() and "being rendered" in notes[0] and "'World'" in notes[0]
        assert bpy.app.timers.is_registered(world_render.poll)  # the UI collects it from a timer
        slowest = 0.0
        deadline = time.monotonic() + 120.0
        while world_render.pending() and time.monotonic() < deadline:
            t0 = time.perf_counter()
            world_render.poll()
            slowest = max(slowest, 1000.0 * (time.perf_counter() - t0))
            time.sleep(0.05)
        print(f"async World render: {world_render.stats['last_seconds']:.2f} s in the child, slowest poll "
              f"{slowest:.1f} ms, start {world_render.stats['last_start_ms']:.1f} ms")
        assert told == [True] and slowest < 50.0
        first = world_render.world_projection(world, 3, [], blocking=False)
        assert first is not None and not world_render.pending()
        assert first[0].shape == (48, 96, 3) and first[1].shape == (9, 3)
        next(n for n in world.node_tree.nodes if n.type == "TEX_SKY").sun_elevation = 0.2
        notes = []
        assert world_render.world_projection(world, 3, notes, blocking=False) is first  # previous, meanwhile
        assert "previous projection" in notes[0]
    finally:
        world_render.cancel()
        world_render.on_ready.pop()
    assert not world_render.pending()


@pytest.mark.parametrize("strength", [float("nan"), 1e30, float("inf"), -1e31])
def test_extreme_strength_is_left_out_with_a_note_and_no_render(empty_scene, strength):
    before = world_render.stats["renders"]
    for world in (_sky(empty_scene), scenes.zero_world(empty_scene, (0.5, 0.5, 0.5))):
        _background(world).inputs["Strength"].default_value = strength
        notes = []
        assert scene_lights.world_sh(world, 4, notes) is None
        assert len(notes) == 1 and f"World '{world.name}'" in notes[0] and "left out" in notes[0]
    assert world_render.stats["renders"] == before


def test_a_render_that_reaches_the_amplitude_cap_is_left_out(empty_scene):
    """1e30 through a linked Strength is seen only in the rendered image: left out, named."""
    world = _linked_strength(_sky(empty_scene), 1e30)
    notes = []
    assert scene_lights.world_sh(world, 2, notes) is None
    assert len(notes) == 1 and "World 'World'" in notes[0] and "not finite or reaches" in notes[0]


def test_nan_world_in_the_preview_stays_finite(addon):
    from tests.test_preview import bake, preview_scene

    scene = addon
    ob, _field, _ = preview_scene(bpy, scene, 3, "LOCAL", 1, subdiv=4)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    _background(scene.world).inputs["Strength"].default_value = float("nan")
    bpy.context.view_layer.update()
    assert scene_lights.collect(scene, 3).world is None
    got = bake(bpy, ob)
    assert np.all(np.isfinite(got)) and got.max() > 0.0  # the Point light still lights it


@pytest.mark.slow
def test_sky_on_a_floor_under_a_sphere_matches_cycles_and_follows_the_sun(addon):
    """``scenes.shadow_scene`` without its Point light, lit by a Sky Texture (sun disc off), SHADOWED
    order 6, 256 rays: the preview's EMIT read-back (albedo out) against Cycles' DIFFUSE bake (256
    samples), relative RMS over the floor, within the issue's 10 %; lowering the sun re-renders and
    re-projects the World in the preview with no re-bake."""
    from prt_addon.blender import bake as prt_bake
    from prt_addon.blender import layout
    from tests.test_area_preview import unlit_shadow_scene
    from tests.test_preview import bake as emit_bake
    from tests.test_preview import cycles

    scene, floor = unlit_shadow_scene()
    world = _sky(scene, math.radians(35.0))
    sky = next(n for n in world.node_tree.nodes if n.type == "TEX_SKY")
    prt_bake.bake_objects(scene, [floor], settings={"order": 6, "samples": 256, "transfer": "SHADOWED",
                                                    "seed": 0, "shells": 1})
    stored = layout.read_transfer(floor.data)[0].copy()
    truths = {}
    for elevation in (35.0, 12.0):  # Cycles first: the preview's emission would hide the floor's diffuse
        sky.sun_elevation = math.radians(elevation)
        truths[elevation] = scenes.cycles_diffuse_bake(scene, [floor], samples=256)[floor.name]
    errors, shown = [], []
    for elevation in (35.0, 12.0):
        sky.sun_elevation = math.radians(elevation)
        renders = world_render.stats["renders"]
        scene.prt.preview = True  # on for 35°; for 12° already on: the depsgraph handler re-projects
        bpy.context.view_layer.update()
        cycles(scene)
        got = emit_bake(bpy, floor) / 0.8
        assert world_render.stats["renders"] == renders + 1  # the new sun: one render
        shown.append(got)
        errors.append(float(np.linalg.norm(got - truths[elevation]) / np.linalg.norm(truths[elevation])))
    print("Sky World, order 6, floor under a sphere vs Cycles (relative RMS):",
          ", ".join(f"{100 * e:.1f} %" for e in errors))
    assert all(e < 0.10 for e in errors), errors
    renders = world_render.stats["renders"]
    floor.location.x += 0.0  # an update that changes nothing in the World: no render
    bpy.context.view_layer.update()
    assert world_render.stats["renders"] == renders
    assert np.linalg.norm(shown[0] - shown[1]) > 0.1 * np.linalg.norm(shown[0])
    np.testing.assert_array_equal(layout.read_transfer(floor.data)[0], stored)



def test_a_failed_render_is_named_and_leaves_the_world_out(empty_scene, monkeypatch):
    import sys

    world = _sky(empty_scene, 0.7)
    monkeypatch.setattr(world_render, "_child_command",
                        lambda args: [sys.executable, "-c", "import sys; sys.stderr.write('no Cycles here'); sys.exit(3)"])
    notes = []
    assert scene_lights.world_sh(world, 2, notes) is None
    assert len(notes) == 1 and "World 'World'" in notes[0] and "exit 3: no Cycles here" in notes[0], notes


@pytest.mark.slow
def test_the_ui_path_lights_the_preview_when_the_render_lands(addon, monkeypatch):
    """As in the UI (no blocking): a Sky World set while the preview is on first shows no World and
    a note; when the child's result is collected, ``handlers.on_world_ready`` re-syncs the preview
    and the node group's output equals the numpy shading with the projected World (nodes vs numpy
    measured ≤ 1e-5 relative elsewhere; 1e-4 asserted)."""
    from tests.test_preview import bake, bake_positions, preview_scene, reference

    scene = addon
    ob, field, _ = preview_scene(bpy, scene, 3, "LOCAL", 0, subdiv=4)
    pb = bake_positions(bpy, ob)
    scene.prt.preview = True
    bpy.context.view_layer.update()
    monkeypatch.setattr(world_render, "should_block", lambda: False)
    world_render.forget()
    _sky(scene, 0.6)
    bpy.context.view_layer.update()  # the handler starts the child and returns
    assert world_render.pending()
    dark = bake(bpy, ob)
    assert np.abs(dark).max() < 1e-6  # meanwhile no World: this one was never rendered before
    deadline = time.monotonic() + 120.0
    while world_render.pending() and time.monotonic() < deadline:
        world_render.poll()  # the timer's work; on_ready → handlers.on_world_ready
        time.sleep(0.05)
    got = bake(bpy, ob)
    ref = reference(bpy, scene, ob, field, pb)
    assert ref.max() > 0.05
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * ref.max())
