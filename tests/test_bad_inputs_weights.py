"""Enumerated bad CNN weight files, each offered to the three loaders (`_core.CnnModel(path)`,
`_core.CnnModel.from_bytes`, `lvadcore.export.NumpyCnn.load`): truncated, wrong shapes, wrong checksum,
NaN weights, wrong header JSON, wrong format tag, a pickle; each a typed error naming what is wrong.
Also: a failed model write leaves the previous file intact."""

from __future__ import annotations

import hashlib
import io
import json
import pickle
import struct
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bad_inputs_util import Case, ids, outcome
from lvadcore import _core, export
from lvadcore.errors import FormatError, InvalidValueError, LvadError
from tiny_cnn import write_tiny_cnn

DIR = Path(tempfile.mkdtemp(prefix="lvad-weights-"))
GOOD = write_tiny_cnn(DIR / "good.safetensors").read_bytes()


def split(raw: bytes) -> tuple[dict[str, Any], bytes]:
    (n,) = struct.unpack("<Q", raw[:8])
    return json.loads(raw[8 : 8 + n]), raw[8 + n :]


def join(header: dict[str, Any] | list[Any] | str, body: bytes) -> bytes:
    h = json.dumps(header).encode()
    h += b" " * (-len(h) % 8)
    return struct.pack("<Q", len(h)) + h + body


def resum(header: dict[str, Any], body: bytes) -> dict[str, Any]:
    """The header with the checksum of `body` (tensors in file order are the layer order here)."""
    header["__metadata__"]["checksum"] = hashlib.sha256(body).hexdigest()
    return header


Edit = Callable[[dict[str, Any], bytes], bytes]


def meta(key: str, value: Any) -> Edit:
    def edit(h: dict[str, Any], body: bytes) -> bytes:
        if value is None:
            del h["__metadata__"][key]
        else:
            h["__metadata__"][key] = value
        return join(h, body)

    return edit


def arch(change: Callable[[list[dict[str, Any]]], object]) -> Edit:
    def edit(h: dict[str, Any], body: bytes) -> bytes:
        layers = json.loads(h["__metadata__"]["architecture"])
        change(layers)
        h["__metadata__"]["architecture"] = json.dumps(layers)
        return join(h, body)

    return edit


def tensor(name: str, **fields: Any) -> Edit:
    def edit(h: dict[str, Any], body: bytes) -> bytes:
        h[name].update(fields)
        return join(h, body)

    return edit


def weight_value(index: int, value: float) -> Edit:
    """One float of the first tensor replaced, the checksum recomputed (only the value is wrong)."""

    def edit(h: dict[str, Any], body: bytes) -> bytes:
        b = bytearray(body)
        b[4 * index : 4 * index + 4] = struct.pack("<f", value)
        return join(resum(h, bytes(b)), bytes(b))

    return edit


def raw(data: bytes) -> Edit:
    return lambda h, body: data


def _npz() -> bytes:
    buf = io.BytesIO()
    np.savez(buf, w=np.zeros(3, np.float32))
    return buf.getvalue()


def _zip() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("archive/data.pkl", pickle.dumps({"layers.0.weight": [0.0] * 18}))
    return buf.getvalue()


(_N,) = struct.unpack("<Q", GOOD[:8])
_BODY_LEN = len(GOOD) - 8 - _N

# (id, edit of the good file, needles Rust must print, needles numpy must print, Rust error, numpy error)
Row = tuple[str, Edit, list[str], list[str], type[LvadError], type[LvadError]]
F, V = FormatError, InvalidValueError
ROWS: list[Row] = [
    ("empty file", raw(b""), ["0 bytes", "too short"], ["shorter than the 8-byte header"], F, F),
    ("four bytes", raw(b"\x00\x01\x02\x03"), ["4 bytes", "too short"], ["8-byte header"], F, F),
    ("header length only", raw(struct.pack("<Q", 0)), ["header length 0"], ["header is not JSON"], F, F),
    (
        "header length huge",
        raw(struct.pack("<Q", 2**63) + GOOD[8:]),
        ["header length", "does not fit"],
        ["header length", "runs past the end"],
        F,
        F,
    ),
    (
        "header length past end",
        raw(struct.pack("<Q", _N + 1000) + GOOD[8:]),
        ["does not fit"],
        ["runs past the end"],
        F,
        F,
    ),
    ("truncated in the header", raw(GOOD[: 8 + _N // 2]), ["does not fit"], ["runs past the end"], F, F),
    (
        "truncated body by 4 bytes",
        raw(GOOD[:-4]),
        ["layers.1.bias", "data_offsets"],
        ["layers.1.bias", "offsets"],
        F,
        F,
    ),
    (
        "truncated body to nothing",
        raw(GOOD[: 8 + _N]),
        ["layers.0.weight", "data_offsets"],
        ["layers.0.weight", "offsets"],
        F,
        F,
    ),
    (
        "header not JSON",
        raw(struct.pack("<Q", 8) + b"not json" + GOOD[8 + _N :]),
        ["model header"],
        ["header is not JSON"],
        F,
        F,
    ),
    (
        "header invalid utf-8",
        raw(struct.pack("<Q", 8) + b'{"\xff\xfe":1}'[:8] + b""),
        ["model header"],
        ["not JSON"],
        F,
        F,
    ),
    (
        "header JSON list",
        lambda h, b: join([1, 2], b),
        ["model header", "not a JSON object"],
        ["header is a JSON list"],
        F,
        F,
    ),
    (
        "header JSON string",
        lambda h, b: join("lvadcore", b),
        ["not a JSON object"],
        ["header is a JSON str"],
        F,
        F,
    ),
    ("header JSON null", raw(struct.pack("<Q", 8) + b"null    "), ["not a JSON object"], ["NoneType"], F, F),
    (
        "no metadata",
        lambda h, b: join({k: v for k, v in h.items() if k != "__metadata__"}, b),
        ["__metadata__", "missing"],
        ["format is None"],
        F,
        F,
    ),
    (
        "metadata a list",
        lambda h, b: join({**h, "__metadata__": ["lvadcore-cnn-1"]}, b),
        ["__metadata__"],
        ["'__metadata__' is a JSON list"],
        F,
        F,
    ),
    (
        "format tag wrong",
        meta("format", "lvadcore-cnn-2"),
        ["format", "lvadcore-cnn-2", "lvadcore-cnn-1"],
        ["format is 'lvadcore-cnn-2'", "lvadcore-cnn-1"],
        F,
        F,
    ),
    (
        "format tag missing",
        meta("format", None),
        ["format", "None", "lvadcore-cnn-1"],
        ["format is None"],
        F,
        F,
    ),
    (
        "format tag an integer",
        meta("format", 1),
        ["format", "lvadcore-cnn-1"],
        ["'format' is 1, not a string"],
        F,
        F,
    ),
    ("checksum wrong", meta("checksum", "0" * 64), ["checksum", "0" * 64], ["checksum", "0" * 64], F, F),
    ("checksum missing", meta("checksum", None), ["checksum", "missing"], ["'checksum' is missing"], F, F),
    ("checksum empty", meta("checksum", ""), ["checksum", "file says"], ["checksum", "does not match"], F, F),
    (
        "one weight byte flipped",
        lambda h, b: join(h, bytes([b[0] ^ 1]) + b[1:]),
        ["checksum", "weights hash"],
        ["checksum", "does not match"],
        F,
        F,
    ),
    (
        "NaN weight",
        weight_value(3, float("nan")),
        ["layers.0.weight", "non-finite weight at index 3"],
        ["layers.0.weight", "non-finite weight at index 3"],
        F,
        F,
    ),
    (
        "inf weight",
        weight_value(0, float("inf")),
        ["layers.0.weight", "non-finite"],
        ["layers.0.weight", "non-finite"],
        F,
        F,
    ),
    (
        "-inf bias",
        weight_value(18, float("-inf")),
        ["layers.0.bias", "non-finite weight at index 0"],
        ["layers.0.bias", "non-finite weight at index 0"],
        F,
        F,
    ),
    (
        "tensor shape wrong",
        tensor("layers.0.weight", shape=[2, 1, 8]),
        ["layers.0.weight", "shape [2, 1, 8]"],
        ["layers.0.weight", "(2, 1, 8)"],
        F,
        F,
    ),
    (
        "tensor shape transposed",
        tensor("layers.1.weight", shape=[150, 1]),
        ["layers.1.weight", "[150, 1]", "[1, 150]"],
        ["layers.1.weight", "(150, 1)", "(1, 150)"],
        F,
        F,
    ),
    (
        "tensor shape negative",
        tensor("layers.0.bias", shape=[-2]),
        ["layers.0.bias", "shape"],
        ["layers.0.bias", "shape"],
        F,
        F,
    ),
    (
        "tensor shape strings",
        tensor("layers.0.bias", shape=["2"]),
        ["layers.0.bias", "shape"],
        ["layers.0.bias", "not integers"],
        F,
        F,
    ),
    (
        "tensor dtype F16",
        tensor("layers.0.weight", dtype="F16"),
        ["layers.0.weight", "F16", "F32"],
        ["layers.0.weight", "F16", "F32"],
        F,
        F,
    ),
    (
        "tensor dtype missing",
        tensor("layers.0.bias", dtype=None),
        ["layers.0.bias", "F32"],
        ["layers.0.bias", "F32"],
        F,
        F,
    ),
    (
        "data_offsets reversed",
        tensor("layers.0.bias", data_offsets=[80, 72]),
        ["layers.0.bias", "data_offsets"],
        ["layers.0.bias", "offsets 80..72"],
        F,
        F,
    ),
    (
        "data_offsets past end",
        tensor("layers.1.bias", data_offsets=[_BODY_LEN, _BODY_LEN + 4]),
        ["layers.1.bias", "data_offsets"],
        ["layers.1.bias", "offsets"],
        F,
        F,
    ),
    (
        "data_offsets strings",
        tensor("layers.1.bias", data_offsets=["0", "4"]),
        ["layers.1.bias", "data_offsets"],
        ["layers.1.bias", "not integers"],
        F,
        F,
    ),
    (
        "data_offsets missing",
        tensor("layers.1.bias", data_offsets=None),
        ["layers.1.bias", "data_offsets"],
        ["layers.1.bias", "data_offsets None"],
        F,
        F,
    ),
    (
        "tensor entry a number",
        lambda h, b: join({**h, "layers.1.bias": 3}, b),
        ["layers.1.bias"],
        ["layers.1.bias", "not an object"],
        F,
        F,
    ),
    (
        "tensor missing",
        lambda h, b: join({k: v for k, v in h.items() if k != "layers.1.bias"}, b),
        ["layers.1.bias", "tensor missing"],
        ["layers.1.bias", "is missing"],
        F,
        F,
    ),
    (
        "architecture not JSON",
        meta("architecture", "[conv1d"),
        ["architecture"],
        ["unreadable metadata"],
        F,
        F,
    ),
    (
        "architecture a dict",
        meta("architecture", json.dumps({"type": "flatten"})),
        ["architecture", "JSON list"],
        ["architecture", "JSON list"],
        F,
        F,
    ),
    (
        "architecture empty",
        meta("architecture", "[]"),
        ["architecture", "one output"],
        ["ends with None outputs"],
        F,
        F,
    ),
    (
        "architecture entry a number",
        arch(lambda a: a.insert(0, 7)),
        ["architecture[0].type", "missing"],
        ["architecture", "layer objects"],
        F,
        F,
    ),
    (
        "layer type unknown",
        arch(lambda a: a[1].update(type="relu6")),
        ["architecture[1].type", "relu6"],
        ["architecture entry 1", "relu6"],
        F,
        F,
    ),
    (
        "conv kernel zero",
        arch(lambda a: a[0].update(kernel=0)),
        ["architecture[0]", "k=0"],
        ["entry 0", "kernel = 0"],
        F,
        F,
    ),
    (
        "conv stride string",
        arch(lambda a: a[0].update(stride="4")),
        ["architecture[0].stride"],
        ["entry 0", "stride = '4'"],
        F,
        F,
    ),
    (
        "conv in channels wrong",
        arch(lambda a: a[0].update({"in": 3})),
        ["architecture[0]", "in=3"],
        ["layers.0.weight", "(2, 3, 9)"],
        F,
        F,
    ),
    (
        "conv pad negative",
        arch(lambda a: a[0].update(pad_left=-1)),
        ["architecture[0].pad_left"],
        ["entry 0", "pad_left = -1"],
        F,
        F,
    ),
    (
        "linear in wrong",
        arch(lambda a: a[4].update({"in": 151})),
        ["architecture[4]", "in=151"],
        ["layers.1.weight", "(1, 151)"],
        F,
        F,
    ),
    ("no flatten", arch(lambda a: a.pop(3)), ["architecture[3]", "flatten first"], ["linear entry 3"], F, F),
    (
        "pool after flatten",
        arch(lambda a: a.insert(4, {"type": "maxpool1d", "kernel": 1, "stride": 1})),
        ["architecture[4]", "maxpool1d does not fit"],
        ["maxpool1d entry 4 follows flatten"],
        F,
        F,
    ),
    (
        "slope above one",
        arch(lambda a: a[1].update(slope=2.0)),
        ["architecture[1].slope", "2", "0 <= slope < 1"],
        ["entry 1", "slope = 2.0", "0 <= slope < 1"],
        V,
        F,
    ),
    (
        "slope missing",
        arch(lambda a: a[1].pop("slope")),
        ["architecture[1].slope", "missing"],
        ["entry 1", "slope = None"],
        F,
        F,
    ),
    (
        "pool kernel huge",
        arch(lambda a: a[2].update(kernel=10**5)),
        ["architecture[2]", "maxpool1d"],
        ["entry 2", "signal is empty"],
        F,
        F,
    ),
    (
        "input_length text",
        meta("input_length", "six hundred"),
        ["input_length", "not a number"],
        ["unreadable metadata"],
        F,
        F,
    ),
    (
        "input_length zero",
        meta("input_length", "0"),
        ["input_length", "0", "16 <= length"],
        ["input_length", "0", "16 <= input_length"],
        V,
        F,
    ),
    (
        "input_length missing",
        meta("input_length", None),
        ["input_length", "missing"],
        ["'input_length' is missing"],
        F,
        F,
    ),
    (
        "input_length mismatch",
        meta("input_length", "800"),
        ["architecture[4]", "linear in=150"],
        ["linear entry 4", "150"],
        F,
        F,
    ),
    (
        "input_std zero",
        meta("input_std", "0.0"),
        ["input_std", "> 0"],
        ["input_std", "0.0", "0 < value"],
        F,
        F,
    ),
    (
        "output_std negative",
        meta("output_std", "-2.0"),
        ["output_std", "> 0"],
        ["output_std", "-2.0", "0 < value"],
        F,
        F,
    ),
    (
        "input_mean nan",
        meta("input_mean", "nan"),
        ["input_mean", "not finite"],
        ["input_mean", "nan", "finite"],
        F,
        F,
    ),
    (
        "output_mean inf",
        meta("output_mean", "inf"),
        ["output_mean", "not finite"],
        ["output_mean", "inf"],
        F,
        F,
    ),
    (
        "output_mean missing",
        meta("output_mean", None),
        ["output_mean", "missing"],
        ["'output_mean' is missing"],
        F,
        F,
    ),
    (
        "a pickle of the tensors",
        raw(pickle.dumps({"layers.0.weight": np.zeros((2, 1, 9), np.float32)})),
        ["header length", "not a safetensors file"],
        ["header length", "not a safetensors CNN file"],
        F,
        F,
    ),
    (
        "a pickle of a list",
        raw(pickle.dumps([1.0] * 100)),
        ["not a safetensors file"],
        ["not a safetensors CNN file"],
        F,
        F,
    ),
    ("a torch-style zip", raw(_zip()), ["not a safetensors file"], ["not a safetensors CNN file"], F, F),
    ("a numpy npz", raw(_npz()), ["not a safetensors file"], ["not a safetensors CNN file"], F, F),
    (
        "a JSON text file",
        raw(b'{"format": "lvadcore-cnn-1"}\n'),
        ["not a safetensors file"],
        ["not a safetensors CNN file"],
        F,
        F,
    ),
    (
        "a TOML text file",
        raw(b'preset = "default"\n[overrides]\n'),
        ["not a safetensors file"],
        ["not a safetensors CNN file"],
        F,
        F,
    ),
]


def build(edit: Edit) -> bytes:
    header, body = split(GOOD)
    return edit(header, body)


def _huge_conv() -> Path:
    """A conv1d whose kernel and padding claim 10^12 samples (refused before any allocation)."""
    path = DIR / "huge-conv.safetensors"
    path.write_bytes(build(arch(lambda a: a[0].update(kernel=10**12, pad_left=10**12))))
    return path


def _meta_file(key: str, value: str) -> Path:
    path = DIR / f"meta-{key}.safetensors"
    path.write_bytes(build(meta(key, value)))
    return path


def _extra_tensor() -> Path:
    path = DIR / "extra.safetensors"
    path.write_bytes(build(lambda h, b: join({**h, "layers.9.weight": h["layers.1.bias"]}, b)))
    return path


def cases() -> list[Case]:
    out: list[Case] = []
    for k, (name, edit, rust, numpy, rust_err, numpy_err) in enumerate(ROWS):
        data = build(edit)
        path = DIR / f"bad{k:03d}.safetensors"
        path.write_bytes(data)
        p = str(path)
        out.append((f"rust file: {name}", lambda p=p: _core.CnnModel(p), rust_err, rust))
        out.append((f"rust bytes: {name}", lambda d=data: _core.CnnModel.from_bytes(d), rust_err, rust))
        out.append((f"numpy: {name}", lambda p=p: export.NumpyCnn.load(p), numpy_err, [p, *numpy]))
    missing = str(DIR / "missing.safetensors")
    pickled = DIR / f"bad{[r[0] for r in ROWS].index('a pickle of the tensors'):03d}.safetensors"
    out += [
        ("rust file: missing", lambda: _core.CnnModel(missing), FormatError, [missing]),
        ("numpy: missing", lambda: export.NumpyCnn.load(missing), FormatError, [missing, "cannot read"]),
        ("load_estimator: missing", lambda: export.load_estimator(missing), FormatError, [missing]),
        ("rust file: a directory", lambda: _core.CnnModel(str(DIR)), FormatError, [str(DIR)]),
        (
            "load_estimator: a pickle",
            lambda: export.load_estimator(pickled),
            FormatError,
            ["not a safetensors CNN file", "8-byte header length"],
        ),
        (
            "load_estimator: huge conv",
            lambda: export.load_estimator(_huge_conv()),
            FormatError,
            ["huge-conv", "kernel = 1000000000000", "1..10^6"],
        ),
        (
            "numpy: huge conv",
            lambda: export.NumpyCnn.load(_huge_conv()),
            FormatError,
            ["huge-conv", "kernel = 1000000000000"],
        ),
        # Finite but absurd scales: the Rust loader accepts them and its float32 forward gives NaN.
        (
            "numpy: output_std 1e308",
            lambda: export.NumpyCnn.load(_meta_file("output_std", "1e308")),
            FormatError,
            ["output_std", "1e+308", "0 < value <= 1e6"],
        ),
        (
            "load_estimator: input_mean -1e300",
            lambda: export.load_estimator(_meta_file("input_mean", "-1e300")),
            FormatError,
            ["input_mean", "-1e+300", "|value| <= 1e6"],
        ),
        # The Rust loader ignores tensors the architecture does not use (their bytes are not hashed).
        (
            "numpy: extra tensor",
            lambda: export.NumpyCnn.load(_extra_tensor()),
            FormatError,
            ["layers.9.weight", "not used"],
        ),
    ]
    return out


CASES = cases()


def test_rows_are_built_from_a_loadable_file() -> None:
    """The mutations start from a file all three loaders accept, so each row tests its one defect."""
    _core.CnnModel(str(DIR / "good.safetensors"))
    _core.CnnModel.from_bytes(GOOD)
    export.NumpyCnn.load(DIR / "good.safetensors")
    assert build(lambda h, b: join(h, b)) == GOOD


@pytest.mark.parametrize(("call", "error", "needles"), [c[1:] for c in CASES], ids=ids(CASES))
def test_bad_weights(call: Callable[[], object], error: type[LvadError], needles: list[str]) -> None:
    problem = outcome(call, error, needles)
    assert not problem, problem


def test_failed_model_write_keeps_the_old_file(monkeypatch: pytest.MonkeyPatch) -> None:
    """`export.save` writes beside the target and renames: a write that dies leaves the old model."""
    torch = pytest.importorskip("torch")
    from lvadcore.model import CnnConfig, PreloadCnn

    torch.manual_seed(0)
    model = PreloadCnn(CnnConfig()).eval()
    target = DIR / "atomic" / "model.safetensors"
    export.save(model, target)
    before = target.read_bytes()

    def dies(src: Any, dst: Any) -> None:
        Path(src).write_bytes(b"partial")  # the temporary file is cut short, then the disk is full
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(export.os, "replace", dies)
    with pytest.raises(OSError, match="No space"):
        export.save(model, target)
    assert target.read_bytes() == before
    assert sorted(p.name for p in target.parent.iterdir()) == ["model.safetensors"]
    export.NumpyCnn.load(target)


def test_rust_loader_survives_a_huge_conv_header() -> None:
    """`_core.CnnModel` on a header claiming a 10^12-tap kernel: a typed error, not an abort.

    The Rust loader bounds every layer field (<= 10^6) and every buffer it would allocate (<= 2^24
    values) before allocating; it once built the tap table first and the process aborted.
    """
    code = (
        "import sys\nfrom lvadcore import _core, errors\n"
        "try:\n    _core.CnnModel(sys.argv[1])\n"
        "except (errors.FormatError, errors.InvalidValueError) as e:\n"
        "    sys.exit(0 if 'architecture[0]' in str(e) else 4)\nsys.exit(3)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(_huge_conv())], capture_output=True, timeout=60, check=False
    )
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-300:]
