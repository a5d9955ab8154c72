"""Agreement between estimated and measured preload, with the paper's definitions (section II-B, Table III).

With d_i = est_i - meas_i over n pairs:

* R: Pearson correlation of est and meas;
* RMSE = sqrt(mean(d^2)), mmHg;
* RPC (reproducibility coefficient, the Bland-Altman limit of agreement) = 1.96 * SD(d), mmHg;
* CV = SD(d) / mean over all pairs of (est_i + meas_i) / 2, reported in percent;
* bias = mean(d), mmHg.

SD is the sample standard deviation (n - 1), as Bland and Altman use it. Plots need matplotlib (the
`plot` extra) and import it only when called.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lvadcore.errors import InvalidValueError, ShapeError

# Table III's columns: (key in `agreement`, heading).
COLUMNS = (
    ("r", "Correlation coefficient"),
    ("rmse", "RMSE (mmHg)"),
    ("rpc", "RPC (mmHg)"),
    ("cv_pct", "CV (%)"),
    ("bias", "Bias (mmHg)"),
)


def agreement(estimated: ArrayLike, measured: ArrayLike) -> dict[str, float]:
    """R, RMSE, RPC, CV (%) and bias of `estimated` against `measured`, plus n."""
    est, meas = _reals("estimated", estimated), _reals("measured", measured)
    if est.shape != meas.shape or est.size < 2:
        raise ShapeError(
            f"invalid shapes: estimated {est.shape}, measured {meas.shape} (allowed: equal lengths >= 2)",
            field="estimated",
            value=str(est.shape),
            allowed="same length as measured, >= 2",
        )
    d = est - meas
    sd = float(np.std(d, ddof=1))
    mean_pair = float(np.mean((est + meas) / 2.0))
    return {
        "r": float(np.corrcoef(est, meas)[0, 1]),
        "rmse": float(np.sqrt(np.mean(d * d))),
        "rpc": 1.96 * sd,
        "cv_pct": 100.0 * sd / mean_pair if mean_pair != 0 else float("nan"),
        "bias": float(np.mean(d)),
        "n": float(est.size),
    }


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


__all__ = ["COLUMNS", "agreement", "bland_altman", "scatter", "table"]
