"""Argument helpers shared by the subcommands: the patient options, `--set name=value`, the paper
protocol's times and tuning, the cohorts' factor shape."""

from __future__ import annotations

import argparse

from lvadcore.errors import FormatError, InvalidValueError
from lvadcore.patient import Patient
from lvadcore.protocol import TUNINGS, Protocol


def add_patient_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default=None, help="preset name (default: 'default', or the file's)")
    parser.add_argument("--patient", metavar="FILE.toml", default=None, help="patient TOML file")
    parser.add_argument(
        "--set",
        dest="overrides",
        metavar="NAME=VALUE",
        action="append",
        default=[],
        help="override one parameter (repeatable), e.g. --set e_es_lvf=0.71",
    )


def add_factor_shape_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """`--factor-shape A` of the cohort draws (`lvadcore.cohort.make_cohort`'s `factor_shape`)."""
    parser.add_argument(
        "--factor-shape",
        type=float,
        default=1.0,
        metavar="A",
        help="factors from Beta(A, A) over the same range (1, the default: uniform; docs/model.md)",
    )


def add_protocol_arguments(parser: argparse.ArgumentParser) -> None:
    """The paper protocol's times and `--tuning clinical|paper` (lvadcore.protocol, lvadcore.screening)."""
    g = parser.add_argument_group("protocol (times in s; defaults are the paper's)")
    for name, default in (("t-pump-on", 25.0), ("t-control", 50.0), ("t-scenario", 70.0), ("t-end", 120.0)):
        g.add_argument(f"--{name}", type=float, default=default, metavar="S", help=f"({default:g})")
    g.add_argument(
        "--tuning",
        choices=TUNINGS,
        default="clinical",
        help="how test patients start: 'clinical' (default) admits only patients with a speed inside "
        "the CO/MAP box whose preload is 3-15 mmHg, tuned among those speeds, and replaces the other "
        "draws by further draws of the seed; 'paper' is the printed rule (CO/MAP box alone, every draw "
        "kept; docs/model.md, assumption 23)",
    )


def protocol_from_args(args: argparse.Namespace) -> Protocol:
    """The paper protocol of `add_protocol_arguments`' options."""
    return Protocol(
        kind="paper",
        t_pump_on=args.t_pump_on,
        t_control=args.t_control,
        t_scenario=args.t_scenario,
        t_end=args.t_end,
        tuning=args.tuning,
    )


def parse_set(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise InvalidValueError(
                f"invalid value for '--set': {item!r} (allowed: NAME=VALUE, e.g. e_es_lvf=0.71)",
                field="--set",
                value=item,
                allowed="NAME=VALUE",
            )
        try:
            out[name] = float(text)
        except ValueError:
            raise InvalidValueError(
                f"invalid value for {name!r}: {text.strip()!r} is not a number (allowed: a real number)",
                field=name,
                value=text,
                allowed="a real number",
            ) from None
    return out


def patient_from_args(args: argparse.Namespace) -> Patient:
    """The file's patient (or the default one), then --preset, then each --set."""
    patient = Patient.from_toml(args.patient) if args.patient else Patient()
    if args.preset is not None:
        patient = Patient(args.preset, patient.overrides)
    return patient.with_overrides(**parse_set(args.overrides))


def cohort_seeds(data: list[str]) -> list[int]:
    """The cohort seed each cohort directory's manifest records (those that record one)."""
    from lvadcore.dataset import Dataset

    seeds = []
    for d in data:
        try:
            seed = Dataset(d).manifest["config"]["cohort"]["seed"]
        except (FormatError, KeyError, TypeError):
            continue
        if isinstance(seed, int) and not isinstance(seed, bool):
            seeds.append(seed)
    return seeds
