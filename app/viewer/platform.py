"""The viewer's platform: a glfw window with its OpenGL 3.3 core context (moderngl) and
imgui's and implot's contexts and backends, set up and torn down; and the X error handling
that notices a window destroyed from outside.

Every call here happens on the thread that opened the window. Failures to open one raise
:class:`app.errors.GLUnavailable` with a one-line reason (the viewer reports it as
``NoDisplay``, app.viewer.window).
"""
from __future__ import annotations

import ctypes
import os

from ..errors import GLUnavailable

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
    Raises GLUnavailable with a one-line reason."""
    try:
        import glfw
    except Exception as exc:  # noqa: BLE001 - the glfw library itself may be missing
        raise GLUnavailable(f"glfw is unavailable ({exc})") from exc
    glfw.set_error_callback(_on_glfw_error)
    _glfw_errors.clear()
    if os.environ.get("DISPLAY") and hasattr(glfw, "PLATFORM_X11"):
        # X11 (also XWayland) where there is one: moderngl and imgui's GL loader find a GLX
        # context there; a Wayland-only session gets glfw's default platform and EGL.
        glfw.init_hint(glfw.PLATFORM, glfw.PLATFORM_X11)
    if not glfw.init():
        reason = _glfw_errors[-1] if _glfw_errors else "glfw.init() failed"
        raise GLUnavailable(f"cannot open the display ({reason})")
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
        raise GLUnavailable(f"cannot create an OpenGL 3.3 window ({reason})")
    glfw.make_context_current(window)
    return window


def gl_context(moderngl):
    """moderngl on the window's current context (GLX on X11, EGL on Wayland)."""
    try:
        return moderngl.create_context(require=330)
    except Exception as exc:  # noqa: BLE001 - glcontext raises a bare Exception
        if not os.environ.get("WAYLAND_DISPLAY"):
            raise GLUnavailable(f"no OpenGL 3.3 context in the window ({' '.join(str(exc).split())})") from exc
        try:
            return moderngl.create_context(require=330, backend="egl")
        except Exception as exc2:  # noqa: BLE001
            raise GLUnavailable(f"no OpenGL 3.3 context in the window ({' '.join(str(exc2).split())})") from exc2


class Platform:
    """One viewer's window: the glfw window, its moderngl context, and imgui's and implot's
    contexts with imgui's glfw and OpenGL 3 backends.

    Several may exist in one process (tests): :meth:`activate` makes this one's contexts
    current, and glfw is terminated with the last window. ``on_lost`` is called once when
    the window is found destroyed from outside, possibly from inside the X error handler
    (:class:`XErrors`); ``lost`` is True from then on, and nothing more may be drawn."""

    _open_windows = 0

    def __init__(self, width: int, height: int, title: str, *, visible: bool = True, on_lost=None):
        import glfw
        import moderngl
        from imgui_bundle import imgui, implot

        self.glfw, self.imgui, self.implot = glfw, imgui, implot
        self.window = None
        self.ctx = None
        self.addr = None  # the GLFWwindow* as an integer, what imgui's glfw backend takes
        self.lost = False
        self._on_lost = on_lost
        self._x_errors_seen = XErrors.count
        self._xid = None
        self._imgui_context = self._implot_context = None
        self._imgui_ready = False
        try:
            self.window = open_window(width, height, title, visible=visible)
            Platform._open_windows += 1
            self.addr = ctypes.cast(self.window, ctypes.c_void_p).value
            self._xid = XErrors.watch(glfw, self.window, self._window_lost)
            glfw.swap_interval(1 if visible else 0)
            self.ctx = gl_context(moderngl)
            self.ctx.gc_mode = "context_gc"
            # Input goes to imgui only (its glfw backend installs the callbacks); the frame loop
            # reads imgui's state once per frame, after the panels.
            self._imgui_context = imgui.create_context()
            self._implot_context = implot.create_context()
            self.activate()  # create_context makes the new one current only if none is
            imgui.get_io().set_ini_filename(None)  # no imgui.ini in the working directory
            imgui.style_colors_dark()
            imgui.backends.glfw_init_for_opengl(self.addr, True)
            imgui.backends.opengl3_init("#version 330")
            self._imgui_ready = True
        except BaseException:
            self.close()
            raise

    @property
    def usable(self) -> bool:
        """The window is open and was not destroyed from outside: GL calls may go to it."""
        return self.window is not None and not self.lost

    def activate(self) -> None:
        """Make this window's GL, imgui and implot contexts current."""
        release_current_egl_context()  # a headless context made current meanwhile (tests, the bench)
        self.glfw.make_context_current(self.window)
        if self._imgui_context is not None:
            self.imgui.set_current_context(self._imgui_context)
        if self._implot_context is not None:
            self.implot.set_current_context(self._implot_context)

    def gone(self) -> bool:
        """True once the window was destroyed from outside: after an X error since the last
        look, the X server is asked whether the window still exists."""
        if not self.lost and XErrors.count != self._x_errors_seen:
            self._x_errors_seen = XErrors.count
            if not XErrors.exists(self._xid):
                self._window_lost()
        return self.lost

    def _window_lost(self) -> None:
        """Called from the X error handler, or by :meth:`gone`, once."""
        if self.lost:
            return
        self.lost = True
        if self._on_lost is not None:
            self._on_lost()

    def framebuffer_size(self) -> tuple[int, int]:
        return tuple(self.glfw.get_framebuffer_size(self.window))

    def window_size(self) -> tuple[int, int]:
        return tuple(self.glfw.get_window_size(self.window))

    def collect(self) -> None:
        """``ctx.gc()`` without its failure on objects released before they were dropped:
        in context_gc mode moderngl queues the released (invalid) handle too, and gc()
        then raises AttributeError on it (moderngl 5.13). The Compositor releases its
        textures explicitly when a component disappears or the size changes."""
        objects = self.ctx.objects
        while objects:
            obj = objects.popleft()
            if hasattr(obj, "release"):
                obj.release()

    def close(self, release=None) -> None:
        """Tear down imgui, GL and the window (idempotent). ``release()``, if given, runs first
        with the contexts current, to free the caller's GL objects. A window destroyed from
        outside gets no GL, imgui-backend or glfw call (each may ask Mesa for its drawable):
        its contexts are left to the process's end or glfw.terminate."""
        XErrors.watched.pop(self._xid, None)
        if self.window is None:
            return
        if self.lost:
            self._imgui_ready = False
            self.window = None
            Platform._open_windows -= 1
            return
        self.activate()
        if release is not None:
            release()
        if self._imgui_ready:
            self.imgui.backends.opengl3_shutdown()
            self.imgui.backends.glfw_shutdown()
            self.implot.destroy_context(self._implot_context)
            self.imgui.destroy_context(self._imgui_context)
            self._imgui_context = self._implot_context = None
            self._imgui_ready = False
        if self.ctx is not None:
            try:
                self.ctx.release()
            except Exception:  # noqa: BLE001 - already gone with the window
                pass
        self.glfw.destroy_window(self.window)
        self.window = None
        Platform._open_windows -= 1
        if Platform._open_windows == 0:
            self.glfw.terminate()
