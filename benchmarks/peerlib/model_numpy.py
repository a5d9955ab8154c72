"""lvadcore's model equations written the way a Python user would: a scalar right-hand side for
`scipy.integrate.solve_ivp` (docs/model.md, ../shared/model-reference.md sections 3-4).

The same 13 states as the Rust core, in the same order:
`[V_la, V_lv, V_ao, V_sa, V_sv, V_vc, V_ra, V_rv, V_pa, V_pu, Q_ao, Q_pa, Q_p]`; the cardiac phase is
`t / t_c` (constant heart rate). The septum balance is solved by Newton at every call, warm-started
from the previous call; `rigid_septum=True` drops it (V_spt = 0, the svZeroDSolver loop).
Parameters are a dict keyed by `_core.parameter_table()` names (`Patient.to_dict()`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

ML_S_TO_L_MIN = 0.06
STATE_NAMES = (
    "v_la", "v_lv", "v_ao", "v_sa", "v_sv", "v_vc", "v_ra", "v_rv", "v_pa", "v_pu", "q_ao", "q_pa", "q_p",
)  # fmt: skip


def initial_state(p: Mapping[str, float]) -> NDArray[np.float64]:
    """The core's initial state (model-reference 3.9): guessed pressures and chamber volumes, the
    systemic veins take the rest of the total volume, all flows zero."""
    x = np.zeros(13)
    x[0], x[6], x[1], x[7] = 60.0, 60.0, 120.0, 120.0
    x[2] = p["vu_ao"] + 80.0 / p["e_ao"]
    x[3] = p["vu_sa"] + 80.0 / p["e_sa"]
    x[5] = p["vu_vc"] + 5.0 / p["e_vc"]
    x[8] = p["vu_pa"] + (15.0 - p["p_thor"]) / p["e_pa"]
    x[9] = p["vu_pu"] + (8.0 - p["p_thor"]) / p["e_pu"]
    x[4] = p["v_total"] - (x[:10].sum() - x[4])
    return x


def activation(p: Mapping[str, float], t: float) -> tuple[float, float]:
    """Ventricular and atrial activation (sin^2 pulses, Ursino systolic duration)."""
    t_c = p["t_c"]
    tau = t - math.floor(t / t_c) * t_c
    t_sys = p["t_sys0"] - p["k_sys"] / t_c
    e_v = math.sin(math.pi * tau / t_sys) ** 2 if tau < t_sys else 0.0
    a0 = t_c - p["t_a"]
    e_a = math.sin(math.pi * (tau - a0) / p["t_a"]) ** 2 if tau >= a0 else 0.0
    return e_v, e_a


def _wall(e: float, e_es: float, vd: float, p0: float, lam: float, v0: float, v: float) -> float:
    return e * e_es * (v - vd) + (1.0 - e) * p0 * (math.exp(lam * (v - v0)) - 1.0)


@dataclass
class Model:
    """Right-hand side with the septum warm start; `speed` in rpm, 0 = pump off (clamped branch)."""

    p: Mapping[str, float]
    speed: float = 0.0
    rigid_septum: bool = False
    v_spt: float = 5.0
    nfev: int = 0

    def septum(self, e_v: float, v_lv: float, v_rv: float) -> tuple[float, float, float]:
        """Solve P_spt(V_spt) = P_lvf(V_lv - V_spt) - P_rvf(V_rv + V_spt) by Newton."""
        p = self.p
        if self.rigid_septum:
            pl = _wall(e_v, p["e_es_lvf"], p["vd_lvf"], p["p0_lvf"], p["lambda_lvf"], p["v0_lvf"], v_lv)
            pr = _wall(e_v, p["e_es_rvf"], p["vd_rvf"], p["p0_rvf"], p["lambda_rvf"], p["v0_rvf"], v_rv)
            return 0.0, pl, pr
        vs = self.v_spt
        pl = pr = 0.0
        for _ in range(50):
            xs = math.exp(p["lambda_spt"] * (vs - p["v0_spt"]))
            xl = math.exp(p["lambda_lvf"] * (v_lv - vs - p["v0_lvf"]))
            xr = math.exp(p["lambda_rvf"] * (v_rv + vs - p["v0_rvf"]))
            ps = e_v * p["e_es_spt"] * (vs - p["vd_spt"]) + (1 - e_v) * p["p0_spt"] * (xs - 1)
            pl = e_v * p["e_es_lvf"] * (v_lv - vs - p["vd_lvf"]) + (1 - e_v) * p["p0_lvf"] * (xl - 1)
            pr = e_v * p["e_es_rvf"] * (v_rv + vs - p["vd_rvf"]) + (1 - e_v) * p["p0_rvf"] * (xr - 1)
            dps = e_v * p["e_es_spt"] + (1 - e_v) * p["p0_spt"] * p["lambda_spt"] * xs
            dpl = e_v * p["e_es_lvf"] + (1 - e_v) * p["p0_lvf"] * p["lambda_lvf"] * xl
            dpr = e_v * p["e_es_rvf"] + (1 - e_v) * p["p0_rvf"] * p["lambda_rvf"] * xr
            step = max(-20.0, min(20.0, (ps - pl + pr) / (dps + dpl + dpr)))
            vs -= step
            if abs(step) < 1e-10:
                break
        self.v_spt = vs
        return vs, pl, pr

    def derived(self, t: float, x: NDArray[np.float64] | list[float]) -> dict[str, float]:
        """Pressures (mmHg) and flows (mL/s) at (t, x)."""
        p = self.p
        e_v, e_a = activation(p, t)
        v_lv, v_rv = x[1], x[7]
        _, p_lvf, p_rvf = self.septum(e_v, v_lv, v_rv)
        p_thor = p["p_thor"]
        p_peri = p["p0_pcd"] * (math.exp(p["lambda_pcd"] * (v_lv + v_rv - p["v0_pcd"])) - 1.0) + p_thor
        d = {
            "p_lv": p_lvf + p_peri,
            "p_rv": p_rvf + p_peri,
            "p_la": _wall(e_a, p["e_es_la"], p["vd_la"], p["p0_la"], p["lambda_la"], p["v0_la"], x[0])
            + p_thor,
            "p_ra": _wall(e_a, p["e_es_ra"], p["vd_ra"], p["p0_ra"], p["lambda_ra"], p["v0_ra"], x[6])
            + p_thor,
            "p_ao": p["e_ao"] * (x[2] - p["vu_ao"]),
            "p_sa": p["e_sa"] * (x[3] - p["vu_sa"]),
            "p_sv": p["e_sv"] * (x[4] - p["vu_sv"]),
            "p_vc": p["e_vc"] * (x[5] - p["vu_vc"]),
            "p_pa": p["e_pa"] * (x[8] - p["vu_pa"]) + p_thor,
            "p_pu": p["e_pu"] * (x[9] - p["vu_pu"]) + p_thor,
        }
        d["q_mt"] = max(0.0, (d["p_la"] - d["p_lv"]) / p["r_mt"])
        d["q_av"] = max(0.0, (d["p_lv"] - d["p_ao"]) / p["r_av"])
        d["q_tc"] = max(0.0, (d["p_ra"] - d["p_rv"]) / p["r_tc"])
        d["q_pv"] = max(0.0, (d["p_rv"] - d["p_pa"]) / p["r_pv"])
        d["q_la_in"] = (d["p_pu"] - d["p_la"]) / p["r_la"]
        d["q_sa"] = (d["p_sa"] - d["p_sv"]) / p["r_sa"]
        d["q_sv"] = (d["p_sv"] - d["p_vc"]) / p["r_sv"]
        d["q_ra_in"] = (d["p_vc"] - d["p_ra"]) / p["r_ra"]
        d["q_p"] = x[12] if self.speed > 0 else 0.0
        return d

    def rhs(self, t: float, x: NDArray[np.float64]) -> list[float]:
        """dx/dt for solve_ivp."""
        self.nfev += 1
        p = self.p
        d = self.derived(t, x)
        q_p = d["q_p"]
        if self.speed > 0:
            w = self.speed
            head = p["hq_a"] * w * w - p["hq_c"] * w * q_p - p["hq_b"] * q_p * abs(q_p)
            r_suc = 0.0
            if d["p_lv"] < p["p_suc"]:
                r_suc = min(p["alpha_suc"] * (p["p_suc"] - d["p_lv"]), p["r_suc_max"])
            dq_p = (d["p_lv"] - d["p_ao"] + head - (p["r_in"] + p["r_out"] + r_suc) * q_p) / (
                p["l_in"] + p["l_out"] + p["l_p"]
            )
        else:
            dq_p = 0.0
        q_ao, q_pa = x[10], x[11]
        return [
            d["q_la_in"] - d["q_mt"],
            d["q_mt"] - d["q_av"] - q_p,
            d["q_av"] + q_p - q_ao,
            q_ao - d["q_sa"],
            d["q_sa"] - d["q_sv"],
            d["q_sv"] - d["q_ra_in"],
            d["q_ra_in"] - d["q_tc"],
            d["q_tc"] - d["q_pv"],
            d["q_pv"] - q_pa,
            q_pa - d["q_la_in"],
            (d["p_ao"] - d["p_sa"] - p["r_ao"] * q_ao) / p["l_ao"],
            (d["p_pa"] - d["p_pu"] - p["r_pa"] * q_pa) / p["l_pa"],
            dq_p,
        ]


CHANNELS = ("p_lv", "p_ao", "q_av", "q_mt", "q_p")


def simulate_ivp(
    p: Mapping[str, float],
    duration: float,
    *,
    method: str = "RK45",
    rtol: float = 1e-6,
    atol: float = 1e-6,
    fs: float = 200.0,
    speed: float = 0.0,
    rigid_septum: bool = False,
    max_step: float = math.inf,
) -> dict[str, object]:
    """Integrate with `solve_ivp` and return 200 Hz channels (mmHg, L/min like lvadcore), the wall
    time of the integration and the number of RHS calls."""
    from scipy.integrate import solve_ivp

    model = Model(p, speed=speed, rigid_septum=rigid_septum)
    n = round(duration * fs)
    t_eval = np.arange(n) / fs
    x0 = initial_state(p)
    t0 = time.perf_counter()
    sol = solve_ivp(
        model.rhs, (0.0, duration), x0, method=method, t_eval=t_eval, rtol=rtol, atol=atol, max_step=max_step
    )
    wall = time.perf_counter() - t0
    if not sol.success:
        raise RuntimeError(f"solve_ivp {method} rtol={rtol}: {sol.message}")
    chans: dict[str, list[float]] = {c: [] for c in CHANNELS}
    probe = Model(p, speed=speed, rigid_septum=rigid_septum)
    for i, t in enumerate(sol.t):
        d = probe.derived(float(t), sol.y[:, i])
        for c in CHANNELS:
            chans[c].append(d[c])
    out: dict[str, object] = {
        c: np.asarray(v) * (ML_S_TO_L_MIN if c.startswith("q_") else 1.0) for c, v in chans.items()
    }
    out.update(t=sol.t, wall_s=wall, nfev=model.nfev)
    return out
