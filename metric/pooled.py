"""Pooled calibration over scenes (issue 9): one parameter set from every image set of every scene.

Chain, per image set (one view of one scene under one material variant):

* eq 4 with an H term on the nine images (:func:`fit_set`): the eight
  composites and gold, where gold = D+ID+IG+IS+H is the only image holding H.
  The H column is non-zero in the gold row only, so least squares fits gold
  exactly, a_H = S_gold - (a_i + a_ID + a_IG + a_IS), and a_i, a_ID, a_IG, a_IS
  and the residuals are those of eq 4 on the eight composites
  (:func:`metric.calibration.fit_view`, unchanged).  r2 is that of the eight
  composites: gold's zero residual would only add its deviation to SS_tot.
* then over all sets at once: eq 13 (c from the observed r2), eq 12 (w from the
  eq 13 estimate of r2, rows ID, IG, IS and H) and, for comparison, eq 11.

Ridge.  Every fit is ``y = b_0 + sum_k b_k z_k`` where the ``z_k`` are the
design columns standardised over the training rows (mean 0, population sd 1)
and the intercept is not penalised; minimised:
``sum_i (y_i - b_0 - z_i . b)^2 + n lambda |b|^2`` (n = training rows), then
mapped back to the raw columns.  lambda is therefore dimensionless: it is
compared with the eigenvalues of the columns' correlation matrix (each 1 on
average).  A column constant over the training rows (office: x_hg = 0
everywhere, so ``r2 x_hg`` is zero) gets weight 0 and is noted.  lambda = 0 is
ordinary least squares (minimum norm where rank deficient): for a full-rank
design where every component is present in every set it equals
:func:`metric.calibration.calibrate`.

Leave-one-scene-out (LOSO).  A fold holds out every set of one scene; c is
refitted on the other scenes' sets, the eq 13 estimate of r2 recomputed from
it, w refitted on the other scenes with that r2, and the held-out sets'
importances predicted as the metric uses them (r2 clamped to [0, 1],
importances clamped at >= 0, 0 for an absent component).  The CV error of a
lambda is the RMS of held-out predicted minus observed a_ID, a_IG, a_IS over
every (held-out set, present component) pair; the chosen lambda minimises it
over a log grid (the largest lambda on an exact tie).  The same lambda is used
for eq 13 and eq 12 (both standardised).  H does not enter the criterion: its
held-out effect is reported separately (gold's held-out error with and without
the predicted a_H).

Absent components.  A component whose lobe a set lacks is exactly 0 in its
images (``Indicators.present``), so that set is left out of the component's
eq 12 fit and CV error: evaluate() gives it 0 whatever eq 12 says.  H is taken
as present when the set has a gold image, some indirect component, and a
luminance share of H that is not recorded as exactly 0 (a diffuse-only view has
no hybrid paths).
"""
from __future__ import annotations

import json
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .calibration import RANK_RTOL, fit_view, is_gold, read_indicators_csv
from .errors import MetricInputError, MetricWarning
from .indicators import INDICATOR_NAMES, Indicators
from .model import COMPONENTS, _gradient_eq12, check_indicators, estimate_r2, evaluate
from .params import C_NAMES, W_NAMES, MetricParams

COMPONENTS_H = COMPONENTS + ("H",)
POOL_FILES = ("ranks.csv", "indicators.csv", "observations.json")
# lambda grid: 0 (no ridge) and 1e-6 ... 1e2 in half decades.
DEFAULT_LAMBDAS = (0.0,) + tuple(float(10.0 ** e) for e in np.arange(-6.0, 2.01, 0.5))
EQ13_LABELS = ("x_d", "x_hg", "x_lg")
EQ12_LABELS = ("1 - r2", "r2 x_d", "r2 x_hg", "r2 x_lg")
EQ11_LABELS = ("x_d", "x_hg", "x_lg")
MODELS = ("eq12", "eq11")
# An H row is written only when at least this many training sets have H (its 5 weights).
MIN_H_SETS = 5
# A standardised column whose sd is below this times max(1, max |column|) counts as constant.
CONSTANT_RTOL = 1e-12
_SET_NAME = re.compile(r"^(?P<scene>[^/]+)/(?P<view>[^/]+)/v(?P<variant>\d+)$")


# ------------------------------------------------------------------ eq 4 with H, per set

@dataclass
class SetFit:
    """Eq 4 with an H term for one image set: Q = a_i + a_ID ID + a_IG IG + a_IS IS + a_H H."""

    name: str
    a_i: float
    importance: np.ndarray  # (4,) ID, IG, IS, H; H is NaN when the set has no gold image
    r2: float | None  # eq 4 r2 of the eight composites; None when undefined (SS_tot = 0)
    residual_rms: float
    images: int

    @property
    def has_h(self) -> bool:
        return bool(np.isfinite(self.importance[3]))

    def as_dict(self) -> dict:
        out = {"a_i": self.a_i}
        out.update({f"a_{c}": _num(a) for c, a in zip(COMPONENTS_H, self.importance)})
        out.update({"r2": self.r2, "residual_rms": self.residual_rms, "images": self.images})
        return out


def fit_set(name: str, scale_values: dict[str, float], *, where: str = "scale") -> SetFit:
    """Eq 4 with an H term on one set's scale values (the eight composites and gold).

    Least squares on the nine images with columns 1, ID, IG, IS, H (H = 1 for gold
    only) is the eight-composite eq 4 (:func:`metric.calibration.fit_view`) plus
    ``a_H = S_gold - (a_i + a_ID + a_IG + a_IS)``; a set without gold has no a_H (NaN).
    """
    composites = {k: v for k, v in scale_values.items() if not is_gold(k)}
    gold = [v for k, v in scale_values.items() if is_gold(k)]
    base = fit_view(name, composites, where=where)
    a_h = float(gold[0]) - (base.a_i + float(base.importance.sum())) if gold else np.nan
    return SetFit(name, base.a_i, np.append(base.importance, a_h), base.r2, base.residual_rms,
                  base.images + len(gold))


# ------------------------------------------------------------------ the pooled data

@dataclass
class PoolSet:
    """One image set of the pooled experiment."""

    name: str
    scene: str
    indicators: Indicators
    scale: dict[str, float]  # Case V scale value per image (rank 1 = lowest quality)
    view: str = ""
    variant: int | None = None
    metric_params: str | None = None  # the scene's own (paper) parameter set
    luminance_share: dict[str, float] = field(default_factory=dict)  # D, ID, IG, IS, H
    flip_mean: dict[str, float] = field(default_factory=dict)  # per image


@dataclass
class PoolData:
    sets: list[PoolSet]
    provenance: dict = field(default_factory=dict)
    source: str = ""
    written_by: str | None = None
    scaling: str = "torgerson"
    observer: dict = field(default_factory=dict)  # observations.json's "observer" object, if any

    @property
    def scenes(self) -> list[str]:
        """Scene names in order of first appearance."""
        return list(dict.fromkeys(s.scene for s in self.sets))


def _split_set_name(name: str) -> tuple[str, str, int | None]:
    m = _SET_NAME.match(name)
    if m:
        return m["scene"], m["view"], int(m["variant"])
    return name.split("/")[0], "", None


def _finite_float(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MetricInputError(f"{where}: not a finite number: {value!r}")
    return float(value)


def _lobes(entry: dict, where: str):
    """The (d, hg, lg, s) lobe flags of an observations.json set, or None when not recorded."""
    lobes = entry.get("lobes")
    if lobes is None and isinstance(entry.get("indicators"), dict):
        lobes = entry["indicators"].get("lobes")
    if lobes is None:
        return None
    if isinstance(lobes, dict) and all(k in lobes for k in ("d", "hg", "lg", "s")):
        values = [lobes[k] for k in ("d", "hg", "lg", "s")]
    elif isinstance(lobes, (list, tuple)) and len(lobes) == 4:
        values = list(lobes)
    else:
        values = None
    if values is None or not all(isinstance(v, bool) for v in values):
        warnings.warn(f"{where}: lobes: {lobes!r} is not 4 booleans (d, hg, lg, s); lobe presence taken "
                      "from x_k > 0", MetricWarning, stacklevel=3)
        return None
    return tuple(values)


def read_pool_dir(path, *, method: str = "torgerson") -> PoolData:
    """The output directory of ``pic observe``: ``ranks.csv`` (scaled here, Thurstone Case V),
    ``indicators.csv`` and ``observations.json`` (scene, variant, paper set, lobes, luminance
    shares and FLIP per set; provenance)."""
    from .scaling import read_ranks_csv, scale_all

    path = Path(path)
    if not path.exists():
        raise MetricInputError(f"{path}: no such directory (expected the output of pic observe)")
    if not path.is_dir():
        raise MetricInputError(f"{path}: is a file, not a directory (expected the output of pic observe)")
    for name in POOL_FILES:
        if not (path / name).is_file():
            raise MetricInputError(f"{path}: missing {name} (pic observe writes {', '.join(POOL_FILES)})")
    obs_path = path / "observations.json"
    try:
        doc = json.loads(obs_path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise MetricInputError(f"{obs_path}: cannot read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MetricInputError(f"{obs_path}: not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("sets"), dict):
        raise MetricInputError(f"{obs_path}: sets: missing (expected the output of pic observe)")
    provenance = doc.get("provenance", {})
    if not isinstance(provenance, dict):
        raise MetricInputError(f"{obs_path}: provenance: must be an object")
    results = scale_all(read_ranks_csv(path / "ranks.csv"), method=method)
    indicators = read_indicators_csv(path / "indicators.csv")
    sets = []
    for name, result in results.items():
        if name not in indicators:
            raise MetricInputError(f"{path / 'indicators.csv'}: no indicators for set {name!r}")
        entry = doc["sets"].get(name)
        if not isinstance(entry, dict):
            raise MetricInputError(f"{obs_path}: sets: no entry for set {name!r} (it is in ranks.csv)")
        where = f"{obs_path}: sets.{name}"
        scene, view, variant = _split_set_name(name)
        scene = entry.get("scene", scene)
        if not isinstance(scene, str) or not scene:
            raise MetricInputError(f"{where}.scene: must be a non-empty string")
        view = str(entry.get("view", view))
        var = entry.get("variant")
        if isinstance(var, dict) and isinstance(var.get("index"), int):
            variant = var["index"]
        ind = indicators[name]
        lobes = _lobes(entry, where)
        if lobes is not None:
            ind = ind._replace(lobes=lobes)
        shares = {}  # None (gold black: no share defined) is left out
        for comp, value in (entry.get("luminance_share") or {}).items():
            if value is not None:
                shares[str(comp)] = _finite_float(value, f"{where}.luminance_share.{comp}")
        flip = {}  # mean FLIP per image: "flip_mean" (or "flip")
        for image, info in (entry.get("images") or {}).items():
            key = next((k for k in ("flip_mean", "flip") if isinstance(info, dict) and k in info), None)
            if key is not None:
                flip[str(image)] = _finite_float(info[key], f"{where}.images.{image}.{key}")
        metric_params = entry.get("metric_params")
        if metric_params is not None and not isinstance(metric_params, str):
            raise MetricInputError(f"{where}.metric_params: must be a parameter set name")
        sets.append(PoolSet(name, scene, ind, dict(zip(result.items, map(float, result.values))), view,
                            variant, metric_params, shares, flip))
    written_by = doc.get("written_by")
    observer = doc.get("observer") if isinstance(doc.get("observer"), dict) else {}
    return PoolData(sets, provenance, str(path), written_by if isinstance(written_by, str) else None, method,
                    observer)


def pool_from_scales(scales: dict[str, dict[str, float]], indicators: dict[str, Indicators],
                     scenes: dict[str, str] | None = None, **set_fields) -> PoolData:
    """PoolData from per-set scale values and indicators (scene from ``scenes`` or the set
    name ``<scene>/<view>/v<k>``).  ``set_fields`` maps a PoolSet field name to a per-set dict."""
    sets = []
    for name, values in scales.items():
        if name not in indicators:
            raise MetricInputError(f"indicators: no indicators for set {name!r}")
        scene, view, variant = _split_set_name(name)
        if scenes is not None:
            scene = scenes[name]
        extra = {k: v[name] for k, v in set_fields.items() if name in v}
        sets.append(PoolSet(name, scene, indicators[name], dict(values), view, variant, **extra))
    return PoolData(sets)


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


def _condition(design) -> tuple[float | None, float | None]:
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


def _eq12_columns(x, r2):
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
        columns, labels = _eq12_columns(d.x, np.nan_to_num(r2_used)), EQ12_LABELS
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


def _rms(values) -> float | None:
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
    per_scene = {s: _rms(three[d.scenes == s]) for s in folds}
    per_comp = {c: _rms(errors[:, j]) for j, c in enumerate(COMPONENTS_H)}
    return Loso(lam, folds, predicted, errors, _rms(three), per_scene, per_comp)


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
    out = {c: float(a) for c, a in zip(COMPONENTS, res.importance)}
    h = evaluate_h(indicators, params)
    if h is not None:
        out["H"] = h.importance
    return out


def max_gradient(indicators: Indicators, params: MetricParams) -> dict[str, float]:
    """Max |d a_j / d x_k| over k (x_d, x_hg, x_lg) per component of the model as used
    (:attr:`MetricResult.gradient`), and ``"unclamped"``: the largest of the analytic gradient."""
    res = evaluate(indicators, params)
    out = {c: float(np.max(np.abs(g))) for c, g in zip(COMPONENTS, res.gradient)}
    unclamped = float(np.max(np.abs(res.gradient_unclamped)))
    h = evaluate_h(indicators, params)
    if h is not None:
        out["H"] = float(np.max(np.abs(h.gradient)))
        unclamped = max(unclamped, float(np.max(np.abs(h.gradient_unclamped))))
    out["max"] = max(out[c] for c in out)
    out["unclamped"] = unclamped
    return out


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


def _num(value) -> float | None:
    """A finite float, or None (never NaN/Inf into JSON)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _check_design(d: Design, where: str) -> None:
    scenes = list(dict.fromkeys(d.scenes))
    if len(scenes) < 2:
        raise MetricInputError(f"{where}: pooled calibration needs at least 2 scenes for leave-one-scene-out "
                               f"cross-validation (found {len(scenes)}: {', '.join(scenes) or 'none'})")
    n_r2 = int(np.isfinite(d.r2).sum())
    live13 = 1 + int(np.sum(np.ptp(d.x[np.isfinite(d.r2)], axis=0) > 0)) if n_r2 else 4
    if n_r2 < live13:
        raise MetricInputError(f"{where}: eq 13 (r2): {n_r2} sets with a defined r2 for {live13} parameters "
                               f"({len(d.names)} sets in all); need at least {live13}")
    for j, comp in enumerate(COMPONENTS):
        mask = d.present[:, j] & np.isfinite(d.a[:, j])
        rows = int(mask.sum())
        # w_1, w_2 and one w_k per indicator that varies over these sets (a constant one gets 0).
        live = 2 + (int(np.sum(np.ptp(d.x[mask], axis=0) > 0)) if rows else 3)
        if rows < live:
            raise MetricInputError(f"{where}: eq 12 ({comp}): {rows} sets where {comp} is present for {live} "
                                   f"parameters ({len(d.names)} sets in all); need at least {live}")


def _fit_report(d: Design, rows: np.ndarray, design: np.ndarray, target: np.ndarray, coef: dict,
                loso_errors: np.ndarray) -> dict:
    cond_raw, cond_std = _condition(design[rows])
    residuals = target[rows] - design[rows] @ np.array(list(coef.values()))
    names = [n for n, r in zip(d.names, rows) if r]
    return {
        "coef": {k: float(v) for k, v in coef.items()},
        "rows": int(rows.sum()),
        "condition_number": cond_raw,
        "condition_number_standardised": cond_std,
        "residuals": {n: float(r) for n, r in zip(names, residuals)},
        "residual_rms": _rms(residuals),
        "loso_errors": {n: _num(e) for n, e in zip(d.names, loso_errors) if math.isfinite(e)},
        "loso_rms_per_scene": {s: _rms(loso_errors[d.scenes == s]) for s in dict.fromkeys(d.scenes)},
    }


def _curve(curve: list[Loso]) -> list[dict]:
    return [{"lambda": r.lam, "rms": r.rms, "per_scene": dict(r.per_scene),
             "per_component": {c: r.per_component[c] for c in COMPONENTS}} for r in curve]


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
    _check_design(d, where)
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
    eq12_design = np.column_stack([np.ones(len(d.names)), _eq12_columns(d.x, r2_for)])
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
        "eq13_rms_per_scene": {s: _rms(r2_err[d.scenes == s]) for s in scenes},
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
    return PooledCalibration(params, _json_safe(report), d, at, lam)


def _h_report(d: Design, at: Loso, has_h: bool) -> dict:
    """Does H matter?  Its observed importances beside the others (with a one-sample t-test
    of a_H = 0, as the paper's), and gold's held-out error with and without the predicted a_H."""
    obs = {}
    for j, comp in enumerate(COMPONENTS_H):
        v = d.a[d.present[:, j] & np.isfinite(d.a[:, j]), j]
        obs[comp] = {"mean": _num(v.mean()) if v.size else None,
                     "sd": _num(v.std(ddof=1)) if v.size > 1 else None, "sets": int(v.size)}
    h = d.a[d.present[:, 3] & np.isfinite(d.a[:, 3]), 3]
    t_test = None
    if h.size > 1 and np.std(h) > 0:
        from scipy import stats  # here: importing scipy.stats costs ~0.5 s at `import metric`

        t, p = stats.ttest_1samp(h, 0.0)
        t_test = {"t": _num(t), "p": _num(p), "sets": int(h.size)}
    out = {"fitted": has_h, "observed": obs, "t_test_a_h_zero": t_test}
    with_gold = np.isfinite(d.gold)
    if has_h and with_gold.any():
        base = d.a_i + at.predicted[:, :3].sum(axis=1)
        without = base - d.gold
        with_h = base + at.predicted[:, 3] - d.gold
        out["loso_gold_error_rms"] = {"with_h": _rms(with_h[with_gold]), "without_h": _rms(without[with_gold])}
        out["loso_gold_error_rms_per_scene"] = {
            s: {"with_h": _rms(with_h[with_gold & (d.scenes == s)]),
                "without_h": _rms(without[with_gold & (d.scenes == s)])} for s in dict.fromkeys(d.scenes)}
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


def _json_safe(value):
    """Any non-finite float at any depth becomes None (JSON output never holds NaN)."""
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value
