"""What a frame's samples cost, learned from every frame (docs/design.md, section 3, "Costs").

The allocation prices each component's samples in seconds per sample per pixel (spp).  A
cost is the product of two factors smoothed apart: seconds per ray, which every learned
frame measures, and rays per spp of each estimator, measured only in the frames that give
it samples.  A stall that makes one frame slow then inflates the common factor alone, which
the next frames correct for every estimator, including one that the inflated cost had
starved of samples.

Frames of fewer than ``MIN_CHUNK`` paths are too small to measure on their own (fixed
per-call costs dominate), so they are summed (:meth:`FrameTrace.plus`) until they reach it.
Skipping them instead would never correct a cost estimate so high that every frame plans
fewer paths than that: one slow early frame (a kernel compile, a stall of the machine) would
leave the session tracing a small fraction of its throughput for as long as it ran.

The same frames teach how paths branch into classes: r_j, the share of camera paths that
reach class j's first vertex, and for ID/IG/IS the H arrivals per surviving sample (what a
class's samples also feed H).
"""
from __future__ import annotations

from .progressive import MIN_CHUNK, FrameTrace

COST_PRIOR_PATH = 1.5e-6  # seconds per camera path before anything is measured
COST_PRIOR_INDIRECT = 3e-6  # seconds per indirect sample before anything is measured
COST_SMOOTHING = 0.3  # weight of a new cost measurement in the running estimate
RATE_PRIOR = 0.5  # r_j of a class before a path of the view has been measured or guessed


class CostModel:
    """Running costs and path rates of one session (kept across views and scenes: a cost is
    a property of the machine and the tracer as much as of the view)."""

    def __init__(self):
        self._per_ray: float | None = None  # seconds per ray
        # Rays per spp by estimator: "D" (every camera path), "ID"/"IG"/"IS"/"H" (per surviving
        # sample of the class on shared paths), "sep:<name>" (the uniform policy's estimators).
        self._rays_per: dict[str, float] = {}
        self._small_frames: FrameTrace | None = None  # frames too small to learn from, summed
        self.rates: dict[str, float] = {}  # r_j per class
        self.feeds_h: dict[str, float] = {}  # H arrivals per surviving shared sample of each class
        self.keep_h = 1.0  # H's survival in the last frame that gave it one

    # ------------------------------------------------------------------ prices
    def cost(self, key: str) -> float | None:
        """Seconds per spp of estimator ``key`` (see ``_rays_per``), None before it is measured."""
        rays = self._rays_per.get(key)
        return None if rays is None else self._per_ray * rays

    def measured(self) -> dict[str, float]:
        """Every measured cost: estimator -> seconds per spp."""
        return {key: self._per_ray * rays for key, rays in self._rays_per.items()}

    def rate(self, component: str) -> float:
        return self.rates.get(component, RATE_PRIOR)

    def path_seconds(self, keep: dict[str, float], n_pix: int) -> float:
        """Seconds per shared camera path whose classes survive with probabilities ``keep``."""
        t_d = self.cost("D")
        per = (t_d / n_pix) if t_d else COST_PRIOR_PATH
        for c, q in keep.items():
            t = self.cost(c)
            per += q * self.rate(c) * ((t / n_pix) if t else COST_PRIOR_INDIRECT)
        return max(per, 1e-12)

    def camera_path_spp_seconds(self, n_pix: int) -> float:
        """t_D: seconds per spp of camera paths (a D sample each)."""
        return self.cost("D") or COST_PRIOR_PATH * n_pix

    def sample_spp_seconds(self, component: str, n_pix: int) -> float:
        """t_j: seconds per spp of indirect class ``component`` on shared paths."""
        return self.cost(component) or COST_PRIOR_INDIRECT * n_pix

    def separate_spp_seconds(self, estimators, n_pix: int) -> float:
        """Seconds per spp of the uniform policy: one sample of each separate estimator in
        ``estimators`` (D/ID/IG/IS) and of the full tracer for H."""
        return sum(self.cost(f"sep:{c}") or COST_PRIOR_PATH * n_pix * 2 for c in estimators) + \
            (self.cost("sep:H") or 0.0)

    # ------------------------------------------------------------------ learning
    def guess_rates(self, first_guess: dict[str, float], *, forget: bool = False) -> None:
        """Start r_j of classes not measured yet from ``first_guess``; ``forget``: drop the
        measured ones first (another scene's paths branch differently)."""
        if forget:
            self.rates = {}
        for c, r in first_guess.items():
            self.rates.setdefault(c, r)

    def forget_small_frames(self) -> None:
        """Drop the small frames summed so far (their rays may be another policy's)."""
        self._small_frames = None

    def learn_shared(self, ft: FrameTrace, *, n_pix: int, components) -> None:
        """Update the costs and rates from one frame of shared camera paths."""
        ft = self._learn_seconds_per_ray(ft)
        if ft is None:
            return
        self._smooth_rays("D", ft.rays.get("D", 0) / (ft.paths / n_pix))
        for c in components:
            if c == "D":
                continue
            arrivals = ft.arrivals.get(c, 0)
            self.rates[c] = (0.7 * self.rates[c] + 0.3 * arrivals / ft.paths) if c in self.rates \
                else arrivals / ft.paths
            survivors = arrivals * ft.keep.get(c, 0.0)
            if survivors > 0 and ft.rays.get(c, 0) > 0:
                self._smooth_rays(c, ft.rays[c] / (survivors / n_pix))
            if c != "H" and survivors > 0:
                rho = ft.hybrid_from.get(c, 0) / survivors
                old = self.feeds_h.get(c)
                self.feeds_h[c] = rho if old is None else 0.7 * old + 0.3 * rho
        if "H" in ft.keep and ft.keep["H"] > 0.0:
            self.keep_h = ft.keep["H"]

    def learn_separate(self, ft: FrameTrace, *, n_pix: int, estimators: int) -> None:
        """Update the costs from one frame of the uniform policy, which traced ``estimators``
        separate estimators in turn (their paths counted together in ``ft.paths``)."""
        ft = self._learn_seconds_per_ray(ft)
        if ft is None:
            return
        for c, rays in ft.rays.items():
            if rays > 0:
                paths = ft.paths / max(estimators, 1)  # per estimator
                self._smooth_rays(f"sep:{c}", rays / (paths / n_pix))

    def _learn_seconds_per_ray(self, ft: FrameTrace) -> FrameTrace | None:
        """Smooth the seconds per ray in from ``ft`` (or from the small frames summed with it);
        returns the frame learned from, None when there is none yet."""
        ft = self._large_enough(ft)
        if ft is None or ft.seconds <= 0:
            return None
        per_ray = ft.seconds / max(ft.total_rays, 1)
        old = self._per_ray
        self._per_ray = per_ray if old is None else (1 - COST_SMOOTHING) * old + COST_SMOOTHING * per_ray
        return ft

    def _large_enough(self, ft: FrameTrace) -> FrameTrace | None:
        """``ft``, or the small frames summed with it once they reach MIN_CHUNK paths (None
        until then)."""
        if ft.paths >= MIN_CHUNK:
            return ft
        self._small_frames = ft if self._small_frames is None else self._small_frames.plus(ft)
        if self._small_frames.paths < MIN_CHUNK:
            return None
        ft, self._small_frames = self._small_frames, None
        return ft

    def _smooth_rays(self, key: str, rays_per_spp: float) -> None:
        r = self._rays_per.get(key)
        self._rays_per[key] = rays_per_spp if r is None else (1 - COST_SMOOTHING) * r + COST_SMOOTHING * rays_per_spp
