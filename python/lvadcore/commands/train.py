"""`lvadcore train`: k-fold cross-validation of the preload CNN on a cohort, then a final model."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

from lvadcore.commands._common import check_out_dir, cohort_seeds
from lvadcore.errors import InvalidValueError
from lvadcore.reproduce_config import DEFAULT_WEIGHT_DECAY

NAME = "train"
HELP = "cross-validate the preload CNN on a cohort directory and export a model (needs the 'train' extra)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="DIR",
        help="cohort directory (runs.parquet, runs/); several disjoint cohorts train as one set",
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output directory: new or empty, unless --resume (continue the run there) or --force",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="write into a --out that holds files of an earlier run, replacing those of the same names",
    )
    parser.add_argument(
        "--cv",
        default="patient",
        choices=["patient", "random", "none"],
        help="fold grouping: by patient (default), by run (the paper's), or no CV",
    )
    parser.add_argument("--folds", type=int, default=10, help="number of folds (10)")
    parser.add_argument("--max-folds", type=int, default=None, metavar="N", help="stop after N folds")
    parser.add_argument(
        "--only-folds",
        type=_fold_list,
        default=None,
        metavar="LIST",
        help="train only these folds of the split, e.g. 7-10 or 1,3,5 (with --resume: machines that "
        "each run other folds into copies of OUT fill OUT/folds together; a run of all folds over the "
        "merged OUT/folds then trains none)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep each finished fold in OUT/folds and, on a rerun with the same data and settings, "
        "load the finished folds instead of training them again",
    )
    parser.add_argument("--iterations", type=int, default=1000, help="Adam iterations (1000)")
    parser.add_argument("--batch-size", type=int, default=1102, help="batch size (1102)")
    parser.add_argument(
        "--lr",
        type=float,
        default=3e-3,
        help="peak learning rate (3e-3; the paper states none: --lr 1e-3 --lr-schedule constant is "
        "MATLAB's Adam default)",
    )
    parser.add_argument(
        "--lr-schedule",
        default="cosine",
        choices=["constant", "cosine"],
        help="learning-rate schedule (cosine: decays to 1 %% of --lr over the iterations)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of folds, init, shuffling, dropout (0)")
    parser.add_argument(
        "--bn-recalibrate",
        type=int,
        default=0,
        metavar="N",
        help="after training, re-estimate the batch-norm statistics over N training batches (0: off)",
    )
    parser.add_argument(
        "--ema",
        type=float,
        default=0.0,
        metavar="D",
        help="return the moving average of the weights with decay D, e.g. 0.995 "
        "(needs --bn-recalibrate; 0: off)",
    )
    parser.add_argument(
        "--dedupe",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="train on distinct windows only: drop exact copies (a scenario run repeats its patient's "
        "pre-scenario windows at the same speed); --no-dedupe keeps every window (the paper's)",
    )
    parser.add_argument(
        "--augment-noise",
        type=float,
        default=0.0,
        metavar="SD",
        help="add white noise of this SD (L/min) to every training batch (0: off)",
    )
    parser.add_argument(
        "--augment-noise-uniform",
        action="store_true",
        help="draw each training window's noise SD from U(0, --augment-noise) instead of using "
        "--augment-noise for all, so the network sees clean to noisy flow",
    )
    parser.add_argument(
        "--weight-decay",
        type=float,
        default=DEFAULT_WEIGHT_DECAY,
        metavar="W",
        help="decoupled weight decay (AdamW) of the convolution and linear weights, 0 to 10 "
        f"(default {DEFAULT_WEIGHT_DECAY:g}; 0: off, plain Adam, the paper's)",
    )
    parser.add_argument(
        "--recalibrate-output",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="after training, refit the output as a + b x estimate on the training windows (least "
        "squares; undoes weight decay's pull toward the label mean at no cost per beat; default off)",
    )
    parser.add_argument(
        "--lowpass",
        type=int,
        default=0,
        metavar="K",
        help="a fixed K-sample moving average (odd) on the flow before the first convolution, part "
        "of the model file (0: off, the paper's network)",
    )
    parser.add_argument(
        "--width",
        type=float,
        default=1.0,
        metavar="F",
        help="every convolution's filter count times F, rounded (1: the paper's 3-10 filters; "
        "cost per window grows about as F squared)",
    )
    parser.add_argument(
        "--augment-offset",
        type=float,
        default=0.0,
        metavar="SD",
        help="add a random offset of this SD (L/min) to each training window, as a biased flow "
        "estimate would (0: off)",
    )
    parser.add_argument(
        "--augment-gain",
        type=float,
        default=0.0,
        metavar="SD",
        help="scale each training window by a random gain 1 + N(0, SD), as a miscalibrated flow "
        "estimate would (0: off)",
    )
    parser.add_argument(
        "--precision",
        default="fp32",
        choices=["auto", "fp32", "bf16"],
        help="training arithmetic: fp32 (default), bf16 autocast (about 2x faster on CPUs with AVX-512 "
        "BF16 or AMX, slower without), or auto (bf16 where the CPU has bf16 hardware, else fp32)",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads in all (2)")
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="processes that train CV folds (or --final-seeds) at once, each with threads / N torch "
        "threads (1, the default: one after another; 0: one per thread)",
    )
    parser.add_argument(
        "--t-pump-on",
        type=float,
        default=25.0,
        metavar="S",
        help="windows start at or after this time (25 s)",
    )
    parser.add_argument("--no-final", action="store_true", help="skip the final model on all data")
    parser.add_argument(
        "--final-seeds",
        type=_seed_list,
        default=None,
        metavar="S,S,...",
        help="seeds of the final model (default: --seed); two or more train one network per seed on "
        "all data (in OUT/seeds, --workers at once) and write model.safetensors as their ensemble, "
        "the mean of the members' estimates",
    )
    parser.add_argument(
        "--ensemble",
        action="store_true",
        help="also write ensemble.safetensors, the mean of the CV fold models (kept in DIR/folds, as "
        "with --resume); lvadcore evaluate and the closed loop take it like a one-network file",
    )
    parser.add_argument(
        "--teacher",
        default=None,
        metavar="FILE",
        help="distillation: train the final model on this CNN file's estimates instead of the labels "
        "('default': the shipped model), e.g. one network that reads like an ensemble at one network's "
        "cost per beat; needs --cv none (a teacher has seen the folds' patients)",
    )
    parser.add_argument(
        "--teacher-weight",
        type=float,
        default=1.0,
        metavar="W",
        help="with --teacher: the targets are W x teacher estimate + (1 - W) x label (1.0)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _seed_list(text: str) -> list[int]:
    """argparse type of --final-seeds: distinct integers separated by commas."""
    try:
        seeds = [int(v) for v in text.split(",")]
    except ValueError:
        seeds = []
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(
            f"invalid value for 'final_seeds': {text!r} (allowed: distinct integers separated by commas)"
        )
    return seeds


def _fold_list(text: str) -> list[int]:
    """argparse type of --only-folds: fold numbers and ranges separated by commas (7-10, 1,3,5)."""
    numbers: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.partition("-")
            numbers += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    except ValueError:
        numbers = []
    if not numbers or len(set(numbers)) != len(numbers):
        raise argparse.ArgumentTypeError(
            f"invalid value for 'only_folds': {text!r} (allowed: distinct fold numbers or ranges "
            "separated by commas, e.g. 7-10 or 1,3,5)"
        )
    return numbers


def _names(data: object) -> list[str]:
    """The directories a train_info's "data" names: one path, a list of them, or none."""
    items = [data] if isinstance(data, str) else data if isinstance(data, list) else []
    return [d for d in items if isinstance(d, str)]


def _log(out: Path) -> logging.Logger:
    log = logging.getLogger("lvadcore.train")
    log.setLevel(logging.INFO)
    log.handlers.clear()
    fmt = logging.Formatter("%(asctime)s %(message)s")
    for h in (logging.FileHandler(out / "train.log"), logging.StreamHandler(sys.stderr)):
        h.setFormatter(fmt)
        log.addHandler(h)
    return log


def _plots(out: Path, prefix: str, est: Any, meas: Any) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    from lvadcore.metrics import bland_altman, scatter

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    scatter(est, meas, ax=axes[0])
    bland_altman(est, meas, ax=axes[1])
    fig.tight_layout()
    fig.savefig(out / f"{prefix}_agreement.png", dpi=120)
    plt.close(fig)


def check_fresh_out(args: argparse.Namespace) -> Path:
    """--out as a Path: writable, and new or empty unless --resume or --force (a rerun into an
    earlier run's directory would otherwise replace its model and tables without a word)."""
    out = check_out_dir(args.out)
    if out.is_dir() and not (args.resume or args.force) and any(out.iterdir()):
        raise InvalidValueError(
            f"invalid value for '--out': {str(out)!r} holds files of an earlier run (allowed: a new or "
            "empty directory; --resume to continue that run, --force to write over it)",
            field="--out",
            value=str(out),
            allowed="a new or empty directory, or --resume, or --force",
        )
    return out


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads (see lvadcore.model)
    out = check_fresh_out(args)
    try:
        from lvadcore import export
        from lvadcore.metrics import agreement
        from lvadcore.model import CnnConfig
        from lvadcore.train import (
            TrainConfig,
            check_teacher_weight,
            chosen_folds,
            cross_validate,
            fit,
            fit_seeds,
            fold_workers,
            predict,
            recorded,
        )
    except ImportError as e:
        raise InvalidValueError(
            f"lvadcore train needs torch and safetensors ({e}); install them: pip install 'lvadcore[train]'",
            field="train",
            value="missing",
            allowed="lvadcore[train]",
        ) from None
    import numpy as np

    from lvadcore.windows import WindowSettings, load_cohorts

    # Every argument is checked before anything is written.
    if args.ensemble and args.cv == "none":
        raise InvalidValueError(
            "invalid value for 'ensemble': set, with --cv none (allowed: with --cv random or patient, "
            "whose fold models it averages)",
            field="ensemble",
            value="set",
            allowed="with --cv random|patient",
        )
    if args.only_folds is not None:
        if args.cv == "none" or args.ensemble:
            raise InvalidValueError(
                f"invalid value for 'only_folds': {args.only_folds!r} with "
                f"{'--ensemble' if args.ensemble else '--cv none'} (allowed: with --cv random or "
                "patient and without --ensemble, which needs every fold)",
                field="only_folds",
                value=repr(args.only_folds),
                allowed="with --cv random|patient, without --ensemble",
            )
        chosen_folds(args.folds, args.max_folds, args.only_folds)
    if args.teacher is not None and args.cv != "none":
        raise InvalidValueError(
            f"invalid value for 'teacher': {args.teacher!r} with --cv {args.cv} (allowed: with --cv none; "
            "a teacher trained on the cohort has seen every fold's validation patients)",
            field="teacher",
            value=args.teacher,
            allowed="with --cv none",
        )
    if args.teacher is not None and args.no_final:
        raise InvalidValueError(
            f"invalid value for 'teacher': {args.teacher!r} with --no-final (allowed: without --no-final; "
            "the teacher's estimates are the final model's targets)",
            field="teacher",
            value=args.teacher,
            allowed="without --no-final",
        )
    check_teacher_weight(args.teacher_weight)
    teacher = None
    if args.teacher is not None:
        teacher = export.DEFAULT_MODEL if args.teacher == "default" else Path(args.teacher)
        export.load_numpy(teacher)  # a bad file fails here, before anything is written
    final_seeds = args.final_seeds or [args.seed]
    if args.final_seeds and args.no_final:
        raise InvalidValueError(
            f"invalid value for 'final_seeds': {','.join(map(str, args.final_seeds))} with --no-final "
            "(allowed: without --no-final, which skips the final model)",
            field="final_seeds",
            value=",".join(map(str, args.final_seeds)),
            allowed="without --no-final",
        )
    workers, per_worker = fold_workers(args.workers, args.folds if args.cv != "none" else 1, args.threads)
    seed_workers, seed_threads = fold_workers(args.workers, len(final_seeds), args.threads)
    cfg = TrainConfig(
        iterations=args.iterations,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        threads=args.threads,
        lr_schedule=args.lr_schedule,
        noise_sd=args.augment_noise,
        noise_uniform=args.augment_noise_uniform,
        offset_sd=args.augment_offset,
        gain_sd=args.augment_gain,
        precision=args.precision,
        bn_recalibrate=args.bn_recalibrate,
        dedupe=args.dedupe,
        ema=args.ema,
        weight_decay=args.weight_decay,
        recalibrate_output=args.recalibrate_output,
    )
    # Checked before writing; None keeps the paper's network (and the resume keys of earlier runs).
    net = CnnConfig(lowpass=args.lowpass).widened(args.width) if args.lowpass or args.width != 1 else None
    settings = WindowSettings(t_pump_on=args.t_pump_on)
    t0 = time.perf_counter()
    windows = load_cohorts(args.data, settings)  # bad data is refused before --out is made
    out.mkdir(parents=True, exist_ok=True)
    log = _log(out)
    n_pat, n_run = len(np.unique(windows.patient_id)), len(np.unique(windows.run_id))
    log.info(
        "windows: %d from %d runs of %d patients (%s) in %.1f s; label mean %.2f SD %.2f mmHg",
        len(windows),
        n_run,
        n_pat,
        ", ".join(args.data),
        time.perf_counter() - t0,
        windows.y.mean(),
        windows.y.std(),
    )
    log.info("train config: %s", json.dumps(dataclasses.asdict(cfg)))
    if args.cv != "none" and workers > 1:
        log.info("CV folds: %d at a time, %d torch thread(s) each", workers, per_worker)
    info: dict[str, Any] = {
        "seed": args.seed,
        # The training cohorts' seeds, so that `lvadcore evaluate` refuses them as test seeds even
        # where the data directories are absent (the shipped model).
        "cohort_seeds": cohort_seeds(args.data),
        "data": str(Path(args.data[0]).resolve())
        if len(args.data) == 1
        else [str(Path(d).resolve()) for d in args.data],
        "windows": len(windows),
        "patients": n_pat,
        "runs": n_run,
        "train": dataclasses.asdict(cfg),
        **({"network": net.to_dict()} if net is not None else {}),
        "window_settings": dataclasses.asdict(settings),
    }
    targets = windows.y
    if teacher is not None:
        from lvadcore.train import teacher_targets

        targets, record = teacher_targets(windows.x, windows.y, teacher, args.teacher_weight)
        info["teacher"] = record
        # What the teacher was trained on shaped the student too: `lvadcore evaluate` refuses those
        # cohorts as test cohorts.
        extra = [v for v in record.get("cohort_seeds", []) if isinstance(v, int)]
        info["cohort_seeds"] = sorted(set(info["cohort_seeds"]) | set(extra))
        named = _names(info["data"])
        named += [d for d in _names(record.get("data")) if d not in named]
        info["data"] = named[0] if len(named) == 1 else named
        agree = record["agreement"] or {"r": 1.0, "rmse": 0.0, "bias": 0.0}  # weight 0: the labels
        log.info(
            "teacher %s (%d member(s), weight %.2f): against the labels R %.4f RMSE %.3f bias %.3f",
            record["model"],
            record["members"],
            record["weight"],
            agree["r"],
            agree["rmse"],
            agree["bias"],
        )
    if args.cv != "none":
        prefix = f"cv_{args.cv}"
        done: list[dict[str, Any]] = []

        def on_fold(i: int, m: dict[str, float], seconds: float) -> None:
            done.append({"fold": i + 1, **m, "seconds": seconds})
            log.info(
                "%s fold %d/%d: R %.4f RMSE %.3f RPC %.3f CV %.2f%% bias %.3f (n %d), %.0f s",
                args.cv,
                i + 1,
                args.folds,
                m["r"],
                m["rmse"],
                m["rpc"],
                m["cv_pct"],
                m["bias"],
                m["n"],
                seconds,
            )
            (out / f"{prefix}_folds.json").write_text(json.dumps({"mode": args.cv, "folds": done}, indent=1))

        res = cross_validate(
            windows,
            args.cv,
            args.folds,
            net,
            config=dataclasses.replace(cfg, threads=per_worker),
            workers=workers,
            progress=not args.no_progress,
            on_fold=on_fold,
            max_folds=args.max_folds,
            only_folds=args.only_folds,
            resume_dir=out / "folds" if args.resume or args.ensemble else None,
        )
        if args.ensemble:
            from lvadcore.train import fold_model_paths

            n = len(res.fold_metrics)
            digest = export.save_ensemble(
                fold_model_paths(out / "folds", n), out / "ensemble.safetensors", train_info=info
            )
            log.info("ensemble of %d fold models: %s sha256 %s", n, out / "ensemble.safetensors", digest)
        df = res.table()
        df.to_csv(out / f"{prefix}_table3.csv", float_format="%.4f")
        summary = res.to_dict()
        (out / f"{prefix}_folds.json").write_text(json.dumps({**summary, "folds_done": done}, indent=1))
        valid = res.fold_of >= 0
        np.savez_compressed(
            out / f"{prefix}_predictions.npz",
            predicted=res.predicted[valid],
            measured=res.measured[valid],
            fold=res.fold_of[valid],
            run_id=windows.run_id[valid],
            patient_id=windows.patient_id[valid],
        )
        _plots(out, prefix, res.predicted[valid], res.measured[valid])
        avg = summary["average"]
        log.info(
            "%s CV average over %d folds: R %.4f RMSE %.3f RPC %.3f CV %.2f%% bias %.3f; %.0f s/fold",
            args.cv,
            len(res.fold_metrics),
            avg["r"],
            avg["rmse"],
            avg["rpc"],
            avg["cv_pct"],
            avg["bias"],
            float(np.mean(res.fold_seconds)),
        )
        print(df.to_string(float_format=lambda v: f"{v:.3f}"))
        info["cv"] = {
            "mode": args.cv,
            "folds": args.folds,
            "fold_numbers": res.numbers(),
            "average": avg,
            "per_fold": res.fold_metrics,
        }
    if not args.no_final and len(final_seeds) > 1:
        log.info("final model: %d seeds (%s), %d at a time", len(final_seeds), args.final_seeds, seed_workers)
        members = fit_seeds(
            windows.x,
            targets,
            final_seeds,
            out / "seeds",
            net,
            config=dataclasses.replace(cfg, threads=seed_threads),
            workers=seed_workers,
            resume=args.resume,
            train_info=info,
            progress=not args.no_progress,
        )
        for mem in members:
            log.info(
                "seed %d (%s, %.0f s, training-set RMSE %.3f): %s",
                mem.seed,
                "trained" if mem.trained else "reused",
                mem.seconds,
                mem.fit["rmse"],
                mem.path,
            )
        info["final_seeds"] = final_seeds
        info["final_members"] = [{"seed": m.seed, "seconds": m.seconds, "fit": m.fit} for m in members]
        digest = export.save_ensemble([m.path for m in members], out / "model.safetensors", train_info=info)
        log.info(
            "final model: ensemble of %d seeds: %s sha256 %s", len(members), out / "model.safetensors", digest
        )
    elif not args.no_final:
        cfg = dataclasses.replace(cfg, seed=final_seeds[0])
        res_final = fit(windows.x, targets, net, cfg, progress=not args.no_progress, desc="final model")
        fit_metrics = agreement(predict(res_final.model, windows.x, engine="rust"), windows.y)
        info["final_fit"] = fit_metrics
        info["final_seconds"] = res_final.seconds
        digest = export.save(res_final.model, out / "model.safetensors", train_info=recorded(info, res_final))
        log.info(
            "final model (%.0f s, training-set RMSE %.3f): %s sha256 %s",
            res_final.seconds,
            fit_metrics["rmse"],
            out / "model.safetensors",
            digest,
        )
    return 0
