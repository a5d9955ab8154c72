#!/usr/bin/env bash
# What `pip install lvadcore` gives a user: install a built wheel into a fresh virtual environment
# with its required dependencies only (no torch, no matplotlib), outside the repository, and run the
# torch-free path: import, simulate, a cohort, CNN estimation with the shipped model, the closed-loop
# evaluation; `lvadcore train` must then refuse with the install hint.
#
#     scripts/wheel_check.sh [WHEEL]      (default: the newest dist/lvadcore-*.whl; `make wheel-check`)
#
# Needs uv (the project's .venv has it) and PyPI for the dependencies. Exits non-zero on any failure.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
wheel=${1:-$(ls -t "$root"/dist/lvadcore-*.whl 2>/dev/null | head -1)}
[[ -n "$wheel" && -f "$wheel" ]] || { echo "wheel_check: no wheel (run make wheel, or give its path)" >&2; exit 2; }
wheel=$(cd "$(dirname "$wheel")" && pwd)/$(basename "$wheel")
uv=$(command -v uv || echo "$root/.venv/bin/uv")
work=$(mktemp -d "${TMPDIR:-/tmp}/lvadcore-wheel.XXXXXX")
trap 'rm -rf "$work"' EXIT
"$uv" venv -q "$work/venv" --python 3.11
"$uv" pip install -q --python "$work/venv/bin/python" "$wheel"
bin=$work/venv/bin
cd "$work"  # away from the repository: only the installed package can be imported
echo "wheel: $(basename "$wheel") ($(du -k "$wheel" | cut -f1) kB)"
"$bin/python" - <<'PY'
import importlib.util
import sys

import lvadcore
from lvadcore.export import DEFAULT_MODEL

assert "site-packages" in lvadcore.__file__, lvadcore.__file__
for extra in ("torch", "matplotlib"):
    assert importlib.util.find_spec(extra) is None, f"{extra} is installed: not a bare environment"
assert DEFAULT_MODEL.is_file(), DEFAULT_MODEL
r = lvadcore.simulate(lvadcore.Patient("default"), 2600.0, 20.0)
assert "torch" not in sys.modules
print(f"lvadcore {lvadcore.__version__}: import and a 20 s simulation ({type(r).__name__}) without torch")
PY
"$bin/lvadcore" cohort --patients 2 --seed 1001 --protocol paper --scenarios rising_svr,exercise \
  --no-figures --no-progress --out cohort > cohort.log
"$bin/lvadcore" estimate --data cohort --json > estimate.json
"$bin/lvadcore" evaluate --patients 3 --seed 1001 --scenarios rising_svr,postural --no-figures \
  --no-progress --json --out ev > evaluate.json
"$bin/python" - <<'PY'
import json
import math

est = json.load(open("estimate.json"))
ev = json.load(open("evaluate.json"))
rmse = est["overall"]["rmse"]
t4 = ev["table4"]["all"]
runs = sum(int(v["runs_ok"]) for v in ev["table5"].values())
assert math.isfinite(rmse) and math.isfinite(t4["rmse"]) and runs == 18, (rmse, t4, runs)
assert est["engine"] == "CnnModel", est["engine"]  # the Rust inference, not the numpy fallback
print(f"estimate: shipped model in Rust on 2 patients, RMSE {rmse:.2f} mmHg")
print(f"evaluate: {runs} closed-loop runs, Table IV RMSE {t4['rmse']:.2f} mmHg (R {t4['r']:.3f})")
PY
if "$bin/lvadcore" train --data cohort --out train > train.log 2>&1; then
  echo "wheel_check: lvadcore train ran without torch" >&2; exit 1
fi
grep -q "pip install 'lvadcore\[train\]'" train.log || { cat train.log >&2; exit 1; }
echo "train: refused without torch, with the install hint"
echo "wheel_check: ok"
