"""Prior distributions over PyTree-valued parameters.

A prior is any object with two pure methods:

* ``sample(key) -> position``: one draw (a PyTree of arrays);
* ``log_prob(position) -> scalar``: its log-density, up to a constant.

The classes here cover what the paper's environments need; users may pass any
object with the same two methods (see :func:`check_prior`). Populations are
drawn with :func:`sample_n`, which vmaps ``sample`` over split keys, so a
prior only ever describes one chain.

**Standard-normal maps.** The rare-event estimators (:mod:`mjx_robust.estimate`)
work in a *standard space* where the prior is exactly ``N(0, I)``; a prior that
supports them has two more pure methods:

* ``from_standard(z) -> position``: ``z`` has the structure and shapes of a position,
  and if ``z ~ N(0, I)`` elementwise then ``from_standard(z)`` is distributed exactly
  as ``sample(key)`` (a transport map, e.g. ``loc + scale z`` or a Rosenblatt map);
* ``to_standard(position) -> z``: its inverse on the support.

The target of an estimator is then the sampling distribution itself, not ``log_prob``
(which for :class:`SmoothUniform` is a smoothed density). :func:`missing_standard_map`
says what a prior lacks.

**Per-coordinate scales.** ``coordinate_scales() -> PyTree`` (every prior here has it) gives
each coordinate's standard deviation under the prior, shaped like a position, as numpy
arrays: ``Normal``'s ``scale``, ``SmoothUniform``'s width over ``sqrt(12)``, a ``Joint``'s
components'. The engine's design preconditioner (``RunConfig.design_preconditioner``) steps
each coordinate in proportion to it. :func:`coordinate_scales` also serves a prior without
the method, from the spread of its samples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ProblemError

__all__ = [
    "Prior",
    "Normal",
    "SmoothUniform",
    "Joint",
    "sample_n",
    "coordinate_scales",
    "check_prior",
    "missing_standard_map",
    "check_standard_map",
    "standard_normal_cdf",
    "standard_normal_quantile",
    "uniform_from_standard",
    "uniform_to_standard",
]

PyTree = Any


@runtime_checkable
class Prior(Protocol):
    """What the engine needs of a prior."""

    def sample(self, key: jax.Array) -> PyTree: ...

    def log_prob(self, x: PyTree) -> jax.Array: ...


def standard_normal_cdf(z: jax.Array) -> jax.Array:
    """``Phi(z)``, the standard normal CDF."""
    return jax.scipy.special.ndtr(z)


def standard_normal_quantile(u: jax.Array) -> jax.Array:
    """``Phi^{-1}(u)``, with ``u`` clipped into the open interval so the result is finite."""
    tiny = jnp.finfo(jnp.result_type(u, jnp.float32)).tiny
    eps = jnp.finfo(jnp.result_type(u, jnp.float32)).epsneg
    return jax.scipy.special.ndtri(jnp.clip(u, tiny, 1.0 - eps))


def uniform_from_standard(z: jax.Array, low: Any, high: Any) -> jax.Array:
    """``low + (high - low) Phi(z)``: ``U(low, high)`` from ``z ~ N(0, 1)``.

    Computed from the nearer wall (``high - (high - low) Phi(-z)`` for ``z > 0``) to keep
    float32 precision in both tails.
    """
    width = high - low
    return jnp.where(z <= 0, low + width * standard_normal_cdf(z), high - width * standard_normal_cdf(-z))


def uniform_to_standard(x: jax.Array, low: Any, high: Any) -> jax.Array:
    """The inverse of :func:`uniform_from_standard`, finite on the closed interval."""
    width = high - low
    lower = (x - low) / width
    return jnp.where(lower <= 0.5, standard_normal_quantile(lower), -standard_normal_quantile((high - x) / width))


def _as_shape(shape: int | Sequence[int] | None, *arrays: Any) -> tuple[int, ...]:
    if shape is None:
        return tuple(np.broadcast_shapes(*(np.shape(a) for a in arrays)))
    if isinstance(shape, (int, np.integer)):
        return (int(shape),)
    return tuple(int(s) for s in shape)


class Normal:
    """Independent Gaussians: ``x ~ N(loc, scale**2)`` elementwise.

    Args:
      loc, scale: arrays (or scalars) broadcast to ``shape``.
      shape: shape of one sample; defaults to the broadcast shape of loc and scale.
    """

    def __init__(self, loc: Any = 0.0, scale: Any = 1.0, shape: int | Sequence[int] | None = None):
        self.shape = _as_shape(shape, loc, scale)
        scale_np = np.asarray(scale, dtype=float)
        if not np.all(np.isfinite(scale_np)) or np.any(scale_np <= 0):
            raise ProblemError(f"Normal prior: scale must be finite and > 0, got {scale!r}")
        self.loc = jnp.broadcast_to(jnp.asarray(loc, jnp.float32), self.shape)
        self.scale = jnp.broadcast_to(jnp.asarray(scale, jnp.float32), self.shape)

    def sample(self, key: jax.Array) -> jax.Array:
        return self.loc + self.scale * jax.random.normal(key, self.shape)

    def log_prob(self, x: jax.Array) -> jax.Array:
        z = (x - self.loc) / self.scale
        return jnp.sum(-0.5 * z * z - jnp.log(self.scale) - 0.5 * math.log(2 * math.pi))

    def from_standard(self, z: jax.Array) -> jax.Array:
        """``loc + scale * z``."""
        return self.loc + self.scale * z

    def to_standard(self, x: jax.Array) -> jax.Array:
        return (x - self.loc) / self.scale

    def coordinate_scales(self) -> np.ndarray:
        """Each coordinate's standard deviation: ``scale``."""
        return np.asarray(self.scale, np.float32)

    def __repr__(self) -> str:
        return f"Normal(shape={self.shape})"


class SmoothUniform:
    """A uniform prior on a box whose walls are log-sigmoids, so gradients exist everywhere.

    ``log_prob(x) = sum_i [log_sigmoid(k_i (x_i - low_i)) + log_sigmoid(k_i (high_i - x_i))] - log(width_i)``
    with wall steepness ``k_i = sharpness / (high_i - low_i)``: inside the box the density
    is flat to within ``exp(-sharpness * distance / width)``; outside, the log-density falls
    linearly with slope ``k_i``, which MALA's drift follows back into the box.

    Args:
      low, high: bounds, broadcast to ``shape``; ``high > low`` everywhere.
      shape: shape of one sample.
      sharpness: wall steepness in units of 1/width (default 50: the wall is 2 % of the width).
    """

    def __init__(
        self,
        low: Any,
        high: Any,
        shape: int | Sequence[int] | None = None,
        sharpness: float = 50.0,
    ):
        self.shape = _as_shape(shape, low, high)
        lo = np.broadcast_to(np.asarray(low, dtype=float), self.shape)
        hi = np.broadcast_to(np.asarray(high, dtype=float), self.shape)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ProblemError("SmoothUniform prior: bounds must be finite")
        if np.any(hi <= lo):
            bad = np.argwhere(hi <= lo)[0].tolist()
            raise ProblemError(f"SmoothUniform prior: need high > low, but at index {bad} low={lo[tuple(bad)]} high={hi[tuple(bad)]}")
        if not sharpness > 0:
            raise ProblemError(f"SmoothUniform prior: sharpness must be > 0, got {sharpness}")
        self.low = jnp.asarray(lo, jnp.float32)
        self.high = jnp.asarray(hi, jnp.float32)
        self.sharpness = float(sharpness)
        self._k = jnp.asarray(self.sharpness / (hi - lo), jnp.float32)
        self._log_width = jnp.asarray(np.log(hi - lo), jnp.float32)

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.uniform(key, self.shape, minval=self.low, maxval=self.high)

    def log_prob(self, x: jax.Array) -> jax.Array:
        walls = jax.nn.log_sigmoid(self._k * (x - self.low)) + jax.nn.log_sigmoid(self._k * (self.high - x))
        return jnp.sum(walls - self._log_width)

    def from_standard(self, z: jax.Array) -> jax.Array:
        """``low + (high - low) * Phi(z)``: exactly the plain uniform that :meth:`sample` draws
        (not the smoothed density of :meth:`log_prob`)."""
        return uniform_from_standard(z, self.low, self.high)

    def to_standard(self, x: jax.Array) -> jax.Array:
        return uniform_to_standard(x, self.low, self.high)

    def coordinate_scales(self) -> np.ndarray:
        """Each coordinate's standard deviation under the uniform :meth:`sample` draws: ``(high - low) / sqrt(12)``."""
        return (np.asarray(self.high - self.low, np.float64) / math.sqrt(12.0)).astype(np.float32)

    def __repr__(self) -> str:
        return f"SmoothUniform(shape={self.shape}, sharpness={self.sharpness})"


class Joint:
    """Independent priors over the leaves of a PyTree (a dict, tuple or list of priors).

    ``Joint({"w": Normal(0, 1, (3, 4)), "h": SmoothUniform(0, 1, ())})`` samples dicts
    ``{"w": (3, 4) array, "h": scalar}``; each component gets its own key.
    """

    def __init__(self, components: Mapping[str, Any] | Sequence[Any]):
        self.components = components
        leaves, self._treedef = jax.tree.flatten(
            components, is_leaf=lambda p: isinstance(p, Prior) and not isinstance(p, (dict, list, tuple))
        )
        if not leaves:
            raise ProblemError("Joint prior needs at least one component")
        for leaf in leaves:
            check_prior(leaf, "Joint component")
        self._leaves = leaves

    def sample(self, key: jax.Array) -> PyTree:
        keys = jax.random.split(key, len(self._leaves))
        return jax.tree.unflatten(self._treedef, [p.sample(k) for p, k in zip(self._leaves, keys)])

    def log_prob(self, x: PyTree) -> jax.Array:
        parts = self._treedef.flatten_up_to(x)
        return sum(p.log_prob(v) for p, v in zip(self._leaves, parts))

    def from_standard(self, z: PyTree) -> PyTree:
        """Each component's own map on its part of ``z`` (same structure as a sample)."""
        check_standard_map(self, "Joint prior")
        parts = self._treedef.flatten_up_to(z)
        return jax.tree.unflatten(self._treedef, [p.from_standard(v) for p, v in zip(self._leaves, parts)])

    def to_standard(self, x: PyTree) -> PyTree:
        check_standard_map(self, "Joint prior")
        parts = self._treedef.flatten_up_to(x)
        return jax.tree.unflatten(self._treedef, [p.to_standard(v) for p, v in zip(self._leaves, parts)])

    def coordinate_scales(self) -> PyTree:
        """Each component's scales (:func:`coordinate_scales`), in the structure of a sample."""
        return jax.tree.unflatten(self._treedef, [coordinate_scales(p) for p in self._leaves])

    def __repr__(self) -> str:
        return f"Joint({self.components!r})"


def sample_n(prior: Prior, key: jax.Array, n: int) -> PyTree:
    """Draw ``n`` independent samples, stacked along a new leading axis."""
    return jax.vmap(prior.sample)(jax.random.split(key, n))


#: Prior draws behind the scales of a prior without ``coordinate_scales()`` (fixed key: deterministic).
SCALE_SAMPLES = 1024


def coordinate_scales(prior: Any) -> PyTree:
    """Each coordinate's spread under ``prior``, shaped like a position (numpy float32 arrays).

    The prior's own ``coordinate_scales()`` where it has one (every prior of this module),
    else the standard deviation of :data:`SCALE_SAMPLES` draws (key 0, so the same every time).
    Raises :class:`ProblemError` when a coordinate's spread is not finite and > 0 (a
    coordinate the prior does not vary has no scale to step by).
    """
    method = getattr(prior, "coordinate_scales", None)
    if callable(method):
        scales = jax.tree.map(lambda s: np.asarray(s, np.float32), method())
        how = "its coordinate_scales()"
    else:
        draws = sample_n(prior, jax.random.key(0), SCALE_SAMPLES)
        scales = jax.tree.map(lambda d: np.std(np.asarray(d, np.float64), axis=0).astype(np.float32), draws)
        how = f"the spread of {SCALE_SAMPLES} of its samples"
    for path, leaf in jax.tree_util.tree_flatten_with_path(scales)[0]:
        if not np.all(np.isfinite(leaf) & (leaf > 0)):
            where = jax.tree_util.keystr(path) or "its position"
            bad = np.asarray(leaf).ravel()[~(np.isfinite(np.asarray(leaf).ravel()) & (np.asarray(leaf).ravel() > 0))][0]
            raise ProblemError(
                f"prior {prior!r}: the per-coordinate scale of {where} from {how} is {bad}, not a finite number > 0; "
                "give the prior a coordinate_scales() method or run with design_preconditioner=none"
            )
    return scales


def missing_standard_map(prior: Any) -> list[str]:
    """What ``prior`` lacks for the standard-space estimators (empty when it has both maps).

    A :class:`Joint` prior has them when every component does; each missing method is
    named with its component.
    """
    if isinstance(prior, Joint):
        return [f"component {p!r}: {m}" for p in prior._leaves for m in missing_standard_map(p)]
    return [f".{m}()" for m in ("from_standard", "to_standard") if not callable(getattr(prior, m, None))]


def check_standard_map(prior: Any, what: str = "prior") -> None:
    """Raise :class:`ProblemError` unless ``prior`` has ``from_standard`` and ``to_standard``."""
    missing = missing_standard_map(prior)
    if missing:
        raise ProblemError(
            f"{what} {prior!r} has no standard-normal map (missing {', '.join(missing)}); the estimators other than 'mc' need "
            "from_standard(z) -> position (z ~ N(0, I) gives a prior sample) and to_standard(position) -> z"
        )


def check_prior(prior: Any, what: str = "prior") -> None:
    """Raise :class:`ProblemError` unless ``prior`` has callable ``sample`` and ``log_prob``."""
    for method in ("sample", "log_prob"):
        if not callable(getattr(prior, method, None)):
            raise ProblemError(
                f"{what} {prior!r} has no callable .{method}(); a prior needs sample(key) -> position and log_prob(position) -> scalar"
            )
