"""The `lvadcore` command line, run as a subprocess like a user would."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REQUIRED_KEYS = (
    "co_l_min",
    "map_mmhg",
    "preload_mmhg",
    "pump_flow_l_min",
    "pump_flow_min_l_min",
    "pump_flow_max_l_min",
    "aortic_valve_flow_l_min",
    "lap_mmhg",
    "rap_mmhg",
    "mpap_mmhg",
)


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "lvadcore.cli", *args], capture_output=True, text=True, timeout=120
    )


@pytest.mark.parametrize("speed", ["2800", "0"])
def test_simulate_json(speed: str) -> None:
    proc = cli("simulate", "--preset", "default", "--speed", speed, "--duration", "10", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)  # exactly one JSON object and nothing else
    assert isinstance(doc, dict)
    for key in REQUIRED_KEYS:
        assert isinstance(doc[key], float) and math.isfinite(doc[key]), key
    assert doc["speed_rpm"] == pytest.approx(float(speed))
    if speed == "0":
        assert doc["pump_flow_l_min"] == 0.0


def test_simulate_scheme_choice() -> None:
    # The default (ETDRK4, 2.5 ms) and classical RK4 at 1 ms agree to the default's accuracy
    # (docs/model.md: <= 0.05 mmHg), and an unknown scheme is refused by argparse.
    out = {}
    for extra in ([], ["--scheme", "rk4", "--dt", "0.001"]):
        proc = cli("simulate", "--speed", "2600", "--duration", "10", "--json", *extra)
        assert proc.returncode == 0, proc.stderr
        out[bool(extra)] = json.loads(proc.stdout)
    for key in REQUIRED_KEYS:
        assert out[True][key] == pytest.approx(out[False][key], abs=0.05), key
    proc = cli("simulate", "--speed", "2600", "--scheme", "midpoint")
    assert proc.returncode == 2 and "invalid choice" in proc.stderr


def test_simulate_table() -> None:
    proc = cli("simulate", "--speed", "3000", "--duration", "8")
    assert proc.returncode == 0, proc.stderr
    assert "Cardiac output" in proc.stdout and "L/min" in proc.stdout


def test_simulate_patient_file_and_set(tmp_path: Path) -> None:
    f = tmp_path / "p.toml"
    f.write_text('preset = "reference-table1"\n[overrides]\nr_sa = 1.2\n')
    proc = cli(
        "simulate",
        "--patient",
        str(f),
        "--set",
        "e_es_lvf=1.5",
        "--speed",
        "3000",
        "--duration",
        "8",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["preset"] == "reference-table1"
    assert doc["overrides"] == {"e_es_lvf": 1.5, "r_sa": 1.2}


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--speed", "1000"], ["speed", "1000", "1800", "4000"]),
        (["--speed", "5000"], ["speed", "5000", "1800", "4000"]),
        (["--speed", "2800", "--duration", "0"], ["duration", "0"]),
        (["--speed", "2800", "--duration", "-3"], ["duration", "-3"]),
        (["--speed", "2800", "--duration", "2"], ["--duration", "2", "beats"]),
        (["--speed", "2800", "--dt", "0.5"], ["dt", "0.5", "0.005"]),
        (["--speed", "2800", "--preset", "nope"], ["preset", "nope", "default"]),
        (["--speed", "2800", "--set", "e_es_lvx=1"], ["e_es_lvx", "e_es_lvf"]),
        (["--speed", "2800", "--set", "e_es_lvf=nan"], ["e_es_lvf", "nan", "20"]),
        (["--speed", "2800", "--set", "e_es_lvf=abc"], ["e_es_lvf", "abc"]),
        (["--speed", "2800", "--set", "e_es_lvf"], ["--set", "NAME=VALUE"]),
        (["--speed", "abc"], ["--speed", "abc"]),
        (["--duration", "10"], ["--speed"]),
        (["--speed", "2800", "--patient", "/nonexistent/p.toml"], ["/nonexistent/p.toml"]),
    ],
)
def test_bad_input_exits_2_without_traceback(args: list[str], needles: list[str]) -> None:
    proc = cli("simulate", *args)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""
    for needle in needles:
        assert needle in proc.stderr, (needle, proc.stderr)


def test_malformed_toml_exits_2(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[overrides\n")
    proc = cli("simulate", "--patient", str(f), "--speed", "2800")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert str(f) in proc.stderr and "TOML" in proc.stderr


def test_params_table() -> None:
    proc = cli("params", "--preset", "reference-lvhf")
    assert proc.returncode == 0, proc.stderr
    assert "e_es_lvf" in proc.stdout and "mmHg/mL" in proc.stdout
    proc = cli("params", "--csv")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0].startswith("name,value,")


def test_help_lists_subcommands() -> None:
    proc = cli("--help")
    assert proc.returncode == 0
    assert "simulate" in proc.stdout and "params" in proc.stdout
