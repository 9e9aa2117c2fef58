#!/usr/bin/env bash
# The GPU benchmark for a lent device machine (one NVIDIA GPU; it cannot reach any registry):
#   1. here, once:  scripts/gpu_bench.sh --fetch    (downloads the CUDA jax wheels into build/wheelhouse)
#   2. there:       scripts/gpu_bench.sh            (run with `carry: [".venv", "build/wheelhouse"]`)
# It installs the CUDA plugin from the wheelhouse into .venv, then prints `netcatch bench sim` and
# `netcatch bench train --configs paper cpu` (about 2 minutes of the paper config: 4 timed iterations of
# 131,072 environment steps after compilation). Results land in $OUT (or build/gpu) as JSON too.
set -euo pipefail
cd "$(dirname "$0")/.."
jax_version=$(sed -n 's/^jax==//p' requirements.lock)
if [ "${1:-}" = "--fetch" ]; then
  .venv/bin/pip download -q -d build/wheelhouse "jax[cuda12]==${jax_version}"
  echo "gpu_bench: wheels for jax ${jax_version} + CUDA 12 in build/wheelhouse"
  exit 0
fi
out=${OUT:-build/gpu}
mkdir -p "$out"
.venv/bin/pip install -q --no-index --find-links build/wheelhouse "jax[cuda12]==${jax_version}"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
.venv/bin/python -c "import jax; print('devices:', jax.devices())" | tee -a "$out/gpu.txt"
.venv/bin/netcatch bench sim --envs 1024 8192 65536 --json "$out/bench_sim.json"
.venv/bin/netcatch bench train --configs paper cpu --repeats 4 --json "$out/bench_train.json"
