"""`lvadcore conformal`: split conformal prediction intervals of a CNN weight file, with measured coverage."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "conformal"
HELP = "calibrate split conformal prediction intervals on held-out patients and measure their coverage"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model", default=None, metavar="FILE", help="CNN safetensors file (default: the shipped model)"
    )
    parser.add_argument(
        "--data", required=True, metavar="DIR", help="cohort directory of patients unseen in training"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="writes conformal.json and conformal.md")
    parser.add_argument("--alpha", type=float, default=0.1, help="miscoverage: 0.1 gives 90 %% intervals")
    parser.add_argument(
        "--method",
        default="absolute,normalised",
        metavar="M[,M]",
        help="absolute and/or normalised (locally adaptive); the first is the one saved (both)",
    )
    parser.add_argument(
        "--cal-fraction", type=float, default=0.5, help="calibration share of patients in the splits (0.5)"
    )
    parser.add_argument("--splits", type=int, default=200, help="random patient splits to repeat (200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the patient splits (0)")
    parser.add_argument(
        "--noise", type=float, default=0.0, metavar="SD", help="white noise on flow, L/min (0)"
    )
    parser.add_argument(
        "--save",
        default=None,
        metavar="FILE.json",
        help="write the calibration fitted on all patients of --data (e.g. next to the model)",
    )


def run(args: argparse.Namespace) -> int:
    from lvadcore.commands._common import check_out_dir, check_out_file
    from lvadcore.conformal import run_conformal
    from lvadcore.export import DEFAULT_MODEL

    check_out_dir(args.out)
    if args.save is not None:
        check_out_file(args.save, "--save")
    model = Path(args.model) if args.model else DEFAULT_MODEL
    methods = [m.strip() for m in args.method.split(",") if m.strip()]
    doc = run_conformal(
        model,
        args.data,
        args.out,
        alpha=args.alpha,
        methods=methods,
        cal_fraction=args.cal_fraction,
        seed=args.seed,
        splits=args.splits,
        save_calibration=args.save,
        noise_sd=args.noise,
    )
    print((Path(args.out) / "conformal.md").read_text(), end="")
    if "saved_calibration" in doc:
        sc = doc["saved_calibration"]
        print(f"calibration ({sc['method']}, q {sc['q']:.3f}) written to {sc['path']}")
    return 0
