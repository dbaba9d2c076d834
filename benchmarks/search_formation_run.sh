#!/usr/bin/env bash
# Full-size runs behind benchmarks/search_formation.md (CPU here; the same commands run on a GPU).
# XLA_FLAGS: XLA CPU's YNNPACK reduce fusions deadlocked the formation rounds intermittently
# (5 of 8 tries here, jaxlib 0.10.2); with them disabled, 0 of 6.
set -euo pipefail
cd "$(dirname "$0")/.."
export RERUN_ANALYTICS=0 XLA_FLAGS="${XLA_FLAGS:---xla_cpu_experimental_ynn_fusion_type=}"
PY=${PY:-python}
stage=${1:-all}
if [[ $stage == all || $stage == stress ]]; then
  # question 1: stress tests of every method's final design (1e5 samples); seed 0 first, then the rest
  for seeds in 0 0,1,2,3; do
    $PY scripts/run_matrix.py search-6v10 --methods mala,rmh,gd,dr --seeds $seeds --stress-samples 100000
    $PY scripts/run_matrix.py formation-5 --methods mala,rmh,gd,dr --seeds $seeds --stress-samples 100000
  done
fi
if [[ $stage == all || $stage == curves ]]; then
  # question 2: convergence of MALA against RMH (no stress test needed)
  $PY scripts/run_matrix.py formation-10 --methods mala,rmh --seeds 0,1,2,3 --stress-samples 0
  $PY scripts/plot_curves.py formation-10 --methods mala,rmh --target "${FORMATION10_TARGET:-15}"
  $PY scripts/run_matrix.py search-12v20 --methods mala,rmh --seeds "${SEARCH12_SEEDS:-0,1,2,3}" --stress-samples 0
  $PY scripts/plot_curves.py search-12v20 --methods mala,rmh --target "${SEARCH12_TARGET:--9}"
fi
