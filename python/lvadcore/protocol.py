"""The run timelines (every time configurable) and the `_core` job dicts they make.

    training  pump off 0 .. t_pump_on; constant speed (one of the cohort's speeds) from t_pump_on;
              scenario at t_scenario; end at t_end. No tuning. (CNN training data, paper II-D.)
    paper     pump off 0 .. t_pump_on; constant speed t_pump_on .. t_control, tuned per patient so
              that CO is in co_range L/min and MAP in map_range mmHg (closest to `target` when several
              speeds qualify, nearest to the box and flagged when none does); the controller slot
              from t_control (constant speed until the controller lands; target preload = mean of
              the last 5 beats before it); scenario at t_scenario; end at t_end. (Paper II-E.)

Defaults are the paper's: 25, 50, 70 and 120 s; CO 4-6 L/min, MAP 70-90 mmHg, target (5, 80).

`tuning` chooses how the paper protocol's test patients start (docs/model.md, assumption 23):
`clinical` (the default) tunes among the speeds inside the box those whose preload lies in
`preload_band` (3-15 mmHg), the closest to the target point among them, and admits only patients
that have such a grid speed (`lvadcore.screening` replaces the others by further draws); `paper` is
the printed rule: CO and MAP alone, every draw kept, whatever its preload.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from lvadcore._spec import as_real, unknown_name
from lvadcore.errors import InvalidValueError

ProtocolKind = Literal["training", "paper"]
KINDS: tuple[ProtocolKind, ...] = ("training", "paper")
TuningRule = Literal["clinical", "paper"]
TUNINGS: tuple[TuningRule, ...] = ("clinical", "paper")
#: The clinical tuning's preload band, mmHg: the range the paper's reference [19] keeps preload in.
CLINICAL_BAND = (3.0, 15.0)


@dataclass(frozen=True)
class Protocol:
    """A run timeline; see the module doc. Times in s, CO in L/min, MAP in mmHg, grid_step in rpm."""

    kind: ProtocolKind = "training"
    t_pump_on: float = 25.0
    t_control: float = 50.0
    t_scenario: float = 70.0
    t_end: float = 120.0
    co_range: tuple[float, float] = (4.0, 6.0)
    map_range: tuple[float, float] = (70.0, 90.0)
    target: tuple[float, float] = (5.0, 80.0)
    grid_step: float = 100.0
    dt: float | None = None
    tuning: TuningRule = "clinical"
    preload_band: tuple[float, float] = CLINICAL_BAND

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InvalidValueError(
                f"invalid value for 'protocol': {self.kind!r} (allowed: {', '.join(KINDS)})",
                field="protocol",
                value=repr(self.kind),
                allowed=", ".join(KINDS),
            )
        for name in ("t_pump_on", "t_control", "t_scenario", "t_end", "grid_step"):
            object.__setattr__(self, name, as_real(name, getattr(self, name), "finite, >= 0"))
        if self.grid_step <= 0:
            raise InvalidValueError(
                f"invalid value for 'grid_step': {self.grid_step:g} (allowed: finite, > 0 rpm)",
                "grid_step",
                f"{self.grid_step:g}",
                "> 0 rpm",
            )
        if self.dt is not None:
            dt = as_real("dt", self.dt, "finite, > 0 s")
            if dt <= 0:
                raise InvalidValueError(
                    f"invalid value for 'dt': {dt:g} (allowed: finite, > 0 s)", "dt", f"{dt:g}", "> 0 s"
                )
            object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "co_range", _pair("co_range", self.co_range, "L/min", ordered=True))
        object.__setattr__(self, "map_range", _pair("map_range", self.map_range, "mmHg", ordered=True))
        object.__setattr__(self, "target", _pair("target", self.target, "(CO L/min, MAP mmHg)"))
        if self.tuning not in TUNINGS:
            raise InvalidValueError(
                f"invalid value for 'tuning': {self.tuning!r} (allowed: {', '.join(TUNINGS)})",
                field="tuning",
                value=repr(self.tuning),
                allowed=", ".join(TUNINGS),
            )
        object.__setattr__(
            self, "preload_band", _pair("preload_band", self.preload_band, "mmHg", ordered=True)
        )
        self._order("t_pump_on", 0.0, "0 s")
        if self.kind == "paper":
            # Rust re-checks t_control >= t_pump_on + 5 and t_end > t_control.
            self._order("t_control", self.t_pump_on + 5.0, f"t_pump_on + 5 s = {self.t_pump_on + 5:g} s")
            self._order("t_scenario", self.t_control, f"t_control = {self.t_control:g} s")
        else:
            self._order("t_scenario", self.t_pump_on, f"t_pump_on = {self.t_pump_on:g} s")
        if self.t_end <= self.t_scenario:
            raise InvalidValueError(
                f"invalid value for 't_end': {self.t_end:g} (allowed: > t_scenario = {self.t_scenario:g} s)",
                field="t_end",
                value=f"{self.t_end:g}",
                allowed=f"> t_scenario = {self.t_scenario:g} s",
            )

    def _order(self, name: str, lo: float, what: str) -> None:
        v = getattr(self, name)
        if v < lo:
            raise InvalidValueError(
                f"invalid value for {name!r}: {v:g} (allowed: >= {what})", name, f"{v:g}", f">= {what}"
            )

    @property
    def tuned(self) -> bool:
        return self.kind == "paper"

    def core(self) -> dict[str, Any]:
        """The `protocol` entry of a `_core` tune/protocol job."""
        return {
            "t_pump_on": self.t_pump_on,
            "t_control": self.t_control,
            "t_end": self.t_end,
            "co_range": self.co_range,
            "map_range": self.map_range,
            "target": self.target,
            "grid_step": self.grid_step,
            "preload_band": self.preload_band if self.tuning == "clinical" else None,
        }

    def _base(self, params: list[float], changes: list[Any], shifts: list[Any]) -> dict[str, Any]:
        job: dict[str, Any] = {"params": params, "changes": changes, "shifts": shifts}
        if self.dt is not None:
            job["dt"] = self.dt
        return job

    def program_job(
        self, params: list[float], speed: float, changes: list[Any], shifts: list[Any]
    ) -> dict[str, Any]:
        """A training-protocol run at constant `speed` rpm from t_pump_on."""
        job = self._base(params, changes, shifts)
        job.update(kind="program", segments=[(0.0, 0.0), (self.t_pump_on, float(speed))], duration=self.t_end)
        return job

    def tune_job(self, params: list[float]) -> dict[str, Any]:
        """The speed tuning of one patient (no scenario: tuning ends before t_scenario)."""
        job = self._base(params, [], [])
        job.update(kind="tune", protocol=self.core())
        return job

    def protocol_job(
        self, params: list[float], tuned: float, changes: list[Any], shifts: list[Any]
    ) -> dict[str, Any]:
        """A paper-protocol run at the speed `tuned` found by `tune_job`."""
        job = self._base(params, changes, shifts)
        job.update(kind="protocol", protocol=self.core(), tuned=float(tuned))
        return job

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Protocol:
        if not isinstance(d, Mapping):
            raise InvalidValueError(
                f"invalid value for 'protocol': {d!r} (allowed: a mapping of Protocol fields)",
                "protocol",
                repr(d),
                "a mapping",
            )
        d = dict(d)
        known = [f.name for f in fields(cls)]
        for k in d:
            if k not in known:
                raise unknown_name("protocol field", k, known)
        for k in ("co_range", "map_range", "target", "preload_band"):
            if isinstance(d.get(k), list):
                d[k] = tuple(d[k])
        return cls(**d)


def _pair(name: str, value: object, unit: str, *, ordered: bool = False) -> tuple[float, float]:
    """`value` as two finite floats (low < high when `ordered`), or an InvalidValueError."""
    allowed = f"(low, high) with low < high {unit}" if ordered else f"a pair {unit}"
    try:
        items = () if isinstance(value, str | bytes) else tuple(value)  # type: ignore[arg-type]
    except TypeError:
        items = ()
    if len(items) != 2:
        raise InvalidValueError(
            f"invalid value for {name!r}: {value!r} (allowed: {allowed})", name, repr(value), allowed
        )
    pair = (as_real(name, items[0], allowed), as_real(name, items[1], allowed))
    if ordered and not pair[0] < pair[1]:
        raise InvalidValueError(
            f"invalid value for {name!r}: {pair!r} (allowed: {allowed})", name, repr(pair), allowed
        )
    return pair


__all__ = ["CLINICAL_BAND", "KINDS", "TUNINGS", "Protocol", "ProtocolKind", "TuningRule"]
