"""Embree BVH with closest-hit and occlusion queries over batches of rays.

The queries run in numba kernels that call Embree 4 directly (``tracer.embree_native``),
split over the numba threads; the megakernel of ``tracer.integrator`` calls the same
functions ray by ray.  Where the native library cannot be loaded (a platform whose
embreex wheel keeps it elsewhere) the batches fall back to embreex's ``run()`` on a thread
pool (one ``run()`` is a single-threaded nogil loop, so a batch is cut into one slice per
worker), and the integrator to its wavefront loop.  Inputs are C-contiguous float32 (n, 3);
outputs are written into caller-owned arrays, so a wavefront loop allocates nothing per
bounce.

Triangle test: Embree's default one, as Mitsuba 3 builds its Embree scenes, not its slower
watertight ``robust`` mode (docs/speed.md, section 4).  The two differ only for rays through
a shared edge or vertex, or hitting coplanar overlapping triangles at the same distance;
``tests/test_bvh_robust.py`` bounds how often they differ on the rays of the shipped scenes'
paths.
``PIC_EMBREE_ROBUST=1`` selects the watertight test (for both the native and the embreex
queries, so the two stay bit-identical either way).
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import embree_native

# Below this many rays the thread hand-off costs more than it saves (embreex fallback).
_MIN_RAYS_PER_THREAD = 4096


def worker_count() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


class Bvh:
    """Closest-hit and occlusion queries over a triangle soup.

    vertices : (T, 3, 3) float64 world-space triangle corners; the BVH holds a
    float32 copy, primitive ids are triangle indices.
    native : use Embree through numba (default where the library loads); False forces embreex.
    robust : Embree's watertight triangle test (default: ``PIC_EMBREE_ROBUST=1`` in the
    environment, else off).
    """

    def __init__(self, tri_vertices: np.ndarray, threads: int | None = None, native: bool | None = None,
                 robust: bool | None = None):
        self.threads = threads or worker_count()
        self.rays_traced = 0  # closest-hit rays
        self.shadow_rays_traced = 0
        self.native = None
        self.robust = robust_default() if robust is None else bool(robust)
        if native is None:
            native = native_available()
        if native:
            self.native = embree_native.NativeScene(tri_vertices, robust=self.robust)
            self.handle = self.native.handle
            return
        from embreex import mesh_construction, rtcore_scene

        self.handle = None
        self._scene = rtcore_scene.EmbreeScene(robust=self.robust)
        self._verts32 = np.ascontiguousarray(tri_vertices, dtype=np.float32)
        self._mesh = mesh_construction.TriangleMesh(self._scene, self._verts32)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        # The first run() commits the scene; two threads must not race on it.
        o = np.zeros((1, 3), np.float32)
        d = np.array([[0.0, 0.0, 1.0]], np.float32)
        self._scene.run(o, d, output=1)

    def _slices(self, n: int) -> list[slice]:
        k = min(self.threads, max(1, n // _MIN_RAYS_PER_THREAD))
        edges = np.linspace(0, n, k + 1).astype(np.int64)
        return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]

    def intersect(self, origins: np.ndarray, dirs: np.ndarray, out_t: np.ndarray,
                  out_prim: np.ndarray, out_u: np.ndarray, out_v: np.ndarray) -> None:
        """Closest hits of rays ``origins[i] + t dirs[i]``, t in (0, inf).

        origins, dirs : (n, 3) float32 C-contiguous
        out_t : (n,) float32, out_prim : (n,) int32 (-1 = miss), out_u, out_v : (n,) float32
        barycentrics: hit = (1 - u - v) p0 + u p1 + v p2.
        """
        n = origins.shape[0]
        self.rays_traced += n
        if n == 0:
            return
        if self.native is not None:
            embree_native.intersect_batch(self.handle, origins, dirs, out_t, out_prim, out_u, out_v)
            return

        def job(s: slice) -> None:
            r = self._scene.run(origins[s], dirs[s], output=1)
            out_t[s] = r["tfar"]
            out_prim[s] = r["primID"]
            out_u[s] = r["u"]
            out_v[s] = r["v"]

        self._map(job, n)

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, tmax: np.ndarray,
                 out_blocked: np.ndarray) -> None:
        """Shadow rays: ``out_blocked[i]`` = True when anything lies on (0, tmax[i]).

        tmax : (n,) float32 (never written).
        """
        n = origins.shape[0]
        self.shadow_rays_traced += n
        if n == 0:
            return
        if self.native is not None:
            embree_native.occluded_batch(self.handle, origins, dirs, tmax, out_blocked)
            return

        def job(s: slice) -> None:
            dist = np.array(tmax[s], dtype=np.float32, copy=True)  # embreex writes into it
            r = self._scene.run(origins[s], dirs[s], query="OCCLUDED", dists=dist)
            out_blocked[s] = r != -1

        self._map(job, n)

    def _map(self, job, n: int) -> None:
        slices = self._slices(n)
        if self._pool is None or len(slices) == 1:
            for s in slices:
                job(s)
            return
        for f in [self._pool.submit(job, s) for s in slices]:
            f.result()


def robust_default() -> bool:
    """Whether scenes use Embree's watertight triangle test (``PIC_EMBREE_ROBUST=1``)."""
    return os.environ.get("PIC_EMBREE_ROBUST", "0") not in ("", "0")


def native_available() -> bool:
    """Whether Embree can be called from the kernels here (``PIC_EMBREE=embreex`` turns it off)."""
    return embree_native.LOAD_ERROR is None and os.environ.get("PIC_EMBREE", "native") != "embreex"
