"""`python -m lvadcore.demo --out DIR`: the nominal patient at several pump speeds, table and figure."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from lvadcore.patient import Patient
from lvadcore.result import HEADLINE, SimulationResult
from lvadcore.simulate import simulate

SPEEDS_RPM = (0.0, 2000.0, 2400.0, 2800.0, 3200.0, 3600.0)
DURATION_S = 30.0
WAVEFORM_SPEED_RPM = 2800.0
# Columns of the demo table (CSV uses the keys, the screen the titles).
TABLE_COLUMNS = {
    "co_l_min": "CO (L/min)",
    "map_mmhg": "MAP (mmHg)",
    "preload_mmhg": "Preload, LVEDP (mmHg)",
    "pump_flow_l_min": "Qp mean (L/min)",
    "pump_flow_min_l_min": "Qp min (L/min)",
    "pump_flow_max_l_min": "Qp max (L/min)",
    "aortic_valve_flow_l_min": "Qav (L/min)",
}


def run_sweep(
    patient: Patient, speeds: Sequence[float] = SPEEDS_RPM, duration: float = DURATION_S
) -> tuple[pd.DataFrame, list[tuple[float, SimulationResult]]]:
    """One run per speed; the table holds the means of the last five beats of each."""
    assert set(TABLE_COLUMNS) <= {key for key, *_ in HEADLINE}
    results = [(rpm, simulate(patient, speed=rpm, duration=duration)) for rpm in speeds]
    rows = []
    for rpm, res in results:
        h = res.headline(last=5)
        rows.append({"speed_rpm": rpm, **{key: h[key] for key in TABLE_COLUMNS}})
    return pd.DataFrame(rows), results


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lvadcore.demo", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("demo-out"), help="output folder (demo-out)")
    parser.add_argument("--duration", type=float, default=DURATION_S, help="seconds per speed (30)")
    args = parser.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    from lvadcore.plots import plot_speed_sweep

    patient = Patient.from_preset("default")
    print(f"lvadcore demo: the nominal '{patient.preset}' patient, {args.duration:g} s at each speed")
    table, results = run_sweep(patient, duration=args.duration)
    shown = table.rename(columns={"speed_rpm": "speed (rpm)", **TABLE_COLUMNS})
    print(shown.to_string(index=False, float_format=lambda x: f"{x:8.2f}"))

    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = args.out / "demo_table.csv"
    png_path = args.out / "demo_waveforms.png"
    table.to_csv(csv_path, index=False, float_format="%.4f")
    plot_speed_sweep(results, png_path, waveform_speed=WAVEFORM_SPEED_RPM)
    print(f"wrote {csv_path} and {png_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
