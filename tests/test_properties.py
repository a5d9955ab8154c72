"""Hypothesis properties over random +/-20 % patients (every Table I parameter of the default preset
times an independent factor in [0.8, 1.2], as cohorts draw them) and random scenarios (Table II's six
and user-style changes and volume shifts): blood volume is conserved, nothing is NaN, the valves pass
flow one way only, and closed-loop speed stays within 1800-4000 rpm from pump-on. Seeded
(derandomised) so CI sees the same examples every run."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import lvadcore
from lvadcore import Patient, _core
from lvadcore.cohort import table1_names
from lvadcore.control import ControllerConfig
from lvadcore.protocol import Protocol
from lvadcore.scenarios import TABLE2, Change, Scenario, Shift, table2
from tiny_cnn import write_tiny_cnn

EXAMPLES = 100
PROPERTY = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
NAMES = [r["name"] for r in _core.parameter_table()]
CH = {n: i for i, (n, _) in enumerate(_core.channels())}
TABLE1 = table1_names()
#: Volume bookkeeping tolerance of the conservation tests (test_result.py, physiology.rs), mL.
VOLUME_TOL = 1e-6
#: Round-off allowed below zero in a valve flow, L/min.
FLOW_TOL = 1e-9
MODEL = str(write_tiny_cnn(Path(tempfile.mkdtemp(prefix="lvad-prop-")) / "tiny.safetensors"))


def _patient(factors: list[float]) -> list[float] | None:
    base = dict(zip(NAMES, _core.preset_values("default"), strict=True))
    for name, f in zip(TABLE1, factors, strict=True):
        base[name] *= f
    values = [base[n] for n in NAMES]
    try:
        _core.validate_params(values)
    except ValueError:
        return None  # a cohort keeps such a patient as failed; no run to check
    return values


patients = (
    st.lists(st.floats(0.8, 1.2), min_size=len(TABLE1), max_size=len(TABLE1))
    .map(_patient)
    .filter(lambda v: v is not None)
)

_tau = st.one_of(st.just(0.0), st.floats(0.5, 10.0))
_changes = st.one_of(
    st.builds(
        Change,
        st.sampled_from(["r_sa", "r_pa", "r_sv", "e_sa"]),
        st.just("factor"),
        st.floats(0.4, 2.0),
        _tau,
    ),
    st.builds(Change, st.just("t_c"), st.just("factor"), st.floats(0.75, 1.33), _tau),
)
_shifts = st.builds(
    Shift,
    st.sampled_from(["sv", "sa", "pu", "outside"]),
    st.sampled_from(["ra", "outside", "la", "sv"]),
    st.floats(1.0, 500.0),
    st.floats(0.5, 10.0),
).filter(lambda s: s.source != s.dest)
user_scenarios = st.builds(
    Scenario,
    st.just("random"),
    st.just(""),
    st.lists(_changes, max_size=3).map(tuple),
    st.lists(_shifts, max_size=2).map(tuple),
)
scenarios = st.one_of(st.sampled_from(TABLE2).map(lambda n: table2()[n]), user_scenarios)


def check_physics(res: dict[str, Any]) -> None:
    assert res["volume_error_max"] < VOLUME_TOL, res["volume_error_max"]
    assert np.isfinite(res["channels"]).all()
    assert np.isfinite(res["beats"]).all()
    for valve in ("q_av", "q_mt"):
        assert res["channels"][CH[valve]].min() >= -FLOW_TOL, valve


@PROPERTY
@given(values=patients, scenario=scenarios, rpm=st.one_of(st.just(0.0), st.floats(1800.0, 4000.0)))
def test_open_loop_physics(values: list[float], scenario: Scenario, rpm: float) -> None:
    proto = Protocol(kind="training", t_pump_on=2.0, t_scenario=5.0, t_end=12.0)
    changes, shifts = scenario.to_specs(dict(zip(NAMES, values, strict=True)), proto.t_scenario)
    res = _core.run_job(proto.program_job(values, rpm, changes, shifts))  # type: ignore[arg-type]
    check_physics(res)
    speed = res["channels"][CH["speed"]]
    assert (speed[: int(proto.t_pump_on * _core.DEFAULT_FS)] == 0).all()


@PROPERTY
@given(values=patients, rpm=st.floats(1800.0, 4000.0), seconds=st.floats(2.0, 8.0))
def test_simulate_api_physics(values: list[float], rpm: float, seconds: float) -> None:
    """The public `simulate` on the same patients: conserved, finite, one-way valves."""
    r = lvadcore.simulate(Patient.from_values(values), speed=rpm, duration=seconds)
    assert r.volume_error_max < VOLUME_TOL
    assert np.isfinite(r.to_pandas().to_numpy()).all()
    assert r.q_av.min() >= -FLOW_TOL and r.q_mt.min() >= -FLOW_TOL


controllers = st.builds(
    ControllerConfig,
    law=st.sampled_from(["ffdl", "cfdl", "pi", "constant"]),
    feedback=st.sampled_from(["measured", "cnn"]),
    model=st.just(MODEL),
    update=st.sampled_from(["sample", "beat"]),
    u_scale=st.one_of(st.just(_core.DEFAULT_U_SCALE), st.floats(1.0, 1000.0)),
)


@PROPERTY
@given(values=patients, scenario=scenarios, tuned=st.floats(2000.0, 3600.0), cfg=controllers)
def test_closed_loop_speed_within_limits(
    values: list[float], scenario: Scenario, tuned: float, cfg: ControllerConfig
) -> None:
    proto = Protocol(kind="paper", t_pump_on=2.0, t_control=8.0, t_scenario=12.0, t_end=24.0)
    changes, shifts = scenario.to_specs(dict(zip(NAMES, values, strict=True)), proto.t_scenario)
    job = proto.protocol_job(values, tuned, changes, shifts)
    job.update(kind="closed_loop", controller=cfg.job())
    res = _core.run_job(job)  # type: ignore[arg-type]
    check_physics(res)
    speed = res["channels"][CH["speed"]]
    on = int(proto.t_pump_on * _core.DEFAULT_FS)
    assert (speed[:on] == 0).all()
    assert speed[on + 1 :].min() >= _core.SPEED_MIN_RPM
    assert speed[on + 1 :].max() <= _core.SPEED_MAX_RPM


def test_strategies_reach_every_kind_of_input() -> None:
    """The generators are not degenerate: distinct patients, both scenario kinds, every law."""
    seen: dict[str, set[Any]] = {"patient": set(), "scenario": set(), "law": set()}

    @settings(max_examples=60, derandomize=True, database=None, deadline=None)
    @given(values=patients, scenario=scenarios, cfg=controllers)
    def collect(values: list[float], scenario: Scenario, cfg: ControllerConfig) -> None:
        seen["patient"].add(tuple(values))
        seen["scenario"].add(scenario.name in TABLE2)
        seen["law"].add(cfg.law)

    collect()
    assert len(seen["patient"]) > 30
    assert seen["scenario"] == {True, False}
    assert seen["law"] == {"ffdl", "cfdl", "pi", "constant"}


@pytest.mark.parametrize("bound", [0.8, 1.2])
def test_extreme_factor_patients_are_valid(bound: float) -> None:
    """The corners of the +/-20 % box: every factor at one bound gives a patient the core accepts."""
    values = _patient([bound] * len(TABLE1))
    assert values is not None
    check_physics(
        _core.run_job(Protocol(t_pump_on=2.0, t_scenario=5.0, t_end=10.0).program_job(values, 2800.0, [], []))
    )  # type: ignore[arg-type]
