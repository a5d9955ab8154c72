"""A short, bounded, seeded run of each atheris harness in fuzz/ (the long run is in docs/reliability.md):
no crash, no untyped exception, and both loaded and refused inputs seen."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("atheris")

ROOT = Path(__file__).resolve().parent.parent
RUNS = 2000
HARNESSES = ("fuzz_toml.py", "fuzz_weights.py")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int, str, Path]]:
    """Both harnesses at once, each in its own process: (exit status, output, artifact directory)."""
    procs = {}
    for name in HARNESSES:
        art = tmp_path_factory.mktemp(name.removesuffix(".py"))
        cmd = [
            sys.executable,
            str(ROOT / "fuzz" / name),
            f"-atheris_runs={RUNS}",
            "-seed=1",
            f"-artifact_prefix={art}/",
            "-print_final_stats=1",
        ]
        procs[name] = (subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=art), art)
    out = {}
    for name, (proc, art) in procs.items():
        text, _ = proc.communicate(timeout=240)
        out[name] = (proc.returncode, text.decode(errors="replace"), art)
    return out


@pytest.mark.parametrize("name", HARNESSES)
def test_harness_runs_clean(runs: dict[str, tuple[int, str, Path]], name: str) -> None:
    code, text, art = runs[name]
    tail = text[-3000:]
    assert code == 0, tail
    assert f"Done {RUNS} " in text, tail
    assert not list(art.glob("crash-*")) and not list(art.glob("oom-*")), tail
    line = [x for x in text.splitlines() if "outcomes: " in x][-1].split("outcomes: ", 1)[1]
    outcomes = {k: int(v) for k, v in (item.rsplit(" ", 1) for item in line.split(", "))}
    assert outcomes.pop("inputs") >= RUNS, tail
    assert sum(outcomes.values()) >= RUNS, tail  # every input got an answer from each loader it met
    # Both kinds of answer were reached: files that load and files refused with a typed error.
    assert any(k.endswith("loaded") for k in outcomes), outcomes
    assert any(k.endswith("Error") for k in outcomes), outcomes
