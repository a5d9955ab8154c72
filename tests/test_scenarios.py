"""Scenario data: Table II values and units, the interpretation options, TOML errors, and what each
of the six scenarios does to the nominal patient."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from lvadcore import _core, errors
from lvadcore import scenarios as sc
from lvadcore.cohort import make_cohort
from lvadcore.protocol import Protocol


def _nominal() -> dict[str, float]:
    names = [r["name"] for r in _core.parameter_table()]
    return dict(zip(names, _core.preset_values("default"), strict=True))


def test_unit_conversion_and_table2_values() -> None:
    assert sc.dyn(1333.22) == 1.0
    t = sc.table2()
    assert tuple(t) == sc.TABLE2
    value = {name: {c.param: c.value for c in s.changes} for name, s in t.items()}
    assert value["rising_pvr"]["r_pa"] == pytest.approx(500 / 1333.22)
    assert value["falling_pvr"]["r_pa"] == pytest.approx(0.030, abs=1e-4)
    assert value["rising_svr"]["r_sa"] == pytest.approx(1.950, abs=1e-3)
    assert value["falling_svr"]["r_sa"] == pytest.approx(0.450, abs=1e-3)
    assert value["exercise"]["r_sa"] == pytest.approx(0.5025, abs=1e-3)
    # The baselines the core uses are Table II's 100 and 1300 dyn*s/cm^5.
    base = _nominal()
    assert base["r_pa"] == pytest.approx(sc.dyn(100), rel=1e-3)
    assert base["r_sa"] == pytest.approx(sc.dyn(1300), rel=1e-3)
    for name in ("rising_pvr", "falling_pvr", "rising_svr", "falling_svr"):
        assert all(c.tau == 0.0 for c in t[name].changes), "Table II resistance changes are steps"
    assert all(c.tau == 10.0 for c in t["exercise"].changes)


def test_interpretations_default_and_alternatives() -> None:
    base = _nominal()
    d = sc.table2()
    ch, sh = d["exercise"].to_specs(base, 70.0)
    assert ("t_c", 70.0, "factor", 0.75, 10.0) in ch
    assert ("vu_sv", 70.0, "absolute", base["vu_sv"] - 500.0, 10.0) in ch
    assert sh == []
    ch, sh = d["postural"].to_specs(base, 70.0)
    assert ch == [] and sh == [("sa", "outside", 300.0, 70.0, 10.0)]

    alt = sc.table2(sc.Interpretation("absolute", "transfer", "unstressed", tau=5.0))
    ch, sh = alt["exercise"].to_specs(base, 30.0)
    assert ("t_c", 30.0, "absolute", 0.75, 5.0) in ch
    assert not any(c[0] == "vu_sv" for c in ch)
    assert sh == [("sv", "ra", 500.0, 30.0, 5.0)]
    ch, sh = alt["postural"].to_specs(base, 30.0)
    assert ch == [("vu_sa", 30.0, "absolute", base["vu_sa"] + 300.0, 5.0)] and sh == []

    # The delta is taken from each patient's own (randomised) base value.
    c = make_cohort(2, 3)
    a, b = (d["exercise"].to_specs(c.base(i))[0] for i in range(2))
    vu = next(x[3] for x in a if x[0] == "vu_sv"), next(x[3] for x in b if x[0] == "vu_sv")
    assert vu[0] == c.base(0)["vu_sv"] - 500 and vu[1] == c.base(1)["vu_sv"] - 500

    with pytest.raises(errors.InvalidValueError, match="exercise_hr"):
        sc.Interpretation("fast")  # type: ignore[arg-type]
    with pytest.raises(errors.InvalidValueError, match="tau"):
        sc.Interpretation(tau=0.0)


def test_select() -> None:
    assert [s.name for s in sc.select("all")] == list(sc.TABLE2)
    assert [s.name for s in sc.select("postural, rising_svr")] == ["postural", "rising_svr"]
    with pytest.raises(errors.UnknownNameError, match="did you mean 'postural'"):
        sc.select("postura")
    with pytest.raises(errors.InvalidValueError):
        sc.select("")


GOOD = """
[[scenario]]
name = "mild_vasodilation"
description = "R_sa 1300 -> 900 dyn, slow"
[[scenario.change]]
param = "r_sa"
value_dyn = 900
tau = 20
[[scenario.heart_rate]]
bpm = 90
[[scenario.shift]]
from = "sv"
to = "outside"
volume_ml = 200
delay = 5
"""


def test_toml_good(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(GOOD)
    (s,) = sc.load_toml(p)
    ch, sh = s.to_specs(_nominal(), 70.0)
    assert ch[0] == ("r_sa", 70.0, "absolute", pytest.approx(900 / 1333.22), 20.0)
    assert ch[1] == ("t_c", 70.0, "absolute", pytest.approx(60 / 90), 0.0)
    assert sh == [("sv", "outside", 200.0, 75.0, 10.0)]
    # The core accepts what the TOML produced.
    out = _core.run_job(
        Protocol(t_pump_on=2, t_scenario=4, t_end=6).program_job(list(_nominal().values()), 2600, ch, sh)
    )
    assert out["channels"].shape[1] == 6 * 200


@pytest.mark.parametrize(
    ("text", "error", "match"),
    [
        ("[[scenario]\nname=", errors.FormatError, "malformed TOML"),
        ("[[scenario]]\nname = 'x'\n", errors.FormatError, "changes nothing"),
        (
            "[[scenario]]\nname = 'a b'\n[[scenario.change]]\nparam='r_sa'\nvalue=1\n",
            errors.InvalidValueError,
            "name",
        ),
        (
            "[[scenario]]\nname = 'postural'\n[[scenario.change]]\nparam='r_sa'\nvalue=1\n",
            errors.InvalidValueError,
            "already used",
        ),
        ("[[scenario]]\nname = 'x'\ncolour = 1\n", errors.FormatError, "unknown key 'colour'"),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.change]]\nparam='r_zz'\nvalue=1\n",
            errors.UnknownNameError,
            "r_zz",
        ),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.change]]\nparam='r_sa'\nvalue=99\n",
            errors.InvalidValueError,
            "0.01 <= value <= 20",
        ),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.change]]\nparam='r_sa'\nvalue=1\nfactor=2\n",
            errors.FormatError,
            "exactly one",
        ),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.change]]\nparam='e_sa'\nvalue_dyn=100\n",
            errors.InvalidValueError,
            "not a resistance",
        ),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.change]]\nparam='r_sa'\nfactor=-1\n",
            errors.InvalidValueError,
            "0 < factor",
        ),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.change]]\nparam='r_sa'\nfactor=2\ntau=-1\n",
            errors.InvalidValueError,
            "tau",
        ),
        ("[[scenario]]\nname = 'x'\n[[scenario.heart_rate]]\nbpm=400\n", errors.InvalidValueError, "bpm"),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.shift]]\nfrom='sv'\nto='brain'\nvolume_ml=1\n",
            errors.UnknownNameError,
            "brain",
        ),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.shift]]\nfrom='sv'\nto='sv'\nvolume_ml=1\n",
            errors.InvalidValueError,
            "equals",
        ),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.shift]]\nfrom='sv'\nto='ra'\nvolume_ml=1e6\n",
            errors.InvalidValueError,
            "5000",
        ),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.shift]]\nfrom='sv'\nto='ra'\nvolume_ml=10\ntau=0\n",
            errors.InvalidValueError,
            "0 < tau",
        ),
        (
            "[[scenario]]\nname = 'x'\n[[scenario.shift]]\nfrom='sv'\nto='ra'\nvolume_ml='ten'\n",
            errors.InvalidValueError,
            "volume_ml",
        ),
    ],
)
def test_toml_errors(tmp_path: Path, text: str, error: type[Exception], match: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(error, match=match) as info:
        sc.load_toml(p)
    assert isinstance(info.value, errors.LvadError) and isinstance(info.value, ValueError)


def test_toml_unreadable(tmp_path: Path) -> None:
    with pytest.raises(errors.FormatError, match="cannot read"):
        sc.load_toml(tmp_path / "missing.toml")


# -- each scenario changes what it should --------------------------------------------------------

ON, T0, END = 5.0, 30.0, 80.0


def _run(s: sc.Scenario) -> tuple[dict[str, float], dict[str, float]]:
    """Means of the 5 beats before the scenario and of the last 5 beats."""
    base = _nominal()
    ch, shifts = s.to_specs(base, T0)
    out = _core.run_job(
        Protocol(t_pump_on=ON, t_scenario=T0, t_end=END).program_job(list(base.values()), 2600, ch, shifts)
    )
    cols = [c for c, _ in _core.beat_columns()]
    b = out["beats"]
    t = b[:, cols.index("t_onset")]
    before, after = b[(t < T0)][-5:], b[-5:]
    return (
        {c: float(np.mean(before[:, i])) for i, c in enumerate(cols)},
        {c: float(np.mean(after[:, i])) for i, c in enumerate(cols)},
    )


@pytest.fixture(scope="module")
def effects() -> dict[str, tuple[dict[str, float], dict[str, float]]]:
    runs = {name: _run(s) for name, s in sc.table2().items()}
    alt = sc.table2(sc.Interpretation("absolute", "transfer", "unstressed"))
    runs["exercise_alt"] = _run(alt["exercise"])
    runs["postural_alt"] = _run(alt["postural"])
    return runs


def test_pvr(effects: dict[str, tuple[dict[str, float], dict[str, float]]]) -> None:
    b, a = effects["rising_pvr"]
    assert a["mpap"] > b["mpap"] + 3 and a["preload"] < b["preload"] and a["co"] < b["co"]
    b, a = effects["falling_pvr"]
    assert a["mpap"] < b["mpap"] and a["preload"] > b["preload"]


def test_svr(effects: dict[str, tuple[dict[str, float], dict[str, float]]]) -> None:
    b, a = effects["rising_svr"]
    assert a["map"] > b["map"] + 10 and a["q_p_mean"] < b["q_p_mean"]
    b, a = effects["falling_svr"]
    assert a["map"] < b["map"] - 10 and a["q_p_mean"] > b["q_p_mean"]


def test_exercise(effects: dict[str, tuple[dict[str, float], dict[str, float]]]) -> None:
    for key in ("exercise", "exercise_alt"):
        b, a = effects[key]
        assert a["hr"] == pytest.approx(b["hr"] * 4 / 3 if key == "exercise" else 80.0, rel=0.03)
        assert a["co"] > b["co"] + 0.3, key
        assert a["map"] < b["map"], key
    # Mobilising 500 mL of unstressed venous blood sustains a higher filling than the transfer.
    assert effects["exercise"][1]["rap"] > effects["exercise_alt"][1]["rap"]


def test_postural(effects: dict[str, tuple[dict[str, float], dict[str, float]]]) -> None:
    for key in ("postural", "postural_alt"):
        b, a = effects[key]
        assert a["preload"] < b["preload"] - 0.5, key
        assert a["map"] < b["map"], key
        assert math.isfinite(a["co"])
