"""Algorithm 1 on the closed-form toy problem, and the engine's bookkeeping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust.config import paper_settings
from mjx_robust.engine import Engine, tempering_schedule
from mjx_robust.systems.toy.model import failure_posterior, repair_posterior

Z = 5.0  # tolerance in Monte-Carlo standard errors (false alarm ~ 6e-7 per check)


def zcheck(samples, mean, cov):
    samples = np.asarray(samples, float)
    n, d = samples.shape
    sd = np.sqrt(np.diag(cov))
    z = (samples.mean(0) - mean) / (sd / np.sqrt(n))
    assert np.all(np.abs(z) < Z), f"mean z = {z}"
    emp = np.cov(samples, rowvar=False)
    se = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / n)
    zc = (emp - cov) / se
    assert np.all(np.abs(zc) < Z), f"cov z = {zc}"


@pytest.mark.parametrize("method", ["mala", "rmh"])
def test_predict_only_matches_closed_form_failure_posterior(method):
    a = 0.3
    sc = mr.scenarios.load("toy-gaussian", dim=3, a=a)
    design = jnp.array([1.0, -0.5, 2.0])
    res = mr.predict_failures(
        sc.problem,
        design,
        jax.random.key(0),
        sc.config,
        method=method,
        rounds=4,
        substeps=150 if method == "mala" else 400,
        n_failures=3000,
        step_size_failure=0.15,
        test_samples=8,
    )
    mean, cov = failure_posterior(np.asarray(design), a)
    zcheck(res.failures, mean, cov)
    # the design never moved
    np.testing.assert_array_equal(np.asarray(res.design), np.asarray(design))


def test_repair_only_matches_closed_form_repair_posterior():
    a, mu = 0.2, 0.5
    sc = mr.scenarios.load("toy-gaussian", dim=2, a=a, design_mean=mu)
    ys = jax.random.normal(jax.random.key(1), (7, 2)) * 1.5
    res = mr.repair_design(
        sc.problem,
        ys,
        jax.random.key(2),
        sc.config,
        rounds=3,
        substeps=150,
        n_designs=3000,
        step_size_design=0.2,
        test_samples=8,
        **paper_settings(),  # the paper's posterior (the robust objective targets another density)
    )
    mean, cov = repair_posterior(np.asarray(ys), a, mu)
    zcheck(res.designs, mean, cov)
    np.testing.assert_array_equal(np.asarray(res.failures), np.asarray(ys))


def test_compiles_once_per_run_with_tempering_and_quench():
    sc = mr.scenarios.load(
        "toy-gaussian",
        rounds=6,
        substeps=3,
        quench_rounds=2,
        tempering=5.0,
        n_designs=4,
        n_failures=4,
        test_samples=8,
        quench_monotone=False,
    )
    engine = Engine(sc.problem, sc.config)
    res = engine.run(jax.random.key(0))
    assert engine._round_fn._cache_size() == 1
    h = res.history
    # tempering: lambda_0 = 0 (prior), last = 1 - exp(-5)
    assert h["lambda"][0] == 0.0 and h["lambda"][-1] == pytest.approx(1 - np.exp(-5), rel=1e-6)
    # quench rounds take noise-free gradient steps: every step accepted
    assert np.all(h["design_accept"][-2:] == 1.0) and np.all(h["failure_accept"][-2:] == 1.0)
    assert engine.design_plan == ("mala",) * 4 + ("grad",) * 2


def test_methods_are_configurations_of_one_engine():
    cfg = mr.RunConfig(rounds=4, quench_rounds=1)
    plans = {m: Engine(mr.scenarios.load("toy-gaussian").problem, cfg.replace(method=m)) for m in mr.METHODS}
    assert plans["mala"].design_plan == ("mala", "mala", "mala", "grad")
    assert plans["rmh"].design_plan == ("rmh",) * 4 and plans["rmh"].failure_plan == ("rmh",) * 4
    assert plans["gd"].failure_plan == ("grad",) * 4
    assert plans["dr"].failure_plan == ("none",) * 4


def test_dr_never_updates_failures_and_gd_has_no_noise():
    sc = mr.scenarios.load("toy-gaussian", rounds=3, substeps=4, n_designs=3, n_failures=5, test_samples=8)
    res = mr.predict_and_repair(sc.problem, jax.random.key(3), sc.config, method="dr")
    np.testing.assert_array_equal(np.asarray(res.failures), np.asarray(res.initial_failures))
    # GD is deterministic given its initial populations: two keys with the same init agree
    # (without the robust objective's fresh prior samples, the one thing a round's key draws for GD)
    eng = Engine(sc.problem, sc.config.replace(method="gd", repair_prior_samples=0))
    s0 = eng.init(jax.random.key(4))
    r1 = eng.run(jax.random.key(4), state=s0)
    r2 = eng.run(jax.random.key(5), state=s0)
    np.testing.assert_allclose(np.asarray(r1.designs), np.asarray(r2.designs), rtol=0, atol=0)


def test_best_design_is_argmax_of_tempered_posterior():
    # tempering on, so the round's lambda is neither 0 nor 1: the best design must be the argmax of the
    # engine's own repair posterior at that lambda, against the failures the round repaired against
    sc = mr.scenarios.load(
        "toy-gaussian", rounds=3, substeps=2, n_designs=8, n_failures=4, tempering=3.0, test_samples=8, **paper_settings()
    )
    eng = Engine(sc.problem, sc.config)
    key = jax.random.key(6)
    state = eng.init(key)
    test = eng.test_set(key)
    state, _ = eng.step(state, key, 0, test)
    failures_before = state.failures
    state, row = eng.step(state, key, 1, test)
    lam = float(eng.lambdas[1])
    assert 0.0 < lam < 1.0 and row["lambda"] == pytest.approx(lam)
    ld = np.asarray(jax.vmap(eng.repair_logdensity(failures_before, lam))(state.designs))
    assert len(np.unique(ld)) == len(ld)  # no ties: the argmax is one chain
    assert int(state.best_index) == int(np.argmax(ld)) == int(row["best_index"])
    # against the failures after the round or at lambda = 1 the answer could differ: it is the posterior that was asked
    res = eng.run(key)
    np.testing.assert_array_equal(np.asarray(res.design), np.asarray(res.designs)[int(res.state.best_index)])


def test_best_design_is_kept_when_no_design_chain_is_finite():
    # every design meets a failure it cannot evaluate (cost inf everywhere): argmax over an
    # all -inf posterior would pick chain 0 for no reason; the engine keeps the previous best
    problem = mr.Problem(
        cost=lambda x, y: jnp.inf * jnp.sum(x * 0 + 1) + jnp.sum(y),
        design_prior=mr.priors.Normal(0.0, 1.0, (2,)),
        failure_prior=mr.priors.Normal(0.0, 1.0, (2,)),
        failure_level=1.0,
    )
    cfg = mr.RunConfig(rounds=2, substeps=2, n_designs=4, n_failures=3, test_samples=4)
    eng = Engine(problem, cfg)
    key = jax.random.key(1)
    state = eng.init(key)._replace(best_index=jnp.int32(3))
    state, hist = eng.step(state, key, 0, eng.test_set(key))
    assert int(state.best_index) == 3
    assert hist["design_finite_fraction"] == 0.0
    assert np.all(np.isfinite(np.asarray(state.designs)))  # chains never become NaN/inf


def test_resume_from_state_is_identical_to_uninterrupted():
    sc = mr.scenarios.load("toy-gaussian", rounds=6, substeps=5, n_designs=5, n_failures=5, quench_rounds=2, test_samples=16)
    eng = Engine(sc.problem, sc.config)
    key = jax.random.key(7)
    full = eng.run(key)
    saved = {}

    def stop_after_3(k, state, hist):
        if k == 2:
            saved["state"], saved["hist"] = state, {n: list(v) for n, v in hist.items()}

    eng.run(key, callback=stop_after_3)
    resumed = Engine(sc.problem, sc.config).run(key, state=saved["state"], start_round=3, history=saved["hist"])
    np.testing.assert_array_equal(np.asarray(full.designs), np.asarray(resumed.designs))
    np.testing.assert_array_equal(np.asarray(full.failures), np.asarray(resumed.failures))
    np.testing.assert_array_equal(np.asarray(full.design), np.asarray(resumed.design))
    assert full.selection == resumed.selection
    for name in ("test_cost_mean", "predicted_cost_max", "best_index", "kept_round", "step_size_design"):
        np.testing.assert_array_equal(full.history[name], resumed.history[name])


def test_step_size_adaptation_moves_toward_target_and_is_off_by_default():
    sc = mr.scenarios.load(
        "toy-gaussian",
        dim=4,
        rounds=12,
        substeps=10,
        n_designs=64,
        n_failures=64,
        step_size_design=3.0,
        step_size_failure=3.0,
        test_samples=8,
    )
    fixed = mr.predict_and_repair(sc.problem, jax.random.key(8), sc.config)
    assert np.all(fixed.history["step_size_failure"] == np.float32(3.0))
    assert np.all(fixed.history["failure_accept"] < 0.3)  # tau = 3 is far too large for MALA here
    adapted = mr.predict_and_repair(sc.problem, jax.random.key(8), sc.config, adapt_step_size=True)
    acc = adapted.history["failure_accept"]
    target = sc.config.target_accept_mala
    assert abs(acc[-3:].mean() - target) < 0.15, (acc[-3:], target)
    assert adapted.history["step_size_failure"][-1] < 1.5  # shrank from 3


def test_tempering_schedule():
    lam = tempering_schedule(5, 10.0)
    np.testing.assert_allclose(lam, 1 - np.exp(-10 * np.linspace(0, 1, 5)), rtol=1e-6)
    assert np.all(tempering_schedule(3, 0.0) == 1.0)


def test_failure_aggregates():
    sc = mr.scenarios.load("toy-gaussian")
    designs = jnp.array([[0.0, 0.0], [2.0, 0.0]])
    y = jnp.array([1.5, 0.0])
    costs = np.array([sc.problem.cost(d, y) for d in designs])
    base = float(sc.problem.failure_prior.log_prob(y))
    for agg, expect in [("min", costs.min()), ("mean", costs.mean())]:
        eng = Engine(sc.problem, sc.config.replace(failure_aggregate=agg))
        assert float(eng.predict_logdensity(designs, 1.0)(y)) - base == pytest.approx(expect, rel=1e-5)
    s = 0.05
    eng = Engine(sc.problem, sc.config.replace(failure_aggregate="softmin", softmin_sharpness=s))
    soft = float(eng.predict_logdensity(designs, 1.0)(y)) - base
    assert costs.min() <= soft <= costs.mean() + 1e-6
    assert soft == pytest.approx(-np.log(np.mean(np.exp(-s * costs))) / s, rel=1e-5)


def test_user_problem_with_pytree_design_and_custom_prior():
    class HalfNormal:
        def sample(self, key):
            return jnp.abs(jax.random.normal(key, (2,)))

        def log_prob(self, y):
            return jnp.where(jnp.all(y >= 0), -0.5 * jnp.sum(y**2), -jnp.inf)

    problem = mr.Problem(
        cost=lambda x, y: jnp.sum((x["w"] @ y - x["b"]) ** 2),
        design_prior=mr.priors.Joint({"w": mr.priors.Normal(0.0, 1.0, (3, 2)), "b": mr.priors.SmoothUniform(-1.0, 1.0, (3,))}),
        failure_prior=HalfNormal(),
        failure_level=1.0,
    )
    assert problem.dims() == (9, 2)
    res = mr.predict_and_repair(problem, jax.random.key(0), rounds=3, substeps=3, n_designs=4, n_failures=4, test_samples=8)
    assert set(res.design) == {"w", "b"} and res.design["w"].shape == (3, 2)
    assert np.all(np.asarray(res.failures) >= 0)  # the custom prior's support is respected
    assert np.isfinite(res.history["test_cost_mean"]).all()


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(mr.ConfigError, match="step_size_design"):
        mr.RunConfig(step_size_design=-1.0)
    with pytest.raises(mr.ConfigError, match="unknown key 'roundz'"):
        mr.RunConfig().replace(roundz=3)
    with pytest.raises(mr.ConfigError, match="rounds must be an integer"):
        mr.RunConfig().replace(rounds="ten")
    with pytest.raises(mr.ProblemError, match="sample"):
        mr.Problem(cost=lambda x, y: 0.0, design_prior=object(), failure_prior=mr.priors.Normal(0, 1, (1,)))
    with pytest.raises(mr.ProblemError, match="scalar"):
        Engine(mr.Problem(cost=lambda x, y: x * y, design_prior=mr.priors.Normal(0, 1, (2,)), failure_prior=mr.priors.Normal(0, 1, (2,))))
    with pytest.raises(mr.ScenarioError, match="unknown scenario 'nope'"):
        mr.scenarios.load("nope")
    with pytest.raises(mr.ConfigError, match="unknown key 'bogus'"):
        mr.scenarios.load("toy-gaussian", bogus=1)
    with pytest.raises(mr.ProblemError, match="high > low"):
        mr.priors.SmoothUniform(1.0, 0.0, (2,))


def test_round_wall_times_with_a_host_callback_belong_to_their_rounds():
    """A cost with a host callback makes each round's dispatch return only once the round has run:
    each history row must still time its own round (before the fix the rows were shifted by one,
    the first holding two rounds and the last about 0 s)."""
    import time

    def slow_identity(v):
        time.sleep(0.02)
        return v

    def cost(x, y):
        s = jax.pure_callback(slow_identity, jax.ShapeDtypeStruct(x.shape, x.dtype), x, vmap_method="broadcast_all")
        return jnp.sum((s - y) ** 2)

    problem = mr.Problem(cost=cost, design_prior=mr.priors.Normal(0.0, 1.0, (2,)), failure_prior=mr.priors.Normal(0.0, 1.0, (2,)))
    result = mr.predict_and_repair(
        problem, jax.random.key(0), rounds=4, substeps=2, method="rmh", n_designs=4, n_failures=4, test_samples=8
    )
    wall = np.asarray(result.history["wall_time"])
    steady = wall[1:]
    # every round calls the callback at least (substeps + 1) times per population: >= 0.1 s
    assert steady.min() >= 0.1, wall
    assert steady.max() < 3 * steady.min(), wall  # the steady rounds are alike: none holds two rounds
