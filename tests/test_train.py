"""Training: folds never share a patient in 'patient' mode, training is deterministic, and a tiny
end-to-end run learns (validation RMSE well below the label SD) in well under a minute."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads OpenMP (see lvadcore.model)

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from lvadcore.errors import InvalidValueError  # noqa: E402
from lvadcore.export import NumpyCnn  # noqa: E402
from lvadcore.metrics import agreement  # noqa: E402
from lvadcore.reproduce_config import DEFAULT_WEIGHT_DECAY, defaults  # noqa: E402
from lvadcore.train import (  # noqa: E402
    TrainConfig,
    cross_validate,
    distinct_rows,
    fit,
    fit_seeds,
    fold_model_paths,
    make_folds,
    predict,
    seed_model_path,
    state_digest,
)
from lvadcore.windows import Windows, simulate_windows  # noqa: E402

# Small settings for the fast test: the architecture is the paper's, the optimisation is shorter and
# decays (a constant rate's last iterate is too noisy after 300 steps). Measured on this cohort, fold 1
# of 4 (random mode), val RMSE / label SD = 0.36, 0.43, 0.16 for seeds 0, 1, 2 (about 15 s each).
QUICK = TrainConfig(iterations=300, batch_size=64, lr=3e-3, lr_schedule="cosine", seed=0, threads=2)


@pytest.fixture(scope="module")
def cohort() -> Windows:
    return simulate_windows(8, speeds=(2400.0, 3000.0), seed=3, duration=40.0)


def _fake(n_patients: int, runs_per_patient: int, per_run: int) -> Windows:
    n = n_patients * runs_per_patient * per_run
    run = np.repeat(np.arange(n_patients * runs_per_patient), per_run)
    return Windows(
        x=np.zeros((n, 600), np.float32),
        y=np.zeros(n, np.float32),
        run_id=run.astype(np.int64),
        patient_id=(run // runs_per_patient).astype(np.int64),
        scenario=np.full(n, "s"),
        speed=np.zeros(n, np.float32),
        t_peak=np.zeros(n, np.float32),
        beat=np.zeros(n, np.int64),
    )


def test_patient_folds_never_share_a_patient() -> None:
    w = _fake(23, 4, 5)
    folds = make_folds(w, "patient", 10, seed=0)
    assert len(folds) == 10
    seen = np.concatenate([va for _, va in folds])
    assert sorted(seen.tolist()) == list(range(len(w)))  # every window validated exactly once
    for tr, va in folds:
        assert not set(w.patient_id[tr]) & set(w.patient_id[va])
        assert len(tr) + len(va) == len(w)
    sizes = [len(set(w.patient_id[va])) for _, va in folds]
    assert max(sizes) - min(sizes) <= 1


def test_random_folds_split_runs() -> None:
    w = _fake(5, 8, 3)
    folds = make_folds(w, "random", 10, seed=0)
    shared = 0
    for tr, va in folds:
        assert not set(w.run_id[tr]) & set(w.run_id[va])  # a run is never split
        shared += bool(set(w.patient_id[tr]) & set(w.patient_id[va]))
    assert shared == 10  # with 5 patients and 40 runs, patients do appear on both sides
    assert [va.tolist() for _, va in make_folds(w, "random", 10, seed=0)] == [va.tolist() for _, va in folds]


def test_fold_errors() -> None:
    w = _fake(3, 2, 2)
    with pytest.raises(InvalidValueError, match="folds"):
        make_folds(w, "patient", 10)
    with pytest.raises(InvalidValueError, match="cv"):
        make_folds(w, "beats", 2)


def test_same_seed_same_weights(cohort: Windows) -> None:
    cfg = TrainConfig(iterations=4, batch_size=32, seed=5, threads=2)
    a = fit(cohort.x, cohort.y, config=cfg).model
    b = fit(cohort.x, cohort.y, config=cfg).model
    c = fit(cohort.x, cohort.y, config=TrainConfig(iterations=4, batch_size=32, seed=6, threads=2)).model
    assert state_digest(a) == state_digest(b)
    assert state_digest(a) != state_digest(c)


def test_distinct_rows_keeps_first_copies_in_order() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal((5, 600)).astype(np.float32)
    y = np.arange(5, dtype=np.float32)
    # rows 5, 6 copy rows 1 and 3; row 7 has row 0's window with another label; row 8 differs from
    # row 2 in one sample.
    x2 = np.concatenate([x, x[[1, 3]], x[[0]], x[[2]]])
    x2[8, 17] += 1e-6
    y2 = np.concatenate([y, y[[1, 3]], [9.0], y[[2]]]).astype(np.float32)
    order = np.array([5, 0, 1, 2, 3, 4, 6, 7, 8])  # a copy first: the earlier index is the one kept
    np.testing.assert_array_equal(distinct_rows(x2[order], y2[order]), [0, 1, 3, 4, 5, 7, 8])
    assert distinct_rows(x, y).tolist() == [0, 1, 2, 3, 4]


def test_dedupe_trains_on_the_distinct_windows(cohort: Windows) -> None:
    """Doubling every window changes nothing with dedupe on (the same batches, the same weights)."""
    cfg = TrainConfig(iterations=3, batch_size=32, seed=2, threads=2, dedupe=True)
    once = fit(cohort.x, cohort.y, config=cfg).model
    twice = fit(np.concatenate([cohort.x, cohort.x]), np.concatenate([cohort.y, cohort.y]), config=cfg).model
    plain = fit(
        np.concatenate([cohort.x, cohort.x]),
        np.concatenate([cohort.y, cohort.y]),
        config=replace(cfg, dedupe=False),
    ).model
    assert state_digest(once) == state_digest(twice)
    assert state_digest(once) != state_digest(plain)


def test_ema_returns_the_moving_average_of_the_iterates(cohort: Windows) -> None:
    """ema = 0.5 over two Adam steps: 0.25 w0 + 0.25 w1 + 0.5 w2 of the plain run's iterates."""
    from lvadcore.model import PreloadCnn

    base = TrainConfig(iterations=1, batch_size=32, seed=4, threads=2)
    torch.manual_seed(base.seed)
    w0 = dict(PreloadCnn().named_parameters())
    w1 = dict(fit(cohort.x, cohort.y, config=base).model.named_parameters())
    w2 = dict(fit(cohort.x, cohort.y, config=replace(base, iterations=2)).model.named_parameters())
    avg = fit(cohort.x, cohort.y, config=replace(base, iterations=2, ema=0.5, bn_recalibrate=2)).model
    for name, p in avg.named_parameters():
        want = 0.25 * w0[name] + 0.25 * w1[name] + 0.5 * w2[name]
        torch.testing.assert_close(p.detach(), want.detach(), rtol=1e-5, atol=1e-6)
    assert not torch.equal(dict(avg.named_parameters())["layers.0.weight"], w2["layers.0.weight"])


def test_weight_decay_is_decoupled_and_spares_biases_and_batch_norm(cohort: Windows) -> None:
    """One AdamW step is the Adam step minus lr x weight_decay x the initial weight, for every
    convolution and linear weight; biases and batch-norm parameters take the plain Adam step. 0 is
    plain Adam, bit for bit."""
    from lvadcore.model import PreloadCnn
    from lvadcore.train import state_digest

    base = TrainConfig(iterations=1, batch_size=32, seed=4, threads=2, lr=2e-3)
    torch.manual_seed(base.seed)
    w0 = dict(PreloadCnn().named_parameters())
    plain = dict(fit(cohort.x, cohort.y, config=base).model.named_parameters())
    decayed = fit(cohort.x, cohort.y, config=replace(base, weight_decay=0.3)).model
    checked = 0
    for name, p in decayed.named_parameters():
        want = plain[name] - 2e-3 * 0.3 * w0[name] if p.ndim >= 2 else plain[name]
        torch.testing.assert_close(p.detach(), want.detach(), rtol=1e-5, atol=1e-7)
        checked += p.ndim >= 2
    assert checked == 11  # eight convolutions, three linear layers
    zero = fit(cohort.x, cohort.y, config=replace(base, weight_decay=0.0)).model
    assert state_digest(zero) == state_digest(fit(cohort.x, cohort.y, config=base).model)
    for bad in (-0.1, 10.5, float("nan"), True):
        with pytest.raises(InvalidValueError) as e:
            TrainConfig(weight_decay=bad)
        assert e.value.field == "weight_decay"


def test_ema_needs_batch_norm_recalibration() -> None:
    with pytest.raises(InvalidValueError, match="bn_recalibrate"):
        TrainConfig(ema=0.99)
    with pytest.raises(InvalidValueError, match="'ema'"):
        TrainConfig(ema=1.0, bn_recalibrate=5)
    assert TrainConfig(ema=0.99, bn_recalibrate=5).ema == 0.99


def test_tiny_end_to_end_training_learns(cohort: Windows) -> None:
    """Held-out runs (the paper's 'random' mode) of eight simulated patients, 300 short iterations."""
    result = cross_validate(cohort, "random", folds=4, config=QUICK, max_folds=1)
    m = result.fold_metrics[0]
    va = result.fold_of == 0
    sd = float(np.std(cohort.y[va]))
    print(
        f"tiny training: val RMSE {m['rmse']:.2f} mmHg, label SD {sd:.2f} mmHg, R {m['r']:.3f}, "
        f"{result.fold_seconds[0]:.1f} s"
    )
    assert m["rmse"] < 0.5 * sd
    assert m["r"] > 0.9
    np.testing.assert_allclose(agreement(result.predicted[va], cohort.y[va])["rmse"], m["rmse"])


def test_bf16_training_is_deterministic(cohort: Windows) -> None:
    """The bf16 autocast option: same seed, same weights, and not the fp32 weights."""
    cfg = TrainConfig(iterations=4, batch_size=32, seed=5, threads=2, precision="bf16")
    a = fit(cohort.x, cohort.y, config=cfg).model
    b = fit(cohort.x, cohort.y, config=cfg).model
    assert state_digest(a) == state_digest(b)
    assert state_digest(a) != state_digest(
        fit(cohort.x, cohort.y, config=replace(cfg, precision="fp32")).model
    )
    with pytest.raises(InvalidValueError, match="precision") as e:
        TrainConfig(precision="fp16")
    assert e.value.field == "precision"


def test_auto_precision_reads_the_cpu_flags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`precision="auto"`: bf16 where the CPU flags show bf16 hardware, fp32 elsewhere, resolved when
    the config is made (so what is recorded is what ran)."""
    from lvadcore import train

    def cpu(name: str, text: str) -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    x86 = "processor\t: 0\nflags\t\t: fpu sse2 avx2 fma avx512f avx512bw{}\n"
    assert not train.bf16_hardware(cpu("skx", x86.format(" avx512_vnni")))
    assert train.bf16_hardware(cpu("spr", x86.format(" avx512_bf16 amx_tile amx_bf16")))
    assert train.bf16_hardware(cpu("cpx", x86.format(" avx512_bf16")))
    assert train.bf16_hardware(cpu("arm", "processor\t: 0\nFeatures\t: fp asimd sve bf16 i8mm\n"))
    assert not train.bf16_hardware(cpu("arm8", "Features\t: fp asimd crc32\n"))
    # A flag's name inside another line or word does not count.
    assert not train.bf16_hardware(cpu("text", "model name\t: bf16 avx512_bf16\nflags\t: avx512_bf16x\n"))
    assert not train.bf16_hardware(tmp_path / "missing")
    for has, want in ((True, "bf16"), (False, "fp32")):
        monkeypatch.setattr(train, "bf16_hardware", lambda has=has: has)
        cfg = TrainConfig(precision="auto")
        assert cfg.precision == want
        assert asdict(cfg)["precision"] == want
        assert replace(cfg, seed=3).precision == want


def test_predict_matches_forward(cohort: Windows) -> None:
    model = fit(cohort.x, cohort.y, config=TrainConfig(iterations=2, batch_size=32)).model
    with torch.no_grad():
        ref = model(torch.from_numpy(cohort.x[:10])).double().numpy()
    np.testing.assert_allclose(predict(model, cohort.x[:10], batch=3), ref, rtol=1e-6, atol=1e-5)


def test_predict_rust_engine_matches_torch(cohort: Windows) -> None:
    """The exported Rust model (what cross-validation predicts with) agrees with torch's float32
    forward to the export parity bound; an unknown engine is refused by name."""
    model = fit(cohort.x, cohort.y, config=TrainConfig(iterations=3, batch_size=32)).model
    est = predict(model, cohort.x[:200], engine="rust")
    assert est.shape == (200,) and est.dtype == np.float64
    np.testing.assert_allclose(est, predict(model, cohort.x[:200]), rtol=0, atol=1e-4)
    assert predict(model, cohort.x[:0], engine="rust").shape == (0,)
    with pytest.raises(InvalidValueError, match="engine") as e:
        predict(model, cohort.x[:5], engine="numpy")
    assert e.value.field == "engine"


def test_train_command_writes_its_outputs(tmp_path: Path) -> None:
    """`lvadcore train` end to end on a three-patient cohort directory with a few iterations."""
    import json

    import h5py
    import pandas as pd

    from lvadcore import _core
    from lvadcore.cli import main
    from lvadcore.export import NumpyCnn, NumpyEnsemble, load_numpy

    data = tmp_path / "cohort"
    (data / "runs").mkdir(parents=True)
    cols = [c for c, _ in _core.beat_columns()]
    q_index = [c for c, _ in _core.channels()].index("q_p")
    rows = []
    for run_id, (pid, speed) in enumerate([(0, 2400.0), (1, 2800.0), (2, 3200.0)]):
        out = _core.run_job(
            {
                "params": _core.preset_values("default"),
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
            {"run_id": run_id, "patient_id": pid, "scenario": "rest", "speed_rpm": speed, "status": "ok"}
        )
    pd.DataFrame(rows).to_parquet(data / "runs.parquet")
    out_dir = tmp_path / "out"
    args = [
        "train",
        "--data",
        str(data),
        "--out",
        str(out_dir),
        "--cv",
        "patient",
        "--folds",
        "3",
        "--iterations",
        "3",
        "--batch-size",
        "16",
        "--no-progress",
        "--ensemble",
    ]
    assert main(args) == 0
    doc = json.loads((out_dir / "cv_patient_folds.json").read_text())
    assert len(doc["fold_metrics"]) == 3 and "average" in doc
    table3 = pd.read_csv(out_dir / "cv_patient_table3.csv", index_col=0)
    assert list(table3.index.astype(str)) == ["1", "2", "3", "Average"]
    assert (out_dir / "train.log").read_text().count("fold") >= 3
    assert (out_dir / "cv_patient_predictions.npz").is_file()
    info = NumpyCnn.load(out_dir / "model.safetensors").train_info
    assert info["seed"] == 0 and info["cv"]["mode"] == "patient" and info["patients"] == 3
    # The command's default weight decay is the project's (reproduce's too); the library's is Adam's.
    assert info["train"]["weight_decay"] == DEFAULT_WEIGHT_DECAY == defaults()["training"]["weight_decay"]
    assert DEFAULT_WEIGHT_DECAY > 0 and TrainConfig().weight_decay == 0
    # --ensemble: the mean of the three fold models, each kept in DIR/folds.
    ens = load_numpy(out_dir / "ensemble.safetensors")
    assert isinstance(ens, NumpyEnsemble) and len(ens.members) == 3 and ens.train_info["patients"] == 3
    assert sorted(p.name for p in (out_dir / "folds").glob("*.safetensors")) == [
        f"fold_{i}.safetensors" for i in (1, 2, 3)
    ]
    # --final-seeds: one final network per seed in DIR/seeds, model.safetensors their ensemble.
    seeds_dir = tmp_path / "seeds-out"
    final_args = ["--cv", "none", "--iterations", "3", "--batch-size", "16", "--no-progress"]
    seeds_args = ["--final-seeds", "4,2", "--workers", "2"]
    assert main([*args[:3], "--out", str(seeds_dir), *final_args, *seeds_args]) == 0
    ens = load_numpy(seeds_dir / "model.safetensors")
    assert isinstance(ens, NumpyEnsemble) and len(ens.members) == 2
    assert ens.train_info["final_seeds"] == [4, 2]
    assert [m.train_info["seed"] for m in ens.members] == [4, 2]
    assert sorted(p.name for p in (seeds_dir / "seeds").glob("*.safetensors")) == [
        "model_seed2.safetensors",
        "model_seed4.safetensors",
    ]
    # --teacher: one network trained on the seed ensemble's estimates; the record names the teacher.
    student = tmp_path / "student"
    teacher = seeds_dir / "model.safetensors"
    t_args = ["--teacher", str(teacher), "--teacher-weight", "0.75"]
    assert main([*args[:3], "--out", str(student), *final_args, *t_args]) == 0
    info = NumpyCnn.load(student / "model.safetensors").train_info
    rec = info["teacher"]
    assert rec["model"] == str(teacher.resolve()) and rec["weight"] == 0.75 and rec["members"] == 2
    assert rec["checksum"] == ens.metadata["checksum"] and rec["agreement"]["n"] == info["windows"]
    assert "teacher" in (student / "train.log").read_text()


def test_train_command_refuses_bad_settings_before_writing(tmp_path: Path) -> None:
    from lvadcore.cli import main

    out = tmp_path / "never"
    for bad in (
        ["--iterations", "0"],
        ["--precision", "fp16"],
        ["--augment-noise", "-1"],
        ["--augment-noise-uniform"],  # without a noise SD
        ["--lowpass", "4"],
        ["--width", "0"],
        ["--width", "nan"],
        ["--weight-decay", "-0.1"],
        ["--weight-decay", "12"],
        ["--cv", "none", "--ensemble"],
        ["--only-folds", "11"],  # out of the 10 folds
        ["--only-folds", "3-1"],
        ["--only-folds", "2,2"],
        ["--only-folds", "x"],
        ["--only-folds", "1", "--max-folds", "2"],
        ["--only-folds", "1", "--ensemble"],
        ["--cv", "none", "--only-folds", "1"],
        ["--ema", "0.99"],
        ["--ema", "1.5", "--bn-recalibrate", "5"],
        ["--final-seeds", "1,1"],
        ["--final-seeds", "a"],
        ["--final-seeds", "1,2", "--no-final"],
        ["--teacher", "default"],  # with CV folds (the default --cv patient): refused
        ["--cv", "none", "--teacher", "default", "--no-final"],
        ["--cv", "none", "--teacher", "default", "--teacher-weight", "1.5"],
        ["--cv", "none", "--teacher", str(tmp_path / "missing.safetensors")],
    ):
        try:
            code = main(["train", "--data", str(tmp_path), "--out", str(out), *bad])
        except SystemExit as e:  # argparse refuses a bad choice itself
            code = e.code
        assert code == 2, bad
        assert not out.exists(), bad


def test_teacher_targets_blend_the_teacher_and_the_labels(tmp_path: Path) -> None:
    from lvadcore.export import load_estimator
    from lvadcore.train import teacher_targets
    from tiny_cnn import write_tiny_cnn

    teacher = write_tiny_cnn(tmp_path / "t.safetensors", output_mean=9.0, output_std=3.0)
    x, y = _random_windows(300)
    est = load_estimator(teacher).predict(x)
    assert np.std(est) > 0.1 and np.abs(est - y).max() > 1.0  # a teacher unlike the labels
    t1, rec = teacher_targets(x, y, teacher, 1.0)
    assert t1.dtype == np.float32 and np.allclose(t1, est, atol=1e-5)
    assert rec["weight"] == 1.0 and rec["members"] == 1 and rec["agreement"]["n"] == 300
    assert rec["agreement"]["rmse"] == pytest.approx(float(np.sqrt(np.mean((est - y) ** 2))), rel=1e-6)
    t_half, _ = teacher_targets(x, y, teacher, 0.25)
    assert np.allclose(t_half, 0.25 * est + 0.75 * y, atol=1e-5)
    t0, rec0 = teacher_targets(x, y, teacher, 0.0)
    assert np.array_equal(t0, y.astype(np.float32)) and rec0["agreement"] is None
    for bad, field in ((-0.1, "teacher_weight"), (1.01, "teacher_weight"), (float("nan"), "teacher_weight")):
        with pytest.raises(InvalidValueError) as e:
            teacher_targets(x, y, teacher, bad)
        assert e.value.field == field
    with pytest.raises(InvalidValueError) as e:
        teacher_targets(x[:, :500], y, teacher, 1.0)
    assert e.value.field == "teacher" and "600" in str(e.value)


def _random_windows(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    x = rng.normal(4.0, 1.0, (n, 600)).astype(np.float32)
    y = (3.0 * x[:, ::50].mean(1) + rng.normal(0.0, 0.5, n)).astype(np.float32)
    return x, y


def test_compiled_engine_is_the_eager_computation() -> None:
    """The compiled channels-last step trains the same network on the same batches with the same
    dropout masks: the loss curves agree to float rounding (measured on 2000 windows, 30 iterations
    of 1102: max |diff| 1.0e-3, as large as eager's own 1- vs 2-thread difference, 4.9e-4; the first
    losses agree to 1e-6), and the same seed gives the same weights."""
    x, y = _random_windows(600)
    cfg = TrainConfig(iterations=12, batch_size=256, seed=1, threads=2, engine="eager")
    eager = fit(x, y, config=cfg)
    a = fit(x, y, config=replace(cfg, engine="compiled"))
    b = fit(x, y, config=replace(cfg, engine="compiled"))
    assert state_digest(a.model) == state_digest(b.model)
    np.testing.assert_array_equal(a.losses, b.losses)
    np.testing.assert_allclose(a.losses[:3], eager.losses[:3], rtol=1e-5)
    np.testing.assert_allclose(a.losses, eager.losses, rtol=1e-3)
    with torch.no_grad():  # the trained model's 1-D and channels-last forwards agree
        xb = torch.from_numpy(x[:50])
        a.model.train(False)
        np.testing.assert_allclose(
            a.model.forward_channels_last(xb).numpy(), a.model.forward_normalised(xb).numpy(), atol=1e-5
        )


def test_compiled_bf16_engine_is_the_eager_bf16_computation() -> None:
    """In bf16 the compiled engine runs the 1-D layers as written: same batches and dropout masks as
    eager bf16, so the loss curves agree to bf16 rounding (measured: max relative difference 0.9 % over
    12 iterations; eager bf16's own 1- vs 2-thread difference is 0.15 %), and the same seed gives the
    same weights."""
    x, y = _random_windows(600)
    cfg = TrainConfig(iterations=12, batch_size=256, seed=1, threads=2, engine="eager", precision="bf16")
    eager = fit(x, y, config=cfg)
    a = fit(x, y, config=replace(cfg, engine="compiled"))
    b = fit(x, y, config=replace(cfg, engine="compiled"))
    assert state_digest(a.model) == state_digest(b.model)
    np.testing.assert_array_equal(a.losses, b.losses)
    np.testing.assert_allclose(a.losses, eager.losses, rtol=2e-2)
    assert np.all(np.isfinite(a.losses)) and a.losses[-1] < a.losses[0]


def test_engine_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    from lvadcore import train
    from lvadcore.train import have_cxx, resolved_engine

    assert TrainConfig().engine == "auto"
    assert resolved_engine(TrainConfig(), 50_000) == ("compiled" if have_cxx() else "eager")
    assert resolved_engine(TrainConfig(iterations=300, batch_size=64), 50_000) == "eager"
    assert resolved_engine(TrainConfig(engine="eager"), 50_000) == "eager"
    assert resolved_engine(TrainConfig(precision="bf16"), 50_000) == "eager"  # trained worse compiled
    # Without a C++ compiler on PATH "auto" stays eager (torch.compile would fail at the first step).
    monkeypatch.setattr(train.shutil, "which", lambda _name: None)
    assert not have_cxx() and resolved_engine(TrainConfig(), 50_000) == "eager"
    assert resolved_engine(TrainConfig(engine="compiled"), 50_000) == "compiled"  # asked for explicitly
    with pytest.raises(InvalidValueError, match="engine") as e:
        TrainConfig(engine="jit")
    assert e.value.field == "engine" and "compiled" in str(e.value.allowed)


def test_cross_validation_resumes_finished_folds(
    cohort: Windows, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from lvadcore import train

    cfg = TrainConfig(iterations=3, batch_size=32, seed=2, threads=2)
    first = cross_validate(cohort, "random", folds=4, config=cfg, max_folds=2, resume_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "fold_1.npz",
        "fold_1.safetensors",
        "fold_2.npz",
        "fold_2.safetensors",
    ]

    # A rerun with the same data and settings trains no fold it has, only the missing ones.
    calls: list[int] = []
    real_fit = train.fit

    def counting_fit(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        return real_fit(*args, **kwargs)

    monkeypatch.setattr(train, "fit", counting_fit)
    again = cross_validate(cohort, "random", folds=4, config=cfg, max_folds=3, resume_dir=tmp_path)
    assert len(calls) == 1  # fold 3 only
    done = first.fold_of >= 0
    np.testing.assert_array_equal(again.predicted[done], first.predicted[done])
    assert again.fold_metrics[:2] == first.fold_metrics and again.fold_seconds[:2] == first.fold_seconds
    # A fold whose model file is gone, or carries another key, is trained again.
    calls.clear()
    (tmp_path / "fold_1.safetensors").unlink()
    shutil.copyfile(tmp_path / "fold_2.safetensors", tmp_path / "fold_3.safetensors")
    cross_validate(cohort, "random", folds=4, config=cfg, max_folds=3, resume_dir=tmp_path)
    assert len(calls) == 1  # fold 1: fold 3's copied file carries the same key (a harmless reuse)
    # Other settings (another seed) make every saved fold stale: all are trained again.
    calls.clear()
    other = TrainConfig(iterations=3, batch_size=32, seed=3, threads=2)
    cross_validate(cohort, "random", folds=4, config=other, max_folds=2, resume_dir=tmp_path)
    assert len(calls) == 2


def test_parallel_folds_are_the_serial_folds(cohort: Windows, tmp_path: Path) -> None:
    """Folds trained in two spawned processes give exactly the serial result at the same thread count,
    and are saved for resuming as they finish."""
    cfg = TrainConfig(iterations=4, batch_size=32, seed=5, threads=1)
    serial = cross_validate(cohort, "patient", folds=3, config=cfg)
    seen: list[int] = []
    par = cross_validate(
        cohort,
        "patient",
        folds=3,
        config=cfg,
        workers=2,
        resume_dir=tmp_path,
        on_fold=lambda i, m, s: seen.append(i),
    )
    assert sorted(seen) == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.glob("*.npz")) == ["fold_1.npz", "fold_2.npz", "fold_3.npz"]
    np.testing.assert_array_equal(par.predicted, serial.predicted)
    # Each fold's saved model is the one that made its validation estimates.
    for i, path in enumerate(fold_model_paths(tmp_path, 3)):
        va = par.fold_of == i
        np.testing.assert_allclose(NumpyCnn.load(path).predict(cohort.x[va]), par.predicted[va], atol=1e-3)
    np.testing.assert_array_equal(par.fold_of, serial.fold_of)
    assert par.fold_metrics == serial.fold_metrics


def test_recalibrated_output_is_the_least_squares_map_of_the_same_network(cohort: Windows) -> None:
    """recalibrate_output changes the output normalisation only: the weights are those of the same
    fit without it, and on the training windows the estimates then have no mean error and slope 1."""
    from lvadcore.recalibration import fit_affine

    cfg = replace(QUICK, iterations=120, weight_decay=3.0)
    plain = fit(cohort.x, cohort.y, config=cfg).model
    res = fit(cohort.x, cohort.y, config=replace(cfg, recalibrate_output=True))
    refit = res.model
    ours, theirs = refit.state_dict(), plain.state_dict()
    changed = {k for k in ours if not torch.equal(ours[k], theirs[k])}
    assert changed == {"output_mean", "output_std"}
    raw, est = predict(plain, cohort.x), predict(refit, cohort.x)
    again = fit_affine(est, cohort.y)
    assert again.slope == pytest.approx(1.0, abs=1e-4) and abs(again.intercept) < 1e-3
    assert again.before["rmse"] <= fit_affine(raw, cohort.y).before["rmse"] + 1e-9
    first = fit_affine(raw, cohort.y)
    np.testing.assert_allclose(est, first.apply(raw), atol=2e-4)
    assert first.slope > 1.0  # weight decay pulled the estimates toward the label mean
    assert res.recalibration is not None and res.recalibration["slope"] == pytest.approx(
        first.slope, abs=1e-4
    )
    assert res.recalibration["data"] == ["training windows"] and res.recalibration["n"] == len(cohort.y)


def test_a_refused_recalibration_keeps_the_network_and_says_why(cohort: Windows) -> None:
    """Inside training, a map whose slope is refused (here: labels of the opposite sign, slope < 0)
    leaves the network as trained, warns, and is recorded in train_info, instead of ending the run."""
    from lvadcore.train import _recalibrate_or_keep, recorded

    res = fit(cohort.x, cohort.y, config=replace(QUICK, iterations=60))
    before = {k: v.clone() for k, v in res.model.state_dict().items()}
    with pytest.warns(UserWarning, match="output recalibration skipped"):
        entry, why = _recalibrate_or_keep(res.model, cohort.x, -cohort.y)
    assert entry is None and why is not None and "'slope'" in why and "0.5 to 2" in why
    after = res.model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    info = recorded({"seed": 0}, replace(res, recalibration_skipped=why))
    assert info == {"seed": 0, "recalibration_skipped": why}
    assert recorded({"seed": 0}, res) == {"seed": 0}  # no recalibration asked for


def test_cv_recalibration_script_is_the_cv_with_recalibrated_output(cohort: Windows, tmp_path: Path) -> None:
    """scripts/cv_recalibration.py, from the folds of a CV without recalibration, gives the out-of-fold
    estimates of the same CV trained with recalibrate_output (the weights are the same)."""
    import importlib.util

    from lvadcore.export import load_rust
    from lvadcore.recalibration import recalibration_history

    path = Path(__file__).resolve().parents[1] / "scripts" / "cv_recalibration.py"
    spec = importlib.util.spec_from_file_location("cv_recalibration", path)
    assert spec is not None and spec.loader is not None
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    cfg = replace(QUICK, iterations=100, weight_decay=3.0, threads=1, dedupe=True)
    cross_validate(cohort, "patient", folds=4, config=cfg, only_folds=[2, 3], resume_dir=tmp_path)
    rows = script.recalibrated_folds(cohort, tmp_path, write_dir=tmp_path / "written")
    assert [r["fold"] for r in rows] == [2, 3]
    for r in rows:  # the recalibrated fold files estimate what the rows say
        np.testing.assert_allclose(load_rust(r["path"]).predict(cohort.x[r["va"]]), r["estimate"], atol=1e-6)
    refit = cross_validate(
        cohort,
        "patient",
        folds=4,
        config=replace(cfg, recalibrate_output=True),
        only_folds=[2, 3],
        resume_dir=tmp_path / "refit",
    )
    for r, m in zip(rows, refit.fold_metrics, strict=True):
        np.testing.assert_allclose(r["estimate"], refit.predicted[r["va"]], atol=2e-3)
        assert r["after"]["rmse"] == pytest.approx(m["rmse"], abs=1e-3)
        assert r["slope"] > 1.0 and r["training"]["after"]["rmse"] <= r["training"]["before"]["rmse"]
        # The fold file trained with the map records it (the slope the script refits from the plain one).
        [entry] = recalibration_history(tmp_path / "refit" / f"fold_{r['fold']}.safetensors")
        assert entry["slope"] == pytest.approx(r["slope"], abs=1e-3)
    # Labels of the opposite sign: every map is refused, and the script keeps each fold as trained,
    # as training does (its estimates unchanged, its file a copy of the fold's).
    flipped = replace(cohort, y=-cohort.y)
    kept = script.recalibrated_folds(flipped, tmp_path, write_dir=tmp_path / "kept")
    for r, before in zip(kept, rows, strict=True):
        assert r["skipped"] and r["slope"] == 1.0 and r["intercept"] == 0.0
        assert not before["skipped"]
        np.testing.assert_allclose(load_rust(r["path"]).predict(cohort.x[r["va"]]), r["estimate"], atol=1e-6)
        assert r["path"].read_bytes() == (tmp_path / f"fold_{r['fold']}.safetensors").read_bytes()


def test_cv_split_between_machines_merges_into_the_whole(
    cohort: Windows, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """only_folds: two runs of disjoint fold sets into two directories give each fold the serial
    run's estimates; their merged fold files let a run of all folds train none and equal the serial
    run of every fold."""
    from lvadcore import train

    cfg = TrainConfig(iterations=3, batch_size=32, seed=4, threads=1)
    whole = cross_validate(cohort, "patient", folds=4, config=cfg)
    a = cross_validate(cohort, "patient", folds=4, config=cfg, only_folds=[3, 1], resume_dir=tmp_path / "a")
    b = cross_validate(cohort, "patient", folds=4, config=cfg, only_folds=[2, 4], resume_dir=tmp_path / "b")
    assert a.numbers() == [1, 3] and b.numbers() == [2, 4] and whole.numbers() == [1, 2, 3, 4]
    assert list(a.table().index) == ["1", "3", "Average"] and a.to_dict()["fold_numbers"] == [1, 3]
    assert sorted(p.name for p in (tmp_path / "a").glob("*.npz")) == ["fold_1.npz", "fold_3.npz"]
    for part in (a, b):
        done = part.fold_of >= 0
        assert set(np.unique(part.fold_of[done]) + 1) == set(part.numbers())
        np.testing.assert_array_equal(part.predicted[done], whole.predicted[done])
        assert part.fold_metrics == [whole.fold_metrics[n - 1] for n in part.numbers()]
    merged = tmp_path / "merged"
    merged.mkdir()
    for f in [*(tmp_path / "a").iterdir(), *(tmp_path / "b").iterdir()]:
        shutil.copyfile(f, merged / f.name)
    monkeypatch.setattr(train, "fit", lambda *a, **k: pytest.fail("a merged fold was trained again"))
    again = cross_validate(cohort, "patient", folds=4, config=cfg, resume_dir=merged)
    np.testing.assert_array_equal(again.predicted, whole.predicted)
    assert again.fold_metrics == whole.fold_metrics


@pytest.mark.parametrize("only", [[0], [5], [2, 2], [], [True]])
def test_only_folds_out_of_range_is_a_typed_error(cohort: Windows, only: list[int]) -> None:
    with pytest.raises(InvalidValueError, match="only_folds") as e:
        cross_validate(cohort, "patient", folds=4, config=QUICK, only_folds=only)
    assert e.value.field == "only_folds" and "1-4" in str(e.value.allowed)
    with pytest.raises(InvalidValueError, match="only_folds"):
        cross_validate(cohort, "patient", folds=4, config=QUICK, only_folds=[1], max_folds=2)


def test_seed_members_are_the_single_fits_and_resume(cohort: Windows, tmp_path: Path) -> None:
    """fit_seeds: each member is `fit` with its seed (serially and in two processes alike), the files
    carry their seed and fit, and a rerun with resume reuses them while a changed setting retrains."""
    cfg = TrainConfig(iterations=4, batch_size=32, seed=99, threads=1)
    x, y = cohort.x[:400], cohort.y[:400]
    serial = fit_seeds(x, y, [3, 1], tmp_path / "serial", config=cfg, train_info={"note": "t"})
    par = fit_seeds(x, y, [3, 1], tmp_path / "par", config=cfg, workers=2)
    assert [m.seed for m in serial] == [3, 1] and all(m.trained for m in serial + par)
    for a, b in zip(serial, par, strict=True):
        assert a.path == seed_model_path(tmp_path / "serial", a.seed) and a.path.is_file()
        single = fit(x, y, config=replace(cfg, seed=a.seed)).model
        want = single(torch.from_numpy(x)).detach().double().numpy()
        for path in (a.path, b.path):
            net = NumpyCnn.load(path)
            np.testing.assert_allclose(net.predict(x), want, atol=1e-4)
            assert net.train_info["seed"] == a.seed and net.train_info["final_fit"]["n"] == len(x)
        assert a.fit == b.fit
        assert a.fit["rmse"] == pytest.approx(agreement(want, y)["rmse"], abs=1e-3)
    assert NumpyCnn.load(serial[0].path).train_info["note"] == "t"
    before = serial[0].path.stat().st_mtime_ns
    again = fit_seeds(x, y, [3, 1], tmp_path / "serial", config=cfg, resume=True)
    assert not any(m.trained for m in again) and [m.fit for m in again] == [m.fit for m in serial]
    assert serial[0].path.stat().st_mtime_ns == before
    changed = fit_seeds(x, y, [3], tmp_path / "serial", config=replace(cfg, iterations=5), resume=True)
    assert changed[0].trained
    with pytest.raises(InvalidValueError, match="seeds"):
        fit_seeds(x, y, [1, 1], tmp_path / "bad", config=cfg)


def test_fold_workers() -> None:
    from lvadcore.train import fold_workers

    assert fold_workers(0, 10, 2) == (2, 1)  # one process per core
    assert fold_workers(0, 10, 8) == (8, 1)
    assert fold_workers(0, 3, 8) == (3, 2)  # no more processes than folds
    assert fold_workers(1, 10, 2) == (1, 2)  # serial: every thread to the one fold
    assert fold_workers(4, 10, 2) == (4, 1)
    for bad in (-1, 1.5, True):
        with pytest.raises(InvalidValueError, match="workers") as e:
            fold_workers(bad, 10, 2)  # type: ignore[arg-type]
        assert e.value.field == "workers"
    with pytest.raises(InvalidValueError, match="workers"):
        cross_validate(_fake(4, 1, 2), "patient", folds=2, workers=0)


def test_batch_norm_recalibration_is_the_batch_statistics_of_the_final_weights() -> None:
    from lvadcore.model import PreloadCnn
    from lvadcore.train import recalibrate_batch_norm

    rng = np.random.default_rng(5)
    x = rng.normal(0.0, 1.0, (300, 600)).astype(np.float32)
    torch.manual_seed(0)
    model = PreloadCnn()
    weights = {
        k: v.clone() for k, v in model.state_dict().items() if "running" not in k and "tracked" not in k
    }
    norms = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    momenta = [m.momentum for m in norms]
    # One batch holding every window: the statistics are those of the whole set, computed by hand
    # from the input of the first batch norm (the first convolution's output).
    seen: list[Any] = []
    hook = norms[0].register_forward_pre_hook(lambda _m, a: seen.append(a[0].detach().double()))
    recalibrate_batch_norm(model, x, batches=1, batch_size=len(x), seed=0)
    hook.remove()
    z = seen[0]
    assert z.shape[0] == len(x)
    mean = z.mean(dim=(0, 2))
    var = z.var(dim=(0, 2), unbiased=True)
    assert torch.allclose(norms[0].running_mean.double(), mean, rtol=1e-5, atol=1e-6)
    assert torch.allclose(norms[0].running_var.double(), var, rtol=1e-4, atol=1e-6)
    assert not model.training and [m.momentum for m in norms] == momenta
    after = model.state_dict()
    assert all(torch.equal(after[k], v) for k, v in weights.items())  # weights untouched
    # Several batches: the plain average of the batch means, deterministic for a seed.
    recalibrate_batch_norm(model, x, batches=3, batch_size=100, seed=1)
    first = [m.running_mean.clone() for m in norms]
    recalibrate_batch_norm(model, x, batches=3, batch_size=100, seed=1)
    assert all(torch.equal(a, m.running_mean) for a, m in zip(first, norms, strict=True))
    model.eval()
    seen.clear()
    model.train()
    hook = norms[0].register_forward_pre_hook(lambda _m, a: seen.append(a[0].detach().double()))
    gen = torch.Generator().manual_seed(2)
    perm = torch.randperm(len(x), generator=gen)
    with torch.no_grad():
        for i in range(3):
            model.forward_normalised(torch.from_numpy(x)[perm[100 * i : 100 * (i + 1)]])
    hook.remove()
    by_batch = torch.stack([s.mean(dim=(0, 2)) for s in seen]).mean(0)
    assert torch.allclose(first[0].double(), by_batch, rtol=1e-5, atol=1e-6)


def test_fit_with_recalibration_changes_only_the_batch_norm_statistics(cohort: Windows) -> None:
    cfg = replace(QUICK, iterations=20)
    plain = fit(cohort.x, cohort.y, None, cfg).model.state_dict()
    recal = fit(cohort.x, cohort.y, None, replace(cfg, bn_recalibrate=4)).model.state_dict()
    stats = [k for k in plain if "running" in k or "num_batches" in k]
    assert stats and all(torch.equal(plain[k], recal[k]) for k in plain if k not in stats)
    assert any(not torch.equal(plain[k], recal[k]) for k in stats)
    for bad in (-1, True, 2.0):
        with pytest.raises(InvalidValueError, match="bn_recalibrate"):
            TrainConfig(bn_recalibrate=bad)  # type: ignore[arg-type]


_STOP_SCRIPT = """
import numpy as np
from lvadcore.cli import exit_on_sigterm
from lvadcore.train import TrainConfig, cross_validate
from lvadcore.windows import Windows

n = 240
rng = np.random.default_rng(0)
w = Windows(
    x=rng.standard_normal((n, 600)).astype(np.float32),
    y=rng.standard_normal(n).astype(np.float32),
    run_id=np.arange(n) // 10,
    patient_id=np.arange(n) // 40,
    scenario=np.full(n, "s"),
    speed=np.zeros(n, np.float32),
    t_peak=np.zeros(n, np.float32),
    beat=np.zeros(n, np.int64),
)
with exit_on_sigterm():
    cross_validate(w, "patient", folds=4, workers=2,
                   config=TrainConfig(iterations=10**7, batch_size=8, threads=1, engine="eager"))
"""


def _stat(pid: int | str) -> list[str] | None:
    """The fields of /proc/PID/stat after the command name (state first), or None once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _children(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").glob("[0-9]*"):
        fields = _stat(d.name)
        if fields is not None and int(fields[1]) == pid:
            kids.append(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    fields = _stat(pid)
    return fields is not None and fields[0] != "Z"


def _busy(pid: int) -> bool:
    """Whether a worker is training its fold: past the import of torch (6 s of CPU time here), which
    the signal must not beat, or the test would not stop a fold mid-training."""
    fields = _stat(pid)
    return fields is not None and int(fields[11]) + int(fields[12]) > 1200  # utime + stime, ticks


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs Linux /proc")
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_stopped_cv_leaves_no_workers(tmp_path: Path, sig: str) -> None:
    """A CV run stopped while its fold workers train leaves none of them running: SIGTERM (under
    `exit_on_sigterm`, as the CLI runs) terminates them and removes the temporary window file; after
    SIGKILL of the parent each worker notices within a second and exits. Four folds on two workers,
    so folds also wait in the pool's queue, as in a real 10-fold run; with SIGTERM the process must
    also exit promptly (before this was tested, it waited for the running folds to finish)."""
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    proc = subprocess.Popen([sys.executable, "-c", _STOP_SCRIPT], env=env)
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while time.monotonic() < deadline and proc.poll() is None:
            # The resource tracker is a child too; the fold workers are the two others.
            kids = [k for k in _children(proc.pid) if "resource_tracker" not in _cmdline(k)]
            if len(kids) >= 2 and all(_busy(k) for k in kids):
                workers = kids
                break
            time.sleep(0.5)
        assert len(workers) == 2, "the two fold workers never started"
        proc.send_signal(getattr(signal, sig))
        code = proc.wait(timeout=60)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(_alive(k) for k in workers):
            time.sleep(0.2)
        assert not any(_alive(k) for k in workers)
        if sig == "SIGTERM":
            assert code == 128 + signal.SIGTERM
            assert not list(tmp_path.glob("lvadcore-cv-*"))
    finally:
        if proc.poll() is None:
            proc.kill()
