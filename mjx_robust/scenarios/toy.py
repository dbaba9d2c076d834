"""``toy-gaussian``: a problem whose posteriors are Gaussian in closed form.

Design ``x ~ N(mu_x, I_d)``, failure ``y ~ N(0, I_d)``, cost ``J = a ||y - x||^2`` with
``0 < a < 1/2``. Then

* failure posterior ``p(y | x) ∝ exp(-|y|^2/2 + a|y - x|^2)`` is
  ``N(-2a x / (1 - 2a), I / (1 - 2a))``;
* repair posterior ``p(x | y_1..n) ∝ exp(-|x - mu_x|^2/2 - a mean_i |y_i - x|^2)`` is
  ``N((mu_x + 2a ybar) / (1 + 2a), I / (1 + 2a))``.

Tests compare the samplers' output with these.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np

from mjx_robust import priors
from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem
from mjx_robust.scenarios.base import ScenarioSpec

__all__ = ["SCENARIOS", "make_problem", "failure_posterior", "repair_posterior"]


def make_problem(params: Mapping[str, Any]) -> Problem:
    dim, a, mu = int(params["dim"]), float(params["a"]), float(params["design_mean"])
    if dim < 1:
        raise ConfigError(f"toy-gaussian: dim must be >= 1; got {dim}")
    if not 0 < a < 0.5:
        raise ConfigError(f"toy-gaussian: a must be in (0, 1/2) for a proper failure posterior; got {a}")

    def cost(x, y):
        return a * jnp.sum((y - x) ** 2)

    return Problem(
        cost=cost,
        design_prior=priors.Normal(mu, 1.0, shape=(dim,)),
        failure_prior=priors.Normal(0.0, 1.0, shape=(dim,)),
        failure_level=float(params["failure_level"]),
        name="toy-gaussian",
    )


def failure_posterior(x: np.ndarray, a: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of p(y | x)."""
    x = np.asarray(x, dtype=float)
    return -2 * a * x / (1 - 2 * a), np.eye(x.size) / (1 - 2 * a)


def repair_posterior(ys: np.ndarray, a: float, design_mean: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of p(x | y_1..n)."""
    ys = np.asarray(ys, dtype=float)
    d = ys.shape[1]
    return (design_mean + 2 * a * ys.mean(0)) / (1 + 2 * a), np.eye(d) / (1 + 2 * a)


SCENARIOS = [
    ScenarioSpec(
        name="toy-gaussian",
        description="closed-form Gaussian posteriors: y ~ N(0, I), J = a |y - x|^2 (for tests and the quick start)",
        params={"dim": 2, "a": 0.25, "design_mean": 0.0, "failure_level": 2.0},
        run={
            "rounds": 20,
            "substeps": 10,
            "n_designs": 10,
            "n_failures": 10,
            "step_size_design": 0.05,
            "step_size_failure": 0.05,
            "quench_rounds": 0,
        },
        make_problem=make_problem,
        smoke={"rounds": 3, "substeps": 3, "n_designs": 4, "n_failures": 4, "test_samples": 16},
    )
]
