"""The F-16 family's set-up: :class:`F16Params` (the default configuration), the prior of the
initial conditions and the :class:`~mjx_robust.problem.Problem` of a parameter set (the scenario,
and the choices behind it, are in :mod:`mjx_robust.systems.f16.scenarios`)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from mjx_robust import priors
from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem
from mjx_robust.systems.f16 import policy as policy_mod
from mjx_robust.systems.f16 import sim as sim_mod
from mjx_robust.systems.f16.control import GcasConfig
from mjx_robust.systems.f16.policy import PolicyConfig
from mjx_robust.systems.f16.sim import SimConfig

__all__ = ["F16Params", "make_problem", "Y_LOC", "Y_SCALE", "initial_conditions"]

#: Prior of y = (h [ft], phi, theta, p, q [rad, rad/s]).
Y_LOC = np.array([1500.0, 0.0, -np.pi / 5, 0.0, 0.0])
Y_SCALE = np.array([200.0, np.pi / 8, np.pi / 8, np.pi / 8, np.pi / 8])


@dataclasses.dataclass(frozen=True)
class F16Params:
    """Parameters of ``f16-gcas``: the simulation, the residual policy and the GCAS (see their classes)."""

    sim: SimConfig = SimConfig()  # horizon_s, dt, integrator, softmin_temperature_ft, remat
    policy: PolicyConfig = PolicyConfig()  # the residual MLP, its prior box and gains, the threshold range
    gcas: GcasConfig = GcasConfig()  # flight_deck_ft, nz_pull, ...
    whiten_failures: bool = False  # y = standardised initial condition (see the module docstring)
    failure: str = "crash"  # crash: the flight reaches the ground (predicate) | level: J >= failure_level
    failure_level: float = 15.0  # J >= this is a failure with failure="level" (every crash has J >= 20)

    def __post_init__(self) -> None:
        self.sim.check()
        self.policy.check()
        if self.failure not in ("crash", "level"):
            raise ConfigError(f"f16-gcas: failure must be crash or level; got {self.failure!r}")
        if not self.gcas.flight_deck_ft >= 0:
            raise ConfigError(f"f16-gcas: flight_deck_ft must be >= 0; got {self.gcas.flight_deck_ft}")


def initial_conditions(y, params: F16Params):
    """Physical (h, phi, theta, p, q) of exogenous sample(s) ``y`` (undoes whitening)."""

    if params.whiten_failures:
        return jnp.asarray(Y_LOC, jnp.float32) + jnp.asarray(Y_SCALE, jnp.float32) * y
    return y


def make_problem(params: F16Params):
    sim, pol, gcas = params.sim, params.policy, params.gcas
    failure_prior = priors.Normal(0.0, 1.0, shape=(5,)) if params.whiten_failures else priors.Normal(Y_LOC, Y_SCALE)

    def cost(x, y):
        return sim_mod.flight_cost_and_outputs(x, initial_conditions(y, params), sim, pol, gcas)

    def crashed(cost, outputs):
        return outputs["crashed"]

    return Problem(
        cost=cost,
        has_aux=True,
        failure_fn=crashed if params.failure == "crash" else None,
        design_prior=policy_mod.design_prior(pol),
        failure_prior=failure_prior,
        failure_level=float(params.failure_level),
        name="f16-gcas",
    )
