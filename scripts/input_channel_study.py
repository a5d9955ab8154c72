"""Does the CNN's error come from what the pump-flow window cannot tell, or from the network and its
training? Train the Fig. 3 network on one random CV fold of a `lvadcore reproduce` run with a second
input channel beside the pump flow, and compare its validation error by protocol phase with the
flow-only network trained by the same loop.

    python scripts/input_channel_study.py DIR [--fold 1] [--channels flow flow+p_ao flow+speed]
        [--iterations 1000] [--seed 0] [--transient 15] [--workers 2] [--json FILE]

Second channels (the same 600 samples as the flow window, from the run files):
  p_ao   aortic pressure: an oracle, no implanted LVAD measures it; it tells afterload apart;
  speed  the pump speed, which every controller knows (constant within a training run);
  p_la   left-atrial pressure: an oracle close to the label itself (a sanity bound).

Training follows `lvadcore.train.fit`'s recipe (Adam, batch 1102, cosine learning rate from 3e-3 to
1 %, bf16 autocast, MSE on normalised labels, He initialisation; `--seed`, default 0) in a loop of its
own, so compare the variants with each other, not with the run's fold figures. Each input channel is
normalised by its training-fold mean and SD; one 1-thread process per variant, `--workers` at once.
The phases are those of scripts/cv_error_breakdown.py (pump-on transient: the first `--transient`
seconds after pump start, default 15).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import h5py
import numpy as np
from numpy.typing import NDArray

from lvadcore.reproduce import window_settings
from lvadcore.reproduce_config import load
from lvadcore.windows import Windows, load_cohort

sys.path.insert(0, str(Path(__file__).resolve().parent))
# The sibling script, so that both split the protocol phases the same way.
from cv_error_breakdown import mask_agreement, phase_masks

EXTRA = ("p_ao", "speed", "p_la")


def extra_channel(data: Path, w: Windows, name: str, fs: float) -> NDArray[np.float32]:
    """The `name` waveform over each window's 600 samples (window i ends at its flow peak)."""
    n_len = w.x.shape[1]
    out = np.empty_like(w.x)
    for run_id in np.unique(w.run_id):
        sel = np.flatnonzero(w.run_id == run_id)
        with h5py.File(data / "runs" / f"run_{int(run_id):05d}.nc", "r") as f:
            q_p, wave = np.asarray(f["q_p"][()], np.float32), np.asarray(f[name][()], np.float32)
        pk = np.rint(w.t_peak[sel].astype(np.float64) * fs).astype(np.int64)
        rows = pk[:, None] - (n_len - 1) + np.arange(n_len)[None, :]
        if not np.array_equal(q_p[rows], w.x[sel]):
            raise ValueError(f"run {run_id}: windows rebuilt from t_peak differ from the cohort's windows")
        out[sel] = wave[rows]
    return out


def _train(job: dict[str, Any]) -> dict[str, Any]:
    import torch

    from lvadcore.model import PreloadCnn

    torch.manual_seed(job["seed"])
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)
    x_tr, y_tr, x_va = job["x_tr"], job["y_tr"], job["x_va"]
    c = x_tr.shape[1]
    mean = x_tr.mean(axis=(0, 2), keepdims=True, dtype=np.float64)
    sd = x_tr.std(axis=(0, 2), keepdims=True, dtype=np.float64)
    sd[sd == 0] = 1.0  # a channel constant over the training fold carries no information
    xs = torch.from_numpy(((x_tr - mean) / sd).astype(np.float32))
    xv = torch.from_numpy(((x_va - mean) / sd).astype(np.float32))
    y_mean, y_sd = float(y_tr.mean()), float(y_tr.std())
    y_norm = torch.from_numpy(((y_tr - y_mean) / y_sd).astype(np.float32))
    model = PreloadCnn()
    first = model.layers[0]
    assert isinstance(first, torch.nn.Conv1d)
    model.layers[0] = torch.nn.Conv1d(
        c, first.out_channels, first.kernel_size[0], padding="same", bias=first.bias is not None
    )
    model.reset_parameters()
    opt = torch.optim.Adam(model.parameters(), lr=job["lr"])
    gen = torch.Generator().manual_seed(job["seed"])
    perm, pos, batch = torch.randperm(len(xs), generator=gen), 0, job["batch"]
    t0 = time.perf_counter()
    model.train()
    for it in range(job["iterations"]):
        if pos + batch > len(perm):
            perm, pos = torch.randperm(len(xs), generator=gen), 0
        idx = perm[pos : pos + batch]
        pos += batch
        for g in opt.param_groups:
            g["lr"] = job["lr"] * (0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * it / job["iterations"])))
        opt.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = model.forward_normalised(xs[idx])
        loss = torch.nn.functional.mse_loss(out.float(), y_norm[idx])
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
    seconds = time.perf_counter() - t0
    model.eval()
    with torch.no_grad():
        pred = torch.cat([model.forward_normalised(xv[i : i + 4096]) for i in range(0, len(xv), 4096)])
    return {"name": job["name"], "predicted": pred.numpy() * y_sd + y_mean, "seconds": seconds}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "dir", help="a `lvadcore reproduce` output directory with finished train_data and cv stages"
    )
    ap.add_argument("--fold", type=int, default=1, help="validation fold of the run's CV (1-based)")
    ap.add_argument("--channels", nargs="+", default=["flow", "flow+p_ao", "flow+speed"])
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0, help="seed of initialisation and batches")
    ap.add_argument(
        "--transient", type=float, default=15.0, metavar="S", help="pump-on transient, s (default 15)"
    )
    ap.add_argument("--workers", type=int, default=2, help="processes at once (0: in this process)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    for ch in args.channels:
        parts = ch.split("+")
        if parts[0] != "flow" or len(parts) > 2 or (len(parts) == 2 and parts[1] not in EXTRA):
            ap.error(
                f"invalid value for '--channels': {ch!r} (allowed: flow, or flow+ one of {', '.join(EXTRA)})"
            )
    if args.workers < 0 or args.iterations < 1 or not args.transient >= 0:
        ap.error(
            "invalid value for '--workers', '--iterations' or '--transient' "
            "(allowed: workers >= 0, iterations >= 1, transient >= 0 s)"
        )
    root = Path(args.dir)
    cfg = load(root / "config.toml")
    ws = window_settings(cfg)
    data = root / "train_data" / "data"
    w = load_cohort(data, ws)
    with np.load(root / "cv" / "predictions.npz") as f:
        fold = f["fold"]
    if fold.shape != (len(w),):
        raise ValueError(f"{root / 'cv' / 'predictions.npz'} does not cover every window")
    if not 1 <= args.fold <= int(fold.max()) + 1:
        ap.error(f"invalid value for '--fold': {args.fold} (allowed: 1..{int(fold.max()) + 1})")
    va = fold == args.fold - 1
    extras = {ch.split("+")[1] for ch in args.channels if "+" in ch}
    t0 = time.perf_counter()
    extra = {name: extra_channel(data, w, name, ws.fs) for name in sorted(extras)}
    print(
        f"{len(w)} windows, validation fold {args.fold}: {int(va.sum())}; "
        f"channels read in {time.perf_counter() - t0:.0f} s"
    )
    tr_cfg = cfg["training"]
    jobs = []
    for ch in args.channels:
        x = w.x[:, None, :] if "+" not in ch else np.stack([w.x, extra[ch.split("+")[1]]], axis=1)
        jobs.append(
            {
                "name": ch,
                "x_tr": x[~va],
                "y_tr": w.y[~va],
                "x_va": x[va],
                "iterations": args.iterations,
                "batch": int(tr_cfg["batch_size"]),
                "lr": float(tr_cfg["lr"]),
                "seed": args.seed,
            }
        )
    if args.workers == 0:
        results = [_train(job) for job in jobs]  # in this process, one after another
    else:
        with ProcessPoolExecutor(args.workers) as pool:
            results = list(pool.map(_train, jobs))
    phases = {
        "all": np.ones(int(va.sum()), bool),
        **phase_masks(w.t_peak[va], cfg["protocol"], args.transient),
    }
    y = w.y[va].astype(np.float64)
    scen = w.scenario[va]
    doc: dict[str, Any] = {
        "dir": str(root),
        "fold": args.fold,
        "iterations": args.iterations,
        "seed": args.seed,
        "variants": {},
    }
    print(f"validation RMSE (mmHg), R in brackets; {args.iterations} iterations, seed {args.seed}")
    print(
        f"{'input':14s} "
        + " ".join(f"{k:>18s}" for k in phases)
        + "  rising_svr scen.  exercise scen.  seconds"
    )
    for r in results:
        est = r["predicted"].astype(np.float64)
        masks = {
            **phases,
            **{f"{s} scenario": phases["scenario"] & (scen == s) for s in ("rising_svr", "exercise")},
        }
        row = mask_agreement(est, y, masks)
        doc["variants"][r["name"]] = {"seconds": r["seconds"], **row}
        cells = " ".join(f"{row[k]['rmse']:9.2f} ({row[k]['r']:.3f})" for k in phases)
        print(
            f"{r['name']:14s} {cells}  {row['rising_svr scenario']['rmse']:15.2f}"
            f"  {row['exercise scenario']['rmse']:14.2f}  {r['seconds']:7.0f}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
