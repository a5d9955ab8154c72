"""Peers side by side: lvadcore, a plain numpy/scipy `solve_ivp` implementation of the same equations,
and SimVascular svZeroDSolver on the same pump-off loop, in one run, with the accuracy of each against
a fine-step reference so that speed is compared at equal accuracy (issue 8, part 2).

Two models, both from the `default` preset's parameters (`--preset`):

- **full**: lvadcore's model as it is (septum, pericardium, EDPVR exponentials, P_thor). Peers:
  lvadcore ETDRK4 (the default scheme) at 5 and 2.5 ms, lvadcore RK4 at 1, 0.5 and 0.25 ms; solve_ivp
  RK45 and LSODA. Reference: lvadcore RK4 at dt = 1/32 ms.
- **pump 2600**: the full model with the HVAD at 2600 rpm from t = 0 (lvadcore and solve_ivp LSODA;
  svZeroDSolver has no pump block). Reference: lvadcore RK4 at dt = 1/32 ms.
- **loop**: what svZeroDSolver can hold (no septum, no pericardium, P_thor = 0, one rest volume per
  chamber; `peerlib.svzerod_model` documents each item). Peers: svZeroDSolver at 5 ms and 1 ms;
  lvadcore on `peer_params` (a near-rigid septum). References: solve_ivp DOP853 at rtol 1e-10 with
  an exactly rigid septum (the equations svZeroDSolver solves) for svZeroDSolver, and lvadcore RK4
  at 1/32 ms for lvadcore; the gap between the two references is printed.

Errors over the last 10 s (10 beats): |MAP - ref|, max |LVEDP - ref| per beat, RMS of the aortic and
mitral valve flow differences, max |P_lv - ref|. Times: median, min and max of `--repeats` runs of
the whole 120 s (setup + integration + reading the channels back); after each peer's first run the
repeats go round-robin over all peers, so a change in machine load affects them alike. A ratio is
"peer time / lvadcore time" against the fastest lvadcore run whose every error is at most the peer's.

    python benchmarks/peers.py [--duration 120] [--repeats 5] [--quick] [--json FILE] [--markdown]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from peerlib import svzerod_model
from peerlib.metrics import ERROR_KEYS, ERROR_LABELS, at_least_as_accurate, errors, headline
from peerlib.model_numpy import simulate_ivp

import lvadcore
from lvadcore import _core

NAMES = [r["name"] for r in _core.parameter_table()]
# (scheme, requested step); the core refines each to an integer fraction of 5 ms inside the scheme's
# stability bound (RK4 must resolve the inertance decays, ETDRK4 takes them exactly).
OUR_DT = (("etd4", 5e-3), ("etd4", 2.5e-3), ("rk4", 1e-3), ("rk4", 0.5e-3), ("rk4", 0.25e-3))
REF = ("rk4", 1 / 32e3)
PUMP_RPM = 2600.0


def lvadcore_run(
    values: dict[str, float], duration: float, case: tuple[str, float], speed: float = 0.0
) -> Callable[[], dict[str, Any]]:
    scheme, dt = case
    patient = lvadcore.Patient.from_preset("default", **{k: values[k] for k in NAMES})

    def go() -> dict[str, Any]:
        t0 = time.perf_counter()
        r = lvadcore.simulate(patient, speed, duration, dt=dt, scheme=scheme)
        out: dict[str, Any] = {c: r[c] for c in ("p_lv", "p_ao", "q_av", "q_mt", "q_p")}
        out.update(wall_s=time.perf_counter() - t0, h=r.h, steps=round(duration / r.h))
        return out

    return go


def our_label(case: tuple[str, float], h: float) -> str:
    scheme, dt = case
    name = {"etd4": "ETDRK4", "rk4": "RK4"}.get(scheme, scheme)
    return f"lvadcore {name} dt {dt * 1e3:g} ms" + (f" (h {h * 1e3:g} ms)" if abs(h - dt) > 1e-12 else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="30 s runs, 5 repeats, loose references")
    ap.add_argument("--json", metavar="FILE", help="write the rows as JSON ('-' for stdout, no table)")
    ap.add_argument("--markdown", action="store_true", help="print the table as markdown")
    args = ap.parse_args()
    duration = 30.0 if args.quick else args.duration
    repeats = max(5, args.repeats)
    values = dict(zip(NAMES, map(float, _core.preset_values(args.preset)), strict=True))
    loop = svzerod_model.peer_params(values)
    t_c = values["t_c"]
    quiet = args.json == "-"

    def log(msg: str) -> None:
        if not quiet:
            print(msg, file=sys.stderr, flush=True)

    try:
        import svzerod

        sv_version = getattr(svzerod, "__version__", "?")
    except ImportError:
        sv_version = None
    import scipy

    load0 = os.getloadavg()
    rows: list[dict[str, Any]] = []

    timers: list[tuple[dict[str, Any], Callable[[], dict[str, Any]], list[float]]] = []

    def add(
        model: str, label: str, fn: Callable[[], dict[str, Any]], ref: dict[str, Any], n: int, **kw: Any
    ) -> None:
        """First run: accuracy and the first time; the other n - 1 timings come round-robin below."""
        log(f"  {model}: {label}")
        out = fn()
        row = {
            "model": model,
            "peer": label,
            "repeats": n,
            "steps": out.get("steps"),
            "nfev": out.get("nfev"),
            **errors(out, ref, t_c),
            **headline(out, t_c),
            **kw,
        }
        rows.append(row)
        timers.append((row, fn, [out["wall_s"]]))

    # --- full model -------------------------------------------------------------------------
    log(f"reference: lvadcore RK4 dt 1/32 ms, {duration:g} s (full model)")
    ref_full = lvadcore_run(values, duration, REF)()
    for case in OUR_DT:
        fn = lvadcore_run(values, duration, case)
        h = fn()["h"]
        add("full", our_label(case, h), fn, ref_full, repeats, kind="lvadcore")
    ivp = [("LSODA", 1e-4), ("LSODA", 1e-6)]
    if not args.quick:
        ivp.insert(0, ("RK45", 1e-6))
    for method, tol in ivp:
        add(
            "full",
            f"solve_ivp {method} rtol=atol={tol:g}",
            lambda m=method, t=tol: simulate_ivp(values, duration, method=m, rtol=t, atol=t),
            ref_full,
            repeats,
            kind="solve_ivp",
        )

    # --- full model with the pump on (no svZeroDSolver block for it) ---------------------------
    pump = f"pump {PUMP_RPM:g}"
    log(f"reference: lvadcore RK4 dt 1/32 ms, {duration:g} s ({pump} rpm)")
    ref_pump = lvadcore_run(values, duration, REF, PUMP_RPM)()
    for case in OUR_DT:
        fn = lvadcore_run(values, duration, case, PUMP_RPM)
        h = fn()["h"]
        add(pump, our_label(case, h), fn, ref_pump, repeats, kind="lvadcore")
    for method, tol in [("LSODA", 1e-4), ("LSODA", 1e-6)]:
        add(
            pump,
            f"solve_ivp {method} rtol=atol={tol:g}",
            lambda m=method, t=tol: simulate_ivp(values, duration, method=m, rtol=t, atol=t, speed=PUMP_RPM),
            ref_pump,
            repeats,
            kind="solve_ivp",
        )

    # --- svZeroDSolver loop -------------------------------------------------------------------
    gap: dict[str, float] = {}
    if sv_version is not None:
        tol = 1e-8 if args.quick else 1e-10
        log(f"reference: solve_ivp DOP853 rtol {tol:g}, rigid septum, {duration:g} s (loop)")
        ref_exact = simulate_ivp(loop, duration, method="DOP853", rtol=tol, atol=tol, rigid_septum=True)
        log(f"reference: lvadcore RK4 dt 1/32 ms, {duration:g} s (loop)")
        ref_loop = lvadcore_run(loop, duration, REF)()
        gap = errors(ref_loop, ref_exact, t_c)
        model_change = {
            k: headline(ref_loop, t_c)[k] - headline(ref_full, t_c)[k] for k in ("map_mmhg", "lvedp_mmhg")
        }
        for case in OUR_DT:
            fn = lvadcore_run(loop, duration, case)
            h = fn()["h"]
            add("loop", our_label(case, h), fn, ref_loop, repeats, kind="lvadcore")
        for dt in (5e-3, 1e-3):
            cfg = svzerod_model.build_config(loop, dt, duration)
            add(
                "loop",
                f"svZeroDSolver {sv_version} dt {dt * 1e3:g} ms",
                lambda c=cfg: svzerod_model.run(c),
                ref_exact,
                repeats,
                kind="svzerod",
            )
    else:
        model_change = {}
        log("svzerod not installed (pip install 'lvadcore[bench]'): svZeroDSolver rows skipped")

    # --- timing: the remaining repeats interleaved, so load drifts hit every peer alike ---------
    for rep in range(repeats - 1):
        log(f"timing pass {rep + 2} of {repeats} over {len(timers)} peers")
        for _, fn, times in timers:
            times.append(fn()["wall_s"])
    for row, _, times in timers:
        row.update(median_ms=statistics.median(times) * 1e3, min_ms=min(times) * 1e3, max_ms=max(times) * 1e3)

    # --- ratios at equal accuracy --------------------------------------------------------------
    for row in rows:
        if row["kind"] == "lvadcore":
            continue
        ours = [r for r in rows if r["kind"] == "lvadcore" and r["model"] == row["model"]]
        ok = [r for r in ours if at_least_as_accurate(r, row)]
        best = min(ok, key=lambda r: r["median_ms"]) if ok else min(ours, key=lambda r: r["median_ms"])
        row["ratio"] = row["median_ms"] / best["median_ms"]
        row["ratio_vs"] = best["peer"]
        row["equal_accuracy"] = bool(ok)

    load1 = os.getloadavg()
    meta = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "python": platform.python_version(),
        "lvadcore": lvadcore.__version__,
        "svzerod": sv_version,
        "scipy": scipy.__version__,
        "preset": args.preset,
        "duration_s": duration,
        "load_before": [round(x, 2) for x in load0],
        "load_after": [round(x, 2) for x in load1],
        "reference_gap_loop": gap,
        "loop_minus_full": model_change,
    }
    if args.json:
        text = json.dumps({"meta": meta, "rows": rows}, indent=1)
        if args.json == "-":
            print(text)
            return
        Path(args.json).write_text(text)
    print_table(meta, rows, markdown=args.markdown)


def print_table(meta: dict[str, Any], rows: list[dict[str, Any]], markdown: bool = False) -> None:
    """The peers table (plain text or markdown)."""
    head = ["model", "peer", "median ms", "min", "max", *[ERROR_LABELS[k] for k in ERROR_KEYS], "peer/ours"]
    body = []
    for r in rows:
        ratio = ""
        if "ratio" in r:
            ratio = f"{r['ratio']:.1f}x" + ("" if r["equal_accuracy"] else " (ours less accurate)")
        body.append(
            [
                r["model"],
                r["peer"],
                f"{r['median_ms']:.1f}",
                f"{r['min_ms']:.1f}",
                f"{r['max_ms']:.1f}",
                *[f"{r[k]:.2g}" if k in r else "-" for k in ERROR_KEYS],
                ratio,
            ]
        )
    d = meta["duration_s"]
    print(
        f"Peers, {meta['preset']} patient, pump off, {d:g} s, {meta['machine']}, python {meta['python']}, "
        f"scipy {meta['scipy']}, svzerod {meta['svzerod']}; load {meta['load_before'][0]:.1f} -> "
        f"{meta['load_after'][0]:.1f} (1-min avg)"
    )
    if markdown:
        print("| " + " | ".join(head) + " |")
        print("|---|---|" + "--:|" * (len(head) - 2))
        for b in body:
            print("| " + " | ".join(b) + " |")
    else:
        widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
        print("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
        for b in body:
            print("  ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)))
    if meta["reference_gap_loop"]:
        g = meta["reference_gap_loop"]
        c = meta["loop_minus_full"]
        print(
            f"loop references: lvadcore (near-rigid septum) vs exactly rigid: MAP {g['map']:.2g}, LVEDP "
            f"{g['lvedp']:.2g}, P_lv max {g['p_lv']:.2g} mmHg; the loop simplifications move MAP by "
            f"{c['map_mmhg']:+.2f} and LVEDP by {c['lvedp_mmhg']:+.2f} mmHg from the full model"
        )
    print(
        "peer/ours: peer median / median of the fastest lvadcore run that is at least as accurate in every "
        "error column"
    )
    fair = [r for r in rows if r.get("equal_accuracy")]
    parts = [f"{r['peer']} {r['ratio']:.0f}x" for r in fair if r["kind"] == "svzerod"]
    for model in dict.fromkeys(r["model"] for r in fair if r["kind"] == "solve_ivp"):
        ratios = [r["ratio"] for r in fair if r["kind"] == "solve_ivp" and r["model"] == model]
        parts.append(f"solve_ivp ({model}) {min(ratios):.0f}-{max(ratios):.0f}x")
    if parts:
        print("lvadcore is faster, at equal or better accuracy, than: " + "; ".join(parts))


if __name__ == "__main__":
    main()
