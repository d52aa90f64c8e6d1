"""Each warning fires on a scene built to trigger it and stays silent on a clean scene."""

import math

import bpy
import pytest

from prt_addon.blender import compat, layout, warnings

import scenes  # noqa: E402  (scripts/scenes.py, on sys.path through conftest.py)


def _grid(name, size, cuts, location=(0.0, 0.0, 0.0)):
    return scenes.add_grid(bpy.context.scene, name, size, cuts, location)


def _ball(name, location, radius=0.5):
    return scenes.add_sphere(bpy.context.scene, name, radius, location, segments=16, rings=8)


def _room(name, size):
    """A closed box (a room) centred on the origin."""
    return scenes.add_cube(bpy.context.scene, name, size, (0.0, 0.0, 0.0))


def _kinds(scene):
    bpy.context.view_layer.update()
    return [(w.kind, w.object_name) for w in warnings.collect(scene)]


@pytest.fixture
def clean(addon):
    """A floor dense enough for shadows, a ball, a PRT light above, baked: no warning at all."""
    scene = addon
    scene.prt.order = 4
    scene.prt.samples = 16
    scene.prt.shells = 1  # visibility to infinity: the enclosure warnings below apply to Point lights
    floor = _grid("Floor", 4.0, 24)
    ball = _ball("Ball", (0.0, 0.0, 1.0))
    assert bpy.ops.prt.add_light() == {"FINISHED"}
    for ob in (floor, ball):
        ob.select_set(True)
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    return scene, floor, ball, bpy.data.objects["PRT Light"]


def test_clean_scene_is_silent(clean):
    scene, *_ = clean
    assert _kinds(scene) == []


def test_unbaked_clean_scene_is_silent(addon):
    _grid("Floor", 4.0, 24)
    _ball("Ball", (0.0, 0.0, 1.0))
    assert bpy.ops.prt.add_light() == {"FINISHED"}
    assert _kinds(addon) == []


def test_moving_a_baked_object_makes_it_and_what_it_shadows_stale(clean):
    scene, floor, ball, _light = clean
    ball.location.z += 0.25
    found = {(w.kind, w.object_name): w.message for w in (warnings.collect(scene))}
    assert "it moved" in found[("STALE", "Ball")]
    assert "casts shadows on it" in found[("STALE", "Floor")]
    ball.location.z -= 0.25
    assert _kinds(scene) == []  # back where it was baked: fresh again


def test_editing_a_mesh_makes_its_bake_stale(clean):
    scene, floor, _ball, _light = clean
    floor.data.vertices[5].co.z += 0.01
    floor.data.update()
    found = {(w.kind, w.object_name): w.message for w in warnings.collect(scene)}
    assert "its mesh changed" in found[("STALE", "Floor")]


def test_moving_the_light_does_not_make_the_bake_stale(clean):
    scene, _floor, _ball, light = clean
    light.location.x += 0.7  # the whole point of PRT: lights move freely
    assert _kinds(scene) == []


def test_unshadowed_bake_ignores_other_objects_moving(clean):
    scene, floor, ball, _light = clean
    scene.prt.transfer = "UNSHADOWED"
    floor.select_set(True)
    ball.select_set(False)
    assert bpy.ops.prt.bake(scope="SELECTED") == {"FINISHED"}
    ball.location.x += 1.0
    assert ("STALE", "Floor") not in _kinds(scene)


def test_changed_settings_are_named_until_the_next_bake(clean):
    scene, floor, ball, _light = clean
    scene.prt.order = 6
    scene.prt.bounces = 5  # not used by a Shadowed bake: not named
    found = [w for w in warnings.collect(scene) if w.kind == "SETTINGS"]
    assert sorted(w.object_name for w in found) == ["Ball", "Floor"]
    assert "(order 4 → 6)" in found[0].message
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    assert "SETTINGS" not in [k for k, _ in _kinds(scene)]


def test_coarse_mesh_fires_with_suggested_levels_and_the_fix_clears_it(clean):
    scene, *_ = clean
    _grid("Ground", 10.0, 1, location=(0.0, 0.0, -0.01))
    found = [w for w in warnings.collect(scene) if w.kind == "COARSE"]
    assert [w.object_name for w in found] == ["Ground"]
    assert "4 vertices over 100 m²" in found[0].message
    levels = found[0].levels
    assert levels >= 1
    assert bpy.ops.prt.subdivide_for_bake(object_name="Ground", levels=levels) == {"FINISHED"}
    assert "COARSE" not in [k for k, _ in _kinds(scene)]


def test_suggested_levels_reach_the_target_spacing():
    size = 48.0
    assert warnings.suggested_levels(1.0, size) == 0  # already at the 1/48 target
    assert warnings.suggested_levels(4.0, size) == 2  # 4 → 2 → 1
    assert warnings.suggested_levels(1e6, size) == warnings.MAX_SUGGESTED_LEVELS


def test_light_inside_a_closed_room_fires(clean):
    scene, _floor, _ball, light = clean
    _room("Room", 8.0)
    light.location = (0.5, -0.5, 2.0)
    found = [w for w in warnings.collect(scene) if w.kind == "LIGHT_INSIDE"]
    assert [w.object_name for w in found] == [light.name]
    assert "'Room'" in found[0].message
    light.location = (0.5, -0.5, 6.0)  # outside the room's bounds again
    assert "LIGHT_INSIDE" not in [k for k, _ in _kinds(scene)]


def test_distance_shells_make_a_point_light_in_a_room_moot(clean):
    """Baked with shells (the default 3) under the Local model, a Point light in a closed room is
    shadowed only by what lies in front of it: no warning. The Distant model, or a bake with one
    shell, still gets it."""
    scene, floor, ball, light = clean
    _room("Room", 8.0)
    light.location = (0.5, -0.5, 2.0)
    assert ("LIGHT_INSIDE", light.name) in _kinds(scene)  # the fixture bakes 1 shell
    scene.prt.shells = 3
    for ob in (floor, ball):
        ob.select_set(True)
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    assert warnings.shells_make_enclosure_moot(scene, [floor, ball])
    assert "LIGHT_INSIDE" not in [k for k, _ in _kinds(scene)]
    scene.prt.light_model = "DISTANT"
    assert ("LIGHT_INSIDE", light.name) in _kinds(scene)
    message = next(w.message for w in warnings.collect(scene) if w.kind == "LIGHT_INSIDE")
    assert "2 or more Shells" in message


def _plane(name, size, location, rotation=(0.0, 0.0, 0.0)):
    ob = _grid(name, size, 2, location)
    ob.rotation_euler = rotation
    return ob


def test_a_room_of_six_separate_walls_encloses_the_light(clean):
    scene, _floor, _ball, light = clean
    h, q = 5.0, math.pi / 2.0
    for name, loc, rot in [("Down", (0, 0, -h), (0, 0, 0)), ("Up", (0, 0, h), (0, 0, 0)),
                           ("E", (h, 0, 0), (0, q, 0)), ("W", (-h, 0, 0), (0, q, 0)),
                           ("N", (0, h, 0), (q, 0, 0)), ("S", (0, -h, 0), (q, 0, 0))]:
        _plane(name, 2 * h, loc, rot)
    bpy.context.view_layer.update()
    found = [w for w in warnings.collect(scene) if w.kind == "LIGHT_INSIDE"]
    assert [w.object_name for w in found] == [light.name]  # no single wall's box holds the light
    assert "100% of the directions" in found[0].message


def test_a_light_under_a_table_top_is_flagged_and_above_an_open_box_is_not(clean):
    scene, floor, _ball, light = clean
    top = _plane("TableTop", 40.0, (0.0, 0.0, 4.0))  # wide: it covers the upper hemisphere
    _plane("Ground", 40.0, (0.0, 0.0, -0.01))
    light.location = (0.3, 0.2, 2.5)
    bpy.context.view_layer.update()
    assert ("LIGHT_INSIDE", light.name) in _kinds(scene)
    top.location.z = -0.5  # now everything is below the light: half the sphere is free
    bpy.context.view_layer.update()
    assert ("LIGHT_INSIDE", light.name) not in _kinds(scene)


def test_enclosure_fraction_of_a_half_space():
    import bpy as _bpy

    _bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = _bpy.context.scene
    _plane("Ground", 1000.0, (0.0, 0.0, 0.0))
    _bpy.context.view_layer.update()
    fraction, names = warnings.enclosure(scene, _bpy.context.evaluated_depsgraph_get(), (0.0, 0.0, 1.0))
    # a huge plane 1 m below covers the lower hemisphere: half of 64 evenly spread directions
    # (the Fibonacci lattice is symmetric in z), less the few near the horizon that pass beyond
    # its edge 500 m away (none at this ratio)
    assert fraction == pytest.approx(0.5, abs=1.0 / 64) and names == ["Ground"]


def test_a_room_that_casts_no_shadow_does_not_count(clean):
    scene, _floor, _ball, light = clean
    room = _room("Room", 8.0)
    light.location = (0.9, -0.9, 0.7)  # inside the floor and ball's joint box: rays are cast
    room.visible_shadow = False  # Object › Visibility › Ray Visibility › Shadow: not an occluder
    bpy.context.view_layer.update()
    assert "LIGHT_INSIDE" not in [k for k, _ in _kinds(scene)]
    room.visible_shadow = True
    bpy.context.view_layer.update()
    assert ("LIGHT_INSIDE", light.name) in _kinds(scene)


def test_a_hidden_room_does_not_count(clean):
    scene, _floor, _ball, light = clean
    room = _room("Room", 8.0)
    room.hide_set(True)
    assert "LIGHT_INSIDE" not in [k for k, _ in _kinds(scene)]


def test_soft_falloff_is_modelled_both_ways_so_both_are_silent(clean):
    scene, _floor, _ball, light = clean
    assert warnings.soft_falloff_modelled() == {False, True}  # scene_lights models the disk too
    for setting in (False, True):
        light.data.use_soft_falloff = setting
        assert "SOFT_FALLOFF" not in [k for k, _ in _kinds(scene)]


def test_soft_falloff_fires_where_the_projection_does_not_model_it(clean, monkeypatch):
    scene, _floor, _ball, light = clean
    monkeypatch.setattr(warnings, "soft_falloff_modelled", lambda: frozenset({False}))
    light.data.use_soft_falloff = True
    found = [w for w in warnings.collect(scene) if w.kind == "SOFT_FALLOFF"]
    assert [w.object_name for w in found] == [light.name] and "turn it off" in found[0].message
    light.data.use_soft_falloff = False
    assert "SOFT_FALLOFF" not in [k for k, _ in _kinds(scene)]


@pytest.mark.parametrize("setting", ["spread", "shadow", "linking", "ies", "diffuse", "portal"])
def test_light_settings_prt_leaves_out_are_named(clean, setting):
    scene, *_ = clean
    ob = bpy.data.objects.new("Odd", bpy.data.lights.new("Odd", "AREA"))
    scene.collection.objects.link(ob)
    ob.location = (0.0, 0.0, 5.0)
    assert not [w for w in warnings.collect(scene) if w.kind == "UNSUPPORTED_LIGHT"]
    if setting == "spread":
        ob.data.spread = 1.0
    elif setting == "shadow":
        ob.data.use_shadow = False
    elif setting == "linking":
        ob.light_linking.receiver_collection = bpy.data.collections.new("Lit")
    elif setting == "ies":
        tree = compat.node_tree(ob.data)
        ies = tree.nodes.new("ShaderNodeTexIES")
        tree.links.new(ies.outputs[0], next(n for n in tree.nodes if n.type == "EMISSION").inputs["Strength"])
    elif setting == "diffuse":
        ob.visible_diffuse = False
    else:
        ob.data.cycles.is_portal = True
    bpy.context.view_layer.update()
    found = [w for w in warnings.collect(scene) if w.kind == "UNSUPPORTED_LIGHT"]
    word = {"spread": "spread", "shadow": "Shadow", "linking": "linking", "ies": "IES texture",
            "diffuse": "Diffuse ray visibility", "portal": "portal"}[setting]
    assert [w.object_name for w in found] == ["Odd"] and word in found[0].message, found
    assert "node tree" not in found[0].message  # an IES is named once, as an IES
    ob.hide_set(True)
    assert "UNSUPPORTED_LIGHT" not in [k for k, _ in _kinds(scene)]


def _emissive(ob, strength=5.0):
    mat = compat.new_material(f"{ob.name} glow")
    mat.node_tree.nodes["Principled BSDF"].inputs["Emission Strength"].default_value = strength
    mat.node_tree.nodes["Principled BSDF"].inputs["Emission Color"].default_value = (1.0, 0.5, 0.2, 1.0)
    ob.data.materials.append(mat)
    return mat


@pytest.mark.parametrize("what", ["emission", "shadow_catcher", "holdout", "diffuse", "world_diffuse",
                                  "world_volume"])
def test_scene_features_prt_leaves_out_are_named_once(clean, what):
    """Each thing Cycles renders and PRT does not model gets one LEFT_OUT message, only when used."""
    scene, floor, ball, _light = clean
    scene.prt.preview = True  # the preview's own emission copies are not emissive meshes
    assert "LEFT_OUT" not in [k for k, _ in _kinds(scene)]
    if what == "emission":
        glow = _emissive(ball, 0.0)  # an emission of strength 0 is no emission
        assert "LEFT_OUT" not in [k for k, _ in _kinds(scene)]
        glow.node_tree.nodes["Principled BSDF"].inputs["Emission Strength"].default_value = 5.0
        _emissive(floor)
    elif what == "diffuse":
        ball.visible_diffuse = False
        assert "LEFT_OUT" not in [k for k, _ in _kinds(scene)]  # only interreflections see it
        scene.prt.transfer = "INTERREFLECTED"
    elif what in ("shadow_catcher", "holdout"):
        setattr(ball, f"is_{what}", True)
    else:
        world = compat.default_world(scene)
        if what == "world_diffuse":
            world.cycles_visibility.diffuse = False
        else:
            tree = world.node_tree
            output = next(n for n in tree.nodes if n.type == "OUTPUT_WORLD")
            tree.links.new(tree.nodes.new("ShaderNodeVolumePrincipled").outputs[0], output.inputs["Volume"])
    found = [w for w in (bpy.context.view_layer.update() or warnings.collect(scene)) if w.kind == "LEFT_OUT"]
    word = {"emission": "Emissive", "shadow_catcher": "shadow catcher", "holdout": "holdout",
            "diffuse": "interreflections", "world_diffuse": "Diffuse ray visibility", "world_volume": "volume"}[what]
    assert len(found) == 1 and word in found[0].message, found
    if what == "emission":
        assert "'Ball'" in found[0].message and "'Floor'" in found[0].message


@pytest.mark.parametrize("kind", ["POINT", "SPOT"])
def test_shadow_off_is_modelled_for_local_point_and_spot_lights(clean, kind):
    """Shadow off on a Point or Spot light is shaded with the unshadowed transfer under the Local
    model (not named); under Distant it is shadowed as baked (named)."""
    scene, *_ = clean
    ob = bpy.data.objects.new("Free", bpy.data.lights.new("Free", kind))
    scene.collection.objects.link(ob)
    ob.location = (0.0, 0.0, 5.0)
    ob.data.use_shadow = False
    assert "UNSUPPORTED_LIGHT" not in [k for k, _ in _kinds(scene)]
    scene.prt.light_model = "DISTANT"
    found = [w for w in warnings.collect(scene) if w.kind == "UNSUPPORTED_LIGHT"]
    assert [w.object_name for w in found] == ["Free"] and "Distant" in found[0].message


@pytest.mark.parametrize("kind", ["SPOT", "AREA"])
def test_spot_and_area_lights_are_prt_lights_not_left_out(clean, kind):
    scene, *_ = clean
    ob = bpy.data.objects.new("Cone", bpy.data.lights.new("Cone", kind))
    scene.collection.objects.link(ob)
    ob.location = (0.0, 0.0, 5.0)
    assert not [w for w in warnings.collect(scene) if w.kind == "UNSUPPORTED_LIGHT"]


def _material_reading(ob, uv_maps=(), colours=()):
    """Give ``ob`` a material whose Base Color reads the named UV maps (through image textures)
    and colour attributes, mixed together."""
    mat = compat.new_material(f"{ob.name} reads")
    nt = mat.node_tree
    sources = []
    for name in uv_maps:
        uv = nt.nodes.new("ShaderNodeUVMap")
        uv.uv_map = name
        tex = nt.nodes.new("ShaderNodeTexImage")
        nt.links.new(uv.outputs[0], tex.inputs["Vector"])
        sources.append(tex.outputs["Color"])
    for name in colours:
        node = nt.nodes.new("ShaderNodeVertexColor")
        node.layer_name = name
        sources.append(node.outputs["Color"])
    colour = sources[0] if sources else None
    for other in sources[1:]:
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        nt.links.new(colour, mix.inputs[6])
        nt.links.new(other, mix.inputs[7])
        colour = mix.outputs[2]
    if colour is not None:
        nt.links.new(colour, nt.nodes["Principled BSDF"].inputs["Base Color"])
    ob.data.materials.clear()
    ob.data.materials.append(mat)
    return mat


@pytest.mark.parametrize("order, uv_maps, fires", [
    (7, 0, False),  # 13 attributes
    (7, 1, False),  # 13 + 1 = 14: exactly at the limit
    (7, 2, True),   # 15
    (8, 0, True),   # 16
])
def test_eevee_attribute_limit(addon, order, uv_maps, fires):
    ob = _grid("Floor", 4.0, 24)
    names = [f"UV{i}" for i in range(uv_maps)]
    for name in names:
        ob.data.uv_layers.new(name=name)
    _material_reading(ob, names)
    assert bpy.ops.prt.add_light() == {"FINISHED"}
    addon.prt.order = order
    found = [w for w in warnings.collect(addon) if w.kind == "EEVEE_LIMIT"]
    assert bool(found) == fires
    if fires:
        assert f"order {order}" in found[0].message and "'Floor'" in found[0].message


def test_eevee_limit_counts_colour_attributes_and_coloured_transfer():
    assert layout.attribute_count(4, 1) == 4
    assert layout.attribute_count(4, 3) == 12
    assert warnings.max_order_fitting(0, 1) == 7  # 14 × 4 = 56 ≥ 49
    assert warnings.max_order_fitting(0, 3) == 4  # 4 attributes per channel: 16 coefficients
    assert warnings.max_order_fitting(14, 1) == 0


def test_eevee_limit_uses_the_baked_order_and_ignores_prt_attributes(clean):
    scene, floor, _ball, _light = clean
    floor.data.color_attributes.new("paint", "FLOAT_COLOR", "POINT")
    scene.prt.order = 4
    assert len(floor.data.uv_layers) == 0
    names = ["paint"] + [f"paint{i}" for i in range(9)]
    for name in names[1:]:
        floor.data.color_attributes.new(name, "FLOAT_COLOR", "POINT")
    _material_reading(floor, colours=names)
    assert "EEVEE_LIMIT" not in [k for k, _ in _kinds(scene)]  # 4 PRT + 10 read = 14: at the limit
    floor.data.color_attributes.new("one_too_many", "BYTE_COLOR", "CORNER")
    assert "EEVEE_LIMIT" not in [k for k, _ in _kinds(scene)]  # not read by the material: free
    _material_reading(floor, colours=names + ["one_too_many"])
    found = [w for w in warnings.collect(scene) if w.kind == "EEVEE_LIMIT"]
    assert [w.object_name for w in found] == ["Floor"]
    assert "needs 15 attributes (11 read by its material)" in found[0].message


def test_an_unused_colour_attribute_neither_warns_nor_sends_the_preview_to_the_cpu(addon):
    """Issue 16 item 4: an order-7 floor (13 attributes) with a colour attribute and a UV map
    its material never reads: no EEVEE_LIMIT warning, and the preview stays on the GPU path —
    the warning and the fallback use one count (``preview.attribute_budget``)."""
    from prt_addon.blender import preview

    ob = _grid("Floor", 4.0, 24)
    ob.data.color_attributes.new("unused", "FLOAT_COLOR", "POINT")
    ob.data.uv_layers.new(name="UnusedUV")
    _material_reading(ob)
    assert bpy.ops.prt.add_light() == {"FINISHED"}
    addon.prt.order = 7
    addon.prt.samples = 4
    addon.prt.shells = 1  # the transfer alone: 13 attributes (distance shells would add theirs)
    ob.select_set(True)
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    assert "EEVEE_LIMIT" not in [k for k, _ in _kinds(addon)]
    assert preview.attribute_budget(ob, 7, 1) == (13, 0)
    assert not [m for m in preview.set_enabled(addon, True) if "'Floor'" in m]
    assert preview.node_group.group_node(ob.material_slots[0].material) is not None  # GPU path
    # Once the material reads both, both agree that 15 do not fit.
    preview.set_enabled(addon, False)
    _material_reading(ob, uv_maps=["UnusedUV"], colours=["unused"])
    assert preview.attribute_budget(ob, 7, 1) == (15, 2)
    assert "EEVEE_LIMIT" in [k for k, _ in _kinds(addon)]
    assert any("'Floor' at order 7 needs 15" in m for m in preview.set_enabled(addon, True))
    assert "EEVEE_LIMIT" in [k for k, _ in _kinds(addon)]


def test_panel_cache_redoes_geometry_checks_only_after_geometry_changes(clean, monkeypatch):
    scene, _floor, ball, light = clean
    calls = []
    real = warnings._geometry_warnings
    monkeypatch.setattr(warnings, "_geometry_warnings", lambda *a: calls.append(1) or real(*a))
    monkeypatch.setattr(warnings, "CACHE_SECONDS", 0.0)
    warnings.invalidate()
    assert warnings.cached(scene) == ([], True)
    assert warnings.cached(scene) == ([], True)
    assert len(calls) == 1  # nothing changed: the O(vertices) checks are not redone

    light.location.x += 0.5  # a light moving is not a geometry change ...
    light.visible_diffuse = False  # (a light setting PRT leaves out)
    bpy.context.view_layer.update()
    found, fresh = warnings.cached(scene)
    assert len(calls) == 1 and fresh
    assert [w.kind for w in found] == ["UNSUPPORTED_LIGHT"]  # ... but the light checks are redone
    light.visible_diffuse = True

    ball.location.z += 0.3  # the depsgraph handler marks the geometry checks due
    bpy.context.view_layer.update()
    found, fresh = warnings.cached(scene)
    assert len(calls) == 2 and fresh
    assert ("STALE", "Ball") in [(w.kind, w.object_name) for w in found]


def test_panel_cache_throttles_while_an_object_is_dragged(clean, monkeypatch):
    scene, _floor, ball, _light = clean
    monkeypatch.setattr(warnings, "CACHE_SECONDS", 1e9)
    warnings.invalidate()
    assert warnings.cached(scene) == ([], True)
    ball.location.z += 0.3
    bpy.context.view_layer.update()
    found, fresh = warnings.cached(scene)
    assert found == [] and not fresh  # the last result, flagged as due (the panel redraws later)
    monkeypatch.setattr(warnings, "CACHE_SECONDS", 0.0)
    found, fresh = warnings.cached(scene)
    assert fresh and ("STALE", "Ball") in [(w.kind, w.object_name) for w in found]


def test_handlers_are_removed_on_unregister(addon):
    from prt_addon.blender import handlers

    for name, fn in handlers._HANDLERS:
        assert getattr(bpy.app.handlers, name).count(fn) == 1
    handlers.unregister()
    try:
        for name, fn in handlers._HANDLERS:
            assert fn not in getattr(bpy.app.handlers, name)
    finally:
        handlers.register()


def test_world_bounds_follow_the_transform(addon):
    ob = _grid("Tile", 2.0, 1)
    ob.location = (10.0, 0.0, 0.0)
    ob.rotation_euler = (math.pi / 2.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    lo, hi = warnings.world_bounds(ob)
    assert tuple(lo) == pytest.approx((9.0, 0.0, -1.0), abs=1e-6)
    assert tuple(hi) == pytest.approx((11.0, 0.0, 1.0), abs=1e-6)


def test_eevee_limit_counts_the_distance_shells_the_preview_reads(clean):
    """Order 4 with 3 shells reads 12 attributes (fits); order 5 reads 3 × 7 = 21 (the CPU path)
    while the Local model has Point lights, only 7 under the Distant model."""
    scene, floor, ball, _light = clean
    scene.prt.shells = 3
    for ob in (floor, ball):
        ob.select_set(True)
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    assert "EEVEE_LIMIT" not in [k for k, _ in _kinds(scene)]
    scene.prt.order = 5
    assert bpy.ops.prt.bake(scope="VISIBLE") == {"FINISHED"}
    found = [w for w in warnings.collect(scene) if w.kind == "EEVEE_LIMIT" and w.object_name == "Floor"]
    assert found and "with 3 distance shells needs 21 attributes" in found[0].message
    assert "order ≤ 4 fits" in found[0].message
    scene.prt.light_model = "DISTANT"
    assert "EEVEE_LIMIT" not in [k for k, _ in _kinds(scene)]


def test_changing_the_shells_after_the_bake_says_so(clean):
    scene, *_ = clean  # baked with 1 shell
    assert "SETTINGS" not in [k for k, _ in _kinds(scene)]
    scene.prt.shells = 3
    found = [w for w in warnings.collect(scene) if w.kind == "SETTINGS"]
    assert found and "shells 1 → 3" in found[0].message
