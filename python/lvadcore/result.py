"""The frozen result of one simulation: named 200 Hz arrays, the per-beat table and run metadata."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from lvadcore._spec import beat_specs
from lvadcore.errors import InvalidValueError

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

# Hazard thresholds on preload (LVEDP), mmHg: below 0 the LV is sucked empty, above 20 it is congested.
SUCTION_BELOW_MMHG = 0.0
CONGESTION_ABOVE_MMHG = 20.0


def inlet_suction(seconds: Any) -> NDArray[np.bool_]:
    """Per beat, from its `inlet_suction_s` (s): whether the pump's inlet suction was active, i.e. LV
    pressure below p_suc for at least `_core.INLET_SUCTION_MIN_S` (docs/model.md, assumption 24)."""
    from lvadcore import _core

    return np.asarray(seconds, dtype=np.float64) >= _core.INLET_SUCTION_MIN_S - 1e-12


# The headline figures with unit-suffixed keys (the CLI's --json and the demo table):
# (key, beat column, label, unit).
HEADLINE: tuple[tuple[str, str, str, str], ...] = (
    ("speed_rpm", "speed_mean", "Pump speed", "rpm"),
    ("hr_bpm", "hr", "Heart rate", "bpm"),
    ("co_l_min", "co", "Cardiac output", "L/min"),
    ("map_mmhg", "map", "Mean aortic pressure", "mmHg"),
    ("preload_mmhg", "preload", "Preload (LVEDP)", "mmHg"),
    ("pump_flow_l_min", "q_p_mean", "Pump flow, mean", "L/min"),
    ("pump_flow_min_l_min", "q_p_min", "Pump flow, min", "L/min"),
    ("pump_flow_max_l_min", "q_p_max", "Pump flow, max", "L/min"),
    ("aortic_valve_flow_l_min", "q_av_mean", "Aortic valve flow", "L/min"),
    ("lap_mmhg", "lap", "Mean left atrial pressure", "mmHg"),
    ("rap_mmhg", "rap", "Mean right atrial pressure", "mmHg"),
    ("mpap_mmhg", "mpap", "Mean pulmonary arterial pressure", "mmHg"),
    ("lvedv_ml", "edv", "LV end-diastolic volume", "mL"),
    ("lvesv_ml", "esv", "LV end-systolic volume", "mL"),
    ("lvp_max_mmhg", "lvp_max", "LV peak pressure", "mmHg"),
    ("suction_fraction", "suction", "Share of beats with suction (LVEDP < 0)", "-"),
    ("congestion_fraction", "congestion", "Share of beats with congestion (LVEDP > 20)", "-"),
)

# The figures `repr` shows: (summary key, label, unit, decimals).
_REPR_FIGURES = (("co", "CO", "L/min", 2), ("map", "MAP", "mmHg", 1), ("preload", "LVEDP", "mmHg", 1))

# Beat columns that are bookkeeping, not physiology: left out of summary().
_NOT_SUMMARISED = ("index", "t_onset")
# Fields held as read-only mappings (mappingproxy does not pickle: see __reduce__).
_MAPPINGS = ("channels", "units", "patient")


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """One run. Channels are attributes and items: `r.p_lv`, `r["q_p"]`; units in `r.units`.

    All arrays are read-only. `beats` is a fresh DataFrame on each access (one row per complete beat,
    columns of `lvadcore._core.beat_columns()` plus the hazard flags `suction` and `congestion`).
    """

    t: NDArray[np.float64]
    channels: Mapping[str, NDArray[np.float64]]
    units: Mapping[str, str]
    beat_rows: NDArray[np.float64]
    fs: float
    h: float
    duration: float
    scheme: str
    speed_segments: tuple[tuple[float, float], ...]
    volume_error_max: float
    newton_iters_max: int
    rhs_evals: int
    final_state: NDArray[np.float64]
    patient: Mapping[str, Any]

    def __getattr__(self, name: str) -> NDArray[np.float64]:
        # Only reached when normal lookup fails; guard against recursion before `channels` exists.
        if name.startswith("_") or name == "channels":
            raise AttributeError(name)
        channels = object.__getattribute__(self, "channels")
        if name in channels:
            return channels[name]  # type: ignore[no-any-return]  # Mapping of arrays
        raise AttributeError(f"{type(self).__name__!r} has no attribute or channel {name!r}")

    def __reduce__(self) -> tuple[Any, tuple[dict[str, Any]]]:
        state = {f.name: getattr(self, f.name) for f in fields(self)}
        for key in _MAPPINGS:
            state[key] = dict(state[key])
        return (_rebuild, (state,))

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        from lvadcore._spec import unknown_name

        if name not in self.channels:
            raise unknown_name("channel", name, self.channels)
        return self.channels[name]

    def __repr__(self) -> str:
        # A short summary: the dataclass's own repr printed every array, about 160,000 characters.
        n = int(self.beat_rows.shape[0])
        speeds = ", ".join(_segment(t, rpm) for t, rpm in self.speed_segments)
        parts = [
            f"{self.duration:g} s at {self.fs:g} Hz",
            f"{self.n_samples} samples",
            f"{n} beats",
            f"{self.scheme} h={self.h * 1e3:g} ms",
            f"speed {speeds or 'off'}",
            f"channels {', '.join(self.channels)}",
        ]
        if n:
            last = min(n, 5)
            s = self.summary(last)
            figures = ", ".join(f"{label} {s[k]:.{d}f} {unit}" for k, label, unit, d in _REPR_FIGURES)
            parts.append(f"mean of the last {last} beats: {figures}")
        return f"{type(self).__name__}({'; '.join(parts)})"

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | set(self.channels))

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def beats(self) -> pd.DataFrame:
        import pandas as pd  # lazily: the CLI and summary() need no pandas

        names = [c for c, _ in beat_specs()]
        df = pd.DataFrame(self.beat_rows.copy(), columns=names)
        df["index"] = df["index"].astype(np.int64)
        df["suction"] = df["preload"] < SUCTION_BELOW_MMHG
        df["congestion"] = df["preload"] > CONGESTION_ABOVE_MMHG
        return df

    @property
    def beat_units(self) -> dict[str, str]:
        return {**dict(beat_specs()), "suction": "bool", "congestion": "bool"}

    def summary(self, last: int = 5) -> dict[str, float]:
        """Means over the last `last` complete beats (hazard flags become the fraction of beats), and
        `n_beats`, the number of beats averaged (an int)."""
        n = int(self.beat_rows.shape[0])
        if isinstance(last, bool) or not isinstance(last, int) or not 1 <= last <= max(n, 1) or n == 0:
            raise InvalidValueError(
                f"invalid value for 'last': {last!r} (allowed: an integer, 1 <= last <= {n}, the number of "
                f"complete beats in this {self.duration:g} s run)",
                field="last",
                value=repr(last),
                allowed=f"1 <= last <= {n}",
            )
        names = [c for c, _ in beat_specs()]
        tail = self.beat_rows[-last:]
        out = {name: float(tail[:, i].mean()) for i, name in enumerate(names) if name not in _NOT_SUMMARISED}
        preload = tail[:, names.index("preload")]
        out["suction"] = float(np.mean(preload < SUCTION_BELOW_MMHG))
        out["congestion"] = float(np.mean(preload > CONGESTION_ABOVE_MMHG))
        out["n_beats"] = last
        return out

    def headline(self, last: int = 5) -> dict[str, float]:
        """`summary(last)` under unit-suffixed keys (`co_l_min`, `map_mmhg`, ...; see `HEADLINE`)."""
        s = self.summary(last)
        return {key: s[col] for key, col, _, _ in HEADLINE}

    def to_pandas(self) -> pd.DataFrame:
        """The 200 Hz channels as a DataFrame indexed by `t` (s)."""
        import pandas as pd

        df = pd.DataFrame({name: arr.copy() for name, arr in self.channels.items()})
        df.index = pd.Index(self.t.copy(), name="t")
        return df

    def plot(self, path: str | Path | None = None) -> Figure:
        """Waveforms and the pressure-volume loop (needs matplotlib: `pip install lvadcore[plot]`).

        Returns the matplotlib Figure; with `path` it is also saved there.
        """
        from lvadcore.plots import plot_result

        return plot_result(self, path)


def _segment(t: float, rpm: float) -> str:
    """One speed segment for `repr`: "2800 rpm", "off", "3000 rpm from 25 s"."""
    speed = f"{rpm:g} rpm" if rpm else "off"
    return f"{speed} from {t:g} s" if t else speed


def _rebuild(state: dict[str, Any]) -> SimulationResult:
    """Unpickle: restore the read-only mappings and arrays."""
    for key in _MAPPINGS:
        state[key] = MappingProxyType(state[key])
    arrays = [state["t"], state["beat_rows"], state["final_state"], *state["channels"].values()]
    for arr in arrays:
        arr.setflags(write=False)
    return SimulationResult(**state)
