"""`pic cache`: show or clear numba's compiled-kernel cache.

numba keys its cache on each kernel's own source file; the tracer's kernels are also
keyed on all of the tracer's sources (tracer/kernel_cache.py), so an edit anywhere in
``tracer/`` recompiles them.  Clearing frees the space of kernels compiled for older sources.
"""
from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def cache_files() -> list[Path]:
    files = []
    for pkg in ("tracer", "metric", "app"):
        base = ROOT / pkg
        if base.is_dir():
            files += [p for p in base.rglob("__pycache__/*") if p.suffix in (".nbi", ".nbc")]
    return files


def register(sub) -> None:
    p = sub.add_parser("cache", help="show or clear the numba kernel cache")
    p.add_argument("--clear", action="store_true", help="delete every cached kernel")
    p.add_argument("--warm", action="store_true", help="compile (or load) every kernel now")
    p.set_defaults(func=run)


def warm() -> float:
    """Compile or load all kernels by rendering a tiny scene; returns seconds taken."""
    import time

    from tracer import load_scene
    from tracer.render import render

    t0 = time.perf_counter()
    render(load_scene("cornell-glossy"), "main", spp=1, resolution=(8, 8))
    return time.perf_counter() - t0


def run(args) -> int:
    files = cache_files()
    if args.clear:
        for f in files:
            f.unlink(missing_ok=True)
        print(f"removed {len(files)} cached kernel files")
    else:
        size = sum(f.stat().st_size for f in files)
        print(f"{len(files)} cached kernel files, {size / 1e6:.1f} MB under {ROOT}")
    if args.warm:
        print(f"kernels ready in {warm():.1f} s")
    return 0
