"""The peers of benchmarks/peers.py: the numpy/scipy implementation of our equations agrees with
lvadcore, and the svZeroDSolver input built from our parameters is accepted and solves the same loop.
Skipped without scipy / svzerod (`pip install 'lvadcore[bench]'`)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import lvadcore
from lvadcore import _core

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from peerlib import svzerod_model
from peerlib.metrics import errors, headline
from peerlib.model_numpy import simulate_ivp

pytest.importorskip("scipy")

NAMES = [r["name"] for r in _core.parameter_table()]
VALUES = dict(zip(NAMES, map(float, _core.preset_values("default")), strict=True))
# Stated tolerances (mmHg): the two integrators differ by ~1e-4 mmHg at these settings.
TOL_MMHG = 0.01


def _ours(values: dict[str, float], speed: float, duration: float) -> lvadcore.SimulationResult:
    patient = lvadcore.Patient.from_preset("default", **{k: values[k] for k in NAMES})
    return lvadcore.simulate(patient, speed, duration)


@pytest.mark.parametrize("speed", [0.0, 2600.0])
def test_solve_ivp_matches_lvadcore(speed: float) -> None:
    duration = 6.0
    ours = _ours(VALUES, speed, duration)
    ref = {c: ours[c] for c in ("p_lv", "p_ao", "q_av", "q_mt")}
    peer = simulate_ivp(VALUES, duration, method="LSODA", rtol=1e-6, atol=1e-6, speed=speed)
    err = errors(peer, ref, VALUES["t_c"], window=3.0)
    assert err["map"] < TOL_MMHG and err["lvedp"] < TOL_MMHG, err
    assert err["p_lv"] < 10 * TOL_MMHG, err
    if speed:
        assert np.max(np.abs(np.asarray(peer["q_p"]) - ours["q_p"])) < 0.01  # L/min


def test_svzerod_accepts_config_and_solves_the_loop() -> None:
    pytest.importorskip("svzerod")
    loop = svzerod_model.peer_params(VALUES)
    duration = 4.0
    cfg = svzerod_model.build_config(loop, 1e-3, duration)
    assert cfg["simulation_parameters"]["number_of_cardiac_cycles"] == 4
    out = svzerod_model.run(cfg)
    assert out["p_lv"].shape == (800,) and np.all(np.isfinite(out["p_lv"]))
    exact = simulate_ivp(loop, duration, method="LSODA", rtol=1e-8, atol=1e-8, rigid_septum=True)
    err = errors(out, exact, VALUES["t_c"], window=2.0)
    # svZeroDSolver's 1 ms generalised-alpha step against the same equations solved tightly.
    assert err["map"] < 0.05 and err["lvedp"] < 0.05, err
    # The near-rigid-septum lvadcore patient is the same loop to within a few hundredths of a mmHg.
    ours = _ours(loop, 0.0, duration)
    h_ours, h_exact = (
        headline({c: ours[c] for c in ("p_lv", "p_ao")}, 1.0, window=2.0),
        headline(exact, 1.0, 200.0, 2.0),
    )
    assert abs(h_ours["map_mmhg"] - h_exact["map_mmhg"]) < 0.05
    assert abs(h_ours["lvedp_mmhg"] - h_exact["lvedp_mmhg"]) < 0.05


def test_peer_params_keep_the_edpvr_value() -> None:
    loop = svzerod_model.peer_params(VALUES)
    for c in ("la", "ra", "lvf", "rvf"):
        v = 100.0
        full = VALUES[f"p0_{c}"] * np.exp(VALUES[f"lambda_{c}"] * (v - VALUES[f"v0_{c}"]))
        mapped = loop[f"p0_{c}"] * np.exp(loop[f"lambda_{c}"] * (v - loop[f"v0_{c}"]))
        assert mapped == pytest.approx(full)
        assert loop[f"v0_{c}"] == VALUES[f"vd_{c}"]
    assert loop["p_thor"] == 0.0
