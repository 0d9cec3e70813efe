"""Indicator response functions f1, f2, f3 (paper section 5.2, eqs 7-9).

The shipped parameter sets use the linear f1 (section 5.4), whose constants
fold into the eq 11/12 weights; f2 and f3 serve eq 10 and refits.
"""
from __future__ import annotations

import numpy as np

from .errors import MetricInputError

# Eq 8 diverges at x = 0, where indicators often sit (no specular surface in view).
F2_DEFAULT_FLOOR = 1e-3


def f1(x, b1: float = 0.0, b2: float = 1.0):
    """Eq. 7: linear response ``b1 + b2 * x``."""
    return b1 + b2 * np.asarray(x, dtype=np.float64)


def f2(x, b1: float = 1.0, b2: float = 1.0, s: float = 0.0, *, floor: float = F2_DEFAULT_FLOOR):
    """Eq. 8 as printed: ``b1 - b2 / x**(s + 1)``, rising to the ceiling b1.

    The printed form is infinite at x = 0; x is evaluated at ``max(x, floor)``
    so the response is finite everywhere (``floor`` > 0, default 1e-3, about one
    pixel's share of a 32x32 view).
    """
    if not floor > 0:
        raise MetricInputError(f"f2: floor must be positive, got {floor!r}")
    x = np.maximum(np.asarray(x, dtype=np.float64), floor)
    return b1 - b2 / x ** (s + 1.0)


def f3(x, b: float = 1.0, *, half: float = 0.5, steepness: float = 4.0):
    """Eq. 9 (garbled in the paper), read as a Hill sigmoid ``b * x**n / (x**n + h**n)``.

    What the text asks for: s-shaped, ``f3(0) = 0``, flat near 0 (small
    indicator values, which may be sampling noise, have little influence) and
    saturating at ``b`` for large values.  ``half`` (h) is the indicator value
    giving b/2, ``steepness`` (n > 1) sets how flat the foot is; the slope at 0
    is 0 for any n > 1.
    """
    if not half > 0:
        raise MetricInputError(f"f3: half must be positive, got {half!r}")
    if not steepness > 1:
        raise MetricInputError(f"f3: steepness must exceed 1 for an s-shape, got {steepness!r}")
    x = np.maximum(np.asarray(x, dtype=np.float64), 0.0)
    xn = x**steepness
    return b * xn / (xn + half**steepness)


RESPONSES = {"linear": f1, "ceiling": f2, "sigmoid": f3}
