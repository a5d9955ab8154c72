# Developer loop for lvadcore. `make help` lists the targets; CI (.ci/run) runs `make test`.

SHELL := bash
.SHELLFLAGS := -euo pipefail -c
.DEFAULT_GOAL := help

VENV := .venv
PY := $(VENV)/bin/python
PYTHON_VERSION := 3.11
# Everything from PyPI: the package's dependencies and every extra of pyproject.toml (dev tools,
# plotting, and the `train` extra with torch, which the training tests need). Then compileall writes
# the .pyc files of everything installed: uv leaves them out by default and this machine kind sets
# PYTHONDONTWRITEBYTECODE=1, so without them every process compiles torch's sources again (about
# 20 s per process that imports torch; README, "Install"). It skips files whose .pyc is current, and
# its exit status is ignored: a few files in torch's own test helpers are Python 3.12 syntax.
VENV_STAMP := $(VENV)/.lvadcore-venv.stamp
BUILD_STAMP := $(VENV)/.lvadcore-build.stamp
RUST_INPUTS := Cargo.toml Cargo.lock rust/Cargo.toml $(shell find rust -name '*.rs' 2>/dev/null)
# Rebuild when the extension is missing even if the stamp looks fresh (e.g. after `git clean`).
EXT_MISSING := $(if $(wildcard python/lvadcore/_core*.so python/lvadcore/_core*.pyd),,ext-missing)
# pyo3's build script (the `python` feature) must find the venv's interpreter.
CARGO_ENV := PYO3_PYTHON=$(abspath $(PY))
DEMO_OUT := demo-out

.PHONY: help venv build demo demo-sim test lint wheel wheel-check stubtest bench clean ext-missing firmware header

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

venv: $(VENV_STAMP) ## create .venv with uv (python 3.11 and the dev tools) if missing or outdated

$(VENV_STAMP): pyproject.toml Makefile
	@command -v uv >/dev/null || python3 -m pip install --quiet uv  # uv from PyPI on a fresh machine
	@uv=$$(command -v uv || echo "python3 -m uv"); \
	  test -x $(PY) || $$uv venv $(VENV) --python $(PYTHON_VERSION); \
	  echo "$$uv pip install --python $(PY) -r pyproject.toml --all-extras"; \
	  $$uv pip install --python $(PY) -r pyproject.toml --all-extras
	$(PY) -m compileall -q -j 0 "$$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" \
	  > /dev/null || true
	@touch $@

build: $(BUILD_STAMP) ## build the release extension into the venv when rust/ or Cargo files changed

$(BUILD_STAMP): $(VENV_STAMP) $(RUST_INPUTS) pyproject.toml $(EXT_MISSING)
	PATH=$(abspath $(VENV))/bin:$$PATH $(VENV)/bin/maturin develop --release --uv
	@touch $@

ext-missing:

demo: build ## reproduce the paper at the quick size (~15 min on 2 cores): report in demo-out/
	$(PY) -m lvadcore reproduce --quick --out $(DEMO_OUT)
	@echo "report: $(abspath $(DEMO_OUT))/report.html (also report.md, results.json; log reproduce.log)"

demo-sim: build ## the nominal patient at six speeds: table + figure in demo-out/sim/
	$(PY) -m lvadcore.demo --out $(DEMO_OUT)/sim
	@echo "demo files: $(abspath $(DEMO_OUT))/sim/demo_table.csv and $(abspath $(DEMO_OUT))/sim/demo_waveforms.png"

# Chromium is optional: without it the browser test of the report skips (docs/development.md).
test: build firmware ## cargo test --release, the embedded runtime's static library, and pytest
	$(CARGO_ENV) cargo test --release
	$(PY) -m pytest -q -n 2 --dist loadgroup --durations=15

# lvadcore-rt as a C static library (target/firmware/liblvadcore_rt.a): panic = "abort" needs its own
# profile. tests/test_embedded.py links the C example (rust/rt/c/replay.c) against it with gcc.
firmware: ## the embedded runtime's static library for the host (docs/embedded.md for Cortex-M)
	cargo build -p lvadcore-rt-ffi --profile firmware

header: ## regenerate rust/rt/include/lvadcore_rt.h with cbindgen (cargo install cbindgen)
	cd rust/rt && cbindgen --config cbindgen.toml --output include/lvadcore_rt.h --quiet

lint: venv ## cargo fmt --check, clippy -D warnings (with and without pyo3), ruff, mypy, stubtest
	cargo fmt --all --check
	$(CARGO_ENV) cargo clippy --all-targets -- -D warnings
	$(CARGO_ENV) cargo clippy -p lvadcore --all-targets --features python -- -D warnings
	cargo clippy -p lvadcore-rt-ffi --profile firmware -- -D warnings
	$(VENV)/bin/ruff check python tests fuzz scripts benchmarks
	$(VENV)/bin/ruff format --check python tests fuzz scripts benchmarks
	$(VENV)/bin/mypy
	$(MAKE) --no-print-directory stubtest

wheel: venv ## build the release wheel into dist/ (maturin build --release)
	PATH=$(abspath $(VENV))/bin:$$PATH $(CARGO_ENV) $(VENV)/bin/maturin build --release --out dist

wheel-check: wheel ## install the wheel into a bare venv (no torch) and run the torch-free commands
	PATH=$(abspath $(VENV))/bin:$$PATH scripts/wheel_check.sh "$$(ls -t dist/lvadcore-*.whl | head -1)"

stubtest: build ## check python/lvadcore/_core.pyi against the built extension
	$(PY) -m mypy.stubtest lvadcore._core

# BENCH_ARGS: e.g. --quick (a fast pass), --markdown (the README tables), --no-peers, --json FILE.
BENCH_ARGS ?=

bench: build ## every benchmark in one table, then the peers (svZeroDSolver, solve_ivp); BENCH_ARGS=--quick
	$(PY) benchmarks/run_all.py $(BENCH_ARGS)

clean: ## remove build outputs, caches and demo output (keeps .venv)
	cargo clean
	rm -rf python/lvadcore/_core*.so python/lvadcore/_core*.pyd $(BUILD_STAMP) $(DEMO_OUT) \
		.pytest_cache .mypy_cache .ruff_cache
	find python tests -name __pycache__ -type d -prune -exec rm -rf {} +
