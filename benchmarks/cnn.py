"""Benchmark: Rust CNN inference per window (issue 4 target: <= 50 us per network), with the shipped
default model (or --model FILE) on real pump-flow windows, median of >= 5 repeats of 2000 windows.
An ensemble file runs each of its networks on every window: the figures are per estimate (all
members) and per network (that divided by the member count). Prints figures only.

    python benchmarks/cnn.py [--model FILE] [--repeats 7] [--windows 2000] [--json FILE|-]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from importlib import resources

import numpy as np
from bench_json import emit

from lvadcore import _core


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--windows", type=int, default=2000)
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON ('-': stdout, no table)")
    ap.add_argument("--model", metavar="FILE", help="weights file (default: the shipped model)")
    args = ap.parse_args()
    path = args.model or resources.files("lvadcore") / "data" / "default_cnn.safetensors"
    model = _core.CnnModel(str(path))
    out = _core.simulate(_core.preset_values("default"), [(0.0, 2600.0)], 40.0)
    q = np.asarray(out["channels"])[[c for c, _ in _core.channels()].index("q_p")]
    starts = np.linspace(0, q.size - 601, args.windows).astype(int)
    windows = np.stack([q[s : s + 600] for s in starts])
    model.predict(windows[:50])
    per = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        model.predict(windows)
        per.append((time.perf_counter() - t0) / len(windows) * 1e6)
    row = {
        "median_us": statistics.median(per),
        "min_us": min(per),
        "max_us": max(per),
        "windows": len(windows),
        "repeats": args.repeats,
        "input_length": model.input_length,
        "members": model.members,
        "median_us_per_network": statistics.median(per) / model.members,
        "load": os.getloadavg()[0],
    }
    if emit(args.json, row):
        return
    print(
        f"Rust CNN inference ({model.input_length} samples, {model.members} network(s)): median "
        f"{row['median_us']:.1f} us per window (min {row['min_us']:.1f}, max {row['max_us']:.1f}), "
        f"{row['median_us_per_network']:.1f} us per network, over {len(windows)} windows x "
        f"{args.repeats}; load {row['load']:.1f}"
    )


if __name__ == "__main__":
    main()
