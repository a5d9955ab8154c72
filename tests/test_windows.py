"""Window extraction contract: 600 samples ending at each detected peak, all pump-on, labelled with
the preload of the beat whose onset is the latest before the peak and lies inside the window."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lvadcore import _core
from lvadcore.errors import InvalidValueError
from lvadcore.windows import (
    WindowDataset,
    Windows,
    WindowSettings,
    extract,
    from_sim_output,
    load_cohort,
    read_run_file,
)

FS = 200.0
T_ON = 25.0


@pytest.fixture(scope="module")
def run() -> dict[str, np.ndarray]:
    params = _core.preset_values("default")
    out = _core.run_job(
        {
            "params": params,
            "kind": "program",
            "segments": [(0.0, 0.0), (T_ON, 2800.0)],
            "duration": 70.0,
            "changes": [("r_sa", 40.0, "factor", 1.6, 6.0)],
        }
    )
    cols = [c for c, _ in _core.beat_columns()]
    chans = [c for c, _ in _core.channels()]
    return {
        "q_p": out["channels"][chans.index("q_p")],
        "t_onset": out["beats"][:, cols.index("t_onset")],
        "preload": out["beats"][:, cols.index("preload")],
        "duration": out["beats"][:, cols.index("duration")],
        "out": out,
    }


def test_windows_follow_the_contract(run: dict[str, np.ndarray]) -> None:
    q, onset, pre = run["q_p"], run["t_onset"], run["preload"]
    x, y, peaks, beat = extract(q, onset, pre, WindowSettings(t_pump_on=T_ON), duration=run["duration"])
    assert x.dtype == np.float32 and y.dtype == np.float32 and x.shape == (len(peaks), 600)
    assert len(peaks) >= 35  # ~1 beat/s over the 42 s after the first full pump-on window
    for i, p in enumerate(peaks):
        start = p - 599
        assert start / FS >= T_ON - 1e-9, "window must be all pump-on"
        np.testing.assert_array_equal(x[i], q[start : p + 1].astype(np.float32))  # ends at the peak
        b = beat[i]
        end = onset[b + 1] if b + 1 < len(onset) else onset[b] + run["duration"][b]
        assert onset[b] <= p / FS < end, "the beat is the one under way at the peak"
        assert onset[b] >= start / FS, "window contains the preload instant"
        assert y[i] == np.float32(pre[b])
    assert len(np.unique(beat)) == len(beat), "one window per beat"
    # The labels follow the run (pump-on transient, then the R_sa step): not a constant.
    assert float(y.max() - y.min()) > 1.0


def test_detector_peaks_are_used(run: dict[str, np.ndarray]) -> None:
    _, _, peaks, _ = extract(run["q_p"], run["t_onset"], run["preload"], WindowSettings(t_pump_on=T_ON))
    detected = np.asarray(_core.detect_peaks(run["q_p"].tolist(), FS))
    assert set(peaks.tolist()) <= set(detected.tolist())
    # Every detected peak whose window fits after pump-on is kept (each has an onset in its window),
    # except one after the last completed beat (its beat is not in the table).
    fits = detected[(detected >= 599) & ((detected - 599) / FS >= T_ON)]
    assert len(fits) - 1 <= len(peaks) <= len(fits)


def test_rules_on_a_hand_made_run() -> None:
    q = np.arange(3000, dtype=np.float64)  # sample value = index, so windows are easy to check
    onset = np.array([0.5, 3.2, 6.0, 9.0, 12.0])
    pre = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    settings = WindowSettings(t_pump_on=2.0)
    # 500: too early (< 599); 900: starts at 1.505 s < t_pump_on; 1300: start 3.505 s, latest onset 6.0 s
    # (sample 1200) inside; 1900: latest onset 9.0 s (sample 1800) inside; 2390: latest onset 9.0 s but
    # its window starts at 8.955 s, still inside; 2950: latest onset 12.0 s inside, before the last beat's
    # end (12.0 s + the median period 2.9 s).
    x, y, pk, beat = extract(q, onset, pre, settings, peaks=[500, 900, 1300, 1900, 2390, 2950])
    assert pk.tolist() == [1300, 1900, 2390, 2950]
    assert beat.tolist() == [2, 3, 3, 4]
    assert y.tolist() == [3.0, 4.0, 4.0, 5.0]
    assert x[0, 0] == 701 and x[0, -1] == 1300
    # A peak whose latest onset lies before its window: onset 0.5 s, window from 3.5 s.
    onset2 = np.array([0.5, 20.0])
    _, y2, pk2, _ = extract(q, onset2, np.array([1.0, 2.0]), settings, peaks=[1300])
    assert len(pk2) == 0 and len(y2) == 0
    # A peak after the last completed beat's end belongs to an unfinished beat: dropped.
    _, _, pk3, _ = extract(q, onset, pre, settings, peaks=[2950], duration=np.full(5, 2.0))
    assert len(pk3) == 0


def test_settings_validation_and_key() -> None:
    with pytest.raises(InvalidValueError):
        WindowSettings(length=1)
    with pytest.raises(InvalidValueError):
        WindowSettings(fs=0.0)
    assert WindowSettings().key() == WindowSettings().key() != WindowSettings(t_pump_on=10.0).key()


def test_from_sim_output_provenance(run: dict[str, np.ndarray]) -> None:
    w = from_sim_output(run["out"], run_id=7, patient_id=3, scenario="svr", speed=2800.0)
    assert len(w) > 0
    assert set(w.run_id) == {7} and set(w.patient_id) == {3} and set(w.scenario) == {"svr"}
    assert np.all(w.t_peak >= T_ON + 599 / FS - 1e-4)
    df = w.to_pandas()
    assert list(df.columns) == ["y", "run_id", "patient_id", "scenario", "speed", "t_peak", "beat"]
    ds = WindowDataset(w)
    xi, yi = ds[0]
    assert xi.shape == (1, 600) and len(ds) == len(w) and yi == w.y[0]


def _write_cohort(root: Path, run: dict[str, np.ndarray]) -> None:
    """A two-run cohort directory in the dataset layout (runs.parquet + runs/run_XXXXX.nc via h5py)."""
    h5py = pytest.importorskip("h5py")
    pd = pytest.importorskip("pandas")
    pytest.importorskip("pyarrow")
    (root / "runs").mkdir(parents=True)
    rows = []
    for run_id, status in ((0, "ok"), (1, "ok"), (2, "failed")):
        rows.append(
            {
                "run_id": run_id,
                "patient_id": run_id // 2,
                "scenario": "svr",
                "speed_rpm": 2800.0,
                "status": status,
            }
        )
        if status != "ok":
            continue
        with h5py.File(root / "runs" / f"run_{run_id:05d}.nc", "w") as f:
            f["q_p"] = run["q_p"].astype(np.float32)
            f["t_onset"] = run["t_onset"]
            f["preload"] = run["preload"]
            f["duration"] = run["duration"]
            f.attrs["run_id"] = run_id
    pd.DataFrame(rows).to_parquet(root / "runs.parquet")


def test_cohort_directory_and_cache(tmp_path: Path, run: dict[str, np.ndarray]) -> None:
    _write_cohort(tmp_path, run)
    assert read_run_file(tmp_path / "runs" / "run_00000.nc")["run_id"] == 0
    w = load_cohort(tmp_path)
    assert sorted(set(w.run_id.tolist())) == [0, 1] and len(w) % 2 == 0
    cached = list((tmp_path / "windows_cache").glob("*.npz"))
    assert len(cached) == 1
    again = load_cohort(tmp_path)  # from the cache
    np.testing.assert_array_equal(again.x, w.x)
    np.testing.assert_array_equal(again.scenario, w.scenario)
    other = load_cohort(tmp_path, WindowSettings(t_pump_on=30.0))
    assert len(other) < len(w) and len(list((tmp_path / "windows_cache").glob("*.npz"))) == 2
    assert len(WindowDataset(tmp_path)) == len(w)


def test_concat_and_subset(run: dict[str, np.ndarray]) -> None:
    w = from_sim_output(run["out"], run_id=0, patient_id=0, scenario="a", speed=2800.0)
    both = Windows.concat([w, w])
    assert len(both) == 2 * len(w)
    assert len(both.subset(both.y > np.median(both.y))) <= len(w) + 1
    assert len(Windows.concat([])) == 0


def test_copy_groups_numbers_identical_rows_alike() -> None:
    from lvadcore.errors import ShapeError
    from lvadcore.windows import copy_groups

    rng = np.random.default_rng(1)
    x = rng.standard_normal((4, 50)).astype(np.float32)
    rows = x[[2, 0, 2, 1, 0, 3]].copy()
    y = np.array([1, 2, 1, 3, 2, 4], np.float32)
    np.testing.assert_array_equal(copy_groups(rows, y), [0, 1, 0, 2, 1, 3])
    y[2] = 7.0  # the same window with another label is another row
    np.testing.assert_array_equal(copy_groups(rows, y), [0, 1, 2, 3, 1, 4])
    rows[4, 49] = np.nextafter(rows[4, 49], np.float32(np.inf))  # one ulp apart
    np.testing.assert_array_equal(copy_groups(rows, y), [0, 1, 2, 3, 4, 5])
    with pytest.raises(ShapeError, match="'x'"):
        copy_groups(rows[0], y)
