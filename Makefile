# Everything a fresh machine needs: Python 3.11, pip, gcc, make.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP_RUN := $(VENV)/.installed-run
STAMP_TEST := $(VENV)/.installed-test
# One numba cache for every command, the demo's and the tests' alike: unless
# NUMBA_CACHE_DIR is set, shared/numba_cache.py keys it by the version and a hash of the
# sources (~/.cache/prc-control/numba/VERSION-HASH), so an edit never runs against stale
# machine code and `make demo` fills the cache the installed commands then load.
# One BLAS thread: a control process must not share cores with a BLAS thread pool.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: demo test lint soak bench results clean debian-deps

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(STAMP_RUN): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e '.[host]'
	touch $@

$(STAMP_TEST): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e '.[host,test]'
	touch $(STAMP_RUN) $@

demo: $(STAMP_RUN)
	$(BIN)/prc-host compile
	$(BIN)/prc-host demo --out demo-output

# The systemd unit tests need systemd-analyze (Debian package systemd); as root, install it.
debian-deps:
	@command -v systemd-analyze >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq systemd; } || \
	  echo "warning: systemd-analyze missing; install the Debian package systemd"

# First `prc-host compile` fills the cache with every compiled entry point (one process
# per group, TEST_JOBS at a time), so no test waits on the compiler. Then every test but
# the quiet ones on TEST_WORKERS pytest-xdist workers (each file whole on one), then the
# tests marked quiet (they time themselves or must not share the machine) one after
# another. TEST_WORKERS=0 runs the first part in this process too. A failed group does not
# stop the tests (what it missed compiles at its first use; tests/test_precompile.py
# fails on it).
TEST_JOBS ?= 2
TEST_WORKERS ?= 2
PYTEST := $(BIN)/python -m pytest -q
test: $(STAMP_TEST) debian-deps
	$(BIN)/ruff check .
	-$(BIN)/prc-host compile --jobs $(TEST_JOBS)
	$(PYTEST) -n $(TEST_WORKERS) --dist loadfile -m 'not soak and not quiet' \
	  --durations=15 --compile-durations=15; a=$$?; \
	$(PYTEST) -m 'quiet and not soak' --durations=5; b=$$?; \
	[ $$a = 0 ] && [ $$b = 0 ]

# Long runs (about 30 min): the full wire fuzz and the hostile one (100,000 payloads, its
# report in soak-output/fuzz.json), 16 edges x 10 min, 24 simulated hours.
soak: $(STAMP_TEST)
	mkdir -p soak-output
	PRC_FUZZ_JSON=soak-output/fuzz.json $(BIN)/python -m pytest -q -m soak -s
	$(BIN)/prc-host bench soak --edges 16 --minutes 10 --json soak-output/soak.json
	$(BIN)/prc-host bench endurance --hours 24 --json soak-output/endurance.json

bench: $(STAMP_RUN)
	$(BIN)/prc-edge bench step

# Every benchmark into results/ (about 20 min), then docs/results.md from their JSON.
results: $(STAMP_RUN)
	mkdir -p results
	$(BIN)/prc-host simulate paper --json results/paper.json
	$(BIN)/prc-host simulate experiment --json results/experiment.json
	$(BIN)/prc-edge bench cost --json results/cost.json
	$(BIN)/prc-edge bench loop --seconds 60 --floor --json results/loop.json
	$(BIN)/prc-edge bench scale --seconds 5 --json results/scale.json
	$(BIN)/prc-edge bench loop --channels 16 --rate 1000 --seconds 60 --floor --json results/loop_16ch_1khz.json
	$(BIN)/prc-host bench latency --seconds 20 --json results/latency.json
	$(BIN)/prc-edge bench loop --ros2-compare 3 --seconds 20 --json results/loop_ros2.json
	$(BIN)/prc-edge bench loop --ros2-compare 1 --seconds 60 --json results/loop_ros2_60s.json
	$(BIN)/prc-host bench ros2 --seconds 30 --rounds 3 --tries 10 --json results/ros2.json
	$(BIN)/prc-host simulate paper --methods esn,linear --guard off,slew,hold \
	  --json results/paper_guard.json
	$(BIN)/prc-host simulate experiment --methods linear,prc --guard off,slew,hold --seeds 10 \
	  --json results/experiment_guard.json
	$(BIN)/prc-host simulate experiment --methods prc,prc-ftf --prewindowed --seeds 10 \
	  --json results/experiment_ftf.json
	$(BIN)/prc-host simulate drift --json results/drift.json
	$(BIN)/prc-host bench warmstart --json results/warmstart.json
	$(BIN)/prc-host bench warmstart --reference sine:freq=0.2,min=10,max=50 \
	  --json results/warmstart_off_rest.json
	rm -rf results/numba-empty
	NUMBA_CACHE_DIR=$(CURDIR)/results/numba-empty $(BIN)/prc-host compile --json results/compile.json
	rm -rf results/numba-empty
	$(BIN)/prc-host bench firstrun --json results/firstrun.json
	$(BIN)/prc-host results results --out docs/results.md

lint: $(STAMP_TEST)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) .numba-cache demo-output
