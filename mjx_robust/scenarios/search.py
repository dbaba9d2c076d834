"""Multi-robot search-evasion: ``search-6v10``, ``search-12v20`` and the hardware-size ``search-3v5``.

Seekers' Bezier control points are the design, hiders' the exogenous parameters;
the game and its cost are :class:`mjx_robust.envs.search.SearchEnv` (the paper's
appendix, "Search-Evasion Problem Definition"). Both priors are uniform over the
arena, smoothed with log-sigmoid walls (:class:`~mjx_robust.priors.SmoothUniform`,
wall width 2 % of the arena's side).

Choices (paper first; REFERENCE.md for what the paper leaves open):

* Arena 3.2 m x 2.0 m (the paper's Robotarium arena) for every size; the authors'
  launch line for 6v10 used 6.4 x 4.0 and their script's default for 12v20 is
  12.8 x 4.0: pass ``width``/``height`` to reproduce those.
* 100 s at dt = 0.1 s (the paper; the authors' script ran 50 s); speed cap 0.2 m/s
  for every robot; proportional tracking gain 1 /s; smooth-min sharpness b = 100.
* Sensing range: the paper gives 0.5 m "for 2 seekers" and 0.25 m "for 3 seekers";
  the authors' script uses 0.5 m for every size, so 6v10 and 12v20 use 0.5 m and the
  hardware-size 3v5 uses 0.25 m.
* Run configuration: the paper's Table "Hyperparameters" (n_x = n_y = 10, tau = 1e-2,
  K = 100, M = 10, n_q = 25) with tempering ``lambda_k = 1 - exp(-5 t_k)`` **on**
  (``tempering = 5``): the table lists it, and although the authors' script has it
  off unless asked, we follow the paper; ``--set tempering=0`` turns it off.
  Gradient clipping at a global norm of 10, as in the authors' launch lines.

Failure level: ``J >= 0``. ``J`` is the sum over hiders of (smooth closest approach to
any seeker - r), so ``J >= 0`` means the hiders' closest approaches exceed the
sensing range *on average*: as a team they evade (with one hider, exactly "the hider
is never seen"). ``J = -n_hide r`` would be every hider touched by a seeker.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import priors
from mjx_robust.envs.bezier import bernstein_basis, bezier_points
from mjx_robust.envs.search import SearchEnv
from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem
from mjx_robust.scenarios.base import ScenarioSpec

__all__ = ["SCENARIOS", "make_env", "make_problem", "record"]

PARAM_DEFAULTS: dict[str, Any] = {
    "n_seek": 6,
    "n_hide": 10,
    "n_control": 5,  # Bezier control points per robot
    "width": 3.2,  # m
    "height": 2.0,  # m
    "start_margin": 0.2,  # m, start positions in from the left (seekers) / right (hiders) walls
    "duration": 100.0,  # s
    "dt": 0.1,  # s
    "max_speed": 0.2,  # m/s
    "gain": 1.0,  # 1/s, proportional tracking gain
    "sensing_range": 0.5,  # m
    "sharpness": 100.0,  # b of the smooth minimum, 1/m
    "prior_sharpness": 50.0,  # SmoothUniform wall steepness, in units of 1/(side length)
    "failure_level": 0.0,  # J >= this is a failure
}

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

SMOKE = {
    "duration": 2.0,  # 20 steps
    "rounds": 3,
    "substeps": 2,
    "quench_rounds": 0,
    "n_designs": 3,
    "n_failures": 3,
    "test_samples": 8,
    "stress_samples": 64,
    "stress_batch": 64,
}


def make_env(params: Mapping[str, Any]) -> SearchEnv:
    return SearchEnv(
        n_seek=int(params["n_seek"]),
        n_hide=int(params["n_hide"]),
        n_control=int(params["n_control"]),
        width=float(params["width"]),
        height=float(params["height"]),
        start_margin=float(params["start_margin"]),
        duration=float(params["duration"]),
        dt=float(params["dt"]),
        max_speed=float(params["max_speed"]),
        gain=float(params["gain"]),
        sensing_range=float(params["sensing_range"]),
        sharpness=float(params["sharpness"]),
    )


def make_problem(params: Mapping[str, Any]) -> Problem:
    env = make_env(params)
    if not float(params["prior_sharpness"]) > 0:
        raise ConfigError(f"search: prior_sharpness must be > 0; got {params['prior_sharpness']}")
    lo, hi = env.bounds()
    sharp = float(params["prior_sharpness"])
    return Problem(
        cost=env.cost,
        design_prior=priors.SmoothUniform(lo, hi, shape=(env.n_seek, env.n_control, 2), sharpness=sharp),
        failure_prior=priors.SmoothUniform(lo, hi, shape=(env.n_hide, env.n_control, 2), sharpness=sharp),
        failure_level=float(params["failure_level"]),
        name=f"search-{env.n_seek}v{env.n_hide}",
    )


# -- recording -----------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def _batched_rollout(env):
    """One compiled rollout of a design against a batch of failures, shared by both stages."""
    return jax.jit(jax.vmap(env.rollout, in_axes=(None, 0)))


FRAMES = 100  # frames on the time timeline per stage


def _arena_strip(env: SearchEnv) -> np.ndarray:
    w, h = env.width / 2, env.height / 2
    return np.array([[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]], dtype=np.float32)


def _draw_stage(stage: str, env: SearchEnv, design, failures) -> None:
    import rerun as rr

    from mjx_robust.recording import cost_colors

    design = jnp.asarray(design)
    failures = jnp.asarray(failures)
    curve = bernstein_basis(env.n_control, np.linspace(0.0, 1.0, 101)).astype(np.float32)
    rollout = _batched_rollout(env)(design, failures)
    costs = np.asarray(jnp.sum(rollout.margins, axis=-1), dtype=np.float64)
    seekers = np.asarray(rollout.seekers[0])  # (T, n_seek, 2); the same for every failure
    hiders = np.asarray(rollout.hiders)  # (n_fail, T, n_hide, 2)
    colours = cost_colors(costs)

    rr.log(f"{stage}/arena", rr.LineStrips2D([_arena_strip(env)], colors=[[200, 200, 200]]), static=True)
    planned = np.asarray(bezier_points(curve, design)).transpose(1, 0, 2)  # (n_seek, 101, 2)
    rr.log(f"{stage}/seekers/planned", rr.LineStrips2D(planned, colors=[[30, 120, 255]], radii=0.005), static=True)
    rr.log(
        f"{stage}/seekers/control_points", rr.Points2D(np.asarray(design).reshape(-1, 2), colors=[[30, 120, 255]], radii=0.02), static=True
    )
    rr.log(f"{stage}/seekers/path", rr.LineStrips2D(seekers.transpose(1, 0, 2), colors=[[0, 60, 200]], radii=0.008), static=True)
    order = np.argsort(-costs)
    for rank, k in enumerate(order):
        rr.log(
            f"{stage}/hiders/failure_{rank:02d}",
            rr.LineStrips2D(hiders[k].transpose(1, 0, 2), colors=[colours[k]], radii=0.006, labels=[f"J = {costs[k]:.3f}"]),
            static=True,
        )
    rr.log(f"{stage}/costs", rr.TextDocument("\n".join(f"failure {r:02d}: J = {costs[k]:.4f}" for r, k in enumerate(order))), static=True)

    # sensing discs and the worst failure's hiders over time
    worst = int(order[0])
    steps = seekers.shape[0]
    frames = np.unique(np.linspace(0, steps - 1, min(FRAMES, steps)).round().astype(int))
    for f in frames:
        rr.set_time("time", duration=float((f + 1) * env.dt))
        rr.log(f"{stage}/sensing", rr.Points2D(seekers[f], radii=env.sensing_range, colors=[[30, 120, 255, 60]]))
        rr.log(f"{stage}/seekers/now", rr.Points2D(seekers[f], radii=0.04, colors=[[0, 60, 200]]))
        rr.log(f"{stage}/hiders/now", rr.Points2D(hiders[worst, f], radii=0.04, colors=[colours[worst]]))
    rr.reset_time()


def record(scenario, artifacts) -> None:
    """Arena, seekers' planned and flown paths, predicted hider paths coloured by cost, discs over time."""
    env = make_env(scenario.params)
    _draw_stage("before", env, artifacts.initial_design, artifacts.initial_failures)
    _draw_stage("after", env, artifacts.design, artifacts.failures)


def _spec(name: str, description: str, **params: Any) -> ScenarioSpec:
    merged = {**PARAM_DEFAULTS, **params}
    return ScenarioSpec(
        name=name,
        description=description,
        params=merged,
        run=dict(RUN),
        make_problem=make_problem,
        record=record,
        smoke=dict(SMOKE),
    )


SCENARIOS = [
    _spec("search-6v10", "search-evasion, 6 seekers vs 10 hiders, Bezier paths, 3.2 x 2.0 m, 100 s (J >= 0: hiders evade on average)"),
    _spec("search-12v20", "search-evasion, 12 seekers vs 20 hiders, Bezier paths, 3.2 x 2.0 m, 100 s", n_seek=12, n_hide=20),
    _spec("search-3v5", "search-evasion at the hardware size: 3 seekers vs 5 hiders, r = 0.25 m", n_seek=3, n_hide=5, sensing_range=0.25),
]
