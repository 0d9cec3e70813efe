"""Importance, reliability and quality models (paper eqs 10-14) and their evaluation.

Conventions: the free indicator vector is ``x = (x_d, x_hg, x_lg)``; eqs 11-13
drop ``x_s = 1 - x_d - x_hg - x_lg``, so a derivative with respect to ``x_k``
moves reflectance share between lobe k and the specular lobe.  Components are
ordered ID, IG, IS everywhere.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import MetricInputError
from .indicators import SUM_TOLERANCE, Indicators
from .params import MetricParams, load_params

# The components the metric weighs (it predicts no importance for D, which is always rendered).
INDIRECT_COMPONENTS = ("ID", "IG", "IS")
COMPONENTS = INDIRECT_COMPONENTS  # the older name, still imported by app/commands/metric.py

# The paper's stimuli per view (section 4.1): D plus every subset of the
# indirect components, and gold (all paths).  Inclusion vectors over ID, IG, IS.
COMPOSITES = {
    "D": (0, 0, 0),
    "D+ID": (1, 0, 0),
    "D+IG": (0, 1, 0),
    "D+IS": (0, 0, 1),
    "D+ID+IG": (1, 1, 0),
    "D+ID+IS": (1, 0, 1),
    "D+IG+IS": (0, 1, 1),
    "D+ID+IG+IS": (1, 1, 1),
    "gold": (1, 1, 1),
}

# Values at most this far outside a fitted range still count as inside (rounding).
_REGION_TOLERANCE = 1e-9

# Flag prefixes that make MetricResult.extrapolated true.
EXTRAPOLATION_FLAGS = ("r2_", "outside_fitted", "importance_clamped")


def estimate_r2(x, c) -> np.ndarray:
    """Eq. 13: ``r2_hat = c_1 + c_d x_d + c_hg x_hg + c_lg x_lg`` (unclamped).

    x : (..., 3) free indicators; c : (4,).
    """
    x = np.asarray(x, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    return c[0] + x @ c[1:]


def importance_eq11(x, w) -> np.ndarray:
    """Eq. 11: ``a_j = w_1j + w_dj x_d + w_hgj x_hg + w_lgj x_lg``; w (3, 5) with w_2 unused."""
    x = np.asarray(x, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    return w[:, 0] + x @ w[:, 2:].T


def importance_eq12(x, r2, w) -> np.ndarray:
    """Eq. 12: ``a_j = w_1j + (1 - r2) w_2j + r2 (w_dj x_d + w_hgj x_hg + w_lgj x_lg)``.

    x : (..., 3); r2 : (...) ; w : (3, 5).  Returns (..., 3).
    """
    x = np.asarray(x, dtype=np.float64)
    r2 = np.asarray(r2, dtype=np.float64)[..., None]
    w = np.asarray(w, dtype=np.float64)
    return w[:, 0] + (1.0 - r2) * w[:, 1] + r2 * (x @ w[:, 2:].T)


def importance_eq10(x_d, x_g, x_s, w, response) -> np.ndarray:
    """Eq. 10: ``a_j = w_1j + w_dj f(x_d) + w_gj f(x_g) + w_sj f(x_s)``.

    w : (3, 4) columns w_1, w_d, w_g, w_s; ``response`` is a one-argument
    callable (e.g. ``functools.partial(metric.response.f3, b=1)``);
    ``x_g = x_hg + x_lg``.
    """
    w = np.asarray(w, dtype=np.float64)
    f = np.array([response(x_d), response(x_g), response(x_s)], dtype=np.float64)
    return w[:, 0] + w[:, 1:] @ f


def _gradient_eq12(x, r2, r2_slope, w) -> np.ndarray:
    """d a_j / d x_k of eq 12 with eq 13 inside: ``c_k (L_j - w_2j) + r2 w_kj``.

    ``r2_slope`` is d r2 / d x (the c_k, or zeros where r2 is clamped).
    Returns (3 components, 3 indicators).
    """
    linear = w[:, 2:] @ x  # L_j
    return np.outer(linear - w[:, 1], r2_slope) + r2 * w[:, 2:]


def quality(importance, inclusion, a_i: float = 0.0) -> float:
    """Eq. 14: ``Q = a_i + sum_j a_j c_j`` with inclusion ``c_j`` in [0, 1] per component.

    ``c_j`` = 0 omitted, 1 converged; the paper's binary inclusion is the special
    case.  ``a_i`` is the view's intercept (the direct-only image's scale
    value); the metric does not predict it, so 0 gives quality relative to D.
    """
    try:
        a_i = float(a_i)
    except (TypeError, ValueError):
        raise MetricInputError(f"a_i: not a number: {a_i!r}") from None
    if not np.isfinite(a_i):
        raise MetricInputError(f"a_i: must be a finite number, got {a_i!r}")
    c = np.asarray(inclusion, dtype=np.float64)
    if c.shape != (3,):
        raise MetricInputError(f"inclusion: expected 3 values for ID, IG, IS, got shape {c.shape}")
    if not np.all(np.isfinite(c)) or np.any(c < 0) or np.any(c > 1):
        raise MetricInputError(f"inclusion: values must lie in [0, 1], got {c.tolist()}")
    return float(a_i + np.asarray(importance, dtype=np.float64) @ c)


@dataclass
class MetricResult:
    """The metric evaluated for one view.

    r2, importance : after the stability clamps (r2 in [0, 1], importance >= 0)
    r2_raw : eq 13 before its clamp; importance_raw : eq 12 (with the clamped r2)
        before the importance clamp
    gradient : (3, 3) d importance_j / d (x_d, x_hg, x_lg) of the clamped model
        (zero where a clamp is active); gradient_unclamped: same for the raw
        eq 12 with the raw eq 13 inside.
    flags : "empty_view" and "absent:<comp>" (importance 0 exactly: the view has no
        lobe for that component) are informative; "r2_below_0", "r2_above_1",
        "outside_fitted:<name>" and "importance_clamped:<comp>" (eq 12 gave a
        negative importance to a component the view has) mark extrapolation.
    """

    params: str
    indicators: Indicators
    r2_raw: float
    r2: float
    importance_raw: np.ndarray
    importance: np.ndarray
    gradient: np.ndarray
    gradient_unclamped: np.ndarray
    flags: list[str] = field(default_factory=list)

    @property
    def extrapolated(self) -> bool:
        """True when the parameters are used outside what they were fitted on.

        A clamped importance counts: a fitted model that predicts a negative
        importance for a component the view has is outside its data.
        """
        return any(f.startswith(EXTRAPOLATION_FLAGS) for f in self.flags)

    def quality(self, inclusion, a_i: float = 0.0) -> float:
        """Eq. 14 with this view's (clamped) importances."""
        return quality(self.importance, inclusion, a_i)

    def composite_qualities(self, a_i: float = 0.0) -> dict[str, float]:
        """Predicted quality of the eight composites and gold.

        Gold adds the hybrid paths H, which the metric gives no importance (the
        paper's t-test found none), so Q(gold) = Q(D+ID+IG+IS).
        """
        return {name: self.quality(inc, a_i) for name, inc in COMPOSITES.items()}

    def as_dict(self, a_i: float = 0.0) -> dict:
        def by_comp(values):
            return {c: float(v) for c, v in zip(INDIRECT_COMPONENTS, values)}

        def grad(matrix):
            return {c: {"d_x_d": float(g[0]), "d_x_hg": float(g[1]), "d_x_lg": float(g[2])}
                    for c, g in zip(INDIRECT_COMPONENTS, matrix)}

        return {
            "params": self.params,
            "indicators": self.indicators.as_dict(),
            "r2_raw": self.r2_raw,
            "r2": self.r2,
            "importance_raw": by_comp(self.importance_raw),
            "importance": by_comp(self.importance),
            "present": {c: bool(p) for c, p in zip(INDIRECT_COMPONENTS, self.indicators.present())},
            "sensitivity": grad(self.gradient),
            "sensitivity_unclamped": grad(self.gradient_unclamped),
            "quality": self.composite_qualities(a_i),
            "extrapolated": self.extrapolated,
            "flags": list(self.flags),
        }


def _region_flags(x4: np.ndarray, r2_raw: float, region: dict) -> list[str]:
    values = {"x_d": x4[0], "x_hg": x4[1], "x_lg": x4[2], "x_s": x4[3], "r2_hat": r2_raw}
    flags = []
    for name, (lo, hi) in region.items():
        if not lo - _REGION_TOLERANCE <= values[name] <= hi + _REGION_TOLERANCE:
            flags.append(f"outside_fitted:{name}")
    return flags


def check_indicators(indicators: Indicators, where: str = "indicators") -> np.ndarray:
    """(4,) float64 of ``indicators`` after checking they lie on the simplex.

    Each value must be finite and in [0, 1], and ``x_d + x_hg + x_lg + x_s`` must
    be 1, both within ``SUM_TOLERANCE`` (1e-6, the bound
    :meth:`Indicators.from_values` uses).  Raises MetricInputError otherwise.
    """
    if not isinstance(indicators, Indicators):
        raise MetricInputError(f"{where}: expected metric.Indicators, got {type(indicators).__name__}")
    try:
        x4 = indicators.as_array()
    except (TypeError, ValueError):
        raise MetricInputError(f"{where}: not numbers: {tuple(indicators)[:4]!r}") from None
    names = ("x_d", "x_hg", "x_lg", "x_s")
    for name, value in zip(names, x4):
        if not np.isfinite(value):
            raise MetricInputError(f"{where}: {name} = {float(value)!r} is not finite")
        if value < -SUM_TOLERANCE or value > 1.0 + SUM_TOLERANCE:
            raise MetricInputError(f"{where}: {name} = {float(value)!r} is outside [0, 1]")
    total = float(x4.sum())
    if abs(total - 1.0) > SUM_TOLERANCE:
        raise MetricInputError(f"{where}: x_d + x_hg + x_lg + x_s = {total:.9g}, must be 1 "
                               f"(within {SUM_TOLERANCE:g})")
    if indicators.lobes is not None and len(indicators.lobes) != 4:
        raise MetricInputError(f"{where}: lobes: expected 4 flags (d, hg, lg, s), got {indicators.lobes!r}")
    return x4


def evaluate(indicators: Indicators, params) -> MetricResult:
    """Eqs 12-13 (or 11) for one view, with the stability rules of metric/README.md ("Stability").

    The indicators must lie on the simplex (:func:`check_indicators`).  r2 is
    clamped to [0, 1] before it enters eq 12; importances are clamped at >= 0.

    Absent components: a component whose eye-side lobe no visible pixel has
    (``Indicators.present``: ID needs a diffuse lobe, IG a glossy one, IS a
    specular one) is exactly zero in the image, so its importance is 0 and its
    gradient 0, flagged ``absent:<comp>``, whatever eq 12 says.  A view with no
    reflectance (``indicators.empty``) has every component absent; with nothing
    reflecting, no indirect light reaches the eye.  The r2 and region flags are
    only raised when some component is present (otherwise the model is unused).
    """
    params = load_params(params) if not isinstance(params, MetricParams) else params
    x4 = check_indicators(indicators)
    x = x4[:3]
    present = np.array(indicators.present(), dtype=bool)
    c, w = params.c, params.w
    flags: list[str] = []
    r2_raw = float(estimate_r2(x, c))
    r2 = min(max(r2_raw, 0.0), 1.0)
    if params.model == "eq11":
        raw = importance_eq11(x, w)
        grad_raw = w[:, 2:].copy()
        grad_r2_clamped = grad_raw
    else:
        if r2_raw < 0.0:
            flags.append("r2_below_0")
        elif r2_raw > 1.0:
            flags.append("r2_above_1")
        raw = importance_eq12(x, r2, w)
        grad_raw = _gradient_eq12(x, r2_raw, c[1:], w)
        slope = c[1:] if 0.0 < r2_raw < 1.0 else np.zeros(3)
        grad_r2_clamped = _gradient_eq12(x, r2, slope, w)
    flags += _region_flags(x4, r2_raw, params.fitted_region)
    if not present.any():
        flags = []  # nothing uses the model: no extrapolation to report
    if indicators.empty:
        flags.insert(0, "empty_view")
    importance = np.where(present, np.maximum(raw, 0.0), 0.0)
    gradient = np.where(((raw > 0.0) & present)[:, None], grad_r2_clamped, 0.0)
    flags += [f"absent:{comp}" for comp, here in zip(INDIRECT_COMPONENTS, present) if not here]
    flags += [f"importance_clamped:{comp}" for comp, a, here in zip(INDIRECT_COMPONENTS, raw, present)
              if here and a < 0.0]
    return MetricResult(params.name, indicators, r2_raw, r2, raw, importance, gradient, grad_raw, flags)
