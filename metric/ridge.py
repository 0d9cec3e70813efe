"""Ridge least squares over pooled image sets, with leave-one-scene-out cross-validation.

Every fit is ``y = b_0 + sum_k b_k z_k`` where the ``z_k`` are the design columns
standardised over the training rows (mean 0, population sd 1) and the intercept is not
penalised; minimised: ``sum_i (y_i - b_0 - z_i . b)^2 + n lambda |b|^2`` (n = training
rows), then mapped back to the raw columns.  lambda is therefore dimensionless: it is
compared with the eigenvalues of the columns' correlation matrix (each 1 on average).  A
column constant over the training rows (office: x_hg = 0 everywhere, so ``r2 x_hg`` is zero)
gets weight 0 and is noted.  lambda = 0 is ordinary least squares (minimum norm where rank
deficient): for a full-rank design where every component is present in every set it equals
:func:`metric.calibration.calibrate`.

Leave-one-scene-out (LOSO).  A fold holds out every set of one scene; c (eq 13) is refitted
on the other scenes' sets, the eq 13 estimate of r2 recomputed from it, w (eq 12) refitted on
the other scenes with that r2, and the held-out sets' importances predicted as the metric
uses them (r2 clamped to [0, 1], importances clamped at >= 0, 0 for an absent component).
The CV error of a lambda is the RMS of held-out predicted minus observed a_ID, a_IG, a_IS
over every (held-out set, present component) pair; the chosen lambda minimises it over a log
grid (the largest lambda on an exact tie).  The same lambda is used for eq 13 and eq 12 (both
standardised).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .calibration import RANK_RTOL, is_gold
from .model import check_indicators, estimate_r2
from .params import C_NAMES, W_NAMES
from .pool import COMPONENTS_H, PoolData, SetFit, fit_set

# lambda grid: 0 (no ridge) and 1e-6 ... 1e2 in half decades.
DEFAULT_LAMBDAS = (0.0,) + tuple(float(10.0 ** e) for e in np.arange(-6.0, 2.01, 0.5))
EQ13_LABELS = ("x_d", "x_hg", "x_lg")
EQ12_LABELS = ("1 - r2", "r2 x_d", "r2 x_hg", "r2 x_lg")
EQ11_LABELS = ("x_d", "x_hg", "x_lg")
MODELS = ("eq12", "eq11")
# A standardised column whose sd is below this times max(1, max |column|) counts as constant.
CONSTANT_RTOL = 1e-12


# ------------------------------------------------------------------ ridge least squares

@dataclass
class RidgeFit:
    """``y = intercept + columns @ slopes`` fitted by ridge on standardised columns."""

    intercept: float
    slopes: np.ndarray  # on the raw columns; 0 for constant columns
    live: np.ndarray  # bool per column: varied over the training rows
    rank_deficient: bool  # the standardised live columns have rank < their number (lambda 0)


def ridge(columns, target, lam: float) -> RidgeFit:
    """Ridge regression, intercept unpenalised, columns standardised over these rows.

    Minimises ``|y - b_0 - Z b|^2 + n lam |b|^2`` with ``Z`` the columns centred
    and divided by their population sd; lam = 0 is least squares (minimum norm
    in the standardised coordinates where rank deficient).
    """
    x = np.asarray(columns, dtype=np.float64)
    y = np.asarray(target, dtype=np.float64)
    n, p = x.shape
    mean = x.mean(axis=0) if n else np.zeros(p)
    sd = x.std(axis=0) if n else np.zeros(p)
    scale = np.maximum(1.0, np.abs(x).max(axis=0)) if n else np.ones(p)
    live = sd > CONSTANT_RTOL * scale
    slopes = np.zeros(p)
    if n == 0:
        return RidgeFit(0.0, slopes, live, True)
    y_mean = float(y.mean())
    z = (x[:, live] - mean[live]) / sd[live]
    k = int(live.sum())
    rank_deficient = False
    if k:
        if lam > 0.0:
            a = np.vstack([z, math.sqrt(n * lam) * np.eye(k)])
            b = np.concatenate([y - y_mean, np.zeros(k)])
        else:
            a, b = z, y - y_mean
        beta, _, rank, _ = np.linalg.lstsq(a, b, rcond=RANK_RTOL)
        rank_deficient = int(rank) < k
        slopes[live] = beta / sd[live]
    intercept = y_mean - float(mean @ slopes)
    return RidgeFit(intercept, slopes, live, rank_deficient)


def condition_numbers(design) -> tuple[float | None, float | None]:
    """Condition numbers (before ridge) of a design with its intercept column first:
    of the raw columns that are not zero in every row, and of the standardised
    non-constant columns.  None when singular."""
    design = np.asarray(design, dtype=np.float64)

    def cond(m):
        if m.size == 0:
            return None
        s = np.linalg.svd(m, compute_uv=False)
        if s[-1] <= RANK_RTOL * s[0] or m.shape[0] < m.shape[1]:
            return None
        return float(s[0] / s[-1])

    raw = design[:, np.any(design != 0.0, axis=0)]
    cols = design[:, 1:]
    sd = cols.std(axis=0)
    live = sd > CONSTANT_RTOL * np.maximum(1.0, np.abs(cols).max(axis=0)) if len(cols) else sd > 0
    z = (cols[:, live] - cols[:, live].mean(axis=0)) / sd[live] if len(cols) else cols
    return cond(raw), cond(z)


# ------------------------------------------------------------------ the design over sets

@dataclass
class Design:
    """Arrays over the pooled sets (rows in ``data.sets`` order)."""

    names: list[str]
    scenes: np.ndarray  # (n,) str
    x: np.ndarray  # (n, 3) x_d, x_hg, x_lg
    x4: np.ndarray  # (n, 4)
    present: np.ndarray  # (n, 4) bool: ID, IG, IS, H
    r2: np.ndarray  # (n,) observed eq 4 r2, NaN where undefined
    a: np.ndarray  # (n, 4) observed importances, NaN for H without gold
    a_i: np.ndarray  # (n,)
    gold: np.ndarray  # (n,) gold's scale value, NaN without gold
    fits: list[SetFit]


def build_design(data: PoolData) -> Design:
    fits, rows_x4, present, gold = [], [], [], []
    for s in data.sets:
        where = data.source or "pool"
        fits.append(fit_set(s.name, s.scale, where=where))
        rows_x4.append(check_indicators(s.indicators, where=f"{where}: set {s.name!r}: indicators"))
        p3 = s.indicators.present()
        g = [v for k, v in s.scale.items() if is_gold(k)]
        gold.append(float(g[0]) if g else np.nan)
        # H needs gold, some indirect component, and (where observe measured it) light of its own.
        share_h = s.luminance_share.get("H")
        present.append(tuple(p3) + (bool(any(p3)) and bool(g) and (share_h is None or share_h > 0.0),))
    x4 = np.array(rows_x4, dtype=np.float64).reshape(-1, 4)
    return Design(
        names=[s.name for s in data.sets],
        scenes=np.array([s.scene for s in data.sets], dtype=object),
        x=x4[:, :3].copy(), x4=x4,
        present=np.array(present, dtype=bool).reshape(-1, 4),
        r2=np.array([np.nan if f.r2 is None else f.r2 for f in fits], dtype=np.float64),
        a=np.array([f.importance for f in fits], dtype=np.float64).reshape(-1, 4),
        a_i=np.array([f.a_i for f in fits], dtype=np.float64),
        gold=np.array(gold, dtype=np.float64), fits=fits)


def subset(d: Design, mask) -> Design:
    """The rows ``mask`` (bool) of a design."""
    mask = np.asarray(mask, dtype=bool)
    idx = np.nonzero(mask)[0]
    return Design([d.names[i] for i in idx], d.scenes[mask], d.x[mask], d.x4[mask], d.present[mask],
                  d.r2[mask], d.a[mask], d.a_i[mask], d.gold[mask], [d.fits[i] for i in idx])


def eq12_columns(x, r2):
    return np.column_stack([1.0 - r2, r2[:, None] * x])


@dataclass
class Fold:
    """A fit of c and w on the training rows ``train``."""

    c: np.ndarray  # (4,)
    w: np.ndarray  # (4, 5) rows ID, IG, IS, H
    fitted: np.ndarray  # (4,) bool: the row was fitted (some training rows had the component)
    rows: np.ndarray  # (4,) int: training rows per component
    eq13_rows: int
    notes: list[str] = field(default_factory=list)


def fit_fold(d: Design, train: np.ndarray, lam: float, *, model: str = "eq12",
             r2_for_w: str = "estimated") -> Fold:
    """Eq 13 (c) then eq 12 (or eq 11) per component on the rows ``train`` (bool mask).

    Eq 12's r2 column is the eq 13 estimate from this fold's c (unclamped, as
    :func:`metric.calibration.calibrate`) or, with ``r2_for_w="observed"``, the eq 4 r2.
    """
    notes = []
    c = np.zeros(4)
    r2_rows = train & np.isfinite(d.r2)
    if model == "eq12":
        f = ridge(d.x[r2_rows], d.r2[r2_rows], lam)
        c = np.concatenate([[f.intercept], f.slopes])
        for k in np.nonzero(~f.live)[0]:
            notes.append(f"eq 13: column {EQ13_LABELS[k]} is constant over the training sets: "
                         f"{C_NAMES[k + 1]} set to 0")
        r2_used = estimate_r2(d.x, c) if r2_for_w == "estimated" else d.r2
        columns, labels = eq12_columns(d.x, np.nan_to_num(r2_used)), EQ12_LABELS
        col_to_w = (1, 2, 3, 4)
    else:
        columns, labels, col_to_w = d.x, EQ11_LABELS, (2, 3, 4)
    w = np.zeros((4, 5))
    fitted = np.zeros(4, dtype=bool)
    rows = np.zeros(4, dtype=int)
    for j, comp in enumerate(COMPONENTS_H):
        mask = train & d.present[:, j] & np.isfinite(d.a[:, j])
        if model == "eq12" and r2_for_w == "observed":
            mask &= np.isfinite(d.r2)
        rows[j] = int(mask.sum())
        if not mask.any():
            continue
        f = ridge(columns[mask], d.a[mask, j], lam)
        w[j, 0] = f.intercept
        w[j, list(col_to_w)] = f.slopes
        fitted[j] = True
        for k in np.nonzero(~f.live)[0]:
            notes.append(f"{model} ({comp}): column {labels[k]} is constant over the training sets: "
                         f"{W_NAMES[col_to_w[k]]} set to 0")
        if f.rank_deficient:
            notes.append(f"{model} ({comp}): design is rank deficient: minimum-norm answer")
    return Fold(c, w, fitted, rows, int(r2_rows.sum()), notes)


def predict(x, present, c, w, *, model: str = "eq12") -> np.ndarray:
    """Importances (n, rows of w) as :func:`metric.evaluate` gives them: eq 13 clamped to
    [0, 1] inside eq 12 (eq 11: no r2), then clamped at >= 0, and 0 where ``present`` is False."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(w, dtype=np.float64)
    if model == "eq11":
        raw = w[:, 0] + x @ w[:, 2:].T
    else:
        r2 = np.clip(estimate_r2(x, c), 0.0, 1.0)[:, None]
        raw = w[:, 0] + (1.0 - r2) * w[:, 1] + r2 * (x @ w[:, 2:].T)
    return np.where(np.asarray(present, dtype=bool), np.maximum(raw, 0.0), 0.0)


# ------------------------------------------------------------------ leave-one-scene-out

@dataclass
class Loso:
    """Leave-one-scene-out at one lambda."""

    lam: float
    folds: dict[str, Fold]  # held-out scene -> fit on the others
    predicted: np.ndarray  # (n, 4) held-out predictions (each row from its scene's fold)
    errors: np.ndarray  # (n, 4) predicted - observed; NaN where not scored
    rms: float | None  # over ID, IG, IS scored entries
    per_scene: dict[str, float | None]
    per_component: dict[str, float | None]


def rms(values) -> float | None:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v**2))) if v.size else None


def loso(d: Design, lam: float, *, model: str = "eq12", r2_for_w: str = "estimated") -> Loso:
    """Each scene's sets predicted from a fit (c and w) on the other scenes' sets only."""
    n = len(d.names)
    predicted = np.zeros((n, 4))
    folds = {}
    for scene in dict.fromkeys(d.scenes):
        held = d.scenes == scene
        fold = fit_fold(d, ~held, lam, model=model, r2_for_w=r2_for_w)
        folds[scene] = fold
        predicted[held] = predict(d.x[held], d.present[held], fold.c, fold.w, model=model)
    scored = d.present & np.isfinite(d.a)
    errors = np.where(scored, predicted - np.nan_to_num(d.a), np.nan)
    three = errors[:, :3]
    per_scene = {s: rms(three[d.scenes == s]) for s in folds}
    per_comp = {c: rms(errors[:, j]) for j, c in enumerate(COMPONENTS_H)}
    return Loso(lam, folds, predicted, errors, rms(three), per_scene, per_comp)


def choose_lambda(d: Design, lambdas=DEFAULT_LAMBDAS, *, model: str = "eq12",
                  r2_for_w: str = "estimated") -> tuple[float, list[Loso]]:
    """The lambda of the grid with the least LOSO RMS error of a_ID, a_IG, a_IS (the largest
    on a tie), and the LOSO result at every grid point (the CV curve)."""
    curve = [loso(d, float(lam), model=model, r2_for_w=r2_for_w) for lam in sorted(set(lambdas))]
    scores = [np.inf if r.rms is None else r.rms for r in curve]
    best = min(scores)
    if not np.isfinite(best):
        return curve[0].lam, curve
    chosen = max(r.lam for r, s in zip(curve, scores) if s <= best * (1.0 + 1e-9) + 1e-15)
    return chosen, curve
