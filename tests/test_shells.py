"""Distance-aware transfer (issue 12): the shell reference estimator and the shell weights (no bpy)."""

import math

import numpy as np
import pytest

from prt_addon.core import lights, sh, shells
from prt_addon.core.transfer import bake_transfer


def grid(size, cuts, z=0.0, centre=(0.0, 0.0)):
    """A square grid in the plane z, normal +z: positions (V, 3), normals, triangles."""
    t = np.linspace(-size / 2, size / 2, cuts + 1)
    x, y = np.meshgrid(t + centre[0], t + centre[1], indexing="ij")
    p = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)
    idx = np.arange(p.shape[0]).reshape(cuts + 1, cuts + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tri = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return p, np.tile([0.0, 0.0, 1.0], (p.shape[0], 1)), tri


def uv_sphere(radius, centre, segments=24, rings=12):
    th = np.linspace(0, math.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * math.pi, segments, endpoint=False)
    st, ct = np.sin(th)[:, None], np.cos(th)[:, None]
    ring = np.stack([st * np.cos(ph), st * np.sin(ph), np.broadcast_to(ct, st.shape * np.array([1, segments]))], -1)
    n = np.concatenate([[[0, 0, 1]], ring.reshape(-1, 3), [[0, 0, -1]]])
    tris = []
    top, bottom = 0, n.shape[0] - 1
    for j in range(segments):
        j2 = (j + 1) % segments
        tris.append([top, 1 + j, 1 + j2])
        for i in range(rings - 2):
            a, b = 1 + i * segments + j, 1 + i * segments + j2
            c, d = a + segments, b + segments
            tris += [[a, c, d], [a, d, b]]
        base = 1 + (rings - 2) * segments
        tris.append([base + j, bottom, base + j2])
    return np.asarray(centre) + radius * n, n, np.array(tris)


def join(*meshes):
    ps, ns, ts, off = [], [], [], 0
    for p, n, t in meshes:
        ps.append(p)
        ns.append(n)
        ts.append(t + off)
        off += p.shape[0]
    return np.concatenate(ps), np.concatenate(ns), np.concatenate(ts)


ORDER = 4


def one_receiver_with_plate(height, plate=30.0):
    """Receiver at the origin facing +z (its own tiny floor patch) and a plate at ``height``."""
    floor = grid(0.02, 1)
    return join(floor, grid(plate, 2, z=height))


def local_shade(transfer_eff, light, point):
    l = lights.sphere_light_sh(light, point[None], ORDER)[0, :, 0]
    return float(transfer_eff @ l)


def effective(tr, knots, light, point, normal):
    s = shells.light_shell_distance(light.position, light.radius, point[None])
    w = shells.shell_weights(s, knots)
    u = sh.clamped_cosine_coeffs(normal[None], ORDER)
    return shells.blend_shells(tr, w, u)[0]


def test_occluder_beyond_the_light_does_not_shadow():
    p, n, t = one_receiver_with_plate(3.0)
    radii = np.array([0.5, 2.0, np.inf])
    knots = shells.shell_knots(radii, 6.0)
    tr = shells.shell_transfer_reference(p, n, t, ORDER, 256, radii, seed=1, receivers=np.array([0]))
    u = sh.clamped_cosine_coeffs(n[:1], ORDER)[0]
    # shells nearer than the plate are exactly unoccluded, the ∞ shell is shadowed
    assert np.max(np.abs(tr[0, 0] - u)) < 1e-6 and np.max(np.abs(tr[0, 1] - u)) < 1e-6
    assert tr[0, 2, 0] < 0.2 * u[0]
    light = lights.SphereLight(position=(0.0, 0.0, 1.0), radius=0.1, power=100.0)
    lit = local_shade(effective(tr, knots, light, p[0], n[0]), light, p[0])
    assert abs(lit - local_shade(u, light, p[0])) < 1e-6 * abs(lit)


def test_occluder_between_receiver_and_light_shadows():
    p, n, t = one_receiver_with_plate(0.5)
    radii = np.array([0.25, 1.0, np.inf])
    knots = shells.shell_knots(radii, 6.0)
    tr = shells.shell_transfer_reference(p, n, t, ORDER, 256, radii, seed=1, receivers=np.array([0]))
    u = sh.clamped_cosine_coeffs(n[:1], ORDER)[0]
    light = lights.SphereLight(position=(0.0, 0.0, 2.0), radius=0.1, power=100.0)
    lit = local_shade(effective(tr, knots, light, p[0], n[0]), light, p[0])
    assert lit < 0.05 * local_shade(u, light, p[0])


def test_shells_are_nested_for_a_single_occluder():
    floor = grid(2.0, 8)
    p, n, t = join(floor, uv_sphere(0.3, (0.4, 0.2, 0.7)))
    radii = np.array([0.2, 0.5, 0.7, 0.9, 1.5, np.inf])
    recv = np.arange(floor[0].shape[0])
    tr = shells.shell_transfer_reference(p, n, t, ORDER, 128, radii, seed=2, receivers=recv, blend=False)
    # the uniform-light term T_00 only loses light as the shells grow
    assert np.all(np.diff(tr[:, :, 0], axis=1) <= 1e-12)
    # and for every light direction: a cap light's shading falls shell by shell
    light = lights.SphereLight(position=(0.5, 0.3, 2.0), radius=0.3, power=100.0)
    l_sh = lights.sphere_light_sh(light, p[recv], ORDER)[:, :, 0]
    u = sh.clamped_cosine_coeffs(n[recv], ORDER)
    occluded = np.einsum("ni,ni->n", u, l_sh)[:, None] - np.einsum("nki,ni->nk", tr, l_sh)
    visible = occluded[:, -1] > 1e-9
    assert visible.any()
    # nested occluded-ray sets: shell k's occluded part is a subset of shell k+1's; per receiver
    # T_k(R) − T_∞ is a sum over the rays hit between R_k and ∞, non-negative in T_00
    assert np.all(tr[:, :-1, 0] >= tr[:, -1:, 0] - 1e-12)


def test_infinite_shell_equals_the_production_bake():
    """Same seed, same rays: the reference's ∞ shell is the bake's SHADOWED transfer to 1e-10
    (not bit-identical: the bake sums a basis table rounded to a 2^-52-relative grid in each
    receiver's local frame and rotates it, the reference evaluates the basis at every ray; its
    boundary nudge is a re-implementation, equal up to round-off)."""
    floor = grid(3.0, 12)
    p, n, t = join(floor, uv_sphere(0.5, (0.2, 0.0, 0.8)), grid(3.0, 6, z=0.0, centre=(3.0, 0.0)))
    for samples in (16, 256):
        ref = shells.shell_transfer_reference(p, n, t, ORDER, samples, [np.inf], seed=5)[:, 0]
        bake = bake_transfer(p, n, t, order=ORDER, samples=samples, seed=5).transfer
        assert np.max(np.abs(ref - bake)) < 1e-10


def test_light_at_infinity_gives_the_infinite_shell_bit_identical():
    rng = np.random.default_rng(0)
    tr = rng.normal(size=(50, 3, 9))
    u = rng.normal(size=(50, 9))
    knots = shells.shell_knots(shells.shell_radii(5.0, 3), 5.0)
    for s in (5.0, 7.5, 1e6, 1e300, np.inf):
        w = shells.shell_weights(np.full(50, s), knots)
        assert np.array_equal(shells.blend_shells(tr, w, u), tr[:, -1])


# --------------------------------------------------------------------------- weights


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("count", [1, 2, 3, 4, 6])
def test_weights_partition_of_unity_and_edge_cases(dtype, count):
    diag = 6.0
    radii = shells.shell_radii(diag, count)
    knots = shells.shell_knots(radii, diag)
    s = np.concatenate([[-np.inf, -1e30, -5.0, -1e-30, 0.0, 1e-45, 1e-30, 1e-7], knots, knots * (1 + 1e-6),
                        knots * (1 - 1e-6), np.geomspace(1e-6, 1e6, 101), [1e30, 3e38, np.inf]]).astype(dtype)
    w = shells.shell_weights(s, knots, dtype=dtype)
    assert w.dtype == dtype
    assert np.all(np.isfinite(w)) and np.all(w >= 0) and np.all(w <= 1)
    tol = 1e-6 if dtype == np.float32 else 1e-12
    assert np.max(np.abs(w.sum(axis=-1) - 1.0)) < tol
    # at or inside the light: the unshadowed transfer; at or past the scene diagonal: today's
    assert np.all(w[s <= 0, 0] == 1.0)
    assert np.all(w[s >= knots[-1], -1] == 1.0)
    # exactly at a radius: that shell alone
    for k, r in enumerate(knots):
        wk = shells.shell_weights(np.array([r], dtype=dtype), knots, dtype=dtype)[0]
        assert abs(wk[k + 1] - 1.0) < 10 * tol


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_weights_are_continuous(dtype):
    knots = shells.shell_knots(shells.shell_radii(6.0, 4), 6.0)
    s = np.concatenate([[0.0], knots]).astype(np.float64)
    for x in s:
        for h in (1e-4, 1e-5):
            lo = shells.shell_weights(np.array([x - h * max(x, 1e-3)], dtype=dtype), knots, dtype=dtype)
            hi = shells.shell_weights(np.array([x + h * max(x, 1e-3)], dtype=dtype), knots, dtype=dtype)
            assert np.max(np.abs(lo - hi)) < 20 * h
    # fine sweep: no jump bigger than the slope allows
    xs = np.geomspace(1e-4, 100.0, 20001).astype(dtype)
    w = shells.shell_weights(xs, knots, dtype=dtype)
    assert np.max(np.abs(np.diff(w, axis=0))) < 5e-3


def test_weights_float32_match_float64():
    knots = shells.shell_knots(shells.shell_radii(6.0, 3), 6.0)
    s = np.geomspace(1e-6, 1e6, 1001)
    w64 = shells.shell_weights(s, knots)
    w32 = shells.shell_weights(s.astype(np.float32), knots, dtype=np.float32)
    assert np.max(np.abs(w64 - w32)) < 1e-5


def test_weights_without_zero_shell_and_single_shell():
    knots = shells.shell_knots([np.inf], 6.0)
    w = shells.shell_weights(np.array([0.0, 1.0, 100.0]), knots, zero_shell=False)
    assert np.array_equal(w, [[0, 1], [0, 1], [0, 1]])  # today's transfer everywhere


def test_unshadowed_dot_matches_the_coefficients():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(20, 3))
    d = rng.normal(size=(20, 3))
    shape = rng.uniform(size=(20, 6))
    u = sh.clamped_cosine_coeffs(n, 6)
    l_sh = sh.zonal_to_coeffs(shape, d, 6)
    assert np.allclose(shells.unshadowed_light_dot(n, d, shape, 6), np.einsum("ni,ni->n", u, l_sh), atol=1e-12)


def test_radii_are_log_spaced_below_the_diagonal():
    r = shells.shell_radii(8.0, 4, inner_fraction=1 / 8)
    assert np.isinf(r[-1]) and np.allclose(r[:-1], [1.0, 2.0, 4.0])
    assert np.allclose(shells.shell_knots(r, 8.0), [1, 2, 4, 8])
    assert np.array_equal(shells.shell_radii(8.0, 1), [np.inf])


def test_local_shell_sum_equals_blended_transfer_shading():
    rng = np.random.default_rng(4)
    n_pts, order = 30, 5
    pts = rng.uniform(-1, 1, size=(30, 3))
    nrm = rng.normal(size=(30, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    tr = rng.normal(size=(n_pts, 3, order * order))
    knots = shells.shell_knots(shells.shell_radii(3.0, 3), 3.0)
    light = lights.SphereLight(position=(0.2, 0.1, 0.5), radius=0.3, power=50.0)
    s = shells.light_shell_distance(light.position, light.radius, pts)
    t_eff = shells.blend_shells(tr, shells.shell_weights(s, knots), sh.clamped_cosine_coeffs(nrm, order))
    from prt_addon.core import shading
    expect = shading.local_sum(t_eff, pts, [light])
    assert np.allclose(shells.local_shell_sum(tr, pts, nrm, light, knots), expect, rtol=1e-10, atol=1e-12)


def test_weights_accept_the_radii_directly():
    r = shells.shell_radii(6.0, 4)
    s = np.geomspace(1e-3, 1e3, 50)
    expect = shells.shell_weights(s, shells.shell_knots(r, 6.0))
    assert np.allclose(shells.shell_weights(s, r), expect, atol=1e-12)
    assert np.array_equal(shells.shell_weights(s, r, scene_diagonal=6.0), expect)
    with pytest.raises(ValueError):
        shells.shell_weights(s, shells.shell_radii(6.0, 2))


# --------------------------------------------------------------------------- Blender math nodes


def _weight_nodes(nt, s_socket, knots):
    """The node-friendly weights of ``shell_weights`` from Math nodes only → K+1 sockets."""

    def math(op, a, b, clamp=False):
        node = nt.nodes.new("ShaderNodeMath")
        node.operation = op
        node.use_clamp = clamp
        for i, v in enumerate((a, b)):
            if isinstance(v, (int, float)):
                node.inputs[i].default_value = float(v)
            else:
                nt.links.new(v, node.inputs[i])
        return node.outputs[0]

    x = math("MINIMUM", math("MAXIMUM", s_socket, -shells.S_CEIL), shells.S_CEIL)
    ell = math("LOGARITHM", math("MAXIMUM", x, shells.S_FLOOR), float(np.e))
    lk = np.log(knots)
    inv_r1 = 1.0 / knots[0]
    out = [math("ADD", math("MULTIPLY", x, -inv_r1), 1.0, clamp=True)]
    rise = math("MULTIPLY", x, inv_r1, clamp=True)
    for k in range(len(knots)):
        if k > 0:
            rise = math("MULTIPLY", math("SUBTRACT", ell, float(lk[k - 1])), 1.0 / (lk[k] - lk[k - 1]), clamp=True)
        if k + 1 < len(knots):
            fall = math("MULTIPLY", math("SUBTRACT", float(lk[k + 1]), ell), 1.0 / (lk[k + 1] - lk[k]), clamp=True)
            out.append(math("MINIMUM", rise, fall))
        else:
            out.append(rise)
    return out


@pytest.mark.slow
def test_weights_from_blender_math_nodes_match_float32(empty_scene):
    """Cycles EMIT bake of a material computing the weights with Math nodes == float32 numpy."""
    import bpy

    scene = empty_scene
    knots = shells.shell_knots(shells.shell_radii(6.0, 3), 6.0)
    s = np.concatenate([[-3e38, -1e30, -2.0, -1e-30, 0.0, 1e-38, 1e-30, 1e-7, 1e-3], knots,
                        knots * (1 + 1e-5), knots * (1 - 1e-5), np.geomspace(1e-3, 1e3, 40), [1e30, 3e38]])
    # one separate triangle per value (all three corners equal), so the inset bake sample sees s exactly
    verts, faces = [], []
    for i in range(s.size):
        x = 3.0 * i
        verts += [(x, 0, 0), (x + 1, 0, 0), (x, 1, 0)]
        faces.append((3 * i, 3 * i + 1, 3 * i + 2))
    me = bpy.data.meshes.new("weights")
    me.from_pydata(verts, [], faces)
    attr = me.attributes.new("s", "FLOAT", "POINT")
    attr.data.foreach_set("value", np.repeat(s, 3).astype(np.float32))
    ob = bpy.data.objects.new("weights", me)
    scene.collection.objects.link(ob)
    mat = bpy.data.materials.new("weights")
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    comb = nt.nodes.new("ShaderNodeCombineXYZ")
    node = nt.nodes.new("ShaderNodeAttribute")
    node.attribute_name = "s"
    w = _weight_nodes(nt, node.outputs["Fac"], knots)
    nt.links.new(comb.outputs[0], em.inputs["Color"])
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    me.materials.append(mat)
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.cycles.device = "CPU"
    scene.render.bake.target = "VERTEX_COLORS"
    bpy.context.view_layer.update()
    baked = []
    for group in (w[0:3], w[3:]):
        for i, sock in enumerate(group):
            nt.links.new(sock, comb.inputs[i])
        for i in range(len(group), 3):
            for link in list(comb.inputs[i].links):
                nt.links.remove(link)
            comb.inputs[i].default_value = 0.0
        col = me.attributes.get("_bake") or me.attributes.new("_bake", "FLOAT_COLOR", "POINT")
        me.attributes.active_color = col
        ob.select_set(True)
        bpy.context.view_layer.objects.active = ob
        bpy.ops.object.bake(type="EMIT")
        vals = np.empty(len(me.vertices) * 4, dtype=np.float32)
        col.data.foreach_get("color", vals)
        baked.append(vals.reshape(-1, 4)[::3, : len(group)])
    nodes = np.concatenate(baked, axis=1)
    ref = shells.shell_weights(s.astype(np.float32), knots, dtype=np.float32)
    assert np.all(np.isfinite(nodes))
    print("node weights vs float32 numpy: max abs diff", float(np.max(np.abs(nodes - ref))), "max", float(nodes.max()))
    assert np.max(np.abs(nodes - ref)) < 2e-5


# --------------------------------------------------------------------------- the production bake


def _bake_knots(baked):
    return shells.shell_knots(np.concatenate([baked.shell_radii, [np.inf]]), baked.shell_top)


def _shell_scene():
    floor = grid(3.0, 12)
    return join(floor, uv_sphere(0.5, (0.2, 0.0, 0.8)), grid(3.0, 6, z=0.0, centre=(3.0, 0.0)))


def test_production_shells_match_the_reference_at_finite_radii():
    """``bake_transfer(shells=3)`` against ``shells.shell_transfer_reference`` at the bake's own
    radii: 1e-10, as at ∞, on every receiver none of whose rays ends within 1e-5 (relative) of a
    radius (the bake compares embree's float32 ``t``, the reference a float64 distance from the
    barycentrics: such a ray may fall on either side)."""
    p, n, t = _shell_scene()
    for samples in (16, 256):
        baked = bake_transfer(p, n, t, order=ORDER, samples=samples, seed=5, shells=3)
        assert baked.shells.shape == (p.shape[0], 3, ORDER * ORDER) and baked.shell_radii.shape == (2,)
        radii = np.concatenate([baked.shell_radii, [np.inf]])
        assert np.allclose(radii[:-1], shells.shell_radii(baked.shell_top, 3)[:-1], rtol=0, atol=0)
        ref = shells.shell_transfer_reference(p, n, t, ORDER, samples, radii, seed=5)
        near = np.zeros(p.shape[0], dtype=bool)
        for rec in shells.trace_hits(p, n, t, samples, seed=5, order=ORDER):
            rel = np.abs(rec["t"][:, :, None] / radii[None, None, :-1] - 1.0)
            near[rec["ids"]] = (rel < 1e-5).any(axis=(1, 2))
        assert np.count_nonzero(near) <= 2
        assert np.max(np.abs(ref[~near] - baked.shells[~near])) < 1e-10
        # the finite shells do see occluders (the sphere is 0.3–1.3 m above the floor)
        assert np.max(np.abs(baked.shells[:, 0] - baked.shells[:, 2])) > 0.05


def test_production_shells_keep_the_classic_bake_bit_identical():
    p, n, t = _shell_scene()
    albedo = np.full(t.shape[0], 0.6)
    for kind in ("SHADOWED", "INTERREFLECTED"):
        kw = dict(order=ORDER, samples=32, kind=kind, bounces=2, albedo=albedo, seed=3)
        plain = bake_transfer(p, n, t, **kw)
        one = bake_transfer(p, n, t, shells=1, **kw)
        three = bake_transfer(p, n, t, shells=3, **kw)
        assert plain.shells is None and one.shells is None and one.stats.shells == 1
        for other in (one, three):
            assert np.array_equal(other.transfer, plain.transfer)
            assert np.array_equal(other.stderr, plain.stderr)
            assert np.array_equal(other.visibility, plain.visibility)
        assert three.stats.shells == 3
        if kind == "SHADOWED":
            assert np.array_equal(three.shells[:, -1], three.transfer)
            shadowed = three
        else:  # the shells are the direct transfer, as a SHADOWED bake's
            assert np.array_equal(three.shells, shadowed.shells)
    # unshadowed: no rays, no shells
    assert bake_transfer(p, n, t, order=ORDER, samples=8, kind="UNSHADOWED", shells=3).shells is None


def test_production_occluder_beyond_the_light_does_not_shadow():
    p, n, t = one_receiver_with_plate(3.0, plate=4.0)
    baked = bake_transfer(p, n, t, order=ORDER, samples=256, seed=1, shells=3, receivers=np.array([0]))
    assert baked.shell_radii[1] < 3.0  # both finite shells end before the plate
    u = sh.clamped_cosine_coeffs(n[:1], ORDER)
    assert np.max(np.abs(baked.shells[0, :2] - u)) < 1e-12
    assert baked.shells[0, 2, 0] < 0.8 * u[0, 0]
    light = lights.SphereLight(position=(0.0, 0.0, 1.0), radius=0.1, power=100.0)
    knots = _bake_knots(baked)
    lit = shells.local_shell_sum(baked.shells, p[:1], n[:1], light, knots)[0, 0]
    free = shells.local_shell_sum(np.repeat(u[:, None], 3, axis=1), p[:1], n[:1], light, knots)[0, 0]
    assert lit > 0 and abs(lit - free) < 1e-6 * abs(free)
    today = float(baked.transfer[0] @ lights.sphere_light_sh(light, p[:1], ORDER)[0, :, 0])
    assert today < 0.8 * lit


def test_production_occluder_between_receiver_and_light_shadows():
    p, n, t = one_receiver_with_plate(0.5, plate=4.0)
    baked = bake_transfer(p, n, t, order=ORDER, samples=256, seed=1, shells=3, receivers=np.array([0]))
    u = sh.clamped_cosine_coeffs(n[:1], ORDER)
    light = lights.SphereLight(position=(0.0, 0.0, 2.0), radius=0.1, power=100.0)
    knots = _bake_knots(baked)
    lit = shells.local_shell_sum(baked.shells, p[:1], n[:1], light, knots)[0, 0]
    free = shells.local_shell_sum(np.repeat(u[:, None], 3, axis=1), p[:1], n[:1], light, knots)[0, 0]
    assert lit < 0.05 * free


def test_production_shells_are_nested_for_a_single_occluder():
    floor = grid(2.0, 8)
    p, n, t = join(floor, uv_sphere(0.3, (0.4, 0.2, 0.7)))
    recv = np.arange(floor[0].shape[0])
    baked = bake_transfer(p, n, t, order=ORDER, samples=128, seed=2, shells=6, receivers=recv)
    assert np.all(np.diff(baked.shell_radii) > 0)
    assert np.all(np.diff(baked.shells[:, :, 0], axis=1) <= 1e-12)
    assert np.any(np.diff(baked.shells[:, :, 0], axis=1) < -1e-3)


def test_production_hit_records_are_the_first_pass_front_face_hits():
    """``keep_hits``: per baked vertex its front-face hits in ray order, the ones
    ``shells.trace_hits`` finds with the same rays (receivers off mesh boundaries, whose nudge
    is re-implemented there)."""
    p, n, t = _shell_scene()
    from prt_addon.core.geometry import boundary_vertices

    for kind, shell_count in (("SHADOWED", 3), ("INTERREFLECTED", 1)):
        recv = np.arange(0, p.shape[0], 3)
        baked = bake_transfer(p, n, t, order=ORDER, samples=32, seed=4, kind=kind, bounces=1,
                              albedo=np.full(t.shape[0], 0.5), receivers=recv, shells=shell_count, keep_hits=True)
        rows, counts, prim, u, v = baked.hits
        expect_rows = recv if kind == "SHADOWED" else np.union1d(recv, np.unique(t))
        assert np.array_equal(rows, expect_rows) and counts.shape == rows.shape
        assert prim.shape == u.shape == v.shape == (int(counts.sum()),)
        offs = np.concatenate([[0], np.cumsum(counts)])
        edge = boundary_vertices(t, p.shape[0])
        checked = 0
        for rec in shells.trace_hits(p, n, t, 32, seed=4, receivers=rows, order=ORDER):
            for r, vid in zip(rec["rows"], rec["ids"]):
                if edge[vid]:
                    continue
                mine = prim[offs[r]:offs[r + 1]]
                theirs = rec["prim"][r - rec["rows"][0]][rec["front"][r - rec["rows"][0]]]
                assert np.array_equal(mine, theirs)
                checked += 1
        assert checked > rows.size // 2


def test_hit_distance_is_the_closest_hit_of_intersect():
    """``EmbreeBackend.hit_distance`` (embreex's DISTANCE query, what the shells bake casts) is
    ``intersect(..., with_distance=True)``'s ``t`` bit for bit, finite exactly where ``intersect``
    and ``occluded`` find a hit; ``t`` is in units of the direction's length."""
    from prt_addon.core.rays import EmbreeBackend

    rng = np.random.default_rng(7)
    tv = rng.uniform(-0.6, 0.6, size=(300, 3, 3)) + rng.uniform(-1.5, 1.5, size=(300, 1, 3))
    o = rng.uniform(-0.2, 0.2, size=(20000, 3)).astype(np.float32)
    d = rng.normal(size=(20000, 3))
    d = (d / np.linalg.norm(d, axis=1)[:, None] * 2.0).astype(np.float32)
    be = EmbreeBackend(tv, threads=2, chunk=4096)
    try:
        prim, u, v, t = be.intersect(o, d, with_distance=True)
        dist = be.hit_distance(o, d)
        assert np.array_equal(dist, t) and dist.dtype == np.float32
        assert np.array_equal(np.isfinite(dist), prim >= 0) and np.array_equal(prim >= 0, be.occluded(o, d))
        assert 0.2 < np.mean(prim >= 0) < 0.95
        hit = prim >= 0
        tri = tv[prim[hit]]
        point = tri[:, 0] * (1 - u[hit] - v[hit])[:, None] + tri[:, 1] * u[hit, None] + tri[:, 2] * v[hit, None]
        assert np.allclose(o[hit] + t[hit, None] * d[hit], point, atol=1e-5)
    finally:
        be.close()
