"""`pic calibrate`: refit the metric (eqs 4, 13, 12) from ranking data and per-view indicators."""
from __future__ import annotations

import json
from pathlib import Path

from ..cli import UsageError


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="fit a metric parameter set from rankings and view indicators",
                       description="Per view: regression of eq 4 on the scale values (a_i, a_ID, a_IG, a_IS, "
                       "r2). Then least-squares fits of eq 13 (c) and eq 12 (w) from the views' indicators, "
                       "with condition numbers, residuals and leave-one-out errors. Writes a parameter file "
                       "in the format of assets/metric/*.toml.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--ranks", type=Path, help="rank-order CSV (subject,set,image,rank); set = view name")
    src.add_argument("--scale", type=Path, help="scale JSON written by pic scale")
    ind = p.add_mutually_exclusive_group(required=True)
    ind.add_argument("--indicators", type=Path, help="CSV view,x_d,x_hg,x_lg[,x_s] (e.g. from pic stimuli)")
    ind.add_argument("--scene", help="compute the indicators from this scene's G-buffers")
    p.add_argument("--res", default=None, help="G-buffer resolution WxH with --scene")
    p.add_argument("--indicator", choices=("image", "pixel", "counts"), default="image",
                   help="indicator definition with --scene (default image reflectivities, eq 5)")
    p.add_argument("--method", choices=("torgerson", "ml"), default="torgerson", help="scaling with --ranks")
    p.add_argument("--exclude", action="append", default=[], metavar="VIEW",
                   help="leave a view out of the fits (repeatable; the paper drops office view 6)")
    p.add_argument("--c", dest="c_source", default="fit",
                   help="eq 13 coefficients: 'fit' (default) or a parameter set to keep them from "
                   "(office, kitchen or a .toml file; the paper uses one c for both scenes)")
    p.add_argument("--r2-for-w", dest="r2_for_w", choices=("estimated", "observed"), default="estimated",
                   help="r2 used when fitting eq 12: the eq 13 estimate (default, as in use) or the eq 4 r2")
    p.add_argument("--include-gold", dest="include_gold", action="store_true",
                   help="use gold in the eq 4 regression as D+ID+IG+IS")
    p.add_argument("--name", default="calibrated", help="name written into the parameter file")
    p.add_argument("--out", type=Path, required=True, help="parameter file to write (.toml)")
    p.add_argument("--report", type=Path, default=None, help="write the full fit report as JSON here")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of a summary")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out / --report file even if pic did not write it")
    p.set_defaults(func=run)


def _summary(report: dict, out: Path) -> str:
    lines = [f"views {', '.join(report['views'])}" + (f"  (excluded {', '.join(report['excluded'])})"
                                                       if report["excluded"] else "")]
    lines.append(f"  {'view':<8}{'a_i':>9}{'a_ID':>9}{'a_IG':>9}{'a_IS':>9}{'r2':>8}{'r2_hat':>9}")
    for v in report["views"]:
        f = report["view_fits"][v]
        r2 = "undef" if f["r2"] is None else f"{f['r2']:.3f}"
        lines.append(f"  {v:<8}{f['a_i']:>9.3f}{f['a_ID']:>9.3f}{f['a_IG']:>9.3f}{f['a_IS']:>9.3f}"
                     f"{r2:>8}{report['r2_hat'][v]:>9.3f}")
    undefined = [v for v in report["views"] if report["view_fits"][v]["r2"] is None]
    if undefined:
        lines.append(f"  r2 undefined for {', '.join(undefined)}: every scale value of the view is equal "
                     "(SS_tot = 0)")
    fits = [("eq 13", report["eq13"])] + [(f"eq 12 {c}", report["eq12"][c]) for c in ("ID", "IG", "IS")]
    for label, fit in fits:
        coef = "  ".join(f"{k} {v:.6g}" for k, v in fit["coef"].items())
        if "rank" not in fit:
            lines.append(f"  {label:<9} kept: {coef}")
            continue
        cond = "singular" if fit["condition_number"] is None else f"{fit['condition_number']:.3g}"
        lines.append(f"  {label:<9} {coef}")
        lines.append(f"  {'':<9} cond {cond}  rank {fit['rank']}  residual rms {fit['residual_rms']:.4g}  "
                     f"LOO rms {fit['loo_rms']:.4g}" + ("  (LOO underdetermined)" if fit["loo_underdetermined"] else ""))
    lines.append(f"wrote {out}")
    return "\n".join(lines)


def run(args) -> int:
    from metric import load_params
    from metric.calibration import calibrate, read_indicators_csv, read_scale_json
    from metric.params import params_to_toml
    from metric.scaling import read_ranks_csv, scale_all

    from ..outputs import check_output_file, signature_line, write_output_file
    from .metric import relay_metric_warnings

    # Outputs first: nothing is read, scaled or rendered for a run that cannot write its result.
    if args.out.suffix != ".toml":
        raise UsageError(f"--out {args.out}: should end in .toml")
    check_output_file(args.out, flag="--out", force=args.force)
    if args.report is not None:
        if args.report.resolve() == args.out.resolve():
            raise UsageError(f"--report {args.report}: is the same file as --out")
        check_output_file(args.report, flag="--report", force=args.force)
    with relay_metric_warnings("calibrate") as messages:
        if args.ranks is not None:
            results = scale_all(read_ranks_csv(args.ranks), method=args.method)
            scales = {name: dict(zip(r.items, map(float, r.values))) for name, r in results.items()}
            where = str(args.ranks)
        else:
            scales = read_scale_json(args.scale)
            where = str(args.scale)
        if args.indicators is not None:
            indicators = read_indicators_csv(args.indicators)
            ind_source = str(args.indicators)
        else:
            from tracer import load_scene

            from .metric import parse_resolution, scene_indicators

            scene = load_scene(args.scene)
            indicators = scene_indicators(scene, [v for v in scales if v in scene.views] or None,
                                          parse_resolution(args.res), args.indicator)
            ind_source = f"scene {scene.name}"
        c = None if args.c_source == "fit" else load_params(args.c_source).c
        cal = calibrate(scales, indicators, name=args.name, exclude=args.exclude, c=c, r2_for_w=args.r2_for_w,
                        include_gold=args.include_gold, indicator=args.indicator, where=where,
                        indicator_source=ind_source)
    report = {"written_by": "pic calibrate", **cal.report, "warnings": list(messages)}
    toml = params_to_toml(cal.params, comments=[
        signature_line("calibrate").removeprefix("# "),
        f"From {where} and {ind_source}.",
        "fitted_region: the box of the training views' indicators and the unclamped-r2 band.",
    ])
    report_text = json.dumps(report, indent=2, allow_nan=False) + "\n"
    write_output_file(args.out, toml, flag="--out", force=args.force)
    if args.report is not None:
        write_output_file(args.report, report_text, flag="--report", force=args.force)
    if args.json:
        print(report_text, end="")
    else:
        print(_summary(report, args.out))
    return 0
