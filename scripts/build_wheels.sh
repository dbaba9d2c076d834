#!/usr/bin/env bash
# Build the wheel bundle for an offline CUDA machine (here, from PyPI): every runtime dependency
# of mjx_robust that the target Python lacks, for CPython 3.12 on manylinux x86_64 by default.
#   scripts/build_wheels.sh [--python 3.12] [--out .whl] [--base image|jax|FILE] [--slim all|dm-control|none] [--check]
# Options and what goes in: scripts/build_wheels.py's docstring (--help). Carry --out to the machine
# and source scripts/gpu_env.sh there.
set -euo pipefail
exec "${PYTHON:-python3}" "$(dirname "$0")/build_wheels.py" "$@"
