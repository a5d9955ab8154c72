"""CNN input windows: 3 s of pump flow ending at each detected flow peak, labelled with that beat's preload.

Contract (issue 4, section II-B of the paper). For one run sampled at `fs` (sample `i` at `t = i / fs`):

* peaks are the causal Rust detector's, `_core.detect_peaks(q_p, fs)`;
* for a peak at sample `p` the window is `q_p[p - length + 1 : p + 1]` (ends at the peak, inclusive);
  it needs `p >= length - 1` and a start time `(p - length + 1) / fs >= t_pump_on`, so it is all
  pump-on;
* its beat is the one with the latest onset `t_onset <= p / fs`; the onset must lie inside the window
  (`t_onset >= window start`), so the window contains the preload instant;
* its label is that beat's preload (LVEDP at onset, mmHg).

Numpy only: the core install (no torch) builds windows for estimation. `WindowDataset` is a
map-style dataset that torch's `DataLoader` accepts without this module importing torch.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lvadcore import _core
from lvadcore._spec import is_real
from lvadcore.errors import FormatError, InvalidValueError, ShapeError

F32 = NDArray[np.float32]
I64 = NDArray[np.int64]

# Bumped whenever the extraction rule changes, so stale caches are not reused.
_CACHE_FORMAT = 1


@dataclass(frozen=True)
class WindowSettings:
    """How windows are cut: `length` samples at `fs` Hz, all after `t_pump_on` s."""

    length: int = 600
    fs: float = 200.0
    t_pump_on: float = 25.0

    def __post_init__(self) -> None:
        if not (isinstance(self.length, int) and self.length >= 2):
            raise InvalidValueError(
                f"invalid value for 'length': {self.length!r} (allowed: an integer >= 2 samples)",
                field="length",
                value=repr(self.length),
                allowed="integer >= 2",
            )
        if not (is_real(self.fs) and np.isfinite(self.fs) and self.fs > 0):
            raise InvalidValueError(
                f"invalid value for 'fs': {self.fs!r} (allowed: finite, > 0 Hz)",
                field="fs",
                value=repr(self.fs),
                allowed="finite, > 0 Hz",
            )
        if not (is_real(self.t_pump_on) and np.isfinite(self.t_pump_on)):
            raise InvalidValueError(
                f"invalid value for 't_pump_on': {self.t_pump_on!r} (allowed: finite seconds)",
                field="t_pump_on",
                value=repr(self.t_pump_on),
                allowed="finite s",
            )

    def key(self) -> str:
        """A short stable hash of the settings (and the extraction format), for cache names."""
        doc = json.dumps({**dataclasses.asdict(self), "format": _CACHE_FORMAT}, sort_keys=True)
        return hashlib.sha256(doc.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Windows:
    """A set of windows with their labels and provenance, one row per detected peak."""

    x: F32  # (n, length) pump flow, L/min
    y: F32  # (n,) preload of the window's beat, mmHg
    run_id: I64
    patient_id: I64
    scenario: NDArray[np.str_]
    speed: F32  # the run's nominal speed, rpm
    t_peak: F32  # peak time in its run, s
    beat: I64  # index of the labelled beat in its run

    def __post_init__(self) -> None:
        n = self.x.shape[0]
        if self.x.ndim != 2:
            raise ShapeError(
                f"invalid shape for 'x': {self.x.shape} (allowed: (n, length))",
                field="x",
                value=str(self.x.shape),
                allowed="(n, length)",
            )
        for f in dataclasses.fields(self)[1:]:
            a = getattr(self, f.name)
            if a.shape != (n,):
                raise ShapeError(
                    f"invalid shape for {f.name!r}: {a.shape} (allowed: ({n},), one per window)",
                    field=f.name,
                    value=str(a.shape),
                    allowed=f"({n},)",
                )

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def subset(self, index: NDArray[np.integer[Any]] | NDArray[np.bool_]) -> Windows:
        return Windows(**{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)})

    @staticmethod
    def concat(parts: Sequence[Windows], length: int = 600) -> Windows:
        if not parts:
            return Windows.empty(length)
        return Windows(
            **{
                f.name: np.concatenate([getattr(p, f.name) for p in parts])
                for f in dataclasses.fields(Windows)
            }
        )

    @staticmethod
    def empty(length: int = 600) -> Windows:
        return Windows(
            x=np.zeros((0, length), np.float32),
            y=np.zeros(0, np.float32),
            run_id=np.zeros(0, np.int64),
            patient_id=np.zeros(0, np.int64),
            scenario=np.zeros(0, np.str_),
            speed=np.zeros(0, np.float32),
            t_peak=np.zeros(0, np.float32),
            beat=np.zeros(0, np.int64),
        )

    def save(self, path: str | Path) -> None:
        np.savez(path, **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    @staticmethod
    def load(path: str | Path) -> Windows:
        with np.load(path, allow_pickle=False) as z:
            return Windows(**{f.name: z[f.name] for f in dataclasses.fields(Windows)})

    def to_pandas(self) -> Any:
        """Provenance and label per window (not the samples), as a DataFrame."""
        import pandas as pd

        return pd.DataFrame(
            {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "x"}
        )


def copy_groups(x: NDArray[np.float32], y: NDArray[np.float32]) -> NDArray[np.int64]:
    """Group number of each (window, label) row: rows equal byte for byte share a number, numbered
    0, 1, ... in the order of their first row.

    A protocol cohort has many such copies: every scenario run of one patient at one speed is the
    same simulation until the scenario starts, so its windows up to then repeat in each of the six
    runs. Rows are compared through a digest of their float32 bytes and then in full, so a digest
    collision cannot merge two different rows."""
    xc = np.ascontiguousarray(x, dtype=np.float32)
    yc = np.ascontiguousarray(y, dtype=np.float32)
    if xc.ndim != 2 or yc.shape != (len(xc),):
        raise ShapeError(
            f"invalid shape for 'x': {xc.shape} with y {yc.shape} (allowed: x (n, length), y (n,))",
            field="x",
            value=str(xc.shape),
            allowed="(n, length) and y (n,)",
        )
    first: dict[bytes, list[int]] = {}  # digest -> the first row of each group with that digest
    out = np.empty(len(xc), np.int64)
    groups = 0
    for i in range(len(xc)):
        d = hashlib.blake2b(xc[i].tobytes(), digest_size=16)
        d.update(yc[i].tobytes())
        same = first.setdefault(d.digest(), [])
        g = next((out[j] for j in same if yc[j] == yc[i] and np.array_equal(xc[j], xc[i])), -1)
        if g < 0:
            g, groups = groups, groups + 1
            same.append(i)
        out[i] = g
    return out


def distinct_rows(x: NDArray[np.float32], y: NDArray[np.float32]) -> NDArray[np.int64]:
    """Indices of the first row of every distinct (window, label) pair, in order (see
    `copy_groups`)."""
    _, first = np.unique(copy_groups(x, y), return_index=True)
    return np.sort(first).astype(np.int64)


def extract(
    q_p: NDArray[np.floating[Any]],
    t_onset: NDArray[np.floating[Any]],
    preload: NDArray[np.floating[Any]],
    settings: WindowSettings = WindowSettings(),
    peaks: Sequence[int] | None = None,
    duration: NDArray[np.floating[Any]] | None = None,
) -> tuple[F32, F32, I64, I64]:
    """Windows of one run: `(x (n, length), y (n,), peak sample (n,), beat index (n,))`.

    `t_onset` and `preload` are the run's completed beats (onset s, LVEDP mmHg), onsets increasing;
    `duration` (s), if given, bounds the last one (else the median beat period does). `peaks`
    defaults to the Rust detector on `q_p`.
    """
    q = np.ascontiguousarray(q_p, dtype=np.float64)
    onset = np.asarray(t_onset, dtype=np.float64)
    pre = np.asarray(preload, dtype=np.float64)
    if q.ndim != 1 or onset.shape != pre.shape or onset.ndim != 1:
        raise ShapeError(
            f"invalid shapes: q_p {q.shape}, t_onset {onset.shape}, preload {pre.shape} "
            "(allowed: 1-D q_p, and t_onset and preload of equal 1-D length)",
            field="t_onset",
            value=str(onset.shape),
            allowed="1-D, same length as preload",
        )
    n_len, fs = settings.length, settings.fs
    pk = np.asarray(_core.detect_peaks(q.tolist(), fs) if peaks is None else peaks, dtype=np.int64)
    start = pk - (n_len - 1)
    # Half a sample of slack so a start exactly at t_pump_on is not lost to rounding.
    keep = (start >= 0) & (start / fs >= settings.t_pump_on - 0.5 / fs) & (pk < q.size)
    pk, start = pk[keep], start[keep]
    beat = np.searchsorted(onset, pk / fs + 1e-9, side="right") - 1
    # The beat table holds completed beats only, so a peak after the last onset may belong to the
    # unfinished next beat: keep it only inside the last beat's duration.
    if duration is not None:
        last_end = float(onset[-1] + np.asarray(duration, dtype=np.float64)[-1]) if onset.size else -np.inf
    else:
        last_end = float(onset[-1] + np.median(np.diff(onset))) if onset.size >= 2 else -np.inf
    ok = (beat >= 0) & ((beat < onset.size - 1) | (pk / fs < last_end))
    ok[ok] = onset[beat[ok]] >= start[ok] / fs - 1e-9
    pk, start, beat = pk[ok], start[ok], beat[ok]
    rows = start[:, None] + np.arange(n_len)[None, :]
    x = q[rows].astype(np.float32) if rows.size else np.zeros((0, n_len), np.float32)
    return x, pre[beat].astype(np.float32), pk, beat.astype(np.int64)


def from_run(
    q_p: NDArray[np.floating[Any]],
    t_onset: NDArray[np.floating[Any]],
    preload: NDArray[np.floating[Any]],
    *,
    run_id: int,
    patient_id: int,
    scenario: str,
    speed: float,
    settings: WindowSettings = WindowSettings(),
    duration: NDArray[np.floating[Any]] | None = None,
) -> Windows:
    """`extract` with the run's provenance attached."""
    x, y, pk, beat = extract(q_p, t_onset, preload, settings, duration=duration)
    n = len(y)
    return Windows(
        x=x,
        y=y,
        run_id=np.full(n, run_id, np.int64),
        patient_id=np.full(n, patient_id, np.int64),
        scenario=np.full(n, scenario),
        speed=np.full(n, speed, np.float32),
        t_peak=(pk / settings.fs).astype(np.float32),
        beat=beat,
    )


def from_sim_output(
    out: dict[str, Any],
    *,
    run_id: int,
    patient_id: int,
    scenario: str,
    speed: float,
    settings: WindowSettings = WindowSettings(),
) -> Windows:
    """Windows of an in-memory `_core.run_job` / `_core.simulate` result dict."""
    chan = [name for name, _ in _core.channels()]
    cols = [name for name, _ in _core.beat_columns()]
    beats = np.asarray(out["beats"])
    if float(out["fs"]) != settings.fs:
        raise InvalidValueError(
            f"invalid value for 'fs': the run is sampled at {out['fs']} Hz (allowed: {settings.fs} Hz, "
            "the window settings' rate)",
            field="fs",
            value=str(out["fs"]),
            allowed=str(settings.fs),
        )
    return from_run(
        np.asarray(out["channels"])[chan.index("q_p")],
        beats[:, cols.index("t_onset")],
        beats[:, cols.index("preload")],
        run_id=run_id,
        patient_id=patient_id,
        scenario=scenario,
        speed=speed,
        settings=settings,
        duration=beats[:, cols.index("duration")],
    )


def read_run_file(path: str | Path) -> dict[str, Any]:
    """The arrays and attributes of one cohort run file (netCDF4 = HDF5, read with h5py)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            doc: dict[str, Any] = {k: np.asarray(f[k][()]) for k in ("q_p", "t_onset", "preload")}
            if "duration" in f:
                doc["duration"] = np.asarray(f["duration"][()])
            for k, v in f.attrs.items():
                doc[k] = v.item() if isinstance(v, np.generic) else v
    except (OSError, KeyError) as e:
        raise FormatError(
            f"cannot read run file {str(path)!r}: {e} (allowed: a cohort netCDF4 file with q_p, t_onset, "
            "preload)",
            field="path",
            value=str(path),
            allowed="cohort run file",
        ) from e
    return doc


def _runs_table(data_dir: Path) -> Any:
    import pandas as pd

    table_path = data_dir / "runs.parquet"
    if not table_path.is_file():
        raise FormatError(
            f"invalid value for 'data': {str(data_dir)!r} has no runs.parquet (allowed: a cohort directory)",
            field="data",
            value=str(data_dir),
            allowed="a cohort directory with runs.parquet",
        )
    runs = pd.read_parquet(table_path)
    if "status" in runs.columns:
        runs = runs[runs["status"].astype(str) == "ok"]
    return runs.sort_values("run_id").reset_index(drop=True)


def iter_cohort_runs(data_dir: str | Path, settings: WindowSettings = WindowSettings()) -> Iterator[Windows]:
    """Windows of each successful run of a cohort directory, lazily, in run_id order."""
    d = Path(data_dir)
    for row in _runs_table(d).itertuples(index=False):
        run = read_run_file(d / "runs" / f"run_{int(row.run_id):05d}.nc")
        yield from_run(
            run["q_p"],
            run["t_onset"],
            run["preload"],
            run_id=int(row.run_id),
            patient_id=int(row.patient_id),
            scenario=str(row.scenario),
            speed=float(row.speed_rpm),
            settings=settings,
            duration=run.get("duration"),
        )


def load_cohort(
    data_dir: str | Path, settings: WindowSettings = WindowSettings(), *, cache: bool = True
) -> Windows:
    """All windows of a cohort directory, cached in DIR/windows_cache/ by settings and runs table."""
    d = Path(data_dir)
    runs_bytes = (d / "runs.parquet").read_bytes() if (d / "runs.parquet").is_file() else b""
    key = hashlib.sha256(runs_bytes + settings.key().encode()).hexdigest()[:16]
    cache_path = d / "windows_cache" / f"windows_{key}.npz"
    if cache and cache_path.is_file():
        return Windows.load(cache_path)
    w = Windows.concat(list(iter_cohort_runs(d, settings)), settings.length)
    if cache:
        cache_path.parent.mkdir(exist_ok=True)
        tmp = cache_path.with_suffix(".tmp.npz")
        w.save(tmp)
        tmp.replace(cache_path)
    return w


def load_cohorts(data_dirs: Sequence[str | Path], settings: WindowSettings = WindowSettings()) -> Windows:
    """The windows of several cohort directories as one set, for training on more patients.

    The cohorts must be disjoint (other seeds, no shared parameter vector: `cohort.check_disjoint`),
    so that patient-grouped folds stay honest. Patient and run ids are renumbered: those of each
    directory after the first are shifted past the largest of the ones before. One directory is
    `load_cohort`'s set unchanged."""
    from lvadcore.cohort import check_disjoint
    from lvadcore.dataset import open_dataset

    dirs = [Path(d) for d in data_dirs]
    if not dirs:
        raise InvalidValueError(
            "invalid value for 'data': no directory (allowed: one or more cohort directories)",
            field="data",
            value="[]",
            allowed="one or more cohort directories",
        )
    if len(dirs) == 1:
        return load_cohort(dirs[0], settings)
    cohorts = [open_dataset(d).cohort() for d in dirs]
    for i in range(len(dirs)):
        for j in range(i):
            try:
                check_disjoint(cohorts[j], cohorts[i])
            except InvalidValueError as e:
                raise InvalidValueError(
                    f"invalid value for 'data': {str(dirs[i])!r} and {str(dirs[j])!r} share patients ({e}) "
                    "(allowed: disjoint cohorts)",
                    field="data",
                    value=str(dirs[i]),
                    allowed="disjoint cohorts",
                ) from None
    parts, patient0, run0 = [], 0, 0
    for d in dirs:
        w = load_cohort(d, settings)
        w = dataclasses.replace(w, patient_id=w.patient_id + patient0, run_id=w.run_id + run0)
        parts.append(w)
        if len(w):
            patient0, run0 = int(w.patient_id.max()) + 1, int(w.run_id.max()) + 1
    return Windows.concat(parts, settings.length)


def simulate_windows(
    n_patients: int = 6,
    *,
    speeds: Sequence[float] = (2400.0, 3000.0),
    spread: float = 0.15,
    seed: int = 0,
    duration: float = 70.0,
    settings: WindowSettings = WindowSettings(),
) -> Windows:
    """A small in-memory stand-in cohort, for tests, benchmarks and bootstrapping (not the paper's).

    Patient i scales five parameters of the default preset (e_es_lvf, v_total, r_sa, r_pa, t_c) by
    factors from `numpy.random.default_rng(seed).uniform(1 - spread, 1 + spread)`. Each runs at each
    speed from `settings.t_pump_on` with two scenarios ('svr': R_sa x 1.6, 'pvr': R_pa x 3, first-order
    ramps with tau = 8 s from 20 s after pump start), so the preload moves within every run.
    """
    names = [r["name"] for r in _core.parameter_table()]
    base = np.asarray(_core.preset_values("default"))
    varied = ("e_es_lvf", "v_total", "r_sa", "r_pa", "t_c")
    factors = np.random.default_rng(seed).uniform(1 - spread, 1 + spread, size=(n_patients, len(varied)))
    on = settings.t_pump_on
    parts, run_id = [], 0
    for pid in range(n_patients):
        values = base.copy()
        for j, name in enumerate(varied):
            values[names.index(name)] *= factors[pid, j]
        for speed in speeds:
            for scenario, change in (
                ("svr", ("r_sa", on + 20.0, "factor", 1.6, 8.0)),
                ("pvr", ("r_pa", on + 20.0, "factor", 3.0, 8.0)),
            ):
                out = _core.run_job(
                    {
                        "params": values.tolist(),
                        "kind": "program",
                        "segments": [(0.0, 0.0), (on, speed)],
                        "duration": on + duration,
                        "changes": [change],
                        "fs": settings.fs,
                    }
                )
                parts.append(
                    from_sim_output(
                        out, run_id=run_id, patient_id=pid, scenario=scenario, speed=speed, settings=settings
                    )
                )
                run_id += 1
    return Windows.concat(parts, settings.length)


class WindowDataset:
    """Map-style dataset of `(x (1, length) float32, y float32)`; torch's DataLoader accepts it as is."""

    def __init__(self, source: Windows | str | Path, settings: WindowSettings = WindowSettings()) -> None:
        self.windows = source if isinstance(source, Windows) else load_cohort(source, settings)

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, i: int) -> tuple[F32, np.float32]:
        return self.windows.x[i][None, :], self.windows.y[i]


__all__ = [
    "WindowDataset",
    "WindowSettings",
    "Windows",
    "copy_groups",
    "distinct_rows",
    "extract",
    "from_run",
    "from_sim_output",
    "iter_cohort_runs",
    "load_cohort",
    "read_run_file",
    "simulate_windows",
]
