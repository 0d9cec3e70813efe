"""`pic calibrate`: refit the metric (eqs 4, 13, 12) from ranking data and per-view indicators.

``--ranks``/``--scale`` with ``--indicators``/``--scene``: one experiment, least squares
(``metric.calibration``).  ``--pool DIR`` (a ``pic observe`` directory): every set of every
scene at once, ridge with leave-one-scene-out, an H row (``metric.pooled``, ``metric.ridge``); with
``--validate``, the held-out-scene rank correlations (``metric.validation``).
"""
from __future__ import annotations

import json
from pathlib import Path

from ...errors import UsageError


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="fit a metric parameter set from rankings and view indicators",
                       description="Per view: regression of eq 4 on the scale values (a_i, a_ID, a_IG, a_IS, "
                       "r2). Then least-squares fits of eq 13 (c) and eq 12 (w) from the views' indicators, "
                       "with condition numbers, residuals and leave-one-out errors. Writes a parameter file "
                       "in the format of assets/metric/*.toml. With --pool DIR: the same over every image "
                       "set of every scene of a pic observe directory at once, with ridge regularisation "
                       "chosen by leave-one-scene-out and an H row; --validate reports held-out rank "
                       "correlations.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--ranks", type=Path, help="rank-order CSV (subject,set,image,rank); set = view name")
    src.add_argument("--scale", type=Path, help="scale JSON written by pic scale")
    src.add_argument("--pool", type=Path, metavar="DIR",
                     help="pooled calibration over every set of every scene in a pic observe directory "
                     "(ranks.csv, indicators.csv, observations.json): eq 4 with an H term per set, then "
                     "ridge fits of eqs 13 and 12 (rows ID, IG, IS, H), lambda by leave-one-scene-out")
    ind = p.add_mutually_exclusive_group()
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
    p.add_argument("--name", default=None,
                   help="name written into the parameter file (default 'calibrated'; 'pooled' with --pool)")
    p.add_argument("--out", type=Path, default=None,
                   help="parameter file to write (.toml); required except with --pool --validate")
    p.add_argument("--ridge", default="auto", metavar="auto|LAMBDA",
                   help="with --pool: ridge strength on standardised columns, 'auto' (leave-one-scene-out "
                   "over a log grid) or a number >= 0 (0 = unregularised)")
    p.add_argument("--validate", action="store_true",
                   help="with --pool: per set, the rank correlation of predicted Q with the observer's order "
                   "with the set's scene held out, pooled fit beside the scene's paper set (JSON to --report, "
                   "markdown to --out-md)")
    p.add_argument("--out-md", dest="out_md", type=Path, default=None,
                   help="with --validate: write the validation tables as markdown here")
    p.add_argument("--report", type=Path, default=None, help="write the full fit report as JSON here")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of a summary")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out / --report file even if pic did not write it")
    p.set_defaults(func=run)


def _summary(report: dict, out: Path) -> str:
    from metric.model import INDIRECT_COMPONENTS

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
    fits = [("eq 13", report["eq13"])] + [(f"eq 12 {c}", report["eq12"][c]) for c in INDIRECT_COMPONENTS]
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


def _file_inputs(args) -> list:
    """(flag, path) of the files pic calibrate reads (an output file is never one of them)."""
    pool = [("--pool", Path(args.pool) / name) for name in ("ranks.csv", "indicators.csv", "observations.json")] \
        if args.pool is not None else []
    given = [("--ranks", args.ranks), ("--scale", args.scale), ("--indicators", args.indicators),
             ("--scene", args.scene), ("--c", args.c_source if args.c_source != "fit" else None)]
    return pool + [(flag, Path(v)) for flag, v in given if v is not None]


def _check_flags(args) -> None:
    """One-line usage errors for flags that belong to the other mode."""
    if args.pool is not None:
        for flag, given in (("--indicators", args.indicators is not None), ("--scene", args.scene is not None),
                            ("--exclude", bool(args.exclude)), ("--c", args.c_source != "fit"),
                            ("--include-gold", args.include_gold), ("--res", args.res is not None)):
            if given:
                raise UsageError(f"{flag}: not used with --pool (the directory holds the indicators; gold "
                                 "always enters as D+ID+IG+IS+H)")
        if args.out is None and not args.validate:
            raise UsageError("--pool: needs --out FILE.toml (or --validate)")
        if args.out_md is not None and not args.validate:
            raise UsageError("--out-md: only with --validate")
        return
    for flag, given in (("--ridge", args.ridge != "auto"), ("--validate", args.validate),
                        ("--out-md", args.out_md is not None)):
        if given:
            raise UsageError(f"{flag}: only with --pool DIR")
    if args.indicators is None and args.scene is None:
        raise UsageError("one of the arguments --indicators --scene is required (with --ranks or --scale)")
    if args.out is None:
        raise UsageError("the following arguments are required: --out")


def _parse_ridge(text: str):
    if text == "auto":
        return "auto"
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"--ridge {text}: expected 'auto' or a number >= 0") from None
    if not (value >= 0.0 and value != float("inf")):
        raise UsageError(f"--ridge {text}: expected 'auto' or a finite number >= 0")
    return value


def _command_line(args) -> str:
    """The pooled command as run (rebuilt from the parsed flags)."""
    import shlex

    parts = ["pic", "calibrate", "--pool", str(args.pool)]
    for flag, value in (("--out", args.out), ("--report", args.report), ("--out-md", args.out_md)):
        if value is not None:
            parts += [flag, str(value)]
    parts += ["--name", args.name, "--ridge", str(args.ridge), "--method", args.method,
              "--r2-for-w", args.r2_for_w]
    if args.validate:
        parts.append("--validate")
    return " ".join(shlex.quote(p) for p in parts)


def _pool_summary(report: dict, out) -> str:
    r = report["ridge"]
    lines = [f"{len(report['sets'])} sets of scenes "
             + ", ".join(f"{s} ({len(v)})" for s, v in report["scenes"].items()),
             f"  ridge lambda {r['lambda']:g} ({r['choice']}; leave-one-scene-out best {r['lambda_cv_best']:g})"]
    fits = [("eq 13", report["eq13"])] + [(f"eq 12 {c}", f) for c, f in report["eq12"].items()]
    for label, fit in fits:
        coef = "  ".join(f"{k} {v:.6g}" for k, v in fit["coef"].items())
        cond = "singular" if fit["condition_number"] is None else f"{fit['condition_number']:.3g}"
        rms = "n/a" if fit["residual_rms"] is None else f"{fit['residual_rms']:.4g}"
        lines.append(f"  {label:<9} {coef}")
        lines.append(f"  {'':<9} {fit['rows']} sets  cond {cond}  residual rms {rms}")
    loso = report["loso"]
    per_scene = "  ".join(f"{s} {'n/a' if v is None else f'{v:.4g}'}" for s, v in loso["per_scene"].items())
    total = "n/a" if loso["rms"] is None else f"{loso['rms']:.4g}"
    eq11 = "n/a" if loso["eq11_rms"] is None else f"{loso['eq11_rms']:.4g}"
    lines.append(f"  held-out importance rms (eq 12) {total}: {per_scene}   eq 11: {eq11}")
    lines.append(f"  H: {report['h']['verdict']}")
    g = report["gradients"]["max"]
    lines.append("  max |d a / d x| at the training sets: "
                 + "  ".join(f"{k} {v:.3g}" for k, v in g.items() if k not in ("max", "unclamped")))
    if out is not None:
        lines.append(f"wrote {out}")
    return "\n".join(lines)


def _validation_summary(result: dict) -> str:
    def f(v):
        return "n/a" if v is None else f"{v:.3f}"

    lines = ["held-out scene validation (Spearman rho of predicted Q with the observer's scale values)"]
    for scene, sm in result["per_scene"].items():
        lines.append(f"  {scene:<12} {sm['sets']:>3} sets  median rho pooled {f(sm['pooled']['median_rho'])}  "
                     f"paper {f(sm['paper']['median_rho'])}  undefined {sm['pooled']['undefined_rho']}/"
                     f"{sm['paper']['undefined_rho']}")
    for key, g in result["goals"].items():
        lines.append(f"  goal {key}: {g['target']}: {g['value'] if g['value'] is None else round(g['value'], 4)}"
                     f" -> {'met' if g['met'] else 'not met'}")
    return "\n".join(lines)


def run_pool(args) -> int:
    from metric.params import params_to_toml
    from metric.pool import read_pool_dir
    from metric.pooled import pooled_calibration
    from metric.validation import validate, validation_markdown

    from ...files.outputs import check_output_file, signature_line, write_output_file
    from .metric import relay_metric_warnings

    ridge = _parse_ridge(args.ridge)
    args.name = args.name or "pooled"
    outputs = [(flag, path) for flag, path in (("--out", args.out), ("--report", args.report),
                                               ("--out-md", args.out_md)) if path is not None]
    if args.out is not None and args.out.suffix != ".toml":
        raise UsageError(f"--out {args.out}: should end in .toml")
    for i, (flag, path) in enumerate(outputs):
        for other_flag, other in outputs[:i]:
            if path.resolve() == other.resolve():
                raise UsageError(f"{flag} {path}: is the same file as {other_flag}")
        check_output_file(path, flag=flag, force=args.force, inputs=_file_inputs(args))
    command = _command_line(args)
    with relay_metric_warnings("calibrate") as messages:
        data = read_pool_dir(args.pool, method=args.method)
        cal = None
        if args.out is not None or not args.validate:
            prov = data.provenance
            provenance = {
                "command": command, "observations": str(args.pool),
                "observations_written_by": data.written_by or "", "scaling": data.scaling,
                "sets": len(data.sets), "scenes": data.scenes, "r2_for_w": args.r2_for_w,
                "ridge_choice": "auto: leave-one-scene-out" if ridge == "auto" else "fixed",
                "observe": prov,
            }
            if data.observer:
                provenance["observer"] = data.observer
            cal = pooled_calibration(data, ridge_lambda=ridge, name=args.name, r2_for_w=args.r2_for_w,
                                     provenance=provenance, where=str(args.pool))
            cal.params.provenance["ridge_lambda"] = cal.lam
            cal.params.provenance["loso_rms"] = cal.report["loso"]["rms"]
        validation = validate(data, ridge_lambda=ridge, r2_for_w=args.r2_for_w, where=str(args.pool)) \
            if args.validate else None
    report = {"written_by": "pic calibrate", "command": command}
    if cal is not None:
        report["pooled"] = cal.report
    if validation is not None:
        report["validation"] = validation
    report["warnings"] = list(messages)
    report_text = json.dumps(report, indent=2, allow_nan=False) + "\n"
    texts = {}
    if args.out is not None:
        prov = data.provenance
        keys = ("observer", "scenes", "variants", "subjects", "spp", "reference_spp", "seed")
        described = ", ".join(f"{k} {len(prov[k]) if isinstance(prov[k], list) and k == 'variants' else prov[k]}"
                              for k in keys if k in prov)
        texts["--out"] = params_to_toml(cal.params, comments=[
            signature_line("calibrate").removeprefix("# "),
            f"Pooled calibration from {args.pool}: {len(data.sets)} image sets of scenes "
            f"{', '.join(data.scenes)}.",
            f"Observations: {described or 'no provenance recorded'}.",
            f"Ridge lambda {cal.lam:g} ({'leave-one-scene-out' if ridge == 'auto' else 'fixed'}; columns "
            "standardised, intercept unpenalised).",
            f"Command: {command}",
            "fitted_region: the box of the training sets' indicators and the band of their eq 13 estimates.",
            "[importance.H]: eq 12 for the hybrid paths (metric.evaluate_h); [provenance]: kept, not used.",
        ])
    if args.report is not None:
        texts["--report"] = report_text
    if args.out_md is not None:
        # The signature line (a markdown heading) lets a later run replace the file.
        texts["--out-md"] = signature_line("calibrate") + "\n\n" + validation_markdown(validation)
    for flag, path in outputs:
        write_output_file(path, texts[flag], flag=flag, force=args.force, inputs=_file_inputs(args))
    if args.json:
        print(report_text, end="")
    else:
        if cal is not None:
            print(_pool_summary(cal.report, args.out))
        if validation is not None:
            print(_validation_summary(validation))
            for flag, path in outputs:
                if flag != "--out":
                    print(f"wrote {path}")
    return 0


def run(args) -> int:
    _check_flags(args)
    if args.pool is not None:
        return run_pool(args)
    args.name = args.name or "calibrated"
    from metric import load_params
    from metric.calibration import calibrate, read_indicators_csv, read_scale_json
    from metric.params import params_to_toml
    from metric.scaling import read_ranks_csv, scale_all

    from ...files.outputs import check_output_file, signature_line, write_output_file
    from .metric import relay_metric_warnings

    # Outputs first: nothing is read, scaled or rendered for a run that cannot write its result.
    if args.out.suffix != ".toml":
        raise UsageError(f"--out {args.out}: should end in .toml")
    check_output_file(args.out, flag="--out", force=args.force, inputs=_file_inputs(args))
    if args.report is not None:
        if args.report.resolve() == args.out.resolve():
            raise UsageError(f"--report {args.report}: is the same file as --out")
        check_output_file(args.report, flag="--report", force=args.force, inputs=_file_inputs(args))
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

            from ..scene_args import parse_resolution
            from .metric import scene_indicators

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
    write_output_file(args.out, toml, flag="--out", force=args.force, inputs=_file_inputs(args))
    if args.report is not None:
        write_output_file(args.report, report_text, flag="--report", force=args.force, inputs=_file_inputs(args))
    if args.json:
        print(report_text, end="")
    else:
        print(_summary(report, args.out))
    return 0
