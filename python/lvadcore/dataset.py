"""Cohort datasets on disk: one netCDF4/HDF5 file per run plus Parquet tables, and a reader.

Layout of a dataset directory DIR (written by `lvadcore.generate.generate` / `lvadcore cohort`):

    DIR/manifest.json        seed, spread, preset, sampling rule, lvadcore version, the parameter
                             table, scenarios (as data), interpretation, protocol, speeds, run plan
                             size and the command line
    DIR/patients.parquet     patient_id + every parameter value (canonical order, model units)
    DIR/runs/run_00000.nc    one file per run (netCDF-4 = HDF5 with dimension scales; xarray,
                             Dask, MATLAB `ncread`/`h5read` and h5py open it):
                               dims     time (200 Hz samples), beat (complete beats)
                               coords   time (s, float64), beat (0..n-1)
                               data     q_p, p_lv, p_ao, p_la, speed on `time`: float32, chunked
                                        (4000 samples), shuffle + zlib level 4, with a `units` attribute
                               beats    every column of `_core.beat_columns()` on `beat`, float64
                               attrs    run_id, patient_id, scenario, speed_rpm (nan when tuned),
                                        protocol ('training' | 'paper'), tuned_speed, tuned_co,
                                        tuned_map (nan for training), in_box (1, 0, or -1 when not
                                        tuned), target_preload (nan for training), volume_error_max,
                                        fs, h, lvadcore_version, complete = 1
    DIR/runs.parquet         run_id, patient_id, scenario, speed_rpm, status ('ok' | 'failed'),
                             error ('' when ok), tuned_speed, tuned_co, tuned_map, in_box (nullable
                             bool), target_preload, volume_error_max
    DIR/beats.parquet        run_id, patient_id, scenario, speed_rpm, every beat column, suction
                             (preload < 0 mmHg), congestion (preload > 20 mmHg); one row per beat,
                             sorted by run_id then beat
    DIR/figures/             optional PNG figures (`lvadcore.cohort_plots`)

Units: pressures mmHg, flows L/min, speed rpm, time s. Run ids number the plan patient-major:
training `(patient, scenario, speed)`, paper `(patient, scenario)`.

Every file is written atomically (a temporary file in the same directory, fsync, `os.replace`), so a
run file either exists complete or not at all. The tables hold the values of the run files (a
generation takes those of the runs it wrote from memory and reads the others back), so an
interrupted generation resumes by redoing only the runs whose file is missing or does not open.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from lvadcore import __version__
from lvadcore._spec import beat_specs, channel_specs
from lvadcore.errors import FormatError, UnknownNameError
from lvadcore.result import CONGESTION_ABOVE_MMHG, SUCTION_BELOW_MMHG

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

    from lvadcore.cohort import Cohort

#: Waveforms kept per run (all at the output rate, 200 Hz).
WAVEFORMS = ("q_p", "p_lv", "p_ao", "p_la", "speed")
CHUNK = 4000
RUN_COLUMNS = (
    "run_id",
    "patient_id",
    "scenario",
    "speed_rpm",
    "status",
    "error",
    "tuned_speed",
    "tuned_co",
    "tuned_map",
    "in_box",
    "target_preload",
    "volume_error_max",
)


def run_path(root: str | os.PathLike[str], run_id: int) -> Path:
    return Path(root) / "runs" / f"run_{run_id:05d}.nc"


# -- atomic writes ---------------------------------------------------------------------------------


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """Call `write(tmp)` on a temporary path beside `path`, fsync it, and move it into place."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    _fsync_dir(path.parent)


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:  # directories cannot be opened on some platforms; the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_json(path: Path, doc: Mapping[str, Any]) -> None:
    text = json.dumps(doc, indent=2, sort_keys=True, allow_nan=True) + "\n"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_parquet(path: Path, table: pa.Table) -> None:
    import pyarrow.parquet as pq

    atomic_write(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))


def remove_stale_temps(root: Path) -> None:
    """Temporary files left by a killed writer (never a finished file)."""
    for d in (root, root / "runs"):
        if d.is_dir():
            for p in d.glob(".*.tmp-*"):
                p.unlink(missing_ok=True)


# -- run files -------------------------------------------------------------------------------------


def write_run(path: Path, attrs: Mapping[str, Any], result: Mapping[str, Any]) -> None:
    """One run file from a `_core` program/protocol result; `attrs` as in the module doc.

    The file follows the netCDF-4 conventions (HDF5 dimension scales with `_Netcdf4Dimid`, the
    `_NCProperties` attribute) and is written with h5py directly: h5netcdf's writer costs ~4 ms per
    variable here (it rescans the group on each create), more than the 18 beat columns can afford at
    thousands of runs. h5netcdf and xarray read the files (tests/test_dataset.py checks both).
    """
    write_run_payload(path, run_payload(attrs, result))


def run_payload(attrs: Mapping[str, Any], result: Mapping[str, Any]) -> dict[str, Any]:
    """What a run file holds of a `_core` result, as plain picklable values (the kept waveforms
    as float32, about 0.5 MB for 120 s): the work item `generate` hands to a writer process."""
    names = [n for n, _ in channel_specs()]
    channels: NDArray[np.float64] = result["channels"]
    return {
        "attrs": dict(attrs),
        "waveforms": np.stack([channels[names.index(w)] for w in WAVEFORMS]).astype(np.float32),
        "beats": np.asarray(result["beats"], dtype=np.float64),
        "fs": float(result["fs"]),
        "h": float(result["h"]),
        "volume_error_max": float(result["volume_error_max"]),
    }


def write_run_payload(path: Path, payload: Mapping[str, Any]) -> None:
    """Write one run file (atomically) from `run_payload`'s values; see `write_run`."""
    import h5py

    units = dict(channel_specs())
    attrs: Mapping[str, Any] = payload["attrs"]
    waveforms: NDArray[np.float32] = payload["waveforms"]
    beats: NDArray[np.float64] = payload["beats"]
    n, nb = waveforms.shape[1], beats.shape[0]

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w", libver="earliest", track_order=True) as f:
            f.attrs["_NCProperties"] = np.bytes_(f"version=2,lvadcore={__version__},h5py={h5py.__version__}")
            dims = {}
            for dimid, (dim, data, unit) in enumerate(
                (("time", np.arange(n) / payload["fs"], "s"), ("beat", np.arange(nb, dtype=np.int64), ""))
            ):
                d = f.create_dataset(dim, data=data, **_comp(len(data)))
                d.make_scale(dim)
                d.attrs["_Netcdf4Dimid"] = np.int32(dimid)
                d.attrs["_Netcdf4Coordinates"] = np.array([dimid], dtype=np.int32)
                if unit:
                    d.attrs["units"] = unit
                dims[dim] = (d, dimid)

            def var(name: str, dim: str, data: NDArray[Any], unit: str) -> None:
                scale, dimid = dims[dim]
                v = f.create_dataset(name, data=data, **_comp(len(data)))
                v.dims[0].attach_scale(scale)
                v.attrs["_Netcdf4Coordinates"] = np.array([dimid], dtype=np.int32)
                v.attrs["units"] = unit

            for w, wave in zip(WAVEFORMS, waveforms, strict=True):
                var(w, "time", wave, units[w])
            for j, (col, unit) in enumerate(beat_specs()):
                var(col, "beat", np.ascontiguousarray(beats[:, j]), unit)
            for k, val in attrs.items():
                f.attrs[k] = val
            f.attrs["fs"] = payload["fs"]
            f.attrs["h"] = payload["h"]
            f.attrs["volume_error_max"] = payload["volume_error_max"]
            f.attrs["lvadcore_version"] = __version__
            f.attrs["complete"] = 1

    atomic_write(path, write)


def _comp(n: int) -> dict[str, Any]:
    if n == 0:
        return {}
    return {"chunks": (min(CHUNK, n),), "compression": "gzip", "compression_opts": 4, "shuffle": True}


def _plain(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def read_run_attrs(path: Path) -> dict[str, Any] | None:
    """The attributes of a complete run file, or None when it is missing or does not open cleanly.

    Read with h5py directly (the netCDF bookkeeping attribute `_NCProperties` left out, as h5netcdf
    does): opening with h5netcdf scans every dimension scale, ~9x slower per file, which dominated
    rebuilding the tables of a 2400-run cohort."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            attrs = {k: _plain(v) for k, v in f.attrs.items() if k != "_NCProperties"}
            if attrs.get("complete") != 1 or any(w not in f for w in WAVEFORMS):
                return None
            return attrs
    except (OSError, ValueError, KeyError):
        return None


def read_run_beats(path: Path) -> dict[str, NDArray[np.float64]]:
    import h5py

    with h5py.File(path, "r") as f:
        return {col: np.asarray(f[col][...], dtype=np.float64) for col, _ in beat_specs()}


# -- tables ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSummary:
    """What the tables need of one run file, as its writer stored it (`run_summary`)."""

    attrs: Mapping[str, Any]
    beats: Mapping[str, NDArray[np.float64]]


def run_summary(attrs: Mapping[str, Any], result: Mapping[str, Any]) -> RunSummary:
    """The table values of the file `write_run(path, attrs, result)` wrote, without reading it back:
    the same attributes and beat columns that `read_run_attrs` and `read_run_beats` return."""
    beats: NDArray[np.float64] = result["beats"]
    full = {**attrs, "volume_error_max": float(result["volume_error_max"])}
    cols = {c: np.ascontiguousarray(beats[:, j], dtype=np.float64) for j, (c, _) in enumerate(beat_specs())}
    return RunSummary(full, cols)


def build_tables(
    root: Path,
    plan: list[dict[str, Any]],
    failures: Mapping[int, str],
    written: Mapping[int, RunSummary] | None = None,
) -> tuple[pa.Table, pa.Table]:
    """`(runs, beats)` Arrow tables from the run files of `plan` (dicts with run_id, patient_id,
    scenario, speed_rpm) and the failures of this generation.

    `written` holds the runs this generation wrote (`run_summary`): their values come from memory
    instead of being read back (re-reading 2400 files took 20 s of a 110 s generation), the others
    (done by an earlier, interrupted generation) from their files; the tables are the same either way."""
    import pyarrow as pa

    known = written or {}
    runs: dict[str, list[Any]] = {c: [] for c in RUN_COLUMNS}
    beat_cols = [c for c, _ in beat_specs()]
    parts: dict[str, list[Any]] = {
        c: [] for c in ("run_id", "patient_id", "scenario", "speed_rpm", *beat_cols)
    }
    for run in plan:
        rid = run["run_id"]
        path = run_path(root, rid)
        summary = known.get(rid)  # never a failed run: only written runs are known
        if rid in failures:
            attrs = None
        else:
            attrs = summary.attrs if summary is not None else read_run_attrs(path)
        row = {k: run[k] for k in ("run_id", "patient_id", "scenario", "speed_rpm")}
        if attrs is None:
            row.update(
                status="failed",
                error=failures.get(rid, "run file missing or unreadable"),
                tuned_speed=np.nan,
                tuned_co=np.nan,
                tuned_map=np.nan,
                in_box=None,
                target_preload=np.nan,
                volume_error_max=np.nan,
            )
        else:
            ib = int(attrs["in_box"])
            row.update(
                status="ok",
                error="",
                tuned_speed=float(attrs["tuned_speed"]),
                tuned_co=float(attrs["tuned_co"]),
                tuned_map=float(attrs["tuned_map"]),
                in_box=None if ib < 0 else bool(ib),
                target_preload=float(attrs["target_preload"]),
                volume_error_max=float(attrs["volume_error_max"]),
            )
            b = summary.beats if summary is not None else read_run_beats(path)
            nb = len(b["preload"])
            for k in ("run_id", "patient_id", "scenario", "speed_rpm"):
                parts[k].append(np.full(nb, run[k], dtype=object if k == "scenario" else None))
            for c in beat_cols:
                parts[c].append(b[c])
        for k in RUN_COLUMNS:
            runs[k].append(row[k])
    run_schema = pa.schema(
        [
            ("run_id", pa.int64()),
            ("patient_id", pa.int64()),
            ("scenario", pa.string()),
            ("speed_rpm", pa.float64()),
            ("status", pa.string()),
            ("error", pa.string()),
            ("tuned_speed", pa.float64()),
            ("tuned_co", pa.float64()),
            ("tuned_map", pa.float64()),
            ("in_box", pa.bool_()),
            ("target_preload", pa.float64()),
            ("volume_error_max", pa.float64()),
        ]
    )
    runs_t = pa.table(
        {k: pa.array(v, type=run_schema.field(k).type) for k, v in runs.items()}, schema=run_schema
    )

    def cat(k: str, dtype: Any) -> NDArray[Any]:
        return np.concatenate(parts[k]).astype(dtype) if parts[k] else np.zeros(0, dtype=dtype)

    cols: dict[str, Any] = {
        "run_id": pa.array(cat("run_id", np.int64)),
        "patient_id": pa.array(cat("patient_id", np.int64)),
        "scenario": pa.array(cat("scenario", object).tolist(), type=pa.string()),
        "speed_rpm": pa.array(cat("speed_rpm", np.float64)),
    }
    for c in beat_cols:
        cols[c] = pa.array(cat(c, np.int64 if c == "index" else np.float64))
    preload = cat("preload", np.float64)
    cols["suction"] = pa.array(preload < SUCTION_BELOW_MMHG)
    cols["congestion"] = pa.array(preload > CONGESTION_ABOVE_MMHG)
    return runs_t, pa.table(cols)


# -- reader ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    """One run read back: attributes, the waveforms (float32, 200 Hz) and the beat table."""

    run_id: int
    attrs: Mapping[str, Any]
    waveforms: Mapping[str, NDArray[np.float32]]
    beats: pd.DataFrame

    @property
    def t(self) -> NDArray[np.float64]:
        n = len(next(iter(self.waveforms.values())))
        return np.arange(n) / float(self.attrs["fs"])


class Dataset:
    """A dataset directory opened for reading (the tables load on first access)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        mpath = self.root / "manifest.json"
        try:
            self.manifest: dict[str, Any] = json.loads(mpath.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise FormatError(
                f"not an lvadcore dataset: cannot read {str(mpath)!r}: {e}",
                str(mpath),
                "",
                "a dataset directory",
            ) from e

    def _table(self, name: str) -> pd.DataFrame:
        import pandas as pd

        path = self.root / f"{name}.parquet"
        if not path.exists():
            raise FormatError(
                f"dataset table {str(path)!r} is missing (generation unfinished?)",
                str(path),
                "",
                "rerun the same `lvadcore cohort` command to finish it",
            )
        return pd.read_parquet(path)

    @cached_property
    def runs(self) -> pd.DataFrame:
        return self._table("runs")

    @cached_property
    def beats(self) -> pd.DataFrame:
        return self._table("beats")

    @cached_property
    def patients(self) -> pd.DataFrame:
        return self._table("patients")

    def run_path(self, run_id: int) -> Path:
        return run_path(self.root, run_id)

    def cohort(self) -> Cohort:
        """The virtual patients of this dataset (parameter values, seed, spread, preset and, for a
        test cohort drawn under the clinical tuning, its screening record)."""
        from lvadcore.cohort import Cohort

        cfg = self.manifest["config"]["cohort"]
        vals = self.patients.drop(columns="patient_id").to_numpy(dtype=np.float64)
        shape = float(cfg.get("factor_shape", 1.0))
        return Cohort(vals, cfg["seed"], cfg["spread"], cfg["preset"], shape, cfg.get("screening"))

    def waveform(self, run_id: int, name: str) -> NDArray[np.float32]:
        """One stored waveform of one run (one of `WAVEFORMS`)."""
        import h5netcdf

        if name not in WAVEFORMS:
            raise UnknownNameError(
                f"unknown waveform {name!r} (known: {', '.join(WAVEFORMS)})",
                "waveform",
                name,
                ", ".join(WAVEFORMS),
            )
        path = self.run_path(run_id)
        if not path.exists():
            raise FormatError(f"run {run_id} has no file ({str(path)!r}; failed run?)", "run_id", str(run_id))
        with h5netcdf.File(path, "r") as f:
            return np.asarray(f.variables[name][...])

    def read_run(self, run_id: int) -> Run:
        import h5netcdf
        import pandas as pd

        path = self.run_path(run_id)
        with h5netcdf.File(path, "r") as f:
            attrs = {k: _plain(v) for k, v in f.attrs.items()}
            waves = {w: np.asarray(f.variables[w][...]) for w in WAVEFORMS}
            beats = pd.DataFrame({c: np.asarray(f.variables[c][...]) for c, _ in beat_specs()})
        return Run(run_id, attrs, waves, beats)

    def iter_runs(self, status: str = "ok") -> Iterator[Run]:
        """Every run with `status` ('ok' by default), in run_id order."""
        for rid in self.runs.loc[self.runs["status"] == status, "run_id"]:
            yield self.read_run(int(rid))


def open_dataset(root: str | os.PathLike[str]) -> Dataset:
    """Open a dataset directory written by `lvadcore cohort` (layout in the module doc)."""
    return Dataset(root)


__all__ = ["WAVEFORMS", "Dataset", "Run", "open_dataset", "run_path"]
