"""Batch generation of a cohort dataset: plan the runs, run them on the Rust thread pool (GIL
released), write each run file as it arrives, then rebuild the tables (layout: `lvadcore.dataset`).

Failures are per run: a patient the core refuses or a run that fails is recorded in runs.parquet
with status 'failed' and its error; the rest completes and is bitwise what it would be alone (runs
share nothing). Rerunning the same generation into the same directory skips finished runs.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from collections.abc import Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import lvadcore.workers
from lvadcore import __version__, _core
from lvadcore._spec import as_real
from lvadcore.batch import stream
from lvadcore.cohort import Cohort
from lvadcore.dataset import (
    RunSummary,
    build_tables,
    read_run_attrs,
    remove_stale_temps,
    run_path,
    run_payload,
    run_summary,
    write_json,
    write_parquet,
    write_run_payload,
)
from lvadcore.errors import FormatError, InvalidValueError
from lvadcore.protocol import Protocol
from lvadcore.scenarios import Interpretation, Scenario


@dataclass
class Report:
    """What a generation did; `fidelity` adds the figures computed from the finished tables."""

    out_dir: Path
    planned: int
    skipped: int
    ran: int
    failed: dict[int, str] = field(default_factory=dict)
    invalid_patients: dict[int, str] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def runs_per_s(self) -> float:
        return self.ran / self.seconds if self.seconds > 0 else math.nan


#: Run designs of a cohort: every patient in every (scenario, speed) condition, or one condition each.
DESIGNS = ("crossed", "single")


def _check_design(design: str) -> None:
    if design not in DESIGNS:
        allowed = " or ".join(repr(d) for d in DESIGNS)
        raise InvalidValueError(
            f"invalid value for 'design': {design!r} (allowed: {allowed})", "design", repr(design), allowed
        )


def plan_runs(
    cohort: Cohort,
    scenarios: Sequence[Scenario],
    speeds: Sequence[float] | None,
    protocol: Protocol,
    design: str = "crossed",
) -> list[dict[str, Any]]:
    """The runs in run_id order: patient-major, then scenario, then speed (training only).

    design "crossed" (the paper's): every patient runs every scenario at every speed. "single": patient
    i runs only condition i mod C of those C (scenario, speed) conditions, in the crossed order, so the
    same number of runs spreads over C times as many patients and each condition gets every C-th
    patient (equally often when the patient count is a multiple of C).
    """
    _check_design(design)
    conditions = [
        (sc.name, float(sp))
        for sc in scenarios
        for sp in (speeds if not protocol.tuned and speeds else [math.nan])
    ]
    plan: list[dict[str, Any]] = []
    for pid in range(cohort.n):
        if design == "crossed" or not conditions:
            mine = conditions
        else:
            mine = [conditions[pid % len(conditions)]]
        for name, sp in mine:
            plan.append({"run_id": len(plan), "patient_id": pid, "scenario": name, "speed_rpm": sp})
    return plan


def _config(
    cohort: Cohort,
    scenarios: Sequence[Scenario],
    speeds: Sequence[float] | None,
    protocol: Protocol,
    interpretation: Interpretation | None,
    design: str = "crossed",
) -> dict[str, Any]:
    # "design" is recorded only when it is not the crossed default, so that datasets written before
    # it existed still resume under the same command.
    extra = {} if design == "crossed" else {"design": design}
    return {
        "lvadcore_version": __version__,
        "cohort": cohort.manifest(),
        "scenarios": [s.to_dict() for s in scenarios],
        "interpretation": (interpretation or Interpretation()).to_dict(),
        "protocol": protocol.to_dict(),
        "speeds_rpm": None if protocol.tuned else [float(s) for s in speeds or []],
        "parameter_table": _core.parameter_table(),
        "patients_sha": _digest(cohort.values),
        **extra,
    }


def _digest(values: np.ndarray[Any, Any]) -> str:
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(values, dtype="<f8").tobytes()).hexdigest()


def _check_speeds(speeds: Sequence[float] | None, protocol: Protocol) -> None:
    if protocol.tuned:
        return
    allowed = f"{_core.SPEED_MIN_RPM:g} <= rpm <= {_core.SPEED_MAX_RPM:g}, at least one"
    if not speeds:
        raise InvalidValueError(
            f"invalid value for 'speeds': none (allowed: {allowed})", "speeds", "", allowed
        )
    for raw in speeds:
        s = as_real("speeds", raw, allowed)
        if not _core.SPEED_MIN_RPM <= s <= _core.SPEED_MAX_RPM:
            raise InvalidValueError(
                f"invalid value for 'speeds': {s:g} (allowed: {allowed})", "speeds", f"{s:g}", allowed
            )


#: `auto_writers` uses writer processes from this many runs on (below, their start costs more).
WRITER_MIN_RUNS = 200
#: Most writer processes `generate` (and `lvadcore cohort --writers`) accepts.
MAX_WRITERS = 64


def generate(
    cohort: Cohort,
    scenarios: Sequence[Scenario],
    speeds: Sequence[float] | None,
    protocol: Protocol,
    out_dir: str | Path,
    threads: int | None = None,
    progress: bool = True,
    *,
    interpretation: Interpretation | None = None,
    command: Sequence[str] | None = None,
    writers: int | str = 0,
    design: str = "crossed",
) -> Report:
    """Generate (or finish) the dataset of `cohort` x `scenarios` x `speeds` under `protocol`.

    `speeds` is ignored for the paper protocol (the speed is tuned per patient). `threads` None or 0
    uses every core. `interpretation` is recorded in the manifest (the scenarios already carry it).
    `writers`: processes that write the run files while the Rust pool simulates (0, the default:
    this process writes them; "auto": `auto_writers`, as the CLI does). The files are the same
    either way. Writer processes are spawned, so a script that asks for them needs the usual
    `if __name__ == "__main__":` guard of multiprocessing code. `design`: "crossed" (every patient x
    scenario x speed, the paper's) or "single" (one condition per patient; `plan_runs`).
    """
    _check_speeds(speeds, protocol)
    plan = plan_runs(cohort, scenarios, speeds, protocol, design)  # checks `design`, before any write
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int | np.integer) or threads < 0
    ):
        raise InvalidValueError(
            f"invalid value for 'threads': {threads!r} (allowed: >= 0)", "threads", repr(threads), ">= 0"
        )
    if writers != "auto" and (
        isinstance(writers, bool)
        or not isinstance(writers, int | np.integer)
        or not 0 <= writers <= MAX_WRITERS
    ):
        raise InvalidValueError(
            f"invalid value for 'writers': {writers!r} (allowed: 0 to {MAX_WRITERS}, or 'auto')",
            "writers",
            repr(writers),
            f"0 to {MAX_WRITERS}, or 'auto'",
        )
    t_start = time.perf_counter()
    root = Path(out_dir)
    (root / "runs").mkdir(parents=True, exist_ok=True)
    remove_stale_temps(root)
    config = _config(cohort, scenarios, speeds, protocol, interpretation, design)
    mpath = root / "manifest.json"
    if mpath.exists():
        import json

        old = json.loads(mpath.read_text(encoding="utf-8"))
        new = json.loads(json.dumps(config))
        if old.get("config") != new:
            fields = differing_fields(old.get("config"), new)
            shown = ", ".join(fields[:5]) + (f" and {len(fields) - 5} more" if len(fields) > 5 else "")
            raise FormatError(
                f"{str(root)!r} holds a different generation (its manifest.json differs in {shown}); "
                "use a new --out directory, or the command that made it to resume",
                field="out",
                value=str(root),
                allowed="an empty directory or one from the same command",
            )
    write_json(mpath, {"config": config, "command": list(command or []), "format": 1})
    import pyarrow as pa

    write_parquet(root / "patients.parquet", pa.Table.from_pandas(cohort.patients, preserve_index=False))

    by_name = {s.name: s for s in scenarios}
    pending = [r for r in plan if read_run_attrs(run_path(root, r["run_id"])) is None]
    report = Report(root, len(plan), len(plan) - len(pending), 0, invalid_patients=cohort.invalid())
    bar = _bar(progress, len(pending) + (len({r["patient_id"] for r in pending}) if protocol.tuned else 0))
    written: dict[int, RunSummary] = {}
    try:
        tunings: dict[int, dict[str, Any]] = {}
        if protocol.tuned and pending:
            pids = sorted({r["patient_id"] for r in pending})
            jobs = [protocol.tune_job(cohort.params(p)) for p in pids]
            for i, res, err in stream(jobs, threads, bar):
                if res is not None:
                    tunings[pids[i]] = res
                else:
                    for r in pending:
                        if r["patient_id"] == pids[i]:
                            report.failed[r["run_id"]] = f"speed tuning failed: {err}"
        todo = [r for r in pending if r["run_id"] not in report.failed]
        jobs = []
        for r in todo:
            changes, shifts = by_name[r["scenario"]].to_specs(
                cohort.base(r["patient_id"]), protocol.t_scenario
            )
            params = cohort.params(r["patient_id"])
            if protocol.tuned:
                jobs.append(protocol.protocol_job(params, tunings[r["patient_id"]]["speed"], changes, shifts))
            else:
                jobs.append(protocol.program_job(params, r["speed_rpm"], changes, shifts))
        writer = RunWriter(auto_writers(len(jobs), threads) if writers == "auto" else int(writers))
        try:
            for i, res, err in stream(jobs, threads, bar):
                r = todo[i]
                if res is None:
                    report.failed[r["run_id"]] = str(err)
                    continue
                attrs = _attrs(r, protocol, res, tunings.get(r["patient_id"]))
                writer.submit(run_path(root, r["run_id"]), run_payload(attrs, res))
                written[r["run_id"]] = run_summary(attrs, res)
                report.ran += 1
            writer.finish()
        except BaseException:
            writer.abort()
            raise
    finally:
        if bar is not None:
            bar.close()
    runs_t, beats_t = build_tables(root, plan, report.failed, written)
    write_parquet(root / "runs.parquet", runs_t)
    write_parquet(root / "beats.parquet", beats_t)
    report.seconds = time.perf_counter() - t_start
    return report


def auto_writers(runs: int, threads: int | None = None) -> int:
    """Writer processes for `runs` run files beside a Rust pool of `threads` threads (None or 0:
    every core): one per thread (at most 4) from `WRITER_MIN_RUNS` runs on and with two threads or
    more, else 0 (written by this process).

    Writing a run file (h5py, gzip) costs about half as much CPU time as simulating the run (34 ms
    against 55-60 ms on the 2-core development machine), so one writing thread is the bottleneck:
    the Rust pool finishes first and a core idles while the writes go on. The 2400-run training set
    took 294-368 s written by this process and 140-172 s with two writers there (docs/benchmarks.md)."""
    cores = threads or os.cpu_count() or 1
    return min(cores, 4) if cores >= 2 and runs >= WRITER_MIN_RUNS else 0


class RunWriter:
    """Writes run files (`dataset.write_run_payload`) in this process (`workers` 0) or in `workers`
    processes (`lvadcore.workers`) with at most 2 x `workers` payloads in flight, so memory stays
    bounded when the simulations outpace the writes. A failed write is raised by the `submit` or
    `finish` after it; `abort` stops the writers at once (a file they had not finished stays
    unwritten: files are written atomically, and the next generation removes their temporaries)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool = lvadcore.workers.pool(workers) if workers > 0 else None
        self._inflight: deque[Future[None]] = deque()

    def submit(self, path: Path, payload: dict[str, Any]) -> None:
        if self._pool is None:
            write_run_payload(path, payload)
            return
        while len(self._inflight) >= 2 * self.workers:
            self._inflight.popleft().result()
        self._inflight.append(self._pool.submit(write_run_payload, path, payload))

    def finish(self) -> None:
        """Wait for every submitted file; raise the first failed write."""
        while self._inflight:
            self._inflight.popleft().result()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def abort(self) -> None:
        if self._pool is not None:
            lvadcore.workers.stop(self._pool)
            self._pool = None
        self._inflight.clear()


def _attrs(
    run: dict[str, Any], protocol: Protocol, res: dict[str, Any], tuning: dict[str, Any] | None
) -> dict[str, Any]:
    t = tuning or {}
    return {
        "run_id": int(run["run_id"]),
        "patient_id": int(run["patient_id"]),
        "scenario": run["scenario"],
        "speed_rpm": float(run["speed_rpm"]),
        "protocol": protocol.kind,
        "tuned_speed": float(t.get("speed", math.nan)),
        "tuned_co": float(t.get("co", math.nan)),
        "tuned_map": float(t.get("map", math.nan)),
        "in_box": int(t["in_box"]) if tuning else -1,
        "target_preload": float(res.get("target_preload", math.nan)),
        "t_pump_on": protocol.t_pump_on,
        "t_control": protocol.t_control if protocol.tuned else math.nan,
        "t_scenario": protocol.t_scenario,
        "t_end": protocol.t_end,
    }


def differing_fields(old: object, new: object, where: str = "") -> list[str]:
    """The dotted paths of the keys at which two JSON documents differ (`cohort.seed`,
    `protocol.t_end`); a list that differs anywhere is named whole (`speeds`)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for key in [*old, *(k for k in new if k not in old)]:
            path = f"{where}.{key}" if where else str(key)
            if key not in old or key not in new:
                out.append(path)
            else:
                out += differing_fields(old[key], new[key], path)
        return out
    return [] if old == new else [where or "config"]


def _bar(progress: bool, total: int) -> Any:
    from lvadcore.progress import bar

    return bar(progress and total > 0, total, unit="run", smoothing=0.1)


def fidelity(out_dir: str | Path) -> dict[str, Any]:
    """Figures of a finished dataset: tuning share in the CO/MAP box (paper protocol), flagged
    patients, preload range after t_pump_on + 5 s, hazard beat counts and failures."""
    from lvadcore.dataset import open_dataset

    ds = open_dataset(out_dir)
    proto = ds.manifest["config"]["protocol"]
    runs, beats = ds.runs, ds.beats
    ok = runs[runs["status"] == "ok"]
    out: dict[str, Any] = {
        "runs": len(runs),
        "runs_ok": len(ok),
        "runs_failed": int((runs["status"] == "failed").sum()),
        "failed_patients": sorted(
            int(p) for p in runs.loc[runs["status"] == "failed", "patient_id"].unique()
        ),
    }
    if proto["kind"] == "paper":
        per = ok.groupby("patient_id").first()
        n_all = int(ds.manifest["config"]["cohort"]["n_patients"])
        in_box = per["in_box"].fillna(False).astype(bool)
        out["patients_tuned"] = len(per)
        out["in_box_share"] = float(in_box.sum()) / n_all if n_all else math.nan
        fl = per[~in_box].reset_index()
        out["flagged"] = [
            {"patient_id": int(pid), "speed": float(sp), "co": float(co), "map": float(mp)}
            for pid, sp, co, mp in zip(
                fl["patient_id"].to_numpy(),
                fl["tuned_speed"].to_numpy(),
                fl["tuned_co"].to_numpy(),
                fl["tuned_map"].to_numpy(),
                strict=True,
            )
        ]
        out["tuned_speed_range"] = (float(per["tuned_speed"].min()), float(per["tuned_speed"].max()))
    after = beats[beats["t_onset"] >= float(proto["t_pump_on"]) + 5.0]
    pre = after["preload"].to_numpy()
    out["beats_after_pump_on"] = len(after)
    if len(pre):
        out["preload_range"] = (float(pre.min()), float(pre.max()))
        out["preload_p1_p99"] = (float(np.percentile(pre, 1)), float(np.percentile(pre, 99)))
    out["suction_beats"] = int(after["suction"].sum())
    out["congestion_beats"] = int(after["congestion"].sum())
    out["size_bytes"] = sum(p.stat().st_size for p in Path(out_dir).rglob("*") if p.is_file())
    return out


__all__ = [
    "MAX_WRITERS",
    "WRITER_MIN_RUNS",
    "Report",
    "RunWriter",
    "auto_writers",
    "fidelity",
    "generate",
    "plan_runs",
]
