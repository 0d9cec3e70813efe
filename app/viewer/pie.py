"""The allocation pie chart: what share of the frame's tracing work went to each component.

The slices are the snapshot's ``shares``: of the rays the tracer cast in the frame just
shown, the fraction each component's estimator consumed (D's camera and shadow rays, the
rays of paths that continued into ID, IG, IS or H). Under the perceptual policy this is
where the allocation put the frame's time; under ``full`` it is what the plain path tracer
spends per class. With the irradiance cache on, the first frame after a camera move also
shows a ``cache`` slice: the share of that frame's work (the cache's update and fill, in
seconds, against the frame's tracing seconds) the cache took. Each slice has one fixed
colour (:data:`COLOURS`). Slices start at 12 o'clock and run counter-clockwise in the order
D, ID, IG, IS, H, cache (implot's convention).

:func:`slices` is the geometry (pure), :func:`draw` the implot drawing inside the current
imgui window, and :func:`measure` reads the slices back from a screenshot (for tests and
for checking a recorded run).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tracer.path_classes import COMPONENTS

COLOURS = {  # sRGB 8-bit, far apart so that a screenshot's pixels classify unambiguously
    "D": (242, 191, 51),    # direct: warm yellow
    "ID": (217, 77, 64),    # indirect diffuse: red
    "IG": (77, 153, 230),   # indirect glossy: blue
    "IS": (153, 102, 217),  # indirect specular: violet
    "H": (89, 191, 102),    # hybrid: green
}
NAMES = {"D": "direct", "ID": "indirect diffuse", "IG": "indirect glossy", "IS": "indirect specular",
         "H": "hybrid", "cache": "irradiance cache"}
COLOURS["cache"] = (222, 222, 222)  # the cache's update and fill after a move (Settings.cache): light grey
SLICES = (*COMPONENTS, "cache")
START_DEGREES = 90.0
RADIUS = 0.45  # of the plot's unit square


@dataclass(frozen=True)
class Slice:
    component: str
    share: float  # of the whole pie, sums to 1 over the slices
    start_deg: float  # counter-clockwise from the +x axis (screen right), y up
    end_deg: float


@dataclass(frozen=True)
class Geometry:
    """Where the pie was drawn: centre and radius in window pixels (x right, y down)."""

    cx: float
    cy: float
    radius: float


def normalised(shares: dict | None) -> dict[str, float]:
    """Shares of the five components and of the irradiance cache's update, non-negative and
    summing to 1 (all 0 when nothing was traced or the input is not finite)."""
    raw = {c: float((shares or {}).get(c, 0.0)) for c in SLICES}
    raw = {c: (v if math.isfinite(v) and v > 0.0 else 0.0) for c, v in raw.items()}
    total = sum(raw.values())
    if total <= 0.0:
        return {c: 0.0 for c in SLICES}
    return {c: v / total for c, v in raw.items()}


def slices(shares: dict | None) -> list[Slice]:
    """The pie's slices (components with a positive share), in drawing order."""
    out, angle = [], START_DEGREES
    for c, s in normalised(shares).items():
        if s <= 0.0:
            continue
        out.append(Slice(c, s, angle, angle + 360.0 * s))
        angle += 360.0 * s
    return out


def legend_label(component: str, share: float) -> str:
    return f"{component:<2} {100.0 * share:5.1f}%  {NAMES[component]}"


COLORMAP = "pic-components"


def _colour_vec(c: str):
    from imgui_bundle import imgui

    r, g, b = COLOURS[c]
    return imgui.ImVec4(r / 255.0, g / 255.0, b / 255.0, 1.0)


def draw(shares: dict | None, size: float, empty: str = "nothing traced in this frame") -> Geometry | None:
    """Draw the pie (implot) and its legend (imgui) in the current window; returns where the
    pie is, or None when nothing was drawn (no plot space, nothing traced)."""
    from imgui_bundle import imgui, implot

    values = normalised(shares)
    colormap = implot.get_colormap_index(COLORMAP)  # one per implot context
    if colormap < 0:
        colours = np.array([[*COLOURS[c], 255] for c in SLICES], np.float32) / 255.0
        colormap = implot.add_colormap(COLORMAP, colours, True)
    geometry = None
    implot.push_colormap(colormap)
    flags = (implot.Flags_.equal | implot.Flags_.no_legend | implot.Flags_.no_inputs
             | implot.Flags_.no_menus | implot.Flags_.no_box_select | implot.Flags_.no_mouse_text
             | implot.Flags_.no_frame | implot.Flags_.no_title)
    if implot.begin_plot("##allocation", imgui.ImVec2(size, size), flags):
        axis = implot.AxisFlags_.no_decorations | implot.AxisFlags_.lock
        implot.setup_axes("", "", axis, axis)
        implot.setup_axes_limits(0.0, 1.0, 0.0, 1.0, imgui.Cond_.always)
        if sum(values.values()) > 0.0:
            # Every component every frame, in a fixed order: implot gives an item its colour
            # when it is first plotted, so the colours stay fixed (a zero share draws nothing).
            labels = [f"{c}###{c}" for c in SLICES]
            implot.plot_pie_chart(labels, np.array([values[c] for c in SLICES], np.float64),
                                  0.5, 0.5, RADIUS, "", START_DEGREES)
            centre = implot.plot_to_pixels(0.5, 0.5)
            edge = implot.plot_to_pixels(0.5 + RADIUS, 0.5)
            geometry = Geometry(float(centre.x), float(centre.y), float(edge.x - centre.x))
        implot.end_plot()
    implot.pop_colormap()
    if geometry is None:
        imgui.text_disabled(empty)
    for c in SLICES:
        if c == "cache" and values[c] <= 0.0:
            continue  # only while the irradiance cache takes part of the work
        imgui.color_button(f"##swatch{c}", _colour_vec(c), imgui.ColorEditFlags_.no_tooltip,
                           imgui.ImVec2(12, 12))
        imgui.same_line()
        imgui.text(legend_label(c, values[c]))
    return geometry


def classify(pixels: np.ndarray, tolerance: float = 24.0) -> np.ndarray:
    """(N, 3) uint8 sRGB -> (N,) index into SLICES of the nearest slice colour, or -1
    where no colour is within ``tolerance`` (Euclidean, 8-bit units)."""
    ref = np.array([COLOURS[c] for c in SLICES], np.float64)
    d = np.linalg.norm(pixels.astype(np.float64)[:, None, :] - ref[None], axis=2)
    best = np.argmin(d, axis=1)
    return np.where(d[np.arange(len(best)), best] <= tolerance, best, -1)


def measure(rgb: np.ndarray, geometry: Geometry, *, radius_fraction: float = 0.7,
            samples: int = 1440) -> dict[str, float]:
    """Shares read back from a screenshot: the fraction of points on a circle of
    ``radius_fraction`` times the pie's radius whose colour is each component's.

    rgb : (H, W, 3) uint8, row 0 at the top (as a PNG). Points of no component's colour
    (anti-aliased slice borders) are left out of the fractions' denominator."""
    t = np.radians(START_DEGREES + 360.0 * (np.arange(samples) + 0.5) / samples)
    r = radius_fraction * geometry.radius
    x = np.floor(geometry.cx + r * np.cos(t)).astype(int)
    y = np.floor(geometry.cy - r * np.sin(t)).astype(int)  # screen y runs down
    inside = (x >= 0) & (y >= 0) & (x < rgb.shape[1]) & (y < rgb.shape[0])
    labels = classify(rgb[y[inside], x[inside]])
    known = labels >= 0
    n = max(int(known.sum()), 1)
    return {c: float(np.sum(labels == i)) / n for i, c in enumerate(SLICES)}
