"""Importance models: the per-component weights the allocator maximises (docs/design.md,
sections 4 "Importance models" and 5 "Allocation").

* ``auto`` (the default): the scene's own Appendix B set where its flags show no
  extrapolation for the current view, the ``pooled`` set otherwise (``Weights.params``
  says which one each frame used);
* ``paper``: eqs 12-13 with the scene's Appendix B parameter set;
* ``pooled``: eqs 12-13 with ``assets/metric/pooled.toml``, the set fitted by
  ``pic calibrate --pool`` over many views of several scenes (metric/README.md);
* ``equal``: weight 1 for every component the view has (allocation by noise and cost only);
* a parameter file (``*.toml``, e.g. a set written by ``pic calibrate``): eqs 12-13 with it;
* ``oracle`` (bench only): equal weights, with each component's noise constant measured
  from its true error against the reference instead of its sample variance.

The metric predicts importances for ID, IG and IS only.  The allocator also needs:

* **D**, always rendered (it carries the G-buffer and every composite of the paper
  contains it): weight ``max(1, a_ID, a_IG, a_IS)``, so D is never the least important
  component, and with all indirect importances zero D takes the whole budget;
* **H**, the hybrid paths gold has and silver lacks, which the paper's metric does not
  model: the set's own H importance where it has one (the pooled set fits eq 12 for H too),
  otherwise the mean of the positive importances of the present indirect components.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MODELS = ("auto", "paper", "pooled", "equal", "oracle")
# Models named by a word (anything else is a parameter file path).
NAMED = ("auto", "paper", "pooled", "equal")
POOLED = "pooled"
INDIRECT = ("ID", "IG", "IS")


@dataclass
class Weights:
    """Allocation weights for one frame, with the metric's own readout."""

    weight: dict[str, float]  # D, ID, IG, IS, H (0 for absent components)
    model: str
    importance: dict[str, float] = field(default_factory=dict)  # metric's a_ID, a_IG, a_IS
    r2: float | None = None
    flags: list[str] = field(default_factory=list)
    params: str | None = None
    indicators: tuple[float, float, float, float] | None = None
    predicted_quality: float | None = None  # eq 14 with the current convergence c_j
    converged_quality: float | None = None  # eq 14 with every c_j = 1


def check_model(name: str, *, allow_oracle: bool = False) -> str:
    """Validate an importance model name or parameter-file path (one-line errors)."""
    from ..errors import UsageError

    text = str(name)
    if text in MODELS:
        if text == "oracle" and not allow_oracle:
            raise UsageError("--importance oracle needs a reference and exists only in pic bench")
        return text
    if text.endswith(".toml") or "/" in text:
        p = Path(text)
        if not p.is_file():
            raise UsageError(f"--importance {text}: no such parameter file")
        from metric import load_params

        load_params(p)  # raises a one-line MetricInputError if malformed
        return text
    raise UsageError(f"--importance: unknown model {text!r} (choose from {', '.join(MODELS)} or a .toml file)")


class ImportanceModel:
    """Computes allocation weights from a view's smoothed indicators."""

    def __init__(self, name: str, scene_params: str, scene_components: tuple[str, ...]):
        from metric import load_params

        self.name = name
        self.components = scene_components
        self.fallback = None  # auto: the pooled set, used where the scene's own set extrapolates
        if name in ("paper", "auto"):
            self.params = load_params(scene_params)
            if name == "auto":
                self.fallback = load_params(POOLED)
        elif name == POOLED:
            self.params = load_params(POOLED)
        elif name in ("equal", "oracle"):
            self.params = None
        else:
            self.params = load_params(Path(name))

    def weights(self, indicators) -> Weights:
        """Weights for D, ID, IG, IS, H given ``metric.Indicators`` of the current view."""
        present = dict(zip(INDIRECT, indicators.present()))
        has_h = "H" in self.components and any(present[c] for c in INDIRECT if c in self.components)
        present = {c: present[c] and c in self.components for c in INDIRECT}
        if self.params is None:
            imp = {c: 1.0 if present[c] else 0.0 for c in INDIRECT}
            res = None
        else:
            from metric import evaluate

            params = self.params
            res = evaluate(indicators, params)
            if self.fallback is not None and res.extrapolated:
                params = self.fallback
                res = evaluate(indicators, params)
            imp = {c: (float(res.importance[i]) if present[c] else 0.0) for i, c in enumerate(INDIRECT)}
        positive = [v for v in imp.values() if v > 0.0]
        w = dict(imp)
        w["D"] = max([1.0] + positive) if self.params is not None else 1.0
        w["H"] = (float(np.mean(positive)) if positive else 0.0) if has_h else 0.0
        flags = [] if res is None else list(res.flags)
        if res is not None and has_h and params.has_h:
            # A set fitted with an H row (pic calibrate --pool) says how much H matters itself.
            from metric.hybrid import evaluate_h

            h = evaluate_h(indicators, params)
            w["H"] = float(h.importance)
            flags += h.flags
            if w["H"] > 0.0:
                w["D"] = max(w["D"], w["H"])
        return Weights(
            weight=w, model=self.name, importance=imp,
            r2=None if res is None else float(res.r2),
            flags=flags,
            params=None if self.params is None else params.name,
            indicators=tuple(float(v) for v in indicators.as_array()),
        )


def predicted_quality(weights: Weights, convergence: dict[str, float], a_i: float = 0.0) -> tuple[float, float]:
    """Eq. 14 with continuous inclusion: Q = a_i + sum_j a_j c_j over ID, IG, IS, and the
    converged Q (every c_j = 1)."""
    q = a_i + sum(weights.importance.get(c, 0.0) * convergence.get(c, 0.0) for c in INDIRECT)
    q_max = a_i + sum(weights.importance.get(c, 0.0) for c in INDIRECT)
    return q, q_max
