"""The composite shader (shaders/composite.frag) against its numpy twin,
app.viewer.composite.composite_reference.

On Mesa llvmpipe both round every float32 operation the same way (no fused
multiply-add, denormals flushed, which the reference emulates), and the sRGB code is
found by comparisons against float32 thresholds instead of a GPU pow, so the GL
output must equal the reference exactly: RGBA8 'display' codes and RGBA32F
'linear' values alike.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.viewer.composite import (COMPONENTS, MODES, PRESETS, TONEMAPS, Compositor, composite_reference,
                                  create_headless_context, letterbox, preset_weights, srgb_thresholds)
from app.errors import GLUnavailable
from app.files.imageio import tonemap as png_tonemap

H, W = 23, 37  # non-square, odd: a row/column flip or transpose cannot pass

WEIGHT_SETS = [
    *(preset_weights(p) for p in PRESETS),
    {"D": 0.3, "ID": 1.7, "IG": 0.0, "IS": 2.5, "H": -0.25},
    {"IS": 1.0},
    {"D": 2.0, "ID": 2.0, "H": 1.0},                 # +Inf + -Inf at texel (2, 3): NaN -> 0
    {},
]
EXPOSURES = [0.0, -2.0, 1.37, 6.0]


def hdr_images(rng: np.random.Generator, h: int = H, w: int = W) -> dict[str, np.ndarray]:
    """Random radiance per component: log-normal with values far above 1, zeros,
    negatives, NaN/Inf texels, denormals, and texels that overflow once weighted."""
    images = {}
    for name in COMPONENTS:
        a = np.exp(rng.normal(-1.0, 2.0, (h, w, 3)))
        a[rng.random((h, w, 3)) < 0.1] = 0.0
        a[rng.random((h, w, 3)) < 0.05] *= -1.0
        images[name] = a
    d, i = images["D"], images["ID"]
    d[0, 0] = [np.nan, np.inf, -np.inf]
    i[1, 2] = [np.nan, np.nan, np.nan]
    d[2, 3], i[2, 3] = 3e38, -3e38             # weighted by 2 and 2: Inf - Inf
    d[3, 4], i[3, 4] = 3e38, 3e38              # overflow to +Inf
    d[4, 5] = [1e-40, -1e-40, 1e-39]           # denormals
    i[h - 1, w - 1] = 1e300                    # float64 beyond float32: Inf after the cast
    images["IG"][5, 6] = 1e-20                 # products below FLT_MIN
    return images


@pytest.fixture(scope="module")
def images():
    return hdr_images(np.random.default_rng(7))


@pytest.fixture
def compositor(ctx):
    comp = Compositor(ctx)
    yield comp
    comp.release()


def upload_all(comp: Compositor, images: dict[str, np.ndarray]) -> None:
    for name, a in images.items():
        comp.upload(name, a)


# ---------------------------------------------------------------- numpy only

def test_thresholds_are_the_png_writers_code_boundaries():
    t = srgb_thresholds()
    assert t.dtype == np.float32 and t.shape == (256,)
    k = np.arange(1, 256)
    assert np.array_equal(png_tonemap(t[1:], 1.0), k)
    below = np.nextafter(t[1:], np.float32(0.0))
    assert np.array_equal(png_tonemap(below, 1.0), k - 1)


def test_clip_display_is_the_png_tonemap_of_the_linear_sum(images):
    rng = np.random.default_rng(1)
    t = srgb_thresholds()[1:]
    near = np.concatenate([t, np.nextafter(t, np.float32(0)), np.nextafter(t, np.float32(2))])
    values = np.concatenate([near, rng.uniform(-0.5, 1.5, 3 * 6 * W * H - near.size)])
    d = values.astype(np.float32).reshape(6 * H, W, 3)
    assert np.array_equal(composite_reference({"D": d}, {"D": 1.0}), png_tonemap(d, 1.0))
    for weights in WEIGHT_SETS:
        linear = composite_reference(images, weights, 1.37, "clip", "linear")
        display = composite_reference(images, weights, 1.37, "clip", "display")
        assert np.array_equal(display, png_tonemap(linear, 1.0))


def test_reference_maps_non_finite_texels_to_zero():
    a = np.full((2, 3, 3), 0.5)
    b = np.full((2, 3, 3), 0.25)
    b[0, 0] = [np.nan, np.inf, -np.inf]
    out = composite_reference({"D": a, "ID": b}, {"D": 1.0, "ID": 1.0}, mode="linear")
    assert np.array_equal(out[0, 0], [0.5, 0.5, 0.5])
    assert np.array_equal(out[1, 1], [0.75, 0.75, 0.75])


@pytest.mark.parametrize("tonemap", TONEMAPS)
def test_reference_tonemaps_are_monotone_and_bounded(tonemap):
    x = np.geomspace(1e-6, 1e6, 4000).astype(np.float32)
    grey = np.repeat(x[None, :, None], 3, axis=2)
    codes = composite_reference({"D": grey}, {"D": 1.0}, tonemap=tonemap)[0, :, 0].astype(int)
    assert np.all(np.diff(codes) >= 0)
    assert codes[0] == 0 and codes[-1] == 255


def test_bad_parameters_are_refused(images):
    for kwargs in ({"weights": {"X": 1.0}}, {"weights": {"D": np.nan}},
                   {"exposure_stops": np.inf}, {"exposure_stops": 1000.0},
                   {"tonemap": "filmic"}, {"mode": "srgb"}):
        args = {"images": images, "weights": {"D": 1.0}, **kwargs}
        with pytest.raises(ValueError):
            composite_reference(**args)


@pytest.mark.parametrize("image, window, expected", [
    ((200, 100), (400, 400), (0, 100, 400, 200)),   # wide image: bars above and below
    ((100, 200), (400, 400), (100, 0, 200, 400)),   # tall image: bars left and right
    ((100, 100), (300, 300), (0, 0, 300, 300)),     # equal aspect: fills
    ((64, 48), (128, 96), (0, 0, 128, 96)),
    ((37, 23), (100, 60), (1, 0, 97, 60)),
    ((100, 50), (0, 0), (0, 0, 0, 0)),              # minimised window
    ((100, 50), (0, 300), (0, 0, 0, 0)),
    ((0, 0), (640, 480), (0, 0, 0, 0)),             # no image yet
    ((1, 1), (1, 1), (0, 0, 1, 1)),
    ((37, 23), (1, 1), (0, 0, 1, 1)),
])
def test_letterbox_cases(image, window, expected):
    assert letterbox(*image, *window) == expected


def test_letterbox_keeps_the_aspect_and_fits():
    rng = np.random.default_rng(3)
    for iw, ih, ww, wh in rng.integers(1, 3000, (500, 4)):
        x, y, w, h = letterbox(iw, ih, ww, wh)
        assert 0 <= x and 0 <= y and x + w <= ww and y + h <= wh
        assert w == ww or h == wh                   # as large as fits
        assert abs(x - (ww - x - w)) <= 1 and abs(y - (wh - y - h)) <= 1   # centred
        # aspect kept to within rounding of the shorter side
        assert abs(w * ih - h * iw) <= max(iw, ih)


# ---------------------------------------------------------------- GL

def test_missing_egl_is_one_clear_error(monkeypatch):
    monkeypatch.setenv("GLCONTEXT_LINUX_LIBEGL", "/nonexistent/libEGL.so.1")
    with pytest.raises(GLUnavailable) as info:
        create_headless_context()
    message = str(info.value)
    assert "\n" not in message and "libegl1" in message and "libgl1-mesa-dri" in message


@pytest.mark.parametrize("tonemap", TONEMAPS)
def test_gl_equals_reference(compositor, images, tonemap):
    upload_all(compositor, images)
    for weights in WEIGHT_SETS:
        for stops in EXPOSURES:
            for mode in MODES:
                got = compositor.render(weights, stops, tonemap, mode)
                want = composite_reference(images, weights, stops, tonemap, mode)
                assert got.shape == (H, W, 3) and got.dtype == want.dtype
                if mode == "linear":
                    assert np.all(np.isfinite(got))
                diff = np.argwhere(got != want)
                assert diff.size == 0, (f"{tonemap} {mode} {weights} {stops}: {len(diff)} texels differ, "
                                        f"first {diff[0]}: GL {got[tuple(diff[0])]} numpy {want[tuple(diff[0])]}")


def test_gl_clip_is_the_png_writer(compositor, images):
    d = np.nan_to_num(images["D"], nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)
    compositor.upload("D", d)
    assert np.array_equal(compositor.render({"D": 1.0}), png_tonemap(d, 1.0))


def test_gl_orientation(compositor):
    """Row 0 of the input is row 0 of the read-back; column order is kept."""
    img = np.zeros((H, W, 3))
    img[0, 0] = [1.0, 0.0, 0.0]          # top-left red
    img[0, W - 1] = [0.0, 1.0, 0.0]      # top-right green
    img[H - 1, 0] = [0.0, 0.0, 1.0]      # bottom-left blue
    compositor.upload("D", img)
    out = compositor.render({"D": 1.0})
    assert np.array_equal(out, (img * 255).astype(np.uint8))


def test_no_nan_or_inf_reaches_the_screen(compositor):
    bad = np.full((4, 5, 3), np.nan)
    bad[1] = np.inf
    bad[2] = -np.inf
    for name in COMPONENTS:
        compositor.upload(name, bad)
    for tonemap in TONEMAPS:
        assert not compositor.render(preset_weights("gold"), 3.0, tonemap).any()
        assert not compositor.render(preset_weights("gold"), 3.0, tonemap, "linear").any()


def test_gl_resize_and_absent_components(compositor, images):
    upload_all(compositor, images)
    assert compositor.size == (W, H) and compositor.present == COMPONENTS
    gold = preset_weights("gold")
    assert np.array_equal(compositor.render(gold, 0.5, "aces"),
                          composite_reference(images, gold, 0.5, "aces"))

    small = hdr_images(np.random.default_rng(11), 9, 16)
    compositor.upload("IG", small["IG"])              # new size: the others become absent
    assert compositor.size == (16, 9) and compositor.present == ("IG",)
    want = composite_reference({"IG": small["IG"]}, gold, 0.5, "aces")
    assert np.array_equal(compositor.render(gold, 0.5, "aces"), want)
    compositor.upload("D", small["D"])
    compositor.clear("IG")
    assert compositor.present == ("D",)
    for mode in MODES:
        assert np.array_equal(compositor.render(gold, -1.0, "reinhard", mode),
                              composite_reference({"D": small["D"]}, gold, -1.0, "reinhard", mode))

    upload_all(compositor, images)                    # and back
    for mode in MODES:
        assert np.array_equal(compositor.render(gold, 0.0, "clip", mode),
                              composite_reference(images, gold, 0.0, "clip", mode))


def test_gl_draw_into_a_letterboxed_viewport(ctx, compositor, images):
    """draw() writes the image into the viewport only (here 2x, so nearest sampling is exact)."""
    upload_all(compositor, images)
    weights = preset_weights("silver")
    window = (90, 60)
    viewport = (5, 7, 2 * W, 2 * H)
    previous = ctx.fbo or ctx.detect_framebuffer(0)
    colour = ctx.renderbuffer(window, 4)
    screen = ctx.framebuffer([colour])
    try:
        screen.use()
        screen.clear(0.2, 0.4, 0.6, 1.0)
        compositor.draw(weights, 1.0, "reinhard", viewport)
        assert ctx.viewport == viewport
        pixels = np.frombuffer(screen.read(components=3), np.uint8).reshape(window[1], window[0], 3)
        pixels = pixels[::-1]                          # GL rows are bottom-up
        x, y, w, h = viewport
        top = window[1] - (y + h)
        inside = pixels[top:top + h, x:x + w]
        want = composite_reference(images, weights, 1.0, "reinhard").repeat(2, axis=0).repeat(2, axis=1)
        assert np.array_equal(inside, want)
        mask = np.ones(pixels.shape[:2], bool)
        mask[top:top + h, x:x + w] = False
        assert np.all(pixels[mask] == np.array([51, 102, 153], np.uint8))
        compositor.draw(weights, 1.0, "clip", (0, 0, 0, 0))   # a minimised window: nothing, no error
    finally:
        previous.use()  # never leave a released framebuffer bound
        screen.release()
        colour.release()


def test_gl_refuses_bad_input(compositor):
    with pytest.raises(ValueError):
        compositor.render({"D": 1.0})                 # nothing uploaded
    with pytest.raises(ValueError):
        compositor.upload("X", np.zeros((2, 2, 3)))
    with pytest.raises(ValueError):
        compositor.clear("X")
    with pytest.raises(ValueError):
        compositor.upload("D", np.zeros((2, 2)))
    with pytest.raises(ValueError):
        compositor.upload("D", np.zeros((2, 2, 3), np.uint8))
    compositor.upload("D", np.zeros((2, 2, 3)))
    with pytest.raises(ValueError):
        compositor.render({"D": 1.0}, tonemap="filmic")


@pytest.mark.parametrize("require, expect_rc, expect_text", [
    ("1", 1, "PIC_REQUIRE_GL=1 but no headless OpenGL"),
    ("", 0, "SKIPPED"),
])
def test_without_egl_gl_tests_fail_only_when_required(require, expect_rc, expect_text):
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "GLCONTEXT_LINUX_LIBEGL": "/nonexistent/libEGL.so.1", "PIC_REQUIRE_GL": require}
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider",
                          f"{Path(__file__).name}::test_gl_orientation"],
                         cwd=root / "tests", env=env, capture_output=True, text=True, timeout=120)
    output = run.stdout + run.stderr
    assert run.returncode == expect_rc, output
    assert expect_text in output, output
