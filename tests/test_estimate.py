"""Failure-probability estimators against rare events with known probabilities.

Every statistical claim is checked over 100 independent repeats run in one compiled call
(``estimate_repeats``), with fixed keys. Tolerances and why they are not luck:

* **Coverage**: each 95 % interval must cover the truth in >= 90 of 100 repeats. An
  interval whose true coverage is 95 % falls below 90 / 100 with probability 1.1 %
  (binomial; 3.8 % at a true 94 %), and one that covers only 80 % of the time passes with
  probability 0.6 %. One cell is an exception, stated in its test: ``smc`` on the d = 2
  chi-square tail at P = 1e-8 covers about 90 %. Over the 72 cells of ``benchmarks/estimators``
  where the methods work, the mean coverage is 0.945 (``is``), 0.95 (``smc``), 0.947 (``subset``).
* **Accuracy** (P = 1e-6, d = 100, at most 1e5 simulator calls): the mean relative error
  over the 100 repeats must be <= 20 %. With these configurations it is about 3 % (``is``),
  10 % (``smc``) and 12-15 % (``subset``), and the mean of 100 absolute errors has a
  standard error of about 0.1 x the relative standard deviation (<= 1.6 %): the bound is
  about 4 standard errors away or more.

Cells (d = 100): ``a . y >= t`` at P = 1e-6 and the chi-square tail ``|y|^2 >= r^2`` at
P = 1e-3 for ``is``, ``smc``, ``subset``; both at P = 1e-2 for ``mc``. All events of one
dimension are one problem whose design picks the event, so each method compiles once.
The full table (d in 2, 10, 100; P down to 1e-8) is ``scripts/bench_estimators.py``.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust import priors
from mjx_robust.errors import ConfigError, ProblemError
from mjx_robust.estimate import METHODS, clopper_pearson_interval, estimate, estimate_repeats
from mjx_robust.systems.toy import rare

D = 100
REPEATS = 100
PROBLEM = rare.rare_event_problem(D)
KEY = jax.random.key(20240611)

# One configuration per method: one compile each, shared by every cell.
CONFIG = {
    "mc": {"budget": 2000},
    "smc": {"budget": 100_000, "particles": 700, "moves": 5},
    "subset": {"budget": 100_000, "particles": 1000, "moves": 5},
    "is": {"budget": 10_000},
}
CELLS = {
    "linear-1e-6": rare.linear_design(D, 1e-6),
    "sphere-1e-3": rare.sphere_design(D, 1e-3),
    "linear-1e-2": rare.linear_design(D, 1e-2),
    "sphere-1e-2": rare.sphere_design(D, 1e-2),
}
_RUNS: dict = {}


def runs(method: str, cell: str):
    """The 100 repeats of ``method`` on ``cell`` (computed once per test process)."""
    if (method, cell) not in _RUNS:
        design, _ = CELLS[cell]
        cfg = dict(CONFIG[method])
        budget = cfg.pop("budget")
        extra = {}
        if method == "is":  # the proposal comes from another estimator's failure samples (as from a run's chains)
            extra["predicted_failures"] = runs("smc", cell)[0]
        _RUNS[method, cell] = estimate_repeats(
            PROBLEM, design, jax.random.fold_in(KEY, len(_RUNS)), method, budget, REPEATS, keep_samples=method == "smc", **extra, **cfg
        )
    return _RUNS[method, cell]


def coverage(results, p_true):
    return np.mean([r.interval[0] <= p_true <= r.interval[1] for r in results])


@pytest.mark.slow
@pytest.mark.parametrize("cell", ["linear-1e-2", "sphere-1e-2"])
def test_mc_intervals_cover(cell):
    _, p_true = CELLS[cell]
    res = runs("mc", cell)
    assert all(r.simulator_calls == 2000 and r.interval_kind == "clopper-pearson" for r in res)
    assert coverage(res, p_true) >= 0.90  # Clopper-Pearson covers with probability >= 95 % for every p
    wilson = np.mean([r.diagnostics["wilson"][0] <= p_true <= r.diagnostics["wilson"][1] for r in res])
    assert wilson >= 0.90
    ps = np.array([r.p for r in res])
    assert abs(ps.mean() / p_true - 1) < 3 * math.sqrt(p_true * (1 - p_true) / 2000 / REPEATS) / p_true


@pytest.mark.slow
@pytest.mark.parametrize("method", ["is", "smc", "subset"])
@pytest.mark.parametrize("cell", ["linear-1e-6", "sphere-1e-3"])
def test_rare_event_intervals_cover(method, cell):
    _, p_true = CELLS[cell]
    res = runs(method, cell)
    assert len(res) == REPEATS
    assert coverage(res, p_true) >= 0.90, [r.interval for r in res[:5]]
    assert all(r.converged for r in res)
    assert max(r.simulator_calls for r in res) <= CONFIG[method]["budget"]


@pytest.mark.slow
@pytest.mark.parametrize("method", ["is", "smc", "subset"])
def test_rare_event_accuracy_at_1e6_in_100_dimensions(method):
    _, p_true = CELLS["linear-1e-6"]
    res = runs(method, "linear-1e-6")
    rel = np.array([abs(r.p / p_true - 1) for r in res])
    assert rel.mean() <= 0.20, rel.mean()
    assert max(r.simulator_calls for r in res) <= 100_000
    # the reported uncertainty is honest on average: the spread of the estimates matches it within a factor 2
    spread = np.std([r.p for r in res]) / p_true
    claimed = np.sqrt(np.mean([((r.interval[1] - r.interval[0]) / (2 * 1.96 * r.p)) ** 2 for r in res]))
    assert 0.5 < claimed / spread < 2.0, (claimed, spread)


@pytest.mark.slow
def test_smc_covers_the_low_dimensional_chi_square_tail():
    """d = 2, ``|y|^2 >= r^2`` at P = 1e-8: the score grows like the prior's log-density falls.

    Tempering the hinge ``b min(s, 0)`` lags behind its targets there (coverage 0.08 over 100
    repeats, bias -29 %, ``benchmarks/estimators``); the probit ``log 2 Phi(b s)`` (the default)
    does not. Its 95 % interval still covers less than 95 % of the time in this cell: 0.898 over
    1,200 repeats (4 keys x 300; per key 0.87 to 0.93), mean relative error 0.09, bias -2 %
    (500 particles, 5 moves, 33,000 calls; 0.915 with 1,000 particles). So this cell gets 300
    repeats and a floor of 0.85: at a true 0.90 it fails with probability 0.2 % (binomial),
    while an estimator that covers 80 % passes with probability 1.6 %.
    """
    problem = rare.rare_event_problem(2)
    design, p_true = rare.sphere_design(2, 1e-8)
    res = estimate_repeats(problem, design, jax.random.fold_in(KEY, 77), "smc", 100_000, 300, particles=500)
    assert all(r.converged and r.simulator_calls <= 100_000 for r in res)
    assert coverage(res, p_true) >= 0.85
    rel = np.array([abs(r.p / p_true - 1) for r in res])
    assert rel.mean() <= 0.20, rel.mean()
    assert abs(np.mean([r.p for r in res]) / p_true - 1) < 0.05  # bias -2 % measured; the standard error of this mean is 0.7 %


def test_counts_and_result_record():
    """Calls are counted exactly (smc: N per level per move plus the N first draws; MALA also differentiates)."""
    r = runs("smc", "linear-1e-6")[0]
    n, moves, levels = r.diagnostics["particles"], r.diagnostics["moves"], r.diagnostics["levels"]
    assert r.simulator_calls == n + n * moves * levels
    assert r.gradient_calls == r.simulator_calls
    assert len(r.levels["level"]) == levels and np.all(np.diff(r.levels["level"]) > 0)
    assert r.n_failures > 0 and np.all(r.failure_costs >= 0)  # the kept samples are failures
    d = r.to_dict()
    import json

    text = json.dumps(d)
    assert json.loads(text)["method"] == "smc" and len(d["failures"]) == r.n_failures
    s = runs("subset", "linear-1e-6")[0]
    assert s.gradient_calls == 0 and s.simulator_calls == s.diagnostics["particles"] * (
        1 + s.diagnostics["moves"] * s.diagnostics["levels"]
    )


@pytest.mark.slow
def test_boolean_predicate_counts_failures_below_the_levels():
    """A boolean failure_fn that the cost does not order: failure iff a.y >= t_1 or a.y <= -t_2, cost a.y.

    ``subset`` climbs the cost towards the upper tail (P = 1e-2) and must still count the
    lower tail (P = 2e-2), which only its first level sees (the level-0 particles, about
    20 of them): truth 3e-2; either tail alone would be far outside the intervals.
    """
    from scipy.stats import norm

    d = 2
    a = jnp.ones(d) / jnp.sqrt(d)
    t_up, t_low = float(-norm.ppf(1e-2)), float(-norm.ppf(2e-2))
    problem = mr.Problem(
        cost=lambda x, y: jnp.dot(a, y),
        design_prior=priors.Normal(0.0, 1.0, shape=(1,)),
        failure_prior=priors.Normal(0.0, 1.0, shape=(d,)),
        failure_fn=lambda cost, _: (cost >= t_up) | (cost <= -t_low),
        name="two-sided",
    )
    truth = norm.sf(t_up) + norm.cdf(-t_low)
    res = estimate_repeats(problem, jnp.zeros(1), KEY, "subset", 20_000, REPEATS, particles=1000, moves=3)
    assert coverage(res, truth) >= 0.90
    assert abs(np.mean([r.p for r in res]) / truth - 1) < 0.03  # 100 repeats of relative sd ~ 0.06
    with pytest.raises(ProblemError, match="smc needs a failure threshold"):
        estimate(problem, jnp.zeros(1), KEY, "smc", 10_000)


def test_clopper_pearson_is_exact_at_the_edges():
    assert clopper_pearson_interval(0, 100)[0] == 0.0
    assert clopper_pearson_interval(100, 100)[1] == 1.0
    lo, hi = clopper_pearson_interval(0, 100)
    assert hi == pytest.approx(1 - 0.025 ** (1 / 100), rel=1e-9)  # the exact bound for zero successes


# --- bad input -----------------------------------------------------------------------------------


class _NoMap:
    """A prior with sample and log_prob only (no standard-normal map)."""

    shape = (2,)

    def sample(self, key):
        return jax.random.normal(key, (2,))

    def log_prob(self, y):
        return -0.5 * jnp.sum(y * y)


def _small_problem(prior=None):
    return mr.Problem(
        cost=lambda x, y: jnp.sum(y) - x[0],
        design_prior=priors.Normal(0.0, 1.0, shape=(1,)),
        failure_prior=prior or priors.Normal(0.0, 1.0, shape=(2,)),
        failure_level=0.0,
    )


@pytest.mark.parametrize("budget", [0, -5, 2.5, None, True])
def test_bad_budget_raises(budget):
    with pytest.raises(ConfigError, match="budget must be a positive integer"):
        estimate(_small_problem(), jnp.array([3.0]), KEY, "mc", budget)


def test_unknown_method_or_option_raises():
    with pytest.raises(ConfigError, match="unknown estimation method 'bogus'; choose one of mc, is, smc, subset"):
        estimate(_small_problem(), jnp.array([3.0]), KEY, "bogus", 1000)
    with pytest.raises(ConfigError, match="has no option"):
        estimate(_small_problem(), jnp.array([3.0]), KEY, "smc", 10_000, temperature=3)
    with pytest.raises(ConfigError, match="unknown kernel"):
        estimate(_small_problem(), jnp.array([3.0]), KEY, "subset", 10_000, kernel="hmc")
    with pytest.raises(ConfigError, match="too small"):
        estimate(_small_problem(), jnp.array([3.0]), KEY, "smc", 100, particles=64)
    with pytest.raises(ConfigError, match="needs predicted_failures"):
        estimate(_small_problem(), jnp.array([3.0]), KEY, "is", 1000)
    assert METHODS == ("mc", "is", "smc", "subset")


@pytest.mark.parametrize("method", ["is", "smc", "subset"])
def test_prior_without_standard_map_raises(method):
    problem = _small_problem(_NoMap())
    with pytest.raises(ProblemError, match=r"no standard-normal map \(missing .from_standard\(\), .to_standard\(\)\)"):
        estimate(problem, jnp.array([3.0]), KEY, method, 10_000, predicted_failures=jnp.ones((4, 2)))
    joint = _small_problem(priors.Joint({"a": priors.Normal(0.0, 1.0, shape=(1,)), "b": _NoMap()}))
    with pytest.raises(ProblemError, match="component"):
        estimate(joint, jnp.array([3.0]), KEY, method, 10_000, predicted_failures={"a": jnp.ones((4, 1)), "b": jnp.ones((4, 2))})


def test_mc_needs_no_standard_map_and_a_problem_without_failure_raises():
    r = estimate(_small_problem(_NoMap()), jnp.array([0.0]), KEY, "mc", 4000)
    assert 0.4 < r.p < 0.6 and r.interval[0] < 0.5 < r.interval[1]
    # mc draws the stress test's samples (one key per sample index): the same failures
    stress = mr.stress_test(_small_problem(_NoMap()), jnp.array([0.0]), KEY, n=4000, batch=1000)
    assert stress["failure_rate"] == r.p
    no_failure = mr.Problem(
        cost=lambda x, y: jnp.sum(y), design_prior=priors.Normal(0.0, 1.0, shape=(1,)), failure_prior=priors.Normal(0.0, 1.0, shape=(2,))
    )
    with pytest.raises(ProblemError, match="defines no failure"):
        estimate(no_failure, jnp.zeros(1), KEY, "mc", 100)


# --- the standard-normal maps of every scenario's failure prior ------------------------------------------


# one scenario per prior family (the others differ only in sizes)
PRIOR_SCENARIOS = ("f16-gcas", "formation-5", "grid-14", "push-franka", "search-3v5", "toy-gaussian")


@pytest.mark.parametrize("name", PRIOR_SCENARIOS)
def test_scenario_failure_prior_has_an_exact_standard_map(name):
    """``from_standard(z), z ~ N(0, I)`` has the law of ``sample`` (mean and standard deviation of
    every coordinate within 5 standard errors, 4000 draws), and ``to_standard`` inverts it."""
    assert name in mr.scenarios.names()
    smoke = {k: v for k, v in mr.scenarios.spec(name).smoke.items() if k != "method"}
    prior = mr.scenarios.load(name, **smoke).problem.failure_prior
    assert priors.missing_standard_map(prior) == []
    n = 4000

    @jax.jit
    def draws(key):
        ky, kz = jax.random.split(key)
        ys = jax.vmap(prior.sample)(jax.random.split(ky, n))
        zs = jax.tree.map(lambda leaf: jax.random.normal(kz, leaf.shape), ys)
        back = jax.vmap(prior.to_standard)(ys)
        return ys, jax.vmap(prior.from_standard)(zs), back, jax.vmap(prior.from_standard)(back)

    flat = lambda t: np.concatenate([np.asarray(leaf).reshape(n, -1) for leaf in jax.tree.leaves(t)], axis=1)  # noqa: E731
    ys, mapped, back, again = (flat(t) for t in draws(KEY))
    sd = ys.std(0) + 1e-12
    assert np.all(np.abs(ys.mean(0) - mapped.mean(0)) <= 5 * sd * math.sqrt(2 / n))
    assert np.all(np.abs(ys.std(0) - mapped.std(0)) <= 5 * sd * math.sqrt(1 / n) + 1e-6)
    assert np.all(np.isfinite(back))
    np.testing.assert_allclose(again, ys, atol=2e-4 * (1 + np.abs(ys).max()))


def test_smooth_uniform_map_is_the_plain_uniform():
    from scipy.stats import kstest

    prior = priors.SmoothUniform(-2.0, 3.0, shape=(20_000,))
    x = np.asarray(prior.from_standard(jax.random.normal(KEY, (20_000,))))
    assert kstest((x + 2.0) / 5.0, "uniform").pvalue > 1e-3
    assert x.min() >= -2.0 and x.max() <= 3.0


# --- sharding ---------------------------------------------------------------------------------------

SHARDED = """
import json, jax
from mjx_robust import sharding
from mjx_robust.estimate import estimate
from mjx_robust.systems.toy import rare
problem = rare.rare_event_problem(2)
design, _ = rare.linear_design(2, 1e-4)
mesh = sharding.chain_sharding(sharding.make_mesh(2))
b = estimate(problem, design, jax.random.key(1), "smc", 20_000, sharding=mesh, particles=400)
print(json.dumps([b.p, b.simulator_calls, b.interval]))
"""


def test_sharded_estimates_equal_unsharded():
    """Particles split over two CPU devices draw the same numbers: the same estimate, calls and interval."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2 " + os.environ.get("XLA_FLAGS", "")
    code = "from mjx_robust import xla_cpu; xla_cpu.apply()\n" + SHARDED
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    pb, cb, ib = json.loads(proc.stdout.strip().splitlines()[-1])
    design, _ = rare.linear_design(2, 1e-4)
    a = estimate(rare.rare_event_problem(2), design, jax.random.key(1), "smc", 20_000, particles=400)
    assert cb == a.simulator_calls
    assert pb == pytest.approx(a.p, rel=1e-5)
    assert ib == pytest.approx(list(a.interval), rel=1e-4)
