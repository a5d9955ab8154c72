"""Benchmark: CNN training cost per Adam iteration (the paper's batch of 1102) and per epoch of the
paper's training set, and inference per window (numpy reference, Rust when built). Prints figures
only; never asserts on time.

An epoch is one pass over the windows of a CV fold's training part of the 2400-run set: windows per
run are counted on the nominal patient's training-protocol runs at the paper's four speeds, times
2400 runs x (folds - 1) / folds, divided by the batch size.

    python benchmarks/train.py [--threads 2] [--iterations 5] [--json FILE|-]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
from bench_json import emit

FULL_RUNS = 2400
FOLDS = 10
SPEEDS = (2000.0, 2600.0, 3000.0, 3400.0)


def windows_per_run() -> float:
    """Mean number of CNN windows of a 120 s training-protocol run (nominal patient, paper speeds)."""
    from lvadcore import _core, windows
    from lvadcore.protocol import Protocol

    proto = Protocol()
    params = list(_core.preset_values("default"))
    counts = []
    for rpm in SPEEDS:
        out = _core.run_job(proto.program_job(params, rpm, [], []))  # type: ignore[arg-type]
        w = windows.from_sim_output(out, run_id=0, patient_id=0, scenario="none", speed=rpm)
        counts.append(len(w.y))
    return float(np.mean(counts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=5, help="timed iterations (after one warm-up)")
    ap.add_argument("--batch-size", type=int, default=1102)
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON ('-': stdout, no table)")
    args = ap.parse_args()
    import torch

    from lvadcore import _core, export
    from lvadcore.model import PreloadCnn

    torch.set_num_threads(args.threads)
    model = PreloadCnn()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    x = torch.randn(args.batch_size, 600) + 4.0
    y = torch.randn(args.batch_size)
    times = []
    for _ in range(args.iterations + 1):
        t0 = time.perf_counter()
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(model.forward_normalised(x), y)
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    times = times[1:]
    it = statistics.median(times)
    wpr = windows_per_run()
    it_per_epoch = wpr * FULL_RUNS * (FOLDS - 1) / FOLDS / args.batch_size
    windows = np.random.default_rng(0).normal(4.0, 1.0, size=(1000, 600))
    path = export.DEFAULT_MODEL
    cnn = export.NumpyCnn.load(path)
    t0 = time.perf_counter()
    cnn.predict(windows)
    numpy_us = (time.perf_counter() - t0) / 1000 * 1e6
    rust_us = None
    if hasattr(_core, "CnnModel"):
        rust = _core.CnnModel(str(path))
        rust.predict(windows[:10])
        t0 = time.perf_counter()
        rust.predict(windows)
        rust_us = (time.perf_counter() - t0) / 1000 * 1e6
    out = {
        "torch": torch.__version__,
        "threads": args.threads,
        "batch_size": args.batch_size,
        "iterations": args.iterations,
        "median_s": it,
        "min_s": min(times),
        "max_s": max(times),
        "windows_per_run": wpr,
        "iterations_per_epoch": it_per_epoch,
        "epoch_s": it * it_per_epoch,
        "epoch_min_s": min(times) * it_per_epoch,
        "epoch_max_s": max(times) * it_per_epoch,
        "numpy_us_per_window": numpy_us,
        "rust_us_per_window": rust_us,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "load": os.getloadavg()[0],
    }
    if emit(args.json, out):
        return
    print(f"torch {out['torch']}, {args.threads} threads, {out['machine']}, load {out['load']:.1f}")
    print(
        f"Adam iteration, batch {args.batch_size}: median {it * 1e3:.0f} ms (min {min(times) * 1e3:.0f}, max "
        f"{max(times) * 1e3:.0f}) -> 1000 iterations {it * 1000 / 60:.1f} min per fold"
    )
    print(
        f"epoch of the paper's set ({wpr:.0f} windows/run x {FULL_RUNS} runs x {FOLDS - 1}/{FOLDS} = "
        f"{it_per_epoch:.0f} iterations): {out['epoch_s']:.0f} s"
    )
    print(f"numpy reference: {numpy_us:.0f} us per window (batched 1000)")
    if rust_us is not None:
        print(f"Rust _core.CnnModel: {rust_us:.1f} us per window")


if __name__ == "__main__":
    main()
