#!/usr/bin/env bash
# benchmarks/REPORT.md and its figures from the run folders of the paper's matrix (issue 18):
#
#   scripts/paper_report.sh            # unpacks benchmarks/paper/runs.tar.gz into runs/paper if absent
#   RUNS=some/runs scripts/paper_report.sh   # other run folders (SCENARIO/METHOD-sSEED below RUNS)
#
# Per scenario: curves (best design's test cost per round, mean and band over seeds, per method)
# and stress-test histograms (before/after repair) as PNG in benchmarks/paper/; then
# `mjx-robust report` with the claims table and the missing runs (reasons: benchmarks/paper/missing.json).
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-runs/paper}
if [ ! -d "$RUNS" ]; then
  mkdir -p "$(dirname "$RUNS")"
  tar -xzf benchmarks/paper/runs.tar.gz -C "$(dirname "$RUNS")"
fi
CLI=${CLI:-mjx-robust}
figs=()
for d in "$RUNS"/*/; do
  s=$(basename "$d")
  ls "$d"/*/summary.json > /dev/null 2>&1 || continue
  figs+=(--figure "$s:curves=paper/${s}_curves.png")
  if ls "$d"/*/stress_test.json > /dev/null 2>&1; then  # histograms where the runs have stress tests
    $CLI plot "$d" --out "benchmarks/paper/${s}_curves.png" --histograms "benchmarks/paper/${s}_histograms.png"
    figs+=(--figure "$s:histograms=paper/${s}_histograms.png")
  else
    rm -f "benchmarks/paper/${s}_histograms.png"
    $CLI plot "$d" --out "benchmarks/paper/${s}_curves.png"
  fi
done
$CLI report "$RUNS" --claims --expect paper --missing benchmarks/paper/missing.json \
  --title "The paper's experiments: every scenario, four methods, four seeds (issue 18)" "${figs[@]}" --out benchmarks/REPORT.md
