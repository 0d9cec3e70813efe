"""numba's compiled kernels of pic: the cache files on disk, and compiling (or loading) them all.

numba keys its cache on each kernel's own source file; the tracer's kernels are also
keyed on all of the tracer's sources (tracer/kernel_cache.py), so an edit anywhere in
``tracer/`` recompiles them.
"""
from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
"""The folder holding the packages tracer, metric and app (the checkout, or site-packages)."""


def cache_files() -> list[Path]:
    files = []
    for pkg in ("tracer", "metric", "app"):
        base = ROOT / pkg
        if base.is_dir():
            files += [p for p in base.rglob("__pycache__/*") if p.suffix in (".nbi", ".nbc")]
    return files


def warm() -> float:
    """Compile or load all kernels by rendering a tiny scene; returns seconds taken."""
    import time

    from tracer import load_scene
    from tracer.render import render

    t0 = time.perf_counter()
    render(load_scene("cornell-glossy"), "main", spp=1, resolution=(8, 8))
    return time.perf_counter() - t0
