"""Export to the safetensors CNN file: BN folding, metadata, checksum, and parity of the numpy
reference forward pass with torch (<= 1e-4 mmHg on 1000 windows)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads OpenMP (see lvadcore.model)
torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")

from lvadcore.errors import FormatError, ShapeError  # noqa: E402
from lvadcore.export import FORMAT, NumpyCnn, checksum, numpy_forward, read_safetensors, save  # noqa: E402
from lvadcore.model import PreloadCnn  # noqa: E402


def _trained_like(seed: int = 0) -> PreloadCnn:
    """A model whose BN statistics and affine terms are far from identity, as after training."""
    torch.manual_seed(seed)
    m = PreloadCnn()
    for mod in m.layers:
        if isinstance(mod, torch.nn.BatchNorm1d):
            n = mod.num_features
            mod.running_mean.copy_(torch.randn(n) * 0.5)
            mod.running_var.copy_(torch.rand(n) * 2 + 0.2)
            mod.weight.data.copy_(torch.rand(n) + 0.5)
            mod.bias.data.copy_(torch.randn(n) * 0.3)
    m.set_normalisation(3.1, 1.7, 12.0, 5.5)
    return m.eval()


def _windows(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(600) / 200.0
    hr = rng.uniform(0.8, 1.6, size=(n, 1))
    base = rng.uniform(1.0, 6.0, size=(n, 1))
    amp = rng.uniform(0.5, 4.0, size=(n, 1))
    x = base + amp * np.sin(2 * np.pi * hr * t + rng.uniform(0, 6.3, size=(n, 1)))
    return (x + 0.05 * rng.standard_normal((n, 600))).astype(np.float32)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[PreloadCnn, Path]:
    m = _trained_like()
    path = tmp_path_factory.mktemp("cnn") / "model.safetensors"
    save(m, path, train_info={"seed": 0, "note": "test"})
    return m, path


def test_numpy_forward_matches_torch(exported: tuple[PreloadCnn, Path]) -> None:
    m, path = exported
    x = _windows(1000)
    with torch.no_grad():
        ref = m(torch.from_numpy(x)).double().numpy()
    est = numpy_forward(path, x)
    diff = float(np.max(np.abs(est - ref)))
    print(f"numpy vs torch on 1000 windows: max |diff| = {diff:.2e} mmHg")
    assert diff <= 1e-4
    assert float(np.std(ref)) > 0.1  # the check means something: outputs vary across windows


def test_file_layout(exported: tuple[PreloadCnn, Path]) -> None:
    _, path = exported
    tensors, meta = read_safetensors(path)
    from safetensors.numpy import load_file

    ref = load_file(str(path))
    assert set(ref) == set(tensors)
    for k in ref:
        np.testing.assert_array_equal(ref[k], tensors[k])
    assert meta["format"] == FORMAT and meta["input_length"] == "600" and meta["fs"] == "200"
    arch = json.loads(meta["architecture"])
    assert arch[0] == {
        "type": "conv1d",
        "in": 1,
        "out": 3,
        "kernel": 30,
        "stride": 1,
        "pad_left": 14,
        "pad_right": 15,
    }
    assert arch[1] == {"type": "leaky_relu", "slope": 0.01}
    kinds = [a["type"] for a in arch]
    assert kinds.count("conv1d") == 8 and kinds.count("linear") == 3 and kinds.count("maxpool1d") == 2
    assert "dropout" not in kinds and "batchnorm" not in kinds
    assert {"type": "linear", "in": 370, "out": 100} in arch
    strided = [a for a in arch if a["type"] == "conv1d" and a["stride"] == 2]
    assert [(a["kernel"], a["pad_left"], a["pad_right"]) for a in strided] == [(7, 3, 3), (5, 2, 2)]
    assert sorted(tensors) == sorted(f"layers.{i}.{p}" for i in range(11) for p in ("weight", "bias"))
    assert tensors["layers.0.weight"].shape == (3, 1, 30) and tensors["layers.10.weight"].shape == (1, 20)
    assert all(t.dtype == np.float32 for t in tensors.values())
    assert float(meta["input_mean"]) == pytest.approx(3.1) and float(meta["output_std"]) == pytest.approx(5.5)
    assert json.loads(meta["train_info"])["seed"] == 0
    assert meta["checksum"] == checksum(tensors)
    assert path.stat().st_size < 200_000  # kilobytes


def _parity_of_variant(tmp_path: Path, config: Any, seed: int) -> list[dict[str, Any]]:
    """Export a random network of `config`; numpy and Rust must reproduce torch within 1e-4 mmHg on
    1000 windows. Returns the exported architecture."""
    from lvadcore.export import load_rust

    torch.manual_seed(seed)
    m = PreloadCnn(config)
    m.set_normalisation(3.1, 1.7, 12.0, 5.5)
    m.eval()
    path = tmp_path / f"variant{seed}.safetensors"
    save(m, path)
    x = _windows(1000, seed=seed + 6)
    with torch.no_grad():
        ref = m(torch.from_numpy(x)).double().numpy()
    assert float(np.max(np.abs(numpy_forward(path, x) - ref))) <= 1e-4
    rust = load_rust(path)
    assert float(np.max(np.abs(rust.predict(x) - ref))) <= 1e-4
    assert rust.multiply_adds == _torch_multiply_adds(m)
    arch: list[dict[str, Any]] = NumpyCnn.load(path).architecture
    return arch


def _torch_multiply_adds(m: PreloadCnn) -> int:
    """Multiply-adds of one window through `m`'s convolutions and linear layers, counted by torch
    from each layer's output shape (batch norm, activations and pooling not counted)."""
    total = 0

    def count(mod: torch.nn.Module, _inp: Any, out: torch.Tensor) -> None:
        nonlocal total
        if isinstance(mod, torch.nn.Conv1d):
            total += out.numel() * mod.in_channels // mod.groups * mod.kernel_size[0]
        else:
            assert isinstance(mod, torch.nn.Linear)
            total += out.numel() * mod.in_features

    hooks = [
        x.register_forward_hook(count)
        for x in m.modules()
        if isinstance(x, torch.nn.Conv1d | torch.nn.Linear)
    ]
    with torch.no_grad():
        m(torch.zeros(1, m.config.input_length))
    for h in hooks:
        h.remove()
    return total


def test_lowpass_front_end_exports_and_runs_in_rust(tmp_path: Path) -> None:
    """A network with the fixed low-pass front-end (`CnnConfig(lowpass=9)`) exports as one more
    convolution, and runs in numpy and Rust as in torch."""
    from lvadcore.model import CnnConfig

    arch = _parity_of_variant(tmp_path, CnnConfig(lowpass=9), seed=2)
    front = {"type": "conv1d", "in": 1, "out": 1, "kernel": 9, "stride": 1, "pad_left": 4, "pad_right": 4}
    assert arch[0] == front
    assert arch[1]["type"] == "conv1d" and arch[1]["kernel"] == 30  # the paper's first layer follows


def test_widened_network_exports_and_runs_in_rust(tmp_path: Path) -> None:
    """A network twice as wide (`CnnConfig().widened(2)`) exports with its own shapes, and runs in
    numpy and Rust as in torch."""
    from lvadcore.model import CnnConfig

    arch = _parity_of_variant(tmp_path, CnnConfig().widened(2), seed=4)
    assert [a["out"] for a in arch if a["type"] == "conv1d"] == [6, 6, 10, 20, 20, 20, 20, 20]


def test_checks_on_load(exported: tuple[PreloadCnn, Path], tmp_path: Path) -> None:
    _, path = exported
    from safetensors.numpy import save_file

    tensors, meta = read_safetensors(path)
    bad = dict(tensors)
    bad["layers.3.bias"] = bad["layers.3.bias"] + np.float32(1e-3)
    save_file(bad, str(tmp_path / "sum.safetensors"), metadata=meta)
    with pytest.raises(FormatError, match="checksum"):
        NumpyCnn.load(tmp_path / "sum.safetensors")
    bad = dict(tensors)
    bad["layers.2.weight"] = bad["layers.2.weight"][:, :, :-1].copy()
    save_file(bad, str(tmp_path / "shape.safetensors"), metadata={**meta, "checksum": checksum(bad)})
    with pytest.raises(FormatError, match=r"layers\.2\.weight"):
        NumpyCnn.load(tmp_path / "shape.safetensors")
    save_file(tensors, str(tmp_path / "fmt.safetensors"), metadata={**meta, "format": "other"})
    with pytest.raises(FormatError, match="format"):
        NumpyCnn.load(tmp_path / "fmt.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x01\x00")
    with pytest.raises(FormatError):
        NumpyCnn.load(tmp_path / "junk.safetensors")
    with pytest.raises(ShapeError):
        NumpyCnn.load(path).predict(np.zeros((2, 599)))


def test_default_model_ships_and_runs() -> None:
    from lvadcore.export import DEFAULT_MODEL, NumpyEnsemble, load_numpy

    assert DEFAULT_MODEL.is_file(), "python/lvadcore/data/default_cnn.safetensors must ship"
    cnn = load_numpy(DEFAULT_MODEL)
    y = cnn.predict(_windows(8))
    assert y.shape == (8,) and np.all(np.isfinite(y))
    # Small: under 200 kB per network (171 kB each for the Fig. 3 network in float32).
    networks = len(cnn.members) if isinstance(cnn, NumpyEnsemble) else 1
    assert DEFAULT_MODEL.stat().st_size < 200_000 * networks


def test_rust_matches_torch_and_numpy(exported: tuple[PreloadCnn, Path]) -> None:
    from lvadcore import _core

    if not hasattr(_core, "CnnModel"):
        pytest.skip("the Rust CNN (_core.CnnModel) is not built")
    m, path = exported
    x = _windows(1000, seed=2)
    with torch.no_grad():
        ref = m(torch.from_numpy(x)).double().numpy()
    rust = np.asarray(_core.CnnModel(str(path)).predict(x.astype(np.float64)))
    diff_torch = float(np.max(np.abs(rust - ref)))
    diff_numpy = float(np.max(np.abs(rust - numpy_forward(path, x))))
    print(f"Rust vs torch on 1000 windows: max |diff| = {diff_torch:.2e} mmHg; vs numpy {diff_numpy:.2e}")
    assert diff_torch <= 1e-4
    assert diff_numpy <= 1e-4


def test_every_kernel_set_this_cpu_runs_agrees(exported: tuple[PreloadCnn, Path]) -> None:
    """AVX-512, AVX2 and portable kernels (those this CPU has) give the same estimates to rounding;
    `auto` picks the first this CPU runs, and a set it lacks is refused with the ones it runs."""
    from lvadcore import _core
    from lvadcore.errors import InvalidValueError

    _, path = exported
    x = _windows(200, seed=3)
    runs, refused = {}, []
    for k in ("avx512", "avx2", "portable"):
        try:
            runs[k] = np.asarray(_core.CnnModel(str(path), kernels=k).predict(x))
        except InvalidValueError as e:
            assert "kernels" in str(e) and k in str(e) and "portable" in str(e)
            refused.append(k)
    assert "portable" in runs and _core.CnnModel(str(path)).kernels == next(iter(runs))
    for k, y in runs.items():
        assert _core.CnnModel(str(path), kernels=k).kernels == k
        assert float(np.max(np.abs(y - runs["portable"]))) <= 1e-4, k
    print(f"kernels run: {sorted(runs)}; refused on this CPU: {refused}")


def test_estimate_runs_without_torch(tmp_path: Path) -> None:
    """`lvadcore estimate` on a cohort directory with torch and safetensors made unimportable."""
    import subprocess
    import sys

    import h5py
    import pandas as pd

    from lvadcore import _core

    out = _core.run_job(
        {
            "params": _core.preset_values("default"),
            "kind": "program",
            "segments": [(0.0, 0.0), (25.0, 2800.0)],
            "duration": 45.0,
        }
    )
    cols = [c for c, _ in _core.beat_columns()]
    (tmp_path / "runs").mkdir()
    with h5py.File(tmp_path / "runs" / "run_00000.nc", "w") as f:
        f["q_p"] = out["channels"][[c for c, _ in _core.channels()].index("q_p")].astype(np.float32)
        for name in ("t_onset", "preload", "duration"):
            f[name] = out["beats"][:, cols.index(name)]
    pd.DataFrame(
        [{"run_id": 0, "patient_id": 0, "scenario": "rest", "speed_rpm": 2800.0, "status": "ok"}]
    ).to_parquet(tmp_path / "runs.parquet")
    code = (
        "import sys, json; sys.modules['torch'] = None; sys.modules['safetensors'] = None\n"
        "from lvadcore.cli import main\n"
        f"sys.exit(main(['estimate', '--data', {str(tmp_path)!r}, '--engine', 'numpy', '--json',"
        f" '--out', {str(tmp_path / 'est.csv')!r}]))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    from lvadcore.export import DEFAULT_MODEL, load_numpy

    # The shipped model's numpy engine: NumpyEnsemble for the two-network seed ensemble.
    assert doc["engine"] == type(load_numpy(DEFAULT_MODEL)).__name__ and doc["overall"]["n"] >= 10
    assert np.isfinite(doc["overall"]["rmse"])
    est = pd.read_csv(tmp_path / "est.csv")
    assert {"estimated", "measured", "run_id", "t_peak"} <= set(est.columns)


@pytest.fixture(scope="module")
def ensemble(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], Path]:
    from lvadcore.export import save_ensemble

    d = tmp_path_factory.mktemp("ensemble")
    members = []
    for seed in range(3):
        p = d / f"member_{seed}.safetensors"
        save(_trained_like(seed), p, train_info={"seed": seed})
        members.append(p)
    path = d / "ensemble.safetensors"
    save_ensemble(members, path, train_info={"source": "test"})
    return members, path


def test_ensemble_is_the_mean_of_its_members(ensemble: tuple[list[Path], Path]) -> None:
    """numpy and Rust give the members' mean (<= 1e-4 mmHg), and a one-member ensemble is its member."""
    from lvadcore import _core
    from lvadcore.export import ENSEMBLE_FORMAT, NumpyEnsemble, ensemble_checksum, load_numpy, save_ensemble

    members, path = ensemble
    x = _windows(300, seed=4)
    singles = np.array([NumpyCnn.load(p).predict(x) for p in members])
    assert float(np.std(singles[0] - singles[1])) > 0.1  # the members differ: the mean means something
    ens = load_numpy(path)
    assert isinstance(ens, NumpyEnsemble) and len(ens.members) == 3 and ens.input_length == 600
    np.testing.assert_allclose(ens.predict(x), singles.mean(axis=0), rtol=0, atol=1e-12)
    rust = _core.CnnModel(str(path))
    assert rust.members == 3 and rust.input_length == 600
    diff = float(np.max(np.abs(rust.predict(x) - singles.mean(axis=0))))
    print(f"Rust ensemble vs numpy member mean on 300 windows: max |diff| = {diff:.2e} mmHg")
    assert diff <= 1e-4
    _, meta = read_safetensors(path)
    assert meta["format"] == ENSEMBLE_FORMAT and meta["members"] == "3"
    assert meta["checksum"] == ensemble_checksum([NumpyCnn.load(p).metadata["checksum"] for p in members])
    assert json.loads(meta["train_info"]) == {"source": "test"}
    assert json.loads(meta["members.2.train_info"]) == {"seed": 2}
    one = path.with_name("one.safetensors")
    save_ensemble(members[:1], one)
    np.testing.assert_array_equal(
        _core.CnnModel(str(one)).predict(x), _core.CnnModel(str(members[0])).predict(x)
    )


def test_malformed_ensembles_are_refused(ensemble: tuple[list[Path], Path], tmp_path: Path) -> None:
    from lvadcore.errors import InvalidValueError
    from lvadcore.export import NumpyEnsemble, load_rust, save_ensemble, write_safetensors

    members, path = ensemble
    with pytest.raises(FormatError, match="ensemble file"):
        NumpyCnn.load(path)
    with pytest.raises(InvalidValueError, match="members") as e:
        save_ensemble([], tmp_path / "none.safetensors")
    assert e.value.field == "members"
    tensors, meta = read_safetensors(members[0])
    write_safetensors(tensors, {**meta, "input_length": "601"}, tmp_path / "short.safetensors")
    with pytest.raises(InvalidValueError, match="input_length") as e:
        save_ensemble([members[0], tmp_path / "short.safetensors"], tmp_path / "mixed.safetensors")
    assert e.value.field == "members[1]"
    assert not (tmp_path / "mixed.safetensors").exists()
    tensors, meta = read_safetensors(path)
    cases = {
        "member checksum": (
            {**tensors, "members.1.layers.3.bias": tensors["members.1.layers.3.bias"] + np.float32(1e-3)},
            meta,
            r"member 1: .*checksum",
        ),
        "ensemble checksum": (tensors, {**meta, "checksum": "0" * 64}, "checksum"),
        "count": (tensors, {**meta, "members": "4"}, "member 3"),
        "zero members": (tensors, {**meta, "members": "0"}, "members"),
        "stray tensor": (
            {**tensors, "members.3.layers.0.bias": tensors["members.0.layers.0.bias"]},
            meta,
            "no member",
        ),
        "bare tensor name": ({**tensors, "members": tensors["members.0.layers.0.bias"]}, meta, "no member"),
        "member length": (tensors, {**meta, "input_length": "500"}, "500"),
    }
    for name, (t, m, pattern) in cases.items():
        bad = tmp_path / f"{name.replace(' ', '_')}.safetensors"
        write_safetensors(t, m, bad)
        with pytest.raises(FormatError, match=pattern):
            NumpyEnsemble.load(bad)
        with pytest.raises(FormatError):  # the Rust loader, behind the numpy checks
            load_rust(bad)


def test_ensembles_join_as_their_networks_and_none_twice(
    ensemble: tuple[list[Path], Path], tmp_path: Path
) -> None:
    """An ensemble file given as a member adds each of its networks (the result is the mean over all
    of them), and a network that would count twice is refused before anything is written."""
    from lvadcore.errors import InvalidValueError
    from lvadcore.export import NumpyEnsemble, load_numpy, save_ensemble

    members, path = ensemble
    x = _windows(200, seed=6)
    first_two = tmp_path / "two.safetensors"
    save_ensemble(members[:2], first_two)
    joined = tmp_path / "joined.safetensors"
    save_ensemble([first_two, members[2]], joined)
    ens = load_numpy(joined)
    assert isinstance(ens, NumpyEnsemble) and len(ens.members) == 3
    assert ens.metadata["checksum"] == load_numpy(path).metadata["checksum"]  # the same three networks
    np.testing.assert_allclose(ens.predict(x), load_numpy(path).predict(x), rtol=0, atol=1e-12)
    for dup in ([members[0], members[0]], [first_two, members[1]]):
        with pytest.raises(InvalidValueError, match="each network once") as e:
            save_ensemble(dup, tmp_path / "dup.safetensors")
        assert e.value.field == "members[1]"
    assert not (tmp_path / "dup.safetensors").exists()


def test_training_cohorts_of_a_file_and_its_members(tmp_path: Path) -> None:
    """What an ensemble records of its training cohorts is the union over its own train_info and its
    members' (in order, no repeats, wrong types skipped), so a hand-made ensemble keeps its networks'."""
    from lvadcore.export import load_numpy, save_ensemble, training_cohorts

    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    save(_trained_like(0), a, train_info={"data": "/d/one", "cohort_seeds": [1]})
    save(_trained_like(1), b, train_info={"data": ["/d/one", "/d/two", 3], "cohort_seeds": [2, 1, True, "4"]})
    assert training_cohorts(load_numpy(a).metadata) == (["/d/one"], [1])
    ens = tmp_path / "ens.safetensors"
    save_ensemble([a, b], ens, train_info={"cohort_seeds": [7]})
    assert training_cohorts(load_numpy(ens).metadata) == (["/d/one", "/d/two"], [7, 1, 2])
    assert training_cohorts({"train_info": "not json"}) == ([], [])
    assert training_cohorts({"train_info": "[1, 2]"}) == ([], [])


def test_ensemble_command(
    ensemble: tuple[list[Path], Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`lvadcore ensemble` writes the combined file with the union of the members' training cohorts,
    and refuses, before writing, an existing output (unless --force), an output that is a member, and
    a network given twice."""
    from lvadcore.cli import main
    from lvadcore.export import NumpyEnsemble, load_numpy, training_cohorts

    _, path = ensemble
    a = tmp_path / "a.safetensors"
    save(_trained_like(5), a, train_info={"data": "/d/a", "cohort_seeds": [11]})
    out = tmp_path / "out.safetensors"
    assert main(["ensemble", str(path), str(a), "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    ens = load_numpy(out)
    assert doc["networks"] == 4 and doc["checksum"] == ens.metadata["checksum"]
    info = json.loads(ens.metadata["train_info"])
    assert [f["file"] for f in info["ensemble_of"]] == [str(path.resolve()), str(a.resolve())]
    assert len(info["ensemble_of"][0]["networks"]) == 3 and info["cohort_seeds"] == [11]
    assert training_cohorts(ens.metadata) == (["/d/a"], [11])
    before = out.read_bytes()
    assert main(["ensemble", str(a), "--out", str(out)]) == 2  # exists
    assert main(["ensemble", str(out), "--out", str(out), "--force"]) == 2  # a member
    assert main(["ensemble", str(a), str(a), "--out", str(tmp_path / "dup.safetensors")]) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "members[0]" in err and "each network once" in err
    assert out.read_bytes() == before and not (tmp_path / "dup.safetensors").exists()
    assert main(["ensemble", str(a), "--out", str(out), "--force"]) == 0
    one = load_numpy(out)
    assert isinstance(one, NumpyEnsemble) and len(one.members) == 1
