# Source on an offline CUDA machine (Python with a CUDA JAX, no network) before running
# mjx_robust from this checkout:
#
#   . scripts/gpu_env.sh [--wheels DIR] [--target DIR] [--python PY] [--quiet]
#
# 1. installs the wheels of DIR (default: .whl/ in this checkout, made by scripts/build_wheels.sh)
#    into the folder --target (default: $MJX_ROBUST_SITE, else ${TMPDIR:-/tmp}/mjx_robust_site),
#    without network or dependency resolution; skipped when that folder already holds exactly
#    these wheels; no wheel folder at all means "use what this Python has";
# 2. puts the target and this checkout first on PYTHONPATH (so `python3 -m mjx_robust.cli` and
#    the scripts run this checkout's code);
# 3. keeps the XLA:CPU flags of mjx_robust/xla_cpu.py that this jaxlib accepts, in
#    MJX_ROBUST_XLA_CPU_FLAGS (an XLA that does not know a flag aborts at start-up), and
#    appends the flags of $GPU_ENV_XLA_FLAGS that it accepts to XLA_FLAGS (e.g.
#    GPU_ENV_XLA_FLAGS=--xla_gpu_autotune_level=0 for shorter GPU compiles);
# 4. prints the GPU (nvidia-smi, if there is one), JAX's devices and the versions in use.
#
# It returns non-zero when the install or the import check fails.
# Also: RERUN_ANALYTICS=0, PYTHONUNBUFFERED=1, TF_CPP_MIN_LOG_LEVEL=2 and
# XLA_PYTHON_CLIENT_PREALLOCATE=false (several processes can share one GPU); variables already
# set are kept. `gpu_env_xla_ok FLAG...` (defined here) prints the flags this jaxlib accepts.

if [ -z "${BASH_VERSION:-}" ] || [ "${BASH_SOURCE[0]}" = "$0" ]; then
  echo "gpu_env.sh: source it from bash: . scripts/gpu_env.sh [--wheels DIR] [--target DIR] [--python PY] [--quiet]" >&2
  return 2 2>/dev/null || exit 2
fi

_gpu_env_probe() {  # PY FLAGS: does this jaxlib start with these XLA flags?
  XLA_FLAGS="$2" JAX_PLATFORMS=cpu "$1" -c "import jax.numpy as j; j.ones(2).sum().block_until_ready()" >/dev/null 2>&1
}

_gpu_env_prepend() {  # DIR: put DIR first on PYTHONPATH (once)
  case ":${PYTHONPATH:-}:" in
    *":$1:"*) ;;
    *) export PYTHONPATH="$1${PYTHONPATH:+:$PYTHONPATH}" ;;
  esac
}

gpu_env_xla_ok() {  # FLAG... -> the flags this jaxlib's XLA accepts, space-separated
  local py=${GPU_ENV_PYTHON:-python3} ok="" f
  [ $# -eq 0 ] && return 0
  if _gpu_env_probe "$py" "$*"; then echo "$*"; return 0; fi  # one process when all are known
  for f in "$@"; do
    if _gpu_env_probe "$py" "$f"; then ok="$ok $f"; else echo "[gpu_env] XLA flag not accepted by this jaxlib: $f" >&2; fi
  done
  echo "${ok# }"
}

_gpu_env_main() {
  local repo wheels target py quiet=0
  repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd) || return 1
  wheels=$repo/.whl
  target=${MJX_ROBUST_SITE:-${TMPDIR:-/tmp}/mjx_robust_site}
  py=${GPU_ENV_PYTHON:-python3}
  while [ $# -gt 0 ]; do
    case $1 in
      --wheels) wheels=$2; shift 2 ;;
      --target) target=$2; shift 2 ;;
      --python) py=$2; shift 2 ;;
      --quiet) quiet=1; shift ;;
      *) echo "gpu_env.sh: unknown argument $1 (allowed: --wheels DIR, --target DIR, --python PY, --quiet)" >&2; return 2 ;;
    esac
  done
  command -v "$py" >/dev/null || { echo "gpu_env.sh: no $py here (--python PY)" >&2; return 1; }
  GPU_ENV_PYTHON=$py

  local stamp list
  if compgen -G "$wheels/*.whl" >/dev/null; then
    list=$(cd "$wheels" && ls -l -- *.whl | awk '{print $5, $NF}')
    stamp=$target/.gpu_env_wheels
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$list" ]; then
      [ $quiet = 1 ] || echo "[gpu_env] $target already holds the $(echo "$list" | wc -l) wheels of $wheels"
    else
      mkdir -p "$target" || return 1
      "$py" -m pip install --quiet --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$target" "$wheels"/*.whl || return 1
      echo "$list" > "$stamp"
      [ $quiet = 1 ] || echo "[gpu_env] installed $(echo "$list" | wc -l) wheels from $wheels into $target"
    fi
    _gpu_env_prepend "$repo"
    _gpu_env_prepend "$target"
  else
    [ $quiet = 1 ] || echo "[gpu_env] no wheels in $wheels: using the packages this Python has"
    _gpu_env_prepend "$repo"
  fi
  export RERUN_ANALYTICS=${RERUN_ANALYTICS:-0} PYTHONUNBUFFERED=${PYTHONUNBUFFERED:-1} TF_CPP_MIN_LOG_LEVEL=${TF_CPP_MIN_LOG_LEVEL:-2}
  export XLA_PYTHON_CLIENT_PREALLOCATE=${XLA_PYTHON_CLIENT_PREALLOCATE:-false}

  local cpu_flags gpu_flags f
  cpu_flags=$("$py" -c "from mjx_robust.xla_cpu import CPU_XLA_FLAGS; print(CPU_XLA_FLAGS)") || return 1
  # shellcheck disable=SC2086
  MJX_ROBUST_XLA_CPU_FLAGS="$(gpu_env_xla_ok $cpu_flags)"
  export MJX_ROBUST_XLA_CPU_FLAGS
  if [ -n "${GPU_ENV_XLA_FLAGS:-}" ]; then
    # shellcheck disable=SC2086
    gpu_flags=$(gpu_env_xla_ok $GPU_ENV_XLA_FLAGS)
    for f in $gpu_flags; do  # a flag XLA_FLAGS sets already (sourced twice, or by the caller) is left as it is
      case " ${XLA_FLAGS:-} " in
        *" ${f%%=*}="* | *" $f "*) ;;
        *) export XLA_FLAGS="${XLA_FLAGS:+$XLA_FLAGS }$f" ;;
      esac
    done
  fi

  [ $quiet = 1 ] && return 0
  if command -v nvidia-smi >/dev/null; then
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  else
    echo "[gpu_env] no nvidia-smi here"
  fi
  "$py" - <<'PY' || return 1
import sys
import jax
import mujoco
from mjx_robust.assets import import_mjx

import_mjx()
devices = jax.devices()
print(f"[gpu_env] python {sys.version.split()[0]}, jax {jax.__version__} on {devices[0].platform}: {len(devices)} x {devices[0].device_kind}, mujoco {mujoco.__version__}")
if devices[0].platform != "gpu":
    print("[gpu_env] JAX sees no GPU here: runs will use the CPU", file=sys.stderr)
PY
  echo "[gpu_env] PYTHONPATH=$PYTHONPATH"
  echo "[gpu_env] MJX_ROBUST_XLA_CPU_FLAGS=$MJX_ROBUST_XLA_CPU_FLAGS XLA_FLAGS=${XLA_FLAGS:-}"
}

_gpu_env_main "$@"
