#!/usr/bin/env bash
# GPU call 1: engine round scaling (toy and search-6v10), a full-size search round time,
# and the one-GPU half of the multi-GPU issue (1e6-sample stress tests). Results -> $OUT.
. scripts/gpu_env.sh || exit 1
mkdir -p /tmp/runs
T() { local s=$1; shift; echo "== $*"; timeout $s "$@" 2>&1 | grep -v "^WARNING" ; }
T 150 python3 scripts/bench_round.py --sizes 10,100,1000,10000 --json $OUT/bench_round_gpu_toy_both.json
T 170 python3 scripts/bench_round.py --scenario search-6v10 --mode failures --sizes 10,100,1000,10000 --substeps 10 --repeats 2 --max-seconds 40 --json $OUT/bench_round_gpu_search6v10_failures.json
for sc in search-12v20 grid-57; do
  T 120 python3 -m mjx_robust.cli run $sc --seed 0 --out /tmp/runs/$sc --quiet --no-record --set rounds=2 --set quench_rounds=0 --set before_rounds=0
  T 120 python3 -m mjx_robust.cli stress-test /tmp/runs/$sc --samples 1000000 --batch 100000
  cp /tmp/runs/$sc/stress_test.json $OUT/stress_1e6_gpu_$sc.json 2>/dev/null
  cp /tmp/runs/$sc/summary.json $OUT/summary_short_gpu_$sc.json 2>/dev/null
done
