"""The progressive session: one view refined frame after frame (docs/design.md, section 3,
"The progressive session").

:class:`Session` is the public face and the thread: a background thread runs the frames
(:meth:`Session.start`); a display reads :meth:`Session.snapshot` whenever it likes and never
waits for the tracer.  Commands (view, scene, policy, mode, target...) are checked when they
are given, queued, and applied by the tracer thread between frames; a command also
interrupts the frame in progress at its next chunk, so the first snapshot after a change (a
low-sample D image) arrives within about one frame time.  :meth:`Session.step` runs the same
frames synchronously, for tests and the bench.  One tracer runs per session at a time.

What a frame does is :mod:`app.interactive.frame_controller`'s (the loop of paper Figure 8:
indicators, importances, convergence, allocation, tracing, a snapshot); what its samples cost
is :mod:`app.interactive.cost_model`'s.

Policies: ``perceptual`` (the importance model, default ``auto``), ``balanced`` (equal
weights), ``oracle`` (equal weights, noise from the true error against a reference),
``full`` (the plain full path tracer, every class from the same paths: the baseline) and
``uniform`` (separate estimators at equal samples per pixel, as ``pic render`` does).
Modes: ``fps`` (each frame gets 1 / fps seconds) and ``quality`` (frames of
``frame_controller.QUALITY_FRAME_SECONDS`` until the quality fraction reaches the target,
then idle).

Weights of the allocation come from :mod:`app.interactive.importance` (D and H included); the
quality fraction is sum_j w_j c_j / sum_j w_j over the components the view has, with c_j the
measured convergence.  The metric's own prediction, eq 14 over ID/IG/IS, is reported too.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace

import numpy as np

from ..files.imageio import MAX_EXPOSURE_STOPS
from .frame_controller import FrameController, Snapshot
from .importance import NAMED as NAMED_MODELS

POLICIES = ("perceptual", "balanced", "uniform", "full", "oracle")
MODES = ("fps", "quality")
DENOISE_QUALITIES = ("fast", "balanced", "high")  # app.denoise.QUALITIES (not imported: no OIDN load here)
MIN_FPS, MAX_FPS = 0.01, 1000.0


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
    reproject: bool = False  # a camera move carries the films' samples into the new view
    cache: bool = False  # ... and fills the pixels without ID history from an irradiance cache
    denoise: str | None = None  # fast | balanced | high: a still view's snapshots denoised (app.interactive.denoising)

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
        if not isinstance(self.reproject, bool):
            raise UsageError(f"reproject must be true or false, got {self.reproject!r}")
        if not isinstance(self.cache, bool):
            raise UsageError(f"cache must be true or false, got {self.cache!r}")
        if self.denoise is not None and self.denoise not in DENOISE_QUALITIES:
            raise UsageError(f"--denoise: unknown quality {self.denoise!r} "
                             f"(choose from {', '.join(DENOISE_QUALITIES)})")
        if self.exposure is not None and not abs(self.exposure) <= MAX_EXPOSURE_STOPS:
            raise UsageError(f"--exposure must lie in [-{MAX_EXPOSURE_STOPS:g}, {MAX_EXPOSURE_STOPS:g}] stops, "
                             f"got {self.exposure}")
        return self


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
    """Progressive rendering of one view with per-component allocation: the tracer thread,
    its command queue and the published snapshot, around a :class:`FrameController`."""

    def __init__(self, scene, view, settings: Settings | None = None, *, seed: int = 0, max_bounces: int = 4,
                 classification: str = "pure", integrator=None, reference: dict | None = None,
                 sampler: str = "sobol"):
        from tracer.integrator import Integrator
        from tracer.rng import check_seed

        settings = (settings or Settings()).validate()
        seed = check_seed(seed)
        integrator = integrator or Integrator(scene, max_bounces=max_bounces, classification=classification,
                                              sampler=sampler)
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
        self._denoiser = None  # app.interactive.denoising.LiveDenoiser while Settings.denoise is set
        self._denoised = None  # its last DenoisedFrame
        self.denoise_error: str | None = None  # why denoising stopped, if it failed
        self._controller = FrameController(scene, check_view(view), integrator, settings, seed=seed,
                                       classification=classification, reference=reference)

    # ------------------------------------------------------------------ what is rendered
    @property
    def scene(self):
        return self._controller.scene

    @property
    def view(self):
        return self._controller.view

    @property
    def settings(self) -> Settings:
        return self._controller.settings

    @property
    def films(self):
        """The current view's ``ViewFilms`` (app.interactive.progressive)."""
        return self._controller.films

    @property
    def components(self) -> tuple[str, ...]:
        return self._controller.components

    @property
    def integrator(self):
        return self._controller.integrator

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
        self._close_denoiser()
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
            self._frame(limit=self._controller.budget())
            self._raise_error()
            return self._snapshot

    def step(self, seconds: float) -> Snapshot:
        """Run frames synchronously (no thread) until ``seconds`` of session time have passed;
        the last frame is shortened to end on time.  Returns the latest snapshot."""
        with self._control:
            if self.running:
                raise SessionError("step() while the tracer thread runs")
            self._apply_pending()  # a change resets the clock: count the seconds from it
            end = self._controller.elapsed + max(0.0, float(seconds))
            while True:
                self._apply_pending()
                left = end - self._controller.elapsed
                if left <= 1e-9 or (self._controller.converged and not self._pending):
                    break
                self._frame(limit=left)
            self._publish_latest()
            self._raise_error()
            return self._snapshot

    def _publish_latest(self) -> None:
        """Make sure the snapshot shows the last frame traced (step() may end on a frame that
        overran its slot without publishing)."""
        snap = self._controller.snapshot_of_last_frame()
        if snap is not None:
            self._publish(snap)

    def _publish(self, snap) -> None:
        """Make ``snap`` the session's snapshot, with the last denoised frame of its view
        attached, and offer it to the denoiser."""
        with self._lock:
            if self._denoised is not None and self._denoised.view is snap.view and snap.settings.denoise:
                snap = replace(snap, denoised=self._denoised)
            self._snapshot = snap
            self._lock.notify_all()
        self._offer_denoise(snap)

    # ------------------------------------------------------------------ denoising
    def _offer_denoise(self, snap) -> None:
        quality = snap.settings.denoise
        if quality is None or self.denoise_error is not None:
            if quality is None:
                self._close_denoiser()
            return
        if self._denoiser is not None and self._denoiser.quality != quality:
            self._close_denoiser()
        if self._denoiser is None:
            from .denoising import LiveDenoiser

            try:
                self._denoiser = LiveDenoiser(quality, self._on_denoised)
            except Exception as exc:  # noqa: BLE001 - OIDN missing: the session renders on
                self.denoise_error = str(exc)
                return
        if self._denoiser.error is not None:
            err = self._denoiser.error
            self.denoise_error = f"{type(err).__name__}: {err}"
            self._close_denoiser()
            return
        self._denoiser.offer(snap, self._controller.scene)

    def _on_denoised(self, result) -> None:
        with self._lock:
            self._denoised = result
            cur = self._snapshot
            if cur is not None and cur.view is result.view and cur.settings.denoise:
                self._snapshot = replace(cur, denoised=result)
                self._lock.notify_all()

    def _close_denoiser(self) -> None:
        d, self._denoiser = self._denoiser, None
        if d is not None:
            d.close()
        with self._lock:
            self._denoised = None

    def denoised(self, timeout: float = 30.0) -> Snapshot | None:
        """The latest snapshot once its own frame is denoised (``Snapshot.denoised``), waiting
        up to ``timeout`` seconds; None if denoising is off, failed or took longer."""
        import time

        end = time.perf_counter() + timeout
        with self._lock:
            while True:
                snap = self._snapshot
                if snap is not None and snap.denoised is not None and snap.denoised.frame >= snap.frame:
                    return snap
                left = end - time.perf_counter()
                if left <= 0 or self.denoise_error is not None or self._denoiser is None \
                        or snap is None or not snap.settings.denoise:
                    return None
                self._lock.wait(min(left, 0.05))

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

    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
            self._interrupt.clear()
        if "scene" in pending:
            self._controller.change_scene(*pending["scene"])
        if "settings" in pending:
            self._controller.change_settings(pending["settings"])
        if "view" in pending:
            self._controller.move(pending["view"])

    def _run(self) -> None:
        try:
            while True:
                with self._lock:
                    while not self._stop and not self._pending and (self._paused or self._controller.converged):
                        self._lock.wait(0.5)
                    if self._stop:
                        return
                self._apply_pending()
                if self._paused or self._controller.converged:
                    continue
                self._frame()
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            with self._lock:
                self._error = exc
                self._lock.notify_all()

    def _frame(self, limit: float | None = None) -> None:
        """One frame; publishes its snapshot if it made one."""
        snap = self._controller.frame(self._interrupt, limit)
        if snap is not None:
            self._publish(snap)


def warm_reprojection(scene, view, integrator, *, max_bounces: int, classification: str) -> float:
    """Compile (or load) the kernels of a move with reprojection and the irradiance cache, outside
    any timed run: an 8x8 session that moves once.  Returns the seconds it took."""
    import time
    from dataclasses import replace

    t0 = time.perf_counter()
    tiny = view.with_resolution(8, 8)
    settings = Settings(policy="full", fps=100.0, importance="equal", reproject=True, cache=True)
    session = Session(scene, tiny, settings, max_bounces=max_bounces, classification=classification,
                      integrator=integrator)
    session.step(0.02)
    eye = np.asarray(tiny.eye, np.float64)
    session.set_view(replace(tiny, eye=eye + 1e-3 * (np.asarray(tiny.look_at, np.float64) - eye)))
    session.step(0.02)  # the carry, the cache's insert and lookup, the whole and the partial blend
    return time.perf_counter() - t0
