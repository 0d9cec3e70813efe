"""The viewer's controller: what the window shows and what the user asks of it, in plain Python.

It holds the scene and the session (loading a scene, switching views, starting, restarting
and stopping the tracer, the helper process that compiles the kernels on a first run),
turns the panels' actions (:class:`app.viewer.ui.Action`) and one window frame's keyboard
and mouse (:class:`InputState`, values the frame loop read from imgui) into changes of the
camera, the session and the UI state, and keeps the recording, the screenshots' paths and
the status messages. There is no GL, glfw or imgui here: the frame loop
(:mod:`app.viewer.window`) reads the input, hands it over with the actions, and draws what
the controller holds; the tests drive it without a display.

Every method runs on the frame loop's thread. The slow jobs (a scene's file and BVH, a
session's kernels) run in a :class:`~app.viewer.worker.Worker` thread; :meth:`poll` takes
their results.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path

from . import ui
from .camera import CAMERA_MODES, camera_from_view, scene_size
from .worker import Progress, Worker

DEFAULT_RENDER_SIDE = 256  # the default render size: the largest offered with a side <= this
GROUND_SETTINGS = ("auto", "on", "off")
MESH_SUFFIXES = (".obj", ".gltf", ".glb")
MAX_RESTARTS = 3  # a tracer that keeps failing is not restarted again

# Keys by the names of the keyboard layout's letters (as imgui's glfw backend names them).
CAMERA_KEYS = ("W", "A", "S", "D", "Q", "E")
HOTKEYS = {"P": "screenshot", "F12": "screenshot", "R": "reset_camera", "Space": "pause", "Tab": "toggle_ui",
           "Escape": "quit", "O": "camera_mode"}


@dataclass(frozen=True)
class InputState:
    """One window frame's keyboard and mouse, as the frame loop read them from imgui.

    keys_down : names (:data:`CAMERA_KEYS`, :data:`HOTKEYS`) of the keys held;
    keys_pressed : names of the keys pressed in this frame;
    keyboard_taken : the keys belong to imgui (a text field or another widget is active, a
        popup is open): no camera key and no hotkey acts;
    mouse_down, mouse_clicked : (left, right) held, and pressed in this frame;
    mouse_taken : imgui wants the mouse (it is over a panel): no drag starts, no wheel counts;
    mouse_delta : the pointer's move in this frame, window pixels; wheel : scroll steps."""

    keys_down: frozenset = frozenset()
    keys_pressed: frozenset = frozenset()
    keyboard_taken: bool = False
    mouse_down: tuple[bool, bool] = (False, False)
    mouse_clicked: tuple[bool, bool] = (False, False)
    mouse_taken: bool = False
    mouse_delta: tuple[float, float] = (0.0, 0.0)
    wheel: float = 0.0


class Controller:
    """The scene, the session, the camera and the UI state of one viewer.

    scene, view : what to show first (``view`` at its own resolution: the base the render
        sizes scale; ``render_size`` picks one of them, default the largest with a side of
        at most 256 pixels).
    settings : app.interactive.session.Settings of the session.
    recorder : an app.viewer.record.Recorder, given a row per snapshot shown.
    screenshot_dir : where screenshots go (default ``screenshot.default_screenshot_dir()``).
    ground : "auto" (a ground plane under a bare mesh, none in a scene file), "on" or "off"
        (app.viewer.ground); camera_mode : "auto" (orbit a bare mesh, fly through a scene
        file), "orbit" or "fly" (app.viewer.camera). The panel toggles both.
    make_session : ``f(scene, view, settings, progress, *, seed, max_bounces, classification,
        sampler)`` -> a Session that is not started yet, called in the loader thread
        (default :func:`start_session`).
    camera_path : a ``tracer.camera_path.CameraPath`` to replay from ``view`` (its first pose):
        the camera takes the path's pose at the seconds since the first snapshot was shown, and
        the keys and the mouse leave it alone until the path has ended (its last pose held).

    Nothing runs until :meth:`start`; :meth:`close` stops the session and the loader.
    """

    def __init__(self, scene, view, settings=None, *, scene_label: str | None = None,
                 render_size: tuple[int, int] | None = None, seed: int = 0, max_bounces: int = 4,
                 classification: str = "pure", sampler: str = "sobol", scenes: list[str] | None = None,
                 ground: str = "auto", camera_mode: str = "auto", screenshot_dir: Path | str | None = None,
                 recorder=None, make_session=None, camera_path=None):
        from ..interactive.session import Settings

        self.settings = (settings or Settings()).validate()
        if ground not in GROUND_SETTINGS or camera_mode not in ("auto", *CAMERA_MODES):
            raise ValueError(f"ground {ground!r} / camera {camera_mode!r}: expected {', '.join(GROUND_SETTINGS)} / "
                             f"auto, {', '.join(CAMERA_MODES)}")
        self.ground_setting, self.camera_setting = ground, camera_mode
        self.seed, self.max_bounces, self.classification = seed, max_bounces, classification
        self.sampler = sampler
        self.make_session = make_session or start_session
        if screenshot_dir is None:
            from .screenshot import default_screenshot_dir

            screenshot_dir = default_screenshot_dir()
        self.screenshot_dir = Path(screenshot_dir).expanduser().absolute()
        self.recorder = recorder
        self.replay = camera_path
        self.replay_t = 0.0  # seconds of the path played
        self.session = None
        self.worker = None
        self._closed = False
        # what the user asked of the window
        self.show_ui = True
        self.screenshot_requested = False
        self.quit_requested = False
        self._held: set[str] = set()
        self._dragging: int | None = None  # the mouse button of a drag that began over the image
        # the snapshots
        self.shown = None  # the snapshot on screen
        self.shown_count = 0  # snapshots shown
        self.last_screenshot: Path | None = None
        self._restarts = 0
        self._switch = None  # (scene, view, label, model, render view) set on the session, not yet shown
        # ``model`` as loaded, ``scene`` the one rendered (the model on a ground or not)
        label = scene_label or scene.name
        self.model = scene
        scene = _grounded(scene, self._ground_wanted(scene))
        self.scene, self.base_view, self.label = scene, view, label
        self.good = (scene, view, label, self.model)  # the last scene a snapshot was shown of
        self.camera = camera_from_view(self._mode_wanted(self.model), view, scene_size(self.model))
        resolutions = ui.resolutions_for(view.width, view.height)
        try:
            from tracer.scene_file import list_scenes

            shipped = list_scenes() if scenes is None else list(scenes)
        except Exception:  # noqa: BLE001 - a broken install still shows the scene it was given
            shipped = []
        self.state = ui.UIState(scenes=shipped, scene=label, views=list(scene.views), view=view.name
                                if view.name in scene.views else None, resolutions=resolutions,
                                resolution=_size_index(resolutions, render_size),
                                policy=self.settings.policy, mode=self.settings.mode, fps=self.settings.fps,
                                target=self.settings.target, importance=self.settings.importance,
                                auto_exposure=self.settings.exposure is None,
                                exposure=self.settings.exposure or 0.0, camera_speed=self.camera.speed,
                                ground=is_grounded(scene), camera_mode=self.camera_mode,
                                reproject=self.settings.reproject, cache=self.settings.cache,
                                denoise=self.settings.denoise)
        if self.state.importance not in ui.IMPORTANCE_CHOICES:
            self.state.importance_path = self.state.importance
            self.state.importance_choice = "file"
        else:
            self.state.importance_choice = self.state.importance

    def start(self, worker=None) -> None:
        """Start the loader thread (or use ``worker``) and, in it, the session."""
        self.worker = worker if worker is not None else Worker()
        self._start_session(self.scene, self.render_view())

    # ------------------------------------------------------------------ what the window shows
    @property
    def title(self) -> str:
        return f"pic view - {self.label}"

    @property
    def render_size(self) -> tuple[int, int]:
        return self.state.resolutions[self.state.resolution]

    def render_view(self):
        """The camera's current view at the render size."""
        return self.camera.view(self.base_view, *self.render_size)

    @property
    def camera_mode(self) -> str:
        return "orbit" if hasattr(self.camera, "target") else "fly"

    @property
    def switching(self) -> bool:
        """A new scene (or ground) is set on the session and no snapshot of it was shown yet."""
        return self._switch is not None

    @property
    def idle(self) -> bool:
        """Nothing changes on screen, or the tracer is starting (its compile needs the cores)."""
        return self.shown is None or self.shown.converged or self.state.paused

    def exposure_stops(self) -> float:
        from .composite import MAX_EXPOSURE_STOPS

        if self.state.auto_exposure:
            scale = self.shown.exposure_scale if self.shown is not None else 1.0
            stops = math.log2(scale) if scale > 0 and math.isfinite(scale) else 0.0
        else:
            stops = self.state.exposure
        return max(-MAX_EXPOSURE_STOPS, min(MAX_EXPOSURE_STOPS, stops))

    # ------------------------------------------------------------------ snapshots
    def new_snapshot(self):
        """The session's latest snapshot if it is not the one on screen, else None. A failed
        tracer thread is reported and the session restarted on the last scene shown."""
        from ..interactive.session import SessionError

        if self.session is None:
            return None
        try:
            snap = self.session.snapshot()
        except SessionError as exc:
            self._session_failed(exc)
            return None
        if snap is None or snap is self.shown:
            return None
        return snap

    def show(self, snap) -> None:
        """``snap`` is on screen now: a scene switch it shows is committed."""
        self.state.startup = None
        self.shown = snap
        self.shown_count += 1
        if self._switch is not None and snap.view is self._switch[4]:
            self.good = self._switch[:4]
            self._switch = None
        self._restarts = 0 if snap.frame > 1 else self._restarts

    def frame_drawn(self, snap, *, window_frame: int, wall_s: float, ui_ms: float) -> None:
        """A window frame is on screen; ``snap`` is the snapshot it showed first (or None)."""
        self.state.ui_frame_ms = ui_ms
        if snap is not None and self.recorder is not None:
            self.recorder.add(snap, window_frame=window_frame, wall_s=wall_s, ui_ms=ui_ms,
                              camera="path" if self.replaying else self.camera_mode)

    def save_screenshot(self, rgb) -> None:
        """Write the requested screenshot: the window's pixels ``rgb`` ((H, W, 3) uint8) and
        the components of the snapshot shown, in a new folder of ``screenshot_dir``."""
        from .screenshot import next_screenshot_folder, write_component_folder

        self.screenshot_requested = False
        if self.shown is None:
            self.state.message = "screenshot: no frame to save yet"
            return
        target = next_screenshot_folder(self.screenshot_dir, self.label, self.state.view)
        try:
            self.last_screenshot = write_component_folder(target, self.shown, rgb, flag="screenshot",
                                                          extra={"scene": self.label})
            self.state.message = f"screenshot: {self.last_screenshot}/"
        except Exception as exc:  # noqa: BLE001 - a failed write is shown, the viewer goes on
            self.state.error = f"screenshot failed: {one_line(exc)}"

    # ------------------------------------------------------------------ the session
    def _start_session(self, scene, view, note: str | None = None) -> None:
        """Create the session in the loader thread, in stages the status bar shows (the BVH,
        the kernels, the session); its first frame is the last stage, until a snapshot."""
        progress = Progress("starting the tracer")
        self.state.startup = progress
        settings, make = self.settings, self.make_session
        options = dict(seed=self.seed, max_bounces=self.max_bounces, classification=self.classification,
                       sampler=self.sampler)
        self.worker.submit(("session", note), lambda: make(scene, view, settings, progress, **options))

    def _on_session_created(self, session, note) -> None:
        if self._closed:
            return
        self.session = session
        self.session.start()
        self.state.paused = False
        if self.state.startup is not None:
            self.state.startup.stage("the first frame")
        if note:
            self.state.error = note

    def _session_failed(self, exc) -> None:
        """The tracer thread died: show why and start again on the last scene shown."""
        from ..interactive.session import SessionError

        old, self.session = self.session, None
        try:
            old.stop(timeout=10.0)
        except SessionError:
            pass
        self._switch = None
        scene, view, label, model = self.good
        self._restarts += 1
        if self._restarts > MAX_RESTARTS:
            self.state.error = f"the tracer failed repeatedly ({exc}); not restarted"
            return
        self.scene, self.base_view, self.label, self.model = scene, view, label, model
        self.camera = camera_from_view(self.camera_mode, view, scene_size(model))
        self._sync_scene_state(scene, view, label)
        self._start_session(scene, self.render_view(), note=f"{exc}; restarted on {label}")

    def _switch_to(self, scene, base, label, model) -> None:
        """Render ``scene`` from the camera now: a new session if there is none, else the
        session's scene changes (committed by the first snapshot of it, :meth:`show`)."""
        view = self.render_view()
        if self.session is None:
            self.good = (scene, base, label, model)
            self._start_session(scene, view)
            return
        self._switch = (scene, base, label, model, view)
        self.session.set_scene(scene, view)

    def _sync_scene_state(self, scene, view, label) -> None:
        """The UI state of a new scene; the render size stays if the new view offers it."""
        s = self.state
        s.scene, s.views = label, list(scene.views)
        s.view = view.name if view.name in scene.views else None
        s.moved = False
        old_size = s.resolutions[s.resolution]
        s.resolutions = ui.resolutions_for(view.width, view.height)
        s.resolution = s.resolutions.index(old_size) if old_size in s.resolutions \
            else _size_index(s.resolutions, None)
        s.camera_speed = self.camera.speed
        s.camera_mode = self.camera_mode
        s.ground = is_grounded(scene)

    def _update_session(self, **settings) -> None:
        """Change the session's settings (validated: a UsageError leaves everything as it was)."""
        new = replace(self.settings, **settings).validate()
        if "importance" in settings and new.importance not in ui.IMPORTANCE_CHOICES:
            from ..interactive.importance import check_model

            check_model(new.importance)
        if self.session is not None:
            # Every field, not only the changed ones: Session.update starts from the settings
            # its thread has applied, so two quick updates would otherwise lose the first.
            self.session.update(**{f.name: getattr(new, f.name) for f in fields(new)})
        self.settings = new

    def _send_view(self) -> None:
        from tracer.camera import camera_basis

        view = self.render_view()
        try:
            camera_basis(view)
        except Exception as exc:  # noqa: BLE001 - a degenerate camera is not sent
            self.state.error = one_line(exc)
            return
        if self._switch is not None:  # a scene switch is committed by a snapshot of this view
            self._switch = (*self._switch[:4], view)
        if self.session is not None:
            self.session.set_view(view)

    # ------------------------------------------------------------------ ground and camera mode
    def _ground_wanted(self, model) -> bool:
        return self.ground_setting == "on" or (self.ground_setting == "auto" and is_bare_mesh(model))

    def _mode_wanted(self, model) -> str:
        if self.camera_setting != "auto":
            return self.camera_setting
        return "orbit" if is_bare_mesh(model) else "fly"

    def set_camera_mode(self, mode: str) -> None:
        """Orbit or fly from where the camera is now (the picture does not change)."""
        if mode == self.camera_mode:
            return
        self.camera = camera_from_view(mode, self.render_view(), scene_size(self.model), self.camera.speed)
        self.camera_setting = mode
        self.state.camera_mode = mode

    def set_ground(self, on: bool) -> None:
        """Put the model on the ground plane or take it off (built in the loader thread; the
        camera stays where it is)."""
        self.ground_setting = "on" if on else "off"
        self.state.ground = bool(on)
        model, label = self.model, self.label
        progress = self.state.loading_progress = Progress("ground plane on" if on else "ground plane off")
        self.state.loading = label

        def build():
            progress.stage("building the BVH")
            scene = _grounded(model, on)
            _ = scene.bvh
            return scene

        self.worker.submit(("ground", label), build)

    def _on_ground_built(self, scene, error) -> None:
        if self._newer_load_pending():
            return
        self.state.loading = self.state.loading_progress = None
        if error is not None:
            self.state.error = f"could not change the ground plane: {one_line(error)}"
            return
        self.scene = scene
        self._switch_to(scene, self.base_view, self.label, self.model)

    # ------------------------------------------------------------------ scenes
    def request_scene(self, source: str, view_name: str | None = None) -> None:
        """Load a scene (shipped name or file) in the background; the current one keeps
        running until it has loaded, and stays if loading fails."""
        source = str(source)
        self.state.loading = source
        progress = self.state.loading_progress = Progress(f"loading {source}")
        ground = self.ground_setting
        self.worker.submit(("scene", source, view_name), lambda: load_scene_for_viewer(source, progress, ground))

    def _newer_load_pending(self) -> bool:
        """A newer scene or ground request is on its way: only the last one counts."""
        return self.worker is not None and any(t[0] in ("scene", "ground") for t in self.worker.pending())

    def _on_scene_loaded(self, tag, loaded, error) -> None:
        _, source, view_name = tag
        if self._newer_load_pending():
            return
        self.state.loading = self.state.loading_progress = None
        model, scene = loaded if error is None else (None, None)
        if error is None:
            try:
                base = _first_view(scene, view_name)
            except Exception as exc:  # noqa: BLE001 - shown, the old scene keeps running
                error = exc
        if error is not None:
            self.state.error = f"could not load {source}: {one_line(error)}"
            return
        label = scene.name if source == scene.name else source
        self.scene, self.base_view, self.label, self.model = scene, base, label, model
        self.camera = camera_from_view(self._mode_wanted(model), base, scene_size(model))
        self._sync_scene_state(scene, base, label)
        self.state.error = None
        self._switch_to(scene, base, label, model)

    def poll(self) -> None:
        """Take the loader thread's results: a session created, a scene loaded, a ground built."""
        for result in self.worker.poll():
            kind = result.tag[0]
            if kind == "session":
                if result.error is not None:
                    self.state.startup = None
                    self.state.error = f"could not start the tracer: {one_line(result.error)}"
                else:
                    self._on_session_created(result.value, result.tag[1])
            elif kind == "scene":
                self._on_scene_loaded(result.tag, result.value, result.error)
            elif kind == "ground":
                self._on_ground_built(result.value, result.error)

    # ------------------------------------------------------------------ actions
    # Actions that only set the UI state field of their name.
    _STATE_FIELDS = ("importance_choice", "importance_path", "path", "preset", "pie_source", "tonemap")

    def apply(self, action: ui.Action) -> None:
        """Apply one UI action (see app.viewer.ui.Action); a refused one is shown as the error."""
        from ..errors import UsageError
        from ..interactive.session import SessionError

        try:
            if action.kind in self._STATE_FIELDS:
                setattr(self.state, action.kind, action.value)
                return
            handler = self._ACTIONS.get(action.kind)
            if handler is not None:
                handler(self, action.value)
        except (UsageError, SessionError, ValueError, OSError) as exc:
            self.state.error = one_line(exc)

    def _view_action(self, name) -> None:
        if name in self.scene.views:
            self.base_view = self.scene.views[name]
            self.camera = camera_from_view(self.camera_mode, self.base_view, scene_size(self.model))
            self.state.view, self.state.moved = name, False
            self._send_view()

    def _resolution_action(self, index) -> None:
        self.state.resolution = int(index)
        self._send_view()

    def _settings_action(self, settings: dict) -> None:
        self._update_session(**settings)
        for k, v in settings.items():
            setattr(self.state, k, v)

    def _importance_action(self, importance) -> None:
        self._update_session(importance=importance)
        self.state.importance = importance

    def _auto_exposure_action(self, on) -> None:
        s = self.state
        s.auto_exposure = bool(on)
        if s.auto_exposure:
            self._update_session(exposure=None)
            return
        if self.shown is not None and self.shown.exposure_scale > 0:  # manual from where auto was
            s.exposure = max(ui.EXPOSURE_RANGE[0], min(ui.EXPOSURE_RANGE[1], math.log2(self.shown.exposure_scale)))
        self._update_session(exposure=s.exposure)

    def _exposure_action(self, stops) -> None:
        self.state.exposure = float(stops)
        self._update_session(exposure=self.state.exposure)

    def _pause_action(self, paused) -> None:
        self.state.paused = bool(paused)
        if self.session is not None:
            (self.session.pause if self.state.paused else self.session.resume)()

    def _reset_camera_action(self, _=None) -> None:
        self.camera = camera_from_view(self.camera_mode, self.base_view, scene_size(self.model))
        self.state.moved = False
        self._send_view()

    def _screenshot_action(self, _=None) -> None:
        self.screenshot_requested = True

    def _dismiss_error_action(self, _=None) -> None:
        self.state.error = None

    def _quit_action(self, _=None) -> None:
        self.quit_requested = True

    _ACTIONS = {
        "scene": lambda self, value: self.request_scene(*value),
        "view": _view_action,
        "resolution": _resolution_action,
        "settings": _settings_action,
        "importance": _importance_action,
        "auto_exposure": _auto_exposure_action,
        "exposure": _exposure_action,
        "pause": _pause_action,
        "reset_camera": _reset_camera_action,
        "screenshot": _screenshot_action,
        "camera_mode": lambda self, mode: self.set_camera_mode(mode),
        "ground": lambda self, on: self.set_ground(bool(on)),
        "dismiss_error": _dismiss_error_action,
        "quit": _quit_action,
    }

    # ------------------------------------------------------------------ input
    def handle_input(self, keys: InputState, dt: float) -> bool:
        """One frame's keyboard and mouse: hotkeys, then the camera (``dt`` seconds since the
        last frame). True if the camera moved."""
        keyboard = not keys.keyboard_taken
        self._held = {name for name in CAMERA_KEYS if keyboard and name in keys.keys_down}
        if keyboard:
            for name, request in HOTKEYS.items():
                if name in keys.keys_pressed:
                    self._hotkey(request)
        drag = (0.0, 0.0)
        if self._dragging is not None and not keys.mouse_down[self._dragging]:
            self._dragging = None
        if self._dragging is None and not keys.mouse_taken:
            for button in (0, 1):
                if keys.mouse_clicked[button]:
                    self._dragging = button
                    break
        elif self._dragging is not None:
            drag = (float(keys.mouse_delta[0]), float(keys.mouse_delta[1]))
        scroll = float(keys.wheel) if not keys.mouse_taken else 0.0
        return self._update_camera(dt, drag, scroll, pan=self._dragging == 1)

    def _hotkey(self, request: str) -> None:
        if request == "toggle_ui":
            self.show_ui = not self.show_ui
        elif request == "pause":
            self.apply(ui.Action("pause", not self.state.paused))
        elif request == "camera_mode":
            self.set_camera_mode("fly" if self.camera_mode == "orbit" else "orbit")
        else:
            self.apply(ui.Action(request))

    @property
    def replaying(self) -> bool:
        """A camera path is being replayed (its end not reached yet)."""
        return self.replay is not None and self.replay_t < self.replay.duration

    def _replay_camera(self, dt: float) -> bool:
        """The replayed path's pose ``dt`` seconds on (time runs once a snapshot is on screen:
        the start-up's compile does not eat the path); True if the camera moved."""
        from .camera import FlyCamera

        t0 = self.replay_t
        if self.shown is not None and math.isfinite(dt) and dt > 0:
            self.replay_t = min(t0 + dt, self.replay.duration)
        if not (self.replay_t > t0 and self.replay.moves_between(t0, self.replay_t)):
            return False
        pose = self.replay.view(self.replay_t, *self.render_size, name=self.base_view.name)
        self.camera = FlyCamera.from_view(pose, scene_size(self.model), self.camera.speed)
        self.state.moved = True
        self._send_view()
        return True

    def _update_camera(self, dt: float, drag: tuple[float, float] = (0.0, 0.0), scroll: float = 0.0,
                       pan: bool = False) -> bool:
        """Fly: keys move, a drag of either button looks, the wheel sets the speed. Orbit: keys
        carry the target, a left drag orbits, a right drag pans, the wheel dollies.  While a
        camera path replays, it alone moves the camera."""
        if self.replaying:
            return self._replay_camera(dt)
        cam = self.camera
        moved = cam.move(self._held, dt)
        if hasattr(cam, "target"):
            moved = (cam.pan(*drag) if pan else cam.orbit(*drag)) or moved
            moved = (scroll != 0.0 and cam.dolly(scroll)) or moved
        else:
            moved = cam.look(*drag) or moved
            if scroll:
                self.state.camera_speed = cam.scroll(scroll)
        if moved:
            self.state.moved = True
            self._send_view()
        return moved

    # ------------------------------------------------------------------ closing
    def close(self) -> str | None:
        """Stop the tracer and the loader (a kernel-compiling helper process ends too); returns
        the tracer's error message if its thread had failed (idempotent)."""
        if self._closed:
            return None
        self._closed = True
        from ..interactive.session import SessionError

        error = None
        if self.state.startup is not None:
            self.state.startup.cancel()
        if self.session is not None:
            try:
                self.session.stop()
            except SessionError as exc:
                error = one_line(exc)
            self.session = None
        if self.worker is not None:
            self.worker.close()
            for _ in self.worker.poll():  # a session created meanwhile was never started
                pass
        return error


# ---------------------------------------------------------------------- the loader's jobs

def start_session(scene, view, settings, progress: Progress, *, seed: int, max_bounces: int, classification: str,
                  sampler: str):
    """A Session for the viewer, made in stages that ``progress`` names: the BVH, the
    kernels (compiled on the first run of this source, else loaded from numba's cache, by a
    throwaway frame at 8x8), the session itself. Runs in the loader thread."""
    import subprocess

    from tracer.integrator import Integrator

    from ..interactive.session import Session, Settings
    from . import warm

    progress.stage("building the BVH")
    integrator = Integrator(scene, max_bounces=max_bounces, classification=classification, sampler=sampler)
    if warm.session_kernels_cached() is False:
        # numba's compiler holds the GIL for seconds at a time: compile in a process of its own
        # while this one keeps drawing, then load what it cached (app.viewer.warm).
        progress.stage("compiling kernels in a helper process (the first run only: a minute or more on two "
                       "busy cores)")
        try:
            child = subprocess.Popen(warm.command(settings.policy, max_bounces, classification, sampler),
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except OSError:
            child = None
        if child is not None:
            progress.child = child
            child.wait()
            progress.child = None
        if progress.cancelled:
            raise RuntimeError("the viewer closed while the kernels compiled")
    progress.stage("loading kernels from the cache" if warm.session_kernels_cached() is not False
                   else "compiling kernels (the first run only: a minute or more on two busy cores)")
    tiny = Settings(policy=settings.policy, mode="fps", fps=100.0, importance="equal")
    options = dict(max_bounces=max_bounces, classification=classification, sampler=sampler, integrator=integrator)
    Session(scene, view.with_resolution(8, 8), tiny, **options).step(0.05)
    progress.stage("creating the session")
    return Session(scene, view, settings, seed=seed, **options)


def load_scene_for_viewer(source: str, progress: Progress, ground: str = "auto"):
    """(model, scene to render) loaded in stages for the status bar: the file, the ground
    plane where ``ground`` asks for one (auto: under a bare mesh), then the BVH (built here,
    in the loader thread, so that the tracer's switch to it does not wait for it)."""
    from tracer.scene_file import load_scene

    from .ground import with_ground

    progress.stage("reading the file")
    model = load_scene(source)
    scene = model
    if ground == "on" or (ground == "auto" and is_bare_mesh(model)):
        progress.stage("adding the ground plane")
        scene = with_ground(model)
    progress.stage("building the BVH")
    _ = scene.bvh
    return model, scene


def _first_view(scene, view_name: str | None):
    """The view ``view_name`` of a loaded scene, else its first, else one framing it; raises
    on a degenerate camera."""
    from tracer.camera import camera_basis

    if scene.views:
        name = view_name if view_name in scene.views else next(iter(scene.views))
        base = scene.views[name]
    else:
        from tracer.framing import auto_view

        base = auto_view(scene)
    camera_basis(base)
    return base


# ---------------------------------------------------------------------- helpers

def is_bare_mesh(scene) -> bool:
    """A model loaded from a mesh file (OBJ, glTF) rather than a scene file."""
    return scene.path is not None and str(scene.path).lower().endswith(MESH_SUFFIXES)


def is_grounded(scene) -> bool:
    from .ground import has_ground

    return has_ground(scene)


def _grounded(model, on: bool):
    from .ground import with_ground

    return with_ground(model) if on else model


def _size_index(resolutions, render_size) -> int:
    """The index of ``render_size`` among ``resolutions`` (the nearest in pixels if it is not
    offered); without one, the largest with a side of at most DEFAULT_RENDER_SIDE."""
    if render_size is not None:
        want = tuple(int(v) for v in render_size)
        if want in resolutions:
            return resolutions.index(want)
        return min(range(len(resolutions)),
                   key=lambda i: abs(resolutions[i][0] * resolutions[i][1] - want[0] * want[1]))
    fitting = [i for i, (w, h) in enumerate(resolutions) if max(w, h) <= DEFAULT_RENDER_SIDE]
    return max(fitting, key=lambda i: resolutions[i][0] * resolutions[i][1]) if fitting else 0


def one_line(exc: BaseException) -> str:
    """An exception as one line for the status bar: a user error's message, else its type too."""
    text = " ".join(str(exc).split())
    from ..errors import user_errors

    if isinstance(exc, user_errors()):
        return text or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
