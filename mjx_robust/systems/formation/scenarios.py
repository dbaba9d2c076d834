"""Drone formation control in wind: ``formation-5`` and ``formation-10``.

The design is each drone's free Bezier control points; the exogenous parameters are
the wind network's weights and one strength per pair of drones. Physics, cost and
parametrisation are documented in :mod:`mjx_robust.systems.formation.model` (the paper's
appendix, "Formation Control Problem Definition"; facts the paper leaves open come
from the authors' reference code, MIT-REALM/architect_corl_23, and their set-up):

* arena 3.2 m x 3.0 m, communication radius R = 0.5 m, drones of 0.2 kg with PD gains
  kp = 10 N/m, kd = 5 N s/m, 30 s at dt = 0.05 s, wind force saturating at 0.5 N;
* drones start in a column at the left of the box (the arena less R), spaced evenly
  (5 drones: 0.5 m apart, exactly R; 10 drones: 0.22 m); the goal of the centre of
  mass is the middle of the box's right edge;
* design prior: uniform over the box (log-sigmoid walls); wind weights and biases
  ~ N(0, 1) (the authors' prior constrains only the mean wind speed, which is not a
  proper prior; a standard normal keeps the paper's tau = 1e-3 usable: a prior-only
  random-walk move over the 1218 weights is accepted ~40 % of the time, whereas with
  the initialisation scale N(0, 1/fan_in) not one move in a full run was accepted);
  links ~ N(2.054, 1), so each link has failed (y < 0) with probability 2 %;
* ``lambda_2`` every 5th step (4 Hz) by default, for speed (see the env's docstring);
* dims: x = 30 (5 drones, 3 free points each) and 100 (10 drones, 5 free points each),
  the paper's; y = 1228 and 1263 (the paper says 1280 for both; see the env's docstring).

Run configuration: the paper's Table "Hyperparameters" (n_x = n_y = 5, tau = 1e-3,
K = 50, M = 5, n_q = 5) with tempering ``lambda_k = 1 - exp(-5 t_k)`` **on**
(``tempering = 5``, the paper's table; the authors' script has it off unless asked)
and gradient clipping at global norm 10 (the reference code's formation runs clip at 10).

Failure level: ``J >= 20``, twice the cost of a healthy formation that reaches its goal
(5 drones in a chain 0.5 m apart have lambda_2 = 0.19, a connectivity term of ~5; a
centre of mass within 0.5 m of the goal adds <= 5). It takes a collapse of the
communication graph (lambda_2 <= 0.09 at some instant, say, with the formation within
1 m of its goal; a failed link in a chain gives lambda_2 ~ 0) or a formation that ends
>= 1.5 m from its goal.
"""

from __future__ import annotations

import dataclasses

from mjx_robust.config import SMOKE_RUN
from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.formation.model import FormationEnv
from mjx_robust.systems.formation.setup import make_problem

__all__ = ["SCENARIOS", "make_problem", "RUN", "SMOKE"]

RUN = {
    "n_designs": 5,
    "n_failures": 5,
    "step_size_design": 1e-3,
    "step_size_failure": 1e-3,
    "rounds": 50,
    "substeps": 5,
    "quench_rounds": 5,
    "tempering": 5.0,
    "grad_clip": 10.0,
    # every pair computes the comm graph's lambda_2 at every step (a batched eigen-decomposition):
    # at the core's 64 prior samples per design chain and 1,024 validation samples a round's
    # workspace did not fit 3 GB of an H100 (RESOURCE_EXHAUSTED in syevj_batched)
    "repair_prior_samples": 16,
    "validation_samples": 256,
}

SMOKE = {
    **SMOKE_RUN,
    "n": 3,  # drones
    "n_free": 2,
    "duration": 1.0,  # 20 steps
    "wind_hidden": 4,
    "quench_rounds": 0,
}


def _signature(scenario):
    """Which communication links are out: 1 for a pair of drones whose link state is < 0 (strength below half)."""
    del scenario

    def label(x, y, outputs):
        del x, outputs
        return (y["links"] < 0).astype("int32")

    return label


def _spec(name: str, **params) -> ScenarioSpec:
    n = dataclasses.replace(FormationEnv(), **params).n
    return ScenarioSpec(
        name=name,
        description=f"{n} drones fly to a goal in an MLP wind field, keeping lambda_2 of their comm graph up",
        failure="J >= 20: the comm graph's lambda_2 collapses or the goal is missed",
        params=dataclasses.replace(FormationEnv(), **params),
        make_problem=make_problem,
        dims=FormationEnv.dims,
        run=dict(RUN),
        record="mjx_robust.systems.formation.record:record",
        smoke=dict(SMOKE),
        signature=_signature,
    )


SCENARIOS = [
    _spec("formation-5"),
    _spec("formation-10", n=10, n_free=5),
]
