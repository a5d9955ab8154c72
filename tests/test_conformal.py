"""Split conformal prediction intervals (lvadcore.conformal): the quantile, coverage, patient splits,
the calibration file and the shipped model's calibration."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from lvadcore import conformal as cf
from lvadcore.errors import FormatError, InvalidValueError, LvadError, ShapeError
from lvadcore.export import DEFAULT_MODEL
from lvadcore.windows import Windows
from tiny_cnn import write_tiny_cnn

# ------------------------------------------------------------------ the quantile


@pytest.mark.parametrize(
    ("n", "alpha", "k"),
    [(9, 0.1, 9), (19, 0.1, 18), (99, 0.1, 90), (100, 0.1, 91), (4, 0.2, 4), (10, 0.5, 6), (1, 0.5, 1)],
)
def test_quantile_rank_by_hand(n: int, alpha: float, k: int) -> None:
    # k = ceil((n + 1)(1 - alpha)); e.g. n = 9: ceil(10 * 0.9) = 9 (not 10, despite 10 * 0.9 = 9.000...02)
    assert cf.quantile_rank(n, alpha) == k


def test_conformal_quantile_hand_values() -> None:
    scores = np.array(
        [0.5, 3.0, 1.0, 2.5, 0.1, 4.0, 2.0, 1.5, 3.5]
    )  # n = 9, sorted: .1 .5 1 1.5 2 2.5 3 3.5 4
    assert cf.conformal_quantile(scores, 0.1) == 4.0  # k = 9
    assert cf.conformal_quantile(scores, 0.2) == 3.5  # k = ceil(10 * 0.8) = 8
    assert cf.conformal_quantile(scores, 0.3) == 3.0  # k = ceil(7.0) = 7
    assert cf.conformal_quantile(scores, 0.5) == 2.0  # k = ceil(5.0) = 5
    assert cf.conformal_quantile(np.arange(1.0, 20.0), 0.1) == 18.0  # n = 19, k = 18


def test_too_few_scores_and_bad_scores_are_refused() -> None:
    with pytest.raises(InvalidValueError) as e:
        cf.conformal_quantile(np.ones(8), 0.1)  # ceil(9 * 0.9) = 9 > 8
    assert e.value.field == "scores" and e.value.value == "8" and e.value.allowed == ">= 9 points"
    with pytest.raises(InvalidValueError) as e2:
        cf.conformal_quantile([1.0, -1.0, 2.0], 0.5)
    assert e2.value.field == "scores"
    with pytest.raises(InvalidValueError) as e3:
        cf.conformal_quantile([1.0, float("nan"), 2.0], 0.5)
    assert e3.value.field == "scores" and e3.value.value == "nan"
    with pytest.raises(ShapeError):
        cf.conformal_quantile(np.ones((3, 3)), 0.5)


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.1, 1.5, float("nan"), float("inf"), "x"])
def test_bad_alpha(alpha: object) -> None:
    with pytest.raises(InvalidValueError) as e:
        cf.conformal_quantile(np.ones(50), alpha)  # type: ignore[arg-type]
    assert e.value.field == "alpha" and e.value.value == repr(alpha) and e.value.allowed == "0 < alpha < 1"


def test_finite_sample_coverage_is_k_over_n_plus_one() -> None:
    """Exchangeable continuous scores: P(new score <= q) = k / (n + 1) exactly; here n = 10, 10/11."""
    rng = np.random.default_rng(0)
    reps, n = 20_000, 10
    cal = rng.exponential(1.0, (reps, n))
    new = rng.exponential(1.0, reps)
    q = np.array([cf.conformal_quantile(c, 0.1) for c in cal])
    covered = float(np.mean(new <= q))
    assert abs(covered - 10 / 11) < 3 * math.sqrt(0.09 / reps)
    naive = np.quantile(cal, 0.9, axis=1)  # the uncorrected quantile covers less
    assert float(np.mean(new <= naive)) < covered - 0.02


# ------------------------------------------------------------------ patient splits and coverage


def _exchangeable(
    n_patients: int = 200, per: int = 20, seed: int = 0, hetero: bool = False
) -> dict[str, np.ndarray]:
    """Independent patients; the estimate is uniform 0..30 mmHg, the label adds N(0, sd^2)."""
    rng = np.random.default_rng(seed)
    pid = np.repeat(np.arange(n_patients), per)
    est = rng.uniform(0, 30, pid.size)
    sd = 0.2 + 0.1 * est if hetero else np.full(pid.size, 1.5)
    y = est + rng.normal(0, 1, pid.size) * sd
    scen = np.where(np.arange(pid.size) % 3 == 0, "a", "b")
    return {"est": est, "y": y, "pid": pid, "scen": scen}


def test_patient_split_is_disjoint_and_complete() -> None:
    pid = np.random.default_rng(1).integers(0, 37, 2000)
    for seed in range(5):
        cal, test = cf.patient_split(pid, 0.4, seed)
        assert not set(pid[cal]) & set(pid[test])
        assert np.array_equal(np.sort(np.concatenate([cal, test])), np.arange(pid.size))
        assert len(np.unique(pid[cal])) == round(0.4 * 37)
    a, _ = cf.patient_split(pid, 0.4, 0)
    b, _ = cf.patient_split(pid, 0.4, 0)
    c, _ = cf.patient_split(pid, 0.4, 1)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize(
    ("pid", "frac", "field"), [([0, 0, 0], 0.5, "patient_id"), ([0, 1], 0.0, "cal_fraction")]
)
def test_patient_split_errors(pid: list[int], frac: float, field: str) -> None:
    with pytest.raises(InvalidValueError) as e:
        cf.patient_split(pid, frac)
    assert e.value.field == field


def test_coverage_near_nominal_on_an_exchangeable_problem() -> None:
    d = _exchangeable()
    covs = []
    for seed in range(10):
        r = cf.evaluate_split(d["est"], d["y"], d["pid"], d["scen"], alpha=0.1, seed=seed)
        assert not set(r["calibration_patients"]) & set(r["test_patients"])
        assert abs(r["test"]["coverage"] - 0.9) < 0.03
        covs.append(r["test"]["coverage"])
        # N(0, 1.5^2): the 90 % half-width is 1.645 * 1.5 = 2.47
        assert r["calibration"]["q"] == pytest.approx(2.47, abs=0.15)
        assert set(r["per_scenario"]) == {"a", "b"}
    assert abs(float(np.mean(covs)) - 0.9) < 0.01
    loo = cf.cross_patient(d["est"], d["y"], d["pid"], d["scen"], alpha=0.1, folds=10)
    assert abs(loo["coverage"] - 0.9) < 0.015 and loo["folds"] == 10 and loo["patients"] == 200
    rep = cf.repeated_splits(d["est"], d["y"], d["pid"], alpha=0.2, splits=20)
    assert abs(rep["coverage_mean"] - 0.8) < 0.015 and rep["within_tolerance"] > 0.8


def test_normalised_intervals_adapt_to_heteroscedastic_errors() -> None:
    d = _exchangeable(hetero=True, seed=2)
    high = d["est"] > 20
    res = {}
    for method in cf.METHODS:
        cal_idx, test_idx = cf.patient_split(d["pid"], 0.5, 0)
        cal = cf.calibrate(d["est"][cal_idx], d["y"][cal_idx], 0.1, method, patient_id=d["pid"][cal_idx])
        lo, hi = cal.bounds(d["est"][test_idx])
        inside = (d["y"][test_idx] >= lo) & (d["y"][test_idx] <= hi)
        res[method] = (inside.mean(), inside[high[test_idx]].mean(), (hi - lo).mean(), cal)
    for method, (overall, _, _, _) in res.items():
        assert abs(overall - 0.9) < 0.03, method
    # The absolute interval under-covers where the errors are large; the normalised one does not.
    assert res["absolute"][1] < 0.85
    assert abs(res["normalised"][1] - 0.9) < 0.04
    assert res["normalised"][2] < res["absolute"][2]
    cal_n = res["normalised"][3]
    assert cal_n.scale_b > 0 and cal_n.info["sigma_fit_windows"] > 0


def test_normalised_needs_patients() -> None:
    d = _exchangeable(n_patients=20)
    with pytest.raises(InvalidValueError) as e:
        cf.calibrate(d["est"], d["y"], 0.1, "normalised")
    assert e.value.field == "patient_id"
    with pytest.raises(InvalidValueError) as e2:
        cf.calibrate(d["est"], d["y"], 0.1, "quantile-regression")
    assert e2.value.field == "method" and e2.value.allowed == "absolute, normalised"
    with pytest.raises(InvalidValueError) as e3:
        cf.cross_patient(d["est"], d["y"], d["pid"], folds=1)
    assert e3.value.field == "folds"


# ------------------------------------------------------------------ the calibration file and interval()


def test_calibration_round_trip_and_bad_files(tmp_path: Path) -> None:
    cal = cf.Calibration(alpha=0.1, method="normalised", q=1.7, scale_a=0.5, scale_b=0.1, scale_floor=0.2)
    p = cal.save(tmp_path / "c.json")
    assert cf.Calibration.load(p) == cal
    assert not list(tmp_path.glob("*.tmp"))
    lo, hi = cal.bounds([0.0, 10.0, -100.0])
    np.testing.assert_allclose(hi - lo, 2 * 1.7 * np.array([0.5, 1.5, 0.2]))
    for text, field in (
        ("{not json", "calibration"),
        ('{"format": "other"}', "format"),
        ("[1, 2]", "format"),
        ('{"format": "lvadcore-conformal-1", "alpha": 0.1}', "calibration"),
    ):
        bad = tmp_path / "bad.json"
        bad.write_text(text)
        with pytest.raises(FormatError) as e:
            cf.Calibration.load(bad)
        assert e.value.field == field
    doc = cal.to_dict() | {"q": -1.0}
    (tmp_path / "neg.json").write_text(json.dumps(doc))
    with pytest.raises(InvalidValueError) as e2:
        cf.Calibration.load(tmp_path / "neg.json")
    assert e2.value.field == "q"
    with pytest.raises(FormatError):
        cf.Calibration.load(tmp_path / "missing.json")


def test_interval_uses_the_sidecar_and_checks_the_model(tmp_path: Path) -> None:
    model = write_tiny_cnn(tmp_path / "tiny.safetensors")
    other = write_tiny_cnn(tmp_path / "other.safetensors", seed=1)
    x = (5 + np.random.default_rng(0).normal(0, 1, (6, 600))).astype(np.float32)
    assert cf.sidecar_path(model) == tmp_path / "tiny.conformal.json"
    cf.Calibration(alpha=0.1, method="absolute", q=2.0, model_checksum=cf.model_checksum(model)).save(
        cf.sidecar_path(model)
    )
    est, lo, hi = cf.interval(model, x)
    assert est.shape == (6,) and np.all(np.isfinite(est))
    np.testing.assert_allclose(hi - lo, 4.0)
    with pytest.raises(FormatError) as e:
        cf.interval(other, x, cf.sidecar_path(model))
    assert e.value.field == "model_checksum"
    with pytest.raises(ShapeError):
        cf.interval(model, x[0])


def test_run_conformal_document(tmp_path: Path) -> None:
    model = write_tiny_cnn(tmp_path / "tiny.safetensors")
    from lvadcore.robustness import load_engine

    rng = np.random.default_rng(3)
    n = 600
    x = (5 + rng.normal(0, 1, (n, 600))).astype(np.float32)
    pid = np.arange(n) % 30
    est = load_engine(model).predict(x)
    w = Windows(
        x=x,
        y=(est + rng.normal(0, 1, n)).astype(np.float32),
        run_id=pid.astype(np.int64),
        patient_id=pid.astype(np.int64),
        scenario=np.where(pid % 2 == 0, "s1", "s2"),
        speed=np.zeros(n, np.float32),
        t_peak=np.zeros(n, np.float32),
        beat=np.zeros(n, np.int64),
    )
    save = tmp_path / "cal.json"
    doc = cf.run_conformal(model, w, tmp_path / "o", alpha=0.1, splits=10, save_calibration=save)
    for method in cf.METHODS:
        loo = doc["methods"][method]["leave_one_patient_out"]
        assert loo["folds"] == 30 and abs(loo["coverage"] - 0.9) < 0.04
        assert set(loo["per_scenario"]) == {"s1", "s2"}
    saved = cf.Calibration.load(save)
    assert saved.method == "absolute" and saved.n_calibration == n and saved.info["patients"] == 30
    md = (tmp_path / "o" / "conformal.md").read_text()
    assert "leave one patient out" in md and "normalised" in md
    with pytest.raises(LvadError) as e:
        cf.run_conformal(model, w, tmp_path / "o2", methods=())
    assert e.value.field == "method"


def test_the_shipped_model_has_a_matching_calibration() -> None:
    path = cf.sidecar_path(DEFAULT_MODEL)
    assert path.is_file(), "python/lvadcore/data/default_cnn.conformal.json must ship with the model"
    cal = cf.Calibration.load(path)
    assert cal.model_checksum == cf.model_checksum(DEFAULT_MODEL), "recalibrate after retraining the model"
    assert cal.alpha == 0.1 and 0.5 < cal.q < 10.0 and cal.n_calibration > 1000
