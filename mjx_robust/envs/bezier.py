"""Bezier curves in the Bernstein form, evaluated as one matrix product.

A curve with control points ``p_0 .. p_n`` is
``x(s) = sum_j C(n, j) (1 - s)^(n - j) s^j p_j`` for ``s`` in [0, 1]. For a fixed
set of sample times the Bernstein weights form a constant matrix ``B`` (times x
control points), computed once in NumPy; evaluating every robot's curve at every
time is then ``B @ points``, which is cheap to differentiate and vectorises over
robots and chains.
"""

from __future__ import annotations

from math import comb

import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ConfigError

__all__ = ["bernstein_basis", "bezier_points", "bezier"]


def bernstein_basis(n_control: int, s: np.ndarray) -> np.ndarray:
    """Bernstein weights ``B[k, j] = C(n, j) (1 - s_k)^(n - j) s_k^j`` with ``n = n_control - 1``.

    Args:
      n_control: number of control points (degree + 1), at least 1.
      s: curve parameters in [0, 1], shape (T,).

    Returns:
      float64 array of shape (T, n_control); each row sums to 1.
    """
    if n_control < 1:
        raise ConfigError(f"a Bezier curve needs at least 1 control point; got {n_control}")
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    if np.any(s < 0) or np.any(s > 1):
        raise ConfigError("Bezier curve parameters must lie in [0, 1]")
    n = n_control - 1
    j = np.arange(n_control)
    coeffs = np.array([comb(n, int(k)) for k in j], dtype=np.float64)
    return coeffs * (1.0 - s[:, None]) ** (n - j) * s[:, None] ** j


def bezier_points(basis: np.ndarray | jnp.ndarray, points: jnp.ndarray) -> jnp.ndarray:
    """Evaluate curves at the basis' sample times.

    Args:
      basis: (T, P) Bernstein weights from :func:`bernstein_basis`.
      points: control points, shape (..., P, D) (e.g. robots x points x 2).

    Returns:
      positions of shape (T, ..., D): time first, ready for ``lax.scan``.
    """
    basis = jnp.asarray(basis, points.dtype)
    return jnp.einsum("tp,...pd->t...d", basis, points)


def bezier(points: jnp.ndarray, s: np.ndarray) -> jnp.ndarray:
    """Convenience: ``bezier_points(bernstein_basis(P, s), points)``."""
    return bezier_points(bernstein_basis(points.shape[-2], s), points)
