"""`lvadcore recalibrate`: refit a CNN file's output scale and offset on a cohort's windows (no torch)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

NAME = "recalibrate"
HELP = "refit a CNN file's output as a + b x estimate on cohort windows and write the recalibrated file"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model", default=None, metavar="FILE", help="CNN safetensors file (default: the shipped model)"
    )
    parser.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="DIR",
        help="cohort directories whose windows and labels the map is fitted on: the model's training "
        "cohorts (undoes the weight decay's shrinkage) or held-out ones",
    )
    parser.add_argument("--out", required=True, metavar="FILE", help="the recalibrated file (must not exist)")
    parser.add_argument(
        "--all-windows",
        action="store_true",
        help="fit on every window, repeats included (default: the distinct windows, as training uses)",
    )
    parser.add_argument("--json", action="store_true", help="print the fit as JSON")


def run(args: argparse.Namespace) -> int:
    from lvadcore.commands._common import check_out_file, cohort_seeds
    from lvadcore.export import DEFAULT_MODEL, load_estimator
    from lvadcore.recalibration import check_out, recalibrate
    from lvadcore.windows import distinct_rows, load_cohorts

    model = Path(args.model) if args.model else DEFAULT_MODEL
    check_out_file(args.out)  # the cheap checks before the windows are read
    check_out(args.out)
    load_estimator(model)
    windows = load_cohorts(args.data)
    x, y = windows.x, windows.y
    if not args.all_windows:
        keep = distinct_rows(x, y)
        x, y = x[keep], y[keep]
    fit = recalibrate(model, x, y, args.out, data=list(args.data), cohort_seeds=cohort_seeds(list(args.data)))
    if args.json:
        print(json.dumps(fit.to_dict(), indent=1))
        return 0
    b, a = fit.before, fit.after
    print(f"{model} on {fit.n} windows of {', '.join(args.data)}:")
    print(f"  estimate' = {fit.intercept:+.4f} mmHg + {fit.slope:.5f} x estimate")
    print(f"  before: R {b['r']:.4f} RMSE {b['rmse']:.3f} bias {b['bias']:+.3f} mmHg")
    print(f"  after:  R {a['r']:.4f} RMSE {a['rmse']:.3f} bias {a['bias']:+.3f} mmHg")
    print("  bias by label band (mmHg): band, windows, before, after")
    for band in fit.bands:
        lo, hi, n = band["lo"], band["hi"], band["n"]
        print(f"    {lo:>5.0f} to {hi:<4.0f} {n:>8d} {band['bias_before']:+.3f} {band['bias_after']:+.3f}")
    print(f"written to {args.out}")
    return 0
