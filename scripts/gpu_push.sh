#!/usr/bin/env bash
# All push-franka GPU measurements in one go (target: <= 9 minutes on one H100/H200).
#
#   OUT=/some/folder bash scripts/gpu_push.sh          # on the GPU machine, from the repository root
#   SMOKE=1 NO_WHEELS=1 OUT=/tmp/gpu_smoke PY=.venv/bin/python bash scripts/gpu_push.sh   # CPU test, tiny sizes
#
# Environment:
#   OUT        results folder (required; created)
#   SMOKE=1    tiny sizes everywhere (a test of this script on a CPU)
#   NO_WHEELS=1  do not install the wheel bundle .whl/ (use this Python's packages)
#   PY         the Python (default python3)
#   BUDGET_S   seconds after which no new part starts (default 530); every part also has its own timeout
#   SCENARIOS  the pure-JAX scenarios besides f16-gcas to stress-test (default: all six; SMOKE: two)
#
# Three lanes run at the same time (the GPU has memory for all; XLA_PYTHON_CLIENT_PREALLOCATE=false):
#   P (GPU, MJX): push-franka paper-size MALA run, then DR run (K=10, M=10, n_x=n_y=10, seed 0,
#                 --no-record), then scripts/bench_push.py at batch 1..4096, forward and gradients,
#                 then (if time is left) the MALA run again with the episode as a host call;
#   V (CPU):      CPU MuJoCo validation of each push run on 1,000 fresh objects (worker processes),
#                 started as soon as that run has finished;
#   J (GPU, pure JAX): f16-gcas full run (mala, seed 0), then for each pure-JAX scenario a small
#                 run (2 rounds) to get a design and `mjx-robust stress-test DIR --samples 100000`.
# Timings of one lane include any slowdown from the others (noted in SUMMARY.md).
#
# Outputs under $OUT: SUMMARY.md and summary.json (every figure, the device, what was skipped),
# timings.jsonl (one line per part: name, rc, wall_s, timed_out, command), logs/<part>.log,
# runs/<name>/ (run folders: summary.json, history, validation.json, stress_test.json), bench/.
set -u
: "${OUT:?set OUT to the results folder}"
SMOKE=${SMOKE:-0}
BUDGET_S=${BUDGET_S:-530}
PY=${PY:-python3}
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$REPO" || exit 1
mkdir -p "$OUT/logs" "$OUT/runs" "$OUT/bench" || exit 1
T0=$(date +%s)
: > "$OUT/timings.jsonl"

# -- environment ---------------------------------------------------------------------------
# GPU compile time: no autotuning of the many tiny matmuls; no TF32 in the physics
export GPU_ENV_XLA_FLAGS=${GPU_ENV_XLA_FLAGS:---xla_gpu_autotune_level=0}
export JAX_DEFAULT_MATMUL_PRECISION=${JAX_DEFAULT_MATMUL_PRECISION:-highest}
{
  echo "start $(date -u +%FT%TZ) on $(hostname), commit $(git -C "$REPO" rev-parse --short HEAD 2>/dev/null || echo unknown)"
  echo "SMOKE=$SMOKE NO_WHEELS=${NO_WHEELS:-0} BUDGET_S=$BUDGET_S nproc=$(nproc)"
  if [ "${NO_WHEELS:-0}" = 1 ]; then
    # shellcheck disable=SC1091
    GPU_ENV_PYTHON=$PY . scripts/gpu_env.sh --wheels /nonexistent --python "$PY"
  else
    # shellcheck disable=SC1091
    . scripts/gpu_env.sh --python "$PY"
  fi
  echo "gpu_env rc=$?"
} > "$OUT/logs/env.log" 2>&1
cat "$OUT/logs/env.log"
export XLA_PYTHON_CLIENT_PREALLOCATE=false
(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null || echo "no GPU (nvidia-smi absent)") > "$OUT/device.txt"
CLI=("$PY" -m mjx_robust.cli)
# CPU MuJoCo validation workers: leave 4 cores to the GPU lanes (XLA's GPU compiles run on the CPU)
NCPU=$(nproc)
export MJX_ROBUST_VALIDATE_WORKERS=${MJX_ROBUST_VALIDATE_WORKERS:-$((NCPU > 6 ? NCPU - 4 : 2))}

left() { echo $((BUDGET_S - ($(date +%s) - T0))); }

# timed NAME TIMEOUT_S CMD...: run CMD with a timeout, log to logs/NAME.log, one line in timings.jsonl
timed() {
  local name=$1 limit=$2 rc t1 t2 lim
  shift 2
  lim=$(left)
  if [ "$lim" -le 5 ]; then
    echo "{\"name\": \"$name\", \"skipped\": \"budget spent\", \"t_start_s\": $(($(date +%s) - T0))}" >> "$OUT/timings.jsonl"
    echo "[gpu_push] skip $name (budget spent)"
    return 124
  fi
  [ "$limit" -gt "$lim" ] && limit=$lim
  echo "[gpu_push] $(date -u +%T) start $name (timeout ${limit}s)"
  t1=$(date +%s.%N)
  timeout --signal=TERM --kill-after=10 "$limit" "$@" > "$OUT/logs/$name.log" 2>&1
  rc=$?
  t2=$(date +%s.%N)
  "$PY" - "$name" "$rc" "$t1" "$t2" "$limit" "$OUT/timings.jsonl" "$T0" "$@" <<'PY'
import json, sys
name, rc, t1, t2, limit, path, t0 = sys.argv[1:8]
row = {"name": name, "rc": int(rc), "wall_s": round(float(t2) - float(t1), 2), "timed_out": int(rc) in (124, 137),
       "timeout_s": int(limit), "t_start_s": round(float(t1) - float(t0), 1), "command": " ".join(sys.argv[8:])}
open(path, "a").write(json.dumps(row) + "\n")
PY
  echo "[gpu_push] $(date -u +%T) done  $name rc=$rc ($(awk "BEGIN{printf \"%.0f\", $t2 - $t1}") s)"
  return $rc
}

if [ "$SMOKE" = 1 ]; then
  PUSH_SET=(--set rounds=2 --set substeps=2 --set n_designs=2 --set n_failures=2 --set test_samples=4
            --set t_descend=0.02 --set t_push=0.03 --set t_coast=0.0 --set before_rounds=0)
  F16_SET=(--set rounds=2 --set quench_rounds=0 --set substeps=2 --set n_designs=4 --set n_failures=4 --set test_samples=16)
  SMALL_SET=(--set rounds=2 --set quench_rounds=0 --set substeps=2 --set n_designs=4 --set n_failures=4 --set test_samples=16)
  # on a (shared, slow) CPU: the processes share compiled episodes through JAX's persistent cache
  export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-${TMPDIR:-/tmp}/gpu_push_smoke_jax_cache}
  VAL_N=8; STRESS_N=2000
  BENCH=(--sizes 1,2 --grad-sizes 1,2 --repeats 1 --cpu-episodes 1 --budget-s 60)
  T_MALA=900; T_DR=600; T_VAL=300; T_BENCH=300; T_F16=400; T_SMALL=300; T_STRESS=200
  SCENARIOS=${SCENARIOS:-search-6v10 grid-14}
else
  PUSH_SET=()
  F16_SET=()
  SMALL_SET=(--set rounds=2 --set quench_rounds=0)  # a design to stress-test, not a result
  VAL_N=1000; STRESS_N=100000
  BENCH=(--sizes 1,16,256,1024,4096 --grad-sizes 1,64,1024,4096 --modes forward,grad_design,grad_all --repeats 3 --cpu-episodes 5 --budget-s 120)
  T_MALA=240; T_DR=180; T_VAL=300; T_BENCH=200; T_F16=120; T_SMALL=90; T_STRESS=60
  SCENARIOS=${SCENARIOS:-search-6v10 search-12v20 formation-5 formation-10 grid-14 grid-57}
fi

# -- lane P (push on the GPU) and lane V (CPU validation) ------------------------------------
lane_push() {
  local m
  for m in mala dr; do
    local lim=$T_MALA
    [ $m = dr ] && lim=$T_DR
    timed "push_run_$m" "$lim" "${CLI[@]}" run push-franka --method $m --seed 0 --out "$OUT/runs/push-franka-$m-s0" --no-record --quiet "${PUSH_SET[@]}"
    if [ -f "$OUT/runs/push-franka-$m-s0/summary.json" ]; then
      # CPU MuJoCo validation in the background (its own processes on the host's cores)
      (JAX_PLATFORMS=cpu timed "push_validate_$m" "$T_VAL" "${CLI[@]}" validate "$OUT/runs/push-franka-$m-s0" --backend cpu --samples $VAL_N) &
    fi
  done
  timed push_bench "$T_BENCH" "$PY" scripts/bench_push.py "${BENCH[@]}" --out "$OUT/bench"
  # the episode as one separately compiled host call on the GPU too (scene.physics_call=host;
  # "auto" inlines it on GPUs): one MJX compile per run instead of one per call site. It may
  # deadlock on a GPU (a callback that launches GPU work); the timeout bounds it.
  if [ "$(left)" -ge 150 ]; then
    timed push_run_mala_hostcall "$T_DR" "${CLI[@]}" run push-franka --method mala --seed 0 --out "$OUT/runs/push-franka-mala-hostcall-s0" \
      --no-record --quiet --set physics_call=host --set physics_chunk=1024 "${PUSH_SET[@]}"
  fi
  wait
}

# -- lane J (pure JAX scenarios) ---------------------------------------------------------------
lane_jax() {
  timed f16_full_run "$T_F16" "${CLI[@]}" run f16-gcas --method mala --seed 0 --out "$OUT/runs/f16-gcas-mala-s0" --no-record --quiet "${F16_SET[@]}"
  timed stress_f16-gcas "$T_STRESS" "${CLI[@]}" stress-test "$OUT/runs/f16-gcas-mala-s0" --samples $STRESS_N
  local s
  for s in $SCENARIOS; do
    timed "small_run_$s" "$T_SMALL" "${CLI[@]}" run $s --method mala --seed 0 --out "$OUT/runs/$s-small" --no-record --quiet "${SMALL_SET[@]}"
    if [ -f "$OUT/runs/$s-small/summary.json" ]; then
      timed "stress_$s" "$T_STRESS" "${CLI[@]}" stress-test "$OUT/runs/$s-small" --samples $STRESS_N
    fi
  done
}

lane_push > "$OUT/logs/lane_push.log" 2>&1 &
PID_P=$!
lane_jax > "$OUT/logs/lane_jax.log" 2>&1 &
PID_J=$!
wait $PID_P $PID_J
cat "$OUT/logs/lane_push.log" "$OUT/logs/lane_jax.log"

# -- summary ---------------------------------------------------------------------------------
"$PY" scripts/push_gpu_summary.py "$OUT" --total-s $(($(date +%s) - T0)) --smoke "$SMOKE"
echo "[gpu_push] total $(($(date +%s) - T0)) s; see $OUT/SUMMARY.md"
