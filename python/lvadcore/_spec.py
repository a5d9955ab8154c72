"""Names, units, ranges and order read once from `_core` (the single source is the Rust crate)."""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache

import numpy as np

from lvadcore import _core
from lvadcore.errors import InvalidValueError, UnknownNameError


@dataclass(frozen=True)
class ParamSpec:
    """One named patient parameter as the Rust core defines it."""

    name: str
    unit: str
    nominal: float
    min: float
    max: float
    table1: int
    source: str
    description: str

    def allowed(self) -> str:
        return f"finite, {self.min:g} <= value <= {self.max:g} {self.unit}"


@cache
def param_specs() -> tuple[ParamSpec, ...]:
    return tuple(ParamSpec(**row) for row in _core.parameter_table())


@cache
def param_index() -> dict[str, int]:
    return {s.name: i for i, s in enumerate(param_specs())}


@cache
def preset_names() -> tuple[str, ...]:
    return tuple(_core.preset_names())


@cache
def channel_specs() -> tuple[tuple[str, str], ...]:
    return tuple(_core.channels())


@cache
def beat_specs() -> tuple[tuple[str, str], ...]:
    return tuple(_core.beat_columns())


def close_matches(name: str, known: Iterable[str]) -> list[str]:
    return difflib.get_close_matches(name, list(known), n=3, cutoff=0.6)


def unknown_name(kind: str, name: object, known: Iterable[str]) -> UnknownNameError:
    """An UnknownNameError naming `name` and listing the closest known names."""
    known = list(known)
    name = name if isinstance(name, str) else repr(name)  # difflib compares strings only
    near = close_matches(name, known)
    listing = ", ".join(known) if len(known) <= 20 else f"{len(known)} names, see lvadcore.parameter_table()"
    if near:
        hint = "did you mean " + ", ".join(repr(n) for n in near) + f"? (known: {listing})"
    else:
        hint = f"no close match (known: {listing})"
    allowed = ", ".join(near) if near else listing
    return UnknownNameError(f"unknown {kind} {name!r}; {hint}", field=kind, value=name, allowed=allowed)


def check_choice(field: str, value: object, choices: Iterable[str]) -> None:
    """An InvalidValueError naming `field`, `value` and the choices unless `value` is one of them."""
    choices = tuple(choices)
    if value not in choices:
        raise InvalidValueError(
            f"invalid value for {field!r}: {value!r} (allowed: {', '.join(choices)})",
            field=field,
            value=repr(value),
            allowed=", ".join(choices),
        )


def as_real(field: str, value: object, allowed: str) -> float:
    """`value` as a finite float, or an InvalidValueError naming field, value and what is allowed.

    bool is refused although it is an int: `True` for a pressure is always a mistake.
    """
    if not is_real(value):
        raise InvalidValueError(
            f"invalid value for {field!r}: {value!r} of type {type(value).__name__} "
            f"(allowed: a real number, {allowed})",
            field=field,
            value=repr(value),
            allowed=allowed,
        )
    x = float(value)  # type: ignore[arg-type]  # is_real checked it is an int, float or numpy real
    if not math.isfinite(x):
        raise InvalidValueError(
            f"invalid value for {field!r}: {x} (allowed: {allowed})",
            field=field,
            value=str(x),
            allowed=allowed,
        )
    return x


def is_real(value: object) -> bool:
    """An int, float or numpy real, but not a bool."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_
    )
