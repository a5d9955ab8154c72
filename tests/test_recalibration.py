"""Affine output recalibration: the least-squares map, the rewritten file (weights untouched, every
engine and member mapped alike), its record, and the refusals that write nothing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lvadcore import conformal
from lvadcore.errors import InvalidValueError, ShapeError
from lvadcore.export import (
    load_numpy,
    load_rust,
    model_identity,
    read_safetensors,
    save_ensemble,
    short_identity,
    training_cohorts,
)
from lvadcore.recalibration import SLOPE_RANGE, fit_affine, recalibrate, recalibration_history
from tiny_cnn import write_tiny_cnn


def _flow(n: int, seed: int = 0) -> np.ndarray:
    """Pump-flow-like windows: a pulse of random amplitude and phase on a random mean (L/min)."""
    rng = np.random.default_rng(seed)
    t = np.arange(600) / 200.0
    amp, mean, phase = rng.uniform(1, 4, (3, n, 1)) * [[[1.0]], [[1.5]], [[1.0]]]
    return (mean + amp * np.sin(2 * np.pi * 1.3 * t + phase)).astype(np.float32)


def test_fit_recovers_an_exact_map_and_is_least_squares() -> None:
    rng = np.random.default_rng(1)
    est = rng.normal(10, 5, 500)
    fit = fit_affine(est, 2.0 + 1.1 * est)
    assert fit.intercept == pytest.approx(2.0, abs=1e-9) and fit.slope == pytest.approx(1.1, abs=1e-12)
    assert fit.after["rmse"] < 1e-9 and fit.before["rmse"] > 1.0 and fit.n == 500
    # With noise, the fitted map is the least-squares one: no nearby map does better.
    y = 1.0 + 1.05 * est + rng.normal(0, 1, 500)
    fit = fit_affine(est, y)
    sse = float(np.sum((fit.apply(est) - y) ** 2))
    for da, db in [(0.01, 0), (-0.01, 0), (0, 1e-3), (0, -1e-3)]:
        assert np.sum((fit.intercept + da + (fit.slope + db) * est - y) ** 2) > sse
    assert abs(fit.after["bias"]) < 1e-9  # least squares with an intercept leaves no mean error
    assert sum(b["n"] for b in fit.bands) == 500


@pytest.mark.parametrize(
    ("est", "y", "field"),
    [
        (np.ones(10), np.arange(10.0), "estimate"),  # nothing to fit a slope to
        (np.arange(10.0), np.arange(9.0), "measured"),
        (np.arange(1.0), np.arange(1.0), "measured"),
        (np.r_[np.arange(9.0), np.nan], np.arange(10.0), "measured"),
    ],
)
def test_fit_refuses_what_it_cannot_fit(est: np.ndarray, y: np.ndarray, field: str) -> None:
    with pytest.raises((InvalidValueError, ShapeError)) as e:
        fit_affine(est, y)
    assert e.value.field == field


def test_recalibrated_file_maps_every_engine_and_keeps_the_weights(tmp_path: Path) -> None:
    src = write_tiny_cnn(tmp_path / "m.safetensors", output_mean=8.0, output_std=3.0)
    x = _flow(400)
    old = load_rust(src).predict(x)
    assert np.std(old) > 0.05
    y = -0.5 + 1.08 * old + np.random.default_rng(2).normal(0, 0.05, len(old))
    out = tmp_path / "cal.safetensors"
    fit = recalibrate(src, x, y, out, data=["cohorts/a"], cohort_seeds=[7])
    assert fit.slope == pytest.approx(1.08, abs=0.01) and fit.intercept == pytest.approx(-0.5, abs=0.1)
    np.testing.assert_allclose(load_rust(out).predict(x), fit.apply(old), atol=1e-9)
    np.testing.assert_allclose(load_numpy(out).predict(x), fit.apply(old), atol=1e-4)
    t0, m0 = read_safetensors(src)
    t1, m1 = read_safetensors(out)
    assert t0.keys() == t1.keys() and all(np.array_equal(t0[k], t1[k]) for k in t0)
    assert m1["checksum"] == m0["checksum"]
    assert {k for k in m0 if m0[k] != m1[k]} == {"output_mean", "output_std", "train_info"}
    # The record: the fit, and the windows' cohorts beside the ones the file had.
    [entry] = recalibration_history(out)
    assert entry["slope"] == fit.slope and entry["n"] == 400 and entry["cohort_seeds"] == [7]
    assert 7 in training_cohorts(m1)[1] and "cohorts/a" in training_cohorts(m1)[0]
    assert recalibration_history(src) == []
    # A conformal calibration of the file before does not pass for the file after.
    assert conformal.model_checksum(src) == m0["checksum"] != conformal.model_checksum(out)
    # The identity of a recalibrated file: its weights' checksum and a digest of its output maps.
    ident = model_identity(m1)
    assert ident.startswith(m0["checksum"] + "+") and len(ident) == 64 + 1 + 16
    assert model_identity(m0) == m0["checksum"]
    assert short_identity(ident) == m0["checksum"][:12] + ident[64:]
    assert short_identity(model_identity(m0)) == m0["checksum"][:12]
    # Again on labels the file already reads exactly: slope 1, and the two maps compose.
    again = recalibrate(out, x, load_rust(out).predict(x), tmp_path / "again.safetensors")
    assert again.slope == pytest.approx(1.0, abs=1e-9) and again.intercept == pytest.approx(0.0, abs=1e-7)
    assert len(recalibration_history(tmp_path / "again.safetensors")) == 2


def test_ensemble_members_share_the_map(tmp_path: Path) -> None:
    a = write_tiny_cnn(tmp_path / "a.safetensors", seed=1, output_mean=6.0, output_std=2.0)
    b = write_tiny_cnn(tmp_path / "b.safetensors", seed=2, output_mean=9.0, output_std=4.0)
    ens = tmp_path / "ens.safetensors"
    save_ensemble([a, b], ens, train_info={"cohort_seeds": [1]})
    x = _flow(300, seed=3)
    old = load_rust(ens).predict(x)
    fit = recalibrate(ens, x, 3.0 + 0.9 * old, tmp_path / "cal.safetensors", cohort_seeds=[5])
    members = load_numpy(tmp_path / "cal.safetensors").networks
    for net, src in zip(members, (a, b), strict=True):
        np.testing.assert_allclose(net.predict(x), fit.apply(load_numpy(src).predict(x)), atol=1e-4)
    np.testing.assert_allclose(load_rust(tmp_path / "cal.safetensors").predict(x), fit.apply(old), atol=1e-9)
    info = json.loads(read_safetensors(tmp_path / "cal.safetensors")[1]["train_info"])
    assert info["cohort_seeds"] == [1, 5] and len(info["recalibration"]) == 1


def test_refusals_write_nothing(tmp_path: Path) -> None:
    src = write_tiny_cnn(tmp_path / "m.safetensors")
    before = src.read_bytes()
    x = _flow(200, seed=4)
    old = load_rust(src).predict(x)
    # The output exists: the model itself, or any other file, is kept as it was.
    for existing in (src, tmp_path / "other.bin"):
        existing.write_bytes(existing.read_bytes() if existing == src else b"keep")
        with pytest.raises(InvalidValueError, match="'out'") as e:
            recalibrate(src, x, old, existing)
        assert e.value.field == "out"
    assert src.read_bytes() == before and (tmp_path / "other.bin").read_bytes() == b"keep"
    # A slope outside the range (labels that fall as the estimate rises): refused, no file.
    out = tmp_path / "never.safetensors"
    with pytest.raises(InvalidValueError, match="slope") as e:
        recalibrate(src, x, 20.0 - old, out)
    assert e.value.field == "slope" and str(SLOPE_RANGE[0]) in str(e.value.allowed)
    with pytest.raises(ShapeError):
        recalibrate(src, x, old[:-1], out)
    assert not out.exists()


def test_recalibrate_command_on_a_cohort(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from lvadcore.cli import main

    data = tmp_path / "cohort"
    argv = ["cohort", "--patients", "2", "--seed", "9", "--speeds", "2400,3200", "--scenarios", "falling_svr"]
    argv += ["--t-scenario", "30", "--t-end", "36", "--no-progress", "--no-figures", "--out", str(data)]
    assert main(argv) == 0
    model = write_tiny_cnn(tmp_path / "m.safetensors", output_mean=8.0, output_std=3.0)
    out = tmp_path / "cal.safetensors"
    capsys.readouterr()
    assert main(["recalibrate", "--model", str(model), "--data", str(data), "--out", str(out), "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert fit["n"] >= 10 and fit["after"]["rmse"] <= fit["before"]["rmse"]
    [entry] = recalibration_history(out)
    assert entry["cohort_seeds"] == [9] and entry["data"] == [str(data)] and entry["slope"] == fit["slope"]
    # Again to the same path: refused (exit 2), the file written first kept.
    written = out.read_bytes()
    assert main(["recalibrate", "--model", str(model), "--data", str(data), "--out", str(out)]) == 2
    assert out.read_bytes() == written and "'out'" in capsys.readouterr().err
