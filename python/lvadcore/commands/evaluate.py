"""`lvadcore evaluate`: sensorless FFDL-MFAC on unseen patients; Tables IV-V, Fig. 4 and traces."""

from __future__ import annotations

import argparse
import json

from lvadcore.commands._common import add_factor_shape_argument, add_protocol_arguments, protocol_from_args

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

Example:
  lvadcore evaluate --model python/lvadcore/data/default_cnn.safetensors --patients 30 --seed 1001 \\
      --out out/eval-30 --train-data out/train-100
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument(
        "--model",
        default=None,
        metavar="FILE",
        help="CNN weight file (default: the one shipped with lvadcore)",
    )
    parser.add_argument("--patients", type=int, default=30, metavar="N", help="unseen patients (30)")
    parser.add_argument("--seed", type=int, default=1001, help="cohort seed, not the training one (1001)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--threads", type=int, default=0, metavar="N", help="worker threads (0 = every core)")
    parser.add_argument(
        "--update", choices=("sample", "beat"), default="sample", help="controller rate (sample)"
    )
    parser.add_argument(
        "--u-scale", type=float, default=None, metavar="X", help="rpm per unit of the law's output (10)"
    )
    parser.add_argument("--scenarios", default="all", metavar="NAMES", help="comma list or 'all' (default)")
    parser.add_argument(
        "--train-data",
        default=None,
        metavar="DIR",
        help="training cohort directory: refuse shared seed/patients",
    )
    parser.add_argument("--preset", default="default", help="preset the cohort scales (default)")
    parser.add_argument("--spread", type=float, default=0.2, help="relative spread of each factor (0.2)")
    add_factor_shape_argument(parser)
    add_protocol_arguments(parser)
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print results.json instead of the tables")


def run(args: argparse.Namespace) -> int:
    from lvadcore._core import DEFAULT_U_SCALE
    from lvadcore.control import ControllerConfig
    from lvadcore.evaluate import evaluate, paper_table4, paper_table5

    controller = ControllerConfig(
        update=args.update, u_scale=DEFAULT_U_SCALE if args.u_scale is None else args.u_scale
    )
    protocol = protocol_from_args(args)
    ev = evaluate(
        args.model,
        n_patients=args.patients,
        seed=args.seed,
        preset=args.preset,
        scenarios=args.scenarios,
        controller=controller,
        protocol=protocol,
        threads=args.threads,
        out=args.out,
        progress=not args.no_progress,
        train_data=args.train_data,
        spread=args.spread,
        factor_shape=args.factor_shape,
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
