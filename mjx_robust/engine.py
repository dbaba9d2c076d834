"""Algorithm 1: alternate repair (design chains) and prediction (failure chains).

In round ``k`` of ``K``:

1. **Repair.** Each of the ``n_x`` design chains takes ``M`` steps on
   ``log p_x0(x) - lambda_k * s * mean_j J(x, y_j)`` against the current failures.
   The best design is the chain with the highest value of that tempered posterior.
2. **Predict.** Each of the ``n_y`` failure chains takes ``M`` steps on
   ``log p_y0(y) + lambda_k * s * agg_i J(x_i, y)`` against the updated designs,
   where ``agg`` is the minimum over designs (the paper's Algorithm 1), or a
   softmin / mean (``failure_aggregate``), and ``s`` is ``Problem.cost_scale``.

Samplers are re-initialised each round, since the target changed; only each
chain's position carries over. ``lambda_k = 1 - exp(-c t_k)`` with
``t = linspace(0, 1, K)`` when ``tempering = c > 0`` (round 0 then samples the
prior), else 1. In the last ``quench_rounds`` rounds the chosen populations take
noise-free gradient steps with the same step size.

The paper's methods are configurations of this one engine, with the same budget:

======  ==================  ===================  ==========================
method  design kernel       failure kernel       quench
======  ==================  ===================  ==========================
mala    MALA                MALA                 last n_q rounds (gradient)
rmh     RMH                 RMH                  never (no gradients at all)
gd      gradient step       gradient step        (always noise-free)
dr      gradient step       none: fixed prior    (always noise-free)
======  ==================  ===================  ==========================

Predict-only (a fixed design) and repair-only (fixed failures) use the same round
with one population frozen.

One round is one compiled call: the tempering weight, the kernel choice of the
round (sampling or quenching) and the step sizes are traced arguments, so a run
compiles once. Random keys are derived per round with ``fold_in(key, k)`` and per
chain with ``split``, so a run resumed from a checkpoint at round ``k`` draws
exactly the numbers an uninterrupted run draws.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import samplers, sharding
from mjx_robust.config import RunConfig
from mjx_robust.errors import ConfigError, ProblemError
from mjx_robust.priors import coordinate_scales, sample_n
from mjx_robust.problem import Problem

__all__ = [
    "EngineState",
    "RunResult",
    "Engine",
    "predict_and_repair",
    "predict_failures",
    "repair_design",
    "tempering_schedule",
    "HISTORY_KEYS",
]

PyTree = Any

#: Per-round history: one float per round each.
HISTORY_KEYS = (
    "round",
    "lambda",
    "test_cost_mean",  # best design, on the fixed test set of prior samples
    "test_cost_max",
    "test_failure_rate",  # fraction of test samples that fail (J >= failure_level, or the problem's predicate)
    "predicted_cost_mean",  # best design, on the current predicted failures
    "predicted_cost_max",
    "predicted_failure_rate",  # fraction of predicted failures on which the best design fails
    "design_accept",  # mean acceptance over chains and steps
    "failure_accept",
    "design_grad_norm",  # mean gradient norm (NaN for RMH)
    "failure_grad_norm",
    "design_logprob",  # mean tempered log-posterior of the chains at the end of the round
    "failure_logprob",
    "step_size_design",
    "step_size_failure",
    "best_index",
    "design_finite_fraction",  # fraction of design chains whose tempered posterior is finite
    "kept_round",  # the round the design the run would return now comes from (0: the initial population)
    "validation_failure_rate",  # that design's failure rate on the validation set (select=validation; else NaN)
    "kept_test_cost_mean",  # that design on the test set
    "kept_test_failure_rate",
    "wall_time",  # seconds for the round, compile included in round 0
)

#: Salts of the keys of the validation set and of each round's prior samples of the repair set
#: (folded into the run's and the round's keys, so the other streams are those of older versions).
VALIDATION_SALT = 0x7A11
REPAIR_PRIOR_SALT = 0x5EED
#: Softness of the failure hinge, in standard deviations of the soft margin: t * softplus(z / t).
FAILURE_SOFTNESS = 0.25
#: A soft margin above this many standard deviations adds no more to the hinge (bounded, finite).
MARGIN_CAP = 10.0
#: Adapted step sizes stay in [MIN_STEP, MAX_STEP].
MIN_STEP, MAX_STEP = 1e-12, 1e4


class EngineState(NamedTuple):
    """Everything that carries from one round to the next (saved in checkpoints)."""

    designs: PyTree  # leading axis n_x
    failures: PyTree  # leading axis n_y
    step_size_design: jax.Array
    step_size_failure: jax.Array
    best_index: jax.Array  # the chain with the best tempered posterior in the last round
    kept_design: PyTree  # leading axis 1: the design the run returns (select=validation: the best so far on the validation set)
    kept_score: jax.Array  # (2,) float32: its validation failure rate and mean validation cost (NaN with select=posterior)
    kept_round: jax.Array  # int32: the round it comes from (0: the initial population)
    scales: jax.Array  # (2,) float32: spreads of J and of the soft margin on prior samples (standardise the robust objective)


@dataclasses.dataclass
class RunResult:
    """The outcome of a run."""

    design: PyTree  # the returned design (no leading axis): the kept one (see RunConfig.select)
    designs: PyTree  # final design population
    failures: PyTree  # final predicted failures
    history: dict[str, np.ndarray]
    config: RunConfig
    initial_designs: PyTree
    initial_failures: PyTree
    state: EngineState
    rounds_done: int
    initial_design: PyTree = None  # the initial population's kept design: the design "before repair"
    selection: dict[str, Any] = dataclasses.field(default_factory=dict)  # where the returned design comes from
    failure_costs: np.ndarray | None = None  # the returned design's cost on each of the final failures


def tempering_schedule(rounds: int, c: float) -> np.ndarray:
    """``lambda_k = 1 - exp(-c t_k)``, ``t = linspace(0, 1, K)``; all ones when ``c == 0``."""
    if c <= 0:
        return np.ones(rounds, dtype=np.float32)
    t = np.linspace(0.0, 1.0, rounds) if rounds > 1 else np.ones(1)
    return (1.0 - np.exp(-c * t)).astype(np.float32)


def _tree_index(tree: PyTree, i) -> PyTree:
    return jax.tree.map(lambda leaf: leaf[i], tree)


def _leading(tree: PyTree) -> int:
    sizes = {int(np.shape(leaf)[0]) for leaf in jax.tree.leaves(tree)}
    if len(sizes) != 1:
        raise ProblemError(f"population leaves disagree on the number of chains: {sorted(sizes)}")
    return sizes.pop()


#: Which compiled kernel runs a plan's kernel name: MALA and gradient steps share one (noise flag).
_FAMILY = {"mala": "langevin", "grad": "langevin", "rmh": "rmh"}


def _kernel_plan(config: RunConfig, mode: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Per-round kernel names for (designs, failures); 'none' freezes a population."""
    K, nq = config.rounds, config.quench_rounds
    method = config.method
    if method == "mala":
        design = ["mala"] * K
        failure = ["mala"] * K
        for k in range(K - nq, K):
            if config.quench in ("both", "design"):
                design[k] = "grad"
            if config.quench in ("both", "failure"):
                failure[k] = "grad"
    elif method == "rmh":
        design, failure = ["rmh"] * K, ["rmh"] * K
    elif method == "gd":
        design, failure = ["grad"] * K, ["grad"] * K
    elif method == "dr":
        design, failure = ["grad"] * K, ["none"] * K
    else:  # pragma: no cover - RunConfig validates
        raise ConfigError(f"unknown method {method!r}")
    if mode == "predict":
        design = ["none"] * K
    elif mode == "repair":
        failure = ["none"] * K
    return tuple(design), tuple(failure)


class Engine:
    """Algorithm 1 for one problem and configuration.

    Args:
      problem: the system.
      config: run configuration.
      mode: ``"full"`` (predict and repair), ``"predict"`` (designs frozen) or
        ``"repair"`` (failures frozen).
      designs, failures: initial populations (leading axis = chains); drawn from
        the priors when omitted. In predict mode ``designs`` is required, in repair
        mode ``failures`` is.
    """

    def __init__(
        self,
        problem: Problem,
        config: RunConfig | None = None,
        *,
        mode: str = "full",
        designs: PyTree | None = None,
        failures: PyTree | None = None,
    ):
        if not isinstance(problem, Problem):
            raise ProblemError(f"expected a mjx_robust.Problem, got {type(problem).__name__}")
        if mode not in ("full", "predict", "repair"):
            raise ConfigError(f"mode must be full, predict or repair; got {mode!r}")
        problem.check()
        self.problem = problem
        self.config = config or RunConfig()
        self.mode = mode
        self._given_designs = designs
        self._given_failures = failures
        if mode == "predict" and designs is None:
            raise ConfigError("predict mode needs designs")
        if mode == "repair" and failures is None:
            raise ConfigError("repair mode needs failures")
        n_x = _leading(designs) if designs is not None else self.config.n_designs
        n_y = _leading(failures) if failures is not None else self.config.n_failures
        self.device_count = sharding.resolve_device_count(self.config.devices, (n_x, n_y))
        self.mesh = sharding.make_mesh(self.device_count)
        self.design_plan, self.failure_plan = _kernel_plan(self.config, mode)
        self.lambdas = tempering_schedule(self.config.rounds, self.config.tempering)
        self._design_kernels = tuple(sorted(set(self.design_plan) - {"none"}))
        self._failure_kernels = tuple(sorted(set(self.failure_plan) - {"none"}))
        self.robust = self.config.repair_objective == "robust"
        self.validate = self.config.select == "validation"
        self._round_fn = jax.jit(self._round)
        self._initial_fn = jax.jit(self._initial_extras)
        self._draws = jax.jit(self._draw_sets)
        self.design_scale = self._design_preconditioner()

    # -- set-up ------------------------------------------------------------------
    def _keys(self, key: jax.Array) -> dict[str, jax.Array]:
        k_x, k_y, k_test, k_rounds = jax.random.split(key, 4)
        return {"designs": k_x, "failures": k_y, "test": k_test, "rounds": k_rounds}

    def _draw_sets(self, key: jax.Array) -> dict[str, PyTree]:
        """Every prior draw a run makes from its key, as one compiled program (``self._draws``):
        the initial populations, the test set and the validation set. (Drawn op by op, a prior
        of many leaves compiled dozens of small programs: 48 s of a formation-5 run on 2 CPU cores.)"""
        keys = self._keys(key)
        cfg = self.config
        n_val = cfg.validation_samples if self.validate else 1
        return {
            "designs": sample_n(self.problem.design_prior, keys["designs"], cfg.n_designs),
            "failures": sample_n(self.problem.failure_prior, keys["failures"], cfg.n_failures),
            "test": sample_n(self.problem.failure_prior, keys["test"], cfg.test_samples),
            "validation": sample_n(self.problem.failure_prior, jax.random.fold_in(key, VALIDATION_SALT), n_val),
        }

    def _sets(self, key: jax.Array) -> tuple[dict[str, PyTree], PyTree, PyTree]:
        """The run's prior draws (one execution of ``self._draws``) and its test and validation sets, placed."""
        draws = self._draws(key)
        return draws, sharding.put_replicated(draws["test"], self.mesh), sharding.put_replicated(draws["validation"], self.mesh)

    def init(self, key: jax.Array) -> EngineState:
        """Initial populations (prior samples unless given), step sizes, the standardising
        scales of the robust objective and the initial kept design (round 0)."""
        return self._init(key)[0]

    def _init(self, key: jax.Array) -> tuple[EngineState, PyTree, PyTree]:
        """:meth:`init`, with the test and validation sets drawn beside it."""
        draws, test_ys, val_ys = self._sets(key)
        designs = self._given_designs
        if designs is None:
            designs = draws["designs"]
        failures = self._given_failures
        if failures is None:
            failures = draws["failures"]
        _leading(designs), _leading(failures)
        state = self._fresh(designs, failures, jax.tree.map(lambda leaf: jnp.asarray(leaf)[:1], designs))
        scales, kept, score, best = self._initial_fn(state.designs, state.failures, test_ys, val_ys)
        # the compiled function's outputs are already on the mesh (placing them again would fetch
        # arrays that span other processes' devices)
        return state._replace(kept_design=kept, kept_score=score, scales=scales, best_index=best), test_ys, val_ys

    def _fresh(self, designs, failures, kept_design, scales=None) -> EngineState:
        """A placed state at round 0: the configured step sizes, no score, unit scales unless given."""
        cfg = self.config
        return self.place(
            EngineState(
                designs=designs,
                failures=failures,
                step_size_design=np.float32(cfg.step_size_design),
                step_size_failure=np.float32(cfg.step_size_failure),
                best_index=np.int32(0),
                kept_design=kept_design,
                kept_score=np.full(2, np.nan, np.float32),
                kept_round=np.int32(0),
                scales=np.ones(2, np.float32) if scales is None else scales,
            )
        )

    def _initial_extras(self, designs, failures, test_ys, val_ys):
        """(scales, kept design, its score, its index) of the initial population.

        The scales are the standard deviations of J and of the soft margin over the initial
        designs x the test set (prior samples), so the robust objective is in the same units for
        every problem. The initial kept design is the initial population's best on the
        validation set (select=validation) or by its untempered posterior on the initial
        failures (select=posterior): the design "before repair".
        """
        scales = jnp.ones(2, jnp.float32)
        if self.robust and self.validate:  # the test and the validation set in one evaluation (one call site)
            n_test = _leading(test_ys)
            both = jax.tree.map(lambda a, b: jnp.concatenate([a, b.astype(a.dtype)]), test_ys, val_ys)
            J, m, failed = jax.vmap(lambda x: jax.vmap(lambda y: self.problem.evaluate_terms(x, y))(both))(designs)
            scales = jnp.stack([_spread(J[:, :n_test]), _spread(m[:, :n_test])])
            index, score = self._validation_score(J[:, n_test:], failed[:, n_test:])
        elif self.robust:
            J, m = jax.vmap(lambda x: jax.vmap(lambda y: self.problem.repair_terms(x, y))(test_ys))(designs)
            scales = jnp.stack([_spread(J), _spread(m)])
        if self.validate and not self.robust:
            index, score = self._validation_best(designs, val_ys)
        elif not self.validate:
            ld = jax.vmap(self.repair_logdensity(failures, jnp.float32(1.0), scales))(designs)
            index = jnp.argmax(jnp.where(jnp.isfinite(ld), ld, -jnp.inf)).astype(jnp.int32)
            score = jnp.full(2, jnp.nan, jnp.float32)
        kept = jax.tree.map(lambda leaf: leaf[index][None], designs)
        return scales, kept, score, index

    def _validation_best(self, designs, val_ys):
        """(index, (failure rate, mean cost)) of the design with the lowest validation failure
        rate, ties broken by the mean of its finite costs."""
        costs, failed = jax.vmap(lambda x: jax.vmap(lambda y: self.problem.evaluate(x, y))(val_ys))(designs)
        return self._validation_score(costs, failed)

    @staticmethod
    def _validation_score(costs, failed):
        """(index, (failure rate, mean cost)) from the designs' (n_x, n_val) costs and failure flags."""
        rates = jnp.mean(failed.astype(jnp.float32), axis=1)
        ok = jnp.isfinite(costs)
        means = jnp.sum(jnp.where(ok, costs, 0.0), axis=1) / jnp.maximum(jnp.sum(ok, axis=1), 1)
        means = jnp.where(jnp.any(ok, axis=1), means, jnp.inf)
        lowest = jnp.min(rates)
        index = jnp.argmin(jnp.where(rates == lowest, means, jnp.inf)).astype(jnp.int32)
        return index, jnp.stack([rates[index], means[index]]).astype(jnp.float32)

    @staticmethod
    def restore(values: Mapping[str, Any]) -> EngineState:
        """The engine state from the host arrays a run folder's checkpoint holds
        (:meth:`mjx_robust.runfolder.RunFolder.read_checkpoint`, one entry per field)."""
        return EngineState(**{name: jax.tree.map(jnp.asarray, values[name]) for name in EngineState._fields})

    def place(self, state: EngineState) -> EngineState:
        """Put a state (host or device arrays) on this engine's devices: chains split, scalars replicated."""
        if self.mesh is None:
            return EngineState(*jax.tree.map(jnp.asarray, tuple(state)))
        return EngineState(
            designs=sharding.put_population(state.designs, self.mesh),
            failures=sharding.put_population(state.failures, self.mesh),
            step_size_design=sharding.put_replicated(jnp.asarray(state.step_size_design, jnp.float32), self.mesh),
            step_size_failure=sharding.put_replicated(jnp.asarray(state.step_size_failure, jnp.float32), self.mesh),
            best_index=sharding.put_replicated(jnp.asarray(state.best_index, jnp.int32), self.mesh),
            kept_design=sharding.put_replicated(jax.tree.map(jnp.asarray, state.kept_design), self.mesh),
            kept_score=sharding.put_replicated(jnp.asarray(state.kept_score, jnp.float32), self.mesh),
            kept_round=sharding.put_replicated(jnp.asarray(state.kept_round, jnp.int32), self.mesh),
            scales=sharding.put_replicated(jnp.asarray(state.scales, jnp.float32), self.mesh),
        )

    def _constrain(self, tree: PyTree) -> PyTree:
        """Inside the compiled round: keep the chain axis split over the mesh."""
        if self.mesh is None:
            return tree
        spec = sharding.chain_sharding(self.mesh)
        return jax.tree.map(lambda leaf: jax.lax.with_sharding_constraint(leaf, spec), tree)

    def test_set(self, key: jax.Array) -> PyTree:
        return self._sets(key)[1]

    def validation_set(self, key: jax.Array) -> PyTree:
        """The held-out prior samples on which select=validation picks the returned design (fixed per run)."""
        return self._sets(key)[2]

    # -- log-densities -----------------------------------------------------------
    def _cost(self, x, y):
        return self.problem.cost_scale * self.problem.value(x, y)

    def repair_logdensity(self, failures: PyTree, lam, scales=None) -> Callable[[PyTree], jax.Array]:
        """The design chains' target against the repair set ``failures``.

        ``repair_objective=paper``: ``log p_x0(x) - lambda * s * mean_j J(x, y_j)``.
        ``robust``: ``log p_x0(x) - lambda * beta * mean_j [J / s_J + w * h(m / s_m)]`` with
        ``beta = repair_sharpness``, ``w = failure_weight``, ``s_J``, ``s_m`` the spreads of
        J and of the soft failure margin ``m`` on prior samples (``scales``) and ``h`` the
        smooth hinge ``t softplus(z / t)`` (``t = FAILURE_SOFTNESS``): a failing pair costs
        more the deeper it fails, a pair well inside the safe side costs nothing extra.
        """
        prior = self.problem.design_prior
        problem, cfg = self.problem, self.config
        if not self.robust:

            def logdensity(x):
                costs = jax.vmap(lambda y: self._cost(x, y))(failures)
                return prior.log_prob(x) - lam * jnp.mean(costs)

            return logdensity
        hinge = cfg.failure_weight > 0 and problem.defines_failure
        t = FAILURE_SOFTNESS
        scales = jnp.ones(2, jnp.float32) if scales is None else scales  # unit scales unless the run's are given

        def robust_logdensity(x):
            costs, margins = jax.vmap(lambda y: problem.repair_terms(x, y))(failures)
            u = costs / scales[0]
            if hinge:
                z = margins / scales[1]
                z = jnp.where(jnp.isnan(z), MARGIN_CAP, jnp.minimum(z, MARGIN_CAP))
                u = u + cfg.failure_weight * t * jax.nn.softplus(z / t)
            return prior.log_prob(x) - lam * cfg.repair_sharpness * jnp.mean(u)

        return robust_logdensity

    def repair_set(self, failures: PyTree, key: jax.Array) -> PyTree:
        """What the design chains of a round repair against: the predicted failures, and with
        the robust objective ``repair_prior_samples`` fresh prior samples of the round."""
        n = self.config.repair_prior_samples if self.robust else 0
        if n == 0:
            return failures
        fresh = sample_n(self.problem.failure_prior, jax.random.fold_in(key, REPAIR_PRIOR_SALT), n)
        return jax.tree.map(lambda a, b: jnp.concatenate([a, b.astype(a.dtype)]), failures, fresh)

    def _aggregate(self, costs: jax.Array) -> jax.Array:
        cfg = self.config
        if cfg.failure_aggregate == "min":
            return jnp.min(costs)
        if cfg.failure_aggregate == "mean":
            return jnp.mean(costs)
        s = cfg.softmin_sharpness  # -(1/s) log mean exp(-s J): the mean as s -> 0, the min as s -> inf
        return -(jax.nn.logsumexp(-s * costs) - jnp.log(costs.shape[0])) / s

    def predict_logdensity(self, designs: PyTree, lam) -> Callable[[PyTree], jax.Array]:
        prior = self.problem.failure_prior

        def logdensity(y):
            costs = jax.vmap(lambda x: self._cost(x, y))(designs)
            return prior.log_prob(y) + lam * self._aggregate(costs)

        return logdensity

    # -- one population's M steps ----------------------------------------------------
    def _design_preconditioner(self) -> PyTree | None:
        """The design chains' per-coordinate step scales (``scale`` of :mod:`mjx_robust.samplers`):
        with ``design_preconditioner=prior`` the design prior's standard deviations over their
        geometric mean (:func:`samplers.unit_volume_scales`), so MALA proposes ``x + tau c^2 g +
        sqrt(2 tau) c xi``, RMH ``x + sqrt(2 tau) c xi`` and a gradient step is ``x + tau c^2 g``.
        ``None`` (every coordinate the same tau) with ``none``, without design chains, or where
        the prior's scales are all equal (the identity: the unscaled kernels run)."""
        if self.config.design_preconditioner == "none" or not self._design_kernels:
            return None
        return samplers.unit_volume_scales(coordinate_scales(self.problem.design_prior))

    def _adapts(self, population: str) -> bool:
        return self.config.adapt_step_size in ("both", population)

    def _advance_unless_frozen(self, kernels, kernel_index, logdensity_fn, positions, key, step_size, adapt: bool, scale=None):
        """:meth:`_advance`, or, where ``kernel_index`` is the frozen index (``len(kernels)``), the
        positions and step size unchanged with non-finite log-densities and NaN diagnostics. Both are
        branches of one ``lax.cond``: the round compiles once whichever a call takes."""
        n = _leading(positions)

        def move(positions, step_size):
            index = jnp.minimum(kernel_index, len(kernels) - 1)
            return self._advance(kernels, index, logdensity_fn, positions, key, step_size, adapt, scale)

        def hold(positions, step_size):
            nan = jnp.full((n,), jnp.nan, jnp.float32)
            return positions, jnp.full((n,), -jnp.inf, jnp.float32), nan, nan, step_size

        frozen = jnp.asarray(kernel_index) >= len(kernels)
        return jax.lax.cond(frozen, hold, move, positions, step_size)

    def _advance(self, kernels, kernel_index, logdensity_fn, positions, key, step_size, adapt: bool, scale: PyTree | None = None):
        """M steps of the round's kernel for every chain; returns positions, final log-densities,
        acceptance and gradient norm per chain, and the population's step size for the next round.
        ``scale``: the kernels' per-coordinate step scales (the design preconditioner; None: none).

        MALA and the noise-free gradient step are one kernel (:func:`samplers.langevin`)
        with the noise flag read from the round's kernel index, and the chain's first
        evaluation is iteration 0 of the same scan as its M steps, so the cost and its
        gradient are compiled once per population. Only RMH (no gradients) is a second
        branch, and no method uses both.

        Step sizes: each chain starts the round at the population's ``tau``. With ``adapt``
        and a sampling kernel (MALA, RMH) each chain moves ``log tau`` by ``adapt_rate *
        (acceptance - target)`` after every step, and the population's next ``tau`` is the
        geometric mean of its chains' final ones. With monotone noise-free steps (quenching,
        GD, DR) a chain's ``tau`` grows by 20 % after a kept step and halves after a refused
        one, for the rest of the round (the population's ``tau`` is left as it was).
        """
        cfg = self.config
        n = _leading(positions)
        chain_keys = self._constrain(jax.random.split(key, n))
        positions = self._constrain(positions)
        clip = cfg.grad_clip if cfg.grad_clip > 0 else None
        families = tuple(sorted({_FAMILY[name] for name in kernels}))
        family_index = jnp.asarray([families.index(_FAMILY[name]) for name in kernels], jnp.int32)[kernel_index]
        noise = jnp.asarray([name == "mala" for name in kernels])[kernel_index]
        targets = jnp.asarray(
            [cfg.target_accept_mala if k == "mala" else cfg.target_accept_rmh if k == "rmh" else np.nan for k in kernels], jnp.float32
        )
        target = targets[kernel_index]
        adapting = jnp.asarray(adapt) & jnp.isfinite(target)
        monotone = bool(cfg.quench_monotone)
        log_tau0 = jnp.log(jnp.asarray(step_size, jnp.float32))
        lo, hi = np.log(MIN_STEP), np.log(MAX_STEP)

        def new_log_tau(log_tau, rate, accepted):
            adapted = jnp.where(adapting, jnp.clip(log_tau + cfg.adapt_rate * (rate - jnp.nan_to_num(target)), lo, hi), log_tau)
            # monotone noise-free steps: a kept step grows the chain's tau by 20 %, a refused one halves it
            driven = jnp.clip(log_tau + jnp.where(accepted, np.log(1.2), -np.log(2.0)), lo, hi)
            return jnp.where(noise, adapted, driven if monotone else log_tau)

        def branch(family):
            def run(positions):
                if family == "langevin":
                    blank = samplers.langevin(logdensity_fn, step_size, clip, noise, monotone, scale).blank

                    def one_chain(position, chain_key):
                        step_keys = jax.random.split(chain_key, cfg.substeps)
                        keys = jnp.concatenate([step_keys[:1], step_keys])  # iteration 0 only evaluates
                        firsts = jnp.arange(cfg.substeps + 1) == 0

                        def body(carry, inputs):
                            state, log_tau = carry
                            sampler = samplers.langevin(logdensity_fn, jnp.exp(log_tau), clip, noise, monotone, scale)
                            state, info = sampler.step(inputs[0], state, first=inputs[1])
                            log_tau = jnp.where(inputs[1], log_tau, new_log_tau(log_tau, info.acceptance_rate, info.is_accepted))
                            return (state, log_tau), (info.acceptance_rate, info.grad_norm)

                        (state, log_tau), (acc, gnorm) = jax.lax.scan(body, (blank(position), log_tau0), (keys, firsts))
                        return state.position, state.logdensity, jnp.mean(acc[1:]), jnp.mean(gnorm[1:]), log_tau

                else:
                    init = samplers.KERNELS[family](logdensity_fn, step_size, clip, scale=scale).init

                    def one_chain(position, chain_key):
                        def body(carry, step_key):
                            state, log_tau = carry
                            state, info = samplers.KERNELS[family](logdensity_fn, jnp.exp(log_tau), clip, scale=scale).step(step_key, state)
                            log_tau = jnp.where(
                                adapting, jnp.clip(log_tau + cfg.adapt_rate * (info.acceptance_rate - target), lo, hi), log_tau
                            )
                            return (state, log_tau), (info.acceptance_rate, info.grad_norm)

                        carry = (init(position), log_tau0)
                        (state, log_tau), (acc, gnorm) = jax.lax.scan(body, carry, jax.random.split(chain_key, cfg.substeps))
                        return state.position, state.logdensity, jnp.mean(acc), jnp.mean(gnorm), log_tau

                return jax.vmap(one_chain)(positions, chain_keys)

            return run

        branches = [branch(family) for family in families]
        if len(branches) == 1:
            out = branches[0](positions)
        else:
            out = jax.lax.switch(family_index, branches, positions)
        next_tau = jnp.where(adapting, jnp.exp(jnp.mean(out[4])), jnp.asarray(step_size, jnp.float32)).astype(jnp.float32)
        return self._constrain(out[0]), out[1], out[2], out[3], next_tau

    # -- the round ---------------------------------------------------------------
    def _round(self, state: EngineState, key, lam, design_kernel, failure_kernel, round_number, test_ys, val_ys):
        """One round (see the module docstring): ``(new state, history row, per-sample outputs)``.

        A kernel index equal to the number of that population's kernels (:data:`FROZEN`, as
        :meth:`round_inputs` gives for a ``none`` in the plan) freezes the population for the round:
        its chains do not move and, for the designs, the kept design does not change. Both
        branches are in the one compiled round, so the before-repair prediction
        (:meth:`predict_for`) and the final costs (:meth:`final_costs`) add no compilation.
        The per-sample output is ``kept_failure_costs``: the kept design's cost on each of the
        round's final failures.
        """
        k_design, k_failure = jax.random.split(key)
        designs, failures = state.designs, state.failures
        nan = jnp.full((), jnp.nan, jnp.float32)
        step_x, step_y = state.step_size_design, state.step_size_failure
        x_frozen = jnp.asarray(design_kernel) >= len(self._design_kernels)

        # 1. repair against the current failures (and, robust, fresh prior samples)
        repair_ld = self.repair_logdensity(self.repair_set(failures, key), lam, state.scales)
        if self._design_kernels:
            # the chains' final log-densities are the tempered posterior of the final designs
            # (non-finite values already -inf): no second evaluation
            designs, x_logp, x_acc, x_gnorm, step_x = self._advance_unless_frozen(
                self._design_kernels, design_kernel, repair_ld, designs, k_design, step_x, self._adapts("design"), self.design_scale
            )
            x_acc_mean = jnp.mean(x_acc)
        else:
            x_acc_mean, x_gnorm = nan, jnp.full((1,), jnp.nan)
            x_logp = jax.vmap(repair_ld)(designs)
        x_finite = jnp.isfinite(x_logp)
        x_logp_clean = jnp.where(x_finite, x_logp, -jnp.inf)
        # If no design chain has a finite posterior (e.g. every design meets a failure it cannot
        # evaluate, or the designs are frozen), argmax would pick chain 0 for no reason: keep the
        # previous best chain.
        best = jnp.where(jnp.any(x_finite), jnp.argmax(x_logp_clean), state.best_index).astype(jnp.int32)
        best_design = _tree_index(designs, best)

        # 1b. the design the run returns: the best so far on the validation set, or the posterior's best
        if self.validate and self._design_kernels:

            def no_score(designs):
                return jnp.int32(0), jnp.full(2, jnp.inf, jnp.float32)

            index, score = jax.lax.cond(x_frozen, no_score, lambda d: self._validation_best(d, val_ys), designs)
            better = ~x_frozen & ((score[0] < state.kept_score[0]) | ((score[0] == state.kept_score[0]) & (score[1] < state.kept_score[1])))
            kept_design = jax.tree.map(lambda new, old: jnp.where(better, new[index][None], old), designs, state.kept_design)
            kept_score = jnp.where(better, score, state.kept_score)
            kept_round = jnp.where(better, round_number + 1, state.kept_round).astype(jnp.int32)
        elif self._design_kernels:
            kept_design = jax.tree.map(lambda new, old: jnp.where(x_frozen, old, new[best][None]), designs, state.kept_design)
            kept_score = state.kept_score
            kept_round = jnp.where(x_frozen, state.kept_round, round_number + 1).astype(jnp.int32)
        else:
            kept_design, kept_score, kept_round = state.kept_design, state.kept_score, state.kept_round

        # 2. predict against the updated designs
        predict_ld = self.predict_logdensity(designs, lam)
        if self._failure_kernels:
            failures, y_logp, y_acc, y_gnorm, step_y = self._advance_unless_frozen(
                self._failure_kernels, failure_kernel, predict_ld, failures, k_failure, step_y, self._adapts("failure")
            )
            y_acc_mean = jnp.mean(y_acc)
        else:
            y_acc_mean, y_gnorm = nan, jnp.full((1,), jnp.nan)
            y_logp = jax.vmap(predict_ld)(failures)

        # diagnostics of the best and of the kept design: the test set and the predicted failures,
        # each design in one batched evaluation
        # (one call site of the cost: a simulator traced into the round is compiled once per call site)
        n_test = _leading(test_ys)
        both = jax.tree.map(lambda a, b: jnp.concatenate([a, b.astype(a.dtype)]), test_ys, failures)
        two = jax.tree.map(lambda b, k: jnp.stack([b, k[0]]), best_design, kept_design)
        costs2, failed2 = jax.vmap(lambda x: jax.vmap(lambda y: self.problem.evaluate(x, y))(both))(two)
        test_costs, test_failed = costs2[0, :n_test], failed2[0, :n_test]
        pred_costs, pred_failed = costs2[0, n_test:], failed2[0, n_test:]
        kept_all = costs2[1]
        kept_costs, kept_failed = costs2[1, :n_test], failed2[1, :n_test]

        def rate(failed):
            if not self.problem.defines_failure:
                return nan
            return jnp.mean(failed).astype(jnp.float32)

        def finite_mean(v):
            ok = jnp.isfinite(v)
            return jnp.sum(jnp.where(ok, v, 0.0)) / jnp.maximum(jnp.sum(ok), 1)

        diag = {
            "lambda": lam,
            "test_cost_mean": jnp.mean(test_costs),
            "test_cost_max": jnp.max(test_costs),
            "test_failure_rate": rate(test_failed),
            "predicted_cost_mean": jnp.mean(pred_costs),
            "predicted_cost_max": jnp.max(pred_costs),
            "predicted_failure_rate": rate(pred_failed),
            "design_accept": x_acc_mean,
            "failure_accept": y_acc_mean,
            "design_grad_norm": jnp.mean(x_gnorm),
            "failure_grad_norm": jnp.mean(y_gnorm),
            "design_logprob": finite_mean(x_logp),
            "failure_logprob": finite_mean(y_logp),
            "step_size_design": step_x,
            "step_size_failure": step_y,
            "best_index": best,
            "design_finite_fraction": jnp.mean(x_finite.astype(jnp.float32)),
            "kept_round": kept_round,
            "validation_failure_rate": kept_score[0] if self.problem.defines_failure else nan,
            "kept_test_cost_mean": jnp.mean(kept_costs),
            "kept_test_failure_rate": rate(kept_failed),
        }
        new_state = EngineState(designs, failures, step_x, step_y, best, kept_design, kept_score, kept_round, state.scales)
        outputs = {"kept_failure_costs": jnp.asarray(kept_all[n_test:], jnp.float32)}
        return new_state, {k: jnp.asarray(v, jnp.float32) for k, v in diag.items()}, outputs

    def round_inputs(self, key: jax.Array, k: int, *, plans=None, lambdas=None):
        """The traced arguments of round ``k`` (key, lambda, kernel indices, round number).

        A ``none`` in a plan is the population's frozen index (its number of kernels). ``plans``
        (design plan, failure plan) and ``lambdas`` replace the engine's own: the before-repair
        pass (:meth:`predict_for`) runs a plan of its own through the same compiled round."""
        round_key = jax.random.fold_in(self._keys(key)["rounds"], k)
        design_plan, failure_plan = plans if plans is not None else (self.design_plan, self.failure_plan)
        lambdas = self.lambdas if lambdas is None else lambdas

        def index(kernels, plan):
            if plan[k] == "none":
                return jnp.asarray(len(kernels), jnp.int32)
            if plan[k] not in kernels:
                raise ConfigError(f"round {k}: kernel {plan[k]!r} is not compiled into this engine (it has {', '.join(kernels)})")
            return jnp.asarray(kernels.index(plan[k]), jnp.int32)

        return (
            round_key,
            jnp.asarray(lambdas[k], jnp.float32),
            index(self._design_kernels, design_plan),
            index(self._failure_kernels, failure_plan),
            jnp.asarray(k, jnp.int32),
        )

    def step(
        self, state: EngineState, key: jax.Array, k: int, test_ys: PyTree, val_ys: PyTree | None = None
    ) -> tuple[EngineState, dict[str, float]]:
        """Run round ``k`` (0-based); returns the new state and that round's history row."""
        t0 = time.perf_counter()
        val_ys = self.validation_set(key) if val_ys is None else val_ys
        state, diag, _ = self._round_fn(state, *self.round_inputs(key, k), test_ys, val_ys)
        diag = {name: float(v) for name, v in sharding.to_host(diag).items()}
        diag["round"] = float(k + 1)
        diag["wall_time"] = time.perf_counter() - t0
        return state, diag

    def run(
        self,
        key: jax.Array,
        *,
        state: EngineState | None = None,
        start_round: int = 0,
        history: dict[str, Sequence[float]] | None = None,
        callback: Callable[[int, EngineState, dict[str, list[float]]], None] | None = None,
    ) -> RunResult:
        """Run rounds ``start_round .. K-1``; ``callback(k, state, history)`` after each round.

        Pass the ``state`` and ``history`` of a checkpoint to resume: the result is the
        one an uninterrupted run gives.
        """
        initial, test_ys, val_ys = self._init(key)
        state = initial if state is None else self.place(state)
        hist: dict[str, list[float]] = {name: list(history.get(name, [])) if history else [] for name in HISTORY_KEYS}
        # Round k+1 is dispatched before round k's history row is read back and its callback
        # (the checkpoint) runs, so the host's work overlaps the next round's computation.
        # A row's wall_time is the time between the completions of consecutive rounds
        # (round 0: from the start, compile included). A round whose dispatch returns only once
        # it has run (a host callback inside, e.g. push-franka's episode on CPU) is seen ready
        # before the next dispatch, and its completion is taken then, not after the next round.
        last_done = time.perf_counter()
        pending = None
        outputs = None

        def finish(k, done_state, diag, done_at) -> None:
            nonlocal last_done
            row = {name: float(v) for name, v in sharding.to_host(diag).items()}
            now = time.perf_counter() if done_at is None else done_at
            row["round"] = float(k + 1)
            row["wall_time"] = now - last_done
            last_done = now
            for name in HISTORY_KEYS:
                hist[name].append(row[name])
            if callback is not None:
                callback(k, done_state, hist)

        for k in range(start_round, self.config.rounds):
            if pending is not None and _is_ready(pending[2]):
                pending = (*pending[:3], time.perf_counter())
            state, diag, outputs = self._round_fn(state, *self.round_inputs(key, k), test_ys, val_ys)
            if pending is not None:
                finish(*pending)
            pending = (k, state, diag, None)
        if pending is not None:
            finish(*pending)
        if outputs is None:  # resumed after the last round: the final costs from a round with both populations frozen
            outputs = self._frozen_outputs(state, key, test_ys, val_ys)
        host = sharding.to_host(state)
        init_host = sharding.to_host(initial)
        selection = {
            "select": self.config.select,
            "round": int(host.kept_round),
            "validation_samples": self.config.validation_samples if self.validate else 0,
            "validation_failure_rate": float(host.kept_score[0]),
            "validation_cost_mean": float(host.kept_score[1]),
            "initial_validation_failure_rate": float(init_host.kept_score[0]),
            "initial_validation_cost_mean": float(init_host.kept_score[1]),
            "initial_index": int(init_host.best_index),
        }
        return RunResult(
            design=_tree_index(host.kept_design, 0),
            designs=host.designs,
            failures=host.failures,
            history={name: np.asarray(v, dtype=np.float64) for name, v in hist.items()},
            config=self.config,
            initial_designs=init_host.designs,
            initial_failures=init_host.failures,
            state=host,
            rounds_done=self.config.rounds,
            initial_design=_tree_index(init_host.kept_design, 0),
            selection=selection,
            failure_costs=np.asarray(sharding.to_host(outputs["kept_failure_costs"]), dtype=np.float64),
        )

    def _frozen_outputs(self, state: EngineState, key: jax.Array, test_ys: PyTree, val_ys: PyTree) -> dict[str, jax.Array]:
        """The compiled round's per-sample outputs for ``state`` with both populations frozen (nothing moves)."""
        frozen = ("none",) * self.config.rounds
        inputs = self.round_inputs(key, self.config.rounds - 1, plans=(frozen, frozen))
        return self._round_fn(state, *inputs, test_ys, val_ys)[2]

    def final_costs(self, state: EngineState, key: jax.Array) -> np.ndarray:
        """The kept design's cost on each of ``state``'s failures, through the compiled round (no new compile)."""
        _, test_ys, val_ys = self._sets(key)
        out = self._frozen_outputs(self.place(state), key, test_ys, val_ys)
        return np.asarray(sharding.to_host(out["kept_failure_costs"]), dtype=np.float64)

    def predict_for(self, design: PyTree, key: jax.Array, rounds: int, *, state: EngineState | None = None) -> tuple[PyTree, np.ndarray]:
        """The failures predicted for one fixed ``design`` alone, and its cost on each of them.

        What ``predict_failures(problem, design, key, config.replace(rounds=rounds, quench_rounds=
        min(quench_rounds, rounds)))`` samples, run through this engine's own compiled round: the
        design is copied into every design chain, which stay frozen (the failure chains' target, the
        minimum, mean or softmin over the designs, is then the design's own cost), the failure
        chains start from the prior draw a separate predict-only engine would make for ``key``,
        with the configured step sizes, and take the plan of a ``rounds``-round run of this method.
        ``state`` (any state of this engine, e.g. the initial one) supplies the standardising scales.
        """
        cfg = self.config
        if not self._failure_kernels:
            raise ConfigError(f"method {cfg.method!r} predicts no failures")
        if rounds < 1:
            raise ConfigError(f"predict_for: rounds must be >= 1; got {rounds}")
        own = cfg.replace(rounds=rounds, quench_rounds=min(cfg.quench_rounds, rounds), n_designs=1)
        design_plan, failure_plan = _kernel_plan(own, "predict")
        lambdas = tempering_schedule(rounds, own.tempering)
        n_x = self.config.n_designs if self._given_designs is None else _leading(self._given_designs)
        draws, test_ys, val_ys = self._sets(key)
        failures = draws["failures"]
        designs = jax.tree.map(
            lambda leaf: np.broadcast_to(np.asarray(leaf)[None], (n_x, *np.shape(leaf))), design
        )  # on the host: no compile
        scales = None if state is None else state.scales
        pstate = self._fresh(designs, failures, jax.tree.map(lambda leaf: np.asarray(leaf)[None], design), scales)
        outputs = None
        for k in range(rounds):
            inputs = self.round_inputs(key, k, plans=(("none",) * rounds, failure_plan), lambdas=lambdas)
            pstate, _, outputs = self._round_fn(pstate, *inputs, test_ys, val_ys)
        host = sharding.to_host(pstate)
        return host.failures, np.asarray(sharding.to_host(outputs["kept_failure_costs"]), dtype=np.float64)


def _spread(values: jax.Array) -> jax.Array:
    """Standard deviation of the finite entries (1 where there are too few or they do not vary)."""
    ok = jnp.isfinite(values)
    count = jnp.maximum(jnp.sum(ok), 1)
    mean = jnp.sum(jnp.where(ok, values, 0.0)) / count
    var = jnp.sum(jnp.where(ok, (values - mean) ** 2, 0.0)) / count
    sd = jnp.sqrt(var)
    return jnp.where((jnp.sum(ok) > 1) & (sd > 1e-12) & jnp.isfinite(sd), sd, 1.0).astype(jnp.float32)


def _is_ready(tree) -> bool:
    """Whether every array of ``tree`` has been computed (False where that cannot be asked)."""
    try:
        return all(leaf.is_ready() for leaf in jax.tree.leaves(tree))
    except AttributeError:
        return False


def _config(config: RunConfig | None, overrides: dict[str, Any]) -> RunConfig:
    config = config or RunConfig()
    return config.replace(**overrides) if overrides else config


def predict_and_repair(problem: Problem, key: jax.Array, config: RunConfig | None = None, *, callback=None, **overrides) -> RunResult:
    """Algorithm 1: a robust design and the failures predicted for it.

    ``overrides`` are :class:`RunConfig` fields (``rounds=50, method="rmh"``, ...).
    """
    return Engine(problem, _config(config, overrides)).run(key, callback=callback)


def predict_failures(
    problem: Problem, design: PyTree, key: jax.Array, config: RunConfig | None = None, *, callback=None, **overrides
) -> RunResult:
    """Sample failures ``y ~ p(y | x)`` for one fixed design (no repair).

    Runs ``rounds`` x ``substeps`` steps of the configured method's failure kernel
    (MALA for ``mala``, RMH for ``rmh``, gradient ascent for ``gd``) on
    ``n_failures`` chains. ``result.failures`` holds the samples.
    """
    cfg = _config(config, overrides)
    if cfg.method == "dr":
        raise ConfigError("predict_failures: method 'dr' does not predict; use mala, rmh or gd")
    designs = jax.tree.map(lambda leaf: jnp.asarray(leaf)[None], design)
    return Engine(problem, cfg.replace(n_designs=1), mode="predict", designs=designs).run(key, callback=callback)


def repair_design(
    problem: Problem, failures: PyTree, key: jax.Array, config: RunConfig | None = None, *, callback=None, **overrides
) -> RunResult:
    """Sample designs ``x ~ p(x | y_1..n)`` against fixed failures (leading axis = n); no prediction."""
    cfg = _config(config, overrides)
    n = _leading(failures)
    return Engine(problem, cfg.replace(n_failures=n), mode="repair", failures=failures).run(key, callback=callback)
