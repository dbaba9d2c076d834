"""Rare events with known probabilities, for validating the estimators of :mod:`mjx_robust.estimate`.

One problem per dimension ``d``, ``y ~ N(0, I_d)``, whose *design* selects the event (so
every event of one dimension shares one compiled estimator):

``J(x, y) = max(max_k (b_k . y - t_k), w |y|^2 - r2)``, failure iff ``J >= 0``,

with ``x = {"normals": b (K, d), "offsets": t (K,), "w": w, "r2": r2}``. Inactive pieces
have ``b = 0`` and a huge offset. The designs below give:

* :func:`linear_design`: ``a . y >= t`` with ``|a| = 1``: ``P = Phi(-t)``;
* :func:`sphere_design`: ``|y|^2 >= r^2``: ``P = Pr[chi2_d >= r^2]``;
* :func:`four_regions_design`: ``y_1 >= t_1``, ``y_1 <= -t_2``, ``y_2 >= t_3``, ``y_2 <= -t_4``:
  four separated failure regions with ``P_k = Phi(-t_k)`` each.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from mjx_robust import priors
from mjx_robust.problem import Problem

__all__ = ["PIECES", "rare_event_problem", "linear_design", "sphere_design", "four_regions_design", "region_of"]

PIECES = 4
_OFF = 1.0e4  # the offset of an inactive piece: its J is -1e4


@functools.lru_cache(maxsize=8)
def rare_event_problem(dim: int) -> Problem:
    """The closed-form family in dimension ``dim`` (see the module docstring); one object per
    ``dim``, so estimators compiled for it are reused."""

    def cost(x, y):
        affine = jnp.max(x["normals"] @ y - x["offsets"])
        return jnp.maximum(affine, x["w"] * jnp.sum(y * y) - x["r2"])

    design_shape = {"normals": (PIECES, dim), "offsets": (PIECES,), "w": (), "r2": ()}
    return Problem(
        cost=cost,
        design_prior=priors.Joint({k: priors.Normal(0.0, 1.0, shape=s) for k, s in design_shape.items()}),
        failure_prior=priors.Normal(0.0, 1.0, shape=(dim,)),
        failure_level=0.0,
        name=f"rare-events-{dim}",
    )


def _design(dim: int, normals=None, offsets=None, w: float = 0.0, r2: float = _OFF) -> dict:
    b = np.zeros((PIECES, dim), np.float32) if normals is None else np.asarray(normals, np.float32)
    t = np.full(PIECES, _OFF, np.float32) if offsets is None else np.asarray(offsets, np.float32)
    return {"normals": jnp.asarray(b), "offsets": jnp.asarray(t), "w": jnp.float32(w), "r2": jnp.float32(r2)}


def linear_design(dim: int, p: float) -> tuple[dict, float]:
    """``a . y >= t`` with ``a = (1, ..., 1) / sqrt(d)`` and ``t = -Phi^{-1}(p)``; returns (design, exact P)."""
    from scipy.stats import norm

    b = np.zeros((PIECES, dim))
    b[0] = 1.0 / math.sqrt(dim)
    t = np.full(PIECES, _OFF)
    t[0] = -norm.ppf(p)
    return _design(dim, b, t), float(norm.sf(np.float32(t[0])))


def sphere_design(dim: int, p: float) -> tuple[dict, float]:
    """``|y|^2 >= r^2`` with ``r^2`` the chi-square(d) upper ``p`` quantile; returns (design, exact P)."""
    from scipy.stats import chi2

    r2 = float(np.float32(chi2.isf(p, dim)))
    return _design(dim, w=1.0, r2=r2), float(chi2.sf(r2, dim))


def four_regions_design(dim: int, probs: Sequence[float]) -> tuple[dict, float, np.ndarray]:
    """Failure iff ``y_1 >= t_1`` or ``-y_1 >= t_2`` or ``y_2 >= t_3`` or ``-y_2 >= t_4``, ``t_k = -Phi^{-1}(p_k)``.

    Returns (design, exact P, share of each region among failures, ``p_k / sum p``). The
    regions on ``y_1`` and on ``y_2`` overlap only in corners of probability ``<= max p^2``,
    so the shares are exact to a relative ``max p``; :func:`region_of` puts a corner failure
    in the region of its larger margin.
    """
    from scipy.stats import norm

    if dim < 2 or len(probs) != PIECES:
        raise ValueError("four regions need dim >= 2 and four probabilities")
    b = np.zeros((PIECES, dim))
    b[0, 0], b[1, 0], b[2, 1], b[3, 1] = 1.0, -1.0, 1.0, -1.0
    t = np.asarray([-norm.ppf(q) for q in probs], dtype=np.float32)
    pk = norm.sf(t.astype(np.float64))
    pa, pb = pk[0] + pk[1], pk[2] + pk[3]
    total = pa + pb - pa * pb
    shares = pk / pk.sum()
    return _design(dim, b, t), float(total), shares


def region_of(design: dict, ys: np.ndarray) -> np.ndarray:
    """The failing piece (largest margin) of each sample ``ys`` (n, d); ``-1`` where none fails."""
    b, t = np.asarray(design["normals"]), np.asarray(design["offsets"])
    margins = np.asarray(ys) @ b.T - t
    return np.where(margins.max(1) >= 0, margins.argmax(1), -1)
