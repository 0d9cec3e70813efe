"""One-call rendering by components: ``render(scene, view, spp=64)``.

Three ways to spend the samples (``estimators``):

* ``separate`` (the default of :func:`render`): each component gets its own estimator and
  sample budget (docs/design.md, section 2): D from the direct estimator, ID / IG / IS from the
  dedicated lobe-restricted estimators, H from the full path tracer that routes every
  contribution to its class (its other classes are kept too, for the consistency tests).
  The estimators are independent, which the decomposition tests need.
* ``shared`` (the default of ``pic render``): one camera path per pixel sample serves every
  component: the full tracer, each contribution routed to its class.  Per-component
  sample counts become survival probabilities at the first vertex of each class,
  q_c = spp_c / N with N = the largest spp asked, weighted 1 / q_c (as the progressive
  session does), so each component is unbiased with about spp_c samples on average.  The
  primary ray, the first hit, the direct light and every shared bounce are traced once
  instead of once per estimator; a component gets fewer useful samples per path than
  its dedicated estimator would (the path chose one lobe), which is what
  ``pic speed --compare`` measures.

* ``shared-primary``: ``separate``'s estimators, but one camera ray and first hit per pixel
  sample feeds all of them (``Integrator.trace_shared_primary``), and a dedicated estimator
  traces on only from hits whose material has its lobe (elsewhere its sample is exactly
  zero: no G-buffer selection or probes are needed).  Beyond the first hit every estimator
  draws its own random numbers, so the components are independent given the position in
  the pixel; that shared position correlates them at a pixel (edges, texture detail).
  :meth:`RenderResult.mean_variance` of gold sums the components' variances and leaves that
  covariance out: ``tests/test_shared_primary.py`` measures how much it misses.

gold = D + ID + IG + IS + H, silver = D + ID + IG + IS.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import lobes as L
from .camera import camera_basis
from .estimators import LOBE_OF_COMPONENT, make_estimator, scene_components
from .film import Film
from .gbuffer import GBuffer, render_gbuffer_with
from .integrator import Integrator, TraceStats
from .path_classes import COMPONENTS
from .rng import check_seed, uniform_array
from .scene import Scene, View


@dataclass
class RenderResult:
    """Component films of one view, the G-buffer and per-estimator statistics."""

    width: int
    height: int
    components: tuple[str, ...]  # components the scene has
    films: dict[str, Film]  # estimator name -> film ("D", "ID", "IG", "IS", "full")
    gbuffer_source: GBuffer | Callable[[], GBuffer]  # read it as ``gbuffer``
    estimators: str = "separate"  # or "shared" (every component is the full film's routed class), "shared-primary"
    survival: dict[str, float] = field(default_factory=dict)  # shared: q_c of each recorded class
    stats: dict[str, TraceStats] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    spp: dict[str, int] = field(default_factory=dict)
    warmup_seconds: float = 0.0  # kernel compilation / cache loading, kept out of ``seconds``

    @property
    def gbuffer(self) -> GBuffer:
        """The view's G-buffer.  A ``shared`` render does not need one to trace, so it renders
        it only when first read (a camera-ray pass that a progressive loop of renders would
        otherwise pay at every pass)."""
        if callable(self.gbuffer_source):
            self.gbuffer_source = self.gbuffer_source()
        return self.gbuffer_source

    def _source(self, name: str) -> tuple[Film, str] | None:
        if name == "H" or self.estimators == "shared":
            f = self.films.get("full")
            return (f, name) if f is not None and name in f.names else None
        f = self.films.get(name)
        return (f, name) if f is not None else None

    def image(self, name: str) -> np.ndarray:
        """(H, W, 3) mean linear radiance of D, ID, IG, IS, H, gold or silver (zeros if absent)."""
        if name == "gold":
            return sum(self.image(c) for c in COMPONENTS)
        if name == "silver":
            return sum(self.image(c) for c in COMPONENTS if c != "H")
        if name not in COMPONENTS:
            raise KeyError(name)
        src = self._source(name)
        if src is None:
            return np.zeros((self.height, self.width, 3))
        film, cls = src
        return film.mean(cls)

    def mean_variance(self, name: str) -> np.ndarray:
        """(H, W, 3) variance of the mean of a component (or gold/silver: the sum of the parts'
        variances, exact for independent estimators; with ``shared`` the classes of one path
        are correlated, and with ``shared-primary`` the estimators share the position in the
        pixel, so the sum is only an estimate)."""
        if name in ("gold", "silver"):
            parts = COMPONENTS if name == "gold" else COMPONENTS[:-1]
            return sum(self.mean_variance(c) for c in parts)
        src = self._source(name)
        if src is None:
            return np.zeros((self.height, self.width, 3))
        film, cls = src
        return film.mean_variance(cls)

    def routed(self, name: str) -> np.ndarray:
        """(H, W, 3) the full tracer's routed class ``name`` (or its total with "gold")."""
        film = self.films["full"]
        if name == "gold":
            return sum(film.mean(c) for c in film.names)
        return film.mean(name) if name in film.names else np.zeros((self.height, self.width, 3))

    def routed_mean_variance(self, name: str) -> np.ndarray:
        """Variance of :meth:`routed`; for "gold" from per-sample totals is not kept, so the
        classes' variances are summed (they are correlated: use only as an estimate)."""
        film = self.films["full"]
        if name == "gold":
            return sum(film.mean_variance(c) for c in film.names)
        return film.mean_variance(name) if name in film.names else np.zeros((self.height, self.width, 3))

    @property
    def discarded(self) -> int:
        return sum(f.discarded for f in self.films.values())


def _as_view(scene: Scene, view: str | View | None, resolution) -> View:
    v = view if isinstance(view, View) else scene.view(view)
    if resolution is not None:
        v = v.with_resolution(*resolution)
    return v


def render_gbuffer(scene: Scene, view: str | View | None = None, *, resolution=None) -> GBuffer:
    """The G-buffer of a view (one ray per pixel centre)."""
    return render_gbuffer_with(scene, camera_basis(_as_view(scene, view, resolution)))


def dedicated_pixels(gbuffer: GBuffer, material_lobes: np.ndarray, lobe: int) -> np.ndarray:
    """Pixels that get every sample of the dedicated estimator for ``lobe``.

    A pixel qualifies when the visible material at its centre, or at a
    neighbour's centre, has the lobe (the 3x3 dilation catches silhouettes that
    jittered samples may straddle).  The other pixels are not skipped outright,
    which would drop geometry thinner than a pixel that no centre ray hits: they
    are probed (:func:`probe_batches`), so the estimate stays unbiased everywhere.
    """
    return np.flatnonzero(_qualified(gbuffer, material_lobes, lobe))


def _qualified(gbuffer: GBuffer, material_lobes: np.ndarray, lobe: int) -> np.ndarray:
    has = (gbuffer.lobe_mask(material_lobes) & lobe) != 0
    from scipy.ndimage import maximum_filter  # here: slow to import, and only this mask needs it

    return maximum_filter(has, size=3, mode="nearest").ravel()


def probed_pixels(gbuffer: GBuffer, material_lobes: np.ndarray, lobe: int) -> np.ndarray:
    """The pixels :func:`dedicated_pixels` leaves out: traced only by probes."""
    return np.flatnonzero(~_qualified(gbuffer, material_lobes, lobe))


# Probability that one nominal sample of a pixel outside the dedicated set is traced.
# Each traced probe carries weight 1 / PROBE_RATE and the untraced samples count as
# zeros, so the pixel's mean is unbiased whatever its centre ray saw; a probe whose
# camera ray meets no material with the lobe ends at the first vertex (a camera ray and
# one hit: 1/8 of the cost of a camera ray per skipped pixel sample).
PROBE_RATE = 0.125
PROBE_DIM = 1 << 20  # RNG dimension of the probe decision, far from any path dimension


def probe_batches(pixels: np.ndarray, first_sample: int, n_spp: int, batch: int, *, seed: int,
                  stream: int, rate: float = PROBE_RATE):
    """(pixel, sample, weight, untraced, untraced_even) for samples first_sample .. +n_spp of
    skipped ``pixels``.

    Each nominal (pixel, sample) is traced with probability ``rate`` (a hash of its
    coordinates, so reproducible) and weight 1 / rate; ``untraced`` is the (pixels.size,)
    number of nominal samples per pixel of this batch that were not traced (each counts
    as a zero sample in the film), ``untraced_even`` those of them with an even sample
    number (a replicated film's replicate 0, ``tracer.film``).
    """
    if pixels.size == 0 or n_spp <= 0:
        return
    per_call = max(1, int(batch / max(pixels.size * rate, 1.0)))
    for s0 in range(first_sample, first_sample + n_spp, per_call):
        s1 = min(first_sample + n_spp, s0 + per_call)
        pix = np.tile(pixels, s1 - s0)
        smp = np.repeat(np.arange(s0, s1, dtype=np.int64), pixels.size)
        take = uniform_array(seed, stream, pix, smp, PROBE_DIM) < rate
        slot = np.tile(np.arange(pixels.size), s1 - s0)
        untraced = (s1 - s0) - np.bincount(slot[take], minlength=pixels.size)
        untraced_even = np.bincount(slot[~take & (smp % 2 == 0)], minlength=pixels.size)
        yield pix[take], smp[take], np.full(int(take.sum()), 1.0 / rate), untraced, untraced_even


def add_untraced(film: Film, pixels: np.ndarray, untraced: np.ndarray, untraced_even: np.ndarray) -> None:
    """Count nominal samples that were not traced as zero samples of every class of ``film``
    (and, at its replicated pixels, the even-numbered ones as replicate 0's)."""
    film.count[:, pixels] += untraced[None, :]
    if film.replicated:
        film.rwsum[:, pixels] += (untraced_even * film.replica[pixels])[None, :]


def sample_batches(pixels: np.ndarray, first_sample: int, n_spp: int, batch: int):
    """(pixel, sample) arrays covering samples first_sample .. first_sample + n_spp - 1 of ``pixels``.

    Several sample indices go into one trace call when few pixels qualify (a
    dedicated estimator on a small lobe), so batches stay full and the per-bounce
    fixed costs are shared.
    """
    per_call = max(1, batch // max(pixels.size, 1))
    for s0 in range(first_sample, first_sample + n_spp, per_call):
        s1 = min(first_sample + n_spp, s0 + per_call)
        yield np.tile(pixels, s1 - s0), np.repeat(np.arange(s0, s1, dtype=np.int64), pixels.size)


DEFAULT_SPP = 16  # samples per pixel of any component the ``spp`` argument leaves out


def spp_per_component(spp: int | dict) -> dict[str, int]:
    """``spp`` as {component: samples}: one number for all, or a dict where every component it
    leaves out gets :data:`DEFAULT_SPP` (H included)."""
    if isinstance(spp, dict):
        unknown = [c for c in spp if c not in COMPONENTS]
        if unknown:
            raise ValueError(f"spp: unknown component(s) {unknown}; choose from {COMPONENTS}")
        out = {c: int(spp.get(c, DEFAULT_SPP)) for c in COMPONENTS}
    else:
        out = {c: int(spp) for c in COMPONENTS}
    bad = {c: n for c, n in out.items() if n < 0}
    if bad:
        raise ValueError(f"spp must be >= 0, got {bad}")
    return out


# Bytes per pixel held while rendering: film accumulators (sum + sumsq float64 RGB and an
# int64 count = 56 B per class slot), the G-buffer (~140 B), the (pixel, sample) index
# arrays of a pass (16 B) and the output images written at the end (~10 float64 RGB, 240 B).
_FILM_BYTES_PER_SLOT = 56
_OTHER_BYTES_PER_PIXEL = 140 + 16 + 240
_FIXED_BYTES = 200 << 20  # wavefront buffers of one batch, the BVH, the interpreter


def estimate_memory(width: int, height: int, components: tuple[str, ...]) -> int:
    """Approximate peak bytes of ``render`` at width x height with these components."""
    slots = sum(1 for c in components if c != "H")  # dedicated films (D, ID, IG, IS)
    if "H" in components:
        slots += len(components)  # the full tracer records every class
    per_pixel = slots * _FILM_BYTES_PER_SLOT + _OTHER_BYTES_PER_PIXEL
    return int(width) * int(height) * per_pixel + _FIXED_BYTES


def available_memory() -> int | None:
    """Bytes the OS reports as available (MemAvailable), or None where unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def kernels_cached(*, flush: bool = True) -> bool | None:
    """Whether numba's on-disk cache holds the path-tracing kernels for the current source: the
    loop's (the megakernel, or the wavefront's stages where the native BVH is missing) and,
    with ``flush``, the film flush that ``pic render`` also runs (False: this process's first
    render compiles them); None if unknown."""
    try:
        from . import film_kernels, megakernel, wavefront
        from .bvh import native_available

        loop = ((megakernel.trace_paths,) if native_available() else
                (wavefront.shade, wavefront.compact_rays))  # the kernels the default loop runs
        kernels = (*loop, film_kernels.flush_paths) if flush else loop
        return all(bool(k._cache._cache_file._load_index()) for k in kernels)
    except Exception:  # noqa: BLE001 - numba internals differ between versions
        return None


def warm_up(integrator: Integrator, estimator, camera) -> float:
    """Trace one throwaway path so compilation (or cache loading) stays out of timed work.
    Returns the seconds it took."""
    t0 = time.perf_counter()
    scratch = Film.empty(estimator.records, 1, 1)  # the path of pixel 0 lands in slot 0
    integrator.trace(estimator, camera, np.zeros(1, np.int64), np.zeros(1, np.int64), scratch)
    return time.perf_counter() - t0


ESTIMATOR_MODES = ("separate", "shared", "shared-primary")


def shared_plan(wanted: tuple[str, ...], have: tuple[str, ...], spp_of: dict[str, int],
                first_lobe: bool) -> tuple[int, np.ndarray, tuple[str, ...]]:
    """Camera paths per pixel N, survival per class (D, ID, IG, IS, H) and the recorded
    classes of a ``shared`` render.

    A recorded class c survives its first vertex with q_c = spp_c / N.  A class that is not
    recorded (not wanted, or spp 0) is cut at its first vertex (q = 0), except while H is
    recorded under ``pure`` classification: its paths are H's too, so it keeps q_H.  A class
    the scene cannot have (``have`` lacks it: no material has its lobe) never occurs; it gets
    q_H too, so that no class H passes through is cut for good.
    """
    records = tuple(c for c in wanted if spp_of[c] > 0)
    n = max((spp_of[c] for c in records), default=0)
    keep = np.zeros(len(COMPONENTS))
    if n == 0:
        return 0, keep, records
    for i, c in enumerate(COMPONENTS):
        if c in records:
            keep[i] = spp_of[c] / n
    if "H" in records and not first_lobe:
        q_h = keep[COMPONENTS.index("H")]
        for c in ("ID", "IG", "IS"):
            i = COMPONENTS.index(c)
            if keep[i] == 0.0:
                keep[i] = q_h
    return n, keep, records


def _render_shared(scene, v, cam, gb, have, wanted, spp_of, integrator, *, seed: int,
                   progress: bool, first_sample: int, replicated: bool) -> RenderResult:
    """The ``shared`` mode of :func:`render`: the full tracer with per-class survival; ``gb``
    the G-buffer or a function that renders it (``RenderResult.gbuffer``)."""
    result = RenderResult(v.width, v.height, have, {}, gb, estimators="shared")
    n, keep, records = shared_plan(wanted, have, spp_of, integrator.first_lobe)
    if not records:
        return result
    est = make_estimator("full", records)  # records only what was asked for
    result.warmup_seconds += warm_up(integrator, est, cam)
    pixels = np.arange(v.width * v.height)
    film = Film.empty(est.records, v.width, v.height, replicated=pixels if replicated else None)
    result.films["full"] = film
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(pixels.size * n), unit="path", unit_scale=True, desc=f"{scene.name}:{v.name}",
                   mininterval=0.5)
    t0 = time.perf_counter()
    stats = TraceStats()
    for pix, sample in sample_batches(pixels, first_sample, n, integrator.batch):
        stats.add(integrator.trace(est, cam, pix, sample, film, seed=seed, class_keep=keep,
                                   progress=bar.update if bar else None))
    if bar:
        bar.close()
    result.seconds["full"] = time.perf_counter() - t0
    result.stats["full"] = stats
    result.spp["full"] = n
    result.survival = {c: float(keep[COMPONENTS.index(c)]) for c in records}
    return result


def _render_shared_primary(scene, v, cam, gb, have, wanted, spp_of, integrator, *, seed: int,
                           progress: bool, routed: bool, first_sample: int) -> RenderResult:
    """The ``shared-primary`` mode of :func:`render`: ``separate``'s estimators, one camera ray
    and first hit per pixel sample for all of them (``Integrator.trace_shared_primary``).

    Sample s of a pixel is traced by every estimator whose spp exceeds s, so the estimators
    share their first min(spp) samples' positions in the pixel.
    """
    result = RenderResult(v.width, v.height, have, {}, gb, estimators="shared-primary")
    names = [c for c in wanted if c != "H"]
    if "H" in wanted or routed:
        names.append("full")
    spp = {n: spp_of["H" if n == "full" else n] for n in names}
    names = [n for n in names if spp[n] > 0]
    ests = {n: make_estimator(n, have) for n in names}
    for est in ests.values():
        result.warmup_seconds += warm_up(integrator, est, cam)
    for n in names:
        result.films[n] = Film.empty(ests[n].records, v.width, v.height)
        result.stats[n] = TraceStats()
        result.spp[n] = spp[n]
    pixels = np.arange(v.width * v.height)
    bar = None
    if progress and names:
        from tqdm import tqdm

        bar = tqdm(total=int(pixels.size * sum(spp.values())), unit="path", unit_scale=True,
                   desc=f"{scene.name}:{v.name}", mininterval=0.5)
    t0 = time.perf_counter()
    s0 = 0
    for s1 in sorted({spp[n] for n in names}):
        group = [n for n in names if spp[n] >= s1]
        for pix, sample in sample_batches(pixels, first_sample + s0, s1 - s0, integrator.batch):
            stats = integrator.trace_shared_primary([ests[n] for n in group], cam, pix, sample,
                                                    [result.films[n] for n in group], seed=seed,
                                                    progress=bar.update if bar else None)
            for n, st in zip(group, stats):
                result.stats[n].add(st)
        s0 = s1
    if bar:
        bar.close()
    # One clock for all: the estimators' paths are interleaved batch by batch.
    result.seconds["shared-primary"] = time.perf_counter() - t0
    return result


def render(scene: Scene, view: str | View | None = None, *, spp: int | dict = DEFAULT_SPP,
           components=None, seed: int = 0, classification: str = "pure", max_bounces: int = 4,
           resolution=None, progress: bool = False, integrator: Integrator | None = None,
           routed: bool = False, estimators: str = "separate", sampler: str = "sobol",
           first_sample: int = 0, replicated: bool = False) -> RenderResult:
    """Render a view by components.

    spp : samples per pixel, one number for every estimator or a dict per component;
      components a dict leaves out get DEFAULT_SPP (16).  H's samples are the full tracer's.
    components : subset of ("D", "ID", "IG", "IS", "H"); default: all the scene has.
      Components the scene lacks get no film, no rays and no samples.
    classification : "pure" (paper; H = mixed eye-side lobes) or "first-lobe" (H empty)
    routed : also run the full tracer when H is not wanted (its routed classes, for comparison);
      it runs anyway whenever H is rendered (``separate`` only).
    estimators : "separate" (one estimator per component), "shared" (one camera path per
      sample for every component; the module docstring says how spp becomes survival) or
      "shared-primary" (separate estimators sharing each sample's camera ray and first hit).
    sampler : "sobol" or "independent" (``Integrator``'s; ignored when ``integrator`` is given).
    first_sample : number of each pixel's first sample: a render with the same seed and
      first_sample = an earlier one's spp continues it (their spp-weighted mean is one render
      of the summed spp, the sampler's stratification included).
    replicated : every pixel's samples alternate between two independent replicates, so that
      ``mean_variance`` is unbiased with the stratified sampler too (``tracer.film``; one
      degree of freedom per pixel, for sums over many pixels; each replicate is stratified
      over half the samples, which costs some relative MSE: docs/design.md, section 2, "The
      variance of a stratified pixel").  Without it the variance is the sample variance, an
      overestimate with ``sobol``.  Not with ``shared-primary``.
    Compilation of the kernels (first use in a process) is done before any timing starts and
    reported as ``RenderResult.warmup_seconds``.
    """
    seed = check_seed(seed)
    v = _as_view(scene, view, resolution)
    cam = camera_basis(v)
    have = scene_components(scene.lobes_present(), classification)
    unknown = [c for c in (components or ()) if c not in COMPONENTS]
    if unknown:
        raise ValueError(f"unknown component(s) {unknown}; choose from {COMPONENTS}")
    wanted = tuple(c for c in (components or COMPONENTS) if c in have)
    spp_of = spp_per_component(spp)
    if estimators not in ESTIMATOR_MODES:
        raise ValueError(f"estimators must be one of {ESTIMATOR_MODES}, got {estimators!r}")
    if integrator is None:
        integrator = Integrator(scene, max_bounces=max_bounces, classification=classification, sampler=sampler)
    if estimators == "shared":
        return _render_shared(scene, v, cam, lambda: render_gbuffer_with(scene, cam), have, wanted, spp_of,
                              integrator, seed=seed, progress=progress, first_sample=first_sample,
                              replicated=replicated)
    gb = render_gbuffer_with(scene, cam)
    mat_lobes = L.material_lobes(scene.materials)
    n_pix = v.width * v.height
    all_pixels = np.arange(n_pix)
    no_pixels = all_pixels[:0]

    if estimators == "shared-primary":
        if replicated:
            raise ValueError("replicated films are not supported with estimators='shared-primary'")
        return _render_shared_primary(scene, v, cam, gb, have, wanted, spp_of, integrator, seed=seed,
                                      progress=progress, routed=routed, first_sample=first_sample)

    jobs = []  # (estimator name, fully sampled pixels, probed pixels, spp)
    for c in wanted:
        if c == "H":
            continue
        if c == "D":
            jobs.append((c, all_pixels, no_pixels, spp_of[c]))
        else:
            lobe = LOBE_OF_COMPONENT[c]
            jobs.append((c, dedicated_pixels(gb, mat_lobes, lobe), probed_pixels(gb, mat_lobes, lobe),
                         spp_of[c]))
    if "H" in wanted or routed:
        jobs.append(("full", all_pixels, no_pixels, spp_of["H"]))

    result = RenderResult(v.width, v.height, have, {}, gb)
    estimators = {name: make_estimator(name, have) for name, *_ in jobs}
    for name, est in estimators.items():
        result.warmup_seconds += warm_up(integrator, est, cam)
    total = sum(int(p.size * s + q.size * s * PROBE_RATE) for _, p, q, s in jobs)
    bar = None
    if progress and total:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="path", unit_scale=True, desc=f"{scene.name}:{v.name}", mininterval=0.5)
    for name, pixels, probed, n_spp in jobs:
        est = estimators[name]
        film = Film.empty(est.records, v.width, v.height, replicated=all_pixels if replicated else None)
        result.films[name] = film
        t0 = time.perf_counter()
        stats = TraceStats()
        for pix, sample in sample_batches(pixels, first_sample, n_spp, integrator.batch):
            stats.add(integrator.trace(est, cam, pix, sample, film, seed=seed,
                                       progress=bar.update if bar else None))
        for pix, sample, weight, untraced, even in probe_batches(probed, first_sample, n_spp, integrator.batch,
                                                                 seed=seed, stream=est.stream):
            stats.add(integrator.trace(est, cam, pix, sample, film, seed=seed, weight=weight,
                                       progress=bar.update if bar else None))
            add_untraced(film, probed, untraced, even)
        result.seconds[name] = time.perf_counter() - t0
        result.stats[name] = stats
        result.spp[name] = n_spp
    if bar:
        bar.close()
    return result
