"""Validation of the metric on held-out scenes: does the predicted quality order the images as
the observer does?

For every image set, with its whole scene held out of the pooled fit
(:mod:`metric.pooled`; lambda chosen by leave-one-scene-out on the remaining
scenes when there are at least 2 of them, else the lambda chosen on all
scenes, which then saw the held-out scene once, through the choice of a single
number):

* predicted Q (eq 14, ``Q = a_i + sum_j a_j c_j`` with c_j in {0, 1} the
  composite's inclusion; a_i = 0, which leaves the order unchanged) of the eight
  composites and gold, from the pooled fit and from the scene's own paper set
  (``metric_params``), both through :func:`metric.evaluate` with its clamps.
  Gold is D+ID+IG+IS plus a_H when the parameter set has an H row, else it is
  D+ID+IG+IS (the paper's sets: H has no importance);
* the Spearman rank correlation (``scipy.stats.spearmanr``; tied predictions
  get average ranks) of those nine Q with the observer's order: the set's
  Thurstone Case V scale values, i.e. what the rankings say, on the scale the
  metric is fitted to.  The mean-FLIP order (lower FLIP = better) is reported
  beside it as a secondary check, where observations.json gives FLIP.  Predicted
  Q are rounded to 12 significant digits first, so sums that differ only by
  rounding tie.  A constant prediction (or a constant observation) has no rank
  correlation: ``None`` in JSON, counted separately, never NaN;
* importances beside each component's luminance share (of gold's mean
  luminance), a flag for any component with a share >= 10 % and importance 0
  (H under a set without an H row is counted apart, as "not modelled"), the
  extrapolation flags of evaluate(), and the stability figure: max over
  components and indicators of |d a_j / d x_k| (the gradient of the model as
  used, :attr:`MetricResult.gradient`).
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from .calibration import is_gold, parse_composite
from .errors import MetricInputError
from .model import INDIRECT_COMPONENTS, evaluate
from .params import MetricParams, load_params
from .hybrid import importances, max_gradient
from .pool import COMPONENTS_H, PoolData
from .pooled import check_design, fold_params, json_safe
from .ridge import DEFAULT_LAMBDAS, build_design, choose_lambda, fit_fold, subset

SHARE_THRESHOLD = 0.10  # a component with at least this luminance share should not get importance 0
TARGET_MEDIAN_RHO = 0.8
GRADIENT_FACTOR = 0.01  # "far below": the pooled max gradient under 1 % of the office set's at the same views
Q_DIGITS = 12


def rank_correlation(predicted, observed) -> float | None:
    """Spearman's rho of two equally long sequences; None when either is constant (undefined)."""
    p = np.asarray(predicted, dtype=np.float64)
    o = np.asarray(observed, dtype=np.float64)
    if p.size < 2 or not (np.all(np.isfinite(p)) and np.all(np.isfinite(o))):
        return None
    if np.ptp(p) == 0.0 or np.ptp(o) == 0.0:
        return None
    from scipy import stats  # here: slow to import, and `import metric` should stay quick

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rho = stats.spearmanr(p, o).statistic
    rho = float(rho)
    return rho if math.isfinite(rho) else None


def _round_q(q: np.ndarray) -> np.ndarray:
    top = float(np.max(np.abs(q))) if q.size else 0.0
    if top == 0.0:
        return q
    unit = 10.0 ** (math.floor(math.log10(top)) - Q_DIGITS + 1)
    return np.round(q / unit) * unit


def predicted_q(imp: dict[str, float], images) -> np.ndarray:
    """Eq 14 with a_i = 0 for each image name: composites by their inclusion, gold as
    D+ID+IG+IS plus a_H when ``imp`` has H."""
    out = []
    for image in images:
        inc = parse_composite(image)
        if inc is None:  # gold (validated by the caller)
            q = sum(imp[c] for c in INDIRECT_COMPONENTS) + imp.get("H", 0.0)
        else:
            q = sum(a * imp[c] for a, c in zip(inc, INDIRECT_COMPONENTS))
        out.append(q)
    return _round_q(np.array(out, dtype=np.float64))


def _zero_flags(imp: dict[str, float], shares: dict[str, float]) -> tuple[list[str], list[str]]:
    """(zero-importance flags, H-not-modelled flags) for components with share >= 10 %."""
    zero, not_modelled = [], []
    for comp in COMPONENTS_H:
        share = shares.get(comp)
        if share is None or share < SHARE_THRESHOLD:
            continue
        if comp not in imp:
            not_modelled.append(f"not_modelled:{comp} (share {share:.2f})")
        elif imp[comp] == 0.0:
            zero.append(f"zero_importance:{comp} (share {share:.2f})")
    return zero, not_modelled


def _assess(s, params: MetricParams) -> dict:
    imp = importances(s.indicators, params)
    res = evaluate(s.indicators, params)
    images = [i for i in s.scale if parse_composite(i) is not None or is_gold(i)]
    q = predicted_q(imp, images)
    rho = rank_correlation(q, [s.scale[i] for i in images])
    rho_flip = None
    if all(i in s.flip_mean for i in images):
        rho_flip = rank_correlation(q, [-s.flip_mean[i] for i in images])
    zero, not_modelled = _zero_flags(imp, s.luminance_share)
    grad = max_gradient(s.indicators, params)
    return {
        "params": params.name,
        "rho": rho, "rho_flip": rho_flip,
        "constant_prediction": bool(np.ptp(q) == 0.0),
        "importance": imp,
        "r2": float(res.r2),
        "q": dict(zip(images, map(float, q))),
        "zero_importance": zero, "not_modelled": not_modelled,
        "max_gradient": grad["max"], "max_gradient_unclamped": grad["unclamped"],
        "extrapolated": res.extrapolated, "flags": list(res.flags),
    }


def _median(values) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def _summary(rows: list[dict]) -> dict:
    out = {"sets": len(rows)}
    for key in ("pooled", "paper"):
        got = [r[key] for r in rows if r.get(key) is not None]
        rhos = [g["rho"] for g in got]
        out[key] = {
            "sets": len(got),
            "median_rho": _median(rhos),
            "min_rho": min((r for r in rhos if r is not None), default=None),
            "undefined_rho": sum(r is None for r in rhos),
            "constant_prediction": sum(g["constant_prediction"] for g in got),
            "median_rho_flip": _median([g["rho_flip"] for g in got]),
            "zero_importance": sum(len(g["zero_importance"]) for g in got),
            "not_modelled": sum(len(g["not_modelled"]) for g in got),
            "max_gradient": max((g["max_gradient"] for g in got), default=None),
            "extrapolated": sum(g["extrapolated"] for g in got),
        }
    return out


def validate(data: PoolData, *, ridge_lambda: float | str = "auto", lambdas=DEFAULT_LAMBDAS,
             r2_for_w: str = "estimated", where: str | None = None) -> dict:
    """Held-out-scene validation of the pooled fit against each scene's paper set (see the
    module docstring).  Returns a JSON-ready dict (no NaN): per set, per shipped view
    (variant 0), per scene, overall, and the validation goals (metric/README.md, "Validation")
    with whether each is met."""
    where = where or data.source or "pool"
    if not data.sets:
        raise MetricInputError(f"{where}: no image sets")
    d = build_design(data)
    check_design(d, where)
    scenes = list(dict.fromkeys(d.scenes))
    lam_all = None
    if ridge_lambda == "auto":
        lam_all, _ = choose_lambda(d, lambdas, r2_for_w=r2_for_w)
    else:
        ridge_lambda = float(ridge_lambda)
        if not (math.isfinite(ridge_lambda) and ridge_lambda >= 0.0):
            raise MetricInputError(f"ridge lambda must be a finite number >= 0, got {ridge_lambda!r}")
    folds = {}
    for scene in scenes:
        train = d.scenes != scene
        if ridge_lambda != "auto":
            lam, how = ridge_lambda, "fixed"
        elif len(set(d.scenes[train])) >= 2:
            lam, _ = choose_lambda(subset(d, train), lambdas, r2_for_w=r2_for_w)
            how = "leave-one-scene-out on the other scenes"
        else:
            lam, how = lam_all, "leave-one-scene-out on all scenes (nested CV needs >= 3 scenes)"
        fold = fit_fold(d, train, lam, r2_for_w=r2_for_w)
        folds[scene] = (fold_params(d, train, fold, name=f"pooled-without-{scene}"), lam, how)

    office = load_params("office")
    paper_cache: dict[str, MetricParams] = {}
    rows = []
    for s in data.sets:
        params, lam, _ = folds[s.scene]
        row = {"set": s.name, "scene": s.scene, "view": s.view, "variant": s.variant,
               "luminance_share": dict(s.luminance_share), "pooled": _assess(s, params), "paper": None}
        if s.metric_params:
            if s.metric_params not in paper_cache:
                paper_cache[s.metric_params] = load_params(s.metric_params)
            row["paper"] = _assess(s, paper_cache[s.metric_params])
        row["office_max_gradient"] = max_gradient(s.indicators, office)["max"]
        rows.append(row)

    shipped = [r for r in rows if r["variant"] == 0]
    overall = _summary(rows)
    office_max = max(r["office_max_gradient"] for r in rows)
    pooled = overall["pooled"]
    goals = {
        "median_rho": {
            "target": f">= {TARGET_MEDIAN_RHO} (pooled, held-out scenes, all sets)",
            "value": pooled["median_rho"],
            "met": pooled["median_rho"] is not None and pooled["median_rho"] >= TARGET_MEDIAN_RHO,
        },
        "no_zero_importance": {
            "target": f"no set where a component with >= {SHARE_THRESHOLD:.0%} of gold's luminance gets "
                      "importance 0 (pooled)",
            "value": pooled["zero_importance"],
            "not_modelled": pooled["not_modelled"],
            "met": pooled["zero_importance"] == 0 and pooled["not_modelled"] == 0,
        },
        "gradients": {
            "target": f"pooled max |d a_j / d x_k| below {GRADIENT_FACTOR:g} x the office set's at the same views",
            "value": pooled["max_gradient"], "office": office_max,
            "met": pooled["max_gradient"] is not None and pooled["max_gradient"] < GRADIENT_FACTOR * office_max,
        },
    }
    result = {
        "source": data.source,
        "observer_order": "Thurstone Case V scale values of each set (from ranks.csv); rho_flip: mean FLIP, "
                          "lower = better",
        "gold": "D+ID+IG+IS plus a_H where the parameter set has an H row, else D+ID+IG+IS",
        "folds": {s: {"lambda": lam, "lambda_choice": how, "h_row": p.has_h,
                      "c": [float(v) for v in p.c]} for s, (p, lam, how) in folds.items()},
        "sets": rows,
        "per_scene": {s: _summary([r for r in rows if r["scene"] == s]) for s in scenes},
        "shipped_views": {"set_names": [r["set"] for r in shipped], **(_summary(shipped) if shipped else {"sets": 0})},
        "overall": overall,
        "goals": goals,
    }
    return json_safe(result)


# ------------------------------------------------------------------ markdown

def _f(value, digits: int = 2) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if abs(value) >= 1000:
        return f"{value:.3g}"
    return f"{value:.{digits}f}"


def _imp(entry: dict | None) -> str:
    if entry is None:
        return "n/a"
    return " / ".join(_f(entry["importance"].get(c)) if c in entry["importance"] else "-" for c in COMPONENTS_H)


def validation_markdown(result: dict) -> str:
    """Markdown tables of :func:`validate`'s result (for metric/README.md)."""
    lines = ["Held-out scenes: every set is predicted by a pooled fit that never saw its scene. "
             "rho: Spearman rank correlation of predicted Q (eq 14; gold with a_H where the set has an H row) "
             "with the observer's Thurstone scale values, 9 images; n/a: undefined (constant prediction).", ""]
    lines += ["| held-out scene | sets | median rho pooled | median rho paper | undefined pooled / paper "
              "| zero-importance flags pooled / paper | max gradient pooled / paper |",
              "|---|---|---|---|---|---|---|"]
    for scene, sm in result["per_scene"].items():
        p, q = sm["pooled"], sm["paper"]
        lines.append(f"| {scene} | {sm['sets']} | {_f(p['median_rho'])} | {_f(q['median_rho'])} | "
                     f"{p['undefined_rho']} / {q['undefined_rho']} | {p['zero_importance']} / "
                     f"{q['zero_importance']} | {_f(p['max_gradient'])} / {_f(q['max_gradient'])} |")
    o = result["overall"]
    lines.append(f"| **all** | {o['sets']} | {_f(o['pooled']['median_rho'])} | {_f(o['paper']['median_rho'])} | "
                 f"{o['pooled']['undefined_rho']} / {o['paper']['undefined_rho']} | "
                 f"{o['pooled']['zero_importance']} / {o['paper']['zero_importance']} | "
                 f"{_f(o['pooled']['max_gradient'])} / {_f(o['paper']['max_gradient'])} |")
    shipped = set(result["shipped_views"]["set_names"])
    for title, selected in (("Shipped views (variant 0)", [r for r in result["sets"] if r["set"] in shipped]),
                            ("All sets", result["sets"])):
        if not selected:
            continue
        lines += ["", f"{title}:", "",
                  "| set | rho pooled | rho paper | rho FLIP pooled | a pooled ID / IG / IS / H "
                  "| a paper ID / IG / IS | luminance share D / ID / IG / IS / H | flags pooled "
                  "| max grad pooled / paper |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in selected:
            p, q = r["pooled"], r["paper"]
            share = " / ".join(_f(r["luminance_share"].get(c)) for c in ("D",) + COMPONENTS_H)
            flags = ", ".join(p["zero_importance"] + p["not_modelled"]) or "-"
            lines.append(f"| {r['set']} | {_f(p['rho'])} | {_f(q['rho'] if q else None)} | {_f(p['rho_flip'])} | "
                         f"{_imp(p)} | {_imp(q)} | {share} | {flags} | {_f(p['max_gradient'])} / "
                         f"{_f(q['max_gradient'] if q else None)} |")
    lines += ["", "Goals:", ""]
    for key, g in result["goals"].items():
        extra = f" (office: {_f(g['office'])})" if "office" in g else ""
        lines.append(f"* {key}: {g['target']}: {_f(g['value'])}{extra}: {'met' if g['met'] else 'not met'}")
    return "\n".join(lines) + "\n"
