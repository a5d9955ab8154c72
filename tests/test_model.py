"""The Fig. 3 network: shapes, the 'same' padding convention, normalisation buffers, He init."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from lvadcore.errors import InvalidValueError  # noqa: E402
from lvadcore.model import CnnConfig, ConvSpec, PreloadCnn  # noqa: E402


def test_paper_shapes() -> None:
    cfg = CnnConfig()
    assert cfg.lengths() == [600, 600, 600, 600, 150, 37, 37, 37]
    assert cfg.flat_features() == 370
    m = PreloadCnn(cfg).eval()
    convs = [c for c in m.layers if isinstance(c, torch.nn.Conv1d)]
    assert [(c.kernel_size[0], c.out_channels) for c in convs] == [
        (30, 3),
        (20, 3),
        (10, 5),
        (7, 10),
        (7, 10),
        (5, 10),
        (3, 10),
        (3, 10),
    ]
    assert [c.stride[0] for c in convs] == [1, 1, 1, 1, 2, 2, 1, 1]
    assert sum(isinstance(c, torch.nn.BatchNorm1d) for c in m.layers) == 8
    lin = [c for c in m.layers if isinstance(c, torch.nn.Linear)]
    assert [(c.in_features, c.out_features) for c in lin] == [(370, 100), (100, 20), (20, 1)]
    drop = [c for c in m.layers if isinstance(c, torch.nn.Dropout)]
    assert len(drop) == 1 and drop[0].p == 0.2
    with torch.no_grad():
        assert m(torch.zeros(4, 1, 600)).shape == (4,)
        assert m(torch.zeros(4, 600)).shape == (4,)


def test_same_padding_even_kernel_is_left_short() -> None:
    """torch's 'same' for k = 30 pads 14 on the left and 15 on the right (what the export records)."""
    conv = torch.nn.Conv1d(1, 1, 30, padding="same", bias=False)
    x = torch.randn(1, 1, 100)
    with torch.no_grad():
        ref = conv(x)
        manual = torch.nn.functional.conv1d(torch.nn.functional.pad(x, (14, 15)), conv.weight)
    torch.testing.assert_close(ref, manual)


def test_normalisation_buffers_apply() -> None:
    m = PreloadCnn().eval()
    x = torch.randn(3, 600)
    with torch.no_grad():
        a = m(x)
        m.set_normalisation(2.0, 3.0, 10.0, 4.0)
        b = m(x * 3.0 + 2.0)
    torch.testing.assert_close(b, a * 4.0 + 10.0)
    assert {"input_mean", "input_std", "output_mean", "output_std"} <= set(dict(m.named_buffers()))
    with pytest.raises(InvalidValueError):
        m.set_normalisation(0.0, 0.0, 0.0, 1.0)


def test_he_initialisation() -> None:
    torch.manual_seed(0)
    m = PreloadCnn()
    w = m.layers[0].weight  # fan-in 30
    gain = math.sqrt(2.0 / (1 + 0.01**2))
    assert float(w.detach().std()) == pytest.approx(gain / math.sqrt(30), rel=0.35)
    lin = next(c for c in m.layers if isinstance(c, torch.nn.Linear))
    assert float(lin.weight.detach().std()) == pytest.approx(gain / math.sqrt(370), rel=0.05)
    assert float(lin.bias.abs().max()) == 0.0


def test_config_round_trip_and_checks() -> None:
    cfg = CnnConfig(fc=(50, 10), slope=0.02, dropout=0.1)
    assert CnnConfig.from_dict(cfg.to_dict()) == cfg
    small = CnnConfig(input_length=200, convs=(ConvSpec(9, 4), ConvSpec(5, 4, stride=2, padding=2, pool=2)))
    assert small.flat_features() == 4 * 50
    with torch.no_grad():
        assert PreloadCnn(small)(torch.zeros(2, 200)).shape == (2,)
    with pytest.raises(InvalidValueError):
        CnnConfig(convs=(ConvSpec(5, 4, stride=2),))
    with pytest.raises(InvalidValueError):
        CnnConfig(dropout=1.0)
    with pytest.raises(InvalidValueError):
        CnnConfig(input_length=10)
    assert np.isfinite(CnnConfig().flat_features())


def test_lowpass_front_end() -> None:
    """`lowpass = K`: a fixed K-sample moving average before the first convolution. Off (0), the
    network and its config dict are the paper's as before; on, its weights are 1 / K, training leaves
    them so, and the channels-last forward of training computes the same function."""
    from lvadcore.train import TrainConfig, fit, state_digest

    torch.manual_seed(3)
    plain = PreloadCnn()
    torch.manual_seed(3)
    assert state_digest(PreloadCnn(CnnConfig(lowpass=0))) == state_digest(plain)
    assert "lowpass" not in CnnConfig().to_dict()  # the resume keys of earlier runs still match
    cfg = CnnConfig(lowpass=9)
    assert CnnConfig.from_dict(cfg.to_dict()) == cfg and cfg.lengths() == CnnConfig().lengths()
    m = PreloadCnn(cfg)
    front = m.layers[0]
    assert isinstance(front, torch.nn.Conv1d) and front.kernel_size == (9,) and front.bias is None
    assert not front.weight.requires_grad and torch.all(front.weight == 1.0 / 9)
    rng = np.random.default_rng(0)
    x = rng.normal(4.0, 1.0, (64, 600)).astype(np.float32)
    # The front-end alone: a centred 9-sample mean of the normalised window (zeros beyond its ends).
    z = (torch.from_numpy(x)[:, None, :] - m.input_mean) / m.input_std
    with torch.no_grad():
        got = front(z)[:, 0].numpy()
    zp = np.pad(z[:, 0].numpy(), ((0, 0), (4, 4)))
    want = np.stack([zp[:, i : i + 9].mean(axis=1) for i in range(600)], axis=1)
    np.testing.assert_allclose(got, want, atol=1e-5)
    y = (2.0 * x[:, ::60].mean(axis=1)).astype(np.float32)
    trained = fit(x, y, cfg, TrainConfig(iterations=3, batch_size=16, seed=0, threads=1)).model.eval()
    assert torch.all(trained.layers[0].weight == 1.0 / 9)
    with torch.no_grad():
        xb = torch.from_numpy(x[:20])
        np.testing.assert_allclose(
            trained.forward_channels_last(xb).numpy(), trained.forward_normalised(xb).numpy(), atol=1e-5
        )
    for bad in (1, 2, 8, -3, True, 301):
        with pytest.raises(InvalidValueError) as e:
            CnnConfig(lowpass=bad)
        assert e.value.field == "lowpass"


def test_widened_network() -> None:
    """`widened(F)`: every convolution's filters times F (rounded, at least 1), the rest unchanged;
    F = 1 is the paper's config itself; the width round-trips through the config dict."""
    paper = CnnConfig()
    assert paper.widened(1) is paper and paper.widened(1.0) == paper
    wide = paper.widened(2)
    assert [c.filters for c in wide.convs] == [6, 6, 10, 20, 20, 20, 20, 20]
    assert [c.kernel for c in wide.convs] == [c.kernel for c in paper.convs] and wide.fc == paper.fc
    assert wide.lengths() == paper.lengths() and wide.flat_features() == 2 * paper.flat_features()
    assert [c.filters for c in paper.widened(0.25).convs] == [1, 1, 1, 2, 2, 2, 2, 2]
    assert CnnConfig.from_dict(wide.to_dict()) == wide
    assert CnnConfig(lowpass=5).widened(1.5).lowpass == 5
    m = PreloadCnn(wide)
    assert m.layers[0].weight.shape == (6, 1, 30)
    with torch.no_grad():
        assert m.eval()(torch.zeros(3, 600)).shape == (3,)
    for bad in (0, 0.2, 17, float("nan"), float("inf"), True, "2"):
        with pytest.raises(InvalidValueError) as e:
            paper.widened(bad)  # type: ignore[arg-type]
        assert e.value.field == "width"
