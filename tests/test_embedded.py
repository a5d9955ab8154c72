"""The embedded runtime (lvadcore-rt, issue 40) from outside: `export-firmware` writes the model as
C/Rust arrays; the C example, compiled by gcc against the static library and those arrays, replays
a recorded pump-flow trace and prints the same speed commands as the Rust loop; the library needs no
allocator or std symbols; the committed header is what cbindgen makes of the sources."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RT = ROOT / "rust" / "rt"
LIB = ROOT / "target" / "firmware" / "liblvadcore_rt.a"
# What a firmware link must not need: an allocator, std, unwinding, threads, stdio.
FORBIDDEN = (
    "malloc",
    "calloc",
    "realloc",
    "free",
    "__rust_alloc",
    "__rg_alloc",
    "_ZN3std",
    "_Unwind_",
    "pthread_",
    "__cxa_",
    "printf",
    "write",
    "abort",
)

pytestmark = pytest.mark.skipif(
    shutil.which("cargo") is None or shutil.which("gcc") is None, reason="needs cargo and gcc"
)


def _run(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT, **kw)  # type: ignore[call-overload]
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return proc  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def staticlib() -> Path:
    # `make test` builds it before pytest; cargo only checks it is current here.
    _run(["cargo", "build", "-p", "lvadcore-rt-ffi", "--profile", "firmware"])
    return LIB


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fw")
    proc = _run([sys.executable, "-m", "lvadcore.cli", "export-firmware", "--out", str(out), "--json"])
    doc = json.loads(proc.stdout)
    assert doc["members"] == 2 and doc["input_length"] == 600
    return out


def test_export_firmware_writes_identity_checksum_and_arrays(model_dir: Path) -> None:
    from lvadcore import firmware
    from lvadcore.export import DEFAULT_MODEL, load_numpy, model_identity

    model = load_numpy(DEFAULT_MODEL)
    fw = firmware.encode(model)
    h = (model_dir / "lvadcore_model.h").read_text()
    assert f'LVAD_MODEL_IDENTITY "{model_identity(model.metadata)}"' in h
    assert f"LVAD_MODEL_CRC32 0x{fw.crc32:08X}u" in h
    assert f"LVAD_MODEL_WEIGHTS_LEN {fw.weights.size}u" in h
    rs = (model_dir / "lvadcore_model.rs").read_text()
    assert f"pub static WEIGHTS: [f32; {fw.weights.size}]" in rs
    # Every float is written so that it reads back as the same f32.
    c = (model_dir / "lvadcore_model.c").read_text()
    body = c.split("lvad_model_weights[LVAD_MODEL_WEIGHTS_LEN] = {")[1].split("};")[0]
    import numpy as np

    back = np.array(
        [float(v.strip().rstrip("f")) for v in body.replace("\n", "").split(",") if v.strip()],
        dtype=np.float32,
    )
    assert np.array_equal(back, fw.weights)
    one = firmware.encode(model, members=1)
    assert one.weights.size * 2 == fw.weights.size and one.identity == model.networks[0].metadata["checksum"]


def test_export_firmware_refuses_a_member_count_it_cannot_keep(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "lvadcore.cli", "export-firmware", "--out", str(tmp_path), "--members", "3"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and "members" in proc.stderr and "3" in proc.stderr


def test_c_example_replays_the_trace_exactly_as_the_rust_loop(
    staticlib: Path, model_dir: Path, tmp_path: Path
) -> None:
    trace = tmp_path / "trace.txt"
    example = ["cargo", "run", "--quiet", "--release", "-p", "lvadcore", "--example", "rt_replay", "--"]
    _run([*example, "trace", str(trace)])
    want = _run([*example, "replay", str(trace)]).stdout
    exe = tmp_path / "replay"
    _run(
        [
            "gcc",
            "-O2",
            "-std=c11",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-I",
            str(RT / "include"),
            "-I",
            str(model_dir),
            str(RT / "c" / "replay.c"),
            str(model_dir / "lvadcore_model.c"),
            str(staticlib),
            "-o",
            str(exe),
        ]
    )
    got = _run([str(exe), str(trace)]).stdout
    lines = got.splitlines()
    assert len(lines) > 10_000 and lines[-1].startswith("status samples 18000")
    speeds = {line.split()[1] for line in lines[:-1]}
    assert len(speeds) > 1000, "the controller moved the speed"
    assert got == want


def test_static_library_needs_no_allocator_or_std(staticlib: Path) -> None:
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("needs nm")
    undefined = _run([nm, "-u", "--quiet", str(staticlib)], env={**os.environ, "LC_ALL": "C"}).stdout.split()
    defined = set(_run([nm, "--defined-only", "--quiet", str(staticlib)]).stdout.split())
    external = {s for s in undefined if s not in defined and s != "U"}
    bad = sorted(s for s in external if any(s.startswith(p) or s == p for p in FORBIDDEN))
    assert not bad, bad
    # What is left: the memory primitives every freestanding C toolchain has, and compiler-rt's.
    assert external <= {"memcpy", "memmove", "memset", "memcmp", "bcmp", "__udivti3"}, sorted(external)
    exported = _run([nm, "--defined-only", "--quiet", str(staticlib)]).stdout
    for f in ("lvad_rt_init", "lvad_rt_step", "lvad_rt_start", "lvad_rt_status", "lvad_rt_config_default"):
        assert f" T {f}\n" in exported, f


def test_committed_header_is_what_cbindgen_generates(tmp_path: Path) -> None:
    cbindgen = shutil.which("cbindgen")
    if cbindgen is None:
        pytest.skip("needs cbindgen (cargo install cbindgen)")
    out = tmp_path / "lvadcore_rt.h"
    subprocess.run(
        [cbindgen, "--config", "cbindgen.toml", "--output", str(out), "--quiet"],
        cwd=RT,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    assert out.read_text() == (RT / "include" / "lvadcore_rt.h").read_text(), (
        "rust/rt/include/lvadcore_rt.h is stale: run `make header`"
    )
