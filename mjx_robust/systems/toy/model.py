"""A problem whose posteriors are Gaussian in closed form (tests, examples, the quick checks).

Design ``x ~ N(mu_x, I_d)``, failure ``y ~ N(0, I_d)``, cost ``J = a ||y - x||^2`` with
``0 < a < 1/2``. Then

* failure posterior ``p(y | x) ∝ exp(-|y|^2/2 + a|y - x|^2)`` is
  ``N(-2a x / (1 - 2a), I / (1 - 2a))``;
* repair posterior ``p(x | y_1..n) ∝ exp(-|x - mu_x|^2/2 - a mean_i |y_i - x|^2)`` is
  ``N((mu_x + 2a ybar) / (1 + 2a), I / (1 + 2a))``.

Tests compare the samplers' output with these.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from mjx_robust import priors
from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem

__all__ = ["ToyParams", "make_problem", "failure_posterior", "repair_posterior"]


@dataclasses.dataclass(frozen=True)
class ToyParams:
    """Parameters of ``toy-gaussian`` (the defaults are the scenario's)."""

    dim: int = 2  # dimension of x and y
    a: float = 0.25  # cost weight, in (0, 1/2) for a proper failure posterior
    design_mean: float = 0.0  # mu_x
    failure_level: float = 2.0  # J >= this is a failure

    def __post_init__(self) -> None:
        if self.dim < 1:
            raise ConfigError(f"toy-gaussian: dim must be >= 1; got {self.dim}")
        if not 0 < self.a < 0.5:
            raise ConfigError(f"toy-gaussian: a must be in (0, 1/2) for a proper failure posterior; got {self.a}")


def make_problem(params: ToyParams) -> Problem:
    a = float(params.a)

    def cost(x, y):
        return a * jnp.sum((y - x) ** 2)

    return Problem(
        cost=cost,
        design_prior=priors.Normal(params.design_mean, 1.0, shape=(params.dim,)),
        failure_prior=priors.Normal(0.0, 1.0, shape=(params.dim,)),
        failure_level=float(params.failure_level),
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
