"""glTF export (issue 15, docs/export.md): round trip, Blender's own geometry, an independent
reader against the CPU preview, and bad inputs.

The reader below is written from docs/export.md alone: it parses the .glb and shades in glTF
coordinates with its own numpy code. It imports nothing of the add-on's shading, SH or lights.
"""

import json
import math
import os
import struct
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# --------------------------------------------------------------------------- scenes


def _lit_scene(scene, *, shells=3, transfer="SHADOWED", bounces=0, soft=True, window="NONE", model="LOCAL"):
    """A floor, a ball (smooth), a flat cube (CORNER domain), a Point light, a Sun and a World."""
    import bpy
    import scenes

    from prt_addon.blender import bake, compat

    scenes.zero_world(scene, color=(0.6, 0.7, 1.0), strength=0.3)
    floor = scenes.add_grid(scene, "Floor", 4.0, 8)
    ball = scenes.add_sphere(scene, "Ball", 0.5, (-0.4, 0.3, 0.7), segments=12, rings=6)
    cube = scenes.add_cube(scene, "Cube", 0.6, (0.8, -0.6, 0.3))
    scenes.set_albedo(floor, 0.8)
    scenes.set_albedo(ball, (0.8, 0.3, 0.2))
    scenes.set_albedo(cube, (0.2, 0.6, 0.3))
    lamp = scenes.add_point_light(scene, "Lamp", (1.1, -0.4, 1.6), 0.3, 600.0, color=(1.0, 0.9, 0.8))
    compat.set_soft_falloff(lamp.data, soft)
    sun_data = bpy.data.lights.new("Sun", "SUN")
    sun_data.energy, sun_data.angle = 2.0, 0.3
    sun = bpy.data.objects.new("Sun", sun_data)
    sun.rotation_euler = (0.6, 0.3, 0.4)
    scene.collection.objects.link(sun)
    scene.prt.window, scene.prt.light_model = window, model
    bpy.context.view_layer.update()
    bake.bake_objects(scene, [floor, ball, cube], settings={
        "order": 3, "samples": 64, "transfer": transfer, "bounces": bounces, "shells": shells})
    return {"Floor": floor, "Ball": ball, "Cube": cube}


def _export(scene, path, names=None, atlas="float32"):
    from prt_addon.blender import export_gltf

    return export_gltf.export_glb(scene, str(path), names, atlas)


# --------------------------------------------------------------------------- an independent reader


def read_glb(path):
    data = open(path, "rb").read()
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2 and length == len(data)
    offset, doc, binary = 12, None, b""
    while offset < length:
        size, kind = struct.unpack_from("<II", data, offset)
        chunk = data[offset + 8: offset + 8 + size]
        if kind == 0x4E4F534A:
            doc = json.loads(chunk)
        elif kind == 0x004E4942:
            binary = chunk
        offset += 8 + size
    return doc, binary


_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_DTYPES = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}


def accessor(doc, binary, index):
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(_DTYPES[acc["componentType"]])
    comps = _COMPONENTS[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = view.get("byteStride", dtype.itemsize * comps)
    rows = [np.frombuffer(binary, dtype, comps, start + i * stride) for i in range(acc["count"])]
    return np.array(rows).reshape(acc["count"], comps) if comps > 1 else np.array(rows).ravel()


def _quat_matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def node_matrix(node):
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(node.get("rotation", (0, 0, 0, 1))) * np.array(node.get("scale", (1, 1, 1)))
    m[:3, 3] = node.get("translation", (0, 0, 0))
    return m


def world_matrices(doc):
    out, parent = {}, {}
    for i, node in enumerate(doc["nodes"]):
        for child in node.get("children", []):
            parent[child] = i

    def world(i):
        if i not in out:
            local = node_matrix(doc["nodes"][i])
            out[i] = local if i not in parent else world(parent[i]) @ local
        return out[i]

    for i in range(len(doc["nodes"])):
        world(i)
    return out


def basis(dirs, order):
    """Real SH with Condon–Shortley phase, index l(l+1)+m (docs/export.md, "SH convention")."""
    d = np.asarray(dirs, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    z, phi = d[:, 2], np.arctan2(d[:, 1], d[:, 0])
    out = np.zeros((d.shape[0], order * order))
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    for m in range(order):
        pmm = (-1.0) ** m * math.prod(range(1, 2 * m, 2)) * s ** m  # P_m^m with (2m−1)!!
        plm = {m: pmm}
        if m + 1 < order:
            plm[m + 1] = z * (2 * m + 1) * pmm
        for l in range(m + 2, order):
            plm[l] = (z * (2 * l - 1) * plm[l - 1] - (l + m - 1) * plm[l - 2]) / (l - m)
        for l in range(m, order):
            k = math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - m) / math.factorial(l + m))
            if m == 0:
                out[:, l * (l + 1)] = k * plm[l]
            else:
                out[:, l * (l + 1) + m] = math.sqrt(2) * k * plm[l] * np.cos(m * phi)
                out[:, l * (l + 1) - m] = math.sqrt(2) * k * plm[l] * np.sin(m * phi)
    return out


def legendre(c, order):
    """P_l(c) and P_l'(c), l < order, as (len(c), order) arrays."""
    p, dp = np.zeros((len(c), order)), np.zeros((len(c), order))
    p[:, 0] = 1.0
    if order > 1:
        p[:, 1], dp[:, 1] = c, 1.0
    for l in range(1, order - 1):
        p[:, l + 1] = ((2 * l + 1) * c * p[:, l] - l * p[:, l - 1]) / (l + 1)
        dp[:, l + 1] = dp[:, l - 1] + (2 * l + 1) * p[:, l]
    return p, dp


def cap_shape(x, order):
    """f_l of docs/export.md (Point light, per point)."""
    inside = x >= 1.0
    xs = np.clip(x, 1e-12, 1.0 - 1e-16)
    gamma = np.sqrt(1.0 - xs * xs)
    _p, dp = legendre(gamma, order)
    f = np.zeros((len(x), order))
    f[:, 0] = 1.0 / (1.0 + gamma)
    for l in range(1, order):
        f[:, l] = dp[:, l] / (l * (l + 1))
    f[inside] = 0.0
    f[inside, 0] = 2.0
    return f


def clamped_cosine(order):
    a = np.zeros(order)
    a[0] = math.pi
    if order > 1:
        a[1] = 2 * math.pi / 3
    for l in range(2, order, 2):
        a[l] = 2 * math.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1)) * math.comb(l, l // 2) / 2 ** l
    return a


def spot_cone(light, w_hat, x):
    """A Spot's cone factor (docs/export.md, "A Spot light"): 1 for a Point light."""
    if light["kind"] != "spot":
        return np.ones(len(w_hat))
    axis = np.asarray(light["axis"], dtype=np.float64)
    gamma = np.arccos(np.clip(-w_hat @ (axis / np.linalg.norm(axis)), -1.0, 1.0))
    alpha = np.arcsin(np.clip(x, 0.0, 1.0))
    size, blend = min(max(light["spot_size"], 0.0), math.pi), min(max(light["spot_blend"], 0.0), 1.0)
    cos_half = math.cos(size / 2)
    width = (1.0 - cos_half) * blend
    inv_width = 1.0 / width if width > 1e-30 else 1e30

    def g(angle):
        t = np.clip((np.cos(np.clip(angle, 0.0, math.pi)) - cos_half) * inv_width, 0.0, 1.0)
        return t * t * (3.0 - 2.0 * t)

    b = alpha / math.sqrt(2.0)
    return 0.25 * g(np.abs(gamma - b)) + 0.5 * g(gamma) + 0.25 * g(gamma + b)


def area_cap(light, p):
    """An Area light's LOCAL shading (docs/export.md, "An Area light"): per point the unit
    direction of its irradiance vector, x = sin α of the cap of its solid angle, and where it lights."""
    verts, normal = np.asarray(light["vertices"], dtype=np.float64), np.asarray(light["normal"], dtype=np.float64)
    a = verts[None, :, :] - p[:, None, :]  # (N, K, 3) point → vertex
    omega = np.zeros(len(p))
    for i in range(1, len(verts) - 1):  # fan of triangles (0, i, i+1): Van Oosterom and Strackee
        u, v, w = a[:, 0], a[:, i], a[:, i + 1]
        lu, lv, lw = (np.linalg.norm(z, axis=1) for z in (u, v, w))
        det = np.einsum("nk,nk->n", u, np.cross(v, w))
        den = lu * lv * lw + np.einsum("nk,nk->n", u, v) * lw + np.einsum("nk,nk->n", v, w) * lu \
            + np.einsum("nk,nk->n", w, u) * lv
        omega += 2.0 * np.arctan2(det, den)
    omega = np.abs(omega)
    unit = a / np.linalg.norm(a, axis=2, keepdims=True)
    nxt = np.roll(unit, -1, axis=1)
    cross = np.cross(unit, nxt)
    theta = np.arctan2(np.linalg.norm(cross, axis=2), np.einsum("nkc,nkc->nk", unit, nxt))
    vec = 0.5 * np.einsum("nk,nkc->nc", theta, cross / np.maximum(np.linalg.norm(cross, axis=2, keepdims=True), 1e-300))
    vec *= np.sign(np.einsum("nc,nc->n", vec, verts.mean(axis=0) - p))[:, None]  # towards the light
    lit = ((p - verts.mean(axis=0)) @ normal > 0.0) & (omega > 0.0) & np.any(vec != 0.0, axis=1)
    f = np.clip(omega / (2 * math.pi), 0.0, 1.0)
    x = np.sqrt(np.maximum(f * (2.0 - f), 0.0))
    return vec / np.maximum(np.linalg.norm(vec, axis=1, keepdims=True), 1e-300), x, lit


def shell_weights(s, knots):
    s = np.clip(s, -1e30, 1e30)
    ell, lk, kk = np.log(np.maximum(s, 1e-30)), np.log(knots), len(knots)
    clamp = lambda t: np.minimum(np.maximum(t, 0.0), 1.0)  # noqa: E731
    w = np.zeros((len(s), kk + 1))
    w[:, 0] = clamp(1.0 - s / knots[0])
    for k in range(1, kk + 1):
        rise = clamp(s / knots[0]) if k == 1 else clamp((ell - lk[k - 2]) / (lk[k - 1] - lk[k - 2]))
        w[:, k] = np.minimum(rise, clamp((lk[k] - ell) / (lk[k] - lk[k - 1]))) if k < kk else rise
    return w


def unpack(doc, binary, prim, names, order):
    packed = np.concatenate([accessor(doc, binary, prim["attributes"][n]) for n in names], axis=1)
    return packed[:, :order * order].astype(np.float64)


def read_scene(path):
    """Per baked node: world positions, normals, transfer, shells, albedo, and the shaded E and L_out."""
    doc, binary = read_glb(path)
    worlds = world_matrices(doc)
    root = doc["extras"]["prt"]
    lights = []
    for i, node in enumerate(doc["nodes"]):
        ref = node.get("extensions", {}).get("KHR_lights_punctual")
        if ref is None:
            continue
        extras = doc["extensions"]["KHR_lights_punctual"]["lights"][ref["light"]].get("extras", {}).get("prt", {})
        if extras.get("kind") in ("point", "spot"):
            lights.append(dict(extras, position=worlds[i][:3, 3]))
    out = {}
    for i, node in enumerate(doc["nodes"]):
        if "mesh" not in node or "prt" not in doc["meshes"][node["mesh"]].get("extras", {}):
            continue
        mesh = doc["meshes"][node["mesh"]]
        meta, nprt = mesh["extras"]["prt"], node["extras"]["prt"]
        order, channels = meta["order"], meta["channels"]
        per = -(-order * order // 4)
        prim = mesh["primitives"][0]
        m = worlds[i]
        pos_local = accessor(doc, binary, prim["attributes"]["POSITION"]).astype(np.float64)
        nrm_local = accessor(doc, binary, prim["attributes"]["NORMAL"]).astype(np.float64)
        texels = None
        if meta.get("target") == "TEXTURE":  # shaded at the atlas's texel centres
            texels, pos_local, nrm_local = texel_centres(doc, binary, prim, meta, pos_local, nrm_local)
            fetch = atlas_reader(doc, binary, meta, texels["uv"])
        else:
            def fetch(group):
                return unpack(doc, binary, prim, group, order)
        p = pos_local @ m[:3, :3].T + m[:3, 3]
        n = nrm_local @ np.linalg.inv(m[:3, :3])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        names = meta["attributes"]
        t = np.stack([fetch(names[c * per:(c + 1) * per]) for c in range(channels)], axis=1)
        local = root["light_model"] == "LOCAL"
        # LOCAL: the node's distant light; DISTANT: Suns + World, and the Point lights at the centre
        dist = np.array(nprt["distant"] if local else nprt["shared"])  # (n², 3)
        sigma = np.array(nprt["window_factors"])
        bands = np.repeat(np.arange(order), 2 * np.arange(order) + 1)
        total = np.einsum("nci,ic->nc", t, dist) if channels == 3 else (t[:, 0] @ dist)
        shells = None
        if meta["shells"] > 1:
            stored = [fetch(g) for g in meta["shell_attributes"]]
            if len(stored) < meta["shells"]:
                stored.append(t[:, 0])
            shells = np.stack(stored, axis=1)  # (N, K, n²)
        at = p if local else np.broadcast_to(np.array(nprt["center"]), p.shape)

        def light_sum(lv, f, w_hat, s):
            """Λ (N, c) of a light ``L = amplitude · lv`` (``lv = f_l y_lm(ω̂)``) at shell distance ``s``."""
            if shells is None or not local:
                return np.einsum("nci,ni->nc", t, lv) if channels == 3 else (t[:, 0] * lv).sum(1)[:, None]
            w = shell_weights(s, np.array(meta["shell_knots"]))
            pl, _dp = legendre(np.einsum("ij,ij->i", n, w_hat), order)
            a = clamped_cosine(order) / math.pi * (2 * np.arange(order) + 1) / (4 * math.pi)
            unshadowed = (pl * a * f).sum(1)
            lam = (w[:, 0] * unshadowed + np.einsum("nk,nki,ni->n", w[:, 1:], shells, lv))[:, None]
            return lam + np.einsum("nci,ni->nc", t - shells[:, None, -1], lv)

        for light in lights:
            v = np.asarray(light["position"]) - at
            d = np.linalg.norm(v, axis=1)
            w_hat = v / d[:, None]
            r, soft = light["radius"], float(light["soft_falloff"])
            q = np.maximum(np.sqrt(d * d + soft * r * r), 1e-9)
            amp = np.asarray(light["color"]) * light["power"] / (2 * math.pi * np.maximum(q, r)[:, None] ** 2)
            amp = amp * spot_cone(light, w_hat, r / q)[:, None]
            f = cap_shape(r / q, order) * sigma
            lv = basis(w_hat, order) * f[:, bands]  # (N, n²), L = amp · lv
            total = total + amp * light_sum(lv, f, w_hat, d - r)
        if local:  # Area lights: the equivalent cap, no window; shells at the enclosing sphere's distance
            for light in doc["scenes"][doc.get("scene", 0)]["extras"]["prt"].get("area_lights", []):
                if "vertices" not in light:
                    continue
                w_hat, x, lit = area_cap(light, p)
                f = 2 * math.pi * x[:, None] ** 2 * cap_shape(x, order)
                f[~lit] = 0.0
                verts = np.asarray(light["vertices"], dtype=np.float64)
                c = verts.mean(axis=0)
                s = np.linalg.norm(c - p, axis=1) - np.linalg.norm(verts - c, axis=1).max()
                total = total + np.asarray(light["radiance"]) * light_sum(basis(w_hat, order) * f[:, bands], f, w_hat, s)
        else:  # DISTANT: the Area lights projected at the centre
            total = total + (np.einsum("nci,ic->nc", t, np.array(nprt["areas"])) if channels == 3
                             else t[:, 0] @ np.array(nprt["areas"]))
        e = np.maximum(total, 0.0)
        material = doc["materials"][prim["material"]]
        albedo = np.array(material["pbrMetallicRoughness"].get("baseColorFactor", [1, 1, 1, 1])[:3])
        out[node["name"]] = {"p": p, "local": pos_local, "n_local": nrm_local, "E": e, "L": albedo * e,
                             "t": t, "shells": shells, "meta": meta, "prim": prim, "doc": doc, "texels": texels}
    return out


def texel_centres(doc, binary, prim, meta, pos_local, nrm_local):
    """docs/export.md, "Texture-target bakes": the centres of the tile's texels, in glTF texcoords,
    that a triangle of the primitive covers, with the position and normal interpolated there."""
    size = meta["atlas"]["texture_size"]
    c = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(c, c)  # texel (x, y): x across, y down the atlas (v = 0 first)
    uv = np.column_stack([u.ravel(), v.ravel()])
    tex = accessor(doc, binary, prim["attributes"][meta["texcoord"]]).astype(np.float64)
    tris = accessor(doc, binary, prim["indices"]).reshape(-1, 3)
    index = np.full(len(uv), -1)
    bary = np.zeros((len(uv), 3))
    for k, (a, b, cc) in enumerate(tris):
        e1, e2, d = tex[b] - tex[a], tex[cc] - tex[a], uv - tex[a]
        det = e1[0] * e2[1] - e1[1] * e2[0]
        if abs(det) < 1e-20:
            continue
        w1 = (d[:, 0] * e2[1] - d[:, 1] * e2[0]) / det
        w2 = (e1[0] * d[:, 1] - e1[1] * d[:, 0]) / det
        inside = (w1 >= -1e-9) & (w2 >= -1e-9) & (w1 + w2 <= 1 + 1e-9) & (index < 0)
        index[inside] = k
        bary[inside] = np.column_stack([1 - w1 - w2, w1, w2])[inside]
    keep = np.flatnonzero(index >= 0)
    corners = tris[index[keep]]
    w = bary[keep][:, :, None]
    pos = (pos_local[corners] * w).sum(1)
    nrm = (nrm_local[corners] * w).sum(1)
    return {"uv": uv[keep], "texel": keep, "size": size}, pos, nrm


def atlas_pixels(doc, binary, meta):
    atlas = meta["atlas"]
    view = doc["bufferViews"][atlas["bufferView"]]
    dtype = {"float32": np.float32, "float16": np.float16}[atlas["component_type"]]
    data = np.frombuffer(binary, dtype, atlas["width"] * atlas["height"] * 4, view.get("byteOffset", 0))
    return data.reshape(atlas["height"], atlas["width"], 4).astype(np.float64)


def atlas_reader(doc, binary, meta, uv):
    """Coefficients at texcoords ``uv`` from the atlas, nearest pixel (texel centres: what a linear
    filter gives there too)."""
    pixels, atlas = atlas_pixels(doc, binary, meta), meta["atlas"]
    order = meta["order"]

    def fetch(group):
        out = []
        for name in group:
            tile = atlas["tiles"][name]
            a = uv * np.array(tile["scale"]) + np.array(tile["offset"])
            x = np.floor(a[:, 0] * atlas["width"]).astype(int)
            y = np.floor(a[:, 1] * atlas["height"]).astype(int)
            out.append(pixels[y, x])
        return np.concatenate(out, axis=1)[:, :order * order]
    return fetch


# --------------------------------------------------------------------------- matching to Blender


def _elements(ob, domain):
    """Local positions and normals of ``ob``'s storage domain, Blender frame."""
    mesh = ob.data
    co = np.array([v.co for v in mesh.vertices], dtype=np.float64)
    if domain == "POINT":
        return co, np.array([v.normal for v in mesh.vertices], dtype=np.float64)
    idx = np.array([loop.vertex_index for loop in mesh.loops])
    return co[idx], np.array([tuple(c.vector) for c in mesh.corner_normals], dtype=np.float64)


def match(ob, domain, gltf_local, gltf_normals):
    """For each glTF vertex, the Blender element at its position with the nearest normal."""
    to_blender = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # inverse of (x, y, z) → (x, z, −y)
    pos, nrm = _elements(ob, domain)
    gp, gn = gltf_local @ to_blender.T, gltf_normals @ to_blender.T
    cost = np.linalg.norm(gp[:, None] - pos[None], axis=2) * 1e3 + np.linalg.norm(gn[:, None] - nrm[None], axis=2)
    best = cost.argmin(axis=1)
    assert np.max(np.linalg.norm(gp - pos[best], axis=1)) < 1e-6
    assert np.max(np.linalg.norm(gn - nrm[best], axis=1)) < 1e-4  # glTF normals: float32, normalised again
    return best


def _rotate_back(coeffs, order):
    """glTF-frame SH vectors → Blender's frame, by least squares on sample directions (no add-on code):
    Σ c'_i y_i(M ω) = Σ c_i y_i(ω) with M the frame change, so c = Y(ω)⁺ Y(Mω) c'."""
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(400, 3))
    m = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    y_b, y_g = basis(dirs, order), basis(dirs @ m.T, order)
    d = np.linalg.lstsq(y_b, y_g, rcond=None)[0]  # y_b @ d = y_g
    return coeffs @ d.T


# --------------------------------------------------------------------------- tests


def test_round_trip_and_blender_geometry(addon, tmp_path):
    """Exported _PRT_T* and shells rotated back = the mesh attributes (1e-6 relative); every
    triangle's corners have the positions and normals of Blender's own glTF export."""
    import bpy

    from prt_addon.blender import layout

    scene = addon
    obs = _lit_scene(scene)
    report = _export(scene, tmp_path / "prt.glb")
    assert sorted(report.objects) == ["Ball", "Cube", "Floor"] and sorted(report.lights) == ["Lamp", "Sun"]
    read = read_scene(tmp_path / "prt.glb")
    assert read["Cube"]["meta"]["domain"] == "CORNER" and read["Floor"]["meta"]["domain"] == "POINT"
    # docs/export.md: a Point light sits at its node's world translation, a Sun lies along its
    # node's world +Z (float32 node transforms: 1e-6)
    doc = read["Ball"]["doc"]
    worlds = world_matrices(doc)
    for i, node in enumerate(doc["nodes"]):
        ref = node.get("extensions", {}).get("KHR_lights_punctual")
        if ref is not None:
            extras = doc["extensions"]["KHR_lights_punctual"]["lights"][ref["light"]]["extras"]["prt"]
            axis, at = (worlds[i][:3, 2], "direction") if extras["kind"] == "sun" else (worlds[i][:3, 3], "position")
            assert np.allclose(axis, extras[at], atol=1e-6), node["name"]
    for name, ob in obs.items():
        got = read[name]
        transfer, meta = layout.read_transfer(ob.data)
        shells = layout.read_shells(ob.data)[0]
        rows = match(ob, meta["domain"], got["local"], got["n_local"])
        order = int(meta["order"])
        back = _rotate_back(got["t"][:, 0], order)
        # float32 in the file (≈6e-8 relative per value) and a float64 rotation each way: 1e-6 relative
        scale = np.abs(transfer).max()
        assert np.max(np.abs(back - transfer[rows])) <= 1e-6 * scale, name
        back_shells = _rotate_back(got["shells"], order)
        assert np.max(np.abs(back_shells - shells[rows])) <= 1e-6 * np.abs(shells).max(), name
        # the transfer is not symmetric under the frame change: the rotation did something
        assert np.max(np.abs(got["t"][:, 0] - transfer[rows])) > 1e-3 * scale
    # Blender's own export of the same objects, its defaults
    for ob in bpy.context.view_layer.objects:
        ob.select_set(ob.name in obs)
    bpy.ops.export_scene.gltf(filepath=str(tmp_path / "plain.glb"), export_format="GLB", use_selection=True)
    plain_doc, plain_bin = read_glb(tmp_path / "plain.glb")
    for name in obs:
        got = read[name]
        plain_node = next(n for n in plain_doc["nodes"] if n["name"] == name)
        plain_prim = plain_doc["meshes"][plain_node["mesh"]]["primitives"][0]
        ours = got["prim"]
        for key in ("POSITION", "NORMAL"):
            a = accessor(got["doc"], _bin_of(tmp_path / "prt.glb"), ours["attributes"][key])
            b = accessor(plain_doc, plain_bin, plain_prim["attributes"][key])
            ia = accessor(got["doc"], _bin_of(tmp_path / "prt.glb"), ours["indices"])
            ib = accessor(plain_doc, plain_bin, plain_prim["indices"])
            assert np.array_equal(a[ia], b[ib]), (name, key)  # corner by corner, in triangle order


def _bin_of(path):
    return read_glb(path)[1]


def _compare_with_cpu_preview(scene, obs, path):
    from prt_addon.blender import cpu_preview, layout

    read = read_scene(path)
    for name, ob in obs.items():
        got = read[name]
        meta = layout.read_meta(ob.data)
        rows = match(ob, meta["domain"], got["local"], got["n_local"])
        want = cpu_preview.cpu_irradiance(scene, ob)[rows]
        # float32 attributes, positions and normals on both sides; the file's coefficients were
        # rotated in float64 and stored as float32 (≈6e-8 relative each): 1e-5 relative to the
        # object's brightest value
        assert np.max(np.abs(got["E"] - want)) <= 1e-5 * np.abs(want).max(), name
        assert np.abs(want).max() > 0.0
        shade = cpu_preview.cpu_shade(scene, ob)[rows]
        assert np.max(np.abs(got["L"] - shade)) <= 1e-5 * np.abs(shade).max(), name
    return read


def test_independent_reader_shells_soft_falloff_window(addon, tmp_path):
    """LOCAL Point light (soft falloff) with distance shells, a Sun, a World, Hanning window."""
    obs = _lit_scene(addon, window="HANNING")
    _export(addon, tmp_path / "a.glb")
    read = _compare_with_cpu_preview(addon, obs, tmp_path / "a.glb")
    assert read["Floor"]["meta"]["shells"] == 3 and read["Floor"]["shells"].shape[1] == 3
    assert read["Floor"]["doc"]["extras"]["prt"]["window"] == "hanning"


def test_independent_reader_interreflected_coloured_and_distant(addon, tmp_path):
    """Coloured interreflected transfer (no shells, hard falloff); then the DISTANT model."""
    obs = _lit_scene(addon, shells=1, transfer="INTERREFLECTED", bounces=1, soft=False)
    _export(addon, tmp_path / "b.glb")
    read = _compare_with_cpu_preview(addon, obs, tmp_path / "b.glb")
    assert read["Floor"]["meta"]["channels"] == 3 and "_PRT_TR0" in read["Floor"]["prim"]["attributes"]
    addon.prt.light_model = "DISTANT"
    _export(addon, tmp_path / "c.glb")
    _compare_with_cpu_preview(addon, obs, tmp_path / "c.glb")


def _add_light(scene, name, kind, location, rotation, **props):
    """A light object ``kind`` with its data's ``props`` set, linked and evaluated."""
    import bpy

    data = bpy.data.lights.new(name, kind)
    for key, value in props.items():
        setattr(data, key, value)
    ob = bpy.data.objects.new(name, data)
    ob.location, ob.rotation_euler = location, rotation
    scene.collection.objects.link(ob)
    bpy.context.view_layer.update()
    return ob


def _add_spot(scene, name="Cone", location=(0.3, 0.2, 2.2), rotation=(0.25, -0.15, 0.0), size=60.0, blend=0.3,
              radius=0.2, power=800.0, soft=True):
    from prt_addon.blender import compat

    ob = _add_light(scene, name, "SPOT", location, rotation, spot_size=math.radians(size), spot_blend=blend,
                    shadow_soft_size=radius, energy=power, color=(0.9, 1.0, 0.8))
    compat.set_soft_falloff(ob.data, soft)
    return ob


def test_independent_reader_spot_local_shells_and_distant(addon, tmp_path):
    """A Spot (radius, soft falloff) with the Point light, Sun and World: its cone in the reader,
    from docs/export.md alone, equals the CPU preview in the LOCAL model with distance shells and
    in the DISTANT model (the cone at the object's centre); the glTF spot's cone angles are
    Blender's exporter's mapping, and the axis in extras is the node's world −Z."""
    obs = _lit_scene(addon)
    cone = _add_spot(addon)
    report = _export(addon, tmp_path / "s.glb")
    assert not any("Spot" in w for w in report.warnings) and "Cone" in report.lights
    read = _compare_with_cpu_preview(addon, obs, tmp_path / "s.glb")
    doc = read["Floor"]["doc"]
    worlds = world_matrices(doc)
    index = next(i for i, n in enumerate(doc["nodes"]) if n.get("name") == "Cone")
    light = doc["extensions"]["KHR_lights_punctual"]["lights"][doc["nodes"][index]["extensions"]["KHR_lights_punctual"]["light"]]
    extras = light["extras"]["prt"]
    assert light["type"] == "spot" and extras["kind"] == "spot" and extras["shaded"] is True
    half = cone.data.spot_size / 2  # io_scene_gltf2's light_spots.py: outer S/2, inner S/2·(1 − blend)
    assert light["spot"]["outerConeAngle"] == pytest.approx(half, rel=1e-6)
    assert light["spot"]["innerConeAngle"] == pytest.approx(half * (1 - cone.data.spot_blend), rel=1e-6)
    minus_z = -worlds[index][:3, 2] / np.linalg.norm(worlds[index][:3, 2])
    assert np.allclose(extras["axis"], minus_z, atol=1e-6)  # the node's rotation is stored as float32
    # the cone edge crosses the floor, so a reader without the cone would fail above
    p = read["Floor"]["p"]
    v = np.asarray(extras["position"]) - p
    w_hat = v / np.linalg.norm(v, axis=1, keepdims=True)
    f = spot_cone(extras, w_hat, np.full(len(p), 0.0))
    assert f.min() == 0.0 and f.max() == 1.0 and np.any((f > 0.05) & (f < 0.95))
    addon.prt.light_model = "DISTANT"
    _export(addon, tmp_path / "t.glb")
    read = _compare_with_cpu_preview(addon, obs, tmp_path / "t.glb")
    centre = np.array(read["Floor"]["doc"]["nodes"][doc["nodes"].index(next(
        n for n in doc["nodes"] if n.get("name") == "Floor"))]["extras"]["prt"]["center"])
    v = np.asarray(extras["position"]) - centre
    d = np.linalg.norm(v)
    at_centre = spot_cone(extras, (v / d)[None], np.array([extras["radius"] / math.hypot(d, extras["radius"])]))
    assert 0.05 < at_centre[0] < 0.95  # the Floor's centre is across the blend: the DISTANT cone matters
    addon.prt.light_model = "LOCAL"
    cone.data.use_shadow = False  # the preview's unshadowed light, which the file cannot say: a warning
    report = _export(addon, tmp_path / "u.glb")
    assert report.warnings == ["Light 'Cone': its Shadow is off, which the preview lights with the unshadowed "
                               "transfer; the file does not say so, so a reader shades it with the baked shadows."]


def _add_area(scene, name, shape, location, rotation, size, size_y=None, power=300.0, spread=180.0):
    return _add_light(scene, name, "AREA", location, rotation, shape=shape, size=size,
                      size_y=size if size_y is None else size_y, energy=power, color=(1.0, 0.85, 0.7),
                      spread=math.radians(spread))


def test_independent_reader_area_lights_local_and_distant(addon, tmp_path):
    """A Rectangle (tilted) and a Disk (spread 90°) with the Point light, Sun and World: the
    reader's Area lights (the equivalent cap of the exported polygon in LOCAL, the node's
    ``areas`` in DISTANT) equal the CPU preview; the exported polygon is the light's, in glTF's frame."""
    from prt_addon.core import gltf as core_gltf

    obs = _lit_scene(addon)
    panel = _add_area(addon, "Panel", "RECTANGLE", (-0.9, -0.7, 1.4), (0.5, -0.3, 0.2), 0.8, 0.4)
    _add_area(addon, "Round", "DISK", (0.9, 0.9, 1.1), (-0.4, 0.2, 0.0), 0.6, power=200.0, spread=90.0)
    report = _export(addon, tmp_path / "a.glb")
    assert {"Panel", "Round"} <= set(report.lights)
    read = _compare_with_cpu_preview(addon, obs, tmp_path / "a.glb")
    doc = read["Floor"]["doc"]
    areas = {a["name"]: a for a in doc["scenes"][0]["extras"]["prt"]["area_lights"]}
    rect = areas["Panel"]
    m = np.array(rect["matrix"]).reshape(4, 4).T  # column-major
    corners = np.array([[-0.4, -0.2, 0, 1], [0.4, -0.2, 0, 1], [0.4, 0.2, 0, 1], [-0.4, 0.2, 0, 1]]) @ m.T
    assert np.allclose(rect["vertices"], corners[:, :3], atol=1e-9) and len(areas["Round"]["vertices"]) == 8
    assert np.allclose(rect["normal"], -m[:3, 2] / np.linalg.norm(m[:3, 2]), atol=1e-9)  # it emits along −Z
    assert np.allclose(m[:3, 3], core_gltf.to_gltf_points(np.array(panel.matrix_world.translation)), atol=1e-9)
    # c·P/(π A); Blender stores the sizes as float32 (0.4 → 0.4000000059…): 1e-6 relative
    assert rect["radiance"][0] == pytest.approx(300.0 / (math.pi * 0.8 * 0.4), rel=1e-6)
    # the Area lights matter: the floor under the panel is lit by it (the reader without it would fail)
    w_hat, x, lit = area_cap(rect, read["Floor"]["p"])
    assert lit.mean() > 0.3 and x.max() > 0.1
    addon.prt.light_model = "DISTANT"
    _export(addon, tmp_path / "b.glb")
    read = _compare_with_cpu_preview(addon, obs, tmp_path / "b.glb")
    node = next(n for n in read["Floor"]["doc"]["nodes"] if n.get("name") == "Floor")
    assert np.abs(np.array(node["extras"]["prt"]["areas"])).max() > 0.1 * np.abs(np.array(node["extras"]["prt"]["distant"])).max()


def _state(scene):
    import bpy

    return ({ob.name: sorted(a.name for a in ob.data.attributes) for ob in scene.objects if ob.type == "MESH"},
            {ob.name: [s.material.name if s.material else "" for s in ob.material_slots] for ob in scene.objects},
            sorted(ob.name for ob in bpy.context.view_layer.objects if ob.select_get()),
            {ob.name: (ob.data.attributes.active_color_name, ob.data.attributes.default_color_name)
             for ob in scene.objects if ob.type == "MESH"})


def test_bad_inputs_leave_everything_unchanged(addon, tmp_path):
    import bpy
    import scenes

    from prt_addon.blender import export_gltf, preview

    obs = _lit_scene(addon, shells=1)
    preview.set_enabled(addon, True)
    extra = scenes.add_sphere(addon, "Unbaked", 0.2, (0, 0, 2))
    obs["Cube"].hide_set(True)
    bpy.context.view_layer.update()
    obs["Ball"].select_set(True)
    before = _state(addon)
    out = tmp_path / "out.glb"
    out.write_bytes(b"previous")
    cases = [(["Unbaked"], out, "Object 'Unbaked' has no PRT bake"),
             (["Lamp"], out, "Object 'Lamp' is a light, not a mesh"),
             (["Nope"], out, "no object named 'Nope'"),
             (["Cube"], out, "Object 'Cube' is hidden"),
             (None, tmp_path / "missing" / "x.glb", "does not exist"),
             (None, "/proc/prt_export_test.glb", "cannot be written"),
             (None, tmp_path, "is a folder")]
    for names, path, message in cases:
        with pytest.raises(export_gltf.ExportError, match=message):
            _export(addon, path, names)
        assert _state(addon) == before
    assert out.read_bytes() == b"previous"  # nothing half-written, the old file kept
    assert sorted(os.listdir(tmp_path)) == ["out.glb"]
    report = _export(addon, out)  # the preview is on: the user's materials are what is exported
    assert _state(addon) == before and extra.name not in report.objects
    doc, _ = read_glb(out)
    assert sorted(m["name"] for m in doc["materials"]) == ["Ball_albedo", "Floor_albedo"]  # the Cube is hidden
    assert sorted(os.listdir(tmp_path)) == ["out.glb"]  # no temporary file left


def test_stale_bake_is_a_warning(addon, tmp_path):
    import bpy

    obs = _lit_scene(addon, shells=1)
    obs["Ball"].location.x += 0.5
    bpy.context.view_layer.update()
    report = _export(addon, tmp_path / "s.glb", ["Ball", "Floor"])
    assert report.objects == ["Ball", "Floor"]
    assert any("Object 'Ball': the bake is stale" in w for w in report.warnings)
    assert any("Object 'Floor': the bake is stale" in w for w in report.warnings)  # its occluder moved


def test_cli(addon, tmp_path):
    """scripts/export.py in its own process: exports, and exits 1 with one line on a bad name."""
    import bpy

    _lit_scene(addon, shells=1)
    blend = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    cmd = [sys.executable, os.path.join(ROOT, "scripts", "export.py"), str(blend)]
    bad = subprocess.run(cmd + ["-o", str(tmp_path / "x.glb"), "--objects", "Sun"], capture_output=True, text=True)
    assert bad.returncode == 1
    errors = [line for line in bad.stderr.splitlines() if "error" in line]
    assert errors == ["export.py: error: in.blend: Object 'Sun' is a light, not a mesh; only baked meshes are exported."]
    assert not (tmp_path / "x.glb").exists()
    good = subprocess.run(cmd + ["-o", str(tmp_path / "x.glb"), "--objects", "Ball"], capture_output=True, text=True)
    assert good.returncode == 0, good.stderr
    doc, _ = read_glb(tmp_path / "x.glb")
    assert [n["name"] for n in doc["nodes"] if "mesh" in n] == ["Ball"]


def test_file_export_gltf_hook(addon, tmp_path):
    """File › Export › glTF 2.0 (the operator, the add-on enabled): the transfer and extras.prt are
    in the file when scene.prt.export_gltf is on, not when it is off; the scene is unchanged."""
    import bpy

    from prt_addon.blender import compat, export_gltf, layout

    obs = _lit_scene(addon, shells=1)
    assert compat.gltf_export_draw_registry() is None or \
        compat.gltf_export_draw_registry()["PRT for Blender"] is export_gltf.draw_export
    drawn = []

    class Layout:  # what draw_export uses of a UILayout (nothing draws headless)
        use_property_split = active = True

        def panel(self, idname, default_closed=False):
            return Layout(), Layout()

        def prop(self, data, name):
            drawn.append((data, name))

        def label(self, text=""):
            drawn.append(text)

    export_gltf.draw_export(bpy.context, Layout())
    if not compat.gltf_export_hooks():  # Blender 4.2: the option says where the PRT export is
        assert drawn == ["PRT: use File › Export › PRT glTF 2.0 (.glb) on this Blender release"]
        return  # tests/test_export_operator.py exports through that operator on every release
    assert drawn[0] == (addon.prt, "export_gltf") and "docs/export.md" in drawn[1]
    entry = bpy.context.preferences.addons.new()
    entry.module = "prt_addon"  # what enabling the extension does (the exporter asks preferences)
    try:
        before = _state(addon)
        bpy.ops.export_scene.gltf(filepath=str(tmp_path / "ui.glb"), export_format="GLB")
        assert _state(addon) == before
        doc, binary = read_glb(tmp_path / "ui.glb")
        assert doc["extras"]["prt"]["format_version"] == 1
        read = read_scene(tmp_path / "ui.glb")
        transfer, meta = layout.read_transfer(obs["Ball"].data)
        rows = match(obs["Ball"], "POINT", read["Ball"]["local"], read["Ball"]["n_local"])
        back = _rotate_back(read["Ball"]["t"][:, 0], 3)
        assert np.max(np.abs(back - transfer[rows])) <= 1e-6 * np.abs(transfer).max()
        report = _export(addon, tmp_path / "own.glb")  # the script's export with the hook enabled
        assert sorted(report.objects) == ["Ball", "Cube", "Floor"]
        addon.prt.export_gltf = False
        bpy.ops.export_scene.gltf(filepath=str(tmp_path / "plain.glb"), export_format="GLB")
        doc, _ = read_glb(tmp_path / "plain.glb")
        assert "prt" not in doc.get("extras", {})
        assert not any(k.startswith("_PRT") for m in doc["meshes"] for p in m["primitives"] for k in p["attributes"])
        assert _state(addon) == before
    finally:
        bpy.context.preferences.addons.remove(entry)


def test_failure_inside_the_exporter_puts_everything_back(addon, tmp_path, monkeypatch):
    """Blender's exporter failing half-way: the temporary attributes, materials and selection are
    put back, and no file is left; then the export carries the Area light in the scene's extras."""
    import bpy

    from prt_addon.blender import export_gltf, preview

    _lit_scene(addon, shells=1)
    area = bpy.data.objects.new("Panel", bpy.data.lights.new("Panel", "AREA"))
    addon.collection.objects.link(area)
    preview.set_enabled(addon, True)
    bpy.context.view_layer.update()
    before = _state(addon)

    def broken(path):
        assert any(a.name == "_PRT_T0" for a in bpy.data.objects["Ball"].data.attributes)  # they were there
        raise export_gltf.ExportError("Blender's glTF exporter failed: simulated.")

    monkeypatch.setattr(export_gltf, "_run_exporter", broken)
    with pytest.raises(export_gltf.ExportError, match="simulated"):
        _export(addon, tmp_path / "x.glb")
    assert _state(addon) == before and os.listdir(tmp_path) == []
    monkeypatch.undo()
    report = _export(addon, tmp_path / "x.glb")
    assert "Panel" in report.lights and not any("Area" in w for w in report.warnings)
    doc, _ = read_glb(tmp_path / "x.glb")
    kinds = [light.get("extras", {}).get("prt", {}).get("kind") for light in doc["extensions"]["KHR_lights_punctual"]["lights"]]
    assert kinds == ["point", "sun"]  # Blender's exporter leaves the Area light out …
    assert [a["name"] for a in doc["scenes"][0]["extras"]["prt"]["area_lights"]] == ["Panel"]  # … the PRT extras have it


def test_independent_reader_interreflected_shells_bounce_term(addon, tmp_path):
    """Interreflected with shells: the reader's Λ_bounce (the transfer beyond the direct ∞ shell,
    lit without shells) equals the add-on's CPU shading with the transfer's own bounce
    (``shading.local_shells_sum(transfer_bounce=True)``); the preview's near-light bounces
    replace that term and are not exported, which the export says."""
    from prt_addon.blender import cpu_preview, layout, scene_lights
    from prt_addon.core import shading

    obs = _lit_scene(addon, shells=3, transfer="INTERREFLECTED", bounces=1)
    report = _export(addon, tmp_path / "d.glb")
    assert "Object 'Floor': its near-light bounces are not exported (only the transfer is)." in report.warnings
    read = read_scene(tmp_path / "d.glb")
    for name, ob in obs.items():
        got = read[name]
        transfer, meta = layout.read_transfer(ob.data)
        shells, _radii, _top = layout.read_shells(ob.data)
        assert got["shells"].shape[1] == 3 and len(got["meta"]["shell_attributes"]) == 3  # the ∞ direct one stored
        order, domain = int(meta["order"]), str(meta["domain"])
        lights = scene_lights.collect(addon, order)
        m = np.array(ob.matrix_world)
        pos = cpu_preview._local_positions(ob, domain) @ m[:3, :3].T + m[:3, 3]
        nrm = cpu_preview._to_world_normals(cpu_preview._local_normals(ob, domain), m)
        want = shading.distant_sum(transfer, cpu_preview.object_distant(lights, ob, "LOCAL")) + shading.local_shells_sum(
            transfer, shells, layout.shell_knots(meta), pos, nrm, lights.spheres, transfer_bounce=True)
        want = np.maximum(want, 0.0)
        rows = match(ob, domain, got["local"], got["n_local"])
        # as the other reader tests: float32 data on both sides, 1e-5 relative to the brightest
        assert np.max(np.abs(got["E"] - want[rows])) <= 1e-5 * np.abs(want).max(), name
        # the interreflected transfer holds more than the direct ∞ shell: a bounce term to check
        beyond = transfer.reshape(len(transfer), -1, order * order) - shells[:, None, -1]
        assert np.abs(beyond).max() > 1e-3 * np.abs(transfer).max(), name


# --------------------------------------------------------------------------- texture-target bakes


HALF_ERROR = 1e-3


def _texture_scene(scene, shells=2, size=64):
    """A 4-vertex floor baked to an image through its second UV map 'Bake' (the first one turned
    a quarter), under a flat cube baked per corner; a Point light, a Sun and a World."""
    import bpy
    import scenes

    from prt_addon.blender import bake

    scenes.zero_world(scene, color=(0.6, 0.7, 1.0), strength=0.3)
    bpy.ops.mesh.primitive_plane_add(size=4.0)
    floor = bpy.context.active_object
    floor.name = floor.data.name = "Floor"
    first = floor.data.uv_layers[0]
    turned = floor.data.uv_layers.new(name="Bake")
    for a, b in zip(first.uv, turned.uv):
        b.vector = (1.0 - a.vector[1], a.vector[0])
    floor.data.uv_layers.active = first
    cube = scenes.add_cube(scene, "Cube", 1.0, (0.3, -0.2, 0.5))
    scenes.set_albedo(floor, 0.8)
    scenes.set_albedo(cube, (0.2, 0.6, 0.3))
    scenes.add_point_light(scene, "Lamp", (1.1, -0.4, 1.6), 0.3, 600.0, color=(1.0, 0.9, 0.8))
    sun_data = bpy.data.lights.new("Sun", "SUN")
    sun_data.energy, sun_data.angle = 2.0, 0.3
    sun = bpy.data.objects.new("Sun", sun_data)
    sun.rotation_euler = (0.6, 0.3, 0.4)
    scene.collection.objects.link(sun)
    floor.prt.target = "TEXTURE"  # the scene's target stays VERTEX: the cube bakes per corner
    bpy.context.view_layer.update()
    bake.bake_objects(scene, [floor, cube], settings={
        "order": 3, "samples": 32, "transfer": "SHADOWED", "shells": shells, "target": "VERTEX",
        "texture_size": size, "uv_map": "Bake"})
    return {"Floor": floor, "Cube": cube}


def _blender_texels(got):
    """The reader's texels (rows from glTF's v = 0) → Blender's texel rows ``y·size + x`` (y from v = 0 at the bottom)."""
    size, keep = got["texels"]["size"], got["texels"]["texel"]
    return (size - 1 - keep // size) * size + keep % size


def test_texture_target_atlas_texcoord_and_reader_with_a_vertex_object(addon, tmp_path):
    """A texture floor and a vertex cube in one file: the floor's TEXCOORD is its 'Bake' map
    (not the active one), its atlas rotated back equals the stored image at every covered texel
    (transfer and shells, 1e-6 relative), the reader shading its texel centres equals the CPU
    preview's 'PRT Shaded Floor' image (1e-5 relative), and the cube still matches per corner."""
    import bpy

    from prt_addon.blender import cpu_preview, texture

    scene = addon
    obs = _texture_scene(scene)
    floor = obs["Floor"]
    report = _export(scene, tmp_path / "t.glb")
    assert report.objects == ["Cube", "Floor"]
    read = read_scene(tmp_path / "t.glb")
    got = read["Floor"]
    meta = got["meta"]
    assert meta["target"] == "TEXTURE" and meta["uv_map"] == "Bake" and meta["texcoord"] == "TEXCOORD_1"
    assert meta["shells"] == 2 and len(meta["shell_attributes"]) == 1
    assert not [n for n in got["prim"]["attributes"] if n.startswith("_PRT_")]
    # the TEXCOORD is Blender's 'Bake' map as (u, 1 − v), vertex by vertex (float32: exact)
    doc, binary = read_glb(tmp_path / "t.glb")
    tex = accessor(doc, binary, got["prim"]["attributes"]["TEXCOORD_1"])
    pos = accessor(doc, binary, got["prim"]["attributes"]["POSITION"])
    mesh = floor.data
    for corner in mesh.loops:
        co = mesh.vertices[corner.vertex_index].co
        row = np.argmin(np.linalg.norm(pos - np.array([co.x, co.z, -co.y]), axis=1))
        u, v = mesh.uv_layers["Bake"].uv[corner.index].vector
        assert np.array_equal(tex[row], np.float32([u, 1.0 - v]))
    # the atlas at the texel centres, rotated back, is the stored image (float32 stored, float64
    # rotation each way: 1e-6 relative to the largest value)
    rows = _blender_texels(got)
    transfer, _meta = texture.read_transfer(mesh)
    shells = texture.read_shells(mesh)[0]
    assert len(rows) == 64 * 64  # the floor's map covers the whole square
    back = _rotate_back(got["t"][:, 0], 3)
    assert np.max(np.abs(back - transfer[rows])) <= 1e-6 * np.abs(transfer).max()
    back_shells = _rotate_back(got["shells"][:, 0], 3)
    assert np.max(np.abs(back_shells - shells[rows, 0])) <= 1e-6 * np.abs(shells[:, 0]).max()
    assert np.max(np.abs(got["t"][:, 0] - transfer[rows])) > 1e-3 * np.abs(transfer).max()  # it was rotated
    # the reader's shading at the texel centres = the CPU preview's shaded image there: float32
    # coefficients, positions and image on both sides, 1e-5 relative to the brightest texel
    scene.prt.cpu_preview = True
    scene.prt.preview = True
    bpy.context.view_layer.update()
    cpu_preview.write_cpu(scene)
    shaded = texture.read_image(texture.shaded_image(mesh)).reshape(-1, 4)[:, :3]
    want = shaded[rows]
    assert np.abs(want).max() > 0.0 and np.ptp(want[:, 0]) > 0.1 * np.abs(want).max()  # lit and shadowed
    assert np.max(np.abs(got["E"] - want)) <= 1e-5 * np.abs(want).max()
    _compare_with_cpu_preview(scene, {"Cube": obs["Cube"]}, tmp_path / "t.glb")
    # the half-float atlas: half the bytes; 11-bit mantissas (4.9e-4 relative per value) give
    # HALF_ERROR of the brightest texel at most (measured 2.3e-4; 3.7e-4 on the coefficients)
    _export(scene, tmp_path / "h.glb", atlas="float16")
    half = read_scene(tmp_path / "h.glb")["Floor"]
    assert half["meta"]["atlas"]["component_type"] == "float16"
    assert np.max(np.abs(half["E"] - want)) <= HALF_ERROR * np.abs(want).max()
    assert np.max(np.abs(half["E"] - want)) > 1e-5 * np.abs(want).max()  # it is not the float32 atlas
    assert not [im for im in doc.get("images", []) if im.get("name", "").startswith("PRT")]  # no PNG of it
    assert texture.image_of(mesh) is not None and not [
        a for a in mesh.attributes if a.name.startswith("_PRT_")]  # the export left nothing behind


def test_cli_exports_a_texture_bake(addon, tmp_path):
    """What `make demo` runs (scripts/demo.py): scripts/export.py in its own process on a .blend
    whose floor is baked to an image; the atlas is in the .glb."""
    import bpy

    _texture_scene(addon, shells=1)
    blend = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    cmd = [sys.executable, os.path.join(ROOT, "scripts", "export.py"), str(blend), "-o", str(tmp_path / "x.glb")]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    doc, binary = read_glb(tmp_path / "x.glb")
    meta = next(m["extras"]["prt"] for m in doc["meshes"] if m.get("extras", {}).get("prt", {}).get("target"))
    pixels = atlas_pixels(doc, binary, meta)
    assert pixels.shape == (meta["atlas"]["height"], meta["atlas"]["width"], 4) and np.abs(pixels).max() > 0.1


def test_file_export_hook_carries_the_atlas_in_a_glb_only(addon, tmp_path):
    """File › Export › glTF 2.0 with the add-on enabled: a .glb has the texture floor's atlas (it
    rotates back to the stored image); a .gltf (separate buffers) leaves the floor's extras.prt
    out and keeps the vertex cube's; the scene is unchanged."""
    import bpy

    from prt_addon.blender import compat, texture

    obs = _texture_scene(addon, shells=1)

    def atlas_rotates_back(path):
        got = read_scene(path)["Floor"]
        transfer, _meta = texture.read_transfer(obs["Floor"].data)
        back = _rotate_back(got["t"][:, 0], 3)
        assert np.max(np.abs(back - transfer[_blender_texels(got)])) <= 1e-6 * np.abs(transfer).max()

    before = _state(addon)
    if not compat.gltf_export_hooks():  # Blender 4.2: File › Export › PRT glTF 2.0 carries it
        assert bpy.ops.prt.export_glb(filepath=str(tmp_path / "ui.glb")) == {"FINISHED"}
        assert _state(addon) == before
        atlas_rotates_back(tmp_path / "ui.glb")
        return
    entry = bpy.context.preferences.addons.new()
    entry.module = "prt_addon"
    try:
        bpy.ops.export_scene.gltf(filepath=str(tmp_path / "ui.glb"), export_format="GLB")
        assert _state(addon) == before
        atlas_rotates_back(tmp_path / "ui.glb")
        bpy.ops.export_scene.gltf(filepath=str(tmp_path / "ui.gltf"), export_format="GLTF_SEPARATE")
        assert _state(addon) == before
        doc = json.loads((tmp_path / "ui.gltf").read_text())
        extras = {n["name"]: doc["meshes"][n["mesh"]].get("extras", {}) for n in doc["nodes"] if "mesh" in n}
        assert "prt" not in extras["Floor"] and "prt" in extras["Cube"]
    finally:
        bpy.context.preferences.addons.remove(entry)


def test_atlas_precision_refusals_write_nothing(addon, tmp_path, monkeypatch):
    """An unknown atlas precision, an atlas beyond the half-float range (the range lowered here: a
    real transfer stays near 1) and a texture bake whose UV map was removed each refuse in one
    sentence; no file is written."""
    import bpy

    from prt_addon.blender import export_gltf

    _texture_scene(addon, shells=1)
    before = _state(addon)
    with pytest.raises(export_gltf.ExportError, match=r"^Atlas precision 'float8' is not one of float32, float16\.$"):
        _export(addon, tmp_path / "a.glb", atlas="float8")
    monkeypatch.setattr(export_gltf, "_HALF_MAX", 1e-3)
    with pytest.raises(export_gltf.ExportError, match=r"^Object 'Floor': its transfer exceeds the half-float range"):
        _export(addon, tmp_path / "b.glb", atlas="float16")
    assert sorted(os.listdir(tmp_path)) == [] and _state(addon) == before
    mesh = bpy.data.objects["Floor"].data
    mesh.uv_layers.remove(mesh.uv_layers["Bake"])
    before = _state(addon)
    with pytest.raises(export_gltf.ExportError,
                       match=r"^Object 'Floor': the UV map 'Bake' its texture bake reads through is gone; bake it again\.$"):
        _export(addon, tmp_path / "c.glb")
    assert sorted(os.listdir(tmp_path)) == [] and _state(addon) == before
