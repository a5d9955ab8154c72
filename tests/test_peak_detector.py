"""The real-time pump-flow peak detector finds one peak per true beat across the six scenarios
(scripts/peak_detector_check.py reports the counts on a larger cohort).

Measured with `python scripts/peak_detector_check.py --patients 4` (4 patients x 6 scenarios x 4
speeds, 7908 beats): 14 misses and 24 extras (0.48 %; 112 and 22, 1.7 %, before the slope envelope
stopped learning the refill after a suction notch and plateau confirmation was switched off), most
of them at 3000-3400 rpm where suction shapes the waveform. The 2-patient cohort below had 2 misses +
extras in 2396 beats (0.5 % in falling SVR, 0 elsewhere); the bound (2 % of the beats per scenario)
guards against a return to the earlier level.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from lvadcore import _core, cohort, scenarios

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("peak_check", ROOT / "scripts" / "peak_detector_check.py")
assert spec is not None and spec.loader is not None
check = importlib.util.module_from_spec(spec)
spec.loader.exec_module(check)


@pytest.mark.parametrize("name", list(scenarios.table2()))
def test_one_peak_per_beat(name: str) -> None:
    c = cohort.make_cohort(2, 11)
    beats = bad = 0
    for values in c.values:
        for speed in (2000.0, 3400.0):
            b, m, e = check.count([float(v) for v in values], scenarios.table2()[name], speed)
            beats += b
            bad += m + e
    assert beats > 300
    assert bad <= 0.02 * beats, f"{bad} misses + extras in {beats} beats"


def test_causal_and_robust_to_dropouts() -> None:
    out = _core.simulate(_core.preset_values("default"), [(0.0, 2600.0)], 30.0)
    q = np.asarray(out["channels"])[[c for c, _ in _core.channels()].index("q_p")]
    full = _core.detect_peaks(q.tolist())
    # Causal: peaks found on a prefix are exactly the full run's peaks confirmed within it.
    prefix = _core.detect_peaks(q[:3000].tolist())
    assert prefix == [p for p in full if p < 3000 - 30][: len(prefix)]
    # Dropouts (NaN samples) neither crash the detector nor add peaks.
    qd = q.copy()
    qd[::97] = np.nan
    assert abs(len(_core.detect_peaks(qd.tolist())) - len(full)) <= 1
