"""The grid family's set-up: :class:`GridParams` (the default configuration), the MATPOWER case,
the :class:`~mjx_robust.systems.grid.dispatch.DispatchProblem` and the
:class:`~mjx_robust.problem.Problem` of a parameter set (the scenarios are in
:mod:`mjx_robust.systems.grid.scenarios`)."""

from __future__ import annotations

import dataclasses
import math
import re
from functools import lru_cache

import jax.numpy as jnp

from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem
from mjx_robust.systems.grid.case import load_case
from mjx_robust.systems.grid.dispatch import SLACK_MODELS, DispatchProblem, line_state_prior

__all__ = ["GridParams", "make_problem", "dispatch_problem", "case_data", "dims"]


@dataclasses.dataclass(frozen=True)
class GridParams:
    """Parameters of the grid scenarios (per unit, p.u., unless stated)."""

    case: str = "case14"  # MATPOWER case name in pypower.api
    line_failure_prob: float = 0.05  # P(y_l < 0) per line (paper 0.05; reference code 0.01)
    line_state_scale: float = 1.0  # std of the line state y_l
    penalty: float = 100.0  # L, per p.u. of constraint violation
    load_dispatchability: float = 0.3  # loads may be cut to 70 % of nominal
    cost_unit: float = 1e4  # $/h per unit of generation cost (baseMVA^2, as in the reference code)
    slack_model: str = "generator"  # generator (MATPOWER: slack generator balances) | grid (free external connection)
    failure_violation: float = 0.01  # p.u.; failure level = max generation cost + penalty * this
    nonconverged_cost: float = math.inf  # J of a power flow that does not converge (inf: rejected)
    shed_price: float = 100.0  # cost units per p.u. of real load not served (100 = $10,000/MWh at 1e4 $/h, 100 MVA)
    shed_price_q: float = 100.0  # cost units per p.u. of reactive load not served
    pf_max_iter: int = 10  # Newton iterations (MATPOWER's default)
    pf_tol: float = 0.0  # max |mismatch| p.u.; 0 = default (1e-8 in float64, 1e-4 in float32)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.line_state_scale) and self.line_state_scale > 0):
            raise ConfigError(f"line_state_scale must be > 0; got {self.line_state_scale}")
        if not (math.isfinite(self.failure_violation) and self.failure_violation > 0):
            raise ConfigError(f"failure_violation must be > 0 (p.u.); got {self.failure_violation}")


def case_data(name: str) -> dict:
    """A MATPOWER case from PYPOWER by name (``case14``, ``case57``, ``case118``, ...)."""
    import pypower.api

    if not re.fullmatch(r"case\w+", name) or not callable(getattr(pypower.api, name, None)):
        known = sorted(n for n in dir(pypower.api) if re.fullmatch(r"case\w+", n) and n != "caseformat")
        raise ConfigError(f"unknown MATPOWER case {name!r}; PYPOWER ships: {', '.join(known)}")
    return getattr(pypower.api, name)()


@lru_cache(maxsize=8)
def _network(name: str):
    return load_case(case_data(name), name=name)


def dispatch_problem(params: GridParams):
    """The :class:`~mjx_robust.systems.grid.dispatch.DispatchProblem` a parameter set describes."""

    if params.slack_model not in SLACK_MODELS:
        raise ConfigError(f"slack_model must be one of {', '.join(SLACK_MODELS)}; got {params.slack_model!r}")
    return DispatchProblem(
        _network(params.case),
        penalty=params.penalty,
        load_dispatchability=params.load_dispatchability,
        cost_unit=params.cost_unit,
        slack_model=params.slack_model,
        nonconverged_cost=params.nonconverged_cost,
        shed_price=params.shed_price,
        shed_price_q=params.shed_price_q,
        max_iter=params.pf_max_iter,
        tol=params.pf_tol if params.pf_tol > 0 else None,
    )


def make_problem(params: GridParams):
    dispatch = dispatch_problem(params)
    net = dispatch.network
    level = dispatch.max_generation_cost() + dispatch.penalty * params.failure_violation

    def cost(x, y):
        # the engine runs float32; under JAX_ENABLE_X64 the power flow itself runs in float64
        out = dispatch.evaluate(x, y)
        return out["cost"].astype(jnp.float32), {"violation": out["violation"], "converged": out["converged"]}

    def failure_margin(cost, outputs):
        v = jnp.asarray(outputs["violation"], jnp.float32) - params.failure_violation
        return jnp.where(outputs["converged"] & jnp.isfinite(v), v, jnp.inf)

    return Problem(
        cost=cost,
        has_aux=True,
        failure_fn=failure_margin,
        design_prior=dispatch.design_prior(),
        failure_prior=line_state_prior(net.n_line, params.line_failure_prob, params.line_state_scale),
        failure_level=level,
        name=f"grid-{net.n_bus}",
    )


def dims(params: GridParams) -> tuple[int, int]:
    dispatch = dispatch_problem(params)
    return sum(dispatch.design_sizes().values()), dispatch.network.n_line
