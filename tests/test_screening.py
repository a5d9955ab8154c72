"""The clinical tuning's eligibility rule and the replacement of ineligible test patients
(lvadcore.screening), and the pump's inlet-suction flag per beat (Table V beside the paper's)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lvadcore import Patient, _core, simulate
from lvadcore.cohort import make_cohort
from lvadcore.errors import IneligibleCohortError
from lvadcore.evaluate import evaluate, inlet_suction
from lvadcore.protocol import Protocol
from lvadcore.screening import (
    INVALID,
    NEVER_IN_BOX,
    ONLY_ABOVE,
    ONLY_BELOW,
    ONLY_OUTSIDE,
    ineligibility,
    screen,
)

CLINICAL = Protocol(kind="paper")
PAPER = Protocol(kind="paper", tuning="paper")
BC = {n: i for i, (n, _) in enumerate(_core.beat_columns())}


def spelled_out(candidates: np.ndarray, band: tuple[float, float] = (3.0, 15.0)) -> str | None:
    """The rule of issue 36 written out again from the candidate rows (speed, CO, MAP, preload): a
    grid speed (1800 + k x 100 rpm) with CO 4-6 L/min, MAP 70-90 mmHg and preload in the band."""
    rows = [
        r for r in candidates.tolist() if abs((r[0] - 1800.0) / 100.0 - round((r[0] - 1800.0) / 100.0)) < 1e-9
    ]
    inside = [r[3] for r in rows if 4.0 <= r[1] <= 6.0 and 70.0 <= r[2] <= 90.0]
    if not inside:
        return NEVER_IN_BOX
    if any(band[0] <= p <= band[1] for p in inside):
        return None
    if all(p > band[1] for p in inside):
        return ONLY_ABOVE
    if all(p < band[0] for p in inside):
        return ONLY_BELOW
    return ONLY_OUTSIDE


def tune(params: list[float]) -> dict[str, Any]:
    return _core.run_job(CLINICAL.tune_job(params))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("overrides", "want"),
    [
        ({}, None),  # the nominal patient: 16.6 .. 11.8 mmHg inside the box
        ({"v_total": 3600.0}, ONLY_BELOW),  # 1.6 .. -2.3 mmHg inside the box
        ({"v_total": 5400.0}, ONLY_ABOVE),  # 24.2 .. 21.1 mmHg inside the box
        ({"r_sa": 1.9502}, NEVER_IN_BOX),  # twice the systemic resistance: MAP above 90 at CO >= 4
    ],
    ids=["eligible", "only-below", "only-above", "never-in-box"],
)
def test_hand_made_patients(overrides: dict[str, float], want: str | None) -> None:
    p = Patient("default").with_overrides(**overrides)
    res = tune([float(x) for x in p.values])
    assert spelled_out(np.asarray(res["candidates"])) == want
    assert ineligibility(res, CLINICAL, CLINICAL.preload_band) == want
    if want is None:
        # The clinical tuning's pick is inside the box and the band.
        rows = np.asarray(res["candidates"])
        pick = rows[np.argmin(np.abs(rows[:, 0] - res["speed"]))]
        assert res["in_box"] and 3.0 <= pick[3] <= 15.0


def test_edges_of_the_band_and_the_grid() -> None:
    def cands(*rows: tuple[float, float, float, float]) -> dict[str, Any]:
        return {"candidates": np.array(rows, dtype=np.float64)}

    box = (5.0, 80.0)
    # The band's edges are in; a refinement (off the 100 rpm grid) never makes a patient eligible.
    assert ineligibility(cands((2000.0, *box, 15.0)), CLINICAL, (3.0, 15.0)) is None
    assert ineligibility(cands((2000.0, *box, 3.0)), CLINICAL, (3.0, 15.0)) is None
    assert (
        ineligibility(cands((2000.0, *box, 15.01), (2050.0, *box, 10.0)), CLINICAL, (3.0, 15.0)) == ONLY_ABOVE
    )
    assert (
        ineligibility(cands((2000.0, *box, 2.0), (2100.0, *box, 16.0)), CLINICAL, (3.0, 15.0)) == ONLY_OUTSIDE
    )
    # The box's edges are in too; just outside it the patient is never in the box.
    assert ineligibility(cands((2000.0, 6.0, 90.0, 10.0)), CLINICAL, (3.0, 15.0)) is None
    assert ineligibility(cands((2000.0, 6.01, 90.0, 10.0)), CLINICAL, (3.0, 15.0)) == NEVER_IN_BOX


def test_screening_takes_the_first_eligible_draws_of_the_stream() -> None:
    cohort, tunings, unusable, rec = screen(6, 1001, CLINICAL, threads=2)
    assert cohort.n == 6 and not unusable and rec.accepted == 6 and rec.drawn == rec.draws[-1] + 1
    # Independently: tune each draw of the seed's stream and apply the spelled-out rule.
    stream = make_cohort(rec.drawn, 1001)
    want_draws, want_rejected = [], []
    for d in range(rec.drawn):
        why = spelled_out(np.asarray(tune(stream.params(d))["candidates"]))
        (want_draws.append(d) if why is None else want_rejected.append((d, why)))
    assert list(rec.draws) == want_draws and list(rec.rejected) == want_rejected
    np.testing.assert_array_equal(cohort.values, stream.values[want_draws])
    # The same with one thread, and the first rows of any longer draw of the seed are the same.
    again = screen(6, 1001, CLINICAL, threads=1)
    assert again[3] == rec
    np.testing.assert_array_equal(again[0].values, cohort.values)
    np.testing.assert_array_equal(make_cohort(rec.drawn + 40, 1001).values[: rec.drawn], stream.values)
    assert (
        make_cohort(20, 5, factor_shape=3.0).values[:7].tobytes()
        == make_cohort(7, 5, factor_shape=3.0).values.tobytes()
    )
    # Each tuning is the clinical one: inside the box, preload in the band.
    for t in tunings.values():
        rows = np.asarray(t["candidates"])
        assert t["in_box"] and 3.0 <= rows[np.argmin(np.abs(rows[:, 0] - t["speed"])), 3] <= 15.0
    doc = cohort.manifest()["screening"]
    assert doc["accepted_draws"] == want_draws and doc["drawn"] == rec.drawn
    assert sum(doc["rejections"].values()) == doc["rejected"] == len(want_rejected)


def test_paper_tuning_keeps_every_draw() -> None:
    cohort, tunings, unusable, rec = screen(4, 1001, PAPER, threads=2)
    np.testing.assert_array_equal(cohort.values, make_cohort(4, 1001).values)
    assert sorted(tunings) == [0, 1, 2, 3] and not unusable and rec.rejected == ()
    assert "screening" not in cohort.manifest()


def test_no_eligible_draw_within_the_bound_is_a_typed_error(tmp_path: Path) -> None:
    impossible = Protocol(kind="paper", preload_band=(40.0, 50.0))
    with pytest.raises(IneligibleCohortError) as e:
        screen(2, 1001, impossible, threads=2, max_draws=6)
    msg = str(e.value)
    assert "only 0 of 2" in msg and "6 draws" in msg and "40-50 mmHg" in msg and e.value.field == "patients"
    # The evaluation stops before it writes anything (the default bound: 100 draws per patient).
    out = tmp_path / "ev"
    with pytest.raises(IneligibleCohortError, match="100 draws"):
        evaluate(n_patients=1, seed=1001, protocol=impossible, scenarios="postural", out=out, progress=False)
    assert not out.exists()


def test_invalid_draws_are_rejected_with_their_reason() -> None:
    # A spread of 0.99 draws some parameters near zero: the core refuses those patients.
    cohort, _, _, rec = screen(2, 3, CLINICAL, spread=0.99, threads=2)
    reasons = dict(rec.rejected)
    assert cohort.n == 2 and INVALID in reasons.values()
    assert all(d in rec.details for d, r in rec.rejected if r == INVALID)


def test_inlet_suction_time_per_beat_against_the_lv_pressure() -> None:
    # The nominal patient at 4000 rpm: LV pressure below p_suc (1 mmHg) for part of every beat while
    # LVEDP stays positive. Counted again from the LV pressure sampled at every integration step.
    dt = _core.DEFAULT_DT
    res = simulate(Patient("default"), 4000.0, 60.0, fs=1.0 / dt)
    p_suc = Patient("default").get("p_suc")
    t, p_lv = res.t, res.p_lv
    beats = res.beats.tail(10)
    for b in beats.itertuples():
        inside = (t >= b.t_onset - 1e-9) & (t < b.t_onset + b.duration - 1e-9)
        by_hand = float((p_lv[inside] < p_suc).sum()) * dt
        assert b.inlet_suction_s == pytest.approx(by_hand, abs=2 * dt), b.Index
    # Shares of time at steady state, as issue 36 measured them: 22.5 % at 4000 rpm (LVEDP 1.8
    # mmHg), 6.5 % at 3400 rpm (LVEDP 3.9 mmHg).
    for rpm, share, lvedp, bs in ((4000.0, 0.225, 1.8, beats), (3400.0, 0.065, 3.9, None)):
        bs = simulate(Patient("default"), rpm, 60.0).beats.tail(10) if bs is None else bs
        assert float(bs["inlet_suction_s"].sum() / bs["duration"].sum()) == pytest.approx(share, abs=0.005)
        assert float(bs["preload"].mean()) == pytest.approx(lvedp, abs=0.1)
        assert inlet_suction(bs.drop(columns=[c for c in bs.columns if c not in BC]).to_numpy()).all()
    # At 2600 rpm the LV pressure stays above p_suc: no beat is flagged.
    low = simulate(Patient("default"), 2600.0, 60.0).beats.tail(10)
    assert (low["inlet_suction_s"] == 0).all()


def test_paper_tuning_reproduces_the_earlier_table5_on_seed_1001() -> None:
    # `--tuning paper` is the tuning evaluate had before the clinical rule: seed 1001 with the
    # shipped CNN gave 17 / 48, 18 / 49 and 21 / 53 runs with suction / congestion and Table IV
    # RMSE 0.839 mmHg (docs/results/2026-12-24-table5-clinical-tuning.md).
    ev = evaluate(n_patients=30, seed=1001, protocol=PAPER, threads=2, progress=False, figures=False)
    got = {
        v: (int(ev.table5.loc[v, "suction_runs"]), int(ev.table5.loc[v, "congestion_runs"]))
        for v in ev.table5.index
    }
    assert got == {"measured": (17, 48), "estimated": (18, 49), "constant": (21, 53)}
    assert float(ev.table4.loc["all", "rmse"]) == pytest.approx(0.8393, abs=5e-4)
    assert ev.config["screening"]["tuning"] == "paper" and ev.config["screening"]["drawn"] == 30


def test_the_evaluation_records_the_draw(tmp_path: Path) -> None:
    import json

    ev = evaluate(n_patients=3, seed=1001, scenarios="postural", out=tmp_path, progress=False, figures=False)
    doc = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))["config"]["screening"]
    # Draws 0 and 1 are admitted, 2-8 rejected (5 only above the band, 2 only below), 9 admitted.
    assert doc["drawn"] == 10 and doc["accepted_draws"] == [0, 1, 9]
    assert [r["draw"] for r in doc["rejected_draws"]] == list(range(2, 9))
    assert list(ev.patients["draw"]) == [0, 1, 9]
    report = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "3 of 10 draws admitted" in report and "only above the band 5" in report


def test_table4_is_the_same_on_one_and_two_threads() -> None:
    # The pooled pairs are summed in patient / scenario order, not in the order runs finish.
    a, b = (
        evaluate(n_patients=3, seed=1001, scenarios="postural,exercise", threads=t, progress=False).table4
        for t in (1, 2)
    )
    assert a.equals(b)
