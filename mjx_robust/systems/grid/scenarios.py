"""``grid-14`` and ``grid-57``: AC dispatch that stays within limits when transmission lines fail.

The paper's power-grid environment (appendix "AC Power Flow Problem Definition")
on the IEEE 14- and 57-bus cases from MATPOWER (as PYPOWER ships them):

* design ``x`` (dict, p.u.): generator real-power set-points ``gen_p``, voltage
  set-points ``gen_v`` at the slack and PV buses, dispatchable loads ``load_p``,
  ``load_q`` (down to ``1 - load_dispatchability`` of nominal); prior: smoothed
  uniform on the case's limits. 14-bus: 5 + 5 + 11 + 11 = 32; 57-bus: 7 + 7 + 42 + 42 = 98.
* exogenous ``y``: one state per line (20 / 80), admittance ``sigmoid(y) Y_nom``,
  ``y ~ N(mu, s^2)`` with ``P(y < 0) = line_failure_prob`` (paper 0.05, reference 0.01).
* cost: the paper's ``c_g`` -- generation cost (``gencost``, in ``cost_unit`` $/h) plus the
  unserved load charged at ``shed_price`` / ``shed_price_q`` (100 per p.u., i.e. $10,000 per
  MWh not served at the default unit; 0 gives the older cost without a load term, in which
  shedding load *lowered* J) -- plus ``penalty`` times the hinge violations of generator P and
  Q limits, load limits and bus voltage limits (see :mod:`mjx_robust.systems.grid.dispatch`).
  A power flow that does not converge costs ``nonconverged_cost`` (+inf: rejected by MCMC, a
  failure in the stress test).
* failure (a predicate on the cost's outputs): the power flow does not converge, or the total
  constraint violation is at least ``failure_violation`` p.u. (0.01 p.u. = 1 MW / 1 MVAr /
  0.01 p.u. of voltage by default); margin ``violation - failure_violation``. ``failure_level``
  (``c_g,max + penalty * failure_violation``, ``c_g,max`` bounding c_g over the design box) is
  kept as the cost scale: ``J`` at or above it implies the predicate.
* run configuration: the paper's Table "Hyperparameters", with tempering ``lambda_k = 1 -
  exp(-5 t_k)`` on (the table lists it; the reference left it off for power: ``--set
  tempering=0``). grid-57 departs from the paper's tau_x = 1e-6 (design acceptance 0.1-0.3 %:
  the design chains do not move, ``benchmarks/grid/README.md``): tau_x = 1e-7 and the mean over
  designs as a failure's score (``failure_aggregate = mean``), with which seed 0 converged;
  ``--set step_size_design=1e-6 --set failure_aggregate=min`` is the paper's.

The power flow runs in JAX's default float (float32 unless ``JAX_ENABLE_X64=1``);
float32 is accurate to about 1e-5 p.u., ample for the cost (see
``benchmarks/grid.md``).
"""

from __future__ import annotations

import dataclasses
import math
import re
from functools import lru_cache

import jax.numpy as jnp

from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem
from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.grid.case import load_case
from mjx_robust.systems.grid.dispatch import SLACK_MODELS, DispatchProblem, line_state_prior

__all__ = ["SCENARIOS", "GridParams", "make_problem", "dispatch_problem", "case_data"]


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


def _dims(params: GridParams) -> tuple[int, int]:
    dispatch = dispatch_problem(params)
    return sum(dispatch.design_sizes().values()), dispatch.network.n_line


def _signature(scenario):
    """Which lines are out: 1 for a line whose state y_l < 0 (admittance below half its nominal)."""
    del scenario

    def label(x, y, outputs):
        del x, outputs
        return (y < 0).astype("int32")

    return label


def _run(step_size_failure: float, **extra) -> dict:
    return {
        "rounds": 100,  # K
        "substeps": 10,  # M
        "n_designs": 10,
        "n_failures": 10,
        "step_size_design": 1e-6,  # tau_x (p.u. set-points)
        "step_size_failure": step_size_failure,  # tau_y
        "quench_rounds": 10,  # n_q
        "tempering": 5.0,  # the paper's table (the reference leaves it off for power)
        "stress_samples": 100_000,
        **extra,
    }


FAILURE = "limit violations of >= 0.01 p.u. in total, or a power flow that does not converge"

SMOKE = {
    "rounds": 3,
    "substeps": 2,
    "n_designs": 2,
    "n_failures": 3,
    "quench_rounds": 1,
    "test_samples": 8,
    "validation_samples": 8,
    "repair_prior_samples": 2,
    "stress_samples": 64,
    "stress_batch": 64,
    "before_rounds": 2,
}

SCENARIOS = [
    ScenarioSpec(
        name="grid-14",
        description="AC dispatch on IEEE 14-bus under line failures (gen P/|V|, loads P/Q; one state per line)",
        failure=FAILURE,
        params=GridParams(case="case14"),
        make_problem=make_problem,
        dims=_dims,
        run=_run(1e-2),
        record="mjx_robust.systems.grid.record:record",
        validate="mjx_robust.systems.grid.validate:validate",
        smoke=SMOKE,
        signature=_signature,
    ),
    ScenarioSpec(
        name="grid-57",
        description="AC dispatch on IEEE 57-bus under line failures (gen P/|V|, loads P/Q; one state per line)",
        failure=FAILURE,
        params=GridParams(case="case57"),
        make_problem=make_problem,
        dims=_dims,
        # tau_y: the paper gives 1e-2 or 1e-3 for 57 buses; 1e-2 left MALA's failure chains at 3-4 %
        # acceptance here (measured, 2 seeds), so 1e-3
        # tau_x = 1e-7 and the mean over designs: at the paper's 1e-6 the design chains do not move
        run=_run(1e-3, step_size_design=1e-7, failure_aggregate="mean"),
        record="mjx_robust.systems.grid.record:record",
        validate="mjx_robust.systems.grid.validate:validate",
        smoke=SMOKE,
        signature=_signature,
    ),
]
