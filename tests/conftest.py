"""Shared test settings: CPU only, no rerun analytics, quiet logs."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
# XLA CPU work-arounds for jaxlib 0.10.x (slow fusion emitters, two hangs): mjx_robust/xla_cpu.py
from mjx_robust import xla_cpu  # noqa: E402  (imports no JAX backend)

xla_cpu.apply()


# --- one small finished run of toy-gaussian, shared by the run-folder tests (copy it before changing it) ---
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

#: the run's command line after ``run`` (without --out); tiny sizes: the whole run costs about a second
TINY_RUN = [
    "toy-gaussian",
    "--seed",
    "2",
    "--quiet",
    *("--set rounds=4 --set substeps=2 --set n_designs=4 --set n_failures=4 --set test_samples=8 --set before_rounds=1".split()),
]


@pytest.fixture(scope="session")
def finished_run(tmp_path_factory) -> Path:
    """A finished tiny toy-gaussian run with its recording and a 64-sample stress test (read-only by
    convention: ``shutil.copytree`` it before changing anything)."""
    from mjx_robust.cli import main

    out = tmp_path_factory.mktemp("shared") / "finished"
    assert main(["run", *TINY_RUN, "--out", str(out)]) == 0
    assert main(["stress-test", str(out), "--samples", "64"]) == 0
    return out
