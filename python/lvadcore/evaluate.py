"""Evaluation of sensorless control on unseen patients (paper II-E, III-B; Tables IV-V, Fig. 4).

For each patient of a fresh cohort (a seed disjoint from the CNN's training cohort) one `tune` job
finds the constant speed of the paper protocol (under the default `clinical` tuning only eligible
draws are admitted, `lvadcore.screening`); then, for each patient x scenario, three closed-loop runs
share that speed and the same timeline:

    measured   FFDL-MFAC fed the measured preload (LVEDP at each beat onset)
    estimated  the same FFDL-MFAC fed the CNN estimate at each detected pump-flow peak
    constant   the tuned speed kept (law "constant"), for contrast

All runs go through `_core.BatchRunner` (Rust threads, GIL released); a run that fails is recorded
with its error and the rest complete. Each result is reduced on arrival (beats, estimates, the
speed trace as float32), so a 540-run evaluation holds about 60 MB.

Figures, all over beats or samples at or after t_control (the controller-on period):

    Table IV   R, RMSE, RPC, CV, bias (lvadcore.metrics) of the CNN estimate against the measured
               preload of its beat, per scenario and all, from the estimated runs
    Table V    suction (preload < 0 mmHg) and congestion (preload > 20 mmHg): the number of runs with
               at least one event (the paper's count, out of n_patients x scenarios) and of event beats;
               beside them the pump's inlet suction in the model (LV pressure below p_suc for at least
               `_core.INLET_SUCTION_MIN_S` in a beat, `inlet_suction_*`), which starts while LVEDP
               is still positive
    speed      mean |speed_measured - speed_estimated| per run, averaged per scenario (rpm)
    tracking   mean |preload - target| over beats in the last 10 s, and the share of samples at a
               speed limit (1800 or 4000 rpm), per scenario and variant
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from lvadcore import __version__, _core
from lvadcore.batch import stream
from lvadcore.cohort import Cohort, check_disjoint
from lvadcore.control import ControllerConfig
from lvadcore.errors import FormatError, InvalidValueError
from lvadcore.export import model_identity, training_cohorts
from lvadcore.metrics import COLUMNS, agreement
from lvadcore.progress import grow
from lvadcore.protocol import Protocol
from lvadcore.result import CONGESTION_ABOVE_MMHG, SUCTION_BELOW_MMHG
from lvadcore.result import inlet_suction as result_inlet_suction
from lvadcore.scenarios import Interpretation, Scenario, select
from lvadcore.screening import Screening, box_preloads, screen

if TYPE_CHECKING:
    import pandas as pd

VARIANTS = ("measured", "estimated", "constant")
# The hazard thresholds of the whole package (lvadcore.result).
SUCTION_MMHG = SUCTION_BELOW_MMHG
CONGESTION_MMHG = CONGESTION_ABOVE_MMHG
#: Tracking error window at the end of each run, s.
TRACK_WINDOW_S = 10.0
#: A sample within this many rpm of 1800 or 4000 counts as "at the limit".
LIMIT_TOL_RPM = 0.5
#: The seed of the project's documented training cohort (README, `lvadcore cohort --seed 1`), refused
#: when no training dataset says otherwise.
DEFAULT_TRAIN_SEED = 1
FIG4_SCENARIO = "falling_svr"
HAZARD_COLUMNS = (
    "suction_runs",
    "congestion_runs",
    "suction_beats",
    "congestion_beats",
    "inlet_suction_runs",
    "inlet_suction_beats",
    "runs_target_inside",
    "suction_runs_target_inside",
    "congestion_runs_target_inside",
)
PATIENT_COLUMNS = (
    "draw",
    "tuned_speed",
    "tuned_co",
    "tuned_map",
    "tuned_in_box",
    "box_preload_min",
    "box_preload_max",
    "box_safe",
    "target_preload",
)

#: Paper Table IV (30 unseen patients, estimated-preload FFDL-MFAC runs).
PAPER_TABLE4: dict[str, dict[str, float]] = {
    "falling_pvr": {"r": 0.98, "rmse": 0.90, "rpc": 1.26, "cv_pct": 10.83, "bias": 0.63},
    "rising_pvr": {"r": 0.97, "rmse": 0.72, "rpc": 1.41, "cv_pct": 16.87, "bias": 0.11},
    "falling_svr": {"r": 0.97, "rmse": 0.68, "rpc": 1.21, "cv_pct": 13.70, "bias": 0.30},
    "rising_svr": {"r": 0.97, "rmse": 0.94, "rpc": 1.78, "cv_pct": 12.75, "bias": 0.27},
    "exercise": {"r": 0.94, "rmse": 1.07, "rpc": 2.09, "cv_pct": 18.49, "bias": 0.13},
    "postural": {"r": 0.98, "rmse": 0.63, "rpc": 1.13, "cv_pct": 10.65, "bias": 0.27},
    "all": {"r": 0.97, "rmse": 0.84, "rpc": 1.56, "cv_pct": 14.44, "bias": 0.29},
}
#: Paper Table V (events in 180 runs each; the constant-speed contrast is not in the paper).
PAPER_TABLE5: dict[str, dict[str, float]] = {
    "measured": {"suction": 0, "congestion": 0},
    "estimated": {"suction": 0, "congestion": 0},
}
PAPER_LABELS = {
    "falling_pvr": "Falling R_pa",
    "rising_pvr": "Rising R_pa",
    "falling_svr": "Falling R_sa",
    "rising_svr": "Rising R_sa",
    "exercise": "Rest to exercise",
    "postural": "Postural change",
    "all": "All scenarios",
}


@dataclass
class RunTrace:
    """What is kept of one closed-loop run: its summary row and the arrays the figures need."""

    row: dict[str, Any]
    beat_t: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    preload: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    estimates: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 4)))
    speed: NDArray[np.float32] = field(default_factory=lambda: np.empty(0, np.float32))
    fs: float = _core.DEFAULT_FS


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Results of `evaluate`; `traces[(patient_id, scenario, variant)]` holds the kept arrays."""

    runs: pd.DataFrame
    table4: pd.DataFrame
    table5: pd.DataFrame
    table5_by_scenario: pd.DataFrame
    patients: pd.DataFrame
    speed_difference: dict[str, float]
    tracking: pd.DataFrame
    config: dict[str, Any]
    seconds: float
    traces: dict[tuple[int, str, str], RunTrace]
    out_dir: Path | None = None

    @property
    def failures(self) -> dict[str, str]:
        bad = self.runs[self.runs["status"] != "ok"]
        return {f"{r.patient_id}/{r.scenario}/{r.variant}": str(r.error) for r in bad.itertuples()}

    def to_json(self) -> dict[str, Any]:
        """The results.json document."""
        doc: dict[str, Any] = _plain(
            {
                "table4": _records(self.table4),
                "table5": _records(self.table5),
                "table5_by_scenario": self.table5_by_scenario.reset_index().to_dict(orient="records"),
                "speed_difference": self.speed_difference,
                "patients": self.patients.reset_index().to_dict(orient="records"),
                "tracking": self.tracking.reset_index().to_dict(orient="records"),
                "failures": self.failures,
                "seconds": self.seconds,
                "config": self.config,
                "paper": {"table4": PAPER_TABLE4, "table5": PAPER_TABLE5},
            }
        )
        return doc

    def markdown(self) -> str:
        """Tables IV and V next to the paper's, the speed difference and tracking, as markdown."""
        from lvadcore.evaluate_plots import markdown

        return markdown(self)


def _records(df: pd.DataFrame) -> dict[str, dict[str, Any]]:
    return {str(k): {str(c): v for c, v in row.items()} for k, row in df.to_dict(orient="index").items()}


def _plain(v: Any) -> Any:
    """JSON-ready: numpy scalars to Python, NaN/inf to None."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


# ------------------------------------------------------------------------------------ cohort checks


def training_cohort(train_data: str | Path) -> Cohort:
    """The cohort of a training dataset directory (its manifest and patients table)."""
    import pandas as pd

    root = Path(train_data)
    try:
        manifest = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
        cfg = manifest["config"]["cohort"]
        patients = pd.read_parquet(root / "patients.parquet")
    except (OSError, ValueError, KeyError) as e:
        raise FormatError(
            f"invalid value for 'train_data': {str(root)!r} is not a readable cohort dataset ({e})",
            field="train_data",
            value=str(root),
            allowed="a directory written by `lvadcore cohort`",
        ) from None
    values = patients.drop(columns=["patient_id"]).to_numpy(dtype=np.float64)
    return Cohort(
        values,
        cfg.get("seed"),
        float(cfg.get("spread", 0.0)),
        str(cfg.get("preset", "default")),
        float(cfg.get("factor_shape", 1.0)),
    )


def _model_training(model: Path) -> tuple[list[Path], set[int]]:
    """What a CNN file's train_info says of its training cohorts: the dataset directories it names
    (one, or a list for a multi-cohort fit) that exist here, and the cohort seeds it records
    (`cohort_seeds`, written by `lvadcore train`), so the check holds where the data are absent."""
    try:
        meta = _core.CnnModel(str(model)).metadata
    except (ValueError, AttributeError):
        return [], set()
    named, seeds = training_cohorts(meta)
    return [Path(d) for d in named if (Path(d) / "manifest.json").is_file()], set(seeds)


def _check_unseen(
    test: Cohort, model: Path, train_data: str | Path | None, train_seed: int | None
) -> dict[str, Any]:
    """Refuse a test cohort that shares the training seed or a patient; returns what was checked."""
    source = "train_data"
    named, seeds = _model_training(model)
    dirs = [Path(train_data)] if train_data is not None else named
    if train_data is None and (dirs or seeds):
        source = "model train_info"
    checked: dict[str, Any] = {
        "train_data": (str(dirs[0]) if len(dirs) == 1 else [str(d) for d in dirs]) if dirs else None,
        "source": source,
    }
    for data in dirs:
        train = training_cohort(data)
        check_disjoint(train, test)
        if train.seed is not None:
            seeds.add(int(train.seed))
    if train_seed is not None:
        seeds.add(int(train_seed))
    if not seeds:
        seeds.add(DEFAULT_TRAIN_SEED)
        checked["source"] = "default training seed"
    if test.seed in seeds:
        raise InvalidValueError(
            f"invalid value for 'seed': {test.seed} is the seed of the training cohort "
            f"(allowed: a seed other than {', '.join(str(s) for s in sorted(seeds))})",
            field="seed",
            value=str(test.seed),
            allowed=f"not in {sorted(seeds)}",
        )
    checked["train_seeds"] = sorted(seeds)
    return checked


# ------------------------------------------------------------------------------------------ running


def _columns(names: list[tuple[str, str]]) -> dict[str, int]:
    return {n: i for i, (n, _) in enumerate(names)}


_CH = _columns(_core.channels())
_BC = _columns(_core.beat_columns())


def safe_start(preloads: NDArray[np.float64]) -> bool:
    """Whether one of `preloads` (mmHg) lies between the hazard thresholds (0-20 mmHg, edges in)."""
    return bool(((preloads >= SUCTION_MMHG) & (preloads <= CONGESTION_MMHG)).any())


def tuning_counts(patients: pd.DataFrame) -> dict[str, Any]:
    """Counts over the patients table (`Evaluation.patients` or its results.json records): tuned
    inside the box, targets above / below the hazard thresholds, and the patients without a safe
    start inside the box (`box_unsafe`, split by why where the box preload range is there; None for a
    table from before `box_safe`)."""
    t = patients["target_preload"].to_numpy(dtype=float) if len(patients) else np.empty(0)
    out: dict[str, Any] = {
        "patients": len(patients),
        "in_box": int(patients["tuned_in_box"].astype(bool).sum()) if "tuned_in_box" in patients else 0,
        "target_above": int((t > CONGESTION_MMHG).sum()),
        "target_below": int((t < SUCTION_MMHG).sum()),
        "box_unsafe": None,
    }
    if not (len(patients) and "box_safe" in patients and patients["box_safe"].notna().all()):
        return out
    unsafe = patients[~patients["box_safe"].astype(bool)]
    out["box_unsafe"] = len(unsafe)
    if {"box_preload_min", "box_preload_max"} <= set(patients.columns):
        lo = unsafe["box_preload_min"].to_numpy(dtype=float)
        hi = unsafe["box_preload_max"].to_numpy(dtype=float)
        out.update(
            unsafe_above=int((lo > CONGESTION_MMHG).sum()),
            unsafe_below=int((hi < SUCTION_MMHG).sum()),
            unsafe_no_box=int(np.isnan(lo).sum()),
        )
    return out


def reduce_run(
    row: dict[str, Any], res: dict[str, Any], protocol: Protocol, tuning: dict[str, Any] | None = None
) -> RunTrace:
    """The kept arrays and summary figures of one finished closed-loop run; `tuning` is the result
    of the patient's tune job (a run given its speed reports no CO/MAP of its own)."""
    tune = tuning or res["tuning"]
    beats = np.asarray(res["beats"], dtype=np.float64)
    t_b = beats[:, _BC["t_onset"]] if beats.size else np.empty(0)
    pre = beats[:, _BC["preload"]] if beats.size else np.empty(0)
    fs = float(res["fs"])
    speed = np.asarray(res["channels"][_CH["speed"]], dtype=np.float64)
    est = np.asarray(res.get("estimates", np.empty((0, 4))), dtype=np.float64).reshape(-1, 4)
    target = float(res["target_preload"])
    on = t_b >= protocol.t_control
    p_on = pre[on]
    last = t_b >= protocol.t_end - TRACK_WINDOW_S
    s_on = speed[math.ceil(protocol.t_control * fs) :]
    at_min = np.abs(s_on - _core.SPEED_MIN_RPM) <= LIMIT_TOL_RPM
    at_max = np.abs(s_on - _core.SPEED_MAX_RPM) <= LIMIT_TOL_RPM
    fb_last = est[est[:, 0] >= protocol.t_end - TRACK_WINDOW_S, 2] if len(est) else pre[last]
    in_box = box_preloads(tune, protocol)
    row = dict(row)
    row.update(
        status="ok",
        error="",
        controller=str(res["controller"]),
        tuned_speed=float(tune["speed"]),
        tuned_co=float(tune["co"]),
        tuned_map=float(tune["map"]),
        tuned_in_box=bool(tune["in_box"]),
        box_preload_min=float(in_box.min()) if in_box.size else math.nan,
        box_preload_max=float(in_box.max()) if in_box.size else math.nan,
        # Some speed inside the CO/MAP box starts the patient between the hazard thresholds; for
        # the others no tuning by the paper's rule avoids a hazard at the controller's start.
        box_safe=safe_start(in_box),
        target_preload=target,
        beats_on=int(on.sum()),
        suction_beats=int((p_on < SUCTION_MMHG).sum()),
        congestion_beats=int((p_on > CONGESTION_MMHG).sum()),
        inlet_suction_beats=int(inlet_suction(beats[on]).sum()) if beats.size else 0,
        preload_min=float(p_on.min()) if p_on.size else math.nan,
        preload_max=float(p_on.max()) if p_on.size else math.nan,
        preload_last5=float(pre[-5:].mean()) if pre.size else math.nan,
        tracking_error=float(np.mean(np.abs(pre[last] - target))) if last.any() else math.nan,
        feedback_tracking_error=float(np.mean(np.abs(fb_last - target))) if fb_last.size else math.nan,
        speed_final=float(speed[-1]),
        speed_min=float(s_on.min()) if s_on.size else math.nan,
        speed_max=float(s_on.max()) if s_on.size else math.nan,
        share_at_min=float(at_min.mean()) if s_on.size else math.nan,
        share_at_max=float(at_max.mean()) if s_on.size else math.nan,
        limited=int(res["limited"]),
        n_estimates=len(est),
        nan_free=bool(np.isfinite(res["channels"]).all() and np.isfinite(beats).all()),
    )
    row["suction"] = row["suction_beats"] > 0
    row["congestion"] = row["congestion_beats"] > 0
    row["inlet_suction"] = row["inlet_suction_beats"] > 0
    return RunTrace(row, t_b, pre, est, speed.astype(np.float32), fs)


def inlet_suction(beats: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Per beat row (`_core.beat_columns()` order): whether the pump's inlet suction was active, i.e.
    LV pressure below p_suc for at least `_core.INLET_SUCTION_MIN_S` s of the beat (the model's own
    suction, rust/src/beats.rs)."""
    return result_inlet_suction(beats[:, _BC["inlet_suction_s"]])


def paper_protocol(protocol: Protocol | None) -> Protocol:
    """The closed-loop timeline: `protocol`, or the paper's by default; only the tuned ('paper') kind."""
    proto = protocol or Protocol(kind="paper")
    if proto.kind != "paper":
        raise InvalidValueError(
            f"invalid value for 'protocol': {proto.kind!r} (allowed: 'paper', the tuned timeline)",
            "protocol",
            repr(proto.kind),
            "paper",
        )
    return proto


def _check_args(n_patients: int, threads: int | None) -> None:
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 0):
        raise InvalidValueError(
            f"invalid value for 'threads': {threads!r} (allowed: an integer >= 0, 0 = every core)",
            "threads",
            repr(threads),
            ">= 0",
        )
    if isinstance(n_patients, bool) or not isinstance(n_patients, int) or n_patients < 1:
        raise InvalidValueError(
            f"invalid value for 'patients': {n_patients!r} (allowed: an integer >= 1)",
            "patients",
            repr(n_patients),
            ">= 1",
        )


def evaluate(
    model: str | Path | None = None,
    n_patients: int = 30,
    seed: int = 1001,
    preset: str = "default",
    scenarios: str | Sequence[str] = "all",
    controller: Any = None,
    protocol: Protocol | None = None,
    threads: int | None = None,
    out: str | Path | None = None,
    progress: bool = True,
    *,
    train_data: str | Path | None = None,
    train_seed: int | None = None,
    spread: float = 0.2,
    interpretation: Interpretation | None = None,
    figures: bool = True,
    factor_shape: float = 1.0,
) -> Evaluation:
    """Evaluate the sensorless controller on `n_patients` unseen patients (see the module doc).

    `model` is the CNN weight file (default: the one shipped with lvadcore). `controller` sets the
    law, its settings, update rate and u_scale of both FFDL runs (its feedback is replaced by
    measured and by the CNN): a `ControllerConfig`, or a user-written controller's class (or a
    function making one, or a function of (t, preload, target, speed); `lvadcore.loop`), made
    afresh for every run. `protocol` defaults to the paper's (kind "paper": 25/50/70/120 s).
    The seed must differ from the training cohort's: from `train_data` (a training dataset
    directory, also checked for shared patients), else from the dataset the model's train_info
    names when it exists, plus `train_seed`; with none of these the project's training seed 1.
    `out` writes results.json, table4.csv, table5.csv, runs.csv, report.md and figures.
    """
    from lvadcore.export import DEFAULT_MODEL

    t0 = time.perf_counter()
    _check_args(n_patients, threads)
    proto = paper_protocol(protocol)
    from lvadcore.loop import per_run_config

    base_cfg = per_run_config(controller)
    model_path = Path(model) if model is not None else DEFAULT_MODEL
    variants = {
        "measured": base_cfg.with_(feedback="measured", model=None),
        "estimated": base_cfg.with_(feedback="cnn", model=str(model_path)),
        "constant": ControllerConfig(law="constant"),
    }
    scs: list[Scenario] = select(scenarios, interpretation)
    bar = _bar(progress, 0)
    rows: dict[tuple[int, str, str], RunTrace] = {}

    def failed(pid: int, sc: str, var: str, why: str) -> None:
        rows[(pid, sc, var)] = RunTrace(
            {"patient_id": pid, "scenario": sc, "variant": var, "status": "failed", "error": why}
        )

    try:
        cohort, tuned, unusable, screening, unseen = draw_test_cohort(
            n_patients,
            seed,
            proto,
            model_path,
            runs_per_patient=len(scs) * len(variants),
            spread=spread,
            preset=preset,
            factor_shape=factor_shape,
            threads=threads,
            bar=bar,
            train_data=train_data,
            train_seed=train_seed,
        )
        for p, why in unusable.items():
            for sc in scs:
                for var in variants:
                    failed(p, sc.name, var, why)
        pids = sorted(tuned)
        plan: list[tuple[int, str, str]] = []
        jobs: list[dict[str, Any]] = []
        for p in pids:
            for sc in scs:
                changes, shifts = sc.to_specs(cohort.base(p), proto.t_scenario)
                for var, cfg in variants.items():
                    job = proto.protocol_job(cohort.params(p), tuned[p]["speed"], changes, shifts)
                    job.update(kind="closed_loop", controller=cfg.job())
                    plan.append((p, sc.name, var))
                    jobs.append(job)
        for i, res, err in stream(jobs, threads or 0, bar):
            p, sc_name, var = plan[i]
            law = jobs[i]["controller"].get("callback")
            if res is None or getattr(law, "error", None) is not None:
                why = (
                    str(err)
                    if res is None
                    else f"the controller raised {type(law.error).__name__}: {law.error}"
                )
                failed(p, sc_name, var, why)
                continue
            rows[(p, sc_name, var)] = reduce_run(
                {"patient_id": p, "scenario": sc_name, "variant": var, "draw": screening.draws[p]},
                res,
                proto,
                tuned[p],
            )
    finally:
        if bar is not None:
            bar.close()
    model_meta = _core.CnnModel(str(model_path)).metadata
    config = {
        "lvadcore_version": __version__,
        "model": str(model_path),
        "model_identity": model_identity(model_meta),
        "model_metadata": {k: v for k, v in model_meta.items() if not k.endswith("architecture")},
        "cohort": cohort.manifest(),
        "unseen_check": unseen,
        "screening": screening.to_dict(),
        "scenarios": [s.name for s in scs],
        "interpretation": (interpretation or Interpretation()).to_dict(),
        "protocol": proto.to_dict(),
        "controllers": {k: v.to_dict() for k, v in variants.items()},
        "thresholds": {"suction_below": SUCTION_MMHG, "congestion_above": CONGESTION_MMHG},
        "threads": threads or 0,
    }
    ev = summarise(rows, [s.name for s in scs], proto, config, time.perf_counter() - t0)
    if out is not None:
        ev = write(ev, out, figures=figures)
    return ev


def draw_test_cohort(
    n_patients: int,
    seed: int,
    protocol: Protocol,
    model: Path,
    *,
    runs_per_patient: int,
    spread: float,
    preset: str,
    factor_shape: float,
    threads: int | None,
    bar: Any,
    train_data: str | Path | None = None,
    train_seed: int | None = None,
) -> tuple[Cohort, dict[int, dict[str, Any]], dict[int, str], Screening, dict[str, Any]]:
    """The closed-loop studies' test cohort (evaluate, the fault campaign): drawn and tuned under
    `protocol` (`lvadcore.screening.screen`), checked unseen by `model`'s training cohorts, and the
    progress bar grown by its runs. Returns the cohort, each patient's tuning, the unusable
    patients with their reasons, the screening and what the unseen check checked."""
    cohort, tuned, unusable, screening = screen(
        n_patients,
        seed,
        protocol,
        spread=spread,
        preset=preset,
        factor_shape=factor_shape,
        threads=threads,
        bar=bar,
    )
    unseen = _check_unseen(cohort, model, train_data, train_seed)
    grow(bar, len(tuned) * runs_per_patient)
    return cohort, tuned, unusable, screening, unseen


def _bar(progress: bool, total: int) -> Any:
    from lvadcore.progress import bar

    return bar(progress, total, unit="run", smoothing=0.1, desc="evaluate")


# --------------------------------------------------------------------------------------- summaries


def summarise(
    traces: dict[tuple[int, str, str], RunTrace],
    scenarios: Sequence[str],
    protocol: Protocol,
    config: dict[str, Any],
    seconds: float,
) -> Evaluation:
    """Tables IV-V, the speed difference and tracking from the kept runs."""
    import pandas as pd

    sc_rank = {s: i for i, s in enumerate(scenarios)}
    keys = sorted(traces, key=lambda k: (k[0], sc_rank.get(k[1], len(sc_rank)), VARIANTS.index(k[2])))
    runs = pd.DataFrame([traces[k].row for k in keys])
    # In patient, scenario, variant order, not the order the runs finished in: the pooled pairs of
    # Table IV are then summed in the same order on every run and thread count.
    ok = {k: traces[k] for k in keys if traces[k].row["status"] == "ok"}

    t4: dict[str, dict[str, float]] = {}
    pooled: list[NDArray[np.float64]] = []
    for sc in scenarios:
        parts = [
            _on_pairs(t.estimates, protocol.t_control)
            for (_, s, v), t in ok.items()
            if s == sc and v == "estimated"
        ]
        pairs = np.concatenate(parts) if parts else np.empty((0, 4))
        pooled.append(pairs)
        t4[sc] = _agreement(pairs)
    t4["all"] = _agreement(np.concatenate(pooled) if pooled else np.empty((0, 4)))
    table4 = pd.DataFrame.from_dict(t4, orient="index")
    table4.index.name = "scenario"

    def hazards(sel: pd.DataFrame) -> dict[str, int]:
        good = sel[sel["status"] == "ok"]
        if not len(good):
            return {"runs": len(sel), "runs_ok": 0} | dict.fromkeys(HAZARD_COLUMNS, 0)
        # Runs whose target itself lies between the thresholds: a preload controller holding its
        # target cannot avoid an event in the others.
        inside = good[(good["target_preload"] >= SUCTION_MMHG) & (good["target_preload"] <= CONGESTION_MMHG)]
        return {
            "runs": len(sel),
            "runs_ok": len(good),
            "suction_runs": int(good["suction"].sum()),
            "congestion_runs": int(good["congestion"].sum()),
            "suction_beats": int(good["suction_beats"].sum()),
            "congestion_beats": int(good["congestion_beats"].sum()),
            "inlet_suction_runs": int(good["inlet_suction"].sum()),
            "inlet_suction_beats": int(good["inlet_suction_beats"].sum()),
            "runs_target_inside": len(inside),
            "suction_runs_target_inside": int(inside["suction"].sum()),
            "congestion_runs_target_inside": int(inside["congestion"].sum()),
        }

    table5 = pd.DataFrame.from_dict(
        {v: hazards(runs[runs["variant"] == v]) for v in VARIANTS}, orient="index"
    )
    table5.index.name = "variant"
    by_sc = []
    for sc in scenarios:
        for v in VARIANTS:
            sel = runs[(runs["scenario"] == sc) & (runs["variant"] == v)]
            by_sc.append({"scenario": sc, "variant": v, **hazards(sel)})
    table5_by_scenario = pd.DataFrame(by_sc).set_index(["scenario", "variant"])

    diffs: dict[str, list[float]] = {sc: [] for sc in scenarios}
    for (p, sc, v), t in ok.items():
        other = ok.get((p, sc, "estimated"))
        if v == "measured" and other is not None:
            i0 = math.ceil(protocol.t_control * t.fs)
            a, b = t.speed[i0:].astype(np.float64), other.speed[i0:].astype(np.float64)
            n = min(len(a), len(b))
            diffs[sc].append(float(np.mean(np.abs(a[:n] - b[:n]))))
    speed_difference = {sc: float(np.mean(d)) if d else math.nan for sc, d in diffs.items()}
    every = [x for d in diffs.values() for x in d]
    speed_difference["all"] = float(np.mean(every)) if every else math.nan

    good = runs[runs["status"] == "ok"] if "status" in runs else runs
    track_cols = ["tracking_error", "feedback_tracking_error", "share_at_min", "share_at_max"]
    if len(good):
        tracking = good.groupby(["scenario", "variant"])[track_cols].mean()
        tracking["runs_ending_at_limit"] = good.groupby(["scenario", "variant"])["speed_final"].apply(
            lambda s: int(
                ((s - _core.SPEED_MIN_RPM).abs() <= LIMIT_TOL_RPM).sum()
                + ((s - _core.SPEED_MAX_RPM).abs() <= LIMIT_TOL_RPM).sum()
            )
        )
        order = pd.MultiIndex.from_product([list(scenarios), list(VARIANTS)], names=["scenario", "variant"])
        tracking = tracking.reindex(order).dropna(how="all")
    else:
        tracking = pd.DataFrame(columns=[*track_cols, "runs_ending_at_limit"])
    cols = ["patient_id", *PATIENT_COLUMNS]
    patients = (
        good[cols].groupby("patient_id").first()
        if len(good)
        else pd.DataFrame(columns=cols).set_index("patient_id")
    )
    return Evaluation(
        runs=runs,
        patients=patients,
        table4=table4,
        table5=table5,
        table5_by_scenario=table5_by_scenario,
        speed_difference=speed_difference,
        tracking=tracking,
        config=config,
        seconds=seconds,
        traces=traces,
    )


def _on_pairs(est: NDArray[np.float64], t_control: float) -> NDArray[np.float64]:
    """Estimate rows at or after t_control whose beat has a measured preload."""
    keep = (est[:, 0] >= t_control) & np.isfinite(est[:, 2]) & np.isfinite(est[:, 3])
    return est[keep]


def _agreement(pairs: NDArray[np.float64]) -> dict[str, float]:
    if len(pairs) < 2:
        return {key: math.nan for key, _ in COLUMNS} | {"n": len(pairs)}
    return agreement(pairs[:, 2], pairs[:, 3])


# ------------------------------------------------------------------------------------------ writing


def paper_table4(table4: pd.DataFrame) -> pd.DataFrame:
    """Table IV with the paper's value beside each of ours (`paper_<col>`)."""
    df = table4.copy()
    for key, _ in COLUMNS:
        df[f"paper_{key}"] = [PAPER_TABLE4.get(str(s), {}).get(key, math.nan) for s in df.index]
    df.insert(0, "label", [PAPER_LABELS.get(str(s), str(s)) for s in df.index])
    return df


def paper_table5(table5: pd.DataFrame) -> pd.DataFrame:
    """Table V with the paper's counts (runs with an event) beside ours."""
    df = table5.copy()
    df["paper_suction"] = [PAPER_TABLE5.get(str(v), {}).get("suction", math.nan) for v in df.index]
    df["paper_congestion"] = [PAPER_TABLE5.get(str(v), {}).get("congestion", math.nan) for v in df.index]
    return df


def write(ev: Evaluation, out: str | Path, figures: bool = True) -> Evaluation:
    """Write the outputs of `ev` into `out` (see `evaluate`); returns `ev` with `out_dir` set."""
    from dataclasses import replace

    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    ev = replace(ev, out_dir=root)
    (root / "results.json").write_text(json.dumps(ev.to_json(), indent=1) + "\n", encoding="utf-8")
    paper_table4(ev.table4).to_csv(root / "table4.csv")
    paper_table5(ev.table5).to_csv(root / "table5.csv")
    ev.runs.to_csv(root / "runs.csv", index=False)
    from lvadcore.evaluate_plots import remove_figures, write_figures

    if figures:
        write_figures(ev, root)
    else:
        remove_figures(root)  # an earlier run's figures would not match these results
    (root / "report.md").write_text(ev.markdown(), encoding="utf-8")
    return ev


def fig4_patient(n_patients: int) -> int:
    """The Fig. 4 patient: 23 (the paper's) when the cohort has one, else 0."""
    return 23 if n_patients >= 24 else 0


__all__ = [
    "CONGESTION_MMHG",
    "PAPER_TABLE4",
    "PAPER_TABLE5",
    "SUCTION_MMHG",
    "VARIANTS",
    "Evaluation",
    "RunTrace",
    "evaluate",
    "fig4_patient",
    "paper_table4",
    "paper_table5",
    "reduce_run",
    "summarise",
    "training_cohort",
    "write",
]
