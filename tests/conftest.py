"""Shared test settings: CPU only, no rerun analytics, quiet logs."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
# XLA CPU work-arounds for jaxlib 0.10.x (slow fusion emitters, two hangs): mjx_robust/xla_cpu.py
from mjx_robust import xla_cpu  # noqa: E402  (imports no JAX backend)

xla_cpu.apply()
