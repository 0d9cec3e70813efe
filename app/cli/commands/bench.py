"""`pic bench`: error against run time per allocation policy, and achieved frame times."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from ...errors import UsageError
from ..scene_args import add_scene_arguments, load_with_inputs, parse_resolution
from ..tracer_args import add_path_arguments, check_path_arguments, print_compile_notice

ALL_SCENES = ("office", "kitchen")
DEFAULT_POLICIES = "perceptual,paper,pooled,balanced,uniform,full,oracle"


def register(sub) -> None:
    p = sub.add_parser("bench", help="error against run time per allocation policy (and frame times)",
                       description="Render a converged reference once (cached), run each allocation policy "
                       "for the same wall-clock budget, and record at geometric checkpoints HDR-FLIP, RMSE "
                       "and relative MSE of the composite against the reference, the predicted quality, "
                       "samples and seconds per component and rays/s. Writes bench.json, bench.csv, a log-log "
                       "plot per view and a table of the time each policy needs to reach FLIP levels. "
                       "--frame-rate measures the constant-frame-rate controller instead.")
    add_scene_arguments(p, required=False)
    p.add_argument("--all", action="store_true", help="every view of office and kitchen, with a summary table")
    p.add_argument("--budget", type=float, default=4.0, help="seconds per policy run")
    p.add_argument("--policies", default=DEFAULT_POLICIES,
                   help="comma-separated policies: perceptual (with --importance), paper and pooled (perceptual "
                   "with that importance model), balanced, uniform, full, oracle; denoised: full+denoise "
                   "(the full tracer's gold denoised as one image), components+denoise (each component "
                   "denoised with its guides), perceptual+denoise")
    p.add_argument("--denoise", nargs="?", const="fast", default=None, metavar="QUALITY",
                   help="add the denoised policies (the denoiser's time counts in the clock); QUALITY fast, "
                   "balanced or high [default when given: fast]")
    p.add_argument("--repeats", type=int, default=3, help="independent runs per policy (seeds 1..R)")
    p.add_argument("--importance", default="auto",
                   help="importance model of the perceptual policy: auto (the scene's set, pooled where it "
                   "extrapolates), paper, pooled, equal or a .toml parameter file")
    p.add_argument("--fps", type=float, default=10.0,
                   help="frame rate of the sessions (frames are the unit of re-allocation)")
    p.add_argument("--reference-spp", dest="reference_spp", type=int, default=1024,
                   help="samples per pixel of the cached reference (two independent halves)")
    p.add_argument("--levels", default=None,
                   help="FLIP levels of the time-to-reach table [default: 0.4,0.3,0.2,0.15,0.1,0.07,0.05]")
    p.add_argument("--frame-rate", dest="frame_rate", default=None, metavar="FPS[,FPS]",
                   help="measure achieved frame times at these targets instead (with --res, comma-separated "
                   "resolutions allowed)")
    p.add_argument("--seconds", type=float, default=5.0, help="--frame-rate: seconds per measurement")
    p.add_argument("--camera-path", dest="camera_path", type=Path, default=None, metavar="FILE",
                   help="error along a camera path (CSV, assets/README.md) instead: each frame 1/--fps s of "
                   "tracing, scored by HDR-FLIP against a reference of its pose; policies full, full-reproject, "
                   "full-reproject-cache, perceptual (reprojection and the irradiance cache), perceptual-no-cache, "
                   "perceptual-no-reproject")
    p.add_argument("--score-every", dest="score_every", type=int, default=1, metavar="K",
                   help="--camera-path: score every K-th frame (and the last) [default: 1]")
    add_path_arguments(p)
    p.add_argument("--cache", type=Path, default=None,
                   help="reference cache folder [default: $PIC_CACHE_DIR or ~/.cache/pic/references]")
    p.add_argument("--out", type=Path, required=True,
                   help="output directory (in one pic wrote, pic's files are replaced, others kept)")
    p.add_argument("--force", action="store_true", help="replace --out as a whole even if pic did not write it")
    p.add_argument("--json", action="store_true", help="also print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _positive(value: float, flag: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"{flag} must be a positive number of seconds, got {value}")
    return value


def parse_policies(text: str) -> list[str]:
    from ...measure.bench import BENCH_POLICIES as POLICIES

    names = [p.strip() for p in text.split(",") if p.strip()]
    bad = [p for p in names if p not in POLICIES]
    if bad or not names:
        raise UsageError(f"--policies: unknown {', '.join(bad) or '(none)'} (choose from {', '.join(POLICIES)})")
    return list(dict.fromkeys(names))


def parse_levels(text: str | None) -> list[float]:
    if text is None:
        return [0.4, 0.3, 0.2, 0.15, 0.1, 0.07, 0.05]
    try:
        levels = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise UsageError(f"--levels: expected comma-separated FLIP values, got {text!r}") from None
    if not levels or not all(0 < v < 1 for v in levels):
        raise UsageError(f"--levels: FLIP levels lie in (0, 1), got {text!r}")
    return levels


def run(args) -> int:
    from ...interactive.importance import check_model
    from ...files.outputs import OutputDir
    from ...interactive.session import Settings

    _positive(args.budget, "--budget")
    _positive(args.seconds, "--seconds")
    if args.repeats < 1:
        raise UsageError(f"--repeats must be >= 1, got {args.repeats}")
    if args.reference_spp < 2:
        raise UsageError(f"--reference-spp must be >= 2, got {args.reference_spp}")
    check_path_arguments(args)
    if args.camera_path is not None:
        if args.denoise is not None:
            raise UsageError("--denoise runs the error-against-time bench of still views, not --camera-path")
        return _camera_path_run(args)
    policies = parse_policies(args.policies)
    if args.denoise is not None:
        from ...denoise import QUALITIES
        from ...measure.bench import DENOISE_POLICIES

        if args.denoise not in QUALITIES:
            raise UsageError(f"--denoise {args.denoise}: choose a quality from {', '.join(QUALITIES)}")
        if args.frame_rate is not None:
            raise UsageError("--denoise belongs to the error-against-time runs, not --frame-rate")
        policies = list(dict.fromkeys([*policies, *DENOISE_POLICIES]))
    elif any(p.endswith("+denoise") for p in policies):
        args.denoise = "fast"
    levels = parse_levels(args.levels)
    check_model(args.importance)
    Settings(fps=args.fps).validate()
    fps_targets = None
    if args.frame_rate is not None:
        try:
            fps_targets = [float(t) for t in args.frame_rate.split(",") if t.strip()]
        except ValueError:
            raise UsageError(f"--frame-rate: expected comma-separated numbers, got {args.frame_rate!r}") from None
        for f in fps_targets:
            Settings(fps=f).validate()
    resolutions = [parse_resolution(r) for r in (args.res or "128x128").split(",") if r.strip()]
    if fps_targets is None and len(resolutions) != 1:
        raise UsageError("--res: one resolution (several only with --frame-rate)")
    if args.all and args.scene:
        raise UsageError("--all runs office and kitchen; leave out --scene")
    if not args.all and not args.scene:
        raise UsageError("give --scene S (and --view V), or --all")
    views, inputs = _views(args, resolutions[0])
    if args.cache is not None:
        inputs.append(("--cache", args.cache))
    if args.importance.endswith(".toml"):
        inputs.append(("--importance", Path(args.importance)))

    with OutputDir(args.out, "bench", force=args.force, inputs=inputs) as out:
        if fps_targets is not None:
            code = _frame_rates(args, views, fps_targets, resolutions, out)
        else:
            code = _error_vs_time(args, views, policies, levels, out)
        out.commit()
    return code


def _views(args, res):
    """([(scene, view)], inputs) for --scene/--view or --all (validated before any work); inputs
    are the (flag, path) files the scenes were read from."""
    from tracer.scene_file import load_scene

    from ...files.outputs import recording_reads, scene_inputs

    if not args.all:
        import argparse

        one = argparse.Namespace(**vars(args))
        one.res = f"{res[0]}x{res[1]}"
        scene, view, inputs = load_with_inputs(one)
        return [(scene, view.with_resolution(*res))], inputs
    out, inputs = [], []
    for name in ALL_SCENES:
        with recording_reads() as opened:
            scene = load_scene(name)
        inputs += scene_inputs(scene, "--all", opened)
        for v in scene.views.values():
            out.append((scene, v.with_resolution(*res)))
    return out, inputs


class StageBar:
    """One progress bar per stage of a bench run, in wall-clock seconds or in paths.

    ``wall`` stages (a policy's repeats) count the seconds since the stage began against the
    planned seconds; a stage that runs longer (scoring, start-up) raises its total instead of
    passing it, and :meth:`close` completes the bar at the seconds it took. ``paths`` stages
    (the reference) count the paths traced of a known total. Counts never exceed the total,
    so tqdm never clamps."""

    def __init__(self, desc: str, total: float, unit: str = "s", quiet: bool = False):
        self.bar = None
        self.t0 = time.perf_counter()
        if quiet:
            return
        from tqdm import tqdm

        count = "{n:.1f}/{total:.1f} s" if unit == "s" else "{n_fmt}/{total_fmt} " + unit
        self.bar = tqdm(total=max(float(total), 1e-9), unit=unit, desc=desc, mininterval=0.5, leave=True,
                        unit_scale=unit != "s", bar_format="{l_bar}{bar}| " + count + " [{elapsed}<{remaining}]")

    def _set(self, n: float) -> None:
        bar = self.bar
        if bar is None:
            return
        if n > bar.total:
            bar.total = n
        bar.n = n
        bar.refresh()

    def wall(self) -> None:
        """Show the wall seconds since the stage began."""
        self._set(time.perf_counter() - self.t0)

    def add(self, count: float) -> None:
        """Count ``count`` more (paths), at most up to the total."""
        if self.bar is not None:
            self._set(min(self.bar.n + count, self.bar.total))

    def close(self, desc: str | None = None, *, complete: bool = True) -> None:
        """End the bar: at 100 % of what the stage took (``complete``), else where it stood."""
        bar = self.bar
        if bar is None:
            return
        if desc is not None:
            bar.set_description(desc, refresh=False)
        if complete:
            done = time.perf_counter() - self.t0 if bar.unit == "s" else bar.total
            bar.total = max(done, 1e-9)
            bar.n = bar.total
        bar.close()
        self.bar = None


def _error_vs_time(args, views, policies, levels, out) -> int:
    from tracer.integrator import Integrator

    from ...measure import bench

    rows, references = [], {}
    interrupted = False
    t_start = time.perf_counter()
    stage = None
    try:
        for scene, view in views:
            key = f"{scene.name}:{view.name}"
            n_pix = view.width * view.height
            stage = StageBar(f"{key} reference", 2 * (args.reference_spp // 2) * n_pix, unit="path",
                             quiet=args.quiet)
            ref = bench.render_reference(scene, view, spp=args.reference_spp, max_bounces=args.max_bounces,
                                         classification=args.classification, cache=args.cache,
                                         progress=stage.add)
            stage.close(f"{key} reference (cached)" if ref.cached else None)
            scorer = bench.Scorer(ref)
            references[key] = {"path": str(ref.path) if ref.path else None, "spp": ref.spp,
                               "seconds": round(ref.seconds, 2), "cached": ref.cached,
                               "own_flip": scorer.floor_flip, "scoring": scorer.backend,
                               "gl_error": scorer.gl_error}
            integ = Integrator(scene, max_bounces=args.max_bounces, classification=args.classification,
                               sampler=args.sampler)
            print_compile_notice(args)
            bench.warm_kernels(scene, view, integ, max_bounces=args.max_bounces,
                               classification=args.classification)
            view_rows = []
            try:
                for policy in policies:
                    stage = StageBar(f"{key} {policy}", args.repeats * args.budget, quiet=args.quiet)
                    for rep in range(args.repeats):
                        r = bench.run_policy(scene, view, policy, rep, args.budget, scorer, fps=args.fps,
                                             importance=args.importance, max_bounces=args.max_bounces,
                                             classification=args.classification, reference=ref,
                                             integrator=integ, on_checkpoint=lambda row, bar=stage: bar.wall(),
                                             denoise_quality=args.denoise or "fast")
                        view_rows.extend(r)
                    stage.close()
            finally:
                rows.extend(view_rows)
                scorer.close()
                if view_rows:
                    bench.plot(view_rows, policies, out.staging / f"{scene.name}-{view.name}.png",
                               f"{key} {view.width}x{view.height}, budget {args.budget:g} s, "
                               f"{args.repeats} repeats", floor=references[key]["own_flip"])
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if stage is not None:
            stage.close(complete=False)  # an interrupted stage stays where it stood
    summary = bench.summarise(rows, policies, args.budget)
    table = bench.levels_table(rows, policies, levels)
    doc = {"written_by": "pic bench", "interrupted": interrupted,
           "config": {"policies": policies, "budget": args.budget, "repeats": args.repeats, "fps": args.fps,
                      "importance": args.importance, "reference_spp": args.reference_spp,
                      "max_bounces": args.max_bounces, "classification": args.classification,
                      "sampler": args.sampler, "denoise": args.denoise,
                      "views": [f"{s.name}:{v.name}" for s, v in views],
                      "resolution": [views[0][1].width, views[0][1].height]},
           "references": references, "seconds": round(time.perf_counter() - t_start, 1),
           "summary": summary, "time_to_flip": table, "rows": rows}
    bench.write_json(out.staging / "bench.json", doc)
    (out.staging / "bench.csv").write_text(bench.rows_csv(rows), encoding="utf-8")
    text = format_summary(summary, table, policies, args.budget)
    (out.staging / "summary.txt").write_text(text + "\n", encoding="utf-8")
    print(text)
    if args.json:
        import json

        print(json.dumps({"summary": summary, "time_to_flip": table}, indent=2))
    if interrupted:
        print(f"pic bench: interrupted; {len(rows)} rows kept in {args.out}/", file=sys.stderr)
        return 130
    print(f"wrote {args.out}/ (bench.json, bench.csv, summary.txt, {len(views)} plot(s))")
    return 0


def _fmt(x, spec=".2f"):
    return "-" if x is None else format(x, spec)


def _ratio(entry: dict) -> str:
    r = entry.get("ratio_to_budget")
    if r is None:
        return "-"
    if isinstance(r, str):
        return r
    return f"{r:.2f}" + ("*" if entry.get("extrapolated") else "")


def format_summary(summary, table, policies, budget) -> str:
    lines = [f"time to reach the full tracer's FLIP at {budget:g} s, as a fraction of the budget "
             "(< 1: faster than the full tracer; * = beyond the budget, extrapolated FLIP ~ t^-a from the "
             "last two checkpoints)"]
    others = [p for p in policies if p != "full"]
    vw = max([14] + [len(v) + 2 for v in summary])
    cw = {p: max(12, len(p) + 2) for p in policies}  # each policy's column fits its name
    head = f"{'view':<{vw}}{'full FLIP':>10}" + "".join(f"{p:>{cw[p]}}" for p in others)
    lines += [head, "-" * len(head)]
    for view, e in summary.items():
        lines.append(f"{view:<{vw}}{_fmt(e.get('full_flip_at_budget'), '.4f'):>10}"
                     + "".join(f"{_ratio(e.get(p) or {}):>{cw[p]}}" for p in others))
    lines += ["", "FLIP at the budget (median over repeats)"]
    head = f"{'view':<{vw}}" + "".join(f"{p:>{cw[p]}}" for p in policies)
    lines += [head, "-" * len(head)]
    for view, e in summary.items():
        lines.append(f"{view:<{vw}}" + "".join(f"{_fmt((e.get(p) or {}).get('flip_at_budget'), '.4f'):>{cw[p]}}"
                                            for p in policies))
    lines += ["", "seconds to reach FLIP levels (median over repeats; - = not reached)"]
    pw = max([11] + [len(p) + 1 for p in policies])
    for view, per in table.items():
        levels = list(next(iter(per.values())).keys()) if per else []
        lines.append(f"{view + ':':<{pw + 2}}" + "  ".join(f"{lv:>6}" for lv in levels))
        for p, cells in per.items():
            lines.append(f"  {p:<{pw}}" + "  ".join(f"{_fmt(cells[lv]):>6}" for lv in levels))
    return "\n".join(lines)


def _camera_path_run(args) -> int:
    """``pic bench --camera-path``: checked first, then run (app.measure.camera_bench)."""
    import argparse

    from tracer.camera_path import CameraPath

    from ...files.outputs import OutputDir
    from ...interactive.importance import check_model
    from ...interactive.session import Settings
    from ...measure.camera_bench import CAMERA_POLICIES, DEFAULT_CAMERA_POLICIES

    if args.all or not args.scene:
        raise UsageError("--camera-path: give the --scene the path flies through (not --all)")
    if args.frame_rate is not None:
        raise UsageError("give one of --camera-path and --frame-rate")
    if args.score_every < 1:
        raise UsageError(f"--score-every must be >= 1, got {args.score_every}")
    names = [p.strip() for p in (args.policies if args.policies != DEFAULT_POLICIES else DEFAULT_CAMERA_POLICIES)
             .split(",") if p.strip()]
    bad = [p for p in names if p not in CAMERA_POLICIES]
    if bad or not names:
        raise UsageError(f"--policies: unknown {', '.join(bad) or '(none)'} with --camera-path "
                         f"(choose from {', '.join(CAMERA_POLICIES)})")
    policies = list(dict.fromkeys(names))
    check_model(args.importance)
    Settings(fps=args.fps).validate()
    path = CameraPath.read(args.camera_path)
    res = parse_resolution(args.res or "128x128")
    one = argparse.Namespace(**vars(args))
    one.res = f"{res[0]}x{res[1]}"
    scene, _, inputs = load_with_inputs(one)
    inputs.append(("--camera-path", args.camera_path))
    if args.cache is not None:
        inputs.append(("--cache", args.cache))
    if args.importance.endswith(".toml"):
        inputs.append(("--importance", Path(args.importance)))
    with OutputDir(args.out, "bench", force=args.force, inputs=inputs) as out:
        code = _along_path(args, scene, path, res, policies, out)
        out.commit()
    return code


def _along_path(args, scene, path, res, policies, out) -> int:
    import csv
    import io

    from tracer.integrator import Integrator

    from ...interactive.session import warm_reprojection
    from ...measure import bench, camera_bench as cb

    t_start = time.perf_counter()
    plan = cb.plan_frames(path, args.fps, res[0], res[1], args.score_every)
    refs = cb.PoseReferences(scene, spp=args.reference_spp, max_bounces=args.max_bounces,
                             classification=args.classification, cache=args.cache)
    scored = [f for f in plan if f.scored]
    stage = StageBar(f"{scene.name} references", len(scored), unit="pose", quiet=args.quiet)
    for f in scored:
        refs.gold(f.view)
        stage.add(1)
    stage.close()
    integ = Integrator(scene, max_bounces=args.max_bounces, classification=args.classification,
                       sampler=args.sampler)
    print_compile_notice(args)
    bench.warm_kernels(scene, plan[0].view, integ, max_bounces=args.max_bounces,
                       classification=args.classification)
    warm_reprojection(scene, plan[0].view, integ, max_bounces=args.max_bounces,
                      classification=args.classification)
    stops = cb.still_full_flips(scene, path, plan, args.fps, refs, max_bounces=args.max_bounces,
                                classification=args.classification, integrator=integ)
    rows = []
    interrupted = False
    try:
        # Repeat-major: each repeat runs every policy in turn, so that a machine whose speed
        # drifts (a shared host) weighs on all of them alike.
        stage = StageBar(f"{scene.name} {len(policies)} policies", args.repeats * len(policies) * path.duration,
                         quiet=args.quiet)
        for rep in range(args.repeats):
            for policy in policies:
                rows += cb.run_path(scene, plan, policy, rep, args.fps, refs, importance=args.importance,
                                    max_bounces=args.max_bounces, classification=args.classification,
                                    integrator=integ, on_frame=lambda row, bar=stage: bar.wall())
        stage.close()
    except KeyboardInterrupt:
        interrupted = True
        stage.close(complete=False)
    summary = cb.summarise(rows, policies, stops)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=cb.FRAME_FIELDS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(cb.without_nan(rows))
    (out.staging / "frames.csv").write_text(buf.getvalue(), encoding="utf-8")
    text = cb.summary_text(summary, stops, scene.name, args.fps, res)
    (out.staging / "summary.txt").write_text(text, encoding="utf-8")
    if rows:
        cb.plot(rows, policies, plan, out.staging / f"{scene.name}-path.png",
                f"{scene.name} along {args.camera_path.name}, {res[0]}x{res[1]} at {args.fps:g} fps")
    doc = {"written_by": "pic bench", "mode": "camera-path", "interrupted": interrupted,
           "config": {"camera_path": str(args.camera_path), "policies": policies, "fps": args.fps,
                      "repeats": args.repeats, "resolution": list(res), "score_every": args.score_every,
                      "reference_spp": args.reference_spp, "importance": args.importance,
                      "max_bounces": args.max_bounces, "classification": args.classification,
                      "sampler": args.sampler, "frames": len(plan), "duration": path.duration},
           "references": {"poses": refs.rendered + refs.cached, "rendered": refs.rendered, "cached": refs.cached,
                          "seconds": round(refs.seconds, 2), "spp": args.reference_spp},
           "stops": stops, "seconds": round(time.perf_counter() - t_start, 1), "summary": summary, "rows": rows}
    bench.write_json(out.staging / "bench.json", cb.without_nan(doc))
    print(text, end="")
    if args.json:
        import json

        print(json.dumps(cb.without_nan({"summary": summary, "stops": stops}), indent=2))
    if interrupted:
        print(f"pic bench: interrupted; {len(rows)} rows kept in {args.out}/", file=sys.stderr)
        return 130
    print(f"wrote {args.out}/ (bench.json, frames.csv, summary.txt, 1 plot)")
    return 0


def _frame_rates(args, views, fps_targets, resolutions, out) -> int:
    import csv
    import io

    from tracer.integrator import Integrator

    from ...measure import bench

    policy = parse_policies(args.policies)[0] if args.policies != DEFAULT_POLICIES else "perceptual"
    rows = []
    interrupted = False
    stage = None
    try:
        for scene, view in views:
            integ = Integrator(scene, max_bounces=args.max_bounces, classification=args.classification,
                               sampler=args.sampler)
            bench.warm_kernels(scene, view, integ, max_bounces=args.max_bounces,
                               classification=args.classification)
            for res in resolutions:
                for fps in fps_targets:
                    stage = StageBar(f"{scene.name}:{view.name} {res[0]}x{res[1]} {fps:g} fps", args.seconds,
                                     quiet=args.quiet)
                    rows.append(bench.frame_rate_run(scene, view.with_resolution(*res), fps=fps,
                                                     seconds=args.seconds, policy=policy,
                                                     importance=args.importance, max_bounces=args.max_bounces,
                                                     classification=args.classification, integrator=integ))
                    stage.close()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if stage is not None:
            stage.close(complete=False)
    bench.write_json(out.staging / "frame_rate.json", {"written_by": "pic bench --frame-rate",
                                                       "interrupted": interrupted, "policy": policy,
                                                       "rows": rows})
    buf = io.StringIO()
    fields = ["scene", "view", "res", "fps", "policy", "frames", "target_ms", "median_ms", "p95_ms",
              "within_10pct", "metric_ms_median"]
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()})
    (out.staging / "frame_rate.csv").write_text(buf.getvalue(), encoding="utf-8")
    head = f"{'view':<14}{'res':>9}{'target ms':>11}{'median ms':>11}{'p95 ms':>9}{'within 10%':>12}{'metric ms':>11}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['scene'] + ':' + str(r['view']):<14}{r['res']:>9}{r['target_ms']:>11.1f}{r['median_ms']:>11.1f}"
              f"{r['p95_ms']:>9.1f}{100 * r['within_10pct']:>11.0f}%{r['metric_ms_median']:>11.2f}")
    if interrupted:
        print(f"pic bench: interrupted; {len(rows)} rows kept in {args.out}/", file=sys.stderr)
        return 130
    print(f"wrote {args.out}/ (frame_rate.json, frame_rate.csv)")
    return 0
