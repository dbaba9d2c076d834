"""How likely is a failure: the failure probability of a fixed design, with a 95 % interval.

``P = Pr_{y ~ p_y0}[failure(x, y)]`` for one design ``x``, by four estimators:

=========  ==============================================================================
method     what it does
=========  ==============================================================================
``mc``     plain Monte Carlo on prior samples (as the stress test); exact Clopper-Pearson
           and Wilson intervals. Needs ``~ 100 / P`` calls for a useful interval.
``is``     importance sampling from a mixture of isotropic Gaussians fitted (in standard
           space) to the predicted failures, mixed defensively with the prior; plain and
           self-normalised estimators, their effective sample sizes, a delta-method
           interval on the plain (unbiased) one. As good as the predicted failures.
``smc``    adaptive tempered sequential Monte Carlo towards the failure set: targets
           ``pi_b(z) ~ N(z; 0, I) 2 Phi(b s(z))`` (a probit-smoothed indicator of
           ``s >= 0``; ``smoothing="hinge"``: ``exp(b min(s(z), 0))``) for ``b`` from 0 upwards, each
           increment chosen (bisection, blackjax's ``dichotomy`` and ``log_ess``) so that the
           incremental weights keep an ESS of ``ess_fraction * N`` (0.7); multinomial
           resampling (blackjax); ``moves`` MALA steps per level through the simulator's
           gradient (or RMH, pCN), step size adapted to the acceptance rate; stops once
           ``ess_fraction`` of the particles fail, and ``P = Z_b mean(1{failed} / 2 Phi(b s))``.
``subset`` subset simulation in its SMC form (adaptive multilevel splitting, Cerou et al.
           2012): each level ``s >= L_k`` is the ``1 - p0`` quantile (0.8) of the particles'
           scores; the survivors are resampled multinomially and moved by ``moves`` pCN
           steps on the prior restricted to the level set (exactly reversible, so the
           acceptance does not fall with the dimension; ``mala`` uses the prior's gradient,
           the only one an exact level set has); ``P = prod_k p_k * mean(1{failed})``.
=========  ==============================================================================

``subset`` only uses the order of the scores, so it does not care how the score is
scaled. ``smc`` with the hinge ``exp(b min(s, 0))`` does: a score that grows like the
prior's log-density falls (``|y|^2`` against ``|z|^2 / 2`` in low dimension) makes its
targets jump at ``b = 1/2`` (the tempered prior flattens inside the ball) and its particles
lag, a bias its interval cannot see (coverage 0.08 for d = 2, P = 1e-8). The probit
``log 2 Phi(b s)``, the default, falls like ``-(b s)^2 / 2`` below the failure set, faster
than any such score, so no temperature cancels the prior, and it covers there (0.97; see
``benchmarks/estimators``). For probit-smc the MALA drift uses the gradient of ``s`` times
the inverse Mills ratio; the hinge's is the gradient of ``min(s, 0)``.

**Standard space.** ``is``, ``smc`` and ``subset`` work on ``z ~ N(0, I)`` with
``y = failure_prior.from_standard(z)`` (see :mod:`mjx_robust.priors`), so their target is
exactly the prior's sampling distribution (not a smoothed ``log_prob``). A prior without
the maps raises :class:`ProblemError` naming what is missing; ``mc`` needs only ``sample``.

**Score.** Levels and tempering need a continuous score ``s`` with failure at ``s >= 0``:
``Problem.margin`` when the failure is ``J >= failure_level`` or ``failure_fn`` returns a
float margin. For a *boolean* ``failure_fn`` the cost is the importance function: ``s =
J - failure_level`` when a level is given (else ``s = J``, usable by ``subset`` and ``is``
only), and the predicate decides at the end: ``smc`` weighs the final particles by
``1{failed} exp(-b min(s, 0))``, and ``subset`` adds, level by level, the predicate's
failures that fall below the next level (``P = sum_k P(s >= L_k) Pr[failed, s < L_{k+1} |
s >= L_k]``), so both stay exact whatever the relation between predicate and cost (a
failure the cost does not lead to is only seen by plain Monte Carlo on the level where it
drops out). A non-finite cost is a failure with score ``+inf``.

**Intervals.** ``smc`` and ``subset`` resample multinomially, so the variance of their
estimate is estimated from one run by Lee & Whiteley's genealogy estimator (Biometrika
2018; consistent for adaptive SMC, Du & Guyader 2021) from the particles' generation-0
ancestors; the interval is log-normal with that variance. (It cannot see a bias from
particles that lag behind their target, as in ``smc``'s case above.) ``is`` uses the delta
method on the plain estimator (the proposal and the prior are both normalised).

**Batching.** Every method is one pure function of ``(design, key)``: particles are batched
with ``vmap``, the adaptive loop is a ``lax.while_loop`` (no host loop per level or
chain), and :func:`estimate_repeats` runs independent repeats in one compiled call (a
``lax.map`` over keys, which compiles as one repeat does). ``sharding`` (a
``NamedSharding`` over the chain axis, ``mjx_robust.sharding.chain_sharding``) spreads the
particles or samples over devices; with a particle count divisible by the devices the
numbers are those of one device. Compiled estimators are cached per problem, method,
budget, options and shapes. Simulator calls are counted where they happen, per repeat;
``gradient_calls`` counts the calls that also differentiated the simulator (MALA).

**Layout.** ``intervals`` (the binomial and log-normal intervals), ``result``
(:class:`Estimate`), ``model`` (standard space, the score, the options), ``mc``,
``importance`` (``is``), ``particles`` (``smc`` and ``subset``: two builders over one particle
loop, their moves from :mod:`mjx_robust.samplers`); this module holds the entry points.

Wrappers: ``mjx-robust estimate DIR`` (:func:`mjx_robust.runner.estimate_run`: a run
folder's repaired design, ``is`` fitted on its failing chains, ``estimate.json`` with the
failure modes, ``estimate_failures.npz``, ``modes.rrd`` with one representative per mode);
the stress test sorts its observed failures into those modes; the scenario agreement runs
against ``method="mc"`` with a large budget are ``scripts/bench_estimate_scenarios.py``.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from mjx_robust import sharding as shard_lib
from mjx_robust.config import ESTIMATE_BUDGET
from mjx_robust.errors import ConfigError
from mjx_robust.estimate.importance import ImportanceProposal, _is_setup, _is_summary, fit_proposal
from mjx_robust.estimate.intervals import Z95, clopper_pearson_interval, lognormal_interval, wilson_interval
from mjx_robust.estimate.mc import _mc_core, _mc_summary
from mjx_robust.estimate.model import METHODS, _check_budget, _model, _resolve_options
from mjx_robust.estimate.particles import _particle_core, _particle_summary
from mjx_robust.estimate.result import Estimate
from mjx_robust.problem import Problem

__all__ = [
    "METHODS",
    "Estimate",
    "estimate",
    "estimate_repeats",
    "clopper_pearson_interval",
    "wilson_interval",
    "lognormal_interval",
    "ImportanceProposal",
    "fit_proposal",
    "Z95",
]

PyTree = Any


def _prepare(problem, design, method, budget, predicted_failures, sharding, options):
    budget = _check_budget(budget)
    if method not in METHODS:
        raise ConfigError(f"unknown estimation method {method!r}; choose one of {', '.join(METHODS)}")
    devices = 1 if sharding is None else int(sharding.mesh.size)
    opts = _resolve_options(method, budget, dict(options), devices)
    model = _model(problem, standard=method != "mc")
    extra = ()
    if method == "mc":
        core = _mc_core(problem, model, budget, opts, sharding)
    elif method == "is":
        core, extra, opts = _is_setup(model, predicted_failures, budget, opts, sharding)
    else:
        core = _particle_core(model, method, opts, sharding)
    return budget, opts, core, extra


def _summary(method, raw, budget, opts):
    if method == "mc":
        return _mc_summary(raw, budget, opts)
    if method == "is":
        return _is_summary(raw, budget, opts)
    return _particle_summary(raw, budget, opts)


def _make_estimate(method, summary, raw, budget, wall, compile_time, with_samples) -> Estimate:
    failures = costs = weights = groups = None
    if with_samples:
        if "mask" in summary:
            idx = np.flatnonzero(summary["mask"])
        else:
            idx = np.arange(summary["kept"])
        failures = jax.tree.map(lambda leaf: np.asarray(leaf)[idx], raw["samples"])
        costs = np.asarray(raw["sample_costs"], dtype=np.float64)[idx]
        weights = np.asarray(summary["weights"], dtype=np.float64)
        if "sample_groups" in raw:
            groups = np.asarray(raw["sample_groups"])[idx]
    return Estimate(
        method=method,
        p=float(summary["p"]),
        interval=(float(summary["interval"][0]), float(summary["interval"][1])),
        interval_kind=summary["interval_kind"],
        simulator_calls=int(summary["simulator_calls"]),
        gradient_calls=int(summary["gradient_calls"]),
        ess=float(summary["ess"]),
        wall_time=float(wall),
        compile_time=float(compile_time),
        converged=bool(summary["converged"]),
        budget=int(budget),
        levels=summary["levels"],
        diagnostics=summary["diagnostics"],
        failures=failures,
        failure_costs=costs,
        failure_weights=weights,
        failure_groups=groups,
    )


_CACHE: collections.OrderedDict = collections.OrderedDict()
_CACHE_SIZE = 32


def _compiled(core: Callable, what: tuple, args: tuple, batched: bool):
    """The compiled ``core`` (vmapped over the key when ``batched``), cached by problem,
    method, budget, options, sharding, repeats and argument shapes: estimating the same
    problem again (another design, key or proposal of the same size) does not recompile."""
    problem, method, budget, opts, sharding, repeats = what
    avals = jax.eval_shape(lambda t: t, args)
    key = (problem, method, budget, tuple(sorted(opts.items())), sharding, repeats, jax.tree.structure(args), str(avals))
    try:
        hit = _CACHE.get(key)
    except TypeError:  # an unhashable problem: no caching
        hit, key = None, None
    if hit is not None:
        _CACHE.move_to_end(key)
        return hit
    if batched:  # repeats one after another inside one call: compiles as one repeat does, and no repeat waits for the slowest

        def fn(design, keys, *extra):
            return jax.lax.map(lambda k: core(design, k, *extra), keys)

    else:
        fn = core
    compiled = jax.jit(fn).lower(*args).compile()
    if key is not None:
        _CACHE[key] = compiled
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return compiled


def _place_design(design, sharding):
    if sharding is None:
        return design
    return shard_lib.put_replicated(design, sharding.mesh)


def estimate(
    problem: Problem,
    design: PyTree,
    key: jax.Array,
    method: str = "smc",
    budget: int = ESTIMATE_BUDGET,
    *,
    predicted_failures: PyTree | None = None,
    sharding=None,
    **options: Any,
) -> Estimate:
    """The probability that ``design`` fails under ``problem.failure_prior``.

    Args:
      problem: the system (its failure: ``failure_level`` or ``failure_fn``).
      design: one design ``x`` (no leading axis).
      key: a JAX key; the result is a deterministic function of it.
      method: ``"mc"``, ``"is"``, ``"smc"`` or ``"subset"`` (see the module docstring).
      budget: at most this many simulator calls.
      predicted_failures: failure samples ``y`` (leading axis = samples) for ``is``'s
        proposal, e.g. a run's final failure chains, or an :class:`Estimate` whose failure
        samples (with their weights and ancestor groups) to use.
      sharding: a ``NamedSharding`` over the chain axis (``mjx_robust.sharding.chain_sharding``).
      options: per method (unknown ones are a :class:`ConfigError`):
        ``mc``: ``batch`` (10 000), ``keep`` (failure samples kept, 1000);
        ``is``: ``batch``, ``keep``, ``defensive`` (the prior's share, 0.1), ``scale`` (covariance
        multiplier, 1), ``components`` (most mixture components, 8), ``seed`` (clustering);
        ``smc``: ``particles`` (from the budget), ``moves`` (5 per level), ``kernel`` (``mala``,
        ``rmh``, ``pcn``), ``ess_fraction`` (0.7), ``step_size``, ``max_levels``, ``smoothing``
        (``probit``, or ``hinge``);
        ``subset``: ``particles``, ``moves``, ``kernel`` (``pcn``, ``mala``), ``p0`` (0.2),
        ``step_size``, ``max_levels``.
    """
    budget, opts, core, extra = _prepare(problem, design, method, budget, predicted_failures, sharding, options)
    design = _place_design(design, sharding)
    t0 = time.perf_counter()
    compiled = _compiled(core, (problem, method, budget, opts, sharding, None), (design, key, *extra), batched=False)
    t1 = time.perf_counter()
    raw = jax.block_until_ready(compiled(design, key, *extra))
    wall = time.perf_counter() - t1
    raw = shard_lib.to_host(raw)
    summary = _summary(method, raw, budget, opts)
    return _make_estimate(method, summary, raw, budget, wall, t1 - t0, with_samples=True)


def estimate_repeats(
    problem: Problem,
    design: PyTree,
    key: jax.Array,
    method: str,
    budget: int,
    repeats: int,
    *,
    predicted_failures: PyTree | None = None,
    sharding=None,
    keep_samples: bool = False,
    **options: Any,
) -> list[Estimate]:
    """``repeats`` independent estimates (keys ``split(key, repeats)``) in one compiled call
    (a ``lax.map`` over the keys: the repeats run one after another on device).

    Same arguments as :func:`estimate`; for ``is`` the proposal is fitted once and shared.
    ``wall_time`` of each is the call's time divided by ``repeats``. The failure samples
    are dropped unless ``keep_samples``.
    """
    if not (isinstance(repeats, (int, np.integer)) and repeats >= 1):
        raise ConfigError(f"repeats must be a positive integer; got {repeats!r}")
    budget, opts, core, extra = _prepare(problem, design, method, budget, predicted_failures, sharding, options)
    design = _place_design(design, sharding)
    keys = jax.random.split(key, int(repeats))
    t0 = time.perf_counter()
    compiled = _compiled(core, (problem, method, budget, opts, sharding, int(repeats)), (design, keys, *extra), batched=True)
    t1 = time.perf_counter()
    raw = jax.block_until_ready(compiled(design, keys, *extra))
    wall = (time.perf_counter() - t1) / repeats
    raw = shard_lib.to_host(raw)
    out = []
    for r in range(int(repeats)):
        one = jax.tree.map(lambda leaf, r=r: leaf[r], raw)
        summary = _summary(method, one, budget, opts)
        out.append(_make_estimate(method, summary, one, budget, wall, (t1 - t0) / repeats, with_samples=keep_samples))
    return out
