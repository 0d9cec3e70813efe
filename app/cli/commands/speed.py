"""`pic speed`: the tracer's throughput per estimator against the raw embree ceiling, or
(``--compare mitsuba``) error against time next to Mitsuba 3."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from ...errors import UsageError
from ..tracer_args import add_max_bounces_argument, add_sampler_argument, check_max_bounces

MISSING_MITSUBA = "pic speed: --compare mitsuba needs the test extra (pip install -e .[test])"
MITSUBA_VARIANTS = ("llvm_ad_rgb", "scalar_rgb")  # the first is the default


def register(sub) -> None:
    p = sub.add_parser("speed", help="benchmark paths/s and rays/s per component vs raw embree, "
                       "or against Mitsuba 3 at equal time (--compare mitsuba)",
                       description="Benchmark: paths/s and rays/s per estimator at each resolution, for "
                       "both loops of the integrator (megakernel, the default, and wavefront, whose "
                       "per-stage clock gives the share of time per stage), and the raw Embree rate on the "
                       "very same rays in the megakernel's order (the ceiling), with the ratio, and on "
                       "them batched by kind. "
                       "Medians of --repeats runs; kernels are warmed first. With --compare mitsuba: "
                       "pic's gold (and its full tracer) and Mitsuba 3's path tracer (llvm_ad_rgb, or "
                       "--mitsuba-variant scalar_rgb) render "
                       "the same scene for the same wall-clock time (--seconds), scored against a cached "
                       "converged reference with its own noise subtracted: relMSE, HDR-FLIP, samples/s, "
                       "and the equal-time efficiency 1/(relMSE x seconds) as a ratio to Mitsuba's. "
                       "With --baseline REV: this checkout's tracer against the tracer of git revision REV, "
                       "both in one process and traced alternately (--pairs pairs of --spp passes), as the "
                       "median ratio of their paths/s per pair: a few percent stand out of a shared "
                       "machine's drift that way.")
    p.add_argument("--scenes", default=None,
                   help="comma-separated scenes (default cornell,office; with --compare cornell,cornell-glossy, "
                   "where cornell-glossy's Phong block becomes GGX alpha 0.2: Mitsuba has no Phong)")
    p.add_argument("--res", default=None,
                   help="comma-separated resolutions (default 256x256,512x512; with --compare 256x256)")
    p.add_argument("--spp", type=int, default=None, help="passes per timed run (default 4)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per row; the median is reported")
    p.add_argument("--estimators", default=None,
                   help="subset of D,ID,IG,IS,full (full: the routing path tracer that renders H and "
                   "whose classes add up to gold) [default: all a scene has]")
    p.add_argument("--compare", choices=("mitsuba",), default=None,
                   help="equal-time comparison against Mitsuba 3 (needs the test extra)")
    p.add_argument("--seconds", type=float, default=4.0,
                   help="--compare: timed wall-clock seconds per render (equal for every renderer)")
    p.add_argument("--pic", default="gold,gold-separate,gold-primary,full",
                   help="--compare: pic renderers: gold (as pic render makes it: shared sampling, one "
                   "camera path per sample for every component), gold-separate (one estimator per "
                   "component, pic render --sampling separate), gold-primary (those estimators sharing "
                   "each sample's camera ray and first hit, --sampling shared-primary), full (the "
                   "routing path tracer alone)")
    add_sampler_argument(p)
    p.add_argument("--mitsuba-sampler", dest="mitsuba_sampler", default="independent",
                   choices=("independent", "ldsampler", "multijitter", "orthogonal"),
                   help="--compare: Mitsuba's sampler plugin (ldsampler: scrambled (0,2)-sequence, the "
                   "counterpart of pic's sobol) [default: independent]")
    p.add_argument("--mitsuba-variant", dest="mitsuba_variant", default=MITSUBA_VARIANTS[0],
                   choices=MITSUBA_VARIANTS,
                   help="--compare: Mitsuba's variant: llvm_ad_rgb (its vectorising JIT: many paths per "
                   "SIMD instruction, float32) or scalar_rgb (one path at a time in compiled C++, the "
                   "same structure as pic's megakernel) [default: llvm_ad_rgb]")
    p.add_argument("--reference-spp", dest="reference_spp", type=int, default=1024,
                   help="--compare: samples per pixel of the cached reference (two independent halves)")
    add_max_bounces_argument(p, "--compare: ")
    p.add_argument("--cache", type=Path, default=None,
                   help="--compare: reference cache folder [default: $PIC_CACHE_DIR or ~/.cache/pic/references]")
    p.add_argument("--baseline", default=None, metavar="REV",
                   help="compare against the tracer of this git revision of the checkout (a commit, tag or "
                   "branch), in one process; it is extracted once into the cache folder (--cache) and its "
                   "kernels compile there on the first run [defaults then: --scenes cornell, --res 256x256, "
                   "--estimators full, --spp 2]")
    p.add_argument("--pairs", type=int, default=11,
                   help="--baseline: alternating pairs of calls per row [default: 11]")
    p.add_argument("--json", type=Path, default=None,
                   help="also write the rows to this JSON file ({'written_by', 'rows': [...]})")
    p.add_argument("--force", action="store_true", help="replace --json even if pic did not write it")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.compare and args.baseline:
        raise UsageError("--compare and --baseline are separate benchmarks: give one of them")
    if args.compare:
        return run_compare(args)
    if args.baseline:
        return run_baseline(args)
    from tracer import load_scene
    from tracer.bvh import worker_count

    from ...measure.speed import format_rows, measure
    from ..scene_args import parse_resolution

    spp = 4 if args.spp is None else args.spp
    resolutions = [parse_resolution(r) for r in (args.res or "256x256,512x512").split(",") if r]
    if spp < 1 or args.repeats < 1:
        raise UsageError("--spp and --repeats must be >= 1")
    from tracer.estimators import ESTIMATORS

    ests = [e for e in args.estimators.split(",") if e] if args.estimators else None
    unknown = sorted(set(ests or ()) - set(ESTIMATORS))
    if unknown:
        raise UsageError(f"--estimators: unknown {', '.join(unknown)}; choose from {','.join(ESTIMATORS)}")
    import numba

    from ...files.outputs import check_output_file, write_output_file

    if args.json:
        check_output_file(args.json, flag="--json", force=args.force)

    from tracer.estimators import scene_components

    scenes = [load_scene(name) for name in (args.scenes or "cornell,office").split(",") if name]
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
            rows.extend(measure(scene, view, res, spp=spp, repeats=args.repeats, estimators=ests,
                                sampler=args.sampler))
    print(format_rows(rows))
    if args.json:
        doc = {"written_by": "pic speed", "rows": [r.as_dict() for r in rows]}
        write_output_file(args.json, json.dumps(doc, indent=2) + "\n", flag="--json", force=args.force)
    return 0


def run_baseline(args) -> int:
    """``pic speed --baseline REV``."""
    from tracer.estimators import ESTIMATORS

    from ...measure.bench import reference_cache_dir
    from ...files.outputs import check_output_file, write_output_file
    from ..scene_args import parse_resolution
    from ...measure.speed_baseline import compare, extract_baseline, format_rows, resolve_revision

    spp = 2 if args.spp is None else args.spp
    if spp < 1 or args.pairs < 1:
        raise UsageError("--spp and --pairs must be >= 1")
    resolutions = [parse_resolution(r) for r in (args.res or "256x256").split(",") if r]
    ests = [e for e in (args.estimators or "full").split(",") if e]
    unknown = sorted(set(ests) - set(ESTIMATORS))
    if unknown:
        raise UsageError(f"--estimators: unknown {', '.join(unknown)}; choose from {','.join(ESTIMATORS)}")
    from tracer import load_scene

    # Both trees load each scene from its file (a SceneError here is the usual one-line error).
    paths = [Path(load_scene(n).path).resolve() for n in (args.scenes or "cornell").split(",") if n]
    if args.json:
        check_output_file(args.json, flag="--json", force=args.force)
    sha = resolve_revision(args.baseline)
    folder = extract_baseline(sha, args.cache or reference_cache_dir())
    import numba

    print(f"threads: numba {numba.get_num_threads()}; baseline {args.baseline} = {sha[:12]} in {folder}")
    rows = compare(sha, folder, paths, resolutions, ests, spp=spp, pairs=args.pairs, sampler=args.sampler)
    print(format_rows(rows, sha))
    if args.json:
        doc = {"written_by": "pic speed", "baseline": sha, "rows": [r.as_dict() for r in rows]}
        write_output_file(args.json, json.dumps(doc, indent=2) + "\n", flag="--json", force=args.force)
    return 0


def run_compare(args) -> int:
    """``pic speed --compare mitsuba``."""
    import math

    from ..scene_args import parse_resolution
    from ...measure.speed import COMPARE_SCENES, PIC_RENDERERS

    if args.spp is not None or args.estimators:
        raise UsageError("--spp and --estimators do not apply with --compare (it renders for --seconds)")
    if args.repeats < 1 or args.reference_spp < 2:
        raise UsageError("--repeats must be >= 1 and --reference-spp >= 2")
    check_max_bounces(args)
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise UsageError(f"--seconds must be a positive number of seconds, got {args.seconds:g}")
    pic = tuple(p for p in args.pic.split(",") if p)
    bad = sorted(set(pic) - set(PIC_RENDERERS))
    if bad or not pic:
        raise UsageError(f"--pic: unknown {', '.join(bad) or '(none given)'}; "
                         f"choose from {','.join(PIC_RENDERERS)}")
    resolutions = [parse_resolution(r) for r in (args.res or "256x256").split(",") if r]
    names = [n for n in (args.scenes or ",".join(COMPARE_SCENES)).split(",") if n]
    from ...files.outputs import check_output_file, json_default, write_output_file

    if args.json:
        check_output_file(args.json, flag="--json", force=args.force)
    try:
        import mitsuba  # noqa: F401 - only whether it is installed
    except ImportError:
        print(MISSING_MITSUBA, file=sys.stderr)
        return 2
    from ...measure.mitsuba_scene import OracleUnsupported, import_mitsuba, load_compare_scene

    scenes = []
    for name in names:
        try:
            scenes.append(load_compare_scene(name))
        except OracleUnsupported as exc:
            raise UsageError(f"--scenes {name}: Mitsuba cannot render it as pic does ({exc})") from None
    try:
        mi = import_mitsuba((args.mitsuba_variant,))
    except ImportError as exc:
        raise UsageError(f"--compare mitsuba needs Mitsuba's {args.mitsuba_variant} variant ({exc})") from None
    import drjit as dr
    import numba
    from tracer.bvh import worker_count

    from ...measure.speed import compare_mitsuba, format_compare

    mi.set_log_level(mi.LogLevel.Warn)
    threads = worker_count()
    dr.set_thread_count(threads)  # Mitsuba's Dr.Jit pool on the cores pic uses
    print(f"threads: pic embree {worker_count()}, numba {numba.get_num_threads()}; mitsuba {mi.__version__} "
          f"{mi.variant()}, Dr.Jit {dr.thread_count()}")
    rows = []
    for scene in scenes:
        for res in resolutions:
            view = scene.view(None).with_resolution(*res)
            rows.extend(compare_mitsuba(scene, view, seconds=args.seconds, repeats=args.repeats,
                                        reference_spp=args.reference_spp, max_bounces=args.max_bounces,
                                        pic=pic, cache=args.cache, mi=mi,
                                        log=lambda m: print(m, flush=True), sampler=args.sampler,
                                        mitsuba_sampler=args.mitsuba_sampler))
    print(format_compare(rows))
    print(f"(T = {args.seconds:g} s per render; medians of {args.repeats} repeats; relMSE = mean over pixels and "
          "channels of (x - r)^2 / (r^2 + 0.01), the reference's own noise subtracted; ratio = efficiency / "
          "Mitsuba's; x time = time to reach Mitsuba's relMSE at T, / T)")
    if args.json:
        doc = {"written_by": "pic speed --compare mitsuba", "rows": [r.as_dict() for r in rows]}
        write_output_file(args.json, json.dumps(doc, indent=2, default=json_default) + "\n", flag="--json",
                          force=args.force)
    return 0
