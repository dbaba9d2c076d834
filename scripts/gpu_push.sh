#!/usr/bin/env bash
# push-franka's part of the one GPU call, bounded by timeouts totalling PUSH_S (default 290 s):
#   1. mjx-robust run push-franka --method mala at the paper's K=10, M=10, n=10, --no-record;
#   2. the same with --method dr;
#   3. scripts/bench_push.py: batched MJX steps/s, forward and with gradients, batch 1..4096,
#      and CPU MuJoCo on the same scene (whatever fits in the time left; the JSON is rewritten
#      after every measurement, so a timeout keeps what was measured).
# The runs come first: they are what `mjx-robust validate` (on CPU, afterwards) needs. Everything
# lands in $OUT: push_runs.tar.gz (run folders, finished or checkpointed), bench_push_gpu.json,
# gpu_push.log.
#
#   . scripts/gpu_env.sh && bash scripts/gpu_push.sh        # on the GPU machine (gpu_all.sh does this)
#   SMOKE=1 OUT=/tmp/x bash scripts/gpu_push.sh             # tiny version, to test the script on CPU
#
# Afterwards, on the development machine:
#   tar xzf push_runs.tar.gz -C runs   # -> runs/push-franka-gpu/{mala,dr}-s0
#   mjx-robust validate runs/push-franka-gpu/mala-s0 --backend cpu --samples 1000
#   mjx-robust record runs/push-franka-gpu/mala-s0
#
# Knobs (seconds): PUSH_S (total), MALA_S, DR_S (each run's timeout, SIGINT then SIGKILL 10 s
# later; the CLI checkpoints every round, so a stopped run can be resumed with --resume).
# BEFORE_ROUNDS (default 0 on the GPU, to save one more compile and 10 predict-only rounds:
# the "before repair" failures are then the prior samples the run started from; validation
# replays the initial design on fresh objects either way).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/push_gpu_out}
mkdir -p "$OUT"
exec > >(tee -a "$OUT/gpu_push.log") 2>&1
export RERUN_ANALYTICS=0 PYTHONUNBUFFERED=1
# float32 matrix products in full precision (no TF32 on the GPU): the contact solve and the
# controller's operational-space inertia are what the CPU validation is compared with
export JAX_DEFAULT_MATMUL_PRECISION=${JAX_DEFAULT_MATMUL_PRECISION:-highest}
T0=$(date +%s)
PUSH_S=${PUSH_S:-290}
left() { echo $(( PUSH_S - ($(date +%s) - T0) )); }
say() { echo "[gpu_push $(( $(date +%s) - T0 )) s] $*"; }
PY=${PYTHON:-python3}
CLI="$PY -m mjx_robust.cli"
R=${PUSH_RUNS:-/tmp/push_runs}
mkdir -p "$R"

if [ "${SMOKE:-0}" = "1" ]; then  # seconds on 2 CPU cores, to check the plumbing
  TINY=(--set t_descend=0.02 --set t_push=0.03 --set t_coast=0.0)
  RUN_SETS=("${TINY[@]}" --set rounds=2 --set substeps=2 --set n_designs=2 --set n_failures=2 --set test_samples=4 --set before_rounds=1)
  BENCH_ARGS=("${TINY[@]}" --sizes 1,2 --grad-sizes 2 --modes forward,grad_all --repeats 1 --cpu-episodes 2)
  MALA_S=${MALA_S:-150}; DR_S=${DR_S:-90}
else  # the paper's K=10, M=10, n=10 (the scenario's defaults)
  RUN_SETS=(--set before_rounds=${BEFORE_ROUNDS:-0})
  BENCH_ARGS=(--sizes 1,4096,256,16,1024 --grad-sizes 1,4096,64 --modes forward,grad_all,grad_design --repeats 2 --cpu-episodes 5)
  MALA_S=${MALA_S:-150}; DR_S=${DR_S:-90}
fi
# (scripts/gpu_env.sh keeps only the XLA:CPU flags the GPU machine's jaxlib accepts.)
# GPU compile time: no autotuning of the many tiny matrix products (MJX's 13-dof scene), if this
# XLA knows the flag (XLA_FLAGS already set by the caller win).
if [ -z "${XLA_FLAGS:-}" ] && XLA_FLAGS=--xla_gpu_autotune_level=0 JAX_PLATFORMS=cpu $PY -c "import jax.numpy as j; j.ones(2).sum().block_until_ready()" >/dev/null 2>&1; then
  export XLA_FLAGS=--xla_gpu_autotune_level=0
fi
say "XLA_FLAGS=${XLA_FLAGS:-} MJX_ROBUST_XLA_CPU_FLAGS=${MJX_ROBUST_XLA_CPU_FLAGS}"
say "jax: $($PY -c 'import jax; print(jax.__version__, jax.devices())' 2>&1 | tail -1)"

run_push() {  # method, timeout (s)
  local method=$1 limit=$2
  [ "$(left)" -lt "$limit" ] && limit=$(left)
  if [ "$limit" -lt 30 ]; then say "skip $method: $(left) s left"; return; fi
  say "run $method (timeout $limit s)"
  timeout -k 10 -s INT "$limit" $CLI run push-franka --method "$method" --seed 0 --out "$R/push-franka-gpu/$method-s0" \
    --resume --quiet --no-record "${RUN_SETS[@]}" || say "$method stopped (exit $?)"
  local s="$R/push-franka-gpu/$method-s0/summary.json"
  if [ -f "$s" ]; then
    $PY -c "import json,sys; s=json.load(open(sys.argv[1])); print('[gpu_push]', s['method'], 'final', s['final'], 'wall', round(s['wall_time_s'], 1), 's on', s['device'].get('kind'))" "$s"
  else
    say "$method: no summary (checkpoint only: resume with --resume)"
  fi
}
run_push mala "$MALA_S"
run_push dr "$DR_S"
tar czf "$OUT/push_runs.tar.gz" -C "$R" push-franka-gpu && say "wrote push_runs.tar.gz"

B=$(( $(left) - 5 ))
if [ "$B" -ge 20 ]; then
  say "bench_push (timeout $B s)"
  timeout -k 5 "$B" $PY scripts/bench_push.py "${BENCH_ARGS[@]}" --budget-s $(( B - 25 )) --out "$OUT" || say "bench_push stopped (exit $?)"
else
  say "skip bench_push: $(left) s left"
fi
say "done"
