"""Robots that track reference paths: saturated single integrators and PD double integrators.

Both roll out with ``jax.lax.scan`` over precomputed targets (time first), so the
whole swarm (and, under ``vmap``, every chain) advances in one vectorised step.

* :func:`track_single_integrator`: ``p_{k+1} = p_k + dt * sat(gain (r_k - p_k))``,
  where ``sat`` rescales a velocity to at most ``max_speed`` (a proportional
  controller with velocity saturation, as on the Robotarium's robots).
* :func:`track_double_integrator`: ``m a = kp (r_k - p_k) - kd v_k + f(p_k)`` integrated
  with semi-implicit Euler (``v`` first, then ``p`` with the new ``v``).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

__all__ = ["saturate", "track_single_integrator", "track_double_integrator"]


def saturate(v: jax.Array, max_speed: float, eps: float = 1e-12) -> jax.Array:
    """Scale each row vector ``v[..., :]`` so that its norm is at most ``max_speed``.

    ``v * max_speed / max(|v|_eps, max_speed)`` with ``|v|_eps = sqrt(|v|^2 + eps) >= |v|``,
    so the result's norm never exceeds ``max_speed`` and the gradient stays finite at 0.
    """
    norm = jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True) + eps)
    return v * (max_speed / jnp.maximum(norm, max_speed))


def track_single_integrator(
    start: jax.Array,
    targets: jax.Array,
    dt: float,
    gain: float,
    max_speed: float,
    unroll: int = 1,
) -> jax.Array:
    """Roll out saturated proportional tracking.

    Args:
      start: initial positions, shape (..., D).
      targets: reference positions r_k at each step, shape (T, ..., D).
      dt: time step (s); gain: proportional gain (1/s); max_speed: speed cap (m/s).

    Returns:
      positions p_1 .. p_T, shape (T, ..., D).
    """

    def step(p, r):
        p = p + dt * saturate(gain * (r - p), max_speed)
        return p, p

    _, path = jax.lax.scan(step, start, targets, unroll=unroll)
    return path


def track_double_integrator(
    start: jax.Array,
    targets: jax.Array,
    dt: float,
    kp: float,
    kd: float,
    mass: float,
    force: Callable[[jax.Array], jax.Array] | None = None,
    start_velocity: jax.Array | None = None,
    unroll: int = 1,
) -> tuple[jax.Array, jax.Array]:
    """Roll out PD tracking of a double integrator under an external force field.

    Args:
      start: initial positions, shape (N, D).
      targets: reference positions at each step, shape (T, N, D).
      dt: time step (s); kp (N/m), kd (N s/m): PD gains; mass (kg).
      force: ``f(positions (N, D)) -> forces (N, D)``, e.g. wind drag; None = no force.
      start_velocity: initial velocities (default zero).

    Returns:
      (positions, velocities) after each step, each of shape (T, N, D).
    """
    v0 = jnp.zeros_like(start) if start_velocity is None else start_velocity

    def step(carry, r):
        p, v = carry
        f = kp * (r - p) - kd * v
        if force is not None:
            f = f + force(p)
        v = v + dt * f / mass
        p = p + dt * v
        return (p, v), (p, v)

    _, (path, vel) = jax.lax.scan(step, (start, v0), targets, unroll=unroll)
    return path, vel
