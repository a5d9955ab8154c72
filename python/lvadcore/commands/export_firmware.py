"""`lvadcore export-firmware`: a CNN weight file as const C and Rust arrays for the embedded runtime."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

NAME = "export-firmware"
HELP = (
    "write a CNN file as const arrays (lvadcore_model.h/.c and .rs) for the no_std runtime "
    "lvadcore-rt, with the model's identity and CRC-32 (docs/embedded.md)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model",
        default=None,
        metavar="FILE",
        help="CNN safetensors file (default: the model shipped with lvadcore)",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="directory for the three files")
    parser.add_argument(
        "--members",
        type=int,
        default=None,
        metavar="K",
        help="keep the first K networks of an ensemble (default: all; one network halves the flash)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from lvadcore import firmware
    from lvadcore.export import DEFAULT_MODEL, load_numpy

    path = Path(args.model) if args.model else DEFAULT_MODEL
    fw = firmware.encode(load_numpy(path), args.members)
    files = firmware.write(fw, Path(args.out), path.name)
    info = {
        "model": str(path),
        "identity": fw.identity,
        "crc32": f"0x{fw.crc32:08X}",
        "members": fw.members,
        "input_length": fw.input_length,
        "weights": int(fw.weights.size),
        "flash_bytes": fw.flash_bytes,
        "multiply_adds": fw.multiply_adds,
        "files": [str(f) for f in files],
    }
    if args.json:
        print(json.dumps(info))
        return 0
    print(
        f"{path.name}: {fw.members} network(s), {fw.weights.size} weights, {fw.flash_bytes} bytes of flash, "
        f"CRC-32 {info['crc32']}, identity {fw.identity[:12]}"
    )
    for f in files:
        print(f"  {f}")
    return 0
