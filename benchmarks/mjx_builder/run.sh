#!/usr/bin/env bash
# The builder's benchmark for one scene: run, stress-test, validate on CPU MuJoCo, estimate (mc).
# usage: benchmarks/mjx_builder/run.sh SCENARIO METHOD OUT_DIR SAMPLES [--set k=v ...]
set -euo pipefail
scenario=$1 method=$2 out=$3 samples=$4
shift 4
mjx-robust run "$scenario" --method "$method" --seed 0 --out "$out" --resume "$@"
mjx-robust stress-test "$out" --samples "$samples" --no-modes
mjx-robust validate "$out" --backend cpu --samples "$samples"
mjx-robust estimate "$out" --method mc --budget "$samples" --no-modes --no-record
