"""A pool of image sets for the pooled calibration: reading it, and eq 4 with an H term per set.

Per image set (one view of one scene under one material variant), eq 4 is fitted on the
nine images (:func:`fit_set`): the eight composites and gold, where gold = D+ID+IG+IS+H is
the only image holding H.  The H column is non-zero in the gold row only, so least squares
fits gold exactly, a_H = S_gold - (a_i + a_ID + a_IG + a_IS), and a_i, a_ID, a_IG, a_IS and
the residuals are those of eq 4 on the eight composites (:func:`metric.calibration.fit_view`,
unchanged).  r2 is that of the eight composites: gold's zero residual would only add its
deviation to SS_tot.

Absent components.  A component whose lobe a set lacks is exactly 0 in its images
(``Indicators.present``), so that set is left out of the component's eq 12 fit and CV error:
evaluate() gives it 0 whatever eq 12 says.  H is taken as present when the set has a gold
image, some indirect component, and a luminance share of H that is not recorded as exactly 0
(a diffuse-only view has no hybrid paths).
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .calibration import fit_view, is_gold, read_indicators_csv
from .errors import MetricInputError, MetricWarning
from .files import read_json
from .indicators import Indicators
from .model import INDIRECT_COMPONENTS

COMPONENTS_H = INDIRECT_COMPONENTS + ("H",)
POOL_FILES = ("ranks.csv", "indicators.csv", "observations.json")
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
        out.update({f"a_{c}": finite_or_none(a) for c, a in zip(COMPONENTS_H, self.importance)})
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
    doc = read_json(obs_path)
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


def finite_or_none(value) -> float | None:
    """A finite float, or None (never NaN/Inf into JSON)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None
