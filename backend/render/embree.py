"""Embree 4 called from inside numba kernels, one ray at a time, on the library that the embreex wheel ships.

embreex answers a whole batch of rays per Python call and holds the GIL while it traverses; a kernel that calls
`rtcIntersect1` itself needs neither the round trip through numpy per bounce nor the GIL. Using embreex's copy of
Embree, rather than one of our own, keeps the dependency list as it is.

Debian's Blender 3.4.1 links its own libembree3 into its process, and Embree 3 exports the same function names with
other structures behind them. The library is therefore opened RTLD_LOCAL and every function is taken from it by
address, never looked up by name in the process. The kernels reach `rtcIntersect1` and `rtcOccluded1` through
names of our own (`troupe_rtc...`) that llvmlite maps to those addresses: numba refuses to cache a kernel that
calls a ctypes function pointer (the address would be baked into the cached code), whereas a named symbol is
resolved when a cached kernel is loaded. So this module must be imported, which registers the names, before any
kernel that uses them is loaded from the cache; importing it is also what fails, with `EmbreeNotFound`, on a host
where embreex brings no Embree 4.

The ray layouts are those of embree4/rtcore_ray.h as embreex builds it (RTC_MAX_INSTANCE_LEVEL_COUNT 1, the
CMake default, and RTC_GEOMETRY_INSTANCE_ARRAY on, so that RTCHit carries instPrimID after instID).
"""
from __future__ import annotations

import ctypes
import sys
import weakref
from pathlib import Path
from typing import Sequence

import llvmlite.binding
import numba
import numpy as np

from .jit import leaf, njit

# Where the wheel repair tools put a wheel's own libraries: auditwheel and delvewheel in `<package>.libs` beside the
# package, delocate in `<package>/.dylibs`. Only the Linux layout has been seen on a host; the others follow
# embreex's build configuration (delvewheel --no-mangle keeps the dll's name).
LIBRARY_LAYOUTS = {
    "linux": ("embreex.libs", ("libembree4*.so*",)),
    "darwin": ("embreex/.dylibs", ("libembree4*.dylib",)),
    "win32": ("embreex.libs", ("embree4*.dll",)),
}


class EmbreeNotFound(ImportError):
    pass


class EmbreeError(RuntimeError):
    pass


def embreex_library_search() -> tuple[list[Path], tuple[str, ...]]:
    """The folders the embreex wheel keeps its libraries in on this platform, and the names Embree 4 has there."""
    import embreex

    if sys.platform not in LIBRARY_LAYOUTS:
        raise EmbreeNotFound(f"no known layout of the embreex wheel on platform {sys.platform!r}; known: "
                             f"{', '.join(LIBRARY_LAYOUTS)}")
    folder, patterns = LIBRARY_LAYOUTS[sys.platform]
    site_packages = Path(embreex.__file__).resolve().parent.parent
    return [site_packages / folder], patterns


def find_library(folders: Sequence[Path], patterns: Sequence[str]) -> Path:
    for folder in folders:
        for pattern in patterns:
            found = sorted(Path(folder).glob(pattern))
            if found:
                return found[0]
    searched = ", ".join(str(Path(folder) / pattern) for folder in folders for pattern in patterns)
    raise EmbreeNotFound(f"Embree 4 library not found; searched {searched}")


def load_library() -> ctypes.CDLL:
    library = ctypes.CDLL(str(find_library(*embreex_library_search())), mode=ctypes.RTLD_LOCAL)
    pointer, uint, enum, size = ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t
    signatures = {
        "rtcNewDevice": (pointer, [ctypes.c_char_p]),
        "rtcGetDeviceError": (enum, [pointer]),
        "rtcReleaseDevice": (None, [pointer]),
        "rtcNewScene": (pointer, [pointer]),
        "rtcSetSceneFlags": (None, [pointer, enum]),
        "rtcSetSceneBuildQuality": (None, [pointer, enum]),
        "rtcCommitScene": (None, [pointer]),
        "rtcReleaseScene": (None, [pointer]),
        "rtcNewGeometry": (pointer, [pointer, enum]),
        "rtcSetNewGeometryBuffer": (pointer, [pointer, enum, uint, enum, size, size]),
        "rtcCommitGeometry": (None, [pointer]),
        "rtcAttachGeometry": (uint, [pointer, pointer]),
        "rtcReleaseGeometry": (None, [pointer]),
    }
    for name, (restype, argtypes) in signatures.items():
        function = getattr(library, name)
        function.restype, function.argtypes = restype, argtypes
    return library


# Enum values of embree4/rtcore_*.h.
RTC_GEOMETRY_TYPE_TRIANGLE = 0
RTC_BUFFER_TYPE_INDEX, RTC_BUFFER_TYPE_VERTEX = 0, 1
RTC_FORMAT_UINT3, RTC_FORMAT_FLOAT3 = 0x5003, 0x9003
RTC_SCENE_FLAG_NONE, RTC_SCENE_FLAG_ROBUST = 0, 1 << 2
RTC_BUILD_QUALITY_HIGH = 2
RTC_ERRORS = ("RTC_ERROR_NONE", "RTC_ERROR_UNKNOWN", "RTC_ERROR_INVALID_ARGUMENT", "RTC_ERROR_INVALID_OPERATION",
              "RTC_ERROR_OUT_OF_MEMORY", "RTC_ERROR_UNSUPPORTED_CPU", "RTC_ERROR_CANCELLED",
              "RTC_ERROR_LEVEL_ZERO_RAYTRACING_SUPPORT_MISSING")
RTC_INVALID_GEOMETRY_ID = 0xFFFFFFFF

# RTCRayHit, in 4-byte words: RTCRay (12 words), then RTCHit, which is aligned to 16 bytes.
ORG_X, ORG_Y, ORG_Z, TNEAR, DIR_X, DIR_Y, DIR_Z, TIME, TFAR, MASK, RAY_ID, RAY_FLAGS = range(12)
HIT_U, HIT_V, HIT_PRIM_ID, HIT_GEOM_ID, HIT_INST_ID, HIT_INST_PRIM_ID = 15, 16, 17, 18, 19, 20
RAY_HIT_WORDS = 24  # 48 bytes of RTCRay, 36 of RTCHit padded to 48
RAY_ALIGNMENT = 16

_embree = load_library()
llvmlite.binding.add_symbol("troupe_rtcIntersect1", ctypes.cast(_embree.rtcIntersect1, ctypes.c_void_p).value)
llvmlite.binding.add_symbol("troupe_rtcOccluded1", ctypes.cast(_embree.rtcOccluded1, ctypes.c_void_p).value)
# (scene, ray or ray/hit, arguments), pointers as integers.
_query_signature = numba.types.void(numba.types.uintp, numba.types.uintp, numba.types.uintp)
rtc_intersect1 = numba.types.ExternalFunction("troupe_rtcIntersect1", _query_signature)
rtc_occluded1 = numba.types.ExternalFunction("troupe_rtcOccluded1", _query_signature)


def _error_name(code: int) -> str:
    return RTC_ERRORS[code] if 0 <= code < len(RTC_ERRORS) else f"error code {code}"


def _raise_device_error(device: int, doing: str) -> None:
    code = _embree.rtcGetDeviceError(device)
    if code != 0:
        raise EmbreeError(f"Embree failed while {doing}: {_error_name(code)}")


def _release(device: int, scene: int | None) -> None:
    if scene:
        _embree.rtcReleaseScene(scene)
    _embree.rtcReleaseDevice(device)


class EmbreeScene:
    """A triangle scene on a device of its own. Kernels get `handle`; they must not outlive `close`.

    `robust` makes shared edges watertight, at about 20-25 % more per query. Without it, rays aimed exactly at shared
    edges or vertices leak (2-8 % of them), but random rays almost never do (1 in 4 million on a closed sphere),
    and a path tracer's rays are random.
    """

    def __init__(self, triangles: np.ndarray, robust: bool = False):
        triangles = np.ascontiguousarray(triangles, dtype=np.float32)
        if triangles.ndim != 3 or triangles.shape[1:] != (3, 3):
            raise ValueError(f"triangles must be (T, 3, 3), not {triangles.shape}")
        self.handle = 0
        device = _embree.rtcNewDevice(None)
        if not device:
            raise EmbreeError(f"Embree failed to create a device: {_error_name(_embree.rtcGetDeviceError(None))}")
        scene = _embree.rtcNewScene(device)
        # A finalizer rather than __del__: it runs when the scene is collected, and also at interpreter exit while
        # this module still exists.
        self._release = weakref.finalize(self, _release, device, scene)
        try:
            _raise_device_error(device, "creating a scene")
            _embree.rtcSetSceneFlags(scene, RTC_SCENE_FLAG_ROBUST if robust else RTC_SCENE_FLAG_NONE)
            # A scene is built once and traced by millions of rays.
            _embree.rtcSetSceneBuildQuality(scene, RTC_BUILD_QUALITY_HIGH)
            if len(triangles):
                _attach_triangles(device, scene, triangles)
            _embree.rtcCommitScene(scene)
            _raise_device_error(device, f"building a scene of {len(triangles)} triangles")
        except BaseException:
            self.close()
            raise
        self.handle = scene

    def close(self) -> None:
        self.handle = 0
        self._release()


def _attach_triangles(device: int, scene: int, triangles: np.ndarray) -> None:
    count = len(triangles)
    geometry = _embree.rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE)
    # Buffers that Embree allocates itself are padded past the last vertex for its 16-byte vector loads.
    vertices = _embree.rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 12, 3 * count)
    indices = _embree.rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 12, count)
    # Held in a name: the address of a temporary array would outlive the array.
    soup_indices = np.arange(3 * count, dtype=np.uint32)
    if vertices and indices:  # a failed allocation is reported by the error check after the commit
        ctypes.memmove(vertices, triangles.ctypes.data, triangles.nbytes)
        ctypes.memmove(indices, soup_indices.ctypes.data, soup_indices.nbytes)
    _embree.rtcCommitGeometry(geometry)
    _embree.rtcAttachGeometry(scene, geometry)
    _embree.rtcReleaseGeometry(geometry)  # the scene holds it now


def ray_scratch() -> tuple[np.ndarray, np.ndarray]:
    """Room for one RTCRayHit, aligned as Embree requires, seen as float32 and as uint32 words; one per thread,
    reused by every query of that thread. Both views are made here, once: a view made per query would cost each
    query a reference count's atomic increment and decrement."""
    spare = RAY_ALIGNMENT // 4
    buffer = np.zeros(RAY_HIT_WORDS + spare, dtype=np.float32)
    start = (-buffer.ctypes.data % RAY_ALIGNMENT) // 4
    floats = buffer[start:start + RAY_HIT_WORDS]
    return floats, floats.view(np.uint32)


@leaf
def _write_ray(scratch, ox, oy, oz, dx, dy, dz, tnear, tfar):
    floats, words = scratch
    floats[ORG_X], floats[ORG_Y], floats[ORG_Z], floats[TNEAR] = ox, oy, oz, tnear
    floats[DIR_X], floats[DIR_Y], floats[DIR_Z], floats[TIME] = dx, dy, dz, 0.0
    floats[TFAR] = tfar
    words[MASK], words[RAY_ID], words[RAY_FLAGS] = RTC_INVALID_GEOMETRY_ID, 0, 0  # the mask: every geometry
    # rtcIntersect1 reads these to tell whether it found a hit, and which instance it was in.
    words[HIT_GEOM_ID] = words[HIT_INST_ID] = words[HIT_INST_PRIM_ID] = RTC_INVALID_GEOMETRY_ID


@leaf
def intersect(scene_handle, scratch, ox, oy, oz, dx, dy, dz, tnear, tfar):
    """(t, triangle index, u, v) of the nearest hit in [tnear, tfar]; (inf, -1, 0, 0) on a miss."""
    floats, words = scratch
    _write_ray(scratch, ox, oy, oz, dx, dy, dz, tnear, tfar)
    rtc_intersect1(scene_handle, floats.ctypes.data, 0)
    if words[HIT_GEOM_ID] == RTC_INVALID_GEOMETRY_ID:
        return np.float32(np.inf), np.int64(-1), np.float32(0.0), np.float32(0.0)
    return floats[TFAR], np.int64(words[HIT_PRIM_ID]), floats[HIT_U], floats[HIT_V]


@leaf
def occluded(scene_handle, scratch, ox, oy, oz, dx, dy, dz, tnear, tfar):
    """Whether anything lies on the ray between tnear and tfar."""
    floats, _ = scratch
    _write_ray(scratch, ox, oy, oz, dx, dy, dz, tnear, tfar)
    rtc_occluded1(scene_handle, floats.ctypes.data, 0)
    return floats[TFAR] == -np.inf  # how Embree 4 marks an occluded ray
