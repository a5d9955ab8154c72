"""Can the paper's speed tuning start every patient of a cohort between the hazard thresholds?

The paper tunes each patient's constant speed so that CO is 4-6 L/min and MAP 70-90 mmHg, then holds
the preload of that steady state as the controller's target. A patient whose preload lies outside
0-20 mmHg at every speed inside that box starts in suction or congestion whatever speed inside the
box is picked, and a preload controller holding the target keeps it there, so Table V cannot be 0 / 0
for it. This script tunes a large cohort (the speed tuning only, no scenario) and prints:

* the share of patients with a safe start inside the box (`box_safe` of `lvadcore evaluate`), and the
  chance that a cohort of `--cohort-size` patients drawn the same way has no unsafe patient at all,
  with a 95 % Wilson interval;
* the tuned target preload (the paper's rule: closest to 5 L/min and 80 mmHg inside the box): mean,
  SD, range and the share below 0 and above 20 mmHg;
* which Table I factors carry the target's spread: a least-squares fit of the target on the 43
  factors, each factor's share of the variance (coefficient^2 x the factor's variance / the
  target's variance) and the fit's R^2;
* under the `clinical` tuning (the default of `lvadcore evaluate`, docs/model.md assumption 23): the
  acceptance rate of the draws (a grid speed inside the box with preload 3-15 mmHg) with its 95 %
  Wilson interval, the rejections by reason (`lvadcore.screening.REASONS`) and the distribution of
  the accepted patients' targets (the tuned start's preload).

    python scripts/tuning_feasibility.py [--patients 600] [--seed 7] [--preset default]
        [--factor-shape A] [--cohort-size 30] [--threads 2] [--json FILE]

`--factor-shape A` draws every factor from a Beta(A, A) distribution stretched over the same
+/-20 % instead of the uniform (`lvadcore cohort --factor-shape`; A = 1 is the uniform): the paper
states the range of the factors, not their distribution (docs/model.md, assumption 22), so this asks
how much a distribution concentrated nearer the nominal values would change the answer.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lvadcore import _core
from lvadcore._spec import param_specs
from lvadcore.batch import stream
from lvadcore.cohort import Cohort, make_cohort, table1_names
from lvadcore.evaluate import CONGESTION_MMHG, SUCTION_MMHG, box_preloads, safe_start
from lvadcore.protocol import Protocol
from lvadcore.screening import REASONS, ineligibility


def draw(n: int, seed: int, preset: str, shape: float, spread: float = 0.2) -> tuple[Cohort, NDArray[Any]]:
    """The cohort (`make_cohort` with `factor_shape`) and its (n, 43) Table I factors."""
    cohort = make_cohort(n, seed, spread, preset, shape)
    names = [p.name for p in param_specs()]
    cols = [names.index(x) for x in table1_names()]
    base = np.array(_core.preset_values(preset), dtype=np.float64)[cols]
    return cohort, cohort.values[:, cols] / base


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial share k / n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def variance_shares(factors: NDArray[Any], y: NDArray[Any]) -> tuple[float, dict[str, float]]:
    """R^2 of the linear fit of y on the factors and each factor's share of var(y)."""
    a = np.c_[np.ones(len(y)), factors]
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    resid = y - a @ coef
    r2 = 1.0 - float(resid @ resid) / float(((y - y.mean()) ** 2).sum())
    var_f = factors.var(axis=0)
    shares = coef[1:] ** 2 * var_f / y.var()
    return r2, dict(zip(table1_names(), (float(s) for s in shares), strict=True))


def study(n: int, seed: int, preset: str, shape: float, cohort_size: int, threads: int) -> dict[str, Any]:
    cohort, factors = draw(n, seed, preset, shape)
    proto = Protocol(kind="paper")
    tuned: dict[int, dict[str, Any]] = {}
    failed = 0
    for i, res, _err in stream([proto.tune_job(cohort.params(p)) for p in range(n)], threads):
        if res is None:
            failed += 1
        else:
            tuned[i] = res
    ids = sorted(tuned)
    target = np.array([float(tuned[i]["preload"]) for i in ids])
    in_box = np.array([bool(tuned[i]["in_box"]) for i in ids])
    safe = np.array([safe_start(box_preloads(tuned[i], proto)) for i in ids])
    k = int(safe.sum())
    lo, hi = wilson(k, len(ids))
    r2, shares = variance_shares(factors[ids], target)
    top = dict(sorted(shares.items(), key=lambda kv: -kv[1])[:8])
    return {
        **clinical(cohort, threads),
        "patients": n,
        "seed": seed,
        "preset": preset,
        "factor_shape": shape,
        "tuned": len(ids),
        "tuning_failed": failed,
        "in_box": int(in_box.sum()),
        "box_safe": k,
        "box_safe_share": k / len(ids),
        "box_safe_share_95": [lo, hi],
        "cohort_size": cohort_size,
        "p_cohort_all_safe": (k / len(ids)) ** cohort_size,
        "p_cohort_all_safe_95": [lo**cohort_size, hi**cohort_size],
        "target_mean": float(target.mean()),
        "target_sd": float(target.std()),
        "target_min": float(target.min()),
        "target_max": float(target.max()),
        "target_below_0": float((target < SUCTION_MMHG).mean()),
        "target_above_20": float((target > CONGESTION_MMHG).mean()),
        "linear_r2": r2,
        "variance_shares": top,
    }


def clinical(cohort: Cohort, threads: int) -> dict[str, Any]:
    """The clinical tuning over every draw of `cohort`: acceptance, rejections by reason, targets."""
    proto = Protocol(kind="paper", tuning="clinical")
    reasons = dict.fromkeys(REASONS, 0)
    targets = []
    for _i, res, _err in stream([proto.tune_job(cohort.params(p)) for p in range(cohort.n)], threads):
        why = "tuning failed" if res is None else ineligibility(res, proto, proto.preload_band)
        if why is None:
            targets.append(float(res["preload"]))
        else:
            reasons[why] += 1
    t = np.array(targets)
    lo, hi = wilson(len(t), cohort.n)
    pct = np.percentile(t, [5, 25, 50, 75, 95]) if len(t) else np.full(5, math.nan)
    return {
        "clinical_accepted": len(t),
        "clinical_acceptance": len(t) / cohort.n,
        "clinical_acceptance_95": [lo, hi],
        "clinical_rejections": reasons,
        "clinical_target_mean": float(t.mean()) if len(t) else math.nan,
        "clinical_target_sd": float(t.std()) if len(t) else math.nan,
        "clinical_target_percentiles_5_25_50_75_95": [float(x) for x in pct],
    }


def report(r: dict[str, Any]) -> str:
    lines = [
        f"{r['patients']} patients (seed {r['seed']}, preset {r['preset']}, factors "
        + ("uniform" if r["factor_shape"] == 1.0 else f"Beta({r['factor_shape']:g}, {r['factor_shape']:g})")
        + f"); tuned {r['tuned']}, {r['in_box']} inside the CO/MAP box",
        f"safe start inside the box: {r['box_safe']} ({100 * r['box_safe_share']:.1f} %, 95 % "
        f"{100 * r['box_safe_share_95'][0]:.1f}-{100 * r['box_safe_share_95'][1]:.1f} %)",
        f"chance that {r['cohort_size']} such patients all have one: {r['p_cohort_all_safe']:.2g} "
        f"(95 % {r['p_cohort_all_safe_95'][0]:.2g}-{r['p_cohort_all_safe_95'][1]:.2g})",
        f"target preload (paper's rule): mean {r['target_mean']:.2f}, SD {r['target_sd']:.2f}, "
        f"{r['target_min']:.2f} to {r['target_max']:.2f} mmHg; below 0: {100 * r['target_below_0']:.1f} %, "
        f"above 20: {100 * r['target_above_20']:.1f} %",
        f"linear fit on the 43 factors: R^2 {r['linear_r2']:.3f}; variance shares: "
        + ", ".join(f"{k} {v:.3f}" for k, v in r["variance_shares"].items()),
        f"clinical tuning: {r['clinical_accepted']} of {r['patients']} draws accepted "
        f"({100 * r['clinical_acceptance']:.1f} %, 95 % {100 * r['clinical_acceptance_95'][0]:.1f}-"
        f"{100 * r['clinical_acceptance_95'][1]:.1f} %); rejected: "
        + (", ".join(f"{k} {v}" for k, v in r["clinical_rejections"].items() if v) or "none"),
        f"clinical targets: mean {r['clinical_target_mean']:.2f}, SD {r['clinical_target_sd']:.2f} mmHg; "
        "5/25/50/75/95th percentiles "
        + " / ".join(f"{x:.2f}" for x in r["clinical_target_percentiles_5_25_50_75_95"]),
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--patients", type=int, default=600)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--factor-shape", type=float, default=1.0, help="Beta(A, A) factors; 1 = uniform")
    ap.add_argument("--cohort-size", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if not a.factor_shape > 0:
        ap.error(f"--factor-shape must be > 0 (got {a.factor_shape:g})")
    if a.patients < 45:
        ap.error(f"--patients must be >= 45 for the fit on 43 factors (got {a.patients})")
    r = study(a.patients, a.seed, a.preset, a.factor_shape, a.cohort_size, a.threads)
    print(report(r))
    if a.json:
        a.json.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
