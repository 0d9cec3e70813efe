"""Refitting the metric from ranking data (paper sections 4.4 and 5.3-5.4).

Chain: per-view scale values (``metric.scaling``) -> eq 4 regression per view
(intercept a_i, importances a_ID, a_IG, a_IS and its r2) -> least-squares fit
of eq 13 (c, from the per-view indicators and the observed r2) -> least-squares
fit of eq 12 (w, from the indicators, the eq 13 estimate of r2, and the
observed importances) -> a parameter set in the shipped format.

Linear fits use the SVD (``numpy.linalg.lstsq``), so a singular design gives
the minimum-norm answer; that is always reported with a :class:`MetricWarning`
naming the cause.  A design column that is zero for every view (office: no
high gloss, so ``r2 * x_hg = 0``) gets the weight 0 exactly, which is what
Appendix B shows for the office's w_hg.  Fewer views than the parameters that
remain is refused.  Leave-one-out: each view is predicted from a fit to the
others (minimum norm where the others underdetermine the fit; flagged); when c
is fitted here and eq 12 uses its estimate of r2, each eq 12 fold refits c
without the held-out view as well, so nothing of that view enters its own
prediction.  A view whose scale values are all equal has an undefined eq 4 r2
(SS_tot = 0; ``ViewFit.r2 is None``, ``null`` with ``r2_undefined`` in reports),
never 1.
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field

import numpy as np

from .errors import MetricInputError, MetricWarning
from .indicators import Indicators
from .model import INDIRECT_COMPONENTS, estimate_r2
from .params import C_NAMES, W_NAMES, MetricParams

# Singular values below this times the largest count as zero (rank decisions).
RANK_RTOL = 1e-10

# Eq 4's r2 = 1 - SS_res / SS_tot is undefined when every scale value of a view is equal.
R2_UNDEFINED = "undefined: every scale value of the view is equal (SS_tot = 0)"
# Values closer than this to their mean (scale units, times max(1, |value|)) count as equal.
EQUAL_VALUES_RTOL = 1e-12

_TOKEN = re.compile(r"^(D|ID|IG|IS)$", re.IGNORECASE)


def parse_composite(name: str) -> tuple[int, int, int] | None:
    """Inclusion (ID, IG, IS) of a stimulus name such as ``D+ID+IS``; None for gold or unknown.

    Names: ``D`` plus any of ``ID``, ``IG``, ``IS`` joined by ``+`` (any order,
    case-insensitive).  See :func:`is_gold`.
    """
    parts = [p.strip() for p in name.split("+")]
    if not parts or not all(_TOKEN.match(p) for p in parts):
        return None
    upper = [p.upper() for p in parts]
    if upper.count("D") != 1 or len(set(upper)) != len(upper):
        return None
    return tuple(int(c in upper) for c in INDIRECT_COMPONENTS)


def is_gold(name: str) -> bool:
    return name.strip().lower() == "gold"


@dataclass
class ViewFit:
    """Eq 4 for one view: Q = a_i + a_ID ID + a_IG IG + a_IS IS."""

    view: str
    a_i: float
    importance: np.ndarray  # (3,) ID, IG, IS
    r2: float | None  # None: undefined (every scale value equal, SS_tot = 0)
    residual_rms: float
    images: int

    @property
    def r2_defined(self) -> bool:
        return self.r2 is not None

    def as_dict(self) -> dict:
        out = {"a_i": self.a_i, **{f"a_{c}": float(a) for c, a in zip(INDIRECT_COMPONENTS, self.importance)},
               "r2": self.r2, "residual_rms": self.residual_rms, "images": self.images}
        if self.r2 is None:
            out["r2_undefined"] = R2_UNDEFINED
        return out


def fit_view(view: str, scale_values: dict[str, float], *, include_gold: bool = False,
             where: str = "scale") -> ViewFit:
    """Eq 4 regression on one view's scale values (binary inclusion of ID, IG, IS).

    Images are the composites named as in :func:`parse_composite`; gold is left
    out unless ``include_gold`` (then it counts as D+ID+IG+IS, the hybrid paths
    having no measurable importance).  Any other name is an error.
    """
    rows, targets = [], []
    for image, value in scale_values.items():
        inclusion = parse_composite(image)
        if inclusion is None:
            if is_gold(image):
                if include_gold:
                    rows.append((1, 1, 1))
                    targets.append(value)
                continue
            raise MetricInputError(f"{where}: set {view!r}: unknown item {image!r} (expected D, D+ID, ..., "
                                   "D+ID+IG+IS or gold)")
        rows.append(inclusion)
        targets.append(value)
    design = np.column_stack([np.ones(len(rows)), np.array(rows, dtype=np.float64).reshape(-1, 3)])
    y = np.array(targets, dtype=np.float64)
    if np.linalg.matrix_rank(design) < 4:
        raise MetricInputError(f"{where}: set {view!r}: its composites do not separate ID, IG and IS "
                               f"({len(rows)} usable images); eq 4 needs e.g. all eight composites")
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    residual = y - design @ coef
    spread = np.abs(y - y.mean())
    if np.all(spread <= EQUAL_VALUES_RTOL * max(1.0, float(np.max(np.abs(y))))):
        r2 = None  # SS_tot = 0: nothing to explain, r2 undefined (not 1)
    else:
        total = float(np.sum((y - y.mean()) ** 2))
        r2 = 1.0 - float(residual @ residual) / total
    return ViewFit(view, float(coef[0]), coef[1:].copy(), r2, float(np.sqrt(np.mean(residual**2))), len(rows))


@dataclass
class LinearFit:
    """Least-squares fit of ``design @ coef = target`` with its diagnostics."""

    names: list[str]
    coef: np.ndarray
    rank: int
    condition_number: float | None  # of the design without its all-zero columns; None when singular
    residuals: np.ndarray
    loo_errors: np.ndarray  # prediction minus truth per left-out row
    loo_underdetermined: bool
    notes: list[str] = field(default_factory=list)

    def as_dict(self, row_names: list[str]) -> dict:
        return {
            "coef": {n: float(v) for n, v in zip(self.names, self.coef)},
            "rank": self.rank,
            "condition_number": self.condition_number,
            "residuals": {v: float(r) for v, r in zip(row_names, self.residuals)},
            "residual_rms": float(np.sqrt(np.mean(self.residuals**2))),
            "loo_errors": {v: float(e) for v, e in zip(row_names, self.loo_errors)},
            "loo_rms": float(np.sqrt(np.mean(self.loo_errors**2))),
            "loo_underdetermined": self.loo_underdetermined,
            "notes": list(self.notes),
        }


def _lstsq(design, target):
    coef, _, rank, _ = np.linalg.lstsq(design, target, rcond=RANK_RTOL)
    return coef, int(rank)


def fit_linear(design, target, names, *, what: str, where: str = "calibration",
               column_labels: list[str] | None = None, fold_design=None,
               fold_underdetermined: bool = False) -> LinearFit:
    """Minimum-norm least squares with condition number, residuals and leave-one-out errors.

    Refuses (MetricInputError) fewer rows than effective parameters (columns
    that are not zero for every row); warns (MetricWarning) on all-zero columns
    and on a rank-deficient remainder.

    ``fold_design(i)``, when given, is the design to use in the leave-one-out fold
    that holds out row i (for a design built from quantities that were themselves
    fitted, such as eq 12's ``r2_hat``, which must be refitted without row i too);
    ``fold_underdetermined`` marks those inner fits as underdetermined.
    """
    design = np.asarray(design, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    labels = column_labels or names
    n_rows, n_cols = design.shape
    notes = []
    live = np.any(design != 0.0, axis=0)
    for col in np.nonzero(~live)[0]:
        notes.append(f"{what}: column {labels[col]} is zero in every view: {names[col]} set to 0 (minimum norm)")
    effective = int(live.sum())
    if n_rows < effective:
        raise MetricInputError(f"{where}: {what}: {n_rows} views for {effective} parameters "
                               f"({', '.join(n for n, ok in zip(names, live) if ok)}); need at least {effective}")
    coef = np.zeros(n_cols)
    sub = design[:, live]
    sub_coef, rank = _lstsq(sub, target)
    coef[live] = sub_coef
    singular = np.linalg.svd(sub, compute_uv=False) if sub.size else np.zeros(0)
    cond = None
    if rank == effective and singular.size and singular[-1] > 0:
        cond = float(singular[0] / singular[-1])
    else:
        notes.append(f"{what}: design has rank {rank} < {effective} parameters: minimum-norm answer, "
                     "the individual weights are not determined by the data")
    for note in notes:
        warnings.warn(f"{where}: {note}", MetricWarning, stacklevel=3)
    residuals = target - design @ coef
    loo = np.zeros(n_rows)
    loo_under = bool(fold_underdetermined)
    for i in range(n_rows):
        keep = np.arange(n_rows) != i
        design_i = design if fold_design is None else np.asarray(fold_design(i), dtype=np.float64)
        c_i, rank_i = _lstsq(design_i[keep][:, live], target[keep])
        loo_under |= rank_i < effective
        loo[i] = design_i[i, live] @ c_i - target[i]
    return LinearFit(list(names), coef, rank, cond, residuals, loo, bool(loo_under), notes)


def fit_r2_model(x, r2, *, where: str = "calibration") -> LinearFit:
    """Eq 13 by least squares: ``r2 ~ c_1 + c_d x_d + c_hg x_hg + c_lg x_lg``; x (n, 3), r2 (n,)."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    design = np.column_stack([np.ones(len(x)), x])
    return fit_linear(design, r2, list(C_NAMES), what="eq 13 (r2)", where=where,
                      column_labels=["1", "x_d", "x_hg", "x_lg"])


def loo_r2_estimates(x, r2_observed) -> tuple[np.ndarray, bool]:
    """Eq 13 refitted without each view: row i is ``r2_hat`` of every view from the c
    fitted on the views other than i (minimum norm, no warnings), and whether any
    such fit was underdetermined."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    r2_observed = np.asarray(r2_observed, dtype=np.float64).reshape(-1)
    design = np.column_stack([np.ones(len(x)), x])
    live = np.any(design != 0.0, axis=0)
    out = np.empty((len(x), len(x)))
    under = False
    for i in range(len(x)):
        keep = np.arange(len(x)) != i
        c_i = np.zeros(4)
        sub, rank = _lstsq(design[keep][:, live], r2_observed[keep])
        c_i[live] = sub
        under |= rank < int(live.sum())
        out[i] = estimate_r2(x, c_i)
    return out, bool(under)


def _eq12_design(x, r2) -> np.ndarray:
    return np.column_stack([np.ones(len(x)), 1.0 - r2, r2[:, None] * x])


def fit_importance_model(x, r2, importance, *, where: str = "calibration", r2_folds=None,
                         folds_underdetermined: bool = False) -> list[LinearFit]:
    """Eq 12 by least squares, one fit per component.

    Design ``[1, 1 - r2, r2 x_d, r2 x_hg, r2 x_lg]``; x (n, 3), r2 (n,),
    importance (n, 3) columns ID, IG, IS.  ``r2_folds`` (n, n), when r2 is itself
    fitted on these views (the eq 13 estimate with c fitted here): row i is the r2
    to use in the leave-one-out fold holding out view i (:func:`loo_r2_estimates`),
    so the held-out view influences neither c nor w of its own prediction.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    r2 = np.asarray(r2, dtype=np.float64).reshape(-1)
    a = np.asarray(importance, dtype=np.float64).reshape(-1, 3)
    design = _eq12_design(x, r2)
    fold_design = None
    if r2_folds is not None:
        r2_folds = np.asarray(r2_folds, dtype=np.float64).reshape(len(x), len(x))
        fold_design = lambda i: _eq12_design(x, r2_folds[i])  # noqa: E731
    labels = ["1", "1 - r2", "r2 x_d", "r2 x_hg", "r2 x_lg"]
    fits = []
    for j, comp in enumerate(INDIRECT_COMPONENTS):
        fits.append(fit_linear(design, a[:, j], list(W_NAMES), what=f"eq 12 ({comp})", where=where,
                               column_labels=labels, fold_design=fold_design,
                               fold_underdetermined=folds_underdetermined))
    return fits


@dataclass
class Calibration:
    params: MetricParams
    report: dict


def calibrate(view_scales: dict[str, dict[str, float]], view_indicators: dict[str, Indicators], *,
              name: str = "calibrated", exclude=(), c=None, r2_for_w: str = "estimated",
              include_gold: bool = False, indicator: str = "image", where: str = "calibration",
              indicator_source: str = "indicators") -> Calibration:
    """Fit a parameter set from per-view scale values and per-view indicators.

    c : None to fit eq 13 here, or a (4,) array to keep (the paper uses one c for
        both scenes).  r2_for_w : "estimated" (the paper: eq 12 is fitted with
        the eq 13 estimate, as it will be used) or "observed" (the eq 4 r2).
    The fitted region written to the file is the box of the training views'
    indicators plus the unclamped-r2 band [0, 1].
    """
    if r2_for_w not in ("estimated", "observed"):
        raise MetricInputError(f"{where}: r2_for_w: {r2_for_w!r} is not 'estimated' or 'observed'")
    unknown = [v for v in exclude if v not in view_scales]
    if unknown:
        raise MetricInputError(f"{where}: exclude: unknown view {unknown[0]!r} (known: {', '.join(view_scales)})")
    views = [v for v in view_scales if v not in set(exclude)]
    for v in views:
        if v not in view_indicators:
            raise MetricInputError(f"{indicator_source}: no indicators for view {v!r}")
    view_fits = {v: fit_view(v, view_scales[v], include_gold=include_gold, where=where) for v in views}
    undefined = [v for v in views if not view_fits[v].r2_defined]
    if undefined and (c is None or r2_for_w == "observed"):
        use = "the eq 13 fit" if c is None else "the eq 12 fit with --r2-for-w observed"
        raise MetricInputError(f"{where}: set {undefined[0]!r}: every scale value is equal, so its eq 4 r2 "
                               f"is undefined (SS_tot = 0) and the view cannot enter {use}; exclude it "
                               f"(--exclude {undefined[0]}), collect more judgements, or keep c from a "
                               "parameter set (--c office)")
    for v in undefined:
        warnings.warn(f"{where}: set {v!r}: every scale value is equal: eq 4 r2 undefined, importances 0; "
                      "the view enters eq 12 with its eq 13 estimate of r2", MetricWarning, stacklevel=2)
    x = np.array([view_indicators[v].free() for v in views]).reshape(-1, 3)
    r2_obs = np.array([np.nan if view_fits[v].r2 is None else view_fits[v].r2 for v in views])
    a_obs = np.array([view_fits[v].importance for v in views]).reshape(-1, 3)
    report: dict = {"views": views, "excluded": list(exclude),
                    "view_fits": {v: f.as_dict() for v, f in view_fits.items()},
                    "indicators": {v: view_indicators[v].as_dict() for v in views}}
    r2_folds, folds_under = None, False
    if c is None:
        r2_fit = fit_r2_model(x, r2_obs, where=where)
        c_vec = r2_fit.coef
        report["eq13"] = r2_fit.as_dict(views)
        if r2_for_w == "estimated":
            # Leave-one-out for eq 12 refits c without the held-out view too.
            r2_folds, folds_under = loo_r2_estimates(x, r2_obs)
    else:
        c_vec = np.asarray(c, dtype=np.float64).reshape(4)
        report["eq13"] = {"coef": dict(zip(C_NAMES, map(float, c_vec))), "fitted": False}
    r2_hat = estimate_r2(x, c_vec)
    report["r2_hat"] = {v: float(r) for v, r in zip(views, r2_hat)}
    r2_used = r2_hat if r2_for_w == "estimated" else r2_obs
    w_fits = fit_importance_model(x, r2_used, a_obs, where=where, r2_folds=r2_folds,
                                  folds_underdetermined=folds_under)
    report["eq12"] = {comp: f.as_dict(views) for comp, f in zip(INDIRECT_COMPONENTS, w_fits)}
    report["eq12_loo_refits_c"] = r2_folds is not None
    report["r2_for_w"] = r2_for_w
    w = np.array([f.coef for f in w_fits])
    x4 = np.array([view_indicators[v].as_array() for v in views]).reshape(-1, 4)
    region = {n: (float(x4[:, k].min()), float(x4[:, k].max())) for k, n in enumerate(("x_d", "x_hg", "x_lg", "x_s"))}
    region["r2_hat"] = (0.0, 1.0)
    params = MetricParams(name, c_vec, w, indicator, "eq12", region,
                          f"pic calibrate on views {', '.join(views)}")
    return Calibration(params, report)


def read_indicators_csv(path) -> dict[str, Indicators]:
    """Per-view indicators from CSV columns ``view,x_d,x_hg,x_lg`` (optional ``x_s``)."""
    from pathlib import Path

    from .files import read_csv_rows

    path = Path(path)
    # Blank rows and comment rows (a first cell starting with '#', such as the signature
    # line pic writes first) are skipped; row numbers stay those of the file.
    rows = [(k, r) for k, r in enumerate(read_csv_rows(path), start=1)
            if any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise MetricInputError(f"{path}: row 1: empty file (expected header view,x_d,x_hg,x_lg[,x_s])")
    header_no, header_row = rows[0]
    header = [h.strip().lower() for h in header_row]
    required = ["view", "x_d", "x_hg", "x_lg"]
    missing = [c for c in required if c not in header]
    if missing:
        raise MetricInputError(f"{path}: row {header_no}: header lacks column(s) {', '.join(missing)}")
    col = {c: header.index(c) for c in header}
    out: dict[str, Indicators] = {}
    for row_no, row in rows[1:]:
        if len(row) != len(header):
            raise MetricInputError(f"{path}: row {row_no}: {len(row)} fields, header has {len(header)}")
        view = row[col["view"]].strip()
        if not view:
            raise MetricInputError(f"{path}: row {row_no}: empty view")
        if view in out:
            raise MetricInputError(f"{path}: row {row_no}: view {view!r} listed twice")
        values = [row[col[k]].strip() for k in ("x_d", "x_hg", "x_lg")]
        x_s = row[col["x_s"]].strip() if "x_s" in col else None
        out[view] = Indicators.from_values(*values, x_s, where=f"{path}: row {row_no}")
    return out


def read_scale_json(path) -> dict[str, dict[str, float]]:
    """Per-set scale values from the JSON ``pic scale`` writes."""
    import math
    from pathlib import Path

    from .files import read_json

    path = Path(path)
    data = read_json(path)
    sets = data.get("sets") if isinstance(data, dict) else None
    if not isinstance(sets, dict) or not sets:
        raise MetricInputError(f"{path}: sets: missing (expected the output of pic scale)")
    out = {}
    for set_name, entry in sets.items():
        values = entry.get("scale") if isinstance(entry, dict) else None
        if not isinstance(values, dict):
            raise MetricInputError(f"{path}: sets.{set_name}.scale: missing")
        clean = {}
        for image, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise MetricInputError(f"{path}: sets.{set_name}.scale.{image}: not a finite number")
            clean[image] = float(value)
        out[set_name] = clean
    return out
