"""The viewer in a real (hidden) glfw window under Xvfb: drawing, input through the callbacks,
refinement restarts, screenshots with pixel checks of the image and the pie chart, resize,
minimise, failing and quick scene loads, tracer failure, closing.

Input is driven through imgui's glfw callbacks (``imgui.backends.glfw_*_callback``), which
update imgui and chain to the viewer's own callbacks, as real events would (imgui calls the
callbacks an app set with ``glfw.set_*_callback`` before ``glfw_init_for_opengl``).
Renders are 64x64 to keep the tests quick on two cores.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

RES = (64, 64)
WINDOW = (800, 600)
FREE_SPOT = (480.0, 150.0)  # window pixels over the image, away from the panel and the pie


@pytest.fixture(scope="module")
def office():
    from tracer import load_scene

    return load_scene("office", resolution=RES)


def make_viewer(scene, tmp_path, **kw):
    from app.interactive.session import Settings
    from app.viewer.record import Recorder
    from app.viewer.window import Viewer

    kw.setdefault("recorder", Recorder(tmp_path / "record.csv"))
    return Viewer(scene, scene.view(kw.pop("view", "3")), kw.pop("settings", Settings(fps=20.0)),
                  window_size=kw.pop("window_size", WINDOW), visible=False, ui_fps=60.0, render_size=RES,
                  screenshot_dir=tmp_path / "shots", **kw)


@pytest.fixture(scope="module")
def viewer(gl_display, office, tmp_path_factory):
    v = make_viewer(office, tmp_path_factory.mktemp("viewer"))
    assert v.wait_for(lambda: v.shown is not None and v.shown.frame >= 3, timeout=60), v.state.error
    yield v
    assert v.close() is None
    assert not [t for t in threading.enumerate() if t.name in ("pic-session", "pic-viewer-loader")]


class Input:
    """Events through imgui's glfw backend callbacks (they chain to the viewer's)."""

    def __init__(self, v):
        import glfw
        from imgui_bundle import imgui

        self.v, self.glfw, self.b, self.addr = v, glfw, imgui.backends, v.platform.addr

    def key(self, key, frames=1, chars=""):
        self.b.glfw_key_callback(self.addr, key, 0, self.glfw.PRESS, 0)
        for ch in chars:
            self.b.glfw_char_callback(self.addr, ord(ch))
        for _ in range(frames):
            self.v.step()
        self.b.glfw_key_callback(self.addr, key, 0, self.glfw.RELEASE, 0)
        self.v.step()

    def move(self, x, y, frames=1):
        self.b.glfw_cursor_pos_callback(self.addr, float(x), float(y))
        for _ in range(frames):
            self.v.step()

    def button(self, action):
        self.b.glfw_mouse_button_callback(self.addr, self.glfw.MOUSE_BUTTON_LEFT, getattr(self.glfw, action), 0)
        self.v.step()

    def drag(self, x0, y0, dx, dy):
        self.move(x0, y0)
        self.button("PRESS")
        self.move(x0 + dx, y0 + dy)
        self.button("RELEASE")

    def click(self, x, y):
        self.move(x, y)
        self.button("PRESS")
        self.button("RELEASE")


def background_code():
    from app.viewer.window import BACKGROUND

    return np.round(np.array(BACKGROUND) * 255).astype(int)


def uncovered(v, x, y) -> bool:
    """Pixel (x, y) of the window (row 0 at the top) is under no imgui window."""
    return not any(rx <= x < rx + rw and ry <= y < ry + rh for rx, ry, rw, rh in v.state.panel_rects)


def capture(v):
    v.step(capture=True)
    return v.last_rgb, v.shown


# ---------------------------------------------------------------- drawing

def bilinear(image, u, t):
    """GL's bilinear sample (clamped to the edge) of (H, W, 3) ``image`` at texture
    coordinates u (from the left) and t (from the top) in [0, 1]."""
    hgt, wid = image.shape[:2]
    x = np.clip(u * wid - 0.5, 0.0, wid - 1.0)
    y = np.clip(t * hgt - 0.5, 0.0, hgt - 1.0)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, wid - 1), np.minimum(y0 + 1, hgt - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    a = np.asarray(image, np.float64)
    top = a[y0, x0] * (1 - fx) + a[y0, x1] * fx
    bottom = a[y1, x0] * (1 - fx) + a[y1, x1] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


def test_the_window_shows_the_composite_and_the_allocation_pie(viewer):
    from app.viewer.composite import composite_reference, preset_weights
    from app.viewer import pie, ui

    v = viewer
    assert v.wait_for(lambda: v.shown.frame >= 4 and sum(v.shown.shares.values()) > 0, timeout=30)
    rgb, snap = capture(v)
    fb_w, fb_h = v.framebuffer_size()
    assert rgb.shape == (fb_h, fb_w, 3) and (fb_w, fb_h) == WINDOW

    # The image: letterboxed into the area right of the panel column and above the status
    # bar, filtered: each pixel is the composite of the components sampled bilinearly at its
    # centre (linear radiance, then exposure, tone map and sRGB), as the shader computes it.
    area = ui.layout(*WINDOW, True, v.state.pie_height, v.state.status_height).image_area
    x0, y0, w, h = v.image_viewport()
    side = min(area[2], area[3])
    assert (w, h) == (round(side), round(side)) and x0 >= ui.MARGIN + ui.PANEL_WIDTH
    top = fb_h - y0 - h  # window rows from the top
    rng = np.random.default_rng(5)
    xs = rng.integers(x0, x0 + w, 600)
    ys = rng.integers(top, top + h, 600)
    u, t = (xs + 0.5 - x0) / w, (ys + 0.5 - top) / h
    sampled = {c: bilinear(snap.mean[c], u, t)[:, None, :] for c in snap.components}
    expected = composite_reference(sampled, preset_weights(v.state.preset), v.exposure_stops(),
                                   v.state.tonemap)[:, 0, :]
    diff = np.abs(rgb[ys, xs].astype(int) - expected.astype(int)).max(axis=1)
    assert np.percentile(diff, 99) <= 2 and diff.max() <= 6, np.bincount(diff)
    assert expected.std() > 5  # an image, not a flat colour
    # letterbox bars and the gap left of the image: the background colour
    for x in (x0 - 2, x0 + w + 1):
        bar = [rgb[y, x] for y in range(fb_h) if 0 <= x < fb_w and uncovered(v, x, y)]
        assert all(list(b) == list(background_code()) for b in bar), x
    bar = [rgb[y, x0 + w // 2] for y in (top - 2, top + h + 1) if uncovered(v, x0 + w // 2, y)]
    assert bar and np.all(np.array(bar) == background_code())

    # The pie: the arc of each component's colour around the centre is its share of the frame.
    g = v.pie_geometry_pixels()
    assert g is not None and g.radius > 50
    drawn = v.state.pie_values
    assert drawn == pytest.approx(pie.normalised(snap.shares))
    measured = pie.measure(rgb, g)
    for c in pie.COMPONENTS:
        assert measured[c] == pytest.approx(drawn[c], abs=0.01), (c, measured, drawn)
    # ... and it is the allocation recorded for that frame in the CSV
    row = v.recorder.rows[-1]
    assert int(row["session_frame"]) == snap.frame
    for c in pie.COMPONENTS:
        assert float(row[f"share_{c}"]) == pytest.approx(snap.shares.get(c, 0.0), abs=1e-6)
    # no NaN or Inf reaches the screen's source
    assert all(np.isfinite(snap.mean[c]).all() for c in snap.components)


def test_the_pie_can_show_the_planned_allocation(viewer):
    from app.viewer import pie, ui

    v = viewer
    v.apply(ui.Action("pie_source", "planned"))
    rgb, snap = capture(v)
    assert v.state.pie_values == pytest.approx(pie.normalised(snap.allocation.shares()))
    measured = pie.measure(rgb, v.pie_geometry_pixels())
    for c in pie.COMPONENTS:
        assert measured[c] == pytest.approx(v.state.pie_values[c], abs=0.01)
    v.apply(ui.Action("pie_source", "measured"))


def test_display_presets_and_exposure(viewer):
    from app.viewer.composite import preset_weights
    from app.viewer import ui

    v = viewer
    for preset in ("D", "silver", "gold"):
        v.apply(ui.Action("preset", preset))
        capture(v)
        assert v.state.preset == preset
    v.apply(ui.Action("preset", "D"))
    v.apply(ui.Action("auto_exposure", False))
    v.apply(ui.Action("exposure", 3.0))
    assert v.session.settings.exposure == 3.0 or v.settings.exposure == 3.0
    rgb, _ = capture(v)
    bright = v.compositor.render(preset_weights("D"), 3.0, "clip")
    dark = v.compositor.render(preset_weights("D"), -3.0, "clip")
    assert bright.mean() > dark.mean()
    v.apply(ui.Action("auto_exposure", True))
    v.apply(ui.Action("preset", "gold"))
    assert v.settings.exposure is None


def test_controller_settings_reach_the_session(viewer, tmp_path):
    from app.viewer import ui

    v = viewer
    v.apply(ui.Action("settings", {"policy": "full"}))
    v.apply(ui.Action("settings", {"mode": "quality"}))
    v.apply(ui.Action("settings", {"target": 0.8}))
    v.apply(ui.Action("importance_choice", "file"))
    v.apply(ui.Action("importance", str(tmp_path / "none.toml")))  # refused: shown, nothing changes
    assert "no such parameter file" in v.state.error and v.settings.importance == "auto"
    v.apply(ui.Action("importance", "assets/metric/kitchen.toml"))
    assert v.wait_for(lambda: v.shown.settings.policy == "full" and v.shown.settings.mode == "quality"
                      and v.shown.settings.importance == "assets/metric/kitchen.toml", timeout=10)
    assert v.shown.settings.target == 0.8 and v.shown.allocation is None
    v.apply(ui.Action("dismiss_error"))
    v.apply(ui.Action("importance_choice", "pooled"))
    v.apply(ui.Action("importance", "pooled"))
    v.apply(ui.Action("settings", {"policy": "perceptual", "mode": "fps"}))
    assert v.wait_for(lambda: v.shown.settings.policy == "perceptual" and v.shown.frame >= 3
                      and v.shown.allocation is not None, timeout=10)
    v.apply(ui.Action("settings", {"reproject": True}))  # the panel's "keep samples through moves"
    assert v.state.reproject and v.wait_for(lambda: v.shown.settings.reproject, timeout=10)
    v.apply(ui.Action("settings", {"cache": True}))
    assert v.state.cache and v.wait_for(lambda: v.shown.settings.cache, timeout=10)
    v.apply(ui.Action("settings", {"cache": False}))
    v.apply(ui.Action("settings", {"reproject": False}))
    assert v.wait_for(lambda: not v.shown.settings.reproject, timeout=10)
    # the Display panel's "denoise": a still view comes back denoised, and goes raw when off
    v.apply(ui.Action("settings", {"denoise": "fast"}))
    assert v.state.denoise == "fast"
    assert v.wait_for(lambda: v.shown.denoised is not None and v.shown.denoised.view is v.shown.view, timeout=30)
    assert "ms" in ui.denoise_status(v.shown)
    v.apply(ui.Action("settings", {"denoise": "high"}))  # the quality combo beside it
    assert v.wait_for(lambda: v.shown.denoised is not None and v.shown.denoised.quality == "high", timeout=30)
    v.apply(ui.Action("settings", {"denoise": None}))
    assert v.wait_for(lambda: v.shown.denoised is None and v.shown.settings.denoise is None, timeout=10)


# ---------------------------------------------------------------- input

def test_typing_in_a_field_does_not_move_the_camera(viewer):
    import glfw

    from app.viewer import ui

    v, inp = viewer, Input(viewer)
    x, y, w, h = v.state.item_rects["path"]
    inp.click(x + 10, y + h / 2)
    eye = v.camera.eye.copy()
    inp.key(glfw.KEY_W, frames=3, chars="w")
    np.testing.assert_array_equal(v.camera.eye, eye)
    assert v.state.path == "w"
    inp.click(*FREE_SPOT)  # leave the field
    v.apply(ui.Action("path", ""))


def test_a_key_moves_the_camera_and_refinement_restarts(viewer):
    import glfw

    v, inp = viewer, Input(viewer)
    assert v.wait_for(lambda: v.shown.frame >= 3, timeout=20)
    before = v.shown
    eye = v.camera.eye.copy()
    forward = v.camera.forward()
    inp.key(glfw.KEY_W, frames=4)
    step = v.camera.eye - eye
    assert step @ forward > 0 and np.linalg.norm(np.cross(step, forward)) < 1e-9 * np.linalg.norm(step) + 1e-12
    t0 = time.perf_counter()
    assert v.wait_for(lambda: np.allclose(v.shown.view.eye, v.camera.eye), timeout=10)
    latency = time.perf_counter() - t0
    snap = v.shown
    assert snap.frame <= 2 < before.frame  # the films restarted
    assert snap.spp["D"] < before.spp["D"]
    assert latency < 1.0  # within about one tracer frame (0.05 s) plus a window frame
    assert v.state.moved


def test_mouse_drag_looks_scroll_changes_speed_and_imgui_keeps_its_mouse(viewer):
    v, inp = viewer, Input(viewer)
    yaw = v.camera.yaw
    inp.drag(*FREE_SPOT, 50, 0)
    assert v.camera.yaw == pytest.approx(yaw + 50 * 0.004)
    assert v.wait_for(lambda: np.allclose(v.shown.view.look_at, v.render_view().look_at), timeout=10)
    # a drag that starts on the panel belongs to imgui
    yaw = v.camera.yaw
    px, py, pw, ph = v.state.panel_rects[0]
    inp.drag(px + pw / 2, py + ph - 30, 0, 20)
    assert v.camera.yaw == yaw
    speed = v.camera.speed
    inp.move(*FREE_SPOT)
    Input(v).b.glfw_scroll_callback(v.platform.addr, 0.0, 2.0)
    v.step()
    assert v.camera.speed == pytest.approx(speed * 1.25 ** 2)


def test_reset_key_returns_to_the_named_view(viewer):
    import glfw

    v, inp = viewer, Input(viewer)
    inp.key(glfw.KEY_R)
    base = v.scene.views["3"]
    np.testing.assert_allclose(v.camera.eye, base.eye)
    assert not v.state.moved
    assert v.wait_for(lambda: np.allclose(v.shown.view.eye, base.eye), timeout=10)


def test_screenshot_key_writes_the_window_png_and_component_exrs(viewer):
    import glfw
    from PIL import Image

    from app.files.imageio import read_exr

    v, inp = viewer, Input(viewer)
    inp.key(glfw.KEY_P)
    out = v.last_screenshot
    assert out is not None and out.is_dir(), v.state.error
    png = np.asarray(Image.open(out / "window.png"))
    assert png.shape == (WINDOW[1], WINDOW[0], 3) and png.std() > 5
    for c in v.shown.components:
        exr = read_exr(out / f"{c}.exr")
        assert exr.shape == (RES[1], RES[0], 3) and np.isfinite(exr).all()
    assert (out / "gold.exr").is_file() and (out / "snapshot.json").is_file()
    assert "screenshot" in (v.state.message or "")


# ---------------------------------------------------------------- robustness

def test_resize_letterboxes_and_a_minimised_window_draws_nothing(viewer, monkeypatch):
    import glfw

    from app.viewer import ui

    v = viewer
    glfw.set_window_size(v.window, 1000, 400)
    assert v.wait_for(lambda: v.framebuffer_size() == (1000, 400), timeout=5)
    rgb, _ = capture(v)
    x0, y0, w, h = v.image_viewport()
    ax, ay, aw, ah = ui.layout(1000, 400, True, v.state.pie_height, v.state.status_height).image_area
    assert (w, h) == (round(ah), round(ah)) and x0 == round(ax + (aw - ah) // 2)  # never stretched
    column = [rgb[y, x0 + w + 5] for y in range(400) if uncovered(v, x0 + w + 5, y)]
    assert column and np.all(np.array(column) == background_code())
    assert rgb[200, 500].tolist() != background_code().tolist() or rgb[150:250, 450:550].std() > 0

    # minimised: glfw reports a 0x0 framebuffer (Xvfb has no window manager to iconify with)
    monkeypatch.setattr(v, "framebuffer_size", lambda: (0, 0))
    shown, frames = v.shown, v.window_frame
    t0 = time.perf_counter()
    for _ in range(5):
        assert v.step()
    assert v.window_frame == frames + 5 and v.shown is shown  # nothing drawn or uploaded
    assert time.perf_counter() - t0 >= 0.4  # polls at 10 Hz meanwhile
    assert v.session.running
    monkeypatch.undo()
    glfw.set_window_size(v.window, *WINDOW)
    assert v.wait_for(lambda: v.framebuffer_size() == WINDOW and v.shown is not shown, timeout=10)


def test_a_scene_that_fails_to_load_leaves_the_current_one_running(viewer, tmp_path):
    from app.viewer import ui

    v = viewer
    bad = tmp_path / "broken.toml"
    bad.write_text('name = "broken"\n[materials.x]\nrho_d = -1\n')
    for source in (str(tmp_path / "missing.toml"), str(bad)):
        v.request_scene(source)
        assert v.wait_for(lambda: v.state.loading is None, timeout=20)
        assert v.state.error and source in v.state.error and "could not load" in v.state.error
        assert v.state.scene == "office" and v.scene.name == "office"
        frame = v.shown
        assert v.wait_for(lambda: v.shown is not frame, timeout=10)  # still tracing
    v.apply(ui.Action("dismiss_error"))
    assert v.state.error is None


def test_switching_scenes_quickly_many_times(viewer):
    from app.viewer import ui

    v = viewer
    order = ["cornell", "office", "cornell-glossy", "kitchen", "cornell", "office"] * 2 + ["cornell-glossy"]
    for name in order:
        v.apply(ui.Action("scene", (name, None)))
        v.step()
    assert v.wait_for(lambda: v.state.loading is None and v.scene.name == "cornell-glossy"
                      and not v.controller.switching, timeout=30)
    assert v.state.error is None
    assert v.wait_for(lambda: v.shown.frame >= 2, timeout=20)
    assert v.label == "cornell-glossy" and v.state.views == ["main"]
    assert len([t for t in threading.enumerate() if t.name == "pic-session"]) == 1
    # a component the new scene lacks was released and dropped: the frame loop's GC copes
    tex = v.ctx.texture((1, 1), 4)
    tex.release()
    del tex
    v.step()
    rgb, snap = capture(v)
    assert snap.view.name == "main" and all(np.isfinite(snap.mean[c]).all() for c in snap.components)
    # back to the office for the remaining tests, by its view picker
    v.apply(ui.Action("scene", ("office", "3")))
    assert v.wait_for(lambda: v.scene.name == "office" and not v.controller.switching and v.state.loading is None,
                      timeout=30)
    assert v.state.view == "3"


def test_a_failing_tracer_thread_is_reported_and_restarted(viewer):
    v = viewer
    old = v.session

    def boom(*a, **k):
        raise RuntimeError("injected failure")

    old._frame = boom
    old.set_view(v.render_view())  # wakes the thread; its next frame fails
    assert v.wait_for(lambda: v.session is not None and v.session is not old and v.session.running
                      and v.shown is not None and v.shown.frame >= 1 and v.state.error is not None, timeout=30)
    assert "injected failure" in v.state.error and "restarted on office" in v.state.error
    assert not old.running


def test_closing_while_tracing_stops_every_thread(gl_display, office, tmp_path):
    import glfw

    v = make_viewer(office, tmp_path, recorder=None)
    assert v.wait_for(lambda: v.session is not None and v.session.running, timeout=30)
    v.request_scene("kitchen")  # a load in flight as well
    v.step()
    session, worker = v.session, v.worker
    Input(v).b.glfw_key_callback(v.platform.addr, glfw.KEY_ESCAPE, 0, glfw.PRESS, 0)
    v.step()  # the frame that reads the key asks the window to close ...
    assert v.step() is False  # ... and the loop ends
    assert v.close() is None
    assert v.close() is None  # idempotent
    assert not session.running and not worker._thread.is_alive()


def test_a_current_headless_egl_context_does_not_break_the_window(gl_context, gl_display, office, tmp_path):
    # Mesa refuses a GLX context on a thread with a current EGL context (Xlib then ends the
    # process); the viewer releases it, and `with ctx:` makes the headless context current again.
    import numpy as np

    from app.viewer.composite import Compositor

    with gl_context:
        v = make_viewer(office, tmp_path, recorder=None)
        try:
            assert v.wait_for(lambda: v.shown is not None, timeout=30)
        finally:
            v.close()
    with gl_context:
        with Compositor(gl_context) as comp:
            comp.upload("D", np.full((2, 2, 3), 0.5, np.float32))
            assert comp.render({"D": 1.0}).shape == (2, 2, 3)
        assert gl_context.error == "GL_NO_ERROR"


# ---------------------------------------------------------------- a new user's session

def _runs(values) -> list[int]:
    """Lengths of the runs of equal consecutive entries."""
    runs, count = [], 1
    for a, b in zip(values[:-1], values[1:]):
        if np.array_equal(a, b):
            count += 1
        else:
            runs.append(count)
            count = 1
    return runs + [count]


def test_the_image_is_filtered_and_clear_of_the_panels_and_tab_gives_it_the_window(viewer):
    import glfw

    v, inp = viewer, Input(viewer)
    assert v.wait_for(lambda: v.shown.frame >= 3, timeout=20)
    rgb, _ = capture(v)
    fb_w, fb_h = v.framebuffer_size()
    x0, y0, w, h = v.image_viewport()
    top = fb_h - y0 - h
    assert w > 3 * RES[0]  # scaled up
    # no imgui window covers any part of the image
    for rx, ry, rw, rh in v.state.panel_rects:
        assert rx + rw <= x0 or rx >= x0 + w or ry + rh <= top or ry >= top + h, ((rx, ry, rw, rh), (x0, top, w, h))
    # filtered: along a row the colour changes nearly every pixel, not in blocks of w / RES pixels
    row = rgb[top + h // 2, x0 + 1:x0 + w - 1]
    assert np.median(_runs(list(row))) <= 2, _runs(list(row))
    # Tab hides the panels and the image takes the whole window
    inp.key(glfw.KEY_TAB)
    assert not v.show_ui
    v.step()
    x1, y1, w1, h1 = v.image_viewport()
    assert min(w1, h1) == min(fb_w, fb_h) and w1 > w
    assert v.state.panel_rects == []
    inp.key(glfw.KEY_TAB)
    assert v.show_ui


def test_a_status_message_or_error_never_moves_a_widget(viewer):
    v = viewer
    v.state.message = v.state.error = None
    v.step()
    v.step()
    before = dict(v.state.item_rects)
    assert {"path", "render size", "reset camera", "policy"} <= set(before)
    v.state.message = "screenshot: /somewhere/quite/long/office-3-20250101-120000/"
    v.state.error = "could not load /no/such/file.toml: /no/such/file.toml: file not found " * 3
    v.step()
    v.step()
    assert v.state.item_rects == before
    v.state.message = v.state.error = None
    v.step()


def _press(inp, key, char=None):
    inp.b.glfw_key_callback(inp.addr, key, 0, inp.glfw.PRESS, 0)
    if char:
        inp.b.glfw_char_callback(inp.addr, ord(char))


def _release(inp, key):
    inp.b.glfw_key_callback(inp.addr, key, 0, inp.glfw.RELEASE, 0)


def test_keys_typed_right_after_a_click_into_the_path_field_are_text_not_hotkeys(viewer):
    # A user clicks the field and types at once: the click and the keys arrive within one
    # window frame, before imgui has made the field active.
    import glfw

    from app.viewer import ui

    v, inp = viewer, Input(viewer)
    inp.drag(*FREE_SPOT, 30, 0)  # leave the named view, so that R would visibly reset
    assert v.state.moved
    shots = v.last_screenshot
    x, y, w, h = v.state.item_rects["path"]
    inp.b.glfw_cursor_pos_callback(inp.addr, x + 10, y + h / 2)
    v.step()
    inp.b.glfw_mouse_button_callback(inp.addr, glfw.MOUSE_BUTTON_LEFT, glfw.PRESS, 0)
    inp.b.glfw_mouse_button_callback(inp.addr, glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE, 0)
    eye = v.camera.eye.copy()
    for key, ch in ((glfw.KEY_R, "r"), (glfw.KEY_P, "p")):
        _press(inp, key, ch)
        _release(inp, key)
    _press(inp, glfw.KEY_W, "w")  # held while the frames go by
    for _ in range(6):
        v.step()
    _release(inp, glfw.KEY_W)
    v.step()
    np.testing.assert_array_equal(v.camera.eye, eye)
    assert v.state.moved and v.last_screenshot == shots  # no reset, no screenshot
    assert v.state.path == "rpw"
    inp.click(*FREE_SPOT)
    v.apply(ui.Action("path", ""))
    v.apply(ui.Action("reset_camera"))


def test_keys_do_not_act_while_a_popup_a_click_opened_is_open(viewer):
    import glfw

    from app.viewer import ui

    v, inp = viewer, Input(viewer)
    x, y, w, h = v.state.item_rects["render size"]
    inp.click(x + w / 2, y + h / 2)  # opens the combo's popup
    v.step()
    eye = v.camera.eye.copy()
    _press(inp, glfw.KEY_W)
    for _ in range(4):
        v.step()
    _release(inp, glfw.KEY_W)
    v.step()
    np.testing.assert_array_equal(v.camera.eye, eye)
    _press(inp, glfw.KEY_ESCAPE)  # closes the popup, not the viewer
    v.step()
    _release(inp, glfw.KEY_ESCAPE)
    assert v.step()
    # with nothing focused the keys are the camera's again
    inp.move(*FREE_SPOT)
    inp.key(glfw.KEY_W, frames=3)
    assert not np.array_equal(v.camera.eye, eye)
    v.apply(ui.Action("reset_camera"))


def _slow_first_run(monkeypatch, seconds: float):
    """A first run stand-in: the kernels read as not cached until the helper process (here a
    sleep of ``seconds``) has run."""
    import sys

    from app.viewer import warm

    state = {"helper": None}
    real_command = warm.command

    def helper(*args):
        real_command(*args)  # the real one must build
        state["helper"] = [sys.executable, "-c", f"import time; time.sleep({seconds})"]
        return state["helper"]

    monkeypatch.setattr(warm, "session_kernels_cached", lambda: state["helper"] is not None)
    monkeypatch.setattr(warm, "command", helper)
    return state


def test_the_start_shows_its_stages_and_seconds_while_the_window_keeps_drawing(gl_display, office, tmp_path,
                                                                               monkeypatch):
    # The defect guarded against: "starting the tracer (the first run compiles kernels)" with no
    # progress for the whole compile. The compile runs in a helper process; a sleeping one stands in for it.
    # The stages after it (loading the cached kernels, creating the session, the first frame) may
    # pass between two window frames where the kernels are already loaded in this process, so
    # their order is read from the stages the loader names, not from the frames that caught them.
    import re

    from app.viewer.worker import Progress

    named = []
    real_stage = Progress.stage

    def stage(self, name):
        named.append(name)
        real_stage(self, name)

    monkeypatch.setattr(Progress, "stage", stage)
    _slow_first_run(monkeypatch, 4.0)
    v = make_viewer(office, tmp_path, recorder=None)
    try:
        seen = []  # (monotonic time, status text)
        # in-process loading can be a compile where this test runs alone on a cold cache
        while v.shown is None and (not seen or seen[-1][0] - seen[0][0] < 300):
            assert v.step()
            seen.append((time.monotonic(), v.state.status))
        assert v.shown is not None, (v.state.error, named)
        names = ("building the BVH", "compiling kernels in a helper process", "loading kernels from the cache",
                 "creating the session", "the first frame")
        assert [next((n for n in names if n in text), text) for text in named] == list(names), named
        compiling = [(t, text) for t, text in seen if "helper process" in text]
        assert compiling[-1][0] - compiling[0][0] > 3.0
        # the window kept drawing: frames never more than 0.5 s apart while the kernels "compiled" ...
        gaps = np.diff([t for t, _ in compiling])
        assert len(compiling) >= 15 and gaps.max() < 0.5, gaps
        # ... and the status counted the seconds: total and in the stage, both rising
        pattern = r"starting the tracer, (\d+) s: compiling kernels.*\((\d+) s\)"
        first, last = re.search(pattern, compiling[0][1]), re.search(pattern, compiling[-1][1])
        assert first and last and int(last.group(2)) > int(first.group(2)) and int(last.group(1)) >= 2
        v.step()
        assert v.state.status.startswith("rendering")
    finally:
        v.close()


def test_closing_while_the_kernels_compile_ends_the_helper_process(gl_display, office, tmp_path, monkeypatch):
    state = _slow_first_run(monkeypatch, 60.0)
    v = make_viewer(office, tmp_path, recorder=None)
    try:
        assert v.wait_for(lambda: v.state.startup is not None and v.state.startup.child is not None, timeout=30)
        child = v.state.startup.child
    finally:
        t0 = time.monotonic()
        v.close()
    assert child.poll() is not None and time.monotonic() - t0 < 20  # terminated, not waited for
    assert state["helper"] is not None and v.session is None


def test_a_bare_model_stands_on_a_ground_plane_and_the_camera_orbits_it(gl_display, tmp_path):
    # The defect guarded against: a loaded bare model floated with no ground, and only the fly camera existed.
    import glfw

    from app.viewer import record, ui
    from app.viewer.ground import has_ground
    from tracer import load_scene

    obj = tmp_path / "model.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
                   "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 4 8 7 3\nf 1 5 8 4\nf 2 3 7 6\n")
    model = load_scene(obj, resolution=(32, 32))
    v = make_viewer(model, tmp_path, view="auto")
    inp = Input(v)
    try:
        assert v.wait_for(lambda: v.shown is not None and v.shown.frame >= 2, timeout=60), v.state.error
        assert v.state.camera_mode == "orbit" and v.state.ground and has_ground(v.scene)
        assert not has_ground(v.model) and len(v.scene.tri_vertices) == len(model.tri_vertices) + 2
        target = v.camera.target.copy()
        distance = np.linalg.norm(v.camera.eye() - target)
        x, y, w, h = v.layout.image_area
        centre = (x + w / 2, y + h / 2)
        inp.drag(*centre, 60, 0)
        inp.drag(*centre, 0, -30)
        np.testing.assert_allclose(v.camera.target, target)
        assert np.linalg.norm(v.camera.eye() - target) == pytest.approx(distance, rel=1e-9)
        assert v.wait_for(lambda: np.allclose(v.shown.view.eye, v.camera.eye()), timeout=10)
        # the wheel dollies in
        inp.move(*centre)
        inp.b.glfw_scroll_callback(v.platform.addr, 0.0, 1.0)
        v.step()
        assert np.linalg.norm(v.camera.eye() - target) < distance
        # O: fly from the same place; the view does not change
        eye = v.camera.eye()
        inp.key(glfw.KEY_O)
        assert v.state.camera_mode == "fly"
        np.testing.assert_allclose(v.camera.eye, eye, atol=1e-12)
        inp.key(glfw.KEY_O)
        assert v.state.camera_mode == "orbit"
        # the ground plane toggles off and on again
        v.apply(ui.Action("ground", False))
        assert v.wait_for(lambda: v.state.loading is None and not has_ground(v.scene) and not v.controller.switching,
                          timeout=30), v.state.error
        assert v.wait_for(lambda: v.shown.view.eye is not None and v.shown.frame >= 2, timeout=20)
        assert not v.state.ground
    finally:
        v.close()
    v.recorder.write()
    rows = record.read(v.recorder.path)
    eyes = np.array([[float(r[f"eye_{a}"]) for a in "xyz"] for r in rows])
    looks = np.array([[float(r[f"look_{a}"]) for a in "xyz"] for r in rows])
    assert {r["camera"] for r in rows} <= {"orbit", "fly"} and "orbit" in {r["camera"] for r in rows}
    assert len({tuple(e) for e in eyes}) >= 3  # the camera path is recorded
    np.testing.assert_allclose(looks, np.repeat(looks[:1], len(looks), axis=0), atol=1e-5)  # around one target


def test_a_camera_path_replays_and_the_recording_replays_as_a_path(gl_display, office, tmp_path):
    """``camera_path``: the camera follows the path once the first snapshot is on screen, ends
    on its last pose, and the record's rows (t, eye, look, up, fov) read back as a camera path
    that passes through the poses the window showed."""
    from tracer.camera_path import CameraPath

    base = office.view("3")
    eye, look = np.asarray(base.eye, float), np.asarray(base.look_at, float)
    end_eye = eye + np.array([0.3, 0.0, 0.0])
    rows = ["t,eye_x,eye_y,eye_z,look_x,look_y,look_z,up_x,up_y,up_z,fov"]
    for t, e in ((0.0, eye), (0.2, eye), (0.8, end_eye)):
        rows.append(",".join(str(float(v)) for v in (t, *e, *look, 0.0, 1.0, 0.0, base.fov_deg)))
    path = CameraPath.from_csv("\n".join(rows) + "\n")
    start = path.view(0.0, base.width, base.height, name=base.name)
    from app.interactive.session import Settings
    from app.viewer.record import Recorder
    from app.viewer.window import Viewer

    v = Viewer(office, start, Settings(fps=20.0), window_size=WINDOW, visible=False, ui_fps=60.0, render_size=RES,
               screenshot_dir=tmp_path / "shots", recorder=Recorder(tmp_path / "flight.csv"), camera_path=path)
    try:
        assert v.wait_for(lambda: v.shown is not None, timeout=60), v.state.error
        assert v.controller.replaying
        assert v.wait_for(lambda: not v.controller.replaying, timeout=30)
        assert v.wait_for(lambda: v.shown is not None and np.allclose(v.shown.view.eye, end_eye), timeout=30)
        v.controller.recorder.write()
    finally:
        v.close()
    flight = CameraPath.read(tmp_path / "flight.csv")
    assert flight.duration > 0.5
    last = flight.pose(flight.duration)
    np.testing.assert_allclose(last.eye, end_eye, atol=1e-6)
    np.testing.assert_allclose(last.look_at, look, atol=1e-6)
