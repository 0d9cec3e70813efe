"""The perceptual metric of the paper (sections 4, 5, Appendices A and B) on plain arrays.

Pure numpy/scipy: nothing here imports ``tracer``, ``app``, numba or GL.

Typical use, from a G-buffer of per-pixel lobe reflectances::

    from metric import load_params, image_reflectivities, evaluate
    x = image_reflectivities(rho_d, rho_hg, rho_lg, rho_s, mask=material_id >= 0)
    result = evaluate(x, load_params("office"))
    result.importance          # (3,) ID, IG, IS after the stability clamps
    result.quality([1, 0, 1])  # eq 14 for D + ID + IS
    evaluate_h(x, params)      # the H row of a pooled set (None for the paper's sets)
"""
from .errors import MetricInputError, MetricWarning
from .indicators import (
    Indicators,
    gbuffer_indicators,
    image_reflectivities,
    indicators,
    indicators_from_flag,
    is_high_gloss,
    lobe_counts,
    luminance,
    pixel_reflectivities,
    split_gloss,
)
from .model import (
    COMPOSITES,
    INDIRECT_COMPONENTS,
    MetricResult,
    check_indicators,
    estimate_r2,
    evaluate,
    importance_eq10,
    importance_eq11,
    importance_eq12,
    quality,
)
from .params import MetricParams, load_params
from .hybrid import HResult, evaluate_h
from .pool import read_pool_dir
from .pooled import pooled_calibration
from .stability import IndicatorSmoother
from .validation import validate

__all__ = [
    "COMPOSITES",
    "HResult",
    "Indicators",
    "IndicatorSmoother",
    "INDIRECT_COMPONENTS",
    "MetricInputError",
    "MetricParams",
    "MetricResult",
    "MetricWarning",
    "check_indicators",
    "estimate_r2",
    "evaluate",
    "evaluate_h",
    "gbuffer_indicators",
    "image_reflectivities",
    "indicators",
    "indicators_from_flag",
    "is_high_gloss",
    "importance_eq10",
    "importance_eq11",
    "importance_eq12",
    "load_params",
    "lobe_counts",
    "luminance",
    "pixel_reflectivities",
    "pooled_calibration",
    "quality",
    "read_pool_dir",
    "split_gloss",
    "validate",
]
