"""The `lvadcore` command line: a thin dispatcher over the modules in `lvadcore.commands`."""

from __future__ import annotations

import _thread
import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

from lvadcore import __version__
from lvadcore.commands import cohort, estimate, evaluate, params, reproduce, simulate, train
from lvadcore.commands import conformal as conformal_cmd
from lvadcore.commands import ensemble as ensemble_cmd
from lvadcore.commands import export_firmware as export_firmware_cmd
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
COMMANDS += (export_firmware_cmd,)  # the CNN as const arrays for the embedded runtime (issue 40)

# Exit codes: 2 for bad input (as argparse uses), 1 for a run that failed, 130 for Ctrl-C (128 + SIGINT,
# as shells report it).
EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130

# Commands that keep what they finished and pick up from there when run again.
RESUMABLE = frozenset({"cohort", "reproduce"})


class SubcommandParser(argparse.ArgumentParser):
    """A subcommand's parser that refuses arguments it does not know itself, so the error shows this
    subcommand's usage: left to the top-level parser, `lvadcore evaluate --bogus` printed the
    top-level usage, which names no option of evaluate."""

    def parse_known_args(  # type: ignore[override]  # same signature; typeshed overloads it
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        ns, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return ns, extras


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lvadcore", description=__doc__)
    parser.add_argument("--version", action="version", version=f"lvadcore {__version__}")
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=SubcommandParser
    )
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


@contextlib.contextmanager
def redeliver_swallowed_interrupts() -> Iterator[None]:
    """While inside, a Ctrl-C (or SIGTERM, see `exit_on_sigterm`) that Python swallowed is delivered
    again. Ctrl-C raises KeyboardInterrupt wherever the main thread is; inside a weakref callback or
    a `__del__` (the garbage collector runs them at any time) Python only prints "Exception ignored
    ... KeyboardInterrupt" and goes on, and the command ran to its end (seen about once in six
    Ctrl-Cs of a cohort). The unraisable hook raises the signal again in the main thread instead."""
    previous = sys.unraisablehook

    def again(signum: int) -> None:
        # From another thread, a moment later: tripped at once, the handler would raise inside this
        # hook or the callback, and be swallowed too. (Should it land in another callback, this
        # hook runs again.)
        timer = threading.Timer(0.02, _thread.interrupt_main, args=(signum,))
        timer.daemon = True
        timer.start()

    def hook(unraisable: Any) -> None:
        exc = unraisable.exc_value
        if isinstance(exc, KeyboardInterrupt):
            again(signal.SIGINT)
        elif isinstance(exc, SystemExit) and exc.code == 128 + signal.SIGTERM:
            again(signal.SIGTERM)
        else:
            previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous


def interrupted(args: argparse.Namespace) -> str:
    """The one line printed on Ctrl-C: what a rerun does. Files are only ever replaced whole, so
    nothing is left half-written either way."""
    if args.command in RESUMABLE or getattr(args, "resume", False):
        return "interrupted; rerun the same command to resume"
    if args.command == "train":
        return "interrupted; rerun it with --force to start again (with --resume, finished folds are kept)"
    return "interrupted; nothing was left half-written, rerun the same command to start again"


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with exit_on_sigterm(), redeliver_swallowed_interrupts():
            code: int = args._run(args)
    except KeyboardInterrupt:
        print(f"lvadcore {args.command}: {interrupted(args)}", file=sys.stderr)
        return EXIT_INTERRUPTED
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
