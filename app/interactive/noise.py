"""Convergence of a component as the viewer sees it (docs/design.md, section 3, step 3 of the
per-frame loop, and section 5 on the noise ratio the allocation uses).

c_j = clamp(1 - noise_j / signal_j, 0, 1), with noise and signal measured on the displayed
(tone-mapped) image: each pixel's standard error and mean are scaled by the slope of the
display mapping at the current estimate of the composite there.  Directly seen emitters
clip to white, where the slope is 0, so the jittered edges of lights (which dominate the
radiance variance) do not count, exactly as they do not show.
"""
from __future__ import annotations

import numpy as np


def display_slope(image: np.ndarray, scale: float) -> np.ndarray:
    """d/dx of the display mapping srgb(clip(scale * x)) at ``image`` (same shape)."""
    y = np.asarray(image, np.float64) * scale
    inside = (y > 0.0) & (y < 1.0)
    ys = np.where(inside, y, 1.0)
    d = np.where(ys <= 0.0031308, 12.92, (1.055 / 2.4) * np.power(np.maximum(ys, 1e-12), 1.0 / 2.4 - 1.0))
    return np.where(inside, d * scale, np.where(y <= 0.0, 12.92 * scale, 0.0))


def relative_noise(mean: np.ndarray, mean_variance: np.ndarray, slope: np.ndarray) -> tuple[float, float, float]:
    """(noise, signal, noise/signal) of one component on the display.

    noise = RMS over pixels and channels of slope * standard error of the mean;
    signal = RMS of slope * mean.  The ratio is inf when the signal is 0 but noise is not,
    and 0 when both are 0.
    """
    s = np.asarray(slope, np.float64)
    noise = float(np.sqrt(np.mean(s * s * np.maximum(mean_variance, 0.0)))) if s.size else 0.0
    signal = float(np.sqrt(np.mean((s * mean) ** 2))) if s.size else 0.0
    if signal > 0.0:
        return noise, signal, noise / signal
    return noise, signal, (np.inf if noise > 0.0 else 0.0)


def convergence(ratio: float) -> float:
    """c = clamp(1 - noise/signal, 0, 1)."""
    if not np.isfinite(ratio):
        return 0.0
    return float(min(1.0, max(0.0, 1.0 - ratio)))


def true_relative_error(mean: np.ndarray, reference: np.ndarray, slope: np.ndarray) -> float:
    """RMS display-space error of ``mean`` against ``reference`` over the reference's RMS signal
    (the oracle's stand-in for noise/signal)."""
    s = np.asarray(slope, np.float64)
    err = float(np.sqrt(np.mean((s * (mean - reference)) ** 2)))
    sig = float(np.sqrt(np.mean((s * reference) ** 2)))
    return err / sig if sig > 0.0 else (np.inf if err > 0.0 else 0.0)
