#!/usr/bin/env bash
# Every GPU target of the project ("One GPU, the paper's runs in minutes") in one bounded call:
# at most DEADLINE_S seconds (default 500) from its start to its last measurement, then the
# summary and one tar of the logs (a few seconds). Supersedes gpu_push.sh (the push-franka targets).
#
#   OUT=/some/folder bash scripts/gpu_targets.sh                        # the GPU machine, repository root
#   SMOKE=1 NO_WHEELS=1 OUT=/tmp/gpu_smoke bash scripts/gpu_targets.sh  # a CPU test of this script, tiny sizes
#
# Environment:
#   OUT         results folder (required; created): $OUT/gpu_targets_logs.tar.gz and
#               $OUT/benchmarks/gpu/{summary.json,README.md} (to keep them, copy the two into a benchmarks
#               folder and list them in its README)
#   SMOKE=1     tiny sizes everywhere (a test of the script on a CPU; the figures mean nothing)
#   NO_WHEELS=1 do not install the wheel bundle .whl/ (use this Python's packages)
#   PY          the Python (default python3)
#   DEADLINE_S  seconds after the start past which no part runs (each part's timeout is cut to it)
#   ROWS        which rows to measure (default: push f16 round bench stress); "batch" adds a sixth lane:
#               `mjx-robust matrix BATCH_SCENARIO --methods mala --batch` with 16 seeds against one seed
#   BATCH_SCENARIO, BATCH_SEEDS, BATCH_ROUNDS  that lane's scenario (search-6v10), seeds (0..15), rounds (20)
#   STRESS_SCENARIOS  the scenarios of the stress row (default: the table's seven, f16-gcas included;
#               SMOKE: search-6v10 formation-5)
#   WORK        scratch folder (default ${TMPDIR:-/tmp}/gpu_targets): logs, run folders, bench JSON
#
# Rows (the targets' table). By default (LANES=0) the parts run ONE AFTER ANOTHER, each alone on the
# GPU, so every latency figure is the part's own; LANES=1 runs the lanes below at the same time
# (each figure then includes the others' load; only throughput rows that say so should use it):
#   lane P: push      `mjx-robust run push-franka --method mala --seed 0 --no-record` (whole process),
#                     then the same at seed 1 (a second process: the persistent compilation cache
#                     holds the first's programs), then, if it finished, seed 0's stress test (the
#                     scenario's own stress_samples);
#   lane F: f16       `mjx-robust run f16-gcas --method mala --seed 0 --no-record` (K=100, whole
#                     process), then seed 1 (the cached second process);
#   lane S: stress    scripts/bench_stress.py: per scenario, mjx_robust.stress_test of a design and
#                     an initial design on the same N fresh samples in one process, cold and warm;
#   lane R: round     scripts/bench_round.py --scenario search-6v10 --mode failures, n_y = 10..10000;
#   lane B: bench     scripts/bench_push.py: forward B=1..4096, gradients (design, all) B=256..4096,
#                     and --cpu-episodes (CPU MuJoCo rows);
#   f16sweep          (opt-in) scripts/bench_round.py on f16-gcas at the paper's size: as configured,
#                     remat off, scan unroll 10, XLA command buffers for loops (bench/f16_round_*.json);
#   pushhost          (opt-in) a probe that a jitted computation called back from another returns, then
#                     push-franka MALA seed 2 with physics_call=host (one compile of the episode's
#                     lanes, PUSH_CHUNK per call, default 1024) instead of the episode traced in;
#   pushprof          (opt-in) scripts/push_compile_profile.py: compile seconds of one copy of
#                     push-franka's episode, forward and with 2 and 7 forward-mode directions.
# The runs share one persistent compilation cache, $WORK/xla_cache (XLA_CACHE to choose another).
# Each part has its own timeout (T_* below), never past DEADLINE_S; a part stopped by it is
# reported as such with what it had done (rounds finished, sizes measured).
set -u
: "${OUT:?set OUT to the results folder}"
SMOKE=${SMOKE:-0}
DEADLINE_S=${DEADLINE_S:-500}
PY=${PY:-python3}
ROWS=${ROWS:-push f16 stress round bench}
LANES=${LANES:-0}
WORK=${WORK:-${TMPDIR:-/tmp}/gpu_targets}
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$REPO" || exit 1
T0=$(date +%s)
rm -rf "$WORK"
mkdir -p "$OUT/benchmarks/gpu" "$WORK/logs" "$WORK/runs" "$WORK/bench" || exit 1
export MJX_ROBUST_CACHE_DIR=${XLA_CACHE:-$WORK/xla_cache}
: > "$WORK/timings.jsonl"

# -- environment -----------------------------------------------------------------------------
export GPU_ENV_XLA_FLAGS=${GPU_ENV_XLA_FLAGS:---xla_gpu_autotune_level=0}  # shorter GPU compiles
export JAX_DEFAULT_MATMUL_PRECISION=${JAX_DEFAULT_MATMUL_PRECISION:-highest}  # no TF32 in the physics
{
  echo "start $(date -u +%FT%TZ) on $(hostname), commit $(git -C "$REPO" rev-parse --short HEAD 2>/dev/null || echo unknown)"
  echo "SMOKE=$SMOKE NO_WHEELS=${NO_WHEELS:-0} DEADLINE_S=$DEADLINE_S ROWS=$ROWS nproc=$(nproc)"
  if [ "${NO_WHEELS:-0}" = 1 ]; then
    # shellcheck disable=SC1091
    GPU_ENV_PYTHON=$PY . scripts/gpu_env.sh --wheels /nonexistent --python "$PY"
  else
    # shellcheck disable=SC1091
    . scripts/gpu_env.sh --python "$PY"
  fi
  echo "gpu_env rc=$?"
} > "$WORK/logs/env.log" 2>&1
cat "$WORK/logs/env.log"
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1 RERUN_ANALYTICS=0
(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null || echo "no GPU (nvidia-smi absent)") > "$WORK/device.txt"
CLI=("$PY" -m mjx_robust.cli)

left() { echo $((DEADLINE_S - ($(date +%s) - T0))); }
want() { case " $ROWS " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }

# timed NAME TIMEOUT_S CMD...: CMD with a timeout (cut to the deadline), logged to logs/NAME.log,
# one line in timings.jsonl (rc, wall seconds, whether the timeout stopped it, the command)
timed() {
  local name=$1 limit=$2 rc t1 t2 lim
  shift 2
  lim=$(left)
  if [ "$lim" -le 5 ]; then
    echo "{\"name\": \"$name\", \"skipped\": \"deadline reached\", \"t_start_s\": $(($(date +%s) - T0))}" >> "$WORK/timings.jsonl"
    echo "[gpu_targets] skip $name (deadline reached)"
    return 124
  fi
  [ "$limit" -gt "$lim" ] && limit=$lim
  echo "[gpu_targets] $(date -u +%T) start $name (timeout ${limit}s)"
  t1=$(date +%s.%N)
  timeout --signal=TERM --kill-after=5 "$limit" "$@" > "$WORK/logs/$name.log" 2>&1
  rc=$?
  t2=$(date +%s.%N)
  "$PY" - "$name" "$rc" "$t1" "$t2" "$limit" "$WORK/timings.jsonl" "$T0" "$@" <<'PY'
import json, sys
name, rc, t1, t2, limit, path, t0 = sys.argv[1:8]
row = {"name": name, "rc": int(rc), "wall_s": round(float(t2) - float(t1), 2), "timed_out": int(rc) in (124, 137),
       "timeout_s": int(limit), "t_start_s": round(float(t1) - float(t0), 1), "command": " ".join(sys.argv[8:])}
with open(path, "a") as fh:
    fh.write(json.dumps(row) + "\n")
PY
  echo "[gpu_targets] $(date -u +%T) done  $name rc=$rc ($(awk "BEGIN{printf \"%.0f\", $t2 - $t1}") s)"
  return $rc
}

# the scenario's own tiny settings (ScenarioSpec.smoke) as --set arguments, for SMOKE=1
smoke_sets() { "$PY" scripts/gpu_targets.py smoke-sets "$1"; }

if [ "$SMOKE" = 1 ]; then
  STRESS_SCENARIOS=${STRESS_SCENARIOS:-search-6v10 formation-5}
  read -r -a PUSH_SET <<< "$(smoke_sets push-franka)"
  read -r -a F16_SET <<< "$(smoke_sets f16-gcas)"
  STRESS_N=2000; PUSH_STRESS_N=16
  ROUND=(--scenario search-3v5 --mode failures --sizes 10,20 --substeps 2 --repeats 1 --set duration=2.0)
  BENCH=(--sizes 1 --grad-sizes 1 --modes forward,grad_design --repeats 1 --cpu-episodes 1 --budget-s 200 --set t_descend=0.02 --set t_push=0.03 --set t_coast=0.0)
  T_PUSH=900; T_PUSH2=600; T_F16=600; T_F162=600; T_ROUND=300; T_BENCH=600; T_STRESS=300; T_BATCH=400; T_SWEEP=300; T_PROF=600
  BATCH_SCENARIO=${BATCH_SCENARIO:-toy-gaussian}; BATCH_SEEDS=${BATCH_SEEDS:-0,1}
  BATCH_SET=()
  want batch && read -r -a BATCH_SET <<< "$(smoke_sets "$BATCH_SCENARIO") --set before_rounds=0"
else
  STRESS_SCENARIOS=${STRESS_SCENARIOS:-search-6v10 search-12v20 grid-14 grid-57 formation-5 formation-10 f16-gcas}
  PUSH_SET=(); F16_SET=()
  STRESS_N=$("${CLI[@]}" defaults stress_samples); PUSH_STRESS_N=$("$PY" -c "import mjx_robust as m; print(m.scenarios.load('push-franka').config.stress_samples)")
  ROUND=(--scenario search-6v10 --mode failures --sizes 10,100,1000,10000 --substeps 10 --repeats 3)
  # sizes in the order measured: the extremes first, so a budget that runs out drops B=1024
  BENCH=(--sizes 1,256,4096,1024 --grad-sizes 256,4096,1024 --modes forward,grad_design,grad_all --repeats 3 --cpu-episodes 5 --budget-s 240)
  T_PUSH=${T_PUSH:-300}; T_PUSH2=${T_PUSH2:-150}; T_F16=${T_F16:-150}; T_F162=${T_F162:-90}; T_ROUND=120; T_BENCH=300; T_STRESS=${T_STRESS:-150}; T_BATCH=200; T_SWEEP=${T_SWEEP:-150}; T_PROF=${T_PROF:-400}
  BATCH_SCENARIO=${BATCH_SCENARIO:-search-6v10}; BATCH_SEEDS=${BATCH_SEEDS:-0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15}
  # before_rounds=0: the batch shares the main rounds' compiled round; each seed's before-repair
  # phase is still its own run_scenario engine (one compile per seed), which would dominate here
  BATCH_SET=(--set "rounds=${BATCH_ROUNDS:-20}" --set before_rounds=0)
fi
lane_push() {
  want push || return 0
  local dir=$WORK/runs/push-franka-mala-s0
  timed push_mala "$T_PUSH" "${CLI[@]}" run push-franka --method mala --seed 0 --out "$dir" --no-record --quiet "${PUSH_SET[@]}"
  [ -f "$dir/summary.json" ] || return 0
  timed push_mala_cached "$T_PUSH2" "${CLI[@]}" run push-franka --method mala --seed 1 --out "$WORK/runs/push-franka-mala-s1" --no-record --quiet "${PUSH_SET[@]}"
  if want stress; then
    timed stress_push-franka "$T_STRESS" "${CLI[@]}" stress-test "$dir" --samples $PUSH_STRESS_N
  fi
}

lane_f16() {
  want f16 || return 0
  local dir=$WORK/runs/f16-gcas-mala-s0
  timed f16_mala "$T_F16" "${CLI[@]}" run f16-gcas --method mala --seed 0 --out "$dir" --no-record --quiet "${F16_SET[@]}"
  [ -f "$dir/summary.json" ] || return 0
  timed f16_mala_cached "$T_F162" "${CLI[@]}" run f16-gcas --method mala --seed 1 --out "$WORK/runs/f16-gcas-mala-s1" --no-record --quiet "${F16_SET[@]}"
}

lane_bench() {
  want bench || return 0
  timed bench_push "$T_BENCH" "$PY" scripts/bench_push.py "${BENCH[@]}" --out "$WORK/bench"
}

lane_round() {
  want round || return 0
  timed round_search "$T_ROUND" "$PY" scripts/bench_round.py "${ROUND[@]}" --json "$WORK/bench/bench_round.json"
}

lane_f16sweep() {  # f16-gcas's round (paper size) under settings that could cut its per-step latency
  want f16sweep || return 0
  local b=(--scenario f16-gcas --mode both --sizes 10 --substeps 5 --repeats 2)
  timed f16sweep_base "$T_SWEEP" "$PY" scripts/bench_round.py "${b[@]}" --json "$WORK/bench/f16_round_base.json"
  timed f16sweep_noremat "$T_SWEEP" "$PY" scripts/bench_round.py "${b[@]}" --set remat=false --json "$WORK/bench/f16_round_noremat.json"
  timed f16sweep_unroll10 "$T_SWEEP" "$PY" scripts/bench_round.py "${b[@]}" --set unroll=10 --json "$WORK/bench/f16_round_unroll10.json"
  XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL" \
    timed f16sweep_cmdbuf "$T_SWEEP" "$PY" scripts/bench_round.py "${b[@]}" --json "$WORK/bench/f16_round_cmdbuf.json"
}

lane_pushhost() {  # push-franka with the episode as one separately compiled function called back from the round
  want pushhost || return 0
  # first: does a jitted GPU computation called from a pure_callback inside another one return? (some JAX
  # versions hang there); 60 s at most, and the run only if it does
  timed callback_probe 60 "$PY" -c "
import jax, jax.numpy as jnp, numpy as np
inner = jax.jit(lambda a: jnp.sin(a) * 2.0)
cb = lambda a: np.asarray(inner(a))
outer = jax.jit(lambda x: jax.pure_callback(cb, jax.ShapeDtypeStruct(x.shape, x.dtype), x * 3.0) + 1.0)
print('callback probe ok', float(outer(jnp.ones(4)).sum()))
" || return 0
  timed push_host "$T_PUSH" "${CLI[@]}" run push-franka --method mala --seed 2 --out "$WORK/runs/push-franka-host-s2" --no-record --quiet \
    --set physics_call=host --set "physics_chunk=${PUSH_CHUNK:-1024}" "${PUSH_SET[@]}"
}

lane_pushprof() {  # compile seconds of one copy of push-franka's episode: forward, 2 and 7 forward-mode directions
  want pushprof || return 0
  timed pushprof "$T_PROF" "$PY" scripts/push_compile_profile.py --cases primal,grad2,grad7 --no-run --out "$WORK/bench/push_compile_gpu.json"
}

lane_stress() {  # one process: every scenario's stress test, cold then warm
  want stress || return 0
  local scen
  scen=$(echo "$STRESS_SCENARIOS" | tr ' ' ',')
  timed stress_bench "$T_STRESS" "$PY" scripts/bench_stress.py --scenarios "$scen" --samples "$STRESS_N" --json "$WORK/bench/bench_stress.json"
}

lane_batch() {  # one seed alone, then BATCH_SEEDS as one batch (the same settings)
  want batch || return 0
  local m=(--methods mala --stress-samples 0 "${BATCH_SET[@]}")
  timed batch_one "$T_BATCH" "${CLI[@]}" matrix "$BATCH_SCENARIO" --seeds 0 --runs "$WORK/matrix_one" "${m[@]}"
  timed batch_many "$T_BATCH" "${CLI[@]}" matrix "$BATCH_SCENARIO" --seeds "$BATCH_SEEDS" --batch --runs "$WORK/matrix_batch" "${m[@]}"
}

LANE_FNS=(lane_push lane_f16 lane_stress lane_round lane_bench lane_batch lane_f16sweep lane_pushprof lane_pushhost)
if [ "$LANES" = 1 ]; then
  PIDS=()
  for f in "${LANE_FNS[@]}"; do
    "$f" > "$WORK/logs/$f.log" 2>&1 &
    PIDS+=($!)
  done
  wait "${PIDS[@]}"
else
  for r in $ROWS; do  # in the order ROWS names them
    case " ${LANE_FNS[*]} " in *" lane_$r "*) "lane_$r" > "$WORK/logs/lane_$r.log" 2>&1 ;; *) echo "[gpu_targets] no row $r" ;; esac
  done
fi
cat "$WORK/logs/"lane_*.log

# -- summary, then one tar of everything small ------------------------------------------------
TOTAL=$(($(date +%s) - T0))
"$PY" scripts/gpu_targets.py summary "$WORK" --out "$OUT/benchmarks/gpu" --total-s "$TOTAL" --smoke "$SMOKE" --rows "$ROWS" \
  --stress-scenarios "$STRESS_SCENARIOS" --deadline-s "$DEADLINE_S" --batch-scenario "$BATCH_SCENARIO" --batch-seeds "$BATCH_SEEDS" --lanes "$LANES"
SUMMARY_RC=$?
cp "$OUT/benchmarks/gpu/summary.json" "$OUT/benchmarks/gpu/README.md" "$WORK/" 2>/dev/null
tar czf "$OUT/gpu_targets_logs.tar.gz" -C "$(dirname "$WORK")" --exclude='checkpoint.npz' --exclude='*.rrd' --exclude=xla_cache "$(basename "$WORK")"
echo "[gpu_targets] total ${TOTAL} s (+ summary and tar $(($(date +%s) - T0 - TOTAL)) s); $OUT/benchmarks/gpu/README.md, $OUT/gpu_targets_logs.tar.gz ($(du -h "$OUT/gpu_targets_logs.tar.gz" | cut -f1))"
exit $SUMMARY_RC
