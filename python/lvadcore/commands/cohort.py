"""`lvadcore cohort`: generate a virtual-patient cohort dataset (runs in parallel, resumable)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from lvadcore.commands._common import add_factor_shape_argument, check_out_dir
from lvadcore.errors import InvalidValueError
from lvadcore.generate import DESIGNS
from lvadcore.protocol import TUNINGS

if TYPE_CHECKING:
    from lvadcore.generate import Report

NAME = "cohort"
HELP = "generate a virtual-patient cohort dataset: patients x scenarios x speeds, resumable"

DESCRIPTION = """\
Generate a cohort dataset (layout: `python -c "import lvadcore.dataset; help(lvadcore.dataset)"`).

Patients: every Table I parameter of --preset is multiplied by an independent U(1-spread, 1+spread)
factor drawn from numpy.random.default_rng(--seed); the same seed gives the same cohort everywhere.
--factor-shape A draws the factors from Beta(A, A) over the same range instead (A = 1: the uniform).

Protocols (times configurable with --t-*):
  training  pump off 0..t_pump_on, then a constant speed (each of --speeds), scenario at t_scenario,
            end at t_end: patients x scenarios x speeds runs (the paper's CNN training set);
            with --design single, one scenario x speed condition per patient (patients runs).
  paper     pump off 0..t_pump_on, constant speed tuned per patient so that CO is 4-6 L/min and MAP
            70-90 mmHg (closest to 5 L/min, 80 mmHg; nearest to the box and flagged when none
            qualifies), controller slot from t_control (constant speed for now), scenario at
            t_scenario, end at t_end: patients x scenarios runs; --speeds is ignored. Under
            --tuning clinical (the default) only patients with a speed inside the box whose preload
            is 3-15 mmHg are admitted, tuned among those speeds; the other draws are replaced by the
            next draws of the seed (the manifest's cohort.screening records them). --tuning paper:
            every draw kept, tuned by CO and MAP alone.

Scenarios: rising_pvr, falling_pvr, rising_svr, falling_svr, exercise, postural (Table II; steps,
exercise and postural first order with --tau), plus those of --scenario-file; `all` = every one.

Output DIR: manifest.json, patients.parquet, runs/run_NNNNN.nc (netCDF-4/HDF5: q_p, p_lv, p_ao, p_la,
speed at 200 Hz and the per-beat variables), runs.parquet, beats.parquet (with suction = preload < 0
and congestion = preload > 20 mmHg) and figures/. Rerunning the same command into the same DIR
resumes: finished runs are kept and only missing ones are run.

Examples:
  lvadcore cohort --patients 100 --seed 1 --speeds 2000,2600,3000,3400 --scenarios all \\
      --protocol training --out out/train-100
  lvadcore cohort --patients 30 --seed 1001 --protocol paper --out out/test-30 \\
      --disjoint-from out/train-100
"""


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    g = parser.add_argument_group("cohort")
    g.add_argument("--patients", type=int, required=True, metavar="N", help="number of patients")
    g.add_argument("--seed", type=int, required=True, help="seed of numpy.random.default_rng")
    g.add_argument("--spread", type=float, default=0.2, help="relative spread of each factor (0.2 = +/-20%%)")
    g.add_argument("--preset", default="default", help="preset the factors scale (default: default)")
    add_factor_shape_argument(g)
    g.add_argument(
        "--disjoint-from",
        metavar="DIR",
        default=None,
        help="refuse if this cohort shares the seed or a parameter vector with the dataset in DIR",
    )
    g = parser.add_argument_group("runs")
    g.add_argument("--protocol", choices=("training", "paper"), default="training", help="default: training")
    g.add_argument(
        "--tuning",
        choices=TUNINGS,
        default="clinical",
        help="paper protocol: which test patients are admitted and how their speed is tuned (default "
        "clinical; see above)",
    )
    g.add_argument(
        "--speeds",
        type=_floats,
        default=None,
        metavar="RPM,...",
        help="constant speeds of the training protocol (default 2000,2600,3000,3400)",
    )
    g.add_argument("--scenarios", default="all", metavar="NAMES", help="comma list or 'all' (default)")
    g.add_argument(
        "--design",
        choices=DESIGNS,
        default=DESIGNS[0],
        help="crossed (default, the paper's): every patient runs every scenario x speed; single: "
        "patient i runs only condition i mod C of the C scenario x speed conditions (as many runs "
        "from C times as many patients)",
    )
    g.add_argument("--scenario-file", metavar="FILE.toml", default=None, help="extra user scenarios (TOML)")
    g.add_argument(
        "--exercise-hr",
        choices=("relative", "absolute"),
        default="relative",
        help="exercise heart rate: t_c x 0.75 (relative, default) or t_c -> 0.75 s (absolute)",
    )
    g.add_argument(
        "--exercise-volume",
        choices=("mobilise", "transfer"),
        default="mobilise",
        help="exercise 500 mL: vu_sv - 500 mL (mobilise, default) or shift sv -> ra (transfer)",
    )
    g.add_argument(
        "--postural",
        choices=("withdraw", "unstressed"),
        default="withdraw",
        help="postural 300 mL: shift sa -> outside (withdraw, default) or vu_sa + 300 mL",
    )
    g.add_argument(
        "--tau", type=float, default=10.0, help="first-order time constant of exercise/postural, s"
    )
    g = parser.add_argument_group("timeline (s)")
    g.add_argument("--t-pump-on", type=float, default=25.0, help="pump switched on (default 25)")
    g.add_argument("--t-control", type=float, default=50.0, help="controller slot starts, paper (default 50)")
    g.add_argument("--t-scenario", type=float, default=70.0, help="scenario applied (default 70)")
    g.add_argument("--t-end", "--duration", dest="t_end", type=float, default=120.0, help="end (default 120)")
    g.add_argument("--dt", type=float, default=None, help="largest integration step, s (core default)")
    g = parser.add_argument_group("execution")
    g.add_argument(
        "--out", required=True, metavar="DIR", help="dataset directory (created; resumed if present)"
    )
    g.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    g.add_argument(
        "--writers",
        type=_writers,
        default="auto",
        metavar="N|auto",
        help="processes writing the run files beside the simulation (0: this one; default auto: one "
        "per thread from 200 runs on, at most 4)",
    )
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument(
        "--figures",
        dest="figures",
        action="store_true",
        default=True,
        help="write DIR/figures/*.png (default)",
    )
    g.add_argument("--no-figures", dest="figures", action="store_false", help="skip the figures")


def run(args: argparse.Namespace) -> int:
    from lvadcore import scenarios as sc
    from lvadcore.cohort import check_disjoint, make_cohort
    from lvadcore.generate import fidelity, generate
    from lvadcore.protocol import Protocol

    check_out_dir(args.out)
    interp = sc.Interpretation(args.exercise_hr, args.exercise_volume, args.postural, args.tau)
    extra = sc.load_toml(args.scenario_file) if args.scenario_file else []
    names = args.scenarios
    if args.scenario_file and names == "all":
        names = ",".join(["all", *(s.name for s in extra)])
    chosen = sc.select(names, interp, extra)
    protocol = Protocol(
        args.protocol,
        args.t_pump_on,
        args.t_control,
        args.t_scenario,
        args.t_end,
        dt=args.dt,
        tuning=args.tuning,
    )
    speeds = args.speeds if args.speeds is not None else [2000.0, 2600.0, 3000.0, 3400.0]
    if args.protocol == "paper" and args.speeds is not None:
        print(
            "lvadcore cohort: --speeds is ignored by the paper protocol (speed tuned per patient)",
            file=sys.stderr,
        )
    if args.threads is not None and args.threads < 0:
        raise InvalidValueError(
            f"invalid value for '--threads': {args.threads} (allowed: >= 0, 0 = all cores)",
            "--threads",
            str(args.threads),
            ">= 0",
        )
    if protocol.tuned and protocol.tuning == "clinical":
        from lvadcore.screening import screen

        cohort = screen(
            args.patients,
            args.seed,
            protocol,
            spread=args.spread,
            preset=args.preset,
            factor_shape=args.factor_shape,
            threads=args.threads or None,
        )[0]
    else:
        cohort = make_cohort(args.patients, args.seed, args.spread, args.preset, args.factor_shape)
    if args.disjoint_from:
        from lvadcore.dataset import open_dataset

        check_disjoint(open_dataset(args.disjoint_from).cohort(), cohort)
    report = generate(
        cohort,
        chosen,
        None if protocol.tuned else speeds,
        protocol,
        args.out,
        threads=args.threads,
        progress=not args.no_progress,
        interpretation=interp,
        command=sys.argv,
        writers=args.writers,
        design=args.design,
    )
    fig = fidelity(args.out)
    _print(report, fig, protocol.t_pump_on)
    if cohort.screening is not None:
        scr = cohort.screening
        why = ", ".join(f"{r} {n}" for r, n in scr["rejections"].items() if n) or "none"
        print(f"clinical tuning: {scr['accepted']} of {scr['drawn']} draws admitted; rejected: {why}")
    if args.figures:
        from lvadcore.cohort_plots import write_figures

        paths = write_figures(args.out)
        print(f"figures: {', '.join(str(p) for p in paths)}")
    return 0


def _print(r: Report, fig: dict[str, Any], t_pump_on: float) -> None:
    print(f"dataset {r.out_dir}: {r.planned} runs planned, {r.skipped} already there, {r.ran} run now")
    print(f"time {r.seconds:.1f} s, {r.runs_per_s:.2f} runs/s; size on disk {fig['size_bytes'] / 1e6:.1f} MB")
    if "in_box_share" in fig:
        print(
            f"tuning: {fig['in_box_share'] * 100:.1f} % of patients tuned into the CO 4-6 L/min / "
            "MAP 70-90 mmHg box"
        )
        for f in fig["flagged"]:
            print(
                f"  flagged patient {f['patient_id']}: {f['speed']:.0f} rpm, CO {f['co']:.2f} L/min, "
                f"MAP {f['map']:.1f} mmHg"
            )
    if "preload_range" in fig:
        lo, hi = fig["preload_range"]
        p1, p99 = fig["preload_p1_p99"]
        print(
            f"preload after t_pump_on + 5 s = {t_pump_on + 5:g} s: {lo:.2f} .. {hi:.2f} mmHg "
            f"(1st-99th percentile {p1:.2f} .. {p99:.2f}) over {fig['beats_after_pump_on']} beats"
        )
    print(f"hazard beats (same window): suction {fig['suction_beats']}, congestion {fig['congestion_beats']}")
    print(f"failed runs: {fig['runs_failed']}; failed patients: {fig['failed_patients'] or 'none'}")
    for pid, why in sorted(r.invalid_patients.items()):
        print(f"  invalid patient {pid}: {why}")


def _writers(value: str) -> int | str:
    from lvadcore.generate import MAX_WRITERS

    if value == "auto":
        return value
    try:
        n = int(value)
    except ValueError:
        n = -1
    if not 0 <= n <= MAX_WRITERS:
        raise argparse.ArgumentTypeError(f"invalid value {value!r} (allowed: 0 to {MAX_WRITERS}, or auto)")
    return n
