"""Benchmark: wall time, real-time factor and cost per integration step of a 120 s run at the default
step (issue 2 target: <= 100 ms on one core). Prints figures only; never asserts on time.

    python benchmarks/simulate.py [--repeats 7] [--json FILE|-]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

from bench_json import emit

import lvadcore
from lvadcore import _core

DURATION = 120.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON ('-': stdout, no table)")
    args = ap.parse_args()
    cases = [
        ("default, 2600 rpm from t=0", "default", 2600.0),
        ("default, pump off", "default", 0.0),
        ("reference-table1, 3000 rpm", "reference-table1", 3000.0),
    ]
    rows = []
    for label, preset, rpm in cases:
        patient = lvadcore.Patient.from_preset(preset)
        lvadcore.simulate(patient, rpm, 5.0)  # warm-up
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = lvadcore.simulate(patient, rpm, DURATION)
            times.append(time.perf_counter() - t0)
        steps = round(DURATION / res.h)
        med = statistics.median(times)
        rows.append(
            {
                "case": label,
                "median_ms": med * 1e3,
                "min_ms": min(times) * 1e3,
                "max_ms": max(times) * 1e3,
                "realtime_x": DURATION / med,
                "h_s": res.h,
                "steps": steps,
                "rhs_evals": res.rhs_evals,
                "ns_per_step": [t / steps * 1e9 for t in sorted(times)],
                "repeats": args.repeats,
            }
        )
    meta = {
        "lvadcore": lvadcore.__version__,
        "default_dt_s": _core.DEFAULT_DT,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "python": platform.python_version(),
        "load": os.getloadavg()[0],
    }
    if emit(args.json, {"meta": meta, "rows": rows}):
        return
    print(
        f"lvadcore {meta['lvadcore']}, default step {_core.DEFAULT_DT * 1e3:g} ms, {meta['machine']}, "
        f"python {meta['python']}, load {meta['load']:.1f}"
    )
    print(f"{'case':30s} {'median ms':>10s} {'min':>8s} {'max':>8s} {'real-time x':>12s} {'ns/step':>8s}")
    for r in rows:
        print(
            f"{r['case']:30s} {r['median_ms']:10.1f} {r['min_ms']:8.1f} {r['max_ms']:8.1f} "
            f"{r['realtime_x']:12.0f} {statistics.median(r['ns_per_step']):8.0f}"
        )


if __name__ == "__main__":
    main()
