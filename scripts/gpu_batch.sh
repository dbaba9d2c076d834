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
# The GPU machine's jaxlib may not know every XLA:CPU flag of mjx_robust/xla_cpu.py (an unknown
# flag aborts XLA): keep those it accepts.
ok=""
for f in $(python3 -c "from mjx_robust.xla_cpu import CPU_XLA_FLAGS; print(CPU_XLA_FLAGS)"); do
  XLA_FLAGS="$f" JAX_PLATFORMS=cpu python3 -c "import jax.numpy as j; j.ones(2).sum().block_until_ready()" >/dev/null 2>&1 && ok="$ok $f" || echo "[gpu_batch] XLA flag not accepted here: $f"
done
export MJX_ROBUST_XLA_CPU_FLAGS="$ok"
mkdir -p /tmp/runs
[ -f .carry/runs.tar.gz ] && tar xzf .carry/runs.tar.gz -C /tmp && echo "[gpu_batch] resumed $(ls -d /tmp/runs/*/*/ | wc -l) run folders"
python3 scripts/device_batch.py --runs /tmp/runs "$@" 2>&1 | tee $OUT/batch.log
cp /tmp/runs/_batch.json $OUT/ 2>/dev/null
tar czf $OUT/runs.tar.gz -C /tmp runs && ls -la $OUT
