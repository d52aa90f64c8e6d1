"""embree's C API behind embreex's objects: meshes handed over as shared numpy buffers, and the
BVH built with the GIL released.

Why: embreex copies a mesh into embree element by element through Python indexing, holding the
GIL, and builds the BVH inside the first query, holding it again: no progress, no cancel and a
frozen Blender UI for the whole of it, and every numpy call of the bake's own thread that gives
the GIL up waits for it. Here ``EmbreeBackend`` instead attaches one embree geometry whose vertex
and index buffers embree reads in place, and commits the scene through ``ctypes`` (which releases
the GIL), so the bake computes its nudge, tables and skip-test tree meanwhile. What it buys on
1M triangles (docs/bake.md, "Hand-over and BVH build"): the hand-over takes 0.025 s instead of
0.93 s of GIL-holding copy, and the 0.16–0.2 s BVH build no longer holds the caller's thread.

How: the ``RTCScene`` and ``RTCDevice`` pointers are read from the C fields of embreex's
``EmbreeScene`` and ``EmbreeDevice`` after checking their layout (``native_handles``), on the
library embreex ships and has already loaded (``library``). Every check failing, or
``PRT_EMBREE_SHARED=0`` in the environment (or ``ENABLED = False``, or
``EmbreeBackend(shared=False)``), falls back to embreex's own copy; both paths give
bit-identical hits and bakes (tests/test_transfer.py).
"""

from __future__ import annotations

import ctypes
import glob
import os
import threading

import numpy as np

__all__ = ["ENABLED", "library", "native_handles", "shared_handover_available", "share_mesh", "commit_scene"]

#: Module-level switch: False (``PRT_EMBREE_SHARED=0``) always uses embreex's own copy.
ENABLED = os.environ.get("PRT_EMBREE_SHARED", "1") != "0"

#: embree 4 enum values (rtcore_common.h, rtcore_buffer.h, rtcore_geometry.h).
_RTC_GEOMETRY_TYPE_TRIANGLE = 0
_RTC_BUFFER_TYPE_INDEX, _RTC_BUFFER_TYPE_VERTEX = 0, 1
_RTC_FORMAT_UINT3, _RTC_FORMAT_FLOAT3 = 0x5003, 0x9003
_LIB = None  # the loaded library, False when it cannot be used
_PROBE = None  # cached: do embreex's objects have the layout native_handles checks?
#: The bake probes on its own thread while a worker builds its backend: one loads, the other waits.
_LOCK = threading.Lock()


def library():
    """embree's C API through ctypes, on the library embreex ships and its modules already use;
    ``None`` when it is not found. Calls through it release the GIL."""
    global _LIB
    with _LOCK:
        if _LIB is None:
            _LIB = _load()
    return _LIB or None


def _load():
    """The library embreex loaded, its functions typed; False when it cannot be used."""
    try:
        import embreex
        from embreex import rtcore  # noqa: F401  (loads embreex's libembree4)

        here = os.path.dirname(os.path.abspath(embreex.__file__))
        found = sorted(glob.glob(os.path.join(here, os.pardir, "embreex.libs", "libembree4*.so*")))
        # Only the copy embreex's modules already loaded (a second copy would not know
        # their scenes): it must be mapped into this process before ctypes opens it.
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
            mapped = fh.read()
        if found and os.path.realpath(found[0]) in mapped:
            lib = ctypes.CDLL(found[0])
            vp, u, sz = ctypes.c_void_p, ctypes.c_uint, ctypes.c_size_t
            for name, res, args in (
                ("rtcNewGeometry", vp, [vp, ctypes.c_int]),
                ("rtcSetSharedGeometryBuffer", None, [vp, ctypes.c_int, u, ctypes.c_int, vp, sz, sz, sz]),
                ("rtcCommitGeometry", None, [vp]),
                ("rtcAttachGeometry", u, [vp, vp]),
                ("rtcReleaseGeometry", None, [vp]),
                ("rtcCommitScene", None, [vp]),
                ("rtcGetSceneDevice", vp, [vp]),
                ("rtcReleaseDevice", None, [vp]),
                ("rtcGetDeviceError", ctypes.c_int, [vp]),
            ):
                fn = getattr(lib, name)
                fn.restype, fn.argtypes = res, args
            return lib
    except (ImportError, OSError, AttributeError):  # pragma: no cover - depends on the platform
        pass
    return False


def native_handles(scene, device):
    """``(RTCScene, RTCDevice)`` behind embreex's ``EmbreeScene(device)``, or None.

    embreex keeps them in C fields (``EmbreeScene``: ``RTCScene scene_i``, ``int is_committed``,
    ``EmbreeDevice device`` after the object header; ``EmbreeDevice``: ``RTCDevice device``).
    The layout is checked before a pointer is used: the object sizes, the public
    ``is_committed`` seen at its offset, the device object at its offset, and embree's own
    answer for the scene's device.
    """
    lib = library()
    if lib is None or type(scene).__basicsize__ != 40 or type(device).__basicsize__ != 24:
        return None
    base = id(scene)
    scene.is_committed = 0x2A6B
    seen = ctypes.c_int.from_address(base + 24).value
    scene.is_committed = 0
    if seen != 0x2A6B or ctypes.c_void_p.from_address(base + 32).value != id(device):
        return None
    scene_ptr = ctypes.c_void_p.from_address(base + 16).value
    device_ptr = ctypes.c_void_p.from_address(id(device) + 16).value
    if not scene_ptr or not device_ptr:
        return None
    owner = lib.rtcGetSceneDevice(scene_ptr)
    if owner:
        lib.rtcReleaseDevice(owner)  # rtcGetSceneDevice took a reference
    return (scene_ptr, device_ptr) if owner == device_ptr else None


def shared_handover_available() -> bool:
    """True when ``EmbreeBackend`` hands meshes to embree as shared buffers (no copy) and builds
    the BVH with the GIL released: ``ENABLED`` and embreex's objects have the expected layout."""
    global _PROBE
    if not ENABLED:
        return False
    if _PROBE is None:
        try:
            from embreex import rtcore, rtcore_scene
        except ImportError:
            _PROBE = False
        else:
            device = rtcore.EmbreeDevice()
            _PROBE = native_handles(rtcore_scene.EmbreeScene(device), device) is not None
    return _PROBE


def share_mesh(handles, verts, idx):
    """Attach one embree geometry over numpy buffers embree reads in place (no copy) to the scene
    of ``handles`` (``native_handles``): vertices as (V, 4) float32 rows (16-byte stride, so
    embree's 16-byte loads stay inside), indices as (T, 3) uint32. Returns the buffers, which must
    live as long as the scene, or None (nothing attached) if embree reports an error."""
    lib = library()
    scene_ptr, device_ptr = handles
    v4 = np.zeros((verts.shape[0], 4), dtype=np.float32)
    v4[:, :3] = verts
    i3 = np.ascontiguousarray(idx, dtype=np.uint32)
    geom = lib.rtcNewGeometry(device_ptr, _RTC_GEOMETRY_TYPE_TRIANGLE)
    if not geom:
        return None
    lib.rtcSetSharedGeometryBuffer(geom, _RTC_BUFFER_TYPE_VERTEX, 0, _RTC_FORMAT_FLOAT3, v4.ctypes.data, 0, 16,
                                   v4.shape[0])
    lib.rtcSetSharedGeometryBuffer(geom, _RTC_BUFFER_TYPE_INDEX, 0, _RTC_FORMAT_UINT3, i3.ctypes.data, 0, 12,
                                   i3.shape[0])
    lib.rtcCommitGeometry(geom)
    ok = lib.rtcGetDeviceError(device_ptr) == 0
    gid = lib.rtcAttachGeometry(scene_ptr, geom) if ok else None
    lib.rtcReleaseGeometry(geom)
    if gid != 0 or lib.rtcGetDeviceError(device_ptr) != 0:
        return None
    return v4, i3


def commit_scene(handles) -> None:
    """Build the BVH of the scene of ``handles`` through embree's C API (the GIL released)."""
    lib = library()
    lib.rtcCommitScene(handles[0])
    if lib.rtcGetDeviceError(handles[1]) != 0:
        raise RuntimeError("embree could not build the scene's BVH")
