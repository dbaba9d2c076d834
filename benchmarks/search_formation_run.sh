#!/usr/bin/env bash
# Full-size runs behind benchmarks/search_formation.md. Paper K, M, n, tau, n_q for every run.
#   bash benchmarks/search_formation_run.sh q1 "0"        # stress tables, seed 0 (what fitted on the shared CPU)
#   bash benchmarks/search_formation_run.sh q1 "0,1,2,3"  # the full 4-seed matrix (finished runs are skipped)
#   bash benchmarks/search_formation_run.sh q2f "0,1,2,3" # convergence curves, MALA vs RMH, formation-10
#   bash benchmarks/search_formation_run.sh q2s "0,1,2,3" # convergence curves, MALA vs RMH, search-12v20
# XLA_FLAGS: XLA CPU's YNNPACK reduce fusions deadlocked formation rounds intermittently here
# (jaxlib 0.10.2: 5 hangs in 8 tries; 0 in 6 with them off). Harmless on GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
export RERUN_ANALYTICS=0 XLA_FLAGS="${XLA_FLAGS:---xla_cpu_experimental_ynn_fusion_type=}"
PY=${PY:-python}
stage=${1:-q1}
seeds=${2:-0,1,2,3}
# search: the authors' launch-line arenas (6.4 x 4.0 for 6v10, their script's 12.8 x 4.0 for 12v20);
# in the paper's 3.2 x 2.0 arena with r = 0.5 the hiders cannot hide (test cost ~ -4.7 of -5 from round 1).
S6="--set width=6.4 --set height=4.0 --tag arena6.4x4"
S12="--set width=12.8 --set height=4.0 --tag arena12.8x4"
case $stage in
  q1)
    $PY scripts/run_matrix.py search-6v10 --methods mala,rmh,gd,dr --seeds "$seeds" --stress-samples 100000 $S6
    $PY scripts/run_matrix.py formation-5 --methods mala,rmh,gd,dr --seeds "$seeds" --stress-samples 100000
    ;;
  q2f)
    $PY scripts/run_matrix.py formation-10 --methods mala,rmh --seeds "$seeds" --stress-samples 0
    ;;
  q2s)
    $PY scripts/run_matrix.py search-12v20 --methods mala,rmh --seeds "$seeds" --stress-samples 0 $S12
    ;;
  paper-arena)  # the paper's default arena, for the record
    $PY scripts/run_matrix.py search-6v10 --methods mala,rmh,gd,dr --seeds "$seeds" --stress-samples 100000 --tag paperarena
    ;;
esac
