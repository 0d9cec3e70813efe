"""Metric parameter sets (paper Appendix B) as data files, and their loader/writer.

A set holds the eq 13 coefficients ``c = (c_1, c_d, c_hg, c_lg)``, the eq 12
weights ``w`` (rows ID, IG, IS; columns w_1, w_2, w_d, w_hg, w_lg), the
indicator method the weights were fitted with, and the region of indicator
space the fit is trusted on.  Shipped sets live in ``assets/metric/<name>.toml``;
``pic calibrate`` writes new ones in the same format.

Optional parts (``pic calibrate --pool`` writes them; the paper's sets have neither):

* ``[importance.H]``: an eq 12 (or eq 11) row for the hybrid paths H, the part of
  gold no composite has.  It loads into ``MetricParams.w_h`` (5,), ``None`` when
  absent; the three-component ``w`` (3, 5) is unchanged.  ``metric.evaluate_h``
  evaluates it with the same clamps as :func:`metric.evaluate`.
* ``[provenance]``: a free table (strings, numbers, booleans, lists, sub-tables)
  saying where the set came from.  It is kept as ``MetricParams.provenance``
  (a plain dict) and written back by :func:`params_to_toml` (a value TOML cannot
  hold, such as a list of tables, as its JSON text in a string; None and
  non-finite numbers left out); nothing reads it.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import MetricInputError
from .files import read_toml
from .indicators import INDICATOR_NAMES, METHODS

PARAMS_DIR = Path(__file__).resolve().parents[1] / "assets" / "metric"

C_NAMES = ("c_1", "c_d", "c_hg", "c_lg")
W_NAMES = ("w_1", "w_2", "w_d", "w_hg", "w_lg")
COMPONENT_KEYS = ("ID", "IG", "IS")
H_KEY = "H"  # optional fourth importance row (hybrid paths), see the module docstring
MODELS = ("eq12", "eq11")
REGION_KEYS = INDICATOR_NAMES + ("r2_hat",)


@dataclass
class MetricParams:
    """One parameter set.

    c : (4,) float64, eq 13: c_1, c_d, c_hg, c_lg
    w : (3, 5) float64, eq 12 (eq 11 ignores w_2): rows ID, IG, IS; columns w_1, w_2, w_d, w_hg, w_lg
    fitted_region : name -> (lo, hi) for any of x_d, x_hg, x_lg, x_s and r2_hat
        (the unclamped eq 13 estimate); indicators outside are flagged as extrapolation.
    w_h : (5,) float64 or None: the optional eq 12 row of H (hybrid paths), same
        columns as a row of ``w``; None when the set has no ``[importance.H]``
        (the paper's sets: H has no measured importance).
    provenance : the file's ``[provenance]`` table as parsed (empty when absent).
    """

    name: str
    c: np.ndarray
    w: np.ndarray
    indicator: str = "image"
    model: str = "eq12"
    fitted_region: dict[str, tuple[float, float]] = field(default_factory=dict)
    source: str = ""
    path: Path | None = None
    w_h: np.ndarray | None = None
    provenance: dict = field(default_factory=dict)

    @property
    def has_h(self) -> bool:
        """True when the set carries a fitted importance row for H."""
        return self.w_h is not None


def _where(path) -> str:
    return str(path)


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MetricInputError(f"{where}: not a number: {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise MetricInputError(f"{where}: not finite: {value!r}")
    return value


def _table(data: dict, key: str, where: str) -> dict:
    table = data.get(key)
    if not isinstance(table, dict):
        raise MetricInputError(f"{where}: {key}: missing table [{key}]")
    return table


def params_from_dict(data: dict, *, where: str = "params", path: Path | None = None) -> MetricParams:
    """Validate a parsed parameter file; every error names ``where`` and the field."""
    known = {"name", "source", "indicator", "model", "r2", "importance", "fitted_region", "provenance"}
    for key in data:
        if key not in known:
            raise MetricInputError(f"{where}: {key}: unknown field")
    name = data.get("name", path.stem if path else "params")
    if not isinstance(name, str) or not name:
        raise MetricInputError(f"{where}: name: must be a non-empty string")
    indicator = data.get("indicator", "image")
    if indicator not in METHODS:
        raise MetricInputError(f"{where}: indicator: {indicator!r} is not one of {', '.join(METHODS)}")
    model = data.get("model", "eq12")
    if model not in MODELS:
        raise MetricInputError(f"{where}: model: {model!r} is not one of {', '.join(MODELS)}")
    r2 = _table(data, "r2", where)
    for key in r2:
        if key not in C_NAMES:
            raise MetricInputError(f"{where}: r2.{key}: unknown field (expected {', '.join(C_NAMES)})")
    c = np.array([_number(r2.get(k, "missing"), f"{where}: r2.{k}") for k in C_NAMES])
    importance = _table(data, "importance", where)
    for key in importance:
        if key not in COMPONENT_KEYS + (H_KEY,):
            raise MetricInputError(f"{where}: importance.{key}: unknown component "
                                   "(expected ID, IG, IS and optionally H)")

    def weight_row(comp: str) -> np.ndarray:
        table = _table(importance, comp, f"{where}: importance")
        for key in table:
            if key not in W_NAMES:
                raise MetricInputError(f"{where}: importance.{comp}.{key}: unknown field")
        row = np.zeros(5)
        for col, k in enumerate(W_NAMES):
            if model == "eq11" and k == "w_2" and k not in table:
                continue
            row[col] = _number(table.get(k, "missing"), f"{where}: importance.{comp}.{k}")
        return row

    w = np.array([weight_row(comp) for comp in COMPONENT_KEYS])
    w_h = weight_row(H_KEY) if H_KEY in importance else None
    region_data = data.get("fitted_region", {})
    if not isinstance(region_data, dict):
        raise MetricInputError(f"{where}: fitted_region: must be a table")
    region = {}
    for key, value in region_data.items():
        if key not in REGION_KEYS:
            raise MetricInputError(f"{where}: fitted_region.{key}: unknown field")
        if not isinstance(value, list) or len(value) != 2:
            raise MetricInputError(f"{where}: fitted_region.{key}: must be [lo, hi]")
        lo, hi = (_number(v, f"{where}: fitted_region.{key}") for v in value)
        if lo > hi:
            raise MetricInputError(f"{where}: fitted_region.{key}: lo {lo} > hi {hi}")
        region[key] = (lo, hi)
    source = data.get("source", "")
    if not isinstance(source, str):
        raise MetricInputError(f"{where}: source: must be a string")
    provenance = data.get("provenance", {})
    if not isinstance(provenance, dict):
        raise MetricInputError(f"{where}: provenance: must be a table")
    return MetricParams(name, c, w, indicator, model, region, source, path, w_h, dict(provenance))


def load_params(name_or_path) -> MetricParams:
    """Load a set by name (``assets/metric/<name>.toml``: "office", "kitchen", and "pooled"
    once ``pic calibrate --pool`` has written it there) or by file path."""
    if isinstance(name_or_path, MetricParams):
        return name_or_path
    text = str(name_or_path)
    candidate = Path(text)
    if candidate.suffix != ".toml" and "/" not in text and "\\" not in text:
        candidate = PARAMS_DIR / f"{text}.toml"
        if not candidate.is_file():
            known = ", ".join(sorted(p.stem for p in PARAMS_DIR.glob("*.toml"))) or "none"
            raise MetricInputError(f"metric params: no parameter set named {text!r} (known: {known})")
    if candidate.is_dir():
        raise MetricInputError(f"{candidate}: is a directory, not a parameter file")
    if not candidate.is_file():
        raise MetricInputError(f"{candidate}: no such parameter file")
    data = read_toml(candidate)
    return params_from_dict(data, where=_where(candidate), path=candidate)


def _fmt(value: float) -> str:
    return repr(float(value))


def params_to_toml(params: MetricParams, *, comments: list[str] = ()) -> str:
    """The TOML text of a set, in the format :func:`load_params` reads."""
    lines = [f"# {c}" for c in comments]
    lines += [
        f"name = {_toml_string(params.name)}",
        f"source = {_toml_string(params.source)}",
        f'indicator = "{params.indicator}"',
        f'model = "{params.model}"',
        "",
        "[r2]  # eq 13",
    ]
    lines += [f"{k} = {_fmt(v)}" for k, v in zip(C_NAMES, params.c)]
    eq = "eq 11" if params.model == "eq11" else "eq 12"
    for row, comp in enumerate(COMPONENT_KEYS):
        lines += ["", f"[importance.{comp}]  # {eq}"]
        lines += [f"{k} = {_fmt(v)}" for k, v in zip(W_NAMES, params.w[row])]
    if params.w_h is not None:
        lines += ["", f"[importance.H]  # {eq}, hybrid paths (in gold only)"]
        lines += [f"{k} = {_fmt(v)}" for k, v in zip(W_NAMES, np.asarray(params.w_h, dtype=np.float64))]
    if params.fitted_region:
        lines += ["", "[fitted_region]"]
        for key in REGION_KEYS:
            if key in params.fitted_region:
                lo, hi = params.fitted_region[key]
                lines.append(f"{key} = [{_fmt(lo)}, {_fmt(hi)}]")
    if params.provenance:
        lines += _toml_table("provenance", params.provenance)
    return "\n".join(lines) + "\n"


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(key) -> str:
    key = str(key)
    return key if _BARE_KEY.match(key) else json.dumps(key, ensure_ascii=False)


def _toml_scalar(value) -> str | None:
    """TOML text of a string, bool, int or finite float; None for anything else."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return _fmt(value) if math.isfinite(value) else None
    if isinstance(value, str):
        # Every escape JSON writes (backslash, quote, newline, \u plus four hex digits) is valid in a TOML basic string.
        return json.dumps(value, ensure_ascii=False)
    return None


def _toml_value(value) -> str | None:
    """TOML text of a provenance value: scalars and flat lists natively; anything else
    (nested lists, lists of tables) as its JSON text in a string, non-finite floats in
    it as null.  None and a non-finite float are left out."""
    if value is None or (isinstance(value, (float, np.floating)) and not math.isfinite(value)):
        return None
    text = _toml_scalar(value)
    if text is not None:
        return text
    if isinstance(value, (list, tuple)):
        items = [_toml_scalar(v) for v in value]
        if all(t is not None for t in items):
            return "[" + ", ".join(items) + "]"
    return json.dumps(json.dumps(_finite_or_none(value), default=str, allow_nan=False), ensure_ascii=False)


def _finite_or_none(value):
    """``value`` with every non-finite float (at any depth) replaced by None."""
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def _toml_table(name: str, table: dict) -> list[str]:
    """``[name]`` with the scalar entries first, then one ``[name.key]`` per sub-table."""
    lines = ["", f"[{name}]"]
    subtables = []
    for key, value in table.items():
        if isinstance(value, dict):
            subtables.append((key, value))
            continue
        text = _toml_value(value)
        if text is not None:
            lines.append(f"{_toml_key(key)} = {text}")
    for key, value in subtables:
        lines += _toml_table(f"{name}.{_toml_key(key)}", value)
    return lines


def _toml_string(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ")
    return f'"{escaped}"'


def save_params(params: MetricParams, path, *, comments: list[str] = ()) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(params_to_toml(params, comments=comments), encoding="utf-8")
    return path
