"""Accuracy of a run against a reference, on the 200 Hz channels, over the last `window` seconds."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

ERROR_KEYS = ("map", "lvedp", "q_av", "q_mt", "q_p", "p_lv")
ERROR_LABELS = {
    "map": "MAP err mmHg",
    "lvedp": "LVEDP err mmHg",
    "q_av": "Q_av RMS L/min",
    "q_mt": "Q_mt RMS L/min",
    "q_p": "Q_p RMS L/min",
    "p_lv": "P_lv max mmHg",
}


def headline(ch: Mapping[str, Any], t_c: float, fs: float = 200.0, window: float = 10.0) -> dict[str, float]:
    """MAP (mean P_ao) and LVEDP (P_lv at the ventricular onsets t = k t_c, the core's definition)
    over the last `window` s; the onsets are taken at the nearest sample."""
    p_ao, p_lv = np.asarray(ch["p_ao"]), np.asarray(ch["p_lv"])
    n = p_ao.size
    start = n - round(window * fs)
    onsets = [round(k * t_c * fs) for k in range(int(n / (t_c * fs)) + 1)]
    onsets = [i for i in onsets if start <= i < n]
    return {"map_mmhg": float(p_ao[start:].mean()), "lvedp_mmhg": float(p_lv[onsets].mean())}


def errors(
    ch: Mapping[str, Any], ref: Mapping[str, Any], t_c: float, fs: float = 200.0, window: float = 10.0
) -> dict[str, float]:
    """|MAP - MAP_ref|, max |LVEDP - LVEDP_ref| over the beats, RMS of the valve- and pump-flow
    differences (a missing channel counts as 0: pump off) and the largest |P_lv - P_lv,ref|, all over
    the last `window` s."""
    n = min(np.asarray(ch["p_ao"]).size, np.asarray(ref["p_ao"]).size)
    start = n - round(window * fs)
    keys = ("p_ao", "p_lv", "q_av", "q_mt", "q_p")
    a = {k: np.asarray(ch[k])[:n] if k in ch else np.zeros(n) for k in keys}
    b = {k: np.asarray(ref[k])[:n] if k in ref else np.zeros(n) for k in keys}
    onsets = [i for i in (round(k * t_c * fs) for k in range(int(n / (t_c * fs)) + 1)) if start <= i < n]
    rms = {k: float(np.sqrt(np.mean((a[k][start:] - b[k][start:]) ** 2))) for k in ("q_av", "q_mt", "q_p")}
    return {
        "map": float(abs(a["p_ao"][start:].mean() - b["p_ao"][start:].mean())),
        "lvedp": float(np.max(np.abs(a["p_lv"][onsets] - b["p_lv"][onsets]))),
        "q_av": rms["q_av"],
        "q_mt": rms["q_mt"],
        "q_p": rms["q_p"],
        "p_lv": float(np.max(np.abs(a["p_lv"][start:] - b["p_lv"][start:]))),
    }


def at_least_as_accurate(a: Mapping[str, float], b: Mapping[str, float]) -> bool:
    """Every error of `a` is <= the same error of `b`."""
    return all(a[k] <= b[k] for k in ERROR_KEYS)
