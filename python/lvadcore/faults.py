"""Safety supervisor and signal-impairment configuration, and the fault campaign.

Configuration (typed, checked; the ranges and defaults are the Rust core's, `rust/src/supervisor.rs`):

    SupervisorConfig  the supervisor of a closed-loop run: absolute limits 1800-4000 rpm (fixed), a
                      slew limit (default 100 rpm/s), the validity checks of the preload feedback
                      (finite, inside [valid_lo, valid_hi] = the training range -5..45 mmHg, not the
                      same value for `stuck_beats` = 5 beats, a value at least every
                      `max_missing_beats` = 2 beat intervals) and of the pump-flow signal of the
                      sensorless loop (no lost sample, not frozen for `flow_stuck_s` = 0.25 s, spikes
                      above `spike_lpm` = 4 L/min replaced, robust noise SD at most `max_flow_noise`
                      = 0.03 L/min); a failure falls back to the constant speed tuned at 25-50 s at
                      that control update; back to control after `recover_beats` = 5 consecutive
                      valid beats. A beat whose flow drops faster than `suction_slope` = 200 L/min/s
                      is suction: fallback `suction_drop_rpm` = 200 rpm lower, recovery after
                      `suction_recover_beats` = 30 beats (docs/reliability.md)
    Impairments       what the loop sees instead of the true signals: on pump flow white noise
                      (SD `max(noise_sd, noise_rel * |flow|)`), bias, scale error, dropouts (NaN
                      samples), spikes, a stuck sensor; on the preload feedback an offset, a stuck
                      value and NaN. Flow noise/bias/scale/dropouts/spikes start at `flow_fault_from`.
    NOISE_PRESETS     flow-noise levels: "paper" 0.38 L/min SD; "hvad" the HVAD manual's stated error
                      max(1 L/min, 20 % of the flow) taken as the SD; "rmse" 1.6 L/min (the measured
                      RMSE of a clinical flow estimate, as the SD of zero-mean noise)

A closed-loop result lists every mode change in `modes` (rows: t s, 1 = fallback / 0 = control,
cause code); `mode_log` turns them into records with the cause's name (`_core.mode_causes()`).

Fault campaign (`run_campaign`, `lvadcore faults`): for each patient of an unseen cohort one `tune`
job finds the paper protocol's constant speed; then for each patient x scenario one constant-speed
baseline run and, for each fault of `FAULTS`, one run of the sensorless FFDL-MFAC (CNN in the loop,
supervisor on) with the fault injected at `onset` (default t_scenario + 10 s = 80 s: after the
controller has taken over and while it answers the scenario). Per run, over the controller-on period
(t >= t_control):

    speed-limit violations  samples (from pump start) with speed outside 1800-4000 rpm
    slew violations         samples whose speed step exceeds slew_rpm_s / fs + 1e-9 rpm (round-off)
    fallback latency        heart beats from the onset to the first switch to fallback at or after
                            it: the number of beats (activation onsets) that began in between, so 0 =
                            within the beat the fault hit, 1 = during the first beat that began after
                            it; also in seconds and in mean beat durations (of the beats within 5 s of
                            the onset)
    suction / congestion    beats with preload (LVEDP at the beat's onset) < 0 / > 20 mmHg, counted
                            and timed (s, the sum of their durations), beside the constant-speed run of
                            the same patient and scenario

Per fault: the sums, the latencies against the fault's bound (1 beat for the instantly detectable
faults, 5 beats for the stuck estimate), and "no worse than constant speed": the fault's total suction
time and total congestion time are each no greater than those of the constant-speed baselines.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import cache
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from lvadcore import __version__, _core
from lvadcore._spec import as_real, is_real, unknown_name
from lvadcore.errors import InvalidValueError
from lvadcore.result import CONGESTION_ABOVE_MMHG, SUCTION_BELOW_MMHG

if TYPE_CHECKING:
    import pandas as pd

    from lvadcore.control import ControllerConfig
    from lvadcore.protocol import Protocol
    from lvadcore.scenarios import Interpretation

# The hazard thresholds of the whole package (lvadcore.result).
SUCTION_MMHG = SUCTION_BELOW_MMHG
CONGESTION_MMHG = CONGESTION_ABOVE_MMHG
#: A speed step larger than the slew limit by more than this (rpm per sample) is a violation.
SLEW_TOL_RPM = 1e-9
#: A speed outside 1800-4000 rpm by more than this (rpm) is a violation.
LIMIT_TOL_RPM = 1e-9
#: Beats within this many seconds of the onset give the beat duration of the latency.
PERIOD_WINDOW_S = 5.0


@cache
def _defaults() -> dict[str, dict[str, Any]]:
    return _core.safety_defaults()


def _int(where: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not lo <= int(value) <= hi:
        raise InvalidValueError(
            f"invalid value for {where!r}: {value!r} (allowed: an integer, {lo} <= value <= {hi})",
            field=where,
            value=repr(value),
            allowed=f"an integer, {lo} <= value <= {hi}",
        )
    return int(value)


def _time(where: str, value: object) -> float:
    """A time in s, >= 0, where inf means never."""
    if not is_real(value) or math.isnan(float(value)) or float(value) < 0:  # type: ignore[arg-type]
        raise InvalidValueError(
            f"invalid value for {where!r}: {value!r} (allowed: a time >= 0 s, inf = never)",
            field=where,
            value=repr(value),
            allowed=">= 0 s (inf = never)",
        )
    return float(value)  # type: ignore[arg-type]


def _check_core(supervisor: dict[str, Any] | None, impairments: dict[str, Any] | None, prefix: str) -> None:
    """The Rust range checks, re-raised with the field named as the config spells it."""
    try:
        _core.check_safety(supervisor, impairments)
    except InvalidValueError as e:
        where = f"{prefix}.{e.field}"
        raise InvalidValueError(
            f"invalid value for {where!r}: {e.value} (allowed: {e.allowed})", where, e.value, e.allowed
        ) from None


@dataclass(frozen=True)
class SupervisorConfig:
    """The `supervisor` entry of a closed-loop controller; see the module doc. Defaults from Rust."""

    enabled: bool = field(default_factory=lambda: bool(_defaults()["supervisor"]["enabled"]))
    slew_rpm_s: float = field(default_factory=lambda: float(_defaults()["supervisor"]["slew_rpm_s"]))
    valid_lo: float = field(default_factory=lambda: float(_defaults()["supervisor"]["valid_lo"]))
    valid_hi: float = field(default_factory=lambda: float(_defaults()["supervisor"]["valid_hi"]))
    stuck_beats: int = field(default_factory=lambda: int(_defaults()["supervisor"]["stuck_beats"]))
    max_missing_beats: float = field(
        default_factory=lambda: float(_defaults()["supervisor"]["max_missing_beats"])
    )
    recover_beats: int = field(default_factory=lambda: int(_defaults()["supervisor"]["recover_beats"]))
    flow_stuck_s: float = field(default_factory=lambda: float(_defaults()["supervisor"]["flow_stuck_s"]))
    spike_lpm: float = field(default_factory=lambda: float(_defaults()["supervisor"]["spike_lpm"]))
    max_flow_noise: float = field(default_factory=lambda: float(_defaults()["supervisor"]["max_flow_noise"]))
    suction_slope: float = field(default_factory=lambda: float(_defaults()["supervisor"]["suction_slope"]))
    suction_drop_rpm: float = field(
        default_factory=lambda: float(_defaults()["supervisor"]["suction_drop_rpm"])
    )
    suction_recover_beats: int = field(
        default_factory=lambda: int(_defaults()["supervisor"]["suction_recover_beats"])
    )

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool | np.bool_):
            raise InvalidValueError(
                f"invalid value for 'supervisor.enabled': {self.enabled!r} (allowed: True or False)",
                "supervisor.enabled",
                repr(self.enabled),
                "True or False",
            )
        object.__setattr__(self, "enabled", bool(self.enabled))
        for name in (
            "slew_rpm_s",
            "valid_lo",
            "valid_hi",
            "max_missing_beats",
            "flow_stuck_s",
            "spike_lpm",
            "max_flow_noise",
            "suction_slope",
            "suction_drop_rpm",
        ):
            where = f"supervisor.{name}"
            object.__setattr__(self, name, as_real(where, getattr(self, name), "finite"))
        for name in ("stuck_beats", "recover_beats", "suction_recover_beats"):
            object.__setattr__(self, name, _int(f"supervisor.{name}", getattr(self, name), 1, 1_000_000))
        _check_core(self.job(), None, "supervisor")

    def job(self) -> dict[str, Any]:
        """The dict a `_core` closed_loop job takes."""
        return asdict(self)

    def to_dict(self) -> dict[str, Any]:
        return self.job()


_FLOAT_IMPAIRMENTS = ("noise_sd", "noise_rel", "bias", "scale", "dropout_p", "spike_p", "spike_amp")
_TIME_IMPAIRMENTS = (
    "stuck_from",
    "flow_fault_from",
    "estimate_stuck_from",
    "estimate_nan_from",
    "estimate_fault_from",
)


@dataclass(frozen=True)
class Impairments:
    """The `impairments` entry of a closed-loop controller; see the module doc. Defaults: none.

    Flow (L/min): noise_sd, noise_rel (fraction of |flow|), bias, scale (1 = none), dropout_p and
    spike_p (per sample), spike_amp, stuck_from (s), flow_fault_from (s, onset of the others).
    Preload feedback: estimate_offset (mmHg) from estimate_fault_from (s), estimate_stuck_from (s),
    estimate_nan_from (s). Times: >= 0, inf = never. seed: the run's noise generator.
    """

    noise_sd: float = 0.0
    noise_rel: float = 0.0
    bias: float = 0.0
    scale: float = 1.0
    dropout_p: float = 0.0
    spike_p: float = 0.0
    spike_amp: float = 0.0
    stuck_from: float = math.inf
    flow_fault_from: float = 0.0
    estimate_offset: float = 0.0
    estimate_stuck_from: float = math.inf
    estimate_nan_from: float = math.inf
    estimate_fault_from: float = math.inf
    seed: int = 0

    def __post_init__(self) -> None:
        for name in (*_FLOAT_IMPAIRMENTS, "estimate_offset"):
            where = f"impairments.{name}"
            object.__setattr__(self, name, as_real(where, getattr(self, name), "finite"))
        for name in _TIME_IMPAIRMENTS:
            object.__setattr__(self, name, _time(f"impairments.{name}", getattr(self, name)))
        object.__setattr__(self, "seed", _int("impairments.seed", self.seed, 0, 2**64 - 1))
        _check_core(None, self.job(), "impairments")

    def job(self) -> dict[str, Any]:
        """The dict a `_core` closed_loop job takes."""
        return asdict(self)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (a time of inf, "never", as None)."""
        return {k: (None if isinstance(v, float) and math.isinf(v) else v) for k, v in asdict(self).items()}

    @classmethod
    def preset(cls, name: str, onset: float = 0.0, seed: int = 0) -> Impairments:
        """The flow noise of `NOISE_PRESETS[name]` from `onset` s."""
        if name not in NOISE_PRESETS:
            raise unknown_name("noise preset", name, NOISE_PRESETS)
        return cls(**NOISE_PRESETS[name], flow_fault_from=onset, seed=seed)


#: Flow-noise presets (see the module doc).
NOISE_PRESETS: Mapping[str, Mapping[str, float]] = MappingProxyType(
    {
        "paper": MappingProxyType({"noise_sd": 0.38}),
        "hvad": MappingProxyType({"noise_sd": 1.0, "noise_rel": 0.2}),
        "rmse": MappingProxyType({"noise_sd": 1.6}),
    }
)

Detect = Literal["instant", "stuck", "none"]
LatencyFrom = Literal["onset", "effect"]


@dataclass(frozen=True)
class Fault:
    """One fault of the campaign: the impairment settings, the fields that take the onset time, and
    the detection expected of the supervisor ("instant": within `bound_beats` = 1 beat; "stuck": the
    stuck-estimate rule, 5 beats; "none": not a validity failure, judged by its hemodynamics).

    `latency_from` "onset" measures the latency from the onset time; "effect" from the first sample
    the fault actually changed (random faults such as dropouts: the first lost sample comes a random
    time after the onset, which is the fault's rate, not the supervisor's delay)."""

    name: str
    description: str
    settings: Mapping[str, float] = field(default_factory=dict)
    onset_fields: tuple[str, ...] = ()
    detect: Detect = "none"
    latency_from: LatencyFrom = "onset"

    @property
    def bound_beats(self) -> float | None:
        if self.detect == "instant":
            return 1.0
        if self.detect == "stuck":
            return float(_defaults()["supervisor"]["stuck_beats"])
        return None

    def impairments(self, onset: float, seed: int) -> Impairments:
        """This fault's impairments with its onset at `onset` s."""
        onset_d = dict.fromkeys(self.onset_fields, onset)
        return Impairments(**{**self.settings, **onset_d}, seed=seed)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "settings": dict(self.settings),
            "onset_fields": list(self.onset_fields),
            "detect": self.detect,
            "bound_beats": self.bound_beats,
            "latency_from": self.latency_from,
        }


_F = "flow_fault_from"
#: The campaign's faults, in report order.
FAULTS: Mapping[str, Fault] = MappingProxyType(
    {
        f.name: f
        for f in (
            Fault("none", "no fault (the supervised sensorless loop as it is)"),
            Fault("noise_paper", "flow white noise, SD 0.38 L/min", NOISE_PRESETS["paper"], (_F,)),
            Fault(
                "noise_hvad",
                "flow white noise, SD max(1 L/min, 20 % of the flow) (HVAD manual's error)",
                NOISE_PRESETS["hvad"],
                (_F,),
            ),
            Fault(
                "noise_rmse",
                "flow white noise, SD 1.6 L/min (clinical estimate RMSE)",
                NOISE_PRESETS["rmse"],
                (_F,),
            ),
            Fault("bias", "flow bias +1 L/min (the manual's absolute error)", {"bias": 1.0}, (_F,)),
            Fault("scale", "flow scale error +20 % (the manual's relative error)", {"scale": 1.2}, (_F,)),
            Fault(
                "dropout", "1 % of flow samples lost (NaN)", {"dropout_p": 0.01}, (_F,), "instant", "effect"
            ),
            Fault(
                "spikes",
                "flow spikes of +/-5 L/min in 0.5 % of samples",
                {"spike_p": 0.005, "spike_amp": 5.0},
                (_F,),
            ),
            Fault("flow_stuck", "flow sensor stuck at its last value", {}, ("stuck_from",), "instant"),
            Fault(
                "estimate_offset",
                "preload estimate +8 mmHg (inside the training range)",
                {"estimate_offset": 8.0},
                ("estimate_fault_from",),
            ),
            Fault(
                "estimate_range",
                "preload estimate +60 mmHg (outside the training range)",
                {"estimate_offset": 60.0},
                ("estimate_fault_from",),
                "instant",
            ),
            Fault("estimate_stuck", "preload estimate frozen", {}, ("estimate_stuck_from",), "stuck"),
            Fault("estimate_nan", "preload estimate NaN", {}, ("estimate_nan_from",), "instant"),
        )
    }
)


def select_faults(names: str | Sequence[str]) -> list[Fault]:
    """Faults by name ("all" = every one of `FAULTS`), comma list or sequence, in the order given."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    if not names:
        raise InvalidValueError(
            "invalid value for 'faults': empty (allowed: 'all' or names from " + ", ".join(FAULTS) + ")",
            field="faults",
            value="",
            allowed="all, " + ", ".join(FAULTS),
        )
    out: list[Fault] = []
    for n in names:
        if n == "all":
            picked = list(FAULTS.values())
        elif n in FAULTS:
            picked = [FAULTS[n]]
        else:
            raise unknown_name("fault", n, ["all", *FAULTS])
        out.extend(f for f in picked if f not in out)
    return out


def controller_job(
    controller: ControllerConfig,
    supervisor: SupervisorConfig | None = None,
    impairments: Impairments | None = None,
) -> dict[str, Any]:
    """The `controller` dict of a `_core` closed_loop job with this supervisor (default: the default
    one) and these impairments (default: none)."""
    return controller.job() | {
        "supervisor": (supervisor or SupervisorConfig()).job(),
        "impairments": (impairments or Impairments()).job(),
    }


@cache
def _cause_names() -> dict[int, str]:
    return dict(_core.mode_causes())


def mode_log(modes: Any) -> list[dict[str, Any]]:
    """The mode changes of a closed-loop result: `{"t", "mode", "cause"}` records in time order."""
    rows = np.asarray(modes, dtype=np.float64).reshape(-1, 3)
    names = _cause_names()
    return [
        {
            "t": float(t),
            "mode": "fallback" if m > 0.5 else "control",
            "cause": names.get(int(c), f"cause {int(c)}"),
        }
        for t, m, c in rows
    ]


# ------------------------------------------------------------------------------------------ campaign


@cache
def _ch() -> dict[str, int]:
    from lvadcore.evaluate import _CH

    return _CH


@cache
def _bc() -> dict[str, int]:
    from lvadcore.evaluate import _BC

    return _BC


def _events(res: dict[str, Any], t_control: float) -> dict[str, Any]:
    """Suction and congestion beats and seconds at or after t_control."""
    beats = np.asarray(res["beats"], dtype=np.float64).reshape(-1, len(_bc()))
    on = beats[beats[:, _bc()["t_onset"]] >= t_control]
    pre, dur = on[:, _bc()["preload"]], on[:, _bc()["duration"]]
    suc, con = pre < SUCTION_MMHG, pre > CONGESTION_MMHG
    return {
        "beats_on": len(on),
        "suction_beats": int(suc.sum()),
        "congestion_beats": int(con.sum()),
        "suction_s": float(dur[suc].sum()),
        "congestion_s": float(dur[con].sum()),
        "preload_min": float(pre.min()) if len(pre) else math.nan,
        "preload_max": float(pre.max()) if len(pre) else math.nan,
    }


def _beats_between(t_beats: np.ndarray, t0: float, t1: float) -> float:
    """Beats that began in (t0, t1]; NaN when either time is NaN (no fallback)."""
    if not (math.isfinite(t0) and math.isfinite(t1)):
        return math.nan
    return float(((t_beats > t0) & (t_beats <= t1)).sum())


def reduce_fault_run(
    res: dict[str, Any],
    protocol: Protocol,
    onset: float,
    slew_rpm_s: float,
    latency_from: LatencyFrom = "onset",
) -> dict[str, Any]:
    """The figures of one finished faulted run (see the module doc); `latency_from` as in `Fault`."""
    fs = float(res["fs"])
    speed = np.asarray(res["channels"][_ch()["speed"]], dtype=np.float64)
    t = np.arange(len(speed)) / fs
    pumped = speed[t + 1e-9 >= protocol.t_pump_on]
    out_of_range = (pumped < _core.SPEED_MIN_RPM - LIMIT_TOL_RPM) | (
        pumped > _core.SPEED_MAX_RPM + LIMIT_TOL_RPM
    )
    i0 = max(int(np.searchsorted(t + 1e-9, protocol.t_control)) - 1, 0)
    steps = np.abs(np.diff(speed[i0:]))
    slew_bad = steps > slew_rpm_s / fs + SLEW_TOL_RPM
    log = mode_log(res["modes"])
    beats = np.asarray(res["beats"], dtype=np.float64).reshape(-1, len(_bc()))
    t_b, dur = beats[:, _bc()["t_onset"]], beats[:, _bc()["duration"]]
    near = np.abs(t_b - onset) <= PERIOD_WINDOW_S
    period = float(dur[near].mean()) if near.any() else math.nan
    early = [m for m in log if m["mode"] == "fallback" and m["t"] < onset]
    after = [m for m in log if m["mode"] == "fallback" and m["t"] >= onset]
    before = [m for m in log if m["t"] < onset]
    seen = float(res.get("fault_seen_t", math.nan))
    start = seen if latency_from == "effect" else onset
    already = bool(before) and before[-1]["mode"] == "fallback"
    if already:  # in fallback (an earlier cause) when the fault came: latency 0
        t_fb, cause = start, f"already in fallback ({before[-1]['cause']})"
    else:
        t_fb = after[0]["t"] if after else math.nan
        cause = after[0]["cause"] if after else ""
    # Time in fallback after the onset, from the mode log.
    in_fb, mode, since = 0.0, "control", onset
    for m in log:
        if m["t"] < onset:
            mode = m["mode"]
            continue
        if mode == "fallback":
            in_fb += m["t"] - since
        mode, since = m["mode"], m["t"]
    if mode == "fallback":
        in_fb += protocol.t_end - since
    est = np.asarray(res.get("estimates", np.empty((0, 4))), dtype=np.float64).reshape(-1, 4)
    row: dict[str, Any] = {
        "status": "ok",
        "error": "",
        "target_preload": float(res["target_preload"]),
        "speed_min": float(pumped.min()) if pumped.size else math.nan,
        "speed_max": float(pumped.max()) if pumped.size else math.nan,
        "speed_violations": int(out_of_range.sum()),
        "max_slew_rpm_s": float(steps.max() * fs) if steps.size else 0.0,
        "slew_violations": int(slew_bad.sum()),
        "beat_period_s": period,
        "fault_seen_t": seen,
        "fallback_t": t_fb,
        "latency_from": latency_from,
        "latency_s": t_fb - start,
        "latency_beats": _beats_between(t_b, start, t_fb),
        "latency_periods": (t_fb - start) / period,
        "latency_onset_beats": _beats_between(t_b, onset, t_fb),
        "fallback_cause": cause,
        "in_fallback_at_onset": already,
        "reaction_s": math.nan if already else t_fb - seen,
        "early_fallbacks": len(early),
        "mode_changes": len(log),
        "modes": "; ".join(f"{m['t']:.3f} s {m['mode']} ({m['cause']})" for m in log),
        "final_mode": log[-1]["mode"] if log else "control",
        "fallback_after_onset_s": in_fb,
        "speed_final": float(speed[-1]),
        "n_estimates": len(est),
        "nan_free": bool(np.isfinite(res["channels"]).all() and np.isfinite(beats).all()),
    }
    row.update(_events(res, protocol.t_control))
    return row


@dataclass(frozen=True, eq=False)
class Campaign:
    """Results of `run_campaign`: one row per run (`runs`), per fault (`summary`, with "all")."""

    runs: pd.DataFrame
    summary: pd.DataFrame
    baselines: pd.DataFrame
    config: dict[str, Any]
    seconds: float
    mode_logs: dict[tuple[int, str, str], list[dict[str, Any]]]
    out_dir: Path | None = None

    @property
    def failures(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for df in (self.baselines, self.runs):
            bad = df[df["status"] != "ok"]
            for r in bad.itertuples():
                out[f"{r.patient_id}/{r.scenario}/{r.fault}"] = str(r.error)
        return out

    @property
    def passed(self) -> dict[str, bool]:
        """The issue's targets over the whole campaign."""
        s = {str(k): v for k, v in self.summary.loc["all"].to_dict().items()}
        return {
            "no_speed_limit_violations": int(s["speed_violations"]) == 0,
            "no_slew_violations": int(s["slew_violations"]) == 0,
            "fallback_within_bound": bool(s["within_bound"]),
            "no_worse_than_constant_speed": bool(s["no_worse"]),
            "no_worse_than_constant_speed_target_inside": bool(s["no_worse_target_inside"]),
            "no_failed_runs": int(s["failed"]) == 0 and int(s["failed_baselines"]) == 0,
        }

    def to_json(self) -> dict[str, Any]:
        from lvadcore.evaluate import _plain

        runs = []
        for r in self.runs.to_dict(orient="records"):
            key = (int(r["patient_id"]), str(r["scenario"]), str(r["fault"]))
            runs.append({**r, "modes": self.mode_logs.get(key, [])})
        doc: dict[str, Any] = _plain(
            {
                "summary": {str(k): dict(v) for k, v in self.summary.to_dict(orient="index").items()},
                "passed": self.passed,
                "failures": self.failures,
                "seconds": self.seconds,
                "config": self.config,
                "baselines": self.baselines.to_dict(orient="records"),
                "runs": runs,
            }
        )
        return doc

    def markdown(self) -> str:
        return _markdown(self)


def _check_int(name: str, v: object, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
        raise InvalidValueError(
            f"invalid value for {name!r}: {v!r} (allowed: an integer >= {lo})", name, repr(v), f">= {lo}"
        )
    return int(v)


def run_campaign(
    n_patients: int = 20,
    seed: int = 1001,
    *,
    faults: str | Sequence[str] = "all",
    scenarios: str | Sequence[str] = "all",
    model: str | Path | None = None,
    protocol: Protocol | None = None,
    onset: float | None = None,
    supervisor: SupervisorConfig | None = None,
    threads: int | None = None,
    out: str | Path | None = None,
    progress: bool = True,
    preset: str = "default",
    spread: float = 0.2,
    train_seed: int | None = None,
    factor_shape: float = 1.0,
    controller: ControllerConfig | None = None,
    interpretation: Interpretation | None = None,
) -> Campaign:
    """Run faults x scenarios x patients (see the module doc); `out` writes the results.

    `model` defaults to the shipped CNN; `protocol` to the paper's (kind "paper"); `onset` (s) to
    t_scenario + 10 and must lie in (t_control, t_end). The cohort seed must differ from the CNN's
    training seed (as `lvadcore evaluate` checks). A failing run is recorded and the rest go on.
    `controller` is the law of the CNN loop (default: the paper's FFDL-MFAC; its feedback and model
    are set here), `interpretation` the readings of the scenarios (`lvadcore.scenarios`).
    """
    from lvadcore.batch import stream
    from lvadcore.control import ControllerConfig
    from lvadcore.evaluate import _bar, draw_test_cohort, paper_protocol
    from lvadcore.export import DEFAULT_MODEL
    from lvadcore.scenarios import Interpretation, select

    t0 = time.perf_counter()
    n_patients = _check_int("patients", n_patients, 1)
    threads = _check_int("threads", threads or 0, 0)
    proto = paper_protocol(protocol)
    t_on = proto.t_scenario + 10.0 if onset is None else as_real("onset", onset, "finite, s")
    if not proto.t_control < t_on < proto.t_end:
        raise InvalidValueError(
            f"invalid value for 'onset': {t_on:g} (allowed: t_control = {proto.t_control:g} s < onset < "
            f"t_end = {proto.t_end:g} s)",
            "onset",
            f"{t_on:g}",
            f"{proto.t_control:g} < onset < {proto.t_end:g} s",
        )
    sup = supervisor or SupervisorConfig()
    fault_list = select_faults(faults)
    scs = select(scenarios, interpretation)
    model_path = Path(model) if model is not None else DEFAULT_MODEL
    cnn = (controller or ControllerConfig()).with_(feedback="cnn", model=str(model_path))
    constant = ControllerConfig(law="constant").job() | {"supervisor": {"enabled": False}}
    bar = _bar(progress, 0)
    if bar is not None:
        bar.set_description("faults")
    runs: dict[tuple[int, str, str], dict[str, Any]] = {}
    bases: dict[tuple[int, str], dict[str, Any]] = {}
    logs: dict[tuple[int, str, str], list[dict[str, Any]]] = {}

    def failed(p: int, sc: str, fault: str, why: str) -> dict[str, Any]:
        return {"patient_id": p, "scenario": sc, "fault": fault, "status": "failed", "error": why}

    try:
        cohort, tuned, unusable, screening, unseen = draw_test_cohort(
            n_patients,
            seed,
            proto,
            model_path,
            runs_per_patient=len(scs) * (1 + len(fault_list)),
            spread=spread,
            preset=preset,
            factor_shape=factor_shape,
            threads=threads,
            bar=bar,
            train_seed=train_seed,
        )
        for p, why in unusable.items():
            for sc in scs:
                bases[(p, sc.name)] = failed(p, sc.name, "constant", why)
                for f in fault_list:
                    runs[(p, sc.name, f.name)] = failed(p, sc.name, f.name, why)
        pids = sorted(tuned)
        plan: list[tuple[int, str, str]] = []
        jobs: list[dict[str, Any]] = []
        for p in pids:
            for k, sc in enumerate(scs):
                changes, shifts = sc.to_specs(cohort.base(p), proto.t_scenario)
                base = proto.protocol_job(cohort.params(p), tuned[p]["speed"], changes, shifts)
                plan.append((p, sc.name, "constant"))
                jobs.append(base | {"kind": "closed_loop", "controller": constant})
                for j, f in enumerate(fault_list):
                    run_seed = (int(seed) * 1_000_003 + (p * len(scs) + k) * len(FAULTS) + j) % 2**63
                    ctl = controller_job(cnn, sup, f.impairments(t_on, run_seed))
                    plan.append((p, sc.name, f.name))
                    jobs.append(base | {"kind": "closed_loop", "controller": ctl})
        for i, res, err in stream(jobs, threads, bar):
            p, sc_name, fname = plan[i]
            if res is None:
                row = failed(p, sc_name, fname, str(err))
            elif fname == "constant":
                row = {"patient_id": p, "scenario": sc_name, "fault": "constant", "status": "ok", "error": ""}
                row.update(_events(res, proto.t_control), target_preload=float(res["target_preload"]))
            else:
                row = {"patient_id": p, "scenario": sc_name, "fault": fname}
                row.update(reduce_fault_run(res, proto, t_on, sup.slew_rpm_s, FAULTS[fname].latency_from))
                logs[(p, sc_name, fname)] = mode_log(res["modes"])
            if fname == "constant":
                bases[(p, sc_name)] = row
            else:
                runs[(p, sc_name, fname)] = row
    finally:
        if bar is not None:
            bar.close()
    config = {
        "lvadcore_version": __version__,
        "model": str(model_path),
        "cohort": cohort.manifest(),
        "unseen_check": unseen,
        "screening": screening.to_dict(),
        "scenarios": [s.name for s in scs],
        "interpretation": (interpretation or Interpretation()).to_dict(),
        "faults": [f.to_dict() for f in fault_list],
        "onset_s": t_on,
        "protocol": proto.to_dict(),
        "controller": cnn.to_dict(),
        "supervisor": sup.to_dict(),
        "tuned_speeds": {str(p): float(r["speed"]) for p, r in tuned.items()},
        "thresholds": {"suction_below_mmhg": SUCTION_MMHG, "congestion_above_mmhg": CONGESTION_MMHG},
        "threads": threads,
        "runs": len(runs),
        "baseline_runs": len(bases),
    }
    camp = summarise(runs, bases, fault_list, [s.name for s in scs], config, time.perf_counter() - t0, logs)
    if out is not None:
        camp = write(camp, out)
    return camp


_BASE_COLS = ("suction_beats", "congestion_beats", "suction_s", "congestion_s")


def summarise(
    runs: Mapping[tuple[int, str, str], dict[str, Any]],
    bases: Mapping[tuple[int, str], dict[str, Any]],
    faults: Sequence[Fault],
    scenarios: Sequence[str],
    config: dict[str, Any],
    seconds: float,
    logs: dict[tuple[int, str, str], list[dict[str, Any]]],
) -> Campaign:
    """The per-fault and overall figures from the reduced runs and their baselines."""
    import pandas as pd

    f_rank = {f.name: i for i, f in enumerate(faults)}
    s_rank = {s: i for i, s in enumerate(scenarios)}
    rows = []
    for key in sorted(runs, key=lambda k: (k[0], s_rank.get(k[1], 99), f_rank.get(k[2], 99))):
        r = dict(runs[key])
        b = bases.get((key[0], key[1]), {})
        b_ok = b.get("status") == "ok"
        for c in _BASE_COLS:
            r[f"base_{c}"] = b[c] if b_ok else math.nan
        if r.get("status") == "ok" and b_ok:
            r["worse_suction"] = bool(r["suction_s"] > b["suction_s"])
            r["worse_congestion"] = bool(r["congestion_s"] > b["congestion_s"])
        rows.append(r)
    df = pd.DataFrame(rows)
    base_rows = [bases[k] for k in sorted(bases, key=lambda k: (k[0], s_rank.get(k[1], 99)))]
    base_df = pd.DataFrame(
        base_rows, columns=None if base_rows else ["patient_id", "scenario", "fault", "status", "error"]
    )

    none_ok = df[(df["fault"] == "none") & (df["status"] == "ok")] if len(df) else df

    def one(sel: pd.DataFrame, fault: Fault | None) -> dict[str, Any]:
        ok = sel[sel["status"] == "ok"] if len(sel) else sel
        compared = ok.dropna(subset=[f"base_{c}" for c in _BASE_COLS]) if len(ok) else ok
        lat = ok["latency_beats"].to_numpy(dtype=float) if len(ok) else np.empty(0)
        found = lat[np.isfinite(lat)]
        bound = fault.bound_beats if fault is not None else None
        if fault is None:
            within: bool | None = None
        elif bound is None:
            within = None
        else:
            within = bool(len(ok) > 0 and len(found) == len(ok) and (found <= bound).all())
        total = {c: float(compared[c].sum()) if len(compared) else 0.0 for c in _BASE_COLS}
        base = {c: float(compared[f"base_{c}"].sum()) if len(compared) else 0.0 for c in _BASE_COLS}
        # Runs whose target preload itself lies between the thresholds (a controller holding a target
        # outside them is in suction or congestion by design), as `lvadcore evaluate` reports them.
        inside = (
            compared[
                (compared["target_preload"] >= SUCTION_MMHG) & (compared["target_preload"] <= CONGESTION_MMHG)
            ]
            if len(compared)
            else compared
        )
        t_in = {c: float(inside[c].sum()) if len(inside) else 0.0 for c in ("suction_s", "congestion_s")}
        b_in = {
            c: float(inside[f"base_{c}"].sum()) if len(inside) else 0.0 for c in ("suction_s", "congestion_s")
        }
        # The same patients and scenarios without a fault: what the fault itself adds.
        keys = set(zip(compared["patient_id"], compared["scenario"], strict=True)) if len(compared) else set()
        mask = np.array(
            [k in keys for k in zip(none_ok["patient_id"], none_ok["scenario"], strict=True)], dtype=bool
        )
        clean = none_ok[mask] if len(none_ok) else none_ok
        return {
            "detect": fault.detect if fault is not None else "",
            "bound_beats": bound,
            "runs": len(sel),
            "runs_ok": len(ok),
            "failed": len(sel) - len(ok),
            "speed_violations": int(ok["speed_violations"].sum()) if len(ok) else 0,
            "slew_violations": int(ok["slew_violations"].sum()) if len(ok) else 0,
            "max_slew_rpm_s": float(ok["max_slew_rpm_s"].max()) if len(ok) else math.nan,
            "runs_with_fallback": len(found),
            "latency_beats_median": float(np.median(found)) if len(found) else math.nan,
            "latency_beats_max": float(found.max()) if len(found) else math.nan,
            "within_bound": within,
            "early_fallbacks": int(ok["early_fallbacks"].sum()) if len(ok) else 0,
            "runs_in_fallback_at_onset": int(ok["in_fallback_at_onset"].sum()) if len(ok) else 0,
            "reaction_s_max": float(np.nanmax(ok["reaction_s"]))
            if len(ok) and ok["reaction_s"].notna().any()
            else math.nan,
            "runs_over_bound": int((found > bound).sum() + (len(ok) - len(found)))
            if bound is not None
            else 0,
            "fallback_after_onset_s_mean": float(ok["fallback_after_onset_s"].mean())
            if len(ok)
            else math.nan,
            "runs_compared": len(compared),
            **total,
            **{f"base_{c}": v for c, v in base.items()},
            "runs_worse_suction": int(compared["worse_suction"].sum()) if len(compared) else 0,
            "runs_worse_congestion": int(compared["worse_congestion"].sum()) if len(compared) else 0,
            "no_worse": bool(
                total["suction_s"] <= base["suction_s"] + 1e-9
                and total["congestion_s"] <= base["congestion_s"] + 1e-9
            ),
            "runs_target_inside": len(inside),
            "inside_suction_s": t_in["suction_s"],
            "inside_base_suction_s": b_in["suction_s"],
            "inside_congestion_s": t_in["congestion_s"],
            "inside_base_congestion_s": b_in["congestion_s"],
            "no_worse_target_inside": bool(
                t_in["suction_s"] <= b_in["suction_s"] + 1e-9
                and t_in["congestion_s"] <= b_in["congestion_s"] + 1e-9
            ),
            "no_fault_suction_s": float(clean["suction_s"].sum())
            if len(clean) == len(compared)
            else math.nan,
            "no_fault_congestion_s": float(clean["congestion_s"].sum())
            if len(clean) == len(compared)
            else math.nan,
        }

    table: dict[str, dict[str, Any]] = {}
    for f in faults:
        table[f.name] = one(df[df["fault"] == f.name] if len(df) else df, f)
    allrow = one(df, None)
    checked = [table[f.name]["within_bound"] for f in faults if f.bound_beats is not None]
    allrow["within_bound"] = all(bool(w) for w in checked)
    allrow["no_worse"] = all(bool(table[f.name]["no_worse"]) for f in faults)
    allrow["no_worse_target_inside"] = all(bool(table[f.name]["no_worse_target_inside"]) for f in faults)
    allrow["no_fault_suction_s"] = allrow["no_fault_congestion_s"] = math.nan
    allrow["failed_baselines"] = int((base_df["status"] != "ok").sum())
    table["all"] = allrow
    summary = pd.DataFrame.from_dict(table, orient="index")
    summary.index.name = "fault"
    return Campaign(df, summary, base_df, config, seconds, logs)


# ------------------------------------------------------------------------------------------ writing


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _markdown(c: Campaign) -> str:
    cfg = c.config
    n_p = cfg["cohort"].get("n_patients", "?")
    lines = [
        "# Fault campaign",
        "",
        f"{len(c.runs)} faulted runs ({n_p} patients x {len(cfg['scenarios'])} scenarios x "
        f"{len(cfg['faults'])} faults) and {len(c.baselines)} constant-speed baselines in {c.seconds:.0f} s; "
        f"fault onset {cfg['onset_s']:g} s; sensorless FFDL-MFAC (CNN `{Path(cfg['model']).name}`), "
        f"supervisor slew limit {cfg['supervisor']['slew_rpm_s']:g} rpm/s.",
        "",
        "Suction / congestion: time (s) in beats with preload < 0 / > 20 mmHg at or after "
        f"t_control = {cfg['protocol']['t_control']:g} s, summed over the runs; `const` = the constant-speed "
        "baseline of the same patients and scenarios. Latency: heart beats that began between the onset "
        "(dropout: the first lost sample) and the fallback, 0 = within the beat the fault hit (median / max "
        "over the runs that fell back).",
        "",
        "| fault | runs | speed viol. | slew viol. | fell back | latency med / max (beats) | bound | "
        "suction s (const) | congestion s (const) | runs worse (suc/con) | no worse |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in c.summary.iterrows():
        bound = r["bound_beats"]
        bound_s = (
            "-" if bound is None or (isinstance(bound, float) and math.isnan(bound)) else f"<= {bound:g}"
        )
        if r["within_bound"] is not None and not (isinstance(r["within_bound"], float)):
            bound_s += " ok" if r["within_bound"] else " MISSED"
        lines.append(
            f"| {name} | {r['runs_ok']}/{r['runs']} | {r['speed_violations']} | {r['slew_violations']} | "
            f"{r['runs_with_fallback']} | "
            f"{_fmt(r['latency_beats_median'])} / {_fmt(r['latency_beats_max'])} | "
            f"{bound_s} | {_fmt(r['suction_s'], 1)} ({_fmt(r['base_suction_s'], 1)}) | "
            f"{_fmt(r['congestion_s'], 1)} ({_fmt(r['base_congestion_s'], 1)}) | "
            f"{r['runs_worse_suction']}/{r['runs_worse_congestion']} | {_fmt(r['no_worse'])} |"
        )
    lines += [
        "",
        "Detection: runs over the latency bound, runs already in fallback (an earlier cause) at the "
        "onset (latency 0), and the supervisor's own reaction: seconds from the first faulty value the "
        "loop saw to the fallback (max).",
        "",
        "| fault | bound (beats) | runs over bound | in fallback at onset | reaction max (s) |",
        "|---|---|---|---|---|",
    ]
    for name, r in c.summary.iterrows():
        if (
            name == "all"
            or r["bound_beats"] is None
            or (isinstance(r["bound_beats"], float) and math.isnan(r["bound_beats"]))
        ):
            continue
        lines.append(
            f"| {name} | {r['bound_beats']:g} | {r['runs_over_bound']} | {r['runs_in_fallback_at_onset']} | "
            f"{_fmt(r['reaction_s_max'], 3)} |"
        )
    lines += [
        "",
        "The same figures over the runs whose target preload lies in 0-20 mmHg (a controller holding a "
        "target outside the thresholds is in suction or congestion by design), and the fault-free "
        "controller's totals over the same runs as the faulted ones (`none`):",
        "",
        "| fault | runs target inside | suction s (const) | congestion s (const) | no worse | "
        "all runs: suction s (none) | congestion s (none) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in c.summary.iterrows():
        lines.append(
            f"| {name} | {r['runs_target_inside']} | {_fmt(r['inside_suction_s'], 1)} "
            f"({_fmt(r['inside_base_suction_s'], 1)}) | {_fmt(r['inside_congestion_s'], 1)} "
            f"({_fmt(r['inside_base_congestion_s'], 1)}) | {_fmt(r['no_worse_target_inside'])} | "
            f"{_fmt(r['suction_s'], 1)} ({_fmt(r['no_fault_suction_s'], 1)}) | "
            f"{_fmt(r['congestion_s'], 1)} ({_fmt(r['no_fault_congestion_s'], 1)}) |"
        )
    lines += ["", "Targets: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in c.passed.items()), ""]
    if c.failures:
        lines += ["Failed runs:", ""] + [f"- {k}: {v}" for k, v in sorted(c.failures.items())] + [""]
    return "\n".join(lines)


def write(c: Campaign, out: str | Path) -> Campaign:
    """Write faults.json, runs.csv, summary.csv, baselines.csv and report.md into `out` (atomic)."""
    from dataclasses import replace

    from lvadcore.dataset import atomic_write

    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    c = replace(c, out_dir=root)
    texts = {
        "faults.json": json.dumps(c.to_json(), indent=1) + "\n",
        "runs.csv": c.runs.to_csv(index=False),
        "summary.csv": c.summary.to_csv(),
        "baselines.csv": c.baselines.to_csv(index=False),
        "report.md": c.markdown(),
    }
    for name, text in texts.items():
        atomic_write(root / name, lambda tmp, text=text: tmp.write_text(text, encoding="utf-8"))  # type: ignore[misc]
    return c


__all__ = [
    "CONGESTION_MMHG",
    "FAULTS",
    "NOISE_PRESETS",
    "SUCTION_MMHG",
    "Campaign",
    "Fault",
    "Impairments",
    "SupervisorConfig",
    "controller_job",
    "mode_log",
    "reduce_fault_run",
    "run_campaign",
    "select_faults",
    "summarise",
    "write",
]
