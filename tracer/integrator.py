"""The integrator: runs one estimator over a list of (pixel, sample) paths, path by path in
the megakernel or a stage at a time in the wavefront loop.

Buffers are allocated once per batch size and reused, so a progressive
session can call :meth:`Integrator.trace` every frame without allocating.
"""
from __future__ import annotations

import numbers
import time
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from . import light_grid
from . import lobes as L
from .camera import CameraBasis, generate_camera_rays
from .embree_native import rayhit_buffers
from .estimators import LOBE_OF_COMPONENT, Estimator
from .film import Film
from .film_kernels import flush_film, flush_replica
from .megakernel import COUNT_ARRIVALS, COUNT_HYBRID_FROM, COUNT_RAYS, COUNT_TOTALS, SLOT_STRIDE, trace_paths
from .path_classes import COMPONENTS, N_CLASSES
from .rng import check_seed, path_keys, replicate_samples
from .scene import Scene
from .wavefront import compact_rays, compact_shadows, resolve_shadows, shade

DEFAULT_BATCH = 1 << 17
PRIMARY_STREAM = 6  # RNG stream of camera rays shared by several estimators (theirs are 1-5)
LOOPS = ("megakernel", "wavefront")
SAMPLERS = ("sobol", "independent")
# Path vertices whose light and BSDF samples come from the stratified sampler; deeper ones
# hash independent numbers.  Stratifying a second or third vertex too lowered the error less
# than it added to the time per path (docs/design.md, section 2, "The sampler").
SOBOL_VERTICES = 1
# Indirect bounces a path may take.  The kernels count vertices in int32; beyond a few thousand
# bounces Russian roulette has ended all but a vanishing share of paths in any scene.
MAX_BOUNCES = 4096
STAGES = ("camera", "intersect", "shade", "compact_shadows", "occluded", "resolve", "compact_rays", "flush")
_MEGAKERNEL_CHUNKS = 256  # work items of the megakernel's parallel loop (contiguous ranges of paths)
MEGAKERNEL_STAGES = ("paths", "flush")


class _StageClock:
    """Adds the wall time since the previous mark to ``seconds[stage]``; does nothing without a dict."""

    def __init__(self, seconds: dict[str, float] | None):
        self.seconds = seconds
        self.last = time.perf_counter() if seconds is not None else 0.0

    def mark(self, stage: str) -> None:
        if self.seconds is None:
            return
        now = time.perf_counter()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + now - self.last
        self.last = now


@dataclass
class RayBatch:
    """One batch of rays that the wavefront loop traced (``Integrator.ray_log``): closest-hit
    rays (``shadow`` False, ``tmax`` None) or shadow rays to ``tmax``, and the path each ray
    belongs to (``paths``, numbered within trace batch ``batch``), so that the rays can be put
    back in the order in which the megakernel casts them (``path_order``)."""
    shadow: bool
    origins: np.ndarray  # (n, 3) float32
    dirs: np.ndarray  # (n, 3) float32
    tmax: np.ndarray | None  # (n,) float32
    batch: int
    paths: np.ndarray  # (n,) int64


def path_order(log: list[RayBatch]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every ray of ``log`` in the megakernel's order: path after path, each path's rays in the
    order they were cast (closest-hit ray, then the shadow ray of the vertex it found).
    Returns (origins, dirs, tmax, shadow); a closest-hit ray has tmax 1e37 (a miss's tfar)."""
    o = np.concatenate([b.origins for b in log])
    d = np.concatenate([b.dirs for b in log])
    t = np.concatenate([b.tmax if b.shadow else np.full(b.origins.shape[0], 1e37, np.float32) for b in log])
    shadow = np.concatenate([np.full(b.origins.shape[0], b.shadow) for b in log])
    entry = np.concatenate([np.full(b.origins.shape[0], i) for i, b in enumerate(log)])
    batch = np.concatenate([np.full(b.origins.shape[0], b.batch) for b in log])
    paths = np.concatenate([b.paths for b in log])
    order = np.lexsort((entry, paths, batch))
    return o[order], d[order], t[order], shadow[order]


@dataclass
class TraceStats:
    paths: int = 0
    rays: int = 0  # closest-hit rays, camera rays included
    shadow_rays: int = 0
    discarded: int = 0  # path samples dropped for a non-finite value

    def add(self, other: "TraceStats") -> None:
        self.paths += other.paths
        self.rays += other.rays
        self.shadow_rays += other.shadow_rays
        self.discarded += other.discarded


class ClassCounts:
    """Rays and first-vertex arrivals per component class, for online cost measurement.

    rays[c] : closest-hit and shadow rays spent on class c, where class D (slot 0) holds the
      rays every path needs whatever its class: the camera ray, the ray from the visible
      point (it also finds the emission that D's MIS needs) and the visible point's shadow ray.
    arrivals[c] : paths that reached the first vertex of class c (ID/IG/IS: the first indirect
      vertex; H: the first vertex after the lobes mixed), i.e. where a per-class survival
      probability applies.
    """

    def __init__(self):
        self.rays = np.zeros(N_CLASSES, np.int64)
        self.arrivals = np.zeros(N_CLASSES, np.int64)
        self.hybrid_from = np.zeros(N_CLASSES, np.int64)  # first-H arrivals by the class they came from

    def count_hits(self, label, emit_class, vertex, active, hit_prim) -> None:
        lab = label[active]
        vtx = vertex[active]
        base = vtx <= 2
        self.rays[0] += int(base.sum())
        self.rays += np.bincount(lab[~base], minlength=N_CLASSES)[:N_CLASSES]
        hit = hit_prim >= 0
        first = hit & (vtx == 2) & (lab != 0)
        self.arrivals += np.bincount(lab[first], minlength=N_CLASSES)[:N_CLASSES]
        prev = emit_class[active]
        first_h = hit & (lab == N_CLASSES - 1) & (prev != N_CLASSES - 1)
        self.arrivals[N_CLASSES - 1] += int(first_h.sum())
        self.hybrid_from += np.bincount(prev[first_h], minlength=N_CLASSES)[:N_CLASSES]

    def add_counts(self, counts: np.ndarray) -> None:
        """Add the megakernel's (4, 5) counter rows (``megakernel.COUNT_*``)."""
        self.rays += counts[COUNT_RAYS]
        self.arrivals += counts[COUNT_ARRIVALS]
        self.hybrid_from += counts[COUNT_HYBRID_FROM]

    def count_shadows(self, nee_class, slots) -> None:
        self.rays += np.bincount(nee_class[slots], minlength=N_CLASSES)[:N_CLASSES]

    def reset(self) -> None:
        self.rays[:] = 0
        self.arrivals[:] = 0
        self.hybrid_from[:] = 0


class Integrator:
    """Path tracer over one scene.

    max_bounces : indirect bounces (Cycles' convention: at most 1 + max_bounces
    scattering vertices; Mitsuba's max_depth = max_bounces + 2).
    classification : "pure" (the paper's) or "first-lobe" (Cycles/LuxCore passes).
    loop : "megakernel" (default where Embree is called natively: each path followed to its end
      in one numba thread, ``megakernel.trace_paths``) or "wavefront" (one stage at a time over
      the whole batch, with compaction; per-stage timing and ray logging use it).  Both run
      the same shading code in the same order per path and give bit-identical films.
    spatial_lights : pick lights for next-event estimation by the scene's light grid
      (``tracer.light_grid``; default) or by the scene-wide pmf alone (False).
    sampler : "sobol" (default): each pixel's samples are an Owen-scrambled Sobol sequence in
      the position in the pixel and in the light and BSDF samples of the first
      ``SOBOL_VERTICES`` path vertices (``tracer.rng.sample_2d``); the rest, and every
      sample with "independent", are independent uniform numbers.  Both are unbiased.
    """

    def __init__(self, scene: Scene, *, max_bounces: int = 4, classification: str = "pure",
                 batch_size: int = DEFAULT_BATCH, rr_start: int = 4, loop: str | None = None,
                 spatial_lights: bool = True, sampler: str = "sobol"):
        if isinstance(max_bounces, bool) or not isinstance(max_bounces, numbers.Integral) \
                or not 0 <= int(max_bounces) <= MAX_BOUNCES:
            raise ValueError(f"max_bounces must be an integer in [0, {MAX_BOUNCES}], got {max_bounces!r}")
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        self.sampler = sampler
        self.sobol_vertices = SOBOL_VERTICES if sampler == "sobol" else 0
        if loop is not None and loop not in LOOPS:
            raise ValueError(f"loop must be one of {LOOPS}, got {loop!r}")
        self.scene = scene
        self.max_vertex = 1 + int(max_bounces)
        self.first_lobe = classification == "first-lobe"
        self.rr_start = int(rr_start)
        self.bvh = scene.bvh
        if loop == "megakernel" and self.bvh.native is None:
            raise ValueError("the megakernel loop needs Embree called natively (tracer.embree_native)")
        self.loop = loop or ("megakernel" if self.bvh.native is not None else "wavefront")
        self.batch = int(batch_size)
        # Set to a list to record a copy of every ray batch, as RayBatch (for `pic speed`'s
        # raw-embree ceiling); only the wavefront loop records.
        self.ray_log: list | None = None
        # Set to a dict to accumulate wall seconds per stage of the loop (keys from STAGES).
        self.stage_seconds: dict[str, float] | None = None
        t = scene.triangle_count
        light_pdf = np.zeros(t)
        if scene.emitter_tri.size:
            # The triangles share next-event estimation with the environment (Scene.env_select).
            light_pdf[scene.emitter_tri] = (1.0 - scene.env_select) * np.diff(
                np.concatenate([[0.0], scene.emitter_cdf]))
        self.tri_light_pdf = light_pdf
        # Next-event estimation picks lights by the grid's per-cell pmf (tracer.light_grid) unless
        # spatial_lights is False or the scene has one lamp; the scene-wide pmf otherwise.
        self.light_grid = scene.light_grid if spatial_lights else light_grid.disabled(t)
        self._alloc(self.batch)
        self._rayhits = rayhit_buffers(_MEGAKERNEL_CHUNKS)
        self._no_index = np.zeros(0, np.int64)

    def _alloc(self, b: int) -> None:
        _path_arrays(self, b)
        f32, f64 = np.float32, np.float64
        self.acc = np.zeros((b, N_CLASSES, 3), f64)
        self.active = np.zeros(b, np.int32)
        self.active2 = np.zeros(b, np.int32)
        self.sh_slot = np.zeros(b, np.int32)
        self.shc_o32 = np.zeros((b, 3), f32)
        self.shc_d32 = np.zeros((b, 3), f32)
        self.shc_t = np.zeros(b, f32)
        self.sh_blocked = np.zeros(b, np.bool_)
        # The shared camera rays and their hits (trace_shared_primary).
        self.primary_o32 = np.zeros((b, 3), f32)
        self.primary_d32 = np.zeros((b, 3), f32)
        self.primary_d64 = np.zeros((b, 3), f64)
        self.primary_t = np.zeros(b, f32)
        self.primary_prim = np.zeros(b, np.int32)
        self.primary_u = np.zeros(b, f32)
        self.primary_v = np.zeros(b, f32)
        # The megakernel's work items keep the path they follow in slots of their own.
        self._slots = SimpleNamespace()
        _path_arrays(self._slots, _MEGAKERNEL_CHUNKS * SLOT_STRIDE)

    def _reset_paths(self, m: int) -> None:
        """State of paths 0..m-1 at their camera vertex (throughput set by the caller)."""
        self.label[:m] = 0
        self.emit_class[:m] = 0
        self.prev_pdf[:m] = 0.0
        self.prev_env_pdf[:m] = 0.0
        self.prev_delta[:m] = True
        self.prev_cell[:m] = 0
        self.vertex[:m] = 1
        self.acc[:m] = 0.0

    def _scene_args(self) -> tuple:
        sc = self.scene
        env_params, env_texels, env_row_cdf, env_col_cdf = sc.env_arrays
        return (sc.tri_vertices, sc.tri_normals, sc.tri_uvs, sc.tri_geo_normal, sc.tri_material,
                sc.tri_area, self.tri_light_pdf, sc.materials, sc.textures.data, sc.textures.offset,
                sc.textures.width, sc.textures.height, sc.emitter_tri, sc.emitter_cdf,
                env_params, env_texels, env_row_cdf, env_col_cdf, sc.epsilon, *self.light_grid.kernel_arrays())

    def _trace_megakernel(self, estimator: Estimator, keep: np.ndarray, m: int, camera: CameraBasis,
                          pixel: np.ndarray, sample: np.ndarray, seed: int, src: np.ndarray | None = None,
                          class_counts: ClassCounts | None = None) -> None:
        """Paths 0..m-1 to their ends in ``megakernel.trace_paths``, which also sets their state
        (all but throughput), keys and camera rays for ``pixel``, ``sample``; with ``src``, path i
        continues the shared camera ray src[i] held in ``primary_*`` (pixel[src[i]], ...).  The
        kernel counts every chunk's rays per class; ``class_counts`` receives their sum."""
        counts = np.zeros((_MEGAKERNEL_CHUNKS, 4, N_CLASSES), np.int64)
        s = self._slots
        given = src is not None
        if not given:
            src = self._no_index
        trace_paths(self.bvh.handle, self._rayhits,
                    camera.eye, camera.forward, camera.right, camera.up, int(camera.width), int(camera.height),
                    pixel, sample, int(seed), int(estimator.stream),
                    src, self.primary_o32, self.primary_d32, self.primary_d64, self.primary_t, self.primary_prim,
                    self.primary_u, self.primary_v,
                    *self._scene_args(),
                    estimator.record_mask, estimator.first_mask, self.max_vertex, self.first_lobe,
                    self.rr_start, self.sobol_vertices, keep, given,
                    self.throughput[:m], self.acc[:m],
                    s.key, s.throughput, s.label, s.emit_class, s.prev_pdf, s.prev_env_pdf, s.prev_delta, s.vertex,
                    s.prev_cell, s.ray_d64, s.ray_o32, s.ray_d32, s.hit_t, s.hit_prim, s.hit_u, s.hit_v,
                    s.next_d64, s.next_o32, s.next_d32, s.next_alive, s.sh_o32, s.sh_d32, s.sh_t, s.sh_has,
                    s.nee_val, s.nee_class, counts)
        total = counts.sum(axis=0)
        self.bvh.rays_traced += int(total[COUNT_TOTALS, 0])
        self.bvh.shadow_rays_traced += int(total[COUNT_TOTALS, 1])
        if class_counts is not None:
            class_counts.add_counts(total)

    def _trace_wavefront(self, estimator: Estimator, keep: np.ndarray, m: int, clock: "_StageClock",
                         first_hit_given: bool = False, class_counts: ClassCounts | None = None) -> None:
        """Paths 0..m-1 (camera rays in ``ray_*``, and their hits in ``hit_*`` if
        ``first_hit_given``) a stage at a time over the whole batch; ``class_counts``, if given,
        counts the rays traced per class."""
        scene_args = self._scene_args()
        active = self.active
        spare = self.active2
        active[:m] = np.arange(m, dtype=np.int32)
        k = m
        log_batch = 0 if not self.ray_log else self.ray_log[-1].batch + 1
        clock.mark("camera")
        while k > 0:
            if self.ray_log is not None:
                self.ray_log.append(RayBatch(False, self.ray_o32[:k].copy(), self.ray_d32[:k].copy(), None,
                                             log_batch, active[:k].astype(np.int64)))
                clock.mark("log")
            traced, first_hit_given = not first_hit_given, False
            if traced:
                self.bvh.intersect(self.ray_o32[:k], self.ray_d32[:k], self.hit_t[:k], self.hit_prim[:k],
                                   self.hit_u[:k], self.hit_v[:k])
            clock.mark("intersect")
            if class_counts is not None and traced:
                class_counts.count_hits(self.label, self.emit_class, self.vertex, active[:k],
                                        self.hit_prim[:k])
            shade(*scene_args, estimator.record_mask, estimator.first_mask, self.max_vertex, self.first_lobe,
                  self.rr_start, self.sobol_vertices, keep,
                  self.key, self.throughput, self.label, self.emit_class, self.prev_pdf,
                  self.prev_env_pdf, self.prev_delta, self.vertex, self.acc, self.prev_cell,
                  active[:k], self.ray_d64[:k], self.hit_t[:k], self.hit_prim[:k],
                  self.hit_u[:k], self.hit_v[:k],
                  self.next_d64[:k], self.next_o32[:k], self.next_d32[:k],
                  self.next_alive[:k], self.sh_o32[:k], self.sh_d32[:k], self.sh_t[:k],
                  self.sh_has[:k], self.nee_val[:k], self.nee_class[:k])
            clock.mark("shade")
            ns = compact_shadows(self.sh_has[:k], self.sh_o32[:k], self.sh_d32[:k], self.sh_t[:k],
                                 self.sh_slot, self.shc_o32, self.shc_d32, self.shc_t)
            clock.mark("compact_shadows")
            if class_counts is not None and ns:
                class_counts.count_shadows(self.nee_class, self.sh_slot[:ns])
            if ns:
                if self.ray_log is not None:
                    self.ray_log.append(RayBatch(True, self.shc_o32[:ns].copy(), self.shc_d32[:ns].copy(),
                                                 self.shc_t[:ns].copy(), log_batch,
                                                 active[self.sh_slot[:ns]].astype(np.int64)))
                    clock.mark("log")
                self.bvh.occluded(self.shc_o32[:ns], self.shc_d32[:ns], self.shc_t[:ns],
                                  self.sh_blocked[:ns])
                clock.mark("occluded")
                resolve_shadows(self.sh_slot[:ns], self.sh_blocked[:ns], active[:k], self.nee_val[:k],
                                self.nee_class[:k], self.acc)
                clock.mark("resolve")
            k = compact_rays(active[:k], self.next_alive[:k], self.next_d64[:k],
                             self.next_o32[:k], self.next_d32[:k], spare, self.ray_d64,
                             self.ray_o32, self.ray_d32)
            active, spare = spare, active
            clock.mark("compact_rays")

    def trace(self, estimator: Estimator, camera: CameraBasis, pixel: np.ndarray, sample: np.ndarray,
              film: Film, *, seed: int = 0, progress=None, weight: np.ndarray | None = None,
              class_keep: np.ndarray | None = None, class_weight: np.ndarray | None = None,
              class_counts: ClassCounts | None = None) -> TraceStats:
        """Trace one path per (pixel[i], sample[i]) with ``estimator``; add them to ``film``.

        pixel, sample : (n,) int64.  ``film`` must have a slot per recorded class.
        weight : optional (n,) float64 initial throughput of each path (default 1), e.g. the
          1 / probability of a sample traced with that probability (``tracer.render``'s probes).
        class_keep : optional (5,) survival probability per class (D, ID, IG, IS, H) at the first
          vertex of that class, weighted by its inverse (default all 1: the plain estimator).
          A class with probability 0 must not be recorded by ``estimator`` (it would be biased),
          and while H is recorded every class must keep a positive probability (their paths
          are also H's).
        class_weight : (5,) sample weight per class for a weighted ``film`` (``tracer.film``;
          default all 1); it must not depend on the samples of this call.
        class_counts : optional :class:`ClassCounts` to which this call's rays, first-vertex
          arrivals and hybrid turns per class are added (the progressive session's cost
          measure).  The megakernel counts them anyway; the wavefront loop only when asked.
        ``progress`` is called with the number of paths finished after each batch.
        """
        seed = check_seed(seed)
        pixel = np.ascontiguousarray(pixel, np.int64)
        sample = np.ascontiguousarray(sample, np.int64)
        if weight is not None:
            weight = np.ascontiguousarray(weight, np.float64)
            if weight.shape != pixel.shape:
                raise ValueError(f"weight has shape {weight.shape}, expected {pixel.shape}")
        keep = np.ones(N_CLASSES) if class_keep is None else np.ascontiguousarray(class_keep, np.float64)
        if keep.shape != (N_CLASSES,) or not np.all((keep >= 0.0) & (keep <= 1.0)):
            raise ValueError(f"class_keep must be {N_CLASSES} probabilities in [0, 1], got {keep}")
        for c in estimator.records:
            if keep[COMPONENTS.index(c)] <= 0.0 and c != "D":
                raise ValueError(f"class {c} is recorded with survival probability 0 (biased)")
        if "H" in estimator.records and not self.first_lobe:
            present = self.scene.lobes_present()
            for c in ("ID", "IG", "IS"):  # their paths are H's too: none may be cut for good
                # A class whose lobe no material has never occurs: its probability is moot.
                if keep[COMPONENTS.index(c)] <= 0.0 and present & LOBE_OF_COMPONENT[c]:
                    raise ValueError(f"class {c} has survival probability 0 while H is recorded (H biased)")
        cw = np.ones(N_CLASSES) if class_weight is None else np.ascontiguousarray(class_weight, np.float64)
        if cw.shape != (N_CLASSES,) or not np.all(np.isfinite(cw) & (cw > 0.0)):
            raise ValueError(f"class_weight must be {N_CLASSES} positive finite weights, got {cw}")
        if class_weight is not None and not film.weighted:
            raise ValueError("class_weight needs a weighted film (Film.empty(..., weighted=True))")
        slots = film_slots(estimator, film)
        replica = None
        if film.replicated:  # its pixels' samples alternate between two scrambles (tracer.film)
            rep = film.replica[pixel]
            key_sample, r = replicate_samples(sample)
            sample = np.where(rep, key_sample, sample)
            replica = np.where(rep, r, np.int8(-1)).astype(np.int8)
        stats = TraceStats()
        for start in range(0, pixel.shape[0], self.batch):
            pix = pixel[start:start + self.batch]
            smp = sample[start:start + self.batch]
            m = pix.shape[0]
            rays0, sh0 = self.bvh.rays_traced, self.bvh.shadow_rays_traced
            clock = _StageClock(self.stage_seconds)
            if weight is None:
                self.throughput[:m] = 1.0
            else:
                self.throughput[:m] = weight[start:start + m, None]
            if self.loop == "megakernel" and self.ray_log is None:
                self._trace_megakernel(estimator, keep, m, camera, pix, smp, seed, class_counts=class_counts)
                clock.mark("paths")
            else:
                generate_camera_rays(camera.eye, camera.forward, camera.right, camera.up, camera.width,
                                     camera.height, pix, smp, int(seed), int(estimator.stream), True,
                                     self.sobol_vertices > 0,
                                     self.key[:m], self.ray_o32[:m], self.ray_d32[:m], self.ray_d64[:m])
                self._reset_paths(m)
                self._trace_wavefront(estimator, keep, m, clock, class_counts=class_counts)
            d = flush_film(film, pix, self.acc[:m], slots, cw)
            if replica is not None:
                flush_replica(pix, replica[start:start + m], self.acc[:m], slots, cw, film.rsum, film.rwsum)
            clock.mark("flush")
            film.discarded += d
            stats.add(TraceStats(m, self.bvh.rays_traced - rays0, self.bvh.shadow_rays_traced - sh0, d))
            if progress is not None:
                progress(m)
        return stats

    def trace_shared_primary(self, estimators: list[Estimator], camera: CameraBasis, pixel: np.ndarray,
                             sample: np.ndarray, films: list[Film], *, seed: int = 0,
                             progress=None, class_counts: ClassCounts | None = None) -> list[TraceStats]:
        """One camera ray and first hit per (pixel[i], sample[i]), shared by every estimator.

        Each estimator then follows its own path from that hit with its own random numbers
        (its stream's keys for every vertex; only the position in the pixel is common) and
        adds it to its film (``films[j]`` for ``estimators[j]``, unweighted).  A dedicated
        estimator (first lobe restricted) is traced only from hits whose material has its
        lobe: from any other hit its path is exactly zero, so that sample counts as a zero
        sample without being traced.  Sharing the pixel position correlates the estimators'
        results at one pixel (``tracer.render``'s ``shared-primary`` mode says how much).

        Returns one TraceStats per estimator; the camera rays are counted once, in the first.
        ``class_counts`` as for :meth:`trace`, summed over the estimators (a shared camera ray
        counted once, in class D).
        """
        seed = check_seed(seed)
        pixel = np.ascontiguousarray(pixel, np.int64)
        sample = np.ascontiguousarray(sample, np.int64)
        if len(films) != len(estimators) or not estimators:
            raise ValueError("trace_shared_primary needs one film per estimator")
        if any(f.weighted or f.replicated for f in films):
            raise ValueError("trace_shared_primary adds to unweighted, unreplicated films only")
        keep = np.ones(N_CLASSES)
        lobes_of = L.material_lobes(self.scene.materials)
        stats = [TraceStats() for _ in estimators]
        for start in range(0, pixel.shape[0], self.batch):
            pix = pixel[start:start + self.batch]
            smp = sample[start:start + self.batch]
            m = pix.shape[0]
            rays0 = self.bvh.rays_traced
            generate_camera_rays(camera.eye, camera.forward, camera.right, camera.up, camera.width,
                                 camera.height, pix, smp, int(seed), PRIMARY_STREAM, True, self.sobol_vertices > 0,
                                 self.key[:m], self.primary_o32[:m], self.primary_d32[:m], self.primary_d64[:m])
            self.bvh.intersect(self.primary_o32[:m], self.primary_d32[:m], self.primary_t[:m],
                               self.primary_prim[:m], self.primary_u[:m], self.primary_v[:m])
            if class_counts is not None:
                class_counts.rays[0] += m  # camera rays belong to every class's base cost
            stats[0].add(TraceStats(0, self.bvh.rays_traced - rays0, 0, 0))
            prim = self.primary_prim[:m]
            lobes_at = np.where(prim >= 0, lobes_of[self.scene.tri_material[np.maximum(prim, 0)]], 0)
            film_pixels = films[0].count.shape[1]
            for est, film, st in zip(estimators, films, stats):
                if est.first_mask == L.ALL_LOBES:
                    sel = np.arange(m)
                else:
                    has = (lobes_at & est.first_mask) != 0
                    sel = np.flatnonzero(has)
                    # The other samples are exact zeros: counted, not traced.
                    film.count += np.bincount(pix[~has], minlength=film_pixels)[None, :]
                k = sel.size
                if k == 0:
                    continue
                rays0, sh0 = self.bvh.rays_traced, self.bvh.shadow_rays_traced
                self.throughput[:k] = 1.0
                if self.loop == "megakernel" and self.ray_log is None:
                    self._trace_megakernel(est, keep, k, camera, pix, smp, seed, src=sel, class_counts=class_counts)
                else:
                    self.key[:k] = path_keys(seed, est.stream, pix[sel], smp[sel])
                    self.ray_o32[:k] = self.primary_o32[sel]
                    self.ray_d32[:k] = self.primary_d32[sel]
                    self.ray_d64[:k] = self.primary_d64[sel]
                    self.hit_t[:k] = self.primary_t[sel]
                    self.hit_prim[:k] = prim[sel]
                    self.hit_u[:k] = self.primary_u[sel]
                    self.hit_v[:k] = self.primary_v[sel]
                    self._reset_paths(k)
                    self._trace_wavefront(est, keep, k, _StageClock(self.stage_seconds), first_hit_given=True,
                                          class_counts=class_counts)
                d = flush_film(film, pix[sel], self.acc[:k], film_slots(est, film))
                film.discarded += d
                st.add(TraceStats(k, self.bvh.rays_traced - rays0, self.bvh.shadow_rays_traced - sh0, d))
            if progress is not None:
                progress(m * len(estimators))
        return stats


def _path_arrays(ns, b: int) -> None:
    """The state, ray, hit and shading-output arrays of ``b`` paths, as attributes of ``ns``."""
    f32, f64 = np.float32, np.float64
    ns.key = np.zeros(b, np.uint64)
    ns.throughput = np.zeros((b, 3), f64)
    ns.label = np.zeros(b, np.int32)
    ns.emit_class = np.zeros(b, np.int32)
    ns.prev_pdf = np.zeros(b, f64)
    ns.prev_env_pdf = np.zeros(b, f64)
    ns.prev_delta = np.zeros(b, np.bool_)
    ns.prev_cell = np.zeros(b, np.int64)
    ns.vertex = np.zeros(b, np.int32)
    ns.ray_d64 = np.zeros((b, 3), f64)
    ns.ray_o32 = np.zeros((b, 3), f32)
    ns.ray_d32 = np.zeros((b, 3), f32)
    ns.hit_t = np.zeros(b, f32)
    ns.hit_prim = np.zeros(b, np.int32)
    ns.hit_u = np.zeros(b, f32)
    ns.hit_v = np.zeros(b, f32)
    ns.next_d64 = np.zeros((b, 3), f64)
    ns.next_o32 = np.zeros((b, 3), f32)
    ns.next_d32 = np.zeros((b, 3), f32)
    ns.next_alive = np.zeros(b, np.bool_)
    ns.sh_o32 = np.zeros((b, 3), f32)
    ns.sh_d32 = np.zeros((b, 3), f32)
    ns.sh_t = np.zeros(b, f32)
    ns.sh_has = np.zeros(b, np.bool_)
    ns.nee_val = np.zeros((b, 3), f64)
    ns.nee_class = np.zeros(b, np.int32)


def film_slots(estimator: Estimator, film: Film) -> np.ndarray:
    """(5,) int32 slot in ``film`` of each class ``estimator`` records, -1 for the others."""
    slots = np.full(N_CLASSES, -1, np.int32)
    for c in estimator.records:
        slots[COMPONENTS.index(c)] = film.slot(c)
    return slots
