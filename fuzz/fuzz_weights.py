"""Atheris fuzz harness for the CNN weight-file loaders: `_core.CnnModel` (the Rust loader, on the
bytes written to a temporary file) and `lvadcore.export.NumpyCnn.load` (the Python loader), plus
`export.load_rust`, the checked path the library itself uses.

The rule checked: every input either loads or raises a typed bad-input error (an `lvadcore.errors`
class that is also a `ValueError`); anything else is a finding: another exception, a
`SimulationError` (how a Rust panic surfaces), or the process dying. A file both loaders accept must
also give the same estimate on a test window (within float32 round-off).

Inputs are raw bytes, or a valid small model (built here with numpy) changed where the fuzz input
says: the header replaced by fuzz text, one header or metadata or architecture field set to a value
from a palette of wrong types and extreme numbers, body bytes flipped (checksum optionally
recomputed, so non-finite weights get past it), or the file truncated.

Known findings. (1) Finite weights or scales near the float32 limit give a non-finite Rust estimate
(its forward pass is float32); such accepted files are counted on the outcome line, not failed.
(2) (tests/test_bad_inputs_weights.py, strict xfail) The Rust loader allocates from a layer's kernel
and padding before checking them against the tensors, so a header claiming a 10^12-tap kernel aborts
the process. Inputs of that class (an architecture integer above 10^6) are therefore given only to
the Python loaders, unless LVADCORE_FUZZ_RAW_RUST=1 asks for them to reach the Rust loader too (to
check a fix).

Short run (what tests/test_fuzz.py does in CI):

    .venv/bin/python fuzz/fuzz_weights.py -atheris_runs=2000 -seed=1

Longer run (documented in docs/reliability.md):

    mkdir -p fuzz/corpus/weights
    .venv/bin/python fuzz/fuzz_weights.py -max_total_time=1800 -artifact_prefix=fuzz/ fuzz/corpus/weights
"""

from __future__ import annotations

import atexit
import copy
import hashlib
import json
import math
import os
import struct
import sys
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import atheris
import numpy as np

with atheris.instrument_imports(include=["lvadcore"]):
    from lvadcore import _core, export
    from lvadcore.errors import LvadError, SimulationError

ARCH = [
    {"type": "conv1d", "in": 1, "out": 2, "kernel": 9, "stride": 4, "pad_left": 4, "pad_right": 4},
    {"type": "leaky_relu", "slope": 0.01},
    {"type": "maxpool1d", "kernel": 2, "stride": 2},
    {"type": "flatten"},
    {"type": "linear", "in": 150, "out": 1},
]
SHAPES = {
    "layers.0.weight": (2, 1, 9),
    "layers.0.bias": (2,),
    "layers.1.weight": (1, 150),
    "layers.1.bias": (1,),
}
RAW_RUST = os.environ.get("LVADCORE_FUZZ_RAW_RUST") == "1"
PATH = Path(tempfile.mkdtemp(prefix="lvadcore-fuzz-weights-")) / "model.safetensors"
WINDOW = (5.0 + 2.0 * np.sin(np.linspace(0.0, 6.0 * math.pi, 600)))[None, :]
STATS: Counter[str] = Counter()
PALETTE: tuple[Any, ...] = (
    None,
    True,
    0,
    1,
    -1,
    2,
    3,
    7,
    16,
    150,
    151,
    600,
    10**6,
    10**7,
    10**12,
    2**63,
    -(2**63),
    0.5,
    1.5,
    -0.0,
    1e308,
    "",
    "0",
    "1",
    "-1",
    "nan",
    "inf",
    "-inf",
    "1e400",
    "600",
    "16.5",
    "lvadcore-cnn-1",
    "F32",
    "F16",
    "I32",
    "flatten",
    "linear",
    "conv1d",
    "maxpool1d",
    "leaky_relu",
    "relu",
    [],
    [0],
    [1, 2],
    [0, 4],
    [-1, 4],
    [2, 1, 9],
    [1, 150],
    {},
    {"type": "flatten"},
    "[]",
    '[{"type": "flatten"}]',
)


def good() -> tuple[dict[str, Any], bytes]:
    rng = np.random.default_rng(0)
    tensors = {n: rng.normal(0.0, 0.2, s).astype("<f4") for n, s in SHAPES.items()}
    body = b"".join(t.tobytes() for t in tensors.values())
    header: dict[str, Any] = {
        "__metadata__": {
            "format": "lvadcore-cnn-1",
            "architecture": json.dumps(ARCH),
            "input_length": "600",
            "fs": "200",
            "input_mean": "5.0",
            "input_std": "2.0",
            "output_mean": "10.0",
            "output_std": "2.0",
            "checksum": hashlib.sha256(body).hexdigest(),
        }
    }
    offset = 0
    for n, t in tensors.items():
        header[n] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [offset, offset + t.nbytes]}
        offset += t.nbytes
    return header, body


def pack(header: object, body: bytes) -> bytes:
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + body


def set_field(fdp: atheris.FuzzedDataProvider, header: dict[str, Any]) -> None:
    """One field of the header, the metadata or an architecture layer set to a palette value."""
    value = copy.deepcopy(fdp.PickValueInList(list(PALETTE)))  # never share a list between fields
    where = fdp.ConsumeIntInRange(0, 2)
    if where == 0:
        name = fdp.PickValueInList(sorted(SHAPES))
        key = fdp.PickValueInList(["dtype", "shape", "data_offsets", "extra"])
        if fdp.ConsumeBool() or not isinstance(header.get(name), dict):
            header[name] = value
        else:
            header[name][key] = value
    elif where == 1:
        meta = header["__metadata__"]
        key = fdp.PickValueInList([*sorted(meta), "unknown"])
        if fdp.ConsumeBool():
            meta.pop(key, None)
        else:
            meta[key] = value if isinstance(value, str) else json.dumps(value)
    else:
        try:
            arch = json.loads(header["__metadata__"]["architecture"])
        except (KeyError, TypeError, ValueError):
            arch = None
        if not (isinstance(arch, list) and arch and all(isinstance(x, dict) for x in arch)):
            arch = json.loads(json.dumps(ARCH))  # an earlier edit broke it: start again
        layer = arch[fdp.ConsumeIntInRange(0, len(arch) - 1)]
        key = fdp.PickValueInList(["type", "in", "out", "kernel", "stride", "pad_left", "pad_right", "slope"])
        layer[key] = value
        header["__metadata__"]["architecture"] = json.dumps(arch)


def model_file(fdp: atheris.FuzzedDataProvider) -> bytes:
    mode = fdp.ConsumeIntInRange(0, 4)
    header, body = good()
    if mode == 0:
        return fdp.ConsumeBytes(fdp.remaining_bytes())
    if mode == 1:
        text = fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 2048))
        return struct.pack("<Q", len(text)) + text + body
    if mode == 2:
        for _ in range(fdp.ConsumeIntInRange(1, 3)):
            set_field(fdp, header)
        return pack(header, body)
    if mode == 3:
        b = bytearray(body)
        for _ in range(fdp.ConsumeIntInRange(1, 8)):
            b[fdp.ConsumeIntInRange(0, len(b) - 1)] = fdp.ConsumeIntInRange(0, 255)
        if fdp.ConsumeBool():
            header["__metadata__"]["checksum"] = hashlib.sha256(bytes(b)).hexdigest()
        return pack(header, bytes(b))
    data = pack(header, body)
    return data[: fdp.ConsumeIntInRange(0, len(data))]


def claims_huge_layer(data: bytes) -> bool:
    """An architecture integer above 10^6: the input class of the known Rust abort (module doc)."""
    try:
        (n,) = struct.unpack("<Q", data[:8])
        arch = json.loads(json.loads(data[8 : 8 + n])["__metadata__"]["architecture"])
        return any(isinstance(v, int) and abs(v) > 10**6 for layer in arch for v in layer.values())
    except Exception:  # anything unparsable cannot reach the Rust layer walk
        return False


def attempt(name: str, load: Any) -> Any:
    """`load()`, or None after a typed bad-input error; any other outcome propagates (a finding)."""
    try:
        model = load()
    except SimulationError:
        raise  # a Rust panic while loading
    except LvadError as e:
        if not isinstance(e, ValueError) or not e.field:
            raise
        STATS[f"{name} {type(e).__name__}"] += 1
        return None
    STATS[f"{name} loaded"] += 1
    return model


def TestOneInput(data: bytes) -> None:  # the name atheris looks for
    STATS["inputs"] += 1
    if STATS["inputs"] % 20000 == 0:  # libFuzzer's -max_total_time exits without atexit handlers
        _report()
    fdp = atheris.FuzzedDataProvider(data)
    raw = model_file(fdp)
    PATH.write_bytes(raw)
    numpy_model = attempt("numpy", lambda: export.NumpyCnn.load(PATH))
    if numpy_model is not None:
        numpy_model.predict(WINDOW)  # a file the loader accepts must run (any exception is a finding)
    attempt("load_rust", lambda: export.load_rust(PATH))
    if claims_huge_layer(raw) and not RAW_RUST:
        STATS["rust skipped (known abort class)"] += 1
        return
    rust_model = attempt("rust", lambda: _core.CnnModel(str(PATH)))
    attempt("rust bytes", lambda: _core.CnnModel.from_bytes(raw))
    if (numpy_model is None) != (rust_model is None):
        # Not a failure (both answers are typed), but worth reading: kept for the report.
        STATS["accepted by one loader only"] += 1
        PATH.with_name(f"one-loader-{STATS['accepted by one loader only']:03d}.safetensors").write_bytes(raw)
    if numpy_model is not None and rust_model is not None:
        a = numpy_model.predict(WINDOW)
        b = rust_model.predict(WINDOW)
        if not (np.isfinite(b).all() and np.abs(a).max() < 1e6):
            # Finite weights near the float32 limit overflow Rust's float32 forward (numpy runs in
            # float64): an accepted file with an unusable estimate, counted, not a crash. (No ", " in
            # a key: the report joins the counts with it, and tests/test_fuzz.py splits on it.)
            STATS["accepted file with a non-finite or huge estimate"] += 1
        elif not np.allclose(a, b, rtol=1e-4, atol=1e-3 * (1.0 + float(np.abs(a).max()))):
            raise AssertionError(f"numpy {a} and Rust {b} disagree on the same file")


def _report() -> None:
    if STATS["accepted by one loader only"]:
        print(f"files accepted by one loader only: {PATH.parent}/one-loader-*.safetensors", file=sys.stderr)
    if STATS:
        print(
            "fuzz_weights outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(STATS.items())),
            file=sys.stderr,
        )


if __name__ == "__main__":
    atexit.register(_report)
    atheris.Setup(sys.argv, TestOneInput)
    atheris.Fuzz()
