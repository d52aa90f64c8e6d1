"""Transfer vectors ↔ mesh attributes: the versioned attribute layout (version 1).

The layout (attribute names and packing, domains, the ``mesh["prt"]`` metadata) is specified in
docs/architecture.md, *Attribute layout, version 1*. ``write_transfer`` replaces a previous bake
(never duplicates) and leaves the mesh's active and default colour attributes as they were;
``read_transfer`` refuses a layout of another version with a :class:`LayoutError`.
"""

from __future__ import annotations

import re

import numpy as np

LAYOUT_VERSION = 1
META_KEY = "prt"
DOMAINS = ("POINT", "CORNER")
#: Names of layout v1 transfer attributes (``prt_t{k}``, ``prt_tr{k}``, ``prt_tg{k}``, ``prt_tb{k}``).
TRANSFER_NAME = re.compile(r"^prt_t(?:[rgb])?\d+$")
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


def write_transfer(mesh, transfer, meta: dict) -> list[str]:
    """Store ``transfer`` on ``mesh`` in layout v1, replacing any previous bake.

    ``transfer``: (E, n²) or (E, 3, n²) for the E elements of ``meta["domain"]``; stored as
    float32. ``meta`` needs ``order`` and ``domain``; ``samples``, ``transfer``, ``bounces``,
    ``seed`` and any further str/int/float entries (hashes, backend) are stored as given.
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
    for name in names:
        other = mesh.attributes.get(name)
        if other is not None and other.data_type != "FLOAT_COLOR":
            raise LayoutError(
                f"Mesh '{mesh.name}' has its own {other.data_type} attribute '{name}', a name the "
                f"PRT layout needs; rename it before baking.")
    record = {key: value for key, value in meta.items() if value is not None}
    record.update(layout_version=LAYOUT_VERSION, order=order, domain=domain, channels=channels,
                  count=expected, attributes=names)
    clear_transfer(mesh)
    with _ColorSelection(mesh):
        for name, values in zip(names, packed):
            attribute = mesh.attributes.new(name, "FLOAT_COLOR", domain)
            attribute.data.foreach_set("color", values.ravel())
    mesh[META_KEY] = record
    return names


def read_meta(mesh) -> dict:
    """The metadata dict of ``mesh``'s bake; LayoutError if absent or of another version."""
    if not has_transfer(mesh):
        raise LayoutError(f"Mesh '{mesh.name}' has no PRT bake.")
    raw = mesh[META_KEY]
    meta = raw.to_dict() if hasattr(raw, "to_dict") else None
    if not isinstance(meta, dict):
        raise LayoutError(f"Mesh '{mesh.name}': the PRT metadata is not a property group.")
    version = meta.get("layout_version")
    if version != LAYOUT_VERSION:
        raise LayoutError(
            f"Mesh '{mesh.name}' was baked with attribute layout version {version!r}, but this "
            f"add-on reads version {LAYOUT_VERSION}; bake it again.")
    return meta


def read_transfer(mesh) -> tuple[np.ndarray, dict]:
    """(transfer float32 (E, n²) or (E, 3, n²), meta) from ``mesh``; LayoutError if invalid."""
    meta = read_meta(mesh)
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
    packed = np.empty((len(names), count, 4), dtype=np.float32)
    for slot, name in enumerate(names):
        attribute = mesh.attributes.get(name)
        if attribute is None or attribute.data_type != "FLOAT_COLOR" or attribute.domain != domain:
            raise LayoutError(f"Mesh '{mesh.name}': PRT attribute '{name}' is missing or altered; bake it again.")
        attribute.data.foreach_get("color", packed[slot].ravel())
    return unpack(packed, order, channels), meta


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
