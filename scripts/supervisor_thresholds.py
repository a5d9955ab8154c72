"""The clean-flow statistics behind the supervisor's flow thresholds (docs/reliability.md).

Runs the sensorless FFDL-MFAC (shipped CNN) on an unseen cohort x the six scenarios under the paper
protocol with the flow checks off (spike rejection, noise limit and suction test disabled, the other
checks on), then reports from t_control on:

* the largest sample-to-sample change of pump flow (the spike-rejection threshold must lie above it);
* the robust white-noise SD (median |second difference| / (0.6745 sqrt 6)) of the 600-sample CNN
  windows (the noise limit must lie above it);
* per beat (onset to next onset), the steepest sample-to-sample drop and rise of pump flow against
  the beat's preload: how often a drop above each threshold flags beats with preload < 0 mmHg
  (suction) and beats with preload >= 2 mmHg.

    python scripts/supervisor_thresholds.py [--patients 8] [--seed 1001]
"""

from __future__ import annotations

import argparse

import numpy as np

from lvadcore.batch import stream
from lvadcore.cohort import make_cohort
from lvadcore.control import ControllerConfig
from lvadcore.evaluate import _BC, _CH, paper_protocol
from lvadcore.export import DEFAULT_MODEL
from lvadcore.faults import Impairments, SupervisorConfig, controller_job
from lvadcore.scenarios import select

NOISE_UNIT = 0.6744897501960817 * np.sqrt(6.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--patients", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1001)
    args = ap.parse_args()
    proto = paper_protocol(None)
    cohort = make_cohort(args.patients, args.seed)
    pids = [p for p in range(cohort.n) if p not in cohort.invalid()]
    tuned = {
        pids[i]: r for i, r, _ in stream([proto.tune_job(cohort.params(p)) for p in pids], 0) if r is not None
    }
    cnn = ControllerConfig(feedback="cnn", model=str(DEFAULT_MODEL))
    sup = SupervisorConfig(spike_lpm=0.0, max_flow_noise=0.0, suction_slope=0.0)
    jobs = []
    for p in tuned:
        for sc in select("all"):
            changes, shifts = sc.to_specs(cohort.base(p), proto.t_scenario)
            base = proto.protocol_job(cohort.params(p), tuned[p]["speed"], changes, shifts)
            jobs.append(base | {"kind": "closed_loop", "controller": controller_job(cnn, sup, Impairments())})
    dq_max, noise, beats_out = [], [], []
    for _, res, err in stream(jobs, 0):
        if res is None:
            raise SystemExit(f"run failed: {err}")
        q = np.asarray(res["channels"])[_CH["q_p"]]
        fs = float(res["fs"])
        k0 = int(proto.t_control * fs)
        dq_max.append(float(np.abs(np.diff(q[k0:])).max()))
        est = np.asarray(res["estimates"]).reshape(-1, 4)
        for tp in est[:, 0]:
            kp = round(tp * fs)
            if tp >= proto.t_control and kp >= 599:
                noise.append(np.median(np.abs(np.diff(q[kp - 599 : kp + 1], 2))) / NOISE_UNIT)
        beats = np.asarray(res["beats"]).reshape(-1, len(_BC))
        for b in beats:
            t0, dur, pre = b[_BC["t_onset"]], b[_BC["duration"]], b[_BC["preload"]]
            k, n = round(t0 * fs), round(dur * fs)
            if t0 < proto.t_control or n < 10 or k + n > len(q):
                continue
            d = np.diff(q[k : k + n])
            beats_out.append((pre, float((-d).max()), float(d.max())))
    f = np.array(beats_out)
    pre, drop, rise = f.T
    suc, high = pre < 0.0, pre >= 2.0
    nz = np.asarray(noise)
    print(f"{len(jobs)} runs, {len(f)} beats from t_control on ({int(suc.sum())} with preload < 0 mmHg)")
    print(f"largest sample-to-sample flow change: {max(dq_max):.2f} L/min")
    print(
        f"robust noise SD of {len(nz)} CNN windows: median {np.median(nz):.4f}, "
        f"99th percentile {np.percentile(nz, 99):.4f}, max {nz.max():.4f} L/min"
    )
    print(f"largest one-sample rise within a beat: {rise.max():.2f} L/min")
    for thr in (0.8, 1.0, 1.2, 1.5):
        det = drop > thr
        tpr = det[suc].mean() if suc.any() else float("nan")
        print(
            f"drop > {thr:.1f} L/min per sample ({thr * 200:.0f} L/min/s at 200 Hz): "
            f"{100 * tpr:.1f} % of beats with preload < 0, {100 * det[high].mean():.2f} % of beats >= 2 mmHg"
        )


if __name__ == "__main__":
    main()
