"""Near-light bounces in the live preview: direct-to-indirect transfer (issue 12, part 2).

Bake side (:func:`attach` from ``bake.compute_bake``, on its thread; :func:`built` and
:func:`store` from ``bake.commit_bake``, before and after the attributes are written): for an INTERREFLECTED bake with
``shells > 1`` the first pass's front-face hits of every object baked together become the bounce
operator ``F`` (``core.bounce``), clustered within a budget (``ClusteredBounce``, at most
``MAX_CLUSTERS`` clusters and ``MAX_BUILD_ENTRIES`` dense entries while building) and interpolated
to the receivers (``InterpolatedBounce``). What the handler needs is stored with the bake as ID
properties (survive save, reload and undo; not mesh attributes):

* ``scene["prt_bounce"][key]`` — one group per bake (``key`` = a digest of its content): the
  cluster-level operator ``Qc`` (c, C, C) float32 (c = 1 grey or 3 per channel), the source
  vertices' cluster ``src_clusters`` (M,) int32 and weights ``src_alpha`` (c, M) float32, their
  world positions ``src_positions`` and unit normals ``src_normals`` (M, 3) float32 and their
  *direct* distance-aware transfer ``src_shells`` (M, K, n²) float32, the shells' ``radii``
  (K − 1,) and ``top`` (D, the ∞ shell's knot), ``order``, ``bounces``, ``cell``, ``clusters``.
* ``mesh["prt_bounce"]`` — per baked mesh: ``key``, ``mesh_hash`` (the bake's), and per storage
  element the ``k`` nearest clusters ``idx`` (E, k) int32 and their weights ``wts`` (E, k)
  float32 (rows without a normal: weight 0).

Bytes: ``4·c·C² + M·(36 + 4·(c − 1) + 4·K·n²)`` on the scene (C ≤ 1024; M ≤ 4·C source
vertices) and ``32·E`` per mesh (k = 4). Run time (:func:`write`, from the handlers on a LOCAL
light change only): the direct light ``E`` at the M sources from their shells
(``shells.local_shell_sum``, every LOCAL Point, Spot and Area light, clamped), ``a = A E`` (one bincount per
channel), ``B_c = Qc a`` and per element ``B = Σ_k wts·B_c[idx]`` into the FLOAT_COLOR attribute
``prt_bounce`` (white-surface radiance; the node group adds it before the albedo). Sun and World
bounces are already in ``prt_t*`` (the interreflected ∞ transfer), so only the LOCAL lights feed it;
in the DISTANT model it is zero.

``_first_pass`` is the one place that produces the hits and shells: until ``core.transfer``
returns them (``bake_transfer(..., shells=K, keep_hits=True)``: ``TransferBake.shells``,
``shell_radii``, ``shell_top``, ``hits``) it re-traces the bake's rays with ``shells.trace_hits``
and evaluates ``shells.shell_transfer_reference`` (the same estimator, ~1e-10) at the sources.
"""

from __future__ import annotations

import hashlib
import math

import bpy
import numpy as np

from ..core import bounce as core_bounce
from ..core import shells as core_shells
from . import layout, scene_lights, settings

SCENE_KEY = "prt_bounce"
MESH_KEY = "prt_bounce"
ATTRIBUTE = "prt_bounce"
#: Most clusters of one operator: the handler's (C, C) product stays ~1 ms.
MAX_CLUSTERS = 1024
#: Bound on the dense (N, C) float64 matrices while building (1.6e8 bytes).
MAX_BUILD_ENTRIES = 2e7
#: Direct light read at this many vertices per cluster (the most-sending ones).
PER_CLUSTER = 4
#: Nearest cluster centroids blended per receiver.
NEIGHBOURS = 4

_cache: dict = {}  # key → decoded scene-level arrays; (mesh name, key) → (idx, wts)
stats = {"writes": 0, "last_ms": 0.0, "last_cpu_ms": 0.0, "build_s": 0.0}


def forget(*_args) -> None:
    """Drop decoded arrays (after load, undo, redo)."""
    _cache.clear()


def shell_count(config, scene=None) -> int:
    """Shells the bake asks for (the settings' ``shells``, else ``scene.prt.shells``, else 1)."""
    k = config.get("shells") if hasattr(config, "get") else None
    if k is None:
        k = getattr(getattr(scene, "prt", None), "shells", 1)
    return int(k or 1)


def wanted(config, scene=None, arrays=None) -> bool:
    """D2I is built for INTERREFLECTED bakes with bounces and more than one shell (and something
    to bounce off: triangles, in ``arrays`` when given)."""
    return (str(config.get("transfer")) == "INTERREFLECTED" and int(config.get("bounces", 0)) > 0
            and shell_count(config, scene) > 1 and (arrays is None or len(arrays.triangles) > 0))


# --------------------------------------------------------------------------- bake side (no bpy)


def _first_pass(arrays, config, k_count, computed=None):
    """(F, shells_at(rows) → (M, K, n²), radii (K−1,), top D) from the bake's first pass.

    SWAP POINT for ``bake_transfer(..., shells=K, keep_hits=True)``: take ``hits`` and ``shells``
    from the parts of ``computed`` instead of re-tracing (every part must then carry them).
    """
    pos, nrm, tris = arrays.positions, arrays.normals, arrays.triangles
    order, samples, seed = int(config["order"]), int(config["samples"]), int(config["seed"])
    v_count = pos.shape[0]
    has_normal = np.any(nrm != 0.0, axis=1)
    baked = getattr(computed, "baked", None)
    if getattr(baked, "hits", None) is not None and getattr(baked, "shells", None) is not None:
        return _from_bake(arrays, config, baked, has_normal)
    recv = np.flatnonzero(has_normal)
    used = np.zeros(v_count, dtype=bool)
    used[tris.ravel()] = True
    used[recv] = True
    diag = float(np.linalg.norm(pos[used].max(axis=0) - pos[used].min(axis=0)))
    radii = core_shells.shell_radii(diag, k_count)
    rho = arrays.albedo
    records = core_shells.trace_hits(pos, nrm, tris, samples, seed=seed, receivers=recv, order=order)
    op = _chunked_operator(records, recv, samples, tris, rho, v_count)

    def shells_at(vertices):
        return core_shells.shell_transfer_reference(pos, nrm, tris, order, samples, radii, seed=seed,
                                                    receivers=vertices)

    return op, shells_at, radii[:-1], diag


#: Hits turned into ``F`` at a time (``build_operator`` needs ~180 bytes per hit while merging).
HITS_PER_PIECE = 1 << 19


def _chunked_operator(records, recv, samples, tris, rho, v_count) -> core_bounce.BounceOperator:
    """``core.bounce.operator_from_hits`` in pieces of whole receiver rows, so the build's peak
    memory is bounded by ``HITS_PER_PIECE`` hits plus ``F`` itself (8 bytes an entry, ~1.1 entries a
    ray; 16 for coloured albedo). The same operator: a row's hits never straddle two pieces."""
    pieces, buf, count, first = [], [], 0, 0

    def flush(end):
        if end > first:
            local = [(r - first, p, a, b) for r, p, a, b in buf]
            cat = [np.concatenate([x[j] for x in local]) if local else np.zeros(0) for j in range(4)]
            pieces.append(core_bounce.build_operator(recv[first:end], cat[0].astype(np.int64), cat[1].astype(np.int64),
                                                     cat[2], cat[3], 1.0 / samples, tris, rho, v_count))

    for rec in records:
        r, s = np.nonzero(rec["front"])
        buf.append((rec["rows"][r], rec["prim"][r, s], rec["u"][r, s], rec["v"][r, s]))
        count += r.size
        if count >= HITS_PER_PIECE:
            end = int(rec["rows"][-1]) + 1
            flush(end)
            buf, count, first = [], 0, end
    flush(len(recv))
    if len(pieces) == 1:
        return pieces[0]
    offsets = np.cumsum([0] + [p.indices.size for p in pieces])
    indptr = np.concatenate([p.indptr[:-1] + o for p, o in zip(pieces, offsets)] + [offsets[-1:]])
    return core_bounce.BounceOperator(recv, indptr, np.concatenate([p.indices for p in pieces]),
                                      np.concatenate([p.data for p in pieces]), v_count)


def _from_bake(arrays, config, baked, has_normal):
    """:func:`_first_pass` from the bake's own first pass (the contract with ``core.transfer``):
    ``baked.hits = (rows, counts, prim, u, v)`` — per baked vertex ``rows`` (its id), its
    front-face hits in that order; ``baked.shells`` (N, K, n²) direct transfer of the bake's
    receivers (``arrays.receivers``), ``shell_radii`` (K−1,), ``shell_top`` D. Sources that are
    not receivers (triangle vertices of objects not baked) get the reference shells."""
    pos, nrm, tris = arrays.positions, arrays.normals, arrays.triangles
    samples, seed = int(config["samples"]), int(config["seed"])
    rows_v, counts, prim, u, v = baked.hits
    rows_v = np.asarray(rows_v, dtype=np.int64)
    keep = has_normal[rows_v]
    new_row = np.cumsum(keep) - 1
    recv_rows = new_row[np.repeat(np.arange(rows_v.size), np.asarray(counts, dtype=np.int64))]
    op = core_bounce.build_operator(rows_v[keep], recv_rows, prim, u, v, 1.0 / samples, tris, arrays.albedo,
                                    pos.shape[0])
    table = np.asarray(baked.shells)
    known = np.asarray(arrays.receivers, dtype=np.int64)
    radii = np.asarray(baked.shell_radii, dtype=np.float64).reshape(-1)
    top = float(baked.shell_top)
    order = int(round(math.sqrt(table.shape[-1])))

    def shells_at(vertices):
        vertices = np.asarray(vertices, dtype=np.int64)
        at = np.minimum(np.searchsorted(known, vertices), max(known.size - 1, 0))
        found = known.size > 0 and known[at] == vertices
        found = np.broadcast_to(found, vertices.shape)
        out = np.empty((vertices.size,) + table.shape[1:])
        out[found] = table[at[found]]
        if not np.all(found):
            out[~found] = core_shells.shell_transfer_reference(
                pos, nrm, tris, order, samples, np.concatenate([radii, [np.inf]]), seed=seed,
                receivers=vertices[~found])
        return out

    return op, shells_at, radii, top


def build(arrays, config, k_count, computed=None) -> dict:
    """The operator's arrays for the rows of ``arrays`` (numpy only; see the module docstring).

    Returns ``{"scene": {...}, "rows": (V,) row of each scene row in ``idx``/``wts`` or −1,
    "idx": (N, k), "wts": (N, k)}``.
    """
    import time

    start = time.perf_counter()
    try:
        return _build(arrays, config, k_count, computed)
    finally:
        stats["build_s"] = time.perf_counter() - start


def _build(arrays, config, k_count, computed):
    op, shells_at, radii, top = _first_pass(arrays, config, k_count, computed)
    pos, nrm = arrays.positions, arrays.normals
    n_recv = op.receivers.size
    budget = min(MAX_BUILD_ENTRIES, float(MAX_CLUSTERS) * n_recv)
    ids, cell = core_bounce.cluster_for_budget(pos, nrm, n_recv, max_entries=budget)
    bounces = int(config["bounces"])
    data = op.data if op.data.ndim == 2 else op.data[:, None]
    channels = []
    for c in range(data.shape[1]):
        f_c = core_bounce.BounceOperator(op.receivers, op.indptr, op.indices, data[:, c], op.n_vertices)
        inner = core_bounce.ClusteredBounce(f_c, ids, bounces, per_cluster=PER_CLUSTER)
        channels.append(core_bounce.InterpolatedBounce(inner, pos, nrm, cell, k=NEIGHBOURS))
        del f_c
    del op
    src = np.unique(np.concatenate([ch.source_vertices for ch in channels]))
    alpha = np.zeros((len(channels), src.size), dtype=np.float32)
    for c, ch in enumerate(channels):
        alpha[c, np.searchsorted(src, ch.source_vertices)] = ch.inner.src_alpha
    first = channels[0]
    length = np.linalg.norm(nrm[src], axis=1)
    scene_part = {
        "Qc": np.stack([ch.Qc for ch in channels]).astype(np.float32),
        "src_clusters": ids[src].astype(np.int32),
        "src_alpha": alpha,
        "src_positions": pos[src].astype(np.float32),
        "src_normals": (nrm[src] / np.where(length > 0, length, 1.0)[:, None]).astype(np.float32),
        "src_shells": shells_at(src).astype(np.float32),
        "radii": np.asarray(radii, dtype=np.float64),
        "top": float(top), "order": int(config["order"]), "bounces": bounces, "cell": float(cell),
        "clusters": int(first.inner.c_count),
    }
    lookup = np.full(pos.shape[0], -1, dtype=np.int64)
    lookup[first.receivers] = np.arange(first.receivers.size)
    return {"scene": scene_part, "rows": lookup, "idx": first.idx, "wts": first.wts}


def element_arrays(built, element_rows):
    """(idx (E, k) int32, wts (E, k) float32) of one object's storage elements."""
    rows = np.asarray(element_rows, dtype=np.int64)
    at = np.where(rows >= 0, built["rows"][np.maximum(rows, 0)], -1)
    idx = built["idx"][np.maximum(at, 0)].astype(np.int32)
    wts = np.where((at >= 0)[:, None], built["wts"][np.maximum(at, 0)], 0.0).astype(np.float32)
    return idx, wts


def _digest(arrays_) -> str:
    h = hashlib.sha1()
    for a in arrays_:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


# --------------------------------------------------------------------------- storage (bpy)


_SHAPED = ("Qc", "src_alpha", "src_positions", "src_normals", "src_shells")


def _to_idprops(part: dict) -> dict:
    out = {}
    for name, value in part.items():
        if isinstance(value, np.ndarray):
            out[name] = value.ravel()
            if value.ndim > 1:
                out[name + "_shape"] = np.asarray(value.shape, dtype=np.int32)
        else:
            out[name] = value
    return out


def _array(group, name, dtype):
    # a copy: a view would outlive the ID property (re-bake, undo, file load free it)
    a = np.frombuffer(memoryview(group[name]), dtype=dtype).copy() if len(group[name]) else np.zeros(0, dtype)
    shape = group.get(name + "_shape")
    return a.reshape(tuple(int(s) for s in shape)) if shape is not None else a


def attach(computed, prepared, rows=None, baked=None):
    """``computed`` with the operator built (``computed.bounce``) when the bake wants one and
    covers every receiver (``rows`` None): ``bake.compute_bake`` calls it on its own (worker)
    thread. Shards and merges build it at commit instead (:func:`built`). ``baked``: the core's
    ``TransferBake``; with ``hits`` and ``shells`` (``bake_transfer(..., shells=K,
    keep_hits=True)``) the operator comes from its first pass instead of a re-trace."""
    if rows is None and wanted(prepared.settings, None, prepared.arrays):
        computed.baked = baked
        try:
            computed.bounce = build(prepared.arrays, prepared.settings, shell_count(prepared.settings), computed)
        finally:
            del computed.baked  # the hits are large: not kept past the build
    return computed


def built(scene, prepared, computed):
    """The operator for ``commit_bake`` (built by :func:`attach`, else now), or None."""
    if not wanted(prepared.settings, scene, prepared.arrays):
        return None
    done = getattr(computed, "bounce", None)
    if done is None:
        done = build(prepared.arrays, prepared.settings, shell_count(prepared.settings, scene), computed)
    return done


def store(scene, prepared, built_) -> list[str]:
    """Store the operator (from :func:`built`) with the committed bake, or drop an old one; notes."""
    arrays = prepared.arrays
    meshes = [piece.obj.data for piece in arrays.objects]
    if built_ is None:
        drop(meshes)
        return []
    per_mesh = [(piece, element_arrays(built_, piece.element_rows)) for piece in arrays.objects]
    part = built_["scene"]
    key = _digest([part[n] for n in ("Qc", "src_clusters", "src_alpha", "src_positions", "src_shells")]
                  + [a for _p, pair in per_mesh for a in pair] + [np.array([part["top"], part["bounces"]])])
    if SCENE_KEY not in scene:
        scene[SCENE_KEY] = {}
    scene[SCENE_KEY][key] = _to_idprops(part)
    for piece, (idx, wts) in per_mesh:
        meta = piece.obj.data.get(layout.META_KEY)
        piece.obj.data[MESH_KEY] = {"key": key, "mesh_hash": str(meta.get("mesh_hash", "")) if meta else "",
                                    "idx": idx.ravel(), "wts": wts.ravel(), "k": int(idx.shape[1])}
    _collect_garbage()
    notes = []
    if part["Qc"].shape[0] == 3:
        notes.append("Coloured albedo: the near-light bounces use one operator per colour channel (3× memory).")
    if getattr(getattr(scene, "prt", None), "preview", False):
        write(scene)
    return notes


def drop(meshes) -> None:
    """Remove the bounce data and attribute of ``meshes`` (a bake without bounces, Clear Bake)."""
    for mesh in meshes:
        if MESH_KEY in mesh:
            del mesh[MESH_KEY]
        if ATTRIBUTE in mesh.attributes:
            mesh.attributes.remove(mesh.attributes[ATTRIBUTE])
    _collect_garbage()


def _collect_garbage() -> None:
    """Drop stored operators that no mesh refers to."""
    used = {str(m[MESH_KEY].get("key")) for m in bpy.data.meshes if MESH_KEY in m}
    for scene in bpy.data.scenes:
        group = scene.get(SCENE_KEY)
        if group is None:
            continue
        for key in [k for k in group.keys() if k not in used]:
            del group[key]


def _operator(key):
    hit = _cache.get(key)
    if hit is not None:
        return hit
    for scene in bpy.data.scenes:
        group = scene.get(SCENE_KEY)
        if group is not None and key in group:
            g = group[key]
            op = {"Qc": _array(g, "Qc", np.float32), "src_clusters": _array(g, "src_clusters", np.int32),
                  "src_alpha": _array(g, "src_alpha", np.float32).astype(np.float64),
                  "src_positions": _array(g, "src_positions", np.float32).astype(np.float64),
                  "src_normals": _array(g, "src_normals", np.float32).astype(np.float64),
                  "src_shells": _array(g, "src_shells", np.float32),
                  "radii": np.asarray(g["radii"], dtype=np.float64).reshape(-1), "top": float(g["top"]),
                  "order": int(g["order"]), "clusters": int(g["clusters"])}
            op["knots"] = np.concatenate([op["radii"], [op["top"]]])
            if len(_cache) > 64:
                _cache.clear()
            _cache[key] = op
            return op
    return None


def mesh_entry(mesh):
    """(key, idx, wts) of a baked mesh whose bake has bounces, else None."""
    entry = mesh.get(MESH_KEY)
    meta = mesh.get(layout.META_KEY)
    if entry is None or meta is None or str(entry.get("mesh_hash")) != str(meta.get("mesh_hash", "")):
        return None
    key = str(entry.get("key"))
    ck = ("mesh", mesh.name_full, key)
    hit = _cache.get(ck)
    if hit is None:
        k = int(entry.get("k", NEIGHBOURS))
        idx = np.frombuffer(memoryview(entry["idx"]), np.int32).reshape(-1, k).astype(np.intp)
        wts = np.frombuffer(memoryview(entry["wts"]), np.float32).reshape(-1, k).copy()  # not a view
        if len(_cache) > 256:  # bounded: names and numbers only, rebuilt on demand
            _cache.clear()
        hit = _cache[ck] = (key, idx, wts)
    return hit


def signature(ob):
    """The stored operator's key of ``ob``'s bake (part of the handlers' structure signature)."""
    entry = ob.data.get(MESH_KEY) if ob.type == "MESH" else None
    return str(entry.get("key")) if entry is not None else None


def has_bounce(ob) -> bool:
    """True when ``ob``'s bake carries near-light bounces (its preview adds ``prt_bounce``)."""
    return ob is not None and ob.type == "MESH" and mesh_entry(ob.data) is not None


# --------------------------------------------------------------------------- run time


def cluster_light(op, spheres, window="none") -> np.ndarray:
    """``B_c`` (C, 3): every bounce of the LOCAL lights' (Point, Spot, Area) direct light, per
    cluster; each light's direct light at the sources through the distance shells, as it is
    shaded (``shells.local_shell_sum``)."""
    shells_t = op["src_shells"]
    total = np.zeros((shells_t.shape[0], 3))
    win = None if window == "none" else window
    for light in spheres:
        total += core_shells.local_shell_sum(shells_t, op["src_positions"], op["src_normals"], light,
                                             op["knots"], window=win)
    e = np.maximum(total, 0.0)
    qc, alpha, cl, c_count = op["Qc"], op["src_alpha"], op["src_clusters"], op["clusters"]
    out = np.empty((c_count, 3))
    a = np.empty((c_count, 3), dtype=np.float32)
    for ch in range(3):
        a[:, ch] = np.bincount(cl, weights=alpha[min(ch, alpha.shape[0] - 1)] * e[:, ch], minlength=c_count)
    # c_einsum, not BLAS: OpenBLAS' threads, woken for this small product on two busy cores,
    # cost 2–10 ms (measured) where a single-threaded matrix-vector product takes 0.05 ms.
    for ch in range(3):
        out[:, ch] = np.einsum("ij,j->i", qc[min(ch, qc.shape[0] - 1)], a[:, ch])
    return out


def element_values(bc_t, idx, wts) -> np.ndarray:
    """(E, 4) float32 RGBA, alpha 1: each element's blend of its clusters' bounce ``bc_t`` (3, C)."""
    rgba = np.empty((idx.shape[0], 4), dtype=np.float32)
    rgba[:, 3] = 1.0
    for ch in range(3):  # per channel: half the time of one (E, k, 3) gather
        rgba[:, ch] = np.einsum("nk,nk->n", wts, bc_t[ch][idx])
    return rgba


def _write_attribute(mesh, values, domain) -> None:
    attr = mesh.attributes.get(ATTRIBUTE)
    if attr is not None and (attr.domain != domain or attr.data_type != "FLOAT_COLOR"):
        mesh.attributes.remove(attr)
        attr = None
    if attr is None:
        active = mesh.attributes.active_color_name
        attr = mesh.attributes.new(ATTRIBUTE, "FLOAT_COLOR", domain)
        if active and mesh.attributes.get(active) is not None:
            mesh.attributes.active_color_name = active
    if values.shape[1] == 4:
        rgba = values
    else:
        rgba = np.ones((len(values), 4), dtype=np.float32)
        rgba[:, :3] = values
    attr.data.foreach_set("color", rgba.ravel())
    mesh.update_tag()


def write(scene, light_sets=None, depsgraph=None) -> int:
    """Recompute ``prt_bounce`` of every baked object with bounces; the number written.

    Values only (no nodes, drivers or materials): safe during a render. ``light_sets`` as in
    ``cpu_preview`` (``{order: scene_lights.collect(...)}``), shared with the caller.
    """
    import time

    start, cpu = time.perf_counter(), time.thread_time()
    light_sets = {} if light_sets is None else light_sets
    model, window = settings.light_model_and_window(scene)
    per_key: dict = {}
    count = 0
    for ob in scene.objects:
        if ob.type != "MESH":
            continue
        entry = mesh_entry(ob.data)
        if entry is None or ob.data.library is not None:
            continue
        key, idx, wts = entry
        op = _operator(key)
        if op is None or len(idx) != layout.domain_size(ob.data, str(ob.data[layout.META_KEY].get("domain", "POINT"))):
            continue
        if key not in per_key:
            if model != "LOCAL":
                per_key[key] = np.zeros((op["clusters"], 3))
            else:
                lights = light_sets.get(op["order"])
                if lights is None:
                    lights = light_sets[op["order"]] = scene_lights.collect(scene, op["order"], depsgraph=depsgraph)
                per_key[key] = cluster_light(op, lights.spheres, window)
        bc_t = np.ascontiguousarray(per_key[key].T, dtype=np.float32)
        _write_attribute(ob.data, element_values(bc_t, idx, wts), str(ob.data[layout.META_KEY].get("domain", "POINT")))
        count += 1
    stats["writes"] += count
    stats["last_ms"] = 1000.0 * (time.perf_counter() - start)
    stats["last_cpu_ms"] = 1000.0 * (time.thread_time() - cpu)
    return count


def add_cpu(scene, ob, shaded, albedo, light_set=None, depsgraph=None) -> np.ndarray:
    """The CPU preview's ``ρ·(max(0, Σ L·T)) + ρ·B`` (E, 3) for ``ob`` (``shaded`` unchanged without
    bounces): the same bounce the node group adds from ``prt_bounce``, computed afresh."""
    entry = mesh_entry(ob.data) if ob.type == "MESH" else None
    if entry is None or settings.light_model_and_window(scene)[0] != "LOCAL":
        return shaded
    key, idx, wts = entry
    op = _operator(key)
    if op is None or len(idx) != len(shaded):
        return shaded
    if light_set is None or light_set.order != op["order"]:
        light_set = scene_lights.collect(scene, op["order"], depsgraph=depsgraph)
    bc_t = np.ascontiguousarray(cluster_light(op, light_set.spheres, settings.light_model_and_window(scene)[1]).T,
                                dtype=np.float32)
    return shaded + np.asarray(albedo) * element_values(bc_t, idx, wts)[:, :3]
