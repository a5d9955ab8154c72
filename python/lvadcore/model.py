"""The preload CNN of the paper's Fig. 3 in torch (training side; inference without torch is in `export`).

Reading of the paper's filter notation. Section II-B lists "30x3, 20x3, 10x5 and 7x10", then "7x10
and 5x10" (stride 2, each followed by max pooling) and "3x10". We read each pair as *kernel length x
number of filters*: the first factors (30, 20, 10, 7, 7, 5, 3) shrink steadily as the features get
coarser, which is how kernel lengths are usually tapered over a 600-sample input, while the second
factors (3, 3, 5, 10, 10, 10, 10) grow and then stay at 10, which is how channel counts behave. The
other reading (30 filters of length 3 first, then 20, 10 and 7 filters) would give a network whose
channel count falls with depth and whose receptive field at the first layers is a few samples (15 ms
at 200 Hz, less than the flow upstroke), which fits neither the figure nor the 600-sample window.

Layer stack (all 1-D, input `(N, 1, 600)`):

* input normalisation `(x - input_mean) / input_std` (training-fold statistics, buffers);
* four convolutions (k = 30, 20, 10, 7; 3, 3, 5, 10 filters; stride 1, padding 'same'), each with
  batch normalisation and LeakyReLU(0.01);
* two stages conv (k = 7 then 5, 10 filters, stride 2, padding (k-1)/2) + BN + LeakyReLU +
  MaxPool1d(2, 2): 600 -> 300 -> 150 -> 75 -> 37 samples;
* two convolutions (k = 3, 10 filters, 'same') + BN + LeakyReLU;
* flatten (10 x 37 = 370), Linear(100) + LeakyReLU + Dropout(0.2), Linear(20) + LeakyReLU,
  Linear(1), then de-normalisation `y * output_std + output_mean` (buffers), in mmHg.

Weights use He (Kaiming-normal, fan-in, leaky-ReLU gain) initialisation, biases zero. Everything is
set by `CnnConfig`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from dataclasses import dataclass
from typing import Any

# OpenMP workers that spin while idle collapse training throughput when the CPU is shared (measured
# 10x slower on 2 busy cores); this only takes effect if torch is not imported yet.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch
import torch.nn.functional as F
from torch import nn

from lvadcore.errors import InvalidValueError

# torch warns that 'same' padding with an even kernel copies the input; that is the layer we want.
warnings.filterwarnings("ignore", message="Using padding='same' with even kernel", category=UserWarning)


@dataclass(frozen=True)
class ConvSpec:
    """One convolution: kernel length, filters, stride, padding ('same' or int), max pool after (0: none)."""

    kernel: int
    filters: int
    stride: int = 1
    padding: str | int = "same"
    pool: int = 0


def _paper_convs() -> tuple[ConvSpec, ...]:
    return (
        ConvSpec(30, 3),
        ConvSpec(20, 3),
        ConvSpec(10, 5),
        ConvSpec(7, 10),
        ConvSpec(7, 10, stride=2, padding=3, pool=2),
        ConvSpec(5, 10, stride=2, padding=2, pool=2),
        ConvSpec(3, 10),
        ConvSpec(3, 10),
    )


@dataclass(frozen=True)
class CnnConfig:
    """Architecture of the preload CNN; the defaults are the paper's Fig. 3 (see the module doc)."""

    input_length: int = 600
    convs: tuple[ConvSpec, ...] = dataclasses.field(default_factory=_paper_convs)
    fc: tuple[int, ...] = (100, 20)
    slope: float = 0.01
    dropout: float = 0.2
    batch_norm: bool = True
    # A fixed low-pass front-end (not in the paper): a centred moving average of this many samples
    # (odd; 'same' zero padding) on the normalised flow before the first convolution, trained with
    # and exported as an ordinary 1 -> 1 convolution whose weights stay 1 / lowpass. White flow
    # noise above its first null (fs / lowpass: 22 Hz for 9 samples at 200 Hz) is removed before
    # the network reads the waveform. 0: off (the paper's network, bit for bit).
    lowpass: int = 0

    def __post_init__(self) -> None:
        lp = self.lowpass
        if not (isinstance(lp, int) and not isinstance(lp, bool) and (lp == 0 or (lp >= 3 and lp % 2 == 1))):
            raise InvalidValueError(
                f"invalid value for 'lowpass': {lp!r} (allowed: 0 (off) or an odd integer >= 3 samples)",
                field="lowpass",
                value=repr(lp),
                allowed="0 or odd >= 3",
            )
        if lp > self.input_length // 2:
            raise InvalidValueError(
                f"invalid value for 'lowpass': {lp} (allowed: at most input_length / 2 = "
                f"{self.input_length // 2} samples)",
                field="lowpass",
                value=str(lp),
                allowed=f"<= {self.input_length // 2}",
            )
        if not self.convs:
            raise InvalidValueError(
                "invalid value for 'convs': () (allowed: at least one convolution)",
                field="convs",
                value="()",
                allowed="non-empty",
            )
        for c in self.convs:
            if c.stride != 1 and c.padding == "same":
                raise InvalidValueError(
                    f"invalid value for 'padding': 'same' with stride {c.stride} (allowed: an integer "
                    "padding when stride > 1, as torch requires)",
                    field="padding",
                    value="same",
                    allowed="integer when stride > 1",
                )
        if not 0.0 <= self.dropout < 1.0:
            raise InvalidValueError(
                f"invalid value for 'dropout': {self.dropout} (allowed: 0 <= p < 1)",
                field="dropout",
                value=str(self.dropout),
                allowed="0 <= p < 1",
            )
        if self.flat_features() < 1:
            raise InvalidValueError(
                f"invalid value for 'input_length': {self.input_length} leaves no samples after the "
                "convolutions and pooling (allowed: longer inputs or fewer strided stages)",
                field="input_length",
                value=str(self.input_length),
                allowed="long enough for the stack",
            )

    def lengths(self) -> list[int]:
        """Signal length after each convolution stage (including its pooling)."""
        n, out = self.input_length, []
        for c in self.convs:
            if c.padding != "same":
                n = (n + 2 * int(c.padding) - c.kernel) // c.stride + 1
            if c.pool:
                n //= c.pool
            out.append(n)
        return out

    def flat_features(self) -> int:
        return self.lengths()[-1] * self.convs[-1].filters

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if not d["lowpass"]:  # off: the dict (and the resume keys made of it) of earlier versions
            del d["lowpass"]
        return d

    def widened(self, factor: float) -> CnnConfig:
        """The same stack with every convolution's filter count times `factor`, rounded (at least 1).

        1 is the paper's network (this config unchanged); the fully connected widths stay.
        """
        if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not 0.25 <= factor <= 16:
            raise InvalidValueError(
                f"invalid value for 'width': {factor!r} (allowed: 0.25 <= width <= 16, 1 the paper's "
                "filter counts)",
                field="width",
                value=repr(factor),
                allowed="0.25..16",
            )
        if factor == 1:
            return self
        convs = tuple(dataclasses.replace(c, filters=max(1, round(c.filters * factor))) for c in self.convs)
        return dataclasses.replace(self, convs=convs)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> CnnConfig:
        d = dict(d)
        d["convs"] = tuple(ConvSpec(**c) for c in d.get("convs", []))
        d["fc"] = tuple(d.get("fc", (100, 20)))
        return CnnConfig(**d)


class PreloadCnn(nn.Module):
    """Pump-flow window (N, 1, L) or (N, L), L/min -> preload (N,), mmHg."""

    input_mean: torch.Tensor
    input_std: torch.Tensor
    output_mean: torch.Tensor
    output_std: torch.Tensor

    def __init__(self, config: CnnConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or CnnConfig()
        for name, value in (
            ("input_mean", 0.0),
            ("input_std", 1.0),
            ("output_mean", 0.0),
            ("output_std", 1.0),
        ):
            self.register_buffer(name, torch.tensor(value, dtype=torch.float32))
        layers: list[nn.Module] = []
        if cfg.lowpass:
            front = nn.Conv1d(1, 1, cfg.lowpass, padding=(cfg.lowpass - 1) // 2, bias=False)
            front.weight.requires_grad_(False)
            layers.append(front)
        c_in = 1
        for c in cfg.convs:
            layers.append(
                nn.Conv1d(
                    c_in, c.filters, c.kernel, stride=c.stride, padding=c.padding, bias=not cfg.batch_norm
                )
            )
            if cfg.batch_norm:
                layers.append(nn.BatchNorm1d(c.filters))
            layers.append(nn.LeakyReLU(cfg.slope))
            if c.pool:
                layers.append(nn.MaxPool1d(c.pool, c.pool))
            c_in = c.filters
        layers.append(nn.Flatten())
        n_in = cfg.flat_features()
        for i, n_out in enumerate(cfg.fc):
            layers += [nn.Linear(n_in, n_out), nn.LeakyReLU(cfg.slope)]
            if i == 0 and cfg.dropout > 0:
                layers.append(nn.Dropout(cfg.dropout))
            n_in = n_out
        layers.append(nn.Linear(n_in, 1))
        self.layers = nn.Sequential(*layers)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """He initialisation (fan-in, leaky-ReLU gain) of every conv/linear weight; zero biases."""
        for m in self.layers:
            if isinstance(m, nn.Conv1d) and not m.weight.requires_grad:  # the fixed low-pass front-end
                with torch.no_grad():
                    m.weight.fill_(1.0 / m.kernel_size[0])
            elif isinstance(m, nn.Conv1d | nn.Linear):
                nn.init.kaiming_normal_(
                    m.weight, a=self.config.slope, mode="fan_in", nonlinearity="leaky_relu"
                )
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def set_normalisation(
        self, input_mean: float, input_std: float, output_mean: float, output_std: float
    ) -> None:
        for name, v in (("input_std", input_std), ("output_std", output_std)):
            if not (math.isfinite(v) and v > 0):
                raise InvalidValueError(
                    f"invalid value for {name!r}: {v} (allowed: finite, > 0)",
                    field=name,
                    value=str(v),
                    allowed="finite, > 0",
                )
        self.input_mean.fill_(input_mean)
        self.input_std.fill_(input_std)
        self.output_mean.fill_(output_mean)
        self.output_std.fill_(output_std)

    def forward_normalised(self, x: torch.Tensor) -> torch.Tensor:
        """Output in normalised label units (what the loss sees)."""
        if x.ndim == 2:
            x = x[:, None, :]
        z = (x - self.input_mean) / self.input_std
        out: torch.Tensor = self.layers(z)
        return out[:, 0]

    def forward_channels_last(self, x: torch.Tensor) -> torch.Tensor:
        """`forward_normalised` computed on (N, C, 1, L) channels-last tensors (same layers, weights
        and arithmetic up to float rounding; used by training, see `train.TrainConfig.engine`).

        oneDNN has no fast kernels for 1-D convolutions with 1-10 channels in torch's (N, C, L)
        layout; as 2-D convolutions of height 1 in channels-last layout its fast (brgemm) kernels
        apply. The even kernels' 'same' padding (left (k-1)//2, right k-1-left, as torch pads) is one
        explicit zero pad and a symmetric conv padding. The two layers whose weight gradient oneDNN
        computes by im2col + gemm (`_small_conv`) get it as a convolution over the batch instead.
        """
        if x.ndim == 2:
            x = x[:, None, :]
        z = ((x - self.input_mean) / self.input_std)[:, :, None, :]
        z = z.contiguous(memory_format=torch.channels_last)
        for layer in self.layers:
            if isinstance(layer, nn.Conv1d):
                z = _conv_channels_last(z, layer)
            elif isinstance(layer, nn.BatchNorm1d):
                z = _batch_norm(z, layer)
            elif isinstance(layer, nn.MaxPool1d):
                z = F.max_pool2d(z, (1, _int(layer.kernel_size)), (1, _int(layer.stride)))
            elif isinstance(layer, nn.Flatten):
                z = z.flatten(1)  # logical (C, L) order, as in the 1-D layout
            else:
                z = layer(z)
        return z[:, 0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_normalised(x) * self.output_std + self.output_mean


def _int(v: Any) -> int:
    return int(v[0]) if isinstance(v, tuple | list) else int(v)


def _conv_channels_last(z: torch.Tensor, conv: nn.Conv1d) -> torch.Tensor:
    k, stride = conv.kernel_size[0], conv.stride[0]
    if conv.padding == "same":
        left = (k - 1) // 2
        right = k - 1 - left
    else:
        left = right = _int(conv.padding)
    if right != left:  # torch's 'same' for even k: the extra zero on the right
        z = F.pad(z, (0, right - left))
    w = conv.weight[:, :, None, :]
    if _small_conv(conv) and torch.is_grad_enabled() and conv.weight.requires_grad:
        out: torch.Tensor = _SmallConv.apply(z, w, left)
        if conv.bias is not None:
            out = out + conv.bias[None, :, None, None]
        return out
    return F.conv2d(z, w, conv.bias, stride=(1, stride), padding=(0, left))


def _small_conv(conv: nn.Conv1d) -> bool:
    """Stride-1 layers with in x out channels <= 9 (the paper's first two), where oneDNN's weight
    gradient falls back to im2col + gemm (measured 2-3x slower than a convolution over the batch)."""
    return conv.stride[0] == 1 and conv.in_channels * conv.out_channels <= 9


class _SmallConv(torch.autograd.Function):
    """conv2d (height 1, stride 1) whose weight gradient is one convolution with the batch as channels:
    dW[o, c, j] = sum_n,t g[n, o, t] x[n, c, t + j] = conv1d(x as (C, N, L), g as (O, N, L'))."""

    @staticmethod
    def forward(ctx: Any, z: torch.Tensor, w: torch.Tensor, pad: int) -> torch.Tensor:
        ctx.save_for_backward(z, w)
        ctx.pad = pad
        return F.conv2d(z, w, padding=(0, pad))

    @staticmethod
    def backward(ctx: Any, g: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None, None]:
        z, w = ctx.saved_tensors
        pad = ctx.pad
        grad_z = grad_w = None
        if ctx.needs_input_grad[0]:
            grad_z = torch.ops.aten.convolution_backward(
                g, z, w, None, [1, 1], [0, pad], [1, 1], False, [0, 0], 1, [True, False, False]
            )[0]
        if ctx.needs_input_grad[1]:
            zp = F.pad(z[:, :, 0, :], (pad, pad)).transpose(0, 1)  # (C, N, L + 2 pad)
            gt = g[:, :, 0, :].transpose(0, 1)  # (O, N, L)
            grad_w = F.conv1d(zp, gt).transpose(0, 1)[:, :, None, :]
        return grad_z, grad_w, None


def _batch_norm(z: torch.Tensor, bn: nn.BatchNorm1d) -> torch.Tensor:
    """nn.BatchNorm1d's forward (momentum set, running statistics tracked) on any layout."""
    if bn.training and bn.num_batches_tracked is not None:
        bn.num_batches_tracked.add_(1)
    return F.batch_norm(
        z,
        bn.running_mean,
        bn.running_var,
        bn.weight,
        bn.bias,
        bn.training or bn.running_mean is None,
        bn.momentum if bn.momentum is not None else 0.0,
        bn.eps,
    )


__all__ = ["CnnConfig", "ConvSpec", "PreloadCnn"]
