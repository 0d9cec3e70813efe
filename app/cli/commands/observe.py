"""`pic observe`: a machine observer ranks each view's eight composites + gold, as a subject would.

For every scene, view, material variant and subject: render the components (an independent
seed per subject), build the stimuli as ``pic stimuli`` does, score each against a
high-sample reference with FLIP, rank with the observer's Case V judgement noise.  Writes
ranks.csv (the input of ``pic scale`` / ``pic calibrate``), indicators.csv and
observations.json.  See docs/observe.md.
"""
from __future__ import annotations

import math
from pathlib import Path

from ...errors import UsageError
from ..tracer_args import add_seed_argument, check_seed

DEFAULT_RES = "96x96"
REFERENCE_FACTOR = 8


def register(sub) -> None:
    from ...observe.observer import DEFAULT_EXPOSURE, DEFAULT_NOISE, DEFAULT_OBSERVER, DEFAULT_PPD, EXPOSURES, OBSERVERS

    p = sub.add_parser("observe", help="machine-observer rankings of the eight composites + gold (ranks.csv)",
                       description="For each scene, view, material variant (index 0 = shipped materials) and "
                       "subject: render D, ID, IG, IS and H with the subject's own seed, build the eight "
                       "composites and gold equalised as pic stimuli does, score each against an independent "
                       "reference render with FLIP, and rank them (rank 1 = lowest quality) with Case V "
                       "judgement noise. Writes ranks.csv, indicators.csv and observations.json "
                       "(docs/observe.md); pic scale and pic calibrate read them.")
    p.add_argument("--scenes", nargs="+", required=True, metavar="SCENE",
                   help="scene names in assets/scenes (see `pic scenes`) or scene files")
    p.add_argument("--views", nargs="+", default=None, metavar="V",
                   help="views to use: NAME (every listed scene that has it) or SCENE:NAME "
                   "(default: every view of every scene)")
    p.add_argument("--variants", type=int, required=True, metavar="N",
                   help="material variants 0..N-1 per scene (0 = the shipped materials)")
    p.add_argument("--spp", type=int, required=True, help="samples per pixel per component of a subject's render")
    p.add_argument("--subjects", type=int, required=True, metavar="K",
                   help="subjects (independent renders and judgement noise) per set; at least 2")
    p.add_argument("--out", type=Path, required=True,
                   help="output directory: a new one, or one an earlier pic run wrote (its files replaced, "
                   "others kept)")
    p.add_argument("--res", default=DEFAULT_RES, help="resolution WxH of every render")
    p.add_argument("--reference-spp", dest="reference_spp", type=int, default=None, metavar="R",
                   help=f"samples per pixel per component of the reference render (default {REFERENCE_FACTOR} x --spp)")
    p.add_argument("--observer", default=DEFAULT_OBSERVER,
                   help=f"image-difference observer: {' or '.join(OBSERVERS)}")
    p.add_argument("--ppd", type=float, default=DEFAULT_PPD,
                   help="pixels per degree of visual angle FLIP assumes (67: FLIP's standard)")
    p.add_argument("--observer-noise", dest="observer_noise", type=float, default=DEFAULT_NOISE, metavar="SIGMA",
                   help="Case V judgement noise of each subject, in FLIP units (0: rank by FLIP exactly)")
    p.add_argument("--exposure", default=DEFAULT_EXPOSURE,
                   help=f"display exposure of a subject's stimuli: {' or '.join(EXPOSURES)} (subject: its own "
                   "gold's 99th percentile, as pic stimuli; reference: the reference gold's, which removes the "
                   "exposure noise of a low-sample gold)")
    add_seed_argument(p, "seed of the variants, renders and judgement noise")
    p.add_argument("--cache", type=Path, default=None, metavar="DIR",
                   help="cache of finished jobs (default $PIC_CACHE_DIR/observe, else ~/.cache/pic/observe)")
    p.add_argument("--no-cache", dest="no_cache", action="store_true", help="neither read nor write the cache")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="run the jobs on a dask LocalCluster of N worker processes (default: in this process)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run the jobs on an existing dask.distributed scheduler (e.g. tcp://host:8786)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out directory even if pic did not write it")
    p.add_argument("--quiet", action="store_true", help="no progress bar, notes or summary line")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    p.set_defaults(func=run)


def check_options(args):
    """Options from the flags, or a UsageError (before anything is loaded or rendered)."""
    from ...observe.observer import EXPOSURES, OBSERVERS
    from ...observe.run import Options
    from ..scene_args import parse_resolution

    if args.variants < 1:
        raise UsageError(f"--variants must be at least 1, got {args.variants}")
    if args.subjects < 2:
        raise UsageError(f"--subjects must be at least 2 (Thurstone scaling needs two subjects' rankings), "
                         f"got {args.subjects}")
    if args.spp < 1:
        raise UsageError(f"--spp must be at least 1, got {args.spp}")
    ref_spp = REFERENCE_FACTOR * args.spp if args.reference_spp is None else args.reference_spp
    if ref_spp < 1:
        raise UsageError(f"--reference-spp must be at least 1, got {ref_spp}")
    if args.observer not in OBSERVERS:
        raise UsageError(f"--observer {args.observer}: unknown observer (choose from {', '.join(OBSERVERS)})")
    if args.exposure not in EXPOSURES:
        raise UsageError(f"--exposure {args.exposure}: choose {' or '.join(EXPOSURES)}")
    if not (math.isfinite(args.ppd) and args.ppd > 0):
        raise UsageError(f"--ppd must be a positive number, got {args.ppd}")
    if not (math.isfinite(args.observer_noise) and args.observer_noise >= 0):
        raise UsageError(f"--observer-noise must be a finite number >= 0, got {args.observer_noise}")
    check_seed(args)
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.no_cache and args.cache is not None:
        raise UsageError("--cache and --no-cache: give one")
    res = parse_resolution(args.res)
    return Options(args.variants, args.subjects, args.spp, ref_spp, res, args.observer, float(args.ppd),
                   float(args.observer_noise), args.seed, args.exposure)


def scene_source(arg: str, scene) -> str:
    """How a job names its scene: a shipped scene by name (portable to any worker), a file by
    its absolute path."""
    from tracer.scene_file import SCENES

    p = Path(arg)
    if len(p.parts) == 1 and not p.suffix and (SCENES / f"{arg}.toml").is_file():
        return arg
    return str(p.resolve())


def load_scenes(args, inputs: list | None = None) -> list[tuple[str, object, list[str]]]:
    """[(source, Scene, views)] for --scenes and --views (unknown names fail here); the files
    the scenes were read from are appended to ``inputs`` as (flag, path)."""
    from tracer import load_scene

    from ...files.outputs import recording_reads, scene_inputs
    from ..scene_args import print_notices

    loaded = []
    for arg in dict.fromkeys(args.scenes):
        with recording_reads() as opened:
            scene = load_scene(arg)  # a SceneError names the shipped scenes
        if inputs is not None:
            inputs += scene_inputs(scene, "--scenes", opened)
        if any(scene.name == other.name for _, other in loaded):
            raise UsageError(f"--scenes: two scenes are named {scene.name!r}; give each scene once")
        if not scene.views:
            raise UsageError(f"--scenes {arg}: the scene has no views")
        print_notices(args, scene)
        loaded.append((arg, scene))
    by_name = {scene.name: scene for _, scene in loaded}
    by_arg = {arg: scene.name for arg, scene in loaded}
    if args.views is None:
        chosen = {scene.name: list(scene.views) for _, scene in loaded}
    else:
        chosen = {scene.name: [] for _, scene in loaded}
        for item in dict.fromkeys(args.views):
            owners = [n for n, s in by_name.items() if item in s.views]
            target, sep, view = item.rpartition(":")
            name = by_arg.get(target, target)
            if sep and target and not owners:  # SCENE:VIEW (a view named "a:b" is taken whole first)
                if name not in by_name:
                    raise UsageError(f"--views {item}: {target!r} is not one of --scenes "
                                     f"({', '.join(by_name)})")
                if view not in by_name[name].views:
                    raise UsageError(f"--views {item}: scene {name} has no view {view!r} "
                                     f"(known: {', '.join(by_name[name].views)})")
                chosen[name].append(view)
                continue
            if not owners:
                known = "; ".join(f"{n}: {', '.join(s.views)}" for n, s in by_name.items())
                raise UsageError(f"--views {item}: no scene of --scenes has a view {item!r} (views: {known})")
            for n in owners:
                chosen[n].append(item)
        empty = [n for n, v in chosen.items() if not v]
        if empty:
            raise UsageError(f"--views: none of them is a view of scene {empty[0]} (its views: "
                             f"{', '.join(by_name[empty[0]].views)}); name one, as SCENE:VIEW for one scene")
    return [(scene_source(arg, scene), scene, list(dict.fromkeys(chosen[scene.name]))) for arg, scene in loaded]


def run(args) -> int:
    import json
    import time

    t_start = time.perf_counter()
    from ...observe.jobs import JobCache, default_cache_dir
    from ...observe.run import (dumps, execute, indicators_rows, observations, plan_sets, provenance,
                               rankings, ranks_csv_text)
    from ...files.outputs import OutputDir, check_output_dir
    from .metric import indicators_csv_text

    opt = check_options(args)
    check_output_dir(args.out, flag="--out", force=args.force)
    cache_root = None
    if not args.no_cache:  # made when the first job is written; an unwritable cache only costs reruns
        cache_root = args.cache if args.cache is not None else default_cache_dir()
        if cache_root.exists() and not cache_root.is_dir():
            raise UsageError(f"--cache {cache_root}: exists and is not a directory")
    inputs = [("--cache", cache_root)] if cache_root is not None else []
    scenes = load_scenes(args, inputs)
    plans = plan_sets(scenes, opt)
    scene_views = {scene.name: views for _, scene, views in scenes}
    with OutputDir(args.out, "observe", force=args.force, inputs=inputs) as out_dir:
        if args.workers is None and args.scheduler is None:
            from ...observe.jobs import SerialExecutor

            executor = SerialExecutor()
        else:
            from ...observe.jobs import DaskExecutor

            executor = DaskExecutor(workers=args.workers, scheduler=args.scheduler)
        try:
            stats = execute(plans, executor, JobCache(cache_root), opt, progress=not args.quiet,
                            loaded_scenes={src: scene for src, scene, _ in scenes})
        finally:
            executor.close()
        ranks = rankings(plans, opt)
        doc = observations(plans, ranks, opt, provenance(scene_views, opt))
        tmp = out_dir.staging
        (tmp / "ranks.csv").write_text(ranks_csv_text(ranks), encoding="utf-8")
        (tmp / "indicators.csv").write_text(indicators_csv_text(indicators_rows(plans), "observe"),
                                            encoding="utf-8")
        (tmp / "observations.json").write_text(dumps(doc), encoding="utf-8")
        run_info = stats.as_dict()
        run_info["cache"] = None if cache_root is None else str(cache_root)
        run_info["wall_seconds"] = time.perf_counter() - t_start
        out = out_dir.commit({"run": run_info})
    summary = {"written_by": "pic observe", "out": str(out), "files": ["ranks.csv", "indicators.csv",
                                                                       "observations.json"],
               "sets": len(plans), "subjects": opt.subjects, "run": run_info}
    if args.json:
        print(json.dumps(summary, indent=2))
    elif not args.quiet:
        print(f"observed {len(plans)} sets x {opt.subjects} subjects ({', '.join(scene_views)}): "
              f"{stats.renders} renders + {stats.renders_cached} cached, {stats.judgements} judgements + "
              f"{stats.judgements_cached} cached in {run_info['wall_seconds']:.1f} s ({stats.executor}); wrote {out}/")
    return 0
