"""The viewer window: the frame loop on a :class:`~app.viewer.platform.Platform` (glfw,
OpenGL 3.3 core, moderngl, imgui-bundle) and a :class:`~app.viewer.controller.Controller`.

Threads: every glfw, GL and imgui call happens on the thread that created the
:class:`Viewer` (the main thread). The session traces in its own background thread
(:class:`app.interactive.session.Session`); a :class:`~app.viewer.worker.Worker` thread loads scenes
and creates sessions. The window never waits for the tracer: each frame it takes the
latest snapshot and uploads the component textures only when the snapshot changed.

Per window frame (:meth:`Viewer.step`): poll events -> results of the loader -> latest
snapshot (re-upload if new) -> imgui panels laid out by ``ui.layout`` -> keys and mouse read
from imgui's state and handed to the controller (hotkeys, the orbit or fly camera;
``session.set_view`` on any change) -> the panels' actions applied by the controller ->
composite (app.viewer.composite, the one shared shader, filtered) letterboxed into the
image area -> imgui draw data -> optional screenshot read-back -> swap -> sleep (in
``glfwWaitEventsTimeout``) until the next frame. The redraw rate is capped (``ui_fps``, 30
by default) because Mesa's llvmpipe draws on the same CPU cores the tracer uses; while the
tracer starts, paused or converged it is 10 Hz. A 0x0 framebuffer (minimised) draws nothing
and polls at 10 Hz. A window destroyed from outside ends the loop
(:class:`app.viewer.platform.XErrors`).
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from tracer.path_classes import COMPONENTS

from ..errors import GLUnavailable
from . import pie, ui
from .controller import CAMERA_KEYS, HOTKEYS, Controller, InputState
from .platform import Platform

BACKGROUND = (0.12, 0.12, 0.12)
MINIMISED_PERIOD = 0.1
CONVERGED_PERIOD = 0.1  # nothing changes once a quality target is reached: redraw at 10 Hz

HEADLESS_HINT = ("the viewer needs a window; headless, `pic render --scene S --out DIR` renders the "
                 "components to EXR/PNG and `pic bench --scene S --out DIR` compares the policies")


class NoDisplay(RuntimeError):
    """No window can be opened (no display, glfw or OpenGL 3.3 unavailable): one line."""


def display_problem() -> str | None:
    """Why no window can be opened before trying (None: a display is named)."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd")):
        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    return None


def _controller_attribute(name: str, doc: str) -> property:
    return property(lambda self: getattr(self.controller, name), doc=f"The controller's {name}: {doc}.")


class Viewer:
    """The window and its frame loop; what it shows and does is the :attr:`controller`'s.

    Several viewers may exist in one process (tests): each frame makes its own GL, imgui
    and implot contexts current, and glfw is terminated with the last window.

    scene, view, settings, scene_label, render_size, seed, max_bounces, classification,
    sampler, scenes, screenshot_dir, recorder, ground, camera_mode : the controller's
        (:class:`app.viewer.controller.Controller`).
    window_size : the window's size in screen pixels.
    ui_fps : the cap of the redraw rate.
    visible : False opens a hidden window (tests); it renders and reads back the same.
    on_window_lost : called with the viewer when its window is destroyed from outside, possibly
        from inside the X error handler (app.viewer.platform.XErrors); without it the frame
        loop ends.
    """

    def __init__(self, scene, view, settings=None, *, scene_label: str | None = None,
                 render_size: tuple[int, int] | None = None, window_size: tuple[int, int] = (1280, 800),
                 visible: bool = True, ui_fps: float = 30.0, seed: int = 0, max_bounces: int = 4,
                 classification: str = "pure", screenshot_dir: Path | str | None = None, recorder=None,
                 scenes: list[str] | None = None, sampler: str = "sobol", on_window_lost=None,
                 ground: str = "auto", camera_mode: str = "auto", camera_path=None):
        from .composite import Compositor

        self.controller = Controller(scene, view, settings, scene_label=scene_label, render_size=render_size,
                                     seed=seed, max_bounces=max_bounces, classification=classification,
                                     sampler=sampler, scenes=scenes, ground=ground, camera_mode=camera_mode,
                                     screenshot_dir=screenshot_dir, recorder=recorder, camera_path=camera_path)
        self.ui_fps = float(ui_fps) if ui_fps and math.isfinite(ui_fps) and ui_fps > 0 else 30.0
        self.on_window_lost = on_window_lost
        self._closed = False
        self.platform = None
        self.compositor = None
        problem = display_problem()
        if problem:
            raise NoDisplay(problem)
        try:
            self.platform = Platform(*window_size, self.controller.title, visible=visible,
                                     on_lost=self._on_window_lost)
            self.compositor = Compositor(self.platform.ctx)
        except GLUnavailable as exc:
            self.close()
            raise NoDisplay(str(exc)) from exc
        except BaseException:
            self.close()
            raise
        self._glfw, self._imgui = self.platform.glfw, self.platform.imgui
        self._title = self.controller.title
        self.layout: ui.Layout | None = None  # of the last frame drawn
        self.window_frame = 0
        self.last_rgb = None  # the last frame read back
        self._t_open = self._glfw.get_time()
        self._t_last = self._t_open
        self.controller.start()

    # What the controller holds, as the viewer's users (pic view, the tests) read it.
    state = _controller_attribute("state", "the UI state (app.viewer.ui.UIState)")
    shown = _controller_attribute("shown", "the snapshot on screen")
    shown_count = _controller_attribute("shown_count", "the number of snapshots shown")
    session = _controller_attribute("session", "the Session, once the loader created it")
    settings = _controller_attribute("settings", "the session's Settings")
    camera = _controller_attribute("camera", "the orbit or fly camera")
    scene = _controller_attribute("scene", "the scene rendered")
    model = _controller_attribute("model", "the scene as loaded (without the viewer's ground)")
    label = _controller_attribute("label", "the scene's name or path")
    show_ui = _controller_attribute("show_ui", "whether the panels are drawn (Tab)")
    last_screenshot = _controller_attribute("last_screenshot", "the folder of the last screenshot")
    recorder = _controller_attribute("recorder", "the --record Recorder or None")
    worker = _controller_attribute("worker", "the loader thread")
    apply = _controller_attribute("apply", "apply one app.viewer.ui.Action")
    request_scene = _controller_attribute("request_scene", "load a scene in the background")
    render_view = _controller_attribute("render_view", "the camera's view at the render size")
    exposure_stops = _controller_attribute("exposure_stops", "the display exposure in stops")

    @property
    def window(self):
        return self.platform.window

    @property
    def ctx(self):
        return self.platform.ctx

    @property
    def window_lost(self) -> bool:
        """The window was destroyed from outside (app.viewer.platform.XErrors)."""
        return self.platform is not None and self.platform.lost

    def _on_window_lost(self) -> None:
        if self.on_window_lost is not None:
            self.on_window_lost(self)

    # ------------------------------------------------------------------ geometry
    def framebuffer_size(self) -> tuple[int, int]:
        return self.platform.framebuffer_size()

    def image_viewport(self, framebuffer=None, window=None) -> tuple[int, int, int, int]:
        """Where the image is drawn, in framebuffer pixels with GL's bottom-left origin: the
        layout's image area (clear of the panels), letterboxed, never stretched."""
        from .composite import letterbox

        size = self.compositor.size
        if size is None:
            return (0, 0, 0, 0)
        fb_w, fb_h = framebuffer or self.framebuffer_size()
        win_w, win_h = window or self.platform.window_size()
        state = self.state
        where = ui.layout(win_w, win_h, self.show_ui, state.pie_height, state.status_height)
        sx, sy = (fb_w / win_w, fb_h / win_h) if win_w > 0 and win_h > 0 else (1.0, 1.0)
        ax, ay, aw, ah = where.image_area
        x0, y_top = round(ax * sx), round(ay * sy)
        w, h = round(aw * sx), round(ah * sy)
        lx, ly, lw, lh = letterbox(size[0], size[1], w, h)
        return (x0 + lx, fb_h - (y_top + h) + ly, lw, lh)

    def pie_geometry_pixels(self) -> pie.Geometry | None:
        """Where the pie was drawn last frame, in framebuffer pixels (row 0 at the top)."""
        g = self.state.pie_geometry
        if g is None:
            return None
        win_w, win_h = self.platform.window_size()
        fb_w, fb_h = self.framebuffer_size()
        sx = fb_w / win_w if win_w else 1.0
        sy = fb_h / win_h if win_h else 1.0
        return pie.Geometry(g.cx * sx, g.cy * sy, g.radius * sx)

    # ------------------------------------------------------------------ the frame
    def step(self, capture=False) -> bool:
        """One window frame; False once the window should close. ``capture`` (a bool or a
        callable asked after the snapshot is taken) reads the frame back into ``last_rgb``."""
        glfw, control = self._glfw, self.controller
        self.platform.activate()
        t0 = glfw.get_time()
        glfw.poll_events()
        if self.platform.gone() or glfw.window_should_close(self.window):
            return False
        dt, self._t_last = t0 - self._t_last, t0
        self.window_frame += 1
        control.poll()
        snap = control.new_snapshot()
        if control.title != self._title:
            self._title = control.title
            glfw.set_window_title(self.window, self._title)
        fb_w, fb_h = self.framebuffer_size()
        win_w, win_h = self.platform.window_size()
        if self.platform.gone():  # the sizes glfw just read are garbage then
            return False
        if fb_w <= 0 or fb_h <= 0:  # minimised: draw nothing, upload nothing
            self._pace(t0, MINIMISED_PERIOD)
            return True
        if snap is not None:
            self._upload(snap)
            control.show(snap)
        want = capture() if callable(capture) else bool(capture)
        self._draw(fb_w, fb_h, win_w, win_h, dt)
        if control.quit_requested:
            glfw.set_window_should_close(self.window, True)
        if want or control.screenshot_requested:
            rgb = self.read_pixels()
            self.last_rgb = rgb if want else self.last_rgb
            if control.screenshot_requested:
                control.save_screenshot(rgb)
        glfw.swap_buffers(self.window)
        self.platform.collect()
        ui_ms = 1e3 * (glfw.get_time() - t0)
        control.frame_drawn(snap, window_frame=self.window_frame, wall_s=t0 - self._t_open, ui_ms=ui_ms)
        if self.platform.gone():
            return False
        self._pace(t0, CONVERGED_PERIOD if control.idle else 1.0 / self.ui_fps)
        return True

    def _upload(self, snap) -> None:
        """A new snapshot's components to the compositor (the only texture uploads): denoised
        where the snapshot carries a denoised frame (Settings.denoise), else raw."""
        images = snap.denoised.images if snap.denoised is not None else snap.mean
        for c in COMPONENTS:
            if c in snap.components and c in images:
                self.compositor.upload(c, images[c])
            else:
                self.compositor.clear(c)

    def _draw(self, fb_w: int, fb_h: int, win_w: int, win_h: int, dt: float) -> None:
        from .composite import preset_weights

        imgui, ctx, state, control = self._imgui, self.ctx, self.state, self.controller
        imgui.backends.opengl3_new_frame()
        imgui.backends.glfw_new_frame()
        imgui.new_frame()
        if not state.status_height:
            state.status_height = ui.status_height()
        actions: list[ui.Action] = []
        state.panel_rects = []
        state.status = ui.status_text(state, control.shown)
        self.layout = ui.layout(win_w, win_h, control.show_ui, state.pie_height, state.status_height)
        if control.show_ui:
            actions += ui.panel(state, control.shown, self.layout)
            actions += ui.allocation_overlay(state, control.shown, self.layout)
            actions += ui.status_bar(state, self.layout)
        else:
            state.pie_geometry = None
        # After the panels, before imgui.render(): a click on a widget has made it active already.
        control.handle_input(self._read_input(), dt)
        imgui.render()
        for action in actions:
            control.apply(action)
        ctx.screen.use()
        ctx.viewport = (0, 0, fb_w, fb_h)
        ctx.clear(*BACKGROUND)
        if self.compositor.size is not None:
            self.compositor.draw(preset_weights(state.preset), control.exposure_stops(), state.tonemap,
                                 self.image_viewport((fb_w, fb_h), (win_w, win_h)), filtering="linear")
        imgui.backends.opengl3_render_draw_data(imgui.get_draw_data())

    def keyboard_is_imguis(self) -> bool:
        """Whether keys belong to imgui now: a text field or another widget is active, imgui
        asks for the keyboard, or a popup (a combo's list) is open. Hotkeys and camera keys
        never act then, also in the frame right after the click that opened the popup or
        focused the field (imgui processes a click and the keys after it in separate frames)."""
        imgui = self._imgui
        io = imgui.get_io()
        return bool(io.want_text_input or io.want_capture_keyboard or imgui.is_any_item_active() or self._popup_open())

    def _popup_open(self) -> bool:
        imgui = self._imgui
        return imgui.is_popup_open("", imgui.PopupFlags_.any_popup_id | imgui.PopupFlags_.any_popup_level)

    def _read_input(self) -> InputState:
        """This frame's keys and mouse from imgui's state, as values for the controller."""
        imgui = self._imgui
        io = imgui.get_io()
        popup = self._popup_open()
        if popup and imgui.is_key_pressed(imgui.Key.escape, False):
            imgui.internal.close_popups_except_modals()  # Esc closes a combo's list (imgui's nav is off)
        keys = {name: getattr(imgui.Key, name.lower()) for name in (*CAMERA_KEYS, *HOTKEYS)}
        return InputState(
            keys_down=frozenset(name for name, key in keys.items() if imgui.is_key_down(key)),
            keys_pressed=frozenset(name for name, key in keys.items() if imgui.is_key_pressed(key, False)),
            keyboard_taken=popup or self.keyboard_is_imguis(),  # the popup as it was when the key came
            mouse_down=(imgui.is_mouse_down(0), imgui.is_mouse_down(1)),
            mouse_clicked=(imgui.is_mouse_clicked(0), imgui.is_mouse_clicked(1)),
            mouse_taken=bool(io.want_capture_mouse),
            mouse_delta=(float(io.mouse_delta.x), float(io.mouse_delta.y)),
            wheel=float(io.mouse_wheel))

    def read_pixels(self) -> np.ndarray:
        """(H, W, 3) uint8 of the frame drawn (before the swap), row 0 at the top."""
        fb_w, fb_h = self.framebuffer_size()
        data = self.ctx.screen.read(viewport=(0, 0, fb_w, fb_h), components=3, alignment=1)
        _ = self.ctx.error  # Mesa leaves a spurious GL_INVALID_OPERATION pending after the read: clear it
        return np.frombuffer(data, np.uint8).reshape(fb_h, fb_w, 3)[::-1].copy()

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
        error = self.controller.close()
        if self.platform is not None:
            compositor = self.compositor
            self.platform.close(release=compositor.release if compositor is not None else None)
        return error

    def __enter__(self) -> "Viewer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
