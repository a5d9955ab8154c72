"""Argument helpers shared by the subcommands: the patient options, `--set name=value`, the paper
protocol's times and tuning, the cohorts' factor shape, and the checks that an output can be written."""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lvadcore.errors import FormatError, InvalidValueError
from lvadcore.patient import Patient
from lvadcore.protocol import TUNINGS, Protocol

if TYPE_CHECKING:
    from lvadcore.control import ControllerConfig
    from lvadcore.scenarios import Interpretation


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


def add_factor_shape_argument(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, default: float | None = 1.0, note: str = ""
) -> None:
    """`--factor-shape A` of the cohort draws (`lvadcore.cohort.make_cohort`'s `factor_shape`);
    `default` None leaves the choice to a study file (`add_study_arguments`)."""
    parser.add_argument(
        "--factor-shape",
        type=float,
        default=default,
        metavar="A",
        help=f"factors from Beta(A, A) over the same range (1, the default: uniform; docs/model.md{note})",
    )


#: The paper protocol's times of `add_protocol_arguments`: (option, Protocol field, default s).
_TIMES = (
    ("--t-pump-on", "t_pump_on", 25.0),
    ("--t-control", "t_control", 50.0),
    ("--t-scenario", "t_scenario", 70.0),
    ("--t-end", "t_end", 120.0),
)


def add_protocol_arguments(parser: argparse.ArgumentParser) -> None:
    """The paper protocol's times and `--tuning clinical|paper` (lvadcore.protocol, lvadcore.screening).
    Their defaults are None, read as the paper's values or a study file's [protocol]
    (`protocol_from_args`)."""
    g = parser.add_argument_group("protocol (times in s; defaults are the paper's, or --config's [protocol])")
    for option, _, default in _TIMES:
        g.add_argument(option, type=float, default=None, metavar="S", help=f"({default:g})")
    g.add_argument(
        "--tuning",
        choices=TUNINGS,
        default=None,
        help="how test patients start: 'clinical' (default) admits only patients with a speed inside "
        "the CO/MAP box whose preload is 3-15 mmHg, tuned among those speeds, and replaces the other "
        "draws by further draws of the seed; 'paper' is the printed rule (CO/MAP box alone, every draw "
        "kept; docs/model.md, assumption 23)",
    )


def protocol_from_args(args: argparse.Namespace, base: Protocol | None = None) -> Protocol:
    """The paper protocol `base` (default: the paper's own) with the options of
    `add_protocol_arguments` that were given."""
    proto = base if base is not None else Protocol(kind="paper")
    changes: dict[str, Any] = {field: getattr(args, field) for _, field, _ in _TIMES}
    changes["tuning"] = args.tuning
    given = {k: v for k, v in changes.items() if v is not None}
    return dataclasses.replace(proto, **given) if given else proto


def add_study_arguments(parser: argparse.ArgumentParser, patients: int) -> None:
    """The options `lvadcore evaluate` and `lvadcore faults` share: a study file (`--config`), the
    unseen cohort (`patients` is the command's default count), the CNN, threads, the scenarios and
    the paper protocol. Each defaults to None: `study_from_args` fills in the file's value, else the
    command's default."""
    parser.add_argument(
        "--config",
        metavar="FILE.toml",
        default=None,
        help="a study file as `lvadcore reproduce --config` reads: its [test_cohort], [study], "
        "[scenarios], [protocol] and [controller] set the options below; options given here win",
    )
    g = parser.add_argument_group("unseen cohort (defaults, or --config's [test_cohort] and [study])")
    g.add_argument("--patients", type=int, default=None, metavar="N", help=f"unseen patients ({patients})")
    g.add_argument("--seed", type=int, default=None, help="cohort seed, not the training one (1001)")
    g.add_argument("--scenarios", default=None, metavar="NAMES", help="comma list or 'all' (default)")
    g.add_argument("--preset", default=None, help="preset the cohort scales (default)")
    g.add_argument("--spread", type=float, default=None, help="relative spread of each factor (0.2)")
    add_factor_shape_argument(g, default=None)
    g = parser.add_argument_group("execution")
    g.add_argument("--model", default=None, metavar="FILE", help="CNN weight file (default: the shipped one)")
    g.add_argument(
        "--threads", type=int, default=None, metavar="N", help="worker threads (0, the default: every core)"
    )
    add_protocol_arguments(parser)


@dataclass(frozen=True)
class StudyArgs:
    """The settings of `add_study_arguments`' options, file values and defaults resolved."""

    patients: int
    seed: int
    scenarios: str | Sequence[str]
    preset: str
    spread: float
    factor_shape: float
    model: str | None
    threads: int
    protocol: Protocol
    #: the file's [controller] where it sets one, else None (the command's FFDL-MFAC default)
    controller: ControllerConfig | None
    #: the file's [scenarios] readings where it sets them, else None (lvadcore.scenarios' defaults)
    interpretation: Interpretation | None
    #: the training cohort's seed when the file sets [train_cohort] seed: refused as the test seed
    train_seed: int | None
    config: str | None


def study_from_args(args: argparse.Namespace, patients: int) -> StudyArgs:
    """`add_study_arguments`' options: each given option, else the `--config` file's value (only
    where the file sets it), else the command's default (`patients` unseen patients, seed 1001, all
    scenarios, the `default` preset at spread 0.2, uniform factors, every core, the paper protocol
    and FFDL-MFAC)."""
    from lvadcore import reproduce
    from lvadcore.reproduce_config import defaults, load_closed_loop

    if args.config is not None:
        cfg, given = load_closed_loop(args.config)
    else:
        cfg, given = defaults(True), set()

    def pick(option: Any, key: str, default: Any) -> Any:
        if option is not None:
            return option
        section, _, name = key.partition(".")
        return cfg[section][name] if key in given else default

    def sets(section: str) -> bool:
        return any(k.startswith(f"{section}.") for k in given)

    train_seed = cfg["train_cohort"]["seed"] if "train_cohort.seed" in given else None
    return StudyArgs(
        patients=pick(args.patients, "test_cohort.patients", patients),
        seed=pick(args.seed, "test_cohort.seed", 1001),
        scenarios=pick(args.scenarios, "test_cohort.scenarios", "all"),
        preset=pick(args.preset, "study.preset", "default"),
        spread=pick(args.spread, "study.spread", 0.2),
        factor_shape=pick(args.factor_shape, "study.factor_shape", 1.0),
        model=args.model,
        threads=pick(args.threads, "study.threads", 0),
        protocol=protocol_from_args(args, reproduce.test_protocol(cfg)),
        controller=reproduce.controller(cfg) if sets("controller") else None,
        interpretation=reproduce.interpretation(cfg) if sets("scenarios") else None,
        train_seed=train_seed,
        config=args.config,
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


def _writable_dir(start: Path) -> tuple[Path, str]:
    """The nearest existing directory at or above `start`, and why a file cannot be made in it ('' when
    it can: a temporary file is created and removed, since as root mode bits say nothing)."""
    here = start
    while not here.exists() and here != here.parent:
        here = here.parent
    if not here.is_dir():
        return here, f"{str(here)!r} is a file, not a directory"
    try:
        fd, name = tempfile.mkstemp(prefix=".lvadcore-write-test-", dir=here)
    except OSError as e:
        return here, f"no file can be created in {str(here)!r} ({e.strerror or e})"
    os.close(fd)
    os.unlink(name)
    return here, ""


def _refuse_out(field: str, path: str | os.PathLike[str], why: str, allowed: str) -> InvalidValueError:
    return InvalidValueError(
        f"invalid value for {field!r}: {str(path)!r} cannot be written: {why} (allowed: {allowed})",
        field=field,
        value=str(path),
        allowed=allowed,
    )


def check_out_dir(path: str | os.PathLike[str], field: str = "--out") -> Path:
    """`path` as a Path, or an InvalidValueError naming it when no output directory can be written
    there: an existing file, or a place (read-only, /proc, ...) where no file can be created. Checked
    before any compute; nothing is created."""
    out = Path(path)
    allowed = "a directory that can be created and written"
    if out.exists() and not out.is_dir():
        raise _refuse_out(field, out, "it is a file, not a directory", allowed)
    _, why = _writable_dir(out.absolute())
    if why:
        raise _refuse_out(field, out, why, allowed)
    return out


def check_out_file(path: str | os.PathLike[str], field: str = "--out") -> Path:
    """`path` as a Path, or an InvalidValueError naming it when no file can be written there: an
    existing directory, or a directory above it where no file can be created. Nothing is created."""
    out = Path(path)
    allowed = "a file path in a directory that can be created and written"
    if out.is_dir():
        raise _refuse_out(field, out, "it is a directory", allowed)
    _, why = _writable_dir(out.absolute().parent)
    if why:
        raise _refuse_out(field, out, why, allowed)
    return out
