"""The session's display-space noise measure (app.noise) against direct numpy formulas."""
import numpy as np
import pytest

from app.noise import display_slope


def numpy_slope(image, scale):
    """The display mapping's derivative written out: srgb(clip(scale x)) for x in each range."""
    y = np.asarray(image, np.float64) * scale
    inside = (y > 0.0) & (y < 1.0)
    ys = np.where(inside, y, 1.0)
    d = np.where(ys <= 0.0031308, 12.92, (1.055 / 2.4) * np.power(np.maximum(ys, 1e-12), 1.0 / 2.4 - 1.0))
    return np.where(inside, d * scale, np.where(y <= 0.0, 12.92 * scale, 0.0))


def test_display_slope_matches_the_formula_in_every_range():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-1, 3, 500), [0.0, 1e-5, 0.0031308 / 2, 0.0031308 / 2 + 1e-9, 0.5, 0.9999,
                                                   1.0 / 2, 2.0, np.inf, -np.inf]]).reshape(-1, 3)[:170]
    for scale in (0.5, 2.0):
        np.testing.assert_allclose(display_slope(x, scale), numpy_slope(x, scale), rtol=1e-13, atol=0)
    # A finite-difference check of the derivative inside the curve's smooth part.
    y = np.array([0.01, 0.2, 0.7])
    srgb = lambda v: 1.055 * v ** (1 / 2.4) - 0.055  # noqa: E731
    h = 1e-7
    np.testing.assert_allclose(display_slope(y, 1.0), (srgb(y + h) - srgb(y - h)) / (2 * h), rtol=1e-6)
    assert display_slope(np.array([[np.nan, 0.1, 0.2]]), 1.0)[0, 0] == 0.0  # NaN never reaches the sums
