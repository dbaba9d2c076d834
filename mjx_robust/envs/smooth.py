"""Smooth relaxations used by the multi-robot costs: softmin/softmax and a safe norm.

``softmin_b(v) = -(1/b) logsumexp(-b v)`` is the paper's smooth minimum: it lies in
``[min v - log(N)/b, min v]`` and tends to the minimum as ``b -> inf``; its gradient
is the softmax weights, so every element gets some of it. ``softmax_b`` is the
mirror image (``max v <= softmax_b(v) <= max v + log(N)/b``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["softmin", "softmax", "safe_norm"]


def softmin(v: jax.Array, b: float, axis=None) -> jax.Array:
    """``-(1/b) logsumexp(-b v)`` over ``axis`` (all axes by default)."""
    return -jax.nn.logsumexp(-b * v, axis=axis) / b


def softmax(v: jax.Array, b: float, axis=None) -> jax.Array:
    """``(1/b) logsumexp(b v)`` over ``axis`` (all axes by default)."""
    return jax.nn.logsumexp(b * v, axis=axis) / b


def safe_norm(v: jax.Array, axis: int = -1, eps: float = 1e-12) -> jax.Array:
    """``sqrt(|v|^2 + eps)``: the Euclidean norm with a finite gradient at ``v = 0``.

    It over-estimates ``|v|`` by at most ``sqrt(eps)`` (1e-6 by default).
    """
    return jnp.sqrt(jnp.sum(v * v, axis=axis) + eps)
