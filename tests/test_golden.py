"""Golden reference runs of the presets, regenerated only by scripts/regen_golden.py."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = json.loads((ROOT / "tests" / "golden" / "presets.json").read_text())

spec = importlib.util.spec_from_file_location("regen_golden", ROOT / "scripts" / "regen_golden.py")
assert spec is not None and spec.loader is not None
regen = importlib.util.module_from_spec(spec)
spec.loader.exec_module(regen)


@pytest.mark.parametrize("golden", DOC["runs"], ids=lambda g: f"{g['preset']}-{g['rpm']:.0f}")
def test_golden_run(golden: dict) -> None:
    got = regen.golden_run(golden["preset"], golden["rpm"])
    tol = {"atol": DOC["abs_tol"], "rtol": DOC["rel_tol"]}
    for key, want in golden["beats_mean_last5"].items():
        np.testing.assert_allclose(got["beats_mean_last5"][key], want, err_msg=key, **tol)
    np.testing.assert_allclose(got["p_lv"], golden["p_lv"], **tol)
    np.testing.assert_allclose(got["q_p"], golden["q_p"], **tol)


# The default scheme (ETDRK4 at 2.5 ms) against the RK4 1 ms goldens: its accuracy, not rounding.
# Measured worst deviations over the 16 runs: 0.019 mmHg (LV pressure samples; peak 0.018), 0.016 mL
# (ESV), 0.004 L/min (CO), 0.0014 mmHg (preload). The bounds are about 3x those; they are far below
# the estimator's error (paper RMSE 0.84 mmHg) and the flow sensor's noise (0.38 L/min).
DEFAULT_ATOL = 0.05


@pytest.mark.parametrize("golden", DOC["runs"], ids=lambda g: f"{g['preset']}-{g['rpm']:.0f}")
def test_default_scheme_matches_golden(golden: dict) -> None:
    from lvadcore import _core

    got = regen.golden_run(golden["preset"], golden["rpm"], _core.DEFAULT_SCHEME, _core.DEFAULT_DT)
    for key, want in golden["beats_mean_last5"].items():
        np.testing.assert_allclose(got["beats_mean_last5"][key], want, atol=DEFAULT_ATOL, rtol=0, err_msg=key)
    np.testing.assert_allclose(got["p_lv"], golden["p_lv"], atol=DEFAULT_ATOL, rtol=0)
    np.testing.assert_allclose(got["q_p"], golden["q_p"], atol=DEFAULT_ATOL, rtol=0)


def test_golden_covers_every_preset() -> None:
    from lvadcore import _core

    assert {g["preset"] for g in DOC["runs"]} == set(_core.preset_names())
