#!/usr/bin/env bash
# The initial and the repaired design of every builder scene at its registered defaults, on 1e4 fresh
# samples (stress test: both designs on the same samples, 95 % intervals), the MJX / CPU MuJoCo agreement
# on 1e4 and the mc estimate: too large for the 2-core CPU VM (an engine round with forward-mode
# gradients took minutes there), meant for a CUDA machine.
# usage: benchmarks/mjx_builder/gpu_defaults.sh [OUT_ROOT]     (default runs/mjx_builder)
#        then: python benchmarks/mjx_builder/summarize.py OUT_ROOT/*
set -euo pipefail
root=${1:-runs/mjx_builder}
here=$(dirname "$0")
for scenario in cartpole-lqr walker-stand finger-turn push-box; do
  "$here/run.sh" "$scenario" mala "$root/$scenario" 10000
done
