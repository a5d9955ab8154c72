"""A cross-validation's error at the paper's preload level.

RMSE and RPC are in mmHg and grow with the preload they are measured on; CV divides by it. The
paper's Table III gives RPC and CV for every fold, and with its definitions (RPC = 1.96 SD, CV =
SD / mean of the two measurements) they fix the mean preload of each validation fold
(`lvadcore.metrics.implied_mean`): 5.76-5.85 mmHg in all ten. This script prints, fold by fold, the
label mean of a CV's out-of-fold windows, their RMSE and R, and the same figures with the windows
reweighted to the paper's level of that fold by exponential tilting (`lvadcore.metrics.tilt_weights`:
the reweighting nearest to equal weights with that label mean), beside the paper's fold RMSE.

    python scripts/label_level.py PREDICTIONS.npz [--mean M] [--recalibrate DIR [DIR ...]] [--json FILE]

PREDICTIONS is `cv_<mode>_predictions.npz` of `lvadcore train --out OUT` or `cv/predictions.npz` of
`lvadcore reproduce`. `--mean M` tilts every fold to M mmHg instead. `--recalibrate DIR ...` (the
cohorts of an `lvadcore train` CV whose OUT/folds holds every fold's network) first replaces each
fold's estimates by its recalibrated ones (`scripts/cv_recalibration.py`).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from lvadcore.errors import InvalidValueError
from lvadcore.metrics import agreement, implied_mean, tilt_weights
from lvadcore.reproduce_report import PAPER_TABLE3, PAPER_TABLE3_LEVEL


def paper_levels() -> dict[int, float]:
    """Fold number -> the mean preload that the paper's Table III RPC and CV of that fold imply."""
    return {int(k): implied_mean(v["rpc"], v["cv_pct"]) for k, v in PAPER_TABLE3.items() if k != "average"}


def fold_rows(
    predicted: np.ndarray, measured: np.ndarray, fold: np.ndarray, mean: float | None = None
) -> list[dict[str, Any]]:
    """Per fold (numbered from 1): its level, agreement as it is and tilted to the paper's level
    of the same fold (or to `mean`), and the paper's RMSE of that fold."""
    levels, rows = paper_levels(), []
    for number in np.unique(fold) + 1:
        k = fold == number - 1
        y, est = measured[k], predicted[k]
        # a fold beyond the paper's ten gets the level of Table III's average row
        target = mean if mean is not None else levels.get(int(number), PAPER_TABLE3_LEVEL)
        try:
            tilted: dict[str, float] | None = agreement(est, y, weights=tilt_weights(y, target))
        except InvalidValueError:
            tilted = None  # the fold's labels do not reach the level
        paper = PAPER_TABLE3.get(str(number), {}).get("rmse", math.nan)
        rows.append(
            {
                "fold": int(number),
                "n": int(k.sum()),
                "label_mean": float(y.mean()),
                "level": float(target),
                "as_is": agreement(est, y),
                "tilted": tilted,
                "paper_rmse": paper,
            }
        )
    return rows


def _recalibrated(path: Path, data: list[str], predicted: np.ndarray) -> np.ndarray:
    """`predicted` with each fold's estimates replaced by its recalibrated ones."""
    from cv_recalibration import recalibrated_folds  # scripts/ is on sys.path when run as a script

    from lvadcore.windows import load_cohorts

    w = load_cohorts(data)
    if len(w) != predicted.size:
        raise SystemExit(f"{path}: {predicted.size} estimates, --recalibrate cohorts have {len(w)} windows")
    out = predicted.copy()
    rows = recalibrated_folds(w, path.parent / "folds")
    if not rows:
        raise SystemExit(f"no fold with its model in {path.parent / 'folds'}")
    for r in rows:
        out[r["va"]] = r["estimate"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("predictions", metavar="PREDICTIONS.npz")
    ap.add_argument("--mean", type=float, metavar="M", help="tilt every fold to M mmHg")
    ap.add_argument("--recalibrate", nargs="+", metavar="DIR", help="the CV's cohorts: recalibrate first")
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    path = Path(args.predictions)
    with np.load(path, allow_pickle=False) as z:
        predicted = np.asarray(z["predicted"], np.float64)
        measured = np.asarray(z["measured"], np.float64)
        fold = np.asarray(z["fold"], np.int64)
    if args.recalibrate:
        predicted = _recalibrated(path, args.recalibrate, predicted)
    rows = fold_rows(predicted, measured, fold, args.mean)
    print("fold  windows  label mean  level  RMSE    R      tilted RMSE  R      paper RMSE")
    for r in rows:
        a, t = r["as_is"], r["tilted"]
        tilted = f"{t['rmse']:.3f}  {t['r']:.4f}" if t else "  -      -   "
        print(
            f"{r['fold']:>4}  {r['n']:>7}  {r['label_mean']:>10.2f}  {r['level']:>5.2f}  {a['rmse']:.3f}  "
            f"{a['r']:.4f}  {tilted:>18}  {r['paper_rmse']:.2f}"
        )
    done = [r for r in rows if r["tilted"]]
    mean_of = {
        "as_is": float(np.mean([r["as_is"]["rmse"] for r in rows])),
        "tilted": float(np.mean([r["tilted"]["rmse"] for r in done])) if done else math.nan,
        "tilted_r": float(np.mean([r["tilted"]["r"] for r in done])) if done else math.nan,
    }
    print(
        f"mean over {len(rows)} folds: RMSE {mean_of['as_is']:.3f} mmHg as it is, {mean_of['tilted']:.3f} "
        f"(R {mean_of['tilted_r']:.4f}) at the paper's level ({len(done)} folds); the paper's 0.88"
    )
    if args.json:
        Path(args.json).write_text(json.dumps({"folds": rows, "mean": mean_of}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
