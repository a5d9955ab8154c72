"""Where the Table IV error of a CNN lies: the closed-loop estimated-preload runs of
`lvadcore.evaluate.evaluate` (the paper's protocol and rules), their controller-on (estimate,
measured preload) pairs split into a bias per run, a bias per patient and the rest within each run,
and by measured-preload band.

    python scripts/table4_error_breakdown.py [--model FILE] [--patients 30] [--seed 1001]
        [--preset P] [--threads 2] [--json FILE]

"run bias" is the RMS over all pairs of each run's mean error (what a per-run offset correction would
remove), "within run" the RMS of the rest (what a smoother of the estimates could at best reduce),
so that run bias^2 + within run^2 = RMSE^2; "patient bias" is the same with the patient's six runs
pooled. The lag-1 autocorrelation of the within-run rest (median over runs) says how slowly that rest
varies from beat to beat. Bands: the measured preload of the pair, with each band's share of the
squared error. The pairs are exactly those of Table IV "All scenarios".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lvadcore.evaluate import _on_pairs, evaluate

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cv_error_breakdown import group_mean_share

BANDS = (
    (-np.inf, 0.0),
    (0.0, 4.0),
    (4.0, 8.0),
    (8.0, 12.0),
    (12.0, 16.0),
    (16.0, 20.0),
    (20.0, 25.0),
    (25.0, np.inf),
)


def _rms(x: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def breakdown(
    err: NDArray[np.float64], measured: NDArray[np.float64], patient: NDArray[Any], run: NDArray[Any]
) -> dict[str, Any]:
    """The split of the pooled errors `err` (estimate - measured per pair), with each pair's measured
    preload, patient and run (any labels; a run's pairs in beat order)."""
    rmse = _rms(err)
    within = group_mean_share(err, run)["rms_left"]
    within_patient = group_mean_share(err, patient)["rms_left"]
    ac = []
    for r in dict.fromkeys(run.tolist()):
        e = err[run == r]
        rest = e - e.mean()
        if len(rest) > 5 and rest.std() > 0:
            ac.append(float(np.corrcoef(rest[:-1], rest[1:])[0, 1]))
    total = float(np.sum(err**2))
    bands = []
    for lo, hi in BANDS:
        sel = (measured >= lo) & (measured < hi)
        bands.append(
            {
                "band_mmhg": [lo, hi],
                "pairs": int(sel.sum()),
                "share_of_pairs": float(sel.mean()),
                "rmse": _rms(err[sel]),
                "bias": float(err[sel].mean()) if sel.any() else float("nan"),
                "share_of_squared_error": float(np.sum(err[sel] ** 2) / total) if total > 0 else float("nan"),
            }
        )
    return {
        "pairs": int(err.size),
        "rmse": rmse,
        # The RMS of each pair's group mean: what is left of the RMSE^2 after the within-group rest.
        "run_bias": float(np.sqrt(max(rmse**2 - within**2, 0.0))),
        "within_run": within,
        "patient_bias": float(np.sqrt(max(rmse**2 - within_patient**2, 0.0))),
        "within_run_lag1_autocorrelation_median": float(np.median(ac)) if ac else float("nan"),
        "bands": bands,
        "patients": {
            str(p): {"rmse": _rms(e), "bias": float(e.mean()), "pairs": int(e.size)}
            for p in sorted(set(patient.tolist()))
            for e in [err[patient == p]]
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="CNN file (default: the shipped model)")
    ap.add_argument("--patients", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1001)
    ap.add_argument("--preset", default="default", help="preset the test cohort scales (default)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args(argv)
    ev = evaluate(
        args.model,
        args.patients,
        args.seed,
        preset=args.preset,
        threads=args.threads,
        progress=False,
        figures=False,
    )
    t_control = float(ev.config["protocol"]["t_control"])
    parts: list[NDArray[np.float64]] = []
    patient: list[int] = []
    run: list[int] = []
    for (pid, _, var), tr in sorted(ev.traces.items()):
        if var != "estimated" or tr.row.get("status") != "ok":
            continue
        pairs = _on_pairs(tr.estimates, t_control)
        parts.append(pairs)
        patient += [pid] * len(pairs)
        run += [len(parts)] * len(pairs)
    p = np.concatenate(parts)
    doc = breakdown(p[:, 2] - p[:, 3], p[:, 3], np.asarray(patient), np.asarray(run))
    doc["table4_all_rmse"] = float(ev.table4.loc["all", "rmse"])
    print(
        f"{doc['pairs']} pairs: RMSE {doc['rmse']:.3f} mmHg (Table IV: {doc['table4_all_rmse']:.3f}); "
        f"run bias {doc['run_bias']:.3f}, within run {doc['within_run']:.3f} (lag-1 autocorrelation "
        f"{doc['within_run_lag1_autocorrelation_median']:.2f}), patient bias {doc['patient_bias']:.3f}"
    )
    print("measured preload band (mmHg) | pairs (share) | RMSE | bias | share of squared error")
    for b in doc["bands"]:
        lo, hi = b["band_mmhg"]
        print(
            f"{lo:g} to {hi:g} | {b['pairs']} ({100 * b['share_of_pairs']:.1f} %) | {b['rmse']:.2f} | "
            f"{b['bias']:+.2f} | {100 * b['share_of_squared_error']:.0f} %"
        )
    worst = sorted(doc["patients"].items(), key=lambda kv: -kv[1]["rmse"])[:5]
    print(
        "worst patients (RMSE, bias): "
        + ", ".join(f"{p} ({v['rmse']:.2f}, {v['bias']:+.2f})" for p, v in worst)
    )
    if args.json:
        text = json.dumps(doc, indent=1)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
