"""`lvadcore simulate`: one run at constant speed from t = 0; prints the mean of the last beats."""

from __future__ import annotations

import argparse
import json
import math

from lvadcore import _core
from lvadcore.commands._common import add_patient_arguments, patient_from_args
from lvadcore.errors import InvalidValueError
from lvadcore.patient import Patient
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


def title(patient: Patient) -> str:
    """What the table is about: the preset, and the overrides when there are any (a few by name)."""
    items = list(patient.overrides.items())
    if not items:
        return f"{patient.preset} patient"
    if len(items) <= 3:
        return f"{patient.preset} patient with {', '.join(f'{k}={v:g}' for k, v in items)}"
    return f"{patient.preset} patient with {len(items)} parameters overridden"


def run(args: argparse.Namespace) -> int:
    patient = patient_from_args(args)
    if args.beats < 1:  # refused before the run, and blamed on the option that is wrong
        raise InvalidValueError(
            f"invalid value for '--beats': {args.beats} (allowed: an integer >= 1, the last complete "
            "beats to average)",
            field="--beats",
            value=str(args.beats),
            allowed=">= 1",
        )
    result = simulate(patient, speed=args.speed, duration=args.duration, dt=args.dt, scheme=args.scheme)
    n = result.beat_rows.shape[0]
    if n < args.beats:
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
        f"{title(patient)} at {args.speed:g} rpm, {result.duration:g} s; mean of the last {args.beats} beats"
    )
    width = max(len(label) for _, _, label, _ in HEADLINE)
    for key, _, label, unit in HEADLINE:
        print(f"  {label:<{width}}  {figures[key]:10.3f}  {unit}")
    return 0
