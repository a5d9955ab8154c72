"""`simulate`: check the inputs, run the Rust core (GIL released there) and wrap the output."""

from __future__ import annotations

from collections.abc import Sequence
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from lvadcore import _core
from lvadcore._spec import as_real, beat_specs, channel_specs, is_real
from lvadcore.errors import InvalidValueError, ShapeError
from lvadcore.patient import Patient
from lvadcore.result import SimulationResult

_SPEED_ALLOWED = (
    f"0 (pump off) or {_core.SPEED_MIN_RPM:g} <= speed <= {_core.SPEED_MAX_RPM:g} rpm, or a list of "
    "(t_start_s, rpm) segments"
)

Speed = float | Sequence[tuple[float, float]]


def simulate(
    patient: Patient,
    speed: Speed,
    duration: float,
    *,
    dt: float | None = None,
    fs: float = _core.DEFAULT_FS,
    scheme: str = _core.DEFAULT_SCHEME,
) -> SimulationResult:
    """Simulate `patient` for `duration` s with the pump at `speed`.

    `speed` is a constant rpm from t = 0 (0 = pump off, clamped outflow graft) or a list of
    `(t_start_s, rpm)` segments with increasing starts (the pump is off before the first one).
    Any speed other than 0 must lie in [SPEED_MIN_RPM, SPEED_MAX_RPM]; others are refused.
    `dt` is the largest integration step (default `_core.DEFAULT_DT`); the core refines it to an
    integer fraction of the output period 1/fs and to the scheme's stability bound. `scheme` is
    "etd4" (default: exponential RK4, the inertance branches' decay taken exactly), "rk4", "heun"
    or "euler"; docs/model.md compares their accuracy and cost.
    """
    if not isinstance(patient, Patient):
        raise InvalidValueError(
            f"invalid value for 'patient': {patient!r} (allowed: an lvadcore.Patient)",
            field="patient",
            value=repr(patient),
            allowed="an lvadcore.Patient",
        )
    segments = _speed_segments(speed)
    duration_f = as_real("duration", duration, "finite, 0 < duration s")
    dt_f = _core.DEFAULT_DT if dt is None else as_real("dt", dt, "finite, 0 < dt <= 1/fs s")
    fs_f = as_real("fs", fs, "finite, 0 < fs Hz")
    if not isinstance(scheme, str):
        raise InvalidValueError(
            f"invalid value for 'scheme': {scheme!r} (allowed: a scheme name such as 'rk4')",
            field="scheme",
            value=repr(scheme),
            allowed="a scheme name",
        )
    out = _core.simulate(patient.values.tolist(), list(segments), duration_f, dt=dt_f, fs=fs_f, scheme=scheme)

    names = [n for n, _ in channel_specs()]
    data = out["channels"]
    if data.shape[0] != len(names) or out["beats"].shape[1:] != (len(beat_specs()),):
        raise ShapeError(
            f"wrong shape from _core: channels {data.shape}, beats {out['beats'].shape}",
            field="_core.simulate",
            value=str(data.shape),
            allowed=f"({len(names)}, n)",
        )
    data.setflags(write=False)
    channels = MappingProxyType({name: data[i] for i, name in enumerate(names)})
    n = data.shape[1]
    return SimulationResult(
        t=_readonly(np.arange(n, dtype=np.float64) / out["fs"]),
        channels=channels,
        units=MappingProxyType(dict(channel_specs())),
        beat_rows=_readonly(out["beats"]),
        fs=out["fs"],
        h=out["h"],
        duration=duration_f,
        scheme=scheme,
        speed_segments=segments,
        volume_error_max=out["volume_error_max"],
        newton_iters_max=out["newton_iters_max"],
        rhs_evals=out["rhs_evals"],
        final_state=_readonly(np.asarray(out["final_state"], dtype=np.float64)),
        patient=MappingProxyType(patient.to_dict()),
    )


def _speed_segments(speed: object) -> tuple[tuple[float, float], ...]:
    """A constant speed or segments as `((t_start, rpm), ...)`; ranges are checked by the core."""
    if is_real(speed):
        rpm = as_real("speed", speed, _SPEED_ALLOWED)
        # The core refuses these too; checking here lets the message name 'speed' itself.
        if rpm != 0.0 and not _core.SPEED_MIN_RPM <= rpm <= _core.SPEED_MAX_RPM:
            raise InvalidValueError(
                f"invalid value for 'speed': {rpm:g} rpm (allowed: {_SPEED_ALLOWED}; refused, not clamped)",
                field="speed",
                value=f"{rpm:g}",
                allowed=_SPEED_ALLOWED,
            )
        return ((0.0, rpm),)
    if isinstance(speed, str | bytes) or not isinstance(speed, Sequence | np.ndarray):
        raise InvalidValueError(
            f"invalid value for 'speed': {speed!r} (allowed: {_SPEED_ALLOWED})",
            field="speed",
            value=repr(speed),
            allowed=_SPEED_ALLOWED,
        )
    if len(speed) == 0:
        raise ShapeError(
            "wrong shape for 'speed': got 0 segments, expected >= 1 (t_start_s, rpm) segment",
            field="speed",
            value="0",
            allowed=">= 1 segment",
        )
    segments = []
    for i, seg in enumerate(speed):
        if isinstance(seg, str | bytes) or not isinstance(seg, Sequence | np.ndarray) or len(seg) != 2:
            raise ShapeError(
                f"wrong shape for 'speed segment {i}': {seg!r}, expected a (t_start_s, rpm) pair",
                field=f"speed segment {i}",
                value=repr(seg),
                allowed="(t_start_s, rpm)",
            )
        t0 = as_real(f"speed segment {i} start", seg[0], "finite, >= 0 s, increasing")
        rpm = as_real(f"speed segment {i} rpm", seg[1], _SPEED_ALLOWED)
        segments.append((t0, rpm))
    return tuple(segments)


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.setflags(write=False)
    return a
