"""Typed errors of lvadcore: each names the field, the value and what is allowed."""

from __future__ import annotations


class LvadError(Exception):
    """Base of every lvadcore error."""

    def __init__(self, message: str, field: str = "", value: str = "", allowed: str = "") -> None:
        super().__init__(message)
        self.field = field
        self.value = value
        self.allowed = allowed


class InvalidValueError(LvadError, ValueError):
    """A value is not finite or outside its allowed range."""


class UnknownNameError(LvadError, ValueError):
    """A parameter, preset, channel or scenario name that lvadcore does not know."""


class ShapeError(LvadError, ValueError):
    """An array or list of the wrong length."""


class FormatError(LvadError, ValueError):
    """A configuration, TOML, weights or data file that cannot be read or fails its checks."""


class IneligibleCohortError(LvadError, ValueError):
    """A test cohort whose draws hold too few patients eligible under the clinical tuning."""


class SimulationError(LvadError, RuntimeError):
    """The simulation itself failed (non-finite state, internal error)."""


__all__ = [
    "FormatError",
    "IneligibleCohortError",
    "InvalidValueError",
    "LvadError",
    "ShapeError",
    "SimulationError",
    "UnknownNameError",
]
