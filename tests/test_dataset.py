"""The dataset layout: run files readable by h5netcdf and xarray, the Parquet tables, atomic writes,
the reader API, and resume after a killed `lvadcore cohort` process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lvadcore import _core, errors
from lvadcore.dataset import WAVEFORMS, open_dataset, read_run_attrs, run_path

ARGS = ["--seed", "5", "--speeds", "2200,3000", "--scenarios", "falling_svr,exercise", "--no-progress"]
TIMES = ["--t-pump-on", "4", "--t-scenario", "10", "--t-end", "16"]


def cohort(out: Path, patients: int, *extra: str) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "lvadcore.cli", "cohort", "--patients", str(patients), *ARGS, *TIMES]
    return subprocess.Popen(
        [*cmd, "--out", str(out), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "small"
    p = cohort(out, 2, "--threads", "2")
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr
    assert "preload after t_pump_on + 5 s" in stdout and "failed runs: 0" in stdout
    return out


def test_layout(small: Path) -> None:
    names = {p.name for p in small.iterdir()}
    assert {"manifest.json", "patients.parquet", "runs.parquet", "beats.parquet", "runs", "figures"} <= names
    assert sorted(p.name for p in (small / "runs").iterdir()) == [f"run_{i:05d}.nc" for i in range(8)]
    assert len(list((small / "figures").glob("*.png"))) >= 2
    m = json.loads((small / "manifest.json").read_text())
    cfg = m["config"]
    assert (
        cfg["cohort"]["seed"] == 5 and cfg["cohort"]["spread"] == 0.2 and cfg["cohort"]["preset"] == "default"
    )
    assert cfg["lvadcore_version"] == _core.__version__ and len(cfg["parameter_table"]) == len(
        _core.parameter_table()
    )
    assert [s["name"] for s in cfg["scenarios"]] == ["falling_svr", "exercise"]
    assert cfg["protocol"]["t_end"] == 16.0 and cfg["speeds_rpm"] == [2200.0, 3000.0]
    assert cfg["interpretation"]["exercise_volume"] == "mobilise" and "cohort" in m["command"]


def test_tables_and_reader(small: Path) -> None:
    ds = open_dataset(small)
    beat_cols = [c for c, _ in _core.beat_columns()]
    assert list(ds.runs.columns) == [
        "run_id", "patient_id", "scenario", "speed_rpm", "status", "error", "tuned_speed", "tuned_co",
        "tuned_map", "in_box", "target_preload", "volume_error_max",
    ]  # fmt: skip
    assert list(ds.beats.columns) == [
        "run_id",
        "patient_id",
        "scenario",
        "speed_rpm",
        *beat_cols,
        "suction",
        "congestion",
    ]
    assert list(ds.patients.columns) == ["patient_id", *(r["name"] for r in _core.parameter_table())]
    b = ds.beats
    assert (b["suction"] == (b["preload"] < 0)).all() and (b["congestion"] == (b["preload"] > 20)).all()
    assert b["run_id"].is_monotonic_increasing
    w = ds.waveform(3, "q_p")
    assert w.dtype == np.float32 and w.shape == (16 * 200,)
    runs = list(ds.iter_runs())
    assert [r.run_id for r in runs] == list(range(8))
    r = runs[3]
    assert (
        set(r.waveforms) == set(WAVEFORMS)
        and r.attrs["patient_id"] == 0
        and r.attrs["scenario"] == "exercise"
    )
    assert r.attrs["speed_rpm"] == 3000.0 and r.attrs["protocol"] == "training" and r.attrs["in_box"] == -1
    assert np.isnan(r.attrs["tuned_speed"]) and r.attrs["lvadcore_version"] == _core.__version__
    np.testing.assert_array_equal(
        r.beats["preload"].to_numpy(), b.loc[b["run_id"] == 3, "preload"].to_numpy()
    )
    with pytest.raises(errors.UnknownNameError):
        ds.waveform(0, "p_rv")
    with pytest.raises(errors.FormatError):
        open_dataset(small / "runs")


def test_run_file_is_netcdf4(small: Path) -> None:
    import h5netcdf

    with h5netcdf.File(run_path(small, 0), "r") as f:
        assert dict(f.dimensions.items()).keys() == {"time", "beat"}
        assert f.variables["q_p"].dimensions == ("time",) and f.variables["preload"].dimensions == ("beat",)
        v = f.variables["p_lv"]
        assert v.dtype == np.float32 and v.attrs["units"] == "mmHg" and v.compression == "gzip" and v.chunks
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(run_path(small, 0), engine="h5netcdf") as x:
        assert x.sizes["time"] == 3200 and "preload" in x and x["time"].attrs["units"] == "s"
        assert float(x["time"][-1]) == pytest.approx(15.995)
        assert x.attrs["scenario"] == "falling_svr" and x.attrs["run_id"] == 0


def test_unclean_file_is_redone(tmp_path: Path, small: Path) -> None:
    bad = tmp_path / "run_00000.nc"
    bad.write_bytes(run_path(small, 0).read_bytes()[:5000])
    assert read_run_attrs(bad) is None
    assert read_run_attrs(run_path(small, 0)) is not None


def test_resume_after_kill(tmp_path: Path, small: Path) -> None:
    # Reference: an uninterrupted generation of 4 patients (its first two patients equal `small`).
    ref = tmp_path / "ref"
    p = cohort(ref, 4, "--threads", "2", "--no-figures")
    assert p.wait(timeout=180) == 0
    out = tmp_path / "killed"
    p = cohort(out, 4, "--threads", "1", "--no-figures")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "runs").glob("run_*.nc"))) < 4:
        time.sleep(0.005)
    assert p.poll() is None, "generation finished before it could be killed"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    written = sorted((out / "runs").glob("run_*.nc"))
    assert 4 <= len(written) < 16 and not (out / "beats.parquet").exists()
    mtimes = {q.name: q.stat().st_mtime_ns for q in written}
    p = cohort(out, 4, "--threads", "2", "--no-figures")
    stdout, stderr = p.communicate(timeout=180)
    assert p.returncode == 0, stderr
    assert f"{len(written)} already there" in stdout
    for q in written:  # finished runs were not redone
        assert (out / "runs" / q.name).stat().st_mtime_ns == mtimes[q.name]
    assert not list((out / "runs").glob(".*"))  # no temporary files left
    for name in ("beats.parquet", "runs.parquet", "patients.parquet"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    a, b = open_dataset(ref).beats, open_dataset(small).beats
    np.testing.assert_array_equal(a.loc[a["patient_id"] < 2, "preload"].to_numpy(), b["preload"].to_numpy())


def test_tables_from_memory_are_the_tables_from_the_files(small: Path) -> None:
    """`lvadcore cohort` builds its tables from the values it wrote; rebuilt from the run files alone
    they equal, value for value, the Parquet tables it wrote."""
    import pandas as pd
    import pyarrow.parquet as pq

    from lvadcore.dataset import build_tables

    runs = pq.read_table(small / "runs.parquet")
    plan = [
        {k: row[k] for k in ("run_id", "patient_id", "scenario", "speed_rpm")} for row in runs.to_pylist()
    ]
    runs_t, beats_t = build_tables(small, plan, {})
    assert runs_t.schema.equals(runs.schema)  # Table.equals counts NaN != NaN: compare the frames
    pd.testing.assert_frame_equal(runs_t.to_pandas(), runs.to_pandas(), check_exact=True)
    pd.testing.assert_frame_equal(
        beats_t.to_pandas(), pq.read_table(small / "beats.parquet").to_pandas(), check_exact=True
    )
    assert beats_t.num_rows > 0 and set(runs_t.column("status").to_pylist()) == {"ok"}
