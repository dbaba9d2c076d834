"""``smc`` and ``subset``: two builders over one particle loop (a Feynman-Kac skeleton).

The loop (:func:`_particle_loop`) is the same for both: reweight the particles by the next
level's potentials, resample multinomially (blackjax), move them by ``moves`` MCMC steps of
the chosen kernel (:func:`mjx_robust.samplers.metropolis_step`: ``mala``, ``rmh``, ``pcn``)
with the step size adapted to the kernel's target acceptance, and keep Lee & Whiteley's
variance estimate from the generation-0 ancestors. What differs is a :class:`_Levels`:

* :func:`_smc_levels`: adaptive tempering of ``N(z; 0, I) 2 Phi(b s(z))`` (or the hinge
  ``exp(b min(s, 0))``), each increment chosen so that the weights keep an ESS of
  ``ess_fraction * N`` (blackjax's ``dichotomy`` and ``log_ess``);
* :func:`_subset_levels`: levels ``s >= L_k`` at the ``1 - p0`` quantile of the scores, the
  prior restricted to the level set as the target (adaptive multilevel splitting).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import samplers
from mjx_robust.config import RunConfig
from mjx_robust.errors import ProblemError
from mjx_robust.estimate.intervals import Z95, lognormal_interval
from mjx_robust.estimate.model import _constrain, _Model

#: The kernels' target acceptance rates for the step-size adaptation: MALA's and RMH's are the
#: engine's (:class:`mjx_robust.config.RunConfig`), pCN's is the estimators' own.
_TARGET_ACCEPT = {"mala": RunConfig.target_accept_mala, "rmh": RunConfig.target_accept_rmh, "pcn": 0.3}


class _Particles(NamedTuple):
    z: jax.Array  # (N, d)
    s: jax.Array  # (N,) score
    f: jax.Array  # (N,) failed
    c: jax.Array  # (N,) cost
    g: jax.Array  # (N, d) gradient of min(s, 0) (zeros unless the kernel uses it)


_HIST = ("level", "conditional", "acceptance", "step_size", "ancestors", "failed_fraction")


class _Loop(NamedTuple):
    parts: _Particles
    eve: jax.Array  # (N,) index of each particle's generation-0 ancestor
    level: jax.Array  # current temperature (smc) or threshold (subset)
    log_z: jax.Array  # log prod of the mean potentials so far
    k: jax.Array  # levels done
    step: jax.Array  # kernel step size
    calls: jax.Array
    grad_calls: jax.Array
    sd_sum: jax.Array  # subset: sum of standard deviations of the earlier terms
    p_sum: jax.Array  # subset: sum of the earlier terms
    hist: dict
    done: jax.Array  # the loop has ended
    final: jax.Array  # it ended because the failure set was reached (or no progress is possible)


def _lee_whiteley(h: jax.Array, eve: jax.Array, log_z: jax.Array, k: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(gamma, var)``: ``gamma = Z mean(h)`` and Lee & Whiteley's estimate of its variance after ``k`` resamplings.

    ``var = Z^2 [mean(h)^2 - (N / (N - 1))^(k + 1) N^-2 sum_{i, j: E_i != E_j} h_i h_j]``.
    """
    n = h.shape[0]
    h = h.astype(jnp.float64) if jax.config.jax_enable_x64 else h.astype(jnp.float32)
    by_eve = jax.ops.segment_sum(h, eve, num_segments=n)
    total = jnp.sum(h)
    cross = total * total - jnp.sum(by_eve * by_eve)
    mean = total / n
    factor = jnp.exp((k + 1.0) * jnp.log(n / (n - 1.0)))
    rel = mean * mean - factor * cross / (float(n) * n)  # a float: n * n of 46,341 particles is past int32
    z2 = jnp.exp(2.0 * log_z)
    return jnp.exp(log_z) * mean, z2 * rel


class _Levels(NamedTuple):
    """What makes the particle loop ``smc`` or ``subset``."""

    start: float  # the first level
    smooth: Callable | None  # s -> the function of the score whose gradient MALA's drift uses (None: no simulator gradient)
    log_target: Callable  # (z, s, level) -> the target's log-density in standard space, up to a constant
    drift: Callable  # (z, s, g, level) -> the gradient of log_target (g: the gradient of smooth(s))
    next_level: Callable  # (particles, level) -> (new level, log potentials, final?)
    below: Callable | None  # (particles, new level) -> the failures left below it, counted at this level (subset)
    final_weight: Callable  # (particles, level) -> the weight h of each final particle


def _hinge(s):
    """The tempered log-likelihood ``min(s, 0)``: 0 on the failure set, negative below it."""
    return jnp.minimum(s, 0.0)


def _smc_levels(model: _Model, opts: dict) -> _Levels:
    if model.cap is None:
        raise ProblemError(
            "smc needs a failure threshold on a continuous score: a float failure_fn margin or a failure_level; "
            "a boolean failure_fn without failure_level works with 'subset' or 'is'"
        )
    n, ess_fraction = opts["particles"], opts["ess_fraction"]
    probit = opts["smoothing"] == "probit"

    def lik(level, s):
        """smc's log-likelihood at temperature ``level``: ``level min(s, 0)`` (hinge) or
        ``log(2 Phi(level s))`` (probit: 0 at level 0, -> log 2 on the failure set and -inf off
        it as level grows); -inf where the score is -inf, and the limit where it is +inf."""
        if not probit:
            return jnp.where(s > -jnp.inf, level * _hinge(jnp.where(s > -jnp.inf, s, 0.0)), -jnp.inf)
        t = level * jnp.where(jnp.isfinite(s), s, 0.0)
        out = math.log(2.0) + jax.scipy.special.log_ndtr(t)
        out = jnp.where(s == jnp.inf, jnp.where(level > 0, math.log(2.0), 0.0), out)
        return jnp.where(s == -jnp.inf, -jnp.inf, out)

    def lik_slope(level, s):
        """``d lik / d g`` where ``g`` is the stored gradient (of ``min(s, 0)``, or of ``s`` for probit)."""
        if not probit:
            return level
        t = level * jnp.where(jnp.isfinite(s), s, 0.0)
        mills = jnp.exp(jax.scipy.stats.norm.logpdf(t) - jax.scipy.special.log_ndtr(t))
        return jnp.where(jnp.isfinite(s), level * mills, 0.0)

    def next_level(parts: _Particles, level):
        s = parts.s
        finite = s > -jnp.inf
        frac_fail = jnp.mean(parts.f)
        from blackjax.smc.ess import log_ess
        from blackjax.smc.solver import dichotomy

        def logg(delta):
            return jnp.where(finite, lik(level + delta, s) - jnp.where(finite, lik(level, s), 0.0), -jnp.inf)

        def fun(u):
            return log_ess(logg(jnp.exp(u))) - jnp.log(ess_fraction * n)

        u = dichotomy(fun, -25.0, 25.0, eps=1e-3, max_iter=80)
        u = jnp.where(jnp.isnan(u), -25.0, u)
        delta = jnp.exp(u)
        final = (frac_fail >= ess_fraction) | ~jnp.any(finite)  # nothing left to temper towards
        return level + delta, logg(delta), final

    return _Levels(
        start=0.0,
        smooth=(lambda s: s) if probit else _hinge,
        log_target=lambda z, s, level: -0.5 * jnp.sum(z * z) + lik(level, s),
        drift=lambda z, s, g, level: -z + lik_slope(level, s) * g,
        next_level=next_level,
        below=None,
        final_weight=lambda parts, level: jnp.where(parts.f, jnp.exp(-lik(level, jnp.where(parts.s > -jnp.inf, parts.s, 0.0))), 0.0),
    )


def _subset_levels(model: _Model, opts: dict) -> _Levels:
    n, p0, cap = opts["particles"], opts["p0"], model.cap
    n_keep = max(1, int(math.ceil(p0 * n)))

    def next_level(parts: _Particles, level):
        s = parts.s
        s_desc = -jnp.sort(-s)
        lvl = s_desc[n_keep - 1]
        stalled = lvl <= level
        if cap is None:
            final = (jnp.mean(parts.f) >= p0) | stalled
        else:
            final = (lvl >= cap) | stalled
        return lvl, jnp.where(s >= lvl, 0.0, -jnp.inf), final

    return _Levels(
        start=-jnp.inf,
        smooth=None,
        log_target=lambda z, s, level: jnp.where(s >= level, -0.5 * jnp.sum(z * z), -jnp.inf),
        drift=lambda z, s, g, level: -z + 0.0,  # the prior's: the only gradient an exact level set has
        next_level=next_level,
        below=lambda parts, lvl: (parts.f & (parts.s < lvl)).astype(jnp.float32),  # predicate failures below the next level
        final_weight=lambda parts, level: parts.f.astype(jnp.float32),
    )


_LEVELS = {"smc": _smc_levels, "subset": _subset_levels}


def _particle_core(model: _Model, method: str, opts: dict, sharding):
    """The compiled-to-be ``run(design, key)`` of ``smc`` or ``subset``."""
    return _particle_loop(model, _LEVELS[method](model, opts), opts, sharding)


def _particle_loop(model: _Model, levels: _Levels, opts: dict, sharding):
    n, moves, max_levels, kernel = opts["particles"], opts["moves"], opts["max_levels"], opts["kernel"]
    d = model.dim
    use_grad = levels.smooth is not None and kernel == "mala"
    if opts["step_size"] is not None:
        step0 = float(opts["step_size"])
    elif kernel == "mala":
        step0 = 0.5 * d ** (-1.0 / 3.0)
    elif kernel == "rmh":
        step0 = 0.5 * 2.38**2 / d
    else:
        step0 = 0.5  # pCN: sqrt(1 - rho^2)
    target_accept = _TARGET_ACCEPT[kernel]

    # one particle, one simulator call
    if use_grad:

        def evaluate(design, z):
            def fn(z_):
                s, f, c = model.evaluate(design, z_)
                return levels.smooth(s), (s, f, c)

            (_, (s, f, c)), g = jax.value_and_grad(fn, has_aux=True)(z)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            return s, f, c, g

    else:

        def evaluate(design, z):
            s, f, c = model.evaluate(design, z)
            return s, f, c, jnp.zeros_like(z)

    def state_of(z, s, g, level):
        """The kernel's view of a particle: its position, log target and (MALA) the target's gradient."""
        grad = levels.drift(z, s, g, level) if kernel == "mala" else g
        return samplers.SamplerState(z, levels.log_target(z, s, level), grad)

    def move_all(design, key, parts: _Particles, level, step):
        def body(carry, step_key):
            p, step_ = carry
            keys = _constrain(jax.random.split(step_key, n), sharding)

            def at(z):
                s, f, c, g = evaluate(design, z)
                return state_of(z, s, g, level), (s, f, c, g)

            move = samplers.metropolis_step(kernel, at, step_)

            def one(k, z, s, f, c, g):
                state, aux, info = move(k, state_of(z, s, g, level), (s, f, c, g))
                return (state.position, *aux), info.acceptance_rate

            (z, s, f, c, g), acc = jax.vmap(one)(keys, *p)
            p = _constrain(_Particles(z, s, f, c, g), sharding)
            mean_acc = jnp.mean(acc)
            new_step = step_ * jnp.exp(mean_acc - target_accept)
            if kernel == "pcn":  # b = sqrt(1 - rho^2) <= 1
                new_step = jnp.minimum(new_step, 1.0)
            return (p, new_step), mean_acc

        (parts, step), accs = jax.lax.scan(body, (parts, step), jax.random.split(key, moves))
        return parts, step, jnp.mean(accs)

    next_level = levels.next_level

    def cond(loop: _Loop):
        return ~loop.done

    def advance(design, key, loop: _Loop, lvl, log_g):
        """One level: reweight by ``exp(log_g)``, resample multinomially, move."""
        k_res, k_move = jax.random.split(jax.random.fold_in(key, loop.k))
        log_mean_g = jax.scipy.special.logsumexp(log_g) - math.log(n)
        p_sum, sd_sum = loop.p_sum, loop.sd_sum
        if levels.below is not None:  # the failures that drop out at this level: their term, with its variance
            h = levels.below(loop.parts, lvl)
            term, var = _lee_whiteley(h, loop.eve, loop.log_z, loop.k)
            p_sum, sd_sum = p_sum + term, sd_sum + jnp.sqrt(jnp.maximum(var, 0.0))
        from blackjax.smc.resampling import multinomial

        weights = jnp.exp(log_g - jax.scipy.special.logsumexp(log_g))
        ancestors = multinomial(k_res, weights, n)
        parts = _constrain(jax.tree.map(lambda a: a[ancestors], loop.parts), sharding)
        eve = loop.eve[ancestors]
        parts, step, acc = move_all(design, k_move, parts, lvl, loop.step)
        distinct = jnp.sum(jax.ops.segment_sum(jnp.ones(n), eve, num_segments=n) > 0)
        row = (lvl, jnp.exp(log_mean_g), acc, loop.step, distinct.astype(jnp.float32), jnp.mean(parts.f))
        hist = {name: loop.hist[name].at[loop.k].set(v) for name, v in zip(_HIST, row)}
        return loop._replace(
            parts=parts,
            eve=eve,
            level=lvl,
            log_z=loop.log_z + log_mean_g,
            k=loop.k + 1,
            step=step,
            calls=loop.calls + n * moves,
            grad_calls=loop.grad_calls + (n * moves if use_grad else 0),
            sd_sum=sd_sum,
            p_sum=p_sum,
            hist=hist,
        )

    def body(design, key, loop: _Loop):
        lvl, log_g, final = next_level(loop.parts, loop.level)
        stop = final | (loop.k >= max_levels)
        return jax.lax.cond(
            stop,
            lambda lp: lp._replace(done=jnp.bool_(True), final=final),
            lambda lp: advance(design, key, lp, jnp.asarray(lvl, jnp.float32), log_g.astype(jnp.float32)),
            loop,
        )

    def run(design, key):
        k_init, k_loop = jax.random.split(key)
        z0 = _constrain(jax.random.normal(k_init, (n, d)), sharding)
        s, f, c, g = jax.vmap(evaluate, in_axes=(None, 0))(design, z0)
        parts = _constrain(_Particles(z0, s, f, c, g), sharding)
        hist = {name: jnp.full(max_levels, jnp.nan, jnp.float32) for name in _HIST}
        start_level = jnp.float32(levels.start)
        loop = _Loop(
            parts,
            jnp.arange(n),
            start_level,
            jnp.float32(0.0),
            jnp.int32(0),
            jnp.float32(step0),
            jnp.int32(n),
            jnp.int32(n if use_grad else 0),
            jnp.float32(0.0),
            jnp.float32(0.0),
            hist,
            jnp.bool_(False),
            jnp.bool_(False),
        )
        loop = jax.lax.while_loop(cond, lambda lp: body(design, k_loop, lp), loop)
        final = loop.final
        parts = loop.parts
        h = levels.final_weight(parts, loop.level)
        term, var = _lee_whiteley(h, loop.eve, loop.log_z, loop.k)
        p = loop.p_sum + term
        sd = loop.sd_sum + jnp.sqrt(jnp.maximum(var, 0.0))
        distinct = jnp.sum(jax.ops.segment_sum(jnp.ones(n), loop.eve, num_segments=n) > 0)
        return {
            "p": p,
            "sd": sd,
            "final_term": term,
            "log_z": loop.log_z,
            "levels_done": loop.k,
            "final": final,
            "calls": loop.calls,
            "grad_calls": loop.grad_calls,
            "final_level": loop.level,
            "ancestors": distinct,
            "hist": loop.hist,
            "failed": parts.f,
            "samples": jax.vmap(model.to_y)(parts.z),
            "sample_costs": parts.c,
            "sample_weights": h,
            "sample_groups": loop.eve,
        }

    return run


def _particle_summary(raw: dict, budget: int, opts: dict) -> dict:
    p = float(raw["p"])
    sd = float(raw["sd"])
    var = sd * sd
    k = int(raw["levels_done"])
    converged = bool(raw["final"])
    n = opts["particles"]
    if p > 0:
        interval = lognormal_interval(p, var)
    else:  # no failure reached: bound by the chance that none of the last N particles fails
        interval = (0.0, min(1.0, math.exp(float(raw["log_z"])) * (1.0 - 0.025 ** (1.0 / n))))
    levels = {name: np.asarray(v, dtype=np.float64)[:k].tolist() for name, v in raw["hist"].items()}
    failed = np.asarray(raw["failed"], dtype=bool)
    diag = {
        "particles": n,
        "moves": opts["moves"],
        "kernel": opts["kernel"],
        "levels": k,
        "max_levels": opts["max_levels"],
        "std_error": sd,
        "relative_std_error": sd / p if p > 0 else math.nan,
        "final_level": float(raw["final_level"]),
        "final_failed_fraction": float(failed.mean()),
        "log_normaliser": float(raw["log_z"]),
        "distinct_ancestors": int(raw["ancestors"]),
        "interval_normal": [max(0.0, p - Z95 * sd), min(1.0, p + Z95 * sd)],
    }
    diag.update({name: opts[name] for name in ("ess_fraction", "p0") if name in opts})  # smc's, subset's
    kept = int(failed.sum())
    return {
        "p": p,
        "interval": interval,
        "interval_kind": "lognormal-lee-whiteley",
        "simulator_calls": int(raw["calls"]),
        "gradient_calls": int(raw["grad_calls"]),
        "ess": float(p * (1 - p) / var) if var > 0 else math.inf,
        "converged": converged,
        "levels": levels,
        "diagnostics": diag,
        "kept": kept,
        "mask": failed,
        "weights": np.asarray(raw["sample_weights"], dtype=np.float64)[failed],
    }
