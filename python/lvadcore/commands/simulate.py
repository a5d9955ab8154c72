"""`lvadcore simulate`: one run at constant speed from t = 0; prints the mean of the last beats."""

from __future__ import annotations

import argparse
import json
import math

from lvadcore import _core
from lvadcore.commands._common import add_patient_arguments, patient_from_args
from lvadcore.errors import InvalidValueError
from lvadcore.result import HEADLINE
from lvadcore.simulate import simulate

NAME = "simulate"
HELP = "simulate one patient at constant pump speed and print the mean of the last beats"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_patient_arguments(parser)
    parser.add_argument("--speed", type=float, required=True, metavar="RPM", help="pump speed, 0 = off")
    parser.add_argument("--duration", type=float, default=30.0, metavar="SECONDS", help="default 30")
    parser.add_argument("--dt", type=float, default=None, metavar="SECONDS", help="largest integration step")
    parser.add_argument(
        "--scheme",
        default=_core.DEFAULT_SCHEME,
        choices=["etd4", "rk4", "heun", "euler"],
        help="integration scheme (default etd4: exponential RK4; docs/model.md compares them)",
    )
    parser.add_argument("--beats", type=int, default=5, metavar="N", help="average the last N beats (5)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def run(args: argparse.Namespace) -> int:
    patient = patient_from_args(args)
    result = simulate(patient, speed=args.speed, duration=args.duration, dt=args.dt, scheme=args.scheme)
    n = result.beat_rows.shape[0]
    if args.beats < 1 or n < args.beats:
        raise InvalidValueError(
            f"invalid value for '--duration': {args.duration:g} s gives {n} complete beats "
            f"(allowed: long enough for --beats {args.beats}, 1 <= --beats <= complete beats)",
            field="--duration",
            value=f"{args.duration:g}",
            allowed=f">= {args.beats} complete beats",
        )
    figures = result.headline(last=args.beats)
    if args.json:
        doc: dict[str, object] = {k: (v if math.isfinite(v) else None) for k, v in figures.items()}
        doc.update(
            preset=patient.preset,
            overrides=dict(patient.overrides),
            duration_s=result.duration,
            beats_averaged=args.beats,
            step_s=result.h,
        )
        print(json.dumps(doc))
        return 0
    print(
        f"{patient.preset} patient at {args.speed:g} rpm, {result.duration:g} s; "
        f"mean of the last {args.beats} beats"
    )
    width = max(len(label) for _, _, label, _ in HEADLINE)
    for key, _, label, unit in HEADLINE:
        print(f"  {label:<{width}}  {figures[key]:10.3f}  {unit}")
    return 0
