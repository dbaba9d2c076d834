"""The formation's rerun drawing: paths by cost, the worst wind field, the comm graph over time."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.recording import cost_colors
from mjx_robust.systems.common import bernstein_basis, bezier_points, soft_adjacency
from mjx_robust.systems.formation.model import FormationEnv, wind_force

__all__ = ["record"]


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
    env = scenario.params
    _draw_stage("before", env, artifacts.initial_design, artifacts.before_failures)
    _draw_stage("after", env, artifacts.design, artifacts.failures)
