"""Embree 4 called from numba kernels, without a Python round trip per ray batch.

embreex wraps one ray query loop per ``run()`` call and converts its results into new
numpy arrays; the path tracer's megakernel instead calls ``rtcIntersect1`` and
``rtcOccluded1`` from inside its ``prange`` loop.  The library is the ``libembree4``
that the embreex wheel ships (same binary; a scene built with the same flags as an embreex
scene), so hits are bit-identical to embreex's.  Symbols are bound by name
(``numba.types.ExternalFunction``), so kernels that call them stay cacheable on disk.

Only the x86-64 SysV ABI is assumed: pointers travel as uint64 arguments.
"""
from __future__ import annotations

import ctypes
import glob
import os

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

from .work_split import power_of_two_chunks, spread_chunk

# Embree 4 enums (rtcore_common.h, rtcore_buffer.h, rtcore_geometry.h, rtcore_scene.h).
_GEOMETRY_TYPE_TRIANGLE = 0
_BUFFER_TYPE_INDEX = 0
_BUFFER_TYPE_VERTEX = 1
_FORMAT_UINT3 = 0x5003
_FORMAT_FLOAT3 = 0x9003
_SCENE_FLAG_NONE = 0
_SCENE_FLAG_ROBUST = 1 << 2  # watertight triangle tests (embreex's default)

INVALID_ID = 0xFFFFFFFF
MISS_T = np.float32(1e37)  # tfar of a miss (what embreex reports)
# RTCRayHit as 32-bit words: ray org(0-2) tnear(3) dir(4-6) time(7) tfar(8) mask(9) id(10)
# flags(11); hit Ng(12-14) u(15) v(16) primID(17) geomID(18) instID(19); 96 bytes, 16-aligned.
RAYHIT_WORDS = 24


class NativeEmbreeError(RuntimeError):
    pass


def _library_path() -> str:
    import embreex

    root = os.path.dirname(os.path.abspath(embreex.__file__))
    patterns = [os.path.join(root, "..", "embreex.libs", "libembree4*"),  # Linux wheels
                os.path.join(root, ".dylibs", "libembree4*"),  # macOS wheels
                os.path.join(root, "libembree4*")]
    for pat in patterns:
        found = sorted(glob.glob(pat))
        if found:
            return os.path.normpath(found[0])
    raise NativeEmbreeError(f"no libembree4 library found next to embreex ({root})")


_LIB = None


def library() -> ctypes.CDLL:
    """The Embree 4 library, loaded once and made visible to numba's linker."""
    global _LIB
    if _LIB is None:
        import llvmlite.binding as llvm

        path = _library_path()
        lib = ctypes.CDLL(path)
        llvm.load_library_permanently(path)
        vp = ctypes.c_void_p
        lib.rtcNewDevice.restype = vp
        lib.rtcNewDevice.argtypes = [ctypes.c_char_p]
        lib.rtcReleaseDevice.argtypes = [vp]
        lib.rtcGetDeviceError.restype = ctypes.c_int
        lib.rtcGetDeviceError.argtypes = [vp]
        lib.rtcNewScene.restype = vp
        lib.rtcNewScene.argtypes = [vp]
        lib.rtcSetSceneFlags.argtypes = [vp, ctypes.c_int]
        lib.rtcCommitScene.argtypes = [vp]
        lib.rtcReleaseScene.argtypes = [vp]
        lib.rtcNewGeometry.restype = vp
        lib.rtcNewGeometry.argtypes = [vp, ctypes.c_int]
        lib.rtcSetNewGeometryBuffer.restype = vp
        lib.rtcSetNewGeometryBuffer.argtypes = [vp, ctypes.c_int, ctypes.c_uint, ctypes.c_int,
                                                ctypes.c_size_t, ctypes.c_size_t]
        lib.rtcCommitGeometry.argtypes = [vp]
        lib.rtcAttachGeometry.restype = ctypes.c_uint
        lib.rtcAttachGeometry.argtypes = [vp, vp]
        lib.rtcReleaseGeometry.argtypes = [vp]
        _LIB = lib
    return _LIB


class NativeScene:
    """A committed Embree scene of one triangle soup; ``handle`` is what the kernels take.

    robust : Embree's watertight triangle test (``RTC_SCENE_FLAG_ROBUST``) instead of its
    faster default one (``tracer.bvh.Bvh`` explains the choice).
    """

    def __init__(self, tri_vertices: np.ndarray, robust: bool = False):
        lib = library()
        t = int(tri_vertices.shape[0])
        self._lib = lib
        self._device = lib.rtcNewDevice(None)
        if not self._device:
            raise NativeEmbreeError("rtcNewDevice failed")
        self._scene = lib.rtcNewScene(self._device)
        lib.rtcSetSceneFlags(self._scene, _SCENE_FLAG_ROBUST if robust else _SCENE_FLAG_NONE)
        if t:
            geom = lib.rtcNewGeometry(self._device, _GEOMETRY_TYPE_TRIANGLE)
            # Embree owns (and pads) both buffers; the corners are copied in as float32.
            vb = lib.rtcSetNewGeometryBuffer(geom, _BUFFER_TYPE_VERTEX, 0, _FORMAT_FLOAT3, 12, 3 * t)
            ib = lib.rtcSetNewGeometryBuffer(geom, _BUFFER_TYPE_INDEX, 0, _FORMAT_UINT3, 12, t)
            if not vb or not ib:
                raise NativeEmbreeError(f"embree could not allocate buffers for {t} triangles")
            v32 = np.ascontiguousarray(np.asarray(tri_vertices).reshape(-1, 3), np.float32)
            idx = np.arange(3 * t, dtype=np.uint32)
            ctypes.memmove(vb, v32.ctypes.data, v32.nbytes)
            ctypes.memmove(ib, idx.ctypes.data, idx.nbytes)
            lib.rtcCommitGeometry(geom)
            lib.rtcAttachGeometry(self._scene, geom)
            lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(self._scene)
        err = lib.rtcGetDeviceError(self._device)
        if err != 0:
            raise NativeEmbreeError(f"embree error {err} while building a scene of {t} triangles")
        self.handle = np.uint64(self._scene)

    def __del__(self):
        lib = getattr(self, "_lib", None)
        if lib is None:
            return
        if getattr(self, "_scene", None):
            lib.rtcReleaseScene(self._scene)
            self._scene = None
        if getattr(self, "_device", None):
            lib.rtcReleaseDevice(self._device)
            self._device = None


try:  # the symbols must be resolvable before a cached kernel that calls them is loaded
    library()
    LOAD_ERROR = None
except (OSError, NativeEmbreeError, ImportError) as exc:  # pragma: no cover - platform specific
    LOAD_ERROR = exc

_rtc_intersect1 = types.ExternalFunction("rtcIntersect1", types.void(types.uint64, types.uint64, types.uint64))
_rtc_occluded1 = types.ExternalFunction("rtcOccluded1", types.void(types.uint64, types.uint64, types.uint64))


def rayhit_buffers(n: int) -> np.ndarray:
    """Room for ``n`` RTCRayHit structures, one per work item of a kernel (:func:`rayhit_view`)."""
    return np.zeros((n, RAYHIT_WORDS + 4), np.float32)


@njit(cache=True, _nrt=False)
def rayhit_view(buffers, i):
    """Row ``i`` of :func:`rayhit_buffers` as a 16-byte aligned RTCRayHit: (float32 words, the
    same words as uint32, address)."""
    row = buffers[i]
    a = row.ctypes.data
    off = ((16 - a % 16) % 16) // 4
    f = row[off:off + RAYHIT_WORDS]
    return f, f.view(np.uint32), np.uint64(a + off * 4)


@intrinsic
def _store_ray(typingctx, addr, ox, oy, oz, dx, dy, dz, tfar):
    """Words 0-11 of the RTCRayHit at ``addr`` (org, tnear 0, dir, time 0, tfar, mask all ones,
    id 0, flags 0) written as three 16-byte stores.  Embree reads each group with one 16-byte
    load; written word by word, that load cannot take its data from the pending stores
    (store-to-load forwarding needs one store that covers the load) and waits for them to
    reach the cache, a stall of some 10-15 cycles per group on every ray."""
    f32 = types.float32
    sig = types.void(types.uint64, f32, f32, f32, f32, f32, f32, f32)

    def codegen(context, builder, signature, args):
        a, x0, x1, x2, y0, y1, y2, t = args
        fv = ir.VectorType(ir.FloatType(), 4)
        iv = ir.VectorType(ir.IntType(32), 4)
        i32 = ir.IntType(32)

        def vec(vt, vals):
            v = ir.Constant(vt, None)
            for i, x in enumerate(vals):
                v = builder.insert_element(v, x, i32(i))
            return v

        zero = ir.Constant(ir.FloatType(), 0.0)
        base = builder.inttoptr(a, fv.as_pointer())
        builder.store(vec(fv, (x0, x1, x2, zero)), base, align=16)
        builder.store(vec(fv, (y0, y1, y2, zero)), builder.gep(base, [i32(1)]), align=16)
        third = builder.bitcast(builder.gep(base, [i32(2)]), iv.as_pointer())
        words = (builder.bitcast(t, i32), i32(-1), i32(0), i32(0))  # mask: every geometry
        builder.store(vec(iv, words), third, align=16)
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, _nrt=False)
def intersect1(scene, f, u, addr, ox, oy, oz, dx, dy, dz):
    """Closest hit of one ray (t in (0, 1e37)): (t, prim or -1, u, v) as embreex reports them."""
    _store_ray(addr, np.float32(ox), np.float32(oy), np.float32(oz), np.float32(dx), np.float32(dy),
               np.float32(dz), MISS_T)
    u[17] = INVALID_ID
    u[18] = INVALID_ID
    u[19] = INVALID_ID
    _rtc_intersect1(scene, addr, np.uint64(0))
    p = u[17]
    if p == INVALID_ID:
        return f[8], np.int32(-1), f[15], f[16]
    return f[8], np.int32(p), f[15], f[16]


@njit(cache=True, _nrt=False)
def occluded1(scene, f, u, addr, ox, oy, oz, dx, dy, dz, tmax):
    """Whether anything lies on the ray for t in (0, tmax)."""
    _store_ray(addr, np.float32(ox), np.float32(oy), np.float32(oz), np.float32(dx), np.float32(dy),
               np.float32(dz), np.float32(tmax))
    _rtc_occluded1(scene, addr, np.uint64(0))
    return f[8] < 0.0  # embree 4 sets tfar to -inf on occlusion


_CHUNK = 512  # rays per prange iteration (one RTCRayHit buffer each)


def intersect_batch(scene, origins, dirs, out_t, out_prim, out_u, out_v):
    """Closest hits of a batch of rays (``tracer.bvh.Bvh.intersect``), over the numba threads."""
    n = origins.shape[0]
    _intersect_batch(scene, rayhit_buffers((n + _CHUNK - 1) // _CHUNK), origins, dirs, out_t, out_prim, out_u, out_v)


def occluded_batch(scene, origins, dirs, tmax, out_blocked):
    """Occlusion of a batch of shadow rays (``tracer.bvh.Bvh.occluded``), over the numba threads."""
    n = origins.shape[0]
    _occluded_batch(scene, rayhit_buffers((n + _CHUNK - 1) // _CHUNK), origins, dirs, tmax, out_blocked)


@njit(cache=True, parallel=True, _nrt=False)
def _intersect_batch(scene, buffers, origins, dirs, out_t, out_prim, out_u, out_v):
    n = origins.shape[0]
    for c in prange(buffers.shape[0]):
        f, u, addr = rayhit_view(buffers, c)
        for i in range(c * _CHUNK, min(n, (c + 1) * _CHUNK)):
            t, p, bu, bv = intersect1(scene, f, u, addr, origins[i, 0], origins[i, 1], origins[i, 2],
                                      dirs[i, 0], dirs[i, 1], dirs[i, 2])
            out_t[i] = t
            out_prim[i] = p
            out_u[i] = bu
            out_v[i] = bv


@njit(cache=True, parallel=True, _nrt=False)
def _occluded_batch(scene, buffers, origins, dirs, tmax, out_blocked):
    n = origins.shape[0]
    for c in prange(buffers.shape[0]):
        f, u, addr = rayhit_view(buffers, c)
        for i in range(c * _CHUNK, min(n, (c + 1) * _CHUNK)):
            out_blocked[i] = occluded1(scene, f, u, addr, origins[i, 0], origins[i, 1], origins[i, 2],
                                       dirs[i, 0], dirs[i, 1], dirs[i, 2], tmax[i])


def replay_in_order(scene, origins, dirs, tmax, shadow, out_tfar):
    """Closest-hit and shadow rays mixed in one batch, traced in the batch's order (as the
    megakernel casts them, when the batch is in its order: ``tracer.integrator.path_order``),
    over the numba threads.  out_tfar[i]: a closest-hit ray's tfar (1e37 for a miss); a
    shadow ray's tmax[i], or -inf when something blocks it.  ``pic speed``'s ceiling."""
    n = origins.shape[0]
    items = power_of_two_chunks(n, _CHUNK)
    _replay_in_order(scene, rayhit_buffers(items), (n + items - 1) // items, origins, dirs, tmax, shadow, out_tfar)


@njit(cache=True, parallel=True, _nrt=False)
def _replay_in_order(scene, buffers, per, origins, dirs, tmax, shadow, out_tfar):
    n = origins.shape[0]
    items = buffers.shape[0]
    for c in prange(items):  # each thread's ranges spread over the batch, as the megakernel's paths
        f, u, addr = rayhit_view(buffers, c)
        r = spread_chunk(c, items)
        for i in range(r * per, min(n, (r + 1) * per)):
            if shadow[i]:
                blocked = occluded1(scene, f, u, addr, origins[i, 0], origins[i, 1], origins[i, 2],
                                    dirs[i, 0], dirs[i, 1], dirs[i, 2], tmax[i])
                out_tfar[i] = -np.inf if blocked else tmax[i]
            else:
                t, p, bu, bv = intersect1(scene, f, u, addr, origins[i, 0], origins[i, 1], origins[i, 2],
                                          dirs[i, 0], dirs[i, 1], dirs[i, 2])
                out_tfar[i] = t
