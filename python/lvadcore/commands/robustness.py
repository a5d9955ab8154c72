"""`lvadcore robustness`: accuracy of a CNN weight file against white noise (and bias, scale) on pump flow."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

NAME = "robustness"
HELP = "score a CNN file on a cohort with white noise, bias and scale error added to the pump flow"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model", default=None, metavar="FILE", help="CNN safetensors file (default: the shipped model)"
    )
    parser.add_argument(
        "--data", required=True, metavar="DIR", help="cohort directory of patients unseen in training"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="writes robustness.{csv,json,md,png}")
    parser.add_argument(
        "--noise",
        default="0,0.1,0.2,0.38,0.5,1.0,1.6",
        metavar="SD,SD,...",
        help="white-noise SDs on pump flow, L/min (0,0.1,0.2,0.38,0.5,1.0,1.6)",
    )
    parser.add_argument("--bias", type=float, default=0.0, metavar="L/MIN", help="flow offset added (0)")
    parser.add_argument("--scale", type=float, default=1.0, help="flow scale factor (1)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (0)")
    parser.add_argument(
        "--smooth",
        type=int,
        default=1,
        metavar="K",
        help="centred moving average of K samples on the impaired flow before the CNN (1: off)",
    )
    parser.add_argument(
        "--calibration",
        default=None,
        metavar="FILE.json",
        help="conformal calibration: adds the interval coverage at each noise level",
    )
    parser.add_argument(
        "--t-pump-on", type=float, default=25.0, metavar="S", help="windows start at or after (25 s)"
    )
    parser.add_argument("--no-plot", action="store_true", help="skip robustness.png")
    parser.add_argument("--json", action="store_true", help="print the rows as one JSON object")


def run(args: argparse.Namespace) -> int:
    from lvadcore.commands._common import check_out_dir
    from lvadcore.conformal import Calibration
    from lvadcore.export import DEFAULT_MODEL
    from lvadcore.robustness import parse_levels, run_robustness
    from lvadcore.windows import WindowSettings

    check_out_dir(args.out)
    model = Path(args.model) if args.model else DEFAULT_MODEL
    cal = Calibration.load(args.calibration) if args.calibration else None
    res = run_robustness(
        model,
        args.data,
        args.out,
        parse_levels(args.noise),
        bias=args.bias,
        scale=args.scale,
        seed=args.seed,
        settings=WindowSettings(t_pump_on=args.t_pump_on),
        make_plot=not args.no_plot,
        calibration=cal,
        smooth=args.smooth,
    )
    if args.json:
        print(json.dumps(res.to_dict()))
    else:
        print(f"{model} on {args.data}: {res.meta['windows']} windows of {res.meta['patients']} patients")
        print(res.markdown(), end="")
        print(f"wrote {Path(args.out) / 'robustness.csv'} (.json, .md, .png)")
    return 0
