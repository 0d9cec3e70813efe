"""Pooled calibration over scenes: one parameter set from every image set of every scene.

Chain: eq 4 with an H term per image set (``metric.pool``), then over all sets at once eq 13
(c from the observed r2), eq 12 (w from the eq 13 estimate of r2, rows ID, IG, IS and H) and,
for comparison, eq 11, each by ridge least squares with lambda chosen by leave-one-scene-out
cross-validation (``metric.ridge``).  H does not enter the criterion: its held-out effect is
reported separately (gold's held-out error with and without the predicted a_H).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .errors import MetricInputError, MetricWarning
from .hybrid import max_gradient
from .indicators import INDICATOR_NAMES
from .model import INDIRECT_COMPONENTS, estimate_r2
from .params import C_NAMES, W_NAMES, MetricParams
from .pool import COMPONENTS_H, PoolData, finite_or_none
from .ridge import (
    DEFAULT_LAMBDAS,
    Design,
    Fold,
    Loso,
    build_design,
    choose_lambda,
    condition_numbers,
    eq12_columns,
    fit_fold,
    rms,
)

# An H row is written only when at least this many training sets have H (its 5 weights).
MIN_H_SETS = 5


# ------------------------------------------------------------------ the pooled calibration

@dataclass
class PooledCalibration:
    params: MetricParams
    report: dict
    design: Design
    loso: Loso  # at the chosen lambda
    lam: float


def fold_params(d: Design, train, fold: Fold, *, name: str, indicator: str = "image",
                provenance: dict | None = None, source: str = "") -> MetricParams:
    """The parameter set of a fit: c, w (ID, IG, IS), the H row when at least
    :data:`MIN_H_SETS` training sets had H, and the fitted region of the training rows
    (box of x_d, x_hg, x_lg, x_s; band of the unclamped eq 13 estimate)."""
    train = np.asarray(train, dtype=bool)
    x4 = d.x4[train]
    r2_hat = estimate_r2(d.x[train], fold.c)
    region = {n: (float(x4[:, k].min()), float(x4[:, k].max())) for k, n in enumerate(INDICATOR_NAMES)}
    region["r2_hat"] = (float(r2_hat.min()), float(r2_hat.max()))
    w_h = fold.w[3].copy() if fold.fitted[3] and fold.rows[3] >= MIN_H_SETS else None
    return MetricParams(name, fold.c.copy(), fold.w[:3].copy(), indicator, "eq12", region, source, None, w_h,
                        dict(provenance or {}))


def check_design(d: Design, where: str) -> None:
    scenes = list(dict.fromkeys(d.scenes))
    if len(scenes) < 2:
        raise MetricInputError(f"{where}: pooled calibration needs at least 2 scenes for leave-one-scene-out "
                               f"cross-validation (found {len(scenes)}: {', '.join(scenes) or 'none'})")
    n_r2 = int(np.isfinite(d.r2).sum())
    live13 = 1 + int(np.sum(np.ptp(d.x[np.isfinite(d.r2)], axis=0) > 0)) if n_r2 else 4
    if n_r2 < live13:
        raise MetricInputError(f"{where}: eq 13 (r2): {n_r2} sets with a defined r2 for {live13} parameters "
                               f"({len(d.names)} sets in all); need at least {live13}")
    for j, comp in enumerate(INDIRECT_COMPONENTS):
        mask = d.present[:, j] & np.isfinite(d.a[:, j])
        rows = int(mask.sum())
        # w_1, w_2 and one w_k per indicator that varies over these sets (a constant one gets 0).
        live = 2 + (int(np.sum(np.ptp(d.x[mask], axis=0) > 0)) if rows else 3)
        if rows < live:
            raise MetricInputError(f"{where}: eq 12 ({comp}): {rows} sets where {comp} is present for {live} "
                                   f"parameters ({len(d.names)} sets in all); need at least {live}")


def _fit_report(d: Design, rows: np.ndarray, design: np.ndarray, target: np.ndarray, coef: dict,
                loso_errors: np.ndarray) -> dict:
    cond_raw, cond_std = condition_numbers(design[rows])
    residuals = target[rows] - design[rows] @ np.array(list(coef.values()))
    names = [n for n, r in zip(d.names, rows) if r]
    return {
        "coef": {k: float(v) for k, v in coef.items()},
        "rows": int(rows.sum()),
        "condition_number": cond_raw,
        "condition_number_standardised": cond_std,
        "residuals": {n: float(r) for n, r in zip(names, residuals)},
        "residual_rms": rms(residuals),
        "loso_errors": {n: finite_or_none(e) for n, e in zip(d.names, loso_errors) if math.isfinite(e)},
        "loso_rms_per_scene": {s: rms(loso_errors[d.scenes == s]) for s in dict.fromkeys(d.scenes)},
    }


def _curve(curve: list[Loso]) -> list[dict]:
    return [{"lambda": r.lam, "rms": r.rms, "per_scene": dict(r.per_scene),
             "per_component": {c: r.per_component[c] for c in INDIRECT_COMPONENTS}} for r in curve]


def pooled_calibration(data: PoolData, *, ridge_lambda: float | str = "auto", lambdas=DEFAULT_LAMBDAS,
                       name: str = "pooled", r2_for_w: str = "estimated", indicator: str = "image",
                       provenance: dict | None = None, where: str | None = None) -> PooledCalibration:
    """Eqs 13 and 12 (rows ID, IG, IS, H) over every set of every scene, ridge lambda by LOSO.

    ridge_lambda : "auto" (the grid point with the least LOSO error) or a lambda >= 0
        (the CV curve is still reported).
    The parameter set's fitted region is the box of the training sets' x_d, x_hg,
    x_lg, x_s and the band of their (unclamped) eq 13 estimates.
    """
    where = where or data.source or "pool"
    if ridge_lambda != "auto":
        try:
            ridge_lambda = float(ridge_lambda)
        except (TypeError, ValueError):
            raise MetricInputError(f"ridge lambda must be 'auto' or a number >= 0, got {ridge_lambda!r}") from None
        if not (math.isfinite(ridge_lambda) and ridge_lambda >= 0.0):
            raise MetricInputError(f"ridge lambda must be a finite number >= 0, got {ridge_lambda!r}")
    if r2_for_w not in ("estimated", "observed"):
        raise MetricInputError(f"{where}: r2_for_w: {r2_for_w!r} is not 'estimated' or 'observed'")
    if not data.sets:
        raise MetricInputError(f"{where}: no image sets")
    d = build_design(data)
    check_design(d, where)
    undefined = [n for n, r in zip(d.names, d.r2) if not np.isfinite(r)]
    for n in undefined:
        warnings.warn(f"{where}: set {n!r}: every scale value is equal: eq 4 r2 undefined (SS_tot = 0); the set "
                      "is left out of eq 13 and enters eq 12 with its eq 13 estimate", MetricWarning, stacklevel=2)
    grid = sorted(set(float(v) for v in lambdas) | ({float(ridge_lambda)} if ridge_lambda != "auto" else set()))
    chosen, curve = choose_lambda(d, grid, r2_for_w=r2_for_w)
    lam = chosen if ridge_lambda == "auto" else ridge_lambda
    at = next(r for r in curve if r.lam == lam)
    chosen11, curve11 = choose_lambda(d, grid, model="eq11")
    lam11 = lam if ridge_lambda != "auto" else chosen11
    at11 = next(r for r in curve11 if r.lam == lam11)

    everything = np.ones(len(d.names), dtype=bool)
    full = fit_fold(d, everything, lam, r2_for_w=r2_for_w)
    full11 = fit_fold(d, everything, lam11, model="eq11")
    for note in dict.fromkeys(full.notes + full11.notes):
        warnings.warn(f"{where}: {note}", MetricWarning, stacklevel=2)
    scenes = list(dict.fromkeys(d.scenes))
    params = fold_params(d, everything, full, name=name, indicator=indicator, provenance=provenance,
                         source=f"pic calibrate --pool: {len(d.names)} image sets of scenes "
                                f"{', '.join(scenes)}, ridge lambda {lam:g}")
    has_h = params.has_h
    if not has_h:
        warnings.warn(f"{where}: eq 12 (H): {full.rows[3]} sets with gold and an indirect component, fewer than "
                      f"the {MIN_H_SETS} needed: no H row written", MetricWarning, stacklevel=2)
    r2_hat = estimate_r2(d.x, full.c)
    region = params.fitted_region

    # Report.
    r2_rows = np.isfinite(d.r2)
    eq13_design = np.column_stack([np.ones(len(d.names)), d.x])
    r2_err = np.full(len(d.names), np.nan)
    for s, fold in at.folds.items():
        held = (d.scenes == s) & r2_rows
        r2_err[held] = estimate_r2(d.x[held], fold.c) - d.r2[held]
    report: dict = {
        "source": data.source, "scaling": data.scaling, "observations_written_by": data.written_by,
        "sets": list(d.names),
        "scenes": {s: [n for n, sc in zip(d.names, d.scenes) if sc == s] for s in scenes},
        "set_fits": {n: {**f.as_dict(), "present": dict(zip(COMPONENTS_H, map(bool, p)))}
                     for n, f, p in zip(d.names, d.fits, d.present)},
        "indicators": {s.name: s.indicators.as_dict() for s in data.sets},
        "ridge": {
            "choice": "auto" if ridge_lambda == "auto" else "fixed",
            "lambda": lam, "lambda_cv_best": chosen, "grid": grid,
            "scaling": "columns standardised over the training sets (mean 0, population sd 1), intercept "
                       "unpenalised; minimised |y - b0 - Z b|^2 + n lambda |b|^2",
            "criterion": "RMS of held-out minus observed a_ID, a_IG, a_IS over held-out sets where the "
                         "component is present, leave-one-scene-out, c refitted per fold",
            "cv_curve": _curve(curve),
        },
        "r2_for_w": r2_for_w,
        "eq13": _fit_report(d, r2_rows, eq13_design, np.nan_to_num(d.r2), dict(zip(C_NAMES, full.c)), r2_err),
        "r2_hat": {n: float(r) for n, r in zip(d.names, r2_hat)},
        "r2_hat_outside_0_1": [n for n, r in zip(d.names, r2_hat) if not 0.0 <= r <= 1.0],
        "eq12": {}, "eq11": {"lambda": lam11, "lambda_cv_best": chosen11, "cv_curve": _curve(curve11)},
    }
    r2_for = estimate_r2(d.x, full.c) if r2_for_w == "estimated" else np.nan_to_num(d.r2)
    eq12_design = np.column_stack([np.ones(len(d.names)), eq12_columns(d.x, r2_for)])
    eq11_design = np.column_stack([np.ones(len(d.names)), np.zeros(len(d.names)), d.x])
    for j, comp in enumerate(COMPONENTS_H):
        rows = d.present[:, j] & np.isfinite(d.a[:, j])
        target = np.nan_to_num(d.a[:, j])
        if full.fitted[j] and (j < 3 or has_h):
            report["eq12"][comp] = _fit_report(d, rows, eq12_design, target, dict(zip(W_NAMES, full.w[j])),
                                               at.errors[:, j])
        if full11.fitted[j]:
            coef11 = dict(zip(W_NAMES, full11.w[j]))
            coef11.pop("w_2")
            design11 = np.delete(eq11_design, 1, axis=1)
            report["eq11"][comp] = _fit_report(d, rows, design11, target, coef11, at11.errors[:, j])
    report["loso"] = {
        "lambda": lam, "rms": at.rms, "per_scene": dict(at.per_scene),
        "per_component": dict(at.per_component),
        "eq13_rms_per_scene": {s: rms(r2_err[d.scenes == s]) for s in scenes},
        "eq11_rms": at11.rms, "eq11_per_scene": dict(at11.per_scene),
        "folds": {s: {"c": dict(zip(C_NAMES, map(float, f.c))),
                      "w": {c: dict(zip(W_NAMES, map(float, f.w[j]))) for j, c in enumerate(COMPONENTS_H)
                            if f.fitted[j]},
                      "rows": dict(zip(COMPONENTS_H, map(int, f.rows))), "notes": list(f.notes)}
                  for s, f in at.folds.items()},
    }
    report["h"] = _h_report(d, at, has_h)
    report["fitted_region"] = {k: list(v) for k, v in region.items()}
    grads = {}
    for s in data.sets:
        grads[s.name] = max_gradient(s.indicators, params)
    report["gradients"] = {
        "what": "max over x_d, x_hg, x_lg of |d a_j / d x_k| at each training set, of the model as used "
                "(zero through a clamp); 'unclamped': the analytic gradient's largest entry",
        "sets": grads,
        "max": {k: max(g[k] for g in grads.values()) for k in next(iter(grads.values()))},
    }
    report["notes"] = list(dict.fromkeys(full.notes + full11.notes))
    return PooledCalibration(params, json_safe(report), d, at, lam)


def _h_report(d: Design, at: Loso, has_h: bool) -> dict:
    """Does H matter?  Its observed importances beside the others (with a one-sample t-test
    of a_H = 0, as the paper's), and gold's held-out error with and without the predicted a_H."""
    obs = {}
    for j, comp in enumerate(COMPONENTS_H):
        v = d.a[d.present[:, j] & np.isfinite(d.a[:, j]), j]
        obs[comp] = {"mean": finite_or_none(v.mean()) if v.size else None,
                     "sd": finite_or_none(v.std(ddof=1)) if v.size > 1 else None, "sets": int(v.size)}
    h = d.a[d.present[:, 3] & np.isfinite(d.a[:, 3]), 3]
    t_test = None
    if h.size > 1 and np.std(h) > 0:
        from scipy import stats  # here: slow to import, and `import metric` should stay quick

        t, p = stats.ttest_1samp(h, 0.0)
        t_test = {"t": finite_or_none(t), "p": finite_or_none(p), "sets": int(h.size)}
    out = {"fitted": has_h, "observed": obs, "t_test_a_h_zero": t_test}
    with_gold = np.isfinite(d.gold)
    if has_h and with_gold.any():
        base = d.a_i + at.predicted[:, :3].sum(axis=1)
        without = base - d.gold
        with_h = base + at.predicted[:, 3] - d.gold
        out["loso_gold_error_rms"] = {"with_h": rms(with_h[with_gold]), "without_h": rms(without[with_gold])}
        out["loso_gold_error_rms_per_scene"] = {
            s: {"with_h": rms(with_h[with_gold & (d.scenes == s)]),
                "without_h": rms(without[with_gold & (d.scenes == s)])} for s in dict.fromkeys(d.scenes)}
        e = out["loso_gold_error_rms"]
        significant = t_test is not None and t_test["p"] is not None and t_test["p"] < 0.05
        helps = e["with_h"] is not None and e["without_h"] is not None and e["with_h"] < e["without_h"]
        out["matters"] = bool(significant and helps)
        out["verdict"] = ("H matters: a_H differs from 0 (p < 0.05) and the predicted a_H lowers gold's "
                          "held-out error" if out["matters"] else
                          "H does not clearly matter: " + ("a_H is not significantly different from 0"
                                                           if not significant else
                                                           "the predicted a_H does not lower gold's held-out error"))
    else:
        out["matters"] = False
        out["verdict"] = "no H row fitted (too few sets with gold)"
    return out


def json_safe(value):
    """Any non-finite float at any depth becomes None (JSON output never holds NaN)."""
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value
