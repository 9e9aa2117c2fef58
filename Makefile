# netcatch top-level Makefile. `make test` and `make run` do all set-up themselves.
SHELL := /bin/bash
VENV := .venv
NETCATCH := $(VENV)/bin/netcatch
HEADER := build/include/netcatch_params.h

.PHONY: all bootstrap test lint run demo bench table train header docs clean firmware goldens sim_c lcm can fuzz firmware-large \
	groundstation stress soak failsafe

all: test

bootstrap:
	@scripts/bootstrap.sh

# Every test: lint, then pytest (which also compiles the C header round-trip check and runs the
# exported policy on the host and on the Cortex-M4F build under QEMU), in two passes that run at once: the tests that
# judge nothing in real time spread over the CPUs (pytest-xdist, a file per worker at a time, so that a file's
# fixtures are built once) at the lowest CPU priority (nice 19), and beside them those that do (tests/conftest.py
# SERIAL_FILES) one at a time at the ordinary priority, so that the scheduler runs them first whenever they are ready
# and the JAX compiles take only the time they leave (the sessions' own processes run above both at SCHED_FIFO where
# permitted). The real-time pass's output follows the other's. Both passes run; either failing fails the target.
# What the tests use is built first, over every CPU (make -j: the C builds of the firmware, its sanitised and
# Cortex-M4F twins, the estimator and the renderer are independent), the large arena's exports and firmware too.
TEST_WORKERS ?= $(shell n=$$(nproc); echo $$(( n < 8 ? n : 8 )))
TEST_BUILDS := header firmware firmware-large sim_c lcm groundstation build/export/large_evader_float/nc_model.h
test: bootstrap
	@$(MAKE) --no-print-directory -j$(TEST_WORKERS) $(TEST_BUILDS)
	$(VENV)/bin/ruff check .
	status=0; serial_log=$$(mktemp); \
	$(VENV)/bin/python -m pytest -m serial > $$serial_log 2>&1 & serial=$$!; \
	trap 'kill $$serial 2>/dev/null' INT TERM; \
	nice -n 19 $(VENV)/bin/python -m pytest -n $(TEST_WORKERS) --dist loadfile -m "not serial" || status=$$?; \
	wait $$serial || status=$$?; \
	echo "--- the real-time tests (pytest -m serial), run beside the others:"; cat $$serial_log; rm -f $$serial_log; \
	exit $$status

lint: bootstrap
	$(VENV)/bin/ruff check .

# The main job: a headless lab session on the shipped policies (groundstation/session.py), folder runs/gs/latest.
GS_ARGS ?=
run: bootstrap header firmware sim_c lcm groundstation
	$(NETCATCH) gs run $(GS_ARGS)

# Long reliability runs (not in CI): 1,000 CAN link losses against the firmware process (short form in make test).
stress: bootstrap firmware
	$(VENV)/bin/python -m netcatch.groundstation.stress_link --count 1000 --json build/stress_link.json

# A 10-minute session (100 episodes) at full rates (not in CI): losses, memory growth, latency and jitter percentiles.
soak: bootstrap header firmware sim_c lcm groundstation
	$(NETCATCH) gs run --episodes 100 --no-render --out runs/gs/soak

# 200 failsafes at random moments of real episodes (50 each: link loss, mocap loss, evader and estimator death),
# judged from the vehicle's true state (not in CI: about 35 minutes); docs/reliability.md has the table.
FAILSAFE_ARGS ?=
failsafe: bootstrap header firmware sim_c lcm groundstation
	$(VENV)/bin/python -m netcatch.groundstation.failsafe_campaign $(FAILSAFE_ARGS)

# The SE(3) controller flying the model through waypoints.
demo: bootstrap
	$(NETCATCH) demo

bench: bootstrap
	$(NETCATCH) bench sim
	$(NETCATCH) bench policy
	$(NETCATCH) bench policy --arena large --skip-onnx
	$(NETCATCH) bench sil
	$(NETCATCH) bench train
	$(NETCATCH) bench gs

# The heuristic results table in both arenas, 10,000 episodes per pairing (docs/results.md).
table: bootstrap
	$(NETCATCH) table --arena both --episodes 10000 --out build/table

# Train (or continue) the cpu configuration in the small arena: about 1 h 45 min on 2 cores.
RUN_DIR ?= runs/cpu_small
train: bootstrap
	$(NETCATCH) train --config cpu --arena small --out $(RUN_DIR) $(if $(wildcard $(RUN_DIR)/checkpoint.ckpt),--resume)

# The shipped policy (pursuer and evader of the small arena), exported as C and built into the firmware
# for the host (plain and sanitised) and for Cortex-M4F.
POLICY := policies/small.ckpt
EXPORT_DEPS := $(POLICY) $(wildcard export/*.py) $(wildcard export/calibration_sets/*) $(wildcard firmware/policy/*) params.toml
build/export/%/nc_model.h: $(EXPORT_DEPS)
	$(NETCATCH) export --checkpoint $(POLICY) --variant $* --out build/export/$*

# The shipped evader, exported as float C for the ground station's evader process.
build/export/evader_float/nc_model.h: $(EXPORT_DEPS)
	$(NETCATCH) export --checkpoint $(POLICY) --role evader --variant float --out build/export/evader_float

# The large arena's shipped policy (`netcatch gs run --arena large` builds these and its firmware itself).
LARGE_POLICY := policies/large.ckpt
LARGE_EXPORT_DEPS := $(LARGE_POLICY) $(wildcard export/*.py) $(wildcard export/calibration_sets/*) $(wildcard firmware/policy/*) params.toml
build/export/large_%/nc_model.h: $(LARGE_EXPORT_DEPS)
	$(NETCATCH) export --checkpoint $(LARGE_POLICY) --variant $* --out build/export/large_$*
build/export/large_evader_float/nc_model.h: $(LARGE_EXPORT_DEPS)
	$(NETCATCH) export --checkpoint $(LARGE_POLICY) --role evader --variant float --out build/export/large_evader_float

# The ground station's native parts: the C++/Eigen estimator and the OSMesa renderer; the evader export.
groundstation: bootstrap header lcm build/export/evader_float/nc_model.h
	@$(MAKE) --no-print-directory -C groundstation/estimator OUT=../../build/groundstation LCM_CPP=../../build/lcm/cpp
	@$(MAKE) --no-print-directory -C groundstation/render OUT=../../build/groundstation PARAMS_INCLUDE=../../build/include
	@$(MAKE) --no-print-directory -C groundstation/stallmon OUT=../../build/groundstation LCM_C=../../build/lcm/c
	@$(MAKE) --no-print-directory -C groundstation/betaflight OUT=../../build/groundstation PARAMS_INCLUDE=../../build/include

# The C header of the CAN frame set (groundstation/can/netcatch.dbc), for the firmware's codec.
can: bootstrap build/include/netcatch_can.h
build/include/netcatch_can.h: groundstation/can/netcatch.dbc groundstation/can/frames.py
	$(VENV)/bin/python -m netcatch.groundstation.can.frames --out $@

# The firmware of each export folder in $(1): build/firmware/<folder>/{host,host-sanitize,m4f}.
build_firmware = for v in $(1); do \
	  $(MAKE) --no-print-directory -C firmware MODEL_DIR=../build/export/$$v OUT=../build/firmware/$$v all || exit 1; \
	done
firmware: bootstrap header can build/export/float/nc_model.h build/export/int8/nc_model.h
	@$(call build_firmware,float int8)
# The large arena's pursuer (2 x 128 units), for `netcatch bench policy --arena large` and flashing it.
firmware-large: bootstrap header can build/export/large_float/nc_model.h build/export/large_int8/nc_model.h
	@$(call build_firmware,large_float large_int8)

# The C simulator's shared libraries (double, float32, sanitised) for the bindings and the SIL runs.
sim_c: header
	@$(MAKE) --no-print-directory -C sim_c OUT=../build/sim_c all

# LCM bindings (C, C++, Python) of groundstation/lcm/*.lcm, generated at build time (never committed), with the
# lcm-gen of the pinned PyPI lcm wheel.
LCM_TYPES := $(wildcard groundstation/lcm/*.lcm)
lcm: bootstrap build/lcm/.stamp
build/lcm/.stamp: $(LCM_TYPES)
	rm -rf build/lcm && mkdir -p build/lcm/c build/lcm/cpp build/lcm/python
	$(VENV)/bin/lcm-gen -c --c-cpath build/lcm/c --c-hpath build/lcm/c $(LCM_TYPES)
	$(VENV)/bin/lcm-gen -x --cpp-hpath build/lcm/cpp $(LCM_TYPES)
	$(VENV)/bin/lcm-gen -p --ppath build/lcm/python $(LCM_TYPES)
	touch $@

# Fuzz the firmware's CAN link and runtime with libFuzzer under ASan/UBSan: 1e7 inputs (not in CI; the tests
# run a short smoke of the same target).
FUZZ_RUNS ?= 10000000
fuzz: firmware
	@$(MAKE) --no-print-directory -C firmware MODEL_DIR=../build/export/float OUT=../build/firmware/float fuzz
	$(VENV)/bin/python -c "from pathlib import Path; from netcatch.groundstation.can import frames; \
	  frames.fuzz_seeds(Path('build/fuzz/corpus'))"
	build/firmware/float/fuzz/nc_link_fuzz -runs=$(FUZZ_RUNS) -max_len=1300 -print_final_stats=1 build/fuzz/corpus

# Deliberately regenerate the regression goldens (tests/goldens/) from the shipped policies of both arenas.
goldens: firmware firmware-large
	$(VENV)/bin/python -m netcatch.export.goldens --checkpoint $(POLICY) --float-export build/export/float \
	  --int8-export build/export/int8
	$(VENV)/bin/python -m netcatch.export.goldens --arena large --checkpoint $(LARGE_POLICY) \
	  --float-export build/export/large_float --int8-export build/export/large_int8

header: bootstrap
	@$(MAKE) --no-print-directory $(HEADER)

$(HEADER): params.toml netcatch/params.py netcatch/codegen.py netcatch/contracts.py
	$(NETCATCH) params header --out $@

docs: bootstrap
	$(NETCATCH) params docs --out docs/parameters.md

clean:
	rm -rf build .pytest_cache .ruff_cache
