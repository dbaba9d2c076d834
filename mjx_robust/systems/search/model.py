"""Multi-robot search-evasion (the paper's appendix, "Search-Evasion Problem Definition").

``n_seek`` seekers (the design) and ``n_hide`` hiders (exogenous) each follow a Bezier
curve with ``n_control`` (5) control points in a ``width x height`` arena centred at
the origin. Each robot is a single integrator that tracks its curve with a
proportional controller saturated at ``max_speed``:

    p_{k+1} = p_k + dt * sat(gain * (x(t_k / T) - p_k)),   |sat(v)| <= max_speed.

Robots start at fixed places, as in the authors' set-up: seekers spread along the
left edge, hiders along the right edge (``start_margin`` in from the wall); every
control point, the first included, is free, so ``dim x = n_seek * n_control * 2``
(6 seekers: 60) and ``dim y = n_hide * n_control * 2`` (10 hiders: 100).

Cost (the paper's): for each hider, the smooth minimum over time of the smooth minimum
over seekers of the hider-seeker distance, minus the sensing range ``r``, summed over
hiders:

    J = sum_i [ softmin_t softmin_j |h_i(t) - s_j(t)| - r ],   softmin = -(1/b) logsumexp(-b .)

Two nested softmins with the same ``b`` equal one softmin over (t, j), which is how it
is computed. ``J`` is what the hiders maximise: high J = hiders stay far from every
seeker = the search failed. Each term lies within ``log(T n_seek) / b`` (0.09 m for
1000 steps, 6 seekers, b = 100) below the hider's true closest approach minus r.

Failure (the paper's, ``failure = "any"``): *some hider escapes detection*, i.e. some
hider's true closest approach to every seeker over the whole game exceeds ``r``. The exact
closest approaches are an auxiliary output of :meth:`SearchEnv.cost_and_outputs` (no
gradient flows through them); the failure margin is ``max_i closest_i - r``.
``failure = "sum"`` keeps the older ``J >= failure_level`` (the hiders escape on average).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ConfigError
from mjx_robust.systems.common import bernstein_basis, bezier_points, track_single_integrator

__all__ = ["SearchEnv", "SearchRollout", "soft_closest_approach", "closest_approach", "FAILURES"]

FAILURES = ("any", "sum")


def _block_logsumexp(a: jax.Array, b_: jax.Array, sharpness: float) -> jax.Array:
    """logsumexp over (time, b-robots) of -sharpness * distance, per a-robot: (n_a,)."""
    # layout (n_a, n_b, time): time is the long, contiguous axis
    dx = a[..., 0].T[:, None, :] - b_[..., 0].T[None, :, :]
    dy = a[..., 1].T[:, None, :] - b_[..., 1].T[None, :, :]
    d = jnp.sqrt(dx * dx + dy * dy + 1e-12)
    return jax.nn.logsumexp(-sharpness * d, axis=(1, 2))


def soft_closest_approach(a: jax.Array, b_: jax.Array, sharpness: float, chunk: int = 50) -> jax.Array:
    """For each robot of group ``a``, ``softmin`` over time and over group ``b`` of their distance.

    Args:
      a: (T, n_a, 2) positions; b_: (T, n_b, 2) positions at the same times.
      sharpness: b of ``softmin = -(1/b) logsumexp(-b .)`` (1/m).
      chunk: time steps per block.

    Returns:
      (n_a,) smooth closest approaches (m).

    The distances are computed block by block in a ``lax.scan`` with a running
    ``logaddexp``, and each block is rematerialised in the backward pass
    (``jax.checkpoint``), so neither pass holds a (T, n_a, n_b) array: on CPU this
    makes the gradient several times faster than the one-shot formula, which is
    memory-bound. The value is the same up to float rounding (tested).
    """
    steps = a.shape[0]
    chunk = max(1, min(int(chunk), steps))
    n_full = steps // chunk
    acc = jnp.full((a.shape[1],), -jnp.inf, a.dtype)
    if n_full:
        head = n_full * chunk
        blocks_a = a[:head].reshape(n_full, chunk, *a.shape[1:])
        blocks_b = b_[:head].reshape(n_full, chunk, *b_.shape[1:])

        @jax.checkpoint
        def body(acc, blocks):
            return jnp.logaddexp(acc, _block_logsumexp(blocks[0], blocks[1], sharpness)), None

        acc, _ = jax.lax.scan(body, acc, (blocks_a, blocks_b))
    if steps > n_full * chunk:
        tail = n_full * chunk
        acc = jnp.logaddexp(acc, _block_logsumexp(a[tail:], b_[tail:], sharpness))
    return -acc / sharpness


def closest_approach(a: jax.Array, b_: jax.Array) -> jax.Array:
    """For each robot of group ``a`` (T, n_a, 2), its exact minimum distance over time to any robot of ``b_``: (n_a,)."""
    d2 = jnp.sum((a[:, :, None, :] - b_[:, None, :, :]) ** 2, axis=-1)  # (T, n_a, n_b)
    return jnp.sqrt(jnp.min(d2, axis=(0, 2)))


class SearchRollout(NamedTuple):
    """Positions after each step, (T, n, 2), and each hider's margin (smooth closest approach - r)."""

    seekers: jax.Array
    hiders: jax.Array
    margins: jax.Array  # (n_hide,)


@dataclasses.dataclass(frozen=True)
class SearchEnv:
    """The search-evasion game and its scenario parameters; lengths in metres, times in seconds.

    An instance is the default configuration of a ``search-*`` scenario (overrides such as
    ``--set width=6.4`` replace its fields).
    """

    n_seek: int = 6
    n_hide: int = 10
    n_control: int = 5  # Bezier control points per robot
    width: float = 3.2  # arena, x in [-width/2, width/2]
    height: float = 2.0  # arena, y in [-height/2, height/2]
    start_margin: float = 0.2  # start positions this far in from the left/right walls
    duration: float = 100.0  # s
    dt: float = 0.1  # s
    max_speed: float = 0.2  # m/s, seekers and hiders
    gain: float = 1.0  # 1/s, proportional tracking gain
    sensing_range: float = 0.5  # m
    sharpness: float = 100.0  # b of the smooth minimum, 1/m
    unroll: int = 1  # lax.scan unroll (speed only; 1 compiles fastest at no measured cost)
    chunk: int = 50  # time steps per block of the distance computation (speed only)
    prior_sharpness: float = 50.0  # SmoothUniform wall steepness of both priors, in units of 1/(side length)
    failure: str = "any"  # any: some hider's true closest approach > r (paper) | sum: J >= failure_level
    failure_level: float = 0.0  # with failure="sum": J >= this is a failure

    def __post_init__(self) -> None:
        for name in ("n_seek", "n_hide"):
            if getattr(self, name) < 1:
                raise ConfigError(f"search: {name} must be >= 1; got {getattr(self, name)}")
        if self.chunk < 1 or self.unroll < 1:
            raise ConfigError(f"search: chunk and unroll must be >= 1; got chunk={self.chunk}, unroll={self.unroll}")
        if self.n_control < 2:
            raise ConfigError(f"search: n_control must be >= 2; got {self.n_control}")
        for name in ("width", "height", "duration", "dt", "max_speed", "gain", "sharpness"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"search: {name} must be a positive number; got {value}")
        if self.sensing_range < 0:
            raise ConfigError(f"search: sensing_range must be >= 0; got {self.sensing_range}")
        if not 0 <= self.start_margin < min(self.width, self.height) / 2:
            raise ConfigError(f"search: start_margin must be in [0, min(width, height)/2); got {self.start_margin}")
        if self.steps < 1:
            raise ConfigError(f"search: duration/dt gives {self.steps} steps; need at least 1")
        if not self.prior_sharpness > 0:
            raise ConfigError(f"search: prior_sharpness must be > 0; got {self.prior_sharpness}")
        if self.failure not in FAILURES:
            raise ConfigError(f"search: failure must be one of {', '.join(FAILURES)}; got {self.failure!r}")
        if self.gain * self.dt > 1.0:
            raise ConfigError(f"search: gain*dt = {self.gain * self.dt} > 1 overshoots the target every step")

    # -- static pieces -------------------------------------------------------------
    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def times(self) -> np.ndarray:
        """t_k = k dt, k = 0 .. steps-1: the times at which targets are read."""
        return np.arange(self.steps) * self.dt

    def basis(self) -> np.ndarray:
        return bernstein_basis(self.n_control, np.clip(self.times / self.duration, 0.0, 1.0)).astype(np.float32)

    def _column(self, n: int, x: float) -> np.ndarray:
        half_h = self.height / 2 - self.start_margin
        ys = np.linspace(-half_h, half_h, n) if n > 1 else np.zeros(1)
        return np.stack([np.full(n, x), ys], axis=-1).astype(np.float32)

    def seeker_start(self) -> np.ndarray:
        return self._column(self.n_seek, -self.width / 2 + self.start_margin)

    def hider_start(self) -> np.ndarray:
        return self._column(self.n_hide, self.width / 2 - self.start_margin)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of one control point: the arena."""
        return (np.array([-self.width / 2, -self.height / 2]), np.array([self.width / 2, self.height / 2]))

    # -- dynamics and cost -----------------------------------------------------------
    def paths(self, control_points: jax.Array, start: np.ndarray) -> jax.Array:
        """Positions (T, n, 2) of robots with control points (n, P, 2) starting at ``start``."""
        targets = bezier_points(self.basis(), control_points)
        return track_single_integrator(jnp.asarray(start, control_points.dtype), targets, self.dt, self.gain, self.max_speed, self.unroll)

    def margins(self, seekers: jax.Array, hiders: jax.Array) -> jax.Array:
        """Each hider's smooth closest approach to any seeker, minus r: (n_hide,)."""
        return soft_closest_approach(hiders, seekers, self.sharpness, self.chunk) - self.sensing_range

    def rollout(self, x: jax.Array, y: jax.Array) -> SearchRollout:
        seekers = self.paths(x, self.seeker_start())
        hiders = self.paths(y, self.hider_start())
        return SearchRollout(seekers, hiders, self.margins(seekers, hiders))

    def cost(self, x: jax.Array, y: jax.Array) -> jax.Array:
        """J(x, y): seekers' control points x (n_seek, P, 2), hiders' y (n_hide, P, 2)."""
        return jnp.sum(self.rollout(x, y).margins)

    def cost_and_outputs(self, x: jax.Array, y: jax.Array) -> tuple[jax.Array, dict]:
        """``(J, {"closest": (n_hide,), "soft_margins": (n_hide,)})``: the cost, each hider's exact closest
        approach (m, no gradient) and its smooth closest approach minus r (the terms of J)."""
        r = self.rollout(x, y)
        closest = closest_approach(jax.lax.stop_gradient(r.hiders), jax.lax.stop_gradient(r.seekers))
        return jnp.sum(r.margins), {"closest": closest, "soft_margins": r.margins}

    def soft_failure_margin(self, cost: jax.Array, outputs: dict) -> jax.Array:
        """A differentiable stand-in for :meth:`failure_margin`: the smooth maximum over hiders
        (sharpness ``b``) of their smooth closest approaches minus ``r`` (``failure="sum"``: J - level)."""
        if self.failure == "sum":
            return cost - self.failure_level
        return jax.nn.logsumexp(self.sharpness * outputs["soft_margins"]) / self.sharpness

    def failure_margin(self, cost: jax.Array, outputs: dict) -> jax.Array:
        """The failure margin of an evaluated game (failure iff >= 0), per ``failure``."""
        if self.failure == "sum":
            return cost - self.failure_level
        return jnp.max(outputs["closest"]) - self.sensing_range
