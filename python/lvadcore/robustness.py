"""Accuracy of the preload CNN against pump-flow impairments: white noise, bias and scale error.

The CNN is trained and tested on an ideal (simulated) flow signal; a real HVAD flow reading is itself
an estimate (reference levels: the paper's 0.38 L/min, the HVAD manual's error bound max(1 L/min,
20 %), 1.63 L/min RMSE measured for HeartMate 3). This module measures how the estimator degrades.

Impairment of one window `x` (L/min), in this order:

    x' = scale * x + bias + noise,   noise ~ N(0, noise_sd^2) i.i.d. per sample (white at 200 Hz)

The noise of level `i` (0-based position in the list of levels) is drawn from
`numpy.random.default_rng([seed, i])`, chunk after chunk of windows in their order, so one seed and
one list give the same table on every run and every machine; levels do not share draws.

Optionally the impaired windows are smoothed before the CNN by a centred moving average of `smooth`
samples (edges replicated): a mitigation to compare against, not part of the shipped estimator.

Each level is scored with `lvadcore.metrics.agreement` (R, RMSE, RPC, CV, bias) over all windows and
per scenario. Inference is the Rust `_core.CnnModel` (numpy `NumpyCnn` when the extension lacks it).
Numpy only, no torch; the plot needs matplotlib.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from lvadcore.errors import FormatError, InvalidValueError, ShapeError
from lvadcore.metrics import agreement
from lvadcore.windows import Windows, WindowSettings, load_cohort

if TYPE_CHECKING:
    from lvadcore.conformal import Calibration

# The default sweep: clean, small, the paper's 0.38 L/min, the 1 L/min of the HVAD manual's error
# bound, and the 1.6 L/min RMSE measured for HeartMate 3 flow estimates.
DEFAULT_NOISE: tuple[float, ...] = (0.0, 0.1, 0.2, 0.38, 0.5, 1.0, 1.6)
MAX_NOISE_SD = 10.0  # L/min; a pump flow is a few L/min, so larger is a typo
SCALE_RANGE = (0.1, 10.0)
MAX_ABS_BIAS = 10.0  # L/min
CHUNK = 8192  # windows per inference call (bounds the memory of the noisy copy)


def _check_finite_range(name: str, value: Any, lo: float, hi: float, allowed: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidValueError(
            f"invalid value for {name!r}: {value!r} (allowed: {allowed})",
            field=name,
            value=repr(value),
            allowed=allowed,
        ) from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise InvalidValueError(
            f"invalid value for {name!r}: {value!r} (allowed: {allowed})",
            field=name,
            value=repr(value),
            allowed=allowed,
        )
    return v


@dataclass(frozen=True)
class Impairment:
    """One flow impairment: `x' = scale * x + bias + N(0, noise_sd^2)`, all in L/min."""

    noise_sd: float = 0.0
    bias: float = 0.0
    scale: float = 1.0

    def __post_init__(self) -> None:
        _check_finite_range(
            "noise_sd", self.noise_sd, 0.0, MAX_NOISE_SD, f"finite, 0 <= SD <= {MAX_NOISE_SD} L/min"
        )
        _check_finite_range(
            "bias", self.bias, -MAX_ABS_BIAS, MAX_ABS_BIAS, f"finite, |bias| <= {MAX_ABS_BIAS} L/min"
        )
        lo, hi = SCALE_RANGE
        _check_finite_range("scale", self.scale, lo, hi, f"finite, {lo} <= scale <= {hi}")

    def apply(self, x: NDArray[np.floating[Any]], rng: np.random.Generator) -> NDArray[np.float32]:
        """The impaired copy of windows `x` (float32); draws `x.size` normals only if noise_sd > 0."""
        out = np.asarray(x, dtype=np.float32)
        if self.scale != 1.0 or self.bias != 0.0:
            out = (out * np.float32(self.scale) + np.float32(self.bias)).astype(np.float32)
        if self.noise_sd > 0.0:
            out = out + (self.noise_sd * rng.standard_normal(out.shape)).astype(np.float32)
        return np.ascontiguousarray(out, dtype=np.float32)


def check_smooth(smooth: Any, length: int = 600) -> int:
    if isinstance(smooth, bool) or not isinstance(smooth, int | np.integer) or not 1 <= smooth <= length:
        raise InvalidValueError(
            f"invalid value for 'smooth': {smooth!r} (allowed: an integer 1..{length}; 1 is off)",
            field="smooth",
            value=repr(smooth),
            allowed=f"integer 1..{length}",
        )
    return int(smooth)


def moving_average(x: NDArray[np.floating[Any]], k: int) -> NDArray[np.float32]:
    """Centred moving average of `k` samples along each window, the edges replicated (k = 1: a copy)."""
    a = np.asarray(x, dtype=np.float32)
    if k <= 1:
        return a.copy()
    pad = np.pad(a.astype(np.float64), ((0, 0), (k // 2, k - 1 - k // 2)), mode="edge")
    c = np.concatenate([np.zeros((len(a), 1)), np.cumsum(pad, axis=1)], axis=1)
    out: NDArray[np.float32] = ((c[:, k:] - c[:, :-k]) / k).astype(np.float32)
    return out


def parse_levels(text: str | Sequence[float]) -> tuple[float, ...]:
    """Noise SDs from '0,0.1,0.38' (or a sequence): each finite and in [0, MAX_NOISE_SD], at least one."""
    items: Sequence[Any] = [t for t in text.split(",") if t.strip()] if isinstance(text, str) else text
    if len(items) == 0:
        raise InvalidValueError(
            f"invalid value for 'noise': {text!r} (allowed: one or more SDs in L/min, e.g. 0,0.1,0.38)",
            field="noise",
            value=repr(text),
            allowed="comma-separated SDs",
        )
    allowed = f"finite, 0 <= SD <= {MAX_NOISE_SD} L/min"
    return tuple(
        _check_finite_range("noise", t.strip() if isinstance(t, str) else t, 0.0, MAX_NOISE_SD, allowed)
        for t in items
    )


def load_engine(model: str | Path) -> Any:
    """The fastest CNN engine of a weight file, checked (`export.load_estimator`)."""
    from lvadcore.export import load_estimator

    return load_estimator(model)


def predict_impaired(
    engine: Any,
    x: NDArray[np.floating[Any]],
    impairment: Impairment,
    rng: np.random.Generator,
    smooth: int = 1,
) -> NDArray[np.float64]:
    """Estimates (mmHg) of the impaired (then smoothed) windows, chunk by chunk (same draws as one chunk)."""
    if x.ndim != 2:
        raise ShapeError(
            f"invalid shape for 'windows': {x.shape} (allowed: (n, length))",
            field="windows",
            value=str(x.shape),
            allowed="(n, length)",
        )
    k = check_smooth(smooth, x.shape[1])
    out = []
    for s in range(0, len(x), CHUNK):
        xi = impairment.apply(x[s : s + CHUNK], rng)
        out.append(np.asarray(engine.predict(moving_average(xi, k) if k > 1 else xi), dtype=np.float64))
    return np.concatenate(out) if out else np.zeros(0)


def level_rng(seed: int, level: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(level)])


@dataclass
class SweepResult:
    """One row per impairment: the metrics over all windows, and RMSE / bias per scenario."""

    rows: list[dict[str, float]]
    per_scenario: list[dict[str, dict[str, float]]]
    meta: dict[str, Any]

    def frame(self) -> Any:
        import pandas as pd

        return pd.DataFrame(self.rows)

    def to_dict(self) -> dict[str, Any]:
        return {"meta": self.meta, "rows": self.rows, "per_scenario": self.per_scenario}

    def markdown(self) -> str:
        cov = bool(self.rows) and "coverage" in self.rows[0]
        head = "| noise SD (L/min) | flow bias (L/min) | flow scale | R | RMSE (mmHg) | bias (mmHg) |"
        head += " RPC (mmHg) |"
        head += " interval coverage (%) | n |" if cov else " n |"
        lines = [head, "|" + "---|" * (9 if cov else 8)]
        for r in self.rows:
            c = f" {100 * r['coverage']:.1f} |" if cov else ""
            lines.append(
                f"| {r['noise_sd']:g} | {r['flow_bias']:g} | {r['flow_scale']:g} | {r['r']:.3f} | "
                f"{r['rmse']:.2f} | {r['bias']:+.2f} | {r['rpc']:.2f} |{c} {int(r['n'])} |"
            )
        return "\n".join(lines) + "\n"


def sweep(
    engine: Any,
    windows: Windows,
    noise: Sequence[float] = DEFAULT_NOISE,
    *,
    bias: float = 0.0,
    scale: float = 1.0,
    seed: int = 0,
    calibration: Calibration | None = None,
    smooth: int = 1,
) -> SweepResult:
    """Score `engine` (anything with `.predict(windows) -> mmHg`) on `windows` at each noise SD.

    With a conformal `calibration` (made on clean flow), each row also has the coverage and mean
    width of its intervals on the impaired windows.
    """
    levels = parse_levels(noise)
    if len(windows) < 2:
        raise ShapeError(
            f"invalid value for 'windows': {len(windows)} windows (allowed: at least 2)",
            field="windows",
            value=str(len(windows)),
            allowed=">= 2",
        )
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
        raise InvalidValueError(
            f"invalid value for 'seed': {seed!r} (allowed: an integer >= 0)",
            field="seed",
            value=repr(seed),
            allowed="integer >= 0",
        )
    scenarios = [str(s) for s in np.unique(windows.scenario)]
    rows: list[dict[str, float]] = []
    per: list[dict[str, dict[str, float]]] = []
    for i, sd in enumerate(levels):
        imp = Impairment(noise_sd=sd, bias=bias, scale=scale)
        est = predict_impaired(engine, windows.x, imp, level_rng(seed, i), smooth)
        m = agreement(est, windows.y)
        row = {"noise_sd": sd, "flow_bias": imp.bias, "flow_scale": imp.scale, **m}
        if calibration is not None:
            from lvadcore.conformal import coverage

            c = coverage(calibration, est, windows.y)
            row["coverage"], row["mean_width"] = c["coverage"], c["mean_width"]
        rows.append(row)
        sc: dict[str, dict[str, float]] = {}
        for s in scenarios:
            mask = windows.scenario == s
            if mask.sum() >= 2:
                sm = agreement(est[mask], windows.y[mask])
                sc[s] = {"rmse": sm["rmse"], "bias": sm["bias"], "r": sm["r"], "n": sm["n"]}
        per.append(sc)
    meta = {
        "seed": int(seed),
        "noise_sd": list(levels),
        "flow_bias": float(bias),
        "flow_scale": float(scale),
        "smooth": int(smooth),
        "windows": len(windows),
        "patients": int(np.unique(windows.patient_id).size),
        "runs": int(np.unique(windows.run_id).size),
        "rule": "x' = scale * x + bias + N(0, sd^2) per sample; level i drawn from default_rng([seed, i])",
    }
    return SweepResult(rows, per, meta)


def plot(result: SweepResult | Mapping[str, SweepResult], path: str | Path, title: str = "") -> Path:
    """RMSE of the estimate against the flow-noise SD; one result also draws |bias|, a mapping
    `{label: result}` draws one RMSE curve per entry (e.g. with and without augmentation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = dict(result) if isinstance(result, Mapping) else {"RMSE": result}
    fig, ax = plt.subplots(figsize=(5.5, 4) if len(curves) == 1 else (6.0, 5.0))
    sd_all: list[float] = []
    for label, res in curves.items():
        sd = [r["noise_sd"] for r in res.rows]
        sd_all += sd
        ax.plot(sd, [r["rmse"] for r in res.rows], "o-", label=label if len(curves) > 1 else "RMSE")
    if len(curves) == 1:
        res = next(iter(curves.values()))
        ax.plot([r["noise_sd"] for r in res.rows], [abs(r["bias"]) for r in res.rows], "s--", label="|bias|")
    ax.set_xlabel("white noise SD on pump flow (L/min)")
    ax.set_ylabel("preload RMSE (mmHg)" if len(curves) > 1 else "preload error (mmHg)")
    ax.set_ylim(bottom=0)
    for x_ref, name in ((0.38, "paper 0.38"), (1.0, "1 L/min"), (1.6, "1.6 L/min")):
        if sd_all and min(sd_all) <= x_ref <= max(sd_all):
            ax.axvline(x_ref, color="0.7", linewidth=0.8, zorder=0)
            ax.text(x_ref, ax.get_ylim()[1], name, rotation=90, va="top", ha="right", fontsize=7)
    if len(curves) == 1:
        ax.legend(fontsize=8)
    else:  # below the axes, clear of the curves and the reference lines
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    ax.set_title(title or "CNN preload error vs flow noise", fontsize=10)
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def load_result(path: str | Path) -> SweepResult:
    """A `SweepResult` back from the robustness.json that `run_robustness` writes."""
    try:
        doc = json.loads(Path(path).read_text())
        return SweepResult(doc["rows"], doc["per_scenario"], doc["meta"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise FormatError(
            f"cannot read robustness result {str(path)!r}: {e} (allowed: a robustness.json file)",
            field="path",
            value=str(path),
            allowed="robustness.json",
        ) from None


def data_provenance(data: str | Path) -> dict[str, Any]:
    """The generating command of a cohort directory (from its manifest.json), to show which patients
    it holds (e.g. `--disjoint-from` the training cohort); empty if there is no readable manifest."""
    try:
        doc = json.loads((Path(data) / "manifest.json").read_text())
        cohort = doc.get("config", {}).get("cohort", {})
        return {
            "command": doc.get("command"),
            "seed": cohort.get("seed"),
            "n_patients": cohort.get("n_patients"),
        }
    except (OSError, ValueError, AttributeError):
        return {}


def run_robustness(
    model: str | Path,
    data: str | Path | Windows,
    out: str | Path,
    noise: Sequence[float] = DEFAULT_NOISE,
    *,
    bias: float = 0.0,
    scale: float = 1.0,
    seed: int = 0,
    settings: WindowSettings | None = None,
    make_plot: bool = True,
    calibration: Calibration | None = None,
    smooth: int = 1,
) -> SweepResult:
    """Sweep a weight file over a cohort's windows; write robustness.{csv,json,md} (and .png) to `out`."""
    windows = data if isinstance(data, Windows) else load_cohort(data, settings or WindowSettings())
    engine = load_engine(model)
    res = sweep(
        engine, windows, noise, bias=bias, scale=scale, seed=seed, calibration=calibration, smooth=smooth
    )
    res.meta["model"] = str(model)
    res.meta["data"] = "<in memory>" if isinstance(data, Windows) else str(data)
    if not isinstance(data, Windows):
        res.meta["data_provenance"] = data_provenance(data)
    res.meta["engine"] = type(engine).__name__
    o = Path(out)
    o.mkdir(parents=True, exist_ok=True)
    res.frame().to_csv(o / "robustness.csv", index=False, float_format="%.5g")
    (o / "robustness.json").write_text(json.dumps(res.to_dict(), indent=1))
    (o / "robustness.md").write_text(res.markdown())
    if make_plot:
        try:
            plot(res, o / "robustness.png")
        except ImportError:
            pass
    return res


__all__ = [
    "DEFAULT_NOISE",
    "Impairment",
    "SweepResult",
    "check_smooth",
    "data_provenance",
    "level_rng",
    "load_engine",
    "load_result",
    "moving_average",
    "parse_levels",
    "plot",
    "predict_impaired",
    "run_robustness",
    "sweep",
]
