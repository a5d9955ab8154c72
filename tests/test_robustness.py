"""CNN accuracy against pump-flow impairments (lvadcore.robustness), the `robustness` and `conformal`
commands end to end on a small cohort directory, and the noise augmentation of training."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from lvadcore import robustness as rb
from lvadcore.conformal import Calibration
from lvadcore.errors import FormatError, InvalidValueError, LvadError
from lvadcore.windows import Windows
from tiny_cnn import write_tiny_cnn


def _windows(n: int = 400, n_patients: int = 8, seed: int = 0) -> Windows:
    """Smooth flow-like windows (about 5 +/- 2 L/min) with two scenarios and labels to be filled in."""
    rng = np.random.default_rng(seed)
    t = np.arange(600) / 200.0
    amp = rng.uniform(1.0, 3.0, (n, 1))
    phase = rng.uniform(0, 2 * np.pi, (n, 1))
    x = (5.0 + amp * np.sin(2 * np.pi * 1.1 * t + phase)).astype(np.float32)
    pid = np.arange(n) % n_patients
    return Windows(
        x=x,
        y=np.zeros(n, np.float32),
        run_id=(pid * 2 + (np.arange(n) // n_patients) % 2).astype(np.int64),
        patient_id=pid.astype(np.int64),
        scenario=np.where(np.arange(n) % 2 == 0, "a", "b"),
        speed=np.full(n, 2800.0, np.float32),
        t_peak=np.zeros(n, np.float32),
        beat=np.zeros(n, np.int64),
    )


def _labelled(model: Path, n: int = 400, seed: int = 0) -> Windows:
    """Windows whose labels are the model's clean estimate plus a little noise (RMSE about 0.2)."""
    w = _windows(n, seed=seed)
    clean = rb.load_engine(model).predict(w.x)
    y = (clean + np.random.default_rng(seed + 1).normal(0, 0.2, n)).astype(np.float32)
    return Windows(**{**{f: getattr(w, f) for f in w.__dataclass_fields__}, "y": y})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_cnn(tmp_path_factory.mktemp("cnn") / "tiny.safetensors")


# ------------------------------------------------------------------ impairments


def test_impairment_bias_scale_are_exact_and_noise_has_its_sd() -> None:
    x = np.full((50, 600), 4.0, np.float32)
    rng = np.random.default_rng(0)
    out = rb.Impairment(bias=0.5, scale=1.2).apply(x, rng)
    assert out.dtype == np.float32 and np.allclose(out, 4.0 * 1.2 + 0.5)
    noisy = rb.Impairment(noise_sd=0.38).apply(x, np.random.default_rng(1))
    assert abs(float(np.std(noisy - x)) - 0.38) < 0.01
    assert abs(float(np.mean(noisy - x))) < 0.01
    assert np.array_equal(rb.Impairment().apply(x, rng), x)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"noise_sd": -0.1}, "noise_sd"),
        ({"noise_sd": float("nan")}, "noise_sd"),
        ({"noise_sd": 11.0}, "noise_sd"),
        ({"bias": float("inf")}, "bias"),
        ({"bias": -20.0}, "bias"),
        ({"scale": 0.0}, "scale"),
        ({"scale": float("nan")}, "scale"),
    ],
)
def test_bad_impairments_are_typed_errors(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(InvalidValueError) as e:
        rb.Impairment(**kwargs)
    assert e.value.field == field and e.value.value == repr(next(iter(kwargs.values())))
    assert e.value.allowed and "allowed" in str(e.value)


@pytest.mark.parametrize("text", ["", " , ", "0,abc", "0,-1", "0,nan", "100"])
def test_bad_noise_lists_are_refused(text: str) -> None:
    with pytest.raises(InvalidValueError) as e:
        rb.parse_levels(text)
    assert e.value.field == "noise" and e.value.allowed
    assert "allowed" in str(e.value)


def test_parse_levels() -> None:
    assert rb.parse_levels("0, 0.1,0.38,1.6") == (0.0, 0.1, 0.38, 1.6)
    assert rb.parse_levels([0, 1]) == (0.0, 1.0)


def test_chunking_does_not_change_the_draws(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    w = _windows(300)
    engine = rb.load_engine(tiny)
    imp = rb.Impairment(noise_sd=0.5)
    whole = rb.predict_impaired(engine, w.x, imp, rb.level_rng(3, 1))
    monkeypatch.setattr(rb, "CHUNK", 7)
    chunked = rb.predict_impaired(engine, w.x, imp, rb.level_rng(3, 1))
    np.testing.assert_allclose(chunked, whole, rtol=0, atol=1e-9)


def test_moving_average_by_hand_and_noise_reduction() -> None:
    x = np.array([[1.0, 2.0, 3.0, 4.0, 5.0]], np.float32)
    # k = 3, edges replicated: [1,1,2] [1,2,3] [2,3,4] [3,4,5] [4,5,5]
    np.testing.assert_allclose(rb.moving_average(x, 3), [[4 / 3, 2, 3, 4, 14 / 3]], rtol=1e-6)
    np.testing.assert_array_equal(rb.moving_average(x, 1), x)
    noise = np.random.default_rng(0).normal(0, 1, (20, 600)).astype(np.float32)
    assert abs(float(rb.moving_average(noise, 9).std()) - 1 / 3) < 0.02  # white noise: SD / sqrt(k)


@pytest.mark.parametrize("k", [0, -3, 601, 2.5, True, "3"])
def test_bad_smoothing_is_refused(k: object, tiny: Path) -> None:
    w = _windows(20)
    with pytest.raises(InvalidValueError) as e:
        rb.predict_impaired(rb.load_engine(tiny), w.x, rb.Impairment(), rb.level_rng(0, 0), k)  # type: ignore[arg-type]
    assert e.value.field == "smooth" and e.value.value == repr(k)


# ------------------------------------------------------------------ sweep


def test_sweep_is_finite_seeded_and_error_grows_with_noise(tiny: Path) -> None:
    w = _labelled(tiny)
    engine = rb.load_engine(tiny)
    levels = (0.0, 0.1, 0.5, 1.0, 3.0)
    res = rb.sweep(engine, w, levels, seed=5)
    assert [r["noise_sd"] for r in res.rows] == list(levels)
    for r in res.rows:
        assert all(np.isfinite(r[k]) for k in ("r", "rmse", "rpc", "bias", "cv_pct"))
        assert r["n"] == len(w)
    rmse = [r["rmse"] for r in res.rows]
    assert rmse[0] < 0.3  # the labels' own noise
    assert all(b >= 0.9 * a for a, b in itertools.pairwise(rmse))  # monotone up to 10 %
    assert rmse[-1] > 3 * rmse[0]
    assert set(res.per_scenario[0]) == {"a", "b"}
    again = rb.sweep(engine, w, levels, seed=5)
    assert again.rows == res.rows
    other = rb.sweep(engine, w, levels, seed=6)
    assert other.rows[0] == res.rows[0] and other.rows[-1]["rmse"] != res.rows[-1]["rmse"]
    smoothed = rb.sweep(engine, w, levels, seed=5, smooth=9)
    assert smoothed.meta["smooth"] == 9 and smoothed.rows[-1]["rmse"] != res.rows[-1]["rmse"]


def test_bias_and_scale_move_the_estimate(tiny: Path) -> None:
    w = _labelled(tiny)
    engine = rb.load_engine(tiny)
    base = rb.sweep(engine, w, [0.0]).rows[0]
    biased = rb.sweep(engine, w, [0.0], bias=1.0).rows[0]
    scaled = rb.sweep(engine, w, [0.0], scale=1.2).rows[0]
    assert biased["rmse"] > base["rmse"] and scaled["rmse"] > base["rmse"]
    assert biased["flow_bias"] == 1.0 and scaled["flow_scale"] == 1.2


def test_sweep_coverage_column_with_a_calibration(tiny: Path) -> None:
    w = _labelled(tiny)
    cal = Calibration(alpha=0.1, method="absolute", q=0.33)
    res = rb.sweep(rb.load_engine(tiny), w, [0.0, 2.0], calibration=cal)
    assert 0.8 < res.rows[0]["coverage"] <= 1.0
    assert res.rows[1]["coverage"] < res.rows[0]["coverage"]
    assert res.rows[0]["mean_width"] == pytest.approx(0.66)
    assert "interval coverage" in res.markdown()


def test_sweep_bad_arguments(tiny: Path) -> None:
    engine = rb.load_engine(tiny)
    w = _labelled(tiny)
    with pytest.raises(InvalidValueError) as e:
        rb.sweep(engine, w, [0.1], seed=-1)
    assert e.value.field == "seed"
    with pytest.raises(LvadError) as e2:
        rb.sweep(engine, w.subset(np.arange(1)), [0.1])
    assert e2.value.field == "windows"


def test_run_robustness_writes_table_and_plot(tiny: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    w = _labelled(tiny)
    res = rb.run_robustness(tiny, w, tmp_path / "r", [0.0, 0.38])
    import pandas as pd

    df = pd.read_csv(tmp_path / "r" / "robustness.csv")
    assert list(df["noise_sd"]) == [0.0, 0.38]
    assert {"r", "rmse", "bias", "rpc"} <= set(df.columns)
    doc = json.loads((tmp_path / "r" / "robustness.json").read_text())
    assert doc["rows"] == res.rows and doc["meta"]["seed"] == 0
    assert (tmp_path / "r" / "robustness.md").read_text().count("\n") == 4
    assert (tmp_path / "r" / "robustness.png").stat().st_size > 1000
    back = rb.load_result(tmp_path / "r" / "robustness.json")
    assert back.rows == res.rows and back.meta == res.meta
    both = rb.plot({"a": res, "b": back}, tmp_path / "both.png")
    assert both.stat().st_size > 1000
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(FormatError) as e:
        rb.load_result(tmp_path / "bad.json")
    assert e.value.field == "path"


# ------------------------------------------------------------------ the commands on a cohort directory


@pytest.fixture(scope="module")
def cohort_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four patients (scaled default LV), two speeds each, 40 s runs: the layout `lvadcore cohort` writes."""
    h5py = pytest.importorskip("h5py")
    import pandas as pd

    from lvadcore import _core

    data = tmp_path_factory.mktemp("cohort")
    (data / "runs").mkdir()
    cols = [c for c, _ in _core.beat_columns()]
    names = [r["name"] for r in _core.parameter_table()]
    q_index = [c for c, _ in _core.channels()].index("q_p")
    base = np.asarray(_core.preset_values("default"))
    rows, run_id = [], 0
    for pid, factor in enumerate((0.85, 0.95, 1.05, 1.15)):
        values = base.copy()
        values[names.index("e_es_lvf")] *= factor
        for scenario, speed in (("low", 2400.0), ("high", 3000.0)):
            out = _core.run_job(
                {
                    "params": values.tolist(),
                    "kind": "program",
                    "segments": [(0.0, 0.0), (25.0, speed)],
                    "duration": 40.0,
                }
            )
            with h5py.File(data / "runs" / f"run_{run_id:05d}.nc", "w") as f:
                f["q_p"] = out["channels"][q_index].astype(np.float32)
                for name in ("t_onset", "preload", "duration"):
                    f[name] = out["beats"][:, cols.index(name)]
            rows.append(
                {"run_id": run_id, "patient_id": pid, "scenario": scenario, "speed_rpm": speed}
                | {"status": "ok"}
            )
            run_id += 1
    pd.DataFrame(rows).to_parquet(data / "runs.parquet")
    return data


def test_robustness_command(tiny: Path, cohort_dir: Path, tmp_path: Path) -> None:
    from lvadcore.cli import main

    out = tmp_path / "rob"
    argv = ["robustness", "--model", str(tiny), "--data", str(cohort_dir), "--out", str(out)]
    code = main([*argv, "--noise", "0,0.5", "--no-plot", "--seed", "2"])
    assert code == 0
    doc = json.loads((out / "robustness.json").read_text())
    assert [r["noise_sd"] for r in doc["rows"]] == [0.0, 0.5]
    assert doc["meta"]["patients"] == 4 and doc["meta"]["seed"] == 2
    assert doc["meta"]["data_provenance"] == {}  # this directory has no manifest.json
    (cohort_dir / "manifest.json").write_text(
        json.dumps(
            {"command": ["lvadcore", "cohort", "--disjoint-from", "x"], "config": {"cohort": {"seed": 7}}}
        )
    )
    try:
        assert rb.data_provenance(cohort_dir) == {
            "command": ["lvadcore", "cohort", "--disjoint-from", "x"],
            "seed": 7,
            "n_patients": None,
        }
    finally:
        (cohort_dir / "manifest.json").unlink()
    assert all(np.isfinite(r["rmse"]) for r in doc["rows"])


def test_conformal_command_saves_a_usable_calibration(tiny: Path, cohort_dir: Path, tmp_path: Path) -> None:
    from lvadcore.cli import main
    from lvadcore.conformal import interval, model_checksum
    from lvadcore.windows import load_cohort

    out, save = tmp_path / "conf", tmp_path / "tiny.conformal.json"
    argv = ["conformal", "--model", str(tiny), "--data", str(cohort_dir), "--out", str(out)]
    code = main([*argv, "--alpha", "0.2", "--method", "absolute", "--splits", "5", "--save", str(save)])
    assert code == 0
    doc = json.loads((out / "conformal.json").read_text())
    loo = doc["methods"]["absolute"]["leave_one_patient_out"]
    assert loo["folds"] == 4 and 0.0 <= loo["coverage"] <= 1.0
    split = doc["methods"]["absolute"]["primary_split"]
    assert not set(split["calibration_patients"]) & set(split["test_patients"])
    cal = Calibration.load(save)
    assert cal.alpha == 0.2 and cal.model_checksum == model_checksum(tiny)
    w = load_cohort(cohort_dir)
    est, lo, hi = interval(tiny, w.x[:5], save)
    np.testing.assert_allclose(hi - est, cal.q)
    np.testing.assert_allclose(est - lo, cal.q)


@pytest.mark.parametrize(
    "argv",
    [
        ["robustness", "--noise", "0,-1"],
        ["robustness", "--scale", "0"],
        ["robustness", "--calibration", "/nonexistent/cal.json"],
        ["conformal", "--alpha", "1.5"],
        ["conformal", "--method", "bogus"],
        ["conformal", "--cal-fraction", "0"],
    ],
)
def test_commands_refuse_bad_arguments(
    argv: list[str], cohort_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from lvadcore.cli import EXIT_BAD_INPUT, main

    full = [argv[0], "--data", str(cohort_dir), "--out", str(tmp_path / "o"), *argv[1:]]
    assert main(full) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "allowed" in err and err.count("\n") == 1


def test_missing_data_dir_is_a_format_error(tiny: Path, tmp_path: Path) -> None:
    with pytest.raises(FormatError) as e:
        rb.run_robustness(tiny, tmp_path / "nope", tmp_path / "o", [0.0])
    assert e.value.field == "data"


# ------------------------------------------------------------------ noise augmentation in training


def _two_step_digest(**kw: float | bool) -> str:
    """State digest of a 2-iteration fit of a tiny network on 24 random windows (seed 0)."""
    from lvadcore.model import CnnConfig, ConvSpec
    from lvadcore.train import TrainConfig, fit, state_digest

    rng = np.random.default_rng(0)
    x = (5 + rng.normal(0, 1, (24, 64))).astype(np.float32)
    y = rng.normal(10, 3, 24).astype(np.float32)
    small = CnnConfig(input_length=64, convs=(ConvSpec(5, 2, stride=2, padding=2, pool=2),), fc=(4,))
    cfg = TrainConfig(iterations=2, batch_size=8, seed=0, threads=1, **kw)
    return state_digest(fit(x, y, small, cfg).model)


def test_noise_augmentation_is_off_by_default_seeded_and_changes_training() -> None:
    pytest.importorskip("torch")
    from lvadcore.train import TrainConfig

    digest = _two_step_digest
    off, zero, on1, on2 = digest(), digest(noise_sd=0.0), digest(noise_sd=0.38), digest(noise_sd=0.38)
    assert off == zero
    assert on1 == on2 and on1 != off
    assert TrainConfig().noise_sd == 0.0


def test_uniform_noise_levels_are_seeded_and_differ_from_one_level() -> None:
    """noise_uniform draws each window's SD from U(0, noise_sd): seeded, another training than one
    level, off by default (False leaves the weights of fixed-level noise unchanged), and refused
    without noise."""
    pytest.importorskip("torch")
    from lvadcore.train import TrainConfig

    digest = _two_step_digest
    fixed = digest(noise_sd=0.38)
    assert digest(noise_sd=0.38, noise_uniform=False) == fixed
    uniform = digest(noise_sd=0.38, noise_uniform=True)
    assert uniform == digest(noise_sd=0.38, noise_uniform=True) and uniform not in (fixed, digest())
    assert TrainConfig().noise_uniform is False
    for bad in ({"noise_uniform": True}, {"noise_uniform": 1, "noise_sd": 0.3}):
        with pytest.raises(InvalidValueError) as e:
            TrainConfig(**bad)  # type: ignore[arg-type]
        assert e.value.field == "noise_uniform"


@pytest.mark.parametrize("sd", [-0.1, float("nan"), float("inf"), 11.0])
def test_bad_augmentation_noise(sd: float) -> None:
    pytest.importorskip("torch")
    from lvadcore.train import TrainConfig

    with pytest.raises(InvalidValueError) as e:
        TrainConfig(noise_sd=sd)
    assert e.value.field == "noise_sd" and e.value.value == repr(sd) and "L/min" in e.value.allowed


def test_sensor_augmentation_is_off_by_default_seeded_and_independent_of_noise() -> None:
    pytest.importorskip("torch")
    from lvadcore.train import TrainConfig

    digest = _two_step_digest

    off = digest()
    assert off == digest(offset_sd=0.0, gain_sd=0.0)
    offset, gain = digest(offset_sd=0.5), digest(gain_sd=0.1)
    assert len({off, offset, gain}) == 3 and offset == digest(offset_sd=0.5)
    # Its own generator: noise plus offset is neither alone, and noise alone is unchanged by it.
    assert digest(noise_sd=0.38, offset_sd=0.5) not in (digest(noise_sd=0.38), offset)
    assert (TrainConfig().offset_sd, TrainConfig().gain_sd) == (0.0, 0.0)


def test_offset_augmentation_teaches_the_network_to_ignore_a_flow_offset() -> None:
    """Windows whose level and amplitude both follow the label: trained plainly, the network reads
    the level too, so a +1 offset moves its estimate; trained with offsets it reads the shape, and
    the same offset moves it far less (the fault `bias` of `lvadcore faults`)."""
    pytest.importorskip("torch")
    from lvadcore.model import CnnConfig, ConvSpec
    from lvadcore.train import TrainConfig, fit, predict

    rng = np.random.default_rng(4)
    n, t = 600, np.arange(64)
    y = rng.uniform(2, 18, n).astype(np.float32)
    phase = rng.uniform(0, 2 * np.pi, (n, 1))
    level = 2 + y[:, None] / 4 + rng.normal(0, 0.2, (n, 1))
    x = (level + (0.5 + y[:, None] / 10) * np.sin(2 * np.pi * t / 16 + phase)).astype(np.float32)
    small = CnnConfig(
        input_length=64,
        convs=(ConvSpec(5, 4, padding=2), ConvSpec(5, 4, stride=2, padding=2, pool=2)),
        fc=(16,),
    )

    def shift(offset_sd: float) -> tuple[float, float]:
        cfg = TrainConfig(iterations=300, batch_size=128, lr=3e-3, seed=0, threads=1, offset_sd=offset_sd)
        m = fit(x, y, small, cfg).model
        clean = predict(m, x)
        moved = float(np.mean(predict(m, x + 1.0) - clean))
        return moved, float(np.sqrt(np.mean((clean - y) ** 2)))

    (plain, rmse_plain), (aug, rmse_aug) = shift(0.0), shift(1.0)
    print(
        f"+1 offset moves the estimate by {plain:+.2f} (plain) vs {aug:+.2f} (offset_sd 1); "
        f"RMSE {rmse_plain:.2f} vs {rmse_aug:.2f}"
    )
    assert abs(plain) > 1.0 and abs(aug) < abs(plain) / 3
    assert rmse_aug < 0.5 * float(np.std(y))  # it still estimates


@pytest.mark.parametrize(
    ("field", "sd"),
    [
        ("offset_sd", -0.1),
        ("offset_sd", float("nan")),
        ("offset_sd", 11.0),
        ("gain_sd", 0.6),
        ("gain_sd", -1e-3),
    ],
)
def test_bad_sensor_augmentation(field: str, sd: float) -> None:
    pytest.importorskip("torch")
    from lvadcore.train import TrainConfig

    with pytest.raises(InvalidValueError) as e:
        TrainConfig(**{field: sd})
    assert e.value.field == field and e.value.value == repr(sd) and "SD" in e.value.allowed
