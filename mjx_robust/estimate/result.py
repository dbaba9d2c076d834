"""The estimators' result: :class:`Estimate`, a failure probability with its interval and cost."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

from mjx_robust.errors import ProblemError
from mjx_robust.jsonio import to_json
from mjx_robust.modes import find_modes

__all__ = ["Estimate"]

PyTree = Any


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A failure probability with its interval and what it cost.

    Attributes:
      method: ``mc``, ``is``, ``smc`` or ``subset``.
      p: the estimate of ``Pr[failure]``.
      interval: a 95 % interval ``(low, high)``.
      interval_kind: how it was made (``clopper-pearson``, ``delta``, ``lognormal-lee-whiteley``).
      simulator_calls: evaluations of the cost (each MALA step counts one, with its gradient).
      gradient_calls: of those, the ones that also differentiated the simulator.
      ess: the MC-equivalent sample size ``p (1 - p) / var(p)``: how many plain Monte-Carlo
        samples would give the same variance (``n`` for ``mc``).
      wall_time: seconds of the compiled call (compile excluded; for repeats, the call's
        time divided by the number of repeats).
      compile_time: seconds to trace and compile.
      converged: whether the adaptive loop reached the failure set within its budget
        (``mc``, ``is``: always).
      budget: the simulator-call budget asked for.
      levels: per level (``smc``: temperatures, ``subset``: thresholds), lists of
        ``level``, ``conditional`` (mean potential), ``acceptance``, ``step_size``, ``ancestors``.
      diagnostics: method-specific numbers (other intervals, ESS of the weights, ...).
      failures: failure samples found (a PyTree of y, leading axis = samples) or ``None``.
      failure_costs: their costs ``J``.
      failure_weights: their relative weights (importance weights for ``is``, else ones):
        the samples weighted so represent the prior conditioned on failure.
      failure_groups: for ``smc`` / ``subset``, each failure sample's generation-0 ancestor
        (samples of one group are correlated; :func:`mjx_robust.modes.find_modes` uses them
        for standard errors); ``None`` for independent samples.
    """

    method: str
    p: float
    interval: tuple[float, float]
    interval_kind: str
    simulator_calls: int
    gradient_calls: int
    ess: float
    wall_time: float
    compile_time: float
    converged: bool
    budget: int
    levels: dict[str, list] = dataclasses.field(default_factory=dict)
    diagnostics: dict[str, Any] = dataclasses.field(default_factory=dict)
    failures: PyTree | None = None
    failure_costs: np.ndarray | None = None
    failure_weights: np.ndarray | None = None
    failure_groups: np.ndarray | None = None

    @property
    def n_failures(self) -> int:
        return 0 if self.failure_costs is None else int(np.size(self.failure_costs))

    def covers(self, p_true: float) -> bool:
        lo, hi = self.interval
        return bool(lo <= p_true <= hi)

    def to_dict(self, samples: bool = True) -> dict[str, Any]:
        """JSON-ready: every number as a float/int/list; the failure samples when ``samples``."""
        out = {
            "method": self.method,
            "p": self.p,
            "interval": list(self.interval),
            "interval_kind": self.interval_kind,
            "simulator_calls": self.simulator_calls,
            "gradient_calls": self.gradient_calls,
            "ess": self.ess,
            "wall_time": self.wall_time,
            "compile_time": self.compile_time,
            "converged": self.converged,
            "budget": self.budget,
            "levels": self.levels,
            "diagnostics": self.diagnostics,
            "n_failures": self.n_failures,
        }
        if samples and self.failures is not None:
            out["failures"] = jax.tree.map(lambda leaf: np.asarray(leaf).tolist(), self.failures)
            out["failure_costs"] = self.failure_costs
            out["failure_weights"] = self.failure_weights
            if self.failure_groups is not None:
                out["failure_groups"] = self.failure_groups
        return to_json(out)

    def modes(self, prior=None, **kwargs: Any):
        """The failure modes among :attr:`failures` (:func:`mjx_robust.modes.find_modes`, with
        this estimate's costs, weights and ancestor groups; pass the problem's failure prior
        to cluster in its standard coordinates)."""
        if self.failures is None or self.n_failures == 0:
            raise ProblemError(f"{self.method}: this estimate kept no failure samples to group into modes")
        return find_modes(
            self.failures, prior=prior, costs=self.failure_costs, weights=self.failure_weights, groups=self.failure_groups, **kwargs
        )
