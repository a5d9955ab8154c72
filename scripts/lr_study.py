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
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np

TRAIN_SAMPLE = 20_000


def _run(
    data: str, mode: str, fold: int, setting: str, precision: str, iterations: int, recalibrate: int
) -> dict[str, Any]:
    from lvadcore.metrics import agreement
    from lvadcore.train import TrainConfig, fit, make_folds, predict, recalibrate_batch_norm
    from lvadcore.windows import load_cohort

    schedule, lr, *its = setting.split(":")
    iterations = int(its[0]) if its else iterations
    windows = load_cohort(data)
    # One torch thread (fit sets it), so two settings train side by side.
    cfg = TrainConfig(
        threads=1, precision=precision, iterations=iterations, lr_schedule=schedule, lr=float(lr)
    )
    tr, va = make_folds(windows, mode, 10, cfg.seed)[fold - 1]
    res = fit(windows.x[tr], windows.y[tr], None, cfg)
    sample = np.random.default_rng(0).choice(tr, size=min(TRAIN_SAMPLE, len(tr)), replace=False)
    row: dict[str, Any] = {
        "setting": setting,
        "loss_last_50": float(np.mean(res.losses[-50:])),
        "seconds": res.seconds,
    }
    for tag in ("", "+recal") if recalibrate > 0 else ("",):
        if tag:
            recalibrate_batch_norm(res.model, windows.x[tr], recalibrate, cfg.batch_size, cfg.seed)
        val = agreement(predict(res.model, windows.x[va], engine="rust"), windows.y[va])
        train = agreement(predict(res.model, windows.x[sample], engine="rust"), windows.y[sample])
        row[f"val_rmse{tag}"], row[f"val_r{tag}"] = val["rmse"], val["r"]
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
    a = ap.parse_args()
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    args = [(a.data, a.mode, a.fold, s, a.precision, a.iterations, a.recalibrate) for s in a.settings]
    with ctx.Pool(a.workers) as pool:
        rows = pool.starmap(_run, args)
    print(f"{a.mode} fold {a.fold}, {a.precision}, {a.iterations} iterations unless the setting says")
    print(f"{'setting':<22}{'val RMSE':>10}{'val R':>8}{'val bias':>10}{'train RMSE':>12}{'loss':>9}{'s':>7}")
    for r in rows:
        for tag in ("", "+recal"):
            if f"val_rmse{tag}" in r:
                print(
                    f"{r['setting'] + tag:<22}{r[f'val_rmse{tag}']:>10.3f}{r[f'val_r{tag}']:>8.3f}"
                    f"{r[f'val_bias{tag}']:>10.3f}{r[f'train_rmse{tag}']:>12.3f}"
                    f"{r['loss_last_50']:>9.4f}{r['seconds']:>7.0f}"
                )
    print(f"total {time.perf_counter() - t0:.0f} s")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
