"""The pump-off four-chamber loop of lvadcore in SimVascular svZeroDSolver's JSON input.

What maps one to one:

- the six vessel compartments (ao, sa, sv, vc, pa, pu) are `BloodVessel` capacitors C = 1/E; the
  block's series resistor sits before its capacitor and its inductor after it, so each vessel
  carries the resistance of the branch that feeds it and the inertance of the branch that leaves it
  (ao: L_ao; sa: R_ao; sv: R_sa; vc: R_sv; pa: L_pa; pu: R_pa). The two pure resistors vc -> ra
  (R_ra) and pu -> la (R_la) are `BloodVessel` blocks with C = L = 0;
- the four valves are `PiecewiseValve` (R = Rmin when P_in > P_out, else Rmax): our diodes with a
  forward resistance, with a closed-valve leak of dP / Rmax (Rmax = 1e6 mmHg s/mL: < 1e-4 mL/s);
- the four chambers are `ChamberElastanceInductorExponential` with `Impedance` 0:
  P = A(t) Emax (V - Vaso) + (1 - A(t)) Kxp (exp(Kxv (V - Vaso)) - 1), and the `half_cosine`
  activation A = sin^2(pi (tau - t_active) / t_twitch) is our sin^2 pulse: ventricles t_active 0,
  t_twitch T_sys = t_sys0 - k_sys / t_c; atria t_active t_c - t_a, t_twitch t_a;
- units are mmHg, mL, s throughout (svZeroDSolver is unit-agnostic).

What it cannot represent, and how the comparison handles it (`peer_params` makes the lvadcore
patient that is this loop, so both solve one model):

- no septum: V_lvf = V_lv, V_rvf = V_rv. lvadcore gets a near-rigid septum (E_es,spt 500 mmHg/mL,
  lambda_spt 5 /mL, P_0,spt 50 mmHg, V_d = V_0 = 0) and the numpy peer an exactly rigid one;
- no pericardium: lvadcore gets P_0,pcd = 0.001 mmHg, lambda_pcd = 1e-4 /mL (< 1e-5 mmHg);
- no intrathoracic pressure (pressures are relative to ground): P_thor = 0;
- one rest volume per chamber (Vaso) for both the ESPVR and the EDPVR: V_0 := V_d, with P_0 scaled
  by exp(lambda (V_d - V_0)) so the exponential keeps its value (the EDPVR moves by the constant
  P_0 (1 - exp(lambda (V_d - V_0))), 0.3-0.5 mmHg);
- vessel unstressed volumes do not exist (C P is the stressed volume): they only enter the initial
  state, which is ours, converted;
- the pump branch (the HVAD head curve, suction resistance) has no block: pump-off only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from .model_numpy import ML_S_TO_L_MIN, Model, initial_state

R_CLOSED = 1.0e6

_CHAMBERS = ("la", "lv", "ra", "rv")
# Compartment vessels: (block, resistance of the inflow branch, inertance of the outflow branch)
_VESSELS = (
    ("ao", None, "l_ao"),
    ("sa", "r_ao", None),
    ("sv", "r_sa", None),
    ("vc", "r_sv", None),
    ("pa", None, "l_pa"),
    ("pu", "r_pa", None),
)
_RESISTORS = (("vc_ra", "r_ra"), ("pu_la", "r_la"))
_VALVES = (
    ("mt", "r_mt", "la", "lv"),
    ("av", "r_av", "lv", "ao"),
    ("tc", "r_tc", "ra", "rv"),
    ("pv", "r_pv", "rv", "pa"),
)
_JUNCTIONS = (
    ("ao", "sa"),
    ("sa", "sv"),
    ("sv", "vc"),
    ("vc", "vc_ra"),
    ("vc_ra", "ra"),
    ("pa", "pu"),
    ("pu", "pu_la"),
    ("pu_la", "la"),
)


def peer_params(p: Mapping[str, float]) -> dict[str, float]:
    """The lvadcore parameter set that is the svZeroDSolver loop (module doc)."""
    q = dict(p)
    q.update(e_es_spt=500.0, lambda_spt=5.0, p0_spt=50.0, vd_spt=0.0, v0_spt=0.0)
    q.update(p0_pcd=0.001, lambda_pcd=1e-4, p_thor=0.0)
    for c in ("la", "ra", "lvf", "rvf"):
        q[f"p0_{c}"] = p[f"p0_{c}"] * math.exp(p[f"lambda_{c}"] * (p[f"vd_{c}"] - p[f"v0_{c}"]))
        q[f"v0_{c}"] = p[f"vd_{c}"]
    return q


def build_config(p: Mapping[str, float], dt: float, duration: float) -> dict[str, Any]:
    """svZeroDSolver input for `duration` s at step `dt` from lvadcore's initial state; `p` should
    come from `peer_params` (the fields the loop cannot hold are ignored)."""
    t_c = p["t_c"]
    pts = round(t_c / dt) + 1
    if abs((pts - 1) * dt - t_c) > 1e-9 * t_c:
        raise ValueError(f"dt {dt} must divide the cardiac period {t_c}")
    cycles = round(duration / t_c)
    t_sys = p["t_sys0"] - p["k_sys"] / t_c
    suffix = {"la": "la", "ra": "ra", "lv": "lvf", "rv": "rvf"}
    timing = {
        "la": (t_c - p["t_a"], p["t_a"]),
        "ra": (t_c - p["t_a"], p["t_a"]),
        "lv": (0.0, t_sys),
        "rv": (0.0, t_sys),
    }
    chambers = []
    for c in _CHAMBERS:
        s = suffix[c]
        t_active, t_twitch = timing[c]
        chambers.append(
            {
                "type": "ChamberElastanceInductorExponential",
                "name": c,
                "values": {
                    "Emax": p[f"e_es_{s}"],
                    "Impedance": 0.0,
                    "Kxp": p[f"p0_{s}"],
                    "Kxv": p[f"lambda_{s}"],
                    "Vaso": p[f"vd_{s}"],
                },
                "activation_function": {"type": "half_cosine", "t_active": t_active, "t_twitch": t_twitch},
            }
        )
    vessels = []
    for name, r, ind in _VESSELS:
        values = {"R_poiseuille": p[r] if r else 0.0, "C": 1.0 / p[f"e_{name}"], "L": p[ind] if ind else 0.0}
        vessels.append(_vessel(len(vessels), name, values))
    for name, r in _RESISTORS:
        vessels.append(_vessel(len(vessels), name, {"R_poiseuille": p[r], "C": 0.0, "L": 0.0}))
    valves = [
        {
            "type": "PiecewiseValve",
            "name": name,
            "params": {"Rmin": p[r], "Rmax": R_CLOSED, "upstream_block": up, "downstream_block": down},
        }
        for name, r, up, down in _VALVES
    ]
    junctions = [
        {
            "junction_name": f"j_{a}_{b}",
            "junction_type": "NORMAL_JUNCTION",
            "inlet_blocks": [a],
            "outlet_blocks": [b],
        }
        for a, b in _JUNCTIONS
    ]
    return {
        "simulation_parameters": {
            "number_of_cardiac_cycles": cycles,
            "number_of_time_pts_per_cardiac_cycle": pts,
            "cardiac_period": t_c,
            "output_all_cycles": True,
            # record at 200 Hz, as lvadcore does (every step when dt = 5 ms)
            "output_interval": max(1, round(1.0 / (200.0 * dt))),
            "output_variable_based": True,
            "steady_initial": False,
        },
        "boundary_conditions": [],
        "vessels": vessels,
        "chambers": chambers,
        "valves": valves,
        "junctions": junctions,
        "initial_condition": initial_condition(p),
    }


def _vessel(i: int, name: str, values: dict[str, float]) -> dict[str, Any]:
    return {
        "vessel_id": i,
        "vessel_length": 1.0,
        "vessel_name": name,
        "zero_d_element_type": "BloodVessel",
        "zero_d_element_values": values,
        "boundary_conditions": {},
    }


def initial_condition(p: Mapping[str, float]) -> dict[str, float]:
    """lvadcore's initial state in svZeroDSolver's variables: chamber volumes, node pressures and
    the (algebraic) branch flows consistent with them; vessel pressures are C-relative (stressed)."""
    x = initial_state(p)
    d = Model(p, rigid_septum=True).derived(0.0, x)
    pc = {k: d[f"p_{k}"] for k in ("ao", "sa", "sv", "vc", "pa", "pu", "la", "lv", "ra", "rv")}
    ic: dict[str, float] = {f"Vc:{c}": float(x[i]) for c, i in (("la", 0), ("lv", 1), ("ra", 6), ("rv", 7))}
    flow = {
        "ao": x[10],
        "sa": d["q_sa"],
        "sv": d["q_sv"],
        "vc": d["q_ra_in"],
        "vc_ra": d["q_ra_in"],
        "pa": x[11],
        "pu": d["q_la_in"],
        "pu_la": d["q_la_in"],
    }
    r_in = {name: r for name, r, _ in _VESSELS}
    for a, b in _JUNCTIONS:
        if b in r_in:  # a compartment: its capacitor seen through its inflow resistor
            p_node = pc[b] + (p[r_in[b]] * flow[a] if r_in[b] else 0.0)
        elif b in _CHAMBERS:
            p_node = pc[b]
        else:  # a pure resistor fed by a compartment without outflow inertance
            p_node = pc[a]
        ic[f"pressure:{a}:j_{a}_{b}"] = ic[f"pressure:j_{a}_{b}:{b}"] = float(p_node)
        ic[f"flow:{a}:j_{a}_{b}"] = ic[f"flow:j_{a}_{b}:{b}"] = float(flow[a])
    for name, _, up, down in _VALVES:
        q = d[f"q_{name}"]
        ic[f"flow:{up}:{name}"] = ic[f"flow:{name}:{down}"] = float(q)
        ic[f"pressure:{up}:{name}"] = float(pc[up])
        ic[f"pressure:{name}:{down}"] = float(pc[down])
    return ic


def run(config: dict[str, Any], fs: float = 200.0) -> dict[str, Any]:
    """Solve with svzerod and return lvadcore-like 200 Hz channels (mmHg, L/min) and the wall time
    of setup + solve + reading the four channels back."""
    import svzerod

    t0 = time.perf_counter()
    solver = svzerod.Solver(config)
    solver.run()
    raw = {
        "p_lv": solver.get_single_result("pressure:mt:lv"),
        "p_ao": solver.get_single_result("pressure:av:ao"),
        "q_av": solver.get_single_result("flow:lv:av"),
        "q_mt": solver.get_single_result("flow:la:mt"),
    }
    times = np.asarray(solver.get_times())
    wall = time.perf_counter() - t0
    stride = max(1, round(1.0 / fs / float(times[1] - times[0])))
    n = round(times[-1] * fs)
    out: dict[str, Any] = {}
    for k, v in raw.items():
        arr = np.asarray(v)[: n * stride : stride]
        out[k] = arr * (ML_S_TO_L_MIN if k.startswith("q_") else 1.0)
    out["q_p"] = np.zeros(n)
    sp = config["simulation_parameters"]
    steps = sp["number_of_cardiac_cycles"] * (sp["number_of_time_pts_per_cardiac_cycle"] - 1)
    out.update(t=times[: n * stride : stride], wall_s=wall, steps=steps)
    return out
