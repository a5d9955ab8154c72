"""What output recalibration (`TrainConfig.recalibrate_output`) does to a finished cross-validation,
without training again: for every fold that `lvadcore train --resume` (or `--ensemble`) kept in
DIR/folds, the fold's network estimates its own training windows (the distinct windows of every
other fold, as its fit saw them), the labels are regressed on those estimates (`fit_affine`), and
the map is applied to the fold's saved out-of-fold estimates. Recalibration leaves the weights as
they are, so this is the CV that training with `--recalibrate-output` would give (up to the
1e-4 mmHg between torch and the Rust engine).

    python scripts/cv_recalibration.py --data DIR [DIR ...] --cv-dir OUT [--all-windows] [--json FILE]
                                       [--ensemble-out FILE]

OUT is the `--out` of the `lvadcore train` run, `--data` its cohorts (the same order); for a
`lvadcore reproduce` run DIR, `--cv-dir DIR/cv --data DIR/train_data/data`. Prints per
fold the slope and intercept and the fold's RMSE and R before and after, and the fold averages.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from lvadcore.commands._common import cohort_seeds
from lvadcore.errors import InvalidValueError
from lvadcore.export import load_rust, save_ensemble
from lvadcore.metrics import agreement
from lvadcore.recalibration import Recalibration, check_out, check_slope, fit_affine, recalibrate
from lvadcore.windows import Windows, distinct_rows, load_cohorts


def fold_rows(folds_dir: Path, n: int) -> list[tuple[int, dict[str, Any]]]:
    """(fold number, its saved validation indices and estimates) of every fold kept in `folds_dir`
    whose model file is there too, in fold order."""
    found = []
    for npz in sorted(folds_dir.glob("fold_*.npz"), key=lambda p: int(p.stem.split("_")[1])):
        number = int(npz.stem.split("_")[1])
        model = folds_dir / f"fold_{number}.safetensors"
        if not model.is_file():
            continue
        with np.load(npz, allow_pickle=False) as z:
            va, est = np.asarray(z["va"], np.int64), np.asarray(z["est"], np.float64)
        if va.size and (va.min() < 0 or va.max() >= n):
            raise SystemExit(f"{npz}: validation indices outside the {n} windows of --data")
        found.append((number, {"va": va, "est": est, "model": model}))
    return found


def recalibrated_folds(
    w: Windows, folds_dir: Path, distinct: bool = True, write_dir: Path | None = None
) -> list[dict[str, Any]]:
    """Per kept fold: the map fitted on its training windows (the distinct ones, as a CV with
    `dedupe` trained on; every one with `distinct` False), and its out-of-fold agreement and
    estimates before and after the map (a fold whose slope `recalibrate` would refuse is kept as
    trained, "skipped", as in training). With `write_dir`, each fold's recalibrated file is written
    there (`fold_<i>.safetensors`, `lvadcore.recalibration.recalibrate`), its path under "path"."""
    rows = []
    for number, f in fold_rows(folds_dir, len(w)):
        train = np.ones(len(w), bool)
        train[f["va"]] = False
        tr = np.flatnonzero(train)
        keep = tr[distinct_rows(w.x[tr], w.y[tr])] if distinct else tr
        path = None if write_dir is None else write_dir / f"fold_{number}.safetensors"
        try:
            if path is not None:
                fit = recalibrate(f["model"], w.x[keep], w.y[keep], path)
            else:
                fit = fit_affine(load_rust(f["model"]).predict(w.x[keep]), w.y[keep])
                check_slope(fit)
            skipped = False
        except InvalidValueError as e:
            if e.field != "slope":
                raise
            # The slope refused, as training's `lvadcore.train._recalibrate_or_keep` refuses it: the
            # fold's network as trained (the identity map), its file copied unchanged.
            skipped = True
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(f["model"], path)
            kept = agreement(load_rust(f["model"]).predict(w.x[keep]), w.y[keep])
            fit = Recalibration(0.0, 1.0, len(keep), kept, kept, [])
        y, est = w.y[f["va"]], fit.apply(f["est"])
        rows.append(
            {
                "fold": number,
                "skipped": skipped,
                "intercept": fit.intercept,
                "slope": fit.slope,
                "training": {"before": fit.before, "after": fit.after},
                "before": agreement(f["est"], y),
                "after": agreement(est, y),
                "va": f["va"],
                "estimate": est,
                "path": path,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, nargs="+", metavar="DIR")
    ap.add_argument("--cv-dir", required=True, metavar="OUT", help="the lvadcore train --out with folds/")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    ap.add_argument("--all-windows", action="store_true", help="for a CV trained with --no-dedupe")
    ap.add_argument(
        "--ensemble-out",
        metavar="FILE",
        help="also write the mean of the recalibrated fold networks as one file (like --ensemble's), "
        "for lvadcore evaluate",
    )
    args = ap.parse_args(argv)
    folds_dir = Path(args.cv_dir) / "folds"
    if args.ensemble_out:
        check_out(args.ensemble_out)
        with tempfile.TemporaryDirectory(prefix="lvadcore-recal-") as tmp:
            rows = recalibrated_folds(load_cohorts(args.data), folds_dir, not args.all_windows, Path(tmp))
            if rows:
                info = {"data": args.data, "cohort_seeds": cohort_seeds(args.data)}
                save_ensemble([r["path"] for r in rows], args.ensemble_out, train_info=info)
                print(f"ensemble of the {len(rows)} recalibrated fold networks: {args.ensemble_out}")
    else:
        rows = recalibrated_folds(load_cohorts(args.data), folds_dir, not args.all_windows)
    if not rows:
        print(f"no fold with its model in {args.cv_dir}/folds", file=sys.stderr)
        return 2
    for r in rows:
        b, a, t = r["before"], r["after"], r["training"]
        print(
            f"fold {r['fold']:>2}: estimate' = {r['intercept']:+.3f} + {r['slope']:.4f} x estimate"
            f"{' (map refused: kept as trained)' if r['skipped'] else ''} "
            f"(training RMSE {t['before']['rmse']:.3f} -> {t['after']['rmse']:.3f}); out of fold "
            f"RMSE {b['rmse']:.3f} -> {a['rmse']:.3f}, R {b['r']:.4f} -> {a['r']:.4f}, "
            f"bias {b['bias']:+.3f} -> {a['bias']:+.3f}"
        )
    mean = {k: float(np.mean([r[k]["rmse"] for r in rows])) for k in ("before", "after")}
    r_mean = {k: float(np.mean([r[k]["r"] for r in rows])) for k in ("before", "after")}
    better = sum(r["after"]["rmse"] < r["before"]["rmse"] for r in rows)
    print(
        f"{len(rows)} folds: mean RMSE {mean['before']:.3f} -> {mean['after']:.3f} mmHg, mean R "
        f"{r_mean['before']:.4f} -> {r_mean['after']:.4f}; lower in {better} of {len(rows)} folds"
    )
    if args.json:
        kept = [{k: v for k, v in r.items() if k not in ("va", "estimate", "path")} for r in rows]
        doc = {"folds": kept, "mean_rmse": mean, "mean_r": r_mean, "better": better}
        Path(args.json).write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
