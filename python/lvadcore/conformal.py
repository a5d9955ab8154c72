"""Prediction intervals for the preload CNN by split conformal prediction on patient-grouped data.

Split conformal (absolute residual score). With a fixed model `f`, calibration windows `i = 1..n`
and scores `s_i = |y_i - f(x_i)|`, the half-width is the k-th smallest score with

    k = ceil((n + 1) (1 - alpha)),

the finite-sample corrected (1 - alpha) quantile, i.e. the empirical quantile at level
(n + 1)(1 - alpha)/n. If calibration and test points are exchangeable, `f(x) +/- q` covers a new label
with probability at least 1 - alpha (and less than 1 - alpha + 1/(n + 1) without ties). `k > n`
(fewer than 1/alpha - 1 points) leaves no finite quantile and is refused.

Patients, not windows. Windows of one patient are strongly correlated (same heart, same run), so the
unit that is exchangeable is the patient: calibration and test sets here are disjoint sets of
patients (`patient_split`), and the calibration data must be patients the model never saw in
training. With window-level scores pooled over calibration patients the guarantee holds for a random
window of a new patient only approximately; the measured coverage on disjoint test patients is what
counts, and it varies from split to split mostly through the few patients in each half
(`repeated_splits` reports that spread).

Normalised (locally adaptive) variant. Scores `s_i = |y_i - f(x_i)| / sigma(f(x_i))` with a
difficulty model `sigma(yhat) = max(floor, a + b * yhat)`, fitted by least squares of |residual| on
the estimate over one part of the calibration patients (`fit_fraction`); the quantile `q` comes from
the other part, so the scores of the quantile set do not depend on their own labels. The interval is
`f(x) +/- q * sigma(f(x))`: wider where the estimate is high (where the CNN's errors are larger).

A `Calibration` is stored as a small JSON document (`save` / `load`), by default next to its weight
file as `<model stem>.conformal.json`, with the model's checksum so it is not applied to another
model. `interval(model, windows)` returns estimate, lower and upper bound. Numpy only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lvadcore.errors import FormatError, InvalidValueError, ShapeError

F64 = NDArray[np.float64]
METHODS: tuple[str, ...] = ("absolute", "normalised")
CALIBRATION_FORMAT = "lvadcore-conformal-1"
_TOL = 1e-9  # (n + 1)(1 - alpha) is computed in floating point; 10 * 0.9 must give 9, not 10


def _check_alpha(alpha: float) -> float:
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        a = float("nan")
    if not (math.isfinite(a) and 0.0 < a < 1.0):
        raise InvalidValueError(
            f"invalid value for 'alpha': {alpha!r} (allowed: 0 < alpha < 1, e.g. 0.1 for 90 % intervals)",
            field="alpha",
            value=repr(alpha),
            allowed="0 < alpha < 1",
        )
    return a


def _check_fraction(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (math.isfinite(v) and 0.0 < v < 1.0):
        raise InvalidValueError(
            f"invalid value for {name!r}: {value!r} (allowed: 0 < fraction < 1)",
            field=name,
            value=repr(value),
            allowed="0 < fraction < 1",
        )
    return v


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise InvalidValueError(
            f"invalid value for 'method': {method!r} (allowed: {', '.join(METHODS)})",
            field="method",
            value=repr(method),
            allowed=", ".join(METHODS),
        )
    return method


def _vector(name: str, a: ArrayLike) -> F64:
    v = np.asarray(a, dtype=np.float64)
    if v.ndim != 1:
        raise ShapeError(
            f"invalid shape for {name!r}: {v.shape} (allowed: 1-D)",
            field=name,
            value=str(v.shape),
            allowed="1-D",
        )
    if not np.all(np.isfinite(v)):
        bad = int(np.flatnonzero(~np.isfinite(v))[0])
        raise InvalidValueError(
            f"invalid value for {name!r}: {v[bad]!r} at index {bad} (allowed: finite numbers)",
            field=name,
            value=repr(float(v[bad])),
            allowed="finite",
        )
    return v


def quantile_rank(n: int, alpha: float) -> int:
    """k = ceil((n + 1)(1 - alpha)), the 1-based rank of the conformal quantile among n scores."""
    a = _check_alpha(alpha)
    k = math.ceil((n + 1) * (1.0 - a) - _TOL)
    if n < 1 or k > n:
        need = math.ceil((1.0 - a) / a - _TOL)
        raise InvalidValueError(
            f"invalid value for 'scores': {n} calibration points for alpha {a} (allowed: at least {need}, "
            "so that ceil((n + 1)(1 - alpha)) <= n)",
            field="scores",
            value=str(n),
            allowed=f">= {need} points",
        )
    return k


def conformal_quantile(scores: ArrayLike, alpha: float) -> float:
    """The k-th smallest score, k = ceil((n + 1)(1 - alpha)) (see the module doc)."""
    s = _vector("scores", scores)
    if np.any(s < 0):
        raise InvalidValueError(
            f"invalid value for 'scores': {float(s.min())!r} (allowed: scores >= 0)",
            field="scores",
            value=repr(float(s.min())),
            allowed=">= 0",
        )
    k = quantile_rank(s.size, alpha)
    return float(np.partition(s, k - 1)[k - 1])


def patient_split(
    patient_id: ArrayLike, cal_fraction: float = 0.5, seed: int = 0
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(calibration index, test index) of windows, splitting patients (never a patient in both).

    The unique patients are shuffled by `numpy.random.default_rng(seed)`; the first
    `round(cal_fraction * n_patients)` (at least 1, at most n - 1) are calibration patients.
    """
    f = _check_fraction("cal_fraction", cal_fraction)
    pid = np.asarray(patient_id)
    unique = np.unique(pid)
    if unique.size < 2:
        raise InvalidValueError(
            f"invalid value for 'patient_id': {unique.size} patient(s) (allowed: at least 2, so that "
            "calibration and test patients can differ)",
            field="patient_id",
            value=str(unique.size),
            allowed=">= 2 patients",
        )
    n_cal = min(max(round(f * unique.size), 1), unique.size - 1)
    cal_patients = np.random.default_rng(seed).permutation(unique)[:n_cal]
    is_cal = np.isin(pid, cal_patients)
    return np.flatnonzero(is_cal).astype(np.int64), np.flatnonzero(~is_cal).astype(np.int64)


@dataclass(frozen=True)
class Calibration:
    """A calibrated interval rule: `estimate +/- q * sigma(estimate)` (sigma = 1 for 'absolute')."""

    alpha: float
    method: str
    q: float
    scale_a: float = 1.0
    scale_b: float = 0.0
    scale_floor: float = 1.0
    n_calibration: int = 0
    model_checksum: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_alpha(self.alpha)
        _check_method(self.method)
        for name in ("q", "scale_a", "scale_b", "scale_floor"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise InvalidValueError(
                    f"invalid value for {name!r}: {v!r} (allowed: a finite number)",
                    field=name,
                    value=repr(v),
                    allowed="finite",
                )
        if self.q < 0 or self.scale_floor <= 0:
            name, v = ("q", self.q) if self.q < 0 else ("scale_floor", self.scale_floor)
            raise InvalidValueError(
                f"invalid value for {name!r}: {v!r} (allowed: q >= 0, scale_floor > 0)",
                field=name,
                value=repr(v),
                allowed="q >= 0, scale_floor > 0",
            )

    def sigma(self, estimate: ArrayLike) -> F64:
        e = np.asarray(estimate, dtype=np.float64)
        if self.method == "absolute":
            return np.ones_like(e)
        out: F64 = np.maximum(self.scale_floor, self.scale_a + self.scale_b * e)
        return out

    def half_width(self, estimate: ArrayLike) -> F64:
        out: F64 = self.q * self.sigma(estimate)
        return out

    def bounds(self, estimate: ArrayLike) -> tuple[F64, F64]:
        e = np.asarray(estimate, dtype=np.float64)
        h = self.half_width(e)
        return e - h, e + h

    def to_dict(self) -> dict[str, Any]:
        return {"format": CALIBRATION_FORMAT, **asdict(self)}

    def save(self, path: str | Path) -> Path:
        """Write the JSON document atomically (temporary file, then rename)."""
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        tmp.replace(p)
        return p

    @staticmethod
    def load(path: str | Path) -> Calibration:
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise FormatError(
                f"cannot read calibration file {str(path)!r}: {e} "
                f"(allowed: a '{CALIBRATION_FORMAT}' JSON file)",
                field="calibration",
                value=str(path),
                allowed=f"{CALIBRATION_FORMAT} JSON",
            ) from None
        if not isinstance(doc, dict) or doc.get("format") != CALIBRATION_FORMAT:
            got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
            raise FormatError(
                f"invalid calibration file {str(path)!r}: format {got!r} (allowed: {CALIBRATION_FORMAT!r})",
                field="format",
                value=repr(got),
                allowed=CALIBRATION_FORMAT,
            )
        names = {f for f in Calibration.__dataclass_fields__}
        try:
            return Calibration(**{k: v for k, v in doc.items() if k in names})
        except TypeError as e:
            raise FormatError(
                f"invalid calibration file {str(path)!r}: {e} (allowed: alpha, method and q present)",
                field="calibration",
                value=str(path),
                allowed="alpha, method, q",
            ) from None


def fit_scale(estimate: ArrayLike, residual: ArrayLike) -> tuple[float, float, float]:
    """(a, b, floor) of sigma(yhat) = max(floor, a + b yhat): least squares of |residual| on yhat.

    floor = 0.1 x the mean |residual| (at least 1e-6), so sigma stays positive everywhere.
    """
    e = _vector("estimate", estimate)
    r = np.abs(_vector("residual", residual))
    if e.size != r.size or e.size < 2:
        raise ShapeError(
            f"invalid shapes: estimate {e.shape}, residual {r.shape} (allowed: equal lengths >= 2)",
            field="estimate",
            value=str(e.shape),
            allowed="same length as residual, >= 2",
        )
    design = np.column_stack([np.ones_like(e), e])
    (a, b), *_ = np.linalg.lstsq(design, r, rcond=None)
    floor = max(0.1 * float(r.mean()), 1e-6)
    return float(a), float(b), floor


def calibrate(
    estimate: ArrayLike,
    measured: ArrayLike,
    alpha: float = 0.1,
    method: str = "absolute",
    *,
    patient_id: ArrayLike | None = None,
    fit_fraction: float = 0.5,
    seed: int = 0,
    model_checksum: str = "",
) -> Calibration:
    """A `Calibration` from estimates and labels of calibration windows (patients unseen in training).

    'normalised' fits sigma on `fit_fraction` of the calibration patients (`patient_id` needed) and
    takes the quantile over the others.
    """
    _check_method(method)
    e = _vector("estimate", estimate)
    y = _vector("measured", measured)
    if e.shape != y.shape:
        raise ShapeError(
            f"invalid shapes: estimate {e.shape}, measured {y.shape} (allowed: equal lengths)",
            field="estimate",
            value=str(e.shape),
            allowed="same length as measured",
        )
    if method == "absolute":
        q = conformal_quantile(np.abs(y - e), alpha)
        return Calibration(
            alpha=float(alpha), method=method, q=q, n_calibration=int(e.size), model_checksum=model_checksum
        )
    if patient_id is None:
        raise InvalidValueError(
            "invalid value for 'patient_id': None (allowed: one patient id per window; the normalised "
            "method fits sigma and the quantile on different patients)",
            field="patient_id",
            value="None",
            allowed="array of patient ids",
        )
    pid = np.asarray(patient_id)
    if pid.shape != e.shape:
        raise ShapeError(
            f"invalid shape for 'patient_id': {pid.shape} (allowed: {e.shape}, one per window)",
            field="patient_id",
            value=str(pid.shape),
            allowed=str(e.shape),
        )
    fit_idx, q_idx = patient_split(pid, fit_fraction, seed)
    a, b, floor = fit_scale(e[fit_idx], y[fit_idx] - e[fit_idx])
    sigma = np.maximum(floor, a + b * e[q_idx])
    q = conformal_quantile(np.abs(y[q_idx] - e[q_idx]) / sigma, alpha)
    return Calibration(
        alpha=float(alpha),
        method=method,
        q=q,
        scale_a=a,
        scale_b=b,
        scale_floor=floor,
        n_calibration=int(q_idx.size),
        model_checksum=model_checksum,
        info={"sigma_fit_windows": int(fit_idx.size)},
    )


def coverage(cal: Calibration, estimate: ArrayLike, measured: ArrayLike) -> dict[str, float]:
    """Fraction of labels inside the intervals, mean and median interval width (mmHg), n."""
    e = _vector("estimate", estimate)
    y = _vector("measured", measured)
    lo, hi = cal.bounds(e)
    inside = (y >= lo) & (y <= hi)
    width = hi - lo
    return {
        "coverage": float(inside.mean()) if e.size else float("nan"),
        "mean_width": float(width.mean()) if e.size else float("nan"),
        "median_width": float(np.median(width)) if e.size else float("nan"),
        "n": int(e.size),
    }


def evaluate_split(
    estimate: ArrayLike,
    measured: ArrayLike,
    patient_id: ArrayLike,
    scenario: ArrayLike | None = None,
    *,
    alpha: float = 0.1,
    method: str = "absolute",
    cal_fraction: float = 0.5,
    seed: int = 0,
    model_checksum: str = "",
) -> dict[str, Any]:
    """Calibrate on one patient split and measure coverage on the other patients (overall, per scenario)."""
    e = _vector("estimate", estimate)
    y = _vector("measured", measured)
    pid = np.asarray(patient_id)
    cal_idx, test_idx = patient_split(pid, cal_fraction, seed)
    cal = calibrate(
        e[cal_idx],
        y[cal_idx],
        alpha,
        method,
        patient_id=pid[cal_idx],
        seed=seed,
        model_checksum=model_checksum,
    )
    out: dict[str, Any] = {
        "method": method,
        "alpha": float(alpha),
        "seed": int(seed),
        "calibration_patients": sorted(int(p) for p in np.unique(pid[cal_idx])),
        "test_patients": sorted(int(p) for p in np.unique(pid[test_idx])),
        "calibration": cal.to_dict(),
        "test": coverage(cal, e[test_idx], y[test_idx]),
    }
    if scenario is not None:
        sc = np.asarray(scenario)[test_idx]
        out["per_scenario"] = {
            str(s): coverage(cal, e[test_idx][sc == s], y[test_idx][sc == s]) for s in np.unique(sc)
        }
    return out


def repeated_splits(
    estimate: ArrayLike,
    measured: ArrayLike,
    patient_id: ArrayLike,
    *,
    alpha: float = 0.1,
    method: str = "absolute",
    cal_fraction: float = 0.5,
    splits: int = 200,
    seed: int = 0,
    tolerance: float = 0.02,
) -> dict[str, float]:
    """Coverage and width over `splits` random patient splits (seeds seed .. seed + splits - 1)."""
    if not (isinstance(splits, int) and splits >= 1):
        raise InvalidValueError(
            f"invalid value for 'splits': {splits!r} (allowed: an integer >= 1)",
            field="splits",
            value=repr(splits),
            allowed="integer >= 1",
        )
    e = _vector("estimate", estimate)
    y = _vector("measured", measured)
    pid = np.asarray(patient_id)
    cov, width = np.zeros(splits), np.zeros(splits)
    for i in range(splits):
        cal_idx, test_idx = patient_split(pid, cal_fraction, seed + i)
        cal = calibrate(e[cal_idx], y[cal_idx], alpha, method, patient_id=pid[cal_idx], seed=seed + i)
        c = coverage(cal, e[test_idx], y[test_idx])
        cov[i], width[i] = c["coverage"], c["mean_width"]
    nominal = 1.0 - float(alpha)
    return {
        "splits": float(splits),
        "coverage_mean": float(cov.mean()),
        "coverage_sd": float(cov.std(ddof=1)) if splits > 1 else 0.0,
        "coverage_p05": float(np.quantile(cov, 0.05)),
        "coverage_p95": float(np.quantile(cov, 0.95)),
        "coverage_min": float(cov.min()),
        "within_tolerance": float(np.mean(np.abs(cov - nominal) <= tolerance)),
        "tolerance": float(tolerance),
        "mean_width_mean": float(width.mean()),
    }


def cross_patient(
    estimate: ArrayLike,
    measured: ArrayLike,
    patient_id: ArrayLike,
    scenario: ArrayLike | None = None,
    *,
    alpha: float = 0.1,
    method: str = "absolute",
    folds: int | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Coverage pooled over every patient, each covered by a calibration on the *other* patients.

    The patients are dealt into `folds` groups (None: one patient per group, leave-one-patient-out);
    each group is the test set of a calibration on all remaining patients, so every patient is a test
    patient exactly once and never in its own calibration. Returns the pooled coverage and mean
    width, per scenario, and the spread of the per-patient coverage (coverage is marginal over
    patients, not per patient).
    """
    e = _vector("estimate", estimate)
    y = _vector("measured", measured)
    pid = np.asarray(patient_id)
    unique = np.unique(pid)
    k = unique.size if folds is None else folds
    if not (isinstance(k, int) and 2 <= k <= unique.size):
        raise InvalidValueError(
            f"invalid value for 'folds': {folds!r} (allowed: 2 <= folds <= {unique.size}, the number of "
            "patients, or None for one patient per fold)",
            field="folds",
            value=repr(folds),
            allowed=f"2..{unique.size} or None",
        )
    groups = np.array_split(np.random.default_rng(seed).permutation(unique), k)
    lo, hi = np.zeros_like(e), np.zeros_like(e)
    for i, g in enumerate(groups):
        test = np.isin(pid, g)
        cal = calibrate(e[~test], y[~test], alpha, method, patient_id=pid[~test], seed=seed + i)
        lo[test], hi[test] = cal.bounds(e[test])
    inside = (y >= lo) & (y <= hi)
    width = hi - lo
    per_patient = np.array([inside[pid == p].mean() for p in unique])
    out: dict[str, Any] = {
        "method": method,
        "alpha": float(alpha),
        "folds": int(k),
        "coverage": float(inside.mean()),
        "mean_width": float(width.mean()),
        "median_width": float(np.median(width)),
        "n": int(e.size),
        "patients": int(unique.size),
        "patient_coverage_min": float(per_patient.min()),
        "patient_coverage_median": float(np.median(per_patient)),
        "patients_below_nominal": int(np.sum(per_patient < 1.0 - float(alpha))),
    }
    if scenario is not None:
        sc = np.asarray(scenario)
        out["per_scenario"] = {
            str(s): {
                "coverage": float(inside[sc == s].mean()),
                "mean_width": float(width[sc == s].mean()),
                "n": int(np.sum(sc == s)),
            }
            for s in np.unique(sc)
        }
    return out


def sidecar_path(model: str | Path) -> Path:
    """Where a model's calibration lives by default: `<dir>/<stem>.conformal.json`."""
    p = Path(model)
    return p.with_name(p.stem + ".conformal.json")


def model_checksum(model: str | Path) -> str:
    """The identity a calibration records of its model (`lvadcore.export.model_identity`): a
    recalibrated file has its weights' checksum but other estimates, so a calibration of the file
    before does not hold for it."""
    from lvadcore.export import model_identity, read_safetensors

    return model_identity(read_safetensors(model)[1])


def interval(
    model: str | Path,
    windows: NDArray[np.floating[Any]],
    calibration: Calibration | str | Path | None = None,
) -> tuple[F64, F64, F64]:
    """(estimate, lower, upper) in mmHg for windows (n, length) of pump flow.

    `calibration` defaults to the model's sidecar file (`sidecar_path`); its checksum must match.
    """
    from lvadcore.robustness import load_engine

    cal = (
        calibration
        if isinstance(calibration, Calibration)
        else Calibration.load(calibration or sidecar_path(model))
    )
    digest = model_checksum(model)
    if cal.model_checksum and digest and cal.model_checksum != digest:
        raise FormatError(
            f"invalid value for 'calibration': made for model checksum {cal.model_checksum[:12]}..., not "
            f"{digest[:12]}... of {str(model)!r} (allowed: a calibration of this model)",
            field="model_checksum",
            value=cal.model_checksum,
            allowed=digest,
        )
    x = np.asarray(windows)
    if x.ndim != 2:
        raise ShapeError(
            f"invalid shape for 'windows': {x.shape} (allowed: (n, length))",
            field="windows",
            value=str(x.shape),
            allowed="(n, length)",
        )
    est = np.asarray(load_engine(model).predict(np.ascontiguousarray(x, dtype=np.float32)), dtype=np.float64)
    lo, hi = cal.bounds(est)
    return est, lo, hi


def run_conformal(
    model: str | Path,
    data: Any,
    out: str | Path,
    *,
    alpha: float = 0.1,
    methods: Sequence[str] = METHODS,
    cal_fraction: float = 0.5,
    seed: int = 0,
    splits: int = 200,
    save_calibration: str | Path | None = None,
    noise_sd: float = 0.0,
) -> dict[str, Any]:
    """Evaluate split conformal intervals of a weight file on a cohort directory (or `Windows`).

    Writes `conformal.json` and `conformal.md` to `out`. `save_calibration`, if given, is where the
    calibration fitted on *all* patients of `data` (method = the first of `methods`) is written.
    `noise_sd` > 0 adds white noise to every window first (seeded, as `lvadcore.robustness`).
    """
    from lvadcore.robustness import Impairment, data_provenance, level_rng, load_engine, predict_impaired
    from lvadcore.windows import Windows, load_cohort

    a = _check_alpha(alpha)
    for m in methods:
        _check_method(m)
    if not methods:
        raise InvalidValueError(
            "invalid value for 'method': none (allowed: one or more of absolute, normalised)",
            field="method",
            value="()",
            allowed=", ".join(METHODS),
        )
    w = data if isinstance(data, Windows) else load_cohort(data)
    engine = load_engine(model)
    est = predict_impaired(engine, w.x, Impairment(noise_sd=noise_sd), level_rng(seed, 0))
    digest = model_checksum(model)
    doc: dict[str, Any] = {
        "model": str(model),
        "data": "<in memory>" if isinstance(data, Windows) else str(data),
        "data_provenance": {} if isinstance(data, Windows) else data_provenance(data),
        "windows": len(w),
        "patients": int(np.unique(w.patient_id).size),
        "alpha": a,
        "nominal": 1.0 - a,
        "cal_fraction": float(cal_fraction),
        "noise_sd": float(noise_sd),
        "methods": {},
    }
    for m in methods:
        primary = evaluate_split(
            est,
            w.y,
            w.patient_id,
            w.scenario,
            alpha=a,
            method=m,
            cal_fraction=cal_fraction,
            seed=seed,
            model_checksum=digest,
        )
        rep = repeated_splits(
            est, w.y, w.patient_id, alpha=a, method=m, cal_fraction=cal_fraction, splits=splits, seed=seed
        )
        loo = cross_patient(est, w.y, w.patient_id, w.scenario, alpha=a, method=m, seed=seed)
        doc["methods"][m] = {"leave_one_patient_out": loo, "primary_split": primary, "repeated": rep}
    if save_calibration is not None:
        m0 = methods[0]
        full = calibrate(est, w.y, a, m0, patient_id=w.patient_id, seed=seed, model_checksum=digest)
        full = replace(
            full,
            info={
                **full.info,
                "data": doc["data"],
                "patients": doc["patients"],
                "windows": len(w),
                "note": "calibrated on every patient of data; coverage measured on patient splits",
            },
        )
        doc["saved_calibration"] = {"path": str(full.save(save_calibration)), **full.to_dict()}
    o = Path(out)
    o.mkdir(parents=True, exist_ok=True)
    (o / "conformal.json").write_text(json.dumps(doc, indent=1))
    (o / "conformal.md").write_text(markdown(doc))
    return doc


def markdown(doc: dict[str, Any]) -> str:
    """Coverage tables of a `run_conformal` document."""
    nominal = 100 * doc["nominal"]
    lines = [
        f"Split conformal, nominal {nominal:.0f} %, {doc['patients']} held-out patients, {doc['windows']} "
        f"windows, flow noise SD {doc['noise_sd']:g} L/min.",
        "",
        "| method | evaluation | coverage (%) | mean width (mmHg) | test windows |",
        "|---|---|---|---|---|",
    ]
    for m, r in doc["methods"].items():
        loo, p, rep = r["leave_one_patient_out"], r["primary_split"], r["repeated"]
        lines.append(
            f"| {m} | leave one patient out ({loo['folds']} calibrations) | {100 * loo['coverage']:.1f} | "
            f"{loo['mean_width']:.2f} | {int(loo['n'])} |"
        )
        lines.append(
            f"| {m} | one split, {len(p['calibration_patients'])} cal / {len(p['test_patients'])} test "
            f"patients (seed {p['seed']}) | {100 * p['test']['coverage']:.1f} | "
            f"{p['test']['mean_width']:.2f} | {int(p['test']['n'])} |"
        )
        lines.append(
            f"| {m} | {int(rep['splits'])} random splits ({100 * doc['cal_fraction']:.0f} % cal) | "
            f"{100 * rep['coverage_mean']:.1f} mean, 5-95 %: {100 * rep['coverage_p05']:.1f}-"
            f"{100 * rep['coverage_p95']:.1f}; {100 * rep['within_tolerance']:.0f} % of splits within "
            f"+/-{100 * rep['tolerance']:.0f} | {rep['mean_width_mean']:.2f} | |"
        )
    for m, r in doc["methods"].items():
        loo = r["leave_one_patient_out"]
        lines += [
            "",
            f"Per scenario ({m}, leave one patient out; per-patient coverage min "
            f"{100 * loo['patient_coverage_min']:.0f} %, "
            f"median {100 * loo['patient_coverage_median']:.0f} %, "
            f"{loo['patients_below_nominal']} of {loo['patients']} patients below nominal):",
            "",
            "| scenario | coverage (%) | mean width (mmHg) | n |",
            "|---|---|---|---|",
        ]
        for s, c in loo.get("per_scenario", {}).items():
            lines.append(f"| {s} | {100 * c['coverage']:.1f} | {c['mean_width']:.2f} | {int(c['n'])} |")
    return "\n".join(lines) + "\n"


__all__ = [
    "CALIBRATION_FORMAT",
    "METHODS",
    "Calibration",
    "calibrate",
    "conformal_quantile",
    "coverage",
    "cross_patient",
    "evaluate_split",
    "fit_scale",
    "interval",
    "markdown",
    "model_checksum",
    "patient_split",
    "quantile_rank",
    "repeated_splits",
    "run_conformal",
    "sidecar_path",
]
