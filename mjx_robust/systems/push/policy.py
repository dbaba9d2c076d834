"""The planning policy (the design) and the object prior (the exogenous parameters).

Design ``x``: the weights of an MLP ``(h_obs, r_obs) -> (z_push, F)`` with two hidden tanh
layers of 32 units (1,218 parameters). Weights enter scaled by ``1/sqrt(fan_in)`` (the NTK
parametrisation), so the paper's uniform prior on every parameter, ``U(-1, 1)``, gives a
network whose pre-activations are O(1) rather than saturated. The outputs are squashed into the
feasible plan box: ``z = z_min + (z_max - z_min) sigmoid(o_0)``, ``F = F_min + (F_max - F_min)
sigmoid(o_1)``.

Exogenous ``y`` (dim 7): ``(h, r, m, mu, h_com, h_obs, r_obs)`` with the paper's priors by
default except the radius: ``h ~ U(0.1, 0.2)`` m, ``r ~ U(0.05, 0.15)`` m (the paper: U(0.1, 0.25),
under which no prior design ever tipped an object; ``--set radius=0.1,0.25`` restores it, see
models/README.md), ``m ~ U(0.1, 1)`` kg,
``mu ~ U(0.1, 1)``, ``h_com ~ U(0.1 h, 0.9 h)``, ``h_obs ~ N(h, 0.1)``, ``r_obs ~ N(r, 0.1)``.
The uniform factors use log-sigmoid walls (as :class:`mjx_robust.priors.SmoothUniform`), the
centre-of-mass wall moves with ``h``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp

from mjx_robust import priors
from mjx_robust.errors import ConfigError

__all__ = ["PolicyConfig", "ObjectPrior", "init_shapes", "plan", "design_prior", "n_parameters"]


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    hidden: int = 32
    z_min: float = 0.02  # m: lowest push height (pusher radius 12 mm plus clearance)
    z_max: float = 0.22  # m
    f_min: float = 1.0  # N
    f_max: float = 25.0  # N
    obs_mean: tuple[float, float] = (0.15, 0.175)  # input normalisation (m)
    obs_scale: tuple[float, float] = (0.1, 0.1)

    def __post_init__(self) -> None:
        if self.hidden < 1:
            raise ConfigError(f"push policy: hidden must be >= 1; got {self.hidden}")
        if not 0 < self.z_min < self.z_max:
            raise ConfigError(f"push policy: need 0 < z_min < z_max; got {self.z_min}, {self.z_max}")
        if not 0 <= self.f_min < self.f_max:
            raise ConfigError(f"push policy: need 0 <= f_min < f_max; got {self.f_min}, {self.f_max}")


def init_shapes(cfg: PolicyConfig) -> dict[str, tuple[int, ...]]:
    n = cfg.hidden
    return {"w1": (2, n), "b1": (n,), "w2": (n, n), "b2": (n,), "w3": (n, 2), "b3": (2,)}


def n_parameters(cfg: PolicyConfig) -> int:
    return sum(math.prod(s) for s in init_shapes(cfg).values())


def design_prior(cfg: PolicyConfig, sharpness: float = 50.0) -> priors.Joint:
    """``U(-1, 1)`` on every weight (log-sigmoid walls of ``sharpness`` per box width; the
    scenario uses 4, see ``design_wall_sharpness`` in :mod:`mjx_robust.systems.push.scenarios`)."""
    return priors.Joint({k: priors.SmoothUniform(-1.0, 1.0, shape=s, sharpness=sharpness) for k, s in init_shapes(cfg).items()})


def plan(weights: dict[str, Any], h_obs, r_obs, cfg: PolicyConfig):
    """``(z_push, F)`` for observed height and radius."""
    u = jnp.stack([(h_obs - cfg.obs_mean[0]) / cfg.obs_scale[0], (r_obs - cfg.obs_mean[1]) / cfg.obs_scale[1]])
    a = jnp.tanh(u @ weights["w1"] / math.sqrt(2.0) + weights["b1"])
    a = jnp.tanh(a @ weights["w2"] / math.sqrt(cfg.hidden) + weights["b2"])
    o = a @ weights["w3"] / math.sqrt(cfg.hidden) + weights["b3"]
    z = cfg.z_min + (cfg.z_max - cfg.z_min) * jax.nn.sigmoid(o[0])
    f = cfg.f_min + (cfg.f_max - cfg.f_min) * jax.nn.sigmoid(o[1])
    return z, f


def _log_uniform(x, low, high, sharpness):
    k = sharpness / (high - low)
    return jax.nn.log_sigmoid(k * (x - low)) + jax.nn.log_sigmoid(k * (high - x)) - jnp.log(high - low)


@dataclasses.dataclass(frozen=True)
class ObjectPrior:
    """Prior over ``y = (h, r, m, mu, h_com, h_obs, r_obs)`` (one sample, shape (7,)); its fields are
    the push scenario's object parameters (ranges as ``(low, high)``)."""

    height: tuple[float, float] = (0.1, 0.2)  # m
    # m; the paper's U(0.1, 0.25) gives squat drums that never tipped (0 of 3,000 CPU validation
    # episodes, 0 of 192 here): with U(0.05, 0.15) prior designs tip 6-11 % of the objects on both
    # back ends (scripts/push_tipping.py, benchmarks/push/README.md "Tipping")
    radius: tuple[float, float] = (0.05, 0.15)
    mass: tuple[float, float] = (0.1, 1.0)  # kg
    friction: tuple[float, float] = (0.1, 1.0)
    com: tuple[float, float] = (0.1, 0.9)  # centre-of-mass height, fraction of h
    obs_noise_h: float = 0.1  # m
    obs_noise_r: float = 0.1  # m
    sharpness: float = 50.0  # log-sigmoid wall steepness of the uniform factors, per range width

    def __post_init__(self) -> None:
        for name in ("height", "radius", "mass", "friction", "com"):
            value = getattr(self, name)
            if len(value) != 2:
                raise ConfigError(f"push prior: {name} must be a (low, high) range; got {value!r}")
            lo, hi = (float(v) for v in value)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
                raise ConfigError(f"push prior: {name} range must satisfy 0 < low < high; got ({lo}, {hi})")
        if not self.com[1] < 1:
            raise ConfigError(f"push prior: the centre of mass must lie below the top (com high < 1); got {self.com[1]}")
        for name in ("obs_noise_h", "obs_noise_r", "sharpness"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"push prior: {name} must be > 0; got {value}")

    def sample(self, key: jax.Array) -> jax.Array:
        k = jax.random.split(key, 7)
        u = lambda kk, lo_hi: jax.random.uniform(kk, (), minval=lo_hi[0], maxval=lo_hi[1])  # noqa: E731
        h, r, m, mu = u(k[0], self.height), u(k[1], self.radius), u(k[2], self.mass), u(k[3], self.friction)
        h_com = h * u(k[4], self.com)
        h_obs = h + self.obs_noise_h * jax.random.normal(k[5], ())
        r_obs = r + self.obs_noise_r * jax.random.normal(k[6], ())
        return jnp.stack([h, r, m, mu, h_com, h_obs, r_obs]).astype(jnp.float32)

    def log_prob(self, y: jax.Array) -> jax.Array:
        h, r, m, mu, h_com, h_obs, r_obs = (y[i] for i in range(7))
        s = self.sharpness
        lp = _log_uniform(h, *self.height, s) + _log_uniform(r, *self.radius, s)
        lp += _log_uniform(m, *self.mass, s) + _log_uniform(mu, *self.friction, s)
        hp = jnp.maximum(h, 1e-3)  # the COM range scales with h
        lp += _log_uniform(h_com, self.com[0] * hp, self.com[1] * hp, s)
        zh = (h_obs - h) / self.obs_noise_h
        zr = (r_obs - r) / self.obs_noise_r
        lp += -0.5 * (zh * zh + zr * zr) - math.log(self.obs_noise_h * self.obs_noise_r * 2 * math.pi)
        return lp

    def from_standard(self, z: jax.Array) -> jax.Array:
        """The Rosenblatt map of :meth:`sample`: ``z ~ N(0, I_7)`` gives a prior sample.

        ``h, r, m, mu`` are uniform in ``Phi(z_0..3)``, ``h_com = h * U(com)(z_4)``, and the
        observations are ``h + obs_noise_h z_5``, ``r + obs_noise_r z_6``.
        """
        u = lambda i, lo_hi: priors.uniform_from_standard(z[i], *lo_hi)  # noqa: E731
        h, r, m, mu = u(0, self.height), u(1, self.radius), u(2, self.mass), u(3, self.friction)
        h_com = h * u(4, self.com)
        return jnp.stack([h, r, m, mu, h_com, h + self.obs_noise_h * z[5], r + self.obs_noise_r * z[6]]).astype(jnp.float32)

    def to_standard(self, y: jax.Array) -> jax.Array:
        h, r, m, mu, h_com, h_obs, r_obs = (y[i] for i in range(7))
        u = lambda v, lo_hi: priors.uniform_to_standard(v, *lo_hi)  # noqa: E731
        z = [u(h, self.height), u(r, self.radius), u(m, self.mass), u(mu, self.friction), u(h_com / h, self.com)]
        z += [(h_obs - h) / self.obs_noise_h, (r_obs - r) / self.obs_noise_r]
        return jnp.stack(z).astype(jnp.float32)
