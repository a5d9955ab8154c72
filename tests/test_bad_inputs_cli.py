"""Enumerated bad command lines, run in-process through `lvadcore.cli.main`: each exits with status 2
and an error on stderr naming the option or field, the value and what is allowed; none writes output."""

from __future__ import annotations

import contextlib
import io
import tempfile
from pathlib import Path

import pytest

from lvadcore.cli import main
from tiny_cnn import write_tiny_cnn

DIR = Path(tempfile.mkdtemp(prefix="lvad-cli-"))
OUT = DIR / "out"  # every refused command below must leave this missing
BAD_TOML = DIR / "bad.toml"
BAD_TOML.write_text('preset = "default"\n[overrides\n')
LATIN1 = DIR / "latin1.toml"
LATIN1.write_bytes('preset = "d\xe9fault"\n'.encode("latin-1"))
BAD_SCENARIO = DIR / "scenario.toml"
BAD_SCENARIO.write_text('[[scenario]]\nname = "s"\n[[scenario.change]]\nparam = "r_sa"\nfactor = -1\n')
UNKNOWN_KEY = DIR / "config.toml"
UNKNOWN_KEY.write_text("[training]\nepochs = 3\n")
NOT_A_MODEL = DIR / "model.safetensors"
NOT_A_MODEL.write_bytes(b"\x80\x04\x95pickle")
TINY = write_tiny_cnn(DIR / "tiny.safetensors")
EMPTY_DATA = DIR / "empty-data"
EMPTY_DATA.mkdir()
A_FILE = DIR / "a-file"  # an --out that is an existing regular file
A_FILE.write_text("not a directory\n")
PROC = "/proc/lvadcore-test"  # no file can be created under /proc, not even by root

# A CLI case: (id, argv, substrings stderr must contain)
CliCase = tuple[str, list[str], list[str]]

SIM = ["simulate", "--speed", "2800", "--duration", "2"]
COHORT = ["cohort", "--patients", "2", "--seed", "1", "--out", str(OUT), "--no-progress", "--no-figures"]
EVAL = ["evaluate", "--patients", "2", "--out", str(OUT), "--no-progress", "--no-figures"]
TRAIN = [
    "train",
    "--data",
    str(EMPTY_DATA),
    "--out",
    str(DIR / "train-out"),
    "--no-progress",
]  # refused before its log is made
EST = ["estimate", "--data", str(EMPTY_DATA)]

CASES: list[CliCase] = [
    ("no command", [], ["required", "COMMAND"]),
    ("unknown command", ["simulat"], ["invalid choice", "'simulat'", "simulate"]),
    ("simulate speed missing", ["simulate"], ["--speed", "required"]),
    ("simulate speed text", ["simulate", "--speed", "fast"], ["--speed", "invalid float value", "'fast'"]),
    ("simulate speed 1000", ["simulate", "--speed", "1000"], ["'speed'", "1000", "1800", "4000"]),
    ("simulate speed 5000", ["simulate", "--speed", "5000"], ["'speed'", "5000", "4000"]),
    ("simulate speed nan", ["simulate", "--speed", "nan"], ["'speed'", "nan"]),
    ("simulate speed inf", ["simulate", "--speed", "inf"], ["'speed'", "inf"]),
    ("simulate speed negative", ["simulate", "--speed=-2800"], ["'speed'", "-2800"]),
    ("simulate duration zero", [*SIM, "--duration", "0"], ["'duration'", "0", "0 < duration"]),
    ("simulate duration negative", [*SIM, "--duration=-3"], ["'duration'", "-3"]),
    ("simulate duration text", [*SIM, "--duration", "long"], ["--duration", "invalid float value", "'long'"]),
    ("simulate duration too long", [*SIM, "--duration", "1e6"], ["'duration'", "86400"]),
    ("simulate dt too big", [*SIM, "--dt", "1"], ["'dt'", "1", "1/fs"]),
    ("simulate dt zero", [*SIM, "--dt", "0"], ["'dt'", "0", "1e-6"]),
    ("simulate beats zero", [*SIM, "--beats", "0"], ["'--beats'", "0", ">= 1"]),
    ("simulate beats text", [*SIM, "--beats", "five"], ["--beats", "invalid int value", "'five'"]),
    ("simulate beats float", [*SIM, "--beats", "2.5"], ["--beats", "invalid int value", "'2.5'"]),
    ("simulate too few beats", [*SIM, "--beats", "50"], ["'--duration'", "2", "--beats 50"]),
    ("simulate unknown flag", [*SIM, "--sped", "3"], ["unrecognized arguments", "--sped"]),
    # The subcommand's usage, not the top-level one (which names no option of the subcommand).
    (
        "evaluate unknown flag",
        [*EVAL, "--bogus"],
        ["usage: lvadcore evaluate", "--patients", "lvadcore evaluate: error", "--bogus"],
    ),
    (
        "simulate v_total too small to fill",
        [*SIM, "--set", "v_total=1000"],
        ["'v_total'", "1000", ">= 2068.7"],
    ),
    ("simulate preset unknown", [*SIM, "--preset", "defualt"], ["preset", "'defualt'", "default"]),
    ("simulate patient missing", [*SIM, "--patient", str(DIR / "no.toml")], ["no.toml", "cannot read"]),
    (
        "simulate patient malformed",
        [*SIM, "--patient", str(BAD_TOML)],
        ["bad.toml", "malformed TOML", "line 2"],
    ),
    ("simulate patient latin-1", [*SIM, "--patient", str(LATIN1)], ["latin1.toml", "utf-8"]),
    ("simulate patient a directory", [*SIM, "--patient", str(DIR)], [str(DIR), "cannot read"]),
    ("simulate set without equals", [*SIM, "--set", "r_sa"], ["'--set'", "'r_sa'", "NAME=VALUE"]),
    ("simulate set empty name", [*SIM, "--set", "=1"], ["'--set'", "'=1'", "NAME=VALUE"]),
    ("simulate set text value", [*SIM, "--set", "r_sa=high"], ["'r_sa'", "'high'", "real number"]),
    ("simulate set empty value", [*SIM, "--set", "r_sa="], ["'r_sa'", "''", "real number"]),
    ("simulate set unknown name", [*SIM, "--set", "r_sx=1"], ["parameter", "'r_sx'", "r_sa"]),
    ("simulate set out of range", [*SIM, "--set", "r_sa=100"], ["'r_sa'", "100", "0.01", "20"]),
    ("simulate set nan", [*SIM, "--set", "r_sa=nan"], ["'r_sa'", "nan"]),
    ("simulate set second bad", [*SIM, "--set", "r_sa=1", "--set", "t_c=9"], ["'t_c'", "9", "0.25", "3"]),
    ("params preset unknown", ["params", "--preset", "nope"], ["preset", "'nope'", "default"]),
    ("params set out of range", ["params", "--set", "v_total=1"], ["'v_total'", "1", "1000", "12000"]),
    ("params unknown flag", ["params", "--xml"], ["unrecognized arguments", "--xml"]),
    ("cohort patients missing", ["cohort", "--seed", "1", "--out", str(OUT)], ["--patients", "required"]),
    ("cohort patients zero", [*COHORT, "--patients", "0"], ["'patients'", "0", "integer >= 1"]),
    ("cohort patients text", [*COHORT, "--patients", "ten"], ["--patients", "invalid int value", "'ten'"]),
    ("cohort seed negative", [*COHORT, "--seed=-1"], ["'seed'", "-1", ">= 0"]),
    ("cohort spread too big", [*COHORT, "--spread", "1.5"], ["'spread'", "1.5", "0 <= spread < 1"]),
    ("cohort spread text", [*COHORT, "--spread", "wide"], ["--spread", "invalid float value", "'wide'"]),
    (
        "cohort factor shape zero",
        [*COHORT, "--factor-shape", "0"],
        ["'factor_shape'", "0", "0 < factor_shape"],
    ),
    ("cohort preset unknown", [*COHORT, "--preset", "lvhf"], ["preset", "'lvhf'"]),
    (
        "cohort speeds text",
        [*COHORT, "--speeds", "2000,fast"],
        ["--speeds", "comma-separated numbers", "2000,fast"],
    ),
    ("cohort speeds out of range", [*COHORT, "--speeds", "2000,1000"], ["'speeds'", "1000", "1800"]),
    ("cohort speeds empty", [*COHORT, "--speeds", ","], ["'speeds'", "none", "at least one"]),
    ("cohort scenarios unknown", [*COHORT, "--scenarios", "exercise,sleep"], ["scenario", "'sleep'"]),
    ("cohort scenarios empty", [*COHORT, "--scenarios", ""], ["'scenarios'", "empty", "all"]),
    ("cohort scenario file missing", [*COHORT, "--scenario-file", str(DIR / "none.toml")], ["none.toml"]),
    (
        "cohort scenario file bad",
        [*COHORT, "--scenario-file", str(BAD_SCENARIO)],
        ["scenario[0].change[0].factor", "-1", "0 < factor"],
    ),
    (
        "cohort protocol unknown",
        [*COHORT, "--protocol", "closed"],
        ["--protocol", "invalid choice", "'closed'"],
    ),
    (
        "cohort exercise-hr unknown",
        [*COHORT, "--exercise-hr", "fast"],
        ["--exercise-hr", "'fast'", "relative"],
    ),
    ("cohort tau zero", [*COHORT, "--tau", "0"], ["'tau'", "0", "> 0"]),
    ("cohort t-end before scenario", [*COHORT, "--t-end", "60"], ["'t_end'", "60", "t_scenario = 70"]),
    ("cohort t-pump-on negative", [*COHORT, "--t-pump-on=-5"], ["'t_pump_on'", "-5", ">= 0"]),
    (
        "cohort paper t-control early",
        [*COHORT, "--protocol", "paper", "--t-control", "26"],
        ["'t_control'", "26", "t_pump_on + 5"],
    ),
    ("cohort dt zero", [*COHORT, "--dt", "0"], ["'dt'", "0", "> 0"]),
    ("cohort threads negative", [*COHORT, "--threads=-2"], ["'--threads'", "-2", ">= 0"]),
    ("cohort writers negative", [*COHORT, "--writers=-1"], ["--writers", "'-1'", "0 to 64, or auto"]),
    ("cohort writers text", [*COHORT, "--writers", "many"], ["--writers", "'many'", "0 to 64, or auto"]),
    ("cohort disjoint-from missing", [*COHORT, "--disjoint-from", str(DIR / "nodata")], ["nodata"]),
    ("train data empty", TRAIN, [str(EMPTY_DATA), "runs.parquet"]),
    ("train iterations zero", [*TRAIN, "--iterations", "0"], ["'iterations'", "0", "integer >= 1"]),
    ("train batch size negative", [*TRAIN, "--batch-size=-4"], ["'batch_size'", "-4", "integer >= 1"]),
    ("train lr zero", [*TRAIN, "--lr", "0"], ["'lr'", "0", "> 0"]),
    ("train lr nan", [*TRAIN, "--lr", "nan"], ["'lr'", "nan", "finite"]),
    ("train cv unknown", [*TRAIN, "--cv", "loo"], ["--cv", "invalid choice", "'loo'"]),
    ("train folds text", [*TRAIN, "--folds", "ten"], ["--folds", "invalid int value"]),
    ("train final seeds repeated", [*TRAIN, "--final-seeds", "1,1"], ["'final_seeds'", "'1,1'", "distinct"]),
    ("train final seeds text", [*TRAIN, "--final-seeds", "0,x"], ["'final_seeds'", "'0,x'", "integers"]),
    (
        "train final seeds without a final",
        [*TRAIN, "--final-seeds", "0,1", "--no-final"],
        ["'final_seeds'", "0,1", "without --no-final"],
    ),
    ("estimate model missing", [*EST, "--model", str(DIR / "none.safetensors")], ["none.safetensors"]),
    (
        "estimate model a pickle",
        [*EST, "--model", str(NOT_A_MODEL)],
        ["model.safetensors", "not a safetensors CNN file", "lvadcore-cnn-1"],
    ),
    (
        "estimate numpy model a pickle",
        [*EST, "--engine", "numpy", "--model", str(NOT_A_MODEL)],
        ["model.safetensors", "not a safetensors CNN file", "lvadcore-cnn-1"],
    ),
    ("estimate engine unknown", [*EST, "--engine", "gpu"], ["--engine", "invalid choice", "'gpu'"]),
    (
        "estimate data missing",
        ["estimate", "--model", str(TINY), "--data", str(DIR / "nodata")],
        ["nodata", "runs.parquet"],
    ),
    ("estimate t-pump-on text", [*EST, "--t-pump-on", "x"], ["--t-pump-on", "invalid float value", "'x'"]),
    (
        "recalibrate data missing",
        ["recalibrate", "--model", str(TINY), "--data", str(DIR / "nodata"), "--out", str(OUT)],
        ["nodata", "runs.parquet"],
    ),
    (
        "recalibrate model a pickle",
        ["recalibrate", "--model", str(NOT_A_MODEL), "--data", str(EMPTY_DATA), "--out", str(OUT)],
        ["model.safetensors"],
    ),
    ("recalibrate out missing", ["recalibrate", "--data", str(EMPTY_DATA)], ["--out", "required"]),
    ("evaluate patients zero", [*EVAL, "--patients", "0"], ["'patients'", "0", "integer >= 1"]),
    ("evaluate threads negative", [*EVAL, "--threads=-1"], ["'threads'", "-1", ">= 0"]),
    ("evaluate u-scale zero", [*EVAL, "--u-scale", "0"], ["'u_scale'", "0", "0.001 <= u_scale"]),
    ("evaluate update unknown", [*EVAL, "--update", "hourly"], ["--update", "invalid choice", "'hourly'"]),
    ("evaluate t-end early", [*EVAL, "--t-end", "60"], ["'t_end'", "60", "t_scenario = 70"]),
    ("evaluate tuning unknown", [*EVAL, "--tuning", "clinic"], ["--tuning", "invalid choice", "'clinic'"]),
    ("faults tuning unknown", ["faults", "--tuning", "box"], ["--tuning", "invalid choice", "'box'"]),
    ("cohort tuning unknown", ["cohort", "--out", str(DIR / "c"), "--tuning", "x"], ["--tuning", "'x'"]),
    ("evaluate model missing", [*EVAL, "--model", str(DIR / "none.safetensors")], ["'model'", "not a file"]),
    (
        "evaluate model a pickle",
        [*EVAL, "--model", str(NOT_A_MODEL)],
        ["model.safetensors", "not a safetensors CNN file", "lvadcore-cnn-1"],
    ),
    (
        "evaluate scenarios unknown",
        [*EVAL, "--model", str(TINY), "--scenarios", "sleep"],
        ["scenario", "'sleep'"],
    ),
    ("evaluate spread negative", [*EVAL, "--model", str(TINY), "--spread=-0.5"], ["'spread'", "-0.5"]),
    (
        "evaluate factor shape negative",
        [*EVAL, "--model", str(TINY), "--factor-shape=-1"],
        ["'factor_shape'", "-1", "0 < factor_shape"],
    ),
    (
        "evaluate training seed",
        [*EVAL, "--model", str(TINY), "--seed", "1"],
        ["'seed'", "1", "a seed other than 1"],
    ),
    ("reproduce config missing", ["reproduce", "--config", str(DIR / "no.toml")], ["'config'", "no.toml"]),
    (
        "reproduce config malformed",
        ["reproduce", "--config", str(BAD_TOML)],
        ["'config'", "bad.toml", "TOML"],
    ),
    (
        "reproduce config latin-1",
        ["reproduce", "--config", str(LATIN1)],
        ["'config'", "latin1.toml", "UTF-8"],
    ),
    (
        "reproduce config unknown key",
        ["reproduce", "--config", str(UNKNOWN_KEY)],
        ["'epochs'", "training", "iterations"],
    ),
    ("reproduce threads negative", ["reproduce", "--threads=-1", "--print-config"], ["study.threads", "-1"]),
    (
        "reproduce quick and full",
        ["reproduce", "--quick", "--full"],
        ["--full", "not allowed with", "--quick"],
    ),
    ("reproduce no out", ["reproduce"], ["'--out'", "none", "an output directory"]),
]

# An output that cannot be written is refused first, naming it (before any compute: the data and
# model given are fine, or would be refused later with another message).
OUT_CASES: list[tuple[str, list[str], str]] = [
    ("cohort", ["cohort", "--patients", "2", "--seed", "1", "--no-progress"], "dir"),
    ("train", ["train", "--data", str(EMPTY_DATA), "--no-progress"], "dir"),
    ("evaluate", ["evaluate", "--patients", "2", "--no-progress"], "dir"),
    ("faults", ["faults", "--patients", "2", "--no-progress"], "dir"),
    ("reproduce", ["reproduce", "--quick"], "dir"),
    ("robustness", ["robustness", "--model", str(TINY), "--data", str(EMPTY_DATA)], "dir"),
    ("conformal", ["conformal", "--model", str(TINY), "--data", str(EMPTY_DATA)], "dir"),
    ("ensemble", ["ensemble", str(TINY)], "file"),
    ("recalibrate", ["recalibrate", "--model", str(TINY), "--data", str(EMPTY_DATA)], "file"),
    ("estimate", ["estimate", "--model", str(TINY), "--data", str(EMPTY_DATA)], "file"),
]
for _name, _argv, _kind in OUT_CASES:
    _proc = PROC if _kind == "dir" else f"{PROC}/out.csv"
    CASES.append(
        (f"{_name} out under /proc", [*_argv, "--out", _proc], ["'--out'", _proc, "cannot be written"])
    )
    if _kind == "dir":
        _bad, _why = str(A_FILE), "is a file, not a directory"
    else:
        _bad, _why = str(DIR), "is a directory"
    CASES.append((f"{_name} out not writable", [*_argv, "--out", _bad], ["'--out'", _bad, _why]))
CASES.append(
    (
        "conformal save under /proc",
        [
            "conformal",
            "--model",
            str(TINY),
            "--data",
            str(EMPTY_DATA),
            "--out",
            str(DIR / "cf"),
            "--save",
            PROC,
        ],
        ["'--save'", PROC, "cannot be written"],
    )
)


def run_cli(argv: list[str]) -> tuple[int, str]:
    """`main(argv)` in this process: (exit status, stderr). argparse's refusals exit via SystemExit."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    return code, err.getvalue()


def problem(case: CliCase) -> str:
    """'' when the command exits 2 with an error naming every needle; otherwise what went wrong."""
    _, argv, needles = case
    try:
        code, err = run_cli(argv)
    except Exception as e:  # a traceback instead of a message is the failure
        return f"crashed with {type(e).__name__}: {e}"
    if code != 2:
        return f"exit status {code}, expected 2; stderr {err!r}"
    if "Traceback" in err or "error:" not in err:
        return f"no error line on stderr: {err!r}"
    missing = [n for n in needles if n not in err]
    return f"{missing!r} not in {err!r}" if missing else ""


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_command_line(case: CliCase) -> None:
    message = problem(case)
    assert not message, message


def test_ids_unique() -> None:
    assert len({c[0] for c in CASES}) == len(CASES)
