"""The report of `lvadcore reproduce`: report.md, a self-contained report.html and results.json.

The report is a list of blocks (headings, paragraphs, tables, figures) rendered twice: to markdown
(figures as PNG files under DIR/report/figures/) and to HTML (figures embedded as base64 data URIs,
no external file). Tables III-V show each of our figures with the paper's and the difference,
`ours (paper, ours - paper)`. results.json holds the same numbers under table3, table4, table5;
under screening how the test cohort was drawn (`lvadcore.screening`); under tuning the counts of
test patients whose start the speed tuning forces out of 0-20 mmHg; and under table5_other Table V
with the other speed tuning (`clinical` / `paper`) on the same seed, with its own tuning counts.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
import platform
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lvadcore import __version__, _core
from lvadcore.errors import InvalidValueError
from lvadcore.evaluate import PAPER_LABELS, PAPER_TABLE4, PAPER_TABLE5, VARIANTS, tuning_counts
from lvadcore.export import short_identity
from lvadcore.metrics import COLUMNS, agreement, implied_mean
from lvadcore.recalibration import SLOPE_RANGE

#: Paper Table III (10-fold CV on 100 patients x 6 scenarios x 4 speeds).
PAPER_TABLE3: dict[str, dict[str, float]] = {
    "1": {"r": 0.98, "rmse": 1.00, "rpc": 1.97, "cv_pct": 17.17, "bias": -0.09},
    "2": {"r": 0.98, "rmse": 0.83, "rpc": 1.64, "cv_pct": 14.37, "bias": -0.02},
    "3": {"r": 0.99, "rmse": 0.85, "rpc": 1.67, "cv_pct": 14.71, "bias": 0.06},
    "4": {"r": 0.99, "rmse": 0.70, "rpc": 1.39, "cv_pct": 12.24, "bias": 0.05},
    "5": {"r": 0.99, "rmse": 0.80, "rpc": 1.57, "cv_pct": 13.85, "bias": 0.03},
    "6": {"r": 0.99, "rmse": 0.80, "rpc": 1.57, "cv_pct": 13.78, "bias": -0.01},
    "7": {"r": 0.99, "rmse": 0.88, "rpc": 1.73, "cv_pct": 15.29, "bias": 0.07},
    "8": {"r": 0.98, "rmse": 1.13, "rpc": 2.21, "cv_pct": 19.57, "bias": 0.07},
    "9": {"r": 0.98, "rmse": 0.95, "rpc": 1.87, "cv_pct": 16.44, "bias": 0.02},
    "10": {"r": 0.99, "rmse": 0.89, "rpc": 1.76, "cv_pct": 15.52, "bias": 0.04},
    "average": {"r": 0.99, "rmse": 0.88, "rpc": 1.73, "cv_pct": 15.29, "bias": 0.02},
}
#: The mean preload (mmHg) that Table III's average RPC and CV imply (`metrics.implied_mean`): 5.77.
PAPER_TABLE3_LEVEL = implied_mean(PAPER_TABLE3["average"]["rpc"], PAPER_TABLE3["average"]["cv_pct"])
KEYS = [k for k, _ in COLUMNS]
T5_KEYS = ("suction_runs", "congestion_runs")
T5_INSIDE = ("runs_target_inside", "suction_runs_target_inside", "congestion_runs_target_inside")
T5_INLET = ("inlet_suction_runs", "inlet_suction_beats")
HQ_SPEEDS = (1800.0, 2200.0, 2600.0, 3000.0, 3400.0, 4000.0)
PV_SPEEDS = (0.0, 2000.0, 2600.0, 3200.0)
PV_SECONDS = 20.0


@dataclass
class Figure:
    name: str
    caption: str
    png: bytes


Block = tuple[
    str, Any
]  # ("h2" | "h3" | "p" | "pre", text), ("table", (header, rows)), ("md", text), ("fig", Figure)


# ---------------------------------------------------------------------------------------- numbers


def _f(v: Any) -> float:
    return math.nan if v is None else float(v)


def _compare(ours: dict[str, Any], paper: dict[str, float], keys: list[str]) -> dict[str, dict[str, float]]:
    o = {k: _f(ours.get(k)) for k in keys}
    p = {k: _f(paper.get(k)) for k in keys}
    return {"ours": o, "paper": p, "difference": {k: o[k] - p[k] for k in keys}}


def _table5_of(ev: dict[str, Any]) -> dict[str, Any]:
    """Table V of an evaluation's results.json: ours, the paper's and ours - paper per variant."""
    t5 = {}
    keys = ("runs", "runs_ok", *T5_KEYS, "suction_beats", "congestion_beats", *T5_INLET, *T5_INSIDE)
    for var, m in ev["table5"].items():
        paper = PAPER_TABLE5.get(var, {})
        ours = {k: _count(m.get(k)) for k in keys}
        p5 = {
            "suction_runs": _count(paper.get("suction")),
            "congestion_runs": _count(paper.get("congestion")),
        }
        t5[var] = {"ours": ours, "paper": p5, "difference": {k: ours[k] - p5[k] for k in T5_KEYS}}
    return t5


def _other_tuning(root: Path) -> dict[str, Any] | None:
    """Table V and the tuning counts of the evaluation under the other speed tuning (the evaluate
    stage's DIR/evaluate/<tuning>/), None where it was not run."""
    for name in ("paper", "clinical"):
        f = root / "evaluate" / name / "results.json"
        if f.is_file():
            ev = json.loads(f.read_text(encoding="utf-8"))
            return {
                "tuning_rule": name,
                "table5": _table5_of(ev),
                "tuning": _tuning(ev.get("patients", [])),
                "screening": _screening(ev),
            }
    return None


def _screening(ev: dict[str, Any]) -> dict[str, Any] | None:
    """The test cohort's draw (`lvadcore.screening.Screening.to_dict`) without its per-draw lists."""
    sc = ev.get("config", {}).get("screening")
    if not sc:
        return None
    return {k: v for k, v in sc.items() if k not in ("accepted_draws", "rejected_draws")}


def tables(root: Path) -> dict[str, Any]:
    """table3, table4, table5 and the speed difference: ours, the paper's and ours - paper."""
    cv = json.loads((root / "cv" / "cv.json").read_text(encoding="utf-8"))
    ev = json.loads((root / "evaluate" / "results.json").read_text(encoding="utf-8"))
    folds = [
        {"fold": i + 1, "n": int(m["n"]), **_compare(m, PAPER_TABLE3.get(str(i + 1), {}), KEYS)}
        for i, m in enumerate(cv["fold_metrics"])
    ]
    t3 = {
        "mode": cv["mode"],
        "windows": cv["windows"],
        "folds": folds,
        "average": _compare(cv["average"], PAPER_TABLE3["average"], KEYS),
        "pooled": {k: _f(cv["pooled"][k]) for k in [*KEYS, "n"]},
    }
    t4 = {
        sc: {"n": int(_f(m.get("n"))), **_compare(m, PAPER_TABLE4.get(sc, {}), KEYS)}
        for sc, m in ev["table4"].items()
    }
    return {
        "table3": t3,
        "table4": t4,
        "table5": _table5_of(ev),
        "speed_difference": ev["speed_difference"],
        "screening": _screening(ev),
        "tuning": _tuning(ev.get("patients", [])),
        "table5_other": _other_tuning(root),
    }


def _tuning(patients: list[dict[str, Any]]) -> dict[str, Any]:
    """The test patients whose target lies outside 0-20 mmHg, and those whom no speed inside the
    CO/MAP box starts within it (None for the results of an evaluation before `box_safe` existed):
    `lvadcore.evaluate.tuning_counts` of the evaluation's patient records."""
    import pandas as pd

    c = tuning_counts(pd.DataFrame.from_records(patients))
    return {
        "patients": c["patients"],
        "target_outside": c["target_above"] + c["target_below"],
        "box_unsafe": c["box_unsafe"],
    }


def _screening_note(sc: dict[str, Any] | None) -> list[tuple[str, str]]:
    """The sentence before Table V on how the test cohort was drawn."""
    if not sc:
        return []
    if sc["tuning"] == "paper":
        return [("p", f"Speed tuning `paper` (the printed rule): all {sc['accepted']} drawn patients kept.")]
    band = sc.get("band") or [math.nan, math.nan]
    why = ", ".join(f"{r} {n}" for r, n in sc["rejections"].items() if n) or "none"
    return [
        (
            "p",
            f"Speed tuning `clinical`: a test patient is admitted when a tuning-grid speed puts them "
            f"inside the CO/MAP box with preload {band[0]:g}-{band[1]:g} mmHg. {sc['drawn']} draws, "
            f"{sc['accepted']} accepted, {sc['rejected']} rejected ({why}).",
        )
    ]


def _other_table5(other: dict[str, Any] | None) -> list[Block]:
    """Table V on the same seed under the other speed tuning, with its count of unsafe starts."""
    if not other:
        return []
    name = other["tuning_rule"]
    t = other["tuning"]
    unsafe = (
        ""
        if t["box_unsafe"] is None
        else f" {t['box_unsafe']} of them have no speed inside the box that starts them within 0-20 mmHg."
    )
    return [
        ("h3", f"Table V under the `{name}` speed tuning (same seed)"),
        *_screening_note(other.get("screening")),
        ("table", _table5(other["table5"])),
        (
            "p",
            f"Of its {t['patients']} test patients, {t['target_outside']} start the controller with a "
            f"target outside 0-20 mmHg.{unsafe}",
        ),
    ]


def _tuning_note(tuning: dict[str, Any] | None) -> list[tuple[str, str]]:
    """The paragraph under Table V on the events that the speed tuning forces."""
    if not tuning or not tuning["patients"] or tuning["box_unsafe"] is None:
        return []
    return [
        (
            "p",
            f"Of the {tuning['patients']} test patients, {tuning['target_outside']} start the controller "
            f"with a target outside 0-20 mmHg, and {tuning['box_unsafe']} have no speed inside the CO/MAP "
            "box (on the tuning grid) that starts them within it: a preload controller holding the "
            "target cannot avoid an event in their runs (docs/model.md, assumption 23).",
        )
    ]


def _count(v: Any) -> Any:
    """An event count as int; NaN where there is none (the paper has no constant-speed row)."""
    return math.nan if v is None or not math.isfinite(float(v)) else int(v)


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _cell(c: dict[str, dict[str, float]], k: str) -> str:
    o, p, d = c["ours"][k], c["paper"][k], c["difference"][k]
    if not math.isfinite(p):
        return _fmt(o)
    return f"{_fmt(o)} ({_fmt(p)}, {'+' if d >= 0 else ''}{_fmt(d)})"


# ---------------------------------------------------------------------------------------- figures


def _png(fig: Any) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def _agreement_fig(root: Path) -> bytes:
    import matplotlib.pyplot as plt

    from lvadcore.metrics import bland_altman, scatter

    cv = np.load(root / "cv" / "predictions.npz")
    ev = np.load(root / "evaluate" / "pairs.npz")
    fig, axes = plt.subplots(2, 2, figsize=(10, 8.5))
    for row, (est, meas, what) in enumerate(
        (
            (cv["predicted"], cv["measured"], "CV, out of fold"),
            (ev["estimated"], ev["measured"], "unseen, closed loop"),
        )
    ):
        if len(est) < 2:
            continue
        m = agreement(est, meas)
        scatter(est, meas, ax=axes[row, 0], title=f"{what}: R {m['r']:.3f}, RMSE {m['rmse']:.2f} mmHg")
        bland_altman(
            est, meas, ax=axes[row, 1], title=f"{what}: bias {m['bias']:.2f}, RPC {m['rpc']:.2f} mmHg"
        )
    fig.tight_layout()
    return _png(fig)


def _windows_fig(root: Path, fs: float) -> bytes:
    import matplotlib.pyplot as plt

    d = np.load(root / "cv" / "examples.npz")
    x = d["x"]
    t = (np.arange(x.shape[1]) - (x.shape[1] - 1)) / fs
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i in range(len(x)):
        ax.plot(
            t,
            x[i],
            linewidth=0.9,
            label=f"preload {d['y'][i]:.1f} mmHg ({d['scenario'][i]}, {d['speed'][i]:.0f} rpm)",
        )
    ax.set_xlabel("time before the flow peak (s)")
    ax.set_ylabel("pump flow (L/min)")
    ax.set_title("CNN input windows: pump flow ending at a detected peak, labelled with the beat's preload")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


def _hq_fig(preset: str) -> bytes:
    import matplotlib.pyplot as plt

    params = list(_core.preset_values(preset))
    q = np.linspace(0.0, 10.0, 101)
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for rpm in HQ_SPEEDS:
        h = np.asarray(_core.pump_head(params, q.tolist(), rpm))
        ax.plot(q, h, label=f"{rpm:.0f} rpm")
    ax.set_ylim(bottom=0)
    ax.set_xlabel("pump flow (L/min)")
    ax.set_ylabel("head (mmHg)")
    ax.set_title(f"HVAD HQ curves (preset '{preset}')")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def _pv_fig(preset: str) -> bytes:
    import matplotlib.pyplot as plt

    from lvadcore.patient import Patient
    from lvadcore.plots import pv_loop
    from lvadcore.simulate import simulate

    patient = Patient.from_preset(preset)
    fig, ax = plt.subplots(figsize=(6, 5))
    for rpm in PV_SPEEDS:
        pv_loop(
            ax,
            simulate(patient, speed=rpm, duration=PV_SECONDS),
            label="pump off" if rpm == 0 else f"{rpm:.0f} rpm",
        )
    ax.set_title(f"LV pressure-volume loops, nominal '{preset}' patient (last beat of {PV_SECONDS:.0f} s)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def figures(cfg: Any, root: Path) -> list[Figure]:
    import matplotlib

    matplotlib.use("Agg")
    ev = root / "evaluate"
    out = []
    if (ev / "fig4.png").is_file():
        out.append(
            Figure(
                "fig4",
                "Fig. 4 replica: FFDL-MFAC with measured and with estimated preload (falling SVR)",
                (ev / "fig4.png").read_bytes(),
            )
        )
    out.append(
        Figure(
            "agreement",
            "Estimated vs measured preload and Bland-Altman: CV (top), unseen closed loop (bottom)",
            _agreement_fig(root),
        )
    )
    for sc in cfg["test_cohort"]["scenarios"]:
        p = ev / f"traces_{sc}.png"
        if p.is_file():
            out.append(
                Figure(
                    f"traces_{sc}",
                    f"Preload and speed of every test patient: {PAPER_LABELS.get(sc, sc)}",
                    p.read_bytes(),
                )
            )
    out.append(Figure("windows", "Example CNN input windows", _windows_fig(root, float(_core.DEFAULT_FS))))
    out.append(Figure("hq", "HQ curves of the default pump", _hq_fig(cfg["study"]["preset"])))
    out.append(
        Figure("pv_loops", "Pressure-volume loops of the nominal patient", _pv_fig(cfg["study"]["preset"]))
    )
    return out


# ----------------------------------------------------------------------------- document and output


#: The packaged copy of docs/model.md's two tables, for installations without the source tree
#: (`python scripts/sync_model_tables.py` writes it; tests/test_reproduce.py checks it is current).
PACKAGED_TABLES = Path(__file__).resolve().parent / "data" / "model_tables.md"


def model_tables(text: str) -> dict[str, str]:
    """The Assumptions table and the calibration-changes table of a docs/model.md text."""
    out = {}
    m = re.search(r"^## Assumptions.*?\n(\|.*?)(?:\n\n|\Z)", text, flags=re.S | re.M)
    if m:
        out["assumptions"] = m.group(1).strip()
    m = re.search(r"^(\| parameter \| reference \| default \|.*?)(?:\n\n|\Z)", text, flags=re.S | re.M)
    if m:
        out["calibration"] = m.group(1).strip()
    return out


def packaged_tables_text(tables: dict[str, str]) -> str:
    """The text of `PACKAGED_TABLES` for the tables of `model_tables`."""
    return (
        "<!-- Generated from docs/model.md by scripts/sync_model_tables.py; do not edit. -->\n\n"
        "## Assumptions\n\n" + tables.get("assumptions", "") + "\n\n" + tables.get("calibration", "") + "\n"
    )


def model_docs() -> dict[str, str]:
    """docs/model.md's assumptions and calibration tables: from the source tree when there is one,
    else from the copy shipped in the package."""
    path = Path(__file__).resolve().parents[2] / "docs" / "model.md"
    if path.is_file():
        return model_tables(path.read_text(encoding="utf-8"))
    if PACKAGED_TABLES.is_file():
        return model_tables(PACKAGED_TABLES.read_text(encoding="utf-8"))
    return {}


def versions() -> dict[str, str]:
    import torch

    return {
        "lvadcore": __version__,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "torch": torch.__version__,
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": str(os.cpu_count()),
    }


def _stage_rows(records: dict[str, dict[str, Any]]) -> list[list[str]]:
    return [
        [
            s,
            "skipped (unchanged)" if r.get("skipped") else "ran",
            f"{float(r['seconds']):.1f}",
            str(r.get("finished", "")),
            f"{float(r['host_probe_ms']):.1f}" if "host_probe_ms" in r else "",
            str(r["fingerprint"])[:12],
        ]
        for s, r in records.items()
    ]


def _intro(cfg: Any, t3: dict[str, Any]) -> str:
    tc, te, tr = cfg["train_cohort"], cfg["test_cohort"], cfg["training"]
    wd = float(tr["weight_decay"])
    optimiser = f"AdamW (decoupled weight decay {wd:g})" if wd > 0 else "Adam"
    lo, hi = SLOPE_RANGE
    recal = (
        ", each network's output recalibrated on its training windows (kept as trained where the "
        f"fitted slope is outside {lo:g}-{hi:g})"
        if tr["recalibrate_output"]
        else ""
    )
    conditions = f"{len(tc['scenarios'])} scenarios x {len(tc['speeds'])} speeds"
    design = (
        f"{tc['patients']} patients, one each of the {conditions} conditions"
        if tc["design"] == "single"
        else f"{tc['patients']} patients x {conditions}"
    )
    return (
        f"Training cohort: {design} (seed {tc['seed']}). CNN: {t3['mode']} {len(t3['folds'])}-fold "
        f"cross-validation on {t3['windows']} windows, {tr['iterations']} {optimiser} iterations at "
        f"batch {tr['batch_size']}{recal}. Unseen test cohort: {te['patients']} patients x "
        f"{len(te['scenarios'])} scenarios (seed {te['seed']}). Each cell reads ours (paper, ours - "
        "paper). The paper's study is 100 x 6 x 4 training runs and 30 x 6 test patients; a smaller "
        "study is not expected to match it."
    )


def _level(t3: dict[str, Any]) -> str:
    """The preload level of the windows beside the paper's, which its RPC and CV imply."""
    try:
        ours = implied_mean(t3["pooled"]["rpc"], t3["pooled"]["cv_pct"])
    except InvalidValueError:  # no spread or no positive level to read
        ours = math.nan
    return (
        f"Mean preload of the pairs {_fmt(ours)} mmHg; the paper's RPC and CV put its own at "
        f"{_fmt(PAPER_TABLE3_LEVEL)} mmHg (mean = RPC / 1.96 / CV), and RMSE and RPC grow with the preload "
        "(`scripts/label_level.py` compares the folds at the paper's level)."
    )


def _table3(t3: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    rows = [[str(f["fold"]), *[_cell(f, k) for k in KEYS], str(f["n"])] for f in t3["folds"]]
    rows.append(["Average", *[_cell(t3["average"], k) for k in KEYS], ""])
    return ["Fold", *[h for _, h in COLUMNS], "windows"], rows


def _table4(t4: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    rows = [[PAPER_LABELS.get(sc, sc), *[_cell(c, k) for k in KEYS], str(c["n"])] for sc, c in t4.items()]
    return ["Scenario", *[h for _, h in COLUMNS], "pairs"], rows


def _table5(t5: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    header = [
        "Methodology",
        "runs",
        "runs with suction",
        "runs with congestion",
        "suction beats",
        "congestion beats",
        "runs (beats) with inlet suction",
        "runs with target in 0-20 mmHg",
        "of those: suction, congestion",
    ]
    rows = [
        [
            v,
            _fmt(c["ours"]["runs_ok"]),
            _cell(c, "suction_runs"),
            _cell(c, "congestion_runs"),
            _fmt(c["ours"]["suction_beats"]),
            _fmt(c["ours"]["congestion_beats"]),
            f"{_fmt(c['ours']['inlet_suction_runs'])} ({_fmt(c['ours']['inlet_suction_beats'])})",
            _fmt(c["ours"]["runs_target_inside"]),
            ", ".join(_fmt(c["ours"][k]) for k in T5_INSIDE[1:]),
        ]
        for v, c in t5.items()
        if v in VARIANTS
    ]
    return header, rows


def reference_info(records: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The reference stage's record (`lvadcore.reproduce._reference`), None where it did not run."""
    info = records.get("reference", {}).get("info")
    return info if isinstance(info, dict) and info.get("model") not in (None, "off") else None


def _reference(cfg: Any, t: dict[str, Any], ref: dict[str, Any]) -> list[Block]:
    name = Path(str(ref["model"])).name
    if "refused" in ref:
        return [
            ("h2", "Reference CNN on the same test cohort"),
            ("p", f"Not evaluated: {name} was refused on this test cohort ({ref['refused']})."),
        ]
    own = {k: t["table4"]["all"]["ours"][k] for k in KEYS}
    est = t["table5"]["estimated"]["ours"]
    trained = f", trained on {ref['train_patients']} patients" if ref.get("train_patients") else ""
    rows = [
        [
            f"this reproduction ({cfg['train_cohort']['patients']} training patients)",
            *[_fmt(own[k]) for k in KEYS],
            _fmt(est["suction_runs"]),
            _fmt(est["congestion_runs"]),
        ],
        [
            f"{name} ({short_identity(str(ref['identity']))}{trained})",
            *[_fmt(_f(ref["all"].get(k))) for k in KEYS],
            _fmt(ref["table5"]["estimated"]["suction_runs"]),
            _fmt(ref["table5"]["estimated"]["congestion_runs"]),
        ],
    ]
    header = ["CNN", *[h for _, h in COLUMNS], "estimated runs with suction", "with congestion"]
    return [
        ("h2", "Reference CNN on the same test cohort"),
        (
            "p",
            "Table IV (all scenarios) and the estimated-preload rows of Table V with the reference CNN "
            "(`[reference] model`) in the closed loop in place of this reproduction's, on the same "
            "patients, scenarios, protocol and controller. It tells the estimator's share of the "
            "results from the cohort's.",
        ),
        ("table", (header, rows)),
    ]


def blocks(
    cfg: Any, t: dict[str, Any], figs: list[Figure], records: dict[str, dict[str, Any]], config_toml: str
) -> list[Block]:
    """The report's content, in order."""
    t3 = t["table3"]
    speed = ", ".join(f"{PAPER_LABELS.get(k, k)} {_fmt(v, 1)}" for k, v in t["speed_difference"].items())
    b: list[Block] = [
        ("h1", "lvadcore reproduction of Fetanat et al. (sensorless LVAD control with a preload CNN)"),
        ("p", _intro(cfg, t3)),
        ("h2", "Table III: CNN preload estimate, cross-validation per fold"),
        ("table", _table3(t3)),
        (
            "p",
            "Pooled over every out-of-fold window: "
            + ", ".join(f"{h} {_fmt(t3['pooled'][k])}" for k, h in COLUMNS)
            + ". "
            + _level(t3),
        ),
        ("h2", "Table IV: CNN estimate vs measured preload in the closed loop, unseen patients"),
        (
            "p",
            "Estimated-preload FFDL-MFAC runs: every CNN estimate at or after t_control, with its beat's "
            "preload.",
        ),
        ("table", _table4(t["table4"])),
        ("h2", "Table V: runs with suction (preload < 0 mmHg) or congestion (> 20 mmHg) after t_control"),
        *_screening_note(t.get("screening")),
        ("table", _table5(t["table5"])),
        (
            "p",
            "Inlet suction: beats in which the pump's inlet suction is active in the model (LV pressure "
            f"below p_suc for at least {_core.INLET_SUCTION_MIN_S * 1e3:g} ms), which begins while "
            "LVEDP is still positive; the paper's columns count preload < 0 mmHg.",
        ),
        *_tuning_note(t.get("tuning")),
        *_other_table5(t.get("table5_other")),
        ("p", f"Mean |speed(measured) - speed(estimated)| after t_control, rpm: {speed}."),
    ]
    ref = reference_info(records)
    if ref is not None:
        b += _reference(cfg, t, ref)
    b += [("h2", "Figures")]
    b += [("fig", f) for f in figs]
    docs = model_docs()
    b += [("h2", "Model assumptions (docs/model.md)")]
    b += (
        [("md", docs["assumptions"])]
        if "assumptions" in docs
        else [("p", "docs/model.md is not in this installation.")]
    )
    if "calibration" in docs:
        b += [
            ("h3", "Calibration: the default preset's changes to the reference values"),
            ("md", docs["calibration"]),
        ]
    v = versions()
    b += [
        ("h2", "Run"),
        (
            "p",
            "Host probe: the median time of a 120 s simulation of the default patient at 2600 rpm, "
            "timed before each stage. On a shared machine it tells whether a slow stage met a slow host.",
        ),
        (
            "table",
            (
                ["stage", "this run", "seconds", "finished (UTC)", "host probe (ms)", "fingerprint"],
                _stage_rows(records),
            ),
        ),
        ("table", (["item", "value"], [[k, val] for k, val in v.items()])),
        ("h2", "Configuration"),
        ("pre", config_toml),
    ]
    return b


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    esc = [[c.replace("|", "\\|") for c in r] for r in rows]
    return "\n".join(
        [
            "| " + " | ".join(header) + " |",
            "|" + "---|" * len(header),
            *("| " + " | ".join(r) + " |" for r in esc),
        ]
    )


def to_markdown(bs: list[Block], fig_dir: str) -> str:
    out = []
    for kind, x in bs:
        if kind in ("h1", "h2", "h3"):
            out.append("#" * int(kind[1]) + " " + x)
        elif kind == "p":
            out.append(x)
        elif kind == "pre":
            out.append("```toml\n" + x.rstrip("\n") + "\n```")
        elif kind == "table":
            out.append(_md_table(*x))
        elif kind == "md":
            out.append(x)
        elif kind == "fig":
            out.append(f"![{x.caption}]({fig_dir}/{x.name}.png)\n\n*{x.caption}*")
    return "\n\n".join(out) + "\n"


def _inline(text: str) -> str:
    return re.sub(r"`([^`]*)`", r"<code>\1</code>", html.escape(text, quote=False))


def _html_table(header: list[str], rows: list[list[str]], inline: bool = False) -> str:
    fmt = _inline if inline else html.escape
    head = "".join(f"<th>{fmt(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{fmt(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _parse_md_table(text: str) -> tuple[list[str], list[list[str]]]:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("|")]
    split = [[c.strip() for c in re.split(r"(?<!\\)\|", ln.strip("|"))] for ln in lines]
    return split[0], [r for r in split[2:]]


CSS = (
    "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:1em 0;font-size:0.85em}"
    "th,td{border:1px solid #ccc;padding:3px 7px}th{background:#f0f0f0}img{max-width:100%}"
    "pre{background:#f7f7f7;padding:1em;overflow-x:auto;font-size:0.8em}"
    "figure{margin:1.5em 0}figcaption{font-style:italic;color:#555}"
)


def to_html(bs: list[Block]) -> str:
    out = []
    for kind, x in bs:
        if kind in ("h1", "h2", "h3"):
            out.append(f"<{kind}>{html.escape(x)}</{kind}>")
        elif kind == "p":
            out.append(f"<p>{_inline(x)}</p>")
        elif kind == "pre":
            out.append(f"<pre>{html.escape(x)}</pre>")
        elif kind == "table":
            out.append(_html_table(*x))
        elif kind == "md":
            out.append(_html_table(*_parse_md_table(x), inline=True))
        elif kind == "fig":
            data = base64.b64encode(x.png).decode("ascii")
            out.append(
                f'<figure><img alt="{html.escape(x.name)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(x.caption)}</figcaption></figure>"
            )
    head = (
        f'<head><meta charset="utf-8"><title>lvadcore reproduction report</title><style>{CSS}</style></head>'
    )
    return f'<!DOCTYPE html>\n<html lang="en">{head}\n<body>\n' + "\n".join(out) + "\n</body></html>\n"


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write(cfg: Any, root: Path, records: dict[str, dict[str, Any]], sdir: Path) -> dict[str, Any]:
    """report.md, report.html and results.json in `root` (figure files in `sdir`/figures)."""
    t = tables(root)
    figs = figures(cfg, root)
    fig_dir = sdir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    for f in figs:
        (fig_dir / f"{f.name}.png").write_bytes(f.png)
    config_toml = (root / "config.toml").read_text(encoding="utf-8")
    bs = blocks(cfg, t, figs, records, config_toml)
    rel = os.path.relpath(fig_dir, root)
    (root / "report.md").write_text(to_markdown(bs, rel), encoding="utf-8")
    (root / "report.html").write_text(to_html(bs), encoding="utf-8")
    stages = {
        s: {
            "seconds": r["seconds"],
            "skipped": r.get("skipped", False),
            "fingerprint": r["fingerprint"],
            "host_probe_ms": r.get("host_probe_ms"),
        }
        for s, r in records.items()
    }
    doc = _plain(
        {
            **t,
            "config": cfg,
            "stages": stages,
            "versions": versions(),
            "paper": {"table3": PAPER_TABLE3, "table4": PAPER_TABLE4, "table5": PAPER_TABLE5},
            "reference": reference_info(records),
        }
    )
    (root / "results.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return {"figures": [f.name for f in figs], "report": str((root / "report.html").resolve())}


__all__ = [
    "PAPER_TABLE3",
    "PAPER_TABLE3_LEVEL",
    "blocks",
    "figures",
    "model_docs",
    "tables",
    "to_html",
    "to_markdown",
    "write",
]
