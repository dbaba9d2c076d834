"""MCMC kernels on PyTree positions: MALA, RMH, pCN and plain gradient steps ("quenching").

The one kernel library of the project: the engine's chains and the failure-probability
estimators (:mod:`mjx_robust.estimate`) take their moves from here.

Each sampler is a pair of pure functions, as in blackjax: ``init(position) ->
state`` and ``step(key, state) -> (state, info)``, with the log-density and step
size fixed by closure. Positions are arbitrary PyTrees (MLP weights, Bezier
control points, dicts of arrays).

What comes from blackjax and what is ours:

* RMH is blackjax's additive-step random walk with a Gaussian proposal of standard
  deviation ``sqrt(2 tau)`` (the paper's Algorithm 3).
* MALA is blackjax's MALA kernel (Euler step of the overdamped Langevin diffusion
  plus the asymmetric Metropolis-Hastings correction in log space, written once here and
  tested equal to blackjax's) run on a *sanitised* log-density (below).
* pCN (preconditioned Crank-Nicolson, ``x' = sqrt(1 - b^2) x + b xi``) is ours: it leaves
  the standard normal ``N(0, I)`` invariant, so its Metropolis-Hastings ratio is the ratio of
  the target to that prior, and its acceptance does not fall with the dimension.
* :func:`metropolis_step` is ours: one MH step of ``mala``, ``rmh`` or ``pcn`` on a target given
  by a function that returns the state (log-density, gradient) and anything else the caller
  keeps per chain (the estimators' score, failure flag and cost); :func:`langevin` and it share
  the MALA proposal, its log ratio and the accept/reject draw.
* The gradient step ``x + tau * grad`` used for quenching and for the GD and DR
  baselines is ours (blackjax has no optimiser kernels).
* The diagonal preconditioner (``scale``) is ours: blackjax's MALA has no mass matrix. With
  per-coordinate scales ``c`` (a PyTree shaped like a position; ``M^-1 = diag(c^2)``) MALA
  proposes ``x' = x + tau c^2 g(x) + sqrt(2 tau) c xi`` and corrects with the matching
  asymmetric ratio (the reverse move's drift and the norm ``|(x - x' - tau c^2 g(x')) / c|^2``):
  exactly blackjax's MALA run in the coordinates ``z = x / c`` (tested equal), so the chain
  still targets the exact density. The gradient step becomes ``x + tau c^2 g`` and RMH's
  noise ``sqrt(2 tau) c xi``. ``scale=None`` is the identity and runs the unscaled code.
  :func:`unit_volume_scales` turns a prior's per-coordinate spreads into such scales.
* :func:`sanitize` is ours: blackjax has no hook for repairing gradients. It wraps a
  log-density so that (a) a NaN or inf value becomes ``-inf`` (such a proposal is
  always rejected, and blackjax's acceptance already maps a NaN log-ratio to
  rejection), (b) NaN or inf gradient entries become 0, and (c) optionally the
  gradient is clipped to a global L2 norm. Because MALA's drift and its reverse-move
  density both use the same repaired gradient, the chain still targets the exact
  density: clipping changes the proposal, not the stationary distribution.

A chain's position therefore never becomes NaN: proposals are built from finite
positions, finite gradients and Gaussian noise, and a proposal whose log-density is
not finite is rejected.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

__all__ = [
    "SamplerState",
    "SamplerInfo",
    "Sampler",
    "sanitize",
    "global_norm",
    "mala",
    "rmh",
    "gradient_step",
    "langevin",
    "pcn",
    "unit_volume_scales",
    "metropolis_step",
    "MOVES",
    "KERNELS",
]

PyTree = Any
LogDensity = Callable[[PyTree], jax.Array]


class SamplerState(NamedTuple):
    """What the next step needs: the position, its log-density and gradient."""

    position: PyTree
    logdensity: jax.Array
    logdensity_grad: PyTree


class SamplerInfo(NamedTuple):
    """Diagnostics of one step."""

    acceptance_rate: jax.Array  # min(1, MH ratio); 1 for gradient steps that moved
    is_accepted: jax.Array
    grad_norm: jax.Array  # global L2 norm of the (repaired, unclipped) gradient at the start


class Sampler(NamedTuple):
    init: Callable[[PyTree], SamplerState]
    step: Callable[[jax.Array, SamplerState], tuple[SamplerState, SamplerInfo]]


def global_norm(tree: PyTree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(leaf)) for leaf in leaves))


def _finite_or_neginf(value: jax.Array) -> jax.Array:
    return jnp.where(jnp.isfinite(value), value, -jnp.inf)


def _repair_grad(grad: PyTree, clip: float | jax.Array | None) -> PyTree:
    grad = jax.tree.map(lambda g: jnp.where(jnp.isfinite(g), g, jnp.zeros_like(g)), grad)
    if clip is None:
        return grad
    norm = global_norm(grad)
    clip = jnp.asarray(clip, norm.dtype)
    # clip <= 0 means "off"; the where keeps the scale at 1 then.
    scale = jnp.where((clip > 0) & (norm > clip), clip / jnp.maximum(norm, 1e-30), 1.0)
    return jax.tree.map(lambda g: g * scale.astype(g.dtype), grad)


def sanitize(logdensity_fn: LogDensity, grad_clip: float | jax.Array | None = None) -> LogDensity:
    """Wrap ``logdensity_fn``: non-finite values -> -inf, non-finite gradient entries -> 0,
    gradient clipped to global norm ``grad_clip`` (``None`` or ``<= 0``: no clipping).

    The wrapper is a ``jax.custom_jvp`` function, so ``jax.grad`` of it returns the
    repaired gradient; it may close over traced values (the other population).
    """

    @jax.custom_jvp
    def wrapped(position):
        return _finite_or_neginf(logdensity_fn(position))

    @wrapped.defjvp
    def wrapped_jvp(primals, tangents):
        (position,), (tangent,) = primals, tangents
        value, grad = jax.value_and_grad(logdensity_fn)(position)
        grad = _repair_grad(grad, grad_clip)
        directional = sum(jnp.vdot(g, t) for g, t in zip(jax.tree.leaves(grad), jax.tree.leaves(tangent)))
        return _finite_or_neginf(value), directional.astype(value.dtype)

    return wrapped


def unit_volume_scales(spreads: PyTree) -> PyTree | None:
    """Per-coordinate scales ``c_i = s_i / G`` from spreads ``s_i`` (e.g. a prior's standard
    deviations), ``G`` their geometric mean, as float32 numpy arrays shaped like ``spreads``.

    ``prod c_i = 1`` (``det M = 1``): the preconditioner reshapes a step, it does not change its
    overall size, so a step size keeps the meaning of a step for a coordinate of typical spread
    (and a configured one stays comparable). ``None`` (the identity) when every spread is the same.
    Raises ``ValueError`` unless every spread is finite and > 0.
    """
    leaves, treedef = jax.tree.flatten(spreads)
    arrays = [np.asarray(leaf, np.float64) for leaf in leaves]
    flat = np.concatenate([a.ravel() for a in arrays]) if arrays else np.zeros(0)
    if flat.size == 0 or not np.all(np.isfinite(flat)) or np.any(flat <= 0):
        raise ValueError("per-coordinate spreads must be finite and > 0")
    if np.all(flat == flat[0]):
        return None
    geometric_mean = np.exp(np.mean(np.log(flat)))
    return jax.tree.unflatten(treedef, [(a / geometric_mean).astype(np.float32) for a in arrays])


def _scaled(tree: PyTree, scale: PyTree | None, power: int = 1) -> PyTree:
    """``tree * scale**power`` leafwise (``scale=None``: ``tree`` itself, nothing computed)."""
    if scale is None:
        return tree
    if power == -1:
        return jax.tree.map(lambda t, c: t / jnp.asarray(c, t.dtype), tree, scale)
    return jax.tree.map(lambda t, c: t * jnp.asarray(c, t.dtype) ** power, tree, scale)


def _state_from(position: PyTree, logdensity_fn: LogDensity) -> SamplerState:
    value, grad = jax.value_and_grad(logdensity_fn)(position)
    return SamplerState(position, value, grad)


def mala(
    logdensity_fn: LogDensity, step_size: float | jax.Array, grad_clip: float | jax.Array | None = None, scale: PyTree | None = None
) -> Sampler:
    """Metropolis-adjusted Langevin: ``x' = x + tau g(x) + sqrt(2 tau) xi``, MH-corrected.

    blackjax's MALA kernel (its random draws, proposal and asymmetric correction in log space;
    tested equal to it) on the sanitised log-density, made of the pieces :func:`langevin` and
    :func:`metropolis_step` share. With per-coordinate ``scale`` ``c``: ``x' = x + tau c^2 g(x)
    + sqrt(2 tau) c xi`` and the matching correction (module docstring).
    """
    target = sanitize(logdensity_fn, grad_clip)
    move = metropolis_step("mala", lambda position: (_state_from(position, target), None), step_size, scale=scale)

    def init(position: PyTree) -> SamplerState:
        return _state_from(position, target)

    def step(key: jax.Array, state: SamplerState) -> tuple[SamplerState, SamplerInfo]:
        new, _, info = move(key, state, None)
        return new, info

    return Sampler(init, step)


def rmh(
    logdensity_fn: LogDensity, step_size: float | jax.Array, grad_clip: float | jax.Array | None = None, scale: PyTree | None = None
) -> Sampler:
    """Random-walk Metropolis-Hastings with proposal ``x' = x + sqrt(2 tau) xi`` (gradient-free).

    Uses blackjax's additive-step random walk. ``grad_clip`` is accepted for a common
    signature and ignored; the state's gradient slot holds zeros and no gradient is
    ever computed. With per-coordinate ``scale`` ``c`` the noise is ``sqrt(2 tau) c xi``
    (still symmetric: the same ratio).
    """
    import blackjax

    target = lambda position: _finite_or_neginf(logdensity_fn(position))  # noqa: E731
    kernel = blackjax.mcmc.random_walk.build_additive_step()
    sigma = jnp.sqrt(2.0 * jnp.asarray(step_size, jnp.float32))

    def random_step(key, position):
        leaves, treedef = jax.tree.flatten(position)
        keys = jax.random.split(key, len(leaves))
        noise = [sigma.astype(leaf.dtype) * jax.random.normal(k, jnp.shape(leaf), leaf.dtype) for k, leaf in zip(keys, leaves)]
        return _scaled(jax.tree.unflatten(treedef, noise), scale)

    def init(position: PyTree) -> SamplerState:
        return SamplerState(position, target(position), jax.tree.map(jnp.zeros_like, position))

    def step(key: jax.Array, state: SamplerState) -> tuple[SamplerState, SamplerInfo]:
        rw_state = blackjax.mcmc.random_walk.RWState(state.position, state.logdensity)
        new, info = kernel(key, rw_state, target, random_step)
        nan = jnp.full((), jnp.nan, jnp.float32)
        return SamplerState(new.position, new.logdensity, state.logdensity_grad), SamplerInfo(info.acceptance_rate, info.is_accepted, nan)

    return Sampler(init, step)


def gradient_step(
    logdensity_fn: LogDensity,
    step_size: float | jax.Array,
    grad_clip: float | jax.Array | None = None,
    monotone: bool | jax.Array = False,
    scale: PyTree | None = None,
) -> Sampler:
    """Noise-free gradient ascent on the log-density, ``x' = x + tau g(x)`` (quenching, GD, DR);
    with per-coordinate ``scale`` ``c``: ``x' = x + tau c^2 g(x)``, a diagonally scaled step.

    Always accepted, as in the paper, except that a step into a region where the
    log-density is not finite is refused (the chain stays put), so an invalid region
    cannot capture it. With ``monotone`` a step that lowers the log-density is refused
    too, so a run of steps never ends worse than it started. ``acceptance_rate``
    reports 1 for a move, 0 for a refusal.
    """
    target = sanitize(logdensity_fn, grad_clip)

    def init(position: PyTree) -> SamplerState:
        return _state_from(position, target)

    def step(key: jax.Array, state: SamplerState) -> tuple[SamplerState, SamplerInfo]:
        del key
        drift = _scaled(state.logdensity_grad, scale, 2)
        proposed = jax.tree.map(lambda x, g: x + jnp.asarray(step_size, x.dtype) * g, state.position, drift)
        new = _state_from(proposed, target)
        ok = _keep_gradient_step(new.logdensity, state.logdensity, monotone)
        chosen = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, state)
        return SamplerState(*chosen), SamplerInfo(ok.astype(jnp.float32), ok, global_norm(state.logdensity_grad))

    return Sampler(init, step)


def _keep_gradient_step(new_logdensity: jax.Array, old_logdensity: jax.Array, monotone: bool | jax.Array) -> jax.Array:
    """Whether a noise-free step is kept: its log-density is finite (or the start's was not) and,
    with ``monotone``, not lower than the start's."""
    old_finite = jnp.isfinite(old_logdensity)
    ok = jnp.isfinite(new_logdensity) | ~old_finite
    return ok & (~jnp.asarray(monotone, bool) | ~old_finite | (new_logdensity >= old_logdensity))


# --- the pieces every Metropolis-Hastings kernel here is made of ------------------------------------


def _mala_proposal(state: SamplerState, xi: PyTree, drift: jax.Array, sigma: jax.Array, scale: PyTree | None = None) -> PyTree:
    """``x + drift c^2 g(x) + sigma c xi``: MALA's proposal with ``drift = tau``, ``sigma = sqrt(2 tau)``
    (``c``: the per-coordinate ``scale``; none: 1)."""
    return jax.tree.map(
        lambda p, g, n: p + drift.astype(p.dtype) * g + sigma.astype(n.dtype) * n,
        state.position,
        _scaled(state.logdensity_grad, scale, 2),
        _scaled(xi, scale),
    )


def _mala_energy(state: SamplerState, new: SamplerState, tau, scale: PyTree | None = None) -> jax.Array:
    """blackjax.mcmc.mala's transition energy from ``state`` to ``new``: ``-log p(new) - log q(state | new)``
    up to a constant, with ``q`` the proposal ``N(new + tau c^2 g(new), 2 tau diag(c^2))``."""
    drift = _scaled(new.logdensity_grad, scale, 2)
    theta = jax.tree.map(lambda x, nx, g: x - nx - tau * g, state.position, new.position, drift)
    theta = _scaled(theta, scale, -1)
    dot = sum(jnp.sum(t * t) for t in jax.tree.leaves(theta))
    return -new.logdensity + 0.25 * (1.0 / tau) * dot


def _mala_log_ratio(state: SamplerState, new: SamplerState, tau, scale: PyTree | None = None) -> jax.Array:
    """MALA's log Metropolis-Hastings ratio for the move ``state -> new`` (asymmetric proposal)."""
    return _mala_energy(new, state, tau, scale) - _mala_energy(state, new, tau, scale)


def _sum_squares(tree: PyTree) -> jax.Array:
    return sum(jnp.sum(leaf * leaf) for leaf in jax.tree.leaves(tree))


def _pcn_proposal(state: SamplerState, xi: PyTree, step_size) -> PyTree:
    """``sqrt(1 - b^2) x + b xi`` with ``b = min(step_size, 1)``: reversible for ``N(0, I)``."""
    b = jnp.minimum(step_size, 1.0)
    return jax.tree.map(lambda x, n: jnp.sqrt(1.0 - b * b) * x + b * n, state.position, xi)


def _pcn_log_ratio(state: SamplerState, new: SamplerState) -> jax.Array:
    """The target over the standard normal, new against old (the proposal is prior-reversible)."""
    return new.logdensity - state.logdensity + 0.5 * (_sum_squares(new.position) - _sum_squares(state.position))


def _rmh_proposal(state: SamplerState, xi: PyTree, step_size) -> PyTree:
    return jax.tree.map(lambda x, n: x + jnp.sqrt(2.0 * step_size) * n, state.position, xi)


def _metropolis(key: jax.Array, log_ratio: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(accepted, min(1, exp(log_ratio)))``; a NaN log-ratio is a rejection (as in blackjax)."""
    log_p_accept = jnp.where(jnp.isnan(log_ratio), -jnp.inf, log_ratio)
    p_accept = jnp.clip(jnp.exp(log_p_accept), max=1)
    return jax.random.bernoulli(key, p_accept), p_accept


#: The moves :func:`metropolis_step` makes.
MOVES = ("mala", "rmh", "pcn")


def metropolis_step(
    kernel: str, evaluate: Callable[[PyTree], tuple[SamplerState, Any]], step_size: float | jax.Array, scale: PyTree | None = None
) -> Callable:
    """One Metropolis-Hastings step of ``kernel`` on the target that ``evaluate`` describes.

    ``evaluate(position) -> (SamplerState, aux)`` gives the target's log-density there (for
    ``mala`` its gradient too; the other kernels ignore the gradient slot) and ``aux``, what the
    caller keeps per chain (it moves with the position). Returns ``step(key, state, aux) ->
    (state, aux, SamplerInfo)``. Moves: ``mala`` (``x + tau g + sqrt(2 tau) xi``, asymmetric
    correction), ``rmh`` (``x + sqrt(2 tau) xi``), ``pcn`` (``sqrt(1 - b^2) x + b xi``,
    ``b = min(tau, 1)``; the target is taken relative to ``N(0, I)``). A proposal whose
    log-density is not finite, or whose log ratio is NaN, is rejected. ``scale`` (per-coordinate
    ``c``, ``mala`` and ``rmh`` only) preconditions the move as in :func:`mala` and :func:`rmh`.
    """
    if kernel not in MOVES:
        raise ValueError(f"unknown kernel {kernel!r}; choose one of {', '.join(MOVES)}")
    if kernel == "pcn" and scale is not None:
        raise ValueError("pcn takes no per-coordinate scale: its proposal is reversible for N(0, I) only")

    def step(key: jax.Array, state: SamplerState, aux: Any = None) -> tuple[SamplerState, Any, SamplerInfo]:
        key_noise, key_accept = jax.random.split(key)
        xi = _gaussian_like(key_noise, state.position)
        tau = jnp.asarray(step_size)
        if kernel == "mala":
            proposed = _mala_proposal(state, xi, tau, jnp.sqrt(2.0 * tau), scale)
        elif kernel == "rmh":
            proposed = _rmh_proposal(state, _scaled(xi, scale), tau)
        else:
            proposed = _pcn_proposal(state, xi, tau)
        new, new_aux = evaluate(proposed)
        if kernel == "mala":
            log_ratio = _mala_log_ratio(state, new, tau, scale)
        elif kernel == "rmh":
            log_ratio = new.logdensity - state.logdensity
        else:
            log_ratio = _pcn_log_ratio(state, new)
        log_ratio = jnp.where(jnp.isfinite(new.logdensity), log_ratio, -jnp.inf)
        accept, p_accept = _metropolis(key_accept, log_ratio)
        chosen, chosen_aux = jax.tree.map(lambda a, b: jnp.where(accept, a, b), (new, new_aux), (state, aux))
        return chosen, chosen_aux, SamplerInfo(p_accept, accept, global_norm(state.logdensity_grad))

    return step


def pcn(logdensity_fn: LogDensity, step_size: float | jax.Array, grad_clip: float | jax.Array | None = None) -> Sampler:
    """Preconditioned Crank-Nicolson: ``x' = sqrt(1 - b^2) x + b xi`` (``b = min(step_size, 1)``), MH-corrected.

    The proposal leaves the standard normal ``N(0, I)`` invariant, so the chain targets
    ``logdensity_fn`` exactly by accepting with the ratio of ``logdensity_fn`` to that normal
    (for a target ``N(0, I) x likelihood`` the ratio of the likelihoods: gradient-free, and its
    acceptance does not fall with the dimension). ``grad_clip`` is accepted for a common
    signature and ignored; the gradient slot holds zeros.
    """
    target = lambda position: _finite_or_neginf(logdensity_fn(position))  # noqa: E731
    move = metropolis_step(
        "pcn", lambda position: (SamplerState(position, target(position), jax.tree.map(jnp.zeros_like, position)), None), step_size
    )

    def init(position: PyTree) -> SamplerState:
        return SamplerState(position, target(position), jax.tree.map(jnp.zeros_like, position))

    def step(key: jax.Array, state: SamplerState) -> tuple[SamplerState, SamplerInfo]:
        new, _, info = move(key, state, None)
        return new, info._replace(grad_norm=jnp.full((), jnp.nan, jnp.float32))

    return Sampler(init, step)


class LangevinSampler(NamedTuple):
    init: Callable[[PyTree], SamplerState]
    step: Callable[..., tuple[SamplerState, SamplerInfo]]
    blank: Callable[[PyTree], SamplerState]


def _gaussian_like(key: jax.Array, position: PyTree) -> PyTree:
    """Standard normal noise shaped like ``position``, drawn as blackjax's ``generate_gaussian_noise`` draws it."""
    flat, unravel = ravel_pytree(position)
    return unravel(jax.random.normal(key, shape=flat.shape, dtype=flat.dtype))


def langevin(
    logdensity_fn: LogDensity,
    step_size: float | jax.Array,
    grad_clip: float | jax.Array | None = None,
    noise: bool | jax.Array = True,
    monotone: bool | jax.Array = False,
    scale: PyTree | None = None,
) -> Sampler:
    """MALA and the noise-free gradient step in one kernel, switched by a (traced) ``noise`` flag.

    With ``noise`` true a step is exactly :func:`mala`'s (blackjax's MALA kernel: the same
    random draws, proposal, asymmetric MH correction in log space and a NaN log-ratio
    rejected; tested equal); with ``noise`` false it is exactly :func:`gradient_step`'s
    (``x' = x + tau g``, kept unless its log-density is not finite or, with ``monotone``,
    lower than the start's). Because the flag is a
    value, not a Python branch, an engine whose rounds switch from sampling to quenching
    compiles the cost and its gradient once instead of once per kernel. ``scale``: per-coordinate
    ``c`` for both (``x + tau c^2 g + sqrt(2 tau) c xi``, the matching correction; module docstring).
    """
    target = sanitize(logdensity_fn, grad_clip)
    noise = jnp.asarray(noise, bool)

    def init(position: PyTree) -> SamplerState:
        return _state_from(position, target)

    def blank(position: PyTree) -> SamplerState:
        """A placeholder state at ``position`` for ``step(..., first=True)`` (nothing evaluated)."""
        value = jax.eval_shape(target, position)
        return SamplerState(position, jnp.full(value.shape, -jnp.inf, value.dtype), jax.tree.map(jnp.zeros_like, position))

    def step(key: jax.Array, state: SamplerState, first: bool | jax.Array = False) -> tuple[SamplerState, SamplerInfo]:
        """One step; with ``first`` (traced) it only evaluates ``state.position`` (= ``init``), so a
        scan over ``first, step, step, ...`` has one evaluation site of the log-density and gradient."""
        key_noise, key_accept = jax.random.split(key)
        xi = _gaussian_like(key_noise, state.position)
        tau = step_size
        first = jnp.asarray(first, bool)
        sigma = jnp.where(noise & ~first, jnp.sqrt(2 * jnp.asarray(tau)), 0.0)
        drift = jnp.where(first, 0.0, tau)
        proposed = _mala_proposal(state, xi, drift, sigma, scale)
        new = _state_from(proposed, target)
        mh_accept, p_accept = _metropolis(key_accept, _mala_log_ratio(state, new, tau, scale))
        ok = _keep_gradient_step(new.logdensity, state.logdensity, monotone)
        accept = jnp.where(noise, mh_accept, ok) | first
        rate = jnp.where(noise, p_accept, ok.astype(p_accept.dtype))
        chosen = jax.tree.map(lambda a, b: jnp.where(accept, a, b), new, state)
        return SamplerState(*chosen), SamplerInfo(rate, accept, global_norm(state.logdensity_grad))

    sampler = Sampler(init, step)
    return LangevinSampler(sampler.init, sampler.step, blank)


#: Kernels by name, as the engine selects them.
KERNELS: dict[str, Callable[..., Sampler]] = {"mala": mala, "rmh": rmh, "grad": gradient_step}
