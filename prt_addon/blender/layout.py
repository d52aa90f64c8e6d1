"""Transfer vectors ↔ mesh attributes: the versioned attribute layout (versions 1 and 2; version 3,
a bake to an image texture, keeps only its metadata here — ``blender.texture`` owns the image).

The layout (attribute names and packing, domains, the ``mesh["prt"]`` metadata) is specified in
docs/architecture.md, *Attribute layout*. Version 2 adds the distance shells (``prt_s{j}_t{k}``,
and the ``shells``, ``shell_radii``, ``shell_top``, ``shell_attributes`` metadata); a bake without
shells is written as version 1, exactly as before. ``write_transfer`` replaces a previous bake
(never duplicates) and leaves the mesh's active and default colour attributes as they were;
the readers accept versions 1 and 2 and refuse others with a :class:`LayoutError`.
"""

from __future__ import annotations

import re

import numpy as np

LAYOUT_VERSION = 2  #: what a bake with distance shells writes (one without writes version 1)
READ_VERSIONS = (1, 2, 3)
TEXTURE_VERSION = 3  #: a bake to an image texture (``blender.texture``; docs/architecture.md)
META_KEY = "prt"
DOMAINS = ("POINT", "CORNER")
#: Names of layout transfer attributes (``prt_t{k}``, ``prt_tr{k}``, ``prt_tg{k}``, ``prt_tb{k}``;
#: version 2's shells ``prt_s{j}_t{k}``).
TRANSFER_NAME = re.compile(r"^prt_(?:s\d+_)?t(?:[rgb])?\d+$")
COEFFS_PER_ATTRIBUTE = 4  # FLOAT_COLOR: r, g, b, a
_CHANNEL_PREFIX = {1: ("prt_t",), 3: ("prt_tr", "prt_tg", "prt_tb")}


class LayoutError(ValueError):
    """The attributes or metadata on a mesh do not follow layout v1 (message names the mesh)."""


def attribute_count(order: int, channels: int = 1) -> int:
    """Transfer attributes a bake of ``order`` with 1 or 3 channels needs: ``channels·⌈n²/4⌉``."""
    return channels * -(-order * order // COEFFS_PER_ATTRIBUTE)


def attribute_names(order: int, channels: int = 1) -> list[str]:
    """Attribute names for ``order`` (n² coefficients) and 1 or 3 channels, in packing order."""
    per_channel = attribute_count(order)
    return [f"{prefix}{k}" for prefix in _CHANNEL_PREFIX[channels] for k in range(per_channel)]


def shell_attribute_names(order: int, stored: int) -> list[str]:
    """Names of ``stored`` direct shells (single channel, packed like ``prt_t*``), shell-major."""
    per = attribute_count(order)
    return [f"prt_s{j}_t{k}" for j in range(stored) for k in range(per)]


def domain_size(mesh, domain: str) -> int:
    """Number of elements of ``mesh`` in a storage domain (vertices or face corners)."""
    return len(mesh.vertices) if domain == "POINT" else len(mesh.loops)


def has_transfer(mesh) -> bool:
    """True if ``mesh`` carries PRT metadata (of any layout version)."""
    return META_KEY in mesh.keys()


def _owned_attribute_names(mesh) -> list[str]:
    names = set()
    meta = mesh.get(META_KEY)
    if meta is not None and hasattr(meta, "get"):
        names.update(str(n) for n in (meta.get("attributes") or ()))
        names.update(str(n) for n in (meta.get("shell_attributes") or ()))
    names.update(a.name for a in mesh.attributes if TRANSFER_NAME.match(a.name))
    return sorted(n for n in names
                  if getattr(mesh.attributes.get(n), "data_type", None) == "FLOAT_COLOR")


class _ColorSelection:
    """Keeps the mesh's active/default colour attribute choice across attribute edits."""

    def __init__(self, mesh):
        self.mesh = mesh

    def __enter__(self):
        attrs = self.mesh.attributes
        self.active = attrs.active_color_name
        self.default = attrs.default_color_name
        return self

    def __exit__(self, *exc):
        attrs = self.mesh.attributes
        for field, name in (("active_color_name", self.active), ("default_color_name", self.default)):
            if name and attrs.get(name) is not None and not TRANSFER_NAME.match(name):
                setattr(attrs, field, name)
            else:
                setattr(attrs, field, next(
                    (a.name for a in self.mesh.color_attributes if not TRANSFER_NAME.match(a.name)), ""))
        return False


def clear_transfer(mesh) -> bool:
    """Remove the PRT attributes and metadata from ``mesh``; True if there was anything."""
    names = _owned_attribute_names(mesh)
    found = bool(names) or has_transfer(mesh)
    with _ColorSelection(mesh):
        for name in names:
            mesh.attributes.remove(mesh.attributes[name])
    if META_KEY in mesh.keys():
        del mesh[META_KEY]
    return found


def pack(transfer: np.ndarray, order: int) -> np.ndarray:
    """(E, n²) or (E, 3, n²) → (channels·ceil(n²/4), E, 4) float32, zero-padded, C-contiguous
    (each attribute's values one contiguous block, ready for ``foreach_set``)."""
    t = np.asarray(transfer)
    if t.ndim == 2:
        t = t[:, None, :]
    count, channels, n2 = t.shape
    per_channel = -(-n2 // 4)
    out = np.zeros((channels, per_channel, count, 4), dtype=np.float32)
    full = n2 // 4
    if full:
        out[:, :full] = t[:, :, : 4 * full].reshape(count, channels, full, 4).transpose(1, 2, 0, 3)
    if n2 > 4 * full:
        out[:, full, :, : n2 - 4 * full] = t[:, :, 4 * full :].transpose(1, 0, 2)
    return out.reshape(channels * per_channel, count, 4)


def unpack(packed: np.ndarray, order: int, channels: int) -> np.ndarray:
    """Inverse of :func:`pack`: (channels·ceil(n²/4), E, 4) → (E, n²) or (E, 3, n²) float32."""
    n2 = order * order
    count = packed.shape[1]
    per = packed.transpose(1, 0, 2).reshape(count, channels, -1)[:, :, :n2]
    return np.ascontiguousarray(per[:, 0, :] if channels == 1 else per)


def write_transfer(mesh, transfer, meta: dict, shells=None) -> list[str]:
    """Store ``transfer`` on ``mesh`` in layout v1 (v2 with ``shells``), replacing any previous bake.

    ``transfer``: (E, n²) or (E, 3, n²) for the E elements of ``meta["domain"]``; stored as
    float32. ``meta`` needs ``order`` and ``domain``; ``samples``, ``transfer``, ``bounces``,
    ``seed`` and any further str/int/float entries (hashes, backend) are stored as given.
    ``shells`` (E, J, n²): the direct shells to store (J = K − 1 finite ones for SHADOWED, whose
    ∞ shell is ``transfer``; all K for INTERREFLECTED), with ``meta["shells"]`` (K),
    ``meta["shell_radii"]`` (K − 1 radii) and ``meta["shell_top"]``; then ``layout_version`` is 2.
    Returns the attribute names written. Raises :class:`LayoutError` (nothing changed) on a
    shape, domain or finiteness mismatch.
    """
    t = np.asarray(transfer)
    if t.dtype != np.float32:  # float32 (what a bake hands over) is checked and stored as it is
        t = t.astype(np.float64)
    order = int(meta["order"])
    domain = str(meta["domain"])
    if domain not in DOMAINS:
        raise LayoutError(f"Mesh '{mesh.name}': unknown storage domain {domain!r}.")
    channels = 1 if t.ndim == 2 else (t.shape[1] if t.ndim == 3 else 0)
    expected = domain_size(mesh, domain)
    if channels not in (1, 3) or t.shape[0] != expected or t.shape[-1] != order * order:
        raise LayoutError(
            f"Mesh '{mesh.name}': transfer of shape {t.shape} does not fit order {order} on "
            f"{expected} {domain.lower()} elements.")
    if t.size and not np.abs(t).max() <= np.finfo(np.float32).max:  # NaN is never <=: refused too
        raise LayoutError(f"Mesh '{mesh.name}': the transfer holds NaN or infinite values.")
    packed = pack(t, order)
    names = attribute_names(order, channels)
    shell_names, shell_packed, version = [], None, 1
    if shells is not None:
        st = np.asarray(shells)
        if st.dtype != np.float32:
            st = st.astype(np.float64)
        k_count = int(meta.get("shells", 0))
        radii = list(meta.get("shell_radii") or ())
        if (st.ndim != 3 or st.shape[0] != expected or st.shape[2] != order * order
                or st.shape[1] not in (k_count - 1, k_count) or k_count < 2 or len(radii) != k_count - 1
                or not float(meta.get("shell_top") or 0.0) > 0.0):
            raise LayoutError(f"Mesh '{mesh.name}': distance shells of shape {st.shape} do not fit "
                              f"{k_count} shells of order {order} on {expected} {domain.lower()} elements.")
        if st.size and not np.abs(st).max() <= np.finfo(np.float32).max:
            raise LayoutError(f"Mesh '{mesh.name}': the distance shells hold NaN or infinite values.")
        shell_names = shell_attribute_names(order, st.shape[1])
        shell_packed = np.concatenate([pack(st[:, j], order) for j in range(st.shape[1])])
        version = 2
    for name in names + shell_names:
        other = mesh.attributes.get(name)
        if other is not None and other.data_type != "FLOAT_COLOR":
            raise LayoutError(
                f"Mesh '{mesh.name}' has its own {other.data_type} attribute '{name}', a name the "
                f"PRT layout needs; rename it before baking.")
    record = {key: value for key, value in meta.items() if value is not None}
    if version == 1:
        for key in ("shells", "shell_radii", "shell_top", "shell_attributes"):
            record.pop(key, None)
    record.update(layout_version=version, order=order, domain=domain, channels=channels,
                  count=expected, attributes=names)
    if version == 2:
        record.update(shell_attributes=shell_names, shell_radii=[float(r) for r in record["shell_radii"]],
                      shell_top=float(record["shell_top"]), shells=int(record["shells"]))
    clear_transfer(mesh)
    with _ColorSelection(mesh):
        for name, values in zip(names, packed):
            attribute = mesh.attributes.new(name, "FLOAT_COLOR", domain)
            attribute.data.foreach_set("color", values.ravel())
        for name, values in zip(shell_names, shell_packed if shell_packed is not None else ()):
            attribute = mesh.attributes.new(name, "FLOAT_COLOR", domain)
            attribute.data.foreach_set("color", values.ravel())
    mesh[META_KEY] = record
    return names


def write_texture_meta(mesh, meta: dict) -> None:
    """Record a texture bake (layout v3) on ``mesh``: its transfer attributes go, the metadata
    names the image (``blender.texture`` writes it) and how its tiles are laid out."""
    record = {key: value for key, value in meta.items() if value is not None}
    record.update(layout_version=TEXTURE_VERSION, target="TEXTURE", domain="TEXTURE", attributes=[],
                  order=int(meta["order"]), channels=int(meta["channels"]))
    clear_transfer(mesh)
    mesh[META_KEY] = record


def is_texture(meta: dict) -> bool:
    """True for the metadata of a bake stored in an image texture (layout v3)."""
    return meta.get("layout_version") == TEXTURE_VERSION


def read_meta(mesh) -> dict:
    """The metadata dict of ``mesh``'s bake; LayoutError if absent or of another version."""
    if not has_transfer(mesh):
        raise LayoutError(f"Mesh '{mesh.name}' has no PRT bake.")
    raw = mesh[META_KEY]
    meta = raw.to_dict() if hasattr(raw, "to_dict") else None
    if not isinstance(meta, dict):
        raise LayoutError(f"Mesh '{mesh.name}': the PRT metadata is not a property group.")
    version = meta.get("layout_version")
    if version not in READ_VERSIONS:
        raise LayoutError(
            f"Mesh '{mesh.name}' was baked with attribute layout version {version!r}, but this "
            f"add-on reads versions {', '.join(map(str, READ_VERSIONS))}; bake it again.")
    return meta


def shell_count(meta: dict) -> int:
    """Distance shells K of a bake's metadata (1 for version 1: visibility to infinity only; a
    texture bake, version 3, records them as version 2 does)."""
    return int(meta.get("shells", 1)) if meta.get("layout_version") in (2, TEXTURE_VERSION) else 1


def shell_knots(meta: dict):
    """The K interpolation knots (``core.shells.shell_knots``: the finite radii, then ``D``) of a
    version-2 bake, float64; None for a bake without shells."""
    if shell_count(meta) < 2:
        return None
    return np.array([float(r) for r in meta["shell_radii"]] + [float(meta["shell_top"])])


def preview_shells(meta: dict, n_points: int) -> tuple[int, int]:
    """(shells K, stored shell attribute sets) the preview's node group reads for a bake:
    (1, 0) without shells or without LOCAL Point lights (``n_points``), when only ``prt_t*`` is
    read. EEVEE's attribute budget counts ``stored · attribute_count(order)`` more."""
    k_count = shell_count(meta)
    if k_count < 2 or not n_points:
        return 1, 0
    return k_count, len(stored_shell_attributes(meta))


def stored_shell_attributes(meta: dict) -> list[list[str]]:
    """Per stored shell, its attribute names (packing order); [] without shells."""
    names = [str(n) for n in (meta.get("shell_attributes") or ())] if shell_count(meta) > 1 else []
    per = attribute_count(int(meta["order"])) if names else 1
    return [names[j:j + per] for j in range(0, len(names), per)]


def _read_packed(mesh, names, domain, count) -> np.ndarray:
    packed = np.empty((len(names), count, 4), dtype=np.float32)
    for slot, name in enumerate(names):
        attribute = mesh.attributes.get(name)
        if attribute is None or attribute.data_type != "FLOAT_COLOR" or attribute.domain != domain:
            raise LayoutError(f"Mesh '{mesh.name}': PRT attribute '{name}' is missing or altered; bake it again.")
        attribute.data.foreach_get("color", packed[slot].ravel())
    return packed


def read_shells(mesh):
    """The distance shells of ``mesh``'s bake: ``(shells (E, K, n²) float32, radii (K − 1,),
    shell_top)``, the last shell the ∞ one (direct); None for a bake without shells (version 1).
    LayoutError if the attributes or metadata are inconsistent."""
    transfer, meta = read_transfer(mesh)
    k_count = shell_count(meta)
    if k_count < 2:
        return None
    order, domain = int(meta["order"]), str(meta["domain"])
    groups = stored_shell_attributes(meta)
    radii = np.array([float(r) for r in meta.get("shell_radii") or ()])
    expected = shell_attribute_names(order, len(groups))
    if len(groups) not in (k_count - 1, k_count) or radii.size != k_count - 1 or \
            [n for g in groups for n in g] != expected:
        raise LayoutError(f"Mesh '{mesh.name}': the PRT shell metadata is inconsistent; bake it again.")
    count = transfer.shape[0]
    out = np.empty((count, k_count, order * order), dtype=np.float32)
    for j, names in enumerate(groups):
        out[:, j] = unpack(_read_packed(mesh, names, domain, count), order, 1)
    if len(groups) == k_count - 1:
        if transfer.ndim != 2:
            raise LayoutError(f"Mesh '{mesh.name}': the PRT shell metadata is inconsistent; bake it again.")
        out[:, -1] = transfer  # SHADOWED: the ∞ direct shell is the transfer
    return out, radii, float(meta["shell_top"])


def read_transfer(mesh) -> tuple[np.ndarray, dict]:
    """(transfer float32 (E, n²) or (E, 3, n²), meta) from ``mesh``; LayoutError if invalid."""
    meta = read_meta(mesh)
    if is_texture(meta):
        raise LayoutError(f"Mesh '{mesh.name}' is baked to the image '{meta.get('image')}', not to attributes; "
                          f"read it with blender.texture.read_transfer.")
    try:
        order, channels, domain = int(meta["order"]), int(meta["channels"]), str(meta["domain"])
        names = [str(n) for n in meta["attributes"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise LayoutError(f"Mesh '{mesh.name}': the PRT metadata lacks {exc}.") from None
    if domain not in DOMAINS or channels not in (1, 3) or names != attribute_names(order, channels):
        raise LayoutError(f"Mesh '{mesh.name}': the PRT metadata is inconsistent; bake it again.")
    count = domain_size(mesh, domain)
    if count != meta.get("count", count):
        raise LayoutError(
            f"Mesh '{mesh.name}' changed since the bake ({meta.get('count')} → {count} "
            f"{domain.lower()} elements); bake it again.")
    return unpack(_read_packed(mesh, names, domain, count), order, channels), meta


def snapshot(mesh) -> dict:
    """Everything the layout owns on ``mesh`` (raw attributes, metadata, colour selection)."""
    attributes = []
    for name in _owned_attribute_names(mesh):
        a = mesh.attributes[name]
        values = np.empty(len(a.data) * 4, dtype=np.float32)
        a.data.foreach_get("color", values)
        attributes.append((name, a.domain, values))
    meta = mesh[META_KEY] if META_KEY in mesh.keys() else None
    meta = meta.to_dict() if hasattr(meta, "to_dict") else meta
    return {"attributes": attributes, "meta": meta,
            "active": mesh.attributes.active_color_name,
            "default": mesh.attributes.default_color_name}


def restore(mesh, snap: dict) -> None:
    """Put back what :func:`snapshot` recorded (used to undo a partly written bake)."""
    for name in _owned_attribute_names(mesh):
        mesh.attributes.remove(mesh.attributes[name])
    if META_KEY in mesh.keys():
        del mesh[META_KEY]
    for name, domain, values in snap["attributes"]:
        mesh.attributes.new(name, "FLOAT_COLOR", domain).data.foreach_set("color", values)
    if snap["meta"] is not None:
        mesh[META_KEY] = snap["meta"]
    attrs = mesh.attributes
    attrs.active_color_name = snap["active"] if attrs.get(snap["active"] or "") is not None else ""
    attrs.default_color_name = snap["default"] if attrs.get(snap["default"] or "") is not None else ""
