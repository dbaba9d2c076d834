"""The user's system: a differentiable cost of design and exogenous parameters, and priors.

The engine sees nothing else of a system. A scenario (or a user) builds a
:class:`Problem` by closure over whatever simulator it uses:

>>> problem = Problem(
...     cost=lambda x, y: jnp.sum((rollout(x, y) - goal) ** 2),   # J(S(x, y))
...     design_prior=priors.SmoothUniform(-1.0, 1.0, shape=(8,)),
...     failure_prior=priors.Normal(0.0, 1.0, shape=(3,)),
...     failure_level=2.0,                                       # J >= 2 is a failure
... )

A failure is ``J >= failure_level`` unless the problem states its own: with
``has_aux=True`` the cost returns ``(J, outputs)`` (any PyTree of simulation outputs)
and ``failure_fn(J, outputs)`` decides, e.g. "some hider's closest approach exceeds
the sensing range". It returns a *margin* (a float; failure iff ``>= 0``, so
estimators can climb towards it) or a boolean. A non-finite cost is always a failure.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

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
        sample ``y`` (any PyTrees) returning a scalar (or ``(scalar, outputs)`` with
        ``has_aux=True``). Higher is worse. It must be
        differentiable almost everywhere for the gradient-based methods (MALA, GD,
        DR); RMH needs only its values. It may return NaN or inf in invalid
        regions: those positions get log-density ``-inf`` and are never accepted.
      design_prior: prior over ``x`` (``sample(key)``, ``log_prob(x)``).
      failure_prior: prior over ``y``.
      failure_level: ``J >= failure_level`` counts as a failure in histories,
        stress tests and estimators (``None`` and no ``failure_fn``: no failure rate
        is reported).
      failure_fn: optional ``(J, outputs) -> margin`` replacing ``J >= failure_level``
        (``outputs`` is ``None`` unless ``has_aux``): a float margin, failure iff
        ``>= 0`` (e.g. the largest closest approach minus the sensing range), or a
        boolean (True = failure). The level, if also given, stays the cost scale on
        which tables read the failure.
      has_aux: ``cost`` returns ``(J, outputs)``; the samplers use ``J`` only.
      name: for logs and results.
      cost_scale: the cost enters both posteriors multiplied by this factor (the
        paper's is 1).
      surrogate_fn: optional ``(J, outputs) -> margin``, a *differentiable* stand-in for
        the failure margin (failure roughly iff ``>= 0``) that the robust repair objective
        pushes below zero. Only needed where the margin itself carries no gradient (e.g.
        an exact minimum computed without gradients, or a boolean predicate); by default
        the margin is used.
    """

    cost: Callable[[PyTree, PyTree], jax.Array]
    design_prior: Prior
    failure_prior: Prior
    failure_level: float | None = None
    name: str = "problem"
    cost_scale: float = 1.0
    failure_fn: Callable[[jax.Array, PyTree], jax.Array] | None = None
    has_aux: bool = False
    surrogate_fn: Callable[[jax.Array, PyTree], jax.Array] | None = None

    def __post_init__(self) -> None:
        if not callable(self.cost):
            raise ProblemError(f"Problem.cost must be callable (x, y) -> scalar, got {type(self.cost).__name__}")
        check_prior(self.design_prior, "design_prior")
        check_prior(self.failure_prior, "failure_prior")
        if self.failure_level is not None and not math.isfinite(float(self.failure_level)):
            raise ProblemError(f"failure_level must be finite or None, got {self.failure_level}")
        if not (math.isfinite(self.cost_scale) and self.cost_scale > 0):
            raise ProblemError(f"cost_scale must be finite and > 0, got {self.cost_scale}")
        if self.surrogate_fn is not None and not callable(self.surrogate_fn):
            raise ProblemError(f"Problem.surrogate_fn must be callable (J, outputs) -> margin, got {type(self.surrogate_fn).__name__}")
        if self.failure_fn is not None and not callable(self.failure_fn):
            raise ProblemError(f"Problem.failure_fn must be callable (J, outputs) -> bool, got {type(self.failure_fn).__name__}")

    # -- evaluation ---------------------------------------------------------------
    def value(self, x: PyTree, y: PyTree) -> jax.Array:
        """``J(x, y)`` alone (the samplers' view; outputs, if any, are dropped)."""
        out = self.cost(x, y)
        return out[0] if self.has_aux else out

    @property
    def defines_failure(self) -> bool:
        """Whether a failure is defined (a level or a predicate)."""
        return self.failure_fn is not None or self.failure_level is not None

    def margin(self, cost: jax.Array, outputs: PyTree = None) -> jax.Array:
        """The failure margin of an evaluated pair: failure iff ``>= 0`` (float32).

        ``J - failure_level`` by default; ``failure_fn``'s value when it returns a float;
        +1 / -1 for a boolean ``failure_fn``; NaN when no failure is defined. A
        non-finite cost has margin +inf.
        """
        if self.failure_fn is not None:
            m = jnp.asarray(self.failure_fn(cost, outputs))
            m = jnp.where(m, 1.0, -1.0) if m.dtype == jnp.bool_ else m
        elif self.failure_level is not None:
            m = cost - self.failure_level
        else:
            m = jnp.full(jnp.shape(cost), jnp.nan)
        m = jnp.asarray(m, jnp.float32)
        return jnp.where(jnp.isfinite(cost), m, jnp.inf)

    def failed(self, cost: jax.Array, outputs: PyTree = None) -> jax.Array:
        """The failure predicate on an evaluated cost (non-finite costs always fail)."""
        if not self.defines_failure:
            return ~jnp.isfinite(cost)
        return self.margin(cost, outputs) >= 0

    def evaluate(self, x: PyTree, y: PyTree) -> tuple[jax.Array, jax.Array]:
        """``(J, failed)`` for one pair, simulating once."""
        out = self.cost(x, y)
        cost, outputs = (out[0], out[1]) if self.has_aux else (out, None)
        return cost, self.failed(cost, outputs)

    def repair_terms(self, x: PyTree, y: PyTree) -> tuple[jax.Array, jax.Array]:
        """``(J, soft margin)`` for one pair, simulating once: the terms of the robust repair
        objective. The soft margin is ``surrogate_fn``'s value, else :meth:`margin` (NaN when
        no failure is defined; +inf where the cost is not finite)."""
        cost, m, _ = self.evaluate_terms(x, y)
        return cost, m

    def evaluate_terms(self, x: PyTree, y: PyTree) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(J, soft margin, failed)`` for one pair, simulating once (:meth:`repair_terms` and
        :meth:`evaluate` together)."""
        out = self.cost(x, y)
        cost, outputs = (out[0], out[1]) if self.has_aux else (out, None)
        if self.surrogate_fn is not None:
            m = jnp.asarray(self.surrogate_fn(cost, outputs), jnp.float32)
            m = jnp.where(jnp.isfinite(cost), m, jnp.inf)
        else:
            m = self.margin(cost, outputs)
        return cost, m, self.failed(cost, outputs)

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
            out = jax.eval_shape(self.value, x, y)
        except Exception as exc:  # pragma: no cover - message carries the cause
            raise ProblemError(f"{self.name}: cost(x, y) failed on prior-shaped inputs: {exc}") from exc
        if not (hasattr(out, "shape") and out.shape == ()):
            raise ProblemError(f"{self.name}: cost(x, y) must return a scalar, got {out}")
        if not jnp.issubdtype(out.dtype, jnp.floating):
            raise ProblemError(f"{self.name}: cost(x, y) must return a float, got dtype {out.dtype}")
        try:
            _, flag = jax.eval_shape(self.evaluate, x, y)
        except Exception as exc:  # pragma: no cover - message carries the cause
            raise ProblemError(f"{self.name}: failure_fn failed on the cost's outputs: {exc}") from exc
        if flag.shape != ():
            raise ProblemError(f"{self.name}: failure_fn must return one boolean per (x, y), got shape {flag.shape}")
