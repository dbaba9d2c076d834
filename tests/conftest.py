"""Shared test settings: CPU only, no rerun analytics, quiet logs."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
# XLA CPU's YNNPACK reduce fusions deadlocked formation rounds intermittently with
# jaxlib 0.10.2 (5 of 8 tries; 0 of 6 with them off); see mjx_robust.cli.XLA_CPU_WORKAROUND.
from mjx_robust.cli import XLA_CPU_WORKAROUND  # noqa: E402  (imports no JAX backend)

if XLA_CPU_WORKAROUND.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + XLA_CPU_WORKAROUND).strip()
