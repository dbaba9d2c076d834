"""Shared test settings: CPU only, no rerun analytics, quiet logs."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
