"""The viewer's imgui panels: functions that take the UI state and the latest snapshot and
return :class:`Action` s. They make imgui calls only (no GL drawing, no session calls); the
controller applies the actions (:meth:`app.viewer.controller.Controller.apply`). The text of the
readouts comes from the pure functions :func:`metric_lines` and :func:`stats_rows`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from tracer.path_classes import COMPONENTS

from . import pie

POLICIES = ("perceptual", "balanced", "uniform", "full")  # 'oracle' needs a reference: bench only
MODES = ("fps", "quality")
PRESETS = ("D", "D+ID", "D+ID+IG", "silver", "gold")
TONEMAPS = ("clip", "reinhard", "aces")
IMPORTANCE_CHOICES = ("auto", "paper", "pooled", "equal", "file")
RENDER_SCALES = (0.125, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0)
PANEL_WIDTH = 380.0
PIE_SIZE = 190.0
MARGIN = 8.0
PIE_HEIGHT_GUESS = 330.0  # the allocation window's height before it was first drawn
STATUS_LINES = 2
MIN_IMAGE_SIDE = 64.0  # a free area narrower than this: the image takes the window under the panels
FPS_RANGE = (1.0, 60.0)
TARGET_RANGE = (0.5, 1.0)
EXPOSURE_RANGE = (-10.0, 10.0)

CONTROLS = ("Orbit: drag to turn about the model, right-drag to pan, scroll to dolly. Fly: WASD, Q/E "
            "move, drag to look, scroll sets the speed. O switches orbit/fly; R resets the camera; Space "
            "pauses; P or F12 screenshot; Tab hides the panels (the image takes the window); Esc quits.")
FLAG_TEXT = {  # the metric's flags in words (metric/model.py, app/interactive/importance.py)
    "empty_view": "nothing in view has a lobe: the metric has nothing to weigh",
    "r2_below_0": "predicted r2 below 0: clamped to 0 (extrapolation)",
    "r2_above_1": "predicted r2 above 1: clamped to 1 (extrapolation)",
    "outside_fitted": "outside the range the parameters were fitted on (extrapolation)",
    "importance_clamped": "importance came out negative and is clamped to 0 (extrapolation)",
    "absent": "no such lobe in view: importance 0",
}


@dataclass(frozen=True)
class Action:
    """What the user asked for. kinds and values:

    scene (source: str, view name or None), view (name), resolution (index into
    state.resolutions), settings (dict for Session.update), importance (name or path), preset,
    tonemap, auto_exposure (bool), exposure (stops), pause (bool), reset_camera, screenshot,
    camera_mode ('orbit' or 'fly'), ground (bool: the ground plane under the model),
    path (text of the scene path field), importance_path (text), pie_source ('measured' or
    'planned'), importance_choice (the combo: a named model or file), dismiss_error, quit."""

    kind: str
    value: object = None


@dataclass
class UIState:
    scenes: list[str]  # shipped scene names
    scene: str  # the current scene's name (or path)
    views: list[str]  # the current scene's view names
    view: str | None  # the selected view (None: a moved camera or a framed mesh)
    resolutions: list[tuple[int, int]]
    resolution: int  # index into resolutions
    policy: str = "perceptual"
    mode: str = "fps"
    fps: float = 10.0
    target: float = 0.9
    importance: str = "auto"  # auto | paper | pooled | equal | a .toml path
    importance_path: str = ""
    importance_choice: str = "auto"  # the combo: a named model or file (then importance_path)
    path: str = ""  # the scene path field
    preset: str = "gold"
    tonemap: str = "clip"
    auto_exposure: bool = True
    exposure: float = 0.0
    paused: bool = False
    loading: str | None = None  # what is being loaded
    error: str | None = None  # last error for the user (stays until dismissed)
    message: str | None = None  # last note (screenshot written...)
    camera_speed: float = 1.0
    camera_mode: str = "fly"  # orbit | fly (app.viewer.camera)
    ground: bool = False  # the model stands on the viewer's ground plane
    reproject: bool = False  # camera moves carry the samples (Settings.reproject)
    cache: bool = False  # ... and the irradiance cache fills what they cannot (Settings.cache)
    denoise: str | None = None  # a still view shown denoised (Settings.denoise: fast | balanced | high)
    ui_frame_ms: float = 0.0
    moved: bool = False  # the camera left the named view
    pie_source: str = "measured"  # measured: the frame's rays per component; planned: the allocation's seconds
    pie_values: dict | None = None  # the shares the pie drew last frame
    pie_geometry: pie.Geometry | None = None
    panel_rects: list = field(default_factory=list)  # (x, y, w, h) of the windows drawn, pixels
    item_rects: dict = field(default_factory=dict)  # widget name -> (x, y, w, h), pixels (tests)
    pie_height: float = PIE_HEIGHT_GUESS  # the allocation window's height last frame
    status_height: float = 0.0  # the status bar's height (set from the font on the first frame)
    status: str = ""  # the status bar's first line, set by the window each frame
    startup: object = None  # worker.Progress of the tracer's start, until its first snapshot
    loading_progress: object = None  # worker.Progress of the scene being loaded


@dataclass(frozen=True)
class Layout:
    """Where everything goes, in window pixels (x right, y down), each an (x, y, w, h).

    The panels form a column on the left (the control panel, the allocation pie under it);
    the status bar runs along the bottom of the rest; the image is letterboxed into what is
    left (``image_area``), so no panel ever covers it. Without the panels (Tab) the image
    area is the whole window."""

    panel: tuple[float, float, float, float] | None
    pie: tuple[float, float, float, float] | None
    status: tuple[float, float, float, float] | None
    image_area: tuple[float, float, float, float]


def layout(window_w: float, window_h: float, show_ui: bool, pie_height: float = PIE_HEIGHT_GUESS,
           status_height: float = 40.0) -> Layout:
    """The :class:`Layout` of a window (pure)."""
    w, h = float(window_w), float(window_h)
    if not show_ui:
        return Layout(None, None, None, (0.0, 0.0, w, h))
    column = MARGIN + PANEL_WIDTH
    pie_h = min(max(pie_height, 0.0), max(h - 2 * MARGIN, 0.0))
    pie_rect = (MARGIN, h - MARGIN - pie_h, PANEL_WIDTH, pie_h)
    panel_rect = (MARGIN, MARGIN, PANEL_WIDTH, max(h - 3 * MARGIN - pie_h, 0.0))
    free_w = w - column - MARGIN
    status_rect = (column + MARGIN, h - MARGIN - status_height, max(free_w - MARGIN, 0.0), status_height)
    area = (column + MARGIN, 0.0, max(free_w, 0.0), max(h - status_height - 2 * MARGIN, 0.0))
    if area[2] < MIN_IMAGE_SIDE or area[3] < MIN_IMAGE_SIDE:  # too small a window: under the panels
        area = (0.0, 0.0, w, h)
    return Layout(panel_rect, pie_rect, status_rect, area)


# ---------------------------------------------------------------- pure text

def explain_flag(flag: str) -> str:
    """One flag of the metric in words, e.g. ``importance_clamped:ID`` -> 'importance came out
    negative and is clamped to 0 (extrapolation)'; an unknown flag -> ''."""
    return FLAG_TEXT.get(flag.partition(":")[0], "")


def _fmt(v, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return format(f, spec) if math.isfinite(f) else str(f)


def metric_lines(snap) -> list[tuple[str, bool]]:
    """The metric readout of a snapshot: (text, is_warning) lines."""
    if snap is None:
        return [("no frame yet", False)]
    w = snap.weights
    lines = [(f"model {w.model}" + (f" (parameters {w.params})" if w.params else ""), False)]
    if w.indicators is not None:
        x_d, x_hg, x_lg, x_s = w.indicators
        lines.append((f"indicators x_d {x_d:.3f}  x_hg {x_hg:.3f}  x_lg {x_lg:.3f}  x_s {x_s:.3f}", False))
    lines.append((f"r2 {_fmt(w.r2)}", False))
    if w.importance:
        lines.append(("importance " + "  ".join(f"{c} {_fmt(w.importance.get(c))}"
                                                for c in ("ID", "IG", "IS")), False))
    lines.append(("weights " + "  ".join(f"{c} {_fmt(w.weight.get(c, 0.0))}" for c in COMPONENTS), False))
    lines += quality_lines(snap)
    if snap.converged:
        lines.append((f"target {snap.settings.target:g} reached: refinement stopped", False))
    for flag in w.flags:
        text = explain_flag(flag)
        lines.append((f"{flag} - {text}" if text else flag, not flag.startswith("absent:")))
    return lines


def quality_lines(snap) -> list[tuple[str, bool]]:
    """The two quality numbers and the convergence c_j both are made of (one dict, one frame).

    The quality fraction (what a quality target stops at) weighs every component the view has,
    D and H included, by its display weight; eq 14's predicted Q sums the metric's importances
    of ID, IG and IS only. Right after a change D converges first while the indirect
    components still read 0 (their noise is unknown until most pixels hold two samples), so
    the fraction rises while Q stays 0: the readout says so instead of showing two numbers
    that look contradictory."""
    conv = snap.convergence or {}
    weight = snap.weights.weight
    shown = [c for c in COMPONENTS if c in snap.components]
    present = [c for c in shown if weight.get(c, 0.0) > 0.0] or ["D"]
    lines = [("convergence " + "  ".join(f"{c} {conv.get(c, 0.0):.2f}" for c in shown), False)]
    lines.append((f"quality fraction {snap.quality:.3f}: weights x convergence over {', '.join(present)}", False))
    q_max = snap.converged_quality
    share = f"{100.0 * snap.predicted_quality / q_max:.0f}%" if q_max and q_max > 0 else "-"
    lines.append((f"predicted Q {snap.predicted_quality:.3f} of {_fmt(q_max)} ({share}; eq 14 over ID, IG, IS "
                  "only: importances x convergence)", False))
    unmeasured = [c for c in present if conv.get(c, 0.0) <= 0.0]
    if unmeasured and len(unmeasured) < len(present):
        lines.append((f"{', '.join(unmeasured)} at 0: not measured yet (most pixels need two samples of "
                      f"{'it' if len(unmeasured) == 1 else 'them'}) or noisier than their signal", False))
    return lines


def stats_rows(snap, ui_frame_ms: float = 0.0) -> list[tuple[str, str]]:
    """(label, value) rows of the stats panel."""
    rows = [("window frame", f"{ui_frame_ms:.1f} ms")]
    if snap is None:
        return rows
    rows += [
        ("session frame", f"{snap.frame} ({snap.elapsed:.1f} s since a change)"),
        ("frame time", f"{1e3 * snap.frame_seconds:.1f} ms (tracing {1e3 * snap.trace_seconds:.1f})"),
        ("metric", f"{snap.metric_ms:.2f} ms"),
        ("rays/s", f"{snap.rays_per_second / 1e6:.2f} M"),
        ("spp", "  ".join(f"{c} {snap.spp.get(c, 0.0):.3g}" for c in snap.components)),
    ]
    if snap.discarded:
        rows.append(("discarded samples", str(snap.discarded)))
    hist = getattr(snap, "history", None)
    if hist is not None:
        rows.append(("carried by the last move", f"{100 * hist['pixels_kept']:.0f} % of pixels"))
        if hist.get("cache"):
            c = hist["cache"]
            rows.append(("irradiance cache", f"{c['cells']} cells ({100 * c['fill']:.1f} % full, "
                                             f"{c['memory_bytes'] / 2**20:.1f} MB), {100 * hist['cache_filled']:.0f} % "
                                             f"of pixels filled, {c['hits']} hits"))
    return rows


def resolutions_for(width: int, height: int) -> list[tuple[int, int]]:
    """Render sizes offered for a base resolution (the scales of :data:`RENDER_SCALES`)."""
    out = []
    for s in RENDER_SCALES:
        size = (max(1, round(width * s)), max(1, round(height * s)))
        if size not in out:
            out.append(size)
    return out


# ---------------------------------------------------------------- imgui

def _combo(label: str, current: str, items, actions: list, kind: str) -> None:
    from imgui_bundle import imgui

    items = list(items)
    index = items.index(current) if current in items else -1
    changed, new = imgui.combo(label, index, items)
    if changed and 0 <= new < len(items) and items[new] != current:
        actions.append(Action(kind, items[new]))


def _red():
    from imgui_bundle import imgui

    return imgui.ImVec4(1.0, 0.45, 0.4, 1.0)


def _yellow():
    from imgui_bundle import imgui

    return imgui.ImVec4(1.0, 0.85, 0.35, 1.0)


def _pinned_flags():
    from imgui_bundle import imgui

    return (imgui.WindowFlags_.no_move | imgui.WindowFlags_.no_resize | imgui.WindowFlags_.no_collapse
            | imgui.WindowFlags_.no_saved_settings)


def panel(state: UIState, snap, where: Layout) -> list[Action]:
    """The control panel (left column, above the pie): scene, controller, display, metric, stats."""
    from imgui_bundle import imgui

    actions: list[Action] = []
    x, y, w, h = where.panel
    imgui.set_next_window_pos(imgui.ImVec2(x, y), imgui.Cond_.always)
    imgui.set_next_window_size(imgui.ImVec2(w, max(h, 60.0)), imgui.Cond_.always)
    imgui.set_next_window_bg_alpha(0.85)
    expanded, _ = imgui.begin("pic view", None, _pinned_flags())
    if expanded:
        _header(state)
        if imgui.collapsing_header("Scene and camera", imgui.TreeNodeFlags_.default_open):
            _scene_section(state, actions)
        if imgui.collapsing_header("Controller", imgui.TreeNodeFlags_.default_open):
            _controller_section(state, actions)
        if imgui.collapsing_header("Display", imgui.TreeNodeFlags_.default_open):
            _display_section(state, snap, actions)
        if imgui.collapsing_header("Metric", imgui.TreeNodeFlags_.default_open):
            for text, warn in metric_lines(snap):
                if warn:
                    imgui.push_text_wrap_pos(0.0)
                    imgui.text_colored(_yellow(), text)
                    imgui.pop_text_wrap_pos()
                else:
                    imgui.text_wrapped(text)
        if imgui.collapsing_header("Stats", imgui.TreeNodeFlags_.default_open):
            for label, value in stats_rows(snap, state.ui_frame_ms):
                imgui.text_wrapped(f"{label:<14} {value}")
        imgui.separator()
        imgui.push_style_color(imgui.Col_.text, imgui.get_style_color_vec4(imgui.Col_.text_disabled))
        imgui.text_wrapped(CONTROLS)
        imgui.pop_style_color()
    state.panel_rects.append(_rect())
    imgui.end()
    return actions


def status_height() -> float:
    """The status bar's height: :data:`STATUS_LINES` lines of the current font and padding."""
    from imgui_bundle import imgui

    style = imgui.get_style()
    return float(STATUS_LINES * imgui.get_frame_height_with_spacing() + 2 * style.window_padding.y)


def status_bar(state: UIState, where: Layout) -> list[Action]:
    """The status bar (bottom of the image area, fixed height): what the viewer is doing, and
    the last message or error. Messages appear here only, so no widget ever moves when one
    comes or goes; a long one is cut at the bar's edge and shown whole on hover."""
    from imgui_bundle import imgui

    actions: list[Action] = []
    x, y, w, h = where.status
    imgui.set_next_window_pos(imgui.ImVec2(x, y), imgui.Cond_.always)
    imgui.set_next_window_size(imgui.ImVec2(max(w, 1.0), h), imgui.Cond_.always)
    imgui.set_next_window_bg_alpha(0.85)
    flags = (_pinned_flags() | imgui.WindowFlags_.no_title_bar | imgui.WindowFlags_.no_scrollbar
             | imgui.WindowFlags_.no_scroll_with_mouse | imgui.WindowFlags_.no_focus_on_appearing)
    imgui.begin("##status", None, flags)
    imgui.align_text_to_frame_padding()
    _line(state.status or " ", _yellow() if state.status.startswith(("starting", "loading", "paused")) else None)
    if state.error:
        if imgui.small_button("dismiss"):
            actions.append(Action("dismiss_error"))
        imgui.same_line()
        _line(state.error, _red())
    else:
        imgui.align_text_to_frame_padding()
        _line(state.message or " ", None)
    state.panel_rects.append(_rect())
    imgui.end()
    return actions


def _line(text: str, colour) -> None:
    """One line of text, cut at the window's edge, whole in a tooltip when hovered."""
    from imgui_bundle import imgui

    if colour is None:
        imgui.text(text)
    else:
        imgui.text_colored(colour, text)
    if text.strip() and imgui.is_item_hovered():
        imgui.set_tooltip(text)


def _item_rect() -> tuple[float, float, float, float]:
    from imgui_bundle import imgui

    lo, hi = imgui.get_item_rect_min(), imgui.get_item_rect_max()
    return (float(lo.x), float(lo.y), float(hi.x - lo.x), float(hi.y - lo.y))


def _rect() -> tuple[float, float, float, float]:
    from imgui_bundle import imgui

    p, s = imgui.get_window_pos(), imgui.get_window_size()
    return (float(p.x), float(p.y), float(s.x), float(s.y))


def _header(state: UIState) -> None:
    from imgui_bundle import imgui

    w, h = state.resolutions[state.resolution]
    view = state.view if state.view and not state.moved else "(moved)" if state.view else "(free)"
    imgui.text(f"{state.scene} / {view}   {w}x{h}")
    imgui.text_disabled("Tab hides the panels")


def status_text(state: UIState, snap) -> str:
    """The status bar's first line: what the viewer is doing now."""
    if state.loading:
        return state.loading_progress.text() if state.loading_progress is not None else f"loading {state.loading} ..."
    if state.startup is not None:
        return state.startup.text()
    if snap is None:
        return "starting the tracer ..."
    if state.paused:
        return "paused (Space resumes)"
    if snap.converged:
        return "converged: the quality target is reached"
    return f"rendering: frame {snap.frame}, {snap.elapsed:.1f} s since the last change"


def _scene_section(state: UIState, actions: list) -> None:
    from imgui_bundle import imgui

    scene_items = list(state.scenes)
    if state.scene not in scene_items:
        scene_items.append(state.scene)
    index = scene_items.index(state.scene)
    changed, new = imgui.combo("scene", index, scene_items)
    if changed and new != index and new < len(state.scenes):
        actions.append(Action("scene", (scene_items[new], state.view)))
    if state.views:
        view_items = list(state.views)
        index = view_items.index(state.view) if state.view in view_items else -1
        changed, new = imgui.combo("view", index, view_items)
        if changed and 0 <= new < len(view_items):
            actions.append(Action("view", view_items[new]))
    changed, text = imgui.input_text_with_hint("##path", "scene .toml, .obj, .gltf or .glb path", state.path,
                                               imgui.InputTextFlags_.enter_returns_true)
    state.item_rects["path"] = _item_rect()
    if text != state.path:
        actions.append(Action("path", text))
    imgui.same_line()
    if (imgui.button("load") or changed) and text.strip():
        actions.append(Action("scene", (text.strip(), None)))
    state.item_rects["load"] = _item_rect()
    labels = [f"{w}x{h}" for w, h in state.resolutions]
    changed, new = imgui.combo("render size", state.resolution, labels)
    state.item_rects["render size"] = _item_rect()
    if changed and new != state.resolution:
        actions.append(Action("resolution", new))
    if imgui.button("reset camera (R)"):
        actions.append(Action("reset_camera"))
    state.item_rects["reset camera"] = _item_rect()
    imgui.same_line()
    if state.camera_mode == "orbit":
        imgui.text("scroll: dolly")
    else:
        imgui.text(f"speed {state.camera_speed:.3g}/s (scroll)")
    imgui.text("camera (O)")
    for mode in ("orbit", "fly"):
        imgui.same_line()
        if imgui.radio_button(mode, state.camera_mode == mode) and state.camera_mode != mode:
            actions.append(Action("camera_mode", mode))
        state.item_rects[f"camera {mode}"] = _item_rect()
    imgui.same_line()
    changed, on = imgui.checkbox("ground plane", state.ground)
    state.item_rects["ground"] = _item_rect()
    if changed:
        actions.append(Action("ground", bool(on)))


def _controller_section(state: UIState, actions: list) -> None:
    from imgui_bundle import imgui

    _combo("policy", state.policy, POLICIES, actions, "policy")
    state.item_rects["policy"] = _item_rect()
    if actions and actions[-1].kind == "policy":
        actions[-1] = Action("settings", {"policy": actions[-1].value})
    for mode, label in (("fps", "constant frame rate"), ("quality", "constant quality")):
        if imgui.radio_button(label, state.mode == mode) and state.mode != mode:
            actions.append(Action("settings", {"mode": mode}))
        if mode == "fps":
            imgui.same_line()
    if state.mode == "fps":
        changed, fps = imgui.slider_float("fps", float(state.fps), *FPS_RANGE, "%.1f")
        if changed and math.isfinite(fps) and fps > 0:
            actions.append(Action("settings", {"fps": float(fps)}))
    else:
        changed, target = imgui.slider_float("target", float(state.target), *TARGET_RANGE, "%.3f")
        if changed and math.isfinite(target) and 0 < target <= 1:
            actions.append(Action("settings", {"target": float(target)}))
    items = list(IMPORTANCE_CHOICES)
    current = state.importance_choice if state.importance_choice in items else "auto"
    changed, new = imgui.combo("importance", items.index(current), items)
    if changed and items[new] != current:
        actions.append(Action("importance_choice", items[new]))
        if items[new] != "file":
            actions.append(Action("importance", items[new]))
    if current == "file":
        changed, text = imgui.input_text_with_hint("##importance", "parameter .toml", state.importance_path,
                                                   imgui.InputTextFlags_.enter_returns_true)
        if text != state.importance_path:
            actions.append(Action("importance_path", text))
        imgui.same_line()
        if (imgui.button("use") or changed) and text.strip():
            actions.append(Action("importance", text.strip()))
        if state.importance not in IMPORTANCE_CHOICES:
            imgui.text_disabled(f"using {state.importance}")
    changed, on = imgui.checkbox("keep samples through moves", state.reproject)
    if changed:
        actions.append(Action("settings", {"reproject": bool(on)}))
    if state.reproject:
        imgui.same_line()
        changed, on = imgui.checkbox("irradiance cache", state.cache)
        if changed:
            actions.append(Action("settings", {"cache": bool(on)}))
    changed, paused = imgui.checkbox("pause (Space)", state.paused)
    if changed:
        actions.append(Action("pause", paused))


def _display_section(state: UIState, snap, actions: list) -> None:
    from imgui_bundle import imgui

    for i, preset in enumerate(PRESETS):
        if imgui.radio_button(preset, state.preset == preset) and preset != state.preset:
            actions.append(Action("preset", preset))
        if i < len(PRESETS) - 1:
            imgui.same_line()
    _combo("tone map", state.tonemap, TONEMAPS, actions, "tonemap")
    changed, auto = imgui.checkbox("auto exposure", state.auto_exposure)
    if changed:
        actions.append(Action("auto_exposure", auto))
    if state.auto_exposure:
        stops = math.log2(snap.exposure_scale) if snap is not None and snap.exposure_scale > 0 else 0.0
        imgui.same_line()
        imgui.text(f"{stops:+.2f} stops")
    else:
        changed, stops = imgui.slider_float("exposure", float(state.exposure), *EXPOSURE_RANGE, "%+.2f stops")
        if changed and math.isfinite(stops):
            actions.append(Action("exposure", float(stops)))
    changed, on = imgui.checkbox("denoise (Open Image Denoise)", state.denoise is not None)
    if changed:
        actions.append(Action("settings", {"denoise": "fast" if on else None}))
    if state.denoise is not None:
        imgui.same_line()
        imgui.text_disabled(denoise_status(snap))
        from ..interactive.session import DENOISE_QUALITIES

        qualities = list(DENOISE_QUALITIES)
        index = qualities.index(state.denoise) if state.denoise in qualities else 0
        changed, new = imgui.combo("denoise quality", index, qualities)
        if changed and 0 <= new < len(qualities) and qualities[new] != state.denoise:
            actions.append(Action("settings", {"denoise": qualities[new]}))
    if imgui.button("screenshot (P)"):
        actions.append(Action("screenshot"))


def denoise_status(snap) -> str:
    """What the denoise toggle's note says: the denoised frame shown and its cost, or why not."""
    if snap is None or snap.denoised is None:
        return "raw (the camera moves, or the first denoise runs)"
    d = snap.denoised
    behind = snap.frame - d.frame
    return f"{1e3 * d.seconds:.0f} ms" + (f", {behind} frame{'s' if behind != 1 else ''} behind" if behind else "")


def allocation_overlay(state: UIState, snap, where: Layout) -> list[Action]:
    """The pie chart (bottom of the left column): the measured share of the frame's tracing
    work per component (:mod:`app.viewer.pie`); records where the pie was drawn in
    ``state.pie_geometry`` and the window's height in ``state.pie_height``."""
    from imgui_bundle import imgui

    x, y, w, h = where.pie
    imgui.set_next_window_pos(imgui.ImVec2(x, y + h), imgui.Cond_.always, imgui.ImVec2(0.0, 1.0))
    imgui.set_next_window_size_constraints(imgui.ImVec2(w, 0.0), imgui.ImVec2(w, 1e6))
    imgui.set_next_window_bg_alpha(0.8)
    flags = (_pinned_flags() | imgui.WindowFlags_.always_auto_resize | imgui.WindowFlags_.no_focus_on_appearing)
    actions: list[Action] = []
    state.pie_geometry = None
    imgui.begin("allocation", None, flags)
    for source, label in (("measured", "rays traced"), ("planned", "planned time")):
        if imgui.radio_button(label, state.pie_source == source) and state.pie_source != source:
            actions.append(Action("pie_source", source))
        if source == "measured":
            imgui.same_line()
    state.pie_values = pie_shares(snap, state.pie_source)
    empty = "no frame yet" if snap is None else "nothing traced in this frame" \
        if state.pie_source == "measured" else f"the {snap.settings.policy} policy plans no allocation"
    state.pie_geometry = pie.draw(state.pie_values, PIE_SIZE, empty)
    rect = _rect()
    state.pie_height = rect[3]
    state.panel_rects.append(rect)
    imgui.end()
    return actions


def pie_shares(snap, source: str = "measured") -> dict[str, float]:
    """What the pie shows: ``measured``, the share of the frame's rays each component's
    estimator cast (Snapshot.shares); ``planned``, the allocation's planned share of the
    frame's seconds (Allocation.shares(); empty for the policies that do not allocate)."""
    if snap is None:
        return pie.normalised(None)
    if source == "planned":
        return pie.normalised(snap.allocation.shares() if snap.allocation is not None else None)
    return pie.normalised(snap.shares)
