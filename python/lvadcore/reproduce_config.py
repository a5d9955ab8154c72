"""The configuration of `lvadcore reproduce`: one TOML file, every choice of the study, checked.

Sections and keys (the defaults are `--quick`'s; `--full` uses the paper's sizes, see `FULL`):

    [study]         preset, spread (patients = preset x U(1 - spread, 1 + spread)), factor_shape (1: that
                    uniform; A: Beta(A, A) over the same range), threads (0 = all)
    [train_cohort]  patients, seed, speeds (rpm, constant from t_pump_on), scenarios, design ("crossed":
                    every patient x scenario x speed, the paper's; "single": one of those per patient)
    [test_cohort]   patients, seed (not the training seed), scenarios
    [scenarios]     exercise_hr, exercise_volume, postural, tau (the readings of `lvadcore.scenarios`)
    [protocol]      t_pump_on, t_control, t_scenario, t_end (s), co_range, map_range, target, grid_step
    [windows]       length (samples of pump flow at 200 Hz fed to the CNN)
    [network]       fc, slope, dropout, batch_norm, width (`lvadcore.model.CnnConfig`; the convolutions are
                    Fig. 3's, their filter counts times width)
    [training]      iterations, batch_size, lr, lr_schedule, seed, bn_recalibrate, precision, ema,
                    weight_decay, dedupe, recalibrate_output
    [cv]            mode ("random": the paper's split of runs; "patient": split of patients), folds
    [model]         estimator ("folds": the mean of the CV fold models, no more training; "final": one
                    CNN trained on every window, the paper's)
    [controller]    law, update, u_scale and [controller.settings] (`lvadcore.control.ControllerConfig`)
    [reference]     model: a second CNN run through the same closed-loop evaluation for contrast
                    ("default": the one shipped with lvadcore; "off"; or a weight file's path)

An unknown section or key raises `UnknownNameError`, a bad value `InvalidValueError`, a file that is
not TOML `FormatError`; each names the field (`section.key`), the value and what is allowed.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

from lvadcore import _core
from lvadcore._spec import close_matches, is_real, preset_names
from lvadcore.cohort import MAX_FACTOR_SHAPE
from lvadcore.control import PAPER_FFDL
from lvadcore.errors import FormatError, InvalidValueError, LvadError, UnknownNameError
from lvadcore.generate import DESIGNS
from lvadcore.protocol import CLINICAL_BAND, TUNINGS
from lvadcore.scenarios import TABLE2

Check = Callable[[str, object], Any]


def _bad(where: str, value: object, allowed: str) -> InvalidValueError:
    return InvalidValueError(
        f"invalid value for {where!r}: {value!r} (allowed: {allowed})", where, repr(value), allowed
    )


def integer(lo: int, hi: int | None = None) -> Check:
    allowed = f"an integer >= {lo}" if hi is None else f"an integer, {lo} <= value <= {hi}"

    def check(where: str, v: object) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
            raise _bad(where, v, allowed)
        return v

    return check


def real(lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False, unit: str = "") -> Check:
    allowed = f"finite, {lo:g} {'<' if lo_open else '<='} value {'<' if hi_open else '<='} {hi:g} {unit}"

    def check(where: str, v: object) -> float:
        if not is_real(v):
            raise _bad(where, v, allowed.strip())
        x = float(v)  # type: ignore[arg-type]  # is_real: an int or float
        ok = math.isfinite(x) and (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
        if not ok:
            raise _bad(where, v, allowed.strip())
        return x

    return check


def choice(*allowed: str) -> Check:
    def check(where: str, v: object) -> str:
        if not isinstance(v, str) or v not in allowed:
            raise _bad(where, v, ", ".join(allowed))
        return v

    return check


def boolean(where: str, v: object) -> bool:
    if not isinstance(v, bool):
        raise _bad(where, v, "true or false")
    return v


def band(where: str, v: object) -> list[float]:
    """A preload band: [low, high] in mmHg with -20 <= low < high <= 60."""
    allowed = "[low, high] mmHg with -20 <= low < high <= 60"
    if not isinstance(v, list) or len(v) != 2:
        raise _bad(where, v, allowed)
    lo, hi = (real(-20.0, 60.0, unit="mmHg")(f"{where}[{i}]", x) for i, x in enumerate(v))
    if not lo < hi:
        raise _bad(where, v, allowed)
    return [lo, hi]


def reference_model(where: str, v: object) -> str:
    """The reference CNN: "default" (the shipped model), "off", or the path of an existing file."""
    allowed = "'default', 'off' or the path of an existing CNN weight file"
    if not isinstance(v, str) or not v:
        raise _bad(where, v, allowed)
    if v in ("default", "off") or Path(v).is_file():
        return v
    raise _bad(where, v, allowed)


def real_list(item: Check, n: int | None = None, allowed: str = "") -> Check:
    what = f"a list of {n} numbers" if n else "a non-empty list of numbers"

    def check(where: str, v: object) -> list[Any]:
        if not isinstance(v, list) or not v or (n is not None and len(v) != n):
            raise _bad(where, v, f"{what}{', ' + allowed if allowed else ''}")
        return [item(f"{where}[{i}]", x) for i, x in enumerate(v)]

    return check


def scenario_names(where: str, v: object) -> list[str]:
    if v == "all":
        return list(TABLE2)
    if not isinstance(v, list) or not v or not all(isinstance(s, str) for s in v):
        raise _bad(where, v, f"'all' or a non-empty list of {', '.join(TABLE2)}")
    for s in v:
        if s not in TABLE2:
            raise UnknownNameError(
                f"unknown scenario {s!r} in {where!r} (known: {', '.join(TABLE2)})",
                where,
                repr(s),
                ", ".join(TABLE2),
            )
    if len(set(v)) != len(v):
        raise _bad(where, v, "each scenario once")
    return list(v)


def preset(where: str, v: object) -> str:
    names = preset_names()
    if not isinstance(v, str) or v not in names:
        raise UnknownNameError(
            f"unknown preset {v!r} in {where!r} (known: {', '.join(names)})", where, repr(v), ", ".join(names)
        )
    return v


def settings_table(where: str, v: object) -> dict[str, Any]:
    # The keys and their ranges are the controller's: ControllerConfig checks them (see `controller`).
    if not isinstance(v, dict):
        raise _bad(where, v, "a table of the law's settings")
    return dict(v)


_SPEED = real(_core.SPEED_MIN_RPM, _core.SPEED_MAX_RPM, unit="rpm")
_TIME = real(0.0, 1e4, unit="s")


@dataclass(frozen=True)
class Key:
    check: Check
    doc: str


#: Every section and key: the checker and one line of documentation (written by --print-config).
SCHEMA: dict[str, dict[str, Key]] = {
    "study": {
        "preset": Key(preset, "patient preset the cohorts scale (lvadcore params --preset NAME)"),
        "spread": Key(real(0.0, 1.0, hi_open=True), "each Table I parameter x U(1 - spread, 1 + spread)"),
        "factor_shape": Key(
            real(0.0, MAX_FACTOR_SHAPE, lo_open=True),
            "1: the factors uniform (the assumption of docs/model.md); A: Beta(A, A) over the same range",
        ),
        "threads": Key(integer(0), "worker threads for simulation and torch (0 = every core)"),
        "cv_workers": Key(
            integer(0),
            "processes that train CV folds at once, each with threads / cv_workers torch threads "
            "(0 = one per thread, at most the folds; 1 = one after another)",
        ),
    },
    "train_cohort": {
        "patients": Key(integer(1), "training patients (the paper: 100)"),
        "seed": Key(integer(0), "cohort seed"),
        "speeds": Key(real_list(_SPEED, allowed="1800-4000 rpm"), "constant pump speeds, rpm"),
        "scenarios": Key(scenario_names, "'all' or a list of Table II names"),
        "design": Key(
            choice(*DESIGNS),
            "'crossed': every patient runs every scenario x speed (the paper's); 'single': patient i "
            "runs condition i mod C of them only (lvadcore.generate.plan_runs)",
        ),
    },
    "test_cohort": {
        "patients": Key(integer(1), "unseen test patients (the paper: 30)"),
        "seed": Key(integer(0), "cohort seed (must differ from train_cohort.seed)"),
        "scenarios": Key(scenario_names, "'all' or a list of Table II names"),
    },
    "scenarios": {
        "exercise_hr": Key(choice("relative", "absolute"), "exercise heart rate: t_c x 0.75 or t_c = 0.75 s"),
        "exercise_volume": Key(
            choice("mobilise", "transfer"), "exercise volume: vu_sv - 500 mL or 500 mL sv->ra"
        ),
        "postural": Key(choice("withdraw", "unstressed"), "postural: 300 mL out of sa or vu_sa + 300 mL"),
        "tau": Key(real(0.0, 1e3, lo_open=True, unit="s"), "first-order time constant, s"),
    },
    "protocol": {
        "t_pump_on": Key(_TIME, "pump on (constant speed) at, s"),
        "t_control": Key(_TIME, "controller on at, s (test cohort)"),
        "t_scenario": Key(_TIME, "scenario starts at, s"),
        "t_end": Key(_TIME, "run ends at, s"),
        "co_range": Key(real_list(real(0.0, 20.0), 2), "speed tuning: CO box, L/min"),
        "map_range": Key(real_list(real(0.0, 200.0), 2), "speed tuning: MAP box, mmHg"),
        "target": Key(real_list(real(0.0, 200.0), 2), "speed tuning: (CO, MAP) aimed at inside the box"),
        "grid_step": Key(real(1.0, 1000.0, unit="rpm"), "speed tuning grid, rpm"),
        "tuning": Key(
            choice(*TUNINGS),
            "test patients: 'clinical' admits only those with a speed inside the box whose preload is in "
            "preload_band (others replaced by further draws); 'paper': the printed rule, every draw kept",
        ),
        "preload_band": Key(band, "clinical tuning: the steady preload band of an admitted start, mmHg"),
    },
    "windows": {
        "length": Key(integer(16, 4000), "CNN input: samples of pump flow at 200 Hz ending at a peak")
    },
    "network": {
        "fc": Key(real_list(integer(1, 100000)), "fully connected layer sizes"),
        "slope": Key(real(0.0, 1.0), "LeakyReLU slope"),
        "dropout": Key(real(0.0, 1.0, hi_open=True), "dropout probability after the first FC layer"),
        "batch_norm": Key(boolean, "batch normalisation after each convolution"),
        "width": Key(real(0.25, 16.0), "every convolution's filter count times this (1: Fig. 3's)"),
    },
    "training": {
        "iterations": Key(integer(1), "Adam iterations per fit"),
        "batch_size": Key(integer(1), "batch size"),
        "lr": Key(real(0.0, 1.0, lo_open=True), "learning rate"),
        "lr_schedule": Key(choice("constant", "cosine"), "learning-rate schedule"),
        "seed": Key(integer(0), "seed of folds, initialisation, batches and dropout"),
        "bn_recalibrate": Key(
            integer(0),
            "batch-norm statistics re-estimated over this many training batches after training (0: off)",
        ),
        "precision": Key(
            choice("auto", "fp32", "bf16"),
            "training arithmetic: fp32, bf16 autocast (about 2x faster on CPUs with bf16 hardware, "
            "slower where it is emulated), or auto (bf16 on such CPUs, else fp32)",
        ),
        "ema": Key(
            real(0.0, 1.0, hi_open=True),
            "moving average of the weights, decay per iteration "
            "(0: off, the last iterate; needs bn_recalibrate >= 1)",
        ),
        "weight_decay": Key(
            real(0.0, 10.0),
            "decoupled weight decay (AdamW) of the convolution and linear weights "
            "(0: off, plain Adam, the paper's)",
        ),
        "dedupe": Key(
            boolean,
            "train on distinct windows only (a scenario run repeats its patient's pre-scenario windows)",
        ),
        "recalibrate_output": Key(
            boolean,
            "after training, refit each network's output as a + b x estimate on its training windows "
            "(false: the network as trained, the paper's)",
        ),
    },
    "cv": {
        "mode": Key(
            choice("random", "patient"), "'random' splits runs (the paper's), 'patient' splits patients"
        ),
        "folds": Key(integer(2), "number of folds (all are run)"),
    },
    "model": {
        "estimator": Key(
            choice("folds", "final"),
            "CNN of the closed loop: 'folds' = the mean of the CV fold models (an ensemble file, no more "
            "training), 'final' = one CNN trained on every window (the paper's)",
        ),
    },
    "controller": {
        "law": Key(choice("ffdl", "cfdl", "pi"), "control law of the measured and estimated runs"),
        "update": Key(choice("sample", "beat"), "controller rate: every 5 ms sample or once per beat"),
        "u_scale": Key(real(1e-3, 1e6), "rpm per unit of the law's output"),
        "settings": Key(settings_table, "the law's settings (missing keys: the paper's values)"),
    },
    "reference": {
        "model": Key(
            reference_model,
            "a second CNN in the same closed-loop evaluation, for contrast: 'default' = the one shipped "
            "with lvadcore, 'off', or a weight file's path",
        ),
    },
}


def _paper_ffdl() -> dict[str, Any]:
    """A fresh copy of the paper's FFDL-MFAC settings (lvadcore.control.PAPER_FFDL)."""
    return {k: list(v) if isinstance(v, list) else v for k, v in PAPER_FFDL.items()}


#: The paper's study (section II): 100 x 6 x 4 training runs, 10-fold CV, 1000 x 1102, 30 x 6 tests.
#: Decoupled weight decay (AdamW) of `lvadcore train` and `lvadcore reproduce` since 2026-12-22; the
#: paper names plain Adam (0, `TrainConfig`'s own default). Patient-grouped 10-fold CV of the
#: paper-size set: RMSE 1.571 mmHg (R 0.980) against 1.665 with 1 and 2.11 with Adam; `--quick`:
#: Table III 2.48 against 2.80 mmHg with Adam [ASSUMED, docs/model.md assumption 17].
DEFAULT_WEIGHT_DECAY = 3.0

FULL: dict[str, dict[str, Any]] = {
    "study": {"preset": "default", "spread": 0.2, "factor_shape": 1.0, "threads": 0, "cv_workers": 0},
    "train_cohort": {
        "patients": 100,
        "seed": 1,
        "speeds": [2000.0, 2600.0, 3000.0, 3400.0],
        "scenarios": "all",
        "design": "crossed",
    },
    "test_cohort": {"patients": 30, "seed": 1001, "scenarios": "all"},
    "scenarios": {
        "exercise_hr": "relative",
        "exercise_volume": "mobilise",
        "postural": "withdraw",
        "tau": 10.0,
    },
    "protocol": {
        "t_pump_on": 25.0,
        "t_control": 50.0,
        "t_scenario": 70.0,
        "t_end": 120.0,
        "co_range": [4.0, 6.0],
        "map_range": [70.0, 90.0],
        "target": [5.0, 80.0],
        "grid_step": 100.0,
        "tuning": "clinical",
        "preload_band": list(CLINICAL_BAND),
    },
    "windows": {"length": 600},
    "network": {"fc": [100, 20], "slope": 0.01, "dropout": 0.2, "batch_norm": True, "width": 1.0},
    "training": {
        "iterations": 1000,
        "batch_size": 1102,
        # The paper states no learning rate or schedule. A cosine decay from 3e-3 was picked by
        # `scripts/lr_study.py` on random fold 1 (validation RMSE 1.46 mmHg against 2.03 for a
        # constant 1e-3, MATLAB's default, which earlier versions assumed) [ASSUMED].
        "lr": 3e-3,
        "lr_schedule": "cosine",
        "seed": 0,
        "bn_recalibrate": 0,
        # bf16 autocast where the CPU has bf16 hardware (AVX-512 BF16, AMX), fp32 elsewhere, where
        # emulated bf16 is the slowest choice (`train.bf16_hardware`). The figures of the README's
        # full runs were measured on bf16 hosts, where "auto" is "bf16".
        "precision": "auto",
        "ema": 0.0,
        "weight_decay": DEFAULT_WEIGHT_DECAY,
        # Train on distinct windows only (the paper keeps every copy). Patient-grouped 10-fold CV of
        # the paper-size set: RMSE 2.11 mmHg against 2.44, better in 9 of the 10 folds [ASSUMED].
        "dedupe": True,
        # Refit each network's output as a + b x estimate on its own training windows (the paper uses
        # the output as trained). It undoes weight decay's pull toward the label mean; on the
        # paper-size random split (`out/full20`, `scripts/cv_recalibration.py`) it lowered the mean
        # fold RMSE from 1.205 to 1.118 mmHg (10 of 10 folds) and the fold ensemble's Table IV from
        # 1.49 to 1.36 mmHg; `--quick`: Table III 2.48 to 2.45, Table IV 5.18 to 5.06 [ASSUMED,
        # docs/model.md assumption 18].
        "recalibrate_output": True,
    },
    "cv": {"mode": "random", "folds": 10},
    # The mean of the ten CV fold models, not the paper's one more CNN on every window: no more
    # training, and in closed loop better than a typical final CNN (Table IV RMSE 2.33 mmHg against
    # 2.12, 3.26 and 2.69 for final CNNs of seeds 0, 1 and 2) [ASSUMED, docs/model.md assumption 15].
    "model": {"estimator": "folds"},
    "controller": {
        "law": "ffdl",
        "update": "sample",
        "u_scale": _core.DEFAULT_U_SCALE,
        "settings": _paper_ffdl(),
    },
    # Not in the paper: the shipped CNN (docs/model.md assumption 19) on the same test cohort, so a
    # reproduction at the paper's 100 training patients reads beside the estimator users get.
    "reference": {"model": "default"},
}

#: What --quick changes (sized for <= 15 minutes on 2 cores with every stage exercised).
QUICK_CHANGES: dict[str, dict[str, Any]] = {
    "train_cohort": {"patients": 16},
    "test_cohort": {"patients": 8},
    "training": {"iterations": 200, "batch_size": 256, "lr": 3e-3, "lr_schedule": "cosine"},
    "cv": {"folds": 3},
}


def defaults(full: bool = False) -> dict[str, dict[str, Any]]:
    """The default configuration of `--full` (the paper's sizes) or `--quick`."""
    cfg = copy.deepcopy(FULL)
    if not full:
        for section, keys in QUICK_CHANGES.items():
            cfg[section].update(copy.deepcopy(keys))
    return cfg


def _unknown(where: str, name: str, known: list[str]) -> UnknownNameError:
    near = close_matches(name, known)
    hint = f"did you mean {', '.join(repr(n) for n in near)}? " if near else ""
    return UnknownNameError(
        f"unknown key {name!r} in {where or 'the configuration'} ({hint}known: {', '.join(known)})",
        field=f"{where}.{name}" if where else name,
        value=name,
        allowed=", ".join(known),
    )


def merge(
    base: Mapping[str, Mapping[str, Any]], user: Mapping[str, Any], *, training: bool = True
) -> dict[str, dict[str, Any]]:
    """`base` with the sections and keys of `user` replaced, every value checked (see the module doc;
    `training` as in `check`)."""
    cfg = copy.deepcopy({k: dict(v) for k, v in base.items()})
    for section, keys in user.items():
        if section not in SCHEMA:
            raise _unknown("", section, list(SCHEMA))
        if not isinstance(keys, dict):
            raise _bad(section, keys, "a table of keys")
        for key, value in keys.items():
            if key not in SCHEMA[section]:
                raise _unknown(section, key, list(SCHEMA[section]))
            cfg[section][key] = value
    c = user.get("controller", {})
    if isinstance(c, dict) and "law" in c and "settings" not in c and c["law"] != base["controller"]["law"]:
        cfg["controller"]["settings"] = {}  # another law: its own defaults, not the FFDL settings
    return check(cfg, training=training)


def check(cfg: dict[str, dict[str, Any]], *, training: bool = True) -> dict[str, dict[str, Any]]:
    """Every value checked and normalised; cross-field rules checked by building the library objects.

    `training=False` leaves out the rules of [network] and [training] that need torch to check (their
    keys are still checked one by one): for the closed-loop commands, which do not train."""
    out: dict[str, dict[str, Any]] = {}
    for section, keys in SCHEMA.items():
        out[section] = {k: spec.check(f"{section}.{k}", cfg[section][k]) for k, spec in keys.items()}
    if out["test_cohort"]["seed"] == out["train_cohort"]["seed"]:
        raise InvalidValueError(
            f"invalid value for 'test_cohort.seed': {out['test_cohort']['seed']} is train_cohort.seed "
            "(allowed: a different seed, so the test patients are unseen)",
            "test_cohort.seed",
            repr(out["test_cohort"]["seed"]),
            f"!= {out['train_cohort']['seed']}",
        )
    cv, tc = out["cv"], out["train_cohort"]
    per_patient = 1 if tc["design"] == "single" else len(tc["speeds"]) * len(tc["scenarios"])
    groups = tc["patients"] * (1 if cv["mode"] == "patient" else per_patient)
    if cv["folds"] > groups:
        raise InvalidValueError(
            f"invalid value for 'cv.folds': {cv['folds']} (allowed: 2 <= folds <= {groups}, the number of "
            f"{'patients' if cv['mode'] == 'patient' else 'training runs'})",
            "cv.folds",
            repr(cv["folds"]),
            f"2..{groups}",
        )
    from lvadcore import reproduce  # the builders live with the pipeline

    for section, build in (
        ("protocol", reproduce.train_protocol),
        ("protocol", reproduce.test_protocol),
        ("scenarios", reproduce.interpretation),
        ("network", reproduce.network),
        ("training", reproduce.train_config),
        ("controller", reproduce.controller),
    ):
        if not training and section in ("network", "training"):
            continue
        try:
            build(out)
        except LvadError as e:
            field = e.field if e.field.startswith(f"{section}.") else f"{section}.{e.field}"
            if section == "controller" and e.field not in SCHEMA["controller"] and "." not in e.field:
                field = f"controller.settings.{e.field}"  # a Rust range check of one setting
            raise type(e)(f"{field}: {e}", field, e.value, e.allowed) from None
    return out


def load(path: str | PathLike[str] | None, full: bool = False) -> dict[str, dict[str, Any]]:
    """The checked configuration: `defaults(full)` with the file's values (when `path` is given)."""
    if path is None:
        return check(defaults(full))
    return merge(defaults(full), read(path))


#: The sections a closed-loop study reads (`lvadcore evaluate --config`, `lvadcore faults --config`):
#: those of the reproduction's evaluate stage.
CLOSED_LOOP_SECTIONS = ("study", "test_cohort", "scenarios", "protocol", "controller")


def load_closed_loop(path: str | PathLike[str]) -> tuple[dict[str, dict[str, Any]], set[str]]:
    """A study file as the closed-loop commands read it: the configuration of `load(path, full=True)`
    (every key checked, but without the torch-only rules of `check(training=False)`), and the
    `section.key` names that the file itself sets, so that a command keeps its own default for the
    others (`lvadcore faults` runs 20 patients unless the file says otherwise)."""
    user = read(path)
    cfg = merge(defaults(True), user, training=False)
    given = {f"{s}.{k}" for s, keys in user.items() if isinstance(keys, dict) for k in keys}
    return cfg, given


def read(path: str | PathLike[str]) -> dict[str, Any]:
    """The TOML document of a configuration file, unchecked; a `FormatError` naming the file when it
    cannot be read or is not TOML."""
    p = Path(path)
    try:
        user = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        why = e.strerror if isinstance(e, OSError) else f"not UTF-8 text: {e.reason}"
        raise FormatError(
            f"invalid value for 'config': cannot read {str(p)!r} ({why})",
            "config",
            str(p),
            "a TOML file",
        ) from None
    except tomllib.TOMLDecodeError as e:
        raise FormatError(
            f"invalid value for 'config': {str(p)!r} is not valid TOML ({e})", "config", str(p), "a TOML file"
        ) from None
    return user


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def to_toml(cfg: Mapping[str, Mapping[str, Any]], header: str = "") -> str:
    """`cfg` as a commented TOML document that `load` reads back to the same configuration."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    for section, keys in SCHEMA.items():
        lines += ["", f"[{section}]"]
        tables = []
        for key, spec in keys.items():
            v = cfg[section][key]
            if isinstance(v, dict):
                tables.append((key, spec, v))
                continue
            lines.append(f"{key} = {_toml_value(v)}  # {spec.doc}")
        for key, spec, v in tables:
            lines += ["", f"# {spec.doc}", f"[{section}.{key}]"]
            lines += [f"{k} = {_toml_value(x)}" for k, x in v.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


__all__ = [
    "CLOSED_LOOP_SECTIONS",
    "FULL",
    "QUICK_CHANGES",
    "SCHEMA",
    "check",
    "defaults",
    "load",
    "load_closed_loop",
    "merge",
    "read",
    "to_toml",
]
