"""`lvadcore reproduce`: the paper's whole study as one resumable pipeline of stages.

    train_data  training cohort x scenarios x speeds under the training protocol  (lvadcore.generate)
    cv          k-fold cross-validation of the CNN on its windows: Table III       (lvadcore.train)
    model       the final CNN on every window, exported to DIR/model.safetensors   (lvadcore.export)
    evaluate    unseen cohort, FFDL-MFAC with measured and estimated preload and constant speed:
                Tables IV-V, Fig. 4, traces                                        (lvadcore.evaluate)
    reference   the same evaluation with a second CNN (`[reference] model`, by default the shipped
                one), so the reproduction's estimator reads beside it              (lvadcore.evaluate)
    report      DIR/report.md, DIR/report.html (self-contained), DIR/results.json  (reproduce_report)

Each stage writes DIR/<stage>/stage.json with its fingerprint: the SHA-256 of the configuration keys
it reads (`DEPENDS`), the fingerprints of the stages it reads from and the lvadcore version (and,
for the reference stage, the reference file's `model_identity`, so a rewritten file reruns it). A rerun
skips a stage whose last run finished with the same fingerprint; a changed fingerprint clears the
stage's directory and reruns it, and with it everything downstream. `threads` and `cv_workers` are
in no fingerprint (the results depend on them only through float rounding). The log, with each
stage's run time, the CPU share the host stole and a host probe (`host_probe`), is DIR/reproduce.log.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import statistics
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lvadcore import __version__

if TYPE_CHECKING:
    from lvadcore.control import ControllerConfig
    from lvadcore.model import CnnConfig
    from lvadcore.protocol import Protocol, TuningRule
    from lvadcore.scenarios import Interpretation
    from lvadcore.train import TrainConfig
    from lvadcore.windows import WindowSettings

Config = Mapping[str, Mapping[str, Any]]

STAGES = ("train_data", "cv", "model", "evaluate", "reference", "report")
_TRAIN_PROTOCOL = ("protocol.t_pump_on", "protocol.t_scenario", "protocol.t_end")
_COHORT = ("study.preset", "study.spread", "study.factor_shape")
_CLOSED_LOOP = (*_COHORT, "test_cohort", "scenarios", "protocol", "controller")
#: (configuration keys or whole sections, upstream stages) each stage's fingerprint covers.
DEPENDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "train_data": ((*_COHORT, "train_cohort", "scenarios", *_TRAIN_PROTOCOL), ()),
    "cv": (("windows", "network", "training", "cv", "protocol.t_pump_on"), ("train_data",)),
    "model": (("windows", "network", "training", "protocol.t_pump_on", "model"), ("train_data",)),
    "evaluate": (_CLOSED_LOOP, ("model",)),
    "reference": ((*_CLOSED_LOOP, "reference"), ()),
    "report": ((), ("train_data", "cv", "model", "evaluate", "reference")),
}
#: Bumped when a stage's outputs change meaning, so old directories are not reused.
STAGE_FORMAT = 1
N_EXAMPLE_WINDOWS = 6
#: The host probe timed before every stage and at the end (`host_probe`): a 120 s simulation of the
#: default patient at 2600 rpm, this many times.
HOST_PROBE_REPEATS = 5


# ------------------------------------------------------------------ library objects from the config


def train_protocol(cfg: Config) -> Protocol:
    from lvadcore.protocol import Protocol

    p = cfg["protocol"]
    return Protocol("training", t_pump_on=p["t_pump_on"], t_scenario=p["t_scenario"], t_end=p["t_end"])


def test_protocol(cfg: Config) -> Protocol:
    from lvadcore.protocol import Protocol

    p = cfg["protocol"]
    return Protocol(
        "paper",
        t_pump_on=p["t_pump_on"],
        t_control=p["t_control"],
        t_scenario=p["t_scenario"],
        t_end=p["t_end"],
        co_range=tuple(p["co_range"]),
        map_range=tuple(p["map_range"]),
        target=tuple(p["target"]),
        grid_step=p["grid_step"],
        tuning=p["tuning"],
        preload_band=(float(p["preload_band"][0]), float(p["preload_band"][1])),
    )


def interpretation(cfg: Config) -> Interpretation:
    from lvadcore.scenarios import Interpretation

    return Interpretation(**cfg["scenarios"])


def window_settings(cfg: Config) -> WindowSettings:
    from lvadcore.windows import WindowSettings

    return WindowSettings(length=cfg["windows"]["length"], t_pump_on=cfg["protocol"]["t_pump_on"])


def network(cfg: Config) -> CnnConfig:
    from lvadcore.model import CnnConfig

    n = cfg["network"]
    return CnnConfig(
        input_length=cfg["windows"]["length"],
        fc=tuple(n["fc"]),
        slope=n["slope"],
        dropout=n["dropout"],
        batch_norm=n["batch_norm"],
    ).widened(n["width"])


def threads(cfg: Config) -> int:
    """Worker threads: the configured count, 0 meaning every core."""
    return int(cfg["study"]["threads"]) or (os.cpu_count() or 1)


def train_config(cfg: Config) -> TrainConfig:
    from lvadcore.train import TrainConfig

    return TrainConfig(**cfg["training"], threads=threads(cfg))


def controller(cfg: Config) -> ControllerConfig:
    from lvadcore.control import ControllerConfig

    c = cfg["controller"]
    return ControllerConfig(law=c["law"], settings=c["settings"], update=c["update"], u_scale=c["u_scale"])


# ----------------------------------------------------------------------------- fingerprints, stages


#: Keys added after reproductions were written, with the default that such a reproduction ran with:
#: at that default a key is left out of the fingerprints, so those stages keep theirs.
_ADDED_DEFAULTS: dict[str, Any] = {"train_cohort.design": "crossed", "study.factor_shape": 1.0}


def _pick(cfg: Config, key: str) -> Any:
    """A section (`key` without a dot) or one value; an added key that `cfg` lacks is its default."""
    section, _, name = key.partition(".")
    if not name:
        return cfg[section]
    return cfg[section].get(name, _ADDED_DEFAULTS[key]) if key in _ADDED_DEFAULTS else cfg[section][name]


def _fingerprinted(cfg: Config, keys: Sequence[str]) -> dict[str, Any]:
    """`{key: _pick(cfg, key)}` for `keys`, less each of `_ADDED_DEFAULTS` that is at its default
    (a whole key, or an entry of a section picked whole)."""
    doc = {k: _pick(cfg, k) for k in keys}
    for added, default in _ADDED_DEFAULTS.items():
        section, _, name = added.partition(".")
        if added in doc and doc[added] == default:
            del doc[added]
        elif section in doc and doc[section].get(name, default) == default:
            doc[section] = {k: v for k, v in doc[section].items() if k != name}
    return doc


def depends(cfg: Config, stage: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The configuration keys and upstream stages of `stage`: `DEPENDS`, where the fold ensemble
    (`[model] estimator = "folds"`) adds the CV stage (whose fingerprint covers its keys) to the
    model's upstream."""
    keys, ups = DEPENDS[stage]
    if stage == "model" and cfg["model"]["estimator"] == "folds":
        return keys, (*ups, "cv")
    return keys, ups


def reference_path(cfg: Config) -> Path | None:
    """The reference CNN file of `[reference] model`: the shipped model for "default", None for "off"."""
    from lvadcore.export import DEFAULT_MODEL

    v = cfg["reference"]["model"]
    return None if v == "off" else DEFAULT_MODEL if v == "default" else Path(v)


def fingerprint(cfg: Config, stage: str, upstream: Mapping[str, str]) -> str:
    keys, ups = depends(cfg, stage)
    doc: dict[str, Any] = {
        "stage": stage,
        "format": STAGE_FORMAT,
        "lvadcore_version": __version__,
        "config": _fingerprinted(cfg, keys),
        "upstream": {u: upstream[u] for u in ups},
    }
    if stage == "reference" and (path := reference_path(cfg)) is not None:
        from lvadcore.export import model_identity, read_safetensors

        doc["reference_identity"] = model_identity(read_safetensors(path)[1])
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def read_stage(out: Path, stage: str) -> dict[str, Any] | None:
    """DIR/<stage>/stage.json, or None when missing or unreadable."""
    try:
        doc: dict[str, Any] = json.loads((out / stage / "stage.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc


def _write_json(path: Path, doc: Any) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=_json_default) + "\n", encoding="utf-8")
    tmp.replace(path)


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def cpu_times(path: str | Path = "/proc/stat") -> tuple[int, int, int] | None:
    """(busy, stolen, total) clock ticks of every CPU since boot from Linux's /proc/stat, or None
    where it cannot be read. "Stolen" is time the hypervisor gave to other guests while this one had
    work: on a shared virtual machine it is why the same stage can take 1.5x longer an hour later."""
    try:
        with open(path, encoding="ascii") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    try:
        user, nice, system, idle, iowait, irq, softirq, steal = (int(v) for v in fields[1:9])
    except ValueError:
        return None
    busy = user + nice + system + irq + softirq
    return busy, steal, busy + steal + idle + iowait


def cpu_share(
    before: tuple[int, int, int] | None, after: tuple[int, int, int] | None
) -> dict[str, float] | None:
    """Percent of all CPU time between two `cpu_times` readings that was busy and that was stolen."""
    if before is None or after is None or after[2] <= before[2]:
        return None
    total = after[2] - before[2]
    return {
        "busy_pct": 100.0 * (after[0] - before[0]) / total,
        "steal_pct": 100.0 * (after[1] - before[1]) / total,
    }


def _cpu_note(share: dict[str, float] | None) -> str:
    if share is None:
        return ""
    return f" (CPU busy {share['busy_pct']:.0f} %, stolen by the host {share['steal_pct']:.0f} %)"


def host_probe(repeats: int = HOST_PROBE_REPEATS) -> float:
    """Median wall time (ms) of a fixed single-threaded workload: a 120 s simulation of the default
    patient at 2600 rpm in the Rust core (benchmarks/simulate.py's first case), `repeats` times.

    Logged before every stage and at the end of `run`, it makes stage times comparable across runs on
    a shared machine, where the same deterministic stage can take 1.5-2x longer an hour later with as
    little as 4 % of the CPU stolen. It is a proxy: a slower host lengthens it less than it lengthens
    torch training (README, Reproduce the paper)."""
    from lvadcore.patient import Patient
    from lvadcore.simulate import simulate

    patient = Patient.from_preset("default")
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        simulate(patient, 2600.0, 120.0)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def logger(out: Path, echo: bool = True) -> logging.Logger:
    log = logging.getLogger("lvadcore.reproduce")
    log.setLevel(logging.INFO)
    for h in list(log.handlers):
        log.removeHandler(h)
        h.close()
    log.propagate = False
    fmt = logging.Formatter("%(asctime)s %(message)s")
    handlers: list[logging.Handler] = [logging.FileHandler(out / "reproduce.log")]
    if echo:
        handlers.append(logging.StreamHandler(sys.stderr))
    for h in handlers:
        h.setFormatter(fmt)
        log.addHandler(h)
    return log


StageFn = Callable[[Config, Path, Path, bool], dict[str, Any]]


def run(
    cfg: Config, out: str | Path, *, progress: bool = True, echo: bool = True
) -> dict[str, dict[str, Any]]:
    """Run (or resume) every stage into `out`; returns each stage's record (its stage.json)."""
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    log = logger(root, echo)
    log.info("lvadcore %s reproduce into %s", __version__, root.resolve())
    (root / "config.toml").write_text(_config_toml(cfg), encoding="utf-8")
    fns: dict[str, StageFn] = {
        "train_data": _train_data,
        "cv": _cv,
        "model": _model,
        "evaluate": _evaluate,
        "reference": _reference,
        "report": _report,
    }
    fps: dict[str, str] = {}
    records: dict[str, dict[str, Any]] = {}
    t_all, cpu_all = time.perf_counter(), cpu_times()
    for stage in STAGES:
        fp = fingerprint(cfg, stage, fps)
        fps[stage] = fp
        sdir = root / stage
        old = read_stage(root, stage)
        if old is not None and old.get("status") == "done" and old.get("fingerprint") == fp:
            log.info(
                "stage %-10s skipped (unchanged, fingerprint %s; ran %.1f s)", stage, fp[:12], old["seconds"]
            )
            old["skipped"] = True
            records[stage] = old
            continue
        if old is not None and old.get("fingerprint") != fp and sdir.exists():
            log.info("stage %-10s inputs changed: clearing %s", stage, sdir)
            shutil.rmtree(sdir)
        sdir.mkdir(parents=True, exist_ok=True)
        record: dict[str, Any] = {
            "stage": stage,
            "status": "running",
            "fingerprint": fp,
            "lvadcore_version": __version__,
            "started": _now(),
        }
        record["host_probe_ms"] = host_probe()
        _write_json(sdir / "stage.json", record)
        log.info(
            "stage %-10s running (fingerprint %s; host probe %.1f ms)",
            stage,
            fp[:12],
            record["host_probe_ms"],
        )
        t0, cpu0 = time.perf_counter(), cpu_times()
        info = (
            fns[stage](cfg, root, sdir, progress)
            if stage != "report"
            else _report(cfg, root, sdir, progress, records)
        )
        share = cpu_share(cpu0, cpu_times())
        record.update(status="done", finished=_now(), seconds=time.perf_counter() - t0, info=info, cpu=share)
        _write_json(sdir / "stage.json", record)
        log.info("stage %-10s done in %.1f s%s", stage, record["seconds"], _cpu_note(share))
        record["skipped"] = False
        records[stage] = record
    ran = [s for s in STAGES if not records[s]["skipped"]]
    seconds, share = time.perf_counter() - t_all, cpu_share(cpu_all, cpu_times())
    log.info(
        "finished in %.1f s%s (ran: %s; host probe now %.1f ms); report %s",
        seconds,
        _cpu_note(share),
        ", ".join(ran) or "none",
        host_probe(),
        (root / "report.html").resolve(),
    )
    return records


def _config_toml(cfg: Config) -> str:
    from lvadcore.reproduce_config import to_toml

    return to_toml(cfg, f"The configuration of this run (lvadcore {__version__}).")


# ------------------------------------------------------------------------------------------ stages


def _train_data(cfg: Config, root: Path, sdir: Path, progress: bool) -> dict[str, Any]:
    from lvadcore.cohort import make_cohort
    from lvadcore.generate import fidelity, generate
    from lvadcore.scenarios import select

    st, tc = cfg["study"], cfg["train_cohort"]
    interp = interpretation(cfg)
    cohort = make_cohort(tc["patients"], tc["seed"], st["spread"], st["preset"], st["factor_shape"])
    rep = generate(
        cohort,
        select(tc["scenarios"], interp),
        tc["speeds"],
        train_protocol(cfg),
        sdir / "data",
        threads=threads(cfg),
        progress=progress,
        interpretation=interp,
        command=["lvadcore", "reproduce", "stage train_data"],
        writers="auto",
        design=tc["design"],
    )
    fid = fidelity(sdir / "data")
    return {
        "planned": rep.planned,
        "ran": rep.ran,
        "failed": {str(k): v for k, v in rep.failed.items()},
        "runs_per_s": rep.runs_per_s,
        "fidelity": {k: v for k, v in fid.items() if k != "flagged"},
    }


def _windows(cfg: Config, root: Path) -> Any:
    from lvadcore.windows import load_cohort

    return load_cohort(root / "train_data" / "data", window_settings(cfg))


def _cv(cfg: Config, root: Path, sdir: Path, progress: bool) -> dict[str, Any]:
    from lvadcore.train import cross_validate, fold_workers

    windows = _windows(cfg, root)
    log = logging.getLogger("lvadcore.reproduce")
    c = cfg["cv"]

    def on_fold(i: int, m: dict[str, float], seconds: float) -> None:
        log.info(
            "  fold %d/%d: R %.3f RMSE %.3f mmHg (%d windows), %.0f s",
            i + 1,
            c["folds"],
            m["r"],
            m["rmse"],
            m["n"],
            seconds,
        )

    workers, per_worker = fold_workers(cfg["study"]["cv_workers"], c["folds"], threads(cfg))
    log.info("  %d fold(s) at a time, %d torch thread(s) each", workers, per_worker)
    # Finished folds are kept in DIR/cv/folds, so an interrupted stage resumes at its next fold.
    res = cross_validate(
        windows,
        c["mode"],
        c["folds"],
        network(cfg),
        replace(train_config(cfg), threads=per_worker),
        progress=progress,
        on_fold=on_fold,
        resume_dir=sdir / "folds",
        workers=workers,
    )
    done = res.fold_of >= 0
    np.savez_compressed(
        sdir / "predictions.npz",
        predicted=res.predicted[done],
        measured=res.measured[done],
        fold=res.fold_of[done],
        scenario=windows.scenario[done],
    )
    # A few CNN inputs across the label range, for the report's window figure.
    order = np.argsort(windows.y, kind="stable")
    pick = order[np.linspace(0, len(order) - 1, N_EXAMPLE_WINDOWS).astype(np.int64)]
    np.savez_compressed(
        sdir / "examples.npz",
        x=windows.x[pick],
        y=windows.y[pick],
        scenario=windows.scenario[pick],
        speed=windows.speed[pick],
        patient_id=windows.patient_id[pick],
    )
    doc = {**res.to_dict(), "windows": len(windows), "patients": int(np.unique(windows.patient_id).size)}
    _write_json(sdir / "cv.json", doc)
    return {
        "windows": len(windows),
        "average": doc["average"],
        "seconds_per_fold": float(np.mean(res.fold_seconds)),
    }


def _model(cfg: Config, root: Path, sdir: Path, progress: bool) -> dict[str, Any]:
    from lvadcore import export
    from lvadcore.metrics import agreement

    info: dict[str, Any] = {
        "data": str((root / "train_data" / "data").resolve()),
        "train": asdict(train_config(cfg)),
        "model": network(cfg).to_dict(),
        "estimator": cfg["model"]["estimator"],
        "source": "lvadcore reproduce",
    }
    path = sdir / "model.safetensors"
    record: dict[str, Any] = {"estimator": cfg["model"]["estimator"]}
    if cfg["model"]["estimator"] == "folds":
        from lvadcore.train import fold_model_paths

        # The CV stage left one model per fold; the ensemble averages their estimates. (No in-sample
        # figure: every window was in all but one member's training folds, and scoring 224k windows
        # with 10 members costs more than building the file.)
        info["cv"] = dict(cfg["cv"])
        info["windows"] = json.loads((root / "cv" / "cv.json").read_text(encoding="utf-8"))["windows"]
        record["sha256"] = export.save_ensemble(
            fold_model_paths(root / "cv" / "folds", cfg["cv"]["folds"]), path, train_info=info
        )
        record["fit_seconds"] = 0.0
    else:
        from lvadcore.train import fit, predict

        windows = _windows(cfg, root)
        info["windows"] = len(windows)
        res = fit(
            windows.x, windows.y, network(cfg), train_config(cfg), progress=progress, desc="final model"
        )
        info["final_seconds"] = record["fit_seconds"] = res.seconds
        info["final_fit"] = agreement(predict(res.model, windows.x, engine="rust"), windows.y)
        record["training_rmse"] = info["final_fit"]["rmse"]
        record["sha256"] = export.save(res.model, path, train_info=info)
    shutil.copyfile(path, root / "model.safetensors")
    return record


def _closed_loop(
    cfg: Config, model: Path, sdir: Path, progress: bool, tuning: TuningRule | None = None, **kw: Any
) -> Any:
    """`lvadcore.evaluate.evaluate` of `model` on the configured test cohort, protocol and controller
    (with the speed tuning `tuning` in place of `[protocol] tuning` when given)."""
    from lvadcore.evaluate import evaluate

    st, te = cfg["study"], cfg["test_cohort"]
    proto = test_protocol(cfg)
    if tuning is not None:
        proto = replace(proto, tuning=tuning)
    return evaluate(
        model,
        te["patients"],
        te["seed"],
        st["preset"],
        te["scenarios"],
        controller=controller(cfg),
        protocol=proto,
        threads=threads(cfg),
        out=sdir,
        progress=progress,
        spread=st["spread"],
        factor_shape=st["factor_shape"],
        interpretation=interpretation(cfg),
        **kw,
    )


def other_tuning(cfg: Config) -> TuningRule:
    """The speed tuning that the evaluate stage runs beside `[protocol] tuning`, so the report shows
    Table V under both (its results in DIR/evaluate/<tuning>/)."""
    return "paper" if cfg["protocol"]["tuning"] == "clinical" else "clinical"


def _evaluate(cfg: Config, root: Path, sdir: Path, progress: bool) -> dict[str, Any]:
    model, train = root / "model" / "model.safetensors", root / "train_data" / "data"
    other = other_tuning(cfg)
    _closed_loop(cfg, model, sdir / other, progress, tuning=other, train_data=train, figures=False)
    ev = _closed_loop(cfg, model, sdir, progress, train_data=train)
    t_control = cfg["protocol"]["t_control"]
    est, meas, scs = [], [], []
    for (_, sc, var), tr in sorted(ev.traces.items()):
        if var != "estimated" or tr.row["status"] != "ok" or not len(tr.estimates):
            continue
        e = tr.estimates
        keep = (e[:, 0] >= t_control) & np.isfinite(e[:, 2]) & np.isfinite(e[:, 3])
        est.append(e[keep, 2])
        meas.append(e[keep, 3])
        scs.append(np.full(int(keep.sum()), sc))
    np.savez_compressed(
        sdir / "pairs.npz",
        estimated=np.concatenate(est) if est else np.zeros(0),
        measured=np.concatenate(meas) if meas else np.zeros(0),
        scenario=np.concatenate(scs) if scs else np.zeros(0, np.str_),
    )
    return {
        "runs": len(ev.runs),
        "failures": len(ev.failures),
        "all": ev.table4.loc["all"].to_dict(),
        "screening": {k: ev.config["screening"][k] for k in ("tuning", "drawn", "accepted", "rejected")},
    }


def _reference(cfg: Config, root: Path, sdir: Path, progress: bool) -> dict[str, Any]:
    """The evaluate stage's closed loop with the reference CNN in place of the reproduction's (its
    measured-preload and constant-speed runs are the same runs again). A test cohort that the
    reference was trained on is refused by `evaluate` as for any model: the refusal is recorded and
    the reproduction goes on."""
    from lvadcore.errors import LvadError
    from lvadcore.export import train_info_of

    path = reference_path(cfg)
    if path is None:
        return {"model": "off"}
    try:
        ev = _closed_loop(cfg, path, sdir, progress, figures=False)
    except LvadError as e:
        return {"model": str(path), "refused": f"{type(e).__name__}: {e}"}
    info = train_info_of(ev.config["model_metadata"])  # the file as evaluate read it
    return {
        "model": str(path),
        "identity": ev.config["model_identity"],
        "train_patients": info.get("patients"),
        "runs": len(ev.runs),
        "failures": len(ev.failures),
        "all": ev.table4.loc["all"].to_dict(),
        "table5": {
            v: {k: int(ev.table5.loc[v, k]) for k in ("runs_ok", "suction_runs", "congestion_runs")}
            for v in ev.table5.index
        },
    }


def _report(
    cfg: Config, root: Path, sdir: Path, progress: bool, records: dict[str, dict[str, Any]] | None = None
) -> dict[str, Any]:
    from lvadcore.reproduce_report import write

    return write(cfg, root, records or {}, sdir)


__all__ = [
    "DEPENDS",
    "STAGES",
    "controller",
    "cpu_share",
    "cpu_times",
    "fingerprint",
    "host_probe",
    "interpretation",
    "network",
    "read_stage",
    "reference_path",
    "run",
    "test_protocol",
    "threads",
    "train_config",
    "train_protocol",
    "window_settings",
]
