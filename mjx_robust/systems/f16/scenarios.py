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

import numpy as np

from mjx_robust.config import SMOKE_RUN
from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.f16.setup import Y_LOC, Y_SCALE, F16Params, initial_conditions, make_problem

__all__ = ["SCENARIOS", "F16Params", "make_problem", "Y_LOC", "Y_SCALE", "initial_conditions"]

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
        # smoke: the quench round makes it the run tests/test_compiles.py counts compiles of (the
        # compilation cache then serves that test the round this run compiled)
        smoke={**SMOKE_RUN, "horizon_s": 1.0, "quench_rounds": 1, "before_rounds": 1},
    )
]
