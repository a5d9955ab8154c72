"""Cohort generation speed: training-protocol runs (120 s each, all six scenarios) per second on 1 and
2 threads, written to disk as `lvadcore cohort` does, and the projected time of the paper's 2400-run
training set (target: <= 5 minutes on a 2-core machine). Median, min and max of `--repeats`
measurements of `--runs` runs each. Prints figures only.

Wall time depends on what else the machine runs; process CPU time per run is printed too, and the
projection from it assumes the cores are otherwise idle.

    python benchmarks/cohort.py [--runs 24] [--repeats 5] [--writers N] [--json FILE|-]

--writers N writes the run files in N processes beside the simulation (`generate(writers=N)`; the
CLI's "auto" uses one per thread from 200 runs on); their CPU time is counted in the CPU per run.
Compare `--runs 480 --writers 0` with `--runs 480 --writers 2`.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time

from bench_json import emit

from lvadcore import scenarios as sc
from lvadcore.cohort import make_cohort
from lvadcore.generate import generate
from lvadcore.protocol import Protocol

FULL = 2400


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=24, help="runs per measurement (multiple of 12; default 24)")
    ap.add_argument("--repeats", type=int, default=5, help="measurements per thread count (default 5)")
    ap.add_argument("--writers", type=int, default=0, help="writer processes (default 0: this process)")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON ('-': stdout, no table)")
    args = ap.parse_args()
    n_pat = max(1, args.runs // 12)
    cohort = make_cohort(n_pat, 1)
    # 6 scenarios x 2 speeds (the ends of the paper's 2000-3400 rpm) per patient: the full set's mix.
    scen, speeds = sc.select("all"), [2000.0, 3400.0]
    rows = []
    for threads in (1, 2):
        rates, cpu_per_run = [], []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as d:
                c0, t0 = _cpu(), time.perf_counter()
                rep = generate(
                    cohort, scen, speeds, Protocol(), d, threads=threads, progress=False, writers=args.writers
                )
                wall, cpu = time.perf_counter() - t0, _cpu() - c0
            rates.append(rep.ran / wall)
            cpu_per_run.append(cpu / rep.ran)
        med = statistics.median(rates)
        rows.append(
            {
                "threads": threads,
                "writers": args.writers,
                "runs": n_pat * len(scen) * len(speeds),
                "repeats": args.repeats,
                "median_runs_s": med,
                "min_runs_s": min(rates),
                "max_runs_s": max(rates),
                "cpu_ms_per_run": statistics.median(cpu_per_run) * 1e3,
                "full_set_min_wall": FULL / med / 60,
                "full_set_min_cpu": FULL * statistics.median(cpu_per_run) / threads / 60,
            }
        )
    out = {"rows": rows, "cpus": os.cpu_count(), "load": os.getloadavg()[0], "full_runs": FULL}
    if emit(args.json, out):
        return
    print(
        f"cohort benchmark: {n_pat} patients x 6 scenarios x {len(speeds)} speeds, 120 s runs, "
        f"x {args.repeats}; cpus={os.cpu_count()}, load {out['load']:.1f}"
    )
    for r in rows:
        print(
            f"  threads={r['threads']} writers={r['writers']}: {r['median_runs_s']:.2f} runs/s "
            f"(min {r['min_runs_s']:.2f}, max {r['max_runs_s']:.2f}); CPU {r['cpu_ms_per_run']:.0f} "
            "ms/run; 2400 runs projected "
            f"{r['full_set_min_wall']:.1f} min (wall), {r['full_set_min_cpu']:.1f} min (CPU time / "
            f"{r['threads']} idle cores)"
        )


def _cpu() -> float:
    """CPU time of this process and of its finished children (writer processes) in s."""
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


if __name__ == "__main__":
    main()
