"""``f16-gcas``: repair a neural residual on the F-16 ground-collision avoidance autopilot.

The paper's appendix "F16 GCAS Problem Definition": the benchmark's F-16
(Morelli aerodynamics, engine, LQR low-level controller; 16 states) under the
reference GCAS autopilot plus a neural residual that acts below a learned
altitude threshold (:mod:`mjx_robust.systems.f16`). The exogenous parameters are the
initial altitude, roll, pitch, roll rate and pitch rate,

    h ~ N(1500, 200) ft, phi ~ N(0, pi/8), theta ~ N(-pi/5, pi/8), p ~ N(0, pi/8), q ~ N(0, pi/8)

(independent; the prior is a Normal on the 5-vector, so each coordinate has its
own random draw), the others from trim. 15 s at dt = 0.01 s (forward Euler, as
the reference code; RK4 on request), stopped at ground
contact or on leaving the model's envelope.

Failure (``failure = "crash"``, the default): the flight reaches the ground (a predicate on
the simulation's ``crashed`` flag, the cost's auxiliary output). ``failure = "level"`` is the
older ``J >= failure_level`` (15): every crash has ``J >= 20`` (see
:mod:`mjx_robust.systems.f16.sim`), and J >= 15 also counts a pull-up within ~50 ft of the
ground as a failure.

Option ``whiten_failures``: with it, ``y`` is the standardised 5-vector
``z ~ N(0, I)`` and the initial condition is ``loc + scale * z``; the paper's
step size ``tau_y = 1e-4`` then moves every coordinate by the same fraction of
its prior width (in physical units it moves the altitude by ~0.01 ft a step).
Off by default (the paper's parametrisation).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from mjx_robust import priors
from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem
from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.f16 import policy as policy_mod
from mjx_robust.systems.f16 import sim as sim_mod
from mjx_robust.systems.f16.control import GcasConfig
from mjx_robust.systems.f16.policy import PolicyConfig
from mjx_robust.systems.f16.sim import SimConfig

__all__ = ["SCENARIOS", "F16Params", "make_problem", "Y_LOC", "Y_SCALE", "initial_conditions"]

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


SCENARIOS = [
    ScenarioSpec(
        name="f16-gcas",
        description="F-16 ground collision avoidance: GCAS + gated neural residual vs initial (h, phi, theta, p, q)",
        failure="crash: the flight reaches the ground (every crash has J >= 20)",
        params=F16Params(),
        make_problem=make_problem,
        dims=lambda p: (sum(int(np.prod(s)) for s in p.policy.shapes().values()), 5),
        run={
            "rounds": 100,
            "substeps": 5,
            "n_designs": 10,
            "n_failures": 10,
            "step_size_design": 1e-2,
            "step_size_failure": 1e-4,
            "quench_rounds": 0,
            "tempering": 10.0,
            # a 1,500-step flight per pair: a smaller repair set and validation set than the core's
            # defaults keep a round within ~2x the paper's cost
            "repair_prior_samples": 16,
            "validation_samples": 256,
        },
        record="mjx_robust.systems.f16.record:record",
        smoke={
            "horizon_s": 1.0,
            "rounds": 3,
            "substeps": 2,
            "n_designs": 2,
            "n_failures": 2,
            "test_samples": 8,
            "validation_samples": 8,
            "repair_prior_samples": 2,
            "stress_samples": 64,
            "stress_batch": 64,
            "before_rounds": 1,
        },
    )
]
