"""Communication graphs: soft adjacency, the Laplacian and its algebraic connectivity.

``lambda_2(L)``, the second-smallest eigenvalue of the Laplacian ``L = D - A``, is 0
exactly when the graph is disconnected. Two numerical points:

* ``L 1 = 0`` always, so the smallest eigenvalue is the trivial 0 with eigenvector
  ``1``. We project it out: with ``Q`` an orthonormal basis of ``1``'s complement
  (fixed, built once), ``lambda_2(L) = lambda_min(Q^T L Q)``. This avoids picking
  the wrong one of two near-zero eigenvalues when the graph falls apart.
* The gradient of an eigenvalue through ``eigh``'s generic rule also differentiates
  the eigenvectors, whose tangents divide by eigenvalue gaps: for a repeated
  eigenvalue (a complete graph with equal weights has ``lambda_2 = ... = lambda_n``)
  that is 1/0. :func:`eigvalsh_safe` has its own JVP that uses only the eigenvalue
  part, ``d lambda_k = v_k^T dL v_k``, which is finite for any symmetric matrix; at a
  repeated eigenvalue it returns the derivative along the eigenvector that LAPACK
  chose, a one-sided directional derivative (an element of the Clarke generalised
  gradient), which is what a sampler needs. Away from repeats it is the exact
  gradient (tested against finite differences).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "pair_indices",
    "soft_adjacency",
    "laplacian",
    "complement_basis",
    "eigvalsh_safe",
    "algebraic_connectivity",
]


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
        raise ValueError("a graph needs at least 2 nodes for lambda_2")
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
