"""`pic metric`: indicators, r2, importances (with sensitivities) and predicted quality of a view.

Two forms: ``--scene S [--view V]`` computes the indicators from the view's
G-buffer (every view when --view is left out); ``--x-d X --x-hg X --x-lg X``
evaluates the model on given indicator values without any scene.  ``--bench``
times indicators + importances on a synthetic 512x512 G-buffer.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from ...errors import UsageError
from ..scene_args import parse_resolution


def register(sub) -> None:
    p = sub.add_parser("metric", help="evaluate the perceptual metric for a view or given indicators",
                       description="Print a view's indicators, estimated r2, importances of ID/IG/IS (and "
                       "their sensitivity d a_j / d x_k), and the predicted quality of the eight composites "
                       "and gold.")
    p.add_argument("--scene", help="scene name in assets/scenes or a scene file")
    p.add_argument("--view", action="append", default=None, metavar="V",
                   help="view name (repeatable; default: every view of the scene)")
    p.add_argument("--res", default=None, help="G-buffer resolution WxH (default: the view's)")
    p.add_argument("--x-d", dest="x_d", type=float, help="diffuse indicator (no scene)")
    p.add_argument("--x-hg", dest="x_hg", type=float, help="high-gloss indicator (no scene)")
    p.add_argument("--x-lg", dest="x_lg", type=float, help="low-gloss indicator (no scene)")
    p.add_argument("--x-s", dest="x_s", type=float, default=None,
                   help="specular indicator (default 1 - x_d - x_hg - x_lg)")
    p.add_argument("--params", default=None,
                   help="parameter set: office, kitchen or a .toml file, relative to the working directory "
                   "(default: the set the scene file names, a path there being relative to the scene file; "
                   "else office)")
    p.add_argument("--indicator", choices=("image", "pixel", "counts"), default=None,
                   help="indicator definition (default: the parameter set's, image reflectivities eq 5)")
    p.add_argument("--a-i", dest="a_i", type=float, default=0.0,
                   help="the view's intercept a_i in eq 14 (default 0: quality relative to D)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--indicators-csv", dest="indicators_csv", type=Path, default=None,
                   help="also write view,x_d,x_hg,x_lg,x_s rows (the input of pic calibrate)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --indicators-csv file even if pic did not write it")
    p.add_argument("--bench", action="store_true",
                   help="time indicators + importances for a synthetic G-buffer and exit")
    p.add_argument("--size", type=int, default=512, help="--bench G-buffer size (default 512)")
    p.add_argument("--repeats", type=int, default=200, help="--bench repetitions (default 200)")
    p.set_defaults(func=run)


def scene_params(scene, override):
    """The parameter set to use for ``scene``.

    ``override`` (``--params`` on the command line) is a shipped name or a path taken
    as given, i.e. relative to the working directory.  Only a path written inside the
    scene file (its ``metric`` field) is taken relative to the scene file's folder.
    """
    from metric import load_params

    if override:
        return load_params(override)
    name = getattr(scene, "metric_params", None) or "office"
    text = str(name)
    if (text.endswith(".toml") or "/" in text) and getattr(scene, "path", None) is not None:
        candidate = Path(text)
        if not candidate.is_absolute():
            candidate = Path(scene.path).parent / candidate
        return load_params(candidate)
    return load_params(name)


def scene_indicators(scene, view_names, resolution, method):
    """name -> Indicators for the scene's views, from their G-buffers."""
    from tracer.render import render_gbuffer

    from metric import gbuffer_indicators

    names = view_names or list(scene.views)
    if not names:
        raise UsageError(f"--scene {scene.name}: the scene has no views")
    out = {}
    for name in names:
        view = scene.view(name)
        gb = render_gbuffer(scene, view, resolution=resolution)
        out[name] = gbuffer_indicators(gb, method=method)
    return out


def indicators_csv_text(indicators: dict, command: str) -> str:
    """The indicators CSV pic writes: a signature comment line, then view,x_d,x_hg,x_lg,x_s rows
    (read back by ``metric.calibration.read_indicators_csv``, which skips the comment)."""
    import csv
    import io

    from ...files.outputs import signature_line

    buf = io.StringIO()
    buf.write(signature_line(command) + "\n")
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["view", "x_d", "x_hg", "x_lg", "x_s"])
    for v, x in indicators.items():
        writer.writerow([v, repr(float(x.x_d)), repr(float(x.x_hg)), repr(float(x.x_lg)), repr(float(x.x_s))])
    return buf.getvalue()


def relay_metric_warnings(command: str):
    """Context manager: print each MetricWarning raised inside as one ``pic CMD: warning:`` line
    when the block succeeds (an error stays the only line); the list of messages is the value
    bound by ``as``."""
    import contextlib
    import warnings

    from metric.errors import MetricWarning

    @contextlib.contextmanager
    def relay():
        messages: list[str] = []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MetricWarning)
            yield messages
        for w in caught:
            if issubclass(w.category, MetricWarning):
                messages.append(str(w.message))
                print(f"pic {command}: warning: {w.message}", file=sys.stderr)
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)

    return relay()


def format_table(view: str, result, a_i: float = 0.0, h=None) -> str:
    """The readout of one view; ``h`` the H result of a set with an H row (metric.evaluate_h):
    its line, and gold's quality with a_H (gold is the only composite with the hybrid paths)."""
    from metric.model import INDIRECT_COMPONENTS

    x = result.indicators
    lines = [
        f"view {view}   params {result.params}",
        f"  indicators  x_d {x.x_d:.6f}  x_hg {x.x_hg:.6f}  x_lg {x.x_lg:.6f}  x_s {x.x_s:.6f}"
        + ("  (empty view: fallback)" if x.empty else ""),
        f"  r2_hat      {result.r2:.6f}  (eq 13 before clamping: {result.r2_raw:.6f})",
        f"  {'component':<10}{'importance':>12}{'eq 12 raw':>12}{'d/dx_d':>12}{'d/dx_hg':>12}{'d/dx_lg':>12}",
    ]
    present = x.present()
    for j, comp in enumerate(INDIRECT_COMPONENTS):
        g = result.gradient
        lines.append(f"  {comp:<10}{result.importance[j]:>12.6f}{result.importance_raw[j]:>12.6f}"
                     f"{g[j, 0]:>12.4g}{g[j, 1]:>12.4g}{g[j, 2]:>12.4g}"
                     + ("" if present[j] else "  (absent: no visible lobe, importance 0)"))
    quality = result.composite_qualities(a_i)
    if h is not None:
        g = h.gradient
        lines.append(f"  {'H':<10}{h.importance:>12.6f}{h.raw:>12.6f}{g[0]:>12.4g}{g[1]:>12.4g}{g[2]:>12.4g}"
                     + ("" if h.present else "  (absent: no indirect component, importance 0)"))
        quality["gold"] = quality["gold"] + h.importance
    lines.append(f"  quality     (a_i {a_i:g})  " + "  ".join(f"{k} {v:.4f}" for k, v in quality.items()))
    lines.append("  flags       " + (", ".join(result.flags) if result.flags else "none")
                 + ("   EXTRAPOLATED" if result.extrapolated else ""))
    return "\n".join(lines)


FLOAT_FLAGS = (("x_d", "--x-d"), ("x_hg", "--x-hg"), ("x_lg", "--x-lg"), ("x_s", "--x-s"), ("a_i", "--a-i"))


def check_finite_flags(args, flags=FLOAT_FLAGS) -> None:
    """Refuse NaN and infinities on the float flags (argparse's float() accepts them)."""
    import math

    for dest, flag in flags:
        value = getattr(args, dest, None)
        if value is not None and not math.isfinite(value):
            raise UsageError(f"{flag}: must be a finite number, got {value!r}")


def _file_inputs(args) -> list:
    """(flag, path) of the files pic metric reads (an output file is never one of them)."""
    return [(flag, Path(v)) for flag, v in (("--scene", args.scene), ("--params", args.params)) if v]


def run(args) -> int:
    from metric import Indicators, evaluate, load_params
    from metric.bench import bench_metric

    from ...files.outputs import check_output_file, write_output_file

    check_finite_flags(args)
    if args.indicators_csv is not None:  # before any work
        check_output_file(args.indicators_csv, flag="--indicators-csv", force=args.force,
                          inputs=_file_inputs(args))

    if args.bench:
        if args.size < 1 or args.repeats < 1:
            raise UsageError("--size and --repeats must be positive")
        timing = bench_metric(args.size, repeats=args.repeats, params=args.params or "office")
        if args.json:
            print(json.dumps(timing, indent=2))
        else:
            print(f"indicators (eq 5) + importances (eqs 12-13), {timing['size']}x{timing['size']} G-buffer, "
                  f"{timing['repeats']} runs: median {timing['median_ms']:.3f} ms, best {timing['best_ms']:.3f} ms, "
                  f"90th percentile {timing['p90_ms']:.3f} ms")
        return 0
    given = [v is not None for v in (args.x_d, args.x_hg, args.x_lg)]
    if args.scene is not None and any(given):
        raise UsageError("give either --scene or --x-d/--x-hg/--x-lg, not both")
    if args.scene is None:
        if not all(given):
            raise UsageError("give --scene S, or all of --x-d, --x-hg and --x-lg")
        params = load_params(args.params or "office")
        indicators = {"cli": Indicators.from_values(args.x_d, args.x_hg, args.x_lg, args.x_s,
                                                    where="--x-d/--x-hg/--x-lg/--x-s")}
        scene_name = None
    else:
        from tracer import load_scene

        from ..scene_args import print_notices

        scene = load_scene(args.scene)
        print_notices(args, scene)
        params = scene_params(scene, args.params)
        indicators = scene_indicators(scene, args.view, parse_resolution(args.res),
                                      args.indicator or params.indicator)
        scene_name = scene.name
    from metric import evaluate_h

    results = {v: evaluate(x, params) for v, x in indicators.items()}
    h_results = {v: evaluate_h(x, params) for v, x in indicators.items()}  # None without an H row
    if args.indicators_csv is not None:
        write_output_file(args.indicators_csv, indicators_csv_text(indicators, "metric"),
                          flag="--indicators-csv", force=args.force, inputs=_file_inputs(args))
    if args.json:
        doc = {"written_by": "pic metric", "scene": scene_name, "params": params.name,
               "params_file": str(params.path) if params.path else None,
               "indicator": args.indicator or params.indicator,
               "views": {v: _view_dict(r, h_results[v], args.a_i) for v, r in results.items()}}
        print(json.dumps(doc, indent=2, allow_nan=False))
    else:
        print("\n".join(format_table(v, r, args.a_i, h_results[v]) for v, r in results.items()))
    return 0


def _view_dict(result, h, a_i: float) -> dict:
    """``MetricResult.as_dict`` plus, for a set with an H row, H's importance and flags and
    gold's quality with a_H."""
    out = result.as_dict(a_i)
    if h is not None:
        out["H"] = {"importance": h.importance, "raw": h.raw, "present": h.present,
                    "gradient": [float(v) for v in h.gradient], "flags": list(h.flags)}
        quality = out.get("quality")
        if isinstance(quality, dict) and "gold" in quality:
            quality["gold"] = quality["gold"] + h.importance
    return out
