"""`pic speed`: the tracer's throughput per estimator against the raw embree ceiling."""
from __future__ import annotations

import json
from pathlib import Path

from ..cli import UsageError


def register(sub) -> None:
    p = sub.add_parser("speed", help="benchmark paths/s and rays/s per component vs raw embree",
                       description="Benchmark: paths/s and rays/s per estimator at each resolution, and "
                       "the raw embree rate on the very same rays (the ceiling), with the ratio. "
                       "Medians of --repeats runs; kernels are warmed first.")
    p.add_argument("--scenes", default="cornell,office", help="comma-separated scenes (default cornell,office)")
    p.add_argument("--res", default="256x256,512x512", help="comma-separated resolutions")
    p.add_argument("--spp", type=int, default=4, help="passes per timed run (default 4)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per row; the median is reported")
    p.add_argument("--estimators", default=None,
                   help="subset of D,ID,IG,IS,full (full: the routing path tracer that renders H and "
                   "whose classes add up to gold) [default: all a scene has]")
    p.add_argument("--json", type=Path, default=None,
                   help="also write the rows to this JSON file ({'written_by', 'rows': [...]})")
    p.add_argument("--force", action="store_true", help="replace --json even if pic did not write it")
    p.set_defaults(func=run)


def run(args) -> int:
    from tracer import load_scene
    from tracer.bvh import worker_count

    from ..speed import format_rows, measure
    from ..scene_args import parse_resolution

    resolutions = [parse_resolution(r) for r in args.res.split(",") if r]
    if args.spp < 1 or args.repeats < 1:
        raise UsageError("--spp and --repeats must be >= 1")
    from tracer.estimators import ESTIMATORS

    ests = [e for e in args.estimators.split(",") if e] if args.estimators else None
    unknown = sorted(set(ests or ()) - set(ESTIMATORS))
    if unknown:
        raise UsageError(f"--estimators: unknown {', '.join(unknown)}; choose from {','.join(ESTIMATORS)}")
    import numba

    from ..outputs import check_output_file, write_output_file

    if args.json:
        check_output_file(args.json, flag="--json", force=args.force)

    from tracer.estimators import scene_components

    scenes = [load_scene(name) for name in args.scenes.split(",") if name]
    for scene in scenes:
        has = set(scene_components(scene.lobes_present())) | {"full"}
        if ests and not set(ests) & has:
            raise UsageError(f"--estimators {','.join(ests)}: {scene.name} has none of them "
                             f"(it has {','.join(e for e in ESTIMATORS if e in has)})")
    print(f"threads: embree {worker_count()}, numba {numba.get_num_threads()}")
    rows = []
    for scene in scenes:
        view = scene.view(None)
        for res in resolutions:
            rows.extend(measure(scene, view, res, spp=args.spp, repeats=args.repeats, estimators=ests))
    print(format_rows(rows))
    if args.json:
        doc = {"written_by": "pic speed", "rows": [r.as_dict() for r in rows]}
        write_output_file(args.json, json.dumps(doc, indent=2) + "\n", flag="--json", force=args.force)
    return 0
