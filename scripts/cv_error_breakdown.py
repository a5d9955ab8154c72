"""Where the cross-validation error of a `lvadcore reproduce` run lies: the out-of-fold CNN estimates
of DIR/cv/predictions.npz against their labels, split by protocol phase, by scenario within each
phase, by whether the window has an identical copy in its fold's training set, by preload band and
by speed, and the share of the squared error that the mean of each patient or each run would remove.

Copies: a patient's scenario runs at one speed are one simulation until the scenario starts, so
their windows up to then are identical; with folds over runs (the paper's random split), nearly
every such window has a copy in the training folds, and its estimate is partly recall.

    python scripts/cv_error_breakdown.py DIR [--transient S] [--json FILE]

Phases, from the run's own protocol (DIR/config.toml): "pump-on transient" is the first S seconds
after `t_pump_on` (default 15 s), "steady" the rest of the time before `t_scenario`, "scenario" the
time from `t_scenario` on. A window's time is that of its flow peak (the end of the window). The
figures are pooled over all out-of-fold windows (Table III averages per-fold figures instead).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lvadcore.metrics import agreement
from lvadcore.reproduce import window_settings
from lvadcore.reproduce_config import load
from lvadcore.windows import copy_groups, load_cohort

LABEL_BANDS = (
    (-np.inf, 0.0),
    (0.0, 5.0),
    (5.0, 10.0),
    (10.0, 15.0),
    (15.0, 20.0),
    (20.0, 30.0),
    (30.0, np.inf),
)


def phase_masks(
    t_peak: NDArray[Any], protocol: dict[str, Any], transient_s: float
) -> dict[str, NDArray[np.bool_]]:
    """The protocol phases of windows whose flow peaks are at `t_peak` s: the first `transient_s` s
    after `t_pump_on`, the rest of the time before `t_scenario`, and the time from `t_scenario` on."""
    t = np.asarray(t_peak, dtype=np.float64)
    on, scenario = protocol["t_pump_on"], protocol["t_scenario"]
    return {
        "pump-on transient": (t >= on) & (t < on + transient_s),
        "steady": (t >= on + transient_s) & (t < scenario),
        "scenario": t >= scenario,
    }


def mask_agreement(
    est: NDArray[np.float64], meas: NDArray[np.float64], masks: dict[str, NDArray[np.bool_]]
) -> dict[str, dict[str, float]]:
    """`metrics.agreement` over each mask's windows (R and RMSE NaN, n 0, below two windows)."""
    nan = {"r": float("nan"), "rmse": float("nan"), "n": 0}
    return {k: agreement(est[m], meas[m]) if m.sum() >= 2 else dict(nan) for k, m in masks.items()}


def _stats(est: NDArray[np.float64], meas: NDArray[np.float64], total_sq: float) -> dict[str, float]:
    """`metrics.agreement`'s R, RMSE and bias (NaN below two windows), with the label's mean and SD
    and the share of all the squared error."""
    nan = float("nan")
    n = int(est.size)
    fig = agreement(est, meas) if n >= 2 else {"r": nan, "rmse": nan, "bias": nan}
    return {
        "n": n,
        "rmse": fig["rmse"],
        "bias": fig["bias"],
        "r": fig["r"],
        "label_mean": float(np.mean(meas)) if n else nan,
        "label_sd": float(np.std(meas)) if n else nan,
        "share_sq_error": float(np.sum((est - meas) ** 2) / total_sq) if total_sq > 0 else nan,
    }


def group_mean_share(residual: NDArray[np.float64], keys: NDArray[Any]) -> dict[str, float]:
    """The share of the mean squared residual that subtracting each group's mean residual removes,
    and the RMS residual left: a constant error per group (a patient's offset) is removed entirely."""
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    means = np.bincount(inv, residual) / np.bincount(inv)
    left = residual - means[inv]
    mse = float(np.mean(residual**2))
    return {
        "groups": int(inv.max() + 1),
        "rms_left": float(np.sqrt(np.mean(left**2))),
        "share_removed": 1.0 - float(np.mean(left**2)) / mse if mse > 0 else float("nan"),
    }


def copy_in_training(groups: NDArray[np.int64], fold: NDArray[Any]) -> NDArray[np.bool_]:
    """Whether each window has an identical copy (same `groups` number) that another fold validates,
    i.e. one that was in its own fold's training set."""
    pair = np.unique(np.stack([groups, fold], axis=1), axis=0, return_inverse=True)[1].ravel()
    in_fold = np.bincount(pair)[pair]  # copies in the window's own fold, itself included
    return np.bincount(groups)[groups] > in_fold


def breakdown(out: str | Path, transient_s: float = 15.0) -> dict[str, Any]:
    """The error breakdown of the reproduce run in `out` (see the module docstring)."""
    root = Path(out)
    cfg = load(root / "config.toml")
    w = load_cohort(root / "train_data" / "data", window_settings(cfg))
    with np.load(root / "cv" / "predictions.npz") as f:
        est, meas, fold = f["predicted"].astype(np.float64), f["measured"].astype(np.float64), f["fold"]
    if est.shape != (len(w),) or not np.allclose(meas, w.y, atol=1e-4):
        raise ValueError(
            f"{root / 'cv' / 'predictions.npz'} does not match the windows of {root / 'train_data' / 'data'} "
            "(an unfinished CV stage keeps only its finished folds)"
        )
    phases = phase_masks(w.t_peak, cfg["protocol"], transient_s)
    residual = est - meas
    total_sq = float(np.sum(residual**2))

    def stats(mask: NDArray[np.bool_]) -> dict[str, float]:
        return _stats(est[mask], meas[mask], total_sq)

    copied = copy_in_training(copy_groups(w.x, w.y), fold)
    scenarios = sorted(str(s) for s in np.unique(w.scenario))
    doc: dict[str, Any] = {
        "dir": str(root),
        "windows": len(w),
        "folds": int(np.unique(fold).size),
        "transient_s": transient_s,
        "all": _stats(est, meas, total_sq),
        "phase": {k: stats(m) for k, m in phases.items()},
        "scenario_phase": {
            s: {k: stats(m & (w.scenario == s)) for k, m in phases.items()} for s in scenarios
        },
        "copy_in_training": {
            "copy in training": stats(copied),
            "no copy": stats(~copied),
        },
        "label_band": {f"{lo:g}..{hi:g}": stats((meas >= lo) & (meas < hi)) for lo, hi in LABEL_BANDS},
        "speed": {f"{s:g}": stats(w.speed == s) for s in np.unique(w.speed)},
        "group_means": {
            "patient": group_mean_share(residual, w.patient_id),
            "patient x scenario": group_mean_share(
                residual, np.stack([w.patient_id, np.unique(w.scenario, return_inverse=True)[1]], axis=1)
            ),
            "run": group_mean_share(residual, w.run_id),
        },
    }
    return doc


def _table(title: str, rows: dict[str, dict[str, float]]) -> str:
    lines = [
        f"{title}",
        f"{'':24s} {'windows':>8s} {'RMSE':>6s} {'bias':>6s} {'R':>6s} "
        f"{'label mean+-SD':>15s} {'sq. error':>9s}",
    ]
    for k, v in rows.items():
        if not v["n"]:
            continue
        lines.append(
            f"{k:24s} {v['n']:8d} {v['rmse']:6.2f} {v['bias']:+6.2f} {v['r']:6.3f} "
            f"{v['label_mean']:7.1f} +-{v['label_sd']:5.1f} {100 * v['share_sq_error']:8.0f}%"
        )
    return "\n".join(lines)


def render(doc: dict[str, Any]) -> str:
    parts = [
        f"{doc['dir']}: {doc['windows']} out-of-fold windows, {doc['folds']} folds; RMSE and bias in mmHg; "
        "'sq. error': share of all the squared error",
        _table("all", {"all": doc["all"]}),
        _table(f"phase (pump-on transient: the first {doc['transient_s']:g} s after pump on)", doc["phase"]),
        *(_table(f"scenario {s}", rows) for s, rows in doc["scenario_phase"].items()),
        _table(
            "copy in training (an identical window and label of another run in the fold's training set)",
            doc["copy_in_training"],
        ),
        _table("preload band (mmHg)", doc["label_band"]),
        _table("speed (rpm)", doc["speed"]),
        "error removed by subtracting each group's mean error\n"
        + "\n".join(
            f"{k:24s} {v['groups']:6d} groups: RMS left {v['rms_left']:.2f} mmHg, "
            f"{100 * v['share_removed']:.0f}% of the squared error removed"
            for k, v in doc["group_means"].items()
        ),
    ]
    return "\n\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", help="a `lvadcore reproduce` output directory with a finished cv stage")
    ap.add_argument(
        "--transient", type=float, default=15.0, metavar="S", help="pump-on transient, s (default 15)"
    )
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    if not args.transient >= 0:
        ap.error(f"invalid value for '--transient': {args.transient} (allowed: finite, >= 0 s)")
    doc = breakdown(args.dir, args.transient)
    print(render(doc))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
