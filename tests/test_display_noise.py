"""The display slope of the session's noise measure (app.interactive.noise): the derivative of the
displayed value srgb(clip(scale x)), checked by finite differences and at its limits."""
import numpy as np

from app.interactive.noise import display_slope


def srgb(v):
    v = np.clip(v, 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)


def test_display_slope_is_the_derivative_of_the_displayed_value():
    rng = np.random.default_rng(3)
    for scale in (0.5, 2.0):
        # inside the curve, away from the kink at 0.0031308 and the clip at 1 (in scale * x)
        y = np.concatenate([rng.uniform(0.0001, 0.003, 50), rng.uniform(0.004, 0.99, 200)])
        x = (y / scale).reshape(-1, 5)
        h = 1e-7 * x
        fd = (srgb(scale * (x + h)) - srgb(scale * (x - h))) / (2 * h)
        np.testing.assert_allclose(display_slope(x, scale), fd, rtol=1e-5)


def test_display_slope_at_its_limits():
    x = np.array([[-1.0, 0.0, 0.5], [1.0, 7.0, np.inf], [np.nan, -np.inf, 0.25]])
    s = display_slope(x, 2.0)
    # black and below: the linear toe's slope; clipped to white (and NaN): 0
    np.testing.assert_array_equal(s[0, :2], 12.92 * 2.0)
    np.testing.assert_array_equal(s[1], 0.0)
    assert s[2, 0] == 0.0 and s[2, 1] == 12.92 * 2.0
    assert s.shape == x.shape and np.all(np.isfinite(s))
