"""One frame of the progressive session, planned and traced (docs/design.md, section 3,
"The progressive session").

Each frame: the view's G-buffer -> indicators -> smoothed (``metric.IndicatorSmoother``)
-> importances (``app.interactive.importance``) -> convergence of each component on the
displayed image (``app.interactive.noise``) -> allocation (``app.interactive.allocation``:
water-filling under the frame's time budget, priced by ``app.interactive.cost_model``)
-> tracing (``app.interactive.progressive``) -> a consistent :class:`Snapshot`.

The controller is plain synchronous state: no thread and no lock.  ``Session``
(app.interactive.session) runs it from its tracer thread or from ``step()``, hands it the
changes its commands asked for between frames, and publishes the snapshots it returns.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from .allocation import Allocation, ComponentModel, allocate
from .cost_model import CostModel
from .importance import ImportanceModel, Weights, predicted_quality
from .noise import convergence, display_slope, relative_noise, true_relative_error
from .progressive import FrameTrace, ViewFilms

QUALITY_FRAME_SECONDS = 0.1
SNAPSHOT_RATE = 30.0  # snapshots per second the thread publishes at most (step(): its last frame)
NOISE_PRIOR = 1.0  # k_D before D has been measured
MIN_MEASURED_SAMPLES = 256  # samples (over the whole image) before a noise constant is measured
MIN_MEASURED_PIXELS = 0.9  # ... and the share of pixels that must have two samples of it
FIRST_FRAME_FRACTION = 0.5  # of the frame budget, for the D-only first frame after a change
# Paths requested per frame relative to the plan: the deadline ends the frame, so a plan made
# from slightly pessimistic costs still fills it (the plan's proportions are what it decides).
OVERPLAN = 16.0
# p in the allocation's c_j(N) = 1 - (k_j / sqrt(N + 1))^p: 2, the variance form, which for equal
# weights minimises the displayed image's variance (docs/design.md, section 5, "Allocation",
# compares it with p = 1).
NOISE_POWER = 2.0
# The importance model each policy uses (the perceptual policy: the one its settings name).
POLICY_MODELS = {"balanced": "equal", "oracle": "equal", "full": "equal", "uniform": "equal"}


@dataclass(frozen=True)
class Snapshot:
    """A consistent state of the films, never modified after it is published.

    mean, variance : per component (H, W, 3) float32 linear radiance and variance of the mean
      (with the stratified sampler: unbiased at the noise pixels, ``ViewFilms.noise_pixels``,
      from their two replicates; the sample variance, an overestimate, elsewhere)
    samples : per component (H, W) sample counts (for H and the shared policies: camera paths)
    spp : per component samples per pixel so far (D: camera paths; ID/IG/IS/H: expected paths
      that continued into the class)
    """

    frame: int
    view: object
    components: tuple[str, ...]
    mean: dict
    variance: dict
    samples: dict
    spp: dict
    gbuffer: object
    weights: Weights
    convergence: dict
    allocation: Allocation | None
    shares: dict  # share of this frame's traced rays per component (what the work went to)
    seconds: dict  # tracing seconds per component since the last change
    quality: float  # the quality fraction (app.interactive.session's docstring)
    predicted_quality: float  # eq 14 (a_i = 0) with the measured c_j
    converged_quality: float
    converged: bool  # constant quality: target reached, refinement stopped
    exposure_scale: float
    elapsed: float  # session seconds (frames' wall time) since the last change
    frame_seconds: float
    trace_seconds: float
    metric_ms: float
    rays_per_second: float
    discarded: int
    settings: object  # app.interactive.session.Settings
    # What the last camera move carried (app.interactive.history): the share of pixels that
    # kept a history, the share of each component's sample weight and the seconds the carry
    # took; None where the films started empty.
    history: dict | None = None
    # The denoised components of this view (app.interactive.denoising.DenoisedFrame, its
    # ``frame`` the snapshot it came from, maybe a frame or two behind); None: not denoised.
    denoised: object | None = None

    def image(self, name: str) -> np.ndarray:
        """(H, W, 3) float32 of a component, gold (all) or silver (all but H)."""
        if name == "gold":
            return sum(self.mean[c] for c in self.components).astype(np.float32)
        if name == "silver":
            return sum(self.mean[c] for c in self.components if c != "H").astype(np.float32)
        if name in self.mean:
            return self.mean[name]
        h, w = self.gbuffer.depth.shape
        return np.zeros((h, w, 3), np.float32)


@dataclass
class _FrameRecord:
    """What a traced frame leaves for its snapshot (made then, or later by ``step()``)."""

    trace: FrameTrace
    weights: Weights
    metric_ms: float
    convergence: dict
    allocation: Allocation | None


class FrameController:
    """Plans and traces the frames of one session: its view, films, weights and costs.

    ``settings`` is the session's validated ``Settings``; ``reference`` (component -> (H, W, 3)
    linear) is what the oracle policy measures its error against.
    """

    def __init__(self, scene, view, integrator, settings, *, seed: int, classification: str,
                 reference: dict | None = None):
        self.scene = scene
        self.integrator = integrator
        self.settings = settings
        self.seed = seed
        self.classification = classification
        self.reference = reference
        self.costs = CostModel()
        self.snapshot: Snapshot | None = None  # the last one made
        self._overhead = 0.0  # non-tracing seconds per frame, smoothed
        self._post_overhead = 0.0  # of which after the tracing (the snapshot)
        self._last_publish = 0.0
        self._last_record: _FrameRecord | None = None
        self._last_frame_seconds = 0.0
        self._indicators = None  # (gbuffer, Indicators): the G-buffer changes only with the view
        self.films: ViewFilms | None = None
        self.cache = None  # the irradiance cache (app.interactive.history), made at the first move using it
        self._moves = 0
        self.reset(view)

    # ------------------------------------------------------------------ changes
    def move(self, view) -> None:
        """The camera moved (or the view changed): new films, which carry the old ones' samples
        where the settings reproject (``app.interactive.history``), else start empty."""
        self.reset(view, carry=self.settings.reproject)

    def reset(self, view, *, scene=None, integrator=None, settings=None, carry: bool = False) -> None:
        """New view (or scene or policy): fresh films, smoother and statistics; with ``carry``,
        the films of a new view of the same scene and settings start from the old films'
        samples carried into it (shared policies only).  Everything that can fail is built
        first: on an error the controller keeps its view, scene and settings."""
        from metric import IndicatorSmoother

        from . import history

        scene = self.scene if scene is None else scene
        integrator = self.integrator if integrator is None else integrator
        settings = self.settings if settings is None else settings
        films = ViewFilms(scene, view, integrator, seed=self.seed, classification=self.classification,
                          separate=settings.policy == "uniform")
        model = POLICY_MODELS.get(settings.policy, settings.importance)
        new_scene = scene is not self.scene
        if not new_scene and settings is self.settings and self.films is not None \
                and films.components == self.components and self.model.name == model:
            importance = self.model  # a move: the same parameters (the model keeps no state)
        else:
            importance = ImportanceModel(model, scene.metric_params, films.components)
        noise_pixels = films.sample_pixels()
        rates = films.lobe_rates()
        carried = None
        cache = None if new_scene else self.cache
        if carry and self.films is not None and not new_scene and settings is self.settings and not films.separate \
                and not self.films.separate:
            if settings.cache and cache is None:
                cache = history.new_cache(scene)
            self._moves += 1
            carried = history.carry(self.films, films, cache=cache if settings.cache else None, frame=self._moves)
        # From here on nothing raises.
        if self.films is not None:
            films.take_throughput_from(self.films)
            if not new_scene:
                films.take_memory_from(self.films)
        self.scene, self.integrator, self.settings = scene, integrator, settings
        self.cache = cache  # kept over the moves of one scene
        self._last_record = None
        self.costs.forget_small_frames()  # their rays may be another mode's (the policy changed)
        self.costs.guess_rates(rates, forget=new_scene)
        self.view = view
        self.films = films
        self.components = films.components
        self.smoother = IndicatorSmoother()
        self.model = importance
        self._noise_pixels = noise_pixels
        self.elapsed = 0.0  # session seconds (frames' wall time) since the last change
        self.carried = carried
        self._cache_unshown = carried.cache_seconds if carried is not None else 0.0
        self._traced_since_move = 0.0
        self._first = carried is None  # with a history there is an image already
        self.converged = False
        self._last_t = None
        self._exposure = None
        self._frame_index = 0

    def change_scene(self, scene, view) -> None:
        from tracer.integrator import Integrator

        integrator = Integrator(scene, max_bounces=self.integrator.max_vertex - 1,
                                classification=self.classification, sampler=self.integrator.sampler)
        self.reset(view, scene=scene, integrator=integrator)

    def change_settings(self, new) -> None:
        """Apply validated settings: a new policy or importance model restarts refinement, a new
        mode or target only lets it go on."""
        old = self.settings
        if (old.policy, old.importance) != (new.policy, new.importance):
            self.reset(self.view, settings=new)
        else:
            self.settings = new
            if (old.mode, old.target) != (new.mode, new.target):
                self.converged = False

    def budget(self) -> float:
        """Seconds of one frame."""
        if self.settings.mode == "quality":
            return QUALITY_FRAME_SECONDS
        return 1.0 / self.settings.fps

    # ------------------------------------------------------------------ one frame
    def frame(self, interrupt, limit: float | None = None) -> Snapshot | None:
        """Plan and trace one frame of at most ``limit`` seconds (default: the budget); the
        frame ends early once ``interrupt`` (an Event) is set.  Returns a new snapshot when
        this frame publishes one, else None.

        Images for a snapshot cost a pass over every film (bandwidth-bound), so they are made
        when someone will look: for the last frame of a ``step()`` (a ``limit`` within the
        budget), and at most SNAPSHOT_RATE times a second (and after every change) otherwise.
        Frames that publish nothing leave the last snapshot as it was, self-consistent."""
        t0 = time.perf_counter()
        period = self.budget() if limit is None else min(self.budget(), limit)
        # The tracing ends early enough for what follows it (the snapshot) to end on time.
        trace_budget = max(period - self._overhead, 0.25 * period)
        deadline = t0 + max(period - self._post_overhead, 0.25 * period)
        weights, metric_ms = self._weights(t0)
        conv, ratio = self._convergence()
        alloc = None
        if self._first:
            ft = self._trace_first(t0, trace_budget, interrupt)
            self._first = False
        elif self.settings.policy == "uniform":
            ft = self._trace_uniform(trace_budget, deadline, interrupt)
        elif self.settings.policy == "full":
            ft = self._trace_full(trace_budget, deadline, interrupt)
        else:
            alloc = self._allocate(weights, ratio, trace_budget)
            ft = self._trace_allocated(alloc, weights, deadline, interrupt)
        t1 = time.perf_counter()
        self._traced_since_move += ft.seconds
        was_converged = self.converged
        self._check_quality(self._quality(conv, weights))
        if limit is not None:
            publish = limit <= period + 1e-12
        else:
            publish = (self.snapshot is None or self._frame_index == 0
                       or t1 - self._last_publish >= 1.0 / SNAPSHOT_RATE)
        publish = publish or (self.converged and not was_converged)
        self._frame_index += 1
        self._last_record = _FrameRecord(ft, weights, metric_ms, conv, alloc)
        snap = self._snapshot_of(self._last_record) if publish else None
        frame_seconds = time.perf_counter() - t0
        self._overhead = 0.7 * self._overhead + 0.3 * max(0.0, frame_seconds - ft.seconds)
        self._post_overhead = 0.7 * self._post_overhead + 0.3 * max(0.0, time.perf_counter() - t1)
        self.elapsed += frame_seconds
        self._last_frame_seconds = frame_seconds
        if snap is None:
            return None
        self._last_publish = t1
        self.snapshot = replace(snap, elapsed=self.elapsed, frame_seconds=frame_seconds)
        return self.snapshot

    def snapshot_of_last_frame(self) -> Snapshot | None:
        """A snapshot of the last frame traced, if the last one made does not show it (a
        ``step()`` may end on a frame that overran its slot without publishing), or of the
        carried films of a move not traced yet; else None."""
        if self.snapshot is not None and self.snapshot.frame == self._frame_index and self.snapshot.view is self.view:
            return None
        if self._last_record is None:
            if self.carried is None:
                return None
            # A move with reprojection shows its carried films before a sample is traced: a
            # frame whose whole slot the move took displays the new view, not the old one.
            weights, metric_ms = self._weights(time.perf_counter())
            conv, _ = self._convergence()
            self._last_record = _FrameRecord(FrameTrace(), weights, metric_ms, conv, None)
        snap = self._snapshot_of(self._last_record)
        self.snapshot = replace(snap, elapsed=self.elapsed, frame_seconds=self._last_frame_seconds)
        return self.snapshot

    # ------------------------------------------------------------------ tracing
    def _trace_first(self, t0: float, budget: float, interrupt) -> FrameTrace:
        """The first frame after a change: a low-sample D image, quickly."""
        films = self.films
        seconds = FIRST_FRAME_FRACTION * budget
        deadline = t0 + seconds
        n = self._count(seconds / self.costs.path_seconds({}, films.n_pix))
        if films.separate:
            ft = films.trace_separate(n / films.n_pix, deadline=deadline, interrupt=interrupt, only=("D",))
        else:
            ft = films.trace_shared(n, {}, deadline=deadline, interrupt=interrupt)
        self._learn(ft)
        return ft

    def _trace_uniform(self, budget: float, deadline: float, interrupt) -> FrameTrace:
        """Separate estimators at equal samples per pixel."""
        films = self.films
        per_spp = self.costs.separate_spp_seconds(films.dedicated, films.n_pix)
        spp = max(budget / max(per_spp, 1e-12), 1.0 / films.n_pix)
        ft = films.trace_separate(spp, deadline=deadline, interrupt=interrupt)
        self._learn(ft)
        return ft

    def _trace_full(self, budget: float, deadline: float, interrupt) -> FrameTrace:
        """The plain full path tracer: every class's paths continue."""
        keep = {c: 1.0 for c in self.components if c != "D"}
        paths = OVERPLAN * budget / self.costs.path_seconds(keep, self.films.n_pix)
        ft = self.films.trace_shared(self._count(paths), keep, deadline=deadline, interrupt=interrupt)
        self._learn(ft)
        return ft

    def _trace_allocated(self, alloc: Allocation, weights: Weights, deadline: float, interrupt) -> FrameTrace:
        """Shared paths with the allocation's survival probabilities.  A component with weight 0
        is not rendered; the survival the allocation gives it (for the H samples its paths
        feed) only thins those paths.  H's paths always continue while H has weight, since
        the allocation credits H's value to the classes that feed it (docs/design.md,
        section 5, "Allocation")."""
        keep = {c: q for c, q in alloc.keep.items() if q > 0.0 and weights.weight.get(c, 0.0) > 0.0}
        feed = {c: q for c, q in alloc.keep.items() if q > 0.0 and c not in keep}
        if weights.weight.get("H", 0.0) > 0.0 and "H" in self.components:
            keep["H"] = 1.0
        films = self.films
        ft = films.trace_shared(self._count(OVERPLAN * alloc.paths * films.n_pix), keep, deadline=deadline,
                                interrupt=interrupt, feed=feed)
        self._learn(ft)
        return ft

    def _learn(self, ft: FrameTrace) -> None:
        films = self.films
        if films.separate:
            estimators = len(films.dedicated) + ("H" in self.components)
            self.costs.learn_separate(ft, n_pix=films.n_pix, estimators=estimators)
        else:
            self.costs.learn_shared(ft, n_pix=films.n_pix, components=self.components)

    @staticmethod
    def _count(paths: float) -> int:
        """Paths to request: at least one small batch so every frame makes progress."""
        if not math.isfinite(paths):
            paths = 1 << 22
        return int(min(max(paths, 256), 1 << 24))

    # ------------------------------------------------------------------ planning
    def _weights(self, t0: float) -> tuple[Weights, float]:
        from metric import gbuffer_indicators

        tm = time.perf_counter()
        dt = 0.0 if self._last_t is None else t0 - self._last_t
        self._last_t = t0
        gb = self.films.gbuffer
        if self._indicators is None or self._indicators[0] is not gb:
            self._indicators = (gb, gbuffer_indicators(gb))
        ind = self.smoother.update(self._indicators[1], dt)
        weights = self.model.weights(ind)
        return weights, 1e3 * (time.perf_counter() - tm)

    def _convergence(self) -> tuple[dict, dict]:
        """Per component on the displayed image (noise-pixel subset): the convergence c_j (noise
        over the component's own signal) and the allocation's noise ratio (noise over the
        displayed composite's signal: what the viewer sees of that component's noise)."""
        m, v = self.films.stats_at(self._noise_pixels)
        gold = sum(m.values())
        slope = display_slope(gold, self._exposure_scale(gold))
        image_signal = float(np.sqrt(np.mean((slope * gold) ** 2))) if gold.size else 0.0
        conv, ratio = {}, {}
        counts = self.films.counts_at(self._noise_pixels)
        for c in self.components:
            if self.settings.policy == "oracle" and self.reference is not None:
                ref = self.reference[c].reshape(-1, 3)[self._noise_pixels]
                own = true_relative_error(m[c], ref, slope)
                noise = float(np.sqrt(np.mean((slope * (m[c] - ref)) ** 2)))
            else:
                noise, _, own = relative_noise(m[c], v[c], slope)
                # A pixel's variance needs two samples: until nearly every pixel has them the
                # noise is unknown (not small), so the component counts as unconverged.
                if np.mean(counts[c] >= 2) < MIN_MEASURED_PIXELS:
                    own = math.inf
            if self.films.samples.get(c, 0.0) <= 0.0:
                own = math.inf
            conv[c] = convergence(own)
            ratio[c] = noise / image_signal if image_signal > 0 and math.isfinite(own) else math.inf
        return conv, ratio

    def _exposure_scale(self, gold_sub: np.ndarray) -> float:
        if self.settings.exposure is not None:
            return 2.0 ** self.settings.exposure
        from ..files.imageio import auto_exposure

        scale = auto_exposure(gold_sub.reshape(-1, 1, 3))
        self._exposure = scale if self._exposure is None else 0.8 * self._exposure + 0.2 * scale
        return self._exposure

    def _allocate(self, weights: Weights, ratio: dict, budget: float) -> Allocation:
        s = self.films.samples
        n_pix = self.films.n_pix
        costs = self.costs

        def measured(c):
            r = ratio.get(c, math.inf)
            return s.get(c, 0.0) * n_pix >= MIN_MEASURED_SAMPLES and math.isfinite(r)

        k_d = ratio["D"] * math.sqrt(s["D"] + 1.0) if measured("D") else NOISE_PRIOR

        def noise(c):
            if measured(c):
                return ratio[c] * math.sqrt(s[c] + 1.0)
            # Before a component has samples enough to measure: D's noise constant (optimistic
            # enough that every component is explored within its first few frames).
            return k_d

        p = NOISE_POWER
        # What an H sample is worth now (linearised), credited to the shared samples of the
        # classes that feed H: a path continued in class j turns hybrid with rate rho_j and
        # then survives with H's last probability.
        h_value = 0.0
        if "H" in self.components and weights.weight.get("H", 0.0) > 0.0:
            k_h = noise("H")
            h_value = 0.5 * p * weights.weight["H"] * k_h ** p / (s.get("H", 0.0) + 1.0) ** (0.5 * p + 1.0)
            h_value *= costs.keep_h
        d = ComponentModel(weights.weight.get("D", 1.0), noise("D"), costs.camera_path_spp_seconds(n_pix),
                           s.get("D", 0.0), 1.0, p)
        ind = {}
        for c in self.components:
            if c == "D":
                continue
            bonus = h_value * costs.feeds_h.get(c, 0.0) if c != "H" else 0.0
            ind[c] = ComponentModel(weights.weight.get(c, 0.0), noise(c), costs.sample_spp_seconds(c, n_pix),
                                    s.get(c, 0.0), min(1.0, costs.rate(c)), p, bonus=bonus)
        return allocate(d, ind, budget)

    # ------------------------------------------------------------------ quality and snapshots
    def _quality(self, conv, weights) -> float:
        """The quality fraction: sum_j w_j c_j / sum_j w_j over the components with weight."""
        present = [c for c in self.components if weights.weight.get(c, 0.0) > 0.0] or ["D"]
        wsum = sum(weights.weight.get(c, 0.0) for c in present)
        if wsum > 0:
            return sum(weights.weight.get(c, 0.0) * conv.get(c, 0.0) for c in present) / wsum
        return conv.get("D", 0.0)

    def _check_quality(self, quality: float) -> None:
        if self.settings.mode == "quality" and quality >= self.settings.target and \
                self.films.samples.get("D", 0) >= 2:
            self.converged = True

    def _snapshot_of(self, record: _FrameRecord) -> Snapshot:
        ft, weights, conv = record.trace, record.weights, record.convergence
        mean, var, count = self.films.stats()
        quality = self._quality(conv, weights)
        q, q_max = predicted_quality(weights, conv)
        total = sum(ft.rays.values())
        shares = {c: (ft.rays.get(c, 0) / total if total else 0.0) for c in self.components}
        cache_s = self._cache_unshown if self._traced_since_move > 0.0 else 0.0
        if cache_s > 0.0:
            self._cache_unshown = 0.0
            # the first snapshot after a move shares the work since the move with the
            # irradiance cache's update and fill (the pie's cache slice)
            traced = self._traced_since_move
            shares = {c: v * traced / (traced + cache_s) for c, v in shares.items()}
            shares["cache"] = cache_s / (traced + cache_s)
        return Snapshot(
            frame=self._frame_index, view=self.view, components=self.components, mean=mean, variance=var,
            samples=count, spp=dict(self.films.samples), gbuffer=self.films.gbuffer, weights=weights,
            convergence=conv, allocation=record.allocation, shares=shares, seconds=dict(self.films.seconds),
            quality=float(quality), predicted_quality=float(q), converged_quality=float(q_max),
            converged=self.converged, exposure_scale=float(self._exposure or 1.0), elapsed=0.0,
            frame_seconds=0.0, trace_seconds=ft.seconds, metric_ms=record.metric_ms,
            rays_per_second=(total / ft.seconds if ft.seconds > 0 else 0.0), discarded=self.films.discarded,
            settings=self.settings, history=None if self.carried is None else {
                "pixels_kept": float(np.mean(self.carried.kept)), "weight_kept": dict(self.carried.weight_kept),
                "seconds": self.carried.seconds, "cache_filled": self.carried.cache_filled / self.films.n_pix,
                "cache": self.carried.cache})
