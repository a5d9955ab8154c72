"""Regenerate the golden reference runs of the presets (tests/golden/presets.json).

Each golden run: preset, constant speed from t = 0, 60 s with classical RK4 at 1 ms (the reference
scheme; the default ETDRK4 step is checked against these runs within the accuracy tolerances of
tests/test_golden.py); stored are the means
of the last five beats (every beat column) and LV pressure and pump flow at 20 instants of the last
second. tests/test_golden.py reruns them and compares within the tolerances stored in the file.
Regenerate only for an intended model change, and say why in the commit message.

    python scripts/regen_golden.py
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from lvadcore import _core

OUT = Path(__file__).resolve().parents[1] / "tests" / "golden" / "presets.json"
SPEEDS = [0.0, 2000.0, 2600.0, 3400.0]
DURATION = 60.0
# Tolerances: the model is deterministic and dissipative, so reruns agree to rounding; the bounds
# leave room for libm differences between platforms (exp/sin last-bit) amplified over 60 s.
ABS_TOL = 1e-6
REL_TOL = 1e-7


SCHEME = "rk4"
DT = 1e-3


def golden_run(preset: str, rpm: float, scheme: str = SCHEME, dt: float = DT) -> dict[str, Any]:
    out = _core.simulate(_core.preset_values(preset), [(0.0, rpm)], DURATION, dt=dt, scheme=scheme)
    beats = np.asarray(out["beats"])
    cols = [c for c, _ in _core.beat_columns()]
    chans = [c for c, _ in _core.channels()]
    ch = np.asarray(out["channels"])
    idx = np.linspace(ch.shape[1] - 200, ch.shape[1] - 1, 20).astype(int)
    return {
        "preset": preset,
        "rpm": rpm,
        "duration_s": DURATION,
        "beats_mean_last5": dict(zip(cols, beats[-5:].mean(axis=0).tolist(), strict=True)),
        "sample_index": idx.tolist(),
        "p_lv": ch[chans.index("p_lv"), idx].tolist(),
        "q_p": ch[chans.index("q_p"), idx].tolist(),
    }


def main() -> None:
    runs = [golden_run(p, s) for p in _core.preset_names() for s in SPEEDS]
    doc = {
        "lvadcore_version": _core.__version__,
        "scheme": SCHEME,
        "dt_s": DT,
        "abs_tol": ABS_TOL,
        "rel_tol": REL_TOL,
        "runs": runs,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {len(runs)} golden runs to {OUT}")


if __name__ == "__main__":
    main()
