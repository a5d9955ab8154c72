"""Enumerated bad inputs to the Python API: each raises its typed error naming field, value and what is
allowed (patients, simulate, scenarios, protocols, controllers, cohorts, windows, metrics, CNN files)."""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import lvadcore
from bad_inputs_util import Case, ids, outcome
from lvadcore import Patient, _core
from lvadcore import scenarios as sc
from lvadcore.cohort import Cohort, check_disjoint, make_cohort
from lvadcore.control import ControllerConfig, FfdlMfac, PiController
from lvadcore.errors import FormatError, InvalidValueError, ShapeError, UnknownNameError
from lvadcore.export import NumpyCnn
from lvadcore.generate import generate
from lvadcore.metrics import agreement
from lvadcore.protocol import Protocol
from lvadcore.windows import Windows, WindowSettings, extract, load_cohort
from tiny_cnn import write_tiny_cnn

SPECS = _core.parameter_table()
N = len(SPECS)
TINY = write_tiny_cnn(Path(tempfile.mkdtemp(prefix="lvad-bad-")) / "tiny.safetensors")


def g(x: float) -> str:
    return f"{x:g}"


def rng_(spec: dict[str, Any]) -> list[str]:
    return [g(spec["min"]), g(spec["max"])]


def below(spec: dict[str, Any]) -> float:
    return float(spec["min"]) - max(abs(float(spec["min"])), 1.0) * 0.5


def above(spec: dict[str, Any]) -> float:
    return float(spec["max"]) * 2.0 + 1.0


def sim(**kw: Any) -> Callable[[], object]:
    args: dict[str, Any] = {"patient": Patient(), "speed": 2800, "duration": 1.0, **kw}
    return lambda: lvadcore.simulate(**args)


def proto(**kw: Any) -> Callable[[], object]:
    return lambda: Protocol(**kw)


def ctrl(**kw: Any) -> Callable[[], object]:
    return lambda: ControllerConfig(**kw)


def win(**kw: Any) -> Callable[[], object]:
    return lambda: WindowSettings(**kw)


def cohort(*a: Any, **kw: Any) -> Callable[[], object]:
    return lambda: make_cohort(*a, **kw)


# Every parameter below its minimum and above its maximum (the range the message must print).
RANGE_CASES: list[Case] = [
    (
        f"{s['name']} {side}",
        (lambda n=s["name"], v=v: Patient.from_preset("default", **{n: v})),
        InvalidValueError,
        [s["name"], g(v), *rng_(s)],
    )
    for s in SPECS
    for side, v in (("below min", below(s)), ("above max", above(s)))
]

E = next(s for s in SPECS if s["name"] == "e_es_lvf")
PATIENT_CASES: list[Case] = [
    (
        "override complex",
        lambda: Patient().with_overrides(r_sa=1 + 2j),
        InvalidValueError,
        ["r_sa", "(1+2j)"],
    ),
    ("override bytes", lambda: Patient().with_overrides(r_sa=b"1"), InvalidValueError, ["r_sa", "b'1'"]),
    (
        "override dict",
        lambda: Patient().with_overrides(r_sa={"v": 1}),
        InvalidValueError,
        ["r_sa", "{'v': 1}"],
    ),
    (
        "override ndarray",
        lambda: Patient().with_overrides(r_sa=np.ones(1)),
        InvalidValueError,
        ["r_sa", "array"],
    ),
    (
        "override numpy bool",
        lambda: Patient().with_overrides(r_sa=np.bool_(True)),
        InvalidValueError,
        ["r_sa"],
    ),
    (
        "override float32 nan",
        lambda: Patient().with_overrides(t_c=np.float32("nan")),
        InvalidValueError,
        ["t_c", "nan"],
    ),
    ("override name int", lambda: Patient("default", {1: 2.0}), UnknownNameError, ["parameter", "'1'"]),
    ("override name empty", lambda: Patient("default", {"": 2.0}), UnknownNameError, ["parameter", "''"]),
    (
        "override name upper",
        lambda: Patient("default", {"E_ES_LVF": 2.0}),
        UnknownNameError,
        ["E_ES_LVF", "no close match"],
    ),
    (
        "override name spaced",
        lambda: Patient("default", {" r_sa": 2.0}),
        UnknownNameError,
        ["' r_sa'", "r_sa"],
    ),
    ("preset None", lambda: Patient(None), InvalidValueError, ["preset", "None"]),  # type: ignore[arg-type]
    ("preset empty", lambda: Patient(""), UnknownNameError, ["preset", "''"]),
    ("preset upper", lambda: Patient("DEFAULT"), UnknownNameError, ["DEFAULT", "default"]),
    (
        "overrides str",
        lambda: Patient("default", "r_sa=1"),
        InvalidValueError,  # type: ignore[arg-type]
        ["overrides", "'r_sa=1'", "mapping"],
    ),
    ("from_dict None", lambda: Patient.from_dict(None), InvalidValueError, ["patient", "None"]),  # type: ignore[arg-type]
    ("from_dict preset int", lambda: Patient.from_dict({"preset": 3}), InvalidValueError, ["preset", "3"]),
    (
        "from_dict overrides list",
        lambda: Patient.from_dict({"overrides": [1]}),
        InvalidValueError,
        ["overrides", "[1]"],
    ),
    ("from_dict unknown flat", lambda: Patient.from_dict({"r_zz": 1.0}), UnknownNameError, ["r_zz"]),
    (
        "from_dict nested str",
        lambda: Patient.from_dict({"overrides": {"t_c": "1"}}),
        InvalidValueError,
        ["t_c", "'1'"],
    ),
    ("from_values nan", lambda: Patient.from_values([math.nan] * N), InvalidValueError, ["nan"]),
    ("from_values strings", lambda: Patient.from_values(["x"] * N), InvalidValueError, ["'x'"]),
    (
        "from_values scalar",
        lambda: Patient.from_values(np.float64(1.0)),
        ShapeError,  # type: ignore[arg-type]
        ["values", "()", f"({N},)"],
    ),
    (
        "from_values one short",
        lambda: Patient.from_values(np.ones(N - 1)),
        ShapeError,
        ["values", f"({N - 1},)", f"({N},)"],
    ),
    (
        "from_values bad preset",
        lambda: Patient.from_values(_core.preset_values("default"), "x"),
        UnknownNameError,
        ["preset", "'x'"],
    ),
    ("get int", lambda: Patient().get(3), UnknownNameError, ["parameter", "3"]),  # type: ignore[arg-type]
    ("get empty", lambda: Patient().get(""), UnknownNameError, ["parameter", "''"]),
    (
        "t_sys0 longer than cycle",
        lambda: Patient().with_overrides(t_c=0.3, t_sys0=1.0),
        InvalidValueError,
        ["t_sys0"],
    ),
    ("validate_params nan", lambda: _core.validate_params([math.nan] * N), InvalidValueError, ["NaN"]),
    ("validate_params empty", lambda: _core.validate_params([]), ShapeError, ["params", "0", str(N)]),
    ("preset_values unknown", lambda: _core.preset_values("nope"), UnknownNameError, ["nope", "default"]),
]

SIM_CASES: list[Case] = [
    ("speed None", sim(speed=None), InvalidValueError, ["speed", "None", "1800"]),
    ("speed dict", sim(speed={"rpm": 2800}), InvalidValueError, ["speed", "{'rpm': 2800}"]),
    ("speed complex", sim(speed=2800j), InvalidValueError, ["speed", "2800j"]),
    ("speed bool", sim(speed=True), InvalidValueError, ["speed", "True"]),
    ("speed 1799.9", sim(speed=1799.9), InvalidValueError, ["speed", "1799.9", "1800", "4000"]),
    ("speed 4000.1", sim(speed=4000.1), InvalidValueError, ["speed", "4000.1", "1800", "4000"]),
    ("speed -inf", sim(speed=-math.inf), InvalidValueError, ["speed", "-inf"]),
    ("speed numpy 2-d", sim(speed=np.ones((2, 3))), ShapeError, ["speed segment 0", "(t_start_s, rpm)"]),
    ("speed segment str", sim(speed=["0,2800"]), ShapeError, ["speed segment 0", "'0,2800'"]),
    (
        "speed segment nan start",
        sim(speed=[(math.nan, 2800.0)]),
        InvalidValueError,
        ["speed segment 0 start", "nan"],
    ),
    (
        "speed segment str rpm",
        sim(speed=[(0.0, "fast")]),
        InvalidValueError,
        ["speed segment 0 rpm", "'fast'"],
    ),
    (
        "speed segment negative start",
        sim(speed=[(-1.0, 2800.0)]),
        InvalidValueError,
        ["speed segment 0 start", "-1"],
    ),
    (
        "speed segment rpm 100",
        sim(speed=[(0.0, 0.0), (0.5, 100.0)]),
        InvalidValueError,
        ["speed segment 1 rpm", "100", "1800"],
    ),
    (
        "speed segment decreasing",
        sim(speed=[(0.0, 2800.0), (0.5, 3000.0), (0.2, 3200.0)]),
        InvalidValueError,
        ["speed segment 2 start", "0.2", "increasing"],
    ),
    ("duration None", sim(duration=None), InvalidValueError, ["duration", "None"]),
    ("duration nan", sim(duration=math.nan), InvalidValueError, ["duration", "nan"]),
    ("duration bool", sim(duration=True), InvalidValueError, ["duration", "True"]),
    ("duration too long", sim(duration=1e7), InvalidValueError, ["duration", "10000000", "86400"]),
    ("dt negative", sim(dt=-1e-3), InvalidValueError, ["dt", "-0.001", "1e-6"]),
    ("dt inf", sim(dt=math.inf), InvalidValueError, ["dt", "inf"]),
    ("dt str", sim(dt="0.001"), InvalidValueError, ["dt", "'0.001'"]),
    ("dt tiny", sim(dt=1e-9), InvalidValueError, ["dt", "0.000000001", "1e-6"]),
    ("fs negative", sim(fs=-200.0), InvalidValueError, ["fs", "-200", "1 <= fs <= 10000"]),
    ("fs huge", sim(fs=1e6), InvalidValueError, ["fs", "1000000", "10000"]),
    ("fs nan", sim(fs=math.nan), InvalidValueError, ["fs", "nan"]),
    ("fs None", sim(fs=None), InvalidValueError, ["fs", "None"]),
    ("scheme None", sim(scheme=None), InvalidValueError, ["scheme", "None"]),
    ("scheme empty", sim(scheme=""), UnknownNameError, ["scheme", "rk4"]),
    ("scheme upper", sim(scheme="RK4"), UnknownNameError, ["scheme", "RK4", "rk4"]),
    ("patient None", sim(patient=None), InvalidValueError, ["patient", "None", "Patient"]),
    ("patient str", sim(patient="default"), InvalidValueError, ["patient", "'default'", "Patient"]),
    (
        "core simulate bad scheme",
        lambda: _core.simulate(_core.preset_values("default"), [(0.0, 0.0)], 1.0, scheme="euler9"),
        UnknownNameError,
        ["scheme", "euler9"],
    ),
    (
        "core simulate speed 5000",
        lambda: _core.simulate(_core.preset_values("default"), [(0.0, 5000.0)], 1.0),
        InvalidValueError,
        ["5000", "1800"],
    ),
    ("detect_peaks fs 0", lambda: _core.detect_peaks([0.0] * 10, 0.0), InvalidValueError, ["fs", "0"]),
    (
        "detect_peaks fs nan",
        lambda: _core.detect_peaks([0.0] * 10, math.nan),
        InvalidValueError,
        ["fs", "NaN"],
    ),
]

SCENARIO_CASES: list[Case] = [
    (
        "interp exercise_hr",
        lambda: sc.Interpretation(exercise_hr="fast"),
        InvalidValueError,  # type: ignore[arg-type]
        ["exercise_hr", "'fast'", "relative", "absolute"],
    ),
    (
        "interp exercise_volume",
        lambda: sc.Interpretation(exercise_volume="x"),
        InvalidValueError,  # type: ignore[arg-type]
        ["exercise_volume", "'x'", "mobilise", "transfer"],
    ),
    (
        "interp postural",
        lambda: sc.Interpretation(postural=None),
        InvalidValueError,  # type: ignore[arg-type]
        ["postural", "None", "withdraw", "unstressed"],
    ),
    ("interp tau zero", lambda: sc.Interpretation(tau=0.0), InvalidValueError, ["tau", "0", "> 0"]),
    ("interp tau negative", lambda: sc.Interpretation(tau=-10.0), InvalidValueError, ["tau", "-10", "> 0"]),
    ("interp tau nan", lambda: sc.Interpretation(tau=math.nan), InvalidValueError, ["tau", "nan"]),
    ("interp tau str", lambda: sc.Interpretation(tau="10"), InvalidValueError, ["tau", "'10'"]),  # type: ignore[arg-type]
    ("select empty", lambda: sc.select(""), InvalidValueError, ["scenarios", "all", "rising_pvr"]),
    ("select commas only", lambda: sc.select(" , ,"), InvalidValueError, ["scenarios", "all"]),
    ("select empty list", lambda: sc.select([]), InvalidValueError, ["scenarios", "all"]),
    ("select unknown", lambda: sc.select("rising_pvx"), UnknownNameError, ["rising_pvx", "rising_pvr"]),
    ("select one unknown of two", lambda: sc.select(["exercise", "sleep"]), UnknownNameError, ["sleep"]),
    ("select upper", lambda: sc.select("ALL"), UnknownNameError, ["ALL", "all"]),
    ("select not names", lambda: sc.select([1, 2]), UnknownNameError, ["scenario", "1"]),  # type: ignore[list-item]
    ("from_dict not a mapping", lambda: sc.from_dict([]), FormatError, ["scenario file", "[]", "table"]),  # type: ignore[arg-type]
]

PROTOCOL_CASES: list[Case] = [
    ("kind unknown", proto(kind="closed"), InvalidValueError, ["protocol", "'closed'", "training", "paper"]),
    ("kind None", proto(kind=None), InvalidValueError, ["protocol", "None", "training"]),
    ("t_pump_on negative", proto(t_pump_on=-1.0), InvalidValueError, ["t_pump_on", "-1", ">= 0"]),
    ("t_pump_on nan", proto(t_pump_on=math.nan), InvalidValueError, ["t_pump_on", "nan"]),
    ("t_pump_on str", proto(t_pump_on="25"), InvalidValueError, ["t_pump_on", "'25'"]),
    ("t_end before scenario", proto(t_end=60.0), InvalidValueError, ["t_end", "60", "> t_scenario = 70"]),
    ("t_end inf", proto(t_end=math.inf), InvalidValueError, ["t_end", "inf"]),
    (
        "t_scenario before pump on",
        proto(t_scenario=10.0),
        InvalidValueError,
        ["t_scenario", "10", ">= t_pump_on = 25"],
    ),
    (
        "paper t_control too early",
        proto(kind="paper", t_control=27.0),
        InvalidValueError,
        ["t_control", "27", "t_pump_on + 5 s = 30"],
    ),
    (
        "paper t_scenario before control",
        proto(kind="paper", t_scenario=40.0),
        InvalidValueError,
        ["t_scenario", "40", "t_control = 50"],
    ),
    (
        "co_range triple",
        proto(co_range=(4.0, 5.0, 6.0)),
        InvalidValueError,
        ["co_range", "(4.0, 5.0, 6.0)", "low < high"],
    ),
    ("co_range nan", proto(co_range=(math.nan, 6.0)), InvalidValueError, ["co_range", "nan"]),
    ("co_range scalar", proto(co_range=5.0), InvalidValueError, ["co_range", "5.0", "low < high"]),
    (
        "co_range reversed",
        proto(co_range=(6.0, 4.0)),
        InvalidValueError,
        ["co_range", "(6.0, 4.0)", "low < high"],
    ),
    ("map_range str items", proto(map_range=("70", "90")), InvalidValueError, ["map_range", "'70'"]),
    ("map_range reversed", proto(map_range=(90.0, 70.0)), InvalidValueError, ["map_range", "low < high"]),
    ("target single", proto(target=(5.0,)), InvalidValueError, ["target", "pair"]),
    ("target None", proto(target=None), InvalidValueError, ["target", "None", "pair"]),
    (
        "preload_band reversed",
        proto(preload_band=(8.0, 4.0)),
        InvalidValueError,
        ["preload_band", "(8.0, 4.0)", "low < high"],
    ),
    ("preload_band inf", proto(preload_band=(4.0, math.inf)), InvalidValueError, ["preload_band", "inf"]),
    ("preload_band scalar", proto(preload_band=4.0), InvalidValueError, ["preload_band", "4.0"]),
    ("tuning unknown", proto(tuning="clinic"), InvalidValueError, ["tuning", "'clinic'", "clinical, paper"]),
    ("tuning None", proto(tuning=None), InvalidValueError, ["tuning", "None", "clinical, paper"]),
    ("preload_band None", proto(preload_band=None), InvalidValueError, ["preload_band", "None"]),
    ("preload_band text", proto(preload_band="3,15"), InvalidValueError, ["preload_band", "'3,15'"]),
    ("grid_step zero", proto(grid_step=0.0), InvalidValueError, ["grid_step", "0", "> 0"]),
    ("grid_step negative", proto(grid_step=-100.0), InvalidValueError, ["grid_step", "-100", "> 0"]),
    ("dt zero", proto(dt=0.0), InvalidValueError, ["dt", "0", "> 0"]),
    ("dt negative", proto(dt=-0.001), InvalidValueError, ["dt", "-0.001", "> 0"]),
    ("dt str", proto(dt="fine"), InvalidValueError, ["dt", "'fine'"]),
    (
        "from_dict unknown key",
        lambda: Protocol.from_dict({"t_stop": 10.0}),
        UnknownNameError,
        ["t_stop", "t_end"],
    ),
    (
        "from_dict not a dict",
        lambda: Protocol.from_dict([("kind", "paper")]),
        InvalidValueError,  # type: ignore[arg-type]
        ["protocol", "mapping"],
    ),
]

CONTROLLER_CASES: list[Case] = [
    ("law unknown", ctrl(law="pid"), UnknownNameError, ["control law", "'pid'", "ffdl"]),
    ("law None", ctrl(law=None), UnknownNameError, ["control law", "None", "ffdl"]),
    (
        "feedback unknown",
        ctrl(feedback="sensor"),
        UnknownNameError,
        ["feedback", "'sensor'", "measured", "cnn"],
    ),
    (
        "update unknown",
        ctrl(update="second"),
        UnknownNameError,
        ["update rate", "'second'", "sample", "beat"],
    ),
    ("settings list", ctrl(settings=[1]), InvalidValueError, ["settings", "[1]", "mapping"]),
    ("settings unknown key", ctrl(settings={"gain": 1.0}), UnknownNameError, ["'gain'", "ly", "eta"]),
    ("settings pi key on ffdl", ctrl(settings={"kp": 1.0}), UnknownNameError, ["'kp'", "'ffdl'"]),
    (
        "settings ffdl key on pi",
        ctrl(law="pi", settings={"eta": 1.0}),
        UnknownNameError,
        ["'eta'", "kp", "ki"],
    ),
    ("settings on constant", ctrl(law="constant", settings={"mu": 1.0}), UnknownNameError, ["'mu'", "none"]),
    ("ly zero", ctrl(settings={"ly": 0}), InvalidValueError, ["settings.ly", "0", "integer >= 1"]),
    ("ly float", ctrl(settings={"ly": 1.5}), InvalidValueError, ["settings.ly", "1.5", "integer"]),
    ("ly bool", ctrl(settings={"ly": True}), InvalidValueError, ["settings.ly", "True", "integer"]),
    ("lu str", ctrl(settings={"lu": "3"}), InvalidValueError, ["settings.lu", "'3'", "integer"]),
    ("phi1 str", ctrl(settings={"phi1": "ones"}), InvalidValueError, ["settings.phi1", "'ones'", "list"]),
    (
        "phi1 nan entry",
        ctrl(settings={"phi1": [1.0, math.nan, 1, 1, 1, 1]}),
        InvalidValueError,
        ["settings.phi1", "nan"],
    ),
    ("phi1 wrong length", ctrl(settings={"phi1": [1.0] * 3}), ShapeError, ["phi1", "3", "6"]),
    ("rho wrong length", ctrl(settings={"rho": [0.05] * 7}), ShapeError, ["rho", "7", "6"]),
    ("mu nan", ctrl(settings={"mu": math.nan}), InvalidValueError, ["settings.mu", "nan"]),
    ("mu str", ctrl(settings={"mu": "1"}), InvalidValueError, ["settings.mu", "'1'"]),
    ("eta negative", ctrl(settings={"eta": -0.3}), InvalidValueError, ["eta", "-0.3"]),
    ("lambda negative", ctrl(settings={"lambda": -1.0}), InvalidValueError, ["lambda", "-1"]),
    ("eps zero", ctrl(settings={"eps": 0.0}), InvalidValueError, ["eps", "0"]),
    ("cfdl mu negative", ctrl(law="cfdl", settings={"mu": -1.0}), InvalidValueError, ["mu", "-1"]),
    ("pi kp nan", ctrl(law="pi", settings={"kp": math.nan}), InvalidValueError, ["settings.kp", "nan"]),
    ("u_scale zero", ctrl(u_scale=0.0), InvalidValueError, ["u_scale", "0.0", "0.001 <= u_scale <= 1e6"]),
    ("u_scale huge", ctrl(u_scale=1e7), InvalidValueError, ["u_scale", "10000000.0", "1e6"]),
    ("u_scale nan", ctrl(u_scale=math.nan), InvalidValueError, ["u_scale", "nan"]),
    ("u_scale str", ctrl(u_scale="400"), InvalidValueError, ["u_scale", "'400'"]),
    ("cnn without model", ctrl(feedback="cnn"), InvalidValueError, ["model", "None", "weight file"]),
    (
        "cnn model missing",
        ctrl(feedback="cnn", model="/nonexistent/m.safetensors"),
        FormatError,
        ["model", "/nonexistent/m.safetensors", "not a file"],
    ),
    ("cnn model is a directory", ctrl(feedback="cnn", model="/"), FormatError, ["model", "not a file"]),
    ("cnn model not a model", ctrl(feedback="cnn", model=__file__), FormatError, ["model"]),
    (
        "with_ bad law",
        lambda: ControllerConfig().with_(law="bang"),
        UnknownNameError,
        ["control law", "'bang'"],
    ),
    (
        "FfdlMfac u_min only",
        lambda: FfdlMfac(u_min=-1.0),
        InvalidValueError,
        ["u_min/u_max", "both or neither"],
    ),
    (
        "FfdlMfac reversed limits",
        lambda: FfdlMfac(u_min=1.0, u_max=-1.0),
        InvalidValueError,
        ["limits", "1", "lower < upper"],
    ),
    ("PiController dt zero", lambda: PiController(1.0, 1.0, 0.0), InvalidValueError, ["dt", "0"]),
    ("PiController kp nan", lambda: PiController(math.nan, 1.0, 0.005), InvalidValueError, ["kp", "NaN"]),
]

_C1 = make_cohort(2, seed=1)
COHORT_CASES: list[Case] = [
    ("patients zero", cohort(0, 1), InvalidValueError, ["patients", "0", "integer >= 1"]),
    ("patients negative", cohort(-3, 1), InvalidValueError, ["patients", "-3", "integer >= 1"]),
    ("patients float", cohort(2.5, 1), InvalidValueError, ["patients", "2.5", "integer"]),
    ("patients bool", cohort(True, 1), InvalidValueError, ["patients", "True", "integer"]),
    ("patients str", cohort("10", 1), InvalidValueError, ["patients", "'10'", "integer"]),
    ("seed negative", cohort(2, -1), InvalidValueError, ["seed", "-1", "integer >= 0"]),
    ("seed float", cohort(2, 1.5), InvalidValueError, ["seed", "1.5", "integer >= 0"]),
    ("seed None", cohort(2, None), InvalidValueError, ["seed", "None", "integer >= 0"]),
    ("spread negative", cohort(2, 1, -0.1), InvalidValueError, ["spread", "-0.1", "0 <= spread < 1"]),
    ("spread one", cohort(2, 1, 1.0), InvalidValueError, ["spread", "1", "0 <= spread < 1"]),
    ("spread nan", cohort(2, 1, math.nan), InvalidValueError, ["spread", "nan"]),
    ("spread str", cohort(2, 1, "0.2"), InvalidValueError, ["spread", "'0.2'"]),
    (
        "factor_shape zero",
        cohort(2, 1, 0.2, "default", 0.0),
        InvalidValueError,
        ["factor_shape", "0", "0 < factor_shape <= 1000"],
    ),
    ("factor_shape nan", cohort(2, 1, 0.2, "default", math.nan), InvalidValueError, ["factor_shape", "nan"]),
    (
        "factor_shape huge",
        cohort(2, 1, 0.2, "default", 1e6),
        InvalidValueError,
        ["factor_shape", "1e+06", "<= 1000"],
    ),
    ("preset unknown", cohort(2, 1, 0.2, "defaul"), UnknownNameError, ["preset", "defaul", "default"]),
    ("preset int", cohort(2, 1, 0.2, 3), UnknownNameError, ["preset", "3", "default"]),
    (
        "from_values wrong width",
        lambda: Cohort.from_values([[1.0] * 5]),
        ShapeError,
        ["values", "(1, 5)", f"(n_patients, {N})"],
    ),
    ("from_values 1-d", lambda: Cohort.from_values([1.0] * N), ShapeError, ["values", f"({N},)"]),
    (
        "disjoint same seed",
        lambda: check_disjoint(_C1, make_cohort(3, seed=1)),
        InvalidValueError,
        ["seed", "1", "different seed"],
    ),
    (
        "disjoint shared patient",
        lambda: check_disjoint(_C1, Cohort.from_values(_C1.values[:1].copy())),
        InvalidValueError,
        ["patients", "0", "disjoint"],
    ),
]


def gen(tmp: str = "", **kw: Any) -> Callable[[], object]:
    args: dict[str, Any] = {
        "cohort": _C1,
        "scenarios": sc.select("rising_pvr"),
        "speeds": [2800.0],
        "protocol": Protocol(),
        "out_dir": Path(TINY).parent / f"gen-{tmp or 'x'}",
        "progress": False,
        **kw,
    }
    return lambda: generate(**args)


GENERATE_CASES: list[Case] = [
    ("speeds empty", gen(speeds=[]), InvalidValueError, ["speeds", "1800 <= rpm <= 4000"]),
    ("speeds None training", gen(speeds=None), InvalidValueError, ["speeds", "none"]),
    ("speeds 1000", gen(speeds=[1000.0]), InvalidValueError, ["speeds", "1000", "1800"]),
    ("speeds nan", gen(speeds=[2800.0, math.nan]), InvalidValueError, ["speeds", "nan"]),
    ("speeds str", gen(speeds=["2800"]), InvalidValueError, ["speeds", "'2800'"]),
    ("speeds zero", gen(speeds=[0.0]), InvalidValueError, ["speeds", "0", "1800"]),
    ("threads negative", gen(threads=-2), InvalidValueError, ["threads", "-2", ">= 0"]),
    ("threads bool", gen(threads=True), InvalidValueError, ["threads", "True", ">= 0"]),
    ("threads str", gen(threads="4"), InvalidValueError, ["threads", "'4'", ">= 0"]),
    ("writers negative", gen(writers=-1), InvalidValueError, ["writers", "-1", "0 to 64"]),
    ("writers 65", gen(writers=65), InvalidValueError, ["writers", "65", "0 to 64"]),
    ("writers bool", gen(writers=True), InvalidValueError, ["writers", "True", "'auto'"]),
    ("writers str", gen(writers="two"), InvalidValueError, ["writers", "'two'", "'auto'"]),
]

_X = np.zeros((3, 600), np.float32)
_ONES = {
    "y": np.zeros(3, np.float32),
    "run_id": np.zeros(3, np.int64),
    "patient_id": np.zeros(3, np.int64),
    "scenario": np.array(["a"] * 3),
    "speed": np.zeros(3, np.float32),
    "t_peak": np.zeros(3, np.float32),
    "beat": np.zeros(3, np.int64),
}
WINDOW_CASES: list[Case] = [
    ("length one", win(length=1), InvalidValueError, ["length", "1", "integer >= 2"]),
    ("length float", win(length=600.0), InvalidValueError, ["length", "600.0", "integer"]),
    ("length bool", win(length=True), InvalidValueError, ["length", "True", "integer"]),
    ("length str", win(length="600"), InvalidValueError, ["length", "'600'", "integer"]),
    ("fs zero", win(fs=0.0), InvalidValueError, ["fs", "0.0", "> 0 Hz"]),
    ("fs nan", win(fs=math.nan), InvalidValueError, ["fs", "nan", "> 0 Hz"]),
    ("fs str", win(fs="200"), InvalidValueError, ["fs", "'200'", "> 0 Hz"]),
    ("t_pump_on inf", win(t_pump_on=math.inf), InvalidValueError, ["t_pump_on", "inf", "finite"]),
    ("t_pump_on None", win(t_pump_on=None), InvalidValueError, ["t_pump_on", "None", "finite"]),
    (
        "windows x 1-d",
        lambda: Windows(x=np.zeros(600, np.float32), **{k: v[:0] for k, v in _ONES.items()}),
        ShapeError,
        ["'x'", "(600,)", "(n, length)"],
    ),
    (
        "windows y short",
        lambda: Windows(x=_X, **{**_ONES, "y": np.zeros(2, np.float32)}),
        ShapeError,
        ["'y'", "(2,)", "(3,)"],
    ),
    (
        "windows beat 2-d",
        lambda: Windows(x=_X, **{**_ONES, "beat": np.zeros((3, 1), np.int64)}),
        ShapeError,
        ["'beat'", "(3, 1)", "(3,)"],
    ),
    (
        "extract mismatched labels",
        lambda: extract(np.zeros(2000), np.zeros(3), np.zeros(2)),
        ShapeError,
        ["preload", "(2,)", "(3,)"],
    ),
    (
        "load_cohort missing dir",
        lambda: load_cohort("/nonexistent/x"),
        FormatError,
        ["/nonexistent/x", "runs.parquet"],
    ),
]

METRIC_CASES: list[Case] = [
    (
        "agreement lengths differ",
        lambda: agreement([1.0, 2.0, 3.0], [1.0, 2.0]),
        ShapeError,
        ["estimated", "(3,)", "(2,)", "equal lengths"],
    ),
    ("agreement one pair", lambda: agreement([1.0], [1.0]), ShapeError, ["estimated", "(1,)", ">= 2"]),
    ("agreement empty", lambda: agreement([], []), ShapeError, ["estimated", "(0,)", ">= 2"]),
    (
        "agreement strings",
        lambda: agreement(["a", "b"], [1.0, 2.0]),
        InvalidValueError,
        ["estimated", "real numbers"],
    ),
    (
        "agreement nested ragged",
        lambda: agreement([[1.0], [1.0, 2.0]], [1.0, 2.0]),
        InvalidValueError,
        ["estimated", "real numbers"],
    ),
    (
        "agreement measured dict",
        lambda: agreement([1.0, 2.0], {"a": 1}),
        InvalidValueError,  # type: ignore[arg-type]
        ["measured", "{'a': 1}", "real numbers"],
    ),
    (
        "agreement estimated complex",
        lambda: agreement([1j, 2.0], [1.0, 2.0]),
        InvalidValueError,
        ["estimated", "1j", "real numbers"],
    ),
]

_NP = NumpyCnn.load(TINY)
_RS = _core.CnnModel(str(TINY))
PREDICT_CASES: list[Case] = [
    (
        "numpy predict short window",
        lambda: _NP.predict(np.zeros((2, 599))),
        ShapeError,
        ["windows", "(2, 599)", "(n, 600)"],
    ),
    ("numpy predict 3-d", lambda: _NP.predict(np.zeros((1, 2, 600))), ShapeError, ["windows", "(1, 2, 600)"]),
    (
        "numpy predict strings",
        lambda: _NP.predict(np.array([["a"] * 600])),
        InvalidValueError,
        ["windows", "real numbers"],
    ),
    (
        "rust predict short window",
        lambda: _RS.predict(np.zeros((2, 599))),
        ShapeError,
        ["windows", "599", "(n, 600)"],
    ),
    ("rust predict 1-d", lambda: _RS.predict(np.zeros(600)), FormatError, ["windows", "2-D"]),
    (
        "rust predict int array",
        lambda: _RS.predict(np.zeros((1, 600), np.int64)),
        FormatError,
        ["windows", "float64 or float32"],
    ),
    ("rust predict list", lambda: _RS.predict([[0.0] * 600]), FormatError, ["windows", "float64"]),
    (
        "rust load unknown kernels",
        lambda: _core.CnnModel(str(TINY), kernels="sse9"),
        UnknownNameError,
        ["kernels", "sse9", "avx512", "portable"],
    ),
    (
        "rust from_bytes unknown kernels",
        lambda: _core.CnnModel.from_bytes(TINY.read_bytes(), kernels="AVX2"),
        UnknownNameError,
        ["kernels", "AVX2", "avx2"],
    ),
    (
        "rust load missing",
        lambda: _core.CnnModel("/nonexistent.safetensors"),
        FormatError,
        ["model", "/nonexistent.safetensors"],
    ),
    (
        "numpy load missing",
        lambda: NumpyCnn.load("/nonexistent.safetensors"),
        FormatError,
        ["CNN model file", "/nonexistent.safetensors", "cannot read", "lvadcore-cnn-1"],
    ),
    ("numpy load directory", lambda: NumpyCnn.load("/"), FormatError, ["'/'", "cannot read"]),
]

RUN_JOB_CASES: list[Case] = [
    (
        "run_job unknown kind",
        lambda: _core.run_job({"kind": "teleport", "params": _core.preset_values("default")}),
        UnknownNameError,
        ["teleport"],
    ),
    (
        "run_job params short",
        lambda: _core.run_job(
            {"kind": "program", "params": [1.0], "segments": [(0.0, 0.0)], "duration": 1.0}
        ),
        ShapeError,
        ["params", "1"],
    ),
    (
        "run_job duration str",
        lambda: _core.run_job(
            {
                "kind": "program",
                "params": _core.preset_values("default"),
                "segments": [(0.0, 0.0)],
                "duration": "x",
            }
        ),
        InvalidValueError,
        ["duration"],
    ),
]

_GROUPS: dict[str, list[Case]] = {
    "range": RANGE_CASES,
    "patient": PATIENT_CASES,
    "simulate": SIM_CASES,
    "scenario": SCENARIO_CASES,
    "protocol": PROTOCOL_CASES,
    "controller": CONTROLLER_CASES,
    "cohort": COHORT_CASES,
    "generate": GENERATE_CASES,
    "windows": WINDOW_CASES,
    "metrics": METRIC_CASES,
    "cnn": PREDICT_CASES,
    "core": RUN_JOB_CASES,
}
CASES: list[Case] = [(f"{group}: {c[0]}", *c[1:]) for group, cases in _GROUPS.items() for c in cases]


@pytest.mark.parametrize(("call", "error", "needles"), [c[1:] for c in CASES], ids=ids(CASES))
def test_bad_api_input(call: Callable[[], object], error: type, needles: list[str]) -> None:
    problem = outcome(call, error, needles)
    assert not problem, problem


def test_generate_refusals_write_nothing() -> None:
    """The refused generate calls fail before creating their output directory."""
    for case_id, call, error, needles in GENERATE_CASES:
        assert not outcome(call, error, needles), case_id
    assert not list(Path(TINY).parent.glob("gen-*"))


def test_refused_regeneration_leaves_the_dataset_intact(tmp_path: Path) -> None:
    """A second generation with other settings into the same directory is refused before any write."""
    out = tmp_path / "ds"
    quick = Protocol(t_pump_on=2.0, t_scenario=3.0, t_end=5.0)
    one = make_cohort(1, seed=3)
    generate(one, sc.select("rising_pvr"), [2800.0], quick, out, progress=False)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(FormatError, match="different generation") as info:
        generate(one, sc.select("rising_pvr"), [3000.0], quick, out, progress=False)
    assert info.value.field == "out"
    assert "manifest.json differs in speeds_rpm)" in str(info.value)  # the field that differs
    with pytest.raises(FormatError, match=r"differs in cohort\.seed, .*patients_sha"):
        generate(make_cohort(1, seed=4), sc.select("rising_pvr"), [2800.0], quick, out, progress=False)
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before


def test_failed_atomic_write_keeps_the_old_file(tmp_path: Path) -> None:
    """Dataset files go through `atomic_write`: a writer that dies half-way leaves the old file."""
    from lvadcore.dataset import atomic_write, write_json

    target = tmp_path / "manifest.json"
    write_json(target, {"config": 1})
    before = target.read_bytes()

    def dies(tmp: Path) -> None:
        tmp.write_text('{"config": ')
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        atomic_write(target, dies)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["manifest.json"]
