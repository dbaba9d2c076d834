"""Replaying a grid run's designs with PYPOWER's ``runpf`` (``mjx-robust validate --backend pypower``)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ConfigError
from mjx_robust.systems.grid.reference import reference_evaluation
from mjx_robust.systems.grid.setup import case_data, dispatch_problem

__all__ = ["validate"]


def validate(scenario, artifacts, backend: str, samples: int, seed: int) -> dict:
    """Replay the initial and repaired designs with PYPOWER's ``runpf`` (``--backend pypower`` or ``cpu``).

    For the predicted failures and ``samples`` prior samples of the line states, the
    cost is recomputed from PYPOWER's solution of the same operating point (line
    multipliers as scaled branch impedances) and compared with ours.
    """

    if backend not in ("pypower", "cpu"):
        raise ConfigError(f"grid scenarios validate against PYPOWER: --backend pypower (or cpu); got {backend!r}")
    problem = scenario.problem
    dispatch = dispatch_problem(scenario.params)
    case = case_data(scenario.params.case)
    prior_ys = np.asarray(jax.vmap(problem.failure_prior.sample)(jax.random.split(jax.random.key(seed), samples)))
    ours_fn = jax.jit(jax.vmap(problem.value, in_axes=(None, 0)))
    report: dict[str, Any] = {}
    for stage, design, failures in (
        ("before", artifacts.initial_design, artifacts.before_failures),
        ("after", artifacts.design, artifacts.failures),
    ):
        ys = np.concatenate([np.asarray(failures), prior_ys])
        ours = np.asarray(ours_fn(jax.tree.map(jnp.asarray, design), jnp.asarray(ys)), dtype=float)
        design_np = {k: np.asarray(v, dtype=float) for k, v in design.items()}
        theirs = np.array([reference_evaluation(dispatch, case, design_np, 1.0 / (1.0 + np.exp(-y)))["cost"] for y in ys.astype(float)])
        both = np.isfinite(ours) & np.isfinite(theirs)
        diff = np.abs(ours - theirs)[both]
        report[stage] = {
            "samples": int(ys.shape[0]),
            "predicted_failures": int(np.asarray(failures).shape[0]),
            "max_abs_cost_difference": float(diff.max()) if diff.size else None,
            "mean_abs_cost_difference": float(diff.mean()) if diff.size else None,
            "nonfinite_ours": int((~np.isfinite(ours)).sum()),
            "nonfinite_pypower": int((~np.isfinite(theirs)).sum()),
            "failure_rate_ours": float(np.mean(~np.isfinite(ours) | (ours >= problem.failure_level))),
            "failure_rate_pypower": float(np.mean(~np.isfinite(theirs) | (theirs >= problem.failure_level))),
        }
    return report
