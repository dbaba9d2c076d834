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

Wrappers: ``mjx-robust estimate DIR`` (:func:`mjx_robust.runner.estimate_run`: a run
folder's repaired design, ``is`` fitted on its failing chains, ``estimate.json`` with the
failure modes, ``estimate_failures.npz``, ``modes.rrd`` with one representative per mode);
the stress test sorts its observed failures into those modes; the scenario agreement runs
against ``method="mc"`` with a large budget are ``scripts/bench_estimate_scenarios.py``.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from mjx_robust.errors import ConfigError, ProblemError
from mjx_robust.priors import check_prior, check_standard_map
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
]

PyTree = Any

#: The estimators, by name.
METHODS = ("mc", "is", "smc", "subset")

Z95 = 1.959963984540054

# Options each method accepts, with their defaults (budget-dependent ones are None here).
_OPTIONS: dict[str, dict[str, Any]] = {
    "mc": {"batch": 10_000, "keep": 1000},
    "is": {"batch": 10_000, "keep": 1000, "defensive": 0.1, "scale": 1.0, "components": 8, "seed": 0},
    "smc": {
        "particles": None,
        "moves": 5,
        "kernel": "mala",
        "ess_fraction": 0.7,
        "step_size": None,
        "max_levels": None,
        "smoothing": "probit",
    },
    "subset": {"particles": None, "moves": 5, "kernel": "pcn", "p0": 0.2, "step_size": None, "max_levels": None},
}
_KERNELS = {"smc": ("mala", "rmh", "pcn"), "subset": ("pcn", "mala")}
_SMOOTHINGS = ("probit", "hinge")
_TARGET_ACCEPT = {"mala": 0.574, "rmh": 0.234, "pcn": 0.3}


# --- intervals --------------------------------------------------------------------------------


def clopper_pearson_interval(failures: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) binomial interval: covers with probability >= ``level`` for every ``p``."""
    from scipy.stats import beta

    if n <= 0:
        return (0.0, 1.0)
    a = (1.0 - level) / 2.0
    lo = 0.0 if failures == 0 else float(beta.ppf(a, failures, n - failures + 1))
    hi = 1.0 if failures == n else float(beta.ppf(1.0 - a, failures + 1, n - failures))
    return (lo, hi)


def wilson_interval(failures: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval for a binomial proportion."""
    from mjx_robust.stress import wilson_interval as wilson

    return wilson(failures, n, z)


def lognormal_interval(p: float, variance: float, z: float = Z95) -> tuple[float, float]:
    """``p exp(+-z r)`` with ``r^2 = log(1 + variance / p^2)``: the 95 % interval of a
    log-normal estimate with that mean and variance (skewed right, as rare-event
    estimates are)."""
    if not (p > 0 and math.isfinite(p)):
        return (0.0, math.nan)
    r = math.sqrt(math.log1p(max(variance, 0.0) / (p * p)))
    return (p * math.exp(-z * r), min(1.0, p * math.exp(z * r)))


# --- the result -------------------------------------------------------------------------------


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.ndarray, jax.Array)):
        return _jsonable(np.asarray(value).tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else (None if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    return value


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A failure probability with its interval and what it cost.

    Attributes:
      method: ``mc``, ``is``, ``smc`` or ``subset``.
      p: the estimate of ``Pr[failure]``.
      interval: a 95 % interval ``(low, high)``.
      interval_kind: how it was made (``clopper-pearson``, ``delta``, ``lognormal-lee-whiteley``).
      simulator_calls: evaluations of the cost (each MALA step counts one, with its gradient).
      gradient_calls: of those, the ones that also differentiated the simulator.
      ess: the MC-equivalent sample size ``p (1 - p) / var(p)``: how many plain Monte-Carlo
        samples would give the same variance (``n`` for ``mc``).
      wall_time: seconds of the compiled call (compile excluded; for repeats, the call's
        time divided by the number of repeats).
      compile_time: seconds to trace and compile.
      converged: whether the adaptive loop reached the failure set within its budget
        (``mc``, ``is``: always).
      budget: the simulator-call budget asked for.
      levels: per level (``smc``: temperatures, ``subset``: thresholds), lists of
        ``level``, ``conditional`` (mean potential), ``acceptance``, ``step_size``, ``ancestors``.
      diagnostics: method-specific numbers (other intervals, ESS of the weights, ...).
      failures: failure samples found (a PyTree of y, leading axis = samples) or ``None``.
      failure_costs: their costs ``J``.
      failure_weights: their relative weights (importance weights for ``is``, else ones):
        the samples weighted so represent the prior conditioned on failure.
      failure_groups: for ``smc`` / ``subset``, each failure sample's generation-0 ancestor
        (samples of one group are correlated; :func:`mjx_robust.modes.find_modes` uses them
        for standard errors); ``None`` for independent samples.
    """

    method: str
    p: float
    interval: tuple[float, float]
    interval_kind: str
    simulator_calls: int
    gradient_calls: int
    ess: float
    wall_time: float
    compile_time: float
    converged: bool
    budget: int
    levels: dict[str, list] = dataclasses.field(default_factory=dict)
    diagnostics: dict[str, Any] = dataclasses.field(default_factory=dict)
    failures: PyTree | None = None
    failure_costs: np.ndarray | None = None
    failure_weights: np.ndarray | None = None
    failure_groups: np.ndarray | None = None

    @property
    def n_failures(self) -> int:
        return 0 if self.failure_costs is None else int(np.size(self.failure_costs))

    def covers(self, p_true: float) -> bool:
        lo, hi = self.interval
        return bool(lo <= p_true <= hi)

    def to_dict(self, samples: bool = True) -> dict[str, Any]:
        """JSON-ready: every number as a float/int/list; the failure samples when ``samples``."""
        out = {
            "method": self.method,
            "p": self.p,
            "interval": list(self.interval),
            "interval_kind": self.interval_kind,
            "simulator_calls": self.simulator_calls,
            "gradient_calls": self.gradient_calls,
            "ess": self.ess,
            "wall_time": self.wall_time,
            "compile_time": self.compile_time,
            "converged": self.converged,
            "budget": self.budget,
            "levels": self.levels,
            "diagnostics": self.diagnostics,
            "n_failures": self.n_failures,
        }
        if samples and self.failures is not None:
            out["failures"] = jax.tree.map(lambda leaf: np.asarray(leaf).tolist(), self.failures)
            out["failure_costs"] = self.failure_costs
            out["failure_weights"] = self.failure_weights
            if self.failure_groups is not None:
                out["failure_groups"] = self.failure_groups
        return _jsonable(out)

    def modes(self, prior=None, **kwargs: Any):
        """The failure modes among :attr:`failures` (:func:`mjx_robust.modes.find_modes`, with
        this estimate's costs, weights and ancestor groups; pass the problem's failure prior
        to cluster in its standard coordinates)."""
        from mjx_robust.modes import find_modes

        if self.failures is None or self.n_failures == 0:
            raise ProblemError(f"{self.method}: this estimate kept no failure samples to group into modes")
        return find_modes(
            self.failures, prior=prior, costs=self.failure_costs, weights=self.failure_weights, groups=self.failure_groups, **kwargs
        )


# --- the problem in standard space -------------------------------------------------------------


class _Model(NamedTuple):
    """The problem seen by the estimators: flat standard coordinates and a score."""

    dim: int
    to_y: Callable[[jax.Array], PyTree]  # flat z (dim,) -> y
    to_z: Callable[[PyTree], jax.Array]
    evaluate: Callable  # (design, z) -> (score, failed, cost); one simulator call
    evaluate_y: Callable  # (design, y) -> (failed, cost)
    cap: float | None  # failure threshold of the score (0), or None: the predicate alone decides
    score: str  # "margin", "cost-level" or "cost"


def _failure_kind(problem: Problem) -> str:
    """'level' (J >= level), 'margin' (failure_fn returns floats) or 'predicate' (booleans)."""
    if not problem.defines_failure:
        raise ProblemError(f"{problem.name}: the problem defines no failure (give failure_level or failure_fn); nothing to estimate")
    if problem.failure_fn is None:
        return "level"
    x, y = problem.design_shape(), problem.failure_shape()
    out = jax.eval_shape(problem.cost, x, y)
    cost, outputs = (out[0], out[1]) if problem.has_aux else (out, None)
    flag = jax.eval_shape(problem.failure_fn, cost, outputs)
    return "predicate" if jnp.dtype(flag.dtype) == jnp.bool_ else "margin"


def _model(problem: Problem, standard: bool) -> _Model:
    if not isinstance(problem, Problem):
        raise ProblemError(f"expected a mjx_robust.Problem, got {type(problem).__name__}")
    check_prior(problem.failure_prior, "failure_prior")
    prior = problem.failure_prior
    if standard:
        check_standard_map(prior, f"{problem.name}: failure_prior")
    problem.check()
    kind = _failure_kind(problem)
    y0 = problem.failure_shape()
    flat0, unravel = ravel_pytree(jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), y0))
    dim = int(flat0.size)

    def to_y(z):
        return prior.from_standard(unravel(z))

    def to_z(y):
        return ravel_pytree(prior.to_standard(y))[0]

    def simulate(design, y):
        out = problem.cost(design, y)
        return (out[0], out[1]) if problem.has_aux else (out, None)

    if kind == "predicate":
        cap = 0.0 if problem.failure_level is not None else None
        score_name = "cost-level" if cap is not None else "cost"
    else:
        cap, score_name = 0.0, "margin"

    def score_of(cost, outputs):
        if kind == "predicate":
            s = cost - problem.failure_level if problem.failure_level is not None else cost
            s = jnp.where(jnp.isfinite(cost), s, jnp.inf)
        else:
            s = problem.margin(cost, outputs)
        return jnp.where(jnp.isnan(s), -jnp.inf, jnp.asarray(s, jnp.float32))

    def evaluate(design, z):
        cost, outputs = simulate(design, to_y(z))
        return score_of(cost, outputs), problem.failed(cost, outputs), jnp.asarray(cost, jnp.float32)

    def evaluate_y(design, y):
        cost, outputs = simulate(design, y)
        return problem.failed(cost, outputs), jnp.asarray(cost, jnp.float32)

    return _Model(dim, to_y, to_z, evaluate, evaluate_y, cap, score_name)


# --- options ---------------------------------------------------------------------------------


def _check_budget(budget: Any) -> int:
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget <= 0:
        raise ConfigError(f"budget must be a positive integer number of simulator calls; got {budget!r}")
    return int(budget)


_INT_OPTIONS = ("batch", "keep", "components", "seed", "particles", "moves", "max_levels")
_FLOAT_OPTIONS = ("defensive", "scale", "ess_fraction", "p0", "step_size")
_STR_OPTIONS = ("kernel", "smoothing")
_INT_NAMES = {  # the wording of the range checks below, for a value that is not an integer at all
    "moves": "moves (MCMC steps per level) must be a positive integer",
    "batch": "batch must be a positive integer",
    "keep": "keep must be a positive integer",
    "components": "components must be a positive integer",
    "particles": "particles must be an integer >= 2",
    "max_levels": "max_levels must be an integer >= 1",
}


def _check_option_types(method: str, opts: dict[str, Any]) -> None:
    """Each option has its kind (an integer, a finite number, a name; ``None`` where the default is
    chosen from the budget), so that a string or a negative seed is a ConfigError, not a traceback."""
    for name, value in opts.items():
        if value is None and _OPTIONS[method].get(name, 0) is None:
            continue
        if name in _INT_OPTIONS:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ConfigError(f"{method}: {_INT_NAMES.get(name, name + ' must be an integer')}; got {value!r}")
            if name == "seed" and not 0 <= int(value) < 2**64:
                raise ConfigError(f"{method}: seed must be an integer in [0, 2**64) (it seeds the proposal's clustering); got {value!r}")
            if name == "max_levels" and int(value) < 1:
                raise ConfigError(f"{method}: max_levels must be an integer >= 1; got {value!r}")
        elif name in _FLOAT_OPTIONS:
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(float(value)):
                raise ConfigError(f"{method}: {name} must be a finite number; got {value!r}")
        elif name in _STR_OPTIONS and not isinstance(value, str):
            raise ConfigError(f"{method}: {name} must be a name; got {value!r}")


def _resolve_options(method: str, budget: int, options: dict[str, Any], devices: int) -> dict[str, Any]:
    if method not in METHODS:
        raise ConfigError(f"unknown estimation method {method!r}; choose one of {', '.join(METHODS)}")
    allowed = _OPTIONS[method]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"method {method!r} has no option(s) {unknown}; it takes {sorted(allowed)}")
    opts = {**allowed, **options}
    _check_option_types(method, opts)
    if method in ("mc", "is"):
        for name in ("batch", "keep"):
            if not (isinstance(opts[name], (int, np.integer)) and opts[name] >= 1):
                raise ConfigError(f"{method}: {name} must be a positive integer; got {opts[name]!r}")
        opts["batch"] = int(math.ceil(min(opts["batch"], budget) / devices) * devices)
        if method == "is":
            if not 0 < opts["defensive"] < 1:
                raise ConfigError(f"is: defensive (the prior's share of the proposal) must be in (0, 1); got {opts['defensive']!r}")
            if not opts["scale"] > 0:
                raise ConfigError(f"is: scale (covariance multiplier) must be > 0; got {opts['scale']!r}")
            if not (isinstance(opts["components"], (int, np.integer)) and opts["components"] >= 1):
                raise ConfigError(f"is: components must be a positive integer; got {opts['components']!r}")
        return opts
    if opts["kernel"] not in _KERNELS[method]:
        raise ConfigError(f"{method}: unknown kernel {opts['kernel']!r}; choose one of {', '.join(_KERNELS[method])}")
    moves = opts["moves"]
    if not (isinstance(moves, (int, np.integer)) and moves >= 1):
        raise ConfigError(f"{method}: moves (MCMC steps per level) must be a positive integer; got {moves!r}")
    if method == "smc" and opts["smoothing"] not in _SMOOTHINGS:
        raise ConfigError(f"smc: unknown smoothing {opts['smoothing']!r}; choose one of {', '.join(_SMOOTHINGS)}")
    if method == "smc" and not 0 < opts["ess_fraction"] < 1:
        raise ConfigError(f"smc: ess_fraction must be in (0, 1); got {opts['ess_fraction']!r}")
    if method == "subset" and not 0 < opts["p0"] < 1:
        raise ConfigError(f"subset: p0 (the conditional probability per level) must be in (0, 1); got {opts['p0']!r}")
    n = opts["particles"]
    if n is None:  # room for about 15 (smc) or 12 (subset) levels: enough for P ~ 1e-8 to 1e-9
        n = max(64, budget // (moves * (15 if method == "smc" else 12) + 1))
    if not (isinstance(n, (int, np.integer)) and n >= 2):
        raise ConfigError(f"{method}: particles must be an integer >= 2; got {n!r}")
    n = int(math.ceil(n / devices) * devices)
    levels = (budget - n) // (n * moves)
    if opts["max_levels"] is not None:
        levels = min(levels, int(opts["max_levels"]))
    if levels < 1:
        raise ConfigError(
            f"{method}: budget {budget} is too small for {n} particles and {moves} moves per level "
            f"(needs at least {n * (1 + moves)} simulator calls)"
        )
    opts["particles"], opts["max_levels"] = n, int(levels)
    if opts["step_size"] is None:
        opts["step_size"] = None  # chosen from the dimension in the core
    elif not opts["step_size"] > 0:
        raise ConfigError(f"{method}: step_size must be > 0; got {opts['step_size']!r}")
    return opts


def _constrain(tree: PyTree, sharding) -> PyTree:
    if sharding is None:
        return tree
    return jax.tree.map(lambda leaf: jax.lax.with_sharding_constraint(leaf, sharding), tree)


# --- mc ---------------------------------------------------------------------------------------


def _mc_core(problem: Problem, model: _Model, budget: int, opts: dict, sharding):
    n, batch, keep = budget, opts["batch"], min(opts["keep"], budget)
    batches = math.ceil(n / batch)
    prior = problem.failure_prior
    y_proto = jax.tree.map(lambda s: jnp.zeros((keep, *s.shape), s.dtype), problem.failure_shape())

    def run(design, key):
        def body(carry, b):
            count, stored, buf, buf_cost = carry
            idx = b * batch + jnp.arange(batch, dtype=jnp.uint32)
            keys = _constrain(jax.vmap(lambda i: jax.random.fold_in(key, i))(idx), sharding)
            ys = jax.vmap(prior.sample)(keys)
            failed, cost = jax.vmap(lambda y: model.evaluate_y(design, y))(ys)
            failed = failed & (idx < n)
            slot = stored + jnp.cumsum(failed) - 1
            slot = jnp.where(failed & (slot < keep), slot, keep)  # keep = out of range: dropped
            buf = jax.tree.map(lambda b_, y: b_.at[slot].set(y, mode="drop"), buf, ys)
            buf_cost = buf_cost.at[slot].set(cost, mode="drop")
            return (count + jnp.sum(failed, dtype=jnp.int32), stored + jnp.sum(failed, dtype=jnp.int32), buf, buf_cost), None

        init = (jnp.int32(0), jnp.int32(0), y_proto, jnp.zeros(keep, jnp.float32))
        (count, _, buf, buf_cost), _ = jax.lax.scan(body, init, jnp.arange(batches, dtype=jnp.uint32))
        return {"failures": count, "samples": buf, "sample_costs": buf_cost}

    return run


def _mc_summary(raw: dict, budget: int, opts: dict) -> dict:
    k, n = int(raw["failures"]), budget
    p = k / n
    kept = min(k, min(opts["keep"], budget))
    return {
        "p": p,
        "interval": clopper_pearson_interval(k, n),
        "interval_kind": "clopper-pearson",
        "simulator_calls": n,
        "gradient_calls": 0,
        "ess": float(n),
        "converged": True,
        "levels": {},
        "diagnostics": {"failures": k, "samples": n, "wilson": list(wilson_interval(k, n))},
        "kept": kept,
        "weights": np.ones(kept),
    }


# --- is ---------------------------------------------------------------------------------------


class ImportanceProposal(NamedTuple):
    """A mixture of isotropic Gaussians in standard space, mixed with the prior:
    ``q(z) = a N(z; 0, I) + (1 - a) sum_k w_k N(z; mu_k, sigma_k^2 I)``."""

    log_weights: jax.Array  # (K,) log w_k
    means: jax.Array  # (K, d)
    sds: jax.Array  # (K,) sigma_k
    defensive: jax.Array  # a

    def log_density(self, z: jax.Array) -> jax.Array:
        d = z.shape[-1]
        half_log_2pi = 0.5 * d * math.log(2 * math.pi)
        diff = z[None, :] - self.means
        mix = -0.5 * jnp.sum(diff * diff, axis=1) / self.sds**2 - d * jnp.log(self.sds) - half_log_2pi + self.log_weights
        prior = -0.5 * jnp.sum(z * z) - half_log_2pi
        a = jnp.asarray(self.defensive, jnp.float32)
        return jnp.logaddexp(jnp.log(a) + prior, jnp.log1p(-a) + jax.scipy.special.logsumexp(mix))

    def sample(self, key: jax.Array) -> jax.Array:
        k_prior, k_comp, k_noise = jax.random.split(key, 3)
        d = self.means.shape[-1]
        xi = jax.random.normal(k_noise, (d,))
        c = jax.random.categorical(k_comp, self.log_weights)
        z_mix = self.means[c] + self.sds[c] * xi
        return jnp.where(jax.random.uniform(k_prior) < self.defensive, xi, z_mix)


def fit_proposal(
    z: np.ndarray,
    *,
    defensive: float = 0.1,
    scale: float = 1.0,
    components: int = 8,
    seed: int = 0,
    weights: np.ndarray | None = None,
    groups: np.ndarray | None = None,
) -> ImportanceProposal:
    """The ``is`` proposal from failure samples ``z`` (n, d) in standard space.

    The samples are grouped by :func:`mjx_robust.modes.cluster` (a diagonal Gaussian
    mixture, BIC choice of up to ``components`` groups). Each group gets a Gaussian at its
    mean with the isotropic spread ``sigma^2 = scale * max(1, tr(S) / d)`` (``S`` its sample
    covariance), weighted by its share; the prior takes ``defensive`` of the mass, which
    bounds every importance weight by ``1 / defensive``.

    Why isotropic and at least the prior's spread: a full covariance estimated from ``n``
    samples in ``d`` dimensions is wrong by ``O(sqrt(d / n))`` in every direction, and the
    weights' variance grows exponentially with the sum of those errors; and in a direction
    where the failure set is a half-space the conditional law has the prior's Gaussian
    tail, which a narrower proposal would miss. A shifted prior is the classical
    design-point proposal, whose relative variance does not grow with ``d``; ``tr(S) / d``
    above 1 widens it for failure sets that surround the origin (e.g. ``|y| >= r``).
    """
    from mjx_robust import modes as modes_lib

    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or z.shape[0] < 1:
        raise ProblemError(f"is: the predicted failures must be a non-empty batch of samples; got shape {z.shape}")
    n, d = z.shape
    if not np.all(np.isfinite(z)):
        raise ProblemError("is: the predicted failures map to non-finite standard coordinates")
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    if n >= 4 and components > 1:
        n_eff = None if groups is None else float(len(np.unique(np.asarray(groups))))
        labels = modes_lib.cluster(z, k_max=min(components, n // 2), standardize=False, seed=seed, n_eff=n_eff).labels
    else:
        labels = np.zeros(n, dtype=int)
    log_w, means, sds = [], [], []
    for label in np.unique(labels):
        sel = labels == label
        members, mw = z[sel], w[sel]
        mean = np.average(members, axis=0, weights=mw)
        spread = float(np.average(np.sum((members - mean) ** 2, axis=1), weights=mw)) / d if members.shape[0] >= 2 else 1.0
        log_w.append(math.log(mw.sum() / w.sum()))
        means.append(mean)
        sds.append(math.sqrt(scale * max(1.0, spread)))
    while len(log_w) < components:  # padded to a fixed size (weight 0): one compiled estimator for any fit
        log_w.append(-math.inf)
        means.append(np.zeros(d))
        sds.append(1.0)
    return ImportanceProposal(
        jnp.asarray(log_w, jnp.float32), jnp.asarray(np.stack(means), jnp.float32), jnp.asarray(sds, jnp.float32), jnp.float32(defensive)
    )


def _is_core(model: _Model, proposal: ImportanceProposal, budget: int, opts: dict, sharding):
    n, batch, keep = budget, opts["batch"], min(opts["keep"], budget)
    batches = math.ceil(n / batch)
    d = model.dim

    def run(design, key, prop):
        def body(carry, b):
            stored, buf, buf_cost, buf_logw = carry
            idx = b * batch + jnp.arange(batch, dtype=jnp.uint32)
            keys = _constrain(jax.vmap(lambda i: jax.random.fold_in(key, i))(idx), sharding)
            zs = jax.vmap(prop.sample)(keys)
            log_q = jax.vmap(prop.log_density)(zs)
            log_w = -0.5 * jnp.sum(zs * zs, axis=1) - 0.5 * d * math.log(2 * math.pi) - log_q
            _, failed, cost = jax.vmap(lambda z: model.evaluate(design, z))(zs)
            valid = idx < n
            failed = failed & valid
            slot = stored + jnp.cumsum(failed) - 1
            slot = jnp.where(failed & (slot < keep), slot, keep)
            buf = buf.at[slot].set(zs, mode="drop")
            buf_cost = buf_cost.at[slot].set(cost, mode="drop")
            buf_logw = buf_logw.at[slot].set(log_w, mode="drop")
            out = (jnp.where(valid, log_w, -jnp.inf), failed)
            return (stored + jnp.sum(failed, dtype=jnp.int32), buf, buf_cost, buf_logw), out

        init = (jnp.int32(0), jnp.zeros((keep, d), jnp.float32), jnp.zeros(keep, jnp.float32), jnp.zeros(keep, jnp.float32))
        (stored, buf, buf_cost, buf_logw), (log_w, failed) = jax.lax.scan(body, init, jnp.arange(batches, dtype=jnp.uint32))
        return {
            "log_w": log_w.reshape(-1)[:n],
            "failed": failed.reshape(-1)[:n],
            "stored": stored,
            "samples": jax.vmap(model.to_y)(buf),
            "sample_costs": buf_cost,
            "sample_log_w": buf_logw,
        }

    return run


def _is_summary(raw: dict, budget: int, opts: dict) -> dict:
    log_w = np.asarray(raw["log_w"], dtype=np.float64)
    f = np.asarray(raw["failed"], dtype=bool)
    n = budget
    w = np.exp(log_w)  # bounded by 1 / defensive
    wf = w * f
    p = float(wf.mean())
    var = float(wf.var(ddof=1) / n) if n > 1 else math.inf
    sw = w.sum()
    p_sn = float(wf.sum() / sw) if sw > 0 else 0.0
    var_sn = float(np.sum(w * w * (f - p_sn) ** 2) / sw**2) if sw > 0 else math.inf
    se = math.sqrt(var)
    kish = float(sw**2 / np.sum(w * w)) if sw > 0 else 0.0
    ess_fail = float(wf.sum() ** 2 / np.sum(wf * wf)) if wf.sum() > 0 else 0.0
    kept = int(min(int(raw["stored"]), min(opts["keep"], budget)))
    diag = {
        "p_self_normalised": p_sn,
        "interval_self_normalised": [max(0.0, p_sn - Z95 * math.sqrt(var_sn)), min(1.0, p_sn + Z95 * math.sqrt(var_sn))],
        "std_error": se,
        "mean_weight": float(w.mean()),
        "ess_kish": kish,
        "ess_failures": ess_fail,
        "failures_drawn": int(f.sum()),
        "max_weight_share": float(wf.max() / wf.sum()) if wf.sum() > 0 else math.nan,
        "interval_lognormal": list(lognormal_interval(p, var)) if p > 0 else [0.0, math.nan],
    }
    interval, kind = (max(0.0, p - Z95 * se), min(1.0, p + Z95 * se)), "delta"
    if not f.any():
        # no failure drawn: the delta interval collapses to [0, 0]. The proposal is a defensive
        # mixture, a draw from the prior with probability `defensive`, so P(a draw fails) >= defensive * P;
        # the exact (Clopper-Pearson) bound for 0 of n bounds that rate, hence P
        interval = (0.0, min(1.0, clopper_pearson_interval(0, n)[1] / float(opts["defensive"])))
        kind = "clopper-pearson/defensive (no failure drawn)"
    return {
        "p": p,
        "interval": interval,
        "interval_kind": kind,
        "simulator_calls": n,
        "gradient_calls": 0,
        "ess": float(p * (1 - p) / var) if var > 0 else 0.0,
        "converged": True,
        "levels": {},
        "diagnostics": diag,
        "kept": kept,
        "weights": np.exp(np.asarray(raw["sample_log_w"], dtype=np.float64)[:kept]),
    }


# --- smc and subset: one Feynman-Kac skeleton ------------------------------------------------------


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
    rel = mean * mean - factor * cross / (n * n)
    z2 = jnp.exp(2.0 * log_z)
    return jnp.exp(log_z) * mean, z2 * rel


def _particle_core(model: _Model, method: str, opts: dict, sharding):
    n, moves, max_levels, kernel = opts["particles"], opts["moves"], opts["max_levels"], opts["kernel"]
    d = model.dim
    cap = model.cap
    if method == "smc" and cap is None:
        raise ProblemError(
            "smc needs a failure threshold on a continuous score: a float failure_fn margin or a failure_level; "
            "a boolean failure_fn without failure_level works with 'subset' or 'is'"
        )
    use_grad = method == "smc" and kernel == "mala"
    if opts["step_size"] is not None:
        step0 = float(opts["step_size"])
    elif kernel == "mala":
        step0 = 0.5 * d ** (-1.0 / 3.0)
    elif kernel == "rmh":
        step0 = 0.5 * 2.38**2 / d
    else:
        step0 = 0.5  # pCN: sqrt(1 - rho^2)
    target_accept = _TARGET_ACCEPT[kernel]
    ess_fraction = opts.get("ess_fraction", 0.5)
    p0 = opts.get("p0", 0.1)
    n_keep = max(1, int(math.ceil(p0 * n)))

    smoothing = opts.get("smoothing", "hinge")
    probit = method == "smc" and smoothing == "probit"

    def hinge(s):
        """The tempered log-likelihood ``min(s, 0)``: 0 on the failure set, negative below it."""
        return jnp.minimum(s, 0.0)

    def lik(level, s):
        """smc's log-likelihood at temperature ``level``: ``level min(s, 0)`` (hinge) or
        ``log(2 Phi(level s))`` (probit: 0 at level 0, -> log 2 on the failure set and -inf off
        it as level grows); -inf where the score is -inf, and the limit where it is +inf."""
        if not probit:
            return jnp.where(s > -jnp.inf, level * hinge(jnp.where(s > -jnp.inf, s, 0.0)), -jnp.inf)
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

    # one particle, one simulator call
    if use_grad:

        def evaluate(design, z):
            def fn(z_):
                s, f, c = model.evaluate(design, z_)
                return (s if probit else hinge(s)), (s, f, c)

            (_, (s, f, c)), g = jax.value_and_grad(fn, has_aux=True)(z)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            return s, f, c, g

    else:

        def evaluate(design, z):
            s, f, c = model.evaluate(design, z)
            return s, f, c, jnp.zeros_like(z)

    def log_target(z, s, level):
        """Log-density of the current target in standard space, up to a constant."""
        prior = -0.5 * jnp.sum(z * z)
        if method == "smc":
            return prior + lik(level, s)
        return jnp.where(s >= level, prior, -jnp.inf)

    def move_one(design, key, z, s, f, c, g, level, step):
        k_prop, k_acc = jax.random.split(key)
        xi = jax.random.normal(k_prop, z.shape)
        if kernel == "pcn":
            b = jnp.minimum(step, 1.0)
            z_new = jnp.sqrt(1.0 - b * b) * z + b * xi
        elif kernel == "rmh":
            z_new = z + jnp.sqrt(2.0 * step) * xi
        else:  # mala
            drift = -z + (lik_slope(level, s) * g if method == "smc" else 0.0)
            z_new = z + step * drift + jnp.sqrt(2.0 * step) * xi
        s_new, f_new, c_new, g_new = evaluate(design, z_new)
        lt, lt_new = log_target(z, s, level), log_target(z_new, s_new, level)
        if kernel == "pcn":  # prior-reversible: only the likelihood / indicator enters
            log_ratio = lt_new - lt + 0.5 * (jnp.sum(z_new * z_new) - jnp.sum(z * z))
        elif kernel == "rmh":
            log_ratio = lt_new - lt
        else:
            drift_new = -z_new + (lik_slope(level, s_new) * g_new if method == "smc" else 0.0)
            fwd = -jnp.sum((z_new - z - step * drift) ** 2) / (4.0 * step)
            bwd = -jnp.sum((z - z_new - step * drift_new) ** 2) / (4.0 * step)
            log_ratio = lt_new - lt + bwd - fwd
        log_ratio = jnp.where(jnp.isfinite(lt_new), log_ratio, -jnp.inf)
        accept_prob = jnp.minimum(1.0, jnp.exp(jnp.where(jnp.isnan(log_ratio), -jnp.inf, log_ratio)))
        ok = jax.random.uniform(k_acc) < accept_prob
        pick = lambda a, b: jnp.where(ok, a, b)  # noqa: E731
        return pick(z_new, z), pick(s_new, s), pick(f_new, f), pick(c_new, c), pick(g_new, g), accept_prob

    def move_all(design, key, parts: _Particles, level, step):
        def body(carry, step_key):
            p, step_ = carry
            keys = _constrain(jax.random.split(step_key, n), sharding)
            z, s, f, c, g, acc = jax.vmap(move_one, in_axes=(None, 0, 0, 0, 0, 0, 0, None, None))(design, keys, *p, level, step_)
            p = _constrain(_Particles(z, s, f, c, g), sharding)
            mean_acc = jnp.mean(acc)
            new_step = step_ * jnp.exp(mean_acc - target_accept)
            if kernel == "pcn":  # b = sqrt(1 - rho^2) <= 1
                new_step = jnp.minimum(new_step, 1.0)
            return (p, new_step), mean_acc

        (parts, step), accs = jax.lax.scan(body, (parts, step), jax.random.split(key, moves))
        return parts, step, jnp.mean(accs)

    def next_level(parts: _Particles, level):
        """``(new level, log potentials, final?)`` from the current particles."""
        s = parts.s
        if method == "smc":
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
        s_desc = -jnp.sort(-s)
        lvl = s_desc[n_keep - 1]
        stalled = lvl <= level
        if cap is None:
            final = (jnp.mean(parts.f) >= p0) | stalled
        else:
            final = (lvl >= cap) | stalled
        return lvl, jnp.where(s >= lvl, 0.0, -jnp.inf), final

    def cond(loop: _Loop):
        return ~loop.done

    def advance(design, key, loop: _Loop, lvl, log_g):
        """One level: reweight by ``exp(log_g)``, resample multinomially, move."""
        k_res, k_move = jax.random.split(jax.random.fold_in(key, loop.k))
        log_mean_g = jax.scipy.special.logsumexp(log_g) - math.log(n)
        p_sum, sd_sum = loop.p_sum, loop.sd_sum
        if method == "subset":  # predicate failures below the next level: their term, with its variance
            h = (loop.parts.f & (loop.parts.s < lvl)).astype(jnp.float32)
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
        start_level = jnp.float32(0.0) if method == "smc" else jnp.float32(-jnp.inf)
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
        if method == "smc":
            h = jnp.where(parts.f, jnp.exp(-lik(loop.level, jnp.where(parts.s > -jnp.inf, parts.s, 0.0))), 0.0)
        else:
            h = parts.f.astype(jnp.float32)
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


def _particle_summary(raw: dict, budget: int, opts: dict, method: str) -> dict:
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
    if method == "smc":
        diag["ess_fraction"] = opts["ess_fraction"]
    else:
        diag["p0"] = opts["p0"]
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


# --- entry points ----------------------------------------------------------------------------------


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
        if predicted_failures is None:
            raise ConfigError(
                "is: needs predicted_failures (a batch of failure samples, e.g. a run's failure chains) to build its proposal"
            )
        weights = groups = None
        if isinstance(predicted_failures, Estimate):  # another estimate's failure samples, with their weights and ancestry
            if predicted_failures.failures is None or predicted_failures.n_failures == 0:
                raise ConfigError("is: the estimate given as predicted_failures kept no failure samples")
            weights, groups = predicted_failures.failure_weights, predicted_failures.failure_groups
            predicted_failures = predicted_failures.failures
        z = np.asarray(jax.vmap(model.to_z)(predicted_failures))
        prop = fit_proposal(
            z,
            defensive=opts["defensive"],
            scale=opts["scale"],
            components=opts["components"],
            seed=opts["seed"],
            weights=weights,
            groups=groups,
        )
        core = _is_core(model, prop, budget, opts, sharding)
        extra = (prop,)
        opts = {**opts, "proposal_components": int(np.sum(np.isfinite(np.asarray(prop.log_weights))))}
    else:
        core = _particle_core(model, method, opts, sharding)
    return budget, opts, core, extra


def _summary(method, raw, budget, opts):
    if method == "mc":
        return _mc_summary(raw, budget, opts)
    if method == "is":
        out = _is_summary(raw, budget, opts)
        out["diagnostics"]["proposal_components"] = opts["proposal_components"]
        out["diagnostics"]["defensive"] = opts["defensive"]
        return out
    return _particle_summary(raw, budget, opts, method)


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
    from mjx_robust import sharding as shard_lib

    return shard_lib.put_replicated(design, sharding.mesh)


def estimate(
    problem: Problem,
    design: PyTree,
    key: jax.Array,
    method: str = "smc",
    budget: int = 100_000,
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
        ``subset``: ``particles``, ``moves``, ``kernel`` (``pcn``, ``mala``), ``p0`` (0.1),
        ``step_size``, ``max_levels``.
    """
    budget, opts, core, extra = _prepare(problem, design, method, budget, predicted_failures, sharding, options)
    design = _place_design(design, sharding)
    t0 = time.perf_counter()
    compiled = _compiled(core, (problem, method, budget, opts, sharding, None), (design, key, *extra), batched=False)
    t1 = time.perf_counter()
    raw = jax.block_until_ready(compiled(design, key, *extra))
    wall = time.perf_counter() - t1
    from mjx_robust import sharding as shard_lib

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
    from mjx_robust import sharding as shard_lib

    raw = shard_lib.to_host(raw)
    out = []
    for r in range(int(repeats)):
        one = jax.tree.map(lambda leaf, r=r: leaf[r], raw)
        summary = _summary(method, one, budget, opts)
        out.append(_make_estimate(method, summary, one, budget, wall, (t1 - t0) / repeats, with_samples=keep_samples))
    return out
