# netcatch top-level Makefile. `make test` and `make run` do all set-up themselves.
SHELL := /bin/bash
VENV := .venv
NETCATCH := $(VENV)/bin/netcatch
HEADER := build/include/netcatch_params.h

.PHONY: all bootstrap test lint run demo bench table train header docs clean

all: test

bootstrap:
	@scripts/bootstrap.sh

# Every test: lint, then pytest (which also compiles the C header round-trip check).
test: bootstrap header
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest

lint: bootstrap
	$(VENV)/bin/ruff check .

# The main job. Until the ground station lands: the SE(3) controller flying the model.
run: demo
demo: bootstrap
	$(NETCATCH) demo

bench: bootstrap
	$(NETCATCH) bench sim
	$(NETCATCH) bench train

# The heuristic results table in both arenas, 10,000 episodes per pairing (docs/results.md).
table: bootstrap
	$(NETCATCH) table --arena both --episodes 10000 --out build/table

# Train (or continue) the cpu configuration in the small arena: about 1 h 45 min on 2 cores.
RUN_DIR ?= runs/cpu_small
train: bootstrap
	$(NETCATCH) train --config cpu --arena small --out $(RUN_DIR) $(if $(wildcard $(RUN_DIR)/checkpoint.ckpt),--resume)

header: bootstrap
	@$(MAKE) --no-print-directory $(HEADER)

$(HEADER): params.toml netcatch/params.py netcatch/codegen.py
	$(NETCATCH) params header --out $@

docs: bootstrap
	$(NETCATCH) params docs --out docs/parameters.md

clean:
	rm -rf build .pytest_cache .ruff_cache
