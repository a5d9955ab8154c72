"""Affine output recalibration of a CNN weight file: `estimate' = a + b x estimate`, folded into the file.

A network trained with weight decay (AdamW, `lvadcore train --weight-decay`) pulls its output weights
toward zero, and with them its estimates toward the label mean: it over-reads low preloads and
under-reads high ones, on the very windows it was trained on (the shipped pair, before this step, on
its 300 training patients: slope of the labels on the estimates 1.038, bias -0.69 mmHg at 25-30 mmHg
and -1.31 mmHg above 30 mmHg). Refitting the
output's scale and offset by least squares (the labels regressed on the file's own estimates) takes
that shrinkage out at no cost per beat: every network's `output_mean` and `output_std` are rewritten,
`output_mean' = a + b x output_mean` and `output_std' = b x output_std`, so the ensemble mean and every
engine (Rust, numpy, the closed loop) give `a + b x` the old estimate. The weight tensors, and so their
checksums, are unchanged; the fit is recorded in the file's train_info under "recalibration" (a list:
a file recalibrated again composes the maps), with the windows' cohort seeds and directories added to
the ones the file already records, so `lvadcore evaluate` refuses those cohorts as test cohorts.

The data may be the model's own training windows (the in-sample map that undoes the shrinkage) or a
held-out cohort (the map that is best for unseen patients, if that cohort is like them). The slope
must lie in `SLOPE_RANGE`: outside it the windows are not the kind the model estimates, and the file
is not written."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lvadcore.errors import InvalidValueError, ShapeError
from lvadcore.export import train_info_of
from lvadcore.metrics import agreement

#: The slopes `recalibrate` accepts: a map outside them says the data do not match the model.
SLOPE_RANGE = (0.5, 2.0)
#: Label bands (mmHg) of the bias table `Recalibration.bands` reports, before and after.
BANDS = (
    (-10.0, 0.0),
    (0.0, 5.0),
    (5.0, 10.0),
    (10.0, 15.0),
    (15.0, 20.0),
    (20.0, 25.0),
    (25.0, 30.0),
    (30.0, 80.0),
)


@dataclass(frozen=True)
class Recalibration:
    """The affine map fitted on `n` windows and the agreement before and after it."""

    intercept: float  # a, mmHg
    slope: float  # b
    n: int
    before: dict[str, float]
    after: dict[str, float]
    bands: list[dict[str, float]]  # per label band: lo, hi, n, bias before, bias after (mmHg)

    def apply(self, estimate: ArrayLike) -> NDArray[np.float64]:
        return self.intercept + self.slope * np.asarray(estimate, dtype=np.float64)

    def entry(self, data: Sequence[str] = (), cohort_seeds: Sequence[int] = ()) -> dict[str, Any]:
        """The record of this fit a file's train_info keeps under "recalibration" (a list)."""
        return {
            "intercept": self.intercept,
            "slope": self.slope,
            "n": self.n,
            "data": list(data),
            "cohort_seeds": [int(s) for s in cohort_seeds],
            "before": self.before,
            "after": self.after,
        }

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def fit_affine(estimate: ArrayLike, measured: ArrayLike) -> Recalibration:
    """Least-squares `measured ~ a + b x estimate` (both in mmHg, one entry per window)."""
    est = np.asarray(estimate, dtype=np.float64)
    meas = np.asarray(measured, dtype=np.float64)
    if est.ndim != 1 or est.shape != meas.shape or est.size < 2:
        raise ShapeError(
            f"invalid shapes: estimate {est.shape}, measured {meas.shape} (allowed: equal lengths >= 2)",
            field="measured",
            value=str(meas.shape),
            allowed="1-D, the estimate's length, >= 2",
        )
    if not (np.isfinite(est).all() and np.isfinite(meas).all()):
        raise InvalidValueError(
            "invalid value for 'measured': non-finite estimates or labels (allowed: finite values)",
            field="measured",
            value="non-finite",
            allowed="finite",
        )
    centred = est - est.mean()
    ss = float(centred @ centred)
    if not ss > 1e-12 * est.size:
        raise InvalidValueError(
            f"invalid value for 'estimate': all {est.size} estimates equal {est[0]:.4g} (allowed: estimates "
            "that vary, so a slope can be fitted)",
            field="estimate",
            value=f"{est[0]:.4g}",
            allowed="varying estimates",
        )
    slope = float(centred @ (meas - meas.mean())) / ss
    intercept = float(meas.mean() - slope * est.mean())
    after = intercept + slope * est
    bands = []
    for lo, hi in BANDS:
        m = (meas >= lo) & (meas < hi)
        if m.any():
            err0, err1 = est[m] - meas[m], after[m] - meas[m]
            bands.append(
                {
                    "lo": lo,
                    "hi": hi,
                    "n": int(m.sum()),
                    "bias_before": float(err0.mean()),
                    "bias_after": float(err1.mean()),
                }
            )
    return Recalibration(intercept, slope, int(est.size), agreement(est, meas), agreement(after, meas), bands)


def check_slope(fit: Recalibration) -> None:
    """An `InvalidValueError` if the fitted slope is outside `SLOPE_RANGE`."""
    lo, hi = SLOPE_RANGE
    if not lo <= fit.slope <= hi:
        raise InvalidValueError(
            f"invalid value for 'slope': {fit.slope:.4g} fitted on {fit.n} windows (allowed: {lo:g} to "
            f"{hi:g}; outside it the windows are not the kind this model estimates)",
            field="slope",
            value=f"{fit.slope:.6g}",
            allowed=f"{lo:g}..{hi:g}",
        )


def check_out(out: str | Path) -> Path:
    """`out` as a path, or an `InvalidValueError` if something is there (it would be replaced)."""
    target = Path(out)
    if target.exists():
        raise InvalidValueError(
            f"invalid value for 'out': {str(target)!r} exists (allowed: a new path; the file there is kept)",
            field="out",
            value=str(target),
            allowed="a path that does not exist",
        )
    return target


def _networks(meta: dict[str, str]) -> list[str]:
    """The metadata key prefix of each network of a one-network or ensemble file."""
    if "members" in meta:
        return [f"members.{m}." for m in range(int(meta["members"]))]
    return [""]


def recalibrate(
    model: str | Path,
    windows: NDArray[np.floating[Any]],
    labels: ArrayLike,
    out: str | Path,
    *,
    data: Sequence[str] = (),
    cohort_seeds: Sequence[int] = (),
) -> Recalibration:
    """Fit `labels ~ a + b x estimate` on the `windows` (n, input length; pump flow, L/min) with the
    file `model`'s own estimates (Rust engine if built), and write the recalibrated file to `out`.

    `out` must not exist (the file it would replace, the input included, is kept); nothing is
    written when the fit fails or its slope is outside `SLOPE_RANGE`. `data` and `cohort_seeds`
    name the windows' cohorts for the file's record. Returns the fit (measured on `windows`)."""
    from lvadcore.export import load_estimator, read_safetensors, write_safetensors

    target = check_out(out)
    x = np.asarray(windows)
    y = np.asarray(labels, dtype=np.float64)
    if x.ndim != 2 or y.shape != (len(x),):
        raise ShapeError(
            f"invalid shape for 'windows': {x.shape} with labels {y.shape} (allowed: (n, length) and (n,))",
            field="windows",
            value=str(x.shape),
            allowed="(n, length) and labels (n,)",
        )
    estimator = load_estimator(model)
    fit = fit_affine(estimator.predict(x), y)
    check_slope(fit)
    tensors, meta = read_safetensors(model)
    for prefix in _networks(meta):
        mean, std = float(meta[prefix + "output_mean"]), float(meta[prefix + "output_std"])
        meta[prefix + "output_mean"] = repr(fit.intercept + fit.slope * mean)
        meta[prefix + "output_std"] = repr(fit.slope * std)
    meta["train_info"] = json.dumps(_record(meta, fit, data, cohort_seeds))
    write_safetensors(tensors, meta, target)
    return fit


def history_in(meta: Mapping[str, str]) -> list[dict[str, Any]]:
    """The "recalibration" entries of a CNN file's metadata `meta` (empty: never recalibrated)."""
    history = train_info_of(meta).get("recalibration")
    return [h for h in history if isinstance(h, dict)] if isinstance(history, list) else []


def _record(
    meta: Mapping[str, str], fit: Recalibration, data: Sequence[str], cohort_seeds: Sequence[int]
) -> dict[str, Any]:
    """The train_info of `meta` with the fit appended to "recalibration" and the windows' cohorts added
    to "data" and "cohort_seeds" (see `lvadcore.export.training_cohorts`)."""
    info = train_info_of(meta)
    info["recalibration"] = [*history_in(meta), fit.entry(data, cohort_seeds)]
    named = info.get("data")
    dirs = [named] if isinstance(named, str) else named if isinstance(named, list) else []
    dirs += [d for d in data if d not in dirs]
    if dirs:
        info["data"] = dirs[0] if len(dirs) == 1 else dirs
    seeds = info.get("cohort_seeds")
    known = [s for s in seeds if isinstance(s, int)] if isinstance(seeds, list) else []
    info["cohort_seeds"] = sorted(set(known) | {int(s) for s in cohort_seeds})
    return info


def recalibration_history(model: str | Path) -> list[dict[str, Any]]:
    """The "recalibration" entries a CNN file's train_info records (empty: never recalibrated)."""
    from lvadcore.export import read_safetensors

    return history_in(read_safetensors(model)[1])


__all__ = [
    "BANDS",
    "SLOPE_RANGE",
    "Recalibration",
    "check_out",
    "check_slope",
    "fit_affine",
    "history_in",
    "recalibrate",
    "recalibration_history",
]
