"""The patient: a named preset plus validated parameter overrides, in the canonical order of `_core`."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from lvadcore import _core
from lvadcore._spec import (
    ParamSpec,
    as_real,
    close_matches,
    param_index,
    param_specs,
    preset_names,
    unknown_name,
)
from lvadcore.errors import FormatError, InvalidValueError, ShapeError

if TYPE_CHECKING:
    import pandas as pd

_DICT_KEYS = ("preset", "overrides")


@dataclass(frozen=True)
class Patient:
    """A patient: `preset` (a name from `lvadcore.presets()`) and `overrides` {parameter name: value}.

    Construction validates everything: unknown names raise `UnknownNameError`, non-numbers, NaN, inf
    and values outside the parameter's range raise `InvalidValueError`. Instances are immutable;
    `with_overrides` returns a new one.
    """

    preset: str = "default"
    overrides: Mapping[str, float] = field(default_factory=dict)
    _values: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.preset, str):
            raise InvalidValueError(
                f"invalid value for 'preset': {self.preset!r} (allowed: a preset name, one of "
                f"{', '.join(preset_names())})",
                field="preset",
                value=repr(self.preset),
                allowed=", ".join(preset_names()),
            )
        if self.preset not in preset_names():
            raise unknown_name("preset", self.preset, preset_names())
        if not isinstance(self.overrides, Mapping):
            raise InvalidValueError(
                f"invalid value for 'overrides': {self.overrides!r} (allowed: a mapping of parameter "
                "name to value)",
                field="overrides",
                value=repr(self.overrides),
                allowed="a mapping of parameter name to value",
            )
        index = param_index()
        specs = param_specs()
        values = np.array(_core.preset_values(self.preset), dtype=np.float64)
        clean: dict[str, float] = {}
        for name, raw in self.overrides.items():
            if not isinstance(name, str) or name not in index:
                raise unknown_name("parameter", str(name), index)
            clean[name] = _check_value(specs[index[name]], raw)
        ordered = {name: clean[name] for name in sorted(clean, key=index.__getitem__)}
        for name, x in ordered.items():
            values[index[name]] = x
        # Cross-parameter checks live in Rust; this also re-checks every range.
        _core.validate_params(values.tolist())
        values.setflags(write=False)
        object.__setattr__(self, "overrides", MappingProxyType(ordered))
        object.__setattr__(self, "_values", values)

    def __hash__(self) -> int:
        return hash((self.preset, tuple(self.overrides.items())))

    def __reduce__(self) -> tuple[type[Patient], tuple[str, dict[str, float]]]:
        # mappingproxy does not pickle; rebuilding through __init__ also re-validates.
        return (Patient, (self.preset, dict(self.overrides)))

    # -- constructors -------------------------------------------------------------------------

    @classmethod
    def from_preset(cls, name: str = "default", **overrides: float) -> Patient:
        """The preset `name` with keyword overrides, e.g. `Patient.from_preset(e_es_lvf=0.71)`."""
        return cls(name, overrides)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Patient:
        """From `{"preset": ..., "overrides": {...}}` or a flat `{"preset": ..., name: value, ...}`.

        Both forms may be mixed; a name given twice is an error. `preset` defaults to "default".
        """
        if not isinstance(d, Mapping):
            raise InvalidValueError(
                f"invalid value for 'patient': {d!r} (allowed: a mapping with 'preset' and 'overrides' "
                "or parameter names)",
                field="patient",
                value=repr(d),
                allowed="a mapping",
            )
        preset = d.get("preset", "default")
        nested = d.get("overrides", {})
        if not isinstance(nested, Mapping):
            raise InvalidValueError(
                f"invalid value for 'overrides': {nested!r} (allowed: a table/mapping of parameter name "
                "to value)",
                field="overrides",
                value=repr(nested),
                allowed="a mapping of parameter name to value",
            )
        flat = {k: v for k, v in d.items() if k not in _DICT_KEYS}
        index = param_index()
        for key in flat:
            # A misspelt 'preset' or 'overrides' would otherwise be read as a parameter name, and
            # suggest parameters ("overides": did you mean none) instead of the key.
            if key not in index and close_matches(str(key), _DICT_KEYS):
                raise unknown_name("key", key, [*_DICT_KEYS, *index])
        both = sorted(set(flat) & set(nested))
        if both:
            raise InvalidValueError(
                f"invalid value for {both[0]!r}: {flat[both[0]]!r} given both flat and under 'overrides' "
                "(allowed: given once, flat or under 'overrides')",
                field=both[0],
                value=repr(flat[both[0]]),
                allowed="given once",
            )
        return cls(preset, {**nested, **flat})

    @classmethod
    def from_toml(cls, path: str | PathLike[str]) -> Patient:
        """From a TOML file with the layout of `from_dict` (top-level `preset`, `[overrides]`)."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise FormatError(
                f"cannot read patient file {str(p)!r}: {e}", field=str(p), allowed=str(e)
            ) from e
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise FormatError(
                f"malformed TOML in {str(p)!r}: {e}", field=str(p), value="", allowed=f"valid TOML ({e})"
            ) from e
        return cls.from_dict(data)

    @classmethod
    def from_values(cls, values: Sequence[float] | NDArray[np.float64], preset: str = "default") -> Patient:
        """From a full vector in canonical order; overrides are the entries that differ from `preset`."""
        n = len(param_specs())
        arr = np.asarray(values)
        if arr.shape != (n,):
            raise ShapeError(
                f"wrong shape for 'values': got {arr.shape}, expected ({n},) in canonical order",
                field="values",
                value=str(arr.shape),
                allowed=f"({n},)",
            )
        base = cls(preset)
        overrides = {s.name: arr[i].item() for i, s in enumerate(param_specs()) if arr[i] != base._values[i]}
        return cls(preset, overrides)

    # -- access -------------------------------------------------------------------------------

    @property
    def values(self) -> NDArray[np.float64]:
        """All parameter values in canonical order (read-only array)."""
        return self._values

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in param_specs())

    def get(self, name: str) -> float:
        """The value of parameter `name`."""
        index = param_index()
        if name not in index:
            raise unknown_name("parameter", name, index)
        return float(self._values[index[name]])

    def with_overrides(self, **overrides: float) -> Patient:
        """A new patient with these overrides added to (or replacing) the current ones."""
        return Patient(self.preset, {**self.overrides, **overrides})

    def to_dict(self) -> dict[str, Any]:
        """`{"preset": ..., "overrides": {...}}`; `Patient.from_dict` reads it back."""
        return {"preset": self.preset, "overrides": dict(self.overrides)}

    def parameter_table(self) -> pd.DataFrame:
        """Every parameter with this patient's value, unit, nominal, range and source, by name."""
        df = parameter_table()
        df.insert(0, "value", self._values.copy())
        df.insert(2, "overridden", [name in self.overrides for name in df.index])
        return df


def parameter_table() -> pd.DataFrame:
    """The parameter definitions of the Rust core (name, unit, nominal, min, max, Table I no., source)."""
    import pandas as pd  # imported here: pandas costs more start-up time than everything else

    rows = [vars(s) for s in param_specs()]
    return pd.DataFrame(rows).set_index("name")


def presets() -> tuple[str, ...]:
    """The preset names known to the Rust core."""
    return preset_names()


def _check_value(spec: ParamSpec, raw: object) -> float:
    allowed = spec.allowed()
    x = as_real(spec.name, raw, allowed)
    if not spec.min <= x <= spec.max:
        raise InvalidValueError(
            f"invalid value for {spec.name!r}: {x:g} (allowed: {allowed})",
            field=spec.name,
            value=f"{x:g}",
            allowed=allowed,
        )
    return x
