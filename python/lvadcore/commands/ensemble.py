"""`lvadcore ensemble`: one CNN file whose estimate is the mean of the networks of several others."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lvadcore.errors import InvalidValueError

if TYPE_CHECKING:
    from lvadcore.export import NumpyCnn, NumpyEnsemble

NAME = "ensemble"
HELP = (
    "combine CNN files (single networks or ensembles, e.g. seed members of several training runs) "
    "into one ensemble file that every --model option takes"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "members",
        nargs="+",
        metavar="FILE",
        help="CNN safetensors files; every network of an ensemble file joins ('default': the shipped model)",
    )
    parser.add_argument("--out", required=True, metavar="FILE", help="the ensemble file to write")
    parser.add_argument("--force", action="store_true", help="replace --out if it exists")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from lvadcore import export
    from lvadcore.commands._common import check_out_file

    members = [export.DEFAULT_MODEL if m == "default" else Path(m) for m in args.members]
    out = check_out_file(args.out)
    for i, m in enumerate(members):
        if out.exists() and m.exists() and out.resolve() == m.resolve():
            raise InvalidValueError(
                f"invalid value for 'out': {str(out)!r} is members[{i}] (allowed: a file not among them)",
                field="out",
                value=str(out),
                allowed="not one of the members",
            )
    if out.exists() and not args.force:
        raise InvalidValueError(
            f"invalid value for 'out': {str(out)!r} exists (allowed: a new file, or --force to replace it)",
            field="out",
            value=str(out),
            allowed="a path that does not exist, or --force",
        )
    loaded = [export.load_numpy(m) for m in members]  # each file read and checked once
    info = provenance(members, loaded)
    digest = export.save_ensemble(loaded, out, train_info=info)
    n = sum(len(f["networks"]) for f in info["ensemble_of"])
    if args.json:
        print(json.dumps({"out": str(out), "checksum": digest, "networks": n, "train_info": info}))
        return 0
    files = f"{len(members)} file" + ("s" if len(members) > 1 else "")
    print(f"{out}: ensemble of {n} networks from {files}, sha256 {digest}")
    for f in info["ensemble_of"]:
        print(f"  {f['file']}: {len(f['networks'])} network(s), sha256 {f['checksum']}")
    if info.get("cohort_seeds"):
        print(f"  training cohort seeds: {', '.join(str(s) for s in info['cohort_seeds'])}")
    return 0


def provenance(members: list[Path], loaded: list[NumpyCnn | NumpyEnsemble]) -> dict[str, Any]:
    """The new file's train_info: each input file (`members`, as `loaded`) with its checksum and
    networks, and the union of the training cohorts that any of them records
    (`export.training_cohorts`), so that `lvadcore evaluate` refuses them as test cohorts even where
    the member files are gone."""
    from lvadcore import export

    files: list[dict[str, Any]] = []
    dirs: list[str] = []
    seeds: list[int] = []
    for m, model in zip(members, loaded, strict=True):
        files.append(
            {
                "file": str(m.resolve()),
                "checksum": model.metadata["checksum"],
                "networks": [net.metadata["checksum"] for net in model.networks],
            }
        )
        d, s = export.training_cohorts(model.metadata)
        dirs += [x for x in d if x not in dirs]
        seeds += [x for x in s if x not in seeds]
    info: dict[str, Any] = {"ensemble_of": files}
    if dirs:
        info["data"] = dirs[0] if len(dirs) == 1 else dirs
    if seeds:
        info["cohort_seeds"] = sorted(seeds)
    return info
