"""The progressive session: the per-frame loop of paper Figure 8 (DESIGN.md sections 6, 7).

Each frame: the view's G-buffer -> indicators -> smoothed (``metric.IndicatorSmoother``)
-> importances (``app.interactive.importance``) -> convergence of each component on the
displayed image (``app.interactive.noise``) -> allocation (``app.interactive.allocation``:
water-filling under the frame's time budget) -> tracing (``app.interactive.progressive``)
-> a consistent :class:`Snapshot`.

A background thread runs the loop (:meth:`Session.start`); a display reads
:meth:`Session.snapshot` whenever it likes and never waits for the tracer.  Commands
(view, camera, policy, mode, target...) are queued and applied by the tracer thread
between frames; a command also interrupts the frame in progress at its next chunk, so the
first snapshot after a change (a low-sample D image) arrives within about one frame time.
:meth:`Session.step` runs the same loop synchronously, for tests and the bench.

Policies: ``perceptual`` (the importance model, default ``paper``), ``balanced`` (equal
weights), ``oracle`` (equal weights, noise from the true error against a reference),
``full`` (the plain full path tracer, every class from the same paths: the baseline) and
``uniform`` (separate estimators at equal samples per pixel, as ``pic render`` does).
Modes: ``fps`` (each frame gets 1 / fps seconds) and ``quality`` (frames of
``QUALITY_FRAME_SECONDS`` until the quality fraction reaches the target, then idle).

Weights of the allocation come from :mod:`app.interactive.importance` (D and H included); the quality
fraction is sum_j w_j c_j / sum_j w_j over the components the view has, with c_j the
measured convergence.  The metric's own prediction, eq 14 over ID/IG/IS, is reported too.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace

import numpy as np

from .allocation import Allocation, ComponentModel, allocate
from .importance import NAMED as NAMED_MODELS
from .importance import ImportanceModel, Weights, predicted_quality
from .noise import convergence, display_slope, relative_noise, true_relative_error
from ..files.imageio import MAX_EXPOSURE_STOPS
from .progressive import FrameTrace, ViewFilms

POLICIES = ("perceptual", "balanced", "uniform", "full", "oracle")
MODES = ("fps", "quality")
QUALITY_FRAME_SECONDS = 0.1
SNAPSHOT_RATE = 30.0  # snapshots per second the thread publishes at most (step(): its last frame)
MIN_FPS, MAX_FPS = 0.01, 1000.0
NOISE_PRIOR = 1.0  # k_D before D has been measured
MIN_MEASURED_SAMPLES = 256  # samples (over the whole image) before a noise constant is measured
MIN_MEASURED_PIXELS = 0.9  # ... and the share of pixels that must have two samples of it
COST_PRIOR_PATH = 1.5e-6  # seconds per camera path before anything is measured
COST_PRIOR_INDIRECT = 3e-6  # seconds per indirect sample before anything is measured
COST_SMOOTHING = 0.3  # weight of a new cost measurement in the running estimate
FIRST_FRAME_FRACTION = 0.5  # of the frame budget, for the D-only first frame after a change
# Paths requested per frame relative to the plan: the deadline ends the frame, so a plan made
# from slightly pessimistic costs still fills it (the plan's proportions are what it decides).
OVERPLAN = 16.0


class SessionError(RuntimeError):
    """An exception raised in the session's tracer thread, re-raised for the caller."""


@dataclass
class Settings:
    policy: str = "perceptual"
    mode: str = "fps"
    fps: float = 10.0
    target: float = 0.9
    importance: str = "auto"  # auto | paper | pooled | equal | a .toml parameter file
    exposure: float | None = None  # display exposure in stops; None: automatic

    def validate(self) -> "Settings":
        from ..errors import UsageError

        if self.policy not in POLICIES:
            raise UsageError(f"--policy: unknown {self.policy!r} (choose from {', '.join(POLICIES)})")
        if self.mode not in MODES:
            raise UsageError(f"--mode: unknown {self.mode!r} (choose from {', '.join(MODES)})")
        if not (isinstance(self.fps, (int, float)) and math.isfinite(self.fps) and self.fps > 0):
            raise UsageError(f"--fps must be a positive number, got {self.fps}")
        if not (MIN_FPS <= self.fps <= MAX_FPS):
            raise UsageError(f"--fps must lie in [{MIN_FPS:g}, {MAX_FPS:g}], got {self.fps:g}")
        if not (isinstance(self.target, (int, float)) and math.isfinite(self.target) and 0 < self.target <= 1):
            raise UsageError(f"--target must lie in (0, 1], got {self.target}")
        if self.exposure is not None and not abs(self.exposure) <= MAX_EXPOSURE_STOPS:
            raise UsageError(f"--exposure must lie in [-{MAX_EXPOSURE_STOPS:g}, {MAX_EXPOSURE_STOPS:g}] stops, "
                             f"got {self.exposure}")
        return self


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
    quality: float  # the quality fraction (module docstring)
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
    settings: Settings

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


def check_view(view):
    """``view`` if a session can render it, else a SceneError (one line) saying why: a
    ``tracer.scene.View`` with a valid camera (``tracer.camera.camera_basis``) and a
    resolution of whole pixels within ``tracer.scene.MAX_PIXELS``."""
    from tracer.camera import camera_basis
    from tracer.errors import SceneError
    from tracer.scene import View

    from tracer.scene import MAX_PIXELS

    if not isinstance(view, View):
        raise SceneError(f"view: expected a tracer.scene.View, got {type(view).__name__}")
    w, h = view.width, view.height
    if any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) for v in (w, h)):
        raise SceneError(f"view {view.name}: resolution {w!r}x{h!r} is not whole pixels")
    if w > 0 and h > 0 and int(w) * int(h) > MAX_PIXELS:
        raise SceneError(f"view {view.name}: resolution {w}x{h} is above the limit of {MAX_PIXELS:,} pixels")
    for name in ("eye", "look_at", "up"):
        v = np.asarray(getattr(view, name), dtype=np.float64) if _numeric(getattr(view, name)) else None
        if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
            raise SceneError(f"view {view.name}: {name} must be three finite numbers, got {getattr(view, name)!r}")
    if not (isinstance(view.fov_deg, (int, float, np.number)) and math.isfinite(view.fov_deg)):
        raise SceneError(f"view {view.name}: fov {view.fov_deg!r} is not a finite number of degrees")
    camera_basis(view)  # look_at = eye, up parallel, empty resolution, fov outside (0, 180)
    return view


def _numeric(value) -> bool:
    try:
        np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return True


class Session:
    """Progressive rendering of one view with per-component allocation."""

    def __init__(self, scene, view, settings: Settings | None = None, *, seed: int = 0, max_bounces: int = 4,
                 classification: str = "pure", integrator=None, reference: dict | None = None,
                 sampler: str = "sobol"):
        from tracer.integrator import Integrator
        from tracer.rng import check_seed

        self.scene = scene
        self.settings = (settings or Settings()).validate()
        self.seed = check_seed(seed)
        self.classification = classification
        self.integrator = integrator or Integrator(scene, max_bounces=max_bounces, classification=classification,
                                                   sampler=sampler)
        self.reference = reference  # component -> (H, W, 3) linear, for the oracle
        # Allocation model (module docstring; the defaults are the measured best, `pic bench`):
        self.power = 2.0  # maximise sum_j a_j (1 - (k_j / sqrt(N_j))^power): 2 = displayed variance
        self.dedicated = False  # also buy dedicated ID/IG/IS samples on their own pixels
        self.noise_measure = "display"  # or "relative" (per-pixel noise over luminance, like relMSE)
        self.h_always = True  # H paths always continue; H's value is credited to the classes feeding it
        self._lock = threading.Condition()
        # Held by start(), stop(), step() and frame() for their whole run: one tracer per
        # session (the thread or a synchronous caller), never two.
        self._control = threading.RLock()
        self._pending: dict = {}
        self._interrupt = threading.Event()
        self._stop = False
        self._paused = False
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._snapshot: Snapshot | None = None
        self._frames = 0
        self._cost = {"D": None}  # seconds per spp (D: per camera path pass): _per_ray x _rays_per
        # The costs' two factors, smoothed apart: seconds per ray (every learned frame measures
        # it) and rays per spp of each estimator (measured only when it gets samples).  A
        # stall that makes one frame slow then inflates the common factor alone, which the
        # next frames correct for every estimator, including one the inflated cost had
        # starved of samples.
        self._per_ray: float | None = None
        self._rays_per: dict[str, float] = {}
        self._small_frames: FrameTrace | None = None  # frames too small to learn from, summed
        self._rate: dict[str, float] = {}
        self._feeds_h: dict[str, float] = {}  # H arrivals per surviving shared sample of each class
        self._keep_h = 1.0
        self._overhead = 0.0  # non-tracing seconds per frame, smoothed
        self._post_overhead = 0.0  # of which after the tracing (the snapshot)
        self._last_publish = 0.0
        self._last_info = None
        self._last_frame_seconds = 0.0
        self._indicators = None  # (gbuffer id, Indicators): the G-buffer changes only with the view
        self._reset(check_view(view))

    # ------------------------------------------------------------------ public control
    def start(self) -> "Session":
        """Start the tracer thread (no-op while it runs); waits for a stop() in progress."""
        with self._control:
            thread = self._thread
            if thread is not None and thread.is_alive():
                with self._lock:
                    stopping = self._stop
                if not stopping:
                    return self
                thread.join(30.0)  # asked to stop from its own thread: let it end first
                if thread.is_alive():
                    raise SessionError("the previous tracer thread did not stop")
            with self._lock:
                self._stop = False
                self._error = None
                self._thread = threading.Thread(target=self._run, name="pic-session", daemon=True)
                self._thread.start()
        return self

    def stop(self, timeout: float = 30.0) -> None:
        """Stop the tracer thread (waits for the frame in progress); re-raises its error."""
        if threading.current_thread() is self._thread:  # from the tracer thread: ask, cannot wait
            with self._lock:
                self._stop = True
                self._interrupt.set()
                self._lock.notify_all()
            return
        with self._control:
            with self._lock:
                self._stop = True
                self._interrupt.set()
                self._lock.notify_all()
                thread = self._thread
            if thread is not None:
                thread.join(timeout)
                if thread.is_alive():
                    raise SessionError("the tracer thread did not stop")
            with self._lock:
                if self._thread is thread:
                    self._thread = None
        self._raise_error()

    close = stop

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def pause(self) -> None:
        with self._lock:
            self._paused = True
            self._interrupt.set()

    def resume(self) -> None:
        with self._lock:
            self._paused = False
            self._lock.notify_all()

    @property
    def running(self) -> bool:
        t = self._thread
        return t is not None and t.is_alive()

    def snapshot(self) -> Snapshot | None:
        """The latest consistent snapshot (None before the first frame); never blocks on tracing."""
        with self._lock:
            self._raise_error_locked()
            return self._snapshot

    def set_view(self, view) -> None:
        """Change the camera or view: refinement restarts.  An invalid view raises here (a
        SceneError naming what is wrong) and the session keeps its view and keeps running."""
        self._command("view", check_view(view))

    def set_scene(self, scene, view) -> None:
        """Change the scene and view (both checked now, as :meth:`set_view`)."""
        from tracer.errors import SceneError
        from tracer.scene import Scene

        if not isinstance(scene, Scene):
            raise SceneError(f"set_scene: expected a tracer Scene, got {type(scene).__name__}")
        self._command("scene", (scene, check_view(view)))

    def update(self, **settings) -> None:
        """Change settings (policy, mode, fps, target, importance, exposure); validated now."""
        with self._lock:
            base = self._pending.get("settings", self.settings)  # not yet applied: build on it
        new = replace(base, **settings).validate()
        if new.importance != self.settings.importance and new.importance not in NAMED_MODELS:
            from .importance import check_model

            check_model(new.importance)
        self._command("settings", new)

    def frame(self) -> Snapshot:
        """Run exactly one frame synchronously (after applying pending commands)."""
        with self._control:
            if self.running:
                raise SessionError("frame() while the tracer thread runs")
            self._apply_pending()
            self._frame(limit=self._budget())
            self._raise_error()
            return self._snapshot

    def step(self, seconds: float) -> Snapshot:
        """Run frames synchronously (no thread) until ``seconds`` of session time have passed;
        the last frame is shortened to end on time.  Returns the latest snapshot."""
        with self._control:
            if self.running:
                raise SessionError("step() while the tracer thread runs")
            self._apply_pending()  # a change resets the clock: count the seconds from it
            end = self._elapsed + max(0.0, float(seconds))
            while True:
                self._apply_pending()
                left = end - self._elapsed
                if left <= 1e-9 or (self._converged and not self._pending):
                    break
                self._frame(limit=left)
            self._publish_latest()
            self._raise_error()
            return self._snapshot

    def _publish_latest(self) -> None:
        """Make sure the snapshot shows the last frame traced (step() may end on a frame that
        overran its slot without publishing)."""
        if self._last_info is None or (self._snapshot is not None and self._snapshot.frame == self._frame_index
                                       and self._snapshot.view is self.view):
            return
        snap = self._publish(*self._last_info)
        with self._lock:
            self._snapshot = replace(snap, elapsed=self._elapsed, frame_seconds=self._last_frame_seconds)

    # ------------------------------------------------------------------ internals
    def _command(self, kind: str, value) -> None:
        with self._lock:
            self._raise_error_locked()
            self._pending[kind] = value
            self._interrupt.set()
            self._lock.notify_all()

    def _raise_error_locked(self) -> None:
        if self._error is not None:
            err = self._error
            raise SessionError(f"tracer thread failed: {type(err).__name__}: {err}") from err

    def _raise_error(self) -> None:
        with self._lock:
            self._raise_error_locked()

    def _reset(self, view, *, scene=None, integrator=None, settings: Settings | None = None) -> None:
        """New view (or scene or policy): fresh films, smoother and statistics.  Everything that
        can fail is built first: on an error the session keeps its view, scene and settings."""
        from metric import IndicatorSmoother

        scene = self.scene if scene is None else scene
        integrator = self.integrator if integrator is None else integrator
        settings = self.settings if settings is None else settings
        films = ViewFilms(scene, view, integrator, seed=self.seed, classification=self.classification,
                          separate=settings.policy == "uniform")
        model = {"balanced": "equal", "oracle": "equal", "full": "equal", "uniform": "equal"}.get(
            settings.policy, settings.importance)
        importance = ImportanceModel(model, scene.metric_params, films.components)
        noise_pixels = films.sample_pixels()
        rates = films.lobe_rates()
        new_scene = scene is not self.scene
        # From here on nothing raises.
        old = getattr(self, "films", None)
        if old is not None and old.n_pix == films.n_pix:
            films._throughput.update(old._throughput)  # similar views trace at similar rates
        if new_scene:
            self._rate = {}
        self.scene, self.integrator, self.settings = scene, integrator, settings
        self._last_info = None
        self._small_frames = None  # their rays may be another mode's (the policy changed)
        self.view = view
        self.films = films
        self.components = films.components
        self.smoother = IndicatorSmoother()
        self.model = importance
        self._noise_pixels = noise_pixels
        for c, r in rates.items():
            self._rate.setdefault(c, r)
        self._elapsed = 0.0
        self._first = True
        self._converged = False
        self._last_t = None
        self._exposure = None
        self._frame_index = 0

    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
            self._interrupt.clear()
        if not pending:
            return
        if "scene" in pending:
            from tracer.integrator import Integrator

            scene, view = pending["scene"]
            integrator = Integrator(scene, max_bounces=self.integrator.max_vertex - 1,
                                    classification=self.classification, sampler=self.integrator.sampler)
            self._reset(view, scene=scene, integrator=integrator)
        if "settings" in pending:
            old, new = self.settings, pending["settings"]
            if (old.policy, old.importance) != (new.policy, new.importance):
                self._reset(self.view, settings=new)
            else:
                self.settings = new
                if (old.mode, old.target) != (new.mode, new.target):
                    self._converged = False
        if "view" in pending:
            self._reset(pending["view"])

    def _run(self) -> None:
        try:
            while True:
                with self._lock:
                    while not self._stop and not self._pending and (self._paused or self._converged):
                        self._lock.wait(0.5)
                    if self._stop:
                        return
                self._apply_pending()
                if self._paused or self._converged:
                    continue
                self._frame()
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            with self._lock:
                self._error = exc
                self._lock.notify_all()

    def _budget(self) -> float:
        if self.settings.mode == "quality":
            return QUALITY_FRAME_SECONDS
        return 1.0 / self.settings.fps

    # ------------------------------------------------------------------ one frame
    def _frame(self, limit: float | None = None) -> None:
        t0 = time.perf_counter()
        period = self._budget() if limit is None else min(self._budget(), limit)
        # The tracing ends early enough for what follows it (the snapshot) to end on time.
        trace_budget = max(period - self._overhead, 0.25 * period)
        weights, metric_ms = self._weights(t0)
        conv, ratio = self._convergence()
        policy = self.settings.policy
        alloc = None
        deadline = t0 + max(period - self._post_overhead, 0.25 * period)
        films = self.films
        stop = self._interrupt
        if self._first:
            # The first frame after a change: a low-sample D image, quickly.
            first = FIRST_FRAME_FRACTION * trace_budget
            n = self._paths_for(first)
            if films.separate:
                ft = films.trace_separate(n / films.n_pix, deadline=t0 + first, interrupt=stop, only=("D",))
            else:
                ft = films.trace_shared(n, {}, deadline=t0 + first, interrupt=stop)
            self._first = False
            self._learn(ft)
        elif policy == "uniform":
            per_spp = sum(self._cost.get(f"sep:{c}") or COST_PRIOR_PATH * films.n_pix * 2
                          for c in films.dedicated) + (self._cost.get("sep:H") or 0.0)
            spp = max(trace_budget / max(per_spp, 1e-12), 1.0 / films.n_pix)
            ft = films.trace_separate(spp, deadline=deadline, interrupt=stop)
            self._learn(ft)
        elif policy == "full":
            keep = {c: 1.0 for c in self.components if c != "D"}
            ft = films.trace_shared(self._count(OVERPLAN * trace_budget / self._path_cost(keep)), keep,
                                    deadline=deadline, interrupt=stop)
            self._learn(ft)
        else:
            alloc, models = self._allocate(weights, ratio, trace_budget)
            # A component with weight 0 is not rendered; the survival the allocation gives it
            # (for the H samples its paths feed) only thins those paths.
            keep = {c: q for c, q in alloc.keep.items() if q > 0.0 and weights.weight.get(c, 0.0) > 0.0}
            feed = {c: q for c, q in alloc.keep.items() if q > 0.0 and c not in keep}
            if self.h_always and weights.weight.get("H", 0.0) > 0.0 and "H" in self.components:
                keep["H"] = 1.0
            planned = sum(alloc.seconds.values())
            ded_seconds = sum(m * models[c].dedicated_cost for c, m in alloc.dedicated.items() if m > 0.0)
            shared_end = deadline - (deadline - time.perf_counter()) * (ded_seconds / planned if planned > 0 else 0.0)
            ft = films.trace_shared(self._count(OVERPLAN * alloc.paths * films.n_pix), keep, deadline=shared_end,
                                    interrupt=stop, feed=feed)
            self._learn(ft)
            for c, m in alloc.dedicated.items():
                if m <= 0.0 or stop.is_set() or time.perf_counter() >= deadline:
                    continue
                dt = films.trace_dedicated(c, m, deadline=deadline, interrupt=stop)
                if dt.paths > 0 and dt.seconds > 0:
                    self._smooth_cost(f"ded:{c}", dt.seconds / (dt.paths / films.n_pix))
                    ft.seconds += dt.seconds
                    ft.paths += dt.paths
                    ft.rays[c] = ft.rays.get(c, 0) + dt.rays[c]
        t1 = time.perf_counter()
        # Images for a snapshot cost a pass over every film (bandwidth-bound: ~10 ms at
        # 512x512 here), so they are made when someone will look: the last frame of a
        # step(), and at most SNAPSHOT_RATE times a second (and after every change) in the
        # thread.  Skipped frames publish nothing, so a snapshot is always self-consistent.
        was_converged = self._converged
        self._check_quality(self._quality(conv, weights))
        if limit is not None:
            publish = limit <= period + 1e-12
        else:
            publish = (self._snapshot is None or self._frame_index == 0
                       or t1 - self._last_publish >= 1.0 / SNAPSHOT_RATE)
        publish = publish or (self._converged and not was_converged)
        self._frame_index += 1
        self._frames += 1
        self._last_info = (t0, t1, ft, weights, metric_ms, conv, alloc)
        snap = self._publish(*self._last_info) if publish else None
        frame_seconds = time.perf_counter() - t0
        self._overhead = 0.7 * self._overhead + 0.3 * max(0.0, frame_seconds - ft.seconds)
        self._post_overhead = 0.7 * self._post_overhead + 0.3 * max(0.0, time.perf_counter() - t1)
        self._elapsed += frame_seconds
        self._last_frame_seconds = frame_seconds
        if snap is not None:
            self._last_publish = t1
            with self._lock:
                self._snapshot = replace(snap, elapsed=self._elapsed, frame_seconds=frame_seconds)
                self._lock.notify_all()

    def _paths_for(self, seconds: float) -> int:
        return self._count(seconds / self._path_cost({}))

    def _count(self, paths: float) -> int:
        """Paths to request: at least one small batch so every frame makes progress."""
        if not math.isfinite(paths):
            paths = 1 << 22
        return int(min(max(paths, 256), 1 << 24))

    def _path_cost(self, keep: dict) -> float:
        """Seconds per camera path with survival ``keep`` (measured, else a prior)."""
        t_d = self._cost.get("D")
        per = (t_d / self.films.n_pix) if t_d else COST_PRIOR_PATH
        for c, q in keep.items():
            t = self._cost.get(c)
            per += q * self._rate.get(c, 0.5) * ((t / self.films.n_pix) if t else COST_PRIOR_INDIRECT)
        return max(per, 1e-12)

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
        if self.noise_measure == "relative":
            # per-pixel relative error, as relative MSE and HDR-FLIP weigh it (every exposure)
            lum = np.maximum(gold @ np.array([0.2126, 0.7152, 0.0722]), 0.0)
            slope = np.repeat((1.0 / np.sqrt(lum * lum + 0.01))[:, None], 3, axis=1)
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

    def _allocate(self, weights: Weights, ratio: dict, budget: float) -> tuple[Allocation, dict]:
        s = self.films.samples
        n_pix = self.films.n_pix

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

        t_d = self._cost.get("D") or COST_PRIOR_PATH * n_pix
        p = self.power
        # What an H sample is worth now (linearised), credited to the shared samples of the
        # classes that feed H: a path continued in class j turns hybrid with rate rho_j and
        # then survives with H's last probability.
        h_value = 0.0
        if "H" in self.components and weights.weight.get("H", 0.0) > 0.0:
            k_h = noise("H")
            h_value = 0.5 * p * weights.weight["H"] * k_h ** p / (s.get("H", 0.0) + 1.0) ** (0.5 * p + 1.0)
            h_value *= self._keep_h
        d = ComponentModel(weights.weight.get("D", 1.0), noise("D"), t_d, s.get("D", 0.0), 1.0, p)
        ind = {}
        for c in self.components:
            if c == "D":
                continue
            t_c = self._cost.get(c) or COST_PRIOR_INDIRECT * n_pix
            ded = None
            if self.dedicated and c != "H" and self.films.dedicated_set(c).size > 0:
                ded = self._cost.get(f"ded:{c}") or (t_d + t_c)
            bonus = h_value * self._feeds_h.get(c, 0.0) if c != "H" else 0.0
            ind[c] = ComponentModel(weights.weight.get(c, 0.0), noise(c), t_c, s.get(c, 0.0),
                                    min(1.0, self._rate.get(c, 0.5)), p, ded, bonus)
        return allocate(d, ind, budget), ind

    def _smooth_cost(self, key: str, value: float) -> None:
        old = self._cost.get(key)
        self._cost[key] = value if old is None else (1 - COST_SMOOTHING) * old + COST_SMOOTHING * value

    def _update_costs(self) -> None:
        for key, r in self._rays_per.items():
            self._cost[key] = self._per_ray * r

    def _learn(self, ft: FrameTrace) -> None:
        """Update the running per-sample costs and first-vertex rates from a frame."""
        from .progressive import MIN_CHUNK

        if ft.paths < MIN_CHUNK:
            # Too few paths for one frame to measure its costs (fixed per-call costs would
            # dominate), so frames are summed until they reach MIN_CHUNK.  Skipped outright, a
            # cost estimate so high that frames plan fewer paths than that was never corrected:
            # one slow early frame (the first run's kernel compile, a stall of the shared
            # machine) left a 30 fps session tracing about 1 ms per frame, 1/16-1/20 of its
            # throughput, for as long as it ran.
            self._small_frames = ft if self._small_frames is None else self._small_frames.plus(ft)
            if self._small_frames.paths < MIN_CHUNK:
                return
            ft, self._small_frames = self._small_frames, None
        if ft.seconds <= 0:
            return
        n_pix = self.films.n_pix
        per_ray = ft.seconds / max(ft.total_rays, 1)
        old = self._per_ray
        self._per_ray = per_ray if old is None else (1 - COST_SMOOTHING) * old + COST_SMOOTHING * per_ray

        def smooth(key: str, rays_per_spp: float) -> None:
            r = self._rays_per.get(key)
            self._rays_per[key] = rays_per_spp if r is None else \
                (1 - COST_SMOOTHING) * r + COST_SMOOTHING * rays_per_spp

        if self.films.separate:
            for c, rays in ft.rays.items():
                if rays > 0:
                    # rays per sample per pixel of that estimator
                    paths = ft.paths / max(len(self.films.dedicated) + ("H" in self.components), 1)
                    smooth(f"sep:{c}", rays / (paths / n_pix))
            self._update_costs()
            return
        smooth("D", ft.rays.get("D", 0) / (ft.paths / n_pix))
        for c in self.components:
            if c == "D":
                continue
            arrivals = ft.arrivals.get(c, 0)
            self._rate[c] = (0.7 * self._rate[c] + 0.3 * arrivals / ft.paths) if c in self._rate \
                else arrivals / ft.paths
            survivors = arrivals * ft.keep.get(c, 0.0)
            if survivors > 0 and ft.rays.get(c, 0) > 0:
                smooth(c, ft.rays[c] / (survivors / n_pix))
            if c != "H" and survivors > 0:
                rho = ft.hybrid_from.get(c, 0) / survivors
                old = self._feeds_h.get(c)
                self._feeds_h[c] = rho if old is None else 0.7 * old + 0.3 * rho
        self._update_costs()
        if "H" in ft.keep and ft.keep["H"] > 0.0:
            self._keep_h = ft.keep["H"]

    def _quality(self, conv, weights) -> float:
        present = [c for c in self.components if weights.weight.get(c, 0.0) > 0.0] or ["D"]
        wsum = sum(weights.weight.get(c, 0.0) for c in present)
        if wsum > 0:
            return sum(weights.weight.get(c, 0.0) * conv.get(c, 0.0) for c in present) / wsum
        return conv.get("D", 0.0)

    def _check_quality(self, quality: float) -> None:
        if self.settings.mode == "quality" and quality >= self.settings.target and \
                self.films.samples.get("D", 0) >= 2:
            self._converged = True

    def _publish(self, t0, t1, ft, weights, metric_ms, conv, alloc) -> Snapshot:
        mean, var, count = self.films.stats()
        quality = self._quality(conv, weights)
        q, q_max = predicted_quality(weights, conv)
        total = sum(ft.rays.values())
        shares = {c: (ft.rays.get(c, 0) / total if total else 0.0) for c in self.components}
        return Snapshot(
            frame=self._frame_index, view=self.view, components=self.components, mean=mean, variance=var,
            samples=count, spp=dict(self.films.samples), gbuffer=self.films.gbuffer, weights=weights,
            convergence=conv, allocation=alloc, shares=shares, seconds=dict(self.films.seconds),
            quality=float(quality), predicted_quality=float(q), converged_quality=float(q_max),
            converged=self._converged, exposure_scale=float(self._exposure or 1.0), elapsed=0.0,
            frame_seconds=0.0, trace_seconds=ft.seconds, metric_ms=metric_ms,
            rays_per_second=(total / ft.seconds if ft.seconds > 0 else 0.0), discarded=self.films.discarded,
            settings=self.settings)
