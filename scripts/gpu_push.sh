#!/usr/bin/env bash
# push-franka on the GPU machine, in one call (about 8 minutes):
#   1. scripts/bench_push.py: batched MJX throughput, forward and with gradients, and CPU MuJoCo;
#   2. mjx-robust run push-franka --method mala at the paper's K=10, M=10, n=10;
#   3. the same with --method dr; 4. rmh if time is left;
#   then tars the run folders into $OUT/push_runs.tar.gz (validate them later on CPU with
#   `mjx-robust validate RUN --backend cpu --samples 1000`).
#
#   OUT=/some/dir bash scripts/gpu_push.sh          # on the GPU machine
#   SMOKE=1 OUT=/tmp/x bash scripts/gpu_push.sh     # tiny version, for testing the script on CPU
#
# Environment: Python 3.12 with jax (CUDA) and this package's dependencies; without internet,
# missing packages are installed from the wheels in .whl/ (pip --no-index --find-links .whl).
# Knobs: TOTAL_S (overall budget, default 480 s), BENCH_S (bench budget, default 110 s).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/push_gpu_out}
mkdir -p "$OUT"
LOG="$OUT/gpu_push.log"
exec > >(tee -a "$LOG") 2>&1
export RERUN_ANALYTICS=0
T0=$(date +%s)
TOTAL_S=${TOTAL_S:-480}
BENCH_S=${BENCH_S:-110}
elapsed() { echo $(( $(date +%s) - T0 )); }
left() { echo $(( TOTAL_S - $(elapsed) )); }

PY=${PYTHON:-python}
if ! $PY -c "import mjx_robust, mujoco.mjx, dm_control, mink, rerun, blackjax" 2>/dev/null; then
  echo "[gpu_push] installing from .whl/"
  $PY -m pip install -q --no-index --find-links .whl -e . || echo "[gpu_push] pip install failed"
fi
# XLA:CPU work-arounds for jaxlib 0.10.x (see mjx_robust/push/__init__.py); they only touch the CPU backend
export XLA_FLAGS="$($PY -c 'import os; from mjx_robust.push import cpu_xla_flags; print(cpu_xla_flags(os.environ.get("XLA_FLAGS")))')"
$PY -c "import jax; print('[gpu_push] jax', jax.__version__, jax.devices())"

RUNS=runs/push-gpu
mkdir -p "$RUNS"
if [ "${SMOKE:-0}" = "1" ]; then
  BENCH_ARGS=(--sizes 1,2 --repeats 1 --cpu-episodes 2 --set t_descend=0.02 --set t_push=0.03 --set t_coast=0.0)
  RUN_SETS=(--set t_descend=0.02 --set t_push=0.03 --set t_coast=0.0 --set rounds=2 --set substeps=2
            --set n_designs=2 --set n_failures=2 --set test_samples=4 --set before_rounds=1 --set record_episodes=1)
  BENCH_S=60
else
  BENCH_ARGS=(--sizes 1,16,256,4096 --repeats 3 --cpu-episodes 10)
  RUN_SETS=()
fi

echo "[gpu_push] 1/4 bench ($(elapsed) s)"
timeout $(( BENCH_S + 60 )) $PY scripts/bench_push.py "${BENCH_ARGS[@]}" --budget-s "$BENCH_S" --out "$OUT" \
  || echo "[gpu_push] bench stopped (exit $?)"

run_method() {  # method, minimum seconds left to start it
  local method=$1 need=$2
  if [ "$(left)" -lt "$need" ]; then echo "[gpu_push] skipping $method: $(left) s left"; return; fi
  echo "[gpu_push] run $method ($(elapsed) s, $(left) s left)"
  timeout "$(left)" mjx-robust run push-franka --method "$method" --seed 0 --out "$RUNS/$method-s0" --quiet "${RUN_SETS[@]}" \
    || echo "[gpu_push] $method stopped (exit $?)"
  [ -f "$RUNS/$method-s0/summary.json" ] && $PY - "$RUNS/$method-s0/summary.json" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
print("[gpu_push]", s["method"], "test cost", s["final"], "wall", round(s["wall_time_s"], 1), "s on", s["device"]["kind"])
EOF
}
run_method mala 200
run_method dr 90
run_method rmh 200

tar czf "$OUT/push_runs.tar.gz" -C runs push-gpu && echo "[gpu_push] wrote $OUT/push_runs.tar.gz"
echo "[gpu_push] done in $(elapsed) s"
