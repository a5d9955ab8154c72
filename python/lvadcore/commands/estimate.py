"""`lvadcore estimate`: run a CNN weight file on a cohort's windows (numpy or Rust, no torch) and score it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

NAME = "estimate"
HELP = "estimate preload with a CNN file on a cohort directory and print the metrics against the labels"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model",
        default=None,
        metavar="FILE",
        help="CNN safetensors file (default: the model shipped with lvadcore)",
    )
    parser.add_argument("--data", required=True, metavar="DIR", help="cohort directory (runs.parquet, runs/)")
    parser.add_argument("--out", default=None, metavar="FILE.csv", help="write one row per window")
    parser.add_argument(
        "--t-pump-on",
        type=float,
        default=25.0,
        metavar="S",
        help="windows start at or after this time (25 s)",
    )
    parser.add_argument(
        "--engine",
        default="auto",
        choices=["auto", "numpy", "rust"],
        help="inference engine (auto: Rust when built, else numpy)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from lvadcore.commands._common import check_out_file
    from lvadcore.export import DEFAULT_MODEL, load_estimator, load_numpy, load_rust
    from lvadcore.metrics import agreement, table
    from lvadcore.windows import WindowSettings, load_cohort

    if args.out:
        check_out_file(args.out)
    path = Path(args.model) if args.model else DEFAULT_MODEL
    engine: Any
    if args.engine == "numpy":
        engine = load_numpy(path)
    elif args.engine == "rust":
        engine = load_rust(path)
    else:
        engine = load_estimator(path)
    windows = load_cohort(args.data, WindowSettings(t_pump_on=args.t_pump_on))
    est = np.asarray(engine.predict(np.asarray(windows.x, dtype=np.float64)), dtype=np.float64)
    overall = agreement(est, windows.y)
    rows = {
        str(s): agreement(est[windows.scenario == s], windows.y[windows.scenario == s])
        for s in np.unique(windows.scenario)
    }
    if args.out:
        df = windows.to_pandas()
        df.insert(1, "estimated", est)
        df.rename(columns={"y": "measured"}).to_csv(args.out, index=False)
    if args.json:
        print(
            json.dumps(
                {
                    "model": str(path),
                    "engine": type(engine).__name__,
                    "overall": overall,
                    "per_scenario": rows,
                }
            )
        )
        return 0
    print(f"{path} ({type(engine).__name__}) on {args.data}: {len(windows)} windows")
    df = table({**rows, "all": overall}, average=False, index_name="Scenario")
    print(df.to_string(float_format=lambda v: f"{v:.3f}"))
    return 0
