"""`pic speed`: paths/s and rays/s per estimator against the raw embree ceiling.

Each estimator runs ``spp`` passes over its pixels, batched as ``render``
batches them (several sample indices per trace call when few pixels qualify);
medians of several repeats are reported, for both loops of the integrator (the
megakernel that ``pic`` uses and the wavefront loop, whose per-stage clock gives
the share-of-time table).  The ceiling replays exactly the rays of one such trace
call (every closest-hit and shadow ray, recorded once) through the same Embree
calls, over the same numba threads, with no shading, in the order the megakernel
casts them (path after path), so the ratio is the fraction of pure intersection
speed the whole tracer keeps.  The "batched" column is the same rays joined into
one closest-hit and one shadow call: slower than the megakernel's order, so not the
ceiling (a ratio against it would flatter the tracer; docs/speed.md, section 2).

``pic speed --compare mitsuba`` compares at equal time against Mitsuba 3's path tracer,
``llvm_ad_rgb`` (or ``scalar_rgb`` with ``--mitsuba-variant``).  For one scene at one
resolution: a converged reference (``bench.render_reference``: pic's
full tracer, two independent halves, cached under the bench's key), then for each renderer
and repeat a progressive render whose samples per pixel double at every checkpoint (1, 2, 4,
...) until its timed wall clock reaches the budget T.  Only the render calls are timed, all
after an untimed warm-up render that compiles (or loads) the kernels on both sides.  Every
checkpoint is scored against the reference (relative MSE with the reference's own noise
subtracted, HDR-FLIP), and the values at exactly T are interpolated in log-log between the
two checkpoints around T.
"""
from __future__ import annotations

import contextlib
import math
import statistics
import time
from dataclasses import dataclass

import numpy as np

from tracer.integrator import LOOPS, MEGAKERNEL_STAGES, STAGES


@dataclass
class SpeedRow:
    scene: str
    resolution: tuple[int, int]
    estimator: str
    loop: str  # "megakernel" or "wavefront" (tracer.integrator.LOOPS)
    spp: int
    paths_per_s: float
    rays_per_s: float  # closest-hit + shadow rays per second, whole tracer
    raw_rays_per_s: float  # the same rays through embree alone, in the megakernel's order
    ratio: float
    rays_per_path: float
    stage_share: dict  # fraction of the timed wall time per stage of the loop (+ "other")
    raw_batched_rays_per_s: float  # the same rays through embree alone, batched by kind

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _timed(call, runs: int) -> float:
    """Median seconds of ``runs`` calls after one untimed one: numba's threads go to sleep after
    a few milliseconds without work, and waking them takes milliseconds on virtual CPUs, which
    a first call would charge to Embree (docs/speed.md, section 2)."""
    call()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def replay_rates(bvh, log, runs: int = 3) -> tuple[float, float]:
    """Rays per second of Embree alone on the recorded rays (``Integrator.ray_log``), two ways:

    * in order: every ray in one call, path after path in the order the megakernel casts
      them (``integrator.path_order``, ``embree_native.replay_in_order``): the ceiling;
    * batched: every closest-hit batch joined into one call and every shadow batch into
      another, as the wavefront loop would trace them with no small batches at its end.

    The ceiling is the batched rate where Embree is not called natively; where it is, the
    megakernel's order is the faster of the two (docs/speed.md, section 2)."""
    from tracer import embree_native
    from tracer.integrator import path_order

    hits = [b for b in log if not b.shadow]
    shadows = [b for b in log if b.shadow]
    calls = []
    if hits:
        o, d = np.concatenate([b.origins for b in hits]), np.concatenate([b.dirs for b in hits])
        m = o.shape[0]
        out = (np.empty(m, np.float32), np.empty(m, np.int32), np.empty(m, np.float32), np.empty(m, np.float32))
        calls.append(lambda: bvh.intersect(o, d, *out))
    if shadows:
        so, sd = np.concatenate([b.origins for b in shadows]), np.concatenate([b.dirs for b in shadows])
        st = np.concatenate([b.tmax for b in shadows])
        blocked = np.empty(so.shape[0], np.bool_)
        calls.append(lambda: bvh.occluded(so, sd, st, blocked))
    n = sum(b.origins.shape[0] for b in log)
    if n == 0:
        return 0.0, 0.0

    def batched():
        for call in calls:
            call()

    rate_batched = n / _timed(batched, runs)
    if bvh.native is None:
        return rate_batched, rate_batched
    po, pd, pt, ps = path_order(log)
    tfar = np.empty(n, np.float32)
    rate = n / _timed(lambda: embree_native.replay_in_order(bvh.handle, po, pd, pt, ps, tfar), runs)
    return rate, rate_batched


def measure(scene, view, resolution, *, spp=4, repeats=3, estimators=None, sampler: str = "sobol") -> list[SpeedRow]:
    from tracer.camera import camera_basis
    from tracer.estimators import ESTIMATORS, LOBE_OF_COMPONENT, make_estimator, scene_components
    from tracer.film import Film
    from tracer.integrator import Integrator
    from tracer.render import dedicated_pixels, render_gbuffer, sample_batches
    from tracer import lobes as L

    v = view.with_resolution(*resolution)
    cam = camera_basis(v)
    comps = scene_components(scene.lobes_present())
    integrators = {loop: Integrator(scene, loop=loop, sampler=sampler) for loop in LOOPS
                   if loop == "wavefront" or scene.bvh.native is not None}
    gb = render_gbuffer(scene, v)
    mat_lobes = L.material_lobes(scene.materials)
    names = [n for n in ESTIMATORS if n in comps or n == "full"]
    if estimators:
        names = [n for n in names if n in estimators]
    rows = []
    for name in names:
        est = make_estimator(name, comps)
        n_pix = v.width * v.height
        if name in ("D", "full"):
            pixels = np.arange(n_pix)
        else:
            pixels = dedicated_pixels(gb, mat_lobes, LOBE_OF_COMPONENT[name])
        film = Film.empty(est.records, v.width, v.height)
        # Warm-up (compilation, caches) of both loops and one recorded trace call, batched
        # like the timed ones, for the ceiling.
        first = next(sample_batches(pixels, 0, spp, integrators["wavefront"].batch))
        for loop, integ in integrators.items():
            integ.ray_log = [] if loop == "wavefront" else None
            integ.trace(est, cam, *first, film)
        log, integrators["wavefront"].ray_log = integrators["wavefront"].ray_log, None
        rates = {loop: ([], [], []) for loop in integrators}  # paths/s, rays/s, rays/path
        raw_rates, batched_rates, timed = [], [], dict.fromkeys(integrators, 0.0)
        for integ in integrators.values():
            integ.stage_seconds = {}
        for rep in range(repeats):
            for loop, integ in integrators.items():  # interleaved: noise of the machine hits both
                t0 = time.perf_counter()
                st = None
                for pix, sample in sample_batches(pixels, 1 + rep * spp, spp, integ.batch):
                    r = integ.trace(est, cam, pix, sample, film)
                    if st is None:
                        st = r
                    else:
                        st.add(r)
                dt = time.perf_counter() - t0
                timed[loop] += dt
                rates[loop][0].append(st.paths / dt)
                rates[loop][1].append((st.rays + st.shadow_rays) / dt)
                rates[loop][2].append((st.rays + st.shadow_rays) / max(st.paths, 1))
            raw, batched = replay_rates(integrators["wavefront"].bvh, log)  # embree alone
            raw_rates.append(raw)
            batched_rates.append(batched)
        raw = statistics.median(raw_rates)
        raw_batched = statistics.median(batched_rates)
        for loop, integ in integrators.items():
            stages, integ.stage_seconds = integ.stage_seconds, None
            keys = STAGES if loop == "wavefront" else MEGAKERNEL_STAGES
            share = {k: stages.get(k, 0.0) / timed[loop] for k in keys}
            share["other"] = max(0.0, 1.0 - sum(share.values()))
            pr, rr, rpp = (statistics.median(x) for x in rates[loop])
            rows.append(SpeedRow(scene.name, tuple(resolution), name, loop, spp, pr, rr, raw, rr / raw, rpp, share,
                                 raw_batched))
    return rows


def format_rows(rows: list[SpeedRow]) -> str:
    head = (f"{'scene':<16}{'res':>9}  {'estimator':<9} {'loop':<11}{'Mpaths/s':>9}{'Mrays/s':>9}"
            f"{'raw Mrays/s':>12}{'ratio':>7}{'rays/path':>10}{'batched Mrays/s':>16}")
    lines = [head, "-" * len(head)]
    for r in rows:
        res = f"{r.resolution[0]}x{r.resolution[1]}"
        lines.append(f"{r.scene:<16}{res:>9}  {r.estimator:<9} {r.loop:<11}{r.paths_per_s / 1e6:>9.3f}"
                     f"{r.rays_per_s / 1e6:>9.2f}{r.raw_rays_per_s / 1e6:>12.2f}{r.ratio:>7.2f}"
                     f"{r.rays_per_path:>10.2f}{r.raw_batched_rays_per_s / 1e6:>16.2f}")
    short = {"compact_shadows": "cmp_sh", "compact_rays": "cmp_rays"}
    # The megakernel's "paths" is the whole path loop (Embree and shading in one kernel);
    # what it leaves is the film flush and the Python between kernels.
    for loop, stages in (("wavefront", STAGES), ("megakernel", MEGAKERNEL_STAGES)):
        if not any(r.loop == loop for r in rows):  # no megakernel without the native Embree library
            continue
        names = list(stages) + ["other"]
        head = f"{'share of ' + loop + ' wall time':<34}" + "".join(f"{short.get(n, n):>10}" for n in names)
        lines += ["", head, "-" * len(head)]
        for r in rows:
            if r.loop != loop:
                continue
            res = f"{r.resolution[0]}x{r.resolution[1]}"
            lines.append(f"{r.scene:<16}{res:>9}  {r.estimator:<7}"
                         + "".join(f"{100 * r.stage_share.get(n, 0.0):>9.1f}%" for n in names))
    return "\n".join(lines)


# ------------------------------------------------------------------ pic speed --compare mitsuba
COMPARE_SCENES = ("cornell", "cornell-glossy")
PIC_RENDERERS = ("gold", "gold-separate", "gold-primary", "full")
_GOLD_SAMPLING = {"gold": "shared", "gold-separate": "separate", "gold-primary": "shared-primary"}
MAX_PASS_LANES = 1 << 22  # Mitsuba wavefront (pixels x spp) per render call
SLOPE_FROM = 1.0 / 16.0  # the power-law fit uses checkpoints from spp(T)/16 on


def relmse_corrected(x, a, b, eps: float | None = None) -> tuple[float, float, float]:
    """Relative MSE of ``x`` against r = (a + b) / 2 with r's own noise subtracted.

    Per pixel and channel t = ((x - r)^2 - (a - b)^2 / 4) / (r^2 + eps).  For independent
    unbiased x, a, b: E (x - r)^2 = E (x - mu)^2 + Var r and E (a - b)^2 / 4 = Var r, so the
    mean of t estimates mean((x - mu)^2 / (r^2 + eps)), the relative MSE against the truth.
    Returns (mean t clamped at 0, its standard error std(t) / sqrt(n), the uncorrected mean
    of (x - r)^2 / (r^2 + eps)).  The same form as ``bench.Scorer``'s relmse (eps 0.01).
    """
    from .bench import RELMSE_EPS

    eps = RELMSE_EPS if eps is None else eps
    x, a, b = (np.asarray(v, np.float64) for v in (x, a, b))
    r = 0.5 * (a + b)
    den = r * r + eps
    err2 = (x - r) ** 2
    t = (err2 - 0.25 * (a - b) ** 2) / den
    return max(float(t.mean()), 0.0), float(t.std(ddof=1) / math.sqrt(t.size)), float((err2 / den).mean())


def loglog_at(xs, ys, x: float) -> float:
    """y at x from the points (xs ascending, all > 0): log-log interpolation between the two
    around x, extrapolation along the first or last two outside them."""
    xs = [float(v) for v in xs]
    ys = [max(float(v), 1e-300) for v in ys]
    if len(xs) == 1:
        return ys[0]
    i = next((k for k in range(1, len(xs)) if xs[k] >= x), len(xs) - 1)
    x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
    if x1 <= x0:
        return y1
    f = (math.log(x) - math.log(x0)) / (math.log(x1) - math.log(x0))
    return math.exp(math.log(y0) + f * (math.log(y1) - math.log(y0)))


def power_fit(ts, ys) -> tuple[float, float]:
    """Least-squares (log c, s) of y = c t^s; (nan, nan) with fewer than two points."""
    if len(ts) < 2:
        return math.nan, math.nan
    lt = np.log(np.asarray(ts, float))
    ly = np.log(np.maximum(np.asarray(ys, float), 1e-300))
    s, c = np.polyfit(lt, ly, 1)
    return float(c), float(s)


def _sampler_tag(sampler: str, default: str = "sobol") -> str:
    return "" if sampler == default else f" [{sampler}]"


class PicGold:
    """pic's gold as ``pic render`` makes it: D + ID + IG + IS + H (``tracer.render.render``,
    G-buffer included, every call), with ``pic render``'s default shared sampling (one camera
    path per sample for every component) or, as ``gold-separate``, each component from its own
    estimator at the same spp, or, as ``gold-primary``, those estimators sharing each sample's
    camera ray and first hit.  Each pass continues the pixels' sample sequences (``render``'s
    first_sample), so the passes add up to one ``pic render`` of their total spp."""

    def __init__(self, scene, view, max_bounces: int, sampling: str = "shared", sampler: str = "sobol"):
        from tracer.integrator import Integrator

        self.scene, self.view = scene, view
        self.sampling = sampling
        self.label = ("pic gold" if sampling == "shared" else f"pic gold ({sampling})") + _sampler_tag(sampler)
        self.integ = Integrator(scene, max_bounces=max_bounces, sampler=sampler)

    def warm(self) -> float:
        from tracer.render import render

        t0 = time.perf_counter()
        render(self.scene, self.view, spp=1, seed=999_983, integrator=self.integ, estimators=self.sampling)
        return time.perf_counter() - t0

    def start(self, seed: int) -> None:
        self.seed, self.n, self.sum = seed, 0, None

    def add(self, n: int) -> None:
        from tracer.render import render

        g = render(self.scene, self.view, spp=n, seed=self.seed * 1009, first_sample=self.n,
                   integrator=self.integ, estimators=self.sampling).image("gold")
        self.sum = n * g if self.sum is None else self.sum + n * g
        self.n += n

    def image(self) -> np.ndarray:
        return self.sum / self.n


class PicFull:
    """pic's full tracer: one path per pixel sample, every class routed to its film (what the
    progressive session and the bench's best policy run); samples continue across passes."""

    def __init__(self, scene, view, max_bounces: int, sampler: str = "sobol"):
        from tracer.camera import camera_basis
        from tracer.estimators import make_estimator, scene_components
        from tracer.integrator import Integrator

        self.view = view
        self.label = "pic full" + _sampler_tag(sampler)
        self.integ = Integrator(scene, max_bounces=max_bounces, sampler=sampler)
        self.est = make_estimator("full", scene_components(scene.lobes_present()))
        self.cam = camera_basis(view)

    def warm(self) -> float:
        from tracer.render import warm_up

        return warm_up(self.integ, self.est, self.cam)

    def start(self, seed: int) -> None:
        from tracer.film import Film

        self.seed, self.n = seed, 0
        self.film = Film.empty(self.est.records, self.view.width, self.view.height)

    def add(self, n: int) -> None:
        from tracer.render import sample_batches

        pixels = np.arange(self.view.width * self.view.height)
        for pix, smp in sample_batches(pixels, self.n, n, self.integ.batch):
            self.integ.trace(self.est, self.cam, pix, smp, self.film, seed=self.seed)
        self.n += n

    def image(self) -> np.ndarray:
        return sum(self.film.mean(c) for c in self.est.records)


@contextlib.contextmanager
def _mitsuba_errors_only(mi):
    """Mitsuba's log at Error level inside: ldsampler and the jittered samplers warn at the
    scene's load and at every pass whose count they round up (the 1, 2, 4, ... doubling); that
    rounding is expected and counted (``MitsubaPath.add``)."""
    level = mi.log_level()
    mi.set_log_level(mi.LogLevel.Error)
    try:
        yield
    finally:
        mi.set_log_level(level)


class MitsubaPath:
    """Mitsuba 3's ``path`` integrator (the variant ``mi`` has set) on the converted scene
    (``app.measure.mitsuba_scene``: max_depth = max_bounces + 2, the given sampler plugin, box
    filter); each pass is ``mi.render`` calls of at most MAX_PASS_LANES pixel samples, distinct seeds."""

    def __init__(self, scene, view, max_bounces: int, mi, sampler: str = "independent"):
        from .mitsuba_scene import mitsuba_scene_dict

        self.mi, self.view = mi, view
        self.label = f"mitsuba {mi.variant()}" + _sampler_tag(sampler, "independent")
        t0 = time.perf_counter()
        with _mitsuba_errors_only(mi):
            self.loaded = mi.load_dict(mitsuba_scene_dict(scene, view, max_depth=max_bounces + 2, spp=1,
                                                          sampler=sampler))
        self.load_seconds = time.perf_counter() - t0
        npix = view.width * view.height
        self.max_pass = 1 << max(0, int(math.floor(math.log2(max(1, MAX_PASS_LANES // npix)))))

    def _render(self, spp: int, seed: int) -> np.ndarray:
        with _mitsuba_errors_only(self.mi):
            return np.array(self.mi.render(self.loaded, spp=int(spp), seed=int(seed)), dtype=np.float64)

    def warm(self) -> float:
        t0 = time.perf_counter()
        self._render(1, 2**31 - 1)
        return time.perf_counter() - t0

    def start(self, seed: int) -> None:
        self.seed, self.calls, self.n, self.sum = seed, 0, 0, None

    def add(self, n: int) -> None:
        while n > 0:
            k = min(n, self.max_pass)
            img = self._render(k, self.seed * 100_003 + self.calls)
            # ldsampler and the jittered samplers round a pass's count up (to a square power of
            # two, ...): weight the pass by what it rendered.
            done = int(self.loaded.sensors()[0].sampler().sample_count())
            self.sum = done * img if self.sum is None else self.sum + done * img
            self.n += done
            self.calls += 1
            n -= k

    def image(self) -> np.ndarray:
        return self.sum / self.n


_SETTLE_SECONDS = 0.15
# After scoring a checkpoint, before timing the next: without it the scoring's threads
# (HDR-FLIP, numpy) still run into the next timed pass and slow it (docs/speed.md, section 9).
_CHECKPOINT_SETTLE_SECONDS = 0.06


def progressive_run(renderer, budget: float, seed: int, score) -> list[dict]:
    """Checkpoints at 1, 2, 4, ... spp until the timed seconds reach ``budget``; scoring untimed,
    with a short untimed pause after it (every renderer alike)."""
    renderer.start(seed)
    points, spp, seconds, n = [], 0, 0.0, 1
    while True:
        t0 = time.perf_counter()
        renderer.add(n)
        seconds += time.perf_counter() - t0
        spp = renderer.n  # what it rendered: a sampler may round a pass up (Mitsuba's ldsampler)
        points.append({"spp": spp, "seconds": seconds, **score(renderer.image())})
        if seconds >= budget:
            return points
        time.sleep(_CHECKPOINT_SETTLE_SECONDS)
        n = spp


def summarise_run(points: list[dict], budget: float, npix: int) -> dict:
    """One run's values at T = budget (log-log between the checkpoints around T)."""
    ts = [p["seconds"] for p in points]
    rel = loglog_at(ts, [p["relmse"] for p in points], budget)
    spp = loglog_at(ts, [p["spp"] for p in points], budget)
    late = [p for p in points if p["spp"] >= SLOPE_FROM * spp] or points
    _, slope = power_fit([p["spp"] for p in late], [p["relmse"] for p in late])
    last = points[-1]
    return {"spp": spp, "seconds": budget, "samples_per_s": npix * last["spp"] / last["seconds"],
            "relmse": rel, "relmse_x_spp": rel * spp,
            "relmse_se": loglog_at(ts, [p["relmse_se"] for p in points], budget),
            "relmse_raw": loglog_at(ts, [p["relmse_raw"] for p in points], budget),
            "flip": loglog_at(ts, [p["flip"] for p in points], budget),
            "efficiency": 1.0 / (max(rel, 1e-300) * budget), "slope": slope,
            "checkpoints": [{k: (float(f"{v:.6g}") if isinstance(v, float) else v) for k, v in p.items()}
                            for p in points]}


def time_to_reach(run: dict, level: float) -> float:
    """Seconds the run needs to reach relMSE ``level``: from its value at T along its fitted
    power law relMSE ~ spp^s at its own samples per second (spp ~ t; a fit against spp is free
    of the shared machine's timing noise); inf when the fit does not fall."""
    if not (run["slope"] < 0):
        return math.inf
    return run["seconds"] * (max(level, 1e-300) / max(run["relmse"], 1e-300)) ** (1.0 / run["slope"])


def _finite(v):
    """JSON-safe: inf and nan become None, containers recursively."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    return v


@dataclass
class CompareRow:
    scene: str
    resolution: tuple[int, int]
    renderer: str
    seconds: float  # T, the equal wall-clock budget
    spp: float  # samples per pixel reached at T (medians over repeats from here on)
    samples_per_s: float  # pixel samples per second (a gold sample: one of every component estimator)
    relmse: float  # at T, the reference's own noise subtracted
    relmse_se: float  # its standard error over pixels
    relmse_raw: float  # without the subtraction
    flip: float  # HDR-FLIP at T against the reference
    efficiency: float  # 1 / (relmse * T)
    ratio: float  # efficiency / Mitsuba's = Mitsuba's relmse / this relmse, at equal time T
    relmse_x_spp: float  # relmse * spp at T: the error of one sample per pixel (throughput aside)
    time_ratio: float  # time to reach Mitsuba's relmse at T, / T (along the fitted slope)
    slope: float  # fitted d log relmse / d log spp (-1: no bias floor against the reference)
    warmup_s: float  # the untimed first render (kernel compilation or cache load)
    load_s: float  # scene build (Mitsuba's load_dict; pic's BVH), untimed
    repeats: list
    reference: dict

    def as_dict(self) -> dict:
        return _finite(dict(self.__dict__))


def compare_mitsuba(scene, view, *, seconds: float, repeats: int, reference_spp: int, max_bounces: int = 4,
                    pic: tuple[str, ...] = PIC_RENDERERS, cache=None, mi=None, log=print,
                    sampler: str = "sobol", mitsuba_sampler: str = "independent") -> list[CompareRow]:
    """Equal-time rows (pic renderers, then Mitsuba) of one scene view; ``mi``: mitsuba with
    a variant set, llvm_ad_rgb or scalar_rgb (``app.measure.mitsuba_scene.import_mitsuba``).
    ``sampler``: pic's (``Integrator``); ``mitsuba_sampler``: a Mitsuba sampler plugin name (``pic speed --mitsuba-sampler``)."""
    from . import bench

    npix = view.width * view.height
    res = (view.width, view.height)
    log(f"{scene.name} {res[0]}x{res[1]}: reference, pic full tracer {reference_spp} spp in two halves ...")
    ref = bench.render_reference(scene, view, spp=reference_spp, max_bounces=max_bounces, cache=cache)
    scorer = bench.Scorer(ref, use_gl=False)
    a, b = ref.gold_halves
    r = 0.5 * (a + b)
    ref_info = {"renderer": "pic full", "spp": ref.spp, "seconds": round(ref.seconds, 2), "cached": ref.cached,
                "path": str(ref.path) if ref.path else None, "flip_half_vs_half": scorer.floor_flip,
                "relmse_subtracted": float(np.mean(0.25 * (a - b) ** 2 / (r * r + bench.RELMSE_EPS)))}
    log(f"  reference {'cached' if ref.cached else 'rendered'} ({ref.spp} spp, {ref.seconds:.0f} s); its own "
        f"relMSE {ref_info['relmse_subtracted']:.2e} (subtracted), FLIP half vs half {scorer.floor_flip:.4f}")

    def score(img):
        rel, se, raw = relmse_corrected(img, a, b)
        return {"relmse": rel, "relmse_se": se, "relmse_raw": raw, "flip": scorer.flip(img.astype(np.float32))}

    renderers = []
    for name in pic:
        t0 = time.perf_counter()
        if name == "full":
            rnd = PicFull(scene, view, max_bounces, sampler)
        else:
            rnd = PicGold(scene, view, max_bounces, _GOLD_SAMPLING[name], sampler)
        renderers.append((rnd, time.perf_counter() - t0))
    mit = MitsubaPath(scene, view, max_bounces, mi, mitsuba_sampler)
    renderers.append((mit, mit.load_seconds))
    runs = {}
    warm = {}
    for rnd, _ in renderers:
        warm[rnd.label] = rnd.warm()
    for rep in range(repeats):
        for rnd, _ in renderers:  # interleaved, so slow phases of the shared machine hit all alike
            # numba's workers spin for some tens of milliseconds after a kernel (tracer/__init__.py,
            # docs/speed.md, section 6): let them sleep before the next renderer starts, so that
            # they take no core from it.
            time.sleep(_SETTLE_SECONDS)
            pts = progressive_run(rnd, seconds, 1 + rep, score)
            runs.setdefault(rnd.label, []).append(summarise_run(pts, seconds, npix))
            s = runs[rnd.label][-1]
            log(f"  {rnd.label:<22} repeat {rep + 1}/{repeats}: {s['spp']:.0f} spp at {seconds:g} s, "
                f"relMSE {s['relmse']:.3e}, FLIP {s['flip']:.4f}")
    mruns = runs[mit.label]
    mitsuba_rel = statistics.median(run["relmse"] for run in mruns)
    rows = []
    for rnd, load in renderers:
        rr = runs[rnd.label]
        for i, run in enumerate(rr):  # per repeat, paired with Mitsuba's run of the same repeat
            run["ratio"] = run["efficiency"] / mruns[i]["efficiency"]
            run["time_ratio"] = time_to_reach(run, mruns[i]["relmse"]) / seconds
        med = {k: statistics.median(run[k] for run in rr) for k in
               ("spp", "samples_per_s", "relmse", "relmse_se", "relmse_raw", "flip", "relmse_x_spp", "slope")}
        efficiency = 1.0 / (max(med["relmse"], 1e-300) * seconds)
        ratio = mitsuba_rel / max(med["relmse"], 1e-300)  # = efficiency / Mitsuba's, at equal T
        time_ratio = time_to_reach({"seconds": seconds, "relmse": med["relmse"], "slope": med["slope"]},
                                   mitsuba_rel) / seconds
        rows.append(CompareRow(scene.name, res, rnd.label, seconds, med["spp"], med["samples_per_s"],
                               med["relmse"], med["relmse_se"], med["relmse_raw"], med["flip"],
                               efficiency, ratio, med["relmse_x_spp"], time_ratio, med["slope"],
                               warm[rnd.label], load, rr,
                               ref_info))
    return rows


def format_compare(rows: list[CompareRow]) -> str:
    head = (f"{'scene':<19}{'res':>8}  {'renderer':<21}{'spp@T':>7}{'T s':>6}{'Msamp/s':>9}{'relMSE':>10}"
            f"{'+-se':>9}{'HDR-FLIP':>9}{'1/(relMSE T)':>13}{'vs mitsuba':>11}{'relMSE spp':>11}{'x time':>8}"
            f"{'slope':>7}"
            f"{'warm-up s':>10}")
    lines = [head, "-" * len(head)]
    for r in rows:
        res = f"{r.resolution[0]}x{r.resolution[1]}"
        xt = f"{r.time_ratio:8.2f}" if math.isfinite(r.time_ratio) else f"{'inf':>8}"
        lines.append(f"{r.scene:<19}{res:>8}  {r.renderer:<21}{r.spp:>7.0f}{r.seconds:>6g}"
                     f"{r.samples_per_s / 1e6:>9.3f}{r.relmse:>10.3e}{r.relmse_se:>9.1e}{r.flip:>9.4f}"
                     f"{r.efficiency:>13.4g}{r.ratio:>11.3f}{r.relmse_x_spp:>11.3f}{xt}{r.slope:>7.2f}"
                     f"{r.warmup_s:>10.2f}")
    return "\n".join(lines)
