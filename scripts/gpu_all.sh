#!/usr/bin/env bash
# One GPU call for everything that needs the GPU (about 9 minutes on one H100/H200):
#   1. push-franka: batched MJX throughput (bench_push.py), then full paper-size runs
#      (K=10, M=10, n=10) of mala and dr (then rmh if time is left);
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

say "push bench"
timeout 170 python3 scripts/bench_push.py --sizes 1,16,256,4096 --repeats 3 --cpu-episodes 10 --budget-s 110 --out $OUT \
  || say "bench_push stopped ($?)"

run_push() {  # method, seconds it needs at least
  if [ "$(left)" -lt "$2" ]; then say "skip push $1: $(left) s left"; return; fi
  say "push $1 ($(left) s left)"
  timeout $(( $(left) - 60 )) $CLI run push-franka --method $1 --seed 0 --out $R/push-franka/$1-s0 --quiet --no-record \
    || say "push $1 stopped ($?)"
  [ -f $R/push-franka/$1-s0/summary.json ] && python3 -c "import json; s=json.load(open('$R/push-franka/$1-s0/summary.json')); print(s['method'], s['final'], round(s['wall_time_s'],1), 's', s['device']['kind'])"
}
run_push mala 260
run_push dr 150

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
run_push rmh 200
tar czf $OUT/gpu_runs.tar.gz -C /tmp runs && say "wrote gpu_runs.tar.gz"
ls -la $OUT
