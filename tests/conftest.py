"""Shared fixtures: one short run of the nominal patient, reused by the result tests; and the
xdist groups of the files whose module fixtures are costly."""

from __future__ import annotations

import pytest

import lvadcore
from lvadcore import Patient, SimulationResult

SHORT_S = 12.0


@pytest.fixture(scope="session")
def patient() -> Patient:
    return Patient.from_preset("default")


@pytest.fixture(scope="session")
def result(patient: Patient) -> SimulationResult:
    return lvadcore.simulate(patient, speed=2800, duration=SHORT_S)


# `make test` runs pytest -n 2 --dist loadgroup: each of these files builds costly module fixtures,
# so all its tests go to one worker (an `xdist_group` mark named after the file) and build them once.
# The other files' tests spread over both workers. (xdist reads the marks once collection is done.)
GROUPED = frozenset(
    {
        "test_closed_loop.py",
        "test_dataset.py",
        "test_evaluate.py",
        "test_export.py",
        "test_faults.py",
        "test_fuzz.py",
        "test_reproduce.py",
        "test_robustness.py",
        "test_scenarios.py",
        "test_windows.py",
    }
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in GROUPED:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))
