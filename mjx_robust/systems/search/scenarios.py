"""Multi-robot search-evasion: ``search-6v10``, ``search-12v20`` and the hardware-size ``search-3v5``.

Seekers' Bezier control points are the design, hiders' the exogenous parameters;
the game and its cost are :class:`mjx_robust.systems.search.model.SearchEnv` (the paper's
appendix, "Search-Evasion Problem Definition"). Both priors are uniform over the
arena, smoothed with log-sigmoid walls (:class:`~mjx_robust.priors.SmoothUniform`,
wall width 2 % of the arena's side).

Choices (paper first; the authors' reference code, MIT-REALM/architect_corl_23, for what the
paper leaves open):

* Arena: the authors' launch settings, 6.4 m x 4.0 m for 6v10 and 12.8 m x 4.0 m for 12v20;
  the hardware-size 3v5 keeps the paper's 3.2 m x 2.0 m (the Robotarium). Decided from
  measurements (``benchmarks/search/escape_rates.json``, 2,000 random seeker/hider plan
  pairs each): in the paper's 3.2 x 2.0 arena some hider escapes in 1.25 % [0.85, 1.84] of
  pairs for 6v10 and 0.15 % [0.05, 0.44] for 12v20, so a random seeker plan is already close
  to perfect and there is nothing to repair; in the reference arenas 26.2 % [24.3, 28.2] (6v10)
  and 38.3 % [36.1, 40.4] (12v20). The paper's arena stays one override away:
  ``--set width=3.2 --set height=2.0``.
* 100 s at dt = 0.1 s (the paper; the authors' script ran 50 s: ``--set duration=50``; with it
  12v20's random pairs have an escaping hider almost always, 6v10's 40.5 %); speed cap 0.2 m/s
  for every robot; proportional tracking gain 1 /s; smooth-min sharpness b = 100.
* Sensing range: the paper gives 0.5 m "for 2 seekers" and 0.25 m "for 3 seekers";
  the authors' script uses 0.5 m for every size, so 6v10 and 12v20 use 0.5 m and the
  hardware-size 3v5 uses 0.25 m.
* Run configuration: the paper's Table "Hyperparameters" (n_x = n_y = 10, tau = 1e-2,
  K = 100, M = 10, n_q = 25) with tempering ``lambda_k = 1 - exp(-5 t_k)`` **on**
  (``tempering = 5``): the table lists it, and although the authors' script has it
  off unless asked, we follow the paper; ``--set tempering=0`` turns it off.
  Gradient clipping at a global norm of 10, as in the authors' launch lines.

Failure (the paper's): *some hider escapes detection*, i.e. some hider's true closest
approach to every seeker over the game exceeds ``r`` (``failure = "any"``; the exact closest
approaches are the cost's auxiliary output and the margin is ``max_i closest_i - r``). The
older ``J >= failure_level`` (the hiders' smooth closest approaches exceed ``r`` *on average*,
``J >= 0``) is ``--set failure=sum``; it is far rarer (a random pair of 6v10 plans in the
reference arena: 0 of 2,000), which is why it is no longer the default.
"""

from __future__ import annotations

import dataclasses

from mjx_robust.config import SMOKE_RUN
from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.search.model import SearchEnv
from mjx_robust.systems.search.setup import dims, make_problem

__all__ = ["SCENARIOS", "make_problem", "RUN", "SMOKE"]

RUN = {
    "n_designs": 10,
    "n_failures": 10,
    "step_size_design": 1e-2,
    "step_size_failure": 1e-2,
    "rounds": 100,
    "substeps": 10,
    "quench_rounds": 25,
    "tempering": 5.0,
    "grad_clip": 10.0,
}

#: defaults that depart from the paper: {name: {key: (the paper's value, why)}}
_ARENA = (
    "the paper's 3.2 x 2.0 m arena leaves a random seeker plan almost perfect (some hider escapes in 1.25 % "
    "of random plan pairs for 6v10, 0.15 % for 12v20: nothing to repair); in the authors' launch settings' arena "
    "26 % / 38 % (benchmarks/search/escape_rates.json)"
)
DEPARTURES = {
    "search-6v10": {"width": (3.2, _ARENA), "height": (2.0, _ARENA)},
    "search-12v20": {"width": (3.2, _ARENA), "height": (2.0, _ARENA)},
}

SMOKE = {**SMOKE_RUN, "duration": 2.0, "quench_rounds": 0, "n_designs": 3, "n_failures": 3}  # duration: 20 steps


def _signature(scenario):
    """Which hiders escape: 1 for a hider whose smooth closest approach to every seeker stays beyond the sensing range."""
    env = scenario.params

    def label(x, y, outputs):
        del outputs
        return (env.rollout(x, y).margins > 0).astype("int32")

    return label


FAILURE = "some hider escapes: its closest approach to every seeker exceeds the sensing range r"


def _spec(name: str, description: str, **params) -> ScenarioSpec:
    return ScenarioSpec(
        name=name,
        description=description,
        failure=FAILURE,
        params=dataclasses.replace(SearchEnv(), **params),
        make_problem=make_problem,
        dims=dims,
        run=dict(RUN),
        record="mjx_robust.systems.search.record:record",
        smoke=dict(SMOKE),
        signature=_signature,
        paper_departures=DEPARTURES.get(name, {}),
    )


SCENARIOS = [
    _spec("search-6v10", "search-evasion, 6 seekers vs 10 hiders, Bezier paths, 6.4 x 4.0 m, 100 s", width=6.4, height=4.0),
    _spec(
        "search-12v20",
        "search-evasion, 12 seekers vs 20 hiders, Bezier paths, 12.8 x 4.0 m, 100 s",
        n_seek=12,
        n_hide=20,
        width=12.8,
        height=4.0,
    ),
    _spec(
        "search-3v5",
        "search-evasion at the hardware size: 3 seekers vs 5 hiders, 3.2 x 2.0 m, r = 0.25 m",
        n_seek=3,
        n_hide=5,
        sensing_range=0.25,
    ),
]
