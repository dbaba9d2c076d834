"""The problem as the estimators see it: flat standard coordinates, a score, and the options.

``_model`` maps a :class:`~mjx_robust.problem.Problem` to standard space (``y =
failure_prior.from_standard(z)``, ``z ~ N(0, I)``) with one simulator call per point;
``_resolve_options`` checks each method's options and fills the budget-dependent ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from mjx_robust.errors import ConfigError, ProblemError
from mjx_robust.priors import check_prior, check_standard_map
from mjx_robust.problem import Problem

PyTree = Any

#: The estimators, by name.
METHODS = ("mc", "is", "smc", "subset")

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


def option_kind(name: str) -> type | None:
    """The type an estimator option has (``int``, ``float``, ``str``), or None for a name no method takes."""
    return int if name in _INT_OPTIONS else float if name in _FLOAT_OPTIONS else str if name in _STR_OPTIONS else None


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
