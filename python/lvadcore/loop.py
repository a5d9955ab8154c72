"""The closed loop on one patient in one scenario, with any controller: `lvadcore.run`.

    res = lvadcore.run(Patient(), "falling_svr")                       # FFDL-MFAC fed by the CNN
    res = lvadcore.run(Patient(), "exercise", controller=MyLaw(), feedback="measured")
    res.beats, res.speed, res.estimates, res.events, res.to_pandas(), res.to_xarray(), res.plot()

A run follows the paper protocol (`lvadcore.protocol.Protocol`, kind "paper": pump off until 25 s,
a constant speed tuned to the CO/MAP box under the `clinical` rule until 50 s, the controller from
50 s, the scenario at 70 s, the end at 120 s) inside the Rust core, with the safety supervisor
(fallback, speed limits 1800-4000 rpm, slew limit) between the controller and the pump. The
controller is

* a `ControllerConfig` (FFDL-MFAC with the paper's settings by default, CFDL-MFAC, PI, constant), or
* a **user-written controller**: an object with `step(t, preload, target, speed) -> rpm` (and, if it
  wants them, `reset(speed, preload)` at hand-over and after a fallback), or a plain function of
  those four arguments. It is called once per beat with the beat's preload (the measured LVEDP, or
  the CNN estimate at the pump-flow peak with `feedback="cnn"`), the target (the mean of the last 5
  values before the controller started), the speed in force (rpm) and the time (s), and returns
  the next speed command (rpm). It runs in the same Rust loop as the built-in laws (the core takes
  Python's GIL once per beat), so `lvadcore.evaluate.evaluate(controller=...)` compares it with FFDL-MFAC on
  the same cohort. An exception inside it ends the run with that exception; a non-finite return
  holds the speed.

The result is frozen: the 200 Hz channels, the per-beat table (with the hazard flags), the CNN's
estimates, the supervisor's mode changes and the events after t_control.
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from lvadcore import _core
from lvadcore._spec import beat_specs, param_specs
from lvadcore.control import ControllerConfig, FeedbackSource
from lvadcore.errors import InvalidValueError
from lvadcore.patient import Patient
from lvadcore.protocol import Protocol as RunProtocol
from lvadcore.result import CONGESTION_ABOVE_MMHG, SUCTION_BELOW_MMHG, inlet_suction
from lvadcore.scenarios import Interpretation, Scenario, select

if TYPE_CHECKING:
    import pandas as pd
    import xarray as xr
    from matplotlib.figure import Figure


class BeatController(Protocol):
    """What a user-written controller provides (`reset` is optional)."""

    def step(self, t: float, preload: float, target: float, speed: float) -> float: ...


class _Law:
    """The object the Rust loop calls (`step`, `reset`): a user controller or function, with the
    first exception it raised kept for `run` / `evaluate` to raise or record."""

    def __init__(self, controller: Any) -> None:
        step = getattr(controller, "step", None)
        if callable(step):
            self._step: Callable[..., Any] = step
            reset = getattr(controller, "reset", None)
            self._reset: Callable[..., Any] | None = reset if callable(reset) else None
        elif callable(controller):
            self._step, self._reset = controller, None
        else:
            raise InvalidValueError(
                f"invalid value for 'controller': {controller!r} (allowed: a ControllerConfig, an object "
                "with step(t, preload, target, speed), or a function of those four arguments)",
                "controller",
                repr(controller),
                "a ControllerConfig, an object with step(), or a function",
            )
        self.controller = controller
        self.error: BaseException | None = None
        self.calls = 0

    def step(self, t: float, preload: float, target: float, speed: float) -> float:
        if self.error is not None:
            return math.nan
        self.calls += 1
        try:
            return float(self._step(t, preload, target, speed))
        except BaseException as e:  # kept and raised after the run; the loop holds the speed
            self.error = e
            return math.nan

    def reset(self, speed: float, preload: float) -> None:
        if self._reset is None or self.error is not None:
            return
        try:
            self._reset(speed, preload)
        except BaseException as e:
            self.error = e


def as_law(controller: Any) -> _Law:
    """The Rust loop's view of a user controller (checked: it has `step` or is callable)."""
    return controller if isinstance(controller, _Law) else _Law(controller)


def per_run_config(controller: Any) -> ControllerConfig:
    """The `ControllerConfig` of `evaluate`'s `controller=`: a ControllerConfig as it is, None for
    FFDL-MFAC, a class or a function without arguments that makes a user controller (called once per
    run, so that runs share no state), or a function of (t, preload, target, speed), which has none."""
    if controller is None:
        return ControllerConfig()
    if isinstance(controller, ControllerConfig):
        return controller
    if inspect.isclass(controller):
        return ControllerConfig(law="custom", factory=controller)
    if callable(controller) and not callable(getattr(controller, "step", None)):
        try:
            params = inspect.signature(controller).parameters.values()
            kinds = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
            required = [p for p in params if p.default is p.empty and p.kind in kinds]
        except (TypeError, ValueError):
            required = []
        if len(required) == 4:
            return ControllerConfig(law="custom", factory=lambda: controller)
        return ControllerConfig(law="custom", factory=controller)
    raise InvalidValueError(
        f"invalid value for 'controller': {controller!r} (allowed: a ControllerConfig, a controller class or "
        "a function making one: each run needs a fresh controller, so an instance is not shared)",
        "controller",
        repr(controller),
        "a ControllerConfig, a class, or a function",
    )


def controller_config(
    controller: Any, feedback: FeedbackSource, model: str | Path | None
) -> ControllerConfig:
    """`controller` (a ControllerConfig, a user controller or a factory of them, or None for the
    paper's FFDL-MFAC) with `feedback` and, for the CNN, `model` (default: the shipped CNN)."""
    from lvadcore.export import DEFAULT_MODEL

    path = None if feedback == "measured" else str(model if model is not None else DEFAULT_MODEL)
    if controller is None:
        cfg = ControllerConfig()
    elif isinstance(controller, ControllerConfig):
        cfg = controller
    elif inspect.isclass(controller):
        cfg = ControllerConfig(law="custom", factory=controller)
    else:
        law = as_law(controller)
        cfg = ControllerConfig(law="custom", factory=lambda: law)
    return cfg.with_(feedback=feedback, model=path)


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """One closed-loop run (see the module doc). Arrays are read-only; `beats` and `estimates` are
    fresh DataFrames on each access."""

    patient: Mapping[str, float]
    scenario: str
    controller: str
    feedback: str
    protocol: RunProtocol
    tuned_speed: float
    target_preload: float
    fs: float
    t: NDArray[np.float64]
    channels: Mapping[str, NDArray[np.float64]]
    beat_rows: NDArray[np.float64]
    estimate_rows: NDArray[np.float64]
    mode_rows: NDArray[np.float64]
    seconds: float
    controller_calls: int

    def __repr__(self) -> str:
        e = self.events
        return (
            f"ClosedLoopResult({self.scenario}, {self.controller} fed by {self.feedback}, "
            f"{self.t[-1] + 1 / self.fs:g} s at {self.fs:g} Hz, {len(self.beat_rows)} beats, "
            f"tuned {self.tuned_speed:.0f} rpm, target {self.target_preload:.2f} mmHg, "
            f"suction/congestion beats {e['suction_beats']}/{e['congestion_beats']})"
        )

    @property
    def speed(self) -> NDArray[np.float64]:
        """Pump speed at 200 Hz, rpm."""
        return self.channels["speed"]

    @property
    def beats(self) -> pd.DataFrame:
        """One row per complete beat (`_core.beat_columns()`), with the hazard flags `suction`
        (preload < 0 mmHg), `congestion` (> 20 mmHg) and `inlet_suction` (the pump's inlet suction
        active for at least `_core.INLET_SUCTION_MIN_S`)."""
        import pandas as pd

        df = pd.DataFrame(self.beat_rows.copy(), columns=[c for c, _ in beat_specs()])
        df["index"] = df["index"].astype(np.int64)
        df["suction"] = df["preload"] < SUCTION_BELOW_MMHG
        df["congestion"] = df["preload"] > CONGESTION_ABOVE_MMHG
        df["inlet_suction"] = inlet_suction(df["inlet_suction_s"])
        return df

    @property
    def estimates(self) -> pd.DataFrame:
        """The CNN's estimates (feedback "cnn"): t_peak, t_onset, estimate and the measured preload of
        the same beat, mmHg."""
        import pandas as pd

        return pd.DataFrame(self.estimate_rows.copy(), columns=["t_peak", "t_onset", "estimate", "measured"])

    @property
    def modes(self) -> list[dict[str, Any]]:
        """The supervisor's mode changes: time, mode ("control" / "fallback") and cause."""
        causes = dict(_core.mode_causes())
        return [
            {"t": float(t), "mode": "fallback" if fb else "control", "cause": causes.get(int(c), str(int(c)))}
            for t, fb, c in self.mode_rows
        ]

    @property
    def events(self) -> dict[str, int]:
        """Counts over the beats that begin at or after t_control: suction, congestion and inlet
        suction beats, the beats, and the supervisor's fallbacks."""
        names = [c for c, _ in beat_specs()]
        rows = self.beat_rows[self.beat_rows[:, names.index("t_onset")] >= self.protocol.t_control]
        pre = rows[:, names.index("preload")]
        inlet = inlet_suction(rows[:, names.index("inlet_suction_s")])
        return {
            "beats": len(rows),
            "suction_beats": int((pre < SUCTION_BELOW_MMHG).sum()),
            "congestion_beats": int((pre > CONGESTION_ABOVE_MMHG).sum()),
            "inlet_suction_beats": int(inlet.sum()),
            "fallbacks": int((self.mode_rows[:, 1] > 0).sum()) if len(self.mode_rows) else 0,
        }

    def summary(self) -> dict[str, float]:
        """The events with the tracking error (mean |preload - target| over the last 10 s), the
        speed range after t_control and the tuned start."""
        names = [c for c, _ in beat_specs()]
        t_on, pre = self.beat_rows[:, names.index("t_onset")], self.beat_rows[:, names.index("preload")]
        last = t_on >= self.t[-1] - 10.0
        s_on = self.speed[math.ceil(self.protocol.t_control * self.fs) :]
        out: dict[str, float] = {k: float(v) for k, v in self.events.items()}
        out.update(
            tuned_speed=self.tuned_speed,
            target_preload=self.target_preload,
            tracking_error=float(np.mean(np.abs(pre[last] - self.target_preload)))
            if last.any()
            else math.nan,
            speed_min=float(s_on.min()) if s_on.size else math.nan,
            speed_max=float(s_on.max()) if s_on.size else math.nan,
        )
        return out

    def to_pandas(self) -> pd.DataFrame:
        """The 200 Hz channels as a DataFrame indexed by `t` (s)."""
        import pandas as pd

        df = pd.DataFrame({name: arr.copy() for name, arr in self.channels.items()})
        df.index = pd.Index(self.t.copy(), name="t")
        return df

    def to_xarray(self) -> xr.Dataset:
        """The channels (dimension `t`) and the beat table (dimension `beat`) as one xarray Dataset,
        with units and the run's settings as attributes (needs xarray)."""
        import xarray as xr

        units = dict(_core.channels())
        data: dict[str, Any] = {
            n: ("t", a.copy(), {"units": units.get(n, "")}) for n, a in self.channels.items()
        }
        for (n, u), col in zip(beat_specs(), self.beat_rows.T, strict=True):
            data[f"beat_{n}"] = ("beat", col.copy(), {"units": u})
        attrs = {
            "scenario": self.scenario,
            "controller": self.controller,
            "feedback": self.feedback,
            "tuned_speed_rpm": self.tuned_speed,
            "target_preload_mmhg": self.target_preload,
            "t_control_s": self.protocol.t_control,
            "t_scenario_s": self.protocol.t_scenario,
        }
        return xr.Dataset(data, coords={"t": self.t.copy()}, attrs=attrs)

    def plot(self, path: str | Path | None = None) -> Figure:
        """Preload (measured, the CNN's estimate, the target), pump speed and pump flow over time
        (needs matplotlib). Returns the Figure; with `path` it is also saved there."""
        import matplotlib

        if path is not None:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        b, e = self.beats, self.estimates
        fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        ax[0].plot(b["t_onset"], b["preload"], ".-", ms=3, label="measured LVEDP")
        if len(e):
            ax[0].plot(e["t_peak"], e["estimate"], ".", ms=3, label="CNN estimate")
        ax[0].axhline(self.target_preload, ls="--", c="k", lw=0.8, label="target")
        ax[0].set_ylabel("preload, mmHg")
        ax[0].legend(fontsize=8)
        ax[1].plot(self.t, self.speed, lw=0.8)
        ax[1].set_ylabel("speed, rpm")
        ax[2].plot(self.t, self.channels["q_p"], lw=0.5)
        ax[2].set_ylabel("pump flow, L/min")
        ax[2].set_xlabel("t, s")
        for a in ax:
            for t0 in (self.protocol.t_control, self.protocol.t_scenario):
                a.axvline(t0, c="grey", lw=0.6, ls=":")
        ax[0].set_title(f"{self.scenario}: {self.controller} fed by {self.feedback}")
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, dpi=120)
        return fig


def run(
    patient: Patient | None = None,
    scenario: str | Scenario = "postural",
    controller: Any = None,
    *,
    feedback: FeedbackSource = "cnn",
    model: str | Path | None = None,
    protocol: RunProtocol | None = None,
    interpretation: Interpretation | None = None,
) -> ClosedLoopResult:
    """One closed-loop run of `patient` (default: the default patient) in `scenario` (a Table II
    name or a `Scenario`) with `controller` (see the module doc; default FFDL-MFAC) fed by the CNN
    estimate (`model`, default the shipped CNN) or the measured preload."""
    from lvadcore.evaluate import paper_protocol

    t0 = time.perf_counter()
    pat = Patient() if patient is None else patient
    if not isinstance(pat, Patient):
        raise InvalidValueError(
            f"invalid value for 'patient': {patient!r} (allowed: an lvadcore.Patient)",
            "patient",
            repr(patient),
            "an lvadcore.Patient",
        )
    proto = paper_protocol(protocol)
    (sc,) = [scenario] if isinstance(scenario, Scenario) else select(scenario, interpretation)
    cfg = controller_config(controller, feedback, model)
    params = [float(x) for x in pat.values]
    tune = _core.run_job(proto.tune_job(params))  # type: ignore[arg-type]
    base = {s.name: float(v) for s, v in zip(param_specs(), pat.values, strict=True)}
    changes, shifts = sc.to_specs(base, proto.t_scenario)
    job = proto.protocol_job(params, float(tune["speed"]), changes, shifts)
    ctl = cfg.job()
    job.update(kind="closed_loop", controller=ctl)
    res = _core.run_job(job)  # type: ignore[arg-type]
    law = ctl.get("callback")
    if isinstance(law, _Law) and law.error is not None:
        raise law.error
    return _result(res, pat, sc.name, cfg, proto, time.perf_counter() - t0, law)


def _result(
    res: Mapping[str, Any],
    patient: Patient,
    scenario: str,
    cfg: ControllerConfig,
    proto: RunProtocol,
    seconds: float,
    law: Any,
) -> ClosedLoopResult:
    names = [n for n, _ in _core.channels()]
    ch = np.asarray(res["channels"], dtype=np.float64)
    fs = float(res["fs"])
    arrays = {n: ch[i].copy() for i, n in enumerate(names)}
    t = np.arange(ch.shape[1], dtype=np.float64) / fs
    beats = np.asarray(res["beats"], dtype=np.float64).copy()
    est = np.asarray(res.get("estimates", np.empty((0, 4))), dtype=np.float64).reshape(-1, 4).copy()
    modes = np.asarray(res.get("modes", np.empty((0, 3))), dtype=np.float64).reshape(-1, 3).copy()
    for a in (t, beats, est, modes, *arrays.values()):
        a.setflags(write=False)
    values = {s.name: float(v) for s, v in zip(param_specs(), patient.values, strict=True)}
    return ClosedLoopResult(
        patient=MappingProxyType(values),
        scenario=scenario,
        controller=str(res["controller"]),
        feedback=cfg.feedback,
        protocol=proto,
        tuned_speed=float(res["tuning"]["speed"]),
        target_preload=float(res["target_preload"]),
        fs=fs,
        t=t,
        channels=MappingProxyType(arrays),
        beat_rows=beats,
        estimate_rows=est,
        mode_rows=modes,
        seconds=seconds,
        controller_calls=law.calls if isinstance(law, _Law) else 0,
    )


__all__ = ["BeatController", "ClosedLoopResult", "as_law", "controller_config", "per_run_config", "run"]
