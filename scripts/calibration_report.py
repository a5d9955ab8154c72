"""Fidelity-calibration figures of docs/model.md: for each preset, the nominal patient at constant
speeds (means of the last 5 beats of a 60 s run), the CO/MAP box, HVAD pulsatility, and the preload
range of a +/-20 % cohort at the paper's four training speeds.

    python scripts/calibration_report.py [--patients 60] [--seed 1] [--preset P ...] [--set NAME=VALUE ...]

`--set` changes a parameter of every preset reported (checked against its range by
`lvadcore.Patient`), e.g. `--preset default --set v_total=4100` for the nominal patient and the
cohort with less blood volume.
"""

from __future__ import annotations

import argparse

import numpy as np

from lvadcore import Patient, _core

TABLE = _core.parameter_table()
NAMES = [r["name"] for r in TABLE]
COLS = [c for c, _ in _core.beat_columns()]
SPEEDS = [0, 1800, 2000, 2400, 2600, 2800, 3000, 3200, 3400, 3600, 4000]


def last5(values: list[float], rpm: float, duration: float = 60.0) -> dict[str, float]:
    out = _core.simulate(values, [(0.0, float(rpm))], duration)
    return dict(zip(COLS, np.asarray(out["beats"])[-5:].mean(axis=0), strict=True))


def preset_values(preset: str, overrides: dict[str, float]) -> list[float]:
    """The preset's parameter vector with `overrides`, validated as a Patient."""
    return [float(v) for v in Patient(preset, overrides).values]


def _title(preset: str, overrides: dict[str, float]) -> str:
    return f"`{preset}`" + "".join(f", {k} = {v:g}" for k, v in overrides.items())


def nominal_table(preset: str, overrides: dict[str, float]) -> None:
    p = preset_values(preset, overrides)
    print(f"\n#### {_title(preset, overrides)}, nominal patient\n")
    print("| rpm | LVEDP | MAP | CO | Q_av | Q_p mean | Q_p min | Q_p max | pulsatility | in box |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for rpm in SPEEDS:
        m = last5(p, rpm)
        box = 4.0 <= m["co"] <= 6.0 and 70.0 <= m["map"] <= 90.0
        print(
            f"| {rpm} | {m['preload']:.1f} | {m['map']:.1f} | {m['co']:.2f} | {m['q_av_mean']:.2f} | "
            f"{m['q_p_mean']:.2f} | {m['q_p_min']:.2f} | {m['q_p_max']:.2f} | "
            f"{m['q_p_max'] - m['q_p_min']:.2f} | {'yes' if box and rpm else ''} |"
        )


def cohort_range(preset: str, n: int, seed: int, overrides: dict[str, float]) -> None:
    base = np.asarray(preset_values(preset, overrides))
    t1 = np.array([r["table1"] > 0 for r in TABLE])
    rng = np.random.default_rng(seed)
    print(
        f"\n#### {_title(preset, overrides)}: preload over {n} patients (+/-20 % on the 43 Table I "
        f"parameters, seed {seed}), beats after 20 s of a 40 s run\n"
    )
    print("| rpm | min | 5th pct | median | 95th pct | max | median pulsatility |")
    print("|---|---|---|---|---|---|---|")
    patients = [np.where(t1, base * rng.uniform(0.8, 1.2, base.size), base) for _ in range(n)]
    for rpm in [2000, 2600, 3000, 3400]:
        lo, hi, puls = [], [], []
        for p in patients:
            out = _core.simulate(p.tolist(), [(0.0, float(rpm))], 40.0)
            b = np.asarray(out["beats"])
            b = b[b[:, COLS.index("t_onset")] > 20.0]
            pre = b[:, COLS.index("preload")]
            lo.append(pre.min())
            hi.append(pre.max())
            puls.append(np.mean(b[:, COLS.index("q_p_max")] - b[:, COLS.index("q_p_min")]))
        print(
            f"| {rpm} | {min(lo):.2f} | {np.percentile(lo, 5):.2f} | {np.median(hi):.2f} | "
            f"{np.percentile(hi, 95):.2f} | {max(hi):.2f} | {np.median(puls):.2f} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--patients", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--preset", nargs="+", help="report only these presets")
    ap.add_argument("--set", nargs="+", default=[], metavar="NAME=VALUE", help="parameter overrides")
    args = ap.parse_args()
    overrides: dict[str, float] = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--set {item!r}: expected NAME=VALUE")
        overrides[name] = float(value)
    chosen = args.preset or ["reference-table1", "reference-lvhf", "default"]
    for preset in chosen:
        nominal_table(preset, overrides)
    for preset in [p for p in chosen if p != "reference-table1"]:
        cohort_range(preset, args.patients, args.seed, overrides)


if __name__ == "__main__":
    main()
