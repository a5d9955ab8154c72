"""Benchmark: wall time and real-time factor of a 120 s closed-loop run (paper protocol, falling
SVR, nominal patient, tuned speed given) with the CNN in the loop, and with measured feedback and
constant speed for comparison. Targets: <= 100 ms (issue 5) and <= 50 ms (issue 8) on one core.
A user-written Python controller (`lvadcore.run`'s `controller=`, here one that holds the speed)
runs in the same loop, and its cost per beat is printed: its run's time less constant speed's, over
its calls. Prints figures only; never asserts on time. `--model` may be an ensemble file (e.g. the fold
ensemble of `lvadcore reproduce`), whose members all run at each beat. `--kernels` picks the CNN's
instruction set; `--compare-kernels` adds the per-sample CNN run with every other set this CPU runs.
The cases take turns within each repeat, so the host's load falls on all of them alike.

    python benchmarks/closed_loop.py [--repeats 7] [--model FILE] [--kernels auto|avx512|avx2|portable]
        [--compare-kernels] [--json FILE|-]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

from bench_json import emit

import lvadcore
from lvadcore import _core
from lvadcore.control import KERNELS, ControllerConfig
from lvadcore.errors import LvadError
from lvadcore.export import DEFAULT_MODEL, model_identity, short_identity
from lvadcore.protocol import Protocol
from lvadcore.scenarios import table2


class HoldSpeed:
    """The cheapest Python controller: it keeps the speed in force (the constant law in Python)."""

    def step(self, t: float, preload: float, target: float, speed: float) -> float:
        return speed


def job(params: list[float], tuned: float, cfg: ControllerConfig, proto: Protocol) -> dict[str, Any]:
    base = dict(zip([r["name"] for r in _core.parameter_table()], params, strict=True))
    changes, shifts = table2()["falling_svr"].to_specs(base, proto.t_scenario)
    j = proto.protocol_job(params, tuned, changes, shifts)
    j.update(kind="closed_loop", controller=cfg.job())
    return j


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--model", default=str(DEFAULT_MODEL))
    ap.add_argument("--kernels", default="auto", choices=KERNELS, help="the CNN's kernels (auto)")
    ap.add_argument(
        "--compare-kernels",
        action="store_true",
        help="also time the per-sample CNN run with each other kernel set this CPU runs",
    )
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON ('-': stdout, no table)")
    args = ap.parse_args()
    proto = Protocol(kind="paper")
    params = list(_core.preset_values("default"))
    tune_times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        tuned = float(_core.run_job(proto.tune_job(params))["speed"])  # type: ignore[arg-type]
        tune_times.append(time.perf_counter() - t0)
    model = Path(args.model)
    cnn = _core.CnnModel(str(model), kernels=args.kernels)
    meta = cnn.metadata
    k = cnn.kernels
    cases = [
        (
            f"FFDL-MFAC, CNN feedback, per sample ({k})",
            ControllerConfig(feedback="cnn", model=str(model), kernels=args.kernels),
        ),
        (
            f"FFDL-MFAC, CNN feedback, per beat ({k})",
            ControllerConfig(feedback="cnn", model=str(model), kernels=args.kernels, update="beat"),
        ),
        ("FFDL-MFAC, measured feedback", ControllerConfig()),
        ("FFDL-MFAC, measured feedback, per beat", ControllerConfig(update="beat")),
        ("Python controller (holds the speed), measured", ControllerConfig(law="custom", factory=HoldSpeed)),
        ("constant speed", ControllerConfig(law="constant")),
    ]
    if args.compare_kernels:
        others = []
        for other in KERNELS:
            if other in (k, "auto"):
                continue
            try:
                cfg = ControllerConfig(feedback="cnn", model=str(model), kernels=other)
            except LvadError:  # a set this CPU lacks
                continue
            others.append((f"FFDL-MFAC, CNN feedback, per sample ({other})", cfg))
        cases[1:1] = others
    jobs = [job(params, tuned, cfg, proto) for _, cfg in cases]
    results = [_core.run_job(j) for j in jobs]  # type: ignore[arg-type]  # warm-up (loads each model)
    times: list[list[float]] = [[] for _ in jobs]
    for _ in range(args.repeats):
        for i, j in enumerate(jobs):
            t1 = time.perf_counter()
            _core.run_job(j)  # type: ignore[arg-type]
            times[i].append(time.perf_counter() - t1)
    rows = []
    for (label, _), res, ts in zip(cases, results, times, strict=True):
        med = statistics.median(ts)
        rows.append(
            {
                "case": label,
                "median_ms": med * 1e3,
                "min_ms": min(ts) * 1e3,
                "max_ms": max(ts) * 1e3,
                "realtime_x": proto.t_end / med,
                "cnn_calls": len(res["estimates"]),
                "repeats": args.repeats,
            }
        )
    py = next(i for i, (label, _) in enumerate(cases) if label.startswith("Python controller"))
    const = next(i for i, (label, _) in enumerate(cases) if label == "constant speed")
    calls = jobs[py]["controller"]["callback"].calls / (args.repeats + 1)
    per_beat_us = (rows[py]["median_ms"] - rows[const]["median_ms"]) * 1e3 / calls
    info = {
        "python_controller_calls_per_run": calls,
        "python_controller_us_per_beat": per_beat_us,
        "lvadcore": lvadcore.__version__,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "python": platform.python_version(),
        "model": str(model),
        "model_identity": model_identity(meta),
        "members": cnn.members,
        "tuned_rpm": tuned,
        "tune_ms": {
            "median": statistics.median(tune_times) * 1e3,
            "min": min(tune_times) * 1e3,
            "max": max(tune_times) * 1e3,
        },
        "t_end_s": proto.t_end,
        "load": os.getloadavg()[0],
    }
    if emit(args.json, {"meta": info, "rows": rows}):
        return
    print(
        f"lvadcore {info['lvadcore']}, {info['machine']}, python {info['python']}, one core (run_job in this "
        f"thread), load {info['load']:.1f}"
    )
    print(
        f"model {model} (identity {short_identity(info['model_identity'])}, {cnn.members} network(s)); "
        f"tuned speed {tuned:g} rpm"
    )
    print(f"speed tuning of one patient (not in the figures below): {info['tune_ms']['median']:.0f} ms")
    print(
        f"{'120 s run':46s}"
        f" {'median ms':>10s} {'min':>8s} {'max':>8s} {'real-time x':>12s} {'CNN calls':>10s}"
    )
    for r in rows:
        print(
            f"{r['case']:46s} {r['median_ms']:10.1f} {r['min_ms']:8.1f} {r['max_ms']:8.1f} "
            f"{r['realtime_x']:12.0f} {r['cnn_calls']:10d}"
        )
    print(
        f"Python controller: {calls:.0f} calls per run, {per_beat_us:.1f} us per beat over constant speed "
        "(the GIL taken, the call, the float back)"
    )
    print("targets: <= 100 ms (issue 5), <= 50 ms (issue 8) for the CNN-feedback run")


if __name__ == "__main__":
    main()
