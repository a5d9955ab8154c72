"""Patient construction, overrides, dict/TOML round trips; names and order come from _core."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import lvadcore
from lvadcore import Patient, _core


def test_default_is_the_default_preset() -> None:
    p = Patient()
    assert p.preset == "default"
    assert dict(p.overrides) == {}
    assert p.values.tolist() == _core.preset_values("default")
    assert p == Patient.from_preset()


@pytest.mark.parametrize("name", _core.preset_names())
def test_every_preset_loads(name: str) -> None:
    p = Patient.from_preset(name)
    assert p.values.shape == (len(_core.parameter_table()),)
    assert p.values.tolist() == _core.preset_values(name)


def test_names_and_order_come_from_core() -> None:
    names = [row["name"] for row in _core.parameter_table()]
    assert list(Patient().names) == names
    assert list(lvadcore.parameter_table().index) == names
    assert lvadcore.presets() == tuple(_core.preset_names())


def test_overrides_change_exactly_one_value() -> None:
    base = Patient()
    p = Patient.from_preset("default", e_es_lvf=1.2)
    i = list(base.names).index("e_es_lvf")
    diff = np.flatnonzero(p.values != base.values)
    assert diff.tolist() == [i]
    assert p.get("e_es_lvf") == 1.2
    assert p.overrides == {"e_es_lvf": 1.2}


def test_with_overrides_is_new_and_cumulative() -> None:
    a = Patient().with_overrides(e_es_lvf=1.2)
    b = a.with_overrides(r_sa=1.1)
    assert a.overrides == {"e_es_lvf": 1.2}
    assert b.overrides == {"e_es_lvf": 1.2, "r_sa": 1.1}
    assert b.with_overrides(e_es_lvf=2.0).get("e_es_lvf") == 2.0


def test_ints_and_numpy_numbers_are_accepted_as_floats() -> None:
    p = Patient().with_overrides(v_total=5000, e_es_lvf=np.float32(1.5), t_c=np.int64(1))
    assert isinstance(p.overrides["v_total"], float)
    assert p.get("e_es_lvf") == pytest.approx(1.5)


def test_patient_is_frozen_and_hashable() -> None:
    p = Patient().with_overrides(e_es_lvf=1.2)
    with pytest.raises(AttributeError):
        p.preset = "reference-lvhf"  # type: ignore[misc]
    with pytest.raises(TypeError):
        p.overrides["e_es_lvf"] = 3.0  # type: ignore[index]
    with pytest.raises(ValueError, match="read-only"):
        p.values[0] = 1.0
    assert {p, Patient().with_overrides(e_es_lvf=1.2)} == {p}


def test_dict_round_trip_and_flat_form() -> None:
    p = Patient.from_preset("reference-lvhf", r_sa=1.3, e_es_lvf=0.9)
    assert Patient.from_dict(p.to_dict()) == p
    flat = Patient.from_dict({"preset": "reference-lvhf", "r_sa": 1.3, "e_es_lvf": 0.9})
    mixed = Patient.from_dict({"preset": "reference-lvhf", "r_sa": 1.3, "overrides": {"e_es_lvf": 0.9}})
    assert flat == p == mixed
    assert Patient.from_dict({}) == Patient()


@pytest.mark.parametrize(("key", "meant"), [("overides", "overrides"), ("presett", "preset")])
def test_a_misspelt_key_suggests_the_key(key: str, meant: str) -> None:
    """Read as a flat parameter name, 'overides' suggested parameters; it is a misspelt key."""
    with pytest.raises(
        lvadcore.errors.UnknownNameError, match=f"unknown key '{key}'; did you mean '{meant}'"
    ):
        Patient.from_dict({key: {"e_es_lvf": 1.2} if meant == "overrides" else "default"})
    with pytest.raises(lvadcore.errors.UnknownNameError, match="did you mean 'e_es_lvf'"):
        Patient.from_dict({"e_es_lvff": 1.2})  # a misspelt parameter still suggests parameters


def test_from_toml(tmp_path: Path) -> None:
    f = tmp_path / "patient.toml"
    f.write_text('preset = "reference-table1"\n\n[overrides]\ne_es_lvf = 1.5\nv_total = 5100\n')
    p = Patient.from_toml(f)
    assert p.preset == "reference-table1"
    assert p.overrides == {"e_es_lvf": 1.5, "v_total": 5100.0}
    flat = tmp_path / "flat.toml"
    flat.write_text("e_es_lvf = 1.5\n")
    assert Patient.from_toml(str(flat)) == Patient().with_overrides(e_es_lvf=1.5)


def test_from_values_round_trip() -> None:
    p = Patient().with_overrides(e_es_lvf=1.2, r_sa=1.1)
    assert Patient.from_values(p.values) == p
    assert Patient.from_values(p.values.tolist()).overrides == p.overrides


def test_parameter_table_frame() -> None:
    p = Patient().with_overrides(e_es_lvf=1.2)
    df = p.parameter_table()
    assert list(df.index) == list(p.names)
    assert {"value", "unit", "nominal", "min", "max", "table1", "source", "overridden"} <= set(df.columns)
    assert df.loc["e_es_lvf", "value"] == 1.2
    assert bool(df.loc["e_es_lvf", "overridden"])
    assert int(df["overridden"].sum()) == 1
    assert (df["min"] <= df["value"]).all() and (df["value"] <= df["max"]).all()
