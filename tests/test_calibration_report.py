"""scripts/calibration_report.py's parameter overrides, and the paper-level preset they describe."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from lvadcore import _core
from lvadcore.errors import InvalidValueError

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location(
    "calibration_report", ROOT / "scripts" / "calibration_report.py"
)
assert spec is not None and spec.loader is not None
report = importlib.util.module_from_spec(spec)
spec.loader.exec_module(report)


def test_paper_level_is_default_with_the_set_blood_volume() -> None:
    # The preset is the default with v_total 4100 mL and nothing else: the same vector bit for bit.
    assert report.preset_values("default", {"v_total": 4100.0}) == list(_core.preset_values("paper-level"))
    assert report.preset_values("default", {}) == list(_core.preset_values("default"))


def test_overrides_are_checked_against_the_parameter_range() -> None:
    with pytest.raises(InvalidValueError) as e:
        report.preset_values("default", {"v_total": -1.0})
    assert e.value.field == "v_total"
