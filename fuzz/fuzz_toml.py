"""Atheris fuzz harness for the TOML loaders: `Patient.from_toml`, `scenarios.load_toml` and
`reproduce_config.load`, each reading a file written from the fuzz input.

The rule checked: every input either loads or raises a typed bad-input error (an `lvadcore.errors`
class that is also a `ValueError`); anything else (another exception, a `SimulationError`, a crash)
is a finding and atheris stops with the input saved.

Inputs are raw bytes, or one of the valid seed documents below edited at fuzz-chosen places with
fuzz text or TOML-ish tokens, so that most inputs get past the parser into the checks.

Short run (what tests/test_fuzz.py does in CI):

    .venv/bin/python fuzz/fuzz_toml.py -atheris_runs=2000 -seed=1

Longer run (documented in docs/reliability.md; a corpus directory keeps what it learned):

    mkdir -p fuzz/corpus/toml
    .venv/bin/python fuzz/fuzz_toml.py -max_total_time=1800 -artifact_prefix=fuzz/ fuzz/corpus/toml
"""

from __future__ import annotations

import atexit
import os
import sys
import tempfile
from collections import Counter
from pathlib import Path

import atheris

try:  # imported before instrumentation: torch is large and not under test here
    import torch  # noqa: F401
except ImportError:
    pass

with atheris.instrument_imports(include=["lvadcore"]):
    from lvadcore import Patient, reproduce_config
    from lvadcore import scenarios as sc
    from lvadcore.errors import LvadError, SimulationError

PATIENT = """preset = "default"
e_es_lvf = 1.2

[overrides]
r_sa = 1.1
t_c = 0.8
"""
SCENARIO = """[[scenario]]
name = "vasodilation"
description = "text"
[[scenario.change]]
param = "r_sa"
value_dyn = 800
tau = 10
delay = 0
[[scenario.shift]]
from = "sv"
to = "ra"
volume_ml = 300
tau = 10
[[scenario.heart_rate]]
factor = 1.25
tau = 5
"""
SEEDS = (PATIENT, SCENARIO, reproduce_config.to_toml(reproduce_config.defaults()))
TOKENS = (
    "=",
    "[",
    "]",
    "[[",
    "]]",
    '"',
    "'",
    ",",
    "\n",
    ".",
    "nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "1e9",
    "1e400",
    "true",
    "false",
    "[]",
    "{}",
    "{a = 1}",
    "1979-05-27",
    "[[scenario]]",
    "[overrides]",
    "[study]",
    "[controller.settings]",
    "r_sa",
    "t_c",
    "v_total",
    "preset",
    "name",
    "param",
    "factor",
    "value",
    "delta",
    "bpm",
    "from",
    "to",
    "outside",
    "volume_ml",
    "tau",
    "delay",
    "law",
    "ffdl",
    "phi1",
    "seed",
    "folds",
    "\x00",
    "\xe9",
    "\ufeff",
)
LOADERS = (Patient.from_toml, sc.load_toml, reproduce_config.load)
NAMES = ("patient", "scenario", "reproduce")
PATH = Path(tempfile.mkdtemp(prefix="lvadcore-fuzz-toml-")) / "input.toml"
STATS: Counter[str] = Counter()


def document(fdp: atheris.FuzzedDataProvider) -> bytes:
    mode = fdp.ConsumeIntInRange(0, 2)
    if mode == 0:
        return fdp.ConsumeBytes(fdp.remaining_bytes())
    text = SEEDS[fdp.ConsumeIntInRange(0, len(SEEDS) - 1)]
    for _ in range(fdp.ConsumeIntInRange(1, 6)):
        pos = fdp.ConsumeIntInRange(0, len(text))
        cut = fdp.ConsumeIntInRange(0, 24)
        if mode == 1:
            new = fdp.ConsumeUnicodeNoSurrogates(fdp.ConsumeIntInRange(0, 16))
        else:
            new = fdp.PickValueInList(list(TOKENS))
        text = text[:pos] + new + text[pos + cut :]
    return text.encode("utf-8")


def TestOneInput(data: bytes) -> None:  # the name atheris looks for
    STATS["inputs"] += 1
    if STATS["inputs"] % 20000 == 0:  # libFuzzer's -max_total_time exits without atexit handlers
        _report()
    fdp = atheris.FuzzedDataProvider(data)
    which = fdp.ConsumeIntInRange(0, len(LOADERS) - 1)
    PATH.write_bytes(document(fdp))
    try:
        LOADERS[which](PATH)
    except SimulationError:
        raise  # a loader has no simulation to fail: this is a finding
    except LvadError as e:
        if not isinstance(e, ValueError) or not e.field:
            raise
        STATS[f"{NAMES[which]} {type(e).__name__}"] += 1
        return
    STATS[f"{NAMES[which]} loaded"] += 1


def _report() -> None:
    if STATS:
        print(
            "fuzz_toml outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(STATS.items())), file=sys.stderr
        )


if __name__ == "__main__":
    atexit.register(_report)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    atheris.Setup(sys.argv, TestOneInput)
    atheris.Fuzz()
