"""The viewer window: glfw (OpenGL 3.3 core) + moderngl + imgui-bundle, and the frame loop.

Threads: every glfw, GL and imgui call happens on the thread that created the
:class:`Viewer` (the main thread). The session traces in its own background thread
(:class:`app.interactive.session.Session`); a :class:`~app.viewer.worker.Worker` thread loads scenes
and creates sessions. The window never waits for the tracer: each frame it takes the
latest snapshot and uploads the component textures only when the snapshot changed.

Per window frame (:meth:`Viewer.step`): poll events -> results of the loader -> latest
snapshot (re-upload if new) -> imgui panels laid out by ``ui.layout`` -> keys and mouse from
imgui's state (hotkeys, the orbit or fly camera; ``session.set_view`` on any change) ->
actions applied -> composite (app.viewer.composite, the one shared shader, filtered) letterboxed
into the image area -> imgui draw data -> optional screenshot read-back -> swap -> sleep (in
``glfwWaitEventsTimeout``) until the next frame. The redraw rate is capped (``ui_fps``, 30
by default) because Mesa's llvmpipe draws on the same CPU cores the tracer uses; while the
tracer starts, paused or converged it is 10 Hz. A 0x0 framebuffer (minimised) draws nothing
and polls at 10 Hz. A window destroyed from outside ends the loop (:class:`XErrors`).
"""
from __future__ import annotations

import ctypes
import math
import os
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from . import pie, ui
from .camera import CAMERA_MODES, camera_from_view, scene_size
from .worker import Progress, Worker

BACKGROUND = (0.12, 0.12, 0.12)
MINIMISED_PERIOD = 0.1
CONVERGED_PERIOD = 0.1  # nothing changes once a quality target is reached: redraw at 10 Hz
DEFAULT_RENDER_SIDE = 256  # the default render size: the largest offered with a side <= this
GROUND_SETTINGS = ("auto", "on", "off")
MESH_SUFFIXES = (".obj", ".gltf", ".glb")

HEADLESS_HINT = ("the viewer needs a window; headless, `pic render --scene S --out DIR` renders the "
                 "components to EXR/PNG and `pic bench --scene S --out DIR` compares the policies")


def _key_tables(imgui) -> tuple[dict, dict]:
    """(camera key name -> imgui key, imgui key -> hotkey request). imgui's glfw backend
    names keys by the keyboard layout's letters."""
    k = imgui.Key
    camera = {"W": k.w, "A": k.a, "S": k.s, "D": k.d, "Q": k.q, "E": k.e}
    hotkeys = {k.p: "screenshot", k.f12: "screenshot", k.r: "reset_camera", k.space: "pause",
               k.tab: "toggle_ui", k.escape: "quit", k.o: "camera_mode"}
    return camera, hotkeys


class NoDisplay(RuntimeError):
    """No window can be opened (no display, glfw or OpenGL 3.3 unavailable): one line."""


def display_problem() -> str | None:
    """Why no window can be opened before trying (None: a display is named)."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd")):
        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    return None


_glfw_errors: list[str] = []


def _on_glfw_error(code, description) -> None:
    text = description.decode(errors="replace") if isinstance(description, bytes) else str(description)
    _glfw_errors.append(" ".join(text.split()))
    del _glfw_errors[:-5]


def release_current_egl_context() -> bool:
    """Make a current EGL context of this thread (a headless moderngl context, e.g. from
    ``app.viewer.composite.create_headless_context`` or the bench) not current; True if there
    was one.

    Mesa refuses to make a GLX context current on a thread that has a current EGL context,
    and Xlib's default error handler then ends the process. moderngl's ``with ctx:`` makes
    the headless context current again. Does nothing when libEGL is not loaded."""
    try:
        egl = ctypes.CDLL("libEGL.so.1", mode=getattr(os, "RTLD_NOLOAD", 0) | ctypes.RTLD_GLOBAL)
    except OSError:
        return False
    egl.eglGetCurrentContext.restype = ctypes.c_void_p
    egl.eglGetCurrentDisplay.restype = ctypes.c_void_p
    egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
    egl.eglMakeCurrent.restype = ctypes.c_uint
    if not egl.eglGetCurrentContext():
        return False
    return bool(egl.eglMakeCurrent(egl.eglGetCurrentDisplay(), None, None, None))


class _XErrorEvent(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("display", ctypes.c_void_p), ("resourceid", ctypes.c_ulong),
                ("serial", ctypes.c_ulong), ("error_code", ctypes.c_ubyte), ("request_code", ctypes.c_ubyte),
                ("minor_code", ctypes.c_ubyte)]


_X_ERROR_HANDLER = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(_XErrorEvent))
_X_BAD_WINDOW, _X_BAD_DRAWABLE, _X_FIRST_EXTENSION_ERROR = 3, 9, 128


class XErrors:
    """Xlib's default error handler prints the error and ends the process with status 1. A
    window destroyed from outside (``xdotool windowclose``, a window manager's force close)
    then ends the viewer inside the next glfw or GL call on it (BadWindow, BadDrawable), and
    the ``--record`` CSV is never written. This handler counts X errors instead; on a window
    or drawable error it asks the X server, over a connection of its own (an error handler
    may not use the display that failed), whether each watched window still exists, and
    calls the callback of one that is gone.

    The call that failed still returns into its caller: Mesa's software rasteriser, whose
    geometry request on a destroyed drawable leaves its sizes unset, then corrupts the heap
    (seen as a later abort in free()). A program that must survive that (``pic view``) ends
    the process from the callback; a viewer without one only stops drawing. Installed once
    per process (glfw and Mesa restore the previous handler after their own)."""

    count = 0
    last: tuple[int, int, int] | None = None  # (error code, request code, resource id)
    watched: dict = {}  # X window id -> callback()
    _handler = None
    _xlib = None
    _probe = None  # a second Display*
    _probing = False

    @classmethod
    def install(cls) -> bool:
        if cls._handler is not None:
            return True
        try:
            xlib = ctypes.CDLL("libX11.so.6")
        except OSError:
            return False
        xlib.XSetErrorHandler.argtypes = [_X_ERROR_HANDLER]
        xlib.XSetErrorHandler.restype = ctypes.c_void_p
        xlib.XOpenDisplay.argtypes = [ctypes.c_char_p]
        xlib.XOpenDisplay.restype = ctypes.c_void_p
        xlib.XGetWindowAttributes.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_void_p]
        xlib.XGetWindowAttributes.restype = ctypes.c_int
        cls._xlib = xlib
        cls._handler = _X_ERROR_HANDLER(cls._on_error)  # kept: Xlib holds only the pointer
        xlib.XSetErrorHandler(cls._handler)
        cls._probe = xlib.XOpenDisplay(None)
        return True

    @classmethod
    def _on_error(cls, display, event) -> int:
        e = event.contents
        if cls._probing:  # the probe's own BadWindow: the answer, not news
            return 0
        cls.count += 1
        cls.last = (int(e.error_code), int(e.request_code), int(e.resourceid))
        if e.error_code in (_X_BAD_WINDOW, _X_BAD_DRAWABLE) or e.error_code >= _X_FIRST_EXTENSION_ERROR:
            for xid, callback in list(cls.watched.items()):
                if not cls.exists(xid):
                    cls.watched.pop(xid, None)
                    try:
                        callback()
                    except Exception:  # noqa: BLE001 - nothing may unwind through Xlib
                        pass
        return 0

    @classmethod
    def exists(cls, xid: int) -> bool:
        """Whether X window ``xid`` exists (True when that cannot be asked)."""
        if cls._probe is None or not xid:
            return True
        attributes = ctypes.create_string_buffer(512)  # XWindowAttributes is 136 bytes on LP64
        cls._probing = True
        try:
            return bool(cls._xlib.XGetWindowAttributes(ctypes.c_void_p(cls._probe), int(xid), attributes))
        finally:
            cls._probing = False

    @classmethod
    def watch(cls, glfw, window, callback) -> int | None:
        """Call ``callback()`` when the X window behind ``window`` is found destroyed; returns
        its X id (None where glfw is not on X11 or the handler is not installed)."""
        if cls._handler is None or not hasattr(glfw, "get_x11_window"):
            return None
        try:
            xid = int(glfw.get_x11_window(window))
        except Exception:  # noqa: BLE001 - not an X11 window
            return None
        if xid:
            cls.watched[xid] = callback
        return xid or None


def open_window(width: int, height: int, title: str, *, visible: bool = True):
    """A glfw window with a current OpenGL 3.3 core, forward-compatible context.
    Raises NoDisplay with a one-line reason."""
    problem = display_problem()
    if problem:
        raise NoDisplay(problem)
    try:
        import glfw
    except Exception as exc:  # noqa: BLE001 - the glfw library itself may be missing
        raise NoDisplay(f"glfw is unavailable ({exc})") from exc
    glfw.set_error_callback(_on_glfw_error)
    _glfw_errors.clear()
    if os.environ.get("DISPLAY") and hasattr(glfw, "PLATFORM_X11"):
        # X11 (also XWayland) where there is one: moderngl and imgui's GL loader find a GLX
        # context there; a Wayland-only session gets glfw's default platform and EGL.
        glfw.init_hint(glfw.PLATFORM, glfw.PLATFORM_X11)
    if not glfw.init():
        reason = _glfw_errors[-1] if _glfw_errors else "glfw.init() failed"
        raise NoDisplay(f"cannot open the display ({reason})")
    if os.environ.get("DISPLAY"):
        XErrors.install()
    glfw.default_window_hints()
    release_current_egl_context()
    glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
    glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
    glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
    glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
    glfw.window_hint(glfw.VISIBLE, bool(visible))
    window = glfw.create_window(int(width), int(height), title, None, None)
    if not window:
        reason = _glfw_errors[-1] if _glfw_errors else "no OpenGL 3.3 core context"
        raise NoDisplay(f"cannot create an OpenGL 3.3 window ({reason})")
    glfw.make_context_current(window)
    return window


def _gl_context(moderngl):
    """moderngl on the window's current context (GLX on X11, EGL on Wayland)."""
    try:
        return moderngl.create_context(require=330)
    except Exception as exc:  # noqa: BLE001 - glcontext raises a bare Exception
        if not os.environ.get("WAYLAND_DISPLAY"):
            raise NoDisplay(f"no OpenGL 3.3 context in the window ({' '.join(str(exc).split())})") from exc
        try:
            return moderngl.create_context(require=330, backend="egl")
        except Exception as exc2:  # noqa: BLE001
            raise NoDisplay(f"no OpenGL 3.3 context in the window ({' '.join(str(exc2).split())})") from exc2


class Viewer:
    """The window, its GL objects, the session and the UI state.

    Several viewers may exist in one process (tests): each frame makes its own GL, imgui
    and implot contexts current, and glfw is terminated with the last window.

    scene, view : what to show first (``view`` at its own resolution: the base the render
        sizes scale; ``render_size`` picks one of them, default the largest with a side of
        at most 256 pixels).
    settings : app.interactive.session.Settings of the session.
    ui_fps : the cap of the redraw rate.
    visible : False opens a hidden window (tests); it renders and reads back the same.
    recorder : an app.viewer.record.Recorder, given a row per snapshot shown.
    screenshot_dir : where screenshots go (default ``screenshot.default_screenshot_dir()``).
    on_window_lost : called with the viewer when its window is destroyed from outside, possibly
        from inside the X error handler (:class:`XErrors`); without it the frame loop ends.
    ground : "auto" (a ground plane under a bare mesh, none in a scene file), "on" or "off"
        (app.viewer.ground); camera_mode : "auto" (orbit a bare mesh, fly through a scene
        file), "orbit" or "fly" (app.viewer.camera). The panel toggles both.
    """

    def __init__(self, scene, view, settings=None, *, scene_label: str | None = None,
                 render_size: tuple[int, int] | None = None, window_size: tuple[int, int] = (1280, 800),
                 visible: bool = True, ui_fps: float = 30.0, seed: int = 0, max_bounces: int = 4,
                 classification: str = "pure", screenshot_dir: Path | str | None = None, recorder=None,
                 scenes: list[str] | None = None, sampler: str = "sobol", on_window_lost=None,
                 ground: str = "auto", camera_mode: str = "auto"):
        import glfw
        import moderngl
        from imgui_bundle import imgui, implot

        from .composite import Compositor
        from ..interactive.session import Settings

        self._glfw = glfw
        self._imgui = imgui
        self._implot = implot
        self.settings = (settings or Settings()).validate()
        if ground not in GROUND_SETTINGS or camera_mode not in ("auto", *CAMERA_MODES):
            raise ValueError(f"ground {ground!r} / camera {camera_mode!r}: expected {', '.join(GROUND_SETTINGS)} / "
                             f"auto, {', '.join(CAMERA_MODES)}")
        self.ground_setting, self.camera_setting = ground, camera_mode
        self.seed, self.max_bounces, self.classification = seed, max_bounces, classification
        self.sampler = sampler
        self.ui_fps = float(ui_fps) if ui_fps and math.isfinite(ui_fps) and ui_fps > 0 else 30.0
        if screenshot_dir is None:
            from .screenshot import default_screenshot_dir

            screenshot_dir = default_screenshot_dir()
        self.screenshot_dir = Path(screenshot_dir).expanduser().absolute()
        self.recorder = recorder
        self._closed = False
        self.window_lost = False  # destroyed from outside (XErrors)
        self.on_window_lost = on_window_lost
        self._x_errors_seen = XErrors.count
        self._xid = None
        self.ctx = None
        self.session = None
        self.worker = None
        self.window = None
        self._imgui_ready = False
        self.compositor = None
        try:
            label = scene_label or scene.name
            self.window = open_window(*window_size, f"pic view - {label}", visible=visible)
            Viewer._open_windows += 1
            self._addr = ctypes.cast(self.window, ctypes.c_void_p).value
            self._xid = XErrors.watch(glfw, self.window, self._on_window_lost)
            glfw.swap_interval(1 if visible else 0)
            self.ctx = _gl_context(moderngl)
            self.ctx.gc_mode = "context_gc"
            # Input goes to imgui only (its glfw backend installs the callbacks); the camera and
            # the hotkeys read imgui's state once per frame, after the panels (_input).
            self._imgui_context = imgui.create_context()
            self._implot_context = implot.create_context()
            self._activate()  # create_context makes the new one current only if none is
            imgui.get_io().set_ini_filename(None)  # no imgui.ini in the working directory
            imgui.style_colors_dark()
            imgui.backends.glfw_init_for_opengl(self._addr, True)
            imgui.backends.opengl3_init("#version 330")
            self._imgui_ready = True
            self.compositor = Compositor(self.ctx)
        except BaseException:
            self.close()
            raise

        # input state
        self._held: set[str] = set()
        self._dragging: int | None = None  # the mouse button of a drag that began over the image
        self._requests: list[str] = []
        self.show_ui = True
        self.layout: ui.Layout | None = None  # of the last frame drawn
        # frame state
        self.window_frame = 0
        self.shown_count = 0  # snapshots shown
        self.shown = None  # the snapshot on screen
        self.last_rgb = None  # the last screenshot read-back
        self.last_screenshot: Path | None = None
        self._t_open = glfw.get_time()
        self._t_last = self._t_open
        self._ui_ms = 0.0
        self._restarts = 0
        self._switch = None  # (scene, view, label, model, render view) set on the session, not yet shown
        # scene state: ``model`` as loaded, ``scene`` the one rendered (the model on a ground or not)
        self.model = scene
        scene = self._grounded(scene, self._ground_wanted(scene))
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
                                resolution=self._size_index(resolutions, render_size),
                                policy=self.settings.policy, mode=self.settings.mode, fps=self.settings.fps,
                                target=self.settings.target, importance=self.settings.importance,
                                auto_exposure=self.settings.exposure is None,
                                exposure=self.settings.exposure or 0.0, camera_speed=self.camera.speed,
                                ground=is_grounded(scene), camera_mode=self._camera_mode_name())
        if self.state.importance not in ui.IMPORTANCE_CHOICES:
            self.state.importance_path = self.state.importance
            self.state.importance_choice = "file"
        else:
            self.state.importance_choice = self.state.importance
        self.worker = Worker()
        self._start_session(scene, self.render_view())

    _open_windows = 0

    def _activate(self) -> None:
        """Make this viewer's GL, imgui and implot contexts current."""
        release_current_egl_context()  # a headless context made current meanwhile (tests, the bench)
        self._glfw.make_context_current(self.window)
        if getattr(self, "_imgui_context", None) is not None:
            self._imgui.set_current_context(self._imgui_context)
        if getattr(self, "_implot_context", None) is not None:
            self._implot.set_current_context(self._implot_context)

    # ------------------------------------------------------------------ geometry
    @staticmethod
    def _size_index(resolutions, render_size) -> int:
        if render_size is not None:
            want = tuple(int(v) for v in render_size)
            if want in resolutions:
                return resolutions.index(want)
            return min(range(len(resolutions)),
                       key=lambda i: abs(resolutions[i][0] * resolutions[i][1] - want[0] * want[1]))
        fitting = [i for i, (w, h) in enumerate(resolutions) if max(w, h) <= DEFAULT_RENDER_SIDE]
        return max(fitting, key=lambda i: resolutions[i][0] * resolutions[i][1]) if fitting else 0

    @property
    def render_size(self) -> tuple[int, int]:
        return self.state.resolutions[self.state.resolution]

    def render_view(self):
        """The camera's current view at the render size."""
        return self.camera.view(self.base_view, *self.render_size)

    def framebuffer_size(self) -> tuple[int, int]:
        return tuple(self._glfw.get_framebuffer_size(self.window))

    # ------------------------------------------------------------------ session
    def _start_session(self, scene, view, note: str | None = None) -> None:
        """Create the session in the loader thread, in stages the status bar shows (the BVH,
        the kernels, the session); its first frame is the last stage, until a snapshot."""
        progress = Progress("starting the tracer")
        self.state.startup = progress
        settings, seed = self.settings, self.seed
        options = dict(max_bounces=self.max_bounces, classification=self.classification)
        sampler = self.sampler
        self.worker.submit(("session", note), lambda: start_session(scene, view, settings, progress, seed=seed,
                                                                      sampler=sampler, **options))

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
        if self._restarts > 3:
            self.state.error = f"the tracer failed repeatedly ({exc}); not restarted"
            return
        self.scene, self.base_view, self.label, self.model = scene, view, label, model
        self.camera = camera_from_view(self._camera_mode_name(), view, scene_size(model))
        self._sync_scene_state(scene, view, label)
        self._start_session(scene, self.render_view(), note=f"{exc}; restarted on {label}")

    def _sync_scene_state(self, scene, view, label) -> None:
        """The UI state of a new scene; the render size stays if the new view offers it."""
        s = self.state
        s.scene, s.views = label, list(scene.views)
        s.view = view.name if view.name in scene.views else None
        s.moved = False
        old_size = s.resolutions[s.resolution]
        s.resolutions = ui.resolutions_for(view.width, view.height)
        s.resolution = s.resolutions.index(old_size) if old_size in s.resolutions \
            else self._size_index(s.resolutions, None)
        s.camera_speed = self.camera.speed
        s.camera_mode = self._camera_mode_name()
        s.ground = is_grounded(scene)
        self._glfw.set_window_title(self.window, f"pic view - {label}")

    # ------------------------------------------------------------------ ground and camera mode
    def _ground_wanted(self, model) -> bool:
        return self.ground_setting == "on" or (self.ground_setting == "auto" and is_bare_mesh(model))

    def _mode_wanted(self, model) -> str:
        if self.camera_setting != "auto":
            return self.camera_setting
        return "orbit" if is_bare_mesh(model) else "fly"

    def _camera_mode_name(self) -> str:
        return "orbit" if hasattr(self.camera, "target") else "fly"

    @staticmethod
    def _grounded(model, on: bool):
        from .ground import with_ground

        return with_ground(model) if on else model

    def set_camera_mode(self, mode: str) -> None:
        """Orbit or fly from where the camera is now (the picture does not change)."""
        if mode == self._camera_mode_name():
            return
        self.camera = camera_from_view(mode, self.render_view(), scene_size(self.model), self.camera.speed)
        self.camera_setting = mode
        self.state.camera_mode = mode

    def set_ground(self, on: bool) -> None:
        """Put the model on the ground plane or take it off (built in the loader thread; the
        camera stays where it is)."""
        self.ground_setting = "on" if on else "off"
        self.state.ground = bool(on)
        model, base, label = self.model, self.base_view, self.label
        progress = self.state.loading_progress = Progress("ground plane on" if on else "ground plane off")
        self.state.loading = label

        def build():
            progress.stage("building the BVH")
            scene = self._grounded(model, on)
            _ = scene.bvh
            return scene

        self.worker.submit(("ground", label), build)

    def _on_ground_built(self, scene, error) -> None:
        if self.worker is not None and any(t[0] in ("scene", "ground") for t in self.worker.pending()):
            return
        self.state.loading = self.state.loading_progress = None
        if error is not None:
            self.state.error = f"could not change the ground plane: {_one_line(error)}"
            return
        self.scene = scene
        view = self.render_view()
        if self.session is None:
            self.good = (scene, self.base_view, self.label, self.model)
            self._start_session(scene, view)
            return
        self._switch = (scene, self.base_view, self.label, self.model, view)
        self.session.set_scene(scene, view)

    # ------------------------------------------------------------------ scenes
    def request_scene(self, source: str, view_name: str | None = None) -> None:
        """Load a scene (shipped name or file) in the background; the current one keeps
        running until it has loaded, and stays if loading fails."""
        source = str(source)
        self.state.loading = source
        progress = self.state.loading_progress = Progress(f"loading {source}")
        ground = self.ground_setting
        self.worker.submit(("scene", source, view_name), lambda: load_scene_for_viewer(source, progress, ground))

    def _on_scene_loaded(self, tag, loaded, error) -> None:
        _, source, view_name = tag
        if self.worker is not None and any(t[0] in ("scene", "ground") for t in self.worker.pending()):
            return  # a newer request is on its way: only the last one counts
        self.state.loading = self.state.loading_progress = None
        model, scene = loaded if error is None else (None, None)
        if error is None:
            try:
                from tracer.camera import camera_basis

                if scene.views:
                    name = view_name if view_name in scene.views else next(iter(scene.views))
                    base = scene.views[name]
                else:
                    from tracer.framing import auto_view

                    base = auto_view(scene)
                camera_basis(base)
            except Exception as exc:  # noqa: BLE001 - shown, the old scene keeps running
                error = exc
        if error is not None:
            self.state.error = f"could not load {source}: {_one_line(error)}"
            return
        label = scene.name if source == scene.name else source
        self.scene, self.base_view, self.label, self.model = scene, base, label, model
        self.camera = camera_from_view(self._mode_wanted(model), base, scene_size(model))
        self._sync_scene_state(scene, base, label)
        view = self.render_view()
        self.state.error = None
        if self.session is None:
            self.good = (scene, base, label, model)
            self._start_session(scene, view)
            return
        self._switch = (scene, base, label, model, view)
        self.session.set_scene(scene, view)

    def _poll_worker(self) -> None:
        for result in self.worker.poll():
            kind = result.tag[0]
            if kind == "session":
                if result.error is not None:
                    self.state.startup = None
                    self.state.error = f"could not start the tracer: {_one_line(result.error)}"
                else:
                    self._on_session_created(result.value, result.tag[1])
            elif kind == "scene":
                self._on_scene_loaded(result.tag, result.value, result.error)
            elif kind == "ground":
                self._on_ground_built(result.value, result.error)

    # ------------------------------------------------------------------ actions
    def apply(self, action: ui.Action) -> None:
        """Apply one UI action (see app.viewer.ui.Action)."""
        from ..errors import UsageError
        from ..interactive.session import SessionError

        s, kind, value = self.state, action.kind, action.value
        try:
            if kind == "scene":
                self.request_scene(*value)
            elif kind == "view":
                if value in self.scene.views:
                    self.base_view = self.scene.views[value]
                    self.camera = camera_from_view(self._camera_mode_name(), self.base_view, scene_size(self.model))
                    s.view, s.moved = value, False
                    self._send_view()
            elif kind == "resolution":
                s.resolution = int(value)
                self._send_view()
            elif kind == "settings":
                self._update_session(**value)
                for k, v in value.items():
                    setattr(s, k, v)
            elif kind == "importance":
                self._update_session(importance=value)
                s.importance = value
            elif kind == "importance_choice":
                s.importance_choice = value
            elif kind == "importance_path":
                s.importance_path = value
            elif kind == "path":
                s.path = value
            elif kind == "preset":
                s.preset = value
            elif kind == "pie_source":
                s.pie_source = value
            elif kind == "tonemap":
                s.tonemap = value
            elif kind == "auto_exposure":
                s.auto_exposure = bool(value)
                if s.auto_exposure:
                    self._update_session(exposure=None)
                else:
                    shown = self.shown
                    if shown is not None and shown.exposure_scale > 0:
                        s.exposure = max(ui.EXPOSURE_RANGE[0], min(ui.EXPOSURE_RANGE[1],
                                                                   math.log2(shown.exposure_scale)))
                    self._update_session(exposure=s.exposure)
            elif kind == "exposure":
                s.exposure = float(value)
                self._update_session(exposure=s.exposure)
            elif kind == "pause":
                s.paused = bool(value)
                if self.session is not None:
                    (self.session.pause if s.paused else self.session.resume)()
            elif kind == "reset_camera":
                self.camera = camera_from_view(self._camera_mode_name(), self.base_view, scene_size(self.model))
                s.moved = False
                self._send_view()
            elif kind == "screenshot":
                self._requests.append("screenshot")
            elif kind == "camera_mode":
                self.set_camera_mode(value)
            elif kind == "ground":
                self.set_ground(bool(value))
            elif kind == "dismiss_error":
                s.error = None
            elif kind == "quit":
                self._glfw.set_window_should_close(self.window, True)
        except (UsageError, SessionError, ValueError, OSError) as exc:
            s.error = _one_line(exc)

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
            self.state.error = _one_line(exc)
            return
        if self._switch is not None:  # a scene switch is committed by a snapshot of this view
            self._switch = (*self._switch[:4], view)
        if self.session is not None:
            self.session.set_view(view)

    # ------------------------------------------------------------------ input
    def keyboard_is_imguis(self) -> bool:
        """Whether keys belong to imgui now: a text field or another widget is active, imgui
        asks for the keyboard, or a popup (a combo's list) is open. Hotkeys and camera keys
        never act then, also in the frame right after the click that opened the popup or
        focused the field (imgui processes a click and the keys after it in separate frames)."""
        imgui = self._imgui
        io = imgui.get_io()
        popup = imgui.is_popup_open("", imgui.PopupFlags_.any_popup_id | imgui.PopupFlags_.any_popup_level)
        return bool(io.want_text_input or io.want_capture_keyboard or imgui.is_any_item_active() or popup)

    def _input(self, dt: float) -> None:
        """This frame's keys and mouse from imgui's state (called after the panels, before
        imgui.render(), so that a click on a widget has made it active already)."""
        imgui = self._imgui
        io = imgui.get_io()
        popup = imgui.is_popup_open("", imgui.PopupFlags_.any_popup_id | imgui.PopupFlags_.any_popup_level)
        if popup and imgui.is_key_pressed(imgui.Key.escape, False):
            imgui.internal.close_popups_except_modals()  # Esc closes a combo's list (imgui's nav is off)
        keyboard = not (popup or self.keyboard_is_imguis())  # the popup as it was when the key came
        camera_keys, hotkeys = _key_tables(imgui)
        self._held = {name for name, key in camera_keys.items() if keyboard and imgui.is_key_down(key)}
        if keyboard:
            for key, request in hotkeys.items():
                if imgui.is_key_pressed(key, False):
                    self._hotkey(request)
        drag = (0.0, 0.0)
        if self._dragging is not None and not imgui.is_mouse_down(self._dragging):
            self._dragging = None
        if self._dragging is None and not io.want_capture_mouse:
            for button in (0, 1):
                if imgui.is_mouse_clicked(button):
                    self._dragging = button
                    break
        elif self._dragging is not None:
            drag = (float(io.mouse_delta.x), float(io.mouse_delta.y))
        scroll = float(io.mouse_wheel) if not io.want_capture_mouse else 0.0
        self._update_camera(dt, drag, scroll, pan=self._dragging == 1)

    def _hotkey(self, request: str) -> None:
        if request == "screenshot":
            self._requests.append("screenshot")
        elif request == "toggle_ui":
            self.show_ui = not self.show_ui
        elif request == "quit":
            self._glfw.set_window_should_close(self.window, True)
        elif request == "pause":
            self.apply(ui.Action("pause", not self.state.paused))
        elif request == "camera_mode":
            self.set_camera_mode("fly" if self._camera_mode_name() == "orbit" else "orbit")
        else:
            self.apply(ui.Action(request))

    def _update_camera(self, dt: float, drag: tuple[float, float] = (0.0, 0.0), scroll: float = 0.0,
                       pan: bool = False) -> bool:
        """Fly: keys move, a drag of either button looks, the wheel sets the speed. Orbit: keys
        carry the target, a left drag orbits, a right drag pans, the wheel dollies."""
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

    # ------------------------------------------------------------------ the frame
    def _latest_snapshot(self):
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

    def _show(self, snap) -> None:
        """Upload a new snapshot's components (the only texture uploads)."""
        from tracer.estimators import COMPONENTS

        self.state.startup = None

        for c in COMPONENTS:
            if c in snap.components and c in snap.mean:
                self.compositor.upload(c, snap.mean[c])
            else:
                self.compositor.clear(c)
        self.shown = snap
        self.shown_count += 1
        if self._switch is not None and snap.view is self._switch[4]:
            self.good = self._switch[:4]
            self._switch = None
        self._restarts = 0 if snap.frame > 1 else self._restarts

    def exposure_stops(self) -> float:
        from .composite import MAX_EXPOSURE_STOPS

        if self.state.auto_exposure:
            scale = self.shown.exposure_scale if self.shown is not None else 1.0
            stops = math.log2(scale) if scale > 0 and math.isfinite(scale) else 0.0
        else:
            stops = self.state.exposure
        return max(-MAX_EXPOSURE_STOPS, min(MAX_EXPOSURE_STOPS, stops))

    def image_viewport(self, framebuffer=None, window=None) -> tuple[int, int, int, int]:
        """Where the image is drawn, in framebuffer pixels with GL's bottom-left origin: the
        layout's image area (clear of the panels), letterboxed, never stretched."""
        from .composite import letterbox

        size = self.compositor.size
        if size is None:
            return (0, 0, 0, 0)
        fb_w, fb_h = framebuffer or self.framebuffer_size()
        win_w, win_h = window or self._glfw.get_window_size(self.window)
        where = ui.layout(win_w, win_h, self.show_ui, self.state.pie_height, self.state.status_height)
        sx, sy = (fb_w / win_w, fb_h / win_h) if win_w > 0 and win_h > 0 else (1.0, 1.0)
        ax, ay, aw, ah = where.image_area
        x0, y_top = round(ax * sx), round(ay * sy)
        w, h = round(aw * sx), round(ah * sy)
        lx, ly, lw, lh = letterbox(size[0], size[1], w, h)
        return (x0 + lx, fb_h - (y_top + h) + ly, lw, lh)

    def _window_gone(self) -> bool:
        """True once the window was destroyed from outside (:class:`XErrors`): the frame loop
        then ends as if the user had closed it, and nothing more is drawn into it."""
        if not self.window_lost and XErrors.count != self._x_errors_seen:
            self._x_errors_seen = XErrors.count
            if not XErrors.exists(self._xid):
                self._on_window_lost()
        return self.window_lost

    def _on_window_lost(self) -> None:
        """Called from the X error handler, or by :meth:`_window_gone`, once."""
        if self.window_lost:
            return
        self.window_lost = True
        if self.on_window_lost is not None:
            self.on_window_lost(self)

    def step(self, capture=False) -> bool:
        """One window frame; False once the window should close. ``capture`` (a bool or a
        callable asked after the snapshot is taken) reads the frame back into ``last_rgb``."""
        glfw, imgui = self._glfw, self._imgui
        self._activate()
        t0 = glfw.get_time()
        glfw.poll_events()
        if self._window_gone() or glfw.window_should_close(self.window):
            return False
        dt, self._t_last = t0 - self._t_last, t0
        self.window_frame += 1
        self._poll_worker()
        snap = self._latest_snapshot()
        fb_w, fb_h = self.framebuffer_size()
        win_w, win_h = self._glfw.get_window_size(self.window)
        if self._window_gone():  # the sizes glfw just read are garbage then
            return False
        if fb_w <= 0 or fb_h <= 0:  # minimised: draw nothing, upload nothing
            self._pace(t0, MINIMISED_PERIOD)
            return True
        if snap is not None:
            self._show(snap)
        want = capture() if callable(capture) else bool(capture)
        self._draw(fb_w, fb_h, win_w, win_h, dt)
        if want or "screenshot" in self._requests:
            rgb = self.read_pixels()
            self.last_rgb = rgb if want else self.last_rgb
            if "screenshot" in self._requests:
                self._requests = [r for r in self._requests if r != "screenshot"]
                self._write_screenshot(rgb)
        glfw.swap_buffers(self.window)
        self._collect()
        self._ui_ms = 1e3 * (glfw.get_time() - t0)
        self.state.ui_frame_ms = self._ui_ms
        if snap is not None and self.recorder is not None:
            self.recorder.add(snap, window_frame=self.window_frame, wall_s=t0 - self._t_open, ui_ms=self._ui_ms,
                              camera=self._camera_mode_name())
        if self._window_gone():
            return False
        # Idle (10 Hz): nothing changes, or the tracer is starting (its compile needs the cores).
        idle = self.shown is None or self.shown.converged or self.state.paused
        self._pace(t0, CONVERGED_PERIOD if idle else 1.0 / self.ui_fps)
        return True

    def _draw(self, fb_w: int, fb_h: int, win_w: int, win_h: int, dt: float) -> None:
        from .composite import preset_weights

        imgui, ctx, state = self._imgui, self.ctx, self.state
        imgui.backends.opengl3_new_frame()
        imgui.backends.glfw_new_frame()
        imgui.new_frame()
        if not state.status_height:
            state.status_height = ui.status_height()
        actions: list[ui.Action] = []
        state.panel_rects = []
        state.status = ui.status_text(state, self.shown)
        self.layout = ui.layout(win_w, win_h, self.show_ui, state.pie_height, state.status_height)
        if self.show_ui:
            actions += ui.panel(state, self.shown, self.layout)
            actions += ui.allocation_overlay(state, self.shown, self.layout)
            actions += ui.status_bar(state, self.layout)
        else:
            state.pie_geometry = None
        self._input(dt)
        imgui.render()
        for action in actions:
            self.apply(action)
        ctx.screen.use()
        ctx.viewport = (0, 0, fb_w, fb_h)
        ctx.clear(*BACKGROUND)
        if self.compositor.size is not None:
            self.compositor.draw(preset_weights(state.preset), self.exposure_stops(), state.tonemap,
                                 self.image_viewport((fb_w, fb_h), (win_w, win_h)), filtering="linear")
        imgui.backends.opengl3_render_draw_data(imgui.get_draw_data())

    def _collect(self) -> None:
        """``ctx.gc()`` without its failure on objects released before they were dropped:
        in context_gc mode moderngl queues the released (invalid) handle too, and gc()
        then raises AttributeError on it (moderngl 5.13). The Compositor releases its
        textures explicitly when a component disappears or the size changes."""
        objects = self.ctx.objects
        while objects:
            obj = objects.popleft()
            if hasattr(obj, "release"):
                obj.release()

    def pie_geometry_pixels(self) -> pie.Geometry | None:
        """Where the pie was drawn last frame, in framebuffer pixels (row 0 at the top)."""
        g = self.state.pie_geometry
        if g is None:
            return None
        win_w, win_h = self._glfw.get_window_size(self.window)
        fb_w, fb_h = self.framebuffer_size()
        sx = fb_w / win_w if win_w else 1.0
        sy = fb_h / win_h if win_h else 1.0
        return pie.Geometry(g.cx * sx, g.cy * sy, g.radius * sx)

    def read_pixels(self) -> np.ndarray:
        """(H, W, 3) uint8 of the frame drawn (before the swap), row 0 at the top."""
        fb_w, fb_h = self.framebuffer_size()
        data = self.ctx.screen.read(viewport=(0, 0, fb_w, fb_h), components=3, alignment=1)
        _ = self.ctx.error  # the read leaves a spurious GL_INVALID_OPERATION pending (STACK-NOTES)
        return np.frombuffer(data, np.uint8).reshape(fb_h, fb_w, 3)[::-1].copy()

    def _write_screenshot(self, rgb) -> None:
        from .screenshot import next_screenshot_folder, write_component_folder

        if self.shown is None:
            self.state.message = "screenshot: no frame to save yet"
            return
        target = next_screenshot_folder(self.screenshot_dir, self.label, self.state.view)
        try:
            self.last_screenshot = write_component_folder(target, self.shown, rgb, flag="screenshot",
                                                          extra={"scene": self.label})
            self.state.message = f"screenshot: {self.last_screenshot}/"
        except Exception as exc:  # noqa: BLE001 - a failed write is shown, the viewer goes on
            self.state.error = f"screenshot failed: {_one_line(exc)}"

    def _pace(self, t0: float, period: float) -> None:
        glfw = self._glfw
        while True:
            left = t0 + period - glfw.get_time()
            if left <= 0.0:
                return
            glfw.wait_events_timeout(left)

    # ------------------------------------------------------------------ running
    def run(self, frames: int | None = None) -> int:
        """Draw until the window closes, or (``frames``) until that many snapshots have been
        shown or the quality target is reached; the last frame is read back into ``last_rgb``.
        Returns the number of snapshots shown."""
        def enough() -> bool:
            return frames is not None and self.shown is not None and \
                (self.shown_count >= frames or self.shown.converged)

        while self.step(capture=enough):
            if enough():
                break
        return self.shown_count

    def wait_for(self, predicate, timeout: float = 20.0, capture: bool = False) -> bool:
        """Step frames until ``predicate()`` holds (tests and scripts); False on timeout."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if not self.step(capture=capture):
                return False
            if predicate():
                return True
        return False

    def close(self) -> str | None:
        """Stop the tracer and the loader, free GL and the window; returns the tracer's error
        message if its thread had failed (idempotent)."""
        if self._closed:
            return None
        self._closed = True
        from ..interactive.session import SessionError

        error = None
        state = getattr(self, "state", None)
        startup = state.startup if state is not None else None
        if startup is not None:
            startup.cancel()  # a kernel-compiling helper process ends with the viewer
        if self.session is not None:
            try:
                self.session.stop()
            except SessionError as exc:
                error = _one_line(exc)
            self.session = None
        if self.worker is not None:
            self.worker.close()
            for result in self.worker.poll():  # a session created meanwhile was never started
                pass
        glfw = self._glfw
        XErrors.watched.pop(self._xid, None)
        if self.window is not None and self.window_lost:
            # No GL, imgui-backend or glfw call on a destroyed window (each may ask Mesa for
            # its drawable): its contexts are left to the process's end or glfw.terminate.
            self._imgui_ready = False
            self.window = None
            Viewer._open_windows -= 1
        if self.window is not None:
            self._activate()
            if self.compositor is not None:
                self.compositor.release()
            if self._imgui_ready:
                self._imgui.backends.opengl3_shutdown()
                self._imgui.backends.glfw_shutdown()
                self._implot.destroy_context(self._implot_context)
                self._imgui.destroy_context(self._imgui_context)
                self._imgui_context = self._implot_context = None
                self._imgui_ready = False
            if self.ctx is not None:
                try:
                    self.ctx.release()
                except Exception:  # noqa: BLE001 - already gone with the window
                    pass
            glfw.destroy_window(self.window)
            self.window = None
            Viewer._open_windows -= 1
            if Viewer._open_windows == 0:
                glfw.terminate()
        return error

    def __enter__(self) -> "Viewer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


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


def is_bare_mesh(scene) -> bool:
    """A model loaded from a mesh file (OBJ, glTF) rather than a scene file."""
    return scene.path is not None and str(scene.path).lower().endswith(MESH_SUFFIXES)


def is_grounded(scene) -> bool:
    from .ground import has_ground

    return has_ground(scene)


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


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    from ..errors import user_errors

    if isinstance(exc, user_errors()):
        return text or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
