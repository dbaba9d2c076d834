#!/usr/bin/env bash
# GPU call for f16-gcas (at most ~8 min on one H100: every step has a timeout): full-size round times per method (the
# paper's n = 10, M = 5, 15 s flights), one seed's 4 methods in parallel processes on the
# one GPU (throughput when several runs share it), and a 10-round MALA run end to end.
# Everything lands in $OUT/f16_gpu.tar.gz (plus the two JSON files for a quick look).
#
#   carry: .whl    command: bash scripts/gpu_f16.sh
. scripts/gpu_env.sh || exit 1
mkdir -p /tmp/f16
T() { local s=$1; shift; echo "== $*"; timeout "$s" "$@" 2>&1 | grep -v "^WARNING"; }

# 1. one full-size round for MALA and RMH (compile time and steady round time; GD costs
#    what MALA does, DR about half)
for m in mala rmh; do
  T 90 python3 scripts/bench_round.py --scenario f16-gcas --mode both --sizes 10 --substeps 5 --repeats 2 \
    --set method=$m --json /tmp/f16/bench_round_gpu_f16_$m.json
done

# 2. four runs sharing the GPU (seed 0, every method, 5 rounds each), to see whether
#    concurrent processes add throughput on a latency-bound workload
t0=$(date +%s)
for m in mala rmh gd dr; do
  timeout 110 python3 -m mjx_robust.cli run f16-gcas --method $m --seed 0 --out /tmp/f16/par-$m --quiet --no-record \
    --set rounds=5 --set before_rounds=0 > /tmp/f16/par-$m.log 2>&1 &
done
wait
echo "== 4 parallel 5-round runs took $(( $(date +%s) - t0 )) s"
for m in mala rmh gd dr; do tail -n 2 /tmp/f16/par-$m.log; done

# 3. a 10-round MALA run end to end (rounds, before-repair prediction, stress test 1e5)
T 130 python3 -m mjx_robust.cli run f16-gcas --method mala --seed 0 --out /tmp/f16/mala10 --quiet --no-record \
  --set rounds=10 --set before_rounds=10
T 50 python3 -m mjx_robust.cli stress-test /tmp/f16/mala10 --samples 100000 --batch 100000

cp /tmp/f16/bench_round_gpu_f16_mala.json /tmp/f16/bench_round_gpu_f16_rmh.json "$OUT"/ 2>/dev/null
tar -czf "$OUT/f16_gpu.tar.gz" -C /tmp f16
ls -la "$OUT"
