"""Progress bars, shown only where someone watches: on a terminal or in a notebook, never in a log.

A tqdm bar redraws itself with carriage returns; written to a file (`lvadcore cohort ... 2> log`, a
scheduler's capture) it leaves thousands of partial lines. Every bar of lvadcore comes from `bar`,
which gives None (no bar, as with `progress=False`) when stderr is neither a terminal nor a Jupyter
kernel's output.
"""

from __future__ import annotations

import sys
from typing import Any


def interactive() -> bool:
    """Whether a person can see a bar: stderr is a terminal, or this is a Jupyter kernel (whose
    stderr is not a terminal, but whose notebook shows tqdm's widget without carriage returns)."""
    stream = sys.stderr
    try:
        if stream is not None and stream.isatty():
            return True
    except (AttributeError, ValueError):  # a replaced stderr without isatty, or a closed one
        pass
    shell = getattr(sys.modules.get("IPython"), "get_ipython", lambda: None)()
    return type(shell).__name__ == "ZMQInteractiveShell"


def bar(progress: bool, total: int, **options: Any) -> Any:
    """A tqdm bar of `total` steps (tqdm's `options`), or None when `progress` is off or nobody sees
    it (`interactive`). Callers treat None as "no bar"."""
    if not progress or not interactive():
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, dynamic_ncols=True, **options)


def grow(bar: Any, n: int) -> None:
    """Add `n` units to a bar's total (work that is known only once a stage has run); no bar, no-op."""
    if bar is not None and n:
        bar.total = (bar.total or 0) + n
        bar.refresh()


__all__ = ["bar", "grow", "interactive"]
