"""Learning-rate study: one cross-validation fold trained with several learning-rate settings.

The paper fixes Adam, batch size 1102 and 1000 iterations but states no learning-rate schedule
(MATLAB's default is a constant 1e-3). This script trains the same fold (same split, seed, batches
and initialisation) under each setting given, two processes at a time with one torch thread each,
and prints the validation metrics and the fit to a sample of the training windows, so that
under-fitting (training RMSE close to validation RMSE) can be told from over-fitting.

    python scripts/lr_study.py --data out/full4/train_data/data --mode random --fold 1 \
        --settings constant:1e-3 cosine:1e-3 cosine:3e-3 --precision bf16

Each setting is SCHEDULE:LR or SCHEDULE:LR:ITERATIONS, SCHEDULE one of `TrainConfig.lr_schedule`'s
choices; ITERATIONS overrides --iterations for that setting (the schedule spans its own iterations),
so longer training can be compared on the same fold:

    python scripts/lr_study.py --data out/full9/train_data/data --mode patient --fold 1 \
        --settings cosine:3e-3:2000 --precision bf16

A setting may end in `/KEY=VALUE` overrides of the network or the training, e.g.
`cosine:3e-3:4000/batch=276/dropout=0`:

  batch=N      batch size (the paper's 1102)
  dropout=P    dropout after the first fully connected layer (the paper's 0.2)
  width=F      every convolution's filter count times F, rounded (the paper's 1)
  fc=A-B       fully connected widths (the paper's 100-20)
  seed=S       seed of initialisation and batches (0)
  precision=P  fp32 or bf16 (--precision)
  dedupe=1     train on distinct windows only (`TrainConfig.dedupe`; 0, the default: every window)
  ema=D        return the moving average of the weights, decay D (`TrainConfig.ema`), with the
               batch-norm statistics re-estimated over 50 training batches

With `--config DIR/config.toml` of the `lvadcore reproduce` run the data came from, the validation
RMSE is also split by protocol phase as scripts/cv_error_breakdown.py does (steady: from 15 s after
pump start to the scenario; scenario: from the scenario's start on).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lvadcore.errors import LvadError

# The sibling scripts (cv_error_breakdown's phase split), also in the spawned workers.
sys.path.insert(0, str(Path(__file__).resolve().parent))

TRAIN_SAMPLE = 20_000


OVERRIDES = ("batch", "dropout", "width", "fc", "seed", "precision", "dedupe", "ema")


def parse_setting(setting: str, precision: str, iterations: int) -> tuple[Any, Any]:
    """(CnnConfig, TrainConfig) of one setting (see the module doc); one torch thread, so that two
    settings train side by side."""
    from lvadcore.model import CnnConfig
    from lvadcore.train import TrainConfig

    head, *pairs = setting.split("/")
    schedule, lr, *its = head.split(":")
    opts = dict(p.split("=", 1) for p in pairs)
    unknown = sorted(set(opts) - set(OVERRIDES))
    if unknown:
        raise ValueError(
            f"setting {setting!r}: unknown override {unknown[0]!r} (allowed: {', '.join(OVERRIDES)})"
        )
    net = CnnConfig().widened(float(opts.get("width", 1.0)))
    fc = tuple(int(v) for v in opts["fc"].split("-")) if "fc" in opts else net.fc
    net = dataclasses.replace(net, fc=fc, dropout=float(opts.get("dropout", net.dropout)))
    ema = float(opts.get("ema", 0.0))
    cfg = TrainConfig(
        threads=1,
        precision=opts.get("precision", precision),
        iterations=int(its[0]) if its else iterations,
        lr_schedule=schedule,
        lr=float(lr),
        batch_size=int(opts.get("batch", TrainConfig.batch_size)),
        seed=int(opts.get("seed", 0)),
        dedupe=bool(int(opts.get("dedupe", 0))),
        ema=ema,
        bn_recalibrate=50 if ema > 0 else 0,
    )
    return net, cfg


def _run(
    data: str,
    mode: str,
    fold: int,
    setting: str,
    precision: str,
    iterations: int,
    recalibrate: int,
    config: str | None,
) -> dict[str, Any]:
    from lvadcore.metrics import agreement
    from lvadcore.train import fit, make_folds, predict, recalibrate_batch_norm
    from lvadcore.windows import load_cohort

    net, cfg = parse_setting(setting, precision, iterations)
    windows = load_cohort(data)
    # The split's seed stays 0 whatever the setting's seed, so every setting sees the same fold.
    tr, va = make_folds(windows, mode, 10, 0)[fold - 1]
    res = fit(windows.x[tr], windows.y[tr], net, cfg)
    phases: dict[str, NDArray[np.bool_]] = {}
    if config is not None:
        from cv_error_breakdown import mask_agreement, phase_masks

        from lvadcore.reproduce_config import load

        phases = phase_masks(windows.t_peak[va], load(Path(config))["protocol"], 15.0)
    sample = np.random.default_rng(0).choice(tr, size=min(TRAIN_SAMPLE, len(tr)), replace=False)
    row: dict[str, Any] = {
        "setting": setting,
        "loss_last_50": float(np.mean(res.losses[-50:])),
        "seconds": res.seconds,
    }
    for tag in ("", "+recal") if recalibrate > 0 else ("",):
        if tag:
            recalibrate_batch_norm(res.model, windows.x[tr], recalibrate, cfg.batch_size, cfg.seed)
        est = predict(res.model, windows.x[va], engine="rust")
        val = agreement(est, windows.y[va])
        train = agreement(predict(res.model, windows.x[sample], engine="rust"), windows.y[sample])
        row[f"val_rmse{tag}"], row[f"val_r{tag}"] = val["rmse"], val["r"]
        if phases:
            by_phase = mask_agreement(est, windows.y[va].astype(np.float64), phases)
            for name in ("steady", "scenario"):
                row[f"{name}_rmse{tag}"] = by_phase[name]["rmse"]
        row[f"val_bias{tag}"], row[f"train_rmse{tag}"] = val["bias"], train["rmse"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="cohort directory (lvadcore cohort --out DIR)/data")
    ap.add_argument("--mode", choices=("random", "patient"), default="random")
    ap.add_argument("--fold", type=int, default=1, help="fold number, 1-10")
    ap.add_argument("--settings", nargs="+", required=True, help="SCHEDULE:LR[:ITERATIONS], e.g. cosine:3e-3")
    ap.add_argument("--precision", choices=("fp32", "bf16"), default="bf16")
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--recalibrate",
        type=int,
        default=0,
        help="also report each model after batch-norm recalibration over N batches",
    )
    ap.add_argument("--json", type=Path, help="also write the rows to this file")
    ap.add_argument(
        "--config", type=Path, help="the run's config.toml: also split the validation RMSE by phase"
    )
    a = ap.parse_args()
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    for s in a.settings:
        try:
            parse_setting(s, a.precision, a.iterations)
        except (ValueError, LvadError) as e:
            ap.error(f"invalid value for '--settings': {e}")
    conf = str(a.config) if a.config is not None else None
    args = [(a.data, a.mode, a.fold, s, a.precision, a.iterations, a.recalibrate, conf) for s in a.settings]
    with ctx.Pool(a.workers) as pool:
        rows = pool.starmap(_run, args)
    print(f"{a.mode} fold {a.fold}, {a.precision}, {a.iterations} iterations unless the setting says")
    w = max(22, *(len(s) + 7 for s in a.settings))
    print(
        f"{'setting':<{w}}{'val RMSE':>10}{'val R':>8}{'val bias':>10}{'train RMSE':>12}"
        f"{'steady':>8}{'scenario':>10}{'loss':>9}{'s':>7}"
    )
    for r in rows:
        for tag in ("", "+recal"):
            if f"val_rmse{tag}" in r:
                print(
                    f"{r['setting'] + tag:<{w}}{r[f'val_rmse{tag}']:>10.3f}{r[f'val_r{tag}']:>8.3f}"
                    f"{r[f'val_bias{tag}']:>10.3f}{r[f'train_rmse{tag}']:>12.3f}"
                    f"{r.get(f'steady_rmse{tag}', float('nan')):>8.3f}"
                    f"{r.get(f'scenario_rmse{tag}', float('nan')):>10.3f}"
                    f"{r['loss_last_50']:>9.4f}{r['seconds']:>7.0f}"
                )
    print(f"total {time.perf_counter() - t0:.0f} s")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
