"""The public closed loop: `lvadcore.run` on one patient and scenario, a user-written Python
controller in the same loop and in `lvadcore.evaluate`, and the frozen result."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import lvadcore as lv
from lvadcore import _core
from lvadcore.errors import InvalidValueError
from lvadcore.evaluate import evaluate

SHORT = lv.Protocol(kind="paper", t_pump_on=10.0, t_control=25.0, t_scenario=30.0, t_end=50.0)


class HoldSpeed:
    """Keeps the speed in force: the constant law, written in Python."""

    def __init__(self) -> None:
        self.calls: list[tuple[float, float, float, float]] = []
        self.resets: list[tuple[float, float]] = []

    def step(self, t: float, preload: float, target: float, speed: float) -> float:
        self.calls.append((t, preload, target, speed))
        return speed

    def reset(self, speed: float, preload: float) -> None:
        self.resets.append((speed, preload))


class Proportional:
    """Speed up when preload is above the target, slow down when below (40 rpm per mmHg a beat)."""

    def step(self, t: float, preload: float, target: float, speed: float) -> float:
        return speed + 40.0 * (preload - target)


def test_run_with_ffdl_and_the_cnn() -> None:
    r = lv.run(lv.Patient(), "falling_svr", protocol=SHORT)
    assert r.controller == "ffdl-mfac" and r.feedback == "cnn"
    assert r.t.shape == r.speed.shape and r.fs == _core.DEFAULT_FS
    assert not r.speed.flags.writeable and not r.beat_rows.flags.writeable
    est = r.estimates
    assert len(est) > 10 and list(est.columns) == ["t_peak", "t_onset", "estimate", "measured"]
    b = r.beats
    assert {"preload", "suction", "congestion", "inlet_suction"} <= set(b.columns)
    ev = r.events
    assert all(isinstance(v, int) for v in ev.values()) and ev["beats"] > 0
    text = repr(r)
    assert len(text) < 300 and "falling_svr" in text and "ffdl-mfac" in text
    on = r.speed[int(SHORT.t_pump_on * r.fs) + 1 :]
    assert on.min() >= _core.SPEED_MIN_RPM and on.max() <= _core.SPEED_MAX_RPM
    df = r.to_pandas()
    assert df.index.name == "t" and "q_p" in df.columns and len(df) == len(r.t)


def test_a_python_controller_runs_once_per_beat_in_the_same_loop() -> None:
    law = HoldSpeed()
    r = lv.run(lv.Patient(), "postural", controller=law, feedback="measured", protocol=SHORT)
    assert r.controller == "custom" and r.controller_calls == len(law.calls) > 0
    # Once per beat after t_control, with the measured preload of that beat's onset.
    beats = r.beats
    after = beats[beats["t_onset"] >= SHORT.t_control]
    assert abs(len(law.calls) - len(after)) <= 1
    t, pre, target, _speed = np.array(law.calls).T
    assert (t >= SHORT.t_control).all() and (np.diff(t) > 0.2).all()
    # (the last onset's beat is still open at the end: not in the table)
    assert np.isin(np.round(pre[:-1], 9), np.round(beats["preload"].to_numpy(), 9)).all()
    # The target is the controller's: the mean of its last 5 feedback values before it started
    # (onset LVEDPs), within a beat's change of the protocol's last-5-completed-beats rule.
    assert np.ptp(target) == 0 and abs(target[0] - r.target_preload) < 0.5 and len(law.resets) == 1
    # It holds the speed, so the pump keeps the tuned speed after t_control, as the constant law does.
    on = r.speed[int(SHORT.t_control * r.fs) :]
    assert np.allclose(on, r.tuned_speed)
    const = lv.run(
        lv.Patient(),
        "postural",
        controller=lv.ControllerConfig(law="constant"),
        feedback="measured",
        protocol=SHORT,
    )
    np.testing.assert_allclose(r.channels["p_lv"], const.channels["p_lv"], atol=1e-9)


def test_a_function_controller_tracks_the_target() -> None:
    calls = []

    def law(t: float, preload: float, target: float, speed: float) -> float:
        calls.append(t)
        return speed + 40.0 * (preload - target)

    r = lv.run(lv.Patient(), "rising_pvr", controller=law, feedback="measured")
    assert calls and r.summary()["tracking_error"] < 1.0
    assert r.events["suction_beats"] == 0 and r.events["congestion_beats"] == 0


def test_an_exception_in_the_controller_ends_the_run_with_it() -> None:
    def broken(t: float, preload: float, target: float, speed: float) -> float:
        raise ZeroDivisionError("the user's bug")

    with pytest.raises(ZeroDivisionError, match="the user's bug"):
        lv.run(lv.Patient(), "postural", controller=broken, feedback="measured", protocol=SHORT)
    with pytest.raises(InvalidValueError, match="controller"):
        lv.run(lv.Patient(), "postural", controller=42, protocol=SHORT)


def test_evaluate_compares_a_python_controller_with_ffdl() -> None:
    ev = evaluate(
        n_patients=2,
        seed=1001,
        scenarios="rising_pvr",
        controller=Proportional,
        progress=False,
        figures=False,
    )
    runs = ev.runs
    assert set(runs["status"]) == {"ok"} and len(runs) == 2 * 3
    assert set(runs.loc[runs["variant"] != "constant", "controller"]) == {"custom"}
    assert ev.config["controllers"]["measured"]["factory"].endswith("Proportional")
    assert int(ev.table5.loc["measured", "suction_runs"]) == 0


def test_a_failing_python_controller_fails_its_runs_and_the_rest_complete() -> None:
    ok = evaluate(n_patients=2, seed=1001, scenarios="postural", controller=Proportional, progress=False)
    targets = ok.patients["target_preload"].to_numpy()
    cut = float(targets.mean())  # between the two patients' targets

    class FailsAboveCut:
        def step(self, t: float, preload: float, target: float, speed: float) -> float:
            if target > cut:
                raise RuntimeError("bad law")
            return speed

    ev = evaluate(
        n_patients=2, seed=1001, scenarios="postural", controller=FailsAboveCut, progress=False, figures=False
    )
    bad = ev.runs[ev.runs["status"] == "failed"]
    # The patient above the cut: its two FFDL-slot runs (measured, estimated) fail with the error;
    # its constant-speed run and the other patient's three runs complete.
    assert len(bad) == 2 and set(bad["variant"]) == {"measured", "estimated"}
    assert bad["error"].str.contains("RuntimeError: bad law").all()
    assert (ev.runs["status"] == "ok").sum() == 4


def test_to_xarray_and_plot(tmp_path: Path) -> None:
    pytest.importorskip("xarray")
    pytest.importorskip("matplotlib")
    r = lv.run(lv.Patient(), "exercise", protocol=SHORT)
    ds = r.to_xarray()
    assert ds.sizes["t"] == len(r.t) and ds.sizes["beat"] == len(r.beat_rows)
    assert ds["p_lv"].attrs["units"] == "mmHg" and ds.attrs["controller"] == "ffdl-mfac"
    fig = r.plot(tmp_path / "run.png")
    assert (tmp_path / "run.png").stat().st_size > 10_000 and len(fig.axes) == 3


def test_a_spread_cnn_estimate_is_the_same_number_later() -> None:
    # The firmware's CNN work spread over the samples after each peak (cnn_columns 100: 12 samples,
    # 60 ms): before the controller starts the runs are the same, so are the estimates; after it,
    # each estimate is applied 60 ms later and the speed differs a little.
    whole, spread = (
        lv.run(
            lv.Patient(),
            "postural",
            controller=lv.ControllerConfig(precision="f32", cnn_columns=c),
            protocol=SHORT,
        )
        for c in (0, 100)
    )
    a, b = whole.estimates, spread.estimates
    assert len(a) == len(b) > 10
    before = a["t_peak"] < SHORT.t_control
    np.testing.assert_array_equal(a[before].to_numpy(), b[before].to_numpy())
    assert np.max(np.abs(a["estimate"] - b["estimate"])) < 0.5
    on = int(SHORT.t_control * whole.fs)
    assert not np.array_equal(whole.speed[on:], spread.speed[on:])
    assert np.max(np.abs(whole.speed[on:] - spread.speed[on:])) < 20.0
    for bad in ({"cnn_columns": 5, "precision": "f32"}, {"cnn_columns": 100}, {"cnn_columns": True}):
        with pytest.raises(InvalidValueError, match="cnn_columns"):
            lv.ControllerConfig(**bad)
