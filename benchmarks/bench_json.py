"""The `--json FILE|-` output every benchmark script shares."""

from __future__ import annotations

import json
from typing import Any


def emit(target: str | None, doc: Any) -> bool:
    """Write `doc` as JSON to the file `target`, or to stdout when it is "-". Returns True when the
    JSON went to stdout (the caller then prints nothing else), False otherwise (also without target)."""
    if not target:
        return False
    text = json.dumps(doc, indent=1)
    if target == "-":
        print(text)
        return True
    with open(target, "w") as f:
        f.write(text)
    return False
