"""Agreement between estimated and measured preload, with the paper's definitions (section II-B, Table III).

With d_i = est_i - meas_i over n pairs:

* R: Pearson correlation of est and meas;
* RMSE = sqrt(mean(d^2)), mmHg;
* RPC (reproducibility coefficient, the Bland-Altman limit of agreement) = 1.96 * SD(d), mmHg;
* CV = SD(d) / mean over all pairs of (est_i + meas_i) / 2, reported in percent;
* bias = mean(d), mmHg.

SD is the sample standard deviation (n - 1), as Bland and Altman use it. Plots need matplotlib (the
`plot` extra) and import it only when called.

RMSE, RPC and bias are in mmHg, so they grow with the level of the preloads they are measured on;
CV divides by that level. `implied_mean` reads the level off a published RPC and CV, and
`tilt_weights` reweights a set of windows to a given label mean, so that an absolute error can be
compared at the level of another study (`agreement(..., weights=...)`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lvadcore.errors import InvalidValueError, ShapeError

FloatArray = NDArray[np.float64]

# Table III's columns: (key in `agreement`, heading).
COLUMNS = (
    ("r", "Correlation coefficient"),
    ("rmse", "RMSE (mmHg)"),
    ("rpc", "RPC (mmHg)"),
    ("cv_pct", "CV (%)"),
    ("bias", "Bias (mmHg)"),
)


def agreement(
    estimated: ArrayLike, measured: ArrayLike, weights: ArrayLike | None = None
) -> dict[str, float]:
    """R, RMSE, RPC, CV (%) and bias of `estimated` against `measured`, plus n.

    With `weights` (one per pair, >= 0, not all 0; e.g. `tilt_weights`), every mean is the weighted
    mean, R the weighted Pearson correlation and SD the weighted SD with the reliability-weight
    correction 1 / (1 - sum w^2) for weights w normalised to sum 1, which is the n - 1 correction
    when the weights are equal; n stays the number of pairs."""
    est, meas = _reals("estimated", estimated), _reals("measured", measured)
    if est.shape != meas.shape or est.size < 2:
        raise ShapeError(
            f"invalid shapes: estimated {est.shape}, measured {meas.shape} (allowed: equal lengths >= 2)",
            field="estimated",
            value=str(est.shape),
            allowed="same length as measured, >= 2",
        )
    d = est - meas
    if weights is not None:
        return _weighted(est, meas, d, _weights(weights, est.size))
    sd = float(np.std(d, ddof=1))
    r, rmse, bias = float(np.corrcoef(est, meas)[0, 1]), float(np.sqrt(np.mean(d * d))), float(np.mean(d))
    return _figures(r, rmse, sd, float(np.mean((est + meas) / 2.0)), bias, est.size)


def _figures(r: float, rmse: float, sd: float, mean_pair: float, bias: float, n: int) -> dict[str, float]:
    """`agreement`'s dict from its ingredients (SD of the differences, mean of the pairs)."""
    return {
        "r": r,
        "rmse": rmse,
        "rpc": 1.96 * sd,
        "cv_pct": 100.0 * sd / mean_pair if mean_pair != 0 else float("nan"),
        "bias": bias,
        "n": int(n),
    }


def _weighted(est: FloatArray, meas: FloatArray, d: FloatArray, w: FloatArray) -> dict[str, float]:
    """`agreement` with weights `w` (normalised to sum 1) of the differences `d` = est - meas."""
    bias = float(w @ d)
    sd = math.sqrt(max(float(w @ (d - bias) ** 2) / (1.0 - float(w @ w)), 0.0))
    de, dm = est - float(w @ est), meas - float(w @ meas)
    den = math.sqrt(float(w @ (de * de)) * float(w @ (dm * dm)))
    r = float(w @ (de * dm)) / den if den > 0 else float("nan")
    return _figures(r, math.sqrt(float(w @ (d * d))), sd, float(w @ ((est + meas) / 2.0)), bias, est.size)


def _weights(weights: ArrayLike, n: int) -> FloatArray:
    """`weights` as n finite non-negative float64 normalised to sum 1, or a typed error naming them."""
    w = _reals("weights", weights)
    if w.size != n:
        raise ShapeError(
            f"invalid shape for 'weights': {w.shape} (allowed: one weight per pair, {n})",
            field="weights",
            value=str(w.shape),
            allowed=f"length {n}",
        )
    total = float(w.sum())  # NaN or inf when any weight is
    if not (np.all(w >= 0) and math.isfinite(total) and total > 0):
        raise InvalidValueError(
            "invalid value for 'weights': each weight must be finite and >= 0 with a positive sum "
            "(allowed: finite, >= 0, sum > 0)",
            field="weights",
            value=f"min {float(w.min())}, sum {total}",
            allowed="finite, >= 0, sum > 0",
        )
    return w / total


def implied_mean(rpc: float, cv_pct: float) -> float:
    """The mean of the estimated and measured preloads that a published RPC and CV (%) imply.

    With this module's definitions RPC = 1.96 SD and CV = SD / mean, so mean = (RPC / 1.96) /
    (CV / 100). The paper's Table III average (RPC 1.73 mmHg, CV 15.29 %) gives 5.77 mmHg; each of
    its ten folds gives 5.76-5.85 mmHg. Rounding of the published figures carries into the result
    (RPC to 0.01 mmHg, CV to 0.01 %: about 0.3 % here)."""
    for field, v in (("rpc", rpc), ("cv_pct", cv_pct)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise InvalidValueError(
                f"invalid value for {field!r}: {v!r} (allowed: a finite number > 0)",
                field=field,
                value=repr(v),
                allowed="finite, > 0",
            )
    return (float(rpc) / 1.96) / (float(cv_pct) / 100.0)


def tilt_weights(measured: ArrayLike, mean: float) -> FloatArray:
    """Weights, summing to 1, that move the mean of `measured` to `mean` with the least change.

    Exponential tilting: w_i proportional to exp(theta y_i), with theta solved (bisection) so that
    sum w_i y_i = `mean`. Of all reweightings of the sample with that mean it is the one closest to
    equal weights in Kullback-Leibler divergence, so it keeps the shape of the label distribution as
    far as the new mean allows: `agreement(est, y, weights=tilt_weights(y, m))` is the agreement the
    same estimator would show on a set of windows like this one but centred on m. `mean` must lie
    strictly between the smallest and the largest label."""
    y = _reals("measured", measured)
    ok = isinstance(mean, int | float) and not isinstance(mean, bool) and math.isfinite(mean)
    lo, hi = (float(y.min()), float(y.max())) if y.size and np.all(np.isfinite(y)) else (math.nan, math.nan)
    if not (ok and lo < mean < hi):
        raise InvalidValueError(
            f"invalid value for 'mean': {mean!r} (allowed: strictly between the smallest and the "
            f"largest of the finite labels, {lo:g} < mean < {hi:g})",
            field="mean",
            value=repr(mean),
            allowed=f"{lo:g} < mean < {hi:g}",
        )
    z = (y - y.mean()) / (hi - lo)  # in [-1, 1]; exp is shifted by its maximum, so it cannot overflow

    def weights(theta: float) -> FloatArray:
        e = np.exp(theta * z - np.max(theta * z))
        return np.asarray(e / e.sum(), np.float64)

    a, b = -1.0, 1.0
    while float(weights(a) @ y) > mean and a > -690.0:
        a *= 2.0
    while float(weights(b) @ y) < mean and b < 690.0:
        b *= 2.0
    for _ in range(200):  # the weighted mean rises with theta (its derivative is a variance)
        mid = 0.5 * (a + b)
        if float(weights(mid) @ y) < mean:
            a = mid
        else:
            b = mid
        if b - a < 1e-13 * max(1.0, abs(mid)):
            break
    return weights(0.5 * (a + b))


def _reals(field: str, values: ArrayLike) -> np.ndarray[Any, np.dtype[np.float64]]:
    """`values` flattened to float64, or an InvalidValueError naming the argument."""
    try:
        return np.asarray(values, dtype=np.float64).ravel()
    except (TypeError, ValueError) as e:
        raise InvalidValueError(
            f"invalid value for {field!r}: {str(values)[:80]} ({e}; allowed: a 1-D array of real numbers)",
            field=field,
            value=str(values)[:80],
            allowed="a 1-D array of real numbers",
        ) from None


def table(rows: Mapping[str, Mapping[str, float]], average: bool = True, index_name: str = "Fold") -> Any:
    """A Table-III-style DataFrame: one row per entry of `rows` (e.g. per fold), plus their average."""
    import pandas as pd

    df = pd.DataFrame(
        {heading: [float(m[key]) for m in rows.values()] for key, heading in COLUMNS},
        index=pd.Index(list(rows.keys()), name=index_name),
    )
    if average and len(df):
        df.loc["Average"] = df.mean(axis=0)
    return df


def bland_altman(estimated: ArrayLike, measured: ArrayLike, ax: Any = None, title: str = "") -> Any:
    """Bland-Altman plot: difference against mean of the pair, with bias and bias +/- RPC lines."""
    import matplotlib.pyplot as plt

    est = np.asarray(estimated, dtype=np.float64)
    meas = np.asarray(measured, dtype=np.float64)
    m = agreement(est, meas)
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4))
    ax.scatter((est + meas) / 2, est - meas, s=2, alpha=0.3, rasterized=True)
    for y, style in ((m["bias"], "-"), (m["bias"] + m["rpc"], "--"), (m["bias"] - m["rpc"], "--")):
        ax.axhline(y, color="k", linestyle=style, linewidth=1)
    ax.set_xlabel("mean of estimated and measured preload (mmHg)")
    ax.set_ylabel("estimated - measured (mmHg)")
    ax.set_title(title or f"bias {m['bias']:.2f}, RPC {m['rpc']:.2f} mmHg")
    return ax


def scatter(estimated: ArrayLike, measured: ArrayLike, ax: Any = None, title: str = "") -> Any:
    """Estimated against measured preload with the identity line."""
    import matplotlib.pyplot as plt

    est = np.asarray(estimated, dtype=np.float64)
    meas = np.asarray(measured, dtype=np.float64)
    m = agreement(est, meas)
    if ax is None:
        _, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.scatter(meas, est, s=2, alpha=0.3, rasterized=True)
    lo, hi = float(min(est.min(), meas.min())), float(max(est.max(), meas.max()))
    ax.plot([lo, hi], [lo, hi], "k-", linewidth=1)
    ax.set_xlabel("measured preload (mmHg)")
    ax.set_ylabel("estimated preload (mmHg)")
    ax.set_title(title or f"R {m['r']:.3f}, RMSE {m['rmse']:.2f} mmHg")
    return ax


__all__ = ["COLUMNS", "agreement", "bland_altman", "implied_mean", "scatter", "table", "tilt_weights"]
