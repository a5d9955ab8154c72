"""The shared rule of the enumerated bad-input tables: a case passes when its call raises the expected
typed lvadcore error whose message contains every needle (field, value, what is allowed)."""

from __future__ import annotations

from collections.abc import Callable

from lvadcore.errors import LvadError

# (id, call, expected error class, substrings the message must contain)
Case = tuple[str, Callable[[], object], type[LvadError], list[str]]


def outcome(call: Callable[[], object], error: type[LvadError], needles: list[str]) -> str:
    """'' when `call` raises `error` naming every needle and a field; otherwise what went wrong."""
    try:
        call()
    except LvadError as e:
        message = str(e)
        if not isinstance(e, error):
            return f"raised {type(e).__name__}, expected {error.__name__}: {message}"
        if not e.field:
            return f"{type(e).__name__} without a field: {message}"
        missing = [n for n in needles if n not in message]
        if missing:
            return f"{missing!r} not in {message!r}"
        return ""
    except Exception as e:  # any other exception is the failure being counted
        return f"untyped {type(e).__name__}: {e}"
    return "no error raised"


def ids(cases: list[Case]) -> list[str]:
    seen: set[str] = set()
    for c in cases:
        assert c[0] not in seen, f"duplicate case id {c[0]!r}"
        seen.add(c[0])
    return [c[0] for c in cases]
