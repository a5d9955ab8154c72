"""Figures and the markdown report of an evaluation (Fig. 4 replica, per-scenario traces); needs
matplotlib (the `plot` extra) for the figures only."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lvadcore import _core

if TYPE_CHECKING:
    from lvadcore.evaluate import Evaluation, RunTrace

COLOURS = {"measured": "tab:blue", "estimated": "tab:orange", "constant": "0.5"}
LABELS = {
    "measured": "FFDL-MFAC, measured preload",
    "estimated": "FFDL-MFAC, estimated preload",
    "constant": "constant speed",
}


def _t(tr: RunTrace) -> Any:
    return np.arange(len(tr.speed)) / tr.fs


def _limits(ax: Any) -> None:
    for y in (_core.SPEED_MIN_RPM, _core.SPEED_MAX_RPM):
        ax.axhline(y, color="k", linewidth=0.6, linestyle=":")


def _hazards(ax: Any) -> None:
    from lvadcore.evaluate import CONGESTION_MMHG, SUCTION_MMHG

    for y in (SUCTION_MMHG, CONGESTION_MMHG):
        ax.axhline(y, color="tab:red", linewidth=0.6, linestyle=":")


def _events(ax: Any, ev: Evaluation) -> None:
    proto = ev.config["protocol"]
    for key in ("t_control", "t_scenario"):
        ax.axvline(float(proto[key]), color="k", linewidth=0.5, alpha=0.4)


def fig4(ev: Evaluation, path: Path) -> Path | None:
    """Fig. 4 replica: measured vs estimated preload and both speed traces, one patient, falling SVR."""
    import matplotlib.pyplot as plt

    from lvadcore.evaluate import FIG4_SCENARIO, fig4_patient

    scs = ev.config["scenarios"]
    sc = FIG4_SCENARIO if FIG4_SCENARIO in scs else scs[0]
    pid = fig4_patient(int(ev.config["cohort"]["n_patients"]))
    meas, est, const = (ev.traces.get((pid, sc, v)) for v in ("measured", "estimated", "constant"))
    if meas is None or est is None or meas.row["status"] != "ok" or est.row["status"] != "ok":
        return None
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a1.plot(
        meas.beat_t, meas.preload, "-", color=COLOURS["measured"], label="measured preload (measured loop)"
    )
    a1.plot(est.beat_t, est.preload, "-", color="tab:green", label="measured preload (estimated loop)")
    e = est.estimates
    a1.plot(e[:, 0], e[:, 2], ".", ms=3, color=COLOURS["estimated"], label="CNN estimate (estimated loop)")
    a1.axhline(float(meas.row["target_preload"]), color="k", linewidth=0.8, linestyle="--", label="target")
    a1.set_ylabel("preload (mmHg)")
    a1.legend(fontsize=7, loc="best")
    for tr, v in ((meas, "measured"), (est, "estimated"), (const, "constant")):
        if tr is not None and tr.row["status"] == "ok":
            a2.plot(_t(tr), tr.speed, color=COLOURS[v], label=LABELS[v], linewidth=1)
    _limits(a2)
    a2.set_ylabel("speed (rpm)")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=7, loc="best")
    for a in (a1, a2):
        _events(a, ev)
    a1.set_title(f"Fig. 4 replica: {sc}, patient {pid}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def scenario_traces(ev: Evaluation, sc: str, path: Path) -> Path:
    """Preload per beat and speed of every patient in one scenario, one column per variant."""
    import matplotlib.pyplot as plt

    from lvadcore.evaluate import VARIANTS

    fig, axes = plt.subplots(2, len(VARIANTS), figsize=(4 * len(VARIANTS), 6), sharex=True, sharey="row")
    for j, v in enumerate(VARIANTS):
        a1, a2 = axes[0, j], axes[1, j]
        for (_, s, var), tr in ev.traces.items():
            if s != sc or var != v or tr.row["status"] != "ok":
                continue
            a1.plot(tr.beat_t, tr.preload, color=COLOURS[v], linewidth=0.6, alpha=0.5)
            a2.plot(_t(tr)[::10], tr.speed[::10], color=COLOURS[v], linewidth=0.6, alpha=0.5)
        _hazards(a1)
        _limits(a2)
        for a in (a1, a2):
            _events(a, ev)
        a1.set_title(LABELS[v], fontsize=9)
        a2.set_xlabel("time (s)")
    axes[0, 0].set_ylabel("measured preload (mmHg)")
    axes[1, 0].set_ylabel("speed (rpm)")
    fig.suptitle(f"{sc}: every patient (red dotted: suction 0 / congestion 20 mmHg)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


#: The figure files an evaluation writes into its directory (`write_figures`), as glob patterns.
FIGURE_PATTERNS = ("fig4.png", "traces_*.png")


def remove_figures(root: Path) -> list[Path]:
    """Remove the figures of an earlier evaluation from `root` (those of `FIGURE_PATTERNS`), so a
    rerun with other scenarios, or without figures, leaves none that its results do not describe."""
    gone = sorted({p for pattern in FIGURE_PATTERNS for p in root.glob(pattern) if p.is_file()})
    for p in gone:
        p.unlink()
    return gone


def write_figures(ev: Evaluation, root: Path) -> list[Path]:
    """fig4.png and traces_<scenario>.png in `root`, in place of any an earlier evaluation left."""
    import matplotlib

    matplotlib.use("Agg")
    remove_figures(root)
    out = []
    p = fig4(ev, root / "fig4.png")
    if p is not None:
        out.append(p)
    for sc in ev.config["scenarios"]:
        out.append(scenario_traces(ev, sc, root / f"traces_{sc}.png"))
    return out


def _fmt(v: Any, digits: int = 2) -> str:
    if isinstance(v, float | np.floating):
        return "-" if not math.isfinite(float(v)) else f"{float(v):.{digits}f}"
    return str(v)


def _md_table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _tuning_line(ev: Evaluation) -> str:
    p = ev.patients
    if not len(p):
        return "No patient was tuned."
    from lvadcore.evaluate import tuning_counts

    t = p["target_preload"].to_numpy(dtype=float)
    c = tuning_counts(p)
    sc = (getattr(ev, "config", None) or {}).get("screening") or {}
    drawn = ""
    if sc.get("tuning") == "clinical":
        why = ", ".join(f"{r} {n}" for r, n in sc["rejections"].items() if n) or "none"
        drawn = (
            f"Clinical tuning: {sc['accepted']} of {sc['drawn']} draws admitted (a grid speed inside the box "
            f"with preload {sc['band'][0]:g}-{sc['band'][1]:g} mmHg); rejected: {why}. "
        )
    line = drawn + (
        f"Tuning: {c['in_box']} of {len(p)} patients reach the CO/MAP box; "
        f"target preload {np.nanmin(t):.1f} to {np.nanmax(t):.1f} mmHg (median {np.nanmedian(t):.1f}); "
        f"{c['target_above']} patients start above 20 mmHg and {c['target_below']} below 0 mmHg."
    )
    if c["box_unsafe"] is None:
        return line
    if not c["box_unsafe"]:
        return line + " Every patient has a speed inside the box that starts it within 0-20 mmHg."
    return line + (
        f" {c['box_unsafe']} of {len(p)} patients have no speed inside the box (on the tuning grid) whose"
        f" preload is within 0-20 mmHg ({c['unsafe_above']} above 20 at every such speed,"
        f" {c['unsafe_below']} below 0, {c['unsafe_no_box']} with no"
        " speed inside the box): no tuning by the paper's rule starts them out of the hazards, so"
        " a preload controller holding their target cannot avoid an event."
    )


def _identity(config: dict[str, Any]) -> str:
    """The model's identity for the report's first line (`lvadcore.export.short_identity`); empty for
    the results of runs before the identity was recorded."""
    from lvadcore.export import short_identity

    ident = str(config.get("model_identity", ""))
    return f" (identity {short_identity(ident)})" if ident else ""


def markdown(ev: Evaluation) -> str:
    """Tables IV and V next to the paper's values, speed difference and tracking."""
    from lvadcore.evaluate import PAPER_LABELS, PAPER_TABLE4, PAPER_TABLE5
    from lvadcore.metrics import COLUMNS

    n_runs = int(ev.table5["runs"].iloc[0]) if len(ev.table5) else 0
    parts = [
        "# Sensorless control evaluation",
        "",
        f"Model `{ev.config['model']}`{_identity(ev.config)}; "
        f"{ev.config['cohort']['n_patients']} patients (seed "
        f"{ev.config['cohort']['seed']}, preset {ev.config['cohort']['preset']}) x "
        f"{len(ev.config['scenarios'])} scenarios; {ev.seconds:.1f} s.",
        "",
        _tuning_line(ev),
        "",
        "## Table IV: CNN estimate vs measured preload, controller-on beats of the estimated runs",
        "",
    ]
    rows = []
    for sc, r in ev.table4.iterrows():
        paper = PAPER_TABLE4.get(str(sc), {})
        rows.append(
            [PAPER_LABELS.get(str(sc), str(sc)), int(r["n"])]
            + [f"{_fmt(r[k])} ({_fmt(paper.get(k, math.nan))})" for k, _ in COLUMNS]
        )
    parts.append(_md_table(["scenario", "pairs", *[h + " ours (paper)" for _, h in COLUMNS]], rows))
    parts += ["", f"## Table V: hazards after t_control ({n_runs} runs per variant)", ""]
    rows = []
    for v, r in ev.table5.iterrows():
        paper = PAPER_TABLE5.get(str(v), {})
        rows.append(
            [
                v,
                int(r["runs_ok"]),
                f"{int(r['suction_runs'])} ({_fmt(paper.get('suction', '-'))})",
                int(r["suction_beats"]),
                f"{int(r['congestion_runs'])} ({_fmt(paper.get('congestion', '-'))})",
                int(r["congestion_beats"]),
                int(r["runs_target_inside"]),
                int(r["suction_runs_target_inside"]),
                int(r["congestion_runs_target_inside"]),
            ]
        )
    parts.append(
        _md_table(
            [
                "variant",
                "runs ok",
                "runs with suction (paper)",
                "suction beats",
                "runs with congestion (paper)",
                "congestion beats",
                "runs with target in 0-20",
                "of those with suction",
                "of those with congestion",
            ],
            rows,
        )
    )
    parts += ["", "## Mean abs(speed difference), measured vs estimated controller (rpm, t >= t_control)", ""]
    parts.append(_md_table(["scenario", "rpm"], [[k, v] for k, v in ev.speed_difference.items()]))
    parts += ["", "## Tracking (last 10 s) and time at the speed limits", ""]
    rows = [
        [
            *key,  # (scenario, variant)
            r["tracking_error"],
            r["feedback_tracking_error"],
            100 * r["share_at_min"],
            100 * r["share_at_max"],
            int(r["runs_ending_at_limit"]),
        ]
        for key, r in ev.tracking.iterrows()
        if isinstance(key, tuple)
    ]
    parts.append(
        _md_table(
            [
                "scenario",
                "variant",
                "mean abs(preload - target) (mmHg)",
                "mean abs(feedback - target) (mmHg)",
                "% at 1800",
                "% at 4000",
                "runs ending at a limit",
            ],
            rows,
        )
    )
    if ev.failures:
        parts += ["", "## Failed runs", ""] + [f"- {k}: {v}" for k, v in ev.failures.items()]
    return "\n".join(parts) + "\n"


__all__ = ["fig4", "markdown", "scenario_traces", "write_figures"]
