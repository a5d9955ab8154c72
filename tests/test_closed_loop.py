"""The closed loop through `_core` jobs: invariants over random patients and every scenario (measured
and CNN feedback), tracking on the nominal patient, and one code path for both feedback sources."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lvadcore import _core
from lvadcore.cohort import make_cohort
from lvadcore.control import KERNELS, ControllerConfig
from lvadcore.protocol import Protocol
from lvadcore.scenarios import TABLE2, table2
from tiny_cnn import write_tiny_cnn

PAPER = Protocol(kind="paper")
# Shorter but with every phase: 5 s after the scenario time is enough for a hazard to show.
SHORT = Protocol(kind="paper", t_pump_on=10.0, t_control=25.0, t_scenario=30.0, t_end=50.0)
CH = {n: i for i, (n, _) in enumerate(_core.channels())}
BC = {n: i for i, (n, _) in enumerate(_core.beat_columns())}
NOMINAL = list(_core.preset_values("default"))
FS = _core.DEFAULT_FS


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> str:
    return str(write_tiny_cnn(tmp_path_factory.mktemp("cnn") / "tiny.safetensors"))


def run_all(jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    runner = _core.BatchRunner(jobs, threads=0)  # type: ignore[arg-type]
    runner.join()
    out: dict[int, dict[str, Any]] = {}
    for i, res, err in runner.poll():
        assert err is None, f"job {i} failed: {err}"
        assert res is not None
        out[i] = res
    return [out[i] for i in range(len(jobs))]


def closed_loop_job(
    proto: Protocol, params: list[float], tuned: float, scenario: str, cfg: ControllerConfig
) -> dict[str, Any]:
    base = dict(zip([r["name"] for r in _core.parameter_table()], params, strict=True))
    changes, shifts = table2()[scenario].to_specs(base, proto.t_scenario)
    job = proto.protocol_job(params, tuned, changes, shifts)
    job.update(kind="closed_loop", controller=cfg.job())
    return job


def test_invariants_random_patients_all_scenarios(model: str) -> None:
    cohort = make_cohort(3, seed=4242)
    tunes = run_all([SHORT.tune_job(cohort.params(p)) for p in range(cohort.n)])
    cfgs = [ControllerConfig(), ControllerConfig(feedback="cnn", model=model)]
    plan = [(p, sc, c) for p in range(cohort.n) for sc in TABLE2 for c in cfgs]
    jobs = [closed_loop_job(SHORT, cohort.params(p), tunes[p]["speed"], sc, c) for p, sc, c in plan]
    for (p, sc, cfg), res in zip(plan, run_all(jobs), strict=True):
        where = f"patient {p}, {sc}, {cfg.feedback}"
        assert np.isfinite(res["channels"]).all(), where
        assert np.isfinite(res["beats"]).all(), where
        assert np.isfinite(res["target_preload"]), where
        speed = res["channels"][CH["speed"]]
        on = speed[int(SHORT.t_pump_on * FS) + 1 :]
        assert on.min() >= _core.SPEED_MIN_RPM and on.max() <= _core.SPEED_MAX_RPM, where
        assert (speed[: int(SHORT.t_pump_on * FS)] == 0).all(), where
        assert res["controller"] == "ffdl-mfac", where
        est = res["estimates"]
        if cfg.feedback == "cnn":
            assert len(est) > 10 and np.isfinite(est[:, [0, 2]]).all(), where
        else:
            assert est.shape == (0, 4), where


@pytest.fixture(scope="module")
def nominal_tuned() -> float:
    return float(_core.run_job(PAPER.tune_job(NOMINAL))["speed"])  # type: ignore[arg-type]


# Scenarios whose target the nominal patient cannot reach in 1800-4000 rpm (the speed then stays at
# the limit). Under the paper's printed tuning the nominal patient started at a higher preload and
# falling SVR drove the speed to 1800 rpm; under the clinical tuning (the default, target 11.1 mmHg
# at 2650 rpm) every scenario's target is reachable.
AT_LIMIT: dict[str, float] = {}


def test_tracking_nominal_patient_every_scenario(nominal_tuned: float) -> None:
    jobs = [closed_loop_job(PAPER, NOMINAL, nominal_tuned, sc, ControllerConfig()) for sc in TABLE2]
    for sc, res in zip(TABLE2, run_all(jobs), strict=True):
        pre = res["beats"][:, BC["preload"]]
        speed = res["channels"][CH["speed"]]
        err = abs(pre[-5:].mean() - res["target_preload"])
        if sc in AT_LIMIT:
            assert speed[-1] == pytest.approx(AT_LIMIT[sc], abs=0.5), sc
            assert err > 0.5, f"{sc}: the target became reachable; drop it from AT_LIMIT"
        else:
            assert err < 1.0, (
                f"{sc}: last-5-beat preload {pre[-5:].mean():.2f} vs {res['target_preload']:.2f}"
            )
            assert _core.SPEED_MIN_RPM < speed[-1] < _core.SPEED_MAX_RPM, sc


def test_measured_and_cnn_share_the_code_path_until_t_control(model: str, nominal_tuned: float) -> None:
    jobs = [
        closed_loop_job(PAPER, NOMINAL, nominal_tuned, "rising_pvr", ControllerConfig(feedback=fb, model=m))
        for fb, m in (("measured", None), ("cnn", model))
    ]
    meas, cnn = run_all(jobs)
    i0 = int(PAPER.t_control * FS)
    assert np.array_equal(meas["channels"][:, :i0], cnn["channels"][:, :i0])
    # Beats that end before t_control (a beat's row summarises its whole duration).
    b = meas["beats"]
    before = b[:, BC["t_onset"]] + b[:, BC["duration"]] <= PAPER.t_control
    assert before.sum() > 20
    assert np.array_equal(meas["beats"][before], cnn["beats"][: before.sum()])
    assert meas["target_preload"] == cnn["target_preload"]
    assert meas["controller"] == cnn["controller"] == "ffdl-mfac"
    # After t_control the feedback differs (the tiny CNN is not a preload estimator).
    assert not np.array_equal(
        meas["channels"][CH["speed"], i0 + 400 :], cnn["channels"][CH["speed"], i0 + 400 :]
    )
    # The estimates pair each CNN value with its beat's measured preload.
    est = cnn["estimates"]
    onsets = set(cnn["beats"][:, BC["t_onset"]].tolist())
    paired = est[np.isfinite(est[:, 1]) & (est[:, 1] <= max(onsets))]  # the last beat may be unfinished
    assert len(paired) > 50 and all(t in onsets for t in paired[:, 1])


def test_per_beat_update_commands_once_per_beat(nominal_tuned: float) -> None:
    # The law runs once per beat; its command is held until the next one while the supervisor's
    # slew limit moves the applied speed toward it, so the speed turns at most once per beat.
    cfg = ControllerConfig(update="beat")
    (res,) = run_all([closed_loop_job(PAPER, NOMINAL, nominal_tuned, "rising_svr", cfg)])
    speed = res["channels"][CH["speed"], int(PAPER.t_control * FS) :]
    steps = np.diff(speed)
    moving = steps[steps != 0]
    turns = int((np.diff(np.sign(moving)) != 0).sum())
    beats_on = int((res["beats"][:, BC["t_onset"]] >= PAPER.t_control).sum())
    assert len(moving) > beats_on and turns <= beats_on + 1


def test_bad_controller_in_job_is_typed(tmp_path: Path) -> None:
    from lvadcore.errors import FormatError, UnknownNameError

    job = closed_loop_job(SHORT, NOMINAL, 2500.0, "rising_pvr", ControllerConfig())
    job["controller"] = {"law": "bang-bang"}
    with pytest.raises(UnknownNameError, match="control law"):
        _core.run_job(job)  # type: ignore[arg-type]
    job["controller"] = {"feedback": "cnn", "model_path": str(tmp_path / "none.safetensors")}
    with pytest.raises(FormatError):
        _core.run_job(job)  # type: ignore[arg-type]


def test_target_is_the_mean_of_the_last_five_beats_before_the_controller() -> None:
    # The paper's rule: the target preload is the mean preload of the last 5 beats completed
    # before t_control, whatever the tuning.
    tuned = float(_core.run_job(SHORT.tune_job(NOMINAL))["speed"])  # type: ignore[arg-type]
    job = closed_loop_job(SHORT, NOMINAL, tuned, "postural", ControllerConfig(feedback="measured"))
    res = _core.run_job(job)
    beats = np.asarray(res["beats"])
    before = beats[beats[:, BC["t_onset"]] + beats[:, BC["duration"]] < SHORT.t_control]
    want = float(before[-5:, BC["preload"]].mean())
    assert float(res["target_preload"]) == pytest.approx(want, abs=1e-9) and 0.0 < want < 20.0
    assert "rule_target_preload" not in res


def _tuned_candidate(res: dict[str, Any]) -> tuple[float, float]:
    """(speed, preload of the last 5 beats) of the candidate a tune job picked."""
    rows = np.asarray(res["candidates"])
    row = rows[np.argmin(np.abs(rows[:, 0] - res["speed"]))]
    return float(row[0]), float(row[3])


def test_clinical_tuning_picks_inside_the_box_and_the_band() -> None:
    # Under the clinical tuning the tuned speed is inside the CO/MAP box with preload in 3-15 mmHg
    # whenever a grid speed is, the one with the preload nearest 9 mmHg among those (the most
    # margin to both hazards); the paper's rule ignores the preload. Patient 2 of seed 1001 is in
    # the box only above the band (ineligible), patients 0 and 1 have speeds inside both.
    cohort = make_cohort(3, seed=1001)
    clinical, paper = Protocol(kind="paper"), Protocol(kind="paper", tuning="paper")
    for pid in (0, 1):
        res = _core.run_job(clinical.tune_job(cohort.params(pid)))
        speed, pre = _tuned_candidate(res)  # type: ignore[arg-type]
        assert res["in_box"] and 3.0 <= pre <= 15.0
        rows = np.asarray(res["candidates"])
        co, mp, p = rows[:, 1], rows[:, 2], rows[:, 3]
        ok = (co >= 4.0) & (co <= 6.0) & (mp >= 70.0) & (mp <= 90.0) & (p >= 3.0) & (p <= 15.0)
        assert speed == rows[ok][np.argmin(np.abs(p[ok] - 9.0)), 0]
    res = _core.run_job(clinical.tune_job(cohort.params(2)))
    plain = _core.run_job(paper.tune_job(cohort.params(2)))
    assert res["in_box"] and _tuned_candidate(res)[1] > 15.0  # nothing better inside the box
    assert plain["in_box"]


def test_kernel_sets_give_the_same_loop(nominal_tuned: float) -> None:
    """`ControllerConfig.kernels` picks the CNN's instruction set inside the loop: every set this CPU
    runs gives the same estimates (within FMA rounding) and the same speed trace, up to round-off."""
    from lvadcore.errors import InvalidValueError
    from lvadcore.export import DEFAULT_MODEL

    runs = {}
    for k in KERNELS:
        try:
            cfg = ControllerConfig(feedback="cnn", model=str(DEFAULT_MODEL), kernels=k)
        except InvalidValueError as e:  # a set this CPU lacks is refused, naming the field
            assert e.field == "kernels" and k in ("avx512", "avx2")
            continue
        assert cfg.job()["kernels"] == k and cfg.to_dict()["kernels"] == k
        (runs[k],) = run_all([closed_loop_job(SHORT, NOMINAL, nominal_tuned, "rising_svr", cfg)])
    assert {"auto", "portable"} <= set(runs)
    ref = runs["auto"]
    i0 = int(SHORT.t_control * FS)
    for k, res in runs.items():
        est, est0 = res["estimates"], ref["estimates"]
        assert est.shape == est0.shape and len(est) > 20, k
        assert np.array_equal(est[:, 0], est0[:, 0]), k  # the same peaks
        # Before t_control the plant does not see the estimates: only the kernels' rounding differs.
        before = est0[:, 0] < SHORT.t_control
        assert before.sum() > 5
        assert np.abs(est[before, 2] - est0[before, 2]).max() <= 1e-4, k
        assert np.abs(est[:, 2] - est0[:, 2]).max() <= 1e-3, k
        speed, speed0 = res["channels"][CH["speed"]], ref["channels"][CH["speed"]]
        assert np.array_equal(speed[:i0], speed0[:i0]), k
        assert np.abs(speed - speed0).max() <= 0.1, k
    with pytest.raises(Exception) as e:  # an unknown set, in a job written by hand
        job = closed_loop_job(SHORT, NOMINAL, nominal_tuned, "rising_svr", ControllerConfig())
        job["controller"] |= {"feedback": "cnn", "model_path": str(DEFAULT_MODEL), "kernels": "sse9"}
        _core.run_job(job)  # type: ignore[arg-type]
    assert "kernels" in str(e.value) and "portable" in str(e.value)
