"""mjx_robust: predict how an autonomous system is likely to fail, and repair its design.

Sampling-based failure prediction and repair (Dawson & Fan, CoRL 2023) on
differentiable simulators written in JAX or MuJoCo MJX.

>>> import jax, mjx_robust
>>> scenario = mjx_robust.scenarios.load("toy-gaussian", rounds=5)
>>> result = mjx_robust.predict_and_repair(scenario.problem, jax.random.key(0), scenario.config)
"""

from mjx_robust import priors, samplers
from mjx_robust.config import METHODS, RunConfig
from mjx_robust.engine import Engine, RunResult, predict_and_repair, predict_failures, repair_design
from mjx_robust.errors import (
    ConfigError,
    MjxRobustError,
    ProblemError,
    RunDirError,
    ScenarioError,
)
from mjx_robust.problem import Problem
from mjx_robust.stress import stress_test

__version__ = "0.1.0"

from mjx_robust import scenarios  # noqa: E402  (after the core it builds on)

__all__ = [
    "Problem",
    "RunConfig",
    "RunResult",
    "Engine",
    "METHODS",
    "predict_and_repair",
    "predict_failures",
    "repair_design",
    "stress_test",
    "priors",
    "samplers",
    "scenarios",
    "MjxRobustError",
    "ConfigError",
    "ProblemError",
    "RunDirError",
    "ScenarioError",
    "__version__",
]
