"""`lvadcore faults`: the fault campaign of the supervised sensorless loop (faults x scenarios x patients)."""

from __future__ import annotations

import argparse
import json

from lvadcore.commands._common import add_study_arguments, check_out_dir, study_from_args

NAME = "faults"
HELP = "fault campaign: sensor/estimator faults x scenarios x patients against constant speed"

DESCRIPTION = """\
Fault campaign of the sensorless FFDL-MFAC (CNN in the loop) with the safety supervisor. A fresh
cohort (--patients, --seed; not the CNN's training seed) runs the paper protocol (pump on at 25 s,
constant speed tuned to CO 4-6 L/min and MAP 70-90 mmHg, controller from 50 s, scenario at 70 s, end
at 120 s). Per patient x scenario: one constant-speed baseline and one run per fault, injected at
--onset (default t_scenario + 10 s).

Faults (--faults, comma list or 'all'): none, noise_paper (0.38 L/min), noise_hvad (max(1 L/min,
20 %)), noise_rmse (1.6 L/min), bias (+1 L/min), scale (+20 %), dropout (1 % of samples lost),
spikes, flow_stuck, estimate_offset (+8 mmHg), estimate_range (+60 mmHg, out of range),
estimate_stuck, estimate_nan.

Reported per fault and overall: speed-limit violations (samples outside 1800-4000 rpm), slew
violations (steps above the slew limit), fallback latency in beats (bound: 1 beat for instantly
detectable faults, 5 for the stuck estimate), suction and congestion time (s of beats with preload
< 0 / > 20 mmHg after t_control) against the constant-speed baselines, and whether each fault is no
worse than constant speed.

Output DIR: faults.json (summary, targets, config, every run with its mode log), summary.csv,
runs.csv, baselines.csv, report.md. Exit status 0 when every target holds, 3 when one does not.

--config FILE.toml reads the study file of `lvadcore reproduce`, as `lvadcore evaluate --config`
does: [test_cohort], [study], [scenarios], [protocol] and [controller] (the law of the CNN loop)
replace the defaults, and an option given on the command line replaces the file's value.

Example (the full campaign, 20 x 6 x 13 = 1,560 faulted runs):
  lvadcore faults --patients 20 --seed 1001 --out out/faults-20
"""

#: Unseen patients when neither the command line nor --config says.
PATIENTS = 20

#: Exit status when the campaign ran but a target failed (violations, late fallback, worse than
#: constant speed, failed runs).
EXIT_TARGET_MISSED = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--faults", default="all", metavar="LIST", help="comma list or 'all' (default)")
    add_study_arguments(parser, PATIENTS)
    parser.add_argument(
        "--onset", type=float, default=None, metavar="S", help="fault onset, s (t_scenario + 10)"
    )
    parser.add_argument(
        "--slew", type=float, default=None, metavar="RPM_S", help="supervisor slew limit, rpm/s (100)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary and targets as JSON")


def run(args: argparse.Namespace) -> int:
    from lvadcore.faults import SupervisorConfig, run_campaign

    check_out_dir(args.out)
    study = study_from_args(args, PATIENTS)
    sup = SupervisorConfig() if args.slew is None else SupervisorConfig(slew_rpm_s=args.slew)
    camp = run_campaign(
        study.patients,
        study.seed,
        faults=args.faults,
        scenarios=study.scenarios,
        model=study.model,
        protocol=study.protocol,
        onset=args.onset,
        supervisor=sup,
        threads=study.threads,
        out=args.out,
        progress=not args.no_progress,
        preset=study.preset,
        spread=study.spread,
        train_seed=study.train_seed,
        factor_shape=study.factor_shape,
        controller=study.controller,
        interpretation=study.interpretation,
    )
    if args.json:
        doc = camp.to_json()
        print(json.dumps({k: doc[k] for k in ("summary", "passed", "failures", "seconds")}))
    else:
        print(camp.markdown())
        print(f"results in {camp.out_dir}")
    return 0 if all(camp.passed.values()) else EXIT_TARGET_MISSED
