#!/usr/bin/env bash
# One device-tool call: many runs at once on the GPU machine (16 CPU cores + 1 GPU), resumable
# across calls. Arguments go to scripts/device_batch.py (job specs, lanes, deadline).
#
#   run(command="bash scripts/gpu_batch.sh --deadline-s 480 --cpu 'search-6v10:mala,rmh:1,2' ...",
#       carry=[".whl", ".carry"])
#
# Unpacks .carry/runs.tar.gz (run folders of an earlier call) into /tmp/runs first, so stopped
# runs resume and finished ones are skipped; at the end tars /tmp/runs into $OUT/runs.tar.gz
# (bring it back into .carry/ for the next call, and into runs/ for run_matrix.py / plot_curves.py).
if [ -z "${SKIP_GPU_ENV:-}" ]; then . scripts/gpu_env.sh || exit 1; fi  # SKIP_GPU_ENV=1: test it here
mkdir -p /tmp/runs
[ -f .carry/runs.tar.gz ] && tar xzf .carry/runs.tar.gz -C /tmp && echo "[gpu_batch] resumed $(ls -d /tmp/runs/*/*/ | wc -l) run folders"
python3 scripts/device_batch.py --runs /tmp/runs "$@" 2>&1 | tee $OUT/batch.log
cp /tmp/runs/_batch.json $OUT/ 2>/dev/null
tar czf $OUT/runs.tar.gz -C /tmp runs && ls -la $OUT
