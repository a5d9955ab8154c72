"""The CNN as the firmware runtime's model blob (lvadcore-rt's format), written as C and Rust source.

`lvadcore export-firmware` writes a checked weight file as const arrays, so the pump's controller
needs no file parser: `arch` (u32 words: magic "LVRT", version, members, input length, then per
member its layer count and one record per layer), `norm` (per member input mean/SD and output
mean/SD, f64), `weights` (per member, per conv/linear layer, the weight then the bias, f32) and the
CRC-32 (zlib's) of their little-endian bytes. The format is specified once, in
rust/rt/src/cnn.rs; the simulator's Rust encoder (rust/src/firmware.rs) writes the same arrays,
and `tests/test_embedded.py` pins the two together through the C example.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lvadcore.errors import InvalidValueError
from lvadcore.export import NumpyCnn, NumpyEnsemble, ensemble_checksum, model_identity

MAGIC = 0x4C56_5254
VERSION = 1
#: The runtime's fixed limits (rust/rt/src/cnn.rs); `export-firmware` refuses a model beyond them.
MAX_MEMBERS = 4
_CONV, _LEAKY, _POOL, _FLATTEN, _LINEAR = 1, 2, 3, 4, 5


@dataclass(frozen=True)
class FirmwareModel:
    """The blob's arrays, checksum and the identity of the weight file they came from."""

    arch: list[int]
    norm: list[float]
    weights: NDArray[np.float32]
    crc32: int
    identity: str
    members: int
    input_length: int
    multiply_adds: int

    @property
    def flash_bytes(self) -> int:
        """Bytes of the three arrays in flash."""
        return 4 * len(self.arch) + 8 * len(self.norm) + 4 * int(self.weights.size)


def _f32_bits(v: float) -> int:
    bits: int = struct.unpack("<I", struct.pack("<f", v))[0]
    return bits


def encode(model: NumpyCnn | NumpyEnsemble, members: int | None = None) -> FirmwareModel:
    """The blob of `model` (its first `members` networks; default all)."""
    nets = model.networks
    k = len(nets) if members is None else members
    if not 1 <= k <= min(len(nets), MAX_MEMBERS):
        raise InvalidValueError(
            f"invalid value for 'members': {k} (allowed: 1 <= members <= {min(len(nets), MAX_MEMBERS)}, "
            f"the file's networks and the runtime's MAX_MEMBERS)",
            field="members",
            value=str(k),
            allowed=f"1..{min(len(nets), MAX_MEMBERS)}",
        )
    nets = nets[:k]
    arch = [MAGIC, VERSION, k, model.input_length]
    norm: list[float] = []
    chunks: list[NDArray[np.float32]] = []
    macs = 0
    for net in nets:
        arch.append(len(net.architecture))
        norm += [net.input_mean, net.input_std, net.output_mean, net.output_std]
        wi, length, ch = 0, net.input_length, 1
        for layer in net.architecture:
            ty = layer["type"]
            if ty in ("conv1d", "linear"):
                chunks.append(np.ascontiguousarray(net.tensors[f"layers.{wi}.weight"], dtype="<f4").ravel())
                chunks.append(np.ascontiguousarray(net.tensors[f"layers.{wi}.bias"], dtype="<f4").ravel())
                wi += 1
            if ty == "conv1d":
                keys = ("in", "out", "kernel", "stride", "pad_left", "pad_right")
                arch += [_CONV, *(int(layer[key]) for key in keys)]
                padded = length + layer["pad_left"] + layer["pad_right"]
                length = (padded - layer["kernel"]) // layer["stride"] + 1
                ch = int(layer["out"])
                macs += layer["in"] * layer["out"] * layer["kernel"] * length
            elif ty == "leaky_relu":
                arch += [_LEAKY, _f32_bits(float(layer["slope"]))]
            elif ty == "maxpool1d":
                arch += [_POOL, int(layer["kernel"]), int(layer["stride"])]
                length = (length - layer["kernel"]) // layer["stride"] + 1
            elif ty == "flatten":
                arch.append(_FLATTEN)
                length, ch = length * ch, 1
            elif ty == "linear":
                arch += [_LINEAR, int(layer["in"]), int(layer["out"])]
                macs += layer["in"] * layer["out"]
            else:  # a checked file holds no other layer
                raise AssertionError(ty)
    weights = np.concatenate(chunks).astype("<f4") if chunks else np.zeros(0, dtype="<f4")
    body = (
        np.asarray(arch, dtype="<u4").tobytes() + np.asarray(norm, dtype="<f8").tobytes() + weights.tobytes()
    )
    crc = zlib.crc32(body) & 0xFFFF_FFFF
    whole = len(nets) == len(model.networks)
    if whole:
        identity = model_identity(model.metadata)
    elif k == 1:
        identity = model_identity(nets[0].metadata)
    else:
        identity = ensemble_checksum([n.metadata["checksum"] for n in nets])
    return FirmwareModel(arch, norm, weights, crc, identity, k, model.input_length, macs)


def _rows(items: Sequence[str], per: int = 8) -> str:
    return "\n".join("    " + ", ".join(items[i : i + per]) + "," for i in range(0, len(items), per))


def _f32(v: np.float32) -> str:
    return np.format_float_scientific(v, unique=True, trim="-")


def _f64(v: float) -> str:
    r = repr(float(v))
    return r if ("e" in r or "." in r) else r + ".0"


def write(fw: FirmwareModel, out: Path, source: str) -> list[Path]:
    """`lvadcore_model.h`, `lvadcore_model.c` and `lvadcore_model.rs` in `out`."""
    out.mkdir(parents=True, exist_ok=True)
    w = [_f32(v) for v in fw.weights]
    a = [f"0x{v:08X}u" for v in fw.arch]
    n = [_f64(v) for v in fw.norm]
    note = (
        f"Generated by `lvadcore export-firmware` from {source}; do not edit.\n"
        f"Model identity {fw.identity}, {fw.members} member(s), {fw.input_length} input samples,\n"
        f"{fw.weights.size} weights ({fw.flash_bytes} bytes of flash), CRC-32 0x{fw.crc32:08X}."
    )
    h = out / "lvadcore_model.h"
    h.write_text(
        "/* " + note.replace("\n", "\n * ") + " */\n"
        "#ifndef LVADCORE_MODEL_H\n#define LVADCORE_MODEL_H\n\n"
        '#include <stdint.h>\n#include "lvadcore_rt.h"\n\n'
        f'#define LVAD_MODEL_IDENTITY "{fw.identity}"\n'
        f"#define LVAD_MODEL_CRC32 0x{fw.crc32:08X}u\n"
        f"#define LVAD_MODEL_MEMBERS {fw.members}u\n"
        f"#define LVAD_MODEL_INPUT_LEN {fw.input_length}u\n"
        f"#define LVAD_MODEL_ARCH_LEN {len(fw.arch)}u\n"
        f"#define LVAD_MODEL_NORM_LEN {len(fw.norm)}u\n"
        f"#define LVAD_MODEL_WEIGHTS_LEN {fw.weights.size}u\n\n"
        "extern const uint32_t lvad_model_arch[LVAD_MODEL_ARCH_LEN];\n"
        "extern const double lvad_model_norm[LVAD_MODEL_NORM_LEN];\n"
        "extern const float lvad_model_weights[LVAD_MODEL_WEIGHTS_LEN];\n"
        "/* Pass &lvad_model to lvad_rt_init. */\n"
        "extern const LvadRtModel lvad_model;\n\n#endif\n"
    )
    c = out / "lvadcore_model.c"
    c.write_text(
        "/* " + note.replace("\n", "\n * ") + " */\n"
        '#include "lvadcore_model.h"\n\n'
        f"const uint32_t lvad_model_arch[LVAD_MODEL_ARCH_LEN] = {{\n{_rows(a)}\n}};\n\n"
        f"const double lvad_model_norm[LVAD_MODEL_NORM_LEN] = {{\n{_rows(n, 4)}\n}};\n\n"
        f"const float lvad_model_weights[LVAD_MODEL_WEIGHTS_LEN] = {{\n{_rows([x + 'f' for x in w])}\n}};\n\n"
        "const LvadRtModel lvad_model = {\n"
        "    lvad_model_arch, LVAD_MODEL_ARCH_LEN,\n"
        "    lvad_model_norm, LVAD_MODEL_NORM_LEN,\n"
        "    lvad_model_weights, LVAD_MODEL_WEIGHTS_LEN,\n"
        "    LVAD_MODEL_CRC32,\n};\n"
    )
    rs = out / "lvadcore_model.rs"
    rs.write_text(
        "//! " + note.replace("\n", "\n//! ") + "\n"
        "//! `include!` it, or add it as a module, next to the lvadcore-rt crate.\n\n"
        f'pub const MODEL_IDENTITY: &str = "{fw.identity}";\n'
        f"pub const CRC32: u32 = 0x{fw.crc32:08X};\n\n"
        f"pub static ARCH: [u32; {len(fw.arch)}] = [\n{_rows([x[:-1] for x in a])}\n];\n\n"
        f"pub static NORM: [f64; {len(fw.norm)}] = [\n{_rows(n, 4)}\n];\n\n"
        f"pub static WEIGHTS: [f32; {fw.weights.size}] = [\n{_rows([x + '_f32' for x in w])}\n];\n\n"
        "/// The blob for `lvadcore_rt::Runtime::new`.\n"
        "pub static BLOB: lvadcore_rt::cnn::Blob<'static> = lvadcore_rt::cnn::Blob {\n"
        "    arch: &ARCH,\n    norm: &NORM,\n    weights: &WEIGHTS,\n    crc32: CRC32,\n};\n"
    )
    return [h, c, rs]
