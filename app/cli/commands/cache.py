"""`pic cache`: show or clear numba's compiled-kernel cache (``app.kernels``).

Clearing frees the space of kernels compiled for older sources.
"""
from __future__ import annotations

from ...kernels import ROOT, cache_files, warm


def register(sub) -> None:
    p = sub.add_parser("cache", help="show or clear the numba kernel cache")
    p.add_argument("--clear", action="store_true", help="delete every cached kernel")
    p.add_argument("--warm", action="store_true", help="compile (or load) every kernel now")
    p.set_defaults(func=run)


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
        import time

        from tracer import load_scene
        from tracer.integrator import Integrator

        from ...interactive.session import warm_reprojection

        t0 = time.perf_counter()
        warm()
        scene = load_scene("cornell-glossy")  # a camera move's kernels (the reprojection, the carry)
        warm_reprojection(scene, scene.view("main"), Integrator(scene), max_bounces=4, classification="pure")
        print(f"kernels ready in {time.perf_counter() - t0:.1f} s")
    return 0
