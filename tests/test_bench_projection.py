"""The `reproduce --full` projection of benchmarks/run_all.py adds the stages the reproduction runs:
no final fit with the default fold ensemble, 1000 more iterations with `[model] estimator = "final"`."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest

from lvadcore import reproduce_config

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from run_all import projection

CASES = ("FFDL-MFAC, CNN feedback, per sample", "FFDL-MFAC, measured feedback", "constant speed")


def _inputs() -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    cl = {
        "rows": [{"case": c, "median_ms": 30.0, "min_ms": 25.0, "max_ms": 40.0} for c in CASES],
        "meta": {"tune_ms": {"median": 100.0, "min": 90.0, "max": 120.0}},
    }
    co = {
        "rows": [
            {"threads": 1, "median_runs_s": 10.0, "min_runs_s": 9.0, "max_runs_s": 11.0},
            {"threads": 2, "median_runs_s": 20.0, "min_runs_s": 18.0, "max_runs_s": 22.0},
        ]
    }
    tr = {"median_s": 0.3, "min_s": 0.25, "max_s": 0.4, "workers": {"effective_s_per_iteration": 0.15}}
    return cl, co, tr


def test_projection_by_estimator(monkeypatch: pytest.MonkeyPatch) -> None:
    full = reproduce_config.FULL
    iters, folds = full["training"]["iterations"], full["cv"]["folds"]
    assert full["model"]["estimator"] == "folds"
    stages = projection(*_inputs())
    assert stages["model"] == (0.0, 0.0, 0.0)
    assert stages["train_data"][0] == pytest.approx(2400 / 20.0 / 60)
    assert stages["cv"][0] == pytest.approx(folds * iters * 0.15 / 60)
    # 30 tune jobs + 30 x 6 x (30 ms x 3) on one core, over the 2-thread speed-up of 2
    assert stages["evaluate"][0] == pytest.approx((30 * 100.0 + 180 * 90.0) / 1e3 / 2 / 60)
    assert stages["reference"] == stages["evaluate"]  # the shipped CNN through the same loop
    assert stages["total"][0] == pytest.approx(sum(v[0] for k, v in stages.items() if k != "total"))

    monkeypatch.setitem(full, "model", {"estimator": "final"})
    final = projection(*_inputs())
    assert final["model"] == pytest.approx((iters * 0.3 / 60, iters * 0.25 / 60, iters * 0.4 / 60))
    assert final["total"][0] == pytest.approx(stages["total"][0] + iters * 0.3 / 60)

    monkeypatch.setitem(full, "reference", {"model": "off"})
    assert projection(*_inputs())["reference"] == (0.0, 0.0, 0.0)


def test_projection_needs_every_benchmark() -> None:
    cl, co, tr = _inputs()
    assert projection(None, co, tr) == {}
    assert projection(cl, None, tr) == {}
    assert projection(cl, co, None) == {}
