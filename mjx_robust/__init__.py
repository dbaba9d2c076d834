"""mjx_robust: predict how an autonomous system is likely to fail, and repair its design.

Sampling-based failure prediction and repair (Dawson & Fan, CoRL 2023) on
differentiable simulators written in JAX or MuJoCo MJX.

>>> import jax, mjx_robust
>>> scenario = mjx_robust.scenarios.load("toy-gaussian", rounds=5)
>>> result = mjx_robust.predict_and_repair(scenario.problem, jax.random.key(0), scenario.config)

The names below are imported on first use (PEP 562), so that ``import mjx_robust`` and
``mjx-robust list`` stay quick and import neither JAX's back ends nor MuJoCo.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: public name -> (module, attribute or None for the module itself)
_EXPORTS: dict[str, tuple[str, str | None]] = {
    "Problem": ("mjx_robust.problem", "Problem"),
    "RunConfig": ("mjx_robust.config", "RunConfig"),
    "METHODS": ("mjx_robust.config", "METHODS"),
    "RunResult": ("mjx_robust.engine", "RunResult"),
    "Engine": ("mjx_robust.engine", "Engine"),
    "predict_and_repair": ("mjx_robust.engine", "predict_and_repair"),
    "predict_failures": ("mjx_robust.engine", "predict_failures"),
    "repair_design": ("mjx_robust.engine", "repair_design"),
    "stress_test": ("mjx_robust.stress", "stress_test"),
    "ScenarioSpec": ("mjx_robust.scenarios", "ScenarioSpec"),
    "register": ("mjx_robust.scenarios", "register"),
    "MjxRobustError": ("mjx_robust.errors", "MjxRobustError"),
    "ConfigError": ("mjx_robust.errors", "ConfigError"),
    "ProblemError": ("mjx_robust.errors", "ProblemError"),
    "RunDirError": ("mjx_robust.errors", "RunDirError"),
    "ScenarioError": ("mjx_robust.errors", "ScenarioError"),
    "priors": ("mjx_robust.priors", None),
    "samplers": ("mjx_robust.samplers", None),
    "scenarios": ("mjx_robust.scenarios", None),
    "experiments": ("mjx_robust.experiments", None),
    "runfolder": ("mjx_robust.runfolder", None),
}

__all__ = [*_EXPORTS, "__version__"]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'mjx_robust' has no attribute {name!r}")
    module_name, attr = _EXPORTS[name]
    module = importlib.import_module(module_name)
    value = module if attr is None else getattr(module, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
