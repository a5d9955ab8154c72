"""Preload controllers: the standalone Rust laws for any plant, and the closed-loop controller config.

Standalone laws (Rust, `step(y, y_ref) -> u`, one call per sample; model-reference 6.2-6.3):

    FfdlMfac      full-form dynamic linearisation MFAC. Defaults are the paper's: L_y = L_u = 3,
                  mu = lambda = 1, eta = 0.3, eps = 1e-4, phi(1) = ones(6), rho = 0.05 each. Histories
                  start at zero, phi at phi(1), the first delta-y is y - y0; the PG estimate resets
                  to phi(1) when ||phi|| <= eps, ||dH|| <= eps or phi_{L_y+1} changes sign. With
                  output limits the limited value is what the law remembers as u(k-1).
    CfdlMfac      compact-form MFAC (the L_y = 0, L_u = 1 case), scalar phi.
    PiController  discrete PI with conditional anti-windup, u = u0 + kp e + ki sum(e dt).

They know nothing of preload: in the closed loop Rust feeds them y = -preload and y* = -target
(the plant gain d preload / d speed is negative, phi(1) > 0; model-reference 6.4) and scales their
output by `u_scale` rpm per unit.

    >>> from lvadcore.control import FfdlMfac
    >>> c = FfdlMfac(u_min=-1.0, u_max=1.0)
    >>> u = c.step(0.0, 1.0)

`ControllerConfig` describes the controller of a `closed_loop` job (law, settings, feedback source,
update rate, output scale) and checks every field before a batch starts. `law="custom"` puts a
user-written Python controller in the same loop (`factory` makes one per run; see `lvadcore.loop`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

from lvadcore import _core
from lvadcore._core import CfdlMfac, FfdlMfac, PiController
from lvadcore._spec import as_real, is_real
from lvadcore.errors import FormatError, InvalidValueError, UnknownNameError

Law = Literal["ffdl", "cfdl", "pi", "constant", "custom"]
FeedbackSource = Literal["measured", "cnn"]
UpdateRate = Literal["sample", "beat"]

LAWS: tuple[Law, ...] = ("ffdl", "cfdl", "pi", "constant", "custom")
FEEDBACKS: tuple[FeedbackSource, ...] = ("measured", "cnn")
UPDATES: tuple[UpdateRate, ...] = ("sample", "beat")
Precision = Literal["f64", "f32"]
#: The real-time path's float type: f64, or f32 with the embedded runtime's streaming CNN (docs/embedded.md).
PRECISIONS: tuple[Precision, ...] = ("f64", "f32")
#: CNN inference kernel sets (`_core.CnnModel`, in order of preference): "auto" is the fastest this
#: CPU runs.
KERNELS: tuple[str, ...] = _core.KERNELS

#: Settings each law accepts (the keys of the job's `controller.settings`).
SETTINGS: Mapping[Law, tuple[str, ...]] = MappingProxyType(
    {
        "ffdl": ("ly", "lu", "mu", "lambda", "eta", "eps", "phi1", "rho"),
        "cfdl": ("mu", "lambda", "eta", "eps", "phi1", "rho"),
        "pi": ("kp", "ki"),
        "constant": (),
        "custom": (),
    }
)
_INT_KEYS = ("ly", "lu")
_VECTOR_KEYS = {"ffdl": ("phi1", "rho")}

#: The paper's FFDL-MFAC settings (section II-E).
PAPER_FFDL: Mapping[str, Any] = MappingProxyType(
    {
        "ly": 3,
        "lu": 3,
        "mu": 1.0,
        "lambda": 1.0,
        "eta": 0.3,
        "eps": 1e-4,
        "phi1": [1.0] * 6,
        "rho": [0.05] * 6,
    }
)
#: The name the closed loop reports for each law (result key "controller").
REPORTED_NAME: Mapping[Law, str] = MappingProxyType(
    {"ffdl": "ffdl-mfac", "cfdl": "cfdl-mfac", "pi": "pi", "constant": "constant", "custom": "custom"}
)


def _choice(name: str, value: object, allowed: Sequence[str]) -> None:
    if not isinstance(value, str) or value not in allowed:
        raise UnknownNameError(
            f"unknown {name} {value!r} (known: {', '.join(allowed)})",
            field=name,
            value=repr(value),
            allowed=", ".join(allowed),
        )


def _setting(law: Law, key: str, value: object) -> Any:
    """A plain, checked copy of one setting (types only; Rust checks the ranges)."""
    where = f"settings.{key}"
    if key in _INT_KEYS:
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InvalidValueError(
                f"invalid value for {where!r}: {value!r} (allowed: an integer >= 1)",
                where,
                repr(value),
                "an integer >= 1",
            )
        return int(value)
    if key in _VECTOR_KEYS.get(law, ()):
        if isinstance(value, str | bytes) or not isinstance(value, Sequence):
            raise InvalidValueError(
                f"invalid value for {where!r}: {value!r} (allowed: a list of finite reals)",
                where,
                repr(value),
                "a list of finite reals",
            )
        return [as_real(where, v, "finite") for v in value]
    return as_real(where, value, "finite")


def _check_law(law: Law, settings: Mapping[str, Any]) -> None:
    """Build the standalone law once, so Rust's range checks run before any batch starts."""
    s = dict(settings)
    if law == "ffdl":
        lam = s.pop("lambda", 1.0)
        FfdlMfac(**s, lam=lam)
    elif law == "cfdl":
        lam = s.pop("lambda", 1.0)
        CfdlMfac(**s, lam=lam)
    elif law == "pi":
        PiController(float(s.get("kp", 20.0)), float(s.get("ki", 2.0)), 1.0 / _core.DEFAULT_FS)


@dataclass(frozen=True)
class ControllerConfig:
    """The controller of a closed-loop run (the `controller` entry of a `_core` closed_loop job).

    law       "ffdl" (default), "cfdl", "pi", "constant" (the tuned speed kept, for contrast) or
              "custom": a Python controller made by `factory` for each run (`lvadcore.loop`)
    settings  the law's settings, keys in `SETTINGS[law]`; missing keys take the paper's values
    feedback  "measured" (LVEDP at each beat onset, an ideal sensor) or "cnn" (the estimate at each
              detected pump-flow peak from the weight file `model`)
    kernels   the CNN's inference kernels: "auto" (default: the fastest this CPU runs), "avx512",
              "avx2" or "portable"; a set this CPU lacks is refused here. The estimates of the sets
              agree within 2e-5 mmHg (fused multiply-add rounding), so the runs differ only in time.
    update    "sample" (every 5 ms sample, default) or "beat" (once per new preload value)
    u_scale   rpm per unit of the law's output (default `_core.DEFAULT_U_SCALE`; a custom law
              works in rpm)
    factory   with law "custom" (called once per beat, whatever `update` says): a callable without
              arguments (a class, say) returning a controller,
              an object with `step(t, preload, target, speed) -> rpm` (and optionally
              `reset(speed, preload)`), or a function of those four arguments
    precision "f64" (default) or "f32": the loop in single precision with the embedded runtime's
              streaming CNN, bit for bit what the firmware library computes (docs/embedded.md)
    cnn_columns with precision "f32" and the CNN: the firmware CNN's work per sample in columns
              (0, default: each estimate whole in the sample that confirms its peak; N >= 12
              spreads it over the next samples, so it arrives that much later, as on a target
              whose CPU cannot run it in one sample period)
    """

    law: Law = "ffdl"
    settings: Mapping[str, Any] = field(default_factory=dict)
    feedback: FeedbackSource = "measured"
    model: str | None = None
    kernels: str = "auto"
    update: UpdateRate = "sample"
    u_scale: float = _core.DEFAULT_U_SCALE
    factory: Callable[[], Any] | None = field(default=None, compare=False)
    precision: Precision = "f64"
    cnn_columns: int = 0

    def __post_init__(self) -> None:
        _choice("control law", self.law, LAWS)
        _choice("precision", self.precision, PRECISIONS)
        if (
            isinstance(self.cnn_columns, bool)
            or not isinstance(self.cnn_columns, int)
            or not (self.cnn_columns == 0 or (self.cnn_columns >= 12 and self.precision == "f32"))
        ):
            raise InvalidValueError(
                f"invalid value for 'cnn_columns': {self.cnn_columns!r} (allowed: 0, or an integer >= 12 "
                "with precision 'f32')",
                "cnn_columns",
                repr(self.cnn_columns),
                "0, or >= 12 with precision f32",
            )
        _choice("feedback", self.feedback, FEEDBACKS)
        _choice("update rate", self.update, UPDATES)
        _choice("kernels", self.kernels, KERNELS)
        if not isinstance(self.settings, Mapping):
            raise InvalidValueError(
                f"invalid value for 'settings': {self.settings!r} (allowed: a mapping)",
                "settings",
                repr(self.settings),
                "a mapping",
            )
        allowed = SETTINGS[self.law]
        clean: dict[str, Any] = {}
        for key, value in self.settings.items():
            if key not in allowed:
                raise UnknownNameError(
                    f"unknown setting {key!r} of law {self.law!r} (known: {', '.join(allowed) or 'none'})",
                    field="settings",
                    value=repr(key),
                    allowed=", ".join(allowed),
                )
            clean[key] = _setting(self.law, key, value)
        if self.law == "ffdl" and ("ly" in clean or "lu" in clean):
            # The job's defaults for phi1 and rho have the paper's six entries; other orders need theirs.
            n = clean.get("ly", 3) + clean.get("lu", 3)
            clean.setdefault("phi1", [1.0] * n)
            clean.setdefault("rho", [0.05] * n)
        _check_law(self.law, clean)
        if (self.law == "custom") != (self.factory is not None) or (
            self.factory is not None and not callable(self.factory)
        ):
            raise InvalidValueError(
                f"invalid value for 'factory': {self.factory!r} (allowed: a callable making the controller, "
                "with law 'custom' only)",
                "factory",
                repr(self.factory),
                "a callable with law 'custom'",
            )
        if self.factory is not None:
            from lvadcore.loop import as_law

            as_law(self.factory())  # refuse a factory that makes no controller before any batch
            object.__setattr__(self, "update", "beat")  # a custom law is called once per beat
        object.__setattr__(self, "settings", MappingProxyType(clean))
        if not is_real(self.u_scale) or not (
            math.isfinite(float(self.u_scale)) and 1e-3 <= float(self.u_scale) <= 1e6
        ):
            raise InvalidValueError(
                f"invalid value for 'u_scale': {self.u_scale!r} (allowed: finite, 0.001 <= u_scale <= 1e6 "
                "rpm per unit)",
                "u_scale",
                repr(self.u_scale),
                "0.001 <= u_scale <= 1e6",
            )
        object.__setattr__(self, "u_scale", float(self.u_scale))
        if self.feedback == "cnn":
            if self.model is None:
                raise InvalidValueError(
                    "invalid value for 'model': None (allowed: a CNN weight file when feedback is 'cnn')",
                    "model",
                    "None",
                    "a CNN weight file",
                )
            path = Path(self.model)
            if not path.is_file():
                raise FormatError(
                    f"invalid value for 'model': {str(path)!r} is not a file (allowed: a CNN weight file)",
                    field="model",
                    value=str(path),
                    allowed="an existing lvadcore-cnn-1 file",
                )
            from lvadcore.export import load_rust

            # The format, shape and checksum checks, and a kernel set this CPU lacks, before any batch.
            load_rust(path, self.kernels)
            object.__setattr__(self, "model", str(path.resolve()))
        elif self.model is not None:
            object.__setattr__(self, "model", str(Path(self.model).resolve()))

    @property
    def name(self) -> str:
        """The controller name the closed loop reports, e.g. "ffdl-mfac"."""
        return REPORTED_NAME[self.law]

    def with_(self, **changes: Any) -> ControllerConfig:
        """A copy with some fields replaced (checked again)."""
        return replace(self, **changes)

    def job(self) -> dict[str, Any]:
        """The `controller` dict of a `_core` closed_loop job."""
        d: dict[str, Any] = {
            "law": self.law,
            "settings": {k: list(v) if isinstance(v, list) else v for k, v in self.settings.items()},
            "feedback": self.feedback,
            "update": self.update,
            "u_scale": self.u_scale,
        }
        if self.feedback == "cnn":
            d["model_path"] = self.model
            d["kernels"] = self.kernels
        if self.factory is not None:
            from lvadcore.loop import as_law

            d["callback"] = as_law(self.factory())  # a fresh controller for each job
        if self.precision != "f64":
            d["precision"] = self.precision
        if self.cnn_columns and self.feedback == "cnn":
            d["cnn_columns_per_sample"] = self.cnn_columns
        return d

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready record of the configuration."""
        return {
            "law": self.law,
            "settings": {k: list(v) if isinstance(v, list) else v for k, v in self.settings.items()},
            "feedback": self.feedback,
            "model": self.model,
            "kernels": self.kernels,
            "update": self.update,
            "u_scale": self.u_scale,
            **({"factory": _qualname(self.factory)} if self.factory is not None else {}),
            # Only when not the default, so the records of f64 runs are unchanged.
            **({"precision": self.precision} if self.precision != "f64" else {}),
            **({"cnn_columns": self.cnn_columns} if self.cnn_columns else {}),
        }


def _qualname(obj: object) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


__all__ = [
    "FEEDBACKS",
    "LAWS",
    "PAPER_FFDL",
    "PRECISIONS",
    "REPORTED_NAME",
    "SETTINGS",
    "UPDATES",
    "CfdlMfac",
    "ControllerConfig",
    "FfdlMfac",
    "PiController",
]
