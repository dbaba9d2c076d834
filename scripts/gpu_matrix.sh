#!/usr/bin/env bash
# The paper's experiment matrix (every scenario x the matrix's methods x its seeds, each run followed
# by its stress test; push-franka runs also validated on CPU MuJoCo) in one bounded call on a CUDA
# machine, resumable across calls:
#
#   OUT=out RUNS_IN=runs.tar.gz DEADLINE=480 scripts/gpu_matrix.sh
#
# - installs the wheel bundle (.whl/, made by scripts/build_wheels.sh) with scripts/gpu_env.sh;
# - unpacks RUNS_IN (a runs.tar.gz an earlier call wrote, if given) so finished runs are skipped
#   and interrupted ones resume from their checkpoints;
# - starts one `mjx-robust matrix` per scenario at once (JOBS runs at a time each: the processes
#   share the GPU, XLA_PYTHON_CLIENT_PREALLOCATE=false) with --deadline-s, so every run stops at a
#   round boundary with its checkpoint before the call's limit;
# - then validates finished push-franka runs on CPU MuJoCo (VALIDATE_SAMPLES fresh objects);
# - writes $OUT/runs.tar.gz (every run folder, resumable), $OUT/gpu_matrix.log and
#   $OUT/status.txt (which runs are finished, per scenario). At most 8 files come back.
#
# SMOKE=1: a tiny version (two scenarios, 2 rounds, 1,000 stress samples) to test it on a CPU.
# NO_WHEELS=1: use the packages this Python has. SCENARIOS="a b": a subset. METHODS=mala,dr and
# SEEDS=0,1: a smaller matrix. CPU_SCENARIOS="a b": scenarios run on the host's CPU cores instead
# (JAX_PLATFORMS=cpu, one process per run, XLA on one thread each), beside the GPU ones: the
# latency-bound pure-JAX games gain nothing from the card. STRESS=N: stress samples. The defaults of
# METHODS, SEEDS and STRESS are the library's (`mjx-robust defaults` prints them).
# BATCH=1: one process per (scenario, method) with `matrix --batch` (the seeds of a method share one
# compiled round), each under `timeout -s INT` at 85 % of DEADLINE so its checkpoints are packed;
# MEMFRAC=0.03 (and MEMFRAC_<scenario>=...) caps each GPU process's share of the card. CPU_SCENARIOS
# keep one single-threaded process per run unless CPU_BATCH=1.
# VARIANT=paper: the paper's exact method (config.paper_settings()) in RUNS/SCENARIO-paper, plus
# PAPER_SET_<scenario>="k=v k=v" for a scenario whose own defaults depart from the paper.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/gpu_out}
DEADLINE=${DEADLINE:-480}
JOBS=${JOBS:-2}
VALIDATE_SAMPLES=${VALIDATE_SAMPLES:-1000}
WORK=${WORK:-/tmp/mjx_matrix}
mkdir -p "$OUT" "$WORK"
LOG=$OUT/gpu_matrix.log
exec > >(tee -a "$LOG") 2>&1
t_start=$(date +%s)
echo "[gpu_matrix] start $(date -u +%FT%TZ) deadline ${DEADLINE}s jobs ${JOBS}"

if [ "${NO_WHEELS:-0}" = 1 ]; then
  export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} RERUN_ANALYTICS=0 PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
else
  . scripts/gpu_env.sh || { echo "[gpu_matrix] wheel install failed"; exit 1; }
fi
PY=${GPU_ENV_PYTHON:-python3}

RUNS=$WORK/runs
mkdir -p "$RUNS"
if [ -n "${RUNS_IN:-}" ] && [ -f "$RUNS_IN" ]; then
  tar -xzf "$RUNS_IN" -C "$WORK" && echo "[gpu_matrix] resumed from $RUNS_IN: $(find "$RUNS" -name summary.json | wc -l) finished runs"
fi

if [ "${SMOKE:-0}" = 1 ]; then
  SCENARIOS=${SCENARIOS:-"toy-gaussian search-3v5"}
  EXTRA=(--set rounds=2 --set substeps=2 --set n_designs=4 --set n_failures=4 --set test_samples=16 --set quench_rounds=1)
  STRESS=1000
else
  SCENARIOS=${SCENARIOS:-"search-6v10 search-12v20 formation-5 formation-10 grid-14 grid-57 f16-gcas push-franka"}
  EXTRA=()
  STRESS=${STRESS:-$($PY -m mjx_robust.cli defaults stress_samples)}
fi
METHODS=${METHODS:-$($PY -m mjx_robust.cli defaults methods)}
SEEDS=${SEEDS:-$($PY -m mjx_robust.cli defaults seeds)}
CPU_SCENARIOS=${CPU_SCENARIOS:-}
TAG=""
if [ "${VARIANT:-}" = paper ]; then
  TAG=paper
  for kv in $($PY -c 'from mjx_robust.config import paper_settings as p; print(" ".join(f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in p().items()))'); do
    EXTRA+=(--set "$kv")
  done
fi

pids=()
for s in $SCENARIOS $CPU_SCENARIOS; do
  n=$STRESS
  case $s in grid-*) [ "${SMOKE:-0}" = 1 ] || [ -n "${STRESS_SET:-}" ] || n=1000000 ;; esac  # the reference's stress size for power
  case $s in push-franka) [ "${SMOKE:-0}" = 1 ] || n=${PUSH_STRESS:-2000} ;; esac  # push's efficacy is its CPU MuJoCo validation
  where=gpu
  case " $CPU_SCENARIOS " in *" $s "*) where=cpu ;; esac
  # per-scenario overrides: METHODS_push_franka=mala SEEDS_push_franka=0 (the scenario's name, - as _)
  v=${s//-/_}; m_var=METHODS_$v; s_var=SEEDS_$v
  methods=${!m_var:-$METHODS}; seeds=${!s_var:-$SEEDS}
  # leave the last 15 % of the call for stress tests, validation and packing
  if [ -n "$TAG" ]; then
    extra=("${EXTRA[@]}" --tag "$TAG"); p_var=PAPER_SET_$v
    for kv in ${!p_var:-}; do extra+=(--set "$kv"); done
  else
    extra=("${EXTRA[@]}")
  fi
  if [ "${BATCH:-0}" = 1 ] && { [ $where = gpu ] || [ "${CPU_BATCH:-0}" = 1 ]; }; then
    f_var=MEMFRAC_$v
    for m in ${methods//,/ }; do
      if [ $where = cpu ]; then
        JAX_PLATFORMS=cpu timeout -s INT -k 30 $((DEADLINE * 85 / 100)) $PY -m mjx_robust.cli matrix "$s" --methods "$m" \
          --seeds "$seeds" --runs "$RUNS" --batch --stress-samples "$n" "${extra[@]}" > "$WORK/matrix_$s${TAG:+-$TAG}_$m.log" 2>&1 &
      else
        XLA_PYTHON_CLIENT_MEM_FRACTION=${!f_var:-${MEMFRAC:-0.03}} timeout -s INT -k 30 $((DEADLINE * 85 / 100)) \
          $PY -m mjx_robust.cli matrix "$s" --methods "$m" --seeds "$seeds" --runs "$RUNS" --batch --stress-samples "$n" \
          "${extra[@]}" > "$WORK/matrix_$s${TAG:+-$TAG}_$m.log" 2>&1 &
      fi
      pids+=($!)
      echo "[gpu_matrix] started matrix $s $m --batch on the $where (pid $!)"
    done
    continue
  fi
  if [ $where = cpu ]; then
    njobs=$(( $(echo "$methods" | tr ',' '\n' | wc -l) * $(echo "$seeds" | tr ',' '\n' | wc -l) ))
    JAX_PLATFORMS=cpu $PY -m mjx_robust.cli matrix "$s" --methods "$methods" --seeds "$seeds" --runs "$RUNS" \
      --jobs "$njobs" --deadline-s $((DEADLINE * 85 / 100)) --stress-samples "$n" "${extra[@]}" \
      > "$WORK/matrix_$s.log" 2>&1 &
  else
    $PY -m mjx_robust.cli matrix "$s" --methods "$methods" --seeds "$seeds" --runs "$RUNS" \
      --jobs "$JOBS" --deadline-s $((DEADLINE * 85 / 100)) --stress-samples "$n" "${extra[@]}" \
      > "$WORK/matrix_$s.log" 2>&1 &
  fi
  pids+=($!)
  echo "[gpu_matrix] started matrix $s on the $where (pid $!)"
done
# the watchdog: whatever still runs at 90 % of DEADLINE (a stress test begun late, a compile) is
# interrupted, then killed, so the packing below always happens within the call
( sleep $(( DEADLINE * 90 / 100 - ($(date +%s) - t_start) )); for p in "${pids[@]}"; do pkill -INT -P "$p"; kill -INT "$p"; done 2>/dev/null
  sleep 15; for p in "${pids[@]}"; do pkill -KILL -P "$p"; kill -KILL "$p"; done 2>/dev/null ) &
watchdog=$!
for p in "${pids[@]}"; do wait "$p"; done
kill "$watchdog" 2>/dev/null
echo "[gpu_matrix] matrices done after $(($(date +%s) - t_start)) s"

# push-franka: replay finished runs on CPU MuJoCo with fresh objects, while time is left
for d in "$RUNS"/push-franka/*/; do
  [ -f "$d/summary.json" ] || continue
  [ -f "$d/validation.json" ] && continue
  left=$((DEADLINE - ($(date +%s) - t_start) - 20))
  [ $left -gt 30 ] || { echo "[gpu_matrix] no time left to validate $d"; break; }
  timeout "$left" $PY -m mjx_robust.cli validate "$d" --backend cpu --samples "$VALIDATE_SAMPLES" > "$WORK/validate_$(basename "$d").log" 2>&1 \
    && echo "[gpu_matrix] validated $d" || echo "[gpu_matrix] validation of $d did not finish"
done

{
  echo "device: $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -1)"
  for s in $SCENARIOS $CPU_SCENARIOS; do
    for m in ${METHODS//,/ }; do
      for k in ${SEEDS//,/ }; do
        d=$RUNS/$s${TAG:+-$TAG}/$m-s$k
        st=missing
        [ -f "$d/run.json" ] && st=unfinished
        [ -f "$d/summary.json" ] && st=finished
        [ -f "$d/stress_test.json" ] && st="$st+stress"
        [ -f "$d/validation.json" ] && st="$st+validated"
        echo "$s $m $k $st"
      done
    done
  done
} > "$OUT/status.txt"
cat "$WORK"/matrix_*.log > "$OUT/matrix_logs.txt" 2>/dev/null
tar -czf "$OUT/runs.tar.gz" -C "$WORK" runs
echo "[gpu_matrix] $(grep -c " finished" "$OUT/status.txt") runs finished; packed $(du -h "$OUT/runs.tar.gz" | cut -f1) in $(($(date +%s) - t_start)) s"
