"""The user's system: a differentiable cost of design and exogenous parameters, and priors.

The engine sees nothing else of a system. A scenario (or a user) builds a
:class:`Problem` by closure over whatever simulator it uses:

>>> problem = Problem(
...     cost=lambda x, y: jnp.sum((rollout(x, y) - goal) ** 2),   # J(S(x, y))
...     design_prior=priors.SmoothUniform(-1.0, 1.0, shape=(8,)),
...     failure_prior=priors.Normal(0.0, 1.0, shape=(3,)),
...     failure_level=2.0,                                       # J >= 2 is a failure
... )
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ProblemError
from mjx_robust.priors import Prior, check_prior

__all__ = ["Problem"]

PyTree = Any


@dataclasses.dataclass(frozen=True)
class Problem:
    """A design problem under uncertainty.

    Attributes:
      cost: ``J(S(x, y))``, a JAX function of one design ``x`` and one exogenous
        sample ``y`` (any PyTrees) returning a scalar. Higher is worse. It must be
        differentiable almost everywhere for the gradient-based methods (MALA, GD,
        DR); RMH needs only its values. It may return NaN or inf in invalid
        regions: those positions get log-density ``-inf`` and are never accepted.
      design_prior: prior over ``x`` (``sample(key)``, ``log_prob(x)``).
      failure_prior: prior over ``y``.
      failure_level: ``J >= failure_level`` counts as a failure in histories and
        stress tests (``None``: no failure rate is reported).
      name: for logs and results.
      cost_scale: the cost enters both posteriors multiplied by this factor (the
        paper's is 1).
    """

    cost: Callable[[PyTree, PyTree], jax.Array]
    design_prior: Prior
    failure_prior: Prior
    failure_level: float | None = None
    name: str = "problem"
    cost_scale: float = 1.0

    def __post_init__(self) -> None:
        if not callable(self.cost):
            raise ProblemError(f"Problem.cost must be callable (x, y) -> scalar, got {type(self.cost).__name__}")
        check_prior(self.design_prior, "design_prior")
        check_prior(self.failure_prior, "failure_prior")
        if self.failure_level is not None and not math.isfinite(float(self.failure_level)):
            raise ProblemError(f"failure_level must be finite or None, got {self.failure_level}")
        if not (math.isfinite(self.cost_scale) and self.cost_scale > 0):
            raise ProblemError(f"cost_scale must be finite and > 0, got {self.cost_scale}")

    # -- shapes -----------------------------------------------------------------
    def design_shape(self) -> PyTree:
        """ShapeDtypeStructs of one design (no computation)."""
        return jax.eval_shape(self.design_prior.sample, jax.random.key(0))

    def failure_shape(self) -> PyTree:
        return jax.eval_shape(self.failure_prior.sample, jax.random.key(0))

    def dims(self) -> tuple[int, int]:
        """(dim x, dim y): the number of scalars in one design and one failure."""

        def count(tree: PyTree) -> int:
            return int(sum(np.prod(leaf.shape, dtype=int) for leaf in jax.tree.leaves(tree)))

        return count(self.design_shape()), count(self.failure_shape())

    def check(self) -> None:
        """Trace the cost once on prior-shaped inputs and check that it returns a scalar."""
        x, y = self.design_shape(), self.failure_shape()
        try:
            out = jax.eval_shape(self.cost, x, y)
        except Exception as exc:  # pragma: no cover - message carries the cause
            raise ProblemError(f"{self.name}: cost(x, y) failed on prior-shaped inputs: {exc}") from exc
        if not (hasattr(out, "shape") and out.shape == ()):
            raise ProblemError(f"{self.name}: cost(x, y) must return a scalar, got {out}")
        if not jnp.issubdtype(out.dtype, jnp.floating):
            raise ProblemError(f"{self.name}: cost(x, y) must return a float, got dtype {out.dtype}")
