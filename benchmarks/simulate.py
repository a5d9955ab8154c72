"""Benchmark: wall time, real-time factor and cost per integration step of a 120 s run with the default
scheme and step (issue 2 target: <= 100 ms on one core), and the same default-patient run with
classical RK4 at 1 ms (the scheme before ETDRK4) timed alternately for a side-by-side ratio. Prints
figures only; never asserts on time.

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
    default = (_core.DEFAULT_SCHEME, _core.DEFAULT_DT)
    cases = [
        ("default, 2600 rpm from t=0", "default", 2600.0, default),
        ("default, 2600 rpm, rk4 1 ms", "default", 2600.0, ("rk4", 1e-3)),
        ("default, pump off", "default", 0.0, default),
        ("reference-table1, 3000 rpm", "reference-table1", 3000.0, default),
    ]
    # The two default-patient cases are timed alternately so that their ratio sees the same load.
    times: dict[str, list[float]] = {c[0]: [] for c in cases}
    results: dict[str, lvadcore.SimulationResult] = {}
    for _label, preset, rpm, (scheme, dt) in cases:
        lvadcore.simulate(lvadcore.Patient.from_preset(preset), rpm, 5.0, dt=dt, scheme=scheme)  # warm-up
    for _ in range(args.repeats):
        for label, preset, rpm, (scheme, dt) in cases:
            patient = lvadcore.Patient.from_preset(preset)
            t0 = time.perf_counter()
            results[label] = lvadcore.simulate(patient, rpm, DURATION, dt=dt, scheme=scheme)
            times[label].append(time.perf_counter() - t0)
    rows = []
    for label, _preset, _rpm, (scheme, _dt) in cases:
        res = results[label]
        steps = round(DURATION / res.h)
        ts = times[label]
        med = statistics.median(ts)
        rows.append(
            {
                "case": label,
                "scheme": scheme,
                "median_ms": med * 1e3,
                "min_ms": min(ts) * 1e3,
                "max_ms": max(ts) * 1e3,
                "realtime_x": DURATION / med,
                "h_s": res.h,
                "steps": steps,
                "rhs_evals": res.rhs_evals,
                "ns_per_step": [t / steps * 1e9 for t in sorted(ts)],
                "times_s": ts,
                "repeats": args.repeats,
            }
        )
    meta = {
        "lvadcore": lvadcore.__version__,
        "default_dt_s": _core.DEFAULT_DT,
        "default_scheme": _core.DEFAULT_SCHEME,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "python": platform.python_version(),
        "load": os.getloadavg()[0],
    }
    if emit(args.json, {"meta": meta, "rows": rows}):
        return
    print(
        f"lvadcore {meta['lvadcore']}, default {_core.DEFAULT_SCHEME} at {_core.DEFAULT_DT * 1e3:g} ms, "
        f"{meta['machine']}, "
        f"python {meta['python']}, load {meta['load']:.1f}"
    )
    print(f"{'case':30s} {'median ms':>10s} {'min':>8s} {'max':>8s} {'real-time x':>12s} {'ns/step':>8s}")
    for r in rows:
        print(
            f"{r['case']:30s} {r['median_ms']:10.1f} {r['min_ms']:8.1f} {r['max_ms']:8.1f} "
            f"{r['realtime_x']:12.0f} {statistics.median(r['ns_per_step']):8.0f}"
        )
    a, b = (times[c[0]] for c in cases[:2])
    ratio = statistics.median(y / x for x, y in zip(a, b, strict=True))
    print(f"rk4 1 ms / default, run by run (median of {len(a)}): {ratio:.2f}x")


if __name__ == "__main__":
    main()
