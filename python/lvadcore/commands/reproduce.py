"""`lvadcore reproduce`: the paper's study end to end (cohorts, CV, final CNN, closed loop, report)."""

from __future__ import annotations

import argparse
import os
import sys

from lvadcore.errors import InvalidValueError

NAME = "reproduce"
HELP = "reproduce the paper end to end: training cohort, 10-fold CV, final CNN, unseen closed loop, report"

DESCRIPTION = """\
Reproduce the paper's study in stages, each skipped on a rerun when its inputs are unchanged:
train_data (training cohort x scenarios x speeds) -> cv (k-fold CV of the CNN: Table III) -> model
(final CNN, DIR/model.safetensors) -> evaluate (unseen cohort, FFDL-MFAC with measured and estimated
preload and constant speed: Tables IV-V, Fig. 4) -> reference (the same closed loop with the
shipped CNN, [reference] model) -> report (DIR/report.html, self-contained;
DIR/report.md; DIR/results.json). The log with stage run times is DIR/reproduce.log.

--quick (default) is sized for about 15 minutes on 2 cores; --full is the paper's sizes (100 x 6 x 4
training runs, 10 folds of 1000 iterations at batch 1102, 30 x 6 test patients; AdamW with decoupled
weight decay 3 where the paper has Adam). Every choice is in one TOML file: `lvadcore reproduce
--print-config [--full] > my.toml`, edit, then
`lvadcore reproduce --config my.toml --out DIR` (the file's values replace the defaults).

Example:
  lvadcore reproduce --quick --out out/quick
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="the small study (default)")
    size.add_argument("--full", action="store_true", help="the paper's sizes")
    parser.add_argument("--config", metavar="FILE", default=None, help="TOML file of settings to change")
    parser.add_argument("--out", metavar="DIR", default=None, help="output directory (required to run)")
    parser.add_argument(
        "--threads", type=int, default=None, metavar="N", help="worker threads (0 = every core)"
    )
    parser.add_argument(
        "--print-config", action="store_true", help="write the configuration as TOML and exit"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads (see lvadcore.model)
    from lvadcore import __version__
    from lvadcore.reproduce_config import load, merge, to_toml

    cfg = load(args.config, full=args.full)
    if args.threads is not None:
        cfg = merge(cfg, {"study": {"threads": args.threads}})
    if args.print_config:
        which = "--full (the paper's sizes)" if args.full else "--quick"
        sys.stdout.write(
            to_toml(cfg, f"lvadcore {__version__} reproduce configuration, defaults of {which}.")
        )
        return 0
    if args.out is None:
        raise InvalidValueError(
            "invalid value for '--out': none (allowed: an output directory; required unless --print-config)",
            "--out",
            "",
            "a directory",
        )
    from lvadcore.commands._common import check_out_dir

    check_out_dir(args.out)
    try:
        import torch  # noqa: F401
    except ImportError as e:
        raise InvalidValueError(
            f"lvadcore reproduce needs torch ({e}); install it: pip install 'lvadcore[train,plot]'",
            "train",
            "missing",
            "lvadcore[train]",
        ) from None
    from lvadcore.reproduce import run as run_pipeline

    run_pipeline(cfg, args.out, progress=not args.no_progress)
    print(f"report: {os.path.abspath(os.path.join(args.out, 'report.html'))}")
    return 0
