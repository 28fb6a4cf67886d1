"""Embree's C API called from compiled kernels: ray packets without a Python round trip.

embreex, the binding ``trace`` uses, traces one ray at a time (``rtcOccluded1`` in a loop)
and only on whole numpy arrays of rays. Its wheel ships the Embree 4 library it links
against (``embreex.libs/libembree4*.so*`` on Linux, ``embreex/.dylibs/`` on macOS, a
``.dll`` beside the package on Windows). This module finds that library, checks it, and
calls it two ways: from Python through ``ctypes`` for the device and the scenes (created
and released here, errors read with ``rtcGetDeviceError``), and from numba kernels for the
queries, declared as external symbols that LLVM resolves in the loaded library, so the
kernels cache like any other (``_jit``).

Packets are as wide as the CPU's own vectors (``rtcOccluded16`` on AVX-512, ``rtcOccluded8``
on AVX2, ``rtcOccluded4`` otherwise: Embree's ``NATIVE_RAY*_SUPPORTED`` device properties).
A wider packet than the hardware's is split by Embree and loses: on AVX2, 16-ray packets
traced a bake's rays at 8.0 Mrays/s per thread, 8-ray packets at 11.2, single rays called
from a kernel at 8.7, and embreex at 7.1 (``benchmarks/bench_packet_width.py``).

``availability()`` says whether packets can be used, and why not: the library is missing,
its version is not 4.x, or a one-triangle scene does not give the known answers through
both packet calls. Any failure means "use embreex", never an error. ``AOBAKE_TRACER=embreex``
forces that (for comparisons, and CI runs the tracer tests both ways).

Packet layouts (``RTCRayN``, ``RTCRayHitN``, Embree 4's ``rtcore_ray.h``): 12 arrays of N
lanes (origin xyz, tnear, direction xyz, time, tfar, mask, id, flags), aligned, then for a
hit Ng xyz, u, v, primID, geomID, instID. An occluded lane gets tfar = -inf; a hit lane
gets tfar = its distance and geomID 0 (one geometry per scene).
"""

from __future__ import annotations

import ctypes
import glob
import importlib.util
import math
import os
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aobake._jit import external_function, link_library, njit, njit_inline

#: Environment variable: ``embreex`` forces the embreex tracer; anything else (or unset)
#: uses packets where the library passes its checks.
TRACER_ENV = "AOBAKE_TRACER"
PACKETS = "embree-packets"
EMBREEX = "embreex"

#: The widest packet (lanes); buffers are sized for it whatever width is used.
LANES = 16
#: Packet widths Embree has calls for, widest first.
WIDTHS = (16, 8, 4)

# Which array of a packet of width N starts at float N * index (RTCRayHitN).
_ORG_X, _ORG_Y, _ORG_Z, _TNEAR, _DIR_X, _DIR_Y, _DIR_Z, _TIME, _TFAR, _MASK, _ID, _FLAGS = range(12)
_NG_X, _U, _V, _PRIM, _GEOM = 12, 15, 16, 17, 18
# Ray and hit arrays, with room for instID and (Embree >= 4.3 built with instance arrays)
# instPrimID after geomID, plus 64 bytes to align the start.
_PACKET_FLOATS = 22 * LANES + 16

_RTC_DEVICE_PROPERTY_VERSION = 0
_RTC_DEVICE_PROPERTY_NATIVE = {4: 32, 8: 33, 16: 34}  # NATIVE_RAY{4,8,16}_SUPPORTED
_RTC_GEOMETRY_TYPE_TRIANGLE = 0
_RTC_BUFFER_TYPE_INDEX, _RTC_BUFFER_TYPE_VERTEX = 0, 1
_RTC_FORMAT_UINT3, _RTC_FORMAT_FLOAT3 = 0x5003, 0x9003
_RTC_SCENE_FLAG_COMPACT, _RTC_SCENE_FLAG_ROBUST = 1 << 1, 1 << 2
#: Embree's build qualities (``RTCBuildQuality``).
QUALITY_LOW, QUALITY_MEDIUM, QUALITY_HIGH = 0, 1, 2
#: The quality the scenes' BVHs are built at; None leaves Embree's default (medium).
#: ``benchmarks/bench_dense_high.py --quality`` measures the others.
BUILD_QUALITY: int | None = None
#: Whether scenes are built with ``RTC_SCENE_FLAG_COMPACT`` (leaves that index the vertex
#: buffer instead of holding copies of their triangles).
COMPACT = False
_RTC_ERRORS = {1: "unknown error", 2: "invalid argument", 3: "invalid operation", 4: "out of memory",
               5: "unsupported CPU", 6: "cancelled", 7: "level zero error"}

_LIBRARY_PATTERNS = {"linux": ("embreex.libs/libembree4*.so*", "embreex/libembree4*.so*"),
                     "darwin": ("embreex/.dylibs/libembree4*.dylib", "embreex.dylibs/libembree4*.dylib",
                                "embreex/libembree4*.dylib"),
                     "win32": ("embreex.libs/embree4*.dll", "embreex/embree4*.dll", "embreex.libs/*embree4*.dll")}


class EmbreeError(RuntimeError):
    """An Embree call failed (``rtcGetDeviceError`` said so)."""


@dataclass(frozen=True)
class Availability:
    """Which tracer a bake uses and why: ``name`` is ``PACKETS`` or ``EMBREEX``; ``note`` is
    None when packets are used, else one line saying why not; ``library`` the file found."""

    name: str
    note: str | None
    library: str | None = None
    version: int | None = None
    #: Rays per packet (16, 8 or 4) when packets are used.
    width: int | None = None

    @property
    def packets(self) -> bool:
        return self.name == PACKETS


def find_library() -> Path | None:
    """The Embree 4 library shipped beside the installed embreex, or None."""
    spec = importlib.util.find_spec("embreex")
    if spec is None or not spec.submodule_search_locations:
        return None
    site = Path(next(iter(spec.submodule_search_locations))).parent
    platform = "darwin" if sys.platform == "darwin" else "win32" if sys.platform == "win32" else "linux"
    for pattern in _LIBRARY_PATTERNS[platform]:
        found = sorted(glob.glob(str(site / pattern)))
        if found:
            return Path(found[0])
    return None


class _Library:
    """The loaded library with the ``ctypes`` signatures of the calls made from Python, and
    the one device of this process."""

    def __init__(self, path: Path):
        vp, uint, size = ctypes.c_void_p, ctypes.c_uint, ctypes.c_size_t
        lib = ctypes.CDLL(str(path))
        signatures = {
            "rtcNewDevice": (vp, [ctypes.c_char_p]),
            "rtcReleaseDevice": (None, [vp]),
            "rtcGetDeviceError": (ctypes.c_int, [vp]),
            "rtcGetDeviceProperty": (ctypes.c_ssize_t, [vp, ctypes.c_int]),
            "rtcNewScene": (vp, [vp]),
            "rtcSetSceneFlags": (None, [vp, ctypes.c_int]),
            "rtcSetSceneBuildQuality": (None, [vp, ctypes.c_int]),
            "rtcCommitScene": (None, [vp]),
            "rtcReleaseScene": (None, [vp]),
            "rtcNewGeometry": (vp, [vp, ctypes.c_int]),
            "rtcSetNewGeometryBuffer": (vp, [vp, ctypes.c_int, uint, ctypes.c_int, size, size]),
            "rtcCommitGeometry": (None, [vp]),
            "rtcAttachGeometry": (uint, [vp, vp]),
            "rtcReleaseGeometry": (None, [vp]),
            **{f"rtc{q}{w}": (None, [vp, vp, vp, vp]) for q in ("Occluded", "Intersect") for w in WIDTHS},
        }
        for name, (restype, argtypes) in signatures.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = restype, argtypes
        self.lib, self.path = lib, path
        self.device = lib.rtcNewDevice(b"verbose=0")
        if not self.device:
            raise EmbreeError("rtcNewDevice returned no device")
        self.check("rtcNewDevice")
        self.version = int(lib.rtcGetDeviceProperty(self.device, _RTC_DEVICE_PROPERTY_VERSION))
        native = [w for w in WIDTHS if lib.rtcGetDeviceProperty(self.device, _RTC_DEVICE_PROPERTY_NATIVE[w]) == 1]
        self.check("rtcGetDeviceProperty")
        self.width = native[0] if native else 4

    def check(self, what: str) -> None:
        code = self.lib.rtcGetDeviceError(self.device)
        if code:
            raise EmbreeError(f"{what}: Embree error {code} ({_RTC_ERRORS.get(code, 'unknown')})")


_LOCK = threading.Lock()
_STATE: dict = {}


def availability() -> Availability:
    """Whether this process traces in packets (decided once; see the module docstring)."""
    with _LOCK:
        if "availability" not in _STATE:
            _STATE["availability"] = _probe()
        return _STATE["availability"]


def _probe() -> Availability:
    if os.environ.get(TRACER_ENV, "").strip().lower() == EMBREEX:
        return Availability(EMBREEX, f"{TRACER_ENV}=embreex")
    try:
        path = find_library()
    except (ImportError, OSError, ValueError) as exc:
        return Availability(EMBREEX, f"could not look for embreex's Embree library ({exc})")
    if path is None:
        return Availability(EMBREEX, "embreex's Embree 4 library was not found beside the package")
    try:
        library = _Library(path)
    except (OSError, AttributeError, EmbreeError) as exc:
        return Availability(EMBREEX, f"could not load {path.name} ({exc})", str(path))
    if not 40000 <= library.version < 50000:
        return Availability(EMBREEX, f"{path.name} is Embree {library.version}, not 4.x", str(path), library.version)
    try:
        problem = _self_test(library, library.width)
    except EmbreeError as exc:
        problem = str(exc)
    if problem is not None:
        return Availability(EMBREEX, f"{path.name} failed its check ({problem})", str(path), library.version)
    try:
        link_library(str(path))
    except (ImportError, RuntimeError, OSError) as exc:
        return Availability(EMBREEX, f"numba cannot link {path.name} ({exc})", str(path), library.version)
    _STATE["library"] = library
    return Availability(PACKETS, None, str(path), library.version, library.width)


def _library() -> _Library:
    if not availability().packets:
        raise EmbreeError(f"Embree packets are not available: {availability().note}")
    return _STATE["library"]


def _packet_buffer(width: int) -> np.ndarray:
    """A float32 RTCRayHitN, 64-byte aligned, rays set to tnear 0, mask ~0, id/flags 0."""
    raw = np.zeros(_PACKET_FLOATS, np.float32)
    start = (-raw.ctypes.data % 64) // 4
    ray = raw[start:start + _PACKET_FLOATS - 16]
    ray[_MASK * width:(_MASK + 1) * width].view(np.uint32)[:] = 0xFFFFFFFF
    return ray


def _self_test(library: _Library, width: int) -> str | None:
    """Trace ``width`` known rays at one triangle with both packet calls of that width from
    ``ctypes``; None if every answer is right, else what was wrong. Checks the packet layout,
    not only that the library loads."""
    scene = _new_scene(library, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32),
                       np.array([[0, 1, 2]], np.uint32), robust=False)
    try:
        # The first half of the lanes aim down at (0.25, 0.125 + lane/32) from height
        # 1 + lane: hits at t = 1 + lane with u = 0.25; the others start beside it and miss.
        lanes = np.arange(width)
        hit = lanes < width // 2
        x = np.where(hit, 0.25, 2.0)
        y = np.where(hit, 0.125 + lanes / 32.0, 2.0)
        z = 1.0 + lanes
        valid = np.full(width, -1, np.int32)
        answers = {}

        def lane_array(index):
            return slice(index * width, (index + 1) * width)

        for query in ("Occluded", "Intersect"):
            call = f"rtc{query}{width}"
            ray = _packet_buffer(width)
            ray[lane_array(_ORG_X)], ray[lane_array(_ORG_Y)], ray[lane_array(_ORG_Z)] = x, y, z
            ray[lane_array(_DIR_Z)] = -1.0
            ray[lane_array(_TFAR)] = np.inf
            ray[lane_array(_GEOM)].view(np.uint32)[:] = 0xFFFFFFFF
            getattr(library.lib, call)(valid.ctypes.data, scene, ray.ctypes.data, None)
            library.check(call)
            answers[query] = ray.copy()
        occ = answers["Occluded"][lane_array(_TFAR)]
        if not (np.all(occ[hit] == -np.inf) and np.all(occ[~hit] == np.inf)):
            return f"rtcOccluded{width} answered wrongly"
        rh = answers["Intersect"]
        geom = rh[lane_array(_GEOM)].view(np.uint32)
        prim = rh[lane_array(_PRIM)].view(np.uint32)
        t, u, v = rh[lane_array(_TFAR)], rh[lane_array(_U)], rh[lane_array(_V)]
        if not (np.all(geom[hit] == 0) and np.all(prim[hit] == 0) and np.all(geom[~hit] == 0xFFFFFFFF)
                and np.allclose(t[hit], z[hit]) and np.all(t[~hit] == np.inf)
                and np.allclose(u[hit], 0.25) and np.allclose(v[hit], y[hit])):
            return f"rtcIntersect{width} answered wrongly"
        return None
    finally:
        library.lib.rtcReleaseScene(scene)


def _new_scene(library: _Library, vertices: np.ndarray, faces: np.ndarray, robust: bool,
               quality: int | None = None, compact: bool = False) -> int:
    """A committed scene of one triangle geometry (Embree copies the buffers), its BVH built
    at ``quality`` (``BUILD_QUALITY``; None: Embree's default, medium)."""
    lib, dev = library.lib, library.device
    scene = lib.rtcNewScene(dev)
    library.check("rtcNewScene")
    try:
        flags = (_RTC_SCENE_FLAG_ROBUST if robust else 0) | (_RTC_SCENE_FLAG_COMPACT if compact else 0)
        if flags:
            lib.rtcSetSceneFlags(scene, flags)
        if quality is not None:
            lib.rtcSetSceneBuildQuality(scene, int(quality))
            library.check("rtcSetSceneBuildQuality")
        geom = lib.rtcNewGeometry(dev, _RTC_GEOMETRY_TYPE_TRIANGLE)
        library.check("rtcNewGeometry")
        try:
            for kind, fmt, array in ((_RTC_BUFFER_TYPE_VERTEX, _RTC_FORMAT_FLOAT3, vertices),
                                     (_RTC_BUFFER_TYPE_INDEX, _RTC_FORMAT_UINT3, faces)):
                # Embree's own buffer: it pads the vertex buffer for its wide loads.
                target = lib.rtcSetNewGeometryBuffer(geom, kind, 0, fmt, 12, max(len(array), 1))
                library.check("rtcSetNewGeometryBuffer")
                ctypes.memmove(target, array.ctypes.data, array.nbytes)
            lib.rtcCommitGeometry(geom)
            lib.rtcAttachGeometry(scene, geom)
            library.check("rtcAttachGeometry")
        finally:
            lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(scene)
        library.check("rtcCommitScene")
    except BaseException:
        lib.rtcReleaseScene(scene)
        raise
    return scene


class PacketScene:
    """A committed Embree scene of triangles for the packet kernels; ``handle`` is what they
    take. Released by ``close()`` or when garbage-collected."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, robust: bool = False, quality: int | None = None):
        """vertices : (n, 3) float32.  faces : (m, 3) uint32 (Embree copies both).
        quality : Embree's build quality (``QUALITY_LOW`` ...); None: ``BUILD_QUALITY``."""
        self._library = _library()
        self.width = self._library.width
        v = np.ascontiguousarray(vertices, np.float32)
        f = np.ascontiguousarray(faces, np.uint32)
        if not len(f):
            # Embree rejects an empty index buffer: one triangle collapsed to a point is
            # never hit and keeps every query well-defined.
            v, f = np.zeros((1, 3), np.float32), np.zeros((1, 3), np.uint32)
        self.handle = _new_scene(self._library, v, f, robust, BUILD_QUALITY if quality is None else quality, COMPACT)

    def close(self) -> None:
        handle, self.handle = getattr(self, "handle", 0), 0
        if handle:
            self._library.lib.rtcReleaseScene(handle)

    def __del__(self):
        self.close()

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """(k,) bool: whether each ray (origins, directions (k, 3) float32) hits within
        tmax ((k,) float32)."""
        out = np.empty(len(origins), np.bool_)
        occluded_rays(self.handle, self.width, *new_packet(self.width), origins, directions, tmax, out)
        return out

    def intersect(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray):
        """Nearest hits: (prim (k,) int64, -1 = miss; t (k,) float32, inf on a miss; u, v
        (k,) float32, 0 on a miss)."""
        k = len(origins)
        prim = np.empty(k, np.int64)
        t, u, v = np.empty(k, np.float32), np.empty(k, np.float32), np.empty(k, np.float32)
        intersect_rays(self.handle, self.width, *new_packet(self.width), origins, directions, tmax, prim, t, u, v)
        return prim, t, u, v


def packet_kernel(dispatcher):
    """Decorator (above ``njit``): marks a kernel that calls Embree packets, which only exists
    to be compiled where ``availability().packets`` (``warmup`` leaves the others out)."""
    dispatcher.needs_embree_packets = True
    return dispatcher


def fallback_kernel(dispatcher):
    """Decorator (above ``njit``): marks a kernel only the embreex fallback calls, in place
    of a packet kernel; ``warmup`` leaves it out where ``availability().packets``."""
    dispatcher.embreex_fallback_only = True
    return dispatcher


# Declared, not bound: LLVM finds them in the library ``_probe`` linked. A kernel calling
# them is only ever compiled or run after ``availability().packets`` is True.
_occluded16 = external_function("rtcOccluded16", 4)
_occluded8 = external_function("rtcOccluded8", 4)
_occluded4 = external_function("rtcOccluded4", 4)
_intersect16 = external_function("rtcIntersect16", 4)
_intersect8 = external_function("rtcIntersect8", 4)
_intersect4 = external_function("rtcIntersect4", 4)


def new_packet(width: int) -> tuple[np.ndarray, np.ndarray]:
    """(packet, valid): a float32 RTCRayHitN (N = ``width``) aligned to 64 bytes, masks set,
    and its (16,) int32 lane mask, for the kernels' ``load_lane`` / ``occlude_packet``. One
    per calling thread: Embree writes into it. (Made here, not in a kernel: one kernel
    fewer to compile on a first run.)"""
    return _packet_buffer(width), np.zeros(LANES, np.int32)


@njit_inline
def load_lane(packet, valid, width, lane, ox, oy, oz, dx, dy, dz, tmax):
    """Put one ray in lane ``lane`` of ``packet`` (tnear 0; float32 by assignment)."""
    packet[_ORG_X * width + lane] = ox
    packet[_ORG_Y * width + lane] = oy
    packet[_ORG_Z * width + lane] = oz
    packet[_DIR_X * width + lane] = dx
    packet[_DIR_Y * width + lane] = dy
    packet[_DIR_Z * width + lane] = dz
    packet[_TNEAR * width + lane] = 0.0
    packet[_TFAR * width + lane] = tmax
    valid[lane] = -1


@njit_inline
def _load_rays(packet, valid, width, start, origins, directions, tmax):
    """Load rays start.. of the arrays into the packet's lanes; returns how many (<= width)."""
    lanes = min(width, origins.shape[0] - start)
    for j in range(lanes):
        i = start + j
        load_lane(packet, valid, width, j, origins[i, 0], origins[i, 1], origins[i, 2],
                  directions[i, 0], directions[i, 1], directions[i, 2], tmax[i])
    return lanes


@njit_inline
def occlude_packet(scene, packet, valid, width, lanes):
    """Trace lanes [0, lanes) of ``packet``; afterwards ``lane_occluded`` tells each."""
    for i in range(lanes, width):
        valid[i] = 0
    if width == 16:
        _occluded16(valid.ctypes, scene, packet.ctypes, 0)
    elif width == 8:
        _occluded8(valid.ctypes, scene, packet.ctypes, 0)
    else:
        _occluded4(valid.ctypes, scene, packet.ctypes, 0)


@njit_inline
def lane_occluded(packet, width, lane):
    return packet[_TFAR * width + lane] < 0.0


@njit_inline
def intersect_packet(scene, packet, valid, width, lanes):
    """Trace lanes [0, lanes) of ``packet`` for the nearest hit (``lane_hit``)."""
    bits = packet.view(np.int32)
    for i in range(width):
        bits[_GEOM * width + i] = -1
        if i >= lanes:
            valid[i] = 0
    if width == 16:
        _intersect16(valid.ctypes, scene, packet.ctypes, 0)
    elif width == 8:
        _intersect8(valid.ctypes, scene, packet.ctypes, 0)
    else:
        _intersect4(valid.ctypes, scene, packet.ctypes, 0)


@njit_inline
def lane_hit(packet, width, lane):
    """(prim, t, u, v) of a lane after ``intersect_packet``: prim -1 and t inf on a miss."""
    bits = packet.view(np.int32)
    if bits[_GEOM * width + lane] == -1:
        return -1, np.inf, 0.0, 0.0
    return (bits[_PRIM * width + lane], packet[_TFAR * width + lane], packet[_U * width + lane],
            packet[_V * width + lane])


@packet_kernel
@njit
def occluded_rays(scene, width, packet, valid, origins, directions, tmax, out):
    """out[i] = ray i hits something within tmax[i]; all (k, 3) / (k,) float32 arrays;
    ``width`` rays per call to Embree, in ``packet``/``valid`` (``new_packet(width)``)."""
    for start in range(0, origins.shape[0], width):
        lanes = _load_rays(packet, valid, width, start, origins, directions, tmax)
        occlude_packet(scene, packet, valid, width, lanes)
        for j in range(lanes):
            out[start + j] = lane_occluded(packet, width, j)


@packet_kernel
@njit
def intersect_rays(scene, width, packet, valid, origins, directions, tmax, prim, t, u, v):
    """The nearest hit of each ray within tmax[i] into prim/t/u/v (see ``lane_hit``)."""
    for start in range(0, origins.shape[0], width):
        lanes = _load_rays(packet, valid, width, start, origins, directions, tmax)
        intersect_packet(scene, packet, valid, width, lanes)
        for j in range(lanes):
            p, tj, uj, vj = lane_hit(packet, width, j)
            prim[start + j], t[start + j], u[start + j], v[start + j] = p, tj, uj, vj


def tmax_lanes(tmax, k: int) -> np.ndarray:
    """(k,) float32 ray limits from a scalar (inf = unlimited) or a (k,) array; limits past
    float32's range become inf, which Embree treats as unlimited."""
    if np.ndim(tmax) == 0:
        value = float(tmax)
        return np.full(k, np.inf if math.isinf(value) or value > 3e38 else value, np.float32)
    t = np.asarray(tmax, np.float64).reshape(k)
    return np.where(t > 3e38, np.inf, t).astype(np.float32)
