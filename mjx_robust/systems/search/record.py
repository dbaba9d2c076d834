"""The search game's rerun drawing: arena, seekers' planned and flown paths, hider paths by cost."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.recording import cost_colors
from mjx_robust.systems.common import bernstein_basis, bezier_points
from mjx_robust.systems.search.model import SearchEnv

__all__ = ["record"]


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
    env = scenario.params
    _draw_stage("before", env, artifacts.initial_design, artifacts.before_failures)
    _draw_stage("after", env, artifacts.design, artifacts.failures)
