"""Run every benchmark and print one table (`make bench`): median, min and max of >= 5 runs each.

Rows: the 120 s closed loop with the CNN in the loop (ms, real-time factor), the cost per
integration step, cohort throughput on 1 and 2 threads, Rust CNN inference per window, torch
training per Adam iteration and per epoch, the embedded runtime's instructions per sample and RAM
(benchmarks/embedded.py), and the projected time of `lvadcore reproduce --full`
from those per-stage costs and the full sizes of `lvadcore.reproduce_config.FULL`. Then the peers
table of benchmarks/peers.py (svZeroDSolver and solve_ivp at equal accuracy).

Each script runs in its own process (`--json -`), one after the other; the 1-minute load average
before each and the share of CPU time the hypervisor stole while it ran (Linux /proc/stat) are printed
beside its row, since other work on the machine, or on the host of a virtual one, slows every figure.

    python benchmarks/run_all.py [--quick] [--markdown] [--no-peers] [--json FILE] [--from-json FILE]

`--markdown` prints the tables as they appear in README.md; `--from-json FILE` re-renders a saved
run without measuring again.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from lvadcore.reproduce import cpu_share, cpu_times

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def _train_args() -> list[str]:
    """The full reproduction's training arithmetic and its CV processes (one per core)."""
    from lvadcore.reproduce_config import FULL

    return ["--precision", str(FULL["training"]["precision"]), "--workers", str(os.cpu_count() or 1)]


def scripts(quick: bool) -> dict[str, list[str]]:
    """The scripts and their arguments (`--quick`: smaller sizes, still >= 5 repeats)."""
    if quick:
        return {
            "simulate": ["--repeats", "5"],
            "closed_loop": ["--repeats", "5"],
            "cnn": ["--repeats", "5", "--windows", "500"],
            "cohort": ["--runs", "12", "--repeats", "5"],
            "train": ["--iterations", "5", *_train_args()],
            "embedded": ["--singles", "50"],
            "peers": ["--quick"],
        }
    return {
        "simulate": ["--repeats", "7"],
        "closed_loop": ["--repeats", "7"],
        "cnn": ["--repeats", "7", "--windows", "2000"],
        "cohort": ["--runs", "24", "--repeats", "5"],
        "train": ["--iterations", "7", *_train_args()],
        "peers": ["--repeats", "5"],
    }


def cpu_model() -> str:
    """The CPU's model name (Linux), else the platform's processor or machine."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def measure(quick: bool, peers: bool) -> dict[str, Any]:
    results: dict[str, Any] = {
        "machine": f"{cpu_model()}, {os.cpu_count()} CPUs, {platform.system()}",
        "platform": platform.platform(),
        "python": platform.python_version(),
        "quick": quick,
        "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    for name, extra in scripts(quick).items():
        if name == "peers" and not peers:
            continue
        load = os.getloadavg()[0]
        print(f"== benchmarks/{name}.py {' '.join(extra)} (load {load:.1f})", file=sys.stderr, flush=True)
        t0, cpu0 = time.perf_counter(), cpu_times()
        proc = subprocess.run(
            [sys.executable, str(HERE / f"{name}.py"), *extra, "--json", "-"],
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            results[name] = {
                "error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"
            }
        else:
            results[name] = json.loads(proc.stdout)
        results[name]["_load"] = load
        results[name]["_wall_s"] = time.perf_counter() - t0
        share = cpu_share(cpu0, cpu_times())
        results[name]["_steal_pct"] = None if share is None else share["steal_pct"]
    try:
        from lvadcore import __version__

        results["lvadcore"] = __version__
    except ImportError:
        results["lvadcore"] = "?"
    return results


def _fmt(x: float, digits: int = 3) -> str:
    if x >= 100:
        return f"{x:.0f}"
    return f"{x:.{digits}g}"


def rows(res: dict[str, Any]) -> list[list[str]]:
    """[what, median, min, max, unit, note, load] for each figure."""
    out: list[list[str]] = []

    def ok(name: str) -> bool:
        return name in res and "error" not in res[name]

    def load(name: str) -> str:
        steal = res[name].get("_steal_pct")
        return f"{res[name]['_load']:.1f}" + ("" if steal is None else f" / {steal:.0f} %")

    cl = sim = co = cnn = tr = None
    if ok("closed_loop"):
        cl = res["closed_loop"]
        r = next(r for r in cl["rows"] if r["case"].startswith("FFDL-MFAC, CNN feedback, per sample"))
        rt = cl["meta"]["t_end_s"] / (r["median_ms"] / 1e3)
        out.append(
            [
                "120 s closed loop, FFDL-MFAC with the CNN in the loop (one core)",
                _fmt(r["median_ms"]),
                _fmt(r["min_ms"]),
                _fmt(r["max_ms"]),
                "ms",
                f"{rt:.0f} x real time; {r['cnn_calls']} CNN calls",
                load("closed_loop"),
            ]
        )
    if ok("simulate"):
        sim = res["simulate"]
        r = sim["rows"][0]
        ns = sorted(r["ns_per_step"])
        out.append(
            [
                f"cost per {r.get('scheme', 'rk4')} step ({r['case']}, h {r['h_s'] * 1e3:g} ms, 4 RHS calls)",
                _fmt(ns[len(ns) // 2]),
                _fmt(ns[0]),
                _fmt(ns[-1]),
                "ns",
                f"120 s run {r['median_ms']:.1f} ms = {r['realtime_x']:.0f} x real time",
                load("simulate"),
            ]
        )
    if ok("cohort"):
        co = res["cohort"]
        for r in co["rows"]:
            out.append(
                [
                    f"cohort generation, 120 s training runs to disk, {r['threads']} thread(s)",
                    _fmt(r["median_runs_s"]),
                    _fmt(r["min_runs_s"]),
                    _fmt(r["max_runs_s"]),
                    "runs/s",
                    f"2400 runs: {r['full_set_min_wall']:.1f} min",
                    load("cohort"),
                ]
            )
    if ok("cnn"):
        cnn = res["cnn"]
        out.append(
            [
                f"Rust CNN inference, {cnn['input_length']}-sample window (batch of {cnn['windows']})",
                _fmt(cnn["median_us"]),
                _fmt(cnn["min_us"]),
                _fmt(cnn["max_us"]),
                "us",
                # Older saved runs (--from-json) predate the member count: one network.
                f"{cnn.get('members', 1)} network(s): "
                f"{_fmt(cnn.get('median_us_per_network', cnn['median_us']))} us each"
                # Older saved runs predate the kernel choice.
                + (f", {cnn['kernels']} kernels" if "kernels" in cnn else ""),
                load("cnn"),
            ]
        )
    if ok("train"):
        tr = res["train"]
        out.append(
            [
                f"torch training, Adam iteration at batch {tr['batch_size']} ({tr['threads']} threads)",
                _fmt(tr["median_s"]),
                _fmt(tr["min_s"]),
                _fmt(tr["max_s"]),
                "s",
                f"torch {tr['torch']}",
                load("train"),
            ]
        )
        out.append(
            [
                f"torch training, epoch of the paper's set ({tr['iterations_per_epoch']:.0f} iterations)",
                _fmt(tr["epoch_s"]),
                _fmt(tr["epoch_min_s"]),
                _fmt(tr["epoch_max_s"]),
                "s",
                f"{tr['windows_per_run']:.0f} windows/run x 2400 runs x 9/10",
                load("train"),
            ]
        )
    if ok("embedded"):
        em = res["embedded"]
        # Instruction counts are repeatable: one run, so median = min = max.
        for what, v, unit, note in (
            (
                "embedded runtime, instructions per 5 ms sample without a beat (callgrind)",
                em["plain_mean_instr"],
                "instr",
                f"max {em['plain_max_instr']}; Cortex-M7 @ 480 MHz: {em['m7_plain_us']:.1f} us",
            ),
            (
                f"embedded runtime, instructions of the sample with the CNN ({em['members']} networks)",
                em["cnn_max_instr"],
                "instr",
                f"M7 @ 480 MHz: {em['m7_cnn_ms']:.1f} ms = {em['cnn_sample_periods']:.1f} sample periods",
            ),
            (
                "embedded runtime, RAM: state + deepest step stack",
                em["state_bytes"] + em["stack_bytes"],
                "B",
                f"state {em['state_bytes']} (x86_64), stack {em['stack_bytes']}; flash {em['flash_bytes']} B",
            ),
        ):
            out.append([what, _fmt(v), _fmt(v), _fmt(v), unit, note, load("embedded")])
    proj = projection(cl, co, tr)
    if proj:
        out.append(
            [
                "projected `lvadcore reproduce --full` (sum of the stages in the note)",
                _fmt(proj["total"][0]),
                _fmt(proj["total"][1]),
                _fmt(proj["total"][2]),
                "min",
                "; ".join(f"{k} {v[0]:.1f}" for k, v in proj.items() if k != "total") + " min",
                "",
            ]
        )
    return out


def projection(cl: Any, co: Any, tr: Any) -> dict[str, tuple[float, float, float]]:
    """(median, min, max) minutes of each `reproduce --full` stage from the measured costs: the
    training cohort at the 2-thread rate; CV folds x iterations at the rate of one 1-thread
    process per core when benchmarks/train.py timed them (as the reproduction trains them); the
    final model's iterations at the measured Adam iteration only where `[model] estimator` is
    "final" (the default fold ensemble trains nothing more); the evaluation's tune jobs
    and patients x scenarios x (CNN, measured, constant) closed-loop runs on one core, divided by
    the measured 2-thread speed-up of the cohort, and the same again for the reference CNN's
    evaluation unless `[reference] model` is "off". Window extraction, I/O of the CV stage and the
    report are not counted."""
    if cl is None or co is None or tr is None:
        return {}
    from lvadcore.reproduce_config import FULL

    tc, te = FULL["train_cohort"], FULL["test_cohort"]
    n_train = tc["patients"] * 6 * len(tc["speeds"])
    folds, iters = FULL["cv"]["folds"], FULL["training"]["iterations"]
    n_test = te["patients"]
    fit = iters if FULL["model"]["estimator"] == "final" else 0
    r1 = next(r for r in co["rows"] if r["threads"] == 1)
    r2 = next(r for r in co["rows"] if r["threads"] == 2)
    speedup = r2["median_runs_s"] / r1["median_runs_s"]
    by = {r["case"]: r for r in cl["rows"]}
    variants = [
        by["FFDL-MFAC, CNN feedback, per sample"],
        by["FFDL-MFAC, measured feedback"],
        by["constant speed"],
    ]
    med = tr["median_s"]
    cv_it = tr["workers"]["effective_s_per_iteration"] if tr.get("workers") else med
    tune = cl["meta"]["tune_ms"]
    per_patient = [
        n_test * tune[t] + n_test * 6 * sum(v[k] for v in variants)
        for t, k in (("median", "median_ms"), ("min", "min_ms"), ("max", "max_ms"))
    ]
    stages: dict[str, tuple[float, float, float]] = {
        "train_data": (
            n_train / r2["median_runs_s"] / 60,
            n_train / r2["max_runs_s"] / 60,
            n_train / r2["min_runs_s"] / 60,
        ),
        # The CV folds run in parallel processes when the benchmark timed them (--workers).
        "cv": (
            folds * iters * cv_it / 60,
            folds * iters * cv_it * tr["min_s"] / med / 60,
            folds * iters * cv_it * tr["max_s"] / med / 60,
        ),
        "model": (fit * tr["median_s"] / 60, fit * tr["min_s"] / 60, fit * tr["max_s"] / 60),
        "evaluate": (
            per_patient[0] / 1e3 / speedup / 60,
            per_patient[1] / 1e3 / speedup / 60,
            per_patient[2] / 1e3 / speedup / 60,
        ),
    }
    # The reference CNN's evaluation (`[reference] model`) runs the same closed loop once more.
    stages["reference"] = stages["evaluate"] if FULL["reference"]["model"] != "off" else (0.0, 0.0, 0.0)
    stages["total"] = (
        sum(s[0] for s in stages.values()),
        sum(s[1] for s in stages.values()),
        sum(s[2] for s in stages.values()),
    )
    return stages


def render(res: dict[str, Any], markdown: bool) -> None:
    head = ["what", "median", "min", "max", "unit", "note", "load"]
    body = rows(res)
    print(
        f"lvadcore {res.get('lvadcore', '?')} benchmarks{' (--quick)' if res.get('quick') else ''}, "
        f"{res['machine']}, python {res['python']}, {res['started']}; load = 1-minute load average "
        "before each script / share of CPU time the host stole during it (Linux /proc/stat)"
    )
    if markdown:
        print("| " + " | ".join(head) + " |")
        print("|---|--:|--:|--:|---|---|--:|")
        for b in body:
            print("| " + " | ".join(b) + " |")
    else:
        widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
        print("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
        for b in body:
            print("  ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)))
    for name in ("simulate", "closed_loop", "cnn", "cohort", "train", "peers"):
        if name in res and "error" in res[name]:
            print(f"{name}: not measured ({res[name]['error']})")
    if "peers" in res and "error" not in res["peers"]:
        import peers

        print()
        peers.print_table(res["peers"]["meta"], res["peers"]["rows"], markdown=markdown)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smaller sizes (still >= 5 repeats), 30 s peers")
    ap.add_argument("--markdown", action="store_true", help="print the README tables (markdown)")
    ap.add_argument("--no-peers", action="store_true", help="skip benchmarks/peers.py (the slowest part)")
    ap.add_argument("--json", metavar="FILE", help="also save every script's figures to FILE")
    ap.add_argument("--from-json", metavar="FILE", help="render a saved run instead of measuring")
    args = ap.parse_args()
    if args.from_json:
        res = json.loads(Path(args.from_json).read_text())
    else:
        res = measure(args.quick, peers=not args.no_peers)
        if args.json:
            Path(args.json).write_text(json.dumps(res, indent=1))
    render(res, args.markdown)


if __name__ == "__main__":
    main()
