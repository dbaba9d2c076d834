"""How the repair aims: validation selection, the robust objective, step-size adaptation, monotone quenching,
the design preconditioner."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust import samplers
from mjx_robust.config import paper_settings
from mjx_robust.engine import FAILURE_SOFTNESS, Engine


def _misaimed_problem():
    """J = -3 x rewards large designs, but a design fails iff x + y > 1.5: the paper's posterior
    (mean x = 3) fails ~93 % of prior samples while small initial designs hardly ever fail."""

    def cost(x, y):
        return -3.0 * jnp.sum(x), {"margin": jnp.sum(x + y) - 1.5}

    return mr.Problem(
        cost=cost,
        has_aux=True,
        failure_fn=lambda J, out: out["margin"],
        design_prior=mr.priors.Normal(0.0, 1.0, (1,)),
        failure_prior=mr.priors.Normal(0.0, 1.0, (1,)),
        failure_level=0.0,
        name="misaimed",
    )


def _validation_rate(engine, key, design):
    val = engine.validation_set(key)
    _, failed = jax.vmap(lambda y: engine.problem.evaluate(design, y))(val)
    return float(np.mean(np.asarray(failed)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_run_never_returns_a_design_worse_than_its_initial_one_on_the_validation_set(seed):
    problem = _misaimed_problem()
    base = dict(rounds=6, substeps=5, n_designs=6, n_failures=4, test_samples=8, validation_samples=128, repair_objective="paper")
    key = jax.random.key(seed)
    kept = Engine(problem, mr.RunConfig(**base)).run(key)
    engine = Engine(problem, mr.RunConfig(**base))
    after, before = _validation_rate(engine, key, kept.design), _validation_rate(engine, key, kept.initial_design)
    assert after <= before
    assert kept.selection["validation_failure_rate"] == pytest.approx(after)
    assert kept.selection["initial_validation_failure_rate"] == pytest.approx(before)
    assert 0 <= kept.selection["round"] <= base["rounds"]
    # the same run returning the posterior's best chain (the paper) ends worse: the selection is what holds
    chain = Engine(problem, mr.RunConfig(**{**base, "select": "posterior"})).run(key)
    assert _validation_rate(engine, key, chain.design) > before + 0.3


def test_the_robust_objective_matches_its_closed_form_on_a_gaussian_toy():
    # J = x - y with y ~ N(0, 1), failure iff J >= L: with unit scales the robust objective is
    # E[J] + w E[t softplus((J - L) / t)] = x + w E[...], the expectation by Gauss-Hermite quadrature
    L, w, beta, lam = 0.5, 2.0, 3.0, 0.7
    problem = mr.Problem(
        cost=lambda x, y: jnp.sum(x - y),
        design_prior=mr.priors.Normal(0.0, 1.0, (1,)),
        failure_prior=mr.priors.Normal(0.0, 1.0, (1,)),
        failure_level=L,
    )
    engine = Engine(problem, mr.RunConfig(repair_sharpness=beta, failure_weight=w, n_designs=2, n_failures=2, test_samples=4))
    n = 200_000
    ys = jax.random.normal(jax.random.key(0), (n, 1))
    ld = engine.repair_logdensity(ys, jnp.float32(lam), jnp.ones(2, jnp.float32))
    nodes, weights = np.polynomial.hermite_e.hermegauss(80)
    weights = weights / weights.sum()
    t = FAILURE_SOFTNESS
    for x in (-1.0, 0.3, 1.2):
        j = x - nodes
        hinge = t * np.logaddexp(0.0, (j - L) / t)
        u = x + w * np.sum(weights * hinge)
        expected = float(problem.design_prior.log_prob(jnp.array([x]))) - lam * beta * u
        # Monte-Carlo error of the mean of u over n samples (sd(u) < 1 + w here), at 5 standard errors
        tol = 5 * lam * beta * (1 + w) / np.sqrt(n)
        assert float(ld(jnp.array([x]))) == pytest.approx(expected, abs=tol)


def test_adaptation_reaches_its_target_acceptance_in_100_dimensions():
    sc = mr.scenarios.load(
        "toy-gaussian",
        dim=100,
        rounds=8,
        substeps=10,
        n_designs=16,
        n_failures=4,
        step_size_design=1.0,
        test_samples=8,
        validation_samples=8,
    )
    fixed = mr.predict_and_repair(sc.problem, jax.random.key(0), sc.config, adapt_step_size="none")
    assert np.all(fixed.history["design_accept"] < 0.05)  # tau = 1 in 100 dimensions: MALA barely moves
    adapted = mr.predict_and_repair(sc.problem, jax.random.key(0), sc.config)
    acc = adapted.history["design_accept"][-3:]
    assert abs(acc.mean() - sc.config.target_accept_mala) < 0.12, acc
    assert adapted.history["step_size_design"][-1] < 0.2
    # the failure chains keep the configured tau unless asked (adapt_step_size=design is the default)
    assert np.all(adapted.history["step_size_failure"] == np.float32(sc.config.step_size_failure))


def test_monotone_gradient_steps_never_lower_the_log_density():
    logdensity = lambda x: -jnp.sum(x**2)  # noqa: E731
    x0 = jnp.array([1.0, -0.5])
    for monotone, never_lower in ((True, True), (False, False)):
        sampler = samplers.gradient_step(logdensity, 1.5, monotone=monotone)  # tau = 1.5 overshoots: |x| grows x2 a step
        state = sampler.init(x0)
        values = [float(state.logdensity)]
        for _ in range(5):
            state, _ = sampler.step(jax.random.key(0), state)
            values.append(float(state.logdensity))
        assert (np.all(np.diff(values) >= 0)) == never_lower, values


def test_quench_rounds_cannot_make_the_tempered_posterior_worse():
    sc = mr.scenarios.load("toy-gaussian", rounds=4, substeps=4, quench_rounds=4, n_designs=6, n_failures=3, test_samples=8)
    engine = Engine(sc.problem, sc.config.replace(step_size_design=2.0, method="gd", repair_prior_samples=0, failure_weight=0.0))
    key = jax.random.key(3)
    state = engine.init(key)
    test, val = engine.test_set(key), engine.validation_set(key)
    failures = state.failures
    # one design round against fixed failures (the failure chains move after the design chains)
    ld = engine.repair_logdensity(failures, jnp.float32(1.0), state.scales)
    before = np.asarray(jax.vmap(ld)(state.designs))
    new, _ = engine.step(state, key, 0, test, val)
    after = np.asarray(jax.vmap(ld)(new.designs))
    assert np.all(after >= before - 1e-5)


def test_paper_settings_reproduce_the_plain_algorithm():
    cfg = mr.RunConfig(**paper_settings())
    assert (cfg.repair_objective, cfg.select, cfg.adapt_step_size, cfg.quench_monotone, cfg.design_preconditioner) == (
        "paper",
        "posterior",
        "none",
        False,
        "none",
    )
    assert mr.RunConfig().design_preconditioner == "prior"
    with pytest.raises(mr.errors.ConfigError, match="design_preconditioner"):
        mr.RunConfig(design_preconditioner="adam")
    assert mr.RunConfig(adapt_step_size=True).adapt_step_size == "both"
    assert mr.RunConfig().replace(adapt_step_size="false").adapt_step_size == "none"
    with pytest.raises(mr.errors.ConfigError, match="select"):
        mr.RunConfig(select="best")


# --- the design preconditioner ---------------------------------------------------------------------

WIDTHS = np.array([1e-2, 1e2])  # two design coordinates whose prior widths differ by 1e4
TARGET = 0.9  # J is least at 0.9 of each coordinate's range


def _two_scale_problem():
    """J = sum(((x - 0.9 w) / w)^2) on the box [0, w]: the same bowl in each coordinate's own units."""
    return mr.Problem(
        cost=lambda x, y: jnp.sum(((x - TARGET * WIDTHS) / WIDTHS) ** 2) + 0.1 * jnp.sum(y**2),
        design_prior=mr.priors.SmoothUniform(np.zeros(2), WIDTHS),
        failure_prior=mr.priors.Normal(0.0, 1.0, (1,)),
        failure_level=0.5,
    )


@pytest.mark.parametrize("method", ["mala", "dr"])
def test_the_preconditioner_moves_a_coordinate_whose_prior_is_1e4_times_wider(method):
    """One tau for both coordinates is held down by the narrow one (MALA adapts it to ~1e-6, DR's monotone
    steps halve it): the wide coordinate stays where the prior put it. Scaled by the prior's spreads both
    coordinates reach the bowl's bottom in 5 rounds (every chain's final position, in units of the width)."""
    failures = jax.random.normal(jax.random.key(1), (4, 1))
    base = dict(rounds=5, substeps=10, n_designs=16, test_samples=8, validation_samples=16, repair_prior_samples=4, method=method)
    runs = {
        pre: mr.repair_design(_two_scale_problem(), failures, jax.random.key(0), design_preconditioner=pre, **base)
        for pre in ("none", "prior")
    }
    start = np.asarray(runs["none"].initial_designs) / WIDTHS
    assert np.array_equal(start, np.asarray(runs["prior"].initial_designs) / WIDTHS)
    assert np.mean(np.abs(start[:, 1] - TARGET)) > 0.2  # the prior's draws start far from the bottom
    off, on = (np.asarray(runs[pre].designs) / WIDTHS for pre in ("none", "prior"))
    # without: the wide coordinate stays put (median move < 1e-3 widths) and away from the bottom
    assert np.median(np.abs(off[:, 1] - start[:, 1])) < 1e-3
    assert np.mean(np.abs(off[:, 1] - TARGET)) > 0.2
    # with: both coordinates at the bottom. MALA samples a posterior of sd ~0.1 widths around it, so
    # the mean of 16 chains is within 0.1 (4 standard errors); DR's gradient steps converge to it
    for i in range(2):
        assert abs(np.mean(on[:, i]) - TARGET) < 0.1, (i, on[:, i])
    assert np.mean(np.abs(on[:, 1] - TARGET)) < 0.5 * np.mean(np.abs(start[:, 1] - TARGET))


def test_prior_coordinate_scales_are_the_priors_standard_deviations():
    from mjx_robust.priors import SCALE_SAMPLES, coordinate_scales

    np.testing.assert_allclose(coordinate_scales(mr.priors.Normal(1.0, [0.5, 2.0])), [0.5, 2.0])
    np.testing.assert_allclose(coordinate_scales(mr.priors.SmoothUniform([0.0, -1.0], [1.0, 1.0])), np.array([1.0, 2.0]) / np.sqrt(12))
    joint = coordinate_scales(mr.priors.Joint({"a": mr.priors.Normal(0.0, 3.0, (2,)), "b": mr.priors.SmoothUniform(0.0, 12**0.5, ())}))
    assert set(joint) == {"a", "b"} and joint["a"].shape == (2,) and joint["b"].shape == ()
    np.testing.assert_allclose(joint["a"], [3.0, 3.0])
    np.testing.assert_allclose(joint["b"], 1.0, rtol=1e-6)

    class Exponential:  # a user's prior without coordinate_scales(): the spread of its samples
        def sample(self, key):
            return jnp.stack([jax.random.exponential(key), 0.01 * jax.random.normal(key)])

        def log_prob(self, x):
            return -x[0] - 0.5 * (x[1] / 0.01) ** 2

    # the standard deviation of SCALE_SAMPLES draws, within 5 standard errors: relative error sqrt(2 / n) for
    # the exponential (kurtosis 9), sqrt(1 / (2 n)) for the normal
    np.testing.assert_allclose(coordinate_scales(Exponential()), [1.0, 0.01], rtol=5 * np.sqrt(2 / SCALE_SAMPLES))

    class Pinned(Exponential):  # its second coordinate never varies: no scale to step by
        def sample(self, key):
            return jnp.stack([jax.random.exponential(key), jnp.float32(0.0)])

    problem = mr.Problem(cost=lambda x, y: jnp.sum(x) * jnp.sum(y), design_prior=Pinned(), failure_prior=mr.priors.Normal(0.0, 1.0, (1,)))
    with pytest.raises(mr.errors.ProblemError, match="design_preconditioner=none"):
        Engine(problem, mr.RunConfig())
    assert Engine(problem, mr.RunConfig(design_preconditioner="none")).design_scale is None
    assert Engine(problem, mr.RunConfig(method="dr"), mode="predict", designs=jnp.zeros((1, 2))).design_scale is None  # no design chains
