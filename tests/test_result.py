"""SimulationResult: shapes, names from _core, read-only arrays, beats, summary, to_pandas, plot."""

from __future__ import annotations

import dataclasses
import pickle
import threading
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import lvadcore
from lvadcore import Patient, SimulationResult, _core

CHANNELS = [name for name, _ in _core.channels()]
BEAT_COLUMNS = [name for name, _ in _core.beat_columns()]


def test_shapes_and_time_base(result: SimulationResult) -> None:
    n = round(result.duration * _core.DEFAULT_FS)
    assert result.t.shape == (n,)
    assert result.fs == _core.DEFAULT_FS
    np.testing.assert_allclose(np.diff(result.t), 1.0 / result.fs)
    assert result.t[0] == 0.0
    assert list(result.channels) == CHANNELS
    for name in CHANNELS:
        assert result[name].shape == (n,)
        assert getattr(result, name) is result[name]
        assert np.isfinite(result[name]).all()
    assert dict(result.units) == dict(_core.channels())
    assert 0 < result.h <= _core.DEFAULT_DT
    assert result.volume_error_max < 1e-6
    assert result.patient == {"preset": "default", "overrides": {}}
    assert set(CHANNELS) <= set(dir(result))


def test_speed_channel_follows_command(result: SimulationResult) -> None:
    assert np.all(result.speed == 2800.0)


def test_arrays_are_read_only(result: SimulationResult) -> None:
    for arr in [result.t, result.beat_rows, result.final_state, *result.channels.values()]:
        assert not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1.0
    with pytest.raises(TypeError):
        result.channels["p_lv"] = np.zeros(3)  # type: ignore[index]


def test_result_is_frozen(result: SimulationResult) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.fs = 1.0  # type: ignore[misc]
    df = result.beats
    df.loc[0, "co"] = -1.0
    assert result.beats.loc[0, "co"] != -1.0  # each access is a fresh frame


def test_beats_table(result: SimulationResult) -> None:
    beats = result.beats
    assert list(beats.columns) == [*BEAT_COLUMNS, "suction", "congestion"]
    assert len(beats) >= result.duration / 1.5
    assert beats["index"].is_monotonic_increasing
    assert (beats["suction"] == (beats["preload"] < 0)).all()
    assert (beats["congestion"] == (beats["preload"] > 20)).all()
    assert beats["suction"].dtype == bool
    assert np.isfinite(beats[BEAT_COLUMNS].to_numpy()).all()


def test_summary_is_mean_of_last_five(result: SimulationResult) -> None:
    s = result.summary()
    tail = result.beats.tail(5)
    for col in ("co", "map", "preload", "q_p_mean", "q_p_min", "q_p_max", "q_av_mean", "lap", "rap", "mpap"):
        assert s[col] == pytest.approx(tail[col].mean())
    assert s["n_beats"] == 5 and isinstance(s["n_beats"], int)  # a count, not a mean
    assert "index" not in s and "t_onset" not in s
    assert s["suction"] == pytest.approx(tail["suction"].mean())
    assert s["congestion"] == pytest.approx(tail["congestion"].mean())
    assert result.summary(last=1)["co"] == pytest.approx(result.beats["co"].iloc[-1])


def test_repr_is_a_short_summary(result: SimulationResult) -> None:
    """Not every array (the dataclass repr was about 160,000 characters): the run's size, the channel
    names and the headline figures."""
    text = repr(result)
    s = result.summary()
    assert len(text) < 600 and "array" not in text
    assert text.startswith(f"SimulationResult({result.duration:g} s at 200 Hz; {result.n_samples} samples; ")
    assert f"; {len(result.beats)} beats;" in text and "speed 2800 rpm" in text
    assert ", ".join(result.channels) in text
    assert f"CO {s['co']:.2f} L/min, MAP {s['map']:.1f} mmHg, LVEDP {s['preload']:.1f} mmHg" in text
    short = lvadcore.simulate(Patient(), speed=0, duration=0.2)
    assert "0 beats" in repr(short) and "speed off" in repr(short) and "CO" not in repr(short)


def test_headline_keys(result: SimulationResult) -> None:
    h = result.headline()
    s = result.summary()
    assert h["co_l_min"] == s["co"]
    assert h["preload_mmhg"] == s["preload"]
    assert h["pump_flow_max_l_min"] == s["q_p_max"]


def test_to_pandas(result: SimulationResult) -> None:
    df = result.to_pandas()
    assert isinstance(df, pd.DataFrame)
    assert df.index.name == "t"
    assert list(df.columns) == CHANNELS
    assert len(df) == result.n_samples
    np.testing.assert_array_equal(df["p_lv"].to_numpy(), result.p_lv)
    df.iloc[0, 0] = 123.0  # the frame is a copy; the result stays as it was
    assert result.channels[CHANNELS[0]][0] != 123.0


def test_pump_off_has_no_pump_flow() -> None:
    r = lvadcore.simulate(Patient(), speed=0, duration=6.0)
    assert np.all(r.q_p == 0.0)
    assert np.all(r.speed == 0.0)
    assert r.summary(last=3)["q_p_mean"] == 0.0


def test_speed_segments() -> None:
    r = lvadcore.simulate(Patient(), speed=[(0.0, 2400.0), (3.0, 3200.0)], duration=6.0)
    assert np.all(r.speed[r.t < 3.0 - 1e-9] == 2400.0)
    assert np.all(r.speed[r.t >= 3.0] == 3200.0)
    assert r.speed_segments == ((0.0, 2400.0), (3.0, 3200.0))


def test_plot_writes_png(result: SimulationResult, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / "r.png"
    fig = result.plot(out)
    assert out.stat().st_size > 10_000
    assert len(fig.axes) == 3


def test_simulations_run_from_threads(patient: Patient) -> None:
    # The core releases the GIL; concurrent runs must agree with a serial one.
    serial = lvadcore.simulate(patient, speed=3000, duration=3.0)
    out: list[SimulationResult] = []
    threads = [
        threading.Thread(target=lambda: out.append(lvadcore.simulate(patient, speed=3000, duration=3.0)))
        for _ in range(4)
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(out) == 4
    for r in out:
        np.testing.assert_array_equal(r.p_lv, serial.p_lv)


def test_result_and_patient_pickle(result: SimulationResult) -> None:
    back = pickle.loads(pickle.dumps(result))
    np.testing.assert_array_equal(back.p_lv, result.p_lv)
    assert not back.p_lv.flags.writeable
    assert back.summary() == result.summary()
    assert back.patient == result.patient
    p = Patient().with_overrides(e_es_lvf=1.2)
    assert pickle.loads(pickle.dumps(p)) == p
