"""`pic scale`: Thurstonian (Case V) interval scales per image set from ranking data."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from ...errors import UsageError


def register(sub) -> None:
    p = sub.add_parser("scale", help="Thurstone Case V scale values per image set from ranks or a pair matrix",
                       description="Scale rank orders (CSV subject,set,image,rank; rank 1 = lowest quality) or "
                       "a paired-comparison proportion matrix (CSV; header row of item names; entry [row, col] "
                       "= proportion preferring the column item) to an interval scale per set, lowest value 0. "
                       "Writes JSON (the input of pic calibrate).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--ranks", type=Path, help="rank-order CSV")
    src.add_argument("--matrix", type=Path, help="paired-comparison proportion matrix CSV (one set)")
    p.add_argument("--judgements", type=int, default=None,
                   help="judgements per pair behind --matrix (needed when a proportion is 0 or 1)")
    p.add_argument("--set-name", dest="set_name", default=None, help="set name for --matrix (default: file stem)")
    p.add_argument("--method", choices=("torgerson", "ml"), default="torgerson",
                   help="torgerson: z of proportions clipped at 1/(2N), least squares (default); "
                   "ml: maximum likelihood with a weak prior")
    p.add_argument("--out", type=Path, default=None, help="write the JSON here (default: stdout)")
    p.add_argument("--force", action="store_true", help="replace an existing --out file even if pic did not write it")
    p.set_defaults(func=run)


def run(args) -> int:
    from metric.scaling import read_matrix_csv, read_ranks_csv, scale_all, scale_report

    from ...files.outputs import check_output_file, write_output_file
    from .metric import relay_metric_warnings

    if args.judgements is not None and args.matrix is None:
        raise UsageError("--judgements goes with --matrix")
    inputs = [("--ranks", args.ranks), ("--matrix", args.matrix)]
    if args.out is not None:  # before any work
        check_output_file(args.out, flag="--out", force=args.force, inputs=inputs)
    with relay_metric_warnings("scale"):
        if args.ranks is not None:
            sets = read_ranks_csv(args.ranks)
        else:
            counts = read_matrix_csv(args.matrix, judgements=args.judgements, name=args.set_name)
            sets = {counts.name: counts}
        report = {"written_by": "pic scale", **scale_report(scale_all(sets, method=args.method))}
    report["source"] = str(args.ranks or args.matrix)
    text = json.dumps(report, indent=2, allow_nan=False) + "\n"
    if args.out is None:
        sys.stdout.write(text)
        return 0
    write_output_file(args.out, text, flag="--out", force=args.force, inputs=inputs)
    for name, entry in report["sets"].items():
        values = ", ".join(f"{k} {v:.3f}" for k, v in sorted(entry["scale"].items(), key=lambda kv: kv[1]))
        print(f"set {name}: {values}  (rms proportion error {entry['fit']['rms_proportion_error']:.4f})")
    print(f"wrote {args.out}")
    return 0
