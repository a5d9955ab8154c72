"""Table V on several unseen test cohorts: `lvadcore.evaluate` once per seed, the counts side by side.

For each seed the evaluation runs the paper protocol with the chosen speed tuning (`clinical`, the
default, or `paper`) and the shipped CNN (or `--model`), and the table gives, per variant (FFDL-MFAC
with measured preload, with the CNN estimate, constant speed), the runs with suction (preload < 0
mmHg) and with congestion (> 20 mmHg) after t_control, the runs with the pump's inlet suction
(`inlet_suction_runs`), Table IV's all-scenario RMSE and the test cohort's draw (accepted / drawn).
The last row sums the seeds. Each evaluation is kept under OUT/seed-N/ (results.json, runs.csv).

    python scripts/table5_cohorts.py --seeds 1001,7101,7202,7303,7404,7505 [--tuning clinical]
        [--patients 30] [--model FILE] [--threads 2] --out DIR
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from lvadcore.evaluate import VARIANTS, evaluate
from lvadcore.protocol import TUNINGS, Protocol

COUNTS = ("suction_runs", "congestion_runs", "inlet_suction_runs", "runs_ok")


def one(seed: int, patients: int, tuning: str, model: str | None, threads: int, out: Path) -> dict[str, Any]:
    ev = evaluate(
        model,
        n_patients=patients,
        seed=seed,
        protocol=Protocol(kind="paper", tuning=tuning),  # type: ignore[arg-type]
        threads=threads,
        out=out / f"seed-{seed}",
        progress=False,
        figures=False,
    )
    sc = ev.config["screening"]
    return {
        "seed": seed,
        "seconds": ev.seconds,
        "drawn": sc["drawn"],
        "accepted": sc["accepted"],
        "rmse_all": float(ev.table4.loc["all", "rmse"]),
        "table5": {v: {k: int(ev.table5.loc[v, k]) for k in COUNTS} for v in VARIANTS},
        "by_scenario_inlet_suction": {
            f"{sc_}/{v}": int(ev.table5_by_scenario.loc[(sc_, v), "inlet_suction_runs"])
            for sc_, v in ev.table5_by_scenario.index
        },
    }


def table(rows: list[dict[str, Any]]) -> str:
    head = "| seed | accepted / drawn | " + " | ".join(
        f"{v}: suction / congestion runs (inlet suction)" for v in VARIANTS
    )
    lines = [head + " | Table IV RMSE (mmHg) |", "|" + "---|" * (3 + len(VARIANTS))]

    def cells(t5: dict[str, dict[str, int]]) -> str:
        return " | ".join(
            f"{t5[v]['suction_runs']} / {t5[v]['congestion_runs']} ({t5[v]['inlet_suction_runs']})"
            f" of {t5[v]['runs_ok']}"
            for v in VARIANTS
        )

    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['accepted']} / {r['drawn']} | {cells(r['table5'])} | {r['rmse_all']:.3f} |"
        )
    total = {v: {k: sum(r["table5"][v][k] for r in rows) for k in COUNTS} for v in VARIANTS}
    acc, drawn = sum(r["accepted"] for r in rows), sum(r["drawn"] for r in rows)
    lines.append(f"| all | {acc} / {drawn} | {cells(total)} | - |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1001,7101,7202,7303,7404,7505")
    ap.add_argument("--patients", type=int, default=30)
    ap.add_argument("--tuning", choices=TUNINGS, default="clinical")
    ap.add_argument("--model", default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    rows = [one(s, a.patients, a.tuning, a.model, a.threads, a.out) for s in seeds]
    text = table(rows)
    print(text)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "table5_cohorts.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    (a.out / "table5_cohorts.md").write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
