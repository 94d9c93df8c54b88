"""A direct binding to the embree 4 library that embreex ships, callable from numba kernels.

embreex's ``EmbreeScene.run`` is a Cython loop that holds the GIL and costs ~45 ns per ray on top of
embree (measured on staircase-2: 125 ns per closest-hit ray through ``run`` against 80 ns through
``rtcIntersect1`` called from a compiled loop, and 57-82 ns through ``rtcIntersect8`` packets of the
rays of one pixel). The render fast path (:mod:`mislab.scenes.kernel`) therefore calls embree itself:

* :class:`EmbreeTriangles` builds a scene from a triangle soup [T, 3, 3] with ``ctypes`` (device,
  one triangle geometry; by default WITHOUT the robust scene flag that embreex sets, as Mitsuba 3 builds
  its embree scenes: the kernel's shadow rays cost 25% less -- staircase-1/2, 33 -> 22 and 46 -> 33 ns
  per sample, thread CPU -- and miss an occluder only within rounding of a shared triangle edge;
  ``robust=True`` gives hits identical to :class:`mislab.scenes.tracing.RayTracer`'s) and exposes its
  handle as an integer;
* :data:`rtc_intersect8` is ``rtcIntersect8`` declared as a numba external function (resolved by name
  in the loaded library, so kernels that call it can be cached on disk). Pointer arguments are passed
  as uint64 (same calling convention on the 64-bit platforms embreex supports).

A committed embree scene is safe for concurrent queries, and the kernels release the GIL, so pixel
blocks on several threads trace at once in one process (no helper processes).

Only what the fast path needs is bound. The layout of ``RTCRayHit8`` (embree 4, structure of arrays of
8 lanes, 64-byte aligned) is written out in :func:`ray_packet_layout` (float32 word offsets).
"""

from __future__ import annotations

import ctypes
import glob
import os
import threading
import weakref

import numpy as np
from numba import carray as _numba_carray
from numba import cfunc as _numba_cfunc
from numba import types as _numba_types
from numba.extending import intrinsic as _numba_intrinsic

__all__ = ["library_path", "EmbreeTriangles", "rtc_intersect1", "rtc_intersect8", "rtc_occluded8", "PACKET",
           "ray_packet_layout", "available", "collect_hits_filter", "HIT_CONTEXT_WORDS"]

PACKET = 8
"""Rays per embree packet (rtcIntersect8)."""

_RTC_GEOMETRY_TYPE_TRIANGLE = 0
_RTC_BUFFER_TYPE_INDEX = 0
_RTC_BUFFER_TYPE_VERTEX = 1
_RTC_FORMAT_UINT3 = 0x5003
_RTC_FORMAT_FLOAT3 = 0x9003
_RTC_SCENE_FLAG_ROBUST = 1 << 2  # what embreex sets: identical hits to RayTracer
_RTC_SCENE_FLAG_FILTER_FUNCTION_IN_ARGUMENTS = 1 << 3
RTC_RAY_QUERY_FLAG_INVOKE_ARGUMENT_FILTER = 1 << 1
RTC_FEATURE_FLAG_ALL = 0xFFFFFFFF


def library_path() -> str | None:
    """Path of the libembree4 shared library shipped in the embreex wheel (None if not found)."""
    try:
        import embreex
    except ImportError:  # pragma: no cover - embreex is a dependency
        return None
    folder = os.path.join(os.path.dirname(os.path.abspath(embreex.__file__)), os.pardir, "embreex.libs")
    candidates = sorted(glob.glob(os.path.join(folder, "libembree4*.so*")))
    if not candidates:  # a build of embreex linked against a system embree
        for name in ("libembree4.so.4", "libembree4.so"):
            try:
                ctypes.CDLL(name)
                return name
            except OSError:
                continue
        return None
    return os.path.normpath(candidates[0])


_LOCK = threading.Lock()
_LIBRARY: ctypes.CDLL | None = None


def _library() -> ctypes.CDLL:
    global _LIBRARY
    with _LOCK:
        if _LIBRARY is None:
            path = library_path()
            if path is None:
                raise RuntimeError("embree: the libembree4 library of embreex was not found")
            library = ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            pointer = ctypes.c_void_p
            for name, restype, argtypes in (
                ("rtcNewDevice", pointer, [ctypes.c_char_p]),
                ("rtcReleaseDevice", None, [pointer]),
                ("rtcNewScene", pointer, [pointer]),
                ("rtcReleaseScene", None, [pointer]),
                ("rtcSetSceneFlags", None, [pointer, ctypes.c_int]),
                ("rtcNewGeometry", pointer, [pointer, ctypes.c_int]),
                ("rtcSetNewGeometryBuffer", pointer,
                 [pointer, ctypes.c_int, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t, ctypes.c_size_t]),
                ("rtcCommitGeometry", None, [pointer]),
                ("rtcAttachGeometry", ctypes.c_uint, [pointer, pointer]),
                ("rtcReleaseGeometry", None, [pointer]),
                ("rtcCommitScene", None, [pointer]),
                ("rtcGetDeviceError", ctypes.c_int, [pointer]),
            ):
                function = getattr(library, name)
                function.restype, function.argtypes = restype, argtypes
            _LIBRARY = library
            import llvmlite.binding

            llvmlite.binding.load_library_permanently(path)  # numba resolves rtcIntersect8 by name
        return _LIBRARY


def available() -> bool:
    """True when the embree library can be loaded (the fast path needs it)."""
    try:
        _library()
        return True
    except (RuntimeError, OSError):
        return False


def _release(library, device, scene) -> None:
    library.rtcReleaseScene(scene)
    library.rtcReleaseDevice(device)


class EmbreeTriangles:
    """An embree scene of one triangle geometry (float32), for compiled kernels.

    triangles: [T, 3, 3] world vertices (primitive id = row). ``handle``: the RTCScene pointer as an
    int, for :data:`rtc_intersect8`. The scene lives as long as this object (released at garbage
    collection or :meth:`close`); a kernel must not use the handle after that.
    collect_hits: allow a filter function passed with the query (:func:`collect_hits_filter`: every
    triangle a ray crosses, the emitter query of the render kernel).
    robust: embree's robust mode (RTC_SCENE_FLAG_ROBUST: watertight triangle tests, conservative box
    tests; embreex's setting, ~1.3x the cost of a shadow ray); off by default (see the module docstring).
    """

    def __init__(self, triangles: np.ndarray, collect_hits: bool = False, robust: bool = False) -> None:
        triangles = np.ascontiguousarray(triangles, dtype=np.float32)
        if triangles.ndim != 3 or triangles.shape[1:] != (3, 3) or triangles.shape[0] == 0:
            raise ValueError(f"triangles: expected shape [T>0, 3, 3], got {tuple(triangles.shape)}")
        if not np.isfinite(triangles).all():
            raise ValueError("triangles: contains non-finite coordinates")
        library = _library()
        count = triangles.shape[0]
        device = library.rtcNewDevice(None)
        if not device:
            raise RuntimeError("embree: rtcNewDevice failed")
        scene = library.rtcNewScene(device)
        library.rtcSetSceneFlags(scene, (_RTC_SCENE_FLAG_ROBUST if robust else 0)
                                 | (_RTC_SCENE_FLAG_FILTER_FUNCTION_IN_ARGUMENTS if collect_hits else 0))
        geometry = library.rtcNewGeometry(device, _RTC_GEOMETRY_TYPE_TRIANGLE)
        vertices = np.ascontiguousarray(triangles.reshape(-1, 3))
        indices = np.arange(3 * count, dtype=np.uint32)
        vertex_buffer = library.rtcSetNewGeometryBuffer(geometry, _RTC_BUFFER_TYPE_VERTEX, 0, _RTC_FORMAT_FLOAT3,
                                                        12, 3 * count)
        index_buffer = library.rtcSetNewGeometryBuffer(geometry, _RTC_BUFFER_TYPE_INDEX, 0, _RTC_FORMAT_UINT3,
                                                       12, count)
        if not vertex_buffer or not index_buffer:
            raise RuntimeError(f"embree: buffer allocation failed (error {library.rtcGetDeviceError(device)})")
        ctypes.memmove(vertex_buffer, vertices.ctypes.data, vertices.nbytes)  # (arrays kept alive by name)
        ctypes.memmove(index_buffer, indices.ctypes.data, indices.nbytes)
        library.rtcCommitGeometry(geometry)
        library.rtcAttachGeometry(scene, geometry)
        library.rtcReleaseGeometry(geometry)
        library.rtcCommitScene(scene)
        error = library.rtcGetDeviceError(device)
        if error != 0:
            _release(library, device, scene)
            raise RuntimeError(f"embree: scene build failed (error {error})")
        self.triangle_count = count
        self.handle = int(scene)
        self._finalizer = weakref.finalize(self, _release, library, device, scene)

    def close(self) -> None:
        """Release the embree scene (the handle becomes invalid)."""
        self._finalizer()

    def __getstate__(self):
        raise TypeError("EmbreeTriangles holds an embree scene; it cannot be pickled")


def ray_packet_layout() -> dict[str, int]:
    """float32-word offsets of the fields of ``RTCRayHit8`` (embree 4, 8 lanes each): the ray
    (org_x, org_y, org_z, tnear, dir_x, dir_y, dir_z, time, tfar, mask, id, flags) then the hit
    (Ng_x, Ng_y, Ng_z, u, v, primID, geomID, instID)."""
    names = ["org_x", "org_y", "org_z", "tnear", "dir_x", "dir_y", "dir_z", "time", "tfar", "mask", "id", "flags",
             "Ng_x", "Ng_y", "Ng_z", "u", "v", "primID", "geomID", "instID"]
    return {name: PACKET * number for number, name in enumerate(names)}


def _declare_intersect8():
    from numba import types

    # void rtcIntersect8(const int* valid, RTCScene scene, RTCRayHit8* rayhit, RTCIntersectArguments* args)
    return types.ExternalFunction("rtcIntersect8", types.void(types.uint64, types.uint64, types.uint64,
                                                               types.uint64))


def _declare_occluded8():
    from numba import types

    # void rtcOccluded8(const int* valid, RTCScene scene, RTCRay8* ray, RTCOccludedArguments* args)
    return types.ExternalFunction("rtcOccluded8", types.void(types.uint64, types.uint64, types.uint64,
                                                              types.uint64))


def _declare_intersect1():
    from numba import types

    # void rtcIntersect1(RTCScene scene, RTCRayHit* rayhit, RTCIntersectArguments* args)
    return types.ExternalFunction("rtcIntersect1", types.void(types.uint64, types.uint64, types.uint64))


rtc_intersect1 = _declare_intersect1()
"""numba external function ``rtcIntersect1(scene, rayhit, args)`` (uint64 addresses)."""

rtc_intersect8 = _declare_intersect8()
"""numba external function ``rtcIntersect8(valid, scene, rayhit, args)`` (all uint64 addresses; args 0:
defaults). Call :func:`available` (which loads the library) before compiling a kernel that uses it."""

rtc_occluded8 = _declare_occluded8()
"""numba external function ``rtcOccluded8(valid, scene, ray, args)``: an occluded lane's tfar becomes -inf."""


# ------------------------------------------------------------------------------------------ all hits

_COLLECT_SIGNATURE = _numba_types.void(_numba_types.voidptr)

HIT_CONTEXT_WORDS = 4
"""uint64 words of the query context of :func:`collect_hits_filter`: word 0 is embree's
RTCRayQueryContext (instID, instPrimID: set to all ones), word 1 the address of a uint32 buffer, word
2 its capacity, word 3 the number of hits found (may exceed the capacity: then only the first
``capacity`` are stored)."""


@_numba_intrinsic
def _address_as_pointer(typingctx, address):
    """An integer address as a void pointer (for ``numba.carray`` in :func:`_collect_hit`)."""
    from numba import types
    from numba.core import cgutils

    def codegen(context, builder, signature, arguments):
        return builder.inttoptr(arguments[0], cgutils.voidptr_t)
    return types.voidptr(address), codegen


def _make_collector():
    # module-level globals only (no closure cells): numba's on-disk cache key then stays the same across
    # processes (a closure over a fresh intrinsic added a cache entry and a ~1 s compile per process)
    return _numba_cfunc(_COLLECT_SIGNATURE, nopython=True, cache=True)(_collect_hit)


def _collect_hit(arguments):
    # RTCFilterFunctionNArguments: int* valid, void* geometryUserPtr, RTCRayQueryContext* context,
    # RTCRayN* ray, RTCHitN* hit, unsigned int N (here 1: rtcIntersect1)
    fields = _numba_carray(arguments, 6, np.uint64)
    valid = _numba_carray(_address_as_pointer(fields[0]), 1, np.int32)
    context = _numba_carray(_address_as_pointer(fields[2]), HIT_CONTEXT_WORDS, np.uint64)
    hit = _numba_carray(_address_as_pointer(fields[4]), 8, np.uint32)  # Ng_x Ng_y Ng_z u v primID geomID instID
    count = context[3]
    if count < context[2]:
        buffer = _numba_carray(_address_as_pointer(context[1]), np.int64(context[2]), np.uint32)
        buffer[count] = hit[5]
    context[3] = count + np.uint64(1)
    valid[0] = 0  # reject: the traversal goes on and reports every triangle along the ray


_COLLECTOR = None


def collect_hits_filter() -> int:
    """Address of a compiled embree filter function that records the primitive id of every triangle a
    ray crosses (``rtcIntersect1`` with RTCIntersectArguments.filter = this, flags
    RTC_RAY_QUERY_FLAG_INVOKE_ARGUMENT_FILTER, context = a :data:`HIT_CONTEXT_WORDS` buffer), rejecting
    each hit so the traversal continues; the scene must be built with ``collect_hits=True``."""
    global _COLLECTOR
    with _LOCK:
        if _COLLECTOR is None:
            _COLLECTOR = _make_collector()
        return int(_COLLECTOR.address)
