"""Convergence study of the fixed-step integrator on the full model: error against a fine-step
reference versus cost, for both 4th-order schemes (classical RK4, exponential ETDRK4) at several
steps, at four operating points of the presets and in the six Table II scenarios (at a speed that
provokes suction). Prints the markdown tables of docs/model.md, "Integration and the step".

    python scripts/convergence_study.py [--duration 30] [--scenarios-only | --no-scenarios]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from lvadcore import _core, scenarios

COLS = [c for c, _ in _core.beat_columns()]
CHANNELS = [c for c, _ in _core.channels()]
NAMES = [d["name"] for d in _core.parameter_table()]
CASES = [("rk4", 1.0), ("rk4", 0.5), ("etd4", 5.0), ("etd4", 2.5), ("etd4", 1.25)]
REF = ("rk4", 1.0 / 32.0)


def run(
    preset: str, segments: list[tuple[float, float]], duration: float, case: tuple[str, float], **kw: Any
) -> tuple[dict[str, Any], float]:
    scheme, dt_ms = case
    t0 = time.perf_counter()
    out = _core.simulate(
        _core.preset_values(preset), segments, duration, dt=dt_ms * 1e-3, scheme=scheme, **kw
    )
    return out, time.perf_counter() - t0


def errors(
    out: dict[str, Any], ref: dict[str, Any], last_beats: int | None, last_samples: int | None
) -> list[float]:
    """Max |error| of beat MAP, preload (LVEDP), pump flow and LV pressure samples."""
    b, rb = np.asarray(out["beats"]), np.asarray(ref["beats"])
    n = min(len(b), len(rb))
    b, rb = (b[-last_beats:], rb[-last_beats:]) if last_beats else (b[:n], rb[:n])
    c, rc = np.asarray(out["channels"]), np.asarray(ref["channels"])
    sl = slice(-last_samples, None) if last_samples else slice(None)
    return [
        float(np.abs(b[:, COLS.index("map")] - rb[:, COLS.index("map")]).max()),
        float(np.abs(b[:, COLS.index("preload")] - rb[:, COLS.index("preload")]).max()),
        float(np.abs(c[CHANNELS.index("q_p"), sl] - rc[CHANNELS.index("q_p"), sl]).max()),
        float(np.abs(c[CHANNELS.index("p_lv"), sl] - rc[CHANNELS.index("p_lv"), sl]).max()),
    ]


HEADER = (
    "| {what} | scheme | requested dt (ms) | step used (ms) | cost per 120 s (ms) | MAP err (mmHg) "
    "| LVEDP err (mmHg) | max pump-flow err (L/min) | max LVP err (mmHg) |\n"
    "|---|---|---|---|---|---|---|---|---|"
)


def operating_points(duration: float) -> None:
    print(HEADER.format(what="preset, rpm"))
    for preset, rpm in [
        ("default", 2600.0),
        ("default", 3400.0),
        ("reference-table1", 2000.0),
        ("reference-lvhf", 4000.0),
    ]:
        segs = [(0.0, 0.0), (10.0, rpm)]
        ref, _ = run(preset, segs, duration, REF)
        for case in CASES:
            out, el = run(preset, segs, duration, case)
            e = errors(out, ref, 5, 5 * 200)
            print(
                f"| {preset}, {rpm:.0f} | {case[0]} | {case[1]:g} | {float(out['h']) * 1e3:.4g} "
                f"| {el * 120.0 / duration * 1e3:.0f} | " + " | ".join(f"{v:.1e}" for v in e) + " |"
            )
    print(
        f"\nReference: the same run with {REF[0]} at {REF[1]:g} ms. Errors over the last 5 beats / 5 s of a "
        f"{duration:g} s run (pump off 0-10 s, then constant speed)."
    )


def scenario_runs(rpm: float = 3600.0) -> None:
    base = dict(zip(NAMES, _core.preset_values("default"), strict=True))
    print()
    print(HEADER.format(what="scenario"))
    for key, sc in scenarios.table2().items():
        changes, shifts = sc.to_specs(base, 30.0)
        segs = [(0.0, 0.0), (10.0, rpm)]
        ref, _ = run("default", segs, 80.0, REF, changes=changes, shifts=shifts)
        for case in [("rk4", 1.0), ("etd4", 2.5), ("etd4", 5.0)]:
            out, el = run("default", segs, 80.0, case, changes=changes, shifts=shifts)
            e = errors(out, ref, None, None)
            print(
                f"| {key} | {case[0]} | {case[1]:g} | {float(out['h']) * 1e3:.4g} "
                f"| {el * 120.0 / 80.0 * 1e3:.0f} | " + " | ".join(f"{v:.1e}" for v in e) + " |"
            )
    print(
        f"\nDefault patient at {rpm:.0f} rpm from 10 s (LV pressure falls below the 1 mmHg suction "
        "threshold), "
        "scenario at 30 s, 80 s run; errors over every beat and sample against the same run with "
        f"{REF[0]} at {REF[1]:g} ms."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--scenarios-only", action="store_true")
    ap.add_argument("--no-scenarios", action="store_true")
    args = ap.parse_args()
    if not args.scenarios_only:
        operating_points(args.duration)
    if not args.no_scenarios:
        scenario_runs()
    print(f"\nDefault: {_core.DEFAULT_SCHEME} at dt = {_core.DEFAULT_DT * 1e3:g} ms.")


if __name__ == "__main__":
    main()
