# The two commands of the README: `make bench` and `make test`.
# Each creates .venv and installs what it needs.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: bench test lint test-vcan check-unit clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[bench,sweep,test,diag]'
	touch $(STAMP)

# The main job: the paper's experiment on the bench (emulator + daemon as two processes on one
# bus, vcan0 when present, else the loopback hub), comfort table at the end. Then the same
# scenario offline for all controllers, including the active reference.
bench: $(STAMP)
	$(VENV)/bin/affosmc bench --controller passive-soft,passive-hard,osmc,affosmc,skyhook-adaptive --duration 20 --out bench-runs
	$(VENV)/bin/affosmc sim

# The tiers of docs/testing.md: the live tier (real processes against real-time bounds), one test
# after the other at normal priority, and beside it, at the lowest priority (SCHED_IDLE and nice
# 19: they get only the CPU time it leaves), the deterministic tiers one after the other: every
# test that is not live on both cores (pytest-xdist), then the numerics once more without JIT.
# Their tests hold however long they wait for a core; the live ones keep their margins because
# their processes run SCHED_FIFO and the rest of the tier at a higher priority than the other side.
# The numba kernels are compiled (or found in the cache) before, so that no live test's process
# compiles them. The low side's output follows the live tier's (tools/run_beside.py, exec'd so that
# make's SIGTERM reaches it: the line fails when either side fails, naming the run; Ctrl-C or
# SIGTERM stops both). `pytest` alone runs every tier in one process.
# Python's bytecode cache on for the test runs, whatever the shell says (PYTHONDONTWRITEBYTECODE
# set): without it every pytest process rewrites the assertions of every test module again
# (~1.5 s of CPU per process) and every process a test starts compiles the project's sources.
PYTEST := PYTHONDONTWRITEBYTECODE= $(VENV)/bin/pytest
# The files that hold numerics tests (the marker is written in each): the run without JIT collects
# only these instead of importing every module of the suite (Dask, matplotlib, optuna) per worker.
NUMERICS_FILES := $(shell grep -lw numerics tests/test_*.py)
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports --no-cache
	PYTHONDONTWRITEBYTECODE= PYTHONPATH=tests $(PY) -c "import live_helpers; live_helpers.compile_kernels()"
	exec $(PY) tools/run_beside.py \
		--low "parallel tier" '$(PYTEST) -q -m "not live" -n 2 --dist loadgroup --no-loadscope-reorder' \
		--low "numerics without JIT" 'NUMBA_DISABLE_JIT=1 $(PYTEST) -q -m numerics -n 2 --dist loadgroup --no-loadscope-reorder $(NUMERICS_FILES)' \
		"live tier" '$(PYTEST) -q -m live'

# The socketcan tier: pytest -m socketcan inside a QEMU VM with a real vcan0 (docs/vcan-vm.md).
# numba kernels are compiled on the host for a generic CPU into a cache inside the shared
# checkout, which the guest then loads instead of compiling under emulation.
VCAN_NUMBA := NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$(CURDIR)/$(VENV)/numba-cache-generic

# The guest bench: one affosmc bench over vcan0 in slow motion, recorded by candump -L and decoded
# by affosmc inspect and cantools; a host bench first fills the generic numba cache for both
# processes' kernels.
test-vcan: $(STAMP)
	tools/vcan-vm.sh setup
	$(VCAN_NUMBA) $(PY) tests/socketcan/warm_numba.py
	$(VCAN_NUMBA) $(VENV)/bin/affosmc bench --transport remote --controller affosmc --duration 5 --speed 20 \
		--out $(VENV)/warm-bench > /dev/null || test $$? -eq 1  # 1: ran, off the simulator; only the cache matters
	$(VCAN_NUMBA) tools/vcan-vm.sh run $(CURDIR) $(VENV)/bin/pytest -q -m socketcan
	$(VCAN_NUMBA) tools/vcan-vm.sh run $(CURDIR) bash tests/socketcan/guest_bench.sh

# The systemd unit through systemd-analyze verify and security --offline=yes (CI runs it too).
check-unit: $(STAMP)
	tools/check-unit.sh $(VENV)/bin/affosmc

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports --no-cache

clean:
	rm -rf $(VENV) build *.egg-info
