"""``mjx-robust validate RUN --backend cpu`` for the suite scenes: the builder's MJX-versus-CPU-MuJoCo table.

The run's initial and repaired designs against the same fresh samples, on MJX and on CPU MuJoCo
(:func:`mjx_robust.mjx.validate_designs`; ``cpu_substeps`` MuJoCo steps per control step on the CPU).
"""

from __future__ import annotations

from mjx_robust.errors import ConfigError
from mjx_robust.mjx.cpu import validate_designs
from mjx_robust.systems.suite.setup import system_of

__all__ = ["validate"]


def validate(scenario, artifacts, backend: str, samples: int, seed: int) -> dict:
    if backend != "cpu":
        raise ConfigError(f"{scenario.name}: validation back end must be 'cpu' (MuJoCo's C library); got {backend!r}")
    designs = {"initial": artifacts.initial_design, "repaired": artifacts.design}
    return validate_designs(system_of(scenario.params), designs, samples, seed, substeps=int(scenario.params.cpu_substeps))
