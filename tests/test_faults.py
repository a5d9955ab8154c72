"""The fault campaign and the supervisor/impairment configuration.

The short campaign is the CI one: 4 patients x 6 scenarios x 13 faults = 312 faulted runs (plus 24
constant-speed baselines and 4 tunings) of the shipped CNN in the loop on a shortened paper timeline
(pump on at 15 s, controller from 35 s, scenario at 45 s, fault at 55 s, end at 75 s; the full
campaign uses the paper's 25/50/70/120 s). It must show 0 speed-limit and 0 slew violations, fallback
within one beat of every instantly detectable fault and within five beats of a stuck estimate, no
fallback without a fault, and a mode log (time, cause) for every fallback.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from lvadcore import _core
from lvadcore.cli import main
from lvadcore.errors import InvalidValueError, UnknownNameError
from lvadcore.faults import (
    FAULTS,
    NOISE_PRESETS,
    Impairments,
    SupervisorConfig,
    controller_job,
    mode_log,
    reduce_fault_run,
    run_campaign,
    select_faults,
)
from lvadcore.protocol import Protocol

CI_PATIENTS = 4
CI_PROTOCOL = Protocol(kind="paper", t_pump_on=15.0, t_control=35.0, t_scenario=45.0, t_end=75.0)
CI_ONSET = 55.0
INSTANT = [f.name for f in FAULTS.values() if f.detect == "instant"]
SUCTION = "suction detected in the pump flow"


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], int]:
    out = tmp_path_factory.mktemp("faults")
    p = CI_PROTOCOL
    code = main(
        [
            "faults",
            "--patients",
            str(CI_PATIENTS),
            "--seed",
            "1001",
            "--out",
            str(out),
            "--threads",
            "0",
            "--no-progress",
            "--onset",
            str(CI_ONSET),
            "--t-pump-on",
            str(p.t_pump_on),
            "--t-control",
            str(p.t_control),
            "--t-scenario",
            str(p.t_scenario),
            "--t-end",
            str(p.t_end),
        ]
    )
    doc = json.loads((out / "faults.json").read_text(encoding="utf-8"))
    return out, doc, code


def test_campaign_size_and_files(campaign: tuple[Path, dict[str, Any], int]) -> None:
    out, doc, _ = campaign
    n = CI_PATIENTS * 6 * len(FAULTS)
    assert n >= 300
    assert len(doc["runs"]) == n
    assert len(doc["baselines"]) == CI_PATIENTS * 6
    assert doc["failures"] == {}
    assert all(r["status"] == "ok" and r["nan_free"] for r in doc["runs"])
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == n
    assert set(runs["fault"]) == set(FAULTS)
    summary = pd.read_csv(out / "summary.csv", index_col="fault")
    assert list(summary.index) == [*FAULTS, "all"]
    assert (out / "report.md").read_text(encoding="utf-8").startswith("# Fault campaign")
    assert not list(out.glob(".*tmp*"))  # atomic writes leave no temporary files


def test_campaign_runs_the_clinical_tuning_by_default(campaign: tuple[Path, dict[str, Any], int]) -> None:
    _, doc, _ = campaign
    proto = doc["config"]["protocol"]
    assert proto["tuning"] == "clinical" and list(proto["preload_band"]) == [3.0, 15.0]
    screening = doc["config"]["screening"]
    assert screening["tuning"] == "clinical" and screening["accepted"] == len(screening["accepted_draws"])
    # The scenarios' readings are recorded with their names.
    assert set(doc["config"]["interpretation"]) >= {"tau", "postural", "exercise_hr"}


def test_no_speed_limit_or_slew_violations(campaign: tuple[Path, dict[str, Any], int]) -> None:
    _, doc, _ = campaign
    for r in doc["runs"]:
        assert r["speed_violations"] == 0, r
        assert r["slew_violations"] == 0, r
        assert _core.SPEED_MIN_RPM <= r["speed_min"] <= r["speed_max"] <= _core.SPEED_MAX_RPM
        assert r["max_slew_rpm_s"] <= 100.0 + 1e-6
    assert doc["summary"]["all"]["speed_violations"] == 0
    assert doc["summary"]["all"]["slew_violations"] == 0
    assert doc["passed"]["no_speed_limit_violations"] and doc["passed"]["no_slew_violations"]


@pytest.mark.parametrize("fault", INSTANT)
def test_instant_faults_fall_back_within_one_beat(
    campaign: tuple[Path, dict[str, Any], int], fault: str
) -> None:
    _, doc, _ = campaign
    runs = [r for r in doc["runs"] if r["fault"] == fault]
    assert len(runs) == CI_PATIENTS * 6
    for r in runs:
        assert r["fallback_t"] is not None, r  # every run fell back
        assert r["latency_beats"] in (0, 1), (r["patient_id"], r["scenario"], r["latency_beats"])
        assert 0.0 <= r["latency_s"] < 2.0
        if r["in_fallback_at_onset"]:  # an earlier cause: already at the constant speed
            assert r["latency_s"] == 0.0 and r["early_fallbacks"] > 0
        else:
            first = next(m for m in r["modes"] if m["t"] >= r["fallback_t"])
            assert first["mode"] == "fallback" and first["t"] == r["fallback_t"] and first["cause"]
            # The supervisor acts on the first faulty value it sees (the next control update); a
            # frozen flow signal is faulty once it has been flat for flow_stuck_s.
            limit = SupervisorConfig().flow_stuck_s if fault == "flow_stuck" else 0.0
            assert 0.0 <= r["reaction_s"] <= limit + 1e-9, r["reaction_s"]
    assert doc["summary"][fault]["within_bound"] is True


def test_stuck_estimate_falls_back_within_five_beats(campaign: tuple[Path, dict[str, Any], int]) -> None:
    _, doc, _ = campaign
    runs = [r for r in doc["runs"] if r["fault"] == "estimate_stuck"]
    fresh = [r for r in runs if not r["in_fallback_at_onset"]]
    assert len(fresh) >= len(runs) // 2
    lat = [r["latency_beats"] for r in fresh]
    assert all(x is not None and 0 < x <= 5 for x in lat), lat
    # The stuck rule, or the suction response if a suction beat came first.
    assert all(r["fallback_cause"] in ("estimate stuck", SUCTION) for r in fresh)
    assert sum(r["fallback_cause"] == "estimate stuck" for r in fresh) >= len(fresh) // 2
    # A run already in fallback at the onset (the suction response, before the fault) counts as 0.
    assert all(r["latency_beats"] == 0 for r in runs if r["in_fallback_at_onset"])
    assert doc["passed"]["fallback_within_bound"]


def test_no_fallback_without_a_fault_and_every_change_logged(
    campaign: tuple[Path, dict[str, Any], int],
) -> None:
    _, doc, _ = campaign
    for r in doc["runs"]:
        if r["fault"] == "none":
            # Without a fault the only fallbacks are the suction response to a real suction beat.
            assert {m["cause"] for m in r["modes"]} <= {SUCTION, "recovered"}, r
        assert len(r["modes"]) == r["mode_changes"]
        times = [m["t"] for m in r["modes"]]
        assert times == sorted(times)
        # Modes alternate, starting with a fallback; each has a cause.
        assert [m["mode"] for m in r["modes"]] == ["fallback", "control"] * (len(times) // 2) + (
            ["fallback"] if len(times) % 2 else []
        )
        assert all(m["cause"] for m in r["modes"])


def test_hazards_are_compared_with_constant_speed(campaign: tuple[Path, dict[str, Any], int]) -> None:
    _, doc, code = campaign
    base = {(b["patient_id"], b["scenario"]): b for b in doc["baselines"]}
    for r in doc["runs"]:
        b = base[(r["patient_id"], r["scenario"])]
        assert r["base_suction_s"] == pytest.approx(b["suction_s"])
        assert r["base_congestion_s"] == pytest.approx(b["congestion_s"])
        assert r["suction_s"] >= 0 and r["congestion_s"] >= 0
    for name, s in doc["summary"].items():
        if name == "all":
            continue
        no_worse = (
            s["suction_s"] <= s["base_suction_s"] + 1e-9
            and s["congestion_s"] <= s["base_congestion_s"] + 1e-9
        )
        assert s["no_worse"] is no_worse
        mine = [r for r in doc["runs"] if r["fault"] == name]
        inside = [r for r in mine if 0.0 <= r["target_preload"] <= 20.0]
        assert s["runs_target_inside"] == len(inside)
        assert s["inside_suction_s"] == pytest.approx(sum(r["suction_s"] for r in inside))
        assert s["inside_base_congestion_s"] == pytest.approx(sum(r["base_congestion_s"] for r in inside))
        clean = [r for r in doc["runs"] if r["fault"] == "none"]
        assert s["no_fault_suction_s"] == pytest.approx(sum(r["suction_s"] for r in clean))
    assert code == (0 if all(doc["passed"].values()) else 3)


# ----------------------------------------------------------------------------------- the metrics


def _fake_result(speed: np.ndarray, modes: list[list[float]], fs: float = 200.0) -> dict[str, Any]:
    n_ch = len(_core.channels())
    channels = np.zeros((n_ch, len(speed)))
    channels[[n for n, _ in _core.channels()].index("speed")] = speed
    cols = [n for n, _ in _core.beat_columns()]
    t_b = np.arange(0.0, len(speed) / fs, 0.8)
    beats = np.zeros((len(t_b), len(cols)))
    beats[:, cols.index("t_onset")] = t_b
    beats[:, cols.index("duration")] = 0.8
    beats[:, cols.index("preload")] = np.where(t_b > 40, -1.0, 25.0)
    return {
        "fs": fs,
        "channels": channels,
        "beats": beats,
        "modes": np.array(modes, dtype=np.float64).reshape(-1, 3),
        "target_preload": 5.0,
        "estimates": np.empty((0, 4)),
        "fault_seen_t": math.nan,
    }


def test_the_metrics_count_violations_latency_and_events() -> None:
    p = Protocol(kind="paper", t_pump_on=10.0, t_control=20.0, t_scenario=25.0, t_end=50.0)
    fs = 200.0
    speed = np.full(int(50 * fs), 2500.0)
    speed[: int(10 * fs)] = 0.0
    ramp = 2500.0 + 0.5 * np.arange(len(speed) - int(30 * fs))  # exactly 100 rpm/s, then flat
    speed[int(30 * fs) :] = np.minimum(ramp, 3400.0)
    speed[int(32 * fs)] += 3.0  # one step up and one down above the limit
    speed[-10:] = 4100.0
    res = _fake_result(speed, [[30.5, 1, 1], [40.0, 0, 0]])
    row = reduce_fault_run(res, p, onset=30.0, slew_rpm_s=100.0)
    assert row["slew_violations"] == 3  # the spike up, down, and the jump to 4100
    assert row["speed_violations"] == 10
    assert row["latency_beats"] == 1  # the beat starting at 30.4 s
    assert row["latency_periods"] == pytest.approx(0.5 / 0.8)
    assert row["fallback_cause"] == "non-finite estimate"
    assert row["fallback_after_onset_s"] == pytest.approx(9.5)
    # Beats from t_control on: those after 40 s are suction (< 0), the others congestion (> 20).
    assert row["suction_beats"] + row["congestion_beats"] == row["beats_on"]
    assert row["suction_s"] == pytest.approx(0.8 * row["suction_beats"])
    # The pump-off part before t_pump_on is not a speed-limit violation.
    assert row["speed_min"] == pytest.approx(2500.0)


def test_mode_log_names_every_cause() -> None:
    codes = dict(_core.mode_causes())
    assert codes[0] == "recovered" and len(codes) == 9 and codes[8] == SUCTION
    log = mode_log(np.array([[1.5, 1, c] for c in codes]))
    assert [m["cause"] for m in log] == list(codes.values())
    assert mode_log(np.empty((0, 3))) == []


# ------------------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"slew_rpm_s": 0.0}, "supervisor.slew_rpm_s"),
        ({"slew_rpm_s": -5.0}, "supervisor.slew_rpm_s"),
        ({"slew_rpm_s": math.nan}, "supervisor.slew_rpm_s"),
        ({"slew_rpm_s": "100"}, "supervisor.slew_rpm_s"),
        ({"valid_lo": 50.0}, "supervisor.valid_lo"),
        ({"valid_hi": math.inf}, "supervisor.valid_hi"),
        ({"stuck_beats": 1}, "supervisor.stuck_beats"),
        ({"stuck_beats": 2.5}, "supervisor.stuck_beats"),
        ({"stuck_beats": True}, "supervisor.stuck_beats"),
        ({"max_missing_beats": 0.5}, "supervisor.max_missing_beats"),
        ({"recover_beats": 0}, "supervisor.recover_beats"),
        ({"flow_stuck_s": 0.0}, "supervisor.flow_stuck_s"),
        ({"flow_stuck_s": 11.0}, "supervisor.flow_stuck_s"),
        ({"enabled": "yes"}, "supervisor.enabled"),
        ({"spike_lpm": -1.0}, "supervisor.spike_lpm"),
        ({"spike_lpm": 60.0}, "supervisor.spike_lpm"),
        ({"max_flow_noise": math.nan}, "supervisor.max_flow_noise"),
        ({"max_flow_noise": 11.0}, "supervisor.max_flow_noise"),
        ({"suction_slope": -1.0}, "supervisor.suction_slope"),
        ({"suction_slope": math.inf}, "supervisor.suction_slope"),
        ({"suction_drop_rpm": 3000.0}, "supervisor.suction_drop_rpm"),
        ({"suction_recover_beats": 0}, "supervisor.suction_recover_beats"),
    ],
)
def test_supervisor_config_names_field_value_and_range(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(InvalidValueError) as e:
        SupervisorConfig(**kwargs)
    assert e.value.field == field
    assert e.value.value and e.value.allowed
    assert field in str(e.value) and e.value.allowed in str(e.value)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"noise_sd": -0.1}, "impairments.noise_sd"),
        ({"noise_sd": 51.0}, "impairments.noise_sd"),
        ({"noise_rel": 1.5}, "impairments.noise_rel"),
        ({"bias": math.inf}, "impairments.bias"),
        ({"bias": True}, "impairments.bias"),
        ({"scale": 0.0}, "impairments.scale"),
        ({"dropout_p": 1.5}, "impairments.dropout_p"),
        ({"spike_p": -0.1}, "impairments.spike_p"),
        ({"spike_amp": math.nan}, "impairments.spike_amp"),
        ({"stuck_from": -1.0}, "impairments.stuck_from"),
        ({"stuck_from": math.nan}, "impairments.stuck_from"),
        ({"flow_fault_from": "soon"}, "impairments.flow_fault_from"),
        ({"estimate_offset": 101.0}, "impairments.estimate_offset"),
        ({"estimate_nan_from": -math.inf}, "impairments.estimate_nan_from"),
        ({"seed": -1}, "impairments.seed"),
        ({"seed": 1.5}, "impairments.seed"),
    ],
)
def test_impairments_name_field_value_and_range(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(InvalidValueError) as e:
        Impairments(**kwargs)
    assert e.value.field == field
    assert e.value.value and e.value.allowed
    assert field in str(e.value)


def test_defaults_come_from_rust_and_presets() -> None:
    d = _core.safety_defaults()
    assert SupervisorConfig().job() == d["supervisor"]
    assert Impairments().job() == d["impairments"]
    assert SupervisorConfig().slew_rpm_s == 100.0
    assert dict(NOISE_PRESETS["paper"]) == {"noise_sd": 0.38}
    hvad = Impairments.preset("hvad", onset=80.0, seed=3)
    assert (hvad.noise_sd, hvad.noise_rel, hvad.flow_fault_from, hvad.seed) == (1.0, 0.2, 80.0, 3)
    assert Impairments.preset("rmse").noise_sd == 1.6
    with pytest.raises(UnknownNameError):
        Impairments.preset("loud")
    assert Impairments(stuck_from=math.inf).to_dict()["stuck_from"] is None


def test_fault_selection() -> None:
    assert [f.name for f in select_faults("all")] == list(FAULTS)
    assert [f.name for f in select_faults("estimate_nan, none,estimate_nan")] == ["estimate_nan", "none"]
    with pytest.raises(UnknownNameError) as e:
        select_faults("estimate_nann")
    assert "estimate_nan" in str(e.value)
    with pytest.raises(InvalidValueError):
        select_faults(" , ")
    imp = FAULTS["estimate_stuck"].impairments(80.0, 7)
    assert imp.estimate_stuck_from == 80.0 and imp.seed == 7 and imp.stuck_from == math.inf


def test_core_refuses_unknown_or_bad_safety_keys() -> None:
    with pytest.raises(UnknownNameError) as e:
        _core.check_safety(None, {"nosie_sd": 0.1})
    assert "noise_sd" in e.value.allowed
    with pytest.raises(UnknownNameError):
        _core.check_safety({"slew": 10.0}, None)
    with pytest.raises(InvalidValueError) as e2:
        _core.check_safety({"slew_rpm_s": -1.0}, None)
    assert e2.value.field == "slew_rpm_s"


def test_campaign_arguments_are_checked_before_any_run(tmp_path: Path) -> None:
    with pytest.raises(InvalidValueError) as e:
        run_campaign(1, onset=10.0, out=tmp_path, progress=False)
    assert e.value.field == "onset"
    with pytest.raises(InvalidValueError):
        run_campaign(0, progress=False)
    with pytest.raises(InvalidValueError):
        run_campaign(1, threads=-1, progress=False)
    with pytest.raises(InvalidValueError) as e:
        run_campaign(1, seed=1, progress=False)  # the CNN's training cohort
    assert e.value.field == "seed"
    with pytest.raises(UnknownNameError):
        run_campaign(1, faults="none,meltdown", progress=False)
    assert list(tmp_path.iterdir()) == []
    assert main(["faults", "--patients", "0", "--out", str(tmp_path), "--no-progress"]) == 2
    assert main(["faults", "--faults", "bogus", "--out", str(tmp_path), "--no-progress"]) == 2


def test_controller_job_carries_supervisor_and_impairments() -> None:
    from lvadcore.control import ControllerConfig
    from lvadcore.patient import Patient

    p = Protocol(kind="paper", t_pump_on=10.0, t_control=25.0, t_scenario=30.0, t_end=45.0)
    params = [float(v) for v in Patient().values]
    tuned = _core.run_job(p.tune_job(params))["speed"]
    job = p.protocol_job(params, tuned, [], [])
    ctl = controller_job(
        ControllerConfig(), SupervisorConfig(recover_beats=3), Impairments(estimate_nan_from=35.0)
    )
    assert ctl["supervisor"]["recover_beats"] == 3 and ctl["impairments"]["estimate_nan_from"] == 35.0
    res = _core.run_job(job | {"kind": "closed_loop", "controller": ctl})
    log = mode_log(res["modes"])
    assert log and log[0]["mode"] == "fallback" and log[0]["cause"] == "non-finite estimate"
    assert 35.0 <= log[0]["t"] <= 37.0
    assert res["fault_seen_t"] >= 35.0
    speed = np.asarray(res["channels"][[n for n, _ in _core.channels()].index("speed")])
    assert speed[-1] == pytest.approx(tuned)  # back at the tuned constant speed
    clean = _core.run_job(job | {"kind": "closed_loop", "controller": controller_job(ControllerConfig())})
    assert mode_log(clean["modes"]) == [] and math.isnan(clean["fault_seen_t"])


def test_a_failing_run_is_reported_and_the_rest_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import lvadcore.batch
    from lvadcore.errors import SimulationError

    real = lvadcore.batch.stream
    calls = []

    def flaky(jobs: list[dict[str, Any]], threads: int | None, bar: Any = None) -> Any:
        calls.append(len(jobs))
        for i, res, err in real(jobs, threads, bar):
            if len(calls) == 2 and i == 2:  # the second faulted run of the closed-loop batch
                yield i, None, SimulationError("non-finite state at t = 61 s", "t", "61", "finite")
            else:
                yield i, res, err

    monkeypatch.setattr(lvadcore.batch, "stream", flaky)
    p = Protocol(kind="paper", t_pump_on=10.0, t_control=25.0, t_scenario=30.0, t_end=45.0)
    camp = run_campaign(
        1,
        faults="none,estimate_nan",
        scenarios="falling_svr",
        protocol=p,
        onset=35.0,
        out=tmp_path,
        progress=False,
    )
    # The screening's tuning batch (at least one draw per thread), then the baseline and two faulted runs.
    assert len(calls) == 2 and calls[0] >= 1 and calls[1] == 3
    assert camp.failures == {"0/falling_svr/estimate_nan": "non-finite state at t = 61 s"}
    assert list(camp.runs["status"]) == ["ok", "failed"]
    assert camp.summary.loc["estimate_nan", "failed"] == 1 and camp.summary.loc["all", "runs_ok"] == 1
    assert camp.passed["no_failed_runs"] is False
    assert "0/falling_svr/estimate_nan" in (tmp_path / "report.md").read_text(encoding="utf-8")
    doc = json.loads((tmp_path / "faults.json").read_text(encoding="utf-8"))
    assert doc["failures"] == camp.failures
