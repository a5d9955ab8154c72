"""The CNN weight file (safetensors, format "lvadcore-cnn-1"): export from torch, load and run with numpy.

File layout. Tensors `layers.{i}.weight` (conv: out x in x kernel; linear: out x in) and
`layers.{i}.bias`, little-endian float32, where `i` counts only the layers with weights, in order;
batch normalisation is folded into the convolution before it,

    w' = w * s,  b' = (b - running_mean) * s + beta,  s = gamma / sqrt(running_var + eps).

String metadata: "format", "architecture" (JSON list of layer dicts: conv1d with in/out/kernel/stride/
pad_left/pad_right, leaky_relu with slope, maxpool1d with kernel/stride, flatten, linear with in/out;
dropout is absent at inference), "input_length", "fs", "input_mean", "input_std", "output_mean",
"output_std" (float repr), "lvadcore_version", "train_info" (JSON) and "checksum": SHA-256 hex of the
concatenated tensor bytes in the order layers.0.weight, layers.0.bias, layers.1.weight, ...

Inference is `y = f((x - input_mean) / input_std) * output_std + output_mean` with zero padding in the
normalised domain. Reading, writing and the reference forward pass here need numpy only (the
safetensors format is parsed and written directly), so the core install estimates without torch or
safetensors; exporting from torch needs the `train` extra.

An ensemble file (format "lvadcore-cnn-ensemble-1", `save_ensemble`) holds several such networks:
member m's tensors and metadata keys under `members.{m}.`, and its own "members" (count), "input_length",
"fs", "lvadcore_version", "train_info" and "checksum" (SHA-256 hex of the members' checksums, in
order, concatenated). Its estimate is the mean of the members'; `load_numpy`, `load_rust` and the
closed loop take either kind.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from lvadcore.errors import FormatError, InvalidValueError, LvadError, ShapeError

if TYPE_CHECKING:
    from lvadcore.model import PreloadCnn

FORMAT = "lvadcore-cnn-1"
ENSEMBLE_FORMAT = "lvadcore-cnn-ensemble-1"
MAX_MEMBERS = 64
DEFAULT_MODEL = Path(__file__).parent / "data" / "default_cnn.safetensors"
_NORM_KEYS = ("input_mean", "input_std", "output_mean", "output_std")


def _bad(path: str | Path, why: str) -> FormatError:
    return FormatError(
        f"invalid CNN model file {str(path)!r}: {why} (allowed: a '{FORMAT}' safetensors file)",
        field="model",
        value=str(path),
        allowed=f"{FORMAT} safetensors",
    )


def checksum(tensors: dict[str, NDArray[np.float32]]) -> str:
    """SHA-256 hex of the tensors' little-endian float32 bytes, in layer order (weight, then bias)."""
    h = hashlib.sha256()
    for name in _ordered_names(tensors):
        h.update(np.ascontiguousarray(tensors[name], dtype="<f4").tobytes())
    return h.hexdigest()


def _ordered_names(tensors: dict[str, Any]) -> list[str]:
    n = len({k.rsplit(".", 1)[0] for k in tensors})
    return [f"layers.{i}.{p}" for i in range(n) for p in ("weight", "bias")]


# ---------------------------------------------------------------- export (torch)


def _conv_pads(conv: Any) -> tuple[int, int]:
    k = int(conv.kernel_size[0])
    if conv.padding == "same":
        # torch pads an even kernel's extra sample on the right.
        left = (k - 1) // 2
        return left, k - 1 - left
    p = int(conv.padding[0])
    return p, p


def _np64(t: Any) -> NDArray[np.float64]:
    out: NDArray[np.float64] = t.detach().double().cpu().numpy()
    return out


def _int(v: Any) -> int:
    return int(v[0]) if isinstance(v, tuple | list) else int(v)


def fold(model: PreloadCnn) -> tuple[list[dict[str, Any]], dict[str, NDArray[np.float32]]]:
    """The inference architecture and float32 tensors of a torch model, batch norm folded."""
    from torch import nn

    arch: list[dict[str, Any]] = []
    tensors: dict[str, NDArray[np.float32]] = {}
    mods = list(model.layers)
    i, j = 0, 0
    while j < len(mods):
        m = mods[j]
        if isinstance(m, nn.Conv1d):
            w = m.weight.detach().double().numpy()
            b = np.zeros(w.shape[0]) if m.bias is None else m.bias.detach().double().numpy()
            if j + 1 < len(mods) and isinstance(mods[j + 1], nn.BatchNorm1d):
                bn = mods[j + 1]
                assert isinstance(bn, nn.BatchNorm1d)
                running_var = _np64(bn.running_var)
                running_mean = _np64(bn.running_mean)
                s = _np64(bn.weight) / np.sqrt(running_var + bn.eps)
                w = w * s[:, None, None]
                b = (b - running_mean) * s + _np64(bn.bias)
                j += 1
            pl, pr = _conv_pads(m)
            arch.append(
                {
                    "type": "conv1d",
                    "in": int(m.in_channels),
                    "out": int(m.out_channels),
                    "kernel": int(m.kernel_size[0]),
                    "stride": int(m.stride[0]),
                    "pad_left": pl,
                    "pad_right": pr,
                }
            )
        elif isinstance(m, nn.Linear):
            w = m.weight.detach().double().numpy()
            b = m.bias.detach().double().numpy()
            arch.append({"type": "linear", "in": int(m.in_features), "out": int(m.out_features)})
        else:
            if isinstance(m, nn.LeakyReLU):
                arch.append({"type": "leaky_relu", "slope": float(m.negative_slope)})
            elif isinstance(m, nn.MaxPool1d):
                arch.append({"type": "maxpool1d", "kernel": _int(m.kernel_size), "stride": _int(m.stride)})
            elif isinstance(m, nn.Flatten):
                arch.append({"type": "flatten"})
            elif not isinstance(m, nn.Dropout):
                raise TypeError(f"cannot export layer {m!r}")
            j += 1
            continue
        tensors[f"layers.{i}.weight"] = w.astype(np.float32)
        tensors[f"layers.{i}.bias"] = b.astype(np.float32)
        i += 1
        j += 1
    return arch, tensors


def save(
    model: PreloadCnn, path: str | Path, *, fs: float = 200.0, train_info: dict[str, Any] | None = None
) -> str:
    """Write `model` (eval-mode semantics) to `path`; returns the checksum."""
    from lvadcore import __version__

    arch, tensors = fold(model)
    digest = checksum(tensors)
    meta = {
        "format": FORMAT,
        "architecture": json.dumps(arch),
        "input_length": str(model.config.input_length),
        "fs": str(int(fs)) if float(fs).is_integer() else repr(float(fs)),
        **{k: repr(float(getattr(model, k))) for k in _NORM_KEYS},
        "lvadcore_version": __version__,
        "train_info": json.dumps(train_info or {}),
        "checksum": digest,
    }
    write_safetensors(tensors, meta, path)
    return digest


def train_info_of(metadata: Mapping[str, str]) -> dict[str, Any]:
    """A CNN file's own train_info (metadata "train_info", JSON); {} when absent or unreadable."""
    try:
        info = json.loads(metadata.get("train_info", "{}"))
    except ValueError:
        return {}
    return info if isinstance(info, dict) else {}


def model_identity(metadata: Mapping[str, str]) -> str:
    """What tells one CNN file's estimates from another's: its "checksum" (of the weight tensors) and,
    for a file `lvadcore.recalibration` rewrote, "+" and a digest of every network's output map after
    it. A recalibrated file keeps its weights, and so its checksum, but estimates otherwise."""
    from lvadcore.recalibration import history_in

    digest = str(metadata.get("checksum", ""))
    if not history_in(metadata):
        return digest
    maps = sorted((k, v) for k, v in metadata.items() if k.endswith(("output_mean", "output_std")))
    return f"{digest}+{hashlib.sha256(json.dumps(maps).encode()).hexdigest()[:16]}"


def short_identity(identity: str) -> str:
    """A `model_identity` for print: the checksum cut to 12 hex digits, the output-map digest kept."""
    digest, plus, maps = identity.partition("+")
    return digest[:12] + plus + maps


def ensemble_checksum(member_checksums: Sequence[str]) -> str:
    """An ensemble file's checksum: SHA-256 hex of its members' checksums (hex), concatenated."""
    return hashlib.sha256("".join(member_checksums).encode("ascii")).hexdigest()


def training_cohorts(metadata: Mapping[str, str]) -> tuple[list[str], list[int]]:
    """The training cohorts a CNN file's metadata records: the dataset directories that its
    train_info's "data" names (one path or a list) and its "cohort_seeds" (`lvadcore train` writes
    both), read from the file's own train_info and, in an ensemble, from every member's as well (an
    ensemble made of other runs' networks may record none of its own). In order, without repeats;
    entries of the wrong type are skipped."""
    members = [k for k in metadata if k.startswith("members.") and k.endswith(".train_info")]
    keys = ["train_info", *sorted(members, key=lambda k: (len(k), k))]  # member 0, 1, ..., 10, ...
    dirs: list[str] = []
    seeds: list[int] = []
    for key in keys:
        try:
            info = json.loads(metadata.get(key, "{}"))
        except ValueError:
            continue
        if not isinstance(info, dict):
            continue
        data = info.get("data")
        for d in [data] if isinstance(data, str) else data if isinstance(data, list) else []:
            if isinstance(d, str) and d not in dirs:
                dirs.append(d)
        recorded = info.get("cohort_seeds")
        for v in recorded if isinstance(recorded, list) else []:
            if isinstance(v, int) and not isinstance(v, bool) and v not in seeds:
                seeds.append(v)
    return dirs, seeds


def save_ensemble(
    members: Sequence[str | Path | NumpyCnn | NumpyEnsemble],
    path: str | Path,
    *,
    train_info: dict[str, Any] | None = None,
) -> str:
    """Write the ensemble of the CNN files `members` to `path` (format "lvadcore-cnn-ensemble-1": its
    estimate is the mean of the members'); returns its checksum.

    A member is a file path or a file already loaded by `load_numpy`. A member file is one network,
    or an ensemble whose networks all join (so the shipped ensemble and one more network make a
    three-network file). Each network is checked as `NumpyCnn.load` checks a file; all must share the
    input length and sampling rate, and none may appear twice (the same checksum: it would count
    double in the mean). Network m's tensors and metadata are stored under `members.{m}.`,
    unchanged, so each keeps its own normalisation, checksum and train_info. Needs numpy only."""
    from lvadcore import __version__

    nets: list[NumpyCnn] = []
    source: list[int] = []  # the index in `members` of the file each network came from
    for i, m in enumerate(members):
        found = (m if isinstance(m, NumpyCnn | NumpyEnsemble) else load_numpy(m)).networks
        nets += found
        source += [i] * len(found)
    if not 1 <= len(nets) <= MAX_MEMBERS:
        raise InvalidValueError(
            f"invalid value for 'members': {len(members)} files with {len(nets)} networks "
            f"(allowed: 1 to {MAX_MEMBERS} networks)",
            field="members",
            value=str(len(nets)),
            allowed=f"1..{MAX_MEMBERS} networks",
        )
    first = nets[0]
    seen: dict[str, int] = {}
    for net, i in zip(nets, source, strict=True):
        for key in ("input_length", "fs"):
            if net.metadata.get(key) != first.metadata.get(key):
                raise InvalidValueError(
                    f"invalid value for 'members[{i}]': {net.path!r} has {key} {net.metadata.get(key)} "
                    f"(allowed: the first member's, {first.metadata.get(key)})",
                    field=f"members[{i}]",
                    value=str(net.metadata.get(key)),
                    allowed=str(first.metadata.get(key)),
                )
        digest = net.metadata["checksum"]
        if digest in seen:
            raise InvalidValueError(
                f"invalid value for 'members[{i}]': {net.path!r} holds network {digest[:12]}..., "
                f"which members[{seen[digest]}] holds too (allowed: each network once)",
                field=f"members[{i}]",
                value=digest,
                allowed="distinct networks",
            )
        seen[digest] = i
    tensors = {f"members.{m}.{k}": t for m, net in enumerate(nets) for k, t in net.tensors.items()}
    meta = {f"members.{m}.{k}": v for m, net in enumerate(nets) for k, v in net.metadata.items()}
    digest = ensemble_checksum([net.metadata["checksum"] for net in nets])
    meta |= {
        "format": ENSEMBLE_FORMAT,
        "members": str(len(nets)),
        "input_length": str(first.input_length),
        "fs": first.metadata.get("fs", "200"),
        "lvadcore_version": __version__,
        "train_info": json.dumps(train_info or {}),
        "checksum": digest,
    }
    write_safetensors(tensors, meta, path)
    return digest


def write_safetensors(
    tensors: dict[str, NDArray[np.float32]], metadata: dict[str, str], path: str | Path
) -> None:
    """Write float32 `tensors` and string `metadata` as a safetensors file, with numpy alone: the
    header (JSON, padded with spaces to a multiple of 8 bytes) lists the tensors in name order, their
    little-endian data follow in that order. Written beside the target and renamed into place, so a
    failed write never leaves a partial file where a good model was."""
    header: dict[str, Any] = {"__metadata__": dict(metadata)}
    blobs = []
    offset = 0
    for name in sorted(tensors):
        t = np.ascontiguousarray(tensors[name], dtype="<f4")
        header[name] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [offset, offset + t.nbytes]}
        blobs.append(t.tobytes())
        offset += t.nbytes
    raw = json.dumps(header, separators=(",", ":")).encode()
    raw += b" " * (-len(raw) % 8)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(struct.pack("<Q", len(raw)))
            f.write(raw)
            for b in blobs:
                f.write(b)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


# ---------------------------------------------------------------- load + numpy forward


def read_safetensors(path: str | Path) -> tuple[dict[str, NDArray[np.float32]], dict[str, str]]:
    """Tensors (F32 only) and metadata of a safetensors file, parsed with numpy alone."""
    try:
        raw = Path(path).read_bytes()
    except OSError as e:
        raise _bad(path, f"cannot read it ({e.strerror or e})") from None
    if len(raw) < 8:
        raise _bad(path, "shorter than the 8-byte header length")
    (n,) = struct.unpack("<Q", raw[:8])
    if 8 + n > len(raw) and raw[8:9] != b"{":
        # Not a truncated safetensors file (whose JSON header starts with "{" after the length) but
        # another kind of file: its first 8 bytes read as an absurd length, which says nothing.
        raise _bad(
            path,
            f"it is not a safetensors CNN file (those start with an 8-byte header length and a JSON "
            f"header; this {len(raw)}-byte file starts with {raw[:12]!r}, so the header length would be "
            f"{n}, which runs past the end of the file)",
        )
    if 8 + n > len(raw):
        raise _bad(path, f"header length {n} runs past the end of the file (truncated?)")
    try:
        header = json.loads(raw[8 : 8 + n])
    except ValueError as e:
        raise _bad(path, f"header is not JSON ({e})") from None
    if not isinstance(header, dict):
        raise _bad(path, f"header is a JSON {type(header).__name__}, not an object")
    meta = header.pop("__metadata__", {}) or {}
    if not isinstance(meta, dict):
        raise _bad(path, f"'__metadata__' is a JSON {type(meta).__name__}, not an object")
    body = memoryview(raw)[8 + n :]
    tensors: dict[str, NDArray[np.float32]] = {}
    for name, info in header.items():
        if not isinstance(info, dict):
            raise _bad(path, f"tensor {name!r} is described by {info!r}, not an object")
        if info.get("dtype") != "F32":
            raise _bad(path, f"tensor {name!r} has dtype {info.get('dtype')!r}, not F32")
        offsets, dims = info.get("data_offsets"), info.get("shape")
        if not (isinstance(offsets, list) and isinstance(dims, list)) or not (
            _ints(offsets) and len(offsets) == 2 and _ints(dims)
        ):
            raise _bad(
                path, f"tensor {name!r} has data_offsets {offsets!r} and shape {dims!r} (not integers)"
            )
        a, b = offsets
        shape = tuple(dims)
        if min(shape, default=0) < 0 or len(shape) > 8:
            raise _bad(path, f"tensor {name!r} has shape {shape}")
        if not 0 <= a <= b <= len(body) or (b - a) != 4 * int(np.prod(shape, dtype=np.int64)):
            raise _bad(path, f"tensor {name!r} has offsets {a}..{b} that do not match shape {shape}")
        tensors[name] = np.frombuffer(body[a:b], dtype="<f4").reshape(shape).astype(np.float32)
    for k, v in meta.items():
        if not isinstance(v, str):
            raise _bad(path, f"metadata {k!r} is {v!r}, not a string (safetensors metadata holds strings)")
    return tensors, dict(meta)


def _ints(v: object) -> bool:
    """A JSON list of non-bool integers."""
    return isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in v)


@dataclass(frozen=True)
class NumpyCnn:
    """A loaded, checked CNN file; `predict` is the float64 numpy reference forward pass."""

    path: str
    architecture: list[dict[str, Any]]
    tensors: dict[str, NDArray[np.float32]]
    metadata: dict[str, str]
    input_length: int
    input_mean: float
    input_std: float
    output_mean: float
    output_std: float

    @staticmethod
    def load(path: str | Path = DEFAULT_MODEL) -> NumpyCnn:
        """A one-network file (an ensemble file: `load_numpy`)."""
        tensors, meta = read_safetensors(path)
        if meta.get("format") == ENSEMBLE_FORMAT:
            raise _bad(path, "it is an ensemble file (load it with lvadcore.export.load_numpy)")
        return NumpyCnn.from_parts(path, tensors, meta)

    @staticmethod
    def from_parts(
        path: str | Path, tensors: dict[str, NDArray[np.float32]], meta: dict[str, str]
    ) -> NumpyCnn:
        """Check one network's tensors and metadata as read from `path` (named in errors)."""
        if meta.get("format") != FORMAT:
            raise _bad(path, f"format is {meta.get('format')!r}")
        for key in ("architecture", "input_length", *_NORM_KEYS, "checksum"):
            if key not in meta:
                raise _bad(path, f"metadata key {key!r} is missing")
        try:
            arch = json.loads(meta["architecture"])
            length = int(meta["input_length"])
            norm = {k: float(meta[k]) for k in _NORM_KEYS}
        except ValueError as e:
            raise _bad(path, f"unreadable metadata ({e})") from None
        for key, v in norm.items():
            # Flow is a few L/min and preload tens of mmHg; far beyond, the float32 forward overflows.
            std = key.endswith("_std")
            if not (np.isfinite(v) and (0 < v <= 1e6 if std else abs(v) <= 1e6)):
                allowed = "finite, 0 < value <= 1e6" if std else "finite, |value| <= 1e6"
                raise _bad(path, f"metadata {key!r} is {v} (allowed: {allowed})")
        if not 16 <= length <= 100_000:
            raise _bad(path, f"metadata 'input_length' is {length} (allowed: 16 <= input_length <= 100000)")
        if not isinstance(arch, list) or not all(isinstance(layer, dict) for layer in arch):
            raise _bad(path, "metadata 'architecture' is not a JSON list of layer objects")
        _check_shapes(path, arch, tensors, length)
        for name, t in tensors.items():
            if not np.isfinite(t).all():
                bad = int(np.flatnonzero(~np.isfinite(t.ravel()))[0])
                raise _bad(path, f"tensor {name!r} has a non-finite weight at index {bad} (allowed: finite)")
        digest = checksum(tensors)
        if digest != meta["checksum"]:
            raise _bad(path, f"checksum {digest} does not match the stored {meta['checksum']}")
        return NumpyCnn(str(path), arch, tensors, meta, length, **norm)

    @property
    def train_info(self) -> dict[str, Any]:
        info: dict[str, Any] = json.loads(self.metadata.get("train_info", "{}"))
        return info

    @property
    def networks(self) -> list[NumpyCnn]:
        """This one network, as a list (the same view as `NumpyEnsemble.networks`)."""
        return [self]

    def predict(self, windows: NDArray[np.floating[Any]], batch: int = 2048) -> NDArray[np.float64]:
        """Preload (mmHg) of each window: `windows` is (n, input_length) pump flow, L/min."""
        try:
            x = np.asarray(windows, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise InvalidValueError(
                f"invalid value for 'windows': {e} (allowed: real numbers, shape (n, {self.input_length}))",
                field="windows",
                value=str(windows)[:80],
                allowed=f"real numbers, shape (n, {self.input_length})",
            ) from None
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.input_length:
            raise ShapeError(
                f"invalid shape for 'windows': {x.shape} (allowed: (n, {self.input_length}))",
                field="windows",
                value=str(x.shape),
                allowed=f"(n, {self.input_length})",
            )
        out = [self._forward(x[s : s + batch]) for s in range(0, x.shape[0], batch)]
        return np.concatenate(out) if out else np.zeros(0)

    def _forward(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        z = ((x - self.input_mean) / self.input_std)[:, None, :]
        i = 0
        for layer in self.architecture:
            kind = layer["type"]
            if kind in ("conv1d", "linear"):
                w = self.tensors[f"layers.{i}.weight"].astype(np.float64)
                b = self.tensors[f"layers.{i}.bias"].astype(np.float64)
                i += 1
                if kind == "conv1d":
                    z = _conv1d(z, w, b, layer["stride"], layer["pad_left"], layer["pad_right"])
                else:
                    z = z @ w.T + b
            elif kind == "leaky_relu":
                z = np.where(z >= 0, z, z * layer["slope"])
            elif kind == "maxpool1d":
                z = _maxpool1d(z, layer["kernel"], layer["stride"])
            elif kind == "flatten":
                z = z.reshape(z.shape[0], -1)
        y: NDArray[np.float64] = z[:, 0] * self.output_std + self.output_mean
        return y


def _conv1d(
    z: NDArray[np.float64], w: NDArray[np.float64], b: NDArray[np.float64], stride: int, pl: int, pr: int
) -> NDArray[np.float64]:
    zp = np.pad(z, ((0, 0), (0, 0), (pl, pr)))
    win = np.lib.stride_tricks.sliding_window_view(zp, w.shape[2], axis=2)[:, :, ::stride, :]
    # (n, in, L, k) x (out, in, k) -> (n, out, L)
    out: NDArray[np.float64] = np.einsum("nilk,oik->nol", win, w, optimize=True) + b[None, :, None]
    return out


def _maxpool1d(z: NDArray[np.float64], k: int, stride: int) -> NDArray[np.float64]:
    win = np.lib.stride_tricks.sliding_window_view(z, k, axis=2)[:, :, ::stride, :]
    out: NDArray[np.float64] = win.max(axis=3)
    return out


#: The most values one layer's output may hold (the paper's network needs a few thousand).
_MAX_ACTIVATIONS = 2**24
_LAYER_INTS = {
    "conv1d": ("in", "out", "kernel", "stride", "pad_left", "pad_right"),
    "linear": ("in", "out"),
    "maxpool1d": ("kernel", "stride"),
}


def _check_shapes(path: str | Path, arch: list[dict[str, Any]], tensors: dict[str, Any], length: int) -> None:
    """Walk the architecture with the signal shape and check every tensor against it."""
    channels, n, flat, i = 1, length, None, 0
    for k, layer in enumerate(arch):
        kind = layer.get("type")
        for key in _LAYER_INTS.get(str(kind), ()):
            v = layer.get(key)
            lo = 0 if key.startswith("pad") else 1
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= 10**6:
                raise _bad(path, f"architecture entry {k} ({kind}) has {key} = {v!r} (allowed: {lo}..10^6)")
        if kind == "leaky_relu":
            slope = layer.get("slope")
            if isinstance(slope, bool) or not isinstance(slope, int | float) or not 0 <= slope < 1:
                raise _bad(path, f"architecture entry {k} has slope = {slope!r} (allowed: 0 <= slope < 1)")
        if kind in ("conv1d", "linear"):
            want_w = (
                (layer["out"], layer["in"], layer["kernel"])
                if kind == "conv1d"
                else (layer["out"], layer["in"])
            )
            for part, want in (("weight", want_w), ("bias", (layer["out"],))):
                name = f"layers.{i}.{part}"
                if name not in tensors:
                    raise _bad(path, f"tensor {name!r} (architecture entry {k}, {kind}) is missing")
                if tuple(tensors[name].shape) != tuple(want):
                    raise _bad(path, f"tensor {name!r} has shape {tensors[name].shape}, expected {want}")
            if kind == "conv1d":
                if flat is not None or layer["in"] != channels:
                    raise _bad(
                        path, f"conv1d entry {k} takes {layer['in']} channels, the signal has {channels}"
                    )
                n = (n + layer["pad_left"] + layer["pad_right"] - layer["kernel"]) // layer["stride"] + 1
                channels = layer["out"]
            else:
                if flat is None or layer["in"] != flat:
                    raise _bad(path, f"linear entry {k} takes {layer['in']} features, the signal has {flat}")
                flat = layer["out"]
            i += 1
        elif kind == "maxpool1d":
            if flat is not None:
                raise _bad(path, f"maxpool1d entry {k} follows flatten (allowed: pooling before flatten)")
            n = (n - layer["kernel"]) // layer["stride"] + 1
        elif kind == "flatten":
            flat = channels * n
        elif kind != "leaky_relu":
            raise _bad(path, f"architecture entry {k} has unknown type {kind!r}")
        if n < 1:
            raise _bad(path, f"the signal is empty after architecture entry {k}")
        if channels * n > _MAX_ACTIVATIONS:
            raise _bad(
                path, f"architecture entry {k} makes {channels} x {n} values (allowed: <= {_MAX_ACTIVATIONS})"
            )
    if flat != 1:
        raise _bad(path, f"the network ends with {flat} outputs, expected 1")
    extra = set(tensors) - {f"layers.{j}.{p}" for j in range(i) for p in ("weight", "bias")}
    if extra:
        raise _bad(path, f"tensors {sorted(extra)} are not used by the architecture")


@dataclass(frozen=True)
class NumpyEnsemble:
    """A loaded, checked ensemble file; `predict` is the mean of its members' numpy forward passes."""

    path: str
    members: list[NumpyCnn]
    metadata: dict[str, str]
    input_length: int

    @staticmethod
    def load(path: str | Path) -> NumpyEnsemble:
        tensors, meta = read_safetensors(path)
        if meta.get("format") != ENSEMBLE_FORMAT:
            raise _bad(path, f"format is {meta.get('format')!r}, not {ENSEMBLE_FORMAT!r}")
        try:
            k, length = int(meta["members"]), int(meta["input_length"])
        except (KeyError, ValueError) as e:
            raise _bad(
                path, f"metadata 'members' or 'input_length' is missing or not an integer ({e})"
            ) from None
        if not 1 <= k <= MAX_MEMBERS:
            raise _bad(path, f"metadata 'members' is {k} (allowed: 1 <= members <= {MAX_MEMBERS})")
        owned = tuple(f"members.{m}." for m in range(k))
        for name in tensors:
            if not name.startswith(owned):
                raise _bad(path, f"tensor {name!r} belongs to no member of {k} (not used)")
        nets = []
        for m in range(k):
            pre = f"members.{m}."
            sub_t = {n.removeprefix(pre): t for n, t in tensors.items() if n.startswith(pre)}
            sub_m = {n.removeprefix(pre): v for n, v in meta.items() if n.startswith(pre)}
            try:
                net = NumpyCnn.from_parts(path, sub_t, sub_m)
            except FormatError as e:
                raise _bad(path, f"member {m}: {e}") from None
            if net.input_length != length:
                raise _bad(path, f"member {m} takes {net.input_length} samples, the ensemble {length}")
            nets.append(net)
        digest = ensemble_checksum([net.metadata["checksum"] for net in nets])
        if digest != meta.get("checksum"):
            raise _bad(path, f"checksum {digest} does not match the stored {meta.get('checksum')}")
        return NumpyEnsemble(str(path), nets, meta, length)

    @property
    def train_info(self) -> dict[str, Any]:
        info: dict[str, Any] = json.loads(self.metadata.get("train_info", "{}"))
        return info

    @property
    def networks(self) -> list[NumpyCnn]:
        """The member networks (what `save_ensemble` takes from an ensemble file)."""
        return list(self.members)

    def predict(self, windows: NDArray[np.floating[Any]], batch: int = 2048) -> NDArray[np.float64]:
        """Preload (mmHg) of each window: the mean of the members' estimates."""
        out: NDArray[np.float64] = np.mean([net.predict(windows, batch) for net in self.members], axis=0)
        return out


def load_numpy(path: str | Path = DEFAULT_MODEL) -> NumpyCnn | NumpyEnsemble:
    """The numpy engine of a one-network or an ensemble file, checked."""
    _, meta = read_safetensors(path)
    if meta.get("format") == ENSEMBLE_FORMAT:
        return NumpyEnsemble.load(path)
    return NumpyCnn.load(path)


def numpy_forward(path: str | Path, windows: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    """Preload (mmHg) of each window by the numpy reference forward pass of the file at `path`."""
    return load_numpy(path).predict(windows)


def load_rust(path: str | Path = DEFAULT_MODEL, kernels: str = "auto") -> Any:
    """The Rust `_core.CnnModel` of a CNN file, running `kernels` (`_core.KERNELS`); its errors
    name the file."""
    from lvadcore import _core

    # The numpy checks first: they bound every layer and activation size against the file, which the
    # Rust loader does only after allocating from the header's numbers (a crafted file could abort).
    load_numpy(path)
    try:
        return _core.CnnModel(str(path), kernels=kernels)
    except LvadError as e:
        if str(path) in str(e) or e.field == "kernels":  # a kernel set is about the CPU, not the file
            raise
        raise type(e)(
            f"invalid CNN model file {str(path)!r}: {e} (allowed: a '{FORMAT}' safetensors file)",
            e.field,
            e.value or str(path),
            e.allowed,
        ) from None


def load_estimator(path: str | Path = DEFAULT_MODEL) -> Any:
    """The fastest available engine for a CNN file: the Rust `_core.CnnModel` if built, else numpy."""
    from lvadcore import _core

    if getattr(_core, "CnnModel", None) is not None:
        return load_rust(path)
    return load_numpy(path)


__all__ = [
    "DEFAULT_MODEL",
    "ENSEMBLE_FORMAT",
    "FORMAT",
    "MAX_MEMBERS",
    "NumpyCnn",
    "NumpyEnsemble",
    "checksum",
    "ensemble_checksum",
    "fold",
    "load_estimator",
    "load_numpy",
    "load_rust",
    "model_identity",
    "numpy_forward",
    "read_safetensors",
    "save",
    "save_ensemble",
    "short_identity",
    "train_info_of",
    "write_safetensors",
]
