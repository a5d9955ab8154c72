"""`lvadcore evaluate`: sensorless FFDL-MFAC on unseen patients; Tables IV-V, Fig. 4 and traces."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from lvadcore.commands._common import add_study_arguments, check_out_dir, study_from_args

if TYPE_CHECKING:
    from lvadcore.control import ControllerConfig

NAME = "evaluate"
HELP = "evaluate FFDL-MFAC with measured vs CNN-estimated preload on unseen patients (Tables IV-V, Fig. 4)"

DESCRIPTION = """\
Evaluate sensorless control (paper II-E, III-B). A fresh cohort (--patients, --seed; the seed must
differ from the CNN's training cohort, checked against --train-data or the dataset the model names)
runs the paper protocol: pump off until 25 s, a constant speed tuned to CO 4-6 L/min and MAP 70-90
mmHg, the controller from 50 s (target = mean preload of the last 5 beats), the scenario at 70 s,
end at 120 s. Per patient x scenario: FFDL-MFAC with measured preload, FFDL-MFAC with the CNN
estimate, and constant speed for contrast.

Output DIR: results.json (table4, table5, speed_difference, tracking, config, paper), table4.csv,
table5.csv (with the paper's values beside ours), runs.csv (one row per run), report.md, fig4.png
(falling SVR, patient 23 when there are >= 24 patients, else 0) and traces_<scenario>.png.

--config FILE.toml reads the study file of `lvadcore reproduce` (`lvadcore reproduce --print-config`):
its [test_cohort] (patients, seed, scenarios), [study] (preset, spread, factor_shape, threads),
[scenarios], [protocol] and [controller] replace the defaults; an option given on the command line
replaces the file's value. Its other sections (the training side) are checked and not used.

Examples:
  lvadcore evaluate --model python/lvadcore/data/default_cnn.safetensors --patients 30 --seed 1001 \\
      --out out/eval-30 --train-data out/train-100
  lvadcore evaluate --config study.toml --out out/eval-study
"""

#: Unseen patients when neither the command line nor --config says.
PATIENTS = 30


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument(
        "--train-data",
        default=None,
        metavar="DIR",
        help="training cohort directory: refuse shared seed/patients",
    )
    add_study_arguments(parser, PATIENTS)
    g = parser.add_argument_group("controller (defaults, or --config's [controller])")
    g.add_argument("--update", choices=("sample", "beat"), default=None, help="controller rate (sample)")
    g.add_argument(
        "--u-scale", type=float, default=None, metavar="X", help="rpm per unit of the law's output (10)"
    )
    g.add_argument(
        "--precision",
        choices=("f64", "f32"),
        default=None,
        help="the loop's float type (f64): f32 runs the embedded runtime's code exactly (docs/embedded.md)",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print results.json instead of the tables")


def run(args: argparse.Namespace) -> int:
    from lvadcore.evaluate import evaluate, paper_table4, paper_table5

    check_out_dir(args.out)
    study = study_from_args(args, PATIENTS)
    ev = evaluate(
        study.model,
        n_patients=study.patients,
        seed=study.seed,
        preset=study.preset,
        scenarios=study.scenarios,
        controller=controller(args, study.controller),
        protocol=study.protocol,
        threads=study.threads,
        out=args.out,
        progress=not args.no_progress,
        train_data=args.train_data,
        train_seed=study.train_seed,
        spread=study.spread,
        factor_shape=study.factor_shape,
        interpretation=study.interpretation,
        figures=not args.no_figures,
    )
    if args.json:
        print(json.dumps(ev.to_json()))
        return 0
    t4 = paper_table4(ev.table4).to_string(float_format=lambda v: f"{v:.2f}")
    print(f"Table IV (ours, paper_*):\n{t4}\n")
    t5 = paper_table5(ev.table5).to_string()
    print(f"Table V (runs with an event / event beats after t_control):\n{t5}\n")
    print(
        "mean |speed difference| (rpm): " + ", ".join(f"{k} {v:.1f}" for k, v in ev.speed_difference.items())
    )
    if ev.failures:
        print(f"{len(ev.failures)} runs failed (see runs.csv)")
    print(f"{len(ev.runs)} runs in {ev.seconds:.1f} s; results in {ev.out_dir}")
    return 0


def controller(args: argparse.Namespace, base: ControllerConfig | None) -> ControllerConfig:
    """The measured/estimated runs' controller: `base` (a study file's [controller]) or the paper's
    FFDL-MFAC, with --update, --u-scale and --precision where given."""
    from lvadcore.control import ControllerConfig

    given = (("update", args.update), ("u_scale", args.u_scale), ("precision", args.precision))
    changes = {k: v for k, v in given if v is not None}
    return (base or ControllerConfig()).with_(**changes)
