"""Pieces the pure-JAX systems share: Bezier paths, tracking integrators, smooth min/max, graphs.

**Bezier curves** in the Bernstein form, evaluated as one matrix product. A curve with
control points ``p_0 .. p_n`` is ``x(s) = sum_j C(n, j) (1 - s)^(n - j) s^j p_j`` for ``s`` in
[0, 1]. For a fixed set of sample times the Bernstein weights form a constant matrix ``B``
(times x control points), computed once in NumPy; evaluating every robot's curve at every
time is then ``B @ points``, cheap to differentiate and vectorised over robots and chains.

**Tracking integrators** roll out with ``jax.lax.scan`` over precomputed targets (time
first), so a swarm (and, under ``vmap``, every chain) advances in one vectorised step:
:func:`track_single_integrator`, ``p_{k+1} = p_k + dt * sat(gain (r_k - p_k))`` where ``sat``
caps the speed (a proportional controller with velocity saturation, as on the Robotarium's
robots); :func:`track_double_integrator`, ``m a = kp (r_k - p_k) - kd v_k + f(p_k)`` with
semi-implicit Euler.

**Smooth relaxations**: ``softmin_b(v) = -(1/b) logsumexp(-b v)`` is the paper's smooth
minimum, in ``[min v - log(N)/b, min v]``; ``softmax_b`` mirrors it; :func:`safe_norm` has a
finite gradient at 0.

**Communication graphs**: soft adjacency, the Laplacian and its algebraic connectivity
``lambda_2(L)``, 0 exactly when the graph is disconnected. ``L 1 = 0`` always, so the
trivial eigenvalue is projected out: with ``Q`` an orthonormal basis of ``1``'s complement,
``lambda_2(L) = lambda_min(Q^T L Q)``. The gradient of an eigenvalue through ``eigh``'s
generic rule divides by eigenvalue gaps (1/0 at a repeated eigenvalue, e.g. a complete
graph with equal weights): :func:`eigvalsh_safe` has its own JVP, ``d lambda_k = v_k^T dL v_k``,
finite for any symmetric matrix; at a repeat it is the derivative along the eigenvector
LAPACK chose (an element of the Clarke generalised gradient), elsewhere the exact gradient
(tested against finite differences).
"""

from __future__ import annotations

from collections.abc import Callable
from math import comb

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ConfigError

__all__ = [
    "bernstein_basis",
    "bezier_points",
    "bezier",
    "saturate",
    "track_single_integrator",
    "track_double_integrator",
    "softmin",
    "softmax",
    "safe_norm",
    "pair_indices",
    "soft_adjacency",
    "laplacian",
    "complement_basis",
    "eigvalsh_safe",
    "algebraic_connectivity",
]


# -- Bezier curves -------------------------------------------------------------------------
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


# -- tracking integrators ------------------------------------------------------------------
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


# -- smooth min / max ----------------------------------------------------------------------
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


# -- communication graphs ------------------------------------------------------------------


def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the ``n (n - 1) / 2`` unordered pairs ``i < j``."""
    return np.triu_indices(n, k=1)


def soft_adjacency(positions: jax.Array, strengths: jax.Array, radius: float, sharpness: float = 20.0) -> jax.Array:
    """``a_ij = s_ij sigmoid(sharpness (R^2 - d_ij^2))`` for ``i != j``, 0 on the diagonal.

    Args:
      positions: (N, D) node positions.
      strengths: (N, N) symmetric link strengths ``s_ij``.
      radius: communication radius R (m); sharpness in 1/m^2.
    """
    diff = positions[:, None, :] - positions[None, :, :]
    d2 = jnp.sum(diff * diff, axis=-1)
    n = positions.shape[0]
    off = 1.0 - jnp.eye(n, dtype=positions.dtype)
    return strengths * jax.nn.sigmoid(sharpness * (radius**2 - d2)) * off


def laplacian(adjacency: jax.Array) -> jax.Array:
    """``L = diag(A 1) - A``."""
    return jnp.diag(jnp.sum(adjacency, axis=-1)) - adjacency


def complement_basis(n: int) -> np.ndarray:
    """An (n, n-1) orthonormal basis of the vectors orthogonal to ``(1, ..., 1)``."""
    if n < 2:
        raise ConfigError("a graph needs at least 2 nodes for lambda_2")
    ones = np.ones((n, 1)) / np.sqrt(n)
    q, _ = np.linalg.qr(np.hstack([ones, np.eye(n)[:, : n - 1]]))
    basis = q[:, 1:n]
    # QR returns an orthonormal basis whose first column spans 1; the rest span its complement.
    assert np.allclose(basis.T @ np.ones(n), 0.0, atol=1e-12)
    return basis


@jax.custom_jvp
def eigvalsh_safe(matrix: jax.Array) -> jax.Array:
    """Ascending eigenvalues of a symmetric matrix, with a JVP that stays finite at repeats."""
    return jnp.linalg.eigvalsh(matrix)


@eigvalsh_safe.defjvp
def _eigvalsh_safe_jvp(primals, tangents):
    (matrix,), (dmatrix,) = primals, tangents
    w, v = jnp.linalg.eigh(matrix)
    w = jax.lax.stop_gradient(w)
    v = jax.lax.stop_gradient(v)
    dsym = 0.5 * (dmatrix + jnp.swapaxes(dmatrix, -1, -2))
    dw = jnp.einsum("...ik,...ij,...jk->...k", v, dsym, v)
    return w, dw


def algebraic_connectivity(lap: jax.Array, basis: np.ndarray | jax.Array | None = None) -> jax.Array:
    """``lambda_2`` of a Laplacian (..., N, N) as ``lambda_min(Q^T L Q)``."""
    n = lap.shape[-1]
    q = jnp.asarray(complement_basis(n) if basis is None else basis, lap.dtype)
    reduced = jnp.einsum("ia,...ij,jb->...ab", q, lap, q)
    return eigvalsh_safe(reduced)[..., 0]
