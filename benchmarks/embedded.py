"""Benchmark: what the embedded runtime (lvadcore-rt, liblvadcore_rt.a) costs a microcontroller.

Builds the static library (`cargo build -p lvadcore-rt-ffi --profile firmware`), writes the shipped
model as C arrays (`lvadcore export-firmware`), records a 50 s pump-flow trace of the default patient
(`rt_replay trace`), and compiles rust/rt/c/cost.c with gcc. Then:

- RAM: `size_of` the runtime's state (what `lvad_rt_status` reports, x86_64: 8-byte usize; a 32-bit
  target's is smaller) and the deepest stack any `lvad_rt_step` used (a painted region below the
  caller, scanned after each step); the largest single stack frames of the library, overall and
  outside init, from nightly rustc's `-Z emit-stack-sizes` read by `llvm-readobj --stack-sizes`
  (when both exist);
- flash: the model's arrays (f32);
- instructions per `lvad_rt_step`, counted by `valgrind --tool=callgrind` (repeatable, unlike
  seconds) over the 10 s after the hand-over: the mean and largest of the samples without a beat, and
  each sample that confirms a beat and runs the CNN; and what they mean on a Cortex-M7 at 480 MHz,
  assuming one instruction per cycle (x86_64 and Thumb-2 counts differ; the M7 dual-issues, but its
  scalar FPU has no SIMD, so this is a projection, not a measurement). Prints figures only.

    python benchmarks/embedded.py [--singles 200] [--json FILE|-]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from bench_json import emit

ROOT = Path(__file__).resolve().parents[1]
RT = ROOT / "rust" / "rt"
LIB = ROOT / "target" / "firmware" / "liblvadcore_rt.a"
M7_HZ = 480e6
SAMPLE_S = 1 / 200


def _run(cmd: list[str], **kw: Any) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False, **kw)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    return proc.stdout


def largest_frame() -> dict[str, Any] | None:
    """The largest stack frame of the library's functions (nightly rustc + llvm-readobj), or None."""
    readobj = shutil.which("llvm-readobj")
    if readobj is None or shutil.which("rustup") is None:
        return None
    target = Path(tempfile.gettempdir()) / "lvadcore-stack-sizes"
    proc = subprocess.run(
        [
            "cargo",
            "+nightly",
            "build",
            "-p",
            "lvadcore-rt-ffi",
            "--profile",
            "firmware",
            "--target-dir",
            str(target),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**__import__("os").environ, "RUSTFLAGS": "-Z emit-stack-sizes"},
        check=False,
    )
    if proc.returncode != 0:
        return None
    out = subprocess.run(
        [readobj, "--stack-sizes", str(target / "firmware" / "liblvadcore_rt.a")],
        capture_output=True,
        text=True,
        check=False,
    ).stdout
    found = re.findall(r"Functions: \[([^\]]+)\]\s*\n\s*Size: (\S+)", out)
    ours = [(int(v, 0), f) for f, v in found if "lvad" in f]
    if not ours:
        return None
    # `lvad_rt_init` and the layout check it calls build the state on the stack; steps never call them.
    step = [(n, f) for n, f in ours if "init" not in f and "Layout3new" not in f]
    (size, name), (step_size, step_name) = max(ours), max(step)
    return {"bytes": size, "function": name, "step_bytes": step_size, "step_function": step_name}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--singles", type=int, default=200, help="samples without a beat counted one by one")
    ap.add_argument(
        "--cnn-columns",
        type=int,
        default=0,
        metavar="N",
        help="the runtime's cnn_columns_per_sample (0: each estimate in one sample; N >= 12 spreads "
        "it over the next samples, and every sample of the first --singles is then counted alone)",
    )
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON ('-': stdout, no table)")
    args = ap.parse_args()
    for tool in ("cargo", "gcc", "valgrind"):
        if shutil.which(tool) is None:
            raise SystemExit(f"benchmarks/embedded.py needs {tool}")
    _run(["cargo", "build", "-p", "lvadcore-rt-ffi", "--profile", "firmware"])
    _run(["cargo", "build", "--release", "-p", "lvadcore", "--example", "rt_replay"])
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        fw = json.loads(
            _run([sys.executable, "-m", "lvadcore.cli", "export-firmware", "--out", str(d), "--json"])
        )
        trace = d / "trace.txt"
        _run([str(ROOT / "target" / "release" / "examples" / "rt_replay"), "trace", str(trace), "50"])
        n, start = (int(v) for v in trace.read_text().split("\n", 1)[0].split()[2:4])
        exe = d / "cost"
        _run(
            [
                "gcc",
                "-O2",
                "-std=c11",
                "-I",
                str(RT / "include"),
                "-I",
                str(d),
                str(RT / "c" / "cost.c"),
                str(d / "lvadcore_model.c"),
                str(LIB),
                "-o",
                str(exe),
            ]
        )
        cost = [str(exe), str(trace), str(start), str(n - start), str(args.singles), str(d / "flags")]
        cost.append(str(args.cnn_columns))
        native = _run(cost).split()
        stack = int(native[native.index("stack_bytes") + 1])
        state = int(native[native.index("state_bytes") + 1])
        cg = d / "cg"
        cg.mkdir()
        lines = _run(
            [
                "valgrind",
                "--tool=callgrind",
                "--collect-atstart=no",
                "--dump-instr=no",
                f"--callgrind-out-file={cg / 'cg.out'}",
                *cost,
            ]
        ).splitlines()
        dumps = sorted(cg.glob("cg.out.*"), key=lambda p: int(p.suffix[1:]))
        counts = [int(re.search(r"^summary: (\d+)", p.read_text(), re.M).group(1)) for p in dumps]  # type: ignore[union-attr]
        kinds = [line.split() for line in lines if not line.startswith("stack_bytes")]
        assert len(kinds) == len(counts), (len(kinds), len(counts))
        one = [c for (k, _), c in zip(kinds, counts, strict=True) if k == "one"]
        cnn = [c for (k, _), c in zip(kinds, counts, strict=True) if k == "cnn"]
        acc = [(int(v), c) for (k, v), c in zip(kinds, counts, strict=True) if k == "acc"]
    steps = len(one) + sum(a for a, _ in acc)
    mean_plain = (sum(one) + sum(c for _, c in acc)) / steps
    doc = {
        "cnn_columns_per_sample": args.cnn_columns,
        "max_instr_any_sample": max([*one, *cnn]),
        "m7_max_any_sample_ms": max([*one, *cnn]) / M7_HZ * 1e3,
        "state_bytes": state,
        "stack_bytes": stack,
        "largest_frame": largest_frame(),
        "flash_bytes": fw["flash_bytes"],
        "weights": fw["weights"],
        "members": fw["members"],
        "multiply_adds": fw["multiply_adds"],
        "plain_samples": steps,
        "plain_mean_instr": mean_plain,
        "plain_max_instr": max(one),
        "cnn_samples": len(cnn),
        "cnn_mean_instr": sum(cnn) / len(cnn),
        "cnn_max_instr": max(cnn),
        "m7_plain_us": mean_plain / M7_HZ * 1e6,
        "m7_cnn_ms": max(cnn) / M7_HZ * 1e3,
        "cnn_sample_periods": max(cnn) / M7_HZ / SAMPLE_S,
    }
    if emit(args.json, doc):
        return
    print(
        f"RAM: state {state} B (x86_64) + deepest step stack {stack} B; largest frame {doc['largest_frame']}"
    )
    print(
        f"flash: {fw['flash_bytes']} B of model arrays "
        f"({fw['members']} networks, {fw['weights']} f32 weights)"
    )
    print(
        f"instructions per sample without a beat: mean {mean_plain:.0f}, max {max(one)} "
        f"({steps} samples) -> {doc['m7_plain_us']:.1f} us on a Cortex-M7 @ 480 MHz"
    )
    print(
        f"instructions of a sample with the CNN: max {max(cnn)} ({len(cnn)} beats) -> "
        f"{doc['m7_cnn_ms']:.1f} ms = {doc['cnn_sample_periods']:.1f} sample periods"
    )
    print(
        f"cnn_columns_per_sample {args.cnn_columns}: the costliest sample counted alone "
        f"{doc['max_instr_any_sample']} instructions -> {doc['m7_max_any_sample_ms']:.2f} ms on the M7"
    )


if __name__ == "__main__":
    main()
