#!/usr/bin/env bash
# benchmarks/REPORT.md and its figures from the run folders of the paper's matrix, in one call of
# `mjx-robust report`: the claims tables (one per settings variant), the missing runs of each
# variant with their reasons from benchmarks/claims/missing.json, and per matrix its curves and
# stress-test histograms in benchmarks/claims/. The run folders: the paper-settings runs of
# benchmarks/paper/runs.tar.gz and the default-settings runs of benchmarks/claims/runs.tar.gz.
#
#   scripts/paper_report.sh                              # unpacks both archives into runs/ if absent
#   RUNS="runs/paper runs/claims more/runs" scripts/paper_report.sh   # other run folders (SCENARIO/METHOD-sSEED below each)
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-runs/paper runs/claims}
for archive in paper claims; do
  if [ ! -d "runs/$archive" ] && [[ " $RUNS " == *" runs/$archive "* ]]; then
    mkdir -p runs
    tar -xzf "benchmarks/$archive/runs.tar.gz" -C runs
  fi
done
# shellcheck disable=SC2086  # RUNS is a list of folders
${CLI:-mjx-robust} report $RUNS --claims --expect paper --missing benchmarks/claims/missing.json --plots benchmarks/claims \
  --title "The paper's experiments: every scenario, four methods, four seeds" --out benchmarks/REPORT.md
