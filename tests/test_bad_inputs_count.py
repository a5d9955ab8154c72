"""The bad-input campaign in one number: every enumerated case of every bad-input table is tried again
here, and the count of typed errors must equal the count tried (at least 300)."""

from __future__ import annotations

import test_bad_inputs
import test_bad_inputs_api
import test_bad_inputs_cli
import test_bad_inputs_toml
import test_bad_inputs_weights
from bad_inputs_util import outcome

MINIMUM = 300


def test_every_enumerated_bad_input_is_a_typed_error() -> None:
    tried: dict[str, int] = {}
    typed: dict[str, int] = {}
    failures: list[str] = []
    for module in (test_bad_inputs, test_bad_inputs_api, test_bad_inputs_toml, test_bad_inputs_weights):
        name = module.__name__
        tried[name] = len(module.CASES)
        typed[name] = 0
        for case_id, call, error, needles in module.CASES:
            problem = outcome(call, error, needles)
            if problem:
                failures.append(f"{name} [{case_id}]: {problem}")
            else:
                typed[name] += 1
    cli = test_bad_inputs_cli
    tried[cli.__name__] = len(cli.CASES)
    typed[cli.__name__] = 0
    for case in cli.CASES:
        problem = cli.problem(case)
        if problem:
            failures.append(f"{cli.__name__} [{case[0]}]: {problem}")
        else:
            typed[cli.__name__] += 1
    total_tried, total_typed = sum(tried.values()), sum(typed.values())
    print(f"bad inputs tried {total_tried}, typed errors {total_typed}: {tried}")
    assert not failures, "\n".join(failures)
    assert total_typed == total_tried >= MINIMUM
    # Each kind of input has its own table of real size.
    assert min(tried.values()) >= 40, tried


def test_refused_commands_wrote_no_output() -> None:
    out = test_bad_inputs_cli.OUT
    assert not out.exists() or not any(p.is_file() for p in out.rglob("*"))
