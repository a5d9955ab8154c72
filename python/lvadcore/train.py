"""Training and k-fold cross-validation of the preload CNN (torch; the `train` extra).

Training (section II-B): Adam, MSE on labels normalised by the training fold's mean and SD, batch
size 1102, 1000 iterations, He initialisation. Batches are consecutive slices of a per-epoch
permutation drawn from a seeded generator; with `torch.manual_seed`, deterministic algorithms and a
fixed thread count, the same seed gives the same weights.

Cross-validation in two modes:

* 'random' (the paper's): the folds split the simulations (runs), so one patient's other runs may
  be in the training folds;
* 'patient' (the default): the folds split the patients, so no patient is in both training and
  validation.

Groups (runs or patients) are shuffled by `numpy.random.default_rng(seed)` and dealt into k folds
of near-equal size with `numpy.array_split`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import shutil
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray

import lvadcore.workers
from lvadcore._spec import check_choice
from lvadcore.errors import FormatError, InvalidValueError, LvadError
from lvadcore.metrics import agreement, table
from lvadcore.model import CnnConfig, PreloadCnn
from lvadcore.progress import bar as progress_bar
from lvadcore.recalibration import Recalibration, check_slope, fit_affine
from lvadcore.windows import Windows, distinct_rows

CvMode = Literal["patient", "random"]
CV_MODES: tuple[str, ...] = ("patient", "random")


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser and run settings; the defaults are the paper's."""

    iterations: int = 1000
    batch_size: int = 1102
    lr: float = 1e-3
    seed: int = 0
    threads: int = 2
    # "constant" (the paper states none) or "cosine": lr * (0.01 + 0.99 * (1 + cos(pi * it / iters)) / 2).
    lr_schedule: str = "constant"
    # Augmentation: white Gaussian noise of this SD (L/min) added to every training batch, drawn from
    # its own generator seeded with `seed`, so the batch order is the same with and without it. 0: off.
    noise_sd: float = 0.0
    # With `noise_uniform`, each window of every batch gets its own noise SD, drawn from U(0, noise_sd)
    # (from the same generator, before the noise), so one network sees every level from clean flow
    # up to noise_sd instead of one level: the spread a flow estimate's quality has in use. Needs
    # noise_sd > 0. False: every window at noise_sd.
    noise_uniform: bool = False
    # Augmentation against flow-sensor offset and gain errors: every training window is read as
    # `gain * q + offset`, with `offset ~ N(0, offset_sd)` L/min and `gain ~ N(1, gain_sd)` drawn per
    # window of every batch from a third generator (seeded with `seed + 1`), so the batches and the
    # noise are the same with and without it. The HVAD's flow is estimated from current and speed,
    # not measured, and a bias of +1 L/min moves the shipped estimator's preload by about -2 mmHg
    # (docs/reliability.md). 0: off.
    offset_sd: float = 0.0
    gain_sd: float = 0.0
    # Arithmetic of the training forward pass: "fp32", or "bf16" (torch CPU autocast: convolutions and
    # matrix products in bfloat16 with float32 weights, optimiser and loss; about 2x faster on CPUs
    # with AVX-512 BF16 or AMX, but slower than fp32 where bf16 is emulated: 2287 ms against 1661 ms
    # eager and 903 ms compiled fp32 per iteration on a Skylake-SP host, 2026-12-21), or "auto":
    # "bf16" where the CPU has bf16 hardware (`bf16_hardware()`), else "fp32" (which `engine="auto"`
    # then compiles for long runs). "auto" is resolved when the config is made, so the config, its
    # resume keys and every record of it hold the precision that ran. Inference (export, Rust) is
    # always float32.
    precision: str = "fp32"
    # How the training step runs (the same network, loss, optimiser and batches either way):
    # "compiled": the forward pass through torch.compile (inductor; fuses batch norm, LeakyReLU and
    # pooling around oneDNN's convolutions; dropout masks from torch's generator as in eager mode),
    # after a one-off compile of 10-40 s per process (cached on disk by torch). In fp32 it compiles
    # `PreloadCnn.forward_channels_last` (oneDNN's channels-last kernels: about 2x faster per iteration
    # than eager fp32 on this project's CPU); in bf16 the 1-D layers as written (`forward_normalised`:
    # 0.86x of the eager bf16 iteration alone, 0.93x with two processes side by side; channels-last
    # measured 1.14x). "eager": the 1-D layers as written (the code path of earlier versions, bit for
    # bit). "auto": "compiled" in fp32 when iterations x batch size >= 100 000 samples (where the
    # compile pays for itself) and a C++ compiler (g++, c++ or clang++) is on PATH, else "eager". In
    # bf16 "auto" stays eager: the compiled bf16 step rounds differently, and in one paired run on the
    # paper-size set it trained worse (random 10-fold CV average RMSE 1.82 mmHg against eager bf16's
    # 1.72, worse in 8 of the 10 folds; two `lvadcore reproduce --full` runs). Its gradient is no
    # further from the fp32 gradient than eager bf16's (relative error 7.9 % against 8.1 % on one
    # batch of 1102), so the gap may be run-to-run spread; until more runs settle it, opt-in only.
    engine: str = "auto"
    # Batch-norm recalibration after the last iteration: every BatchNorm's running mean and variance
    # re-estimated as the plain average over this many training batches (train-mode statistics of the
    # final weights, dropout off, float32), see `recalibrate_batch_norm`. 0: off (the running averages
    # that training leaves, torch's and MATLAB's default).
    bn_recalibrate: int = 0
    # Train on distinct (window, label) pairs only: exact copies after the first are dropped before
    # the normalisation statistics and the batches are drawn (`distinct_rows`). A protocol cohort has
    # many: every scenario run of one patient at one speed is the same simulation until the scenario
    # starts, so 45 % of the paper-size set's windows are six identical copies, and the batches
    # weight those states six times. False: every window as given (the paper's, and earlier versions').
    dedupe: bool = False
    # Exponential moving average of the weights: after every Adam step each weight's average moves
    # by (1 - ema) toward it (0.995: a horizon of about 200 iterations), and the averaged weights are
    # the ones fit returns. Their batch-norm statistics are re-estimated (`bn_recalibrate` batches,
    # which must then be >= 1): the running statistics of training belong to the last weights.
    # 0: off, the last iterate (the paper's).
    ema: float = 0.0
    # Decoupled weight decay (AdamW, Loshchilov and Hutter 2019): after each step every convolution
    # and linear weight shrinks by lr x weight_decay of itself; biases and batch-norm scales and
    # shifts are not decayed. A regulariser for the gap between training and unseen patients. 0: off,
    # plain Adam (the paper's optimiser).
    weight_decay: float = 0.0
    # Output recalibration after training: the training windows' labels regressed on the finished
    # network's own estimates (least squares, `lvadcore.recalibration.fit_affine`), and the map
    # folded into the output normalisation (`recalibrate_output`). It takes out the pull toward the
    # label mean that weight decay puts on the estimates, at no cost per beat. False: the network as
    # trained (the paper's).
    recalibrate_output: bool = False

    def __post_init__(self) -> None:
        for name, lo in (("iterations", 1), ("batch_size", 1), ("threads", 1), ("bn_recalibrate", 0)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= lo):
                raise InvalidValueError(
                    f"invalid value for {name!r}: {v!r} (allowed: an integer >= {lo})",
                    field=name,
                    value=repr(v),
                    allowed=f"integer >= {lo}",
                )
        for name, choices in (
            ("lr_schedule", ("constant", "cosine")),
            ("precision", PRECISIONS),
            ("engine", ENGINES),
        ):
            check_choice(name, getattr(self, name), choices)
        if self.precision == "auto":
            object.__setattr__(self, "precision", "bf16" if bf16_hardware() else "fp32")
        for name, hi, unit in (
            ("noise_sd", 10.0, " L/min"),
            ("offset_sd", 10.0, " L/min"),
            ("gain_sd", 0.5, ""),
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= hi):
                raise InvalidValueError(
                    f"invalid value for {name!r}: {v!r} (allowed: finite, 0 <= SD <= {hi:g}{unit})",
                    field=name,
                    value=repr(v),
                    allowed=f"0 <= SD <= {hi:g}{unit}",
                )
        if not isinstance(self.noise_uniform, bool) or (self.noise_uniform and self.noise_sd == 0):
            raise InvalidValueError(
                f"invalid value for 'noise_uniform': {self.noise_uniform!r} with noise_sd "
                f"{self.noise_sd!r} (allowed: True only with noise_sd > 0, else False)",
                field="noise_uniform",
                value=repr(self.noise_uniform),
                allowed="True with noise_sd > 0, or False",
            )
        if not (math.isfinite(self.ema) and 0.0 <= self.ema < 1.0):
            raise InvalidValueError(
                f"invalid value for 'ema': {self.ema!r} (allowed: 0 <= decay < 1; 0 = off)",
                field="ema",
                value=repr(self.ema),
                allowed="0 <= decay < 1",
            )
        if self.ema > 0 and self.bn_recalibrate < 1:
            raise InvalidValueError(
                f"invalid value for 'bn_recalibrate': {self.bn_recalibrate} with ema {self.ema} "
                "(allowed: >= 1 when ema > 0: the averaged weights need their own batch-norm statistics)",
                field="bn_recalibrate",
                value=str(self.bn_recalibrate),
                allowed=">= 1 when ema > 0",
            )
        if not (
            isinstance(self.weight_decay, int | float)
            and not isinstance(self.weight_decay, bool)
            and math.isfinite(self.weight_decay)
            and 0.0 <= self.weight_decay <= 10.0
        ):
            raise InvalidValueError(
                f"invalid value for 'weight_decay': {self.weight_decay!r} (allowed: finite, "
                "0 <= weight_decay <= 10; 0 = off)",
                field="weight_decay",
                value=repr(self.weight_decay),
                allowed="0 <= weight_decay <= 10",
            )
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise InvalidValueError(
                f"invalid value for 'lr': {self.lr!r} (allowed: finite, > 0)",
                field="lr",
                value=repr(self.lr),
                allowed="finite, > 0",
            )


#: Training arithmetic choices of `TrainConfig.precision`.
PRECISIONS = ("auto", "fp32", "bf16")
#: CPU flags (Linux /proc/cpuinfo) of bf16 arithmetic in hardware: x86 AVX-512 BF16 and AMX, Arm's
#: BF16 extension.
BF16_FLAGS = frozenset({"avx512_bf16", "amx_bf16", "bf16"})


def bf16_hardware(cpuinfo: str | os.PathLike[str] = "/proc/cpuinfo") -> bool:
    """Whether the CPU computes bf16 in hardware, read from the `flags` (x86) or `Features` (Arm)
    lines of `cpuinfo`; False where that file cannot be read (other systems: "auto" trains in fp32)."""
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        return False
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features") and BF16_FLAGS & set(value.split()):
            return True
    return False


#: Choices of `TrainConfig.engine`.
ENGINES = ("auto", "compiled", "eager")
#: `engine="auto"` compiles from this many training samples (iterations x batch size) on.
AUTO_COMPILE_SAMPLES = 100_000


@dataclass
class FitResult:
    model: PreloadCnn
    losses: NDArray[np.float64]  # training loss per iteration (normalised units)
    seconds: float
    # With `recalibrate_output`: the map's record for the exported file's train_info
    # (`Recalibration.entry`, data "training windows"); None without it.
    recalibration: dict[str, Any] | None = None
    # With `recalibrate_output`, when the map was refused (a slope outside
    # `lvadcore.recalibration.SLOPE_RANGE`, or estimates that do not vary: a network that has not
    # learnt): the reason; the network is kept as trained.
    recalibration_skipped: str | None = None


def _deterministic(cfg: TrainConfig) -> None:
    torch.manual_seed(cfg.seed)
    torch.use_deterministic_algorithms(True)
    # Deterministic mode also NaN-fills every new tensor (a debugging aid against reads of
    # uninitialised memory, which no kernel used here does): 10% of an iteration, results unchanged.
    torch.utils.deterministic.fill_uninitialized_memory = False  # type: ignore[attr-defined]
    torch.set_num_threads(cfg.threads)


def resolved_engine(cfg: TrainConfig, n: int) -> str:
    """The engine `fit` uses for `cfg` on `n` windows ("compiled" or "eager")."""
    if cfg.engine != "auto":
        return cfg.engine
    big = cfg.iterations * min(cfg.batch_size, n) >= AUTO_COMPILE_SAMPLES
    return "compiled" if big and cfg.precision == "fp32" and have_cxx() else "eager"


def have_cxx() -> bool:
    """Whether a C++ compiler for torch.compile's CPU kernels is on PATH ("auto" is eager without)."""
    return any(shutil.which(c) for c in ("g++", "c++", "clang++"))


def _channels_last(model: PreloadCnn, x: torch.Tensor) -> torch.Tensor:
    return model.forward_channels_last(x)


def _one_d(model: PreloadCnn, x: torch.Tensor) -> torch.Tensor:
    return model.forward_normalised(x)


_compiled: dict[str, Callable[[PreloadCnn, torch.Tensor], torch.Tensor]] = {}


def _compiled_forward(precision: str = "fp32") -> Callable[[PreloadCnn, torch.Tensor], torch.Tensor]:
    """One compiled forward per precision for every model of the process (same shapes: compiled
    once): channels-last in fp32, the 1-D layers in bf16 (see `TrainConfig.engine`)."""
    if precision not in _compiled:
        # fallback_random: dropout draws from torch's generator, so its masks are eager mode's.
        fn = _channels_last if precision == "fp32" else _one_d
        _compiled[precision] = torch.compile(fn, options={"fallback_random": True})
    return _compiled[precision]


def _optimiser(model: PreloadCnn, cfg: TrainConfig) -> torch.optim.Optimizer:
    """Adam, or with `cfg.weight_decay` AdamW decaying the weights of dimension >= 2 only."""
    if cfg.weight_decay == 0:
        return torch.optim.Adam(model.parameters(), lr=cfg.lr)
    weights = [p for p in model.parameters() if p.ndim >= 2]
    rest = [p for p in model.parameters() if p.ndim < 2]
    groups = [{"params": weights, "weight_decay": cfg.weight_decay}, {"params": rest, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=cfg.lr)


def fit(
    x: NDArray[np.float32],
    y: NDArray[np.float32],
    model_config: CnnConfig | None = None,
    config: TrainConfig | None = None,
    *,
    progress: bool = False,
    desc: str = "iterations",
) -> FitResult:
    """Train a fresh model on windows `x` (n, length) and labels `y` (n,) mmHg."""
    cfg = config or TrainConfig()
    if len(x) < 2 or len(x) != len(y):
        raise InvalidValueError(
            f"invalid value for 'x': {len(x)} windows and {len(y)} labels (allowed: equal counts >= 2)",
            field="x",
            value=str(len(x)),
            allowed="equal to len(y), >= 2",
        )
    _deterministic(cfg)
    if cfg.dedupe:
        keep = distinct_rows(x, y)
        x, y = x[keep], y[keep]
    model = PreloadCnn(model_config)
    xs = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    ys = torch.from_numpy(np.ascontiguousarray(y, dtype=np.float32))
    model.set_normalisation(
        float(xs.double().mean()),
        float(xs.double().std()),
        float(ys.double().mean()),
        float(ys.double().std()),
    )
    y_norm = (ys - model.output_mean) / model.output_std
    gen = torch.Generator().manual_seed(cfg.seed)
    noise_gen = torch.Generator().manual_seed(cfg.seed)
    sensor_gen = torch.Generator().manual_seed(cfg.seed + 1)
    opt = _optimiser(model, cfg)
    loss_fn = torch.nn.MSELoss()
    batch = min(cfg.batch_size, len(xs))
    batches = _batch_indices(len(xs), batch, gen)
    losses = np.zeros(cfg.iterations)
    bar = _bar(progress, cfg.iterations, desc)
    t0 = time.perf_counter()
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    averaged = [p.detach().clone() for p in params] if cfg.ema > 0 else []
    forward: Callable[[torch.Tensor], torch.Tensor] = model.forward_normalised
    if resolved_engine(cfg, len(xs)) == "compiled":
        compiled = _compiled_forward(cfg.precision)
        forward = lambda xb: compiled(model, xb)  # noqa: E731
    for it in range(cfg.iterations):
        idx = next(batches)
        if cfg.lr_schedule == "cosine":
            for group in opt.param_groups:
                group["lr"] = cfg.lr * (0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * it / cfg.iterations)))
        opt.zero_grad(set_to_none=True)
        xb = xs[idx]
        if cfg.noise_sd > 0:
            sd: float | torch.Tensor = cfg.noise_sd
            if cfg.noise_uniform:
                sd = cfg.noise_sd * torch.rand((len(idx), 1), generator=noise_gen)
            xb = xb + sd * torch.randn(xb.shape, generator=noise_gen)
        if cfg.offset_sd > 0 or cfg.gain_sd > 0:
            ab = torch.randn((2, len(idx), 1), generator=sensor_gen)
            xb = (1.0 + cfg.gain_sd * ab[1]) * xb + cfg.offset_sd * ab[0]
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.precision == "bf16"):
            out = forward(xb)
        loss = loss_fn(out.float(), y_norm[idx])
        loss.backward()
        opt.step()
        if averaged:
            with torch.no_grad():
                for a, p in zip(averaged, params, strict=True):
                    a.lerp_(p, 1.0 - cfg.ema)
        losses[it] = float(loss.detach())
        if bar is not None:
            bar.update(1)
            if it % 20 == 0:
                bar.set_postfix(loss=f"{losses[it]:.4f}")
    if bar is not None:
        bar.close()
    if averaged:
        with torch.no_grad():
            for p, a in zip(params, averaged, strict=True):
                p.copy_(a)
    if cfg.bn_recalibrate > 0:
        recalibrate_batch_norm(model, xs, cfg.bn_recalibrate, batch, cfg.seed)
    model.eval()
    recal, skipped = _recalibrate_or_keep(model, x, y) if cfg.recalibrate_output else (None, None)
    return FitResult(model, losses, time.perf_counter() - t0, recal, skipped)


def _recalibrate_or_keep(
    model: PreloadCnn, x: NDArray[np.float32], y: NDArray[np.float32]
) -> tuple[dict[str, Any] | None, str | None]:
    """`recalibrate_output` inside a training run: (the map's record, None), or, where the map is
    refused, (None, the reason) with a warning and the model as trained, so that one network that has
    not learnt (a short run, a tiny fold) does not end a CV or a reproduction."""
    try:
        return recalibrate_output(model, x, y).entry(["training windows"]), None
    except InvalidValueError as e:
        warnings.warn(f"output recalibration skipped, the network is kept as trained: {e}", stacklevel=2)
        return None, str(e)


def recorded(train_info: dict[str, Any], res: FitResult) -> dict[str, Any]:
    """`train_info` with the fit's output recalibration, if it had one, under "recalibration", or
    the reason it was skipped under "recalibration_skipped"."""
    if res.recalibration is not None:
        return {**train_info, "recalibration": [res.recalibration]}
    if res.recalibration_skipped is not None:
        return {**train_info, "recalibration_skipped": res.recalibration_skipped}
    return train_info


def recalibrate_output(model: PreloadCnn, x: NDArray[np.float32], y: NDArray[np.float32]) -> Recalibration:
    """Fit `y ~ a + b x estimate` on windows `x` with `model`'s own estimates (eval mode, the Rust
    engine of its exported file) and fold the map into its output normalisation, so that the model
    then estimates `a + b x` what it did. A slope outside `lvadcore.recalibration.SLOPE_RANGE`
    (a network that has not learnt) raises `InvalidValueError` and leaves the model as it was."""
    fit = fit_affine(predict(model, x, engine="rust"), y)
    check_slope(fit)
    mean, std = float(model.output_mean), float(model.output_std)
    model.set_normalisation(
        float(model.input_mean), float(model.input_std), fit.intercept + fit.slope * mean, fit.slope * std
    )
    return fit


@dataclass
class SeedFit:
    """One member of a seed ensemble (`fit_seeds`): its file, training time and training-set fit."""

    seed: int
    path: Path
    seconds: float
    fit: dict[str, float]
    trained: bool  # False: an earlier run's file, reused (`resume`)


def seed_model_path(out_dir: str | Path, seed: int) -> Path:
    """Where `fit_seeds` writes the member of seed `seed`."""
    return Path(out_dir) / f"model_seed{seed}.safetensors"


def fit_seeds(
    x: NDArray[np.float32],
    y: NDArray[np.float32],
    seeds: Sequence[int],
    out_dir: str | Path,
    model_config: CnnConfig | None = None,
    config: TrainConfig | None = None,
    *,
    workers: int = 1,
    resume: bool = False,
    train_info: dict[str, Any] | None = None,
    progress: bool = False,
) -> list[SeedFit]:
    """Train one model per seed on all of `x`, `y` (the final fit of `fit`, `config.seed` replaced by
    each of `seeds`) and export each to `seed_model_path(out_dir, seed)`; `lvadcore.export.save_ensemble`
    of the files gives the seed ensemble. A single network's error on unseen patients depends on its
    seed by up to 1.3 mmHg on the paper-size set (README); the ensemble's mean removes most of that.

    Each member is exactly `fit(x, y, model_config, replace(config, seed=s))`: with `workers` > 1 that
    many spawned processes train members at once, each with `config.threads` torch threads, and the
    weights are the same as training them one after another with that thread count. Each file carries
    `train_info`, its seed and a key of the settings and data; with `resume`, a member whose file holds
    the same key is loaded instead of trained again, so an interrupted run resumes. The training-set
    fit is measured with the Rust engine on the exported file. Returns the members in `seeds` order."""
    cfg = config or TrainConfig()
    _check_workers(workers, 1)
    if not seeds or len(set(seeds)) != len(seeds):
        raise InvalidValueError(
            f"invalid value for 'seeds': {list(seeds)!r} (allowed: one or more distinct integers)",
            field="seeds",
            value=repr(list(seeds)),
            allowed="distinct integers, at least one",
        )
    rdir = Path(out_dir)
    rdir.mkdir(parents=True, exist_ok=True)
    keys = {s: _final_key(x, y, model_config, dataclasses.replace(cfg, seed=s)) for s in seeds}
    infos = {s: {**(train_info or {}), "seed": s, "final_key": keys[s]} for s in seeds}
    done: dict[int, SeedFit] = {}
    for s in seeds:
        reused = _load_member(seed_model_path(rdir, s), keys[s]) if resume else None
        if reused is not None:
            done[s] = SeedFit(s, seed_model_path(rdir, s), reused[0], reused[1], trained=False)
    pending = [s for s in seeds if s not in done]
    if workers > 1 and len(pending) > 1:
        with _mapped_windows(x, "lvadcore-seeds-") as xpath:
            with lvadcore.workers.pool(min(workers, len(pending))) as pool:
                futures = {
                    s: pool.submit(
                        _seed_task,
                        xpath,
                        np.asarray(y),
                        model_config,
                        dataclasses.replace(cfg, seed=s),
                        seed_model_path(rdir, s),
                        infos[s],
                    )
                    for s in pending
                }
                try:
                    for s, fut in futures.items():
                        secs, m = fut.result()
                        done[s] = SeedFit(s, seed_model_path(rdir, s), secs, m, trained=True)
                except (KeyboardInterrupt, SystemExit):  # interrupted: stop the workers now
                    lvadcore.workers.stop(pool)
                    raise
    else:
        for s in pending:
            secs, m = _seed_fit(
                x,
                y,
                model_config,
                dataclasses.replace(cfg, seed=s),
                seed_model_path(rdir, s),
                infos[s],
                progress,
            )
            done[s] = SeedFit(s, seed_model_path(rdir, s), secs, m, trained=True)
    return [done[s] for s in seeds]


def _seed_fit(
    x: NDArray[np.float32],
    y: NDArray[np.float32],
    model_config: CnnConfig | None,
    cfg: TrainConfig,
    path: Path,
    info: dict[str, Any],
    progress: bool = False,
) -> tuple[float, dict[str, float]]:
    from lvadcore import export

    res = fit(x, y, model_config, cfg, progress=progress, desc=f"seed {cfg.seed}")
    m = agreement(predict(res.model, x, engine="rust"), y)
    export.save(
        res.model, path, train_info=recorded({**info, "final_seconds": res.seconds, "final_fit": m}, res)
    )
    return res.seconds, m


def _seed_task(
    xpath: str,
    y: NDArray[np.float32],
    model_config: CnnConfig | None,
    cfg: TrainConfig,
    path: Path,
    info: dict[str, Any],
) -> tuple[float, dict[str, float]]:
    """One seed's member in a worker process (the same as `_seed_fit` in the parent)."""
    return _seed_fit(np.asarray(np.load(xpath, mmap_mode="r")), y, model_config, cfg, path, info)


def _final_key(
    x: NDArray[np.float32], y: NDArray[np.float32], model_config: CnnConfig | None, cfg: TrainConfig
) -> str:
    """Digest of what a final fit's weights depend on: the settings, the windows and their labels."""
    settings = {"train": _train_settings(cfg, _SEED_LATER), "model": (model_config or CnnConfig()).to_dict()}
    return _digest(settings, x, y)


def _load_member(path: Path, key: str) -> tuple[float, dict[str, float]] | None:
    """An earlier member's (seconds, fit) when `path` holds a model saved under `key`, else None."""
    from lvadcore import export

    try:
        _, meta = export.read_safetensors(path)
        info = json.loads(meta.get("train_info", "{}"))
        if info.get("final_key") != key:
            return None
        return float(info["final_seconds"]), {k: float(v) for k, v in info["final_fit"].items()}
    except (OSError, ValueError, KeyError, TypeError, LvadError):
        return None


def check_teacher_weight(weight: object) -> None:
    """Refuse a distillation weight outside [0, 1] (NaN included), naming the field."""
    if not (isinstance(weight, int | float) and not isinstance(weight, bool) and 0.0 <= weight <= 1.0):
        raise InvalidValueError(
            f"invalid value for 'teacher_weight': {weight!r} (allowed: 0 <= weight <= 1)",
            field="teacher_weight",
            value=repr(weight),
            allowed="0 <= weight <= 1",
        )


def teacher_targets(
    x: NDArray[np.float32],
    y: NDArray[np.float32],
    teacher: str | os.PathLike[str],
    weight: float = 1.0,
) -> tuple[NDArray[np.float32], dict[str, Any]]:
    """Distillation targets for training a student network: `weight * teacher(x) + (1 - weight) * y`.

    `teacher` is a CNN file (one network or an ensemble, e.g. the shipped two-network model), run by
    the fastest engine there is (`lvadcore.export.load_estimator`: Rust when built). Training one
    network on an ensemble's estimates (knowledge distillation) aims at the ensemble's accuracy at
    one network's cost per beat. `weight` 1: the teacher's estimates alone; 0: the labels alone
    (the targets are then `y`, bit for bit). Returns the float32 targets and a record of the teacher
    (file, checksum, members, weight, its agreement with the labels on `x`, its training cohorts'
    seeds and data), which `lvadcore train` stores in the student's train_info.

    A teacher that was trained on a cohort has seen its labels: use it for a final fit, not for
    cross-validation folds (whose validation patients it would leak)."""
    from lvadcore.export import load_estimator, training_cohorts

    check_teacher_weight(weight)
    path = Path(teacher)
    engine = load_estimator(path)  # checks the file; errors name it
    if x.ndim != 2 or x.shape[1] != engine.input_length:
        raise InvalidValueError(
            f"invalid value for 'teacher': {str(path)!r} takes windows of {engine.input_length} samples, "
            f"the data has {x.shape[1] if x.ndim == 2 else x.shape} (allowed: the same window length)",
            field="teacher",
            value=str(path),
            allowed=f"input_length {x.shape[1] if x.ndim == 2 else '?'}",
        )
    y32 = np.asarray(y, dtype=np.float32)
    meta = engine.metadata
    record: dict[str, Any] = {
        "model": str(path.resolve()),
        "checksum": meta.get("checksum"),
        "members": int(meta.get("members", "1")),
        "weight": float(weight),
    }
    dirs, seeds = training_cohorts(meta)
    if seeds:
        record["cohort_seeds"] = seeds
    if dirs:
        record["data"] = dirs[0] if len(dirs) == 1 else dirs
    if weight == 0.0:
        record["agreement"] = None
        return y32.copy(), record
    t0 = time.perf_counter()
    est = np.asarray(engine.predict(np.asarray(x, dtype=np.float32)), dtype=np.float64)
    record["seconds"] = time.perf_counter() - t0
    if not np.isfinite(est).all():
        bad = int((~np.isfinite(est)).sum())
        raise InvalidValueError(
            f"invalid value for 'teacher': {str(path)!r} gives {bad} non-finite estimates on the data "
            "(allowed: a model with finite estimates)",
            field="teacher",
            value=str(path),
            allowed="finite estimates",
        )
    record["agreement"] = agreement(est, y32)
    targets = weight * est + (1.0 - weight) * np.asarray(y32, dtype=np.float64)
    return targets.astype(np.float32), record


@torch.no_grad()
def recalibrate_batch_norm(
    model: PreloadCnn, x: torch.Tensor | NDArray[np.float32], batches: int, batch_size: int, seed: int = 0
) -> None:
    """Re-estimate the running statistics of every BatchNorm layer from the final weights.

    Training leaves each running mean and variance as an exponential average (momentum 0.1) of
    batch statistics computed with earlier weights, so with a high learning rate at the end of
    training the statistics inference uses lag the weights. This resets them and averages the
    batch statistics of `batches` batches of `batch_size` windows of `x` (drawn without
    replacement by a generator seeded with `seed`, so deterministic) in float32 with dropout off,
    then leaves the model in eval mode. The weights are not changed."""
    xs = torch.as_tensor(np.ascontiguousarray(x, dtype=np.float32)) if isinstance(x, np.ndarray) else x
    norms = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    if not norms or batches <= 0:
        model.eval()
        return
    momenta = [m.momentum for m in norms]
    model.eval()
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the batches below
        m.train()
    draw = _batch_indices(len(xs), min(batch_size, len(xs)), torch.Generator().manual_seed(seed + 1))
    for _ in range(batches):
        model.forward_normalised(xs[next(draw)])
    for m, momentum in zip(norms, momenta, strict=True):
        m.momentum = momentum
    model.eval()


def _batch_indices(n: int, batch: int, gen: torch.Generator) -> Iterator[torch.Tensor]:
    """Consecutive slices of `batch` indices of a permutation of range(n) drawn from `gen`, a new
    permutation whenever the rest of the current one is shorter than a batch (see the module doc)."""
    perm, pos = torch.randperm(n, generator=gen), 0
    while True:
        if pos + batch > len(perm):
            perm, pos = torch.randperm(n, generator=gen), 0
        yield perm[pos : pos + batch]
        pos += batch


def _bar(progress: bool, total: int, desc: str) -> Any:
    return progress_bar(progress, total, desc=desc, leave=False)


@torch.no_grad()
def predict(
    model: PreloadCnn, x: NDArray[np.float32], batch: int = 8192, *, engine: str = "torch"
) -> NDArray[np.float64]:
    """Preload (mmHg) of each window with the model in eval mode.

    `engine` "torch": torch's float32 forward in batches; "rust": the model exported (batch norm
    folded, as `lvadcore.export.save` writes it) and run by the Rust `CnnModel` the control loop
    uses, which agrees with torch to 1e-4 mmHg (the export parity test) and was 6.5x faster on
    22,000 windows with one thread (1.0 s against 6.8 s): cross-validation predicts its folds so."""
    check_choice("engine", engine, ("torch", "rust"))
    model.eval()
    if engine == "rust":
        import tempfile

        with tempfile.TemporaryDirectory(prefix="lvadcore-predict-") as tmp:
            return _exported_estimates(model, x, Path(tmp) / "model.safetensors")
    xs = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    out = [model(xs[s : s + batch]).double().numpy() for s in range(0, len(xs), batch)]
    return np.concatenate(out) if out else np.zeros(0)


def make_folds(
    windows: Windows, mode: str, k: int = 10, seed: int = 0
) -> list[tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """(train index, validation index) per fold, splitting patients or runs (see the module doc)."""
    if mode not in CV_MODES:
        raise InvalidValueError(
            f"invalid value for 'cv': {mode!r} (allowed: {', '.join(CV_MODES)})",
            field="cv",
            value=repr(mode),
            allowed=", ".join(CV_MODES),
        )
    groups = windows.patient_id if mode == "patient" else windows.run_id
    unique = np.unique(groups)
    if not (isinstance(k, int) and 2 <= k <= unique.size):
        raise InvalidValueError(
            f"invalid value for 'folds': {k!r} (allowed: 2 <= folds <= {unique.size}, the number of "
            f"{'patients' if mode == 'patient' else 'runs'})",
            field="folds",
            value=repr(k),
            allowed=f"2..{unique.size}",
        )
    shuffled = np.random.default_rng(seed).permutation(unique)
    out = []
    for part in np.array_split(shuffled, k):
        val = np.isin(groups, part)
        out.append((np.flatnonzero(~val).astype(np.int64), np.flatnonzero(val).astype(np.int64)))
    return out


@dataclass
class CvResult:
    """Out-of-fold predictions and Table III metrics of one cross-validation."""

    mode: str
    folds: int
    fold_of: NDArray[np.int64]  # fold index of each window (where it was validated)
    predicted: NDArray[np.float64]  # out-of-fold estimate of each window, mmHg
    measured: NDArray[np.float32]
    fold_metrics: list[dict[str, float]]
    fold_seconds: list[float]
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: The 1-based number of each fold of `fold_metrics` (empty: 1, 2, ... in order).
    fold_numbers: list[int] = dataclasses.field(default_factory=list)

    def numbers(self) -> list[int]:
        """The 1-based fold number of each entry of `fold_metrics`."""
        return self.fold_numbers or list(range(1, len(self.fold_metrics) + 1))

    def table(self) -> Any:
        return table({str(n): m for n, m in zip(self.numbers(), self.fold_metrics, strict=True)})

    def average(self) -> dict[str, float]:
        keys = self.fold_metrics[0].keys()
        return {k: float(np.mean([m[k] for m in self.fold_metrics])) for k in keys}

    def pooled(self) -> dict[str, float]:
        done = self.fold_of >= 0
        return agreement(self.predicted[done], self.measured[done])

    def to_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "folds": self.folds,
            "fold_metrics": self.fold_metrics,
            "fold_seconds": self.fold_seconds,
            "fold_numbers": self.numbers(),
            "average": self.average(),
            "pooled": self.pooled(),
            "config": self.config,
        }


def cross_validate(
    windows: Windows,
    mode: str = "patient",
    folds: int = 10,
    model_config: CnnConfig | None = None,
    config: TrainConfig | None = None,
    *,
    progress: bool = False,
    on_fold: Callable[[int, dict[str, float], float], None] | None = None,
    max_folds: int | None = None,
    resume_dir: str | Path | None = None,
    workers: int = 1,
    only_folds: Sequence[int] | None = None,
) -> CvResult:
    """k-fold cross-validation; `max_folds` stops after that many folds (for quick looks).

    `only_folds` (1-based fold numbers, instead of `max_folds`) trains just those folds of the same
    split, e.g. to share one CV between machines: runs with disjoint fold sets into copies of one
    `resume_dir`, whose fold files then merge into a directory from which a run of all folds loads
    every fold and trains none. `fold_numbers` of the result says which folds its metrics are.

    With `resume_dir`, each finished fold's out-of-fold predictions (`fold_<i>.npz`) and its
    exported model (`fold_<i>.safetensors`, the format `lvadcore.export.save` writes, with the key in
    its train_info) are saved there, each written atomically, under a key of the settings, the data
    and the split; a rerun with the same key loads those folds instead of training them again, so an
    interrupted run resumes at the first unfinished fold. A fold saved under another key, or whose
    model file is missing or carries another key, is trained again. `fold_model_paths(resume_dir,
    folds)` lists the model files, e.g. for `lvadcore.export.save_ensemble`.

    With `workers` > 1, that many processes train folds at once, each with `config.threads` torch
    threads (see `fold_workers`). Each fold's weights depend on its own seed, data and thread count
    only, so the result is the same as training those folds one after another with that thread
    count. `on_fold` is then called as folds finish, which may be out of order."""
    cfg = config or TrainConfig()
    _check_workers(workers, 1)
    chosen = chosen_folds(folds, max_folds, only_folds)
    splits = make_folds(windows, mode, folds, cfg.seed)
    rdir = Path(resume_dir) if resume_dir is not None else None
    key = _cv_key(windows, mode, folds, model_config, cfg) if rdir is not None else ""
    if rdir is not None:
        rdir.mkdir(parents=True, exist_ok=True)
    fold_of = np.full(len(windows), -1, np.int64)
    predicted = np.full(len(windows), np.nan)
    metrics: list[dict[str, float]] = []
    seconds: list[float] = []
    todo = {i: splits[i] for i in chosen}
    outer = progress_bar(progress, len(todo), desc=f"{mode} folds")
    done: dict[int, tuple[NDArray[np.float64], float, dict[str, float]]] = {}

    def finish(i: int, est: NDArray[np.float64], secs: float, trained: bool) -> None:
        va = todo[i][1]
        if trained and rdir is not None:
            _save_fold(rdir, i, key, va, est, secs)
        m = agreement(est, windows.y[va])
        done[i] = (est, secs, m)
        if on_fold is not None:
            on_fold(i, m, secs)
        if outer is not None:
            outer.update(1)
            outer.set_postfix(rmse=f"{m['rmse']:.3f}", r=f"{m['r']:.3f}")

    pending = []
    for i, (_, va) in todo.items():
        saved = _load_fold(rdir, i, key, va) if rdir is not None else None
        if saved is not None:
            finish(i, *saved, trained=False)
        else:
            pending.append(i)
    try:
        if workers > 1 and len(pending) > 1:
            _train_folds_parallel(
                windows, todo, pending, model_config, cfg, workers, finish, rdir, key, folds=folds
            )
        else:
            for i in pending:
                tr, va = todo[i]
                res = fit(
                    windows.x[tr], windows.y[tr], model_config, cfg, progress=progress, desc=f"fold {i + 1}"
                )
                est = _predict_fold(
                    res.model, windows.x[va], _recorded_save(_fold_model(rdir, i, key, folds), res)
                )
                finish(i, est, res.seconds, trained=True)
    finally:
        if outer is not None:
            outer.close()
    for i, (_, va) in todo.items():
        est, secs, m = done[i]
        predicted[va], fold_of[va] = est, i
        metrics.append(m)
        seconds.append(secs)
    return CvResult(
        mode=mode,
        folds=folds,
        fold_of=fold_of,
        predicted=predicted,
        measured=windows.y,
        fold_metrics=metrics,
        fold_seconds=seconds,
        config={"train": dataclasses.asdict(cfg), "model": (model_config or CnnConfig()).to_dict()},
        fold_numbers=[i + 1 for i in chosen],
    )


def chosen_folds(folds: int, max_folds: int | None, only_folds: Sequence[int] | None) -> list[int]:
    """The 0-based indices of the folds a `cross_validate` call trains, in order; an
    `InvalidValueError` for an `only_folds` out of 1-`folds`, repeated, empty or given with
    `max_folds`."""
    if only_folds is None:
        return list(range(min(max_folds or folds, folds)))
    allowed = f"distinct integers 1-{folds}, without max_folds"
    if (
        max_folds is not None
        or not only_folds
        or any(
            isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= folds
            for n in only_folds
        )
        or len(set(only_folds)) != len(only_folds)
    ):
        raise InvalidValueError(
            f"invalid value for 'only_folds': {list(only_folds)!r} (allowed: {allowed})",
            field="only_folds",
            value=repr(list(only_folds)),
            allowed=allowed,
        )
    return sorted(int(n) - 1 for n in only_folds)


def _check_workers(value: object, lo: int) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= lo):
        zero = ", 0 = one per core" if lo == 0 else ""
        raise InvalidValueError(
            f"invalid value for 'workers': {value!r} (allowed: an integer >= {lo}{zero})",
            field="workers",
            value=repr(value),
            allowed=f"integer >= {lo}",
        )


def fold_workers(requested: int, folds: int, threads: int) -> tuple[int, int]:
    """(processes, torch threads each) for training `folds` folds on `threads` cores.

    `requested` 0 means one process per core, at most one per fold. Small convolutions do not keep
    two threads of one process busy: on this project's 2-core CPU, two 1-thread processes trained
    1.27x more iterations per second than one 2-thread process (bf16, batch 1102, 224k windows of
    the paper's set: 317-332 ms per iteration in each process against 204 ms; see
    `benchmarks/train.py --workers 2`)."""
    _check_workers(requested, 0)
    n = max(1, min(requested or threads, folds))
    return n, max(1, threads // n)


@contextlib.contextmanager
def _mapped_windows(x: NDArray[np.float32], prefix: str) -> Iterator[str]:
    """`x` saved once as a temporary .npy file, for worker processes to memory-map (no copy per
    task); the file is removed on leaving, an interruption included."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        xpath = Path(tmp) / "x.npy"
        np.save(xpath, np.ascontiguousarray(x, dtype=np.float32))
        yield str(xpath)


def _train_folds_parallel(
    windows: Windows,
    todo: dict[int, tuple[NDArray[np.int64], NDArray[np.int64]]],
    pending: list[int],
    model_config: CnnConfig | None,
    cfg: TrainConfig,
    workers: int,
    finish: Callable[[int, NDArray[np.float64], float, bool], None],
    rdir: Path | None = None,
    key: str = "",
    *,
    folds: int,
) -> None:
    """Train the `pending` folds (of `folds`) in `workers` spawned processes; the windows reach them as one
    memory-mapped .npy file (no copy per task). A fold that fails stops the run after the folds
    already running have finished and been saved. An interruption of this process (Ctrl-C, or
    SIGTERM under the CLI, see `cli.exit_on_sigterm`) terminates the workers at once and removes the
    temporary file; a worker whose parent dies by any means (SIGKILL too) exits within a second
    (`lvadcore.workers`) instead of training on unseen."""
    from concurrent.futures import FIRST_COMPLETED, Future, wait

    with _mapped_windows(windows.x, "lvadcore-cv-") as xpath:
        with lvadcore.workers.pool(workers) as pool:
            futures: dict[Future[tuple[NDArray[np.float64], float]], int] = {
                pool.submit(
                    _fold_task,
                    xpath,
                    np.asarray(windows.y),
                    todo[i][0],
                    todo[i][1],
                    model_config,
                    cfg,
                    _fold_model(rdir, i, key, folds),
                ): i
                for i in pending
            }
            error: BaseException | None = None
            try:
                while futures:
                    finished, _ = wait(futures, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        i = futures.pop(fut)
                        try:
                            est, secs = fut.result()
                        except BaseException as exc:  # re-raised below, after the running folds end
                            if error is None:
                                error = exc
                                for other in futures:
                                    other.cancel()
                            continue
                        finish(i, est, secs, True)
            except (KeyboardInterrupt, SystemExit):  # interrupted: stop the workers now
                lvadcore.workers.stop(pool)
                raise
            if error is not None:
                raise error


def _fold_task(
    xpath: str,
    y: NDArray[np.float32],
    tr: NDArray[np.int64],
    va: NDArray[np.int64],
    model_config: CnnConfig | None,
    cfg: TrainConfig,
    save: tuple[Path, dict[str, Any]] | None = None,
) -> tuple[NDArray[np.float64], float]:
    """One fold in a worker process: fit on `tr`, predict `va` (the same as the serial loop)."""
    x = np.load(xpath, mmap_mode="r")
    res = fit(np.asarray(x[tr]), y[tr], model_config, cfg)
    return _predict_fold(res.model, np.asarray(x[va]), _recorded_save(save, res)), res.seconds


def _fold_model(rdir: Path | None, i: int, key: str, folds: int) -> tuple[Path, dict[str, Any]] | None:
    """Where fold i's model is exported and the train_info it carries (None: not kept)."""
    if rdir is None:
        return None
    return _fold_model_path(rdir, i), {"cv_key": key, "fold": i + 1, "folds": folds}


def _recorded_save(
    save: tuple[Path, dict[str, Any]] | None, res: FitResult
) -> tuple[Path, dict[str, Any]] | None:
    return None if save is None else (save[0], recorded(save[1], res))


def _predict_fold(
    model: PreloadCnn, x: NDArray[np.float32], save: tuple[Path, dict[str, Any]] | None
) -> NDArray[np.float64]:
    """The validation windows' estimates by the Rust engine, from the model exported to `save`
    when given (a temporary file otherwise, as `predict(engine="rust")`)."""
    if save is None:
        return predict(model, x, engine="rust")
    model.eval()
    return _exported_estimates(model, x, save[0], save[1])


def _exported_estimates(
    model: PreloadCnn, x: NDArray[np.float32], path: Path, train_info: dict[str, Any] | None = None
) -> NDArray[np.float64]:
    """Export the (eval-mode) `model` to `path` and estimate `x` with the Rust engine of that file."""
    from lvadcore import export

    export.save(model, path, train_info=train_info)
    cnn = export.load_rust(path)
    return np.asarray(cnn.predict(np.ascontiguousarray(x, dtype=np.float32)), dtype=np.float64)


def fold_model_paths(resume_dir: str | Path, folds: int) -> list[Path]:
    """The model files a `cross_validate(..., resume_dir=...)` of `folds` folds left, in fold order;
    a `FormatError` names the first fold whose file is missing."""
    paths = [_fold_model_path(Path(resume_dir), i) for i in range(folds)]
    for p in paths:
        if not p.is_file():
            raise FormatError(
                f"invalid value for 'folds': {p} is missing (allowed: a directory where "
                f"cross_validate saved all {folds} fold models)",
                field="folds",
                value=str(p),
                allowed=f"{folds} fold models",
            )
    return paths


#: TrainConfig fields added after resumable CV runs were first written; left out of the key at 0/False.
_LATER = ("dedupe", "ema", "offset_sd", "gain_sd", "noise_uniform", "weight_decay", "recalibrate_output")
#: The same for the final fits' keys (`_final_key`), first written later.
_SEED_LATER = ("offset_sd", "gain_sd", "noise_uniform", "weight_decay", "recalibrate_output")


def _train_settings(cfg: TrainConfig, later: tuple[str, ...]) -> dict[str, Any]:
    """`cfg` as a dict for a resume key, without the fields of `later` that are off (so keys written
    before those fields existed still match)."""
    return {k: v for k, v in dataclasses.asdict(cfg).items() if not (k in later and not v)}


def _cv_key(windows: Windows, mode: str, folds: int, model_config: CnnConfig | None, cfg: TrainConfig) -> str:
    """Digest of what a CV fold's result depends on: the settings, the windows and their labels."""
    settings = {
        "mode": mode,
        "folds": folds,
        # A setting added later is left out at its default, so earlier runs' folds still resume.
        "train": _train_settings(cfg, _LATER),
        "model": (model_config or CnnConfig()).to_dict(),
    }
    return _digest(settings, windows.x, windows.y, windows.run_id, windows.patient_id)


def _digest(settings: dict[str, Any], *arrays: NDArray[Any]) -> str:
    """BLAKE2b-128 of `settings` (sorted JSON) followed by the bytes of each array (the resume keys)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _fold_path(rdir: Path, i: int) -> Path:
    return rdir / f"fold_{i + 1}.npz"


def _fold_model_path(rdir: Path, i: int) -> Path:
    return rdir / f"fold_{i + 1}.safetensors"


def _save_fold(
    rdir: Path, i: int, key: str, va: NDArray[np.int64], est: NDArray[np.float64], secs: float
) -> None:
    from lvadcore.dataset import atomic_write

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, key=np.array(key), va=va, est=est, seconds=np.array(secs))

    atomic_write(_fold_path(rdir, i), write)


def _load_fold(
    rdir: Path, i: int, key: str, va: NDArray[np.int64]
) -> tuple[NDArray[np.float64], float] | None:
    """A saved fold's predictions and training time, or None when absent, unreadable or stale (its
    model file included)."""
    from lvadcore import export

    try:
        with np.load(_fold_path(rdir, i), allow_pickle=False) as z:
            if str(z["key"]) != key or not np.array_equal(z["va"], va):
                return None
            saved = np.asarray(z["est"], dtype=np.float64), float(z["seconds"])
        _, meta = export.read_safetensors(_fold_model_path(rdir, i))
        if json.loads(meta.get("train_info", "{}")).get("cv_key") != key:
            return None
        return saved
    except (OSError, ValueError, KeyError, LvadError):
        return None


def state_digest(model: PreloadCnn) -> str:
    """SHA-256 of every parameter and buffer (for determinism checks)."""
    h = hashlib.sha256()
    for name, t in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


__all__ = [
    "BF16_FLAGS",
    "CV_MODES",
    "ENGINES",
    "PRECISIONS",
    "CvResult",
    "FitResult",
    "SeedFit",
    "TrainConfig",
    "bf16_hardware",
    "check_teacher_weight",
    "chosen_folds",
    "cross_validate",
    "fit",
    "fit_seeds",
    "fold_model_paths",
    "fold_workers",
    "make_folds",
    "predict",
    "recalibrate_output",
    "recorded",
    "resolved_engine",
    "seed_model_path",
    "state_digest",
    "teacher_targets",
]
