"""``python -m app.viewer.warm``: compile the tracer's kernels into numba's on-disk cache, in a
process of its own.

numba's compiler holds Python's GIL for seconds at a time, so a first run that compiles in
one of the viewer's threads stalls its window (docs/viewer.md, "Measured here"). The viewer
runs this instead while it keeps drawing, then loads the cached kernels.
The kernels' types do not depend on the scene (every loader gives the same array types),
so a small shipped scene compiles what any scene needs; should one still miss, the viewer
compiles it itself, only slower to the eye.
"""
from __future__ import annotations

import argparse
import sys


def warm(policy: str, max_bounces: int, classification: str, sampler: str) -> None:
    from tracer.integrator import Integrator
    from tracer.scene_file import load_scene

    from ..interactive.session import Session, Settings, warm_reprojection

    scene = load_scene("cornell-glossy")
    view = next(iter(scene.views.values())).with_resolution(8, 8)
    integrator = Integrator(scene, max_bounces=max_bounces, classification=classification, sampler=sampler)
    settings = Settings(policy=policy, mode="fps", fps=100.0, importance="equal")
    Session(scene, view, settings, max_bounces=max_bounces, classification=classification, sampler=sampler,
            integrator=integrator).step(0.05)
    # a camera move's kernels too (the reprojection, the carry, the blend, the irradiance
    # cache): compiled in the viewer's thread, the first move with --reproject froze it
    warm_reprojection(scene, view, integrator, max_bounces=max_bounces, classification=classification)


def session_kernels_cached() -> bool | None:
    """Whether numba's cache holds the kernels a session's frames and camera moves run for the
    current source (the megakernel, or the wavefront loop's where the native BVH is missing;
    the reprojection's and the irradiance cache's); None if that cannot be told
    (``tracer.render.kernels_cached``, less the film flush)."""
    from tracer.render import kernels_cached

    loop = kernels_cached(flush=False)
    if not loop:
        return loop
    try:
        from tracer import irradiance_cache, reproject

        moves = (reproject._reproject, reproject._carry, reproject._blend, reproject._turn_factors,
                 irradiance_cache._lookup, irradiance_cache._accumulate_runs)
        return all(bool(k._cache._cache_file._load_index()) for k in moves)
    except Exception:  # noqa: BLE001 - numba internals differ between versions
        return None


def command(policy: str, max_bounces: int, classification: str, sampler: str) -> list[str]:
    """The helper process's command line."""
    return [sys.executable, "-m", "app.viewer.warm", "--policy", policy, "--max-bounces", str(max_bounces),
            "--classification", classification, "--sampler", sampler]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m app.viewer.warm", description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="perceptual")
    p.add_argument("--max-bounces", dest="max_bounces", type=int, default=4)
    p.add_argument("--classification", default="pure")
    p.add_argument("--sampler", default="sobol")
    args = p.parse_args(argv)
    warm(args.policy, args.max_bounces, args.classification, args.sampler)
    return 0


if __name__ == "__main__":
    sys.exit(main())
