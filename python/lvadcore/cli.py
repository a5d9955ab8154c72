"""The `lvadcore` command line: a thin dispatcher over the modules in `lvadcore.commands`."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import Protocol

from lvadcore import __version__
from lvadcore.commands import cohort, estimate, evaluate, params, reproduce, simulate, train
from lvadcore.commands import conformal as conformal_cmd
from lvadcore.commands import ensemble as ensemble_cmd
from lvadcore.commands import faults as faults_cmd
from lvadcore.commands import recalibrate as recalibrate_cmd
from lvadcore.commands import robustness as robustness_cmd
from lvadcore.errors import LvadError, SimulationError


class Command(Protocol):
    NAME: str
    HELP: str

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...
    def run(self, args: argparse.Namespace) -> int: ...


# Each later subcommand (cohort, train, evaluate, reproduce) is one more module in this tuple.
COMMANDS: tuple[Command, ...] = (simulate, params, cohort, train, ensemble_cmd, estimate, evaluate, reproduce)
COMMANDS += (robustness_cmd, conformal_cmd)  # estimator robustness and prediction intervals (issue 7)
COMMANDS += (recalibrate_cmd,)  # affine output recalibration of a CNN file (issue 5)
COMMANDS += (faults_cmd,)  # the fault campaign of the supervised loop (issue 7)

# Exit codes: 2 for bad input (as argparse uses), 1 for a run that failed.
EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lvadcore", description=__doc__)
    parser.add_argument("--version", action="version", version=f"lvadcore {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for cmd in COMMANDS:
        p = sub.add_parser(cmd.NAME, help=cmd.HELP, description=cmd.HELP)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


@contextlib.contextmanager
def exit_on_sigterm() -> Iterator[None]:
    """While inside, SIGTERM (`kill`, a scheduler's stop) raises SystemExit(143) in the main thread,
    so `finally` blocks and context managers run: CV fold workers are terminated and temporary files
    removed, as with Ctrl-C, instead of the process vanishing and its workers training on. Files are
    only ever replaced atomically, so nothing already written is left half-written either way.
    Outside the main thread it does nothing (signal handlers can only be set there)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with exit_on_sigterm():
            code: int = args._run(args)
    except SimulationError as e:
        print(f"lvadcore {args.command}: simulation failed: {e}", file=sys.stderr)
        return EXIT_FAILED
    except LvadError as e:
        print(f"lvadcore {args.command}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        return 0
    return code


if __name__ == "__main__":
    sys.exit(main())
