#!/usr/bin/env bash
# The paper's experiment matrix on a CUDA machine, one bounded call at a time, each call resuming
# what the last one left (the GPU campaign, scripts/campaign.py):
#
#   OUT=out DEADLINE=540 scripts/gpu_matrix.sh
#
# - installs the wheel bundle (.whl/, made by scripts/build_wheels.sh) with scripts/gpu_env.sh;
# - unpacks the committed run archives (benchmarks/claims, benchmarks/efficacy, benchmarks/paper and
#   benchmarks/campaign/campaign-*.tar.gz; CAMPAIGN_ARCHIVES="a.tar.gz b.tar.gz" instead), then
#   RUNS_IN if given, into WORK/runs: of several copies of a run the one furthest along is kept;
# - writes `campaign.py plan` (finished / partial / missing of every expected run) into the log and
#   runs `campaign.py next`'s command lines at once: one `mjx-robust matrix SCENARIO --methods M
#   --seeds ... --batch` process per scenario and method (runs to resume first), each with its GPU
#   memory cap (XLA_PYTHON_CLIENT_MEM_FRACTION, from the measured peaks of
#   benchmarks/campaign/memory.jsonl, or a guess said so) and `timeout -s INT` so that it stops at a
#   round boundary, with its checkpoint, before the call's end; `--deadline-s` stops it starting a
#   stress test that cannot finish; finished push-franka runs are validated on CPU MuJoCo on the
#   host's cores meanwhile; each process runs under `campaign.py measure`, which appends its peak
#   GPU memory to $OUT/memory.jsonl (the committed lines first);
# - validates the push-franka runs finished during the call while time is left (VALIDATE_SAMPLES);
# - packs every finished and checkpointed run folder into at most 6 files $OUT/campaign-*.tar.gz of
#   at most 16 MiB (`campaign.py pack`: it prints finished / partial and the seconds of each run);
#   with $OUT/gpu_matrix.log (the plans before and after, every process's output) and
#   $OUT/memory.jsonl that is 8 files at most. Commit them: benchmarks/campaign/README.md says how.
#
# DEADLINE: the call's seconds, packing included. SCENARIOS="a b", METHODS=mala,dr, SEEDS=0,1: a
# subset (defaults: the paper's eight scenarios and `mjx-robust defaults`). VARIANT=paper: the paper's
# exact method (config.paper_settings()) in RUNS/SCENARIO-paper. MEMFRAC=0.03 (and
# MEMFRAC_<scenario>=..., the name with _ for -) fixes the memory fraction of the GPU processes
# instead of the table's. CPU_SCENARIOS="a b": those scenarios' processes on the host's CPU cores
# (JAX_PLATFORMS=cpu). CARD_GIB: the card's memory (default: nvidia-smi's, else 80). SMOKE=1: a tiny
# version (toy-gaussian and search-3v5, 2 rounds, starting from no archive) to test it on a CPU.
# NO_WHEELS=1: use the packages this Python has. DRY_RUN=1: plan and print the commands, run none.
# DROP_STALE=0: keep the archives' partial runs that today's code cannot resume (by default they are
# left out, so that those runs start again; the committed archives keep them either way).
#
# CAMPAIGN=0: the earlier single-call matrix instead, resumable through $OUT/runs.tar.gz and RUNS_IN:
# one `mjx-robust matrix` per scenario at once (JOBS runs at a time each) with --deadline-s, then the
# push-franka validations, then $OUT/runs.tar.gz, $OUT/gpu_matrix.log and $OUT/status.txt. There,
# STRESS=N sets the stress samples; BATCH=1 runs one process per (scenario, method) with `matrix
# --batch`, each under `timeout -s INT` at 85 % of DEADLINE, capped by MEMFRAC / MEMFRAC_<scenario>
# (default 0.03); CPU_SCENARIOS keep one single-threaded process per run unless CPU_BATCH=1; and
# PAPER_SET_<scenario>="k=v k=v" adds keys for a scenario whose own defaults depart from the paper.
# The defaults of METHODS, SEEDS and STRESS are the library's (`mjx-robust defaults` prints them).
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

if [ "${CAMPAIGN:-1}" = 1 ]; then
  RUNS=$WORK/runs
  mkdir -p "$RUNS"
  SEL=(--variant "${VARIANT:-defaults}")
  if [ "${SMOKE:-0}" = 1 ]; then
    SCENARIOS=${SCENARIOS:-"toy-gaussian search-3v5"}
    for kv in rounds=2 substeps=2 n_designs=3 n_failures=3 test_samples=8 validation_samples=8 stress_samples=64 stress_batch=64; do
      SEL+=(--set "$kv")
    done
  fi
  UNPACK=()
  [ "${DROP_STALE:-1}" = 1 ] && UNPACK+=(--drop-stale)  # partial copies today's code cannot resume start again
  if [ "${SMOKE:-0}" = 1 ]; then
    :
  elif [ -n "${CAMPAIGN_ARCHIVES:-}" ]; then
    # shellcheck disable=SC2086  # a list of files
    $PY scripts/campaign.py unpack --runs "$RUNS" "${UNPACK[@]}" $CAMPAIGN_ARCHIVES || { echo "[gpu_matrix] unpack failed"; exit 1; }
  else
    $PY scripts/campaign.py unpack --runs "$RUNS" "${UNPACK[@]}" || { echo "[gpu_matrix] unpack failed"; exit 1; }
  fi
  if [ -n "${RUNS_IN:-}" ] && [ -f "$RUNS_IN" ]; then
    $PY scripts/campaign.py unpack --runs "$RUNS" "${UNPACK[@]}" "$RUNS_IN" || { echo "[gpu_matrix] unpack of $RUNS_IN failed"; exit 1; }
  fi
  [ -n "${SCENARIOS:-}" ] && SEL+=(--scenarios "$(echo $SCENARIOS | tr ' ' ',')")
  [ -n "${METHODS:-}" ] && SEL+=(--methods "$METHODS")
  [ -n "${SEEDS:-}" ] && SEL+=(--seeds "$SEEDS")
  NEXT=(--card-gib "${CARD_GIB:-$( (nvidia-smi --query-gpu=memory.total --format=csv,noheader,nounits 2>/dev/null || echo 81920) | head -1 | awk '{printf "%.1f", $1 / 1024}')}")
  [ -n "${CPU_SCENARIOS:-}" ] && NEXT+=(--cpu-scenarios "$(echo $CPU_SCENARIOS | tr ' ' ',')")
  [ -n "${MEMFRAC:-}" ] && NEXT+=(--fraction "*=$MEMFRAC")
  for v in $(compgen -v MEMFRAC_); do NEXT+=(--fraction "$(echo "${v#MEMFRAC_}" | tr _ -)=${!v}"); done
  [ -f benchmarks/campaign/memory.jsonl ] && cp benchmarks/campaign/memory.jsonl "$OUT/memory.jsonl"
  touch "$OUT/memory.jsonl"
  echo "[gpu_matrix] the plan before this call:"
  $PY scripts/campaign.py plan --runs "$RUNS" "${SEL[@]}"
  left=$((DEADLINE - ($(date +%s) - t_start)))
  $PY scripts/campaign.py next --runs "$RUNS" "${SEL[@]}" "${NEXT[@]}" --seconds "$left" --python "$PY" \
    --memory-log "$OUT/memory.jsonl" --validate-samples "$VALIDATE_SAMPLES" > "$WORK/next.txt" || { echo "[gpu_matrix] next failed"; exit 1; }
  cat "$WORK/next.txt"
  pids=()
  n=0
  while IFS= read -r line; do
    case $line in '#'* | '') continue ;; esac
    n=$((n + 1))
    if [ "${DRY_RUN:-0}" = 1 ]; then continue; fi
    bash -c "$line" > "$WORK/process_$n.log" 2>&1 &
    pids+=($!)
  done < "$WORK/next.txt"
  echo "[gpu_matrix] started ${#pids[@]} of $n processes after $(($(date +%s) - t_start)) s"
  for p in "${pids[@]}"; do wait "$p"; done
  echo "[gpu_matrix] processes done after $(($(date +%s) - t_start)) s"
  # push-franka runs finished during this call: CPU MuJoCo validation while time is left
  for d in "$RUNS"/push-franka*/*/; do
    [ -f "$d/summary.json" ] && [ ! -f "$d/validation.json" ] || continue
    [ "${DRY_RUN:-0}" = 1 ] && break
    left=$((DEADLINE - ($(date +%s) - t_start) - 40))
    [ $left -gt 30 ] || { echo "[gpu_matrix] no time left to validate $d"; break; }
    JAX_PLATFORMS=cpu timeout -s INT -k 10 "$left" $PY -m mjx_robust.cli validate "$d" --backend cpu --samples "$VALIDATE_SAMPLES" \
      > "$WORK/validate_$(basename "$d").log" 2>&1 && echo "[gpu_matrix] validated $d" || echo "[gpu_matrix] validation of $d did not finish"
  done
  for f in "$WORK"/process_*.log "$WORK"/validate_*.log; do
    [ -f "$f" ] && { echo "[gpu_matrix] === $(basename "$f")"; cat "$f"; }
  done
  echo "[gpu_matrix] the plan after this call:"
  $PY scripts/campaign.py plan --runs "$RUNS" "${SEL[@]}"
  $PY scripts/campaign.py pack --runs "$RUNS" --out "$OUT" --max-files 6 || echo "[gpu_matrix] pack failed"
  echo "[gpu_matrix] done in $(($(date +%s) - t_start)) s"
  exit 0
fi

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
