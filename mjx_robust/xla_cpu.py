"""XLA flags for the CPU back end (jaxlib 0.10.x), applied by the CLI and the tests.

* ``--xla_cpu_use_fusion_emitters=false``: XLA's new CPU fusion emitters turn MJX's
  kinematics into far slower code;
* ``--xla_cpu_experimental_ynn_fusion_type=``: YNNPACK reduce fusions deadlocked formation
  rounds intermittently (cf. jax-ml/jax#39257);
* ``--xla_cpu_multi_thread_eigen=false``: a precaution against a second CPU hang seen in
  batched gradient episodes of the push scene (two pool threads waiting on each other in
  batched LAPACK solves).

What was measured, and on which machine: benchmarks/speed/README.md, "XLA:CPU flags".

They only touch the CPU back end; GPUs are unaffected. Flags must be in ``XLA_FLAGS``
before JAX creates its CPU client, so :func:`apply` is called first thing by
``mjx-robust`` (and by ``tests/conftest.py``); library users running on CPU can call it
before their first JAX computation. It never overrides a flag already set.

``MJX_ROBUST_XLA_CPU_FLAGS``, when set (even to an empty string), replaces the list: a
jaxlib whose XLA does not know one of these flags aborts at start-up, so a different
jaxlib (e.g. the GPU machine's) can be given the subset it accepts.
"""

from __future__ import annotations

import os

__all__ = ["CPU_XLA_FLAGS", "cpu_xla_flags", "apply"]

CPU_XLA_FLAGS = "--xla_cpu_use_fusion_emitters=false --xla_cpu_experimental_ynn_fusion_type= --xla_cpu_multi_thread_eigen=false"


def cpu_xla_flags(existing: str | None = None) -> str:
    """``existing`` XLA flags plus those of :data:`CPU_XLA_FLAGS` that it does not set itself."""
    existing = (existing or "").strip()
    wanted = os.environ.get("MJX_ROBUST_XLA_CPU_FLAGS", CPU_XLA_FLAGS)
    extra = [f for f in wanted.split() if f.split("=")[0] not in existing]
    return " ".join([existing, *extra]).strip()


def apply() -> None:
    """Add the flags to ``os.environ['XLA_FLAGS']`` (no effect once JAX's CPU client exists)."""
    os.environ["XLA_FLAGS"] = cpu_xla_flags(os.environ.get("XLA_FLAGS"))
