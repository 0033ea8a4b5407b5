#!/usr/bin/env bash
# Run the throughput benchmark on a GPU, quickly. CI never needs it.
#
#   bash benchmarks/gpu_check.sh                  # 10^3, 10^4, 10^5 agents
#   AGENTS=1000,10000 bash benchmarks/gpu_check.sh
#   GPU_CHECK_ALLOW_CPU=1 AGENTS=100 OUT=/tmp/dry.json bash benchmarks/gpu_check.sh  # dry run
#
# It checks that JAX sees a GPU, runs `benchmarks/throughput.py --quick` (same code as on
# the CPU) under a 290 s limit so that the whole check stays under 5 minutes, and writes
# benchmarks/results/gpu_quick.json and its plot gpu_quick.png (OUT sets both). Exit status: 0 on
# success, 2 when there is no GPU, 124 when the time limit was hit, else the benchmark's.
set -euo pipefail

cd "$(dirname "$0")/.."
AGENTS="${AGENTS:-1000,10000,100000}"
LIMIT_S="${LIMIT_S:-290}"
OUT="${OUT:-benchmarks/results/gpu_quick.json}"
PYTHON="${PYTHON:-python}"

if ! backend="$("$PYTHON" -c 'import jax; print(jax.default_backend())')"; then
  echo "gpu_check: '$PYTHON' cannot import jax (activate the environment or set PYTHON)" >&2
  exit 2
fi
# GPU_CHECK_ALLOW_CPU=1 runs the same steps on the CPU (a dry run of this script).
if [[ "$backend" != "gpu" && "$backend" != "cuda" && "$backend" != "rocm" \
      && "${GPU_CHECK_ALLOW_CPU:-0}" != 1 ]]; then
  echo "gpu_check: JAX backend is '$backend', not a GPU; nothing to check" >&2
  exit 2
fi
"$PYTHON" -c 'import jax; print("gpu_check: devices", jax.devices())' >&2

# The benchmark's workers inherit this: no preallocation, so peak device memory is real.
export XLA_PYTHON_CLIENT_PREALLOCATE=false
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
status=0
timeout --signal=TERM "$LIMIT_S" "$PYTHON" -m benchmarks.throughput \
  --agents "$AGENTS" --quick --json "$OUT" || status=$?
if [[ $status -ne 0 ]]; then
  echo "gpu_check: benchmark exited with status $status" >&2
  exit "$status"
fi
"$PYTHON" benchmarks/plot_scaling.py "$OUT" --out "${OUT%.json}.png"
echo "gpu_check: wrote $OUT" >&2
