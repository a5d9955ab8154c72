"""Hand-written stub of the private Rust extension `lvadcore._core` (checked by mypy.stubtest)."""

import os
from collections.abc import Sequence
from typing import Any, Literal, Required, Self, TypedDict, final

import numpy as np
from numpy.typing import NDArray

from lvadcore.errors import LvadError

__all__ = [
    "DEFAULT_DT",
    "DEFAULT_FS",
    "DEFAULT_SCHEME",
    "DEFAULT_U_SCALE",
    "INLET_SUCTION_MIN_S",
    "KERNELS",
    "SPEED_MAX_RPM",
    "SPEED_MIN_RPM",
    "BatchRunner",
    "CfdlMfac",
    "CnnModel",
    "FfdlMfac",
    "PiController",
    "__version__",
    "beat_columns",
    "channels",
    "check_safety",
    "detect_peaks",
    "mode_causes",
    "parameter_table",
    "preset_names",
    "preset_values",
    "pump_head",
    "run_job",
    "safety_defaults",
    "simulate",
    "validate_params",
]

__version__: str
SPEED_MIN_RPM: float
SPEED_MAX_RPM: float
DEFAULT_DT: float
DEFAULT_SCHEME: str
DEFAULT_FS: float
INLET_SUCTION_MIN_S: float
DEFAULT_U_SCALE: float
KERNELS: tuple[str, ...]

class _ParamRow(TypedDict):
    name: str
    unit: str
    nominal: float
    min: float
    max: float
    table1: int
    source: str
    description: str

class _SimOutput(TypedDict):
    channels: NDArray[np.float64]
    beats: NDArray[np.float64]
    fs: float
    h: float
    volume_error_max: float
    newton_iters_max: int
    rhs_evals: int
    final_state: list[float]

# (name, t0_s, "absolute" | "factor", value, tau_s or 0 for a step)
_ChangeSpec = tuple[str, float, str, float, float]
# (from_compartment, to_compartment, volume_ml, t0_s, tau_s)
_ShiftSpec = tuple[str, str, float, float, float]

def parameter_table() -> list[_ParamRow]: ...
def preset_names() -> list[str]: ...
def preset_values(name: str) -> list[float]: ...
def channels() -> list[tuple[str, str]]: ...
def beat_columns() -> list[tuple[str, str]]: ...
def validate_params(values: Sequence[float]) -> None: ...
def simulate(
    params: Sequence[float],
    speed_segments: Sequence[tuple[float, float]],
    duration: float,
    dt: float = ...,
    fs: float = ...,
    scheme: str = ...,
    changes: Sequence[_ChangeSpec] = ...,
    shifts: Sequence[_ShiftSpec] = ...,
) -> _SimOutput: ...
def pump_head(params: Sequence[float], q_l_min: Sequence[float], rpm: float) -> NDArray[np.float64]: ...

class _Protocol(TypedDict, total=False):
    t_pump_on: float
    t_control: float
    t_end: float
    co_range: tuple[float, float]
    map_range: tuple[float, float]
    target: tuple[float, float]
    grid_step: float
    preload_band: tuple[float, float] | None

class _Controller(TypedDict, total=False):
    law: Literal["ffdl", "cfdl", "pi", "constant", "custom"]
    settings: dict[str, Any]
    callback: Any
    feedback: Literal["measured", "cnn"]
    model_path: str
    update: Literal["sample", "beat"]
    u_scale: float
    target: Literal["measured", "feedback"]
    supervisor: dict[str, float | int | bool]
    impairments: dict[str, float | int]
    precision: Literal["f64", "f32"]
    cnn_columns_per_sample: int

class _Job(TypedDict, total=False):
    params: Required[Sequence[float]]
    kind: Literal["program", "tune", "protocol", "closed_loop"]
    changes: Sequence[_ChangeSpec]
    shifts: Sequence[_ShiftSpec]
    dt: float
    fs: float
    scheme: str
    segments: Sequence[tuple[float, float]]  # kind "program"
    duration: float  # kind "program"
    protocol: _Protocol  # kinds "tune" and "protocol"
    tuned: float | None  # kinds "protocol", "closed_loop": a speed found earlier, skipping the tuning
    controller: _Controller  # kind "closed_loop"

# A simulation dict (_SimOutput), a tuning dict, or a protocol dict, by the job's kind.
_JobOutput = dict[str, Any]

def run_job(job: _Job) -> _JobOutput: ...

@final
class BatchRunner:
    def __new__(cls, jobs: list[_Job], threads: int = 0, backlog: int = 0) -> Self: ...
    @property
    def total(self) -> int: ...
    @property
    def done(self) -> int: ...
    def cancel(self) -> None: ...
    def poll(self) -> list[tuple[int, _JobOutput | None, LvadError | None]]: ...
    def join(self) -> None: ...
    def finished(self) -> bool: ...

def detect_peaks(q_p: Sequence[float], fs: float = ...) -> list[int]: ...
def check_safety(
    supervisor: dict[str, Any] | None = None, impairments: dict[str, Any] | None = None
) -> None: ...
def safety_defaults() -> dict[str, dict[str, Any]]: ...
def mode_causes() -> list[tuple[int, str]]: ...

@final
class CnnModel:
    def __new__(cls, path: str | os.PathLike[str], kernels: str = "auto") -> Self: ...
    @staticmethod
    def from_bytes(data: bytes, kernels: str = "auto") -> CnnModel: ...
    @property
    def kernels(self) -> str: ...
    @property
    def input_length(self) -> int: ...
    @property
    def members(self) -> int: ...
    @property
    def multiply_adds(self) -> int: ...
    @property
    def metadata(self) -> dict[str, str]: ...
    def predict(self, windows: NDArray[np.float64] | NDArray[np.float32]) -> NDArray[np.float64]: ...

@final
class FfdlMfac:
    def __new__(
        cls,
        ly: int = 3,
        lu: int = 3,
        mu: float = 1.0,
        lam: float = 1.0,
        eta: float = 0.3,
        eps: float = 1e-4,
        phi1: Sequence[float] | None = None,
        rho: Sequence[float] | None = None,
        u0: float = 0.0,
        y0: float = 0.0,
        u_min: float | None = None,
        u_max: float | None = None,
    ) -> Self: ...
    def step(self, y: float, y_ref: float) -> float: ...
    def reset(self, u0: float, y0: float) -> None: ...
    @property
    def phi(self) -> list[float]: ...
    @property
    def resets(self) -> int: ...

@final
class CfdlMfac:
    def __new__(
        cls,
        mu: float = 1.0,
        lam: float = 1.0,
        eta: float = 0.3,
        eps: float = 1e-4,
        phi1: float = 1.0,
        rho: float = 0.05,
        u0: float = 0.0,
        y0: float = 0.0,
        u_min: float | None = None,
        u_max: float | None = None,
    ) -> Self: ...
    def step(self, y: float, y_ref: float) -> float: ...
    def reset(self, u0: float, y0: float) -> None: ...
    @property
    def phi(self) -> float: ...
    @property
    def resets(self) -> int: ...

@final
class PiController:
    def __new__(
        cls,
        kp: float,
        ki: float,
        dt: float,
        u0: float = 0.0,
        u_min: float | None = None,
        u_max: float | None = None,
    ) -> Self: ...
    def step(self, y: float, y_ref: float) -> float: ...
    def reset(self, u0: float) -> None: ...
