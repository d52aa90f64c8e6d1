"""Fingerprints of what the add-on writes on the report's scenes: bakes, node trees, drivers.

``tests/test_golden.py`` compares a fresh run against ``tests/data/golden.json`` so a change
that claims to keep behaviour (a refactor, a speed-up) is shown bit-identical: every transfer
attribute, every preview material and node group (nodes, properties, default values, links),
every driver, and the CPU and DISTANT preview values.

    .venv/bin/python scripts/golden.py            # print the fingerprints
    .venv/bin/python scripts/golden.py --write    # store them (only when behaviour is meant to change)
    .venv-4.2/bin/python scripts/golden.py --write --release   # the same for one release

The fingerprints depend on the release: Blender 4.x builds bmesh's UV sphere and Suzanne with
other vertices than 5.x, and 4.x and 5.3 have other node properties, so 4.2, 4.5 and 5.3 keep
their own ``tests/data/golden-<X.Y>.json`` (see :func:`golden_file`); 5.0 has ``golden.json``. A change
meant to alter behaviour rewrites every one of them (docs/compat.md).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys

import bpy
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for _path in (HERE, ROOT):
    if _path not in sys.path:
        sys.path.insert(0, _path)

import scenes  # noqa: E402

GOLDEN = os.path.join(ROOT, "tests", "data", "golden.json")


def release_file() -> str:
    """``tests/data/golden-<X.Y>.json`` for the running Blender."""
    major, minor = bpy.app.version[:2]
    return os.path.join(ROOT, "tests", "data", f"golden-{major}.{minor}.json")


def golden_file() -> str:
    """The stored fingerprints for the running Blender: its own file where it has one, else
    ``golden.json`` (written on 5.0.1)."""
    own = release_file()
    return own if os.path.exists(own) else GOLDEN

# Small versions of the report's scenes, each with the transfer the report bakes it with.
# ``shells`` is pinned: at 1 the cases prove today's bakes bit-identical (layout version 1);
# ``shadow_shells`` (builder ``shadow``) pins the default 3 distance shells (layout version 2).
CASES = {
    "shadow": ({"floor_cuts": 16, "sphere_segments": 16}, {"transfer": "SHADOWED", "order": 4, "samples": 64, "shells": 1}),
    "suzanne": ({"floor_cuts": 12}, {"transfer": "SHADOWED", "order": 3, "samples": 32, "shells": 1}),
    "demo": ({"floor_cuts": 20}, {"transfer": "INTERREFLECTED", "order": 4, "samples": 32, "bounces": 2, "shells": 1}),
    "box": ({"cuts": 6}, {"transfer": "INTERREFLECTED", "order": 5, "samples": 48, "bounces": 3, "shells": 1}),
    "shadow_shells": ({"floor_cuts": 16, "sphere_segments": 16},
                      {"transfer": "SHADOWED", "order": 4, "samples": 64, "shells": 3}),
}


#: The relative tolerance on the sums of an attribute whose bits depend on the machine (below).
STATS_RTOL = 1e-4


def machine_independent(settings: dict) -> bool:
    """Whether a case's bake is the same bits on every machine. A shadowed bake is: it only asks
    embree *whether* (and, for shells, how far) a ray hits. An interreflected one also reads each
    hit's barycentric coordinates, whose last bits depend on the instruction set embree picks at
    run time: the same code gave other bits on an AVX-512 EPYC than on the machine that wrote the
    fingerprints (run to run they are identical). Those cases are compared by their sums."""
    return settings["transfer"] != "INTERREFLECTED"


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:24]


def _value(v):
    """A JSON-able, exact form of an RNA property value."""
    if isinstance(v, float):
        return float(v).hex()
    if isinstance(v, (bool, int, str)) or v is None:
        return v
    if hasattr(v, "name") and hasattr(v, "rna_type"):
        return f"<{v.rna_type.identifier} {v.name}>"
    try:
        return [_value(x) for x in v]
    except TypeError:
        return repr(v)


def _props(thing, skip=()):
    out = {}
    for prop in thing.bl_rna.properties:
        key = prop.identifier
        if key in skip or key in {"rna_type", "location", "width", "height", "dimensions",
                                  "select", "location_absolute", "warning_propagation"}:
            continue
        if prop.type in {"POINTER", "COLLECTION"} and key not in {"node_tree", "image"}:
            continue
        try:
            out[key] = _value(getattr(thing, key))
        except Exception:  # noqa: BLE001 - some RNA getters raise outside a context
            continue
    return out


def tree_fingerprint(tree) -> dict:
    """Nodes (type, name, properties, unlinked input values), links and drivers of a node tree."""
    nodes = {}
    for node in tree.nodes:
        inputs = {}
        for i, sock in enumerate(node.inputs):
            if hasattr(sock, "default_value") and not sock.is_linked:
                inputs[f"{i}:{sock.identifier}"] = _value(sock.default_value)
        nodes[node.name] = {"type": node.bl_idname, "props": _props(node), "inputs": inputs}
    links = sorted(
        f"{l.from_node.name}.{list(l.from_node.outputs).index(l.from_socket)}->"
        f"{l.to_node.name}.{list(l.to_node.inputs).index(l.to_socket)}"
        for l in tree.links
    )
    drivers = []
    anim = tree.animation_data
    for fc in (anim.drivers if anim else ()):
        d = fc.driver
        drivers.append({
            "path": fc.data_path, "index": fc.array_index, "expression": d.expression, "type": d.type,
            "variables": [(v.name, v.type, [(t.id.name if t.id else None, t.data_path, t.transform_type)
                                            for t in v.targets]) for v in d.variables],
            "keyframes": [tuple(float(x).hex() for x in k.co) for k in fc.keyframe_points],
            "modifiers": [m.type for m in fc.modifiers],
        })
    drivers.sort(key=lambda d: (d["path"], d["index"]))
    return {"nodes": _digest(json.dumps(nodes, sort_keys=True).encode()),
            "links": _digest(json.dumps(links).encode()),
            "drivers": _digest(json.dumps(drivers, sort_keys=True).encode()),
            "node_count": len(nodes), "driver_count": len(drivers)}


def _attributes(mesh, exact: bool = True) -> dict:
    """Each ``prt_*`` attribute: a digest of its float32 bits, or (``exact=False``) its count,
    sum and sum of squares in float64, compared to a relative ``STATS_RTOL`` by the test."""
    out = {}
    for attr in sorted(mesh.attributes, key=lambda a: a.name):
        if not attr.name.startswith("prt_"):
            continue
        width = 4 if attr.data_type in {"FLOAT_COLOR", "BYTE_COLOR"} else 1
        buf = np.empty(len(attr.data) * width, dtype=np.float32)
        key = "color" if width == 4 else "value"
        attr.data.foreach_get(key, buf)
        if exact:
            out[attr.name] = f"{attr.domain}:{_digest(buf.tobytes())}"
        else:
            wide = buf.astype(np.float64)
            out[attr.name] = {"domain": attr.domain, "n": int(wide.size), "sum": float(wide.sum()),
                              "sumsq": float(np.dot(wide, wide))}
    return out


def _meta(mesh) -> dict:
    meta = dict(mesh.get("prt", {}))
    meta.pop("backend", None)  # embreex or bvhtree, machine-dependent
    return {k: (list(v) if hasattr(v, "__len__") and not isinstance(v, str) else v) for k, v in meta.items()}


def canonical_faces(mesh) -> None:
    """Rebuild ``mesh`` with its faces in a canonical order (sorted by their vertex tuples)."""
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    faces = [tuple(p.vertices) for p in mesh.polygons]
    smooth = [p.use_smooth for p in mesh.polygons]
    order = sorted(range(len(faces)), key=lambda i: faces[i])
    materials = list(mesh.materials)
    mesh.clear_geometry()
    mesh.from_pydata(co.reshape(-1, 3).tolist(), [], [faces[i] for i in order])
    mesh.polygons.foreach_set("use_smooth", [smooth[i] for i in order])
    mesh.update()
    assert list(mesh.materials) == materials


def fingerprint_case(name: str, **overrides) -> dict:
    import prt_addon
    from prt_addon.blender import bake

    scene_kwargs, settings = CASES[name]
    settings = {**settings, **overrides}
    spec = scenes.BUILDERS[name.split("_")[0]](**scene_kwargs)
    scene = bpy.context.scene
    # bmesh's UV sphere and Suzanne come out with their faces in a run-dependent order, so
    # every mesh is rebuilt with its faces sorted: the same scene, the same element order.
    for ob in scene.objects:
        if ob.type == "MESH":
            canonical_faces(ob.data)
    prt_addon.register()
    try:
        for key, value in settings.items():
            setattr(scene.prt, key, value)
        objects = [bpy.data.objects[n] for n in spec.receivers + spec.occluders]
        bake.bake_objects(scene, objects)
        exact = machine_independent(settings)
        out = {"objects": {}}
        for ob in objects:
            out["objects"][ob.name] = {"attributes": _attributes(ob.data, exact),
                                       "meta": _digest(json.dumps(_meta(ob.data), sort_keys=True,
                                                                  default=str).encode())}
        for model in ("LOCAL", "DISTANT"):
            scene.prt.light_model = model
            scene.prt.cpu_preview = False
            scene.prt.preview = True
            bpy.context.view_layer.update()
            trees = {}
            for ob in objects:
                for i, slot in enumerate(ob.material_slots):
                    if slot.material and slot.material.node_tree:
                        trees[f"{ob.name}[{i}]"] = tree_fingerprint(slot.material.node_tree)
            for group in bpy.data.node_groups:
                if group.name.startswith("PRT"):
                    trees[f"group:{group.name}"] = tree_fingerprint(group)
            out[f"preview_{model}"] = trees
            scene.prt.cpu_preview = True
            bpy.context.view_layer.update()
            out[f"cpu_{model}"] = {ob.name: _attributes(ob.data, exact).get("prt_shaded") for ob in objects}
            scene.prt.preview = False
            bpy.context.view_layer.update()
        out["restored"] = {ob.name: [s.material.name if s.material else None for s in ob.material_slots]
                           for ob in objects}
        return out
    finally:
        prt_addon.unregister()


def fingerprints(names=None) -> dict:
    return {name: fingerprint_case(name) for name in (names or CASES)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="store the fingerprints in golden_file()")
    ap.add_argument("--release", action="store_true", help="with --write: in this release's own file")
    args = ap.parse_args(argv)
    target = release_file() if args.release else golden_file()
    prints = fingerprints()
    text = json.dumps(prints, indent=1, sort_keys=True)
    if args.write:
        os.makedirs(os.path.dirname(target), exist_ok=True)
        with open(target, "w") as fh:
            fh.write(text + "\n")
        print(f"wrote {target}")
    else:
        print(text)


if __name__ == "__main__":
    main()
