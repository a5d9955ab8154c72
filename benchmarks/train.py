"""Benchmark: CNN training cost per Adam iteration (the paper's batch of 1102) and per epoch of the
paper's training set, and inference per window (numpy reference, Rust when built). Prints figures
only; never asserts on time.

The iteration is `train.fit`'s step (deterministic algorithms, the default `TrainConfig` engine and
precision unless --engine/--precision say otherwise; a compiled engine's one-off compile is timed
separately). --compare also times, interleaved in this process (so a shared machine's load falls on
all alike), the earlier eager fp32 step with deterministic mode's NaN fill of new tensors, the eager
and compiled engines in fp32 and bf16, and prints each median as a ratio to the earlier step.

An epoch is one pass over the windows of a CV fold's training part of the 2400-run set: windows per
run are counted on the nominal patient's training-protocol runs at the paper's four speeds, times
2400 runs x (folds - 1) / folds, divided by the batch size.

--workers N also runs N spawned processes of one torch thread each at once (as `cross_validate`
does with workers), times the same step in each, and prints the iterations per second of all of
them together beside this process's (which runs alone, with --threads threads).

    python benchmarks/train.py [--threads 2] [--iterations 5] [--compare] [--workers N] [--json FILE|-]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
from bench_json import emit

#: --compare variants: (name, engine, precision, NaN fill of new tensors); the first is the baseline.
VARIANTS = (
    ("earlier eager fp32 (NaN fill)", "eager", "fp32", True),
    ("eager fp32", "eager", "fp32", False),
    ("eager bf16", "eager", "bf16", False),
    ("compiled fp32", "compiled", "fp32", False),
    ("compiled bf16", "compiled", "bf16", False),
)

FULL_RUNS = 2400
FOLDS = 10
SPEEDS = (2000.0, 2600.0, 3000.0, 3400.0)


def windows_per_run() -> float:
    """Mean number of CNN windows of a 120 s training-protocol run (nominal patient, paper speeds)."""
    from lvadcore import _core, windows
    from lvadcore.protocol import Protocol

    proto = Protocol()
    params = list(_core.preset_values("default"))
    counts = []
    for rpm in SPEEDS:
        out = _core.run_job(proto.program_job(params, rpm, [], []))  # type: ignore[arg-type]
        w = windows.from_sim_output(out, run_id=0, patient_id=0, scenario="none", speed=rpm)
        counts.append(len(w.y))
    return float(np.mean(counts))


def make_step(engine: str, precision: str, batch: int, seed: int = 0) -> Any:
    """One `fit` iteration (zero_grad, gather, forward, MSE, backward, Adam step) on random windows."""
    import torch

    from lvadcore import train
    from lvadcore.model import PreloadCnn

    torch.manual_seed(seed)
    model = PreloadCnn()
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(seed)
    xs = torch.randn(4 * batch, 600, generator=gen) + 4.0
    ys = torch.randn(4 * batch, generator=gen)
    forward = model.forward_normalised
    if engine == "compiled":
        compiled = train._compiled_forward(precision)
        forward = lambda xb: compiled(model, xb)  # noqa: E731
    state = {"it": 0}

    def step() -> float:
        idx = torch.randperm(len(xs), generator=gen)[:batch]
        opt.zero_grad(set_to_none=True)
        xb = xs[idx]
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            out = forward(xb)
        loss = torch.nn.functional.mse_loss(out.float(), ys[idx])
        loss.backward()
        opt.step()
        state["it"] += 1
        return float(loss.detach())

    return step


def worker_median(job: tuple[str, str, int, int]) -> float:
    """In a spawned process: the median step time (s) with one torch thread."""
    engine, precision, batch, iterations = job
    from lvadcore import train

    train._deterministic(train.TrainConfig(threads=1))
    step = make_step(engine, precision, batch)
    step()
    step()
    return statistics.median(timed(step) for _ in range(iterations))


def timed(step: Any) -> float:
    t0 = time.perf_counter()
    step()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=5, help="timed iterations (after one warm-up)")
    ap.add_argument("--batch-size", type=int, default=1102)
    ap.add_argument(
        "--engine", default=None, help="TrainConfig.engine (default: what fit uses for 1000 iterations)"
    )
    ap.add_argument("--precision", default=None, help="TrainConfig.precision (default: TrainConfig's)")
    ap.add_argument("--compare", action="store_true", help="also time the variants side by side (ratios)")
    ap.add_argument(
        "--workers", type=int, default=0, metavar="N", help="also time N 1-thread processes at once (0: off)"
    )
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON ('-': stdout, no table)")
    args = ap.parse_args()
    import torch

    from lvadcore import _core, export, train

    # The precision first ("auto" resolves here), then the engine fit would pick for it.
    base = train.TrainConfig(
        threads=args.threads,
        batch_size=args.batch_size,
        **({"precision": args.precision} if args.precision else {}),
    )
    cfg = train.TrainConfig(
        threads=args.threads,
        batch_size=args.batch_size,
        engine=args.engine or train.resolved_engine(base, 10**9),
        precision=base.precision,
    )
    train._deterministic(cfg)
    fill = torch.utils.deterministic  # type: ignore[attr-defined]
    step = make_step(cfg.engine, cfg.precision, args.batch_size)
    first_s = timed(step)  # includes a compiled engine's compile (or its cache look-up)
    timed(step)
    times = [timed(step) for _ in range(args.iterations)]
    it = statistics.median(times)
    compare: list[dict[str, Any]] = []
    if args.compare:
        steps = []
        for _name, engine, precision, nan_fill in VARIANTS:
            fill.fill_uninitialized_memory = nan_fill
            s = make_step(engine, precision, args.batch_size)
            s()
            s()
            steps.append(s)
        per: list[list[float]] = [[] for _ in VARIANTS]
        for _ in range(args.iterations):
            for i, s in enumerate(steps):
                fill.fill_uninitialized_memory = VARIANTS[i][3]
                per[i].append(timed(s))
        fill.fill_uninitialized_memory = False
        ref = statistics.median(per[0])
        for (name, engine, precision, nan_fill), ts in zip(VARIANTS, per, strict=True):
            med = statistics.median(ts)
            compare.append(
                {
                    "variant": name,
                    "engine": engine,
                    "precision": precision,
                    "nan_fill": nan_fill,
                    "median_s": med,
                    "min_s": min(ts),
                    "max_s": max(ts),
                    "ratio": med / ref,
                }
            )
    workers: dict[str, Any] | None = None
    if args.workers > 0:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        job = (cfg.engine, cfg.precision, args.batch_size, args.iterations)
        with ctx.Pool(args.workers) as pool:
            meds = pool.map(worker_median, [job] * args.workers)
        per = statistics.median(meds)
        workers = {
            "processes": args.workers,
            "median_s_each": per,
            "effective_s_per_iteration": per / args.workers,
            "speedup_vs_this_process": it / (per / args.workers),
        }
    wpr = windows_per_run()
    it_per_epoch = wpr * FULL_RUNS * (FOLDS - 1) / FOLDS / args.batch_size
    windows = np.random.default_rng(0).normal(4.0, 1.0, size=(1000, 600))
    path = export.DEFAULT_MODEL
    cnn = export.load_numpy(path)
    t0 = time.perf_counter()
    cnn.predict(windows)
    numpy_us = (time.perf_counter() - t0) / 1000 * 1e6
    rust_us = None
    if hasattr(_core, "CnnModel"):
        rust = _core.CnnModel(str(path))
        rust.predict(windows[:10])
        t0 = time.perf_counter()
        rust.predict(windows)
        rust_us = (time.perf_counter() - t0) / 1000 * 1e6
    out = {
        "torch": torch.__version__,
        "threads": args.threads,
        "batch_size": args.batch_size,
        "engine": cfg.engine,
        "precision": cfg.precision,
        "first_iteration_s": first_s,
        "iterations": args.iterations,
        "median_s": it,
        "min_s": min(times),
        "max_s": max(times),
        "windows_per_run": wpr,
        "iterations_per_epoch": it_per_epoch,
        "epoch_s": it * it_per_epoch,
        "epoch_min_s": min(times) * it_per_epoch,
        "epoch_max_s": max(times) * it_per_epoch,
        "numpy_us_per_window": numpy_us,
        "rust_us_per_window": rust_us,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "load": os.getloadavg()[0],
        "compare": compare,
        "workers": workers,
    }
    if emit(args.json, out):
        return
    print(f"torch {out['torch']}, {args.threads} threads, {out['machine']}, load {out['load']:.1f}")
    print(f"engine {cfg.engine}, precision {cfg.precision}: first iteration {first_s:.1f} s (compile)")
    print(
        f"Adam iteration, batch {args.batch_size}: median {it * 1e3:.0f} ms (min {min(times) * 1e3:.0f}, max "
        f"{max(times) * 1e3:.0f}) -> 1000 iterations {it * 1000 / 60:.1f} min per fold"
    )
    print(
        f"epoch of the paper's set ({wpr:.0f} windows/run x {FULL_RUNS} runs x {FOLDS - 1}/{FOLDS} = "
        f"{it_per_epoch:.0f} iterations): {out['epoch_s']:.0f} s"
    )
    if compare:
        print(f"side by side, {args.iterations} interleaved repeats (ratio: median / the first's median):")
        for c in compare:
            print(f"  {c['variant']:<30} {c['median_s'] * 1e3:6.0f} ms  ratio {c['ratio']:.2f}")
    if workers is not None:
        print(
            f"{workers['processes']} processes x 1 thread at once: "
            f"{workers['median_s_each'] * 1e3:.0f} ms per iteration in each -> "
            f"{workers['effective_s_per_iteration'] * 1e3:.0f} ms per iteration together, "
            f"{workers['speedup_vs_this_process']:.2f}x this process's {args.threads}-thread rate"
        )
    print(f"numpy reference: {numpy_us:.0f} us per window (batched 1000)")
    if rust_us is not None:
        print(f"Rust _core.CnnModel: {rust_us:.1f} us per window")


if __name__ == "__main__":
    main()
