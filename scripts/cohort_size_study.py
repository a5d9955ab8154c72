"""Does the CNN's error on unseen patients fall with more training patients? Train the Fig. 3
network on one patient-grouped CV fold of a `lvadcore reproduce` run, with the fold's training
patients alone and with the first N patients of an extra training cohort added, and compare the
validation error on the fold's held-out patients (always the same windows) by protocol phase.

    python scripts/cohort_size_study.py DIR --extra DATA [--add 0 100 200] [--fold 1]
        [--iterations 1000] [--dedupe] [--seed 0] [--workers 2] [--json FILE]

DATA is a cohort made like the run's training set but from another seed, e.g.

    lvadcore cohort --patients 200 --seed 2 --speeds 2000,2600,3000,3400 --scenarios all \\
        --protocol training --out out/train-200-seed2 --disjoint-from DIR/train_data/data

Training is `lvadcore.train.fit` with the run's [network] and [training] settings, one torch thread
per variant (`--workers` variants at once); `--iterations` and `--dedupe` override the run's. The
held-out patients are those of the run's patient-grouped split (`make_folds(..., "patient", folds,
seed)`), so no validation patient is in any training set. The phases are scripts/cv_error_breakdown.py's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
from numpy.typing import NDArray

from lvadcore.metrics import agreement
from lvadcore.reproduce import network, train_config, window_settings
from lvadcore.reproduce_config import load
from lvadcore.windows import Windows, load_cohort

sys.path.insert(0, str(Path(__file__).resolve().parent))
# The sibling script, so that both split the protocol phases the same way.
from cv_error_breakdown import mask_agreement, phase_masks


def _check_extra(root: Path, extra: Path) -> None:
    """The extra cohort must share the run's protocol timeline, speeds and scenarios, and no patient."""
    main = json.loads((root / "train_data" / "data" / "manifest.json").read_text())["config"]
    other = json.loads((extra / "manifest.json").read_text())["config"]
    for key in ("protocol", "speeds_rpm", "scenarios", "interpretation", "parameter_table"):
        if main.get(key) != other.get(key):
            raise ValueError(f"{extra}: its manifest's {key!r} differs from the run's training set")
    for key in ("preset_values", "spread"):
        if main["cohort"].get(key) != other["cohort"].get(key):
            raise ValueError(f"{extra}: its cohort {key!r} differs from the run's training set")
    if main["cohort"].get("seed") == other["cohort"].get("seed"):
        raise ValueError(f"{extra}: the same cohort seed as the run's training set")


def split(
    root: Path, extra: Path, fold: int
) -> tuple[dict[str, Any], Windows, Windows, NDArray[np.int64], NDArray[np.int64]]:
    """The run's config, its windows, the extra windows, and the fold's (train, validation) index."""
    from lvadcore.train import make_folds

    cfg = load(root / "config.toml")
    ws = window_settings(cfg)
    w = load_cohort(root / "train_data" / "data", ws)
    ex = load_cohort(extra, ws)
    folds = make_folds(w, "patient", int(cfg["cv"]["folds"]), int(cfg["training"]["seed"]))
    tr, va = folds[fold - 1]
    return cfg, w, ex, tr, va


def _train(job: dict[str, Any]) -> dict[str, Any]:
    from lvadcore.train import fit, predict

    cfg, w, ex, tr, va = split(Path(job["dir"]), Path(job["extra"]), job["fold"])
    keep = np.isin(ex.patient_id, np.unique(ex.patient_id)[: job["add"]])
    x = np.concatenate([w.x[tr], ex.x[keep]])
    y = np.concatenate([w.y[tr], ex.y[keep]])
    tc = dataclasses.replace(
        train_config(cfg), threads=1, iterations=job["iterations"], dedupe=job["dedupe"], seed=job["seed"]
    )
    t0 = time.perf_counter()
    res = fit(x, y, network(cfg), tc)
    est = predict(res.model, w.x[va], engine="rust")
    rng = np.random.default_rng(0)
    sample = rng.choice(len(x), size=min(20_000, len(x)), replace=False)
    train_rmse = agreement(predict(res.model, x[sample], engine="rust"), y[sample])["rmse"]
    return {
        "add": job["add"],
        "train_windows": len(x),
        "train_patients": int(
            np.unique(w.patient_id[tr]).size + min(job["add"], np.unique(ex.patient_id).size)
        ),
        "predicted": est,
        "train_rmse": train_rmse,
        "seconds": time.perf_counter() - t0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", help="a `lvadcore reproduce` output directory with a finished train_data stage")
    ap.add_argument("--extra", required=True, type=Path, help="data directory of the extra training cohort")
    ap.add_argument("--add", type=int, nargs="+", default=[0, 100, 200], help="extra patients per variant")
    ap.add_argument(
        "--fold", type=int, default=1, help="held-out fold of the patient-grouped split (1-based)"
    )
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--dedupe", action="store_true", help="train on distinct windows (TrainConfig.dedupe)")
    ap.add_argument("--seed", type=int, default=0, help="seed of initialisation and batches")
    ap.add_argument("--workers", type=int, default=2, help="variants at once (0: in this process)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    if args.workers < 0 or args.iterations < 1 or min(args.add) < 0:
        ap.error("invalid value for '--workers', '--iterations' or '--add' (allowed: >= 0, >= 1, >= 0)")
    root = Path(args.dir)
    _check_extra(root, args.extra)
    t0 = time.perf_counter()
    cfg, w, ex, _, va = split(root, args.extra, args.fold)  # also builds the window caches once
    n_extra = int(np.unique(ex.patient_id).size)
    if max(args.add) > n_extra:
        ap.error(f"invalid value for '--add': {max(args.add)} (allowed: 0..{n_extra}, the extra patients)")
    print(
        f"fold {args.fold}: {int(np.unique(w.patient_id[va]).size)} held-out patients, {len(va)} windows; "
        f"{n_extra} extra patients, {len(ex)} windows; loaded in {time.perf_counter() - t0:.0f} s"
    )
    jobs = [
        {
            "dir": str(root),
            "extra": str(args.extra),
            "fold": args.fold,
            "add": n,
            "iterations": args.iterations,
            "dedupe": args.dedupe,
            "seed": args.seed,
        }
        for n in args.add
    ]
    if args.workers == 0:
        results = [_train(job) for job in jobs]
    else:
        with ProcessPoolExecutor(args.workers) as pool:
            results = list(pool.map(_train, jobs))
    y = w.y[va].astype(np.float64)
    masks = {"all": np.ones(len(va), bool), **phase_masks(w.t_peak[va], cfg["protocol"], 15.0)}
    masks["rising_svr scenario"] = masks["scenario"] & (w.scenario[va] == "rising_svr")
    doc: dict[str, Any] = {
        "dir": str(root),
        "extra": str(args.extra),
        "fold": args.fold,
        "iterations": args.iterations,
        "dedupe": args.dedupe,
        "seed": args.seed,
        "variants": [],
    }
    print(
        f"held-out RMSE (mmHg), R in brackets; {args.iterations} iterations, seed {args.seed}, "
        f"dedupe {args.dedupe}"
    )
    print(
        f"{'patients':>8s} {'windows':>8s} " + " ".join(f"{k:>21s}" for k in masks) + "  train RMSE  seconds"
    )
    for r in results:
        est = r["predicted"].astype(np.float64)
        row = mask_agreement(est, y, masks)
        doc["variants"].append({k: v for k, v in r.items() if k != "predicted"} | {"validation": row})
        cells = " ".join(f"{row[k]['rmse']:12.2f} ({row[k]['r']:.3f})" for k in masks)
        print(
            f"{r['train_patients']:8d} {r['train_windows']:8d} {cells}"
            f"  {r['train_rmse']:10.2f}  {r['seconds']:7.0f}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
