"""Drone formation control in wind (the paper's appendix, "Formation Control Problem Definition").

``n`` drones (double integrators, mass ``mass``) track Bezier paths with a PD
controller, pushed by a wind field, and must reach a goal while staying connected
over a limited communication radius ``R``.

Design x: each drone's free Bezier control points, shape (n, n_free, 2). The curve of
drone i is ``[start_i, x_i1, ..., x_ik]``: its first control point is fixed at the
drone's start, so the drone begins on its path, and the free points are the design.
The paper's sizes, ``dim x = 30`` for 5 drones and ``100`` for 10, come out as
``n * n_free * 2`` with ``n_free = 3`` (a cubic curve) for 5 drones and ``n_free = 5``
(a quintic) for 10; no single number of control points gives both, so it is a parameter.

Exogenous y: ``{"wind": MLP weights, "links": (n (n - 1) / 2,)}``.

* Wind: a 3-layer perceptron 2 -> h -> h -> 2 on the drone's position with tanh after
  every layer, scaled so that the force saturates at ``max_wind_force`` (0.5 N):
  ``f(p) = F tanh(W3 tanh(W2 tanh(W1 p + b1) + b2) + b3)``. With ``h = 32`` that is
  1218 numbers (the authors' wind network).
* Wind weights and biases have prior N(0, ``wind_weight_std``^2) (default 1).
* Links: one number per unordered pair; strength ``s_ij = sigmoid(4 y_ij)`` and
  ``y_ij ~ N(mu, 1)`` with ``mu = -Phi^{-1}(0.02)``, so a link is failed
  (``y_ij < 0``, ``s_ij < 1/2``) with probability 2 %.

So ``dim y = 1218 + 10 = 1228`` for 5 drones and ``1218 + 45 = 1263`` for 10. The paper
states 1280 for both, which no single parametrisation reproduces, since the number of
links grows with n; the authors' code samples a full n x n matrix and symmetrises it
(1243 and 1318, and a per-link failure chance of 0.2 %, not 2 %, since the average of
two N(mu, 1) draws is negative less often); we keep one number per link.

Cost (the paper's, with a smooth maximum over time):

    J = 10 |COM_T - goal| + smoothmax_t 1 / (lambda_2(L_t) + 0.01)

with ``a_ij = s_ij sigmoid(20 (R^2 - d_ij^2))`` and ``L = D - A``. The maximum over the
600 steps is ``(1/b) logsumexp(b v)`` with ``b = max_sharpness`` (20, as in the authors'
code): it spreads the gradient over the near-worst instants instead of one, and exceeds
the hard maximum by at most ``log(600)/20 = 0.32``. ``max_sharpness = 0`` gives the hard max.

``lambda_2`` is evaluated every ``connectivity_every``-th step (default 5, i.e. at 4 Hz,
counted back from the last step). An eigen-decomposition per step dominates the cost
on CPU (LAPACK is called once per small matrix); the graph changes on a time scale of
seconds, and on 1000 prior samples the cost differs from the every-step one by at most
4 % (median 1.4 %) for a straight-line 5-drone design, mostly the smooth max's
``log(T)/b`` term, which shrinks with fewer instants. ``connectivity_every = 1`` is the
every-step cost.
``lambda_2`` uses :func:`mjx_robust.systems.common.algebraic_connectivity`, whose gradient
stays finite when eigenvalues repeat (a complete graph with equal weights).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import norm as _norm

from mjx_robust import priors
from mjx_robust.errors import ConfigError
from mjx_robust.systems.common import (
    algebraic_connectivity,
    bernstein_basis,
    bezier_points,
    complement_basis,
    laplacian,
    pair_indices,
    safe_norm,
    soft_adjacency,
    track_double_integrator,
)

__all__ = ["FormationEnv", "FormationRollout", "wind_force", "wind_shapes"]


def wind_shapes(hidden: int) -> dict[str, tuple[int, ...]]:
    """Shapes of the wind MLP's weights (2 -> hidden -> hidden -> 2)."""
    return {"w1": (2, hidden), "b1": (hidden,), "w2": (hidden, hidden), "b2": (hidden,), "w3": (hidden, 2), "b3": (2,)}


def wind_force(wind: dict, positions: jax.Array, max_force: float) -> jax.Array:
    """Wind force (N) on drones at ``positions`` (..., 2)."""
    h = jnp.tanh(positions @ wind["w1"] + wind["b1"])
    h = jnp.tanh(h @ wind["w2"] + wind["b2"])
    return max_force * jnp.tanh(h @ wind["w3"] + wind["b3"])


class FormationRollout(NamedTuple):
    positions: jax.Array  # (T, n, 2) after each step
    velocities: jax.Array  # (T, n, 2)
    connectivity: jax.Array  # lambda_2 at each evaluated step (every connectivity_every-th)
    com_error: jax.Array  # |COM_T - goal|
    cost: jax.Array


@dataclasses.dataclass(frozen=True)
class FormationEnv:
    """The formation problem and its scenario parameters; metres, seconds, kilograms, newtons.

    An instance is the default configuration of a ``formation-*`` scenario.
    """

    n: int = 5  # drones
    n_free: int = 3  # free Bezier control points per drone (the start is fixed)
    width: float = 3.2  # arena, x in [-width/2, width/2]
    height: float = 3.0  # arena, y in [-height/2, height/2]
    radius: float = 0.5  # communication radius R
    adjacency_sharpness: float = 20.0  # the 20 in sigmoid(20 (R^2 - d^2)), 1/m^2
    duration: float = 30.0  # s
    dt: float = 0.05  # s
    mass: float = 0.2  # kg
    kp: float = 10.0  # N/m
    kd: float = 5.0  # N s/m
    max_wind_force: float = 0.5  # N
    wind_hidden: int = 32  # width of the wind MLP's hidden layers
    wind_weight_std: float = 1.0  # prior std of every wind weight and bias
    link_failure_prob: float = 0.02  # prior P(y_ij < 0)
    link_sharpness: float = 4.0  # s_ij = sigmoid(link_sharpness * y_ij)
    com_weight: float = 10.0  # weight of |COM_T - goal|
    connectivity_eps: float = 1e-2  # the 1e-2 in 1 / (lambda_2 + 1e-2)
    max_sharpness: float = 20.0  # b of the smooth max over time; 0 = hard max
    connectivity_every: int = 5  # evaluate lambda_2 at every k-th step (1 = every step)
    unroll: int = 1  # lax.scan unroll (speed only; 1 compiles fastest)
    failure_level: float = 20.0  # J >= this is a failure

    def __post_init__(self) -> None:
        if self.n < 2:
            raise ConfigError(f"formation: need at least 2 drones; got n={self.n}")
        if self.n_free < 1:
            raise ConfigError(f"formation: n_free must be >= 1; got {self.n_free}")
        if self.connectivity_every < 1:
            raise ConfigError(f"formation: connectivity_every must be >= 1; got {self.connectivity_every}")
        if self.wind_hidden < 1:
            raise ConfigError(f"formation: wind_hidden must be >= 1; got {self.wind_hidden}")
        for name in (
            "width",
            "height",
            "radius",
            "adjacency_sharpness",
            "duration",
            "dt",
            "mass",
            "kp",
            "kd",
            "wind_weight_std",
            "link_sharpness",
            "connectivity_eps",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"formation: {name} must be a positive number; got {value}")
        for name in ("max_wind_force", "com_weight", "max_sharpness"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"formation: {name} must be a number >= 0; got {value}")
        if not 0 < self.link_failure_prob < 0.5:
            raise ConfigError(f"formation: link_failure_prob must be in (0, 0.5); got {self.link_failure_prob}")
        if 2 * self.radius >= min(self.width, self.height):
            raise ConfigError(f"formation: radius {self.radius} leaves no room in a {self.width} x {self.height} arena")
        if self.steps < 1:
            raise ConfigError(f"formation: duration/dt gives {self.steps} steps; need at least 1")

    # -- static pieces ---------------------------------------------------------------
    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.steps) * self.dt

    def connectivity_steps(self) -> np.ndarray:
        """Indices of the steps at which lambda_2 is evaluated: every k-th, counted back from the last."""
        return np.arange(self.steps)[::-1][:: self.connectivity_every][::-1].copy()

    @property
    def n_links(self) -> int:
        return self.n * (self.n - 1) // 2

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """Where control points may go: the arena less a margin R (as in the authors' set-up)."""
        half = np.array([self.width / 2 - self.radius, self.height / 2 - self.radius])
        return -half, half

    def start(self) -> np.ndarray:
        """Drones start in a column at the left of the box, spaced evenly."""
        lo, hi = self.box()
        ys = np.linspace(lo[1], hi[1], self.n)
        return np.stack([np.full(self.n, lo[0]), ys], axis=-1).astype(np.float32)

    def goal(self) -> np.ndarray:
        """Goal of the centre of mass: the right edge of the box, centred."""
        _, hi = self.box()
        return np.array([hi[0], 0.0], dtype=np.float32)

    def basis(self) -> np.ndarray:
        s = np.clip(self.times / self.duration, 0.0, 1.0)
        return bernstein_basis(self.n_free + 1, s).astype(np.float32)

    def link_mean(self) -> float:
        return float(-_norm.ppf(self.link_failure_prob))

    def design_prior(self) -> priors.SmoothUniform:
        lo, hi = self.box()
        return priors.SmoothUniform(lo, hi, shape=(self.n, self.n_free, 2))

    def dims(self) -> tuple[int, int]:
        """(dim x, dim y) without building anything."""
        wind = sum(int(np.prod(shape)) for shape in wind_shapes(self.wind_hidden).values())
        return self.n * self.n_free * 2, wind + self.n_links

    def failure_prior(self) -> priors.Joint:
        wind = {name: priors.Normal(0.0, self.wind_weight_std, shape=shape) for name, shape in wind_shapes(self.wind_hidden).items()}
        return priors.Joint({"wind": wind, "links": priors.Normal(self.link_mean(), 1.0, shape=(self.n_links,))})

    def strengths(self, links: jax.Array) -> jax.Array:
        """Symmetric (n, n) strengths from the per-link parameters (zero diagonal)."""
        i, j = pair_indices(self.n)
        s = jax.nn.sigmoid(self.link_sharpness * links)
        m = jnp.zeros((self.n, self.n), links.dtype).at[i, j].set(s)
        return m + m.T

    # -- dynamics and cost ---------------------------------------------------------------
    def control_points(self, x: jax.Array) -> jax.Array:
        """(n, n_free + 1, 2): the fixed start, then the free points."""
        start = jnp.asarray(self.start(), x.dtype)[:, None, :]
        return jnp.concatenate([start, x], axis=1)

    def rollout(self, x: jax.Array, y: dict) -> FormationRollout:
        targets = bezier_points(self.basis(), self.control_points(x))  # (T, n, 2)
        wind = y["wind"]
        force = lambda p: wind_force(wind, p, self.max_wind_force)  # noqa: E731
        pos, vel = track_double_integrator(
            jnp.asarray(self.start(), x.dtype), targets, self.dt, self.kp, self.kd, self.mass, force, unroll=self.unroll
        )
        strengths = self.strengths(y["links"])
        graph_pos = pos[self.connectivity_steps()]
        adj = jax.vmap(lambda p: soft_adjacency(p, strengths, self.radius, self.adjacency_sharpness))(graph_pos)
        lam2 = algebraic_connectivity(jax.vmap(laplacian)(adj), complement_basis(self.n))
        inverse = 1.0 / (lam2 + self.connectivity_eps)
        if self.max_sharpness > 0:
            worst = jax.nn.logsumexp(self.max_sharpness * inverse) / self.max_sharpness
        else:
            worst = jnp.max(inverse)
        com_error = safe_norm(jnp.mean(pos[-1], axis=0) - jnp.asarray(self.goal(), x.dtype), eps=1e-6)
        cost = self.com_weight * com_error + worst
        return FormationRollout(pos, vel, lam2, com_error, cost)

    def cost(self, x: jax.Array, y: dict) -> jax.Array:
        return self.rollout(x, y).cost
