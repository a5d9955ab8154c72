"""Benchmark: Rust CNN inference per window (issue 4 target: <= 50 us per network), with the shipped
default model (or --model FILE) on real pump-flow windows, median of >= 5 repeats of 2000 windows.
An ensemble file runs each of its networks on every window: the figures are per estimate (all
members) and per network (that divided by the member count). `--kernels` picks the instruction set
(`auto`: the fastest this CPU has); `--compare` times every set this CPU runs, repeats alternated
side by side, so their ratio holds on a noisy machine. It also prints the file's multiply-adds per
estimate and the rate the kernels reached (GMAC/s): set beside the CPU's peak (one core's FMA units x
vector width x clock) that says how much a faster kernel could still gain. Prints figures only.

    python benchmarks/cnn.py [--model FILE] [--kernels auto|avx512|avx2|portable] [--compare]
                             [--repeats 7] [--windows 2000] [--json FILE|-]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from importlib import resources
from typing import Any

import numpy as np
from bench_json import emit

from lvadcore import _core
from lvadcore.errors import InvalidValueError

# Every named kernel set but "auto" (which is one of them).
KERNELS = tuple(k for k in _core.KERNELS if k != "auto")


def _figures(per: list[float], model: Any, windows: int, repeats: int) -> dict[str, Any]:
    return {
        "kernels": model.kernels,
        "median_us": statistics.median(per),
        "min_us": min(per),
        "max_us": max(per),
        "windows": windows,
        "repeats": repeats,
        "input_length": model.input_length,
        "members": model.members,
        "median_us_per_network": statistics.median(per) / model.members,
        "multiply_adds": model.multiply_adds,
        "gmac_per_s": model.multiply_adds / statistics.median(per) / 1e3,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--windows", type=int, default=2000)
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON ('-': stdout, no table)")
    ap.add_argument("--model", metavar="FILE", help="weights file (default: the shipped model)")
    ap.add_argument("--kernels", default="auto", help="auto (default), avx512, avx2 or portable")
    ap.add_argument("--compare", action="store_true", help="also time every other kernel set this CPU runs")
    args = ap.parse_args()
    path = str(args.model or resources.files("lvadcore") / "data" / "default_cnn.safetensors")
    models = [_core.CnnModel(path, kernels=args.kernels)]
    if args.compare:
        for k in KERNELS:
            if k == models[0].kernels:
                continue
            try:
                models.append(_core.CnnModel(path, kernels=k))
            except InvalidValueError:
                pass  # this CPU lacks the instruction set
    model = models[0]
    out = _core.simulate(_core.preset_values("default"), [(0.0, 2600.0)], 40.0)
    q = np.asarray(out["channels"])[[c for c, _ in _core.channels()].index("q_p")]
    starts = np.linspace(0, q.size - 601, args.windows).astype(int)
    windows = np.stack([q[s : s + 600] for s in starts])
    for m in models:
        m.predict(windows[:50])
    per: list[list[float]] = [[] for _ in models]
    for _ in range(args.repeats):
        for m, p in zip(models, per, strict=True):
            t0 = time.perf_counter()
            m.predict(windows)
            p.append((time.perf_counter() - t0) / len(windows) * 1e6)
    figs = [_figures(p, m, len(windows), args.repeats) for m, p in zip(models, per, strict=True)]
    row = {**figs[0], "load": os.getloadavg()[0]}
    if args.compare:
        row["by_kernels"] = {f["kernels"]: f for f in figs}
    if emit(args.json, row):
        return
    print(
        f"Rust CNN inference ({model.input_length} samples, {model.members} network(s), {model.kernels} "
        f"kernels): median {row['median_us']:.1f} us per window (min {row['min_us']:.1f}, max "
        f"{row['max_us']:.1f}), {row['median_us_per_network']:.1f} us per network, over {len(windows)} "
        f"windows x {args.repeats}; load {row['load']:.1f}"
    )
    print(f"  {row['multiply_adds']:,} multiply-adds per estimate: {row['gmac_per_s']:.1f} GMAC/s")
    for f in figs[1:]:
        print(
            f"  side by side, {f['kernels']} kernels: median {f['median_us']:.1f} us per window (min "
            f"{f['min_us']:.1f}), {f['median_us_per_network']:.1f} us per network: "
            f"{f['median_us'] / row['median_us']:.2f} x the time of {model.kernels}, "
            f"{f['gmac_per_s']:.1f} GMAC/s"
        )


if __name__ == "__main__":
    main()
