"""Temporal smoothing of per-frame indicators (for the interactive viewer).

The office weights amplify indicator changes by thousands (see
``MetricResult.gradient``), so per-frame jitter of the visible materials (camera
motion, sub-pixel jitter of the G-buffer) would make the importances, and with
them the sample allocation, flicker.  An exponential moving average in time
with time constant ``tau`` damps that:

    x_smooth <- x_smooth + (1 - exp(-dt / tau)) * (x_frame - x_smooth)

Default ``tau = 0.25 s``: at 30 frames/s it averages about 2 tau fps = 15
frames (the EMA's variance reduction is alpha / (2 - alpha) ~ 1/15), cutting
indicator noise by ~4x, while a real change of view is followed to 95 % within
3 tau = 0.75 s, about the time a user takes to settle after a camera move.
Call :meth:`reset` on a cut (new view loaded) so the old view does not bleed in.

A convex combination of points with ``sum x = 1`` keeps ``sum x = 1``, so the
smoothed indicators stay valid.  Empty-view frames are not averaged in: they
carry no material information (see ``metric.indicators``).

Lobe presence (``Indicators.lobes``) is not averaged: the smoothed value carries
the latest frame's, because a component whose lobe the current frame does not
show is exactly zero in the current image, whatever the recent frames held.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import MetricInputError
from .indicators import EMPTY_VIEW, Indicators

DEFAULT_TIME_CONSTANT_S = 0.25


class IndicatorSmoother:
    """Exponential moving average of indicators over frames with time constant ``tau`` (s)."""

    def __init__(self, time_constant: float = DEFAULT_TIME_CONSTANT_S):
        if not (isinstance(time_constant, (int, float)) and math.isfinite(time_constant) and time_constant >= 0):
            raise MetricInputError(f"smoother: time_constant must be finite and >= 0, got {time_constant!r}")
        self.time_constant = float(time_constant)
        self._state: np.ndarray | None = None
        self._lobes = None

    def reset(self) -> None:
        """Forget the history (camera cut, new scene)."""
        self._state = None
        self._lobes = None

    @property
    def value(self) -> Indicators:
        """The current smoothed indicators (the empty-view fallback before any frame)."""
        if self._state is None:
            return EMPTY_VIEW
        s = self._state
        return Indicators(float(s[0]), float(s[1]), float(s[2]), float(s[3]), False, self._lobes)

    def update(self, frame: Indicators, dt: float) -> Indicators:
        """Fold in one frame's indicators measured ``dt`` seconds after the previous one."""
        if not (math.isfinite(dt) and dt >= 0):
            raise MetricInputError(f"smoother: dt must be finite and >= 0, got {dt!r}")
        if frame.empty:
            return self.value
        x = frame.as_array()
        self._lobes = frame.lobes
        if self._state is None or self.time_constant == 0.0:
            self._state = x
        else:
            alpha = -math.expm1(-dt / self.time_constant)
            self._state = self._state + alpha * (x - self._state)
        return self.value
