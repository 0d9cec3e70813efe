"""The H (hybrid) row of a pooled parameter set: H's importance and its gradient."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .indicators import Indicators
from .model import INDIRECT_COMPONENTS, _gradient_eq12, check_indicators, estimate_r2, evaluate
from .params import MetricParams

# ------------------------------------------------------------------ H importance

@dataclass
class HResult:
    """The H row of a parameter set evaluated for one view (clamps as :func:`metric.evaluate`)."""

    raw: float
    importance: float
    gradient: np.ndarray  # (3,) d a_H / d (x_d, x_hg, x_lg), zero through an active clamp
    gradient_unclamped: np.ndarray  # (3,)
    present: bool
    flags: list[str] = field(default_factory=list)


def evaluate_h(indicators: Indicators, params: MetricParams) -> HResult | None:
    """Eq 12 (or eq 11) with the set's H row (``params.w_h``); None when it has none.

    Same rules as :func:`metric.evaluate`: r2 (eq 13) clamped to [0, 1], the
    importance clamped at >= 0; H is absent (importance 0, flag ``absent:H``)
    when the view has no indirect component at all (hybrid paths are made of
    indirect bounces).  ``MetricResult`` is unchanged: its three importances
    are ID, IG, IS.
    """
    if params.w_h is None:
        return None
    x4 = check_indicators(indicators)
    x = x4[:3]
    wh = np.asarray(params.w_h, dtype=np.float64).reshape(1, 5)
    c = params.c
    present = bool(any(indicators.present()))
    if params.model == "eq11":
        raw = float(wh[0, 0] + x @ wh[0, 2:])
        g_raw = wh[0, 2:].copy()
        g_clamped = g_raw
    else:
        r2_raw = float(estimate_r2(x, c))
        r2 = min(max(r2_raw, 0.0), 1.0)
        raw = float(wh[0, 0] + (1.0 - r2) * wh[0, 1] + r2 * (x @ wh[0, 2:]))
        g_raw = _gradient_eq12(x, r2_raw, c[1:], wh)[0]
        slope = c[1:] if 0.0 < r2_raw < 1.0 else np.zeros(3)
        g_clamped = _gradient_eq12(x, r2, slope, wh)[0]
    flags = []
    if not present:
        flags.append("absent:H")
    elif raw < 0.0:
        flags.append("importance_clamped:H")
    importance = max(raw, 0.0) if present else 0.0
    gradient = g_clamped if present and raw > 0.0 else np.zeros(3)
    return HResult(raw, importance, np.asarray(gradient, dtype=np.float64), np.asarray(g_raw), present, flags)


def importances(indicators: Indicators, params: MetricParams) -> dict[str, float]:
    """``{"ID", "IG", "IS"[, "H"]}``: :func:`metric.evaluate`'s importances, plus H when the
    set has an H row."""
    res = evaluate(indicators, params)
    out = {c: float(a) for c, a in zip(INDIRECT_COMPONENTS, res.importance)}
    h = evaluate_h(indicators, params)
    if h is not None:
        out["H"] = h.importance
    return out


def max_gradient(indicators: Indicators, params: MetricParams) -> dict[str, float]:
    """Max |d a_j / d x_k| over k (x_d, x_hg, x_lg) per component of the model as used
    (:attr:`MetricResult.gradient`), and ``"unclamped"``: the largest of the analytic gradient."""
    res = evaluate(indicators, params)
    out = {c: float(np.max(np.abs(g))) for c, g in zip(INDIRECT_COMPONENTS, res.gradient)}
    unclamped = float(np.max(np.abs(res.gradient_unclamped)))
    h = evaluate_h(indicators, params)
    if h is not None:
        out["H"] = float(np.max(np.abs(h.gradient)))
        unclamped = max(unclamped, float(np.max(np.abs(h.gradient_unclamped))))
    out["max"] = max(out[c] for c in out)
    out["unclamped"] = unclamped
    return out
