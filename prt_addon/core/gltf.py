"""glTF 2.0 side of the PRT export (pure numpy): frames, binary container, metadata (docs/export.md).

glTF is Y-up and Blender Z-up: a direction ``(x, y, z)`` in Blender is ``(x, z, −y)`` in glTF
(:data:`BLENDER_TO_GLTF`). SH coefficients are carried into glTF's frame with ``sh.rotate``, so
that ``Σ_i c'_i y_i(ω_glTF) = Σ_i c_i y_i(ω_Blender)``: an engine evaluates the add-on's basis
(``sh.eval_basis``) on glTF directions.
"""

from __future__ import annotations

import json
import struct

import numpy as np

from . import sh

__all__ = ["BLENDER_TO_GLTF", "FORMAT_VERSION", "to_gltf_points", "to_gltf_coeffs", "from_gltf_coeffs",
           "read_glb", "write_glb", "GLBError", "sh_convention", "SHADING"]

#: Version of the ``extras.prt`` format this module writes (docs/export.md).
FORMAT_VERSION = 1
#: ``v_glTF = BLENDER_TO_GLTF @ v_Blender`` (a rotation by −90° about x).
BLENDER_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_MAGIC, _JSON, _BIN = 0x46546C67, 0x4E4F534A, 0x004E4942


class GLBError(ValueError):
    """A byte string is not a glTF 2.0 binary (.glb) this module can read."""


def to_gltf_points(points) -> np.ndarray:
    """Blender positions or directions (..., 3) → glTF's frame, float64."""
    return np.asarray(points, dtype=np.float64) @ BLENDER_TO_GLTF.T


def to_gltf_coeffs(coeffs, order: int) -> np.ndarray:
    """SH vectors (..., n²) in Blender's frame → glTF's frame (float64)."""
    return sh.rotate(coeffs, BLENDER_TO_GLTF, order)


def from_gltf_coeffs(coeffs, order: int) -> np.ndarray:
    """Inverse of :func:`to_gltf_coeffs`."""
    return sh.rotate(coeffs, BLENDER_TO_GLTF.T, order)


def read_glb(data: bytes) -> tuple[dict, bytes]:
    """(JSON document, BIN chunk) of a .glb; GLBError if it is not one."""
    if len(data) < 20:
        raise GLBError("the file is too short to be a .glb")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != _MAGIC or version != 2 or length > len(data):
        raise GLBError("the file is not a glTF 2.0 binary (.glb)")
    doc, binary, offset = None, b"", 12
    while offset + 8 <= length:
        size, kind = struct.unpack_from("<II", data, offset)
        chunk = data[offset + 8: offset + 8 + size]
        if kind == _JSON and doc is None:
            doc = json.loads(chunk.decode("utf-8"))
        elif kind == _BIN and not binary:
            binary = bytes(chunk)
        offset += 8 + size
    if doc is None:
        raise GLBError("the .glb has no JSON chunk")
    return doc, binary


def write_glb(doc: dict, binary: bytes) -> bytes:
    """A .glb from a JSON document and a BIN chunk (each padded to 4 bytes as the spec asks)."""
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    binary = bytes(binary) + b"\0" * (-len(binary) % 4)
    parts = [struct.pack("<II", len(text), _JSON), text]
    if binary:
        parts += [struct.pack("<II", len(binary), _BIN), binary]
    body = b"".join(parts)
    return struct.pack("<III", _MAGIC, 2, 12 + len(body)) + body


def sh_convention() -> dict:
    """The SH convention an engine needs (what ``sh.eval_basis`` computes)."""
    return {
        "index": "i = l*(l+1) + m, 0-based; order n = bands, n*n coefficients",
        "basis": "real spherical harmonics, orthonormal over the sphere",
        "condon_shortley_phase": True,
        "low_bands": "y0 = 0.282095; y1 = -0.488603*y, y2 = 0.488603*z, y3 = -0.488603*x (glTF frame)",
    }


#: The shading formula, as written into ``extras.prt.shading`` (docs/export.md explains each term).
SHADING = ("L_out = albedo * max(0, sum over lights of sum_i L_i T_i); LOCAL sphere lights per point: "
           "L_lm = A * f_l(x) * w_l * y_lm(dir), A = color*power/(2*pi*max(q,r)^2), q^2 = d^2 + soft*r^2 "
           "(soft = 1 with soft falloff), x = r/q; a Spot multiplies A by its cone factor (docs/export.md); with shells T is blended at s = d - r; DISTANT: World + Suns")
