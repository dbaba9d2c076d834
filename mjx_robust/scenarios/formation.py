"""Drone formation control in wind: ``formation-5`` and ``formation-10``.

The design is each drone's free Bezier control points; the exogenous parameters are
the wind network's weights and one strength per pair of drones. Physics, cost and
parametrisation are documented in :mod:`mjx_robust.envs.formation` (the paper's
appendix, "Formation Control Problem Definition"; facts the paper leaves open come
from REFERENCE.md and the authors' set-up):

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
and gradient clipping at global norm 10 (REFERENCE.md: the formation runs clip at 10).

Failure level: ``J >= 20``, twice the cost of a healthy formation that reaches its goal
(5 drones in a chain 0.5 m apart have lambda_2 = 0.19, a connectivity term of ~5; a
centre of mass within 0.5 m of the goal adds <= 5). It takes a collapse of the
communication graph (lambda_2 <= 0.09 at some instant, say, with the formation within
1 m of its goal; a failed link in a chain gives lambda_2 ~ 0) or a formation that ends
>= 1.5 m from its goal.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.envs.bezier import bernstein_basis, bezier_points
from mjx_robust.envs.formation import FormationEnv, wind_force
from mjx_robust.envs.graph import soft_adjacency
from mjx_robust.problem import Problem
from mjx_robust.scenarios.base import ScenarioSpec

__all__ = ["SCENARIOS", "make_env", "make_problem", "record"]

PARAM_DEFAULTS: dict[str, Any] = {
    "n": 5,  # drones
    "n_free": 3,  # free Bezier control points per drone (the start is fixed)
    "width": 3.2,  # m
    "height": 3.0,  # m
    "radius": 0.5,  # m, communication radius R
    "duration": 30.0,  # s
    "dt": 0.05,  # s
    "mass": 0.2,  # kg
    "kp": 10.0,  # N/m
    "kd": 5.0,  # N s/m
    "max_wind_force": 0.5,  # N
    "wind_hidden": 32,  # hidden width of the wind MLP
    "wind_weight_std": 1.0,  # prior std of every wind weight and bias
    "link_failure_prob": 0.02,
    "max_sharpness": 20.0,  # smooth max over time; 0 = hard max
    "connectivity_every": 5,  # lambda_2 at every 5th step (4 Hz); 1 = every step
    "failure_level": 20.0,
}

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
}

SMOKE = {
    "n": 3,  # drones
    "n_free": 2,
    "duration": 1.0,  # 20 steps
    "wind_hidden": 4,
    "rounds": 3,
    "substeps": 2,
    "quench_rounds": 0,
    "n_designs": 2,
    "n_failures": 2,
    "test_samples": 8,
    "stress_samples": 64,
    "stress_batch": 64,
}


def make_env(params: Mapping[str, Any]) -> FormationEnv:
    return FormationEnv(
        n=int(params["n"]),
        n_free=int(params["n_free"]),
        width=float(params["width"]),
        height=float(params["height"]),
        radius=float(params["radius"]),
        duration=float(params["duration"]),
        dt=float(params["dt"]),
        mass=float(params["mass"]),
        kp=float(params["kp"]),
        kd=float(params["kd"]),
        max_wind_force=float(params["max_wind_force"]),
        wind_hidden=int(params["wind_hidden"]),
        wind_weight_std=float(params["wind_weight_std"]),
        link_failure_prob=float(params["link_failure_prob"]),
        max_sharpness=float(params["max_sharpness"]),
        connectivity_every=int(params["connectivity_every"]),
    )


def make_problem(params: Mapping[str, Any]) -> Problem:
    env = make_env(params)
    return Problem(
        cost=env.cost,
        design_prior=env.design_prior(),
        failure_prior=env.failure_prior(),
        failure_level=float(params["failure_level"]),
        name=f"formation-{env.n}",
    )


# -- recording -----------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def _batched_rollout(env):
    """One compiled rollout of a design against a batch of failures, shared by both stages."""
    return jax.jit(jax.vmap(env.rollout, in_axes=(None, 0)))


FRAMES = 60  # frames on the time timeline per stage
WIND_GRID = 15  # arrows per side


@functools.lru_cache(maxsize=4)
def _adjacency_over_time(env):
    """Compiled ``a_ij`` for a stack of frames (F, n, 2) and one failure's link parameters."""

    def adjacency(frames, links):
        strengths = env.strengths(links)
        return jax.vmap(lambda p: soft_adjacency(p, strengths, env.radius, env.adjacency_sharpness))(frames)

    return jax.jit(adjacency)


def _draw_stage(stage: str, env: FormationEnv, design, failures) -> None:
    import rerun as rr

    from mjx_robust.recording import cost_colors

    design = jnp.asarray(design)
    rollout = _batched_rollout(env)(design, failures)
    costs = np.asarray(rollout.cost, dtype=np.float64)
    positions = np.asarray(rollout.positions)  # (n_fail, T, n, 2)
    colours = cost_colors(costs)
    order = np.argsort(-costs)
    worst = int(order[0])

    w, h = env.width / 2, env.height / 2
    rr.log(f"{stage}/arena", rr.LineStrips2D([[[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]]], colors=[[200, 200, 200]]), static=True)
    rr.log(f"{stage}/goal", rr.Points2D([env.goal()], radii=0.06, colors=[[0, 180, 0]], labels=["goal (COM)"]), static=True)
    curve = bernstein_basis(env.n_free + 1, np.linspace(0.0, 1.0, 101)).astype(np.float32)
    planned = np.asarray(bezier_points(curve, env.control_points(design))).transpose(1, 0, 2)
    rr.log(f"{stage}/planned", rr.LineStrips2D(planned, colors=[[30, 120, 255]], radii=0.005), static=True)
    rr.log(f"{stage}/control_points", rr.Points2D(np.asarray(design).reshape(-1, 2), colors=[[30, 120, 255]], radii=0.02), static=True)
    for rank, k in enumerate(order):
        rr.log(
            f"{stage}/paths/failure_{rank:02d}",
            rr.LineStrips2D(positions[k].transpose(1, 0, 2), colors=[colours[k]], radii=0.006, labels=[f"J = {costs[k]:.3f}"]),
            static=True,
        )
    lam_min = np.asarray(rollout.connectivity).min(axis=1)
    rr.log(
        f"{stage}/costs",
        rr.TextDocument("\n".join(f"failure {r:02d}: J = {costs[k]:.4f}, min lambda_2 = {lam_min[k]:.4f}" for r, k in enumerate(order))),
        static=True,
    )

    # the worst failure's wind field (static arrows)
    worst_y = jax.tree.map(lambda leaf: leaf[worst], failures)
    gx, gy = np.meshgrid(np.linspace(-w, w, WIND_GRID), np.linspace(-h, h, WIND_GRID))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32)
    force = np.asarray(jax.jit(wind_force, static_argnums=2)(worst_y["wind"], jnp.asarray(grid), env.max_wind_force))
    scale = 0.8 * (2 * w / WIND_GRID) / max(env.max_wind_force, 1e-9)  # a 0.5 N arrow spans 0.8 grid cells
    rr.log(f"{stage}/wind", rr.Arrows2D(origins=grid, vectors=force * scale, colors=[[120, 120, 120]]), static=True)

    # drones and their communication graph over time (worst failure)
    steps = positions.shape[1]
    frames = np.unique(np.linspace(0, steps - 1, min(FRAMES, steps)).round().astype(int))
    i, j = np.triu_indices(env.n, k=1)
    lam = np.asarray(rollout.connectivity[worst])
    adj = np.asarray(_adjacency_over_time(env)(jnp.asarray(positions[worst, frames]), jnp.asarray(worst_y["links"])))
    for f, a_f in zip(frames, adj):
        p = positions[worst, f]
        a = a_f[i, j]
        keep = a > 0.02
        rr.set_time("time", duration=float((f + 1) * env.dt))
        alpha = (np.clip(a[keep], 0.0, 1.0) * 255).astype(np.uint8)
        edge_colours = np.stack([np.full_like(alpha, 20), np.full_like(alpha, 20), np.full_like(alpha, 20), alpha], axis=-1)
        strips = np.stack([p[i[keep]], p[j[keep]]], axis=1)
        rr.log(f"{stage}/graph/edges", rr.LineStrips2D(strips, colors=edge_colours, radii=0.01))
        rr.log(f"{stage}/graph/drones", rr.Points2D(p, radii=0.05, colors=[colours[worst]], labels=[str(d) for d in range(env.n)]))
    for f, value in zip(env.connectivity_steps(), lam):
        rr.set_time("time", duration=float((f + 1) * env.dt))
        rr.log(f"{stage}/lambda_2", rr.Scalars(float(value)))
    rr.reset_time()


def record(scenario, artifacts) -> None:
    """Planned and flown paths coloured by cost, wind arrows, the graph over time, the goal."""
    env = make_env(scenario.params)
    _draw_stage("before", env, artifacts.initial_design, artifacts.initial_failures)
    _draw_stage("after", env, artifacts.design, artifacts.failures)


def _spec(name: str, description: str, **params: Any) -> ScenarioSpec:
    return ScenarioSpec(
        name=name,
        description=description,
        params={**PARAM_DEFAULTS, **params},
        run=dict(RUN),
        make_problem=make_problem,
        record=record,
        smoke=dict(SMOKE),
    )


SCENARIOS = [
    _spec(
        "formation-5",
        "5 drones fly to a goal in an MLP wind field, keeping lambda_2 of their comm graph up (J >= 20: comm graph collapses)",
    ),
    _spec("formation-10", "10 drones fly to a goal in an MLP wind field, keeping lambda_2 of their comm graph up", n=10, n_free=5),
]
