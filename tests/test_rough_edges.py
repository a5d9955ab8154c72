"""The rough edges a new user hits on the command line (issue 38): an output that cannot be written,
Ctrl-C, a rerun into an old directory, progress bars in a log, and the study file of evaluate and
faults. Each is tried the way a user meets it, in seconds."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

import lvadcore
from lvadcore import cli
from lvadcore.cli import main
from tiny_cnn import write_tiny_cnn

PROC = "/proc/lvadcore-test"
ROOT = Path(__file__).resolve().parents[1]


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """`main(argv)` in this process: (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    return code, out.getvalue(), err.getvalue()


# ------------------------------------------------------------------- an output that cannot be written

# (subcommand argv without --out, output kind, the functions that do its work: none may be called)
_OUT_COMMANDS: list[tuple[list[str], str, list[str]]] = [
    (["cohort", "--patients", "2", "--seed", "1"], "dir", ["generate.generate", "cohort.make_cohort"]),
    (["train", "--data", "DATA"], "dir", ["windows.load_cohorts"]),
    (["evaluate", "--patients", "2"], "dir", ["evaluate.evaluate"]),
    (["faults", "--patients", "2"], "dir", ["faults.run_campaign"]),
    (["reproduce", "--quick"], "dir", ["reproduce.run"]),
    (["robustness", "--model", "MODEL", "--data", "DATA"], "dir", ["robustness.run_robustness"]),
    (["conformal", "--model", "MODEL", "--data", "DATA"], "dir", ["conformal.run_conformal"]),
    (["ensemble", "MODEL"], "file", ["export.load_numpy", "export.save_ensemble"]),
    (["recalibrate", "--model", "MODEL", "--data", "DATA"], "file", ["windows.load_cohorts"]),
    (["estimate", "--model", "MODEL", "--data", "DATA"], "file", ["windows.load_cohort"]),
]


@pytest.mark.parametrize(("argv", "kind", "work"), _OUT_COMMANDS, ids=[c[0][0] for c in _OUT_COMMANDS])
def test_an_unwritable_out_is_refused_before_any_compute(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, argv: list[str], kind: str, work: list[str]
) -> None:
    import importlib

    def never(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("computed before the output was checked")

    for target in work:
        module, name = target.rsplit(".", 1)
        monkeypatch.setattr(importlib.import_module(f"lvadcore.{module}"), name, never)
    model = write_tiny_cnn(tmp_path / "tiny.safetensors")
    argv = [str(model) if a == "MODEL" else str(tmp_path) if a == "DATA" else a for a in argv]
    a_file = tmp_path / "a-file"
    a_file.write_text("x\n")
    # A directory where a file is expected, a file where a directory is; and a place under /proc,
    # where root cannot create a file either (a chmod-ed directory stays writable for root).
    places = (
        [(str(a_file), "is a file, not a directory")]
        if kind == "dir"
        else [(str(tmp_path), "is a directory")]
    )
    places.append((PROC if kind == "dir" else f"{PROC}/out.csv", "no file can be created in '/proc'"))
    for out, why in places:
        code, _, err = run_cli([*argv, "--out", out])
        assert code == 2, err
        assert err.count("\n") == 1 and "Traceback" not in err  # one line
        assert f"lvadcore {argv[0]}: error: invalid value for '--out': {out!r} cannot be written" in err
        assert why in err
    assert a_file.read_text() == "x\n" and not Path(PROC).exists()


def test_the_out_check_creates_nothing(tmp_path: Path) -> None:
    from lvadcore.commands._common import check_out_dir, check_out_file

    deep = tmp_path / "a" / "b" / "c"
    assert check_out_dir(deep) == deep and check_out_file(deep / "x.csv") == deep / "x.csv"
    assert list(tmp_path.iterdir()) == []  # the probe file was removed, no directory made


# ----------------------------------------------------------------------------------------- Ctrl-C


@pytest.mark.parametrize(
    ("argv", "hint"),
    [
        (["cohort", "--patients", "2", "--seed", "1", "--out", "X"], "rerun the same command to resume"),
        (["reproduce", "--out", "X"], "rerun the same command to resume"),
        (["train", "--data", "X", "--out", "X", "--resume"], "rerun the same command to resume"),
        (
            ["train", "--data", "X", "--out", "X"],
            "rerun it with --force to start again (with --resume, finished folds are kept)",
        ),
        (
            ["simulate", "--speed", "2800"],
            "nothing was left half-written, rerun the same command to start again",
        ),
    ],
    ids=["cohort", "reproduce", "train-resume", "train", "simulate"],
)
def test_ctrl_c_prints_one_line_and_exits_130(
    monkeypatch: pytest.MonkeyPatch, argv: list[str], hint: str
) -> None:
    def interrupted(args: Any) -> int:
        raise KeyboardInterrupt

    module = next(c for c in cli.COMMANDS if c.NAME == argv[0])
    monkeypatch.setattr(module, "run", interrupted)
    code, out, err = run_cli(argv)
    assert code == cli.EXIT_INTERRUPTED == 130
    assert err == f"lvadcore {argv[0]}: interrupted; {hint}\n" and not out  # one line, no traceback


def _cohort(out: Path, patients: int) -> subprocess.Popen[str]:
    argv = ["cohort", "--patients", str(patients), "--seed", "1", "--scenarios", "postural"]
    argv += ["--speeds", "2600", "--threads", "1", "--no-figures", "--out", str(out)]
    # Progress bars left on: stderr is a pipe, as in a redirected log.
    return subprocess.Popen(
        [sys.executable, "-m", "lvadcore", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


@pytest.mark.skipif(os.name != "posix", reason="sends SIGINT")
def test_a_real_ctrl_c_on_a_cohort(tmp_path: Path) -> None:
    """SIGINT (what Ctrl-C sends) into a running `lvadcore cohort`: one line, status 130, no
    traceback, no temporary file left, and the same command resumes. The redirected stderr carries no
    progress bar (no carriage returns)."""
    out = tmp_path / "cohort"
    p = _cohort(out, 40)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list((out / "runs").glob("run_*.nc"))) < 2:
        time.sleep(0.005)
    assert p.poll() is None, "the cohort finished before it could be interrupted"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert err == "lvadcore cohort: interrupted; rerun the same command to resume\n"
    done = sorted((out / "runs").glob("run_*.nc"))
    left = list((out / "runs").glob(".*"))
    assert 2 <= len(done) < 40 and not left, (len(done), left)
    p = _cohort(out, 40)
    stdout, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert f"40 runs planned, {len(done)} already there, {40 - len(done)} run now" in stdout
    assert "\r" not in err


# -------------------------------------------------------------------------------- progress bars


def test_progress_bars_only_where_someone_watches(monkeypatch: pytest.MonkeyPatch) -> None:
    from lvadcore.progress import bar, interactive

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stderr", io.StringIO())  # a log file, a pipe
    assert not interactive() and bar(True, 10) is None
    monkeypatch.setattr(sys, "stderr", Tty())
    assert interactive() and bar(False, 10) is None
    b = bar(True, 10, desc="x")
    assert b is not None and b.total == 10
    b.close()


def test_every_bar_comes_from_the_one_helper() -> None:
    """A tqdm bar made anywhere else would flood a redirected log again."""
    offenders = []
    for path in sorted((ROOT / "python" / "lvadcore").rglob("*.py")):
        if path.name != "progress.py" and re.search(r"\btqdm\b", path.read_text(encoding="utf-8")):
            offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, offenders


# --------------------------------------------------------------------------- train into an old dir


def test_train_refuses_an_earlier_runs_directory(tmp_path: Path) -> None:
    data, out = tmp_path / "data", tmp_path / "out"
    data.mkdir()
    out.mkdir()
    (out / "model.safetensors").write_bytes(b"an earlier model")
    code, _, err = run_cli(["train", "--data", str(data), "--out", str(out), "--no-progress"])
    assert code == 2 and f"'--out': {str(out)!r} holds files of an earlier run" in err
    assert "--resume" in err and "--force" in err
    assert (out / "model.safetensors").read_bytes() == b"an earlier model"
    pytest.importorskip("torch")
    for flag in ("--force", "--resume"):  # past that check: refused for the empty data instead
        code, _, err = run_cli(["train", "--data", str(data), "--out", str(out), "--no-progress", flag])
        assert code == 2 and "runs.parquet" in err and "earlier run" not in err, err
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run_cli(["train", "--data", str(data), "--out", str(empty), "--no-progress"])
    assert code == 2 and "runs.parquet" in err and not list(empty.iterdir())


# -------------------------------------------------------- evaluate: old figures, --config, counts

EVAL = ["evaluate", "--patients", "2", "--scenarios", "postural", "--no-progress", "--threads", "2"]
STUDY_TOML = """\
[test_cohort]
patients = 2
scenarios = ["postural"]

[study]
threads = 2
"""


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The same small evaluation from flags (into a directory an earlier run with other scenarios
    left figures in) and from a study file (without figures)."""
    pytest.importorskip("matplotlib")
    root = tmp_path_factory.mktemp("evaluate")
    flags, toml = root / "flags", root / "toml"
    flags.mkdir()
    for stale in ("fig4.png", "traces_falling_svr.png", "traces_exercise.png"):
        (flags / stale).write_bytes(b"an earlier run's figure")
    (flags / "notes.txt").write_text("mine\n")
    code, _, err = run_cli([*EVAL, "--out", str(flags)])
    assert code == 0, err
    (root / "study.toml").write_text(STUDY_TOML)
    argv = ["evaluate", "--config", str(root / "study.toml"), "--out", str(toml), "--no-progress"]
    code, _, err = run_cli([*argv, "--no-figures"])
    assert code == 0, err
    return flags, toml


def test_evaluate_leaves_no_stale_figures(evaluated: tuple[Path, Path]) -> None:
    flags, _ = evaluated
    # fig4.png is this run's (of its first scenario); the other traces were the earlier run's.
    assert sorted(p.name for p in flags.glob("*.png")) == ["fig4.png", "traces_postural.png"]
    assert (flags / "fig4.png").read_bytes().startswith(b"\x89PNG")
    assert (flags / "notes.txt").read_text() == "mine\n"  # files it does not own are kept


def test_a_study_file_gives_the_same_evaluation_as_the_flags(evaluated: tuple[Path, Path]) -> None:
    flags, toml = evaluated
    a, b = (json.loads((d / "results.json").read_text()) for d in (flags, toml))
    assert a["config"] == b["config"]
    assert a["config"]["cohort"]["n_patients"] == 2 and a["config"]["scenarios"] == ["postural"]
    assert a["table5"] == b["table5"]
    # Table IV to float rounding: the pairs are pooled in the order the runs finish.
    for sc, row in a["table4"].items():
        assert row == pytest.approx(b["table4"][sc], rel=1e-12), sc
    assert not list(toml.glob("*.png"))  # --no-figures


def test_counts_are_integers(evaluated: tuple[Path, Path]) -> None:
    doc = json.loads((evaluated[0] / "results.json").read_text())
    for row in doc["table4"].values():
        assert isinstance(row["n"], int)


def _study(argv: list[str], command: str = "evaluate") -> Any:
    from lvadcore.commands import evaluate, faults
    from lvadcore.commands._common import study_from_args

    args = cli.build_parser().parse_args([command, "--out", "x", *argv])
    return study_from_args(args, (evaluate if command == "evaluate" else faults).PATIENTS)


def test_the_flags_override_the_study_file(tmp_path: Path) -> None:
    f = tmp_path / "study.toml"
    f.write_text(
        "[test_cohort]\npatients = 5\nseed = 77\n[study]\nspread = 0.1\n[protocol]\nt_end = 110.0\n"
        'co_range = [3.5, 6.5]\n[controller]\nupdate = "beat"\n[train_cohort]\nseed = 9\n'
    )
    s = _study(["--config", str(f)])
    assert (s.patients, s.seed, s.spread, s.train_seed) == (5, 77, 0.1, 9)
    assert s.protocol.t_end == 110.0 and s.protocol.co_range == (3.5, 6.5)
    assert s.controller is not None and s.controller.update == "beat"
    s = _study(["--config", str(f), "--patients", "2", "--t-end", "100", "--spread", "0.2"])
    assert (s.patients, s.seed, s.spread) == (2, 77, 0.2)
    assert s.protocol.t_end == 100.0 and s.protocol.co_range == (3.5, 6.5)  # the rest stays the file's
    # faults keeps its own default count where the file sets none; evaluate's is 30.
    f.write_text('[protocol]\ntuning = "paper"\n')
    assert _study(["--config", str(f)], "faults").patients == 20
    assert _study(["--config", str(f)]).patients == 30 and _study([]).protocol.tuning == "clinical"
    assert _study(["--config", str(f)]).protocol.tuning == "paper"


def test_the_reproduce_configuration_reads_as_a_study_file(tmp_path: Path) -> None:
    """`lvadcore reproduce --print-config --full` is a valid study file: the paper's test cohort and
    protocol, and its training seed refused as the test seed."""
    code, toml, err = run_cli(["reproduce", "--print-config", "--full"])
    assert code == 0, err
    f = tmp_path / "full.toml"
    f.write_text(toml)
    s, plain = _study(["--config", str(f)]), _study([])
    assert (s.patients, s.seed, s.scenarios) == (
        30,
        1001,
        ["rising_pvr", "falling_pvr", "rising_svr", "falling_svr", "exercise", "postural"],
    )
    assert s.protocol == plain.protocol and s.train_seed == 1 and plain.train_seed is None
    code, _, err = run_cli(["evaluate", "--config", str(f), "--seed", "1", "--out", str(tmp_path / "o")])
    assert code == 2 and "'seed'" in err and "1" in err


def test_a_bad_study_file_is_refused_naming_the_key(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[test_cohort]\npatiens = 3\n")
    for command in ("evaluate", "faults"):
        code, _, err = run_cli([command, "--config", str(f), "--out", str(tmp_path / "o")])
        assert code == 2 and "'patiens'" in err and "patients" in err
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------- simulate messages


def test_simulate_table_names_the_overrides_and_the_shares() -> None:
    code, out, err = run_cli(["simulate", "--speed", "2800", "--duration", "6", "--set", "e_es_lvf=1.2"])
    assert code == 0, err
    assert out.startswith("default patient with e_es_lvf=1.2 at 2800 rpm")
    assert "Share of beats with suction (LVEDP < 0)" in out and "Share of beats with congestion" in out
    code, out, _ = run_cli(["simulate", "--speed", "2800", "--duration", "6"])
    assert out.startswith("default patient at 2800 rpm")


def test_v_total_refusal_says_the_bound_the_core_uses() -> None:
    """The core states its bound (rust/src/cvs.rs `min_v_total`, rounded up to 0.1 mL): at the bound
    the patient runs, 0.2 mL below it the core refuses it again with the same bound."""
    for patient in (lvadcore.Patient(), lvadcore.Patient(overrides={"vu_sa": 2000.0, "p_thor": -2.0})):
        with pytest.raises(lvadcore.errors.InvalidValueError, match=r">= \d+\.\d mL for this patient") as e:
            lvadcore.simulate(patient.with_overrides(v_total=1500.0), speed=0, duration=0.1)
        assert e.value.field == "v_total" and "vu_*" in str(e.value)
        need = float(re.findall(r">= ([0-9.]+)", str(e.value))[0])
        lvadcore.simulate(patient.with_overrides(v_total=need), speed=0, duration=0.1)
        with pytest.raises(lvadcore.errors.InvalidValueError, match=f">= {need:.1f} mL"):
            lvadcore.simulate(patient.with_overrides(v_total=need - 0.2), speed=0, duration=0.1)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_swallowed_by_the_garbage_collector_is_delivered_again(signum: int) -> None:
    """Raised inside a weakref callback, KeyboardInterrupt (and the SystemExit of SIGTERM) is only
    printed as "Exception ignored" by Python; the command must still stop."""
    import weakref

    class Thing:
        pass

    def callback(ref: object) -> None:
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signal.SIGTERM)

    expected = KeyboardInterrupt if signum == signal.SIGINT else SystemExit
    with pytest.raises(expected):
        with cli.exit_on_sigterm(), cli.redeliver_swallowed_interrupts():
            thing = Thing()
            ref = weakref.ref(thing, callback)
            del thing  # the callback raises; Python swallows it
            for _ in range(2000):  # the signal comes again, and lands here
                time.sleep(0.001)
    assert ref() is None
