"""Agreement metrics (paper section II-B, Table III) on hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lvadcore.errors import InvalidValueError, ShapeError
from lvadcore.metrics import COLUMNS, agreement, implied_mean, table, tilt_weights
from lvadcore.reproduce_report import PAPER_TABLE3

# est - meas = d = [1, -1, 2, 0]; mean(d) = 0.5; sum((d - 0.5)^2) = 0.25 + 2.25 + 2.25 + 0.25 = 5,
# sample SD = sqrt(5 / 3); mean of pairs = (sum(est) + sum(meas)) / 8 = (14 + 12) / 8 = 3.25.
EST = [2.0, 1.0, 5.0, 6.0]
MEAS = [1.0, 2.0, 3.0, 6.0]


def test_hand_computed_values() -> None:
    m = agreement(EST, MEAS)
    sd = math.sqrt(5.0 / 3.0)
    assert m["bias"] == pytest.approx(0.5)
    assert m["rmse"] == pytest.approx(math.sqrt((1 + 1 + 4 + 0) / 4))
    assert m["rpc"] == pytest.approx(1.96 * sd)
    assert m["cv_pct"] == pytest.approx(100 * sd / 3.25)
    # Pearson by hand: est - 3.5 = [-1.5, -2.5, 1.5, 2.5], meas - 3 = [-2, -1, 0, 3];
    # sum of products 3 + 2.5 + 0 + 7.5 = 13,
    # sums of squares 17 and 14.
    e = np.array(EST) - 3.5
    g = np.array(MEAS) - 3.0
    assert m["r"] == pytest.approx(float(e @ g / math.sqrt((e @ e) * (g @ g))))
    assert m["r"] == pytest.approx(13.0 / math.sqrt(17.0 * 14.0))
    assert m["n"] == 4


def test_perfect_estimate() -> None:
    y = np.linspace(1, 20, 50)
    m = agreement(y, y)
    assert m["r"] == pytest.approx(1.0)
    assert m["rmse"] == m["rpc"] == m["bias"] == m["cv_pct"] == 0.0


def test_constant_offset_is_pure_bias() -> None:
    y = np.linspace(1, 20, 50)
    m = agreement(y + 0.3, y)
    assert m["bias"] == pytest.approx(0.3)
    assert m["rmse"] == pytest.approx(0.3)
    assert m["rpc"] == pytest.approx(0.0, abs=1e-12)


def test_shape_errors() -> None:
    with pytest.raises(ShapeError):
        agreement([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ShapeError):
        agreement([1.0], [1.0])


def test_table_iii_layout() -> None:
    rows = {"1": agreement(EST, MEAS), "2": agreement(MEAS, EST)}
    df = table(rows)
    assert list(df.columns) == [h for _, h in COLUMNS]
    assert list(df.index) == ["1", "2", "Average"]
    assert df.loc["Average", "Bias (mmHg)"] == pytest.approx(0.0)
    assert df.loc["Average", "RMSE (mmHg)"] == pytest.approx(rows["1"]["rmse"])


def test_plots() -> None:
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    from lvadcore.metrics import bland_altman, scatter

    assert bland_altman(EST, MEAS) is not None
    assert scatter(EST, MEAS) is not None


# Weighted agreement: weights [2, 1, 1, 1] on EST / MEAS, normalised w = [0.4, 0.2, 0.2, 0.2],
# sum w^2 = 0.28. d = [1, -1, 2, 0]: bias = 0.4 - 0.2 + 0.4 + 0 = 0.6; mean d^2 = 0.4 + 0.2 + 0.8 =
# 1.4; d - 0.6 = [0.4, -1.6, 1.4, -0.6], weighted mean square 0.064 + 0.512 + 0.392 + 0.072 = 1.04,
# variance 1.04 / 0.72; pairs' means [1.5, 1.5, 4, 6], weighted 0.6 + 0.3 + 0.8 + 1.2 = 2.9.
def test_weighted_hand_computed_values() -> None:
    m = agreement(EST, MEAS, weights=[2.0, 1.0, 1.0, 1.0])
    sd = math.sqrt(1.04 / 0.72)
    assert m["bias"] == pytest.approx(0.6)
    assert m["rmse"] == pytest.approx(math.sqrt(1.4))
    assert m["rpc"] == pytest.approx(1.96 * sd)
    assert m["cv_pct"] == pytest.approx(100 * sd / 2.9)
    cov = np.cov(EST, MEAS, aweights=[2.0, 1.0, 1.0, 1.0])
    assert m["r"] == pytest.approx(cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]))
    assert m["n"] == 4


def test_equal_and_zero_weights() -> None:
    rng = np.random.default_rng(3)
    meas = rng.normal(8.0, 5.0, 200)
    est = meas + rng.normal(0.3, 1.0, 200)
    plain, equal = agreement(est, meas), agreement(est, meas, weights=np.full(200, 7.0))
    assert equal == pytest.approx(plain, rel=1e-12)
    # A zero weight drops its pair; the correction 1 / (1 - sum w^2) becomes n / (n - 1) of the rest.
    w = np.ones(200)
    w[150:] = 0.0
    assert agreement(est, meas, weights=w) == pytest.approx({**agreement(est[:150], meas[:150]), "n": 200.0})


@pytest.mark.parametrize(
    "weights",
    [[1.0, 1.0, -1.0, 1.0], [1.0, math.nan, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0], [1.0, math.inf, 1.0, 1.0]],
)
def test_bad_weights_are_typed_errors(weights: list[float]) -> None:
    with pytest.raises(InvalidValueError) as e:
        agreement(EST, MEAS, weights=weights)
    assert e.value.field == "weights"
    with pytest.raises(ShapeError) as s:
        agreement(EST, MEAS, weights=[1.0, 1.0, 1.0])
    assert s.value.field == "weights"


def test_implied_mean_reads_the_level_off_rpc_and_cv() -> None:
    # The paper's Table III average: (1.73 / 1.96) / 0.1529.
    assert implied_mean(1.73, 15.29) == pytest.approx(0.88265306 / 0.1529)
    # Its ten folds, each from its own RPC and CV, all put the mean preload near 5.8 mmHg.
    folds = [implied_mean(v["rpc"], v["cv_pct"]) for k, v in PAPER_TABLE3.items() if k != "average"]
    assert len(folds) == 10 and 5.75 < min(folds) and max(folds) < 5.86
    # On our own figures it gives back the mean of the pairs exactly.
    m = agreement(EST, MEAS)
    assert implied_mean(m["rpc"], m["cv_pct"]) == pytest.approx(3.25)
    for bad in (0.0, -1.0, math.nan, math.inf, True, "1.7"):
        with pytest.raises(InvalidValueError) as e:
            implied_mean(bad, 15.0)  # type: ignore[arg-type]
        assert e.value.field == "rpc"
    with pytest.raises(InvalidValueError) as e:
        implied_mean(1.73, 0.0)
    assert e.value.field == "cv_pct"


def test_tilt_weights_move_the_mean_by_exponential_tilting() -> None:
    rng = np.random.default_rng(5)
    y = rng.gamma(2.0, 4.8, 5000) - 1.0  # skewed, like preload labels
    for target in (y.mean(), 5.8, 2.0, 15.0):
        w = tilt_weights(y, target)
        assert w.shape == y.shape and np.all(w > 0) and w.sum() == pytest.approx(1.0, abs=1e-12)
        assert float(w @ y) == pytest.approx(target, abs=1e-9)
        # log w is affine in y (w_i = exp(theta y_i) / Z): a straight line through every point.
        slope, icpt = np.polyfit(y, np.log(w), 1)
        assert np.max(np.abs(np.log(w) - (slope * y + icpt))) < 1e-9
        assert abs(slope) < 1e-9 if target == y.mean() else (slope < 0) == (target < y.mean())
    assert np.allclose(tilt_weights(y, float(y.mean())), 1.0 / y.size, rtol=1e-9)
    # The estimator's agreement at another level: a constant error stays where it is.
    assert agreement(y + 0.5, y, weights=tilt_weights(y, 5.8))["rmse"] == pytest.approx(0.5)
    # Labels spread over a huge range do not overflow.
    wide = np.array([-1e6, 0.0, 1.0, 1e6])
    assert float(tilt_weights(wide, 999_999.0) @ wide) == pytest.approx(999_999.0)


@pytest.mark.parametrize("target", [-1.0, 3.0, 10.0, math.nan, math.inf])
def test_tilt_weights_refuse_a_mean_outside_the_labels(target: float) -> None:
    with pytest.raises(InvalidValueError) as e:
        tilt_weights([0.0, 1.0, 2.0, 3.0], target)
    assert e.value.field == "mean" and "0 < mean < 3" in str(e.value)
    with pytest.raises(InvalidValueError):
        tilt_weights([2.0, 2.0, 2.0], 2.0)
