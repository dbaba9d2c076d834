#!/usr/bin/env bash
# benchmarks/REPORT.md and its figures from the run folders of the paper's matrix, in one call of
# `mjx-robust report` (the claims table, the missing runs with their reasons from
# benchmarks/paper/missing.json, and per matrix its curves and stress-test histograms in benchmarks/paper/):
#
#   scripts/paper_report.sh                  # unpacks benchmarks/paper/runs.tar.gz into runs/paper if absent
#   RUNS=some/runs scripts/paper_report.sh   # other run folders (SCENARIO/METHOD-sSEED below RUNS)
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-runs/paper}
if [ ! -d "$RUNS" ]; then
  mkdir -p "$(dirname "$RUNS")"
  tar -xzf benchmarks/paper/runs.tar.gz -C "$(dirname "$RUNS")"
fi
${CLI:-mjx-robust} report "$RUNS" --claims --expect paper --missing benchmarks/paper/missing.json --plots benchmarks/paper \
  --title "The paper's experiments: every scenario, four methods, four seeds" --out benchmarks/REPORT.md
