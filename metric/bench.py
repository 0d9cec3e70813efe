"""Timing of the per-frame metric work: indicators (eq 5) plus importances (eqs 12-13)."""
from __future__ import annotations

import time

import numpy as np

from .indicators import image_reflectivities
from .model import evaluate
from .params import load_params


def synthetic_gbuffer(size: int = 512, *, seed: int = 0) -> dict:
    """A random (size, size) G-buffer: every pixel has all four lobes, 5 % see nothing."""
    rng = np.random.default_rng(seed)
    shape = (size, size, 3)
    material_id = rng.integers(0, 8, (size, size)).astype(np.int32)
    material_id[rng.random((size, size)) < 0.05] = -1
    return {
        "rho_d": 0.5 * rng.random(shape),
        "rho_hg": 0.1 * rng.random(shape),
        "rho_lg": 0.2 * rng.random(shape),
        "rho_s": 0.1 * rng.random(shape),
        "material_id": material_id,
    }


def bench_metric(size: int = 512, *, repeats: int = 200, params="office") -> dict:
    """Median and best wall time (ms) of indicators + importances for one size x size G-buffer."""
    gb = synthetic_gbuffer(size)
    p = load_params(params)

    def once():
        x = image_reflectivities(gb["rho_d"], gb["rho_hg"], gb["rho_lg"], gb["rho_s"],
                                 mask=gb["material_id"] >= 0)
        return evaluate(x, p)

    for _ in range(5):
        once()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        once()
        times.append(time.perf_counter() - t0)
    times_ms = np.array(times) * 1e3
    return {
        "size": size,
        "repeats": repeats,
        "median_ms": float(np.median(times_ms)),
        "best_ms": float(times_ms.min()),
        "p90_ms": float(np.percentile(times_ms, 90)),
    }
