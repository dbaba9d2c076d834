"""How much of the arena a search plan leaves unwatched: the "hiding places" of a seeker design.

:func:`uncovered_fraction` lays a grid of points over the arena and counts the points that no
seeker ever comes within its sensing range of, over the whole game (the seekers' trajectories
are the game's own, :meth:`SearchEnv.paths`). A hider that stays at such a point is never
detected, so the fraction is a design-only measure of the plan's escape routes, next to the
stress test's escape rate over random hider plans. Cheap: one trajectory rollout and a numpy
distance pass in blocks of time steps.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from mjx_robust.errors import ConfigError

__all__ = ["uncovered_fraction", "arena_grid", "env_from_params"]


def arena_grid(width: float, height: float, spacing: float) -> np.ndarray:
    """Cell centres (N, 2) of a ``spacing`` grid over the arena ``[-w/2, w/2] x [-h/2, h/2]``."""
    if not spacing > 0:
        raise ConfigError(f"grid spacing must be > 0; got {spacing}")
    nx, ny = max(1, int(round(width / spacing))), max(1, int(round(height / spacing)))
    xs = (np.arange(nx) + 0.5) * (width / nx) - width / 2
    ys = (np.arange(ny) + 0.5) * (height / ny) - height / 2
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=-1)


def uncovered_fraction(env: Any, control_points: Any, spacing: float = 0.05, block: int = 100) -> float:
    """Fraction of the arena (on a ``spacing`` grid) farther than ``env.sensing_range`` from every
    seeker at every time step of the game, for the seekers' control points ``(n_seek, P, 2)``."""
    import jax.numpy as jnp

    x = np.asarray(control_points, dtype=np.float32)
    want = (env.n_seek, env.n_control, 2)
    if x.shape != want:
        raise ConfigError(f"seeker control points must have shape {want}; got {x.shape}")
    seekers = np.asarray(env.paths(jnp.asarray(x), env.seeker_start()), dtype=np.float64).reshape(-1, 2)  # (T * n_seek, 2)
    seekers = np.concatenate([np.asarray(env.seeker_start(), dtype=np.float64), seekers])
    points = arena_grid(env.width, env.height, spacing)
    r2 = float(env.sensing_range) ** 2
    covered = np.zeros(len(points), dtype=bool)
    for start in range(0, len(seekers), block):
        s = seekers[start : start + block]
        d2 = np.sum((points[:, None, :] - s[None, :, :]) ** 2, axis=-1)
        covered |= np.any(d2 <= r2, axis=1)
    return float(1.0 - covered.mean())


def env_from_params(params: Mapping[str, Any]):
    """The :class:`SearchEnv` of a run's recorded parameters (``summary.json``'s ``params``)."""
    from mjx_robust.systems.search.model import SearchEnv

    known = {f.name for f in dataclasses.fields(SearchEnv)}
    return SearchEnv(**{k: v for k, v in params.items() if k in known})
