#!/usr/bin/env bash
# One GPU call for everything that needs the GPU (about 9 minutes on one H100/H200):
#   1. push-franka (scripts/gpu_push.sh, <= PUSH_S = 290 s): full paper-size runs (K=10, M=10,
#      n=10, --no-record) of mala and dr, then batched MJX throughput (bench_push.py, 1..4096);
#   2. the engine's round time against the population size (toy, 10..10,000 chains);
#   3. the one-GPU half of the multi-GPU issue: 1e6-sample stress tests of search-12v20 and grid-57.
# Everything lands in $OUT (run folders tarred). Validate the push runs on CPU afterwards:
#   mjx-robust validate RUN --backend cpu --samples 1000 ; mjx-robust record RUN
#
#   run(command="bash scripts/gpu_all.sh", carry=[".whl"])
. scripts/gpu_env.sh || exit 1
T0=$(date +%s); TOTAL_S=${TOTAL_S:-540}
left() { echo $(( TOTAL_S - ($(date +%s) - T0) )); }
say() { echo "[gpu_all $(( $(date +%s) - T0 )) s] $*"; }
CLI="python3 -m mjx_robust.cli"
R=/tmp/runs; mkdir -p $R

say "push-franka (scripts/gpu_push.sh, at most ${PUSH_S:-290} s)"
PUSH_S=${PUSH_S:-290} PUSH_RUNS=$R bash scripts/gpu_push.sh || say "gpu_push stopped ($?)"

if [ "$(left)" -gt 100 ]; then
  say "bench_round toy"
  timeout $(( $(left) - 40 )) python3 scripts/bench_round.py --sizes 10,100,1000,10000 --json $OUT/bench_round_gpu_toy-gaussian_both.json || say "bench_round stopped ($?)"
fi
for sc in grid-57 search-12v20; do
  if [ "$(left)" -lt 90 ]; then say "skip stress $sc"; continue; fi
  say "stress 1e6 $sc"
  timeout 60 $CLI run $sc --seed 0 --out $R/$sc --quiet --no-record --set rounds=1 --set quench_rounds=0 --set before_rounds=0 --set substeps=1 \
    && timeout $(( $(left) - 20 )) $CLI stress-test $R/$sc --samples 1000000 --batch 100000 && cp $R/$sc/stress_test.json $OUT/stress_1e6_gpu_$sc.json
done
tar czf $OUT/gpu_runs.tar.gz -C /tmp runs && say "wrote gpu_runs.tar.gz"
ls -la $OUT
