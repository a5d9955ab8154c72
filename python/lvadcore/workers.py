"""Worker processes for the batch work that the Rust thread pool does not do: CV folds (`train`)
and run files (`generate`).

`pool(n)` starts `n` spawned processes (no fork: the parent may hold torch or Rust threads). Each
worker watches its parent and exits within a second once the parent is gone, by any means, SIGKILL
included, so a killed command never leaves workers computing unseen. `stop(pool)` ends a pool at
once on an interruption: what has not started is cancelled and the running workers are terminated.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor

#: How often a worker checks that its parent is alive (s).
WATCH_S = 0.5


def pool(workers: int) -> ProcessPoolExecutor:
    """`workers` spawned processes, each exiting once this process is gone (`watch_parent`)."""
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=watch_parent,
        initargs=(os.getpid(),),
    )


def watch_parent(parent: int) -> None:
    """Worker initialiser: exit as soon as the process that started this one is gone."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(WATCH_S)
        os._exit(1)

    threading.Thread(target=watch, name="lvadcore-parent-watch", daemon=True).start()


def stop(executor: ProcessPoolExecutor) -> None:
    """Cancel what has not started and terminate the running workers (their work is lost; what
    they already wrote was written atomically). The processes are taken before `shutdown`, which
    drops the pool's reference to them: terminated afterwards, none would be found, and the
    interpreter's exit would wait for the running work to finish."""
    procs = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.terminate()


__all__ = ["WATCH_S", "pool", "stop", "watch_parent"]
