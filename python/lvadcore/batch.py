"""Streaming results of a Rust batch (`_core.BatchRunner`) as jobs finish, for progress bars and
per-run writes; the rest is cancelled when the consumer stops (an interrupt or an error)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

from lvadcore import _core

# How often the main thread looks for finished jobs while Rust runs them (GIL released).
POLL_S = 0.02
#: Results that may wait for the consumer before the Rust workers pause (`BatchRunner(backlog=)`):
#: a consumer slower than the runs, one writing a file per run, then holds at most this many plus
#: one per thread (3.5 MB each for a 120 s run), where without a limit a 2400-run cohort written by
#: this process peaked at 10 GB.
BACKLOG = 32


def stream(
    jobs: list[dict[str, Any]], threads: int | None, bar: Any = None
) -> Iterator[tuple[int, Any, Any]]:
    """`(index, result | None, error | None)` as jobs finish; `threads` None or 0 = every core."""
    if not jobs:
        return
    runner = _core.BatchRunner(jobs, threads=threads or 0, backlog=BACKLOG)  # type: ignore[arg-type]
    try:
        seen = 0
        while seen < runner.total:
            items = runner.poll()
            if not items:
                if runner.finished():
                    items = runner.poll()
                    if not items:
                        break
                else:
                    time.sleep(POLL_S)
                    continue
            for item in items:
                seen += 1
                if bar is not None:
                    bar.update(1)
                yield item
    finally:
        runner.cancel()
        runner.join()


__all__ = ["BACKLOG", "POLL_S", "stream"]
