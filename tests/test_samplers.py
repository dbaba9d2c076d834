"""Statistical tests of the MCMC kernels against known targets.

Each test runs many independent chains (vmap) from an over-dispersed start and
compares the chains' final positions with the target. The final states of
independent chains are independent draws, so the Monte-Carlo standard error of a
mean is sd / sqrt(chains); tolerances are Z = 5 standard errors (a false alarm
about once in 1.7 million checks), not tuned to a seed.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mjx_robust import samplers

Z = 5.0
CHAINS = 4000


def run_chains(kernel, logdensity, init, key, steps, step_size, **kw):
    sampler = kernel(logdensity, step_size, **kw)

    def chain(x0, k):
        state = sampler.init(x0)

        def body(s, kk):
            s, info = sampler.step(kk, s)
            return s, info.acceptance_rate

        state, acc = jax.lax.scan(body, state, jax.random.split(k, steps))
        return state.position, acc.mean()

    keys = jax.random.split(key, init.shape[0])
    return jax.jit(jax.vmap(chain))(init, keys)


def check_mean_cov(samples, mean, cov):
    samples = np.asarray(samples, dtype=np.float64)
    n, d = samples.shape
    mean, cov = np.asarray(mean, float), np.asarray(cov, float)
    sd = np.sqrt(np.diag(cov))
    z_mean = (samples.mean(0) - mean) / (sd / np.sqrt(n))
    assert np.all(np.abs(z_mean) < Z), f"mean off: z = {z_mean}"
    emp = np.cov(samples, rowvar=False).reshape(d, d)
    # standard error of a sample covariance entry: sqrt((S_ii S_jj + S_ij^2) / n)
    se = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / n)
    z_cov = (emp - cov) / se
    assert np.all(np.abs(z_cov) < Z), f"covariance off: z = {z_cov}"


def gaussian_logdensity(mean, cov):
    prec = jnp.linalg.inv(jnp.asarray(cov, jnp.float32))
    mean = jnp.asarray(mean, jnp.float32)

    def logdensity(x):
        d = x - mean
        return -0.5 * d @ prec @ d

    return logdensity


@pytest.mark.parametrize("kernel,steps,step", [(samplers.mala, 150, 0.3), (samplers.rmh, 400, 0.3)])
def test_gaussian_1d(kernel, steps, step):
    mean, cov = np.array([1.5]), np.array([[0.49]])
    init = jax.random.normal(jax.random.key(1), (CHAINS, 1)) * 3.0
    x, acc = run_chains(kernel, gaussian_logdensity(mean, cov), init, jax.random.key(2), steps, step)
    assert 0.2 < float(acc.mean()) < 1.0
    check_mean_cov(x, mean, cov)


@pytest.mark.parametrize("kernel,steps,step", [(samplers.mala, 300, 0.08), (samplers.rmh, 800, 0.1)])
def test_gaussian_2d_correlated(kernel, steps, step):
    mean = np.array([-1.0, 2.0])
    cov = np.array([[1.0, 0.8], [0.8, 1.0]])
    init = jax.random.normal(jax.random.key(3), (CHAINS, 2)) * 3.0
    x, _ = run_chains(kernel, gaussian_logdensity(mean, cov), init, jax.random.key(4), steps, step)
    check_mean_cov(x, mean, cov)


@pytest.mark.parametrize("kernel,steps,step", [(samplers.mala, 600, 0.02), (samplers.rmh, 2500, 0.004)])
def test_gaussian_50d(kernel, steps, step):
    d = 50
    scales = np.linspace(0.5, 1.5, d)
    mean = np.linspace(-2, 2, d)
    cov = np.diag(scales**2)
    init = jnp.asarray(mean) + jax.random.normal(jax.random.key(5), (CHAINS // 2, d)) * 2.0
    x, acc = run_chains(kernel, gaussian_logdensity(mean, cov), init, jax.random.key(6), steps, step)
    x = np.asarray(x, float)
    n = x.shape[0]
    z_mean = (x.mean(0) - mean) / (scales / np.sqrt(n))
    assert np.all(np.abs(z_mean) < Z), f"50-D mean off: max |z| = {np.abs(z_mean).max():.2f}"
    var = x.var(0, ddof=1)
    z_var = (var - scales**2) / (scales**2 * np.sqrt(2.0 / (n - 1)))
    assert np.all(np.abs(z_var) < Z), f"50-D variance off: max |z| = {np.abs(z_var).max():.2f}"


def mixture_logdensity(x):
    # 0.3 N(-1, 0.6^2) + 0.7 N(1.2, 0.6^2): modes close enough for chains to cross
    comp = jnp.stack(
        [
            jnp.log(0.3) + stats_norm_logpdf(x[0], -1.0, 0.6),
            jnp.log(0.7) + stats_norm_logpdf(x[0], 1.2, 0.6),
        ]
    )
    return jax.nn.logsumexp(comp)


def stats_norm_logpdf(x, mu, sd):
    return -0.5 * ((x - mu) / sd) ** 2 - jnp.log(sd) - 0.5 * jnp.log(2 * jnp.pi)


def mixture_cdf(x):
    return 0.3 * stats.norm.cdf(x, -1.0, 0.6) + 0.7 * stats.norm.cdf(x, 1.2, 0.6)


@pytest.mark.parametrize("kernel,steps,step", [(samplers.mala, 800, 0.2), (samplers.rmh, 1500, 0.3)])
def test_two_component_mixture_ks(kernel, steps, step):
    init = jax.random.normal(jax.random.key(7), (CHAINS, 1)) * 2.5
    x, _ = run_chains(kernel, mixture_logdensity, init, jax.random.key(8), steps, step)
    result = stats.kstest(np.asarray(x[:, 0], float), mixture_cdf)
    # KS at 4000 draws: p < 1e-4 would reject a correct sampler once in 10,000 runs
    assert result.pvalue > 1e-4, f"KS statistic {result.statistic:.4f}, p = {result.pvalue:.2e}"
    # and it is not merely the closest single Gaussian: the weight left of 0.1 is the mixture's
    left = float(np.mean(np.asarray(x[:, 0]) < 0.1))
    expected = mixture_cdf(0.1)
    assert abs(left - expected) < Z * np.sqrt(expected * (1 - expected) / CHAINS)


def nan_region_logdensity(x):
    # Standard normal, but NaN for x > 1 and a NaN gradient for x < -1.5 (sqrt of a negative)
    base = -0.5 * jnp.sum(x**2)
    base = base + 0.0 * jnp.sqrt(jnp.maximum(-1.5 - x[0], 0.0) * 0 + (x[0] + 1.5))
    return jnp.where(x[0] > 1.0, jnp.nan, base)


@pytest.mark.parametrize("kernel", [samplers.mala, samplers.rmh, samplers.gradient_step])
def test_nan_region_never_yields_nan_chain(kernel):
    init = jnp.concatenate([jnp.zeros((200, 1)), jnp.full((56, 1), 2.0)])  # some start inside the NaN region
    sampler = kernel(nan_region_logdensity, 0.5)

    def chain(x0, k):
        state = sampler.init(x0)

        def body(s, kk):
            s, _ = sampler.step(kk, s)
            return s, s.position

        _, path = jax.lax.scan(body, state, jax.random.split(k, 200))
        return path

    paths = np.asarray(jax.jit(jax.vmap(chain))(init, jax.random.split(jax.random.key(9), init.shape[0])))
    assert np.all(np.isfinite(paths)), "a chain position became NaN/inf"
    # chains that started valid never enter the NaN region
    assert np.all(paths[:200] <= 1.0)


def test_sanitize_repairs_and_clips_gradients():
    def ld(x):
        return -jnp.sum(1e3 * x**2) + jnp.sqrt(x[1])  # sqrt' is inf at 0 and NaN below

    f = samplers.sanitize(ld, grad_clip=10.0)
    g = jax.grad(f)(jnp.array([3.0, -1.0]))
    assert np.all(np.isfinite(np.asarray(g)))
    assert float(samplers.global_norm(g)) == pytest.approx(10.0, rel=1e-5)
    assert float(f(jnp.array([3.0, -1.0]))) == -np.inf  # NaN value -> -inf
    # unclipped where the norm is below the threshold
    g_small = jax.grad(samplers.sanitize(ld, grad_clip=1e5))(jnp.array([1e-3, 1.0]))
    raw = jax.grad(ld)(jnp.array([1e-3, 1.0]))
    np.testing.assert_allclose(np.asarray(g_small), np.asarray(raw), rtol=1e-6)


def test_mala_with_clipped_gradients_still_targets_exact_density():
    # Clipping alters the drift but the MH correction uses the same drift both ways.
    mean, cov = np.array([0.5]), np.array([[0.25]])
    init = jax.random.normal(jax.random.key(10), (CHAINS, 1)) * 2.0
    x, _ = run_chains(samplers.mala, gaussian_logdensity(mean, cov), init, jax.random.key(11), 300, 0.1, grad_clip=0.5)
    check_mean_cov(x, mean, cov)


def test_pytree_positions():
    def ld(p):
        return -0.5 * (jnp.sum(p["w"] ** 2) + jnp.sum((p["b"] - 1.0) ** 2))

    init = {"w": jnp.zeros((CHAINS // 4, 3, 2)), "b": jnp.zeros((CHAINS // 4, 4))}
    sampler = samplers.mala(ld, 0.3)

    def chain(x0, k):
        state = sampler.init(x0)
        state, _ = jax.lax.scan(lambda s, kk: sampler.step(kk, s), state, jax.random.split(k, 100))
        return state.position

    out = jax.jit(jax.vmap(chain))(init, jax.random.split(jax.random.key(12), CHAINS // 4))
    n = CHAINS // 4
    assert abs(float(out["b"].mean()) - 1.0) < Z / np.sqrt(n * 4)
    assert out["w"].shape == (n, 3, 2)


# -- targets where an unadjusted (always-accept) MALA is measurably biased ---------------------------------
#
# These chains start at exact draws from the target and run a few hundred steps: a correct kernel
# leaves the target invariant, so the end points are still exact draws (a test of stationarity, the
# property the Metropolis correction provides); an unadjusted Langevin chain relaxes within a few
# steps, in the stiff directions, to its own biased stationary law. The checks are in whitened
# coordinates, where every entry of the covariance is checked against the identity.


def ula(logdensity_fn, step_size, grad_clip=None):
    """A deliberately broken MALA: the same Langevin proposal on the same sanitised density, always
    accepted (no Metropolis-Hastings correction). It must fail the tests below."""
    target = samplers.sanitize(logdensity_fn, grad_clip)

    def init(position):
        value, grad = jax.value_and_grad(target)(position)
        return samplers.SamplerState(position, value, grad)

    def step(key, state):
        noise = jax.random.normal(key, state.position.shape, state.position.dtype)
        new = state.position + step_size * state.logdensity_grad + jnp.sqrt(2.0 * step_size) * noise
        value, grad = jax.value_and_grad(target)(new)
        one = jnp.ones((), jnp.float32)
        return samplers.SamplerState(new, value, grad), samplers.SamplerInfo(one, jnp.ones((), bool), samplers.global_norm(grad))

    return samplers.Sampler(init, step)


def badly_scaled_gaussian(d=50, cond=100.0, seed=0):
    """A dense covariance (random rotation) with eigenvalues log-spaced over [1/cond, 1]."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    eig = np.geomspace(1.0 / cond, 1.0, d)
    cov = (q * eig) @ q.T
    mean = rng.uniform(-1, 1, d)
    return mean, cov, eig


def whitened_check(x, mean, cov):
    """check_mean_cov of L^{-1}(x - mean) against N(0, I): the full dense covariance, every entry."""
    chol = np.linalg.cholesky(cov)
    z = np.linalg.solve(chol, (np.asarray(x, np.float64) - mean).T).T
    check_mean_cov(z, np.zeros(len(mean)), np.eye(len(mean)))


STEPS_50D, TAU_50D, CHAINS_50D = 200, 0.004, 2000  # tau * (largest precision 100) = 0.4


def _run_50d(kernel):
    mean, cov, _ = badly_scaled_gaussian()
    init = jax.random.multivariate_normal(jax.random.key(20), jnp.asarray(mean, jnp.float32), jnp.asarray(cov, jnp.float32), (CHAINS_50D,))
    x, acc = run_chains(kernel, gaussian_logdensity(mean, cov), init, jax.random.key(21), STEPS_50D, TAU_50D)
    return x, acc, mean, cov


def test_dense_badly_scaled_gaussian_50d_condition_100():
    mean, cov, eig = badly_scaled_gaussian()
    assert eig.max() / eig.min() >= 100 and np.abs(cov - np.diag(np.diag(cov))).max() > 0.1  # dense, badly scaled
    x, acc, mean, cov = _run_50d(samplers.mala)
    assert 0.3 < float(acc.mean()) < 0.95
    whitened_check(x, mean, cov)
    # the covariance itself, entry by entry, in the original coordinates too
    check_mean_cov(x, mean, cov)


def test_unadjusted_mala_fails_the_badly_scaled_gaussian():
    # ULA's stationary variance along an eigen-direction of precision p is 1 / (p (1 - tau p / 2)):
    # 1.25x the target's in the stiffest one at tau p = 0.4, about 8 standard errors at 2,000 chains
    x, _, mean, cov = _run_50d(ula)
    with pytest.raises(AssertionError, match="covariance off"):
        whitened_check(x, mean, cov)


BANANA_B, BANANA_SD = 1.0, 0.5


def banana_logdensity(x):
    """x0 ~ N(0, 1), x1 | x0 ~ N(b (x0^2 - 1), sd^2): curvature grows as 16 x0^2 in the tails."""
    return -0.5 * x[0] ** 2 - 0.5 * ((x[1] - BANANA_B * (x[0] ** 2 - 1.0)) / BANANA_SD) ** 2


def banana_unwarp(x):
    """(x0, (x1 - b (x0^2 - 1)) / sd): exactly N(0, I) under the target."""
    x = np.asarray(x, np.float64)
    return np.stack([x[:, 0], (x[:, 1] - BANANA_B * (x[:, 0] ** 2 - 1.0)) / BANANA_SD], axis=1)


def _run_banana(kernel, step=0.05, steps=300):
    k0, k1 = jax.random.split(jax.random.key(22))
    x0 = jax.random.normal(k0, (CHAINS,))
    x1 = BANANA_B * (x0**2 - 1.0) + BANANA_SD * jax.random.normal(k1, (CHAINS,))
    x, acc = run_chains(kernel, banana_logdensity, jnp.stack([x0, x1], 1), jax.random.key(23), steps, step)
    return banana_unwarp(x), acc


def check_banana(u):
    check_mean_cov(u, np.zeros(2), np.eye(2))
    for i in range(2):
        p = stats.kstest(u[:, i], "norm").pvalue
        assert p > 1e-4, f"banana coordinate {i}: KS p = {p:.2e}"


@pytest.mark.parametrize("kernel,step", [(samplers.mala, 0.05), (samplers.rmh, 0.05)])
def test_banana(kernel, step):
    u, acc = _run_banana(kernel, step)
    assert 0.3 < float(acc.mean()) < 0.99
    check_banana(u)


def test_unadjusted_mala_fails_the_banana():
    u, _ = _run_banana(ula)
    with pytest.raises(AssertionError):
        check_banana(u)


def nan_gradient_logdensity(x):
    """A standard normal whose value is finite everywhere but whose gradient is NaN for x0 < -1 (the
    unselected ``where`` branch takes a square root of a negative number)."""
    safe = jnp.where(x[0] < -1.0, 0.0, 0.0 * jnp.sqrt(x[0] + 1.0))
    return -0.5 * jnp.sum(x**2) + safe


def test_finite_logdensity_with_nan_gradient_keeps_mala_exact():
    probe = jnp.array([-2.0, 0.3])
    assert np.isfinite(float(nan_gradient_logdensity(probe)))
    assert np.isnan(np.asarray(jax.grad(nan_gradient_logdensity)(probe))).any()  # the premise: a NaN gradient
    init = jax.random.normal(jax.random.key(24), (CHAINS, 2)) * 2.0
    x, acc = run_chains(samplers.mala, nan_gradient_logdensity, init, jax.random.key(25), 200, 0.3)
    x = np.asarray(x, np.float64)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(np.asarray(acc)))
    # the repaired (zero) drift is used both ways in the correction: still exactly N(0, I), also where x0 < -1
    check_mean_cov(x, np.zeros(2), np.eye(2))
    assert stats.kstest(x[:, 0], "norm").pvalue > 1e-4
    left = float(np.mean(x[:, 0] < -1.0))
    p = stats.norm.cdf(-1.0)
    assert abs(left - p) < Z * np.sqrt(p * (1 - p) / CHAINS)


def blackjax_mala(logdensity_fn, step_size, grad_clip=None):
    """The reference: blackjax's own MALA kernel on the sanitised log-density."""
    import blackjax

    target = samplers.sanitize(logdensity_fn, grad_clip)
    kernel = blackjax.mala.build_kernel()

    def init(position):
        value, grad = jax.value_and_grad(target)(position)
        return samplers.SamplerState(position, value, grad)

    def step(key, state):
        new, info = kernel(key, blackjax.mcmc.mala.MALAState(*state), target, step_size)
        return samplers.SamplerState(*new), samplers.SamplerInfo(
            info.acceptance_rate, info.is_accepted, samplers.global_norm(state.logdensity_grad)
        )

    return samplers.Sampler(init, step)


@pytest.mark.parametrize(
    "make,reference",
    [
        (lambda ld: samplers.langevin(ld, 0.2, 1.0, noise=jnp.asarray(True)), blackjax_mala),
        (lambda ld: samplers.mala(ld, 0.2, 1.0), blackjax_mala),
        (lambda ld: samplers.langevin(ld, 0.2, 1.0, noise=jnp.asarray(False)), samplers.gradient_step),
    ],
    ids=["langevin-noise", "mala", "langevin-no-noise"],
)
def test_langevin_and_mala_equal_blackjax_mala_and_the_gradient_step(make, reference):
    """The engine's one kernel with a traced noise flag, and ``mala``, take exactly blackjax MALA's /
    the gradient step's steps."""

    def ld(p):  # a pytree position, a NaN region (x > 1.5) and clipping in play
        x = p["x"]
        base = -0.5 * jnp.sum((x - 0.3) ** 2) - jnp.sum(p["b"] ** 4)
        return jnp.where(x[0] > 1.5, jnp.nan, base)

    init = {"x": jax.random.normal(jax.random.key(20), (64, 2)), "b": jax.random.normal(jax.random.key(21), (64, 3))}
    keys = jax.random.split(jax.random.key(22), 64)

    def chains(make):
        def chain(x0, k):
            sampler = make(ld)
            state = sampler.init(x0)
            state, info = jax.lax.scan(lambda s, kk: sampler.step(kk, s), state, jax.random.split(k, 30))
            return state.position, state.logdensity, info.acceptance_rate, info.is_accepted

        return jax.jit(jax.vmap(chain, in_axes=(0, 0)))(init, keys)

    got = chains(make)
    want = chains(lambda ld: reference(ld, 0.2, 1.0))
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(np.asarray(g, np.float64), np.asarray(w, np.float64), rtol=1e-5, atol=1e-6)
    assert 0.05 < float(np.mean(np.asarray(got[3]))) <= 1.0  # steps were taken (and, with noise, some refused)


def test_pcn_targets_a_gaussian_prior_times_gaussian_likelihood():
    """pCN leaves ``N(0, I) x N(m; x, diag(s^2))`` invariant: the chains' final positions have the
    posterior's mean ``m / (s^2 + 1)`` and variance ``s^2 / (s^2 + 1)`` (5 standard errors)."""
    s2 = jnp.asarray([0.25, 1.0, 4.0])
    m = jnp.asarray([1.0, -0.5, 2.0])

    def logdensity(x):  # the full log-density: prior and likelihood
        return -0.5 * jnp.sum(x * x) - 0.5 * jnp.sum((x - m) ** 2 / s2)

    init = 3.0 * jax.random.normal(jax.random.key(30), (CHAINS, 3))  # over-dispersed start
    x, acc = run_chains(samplers.pcn, logdensity, init, jax.random.key(31), 150, 0.6)
    check_mean_cov(x, np.asarray(m / (s2 + 1.0)), np.diag(np.asarray(s2 / (s2 + 1.0))))
    assert 0.1 < float(np.mean(acc)) < 0.95  # it moved, and it refused some moves


def test_pcn_acceptance_does_not_fall_with_the_dimension():
    """A likelihood on the first coordinate only: pCN's acceptance is the same in 2 and in 400
    dimensions (the proposal is exact for the prior), while RMH's falls."""

    def logdensity(x):
        return -0.5 * jnp.sum(x * x) - 0.5 * (x[0] - 1.0) ** 2 / 0.1

    rates = {}
    for d in (2, 400):
        init = jax.random.normal(jax.random.key(32), (500, d))
        _, acc = run_chains(samplers.pcn, logdensity, init, jax.random.key(33), 40, 0.5)
        _, acc_rmh = run_chains(samplers.rmh, logdensity, init, jax.random.key(33), 40, 0.125)
        rates[d] = (float(np.mean(acc)), float(np.mean(acc_rmh)))
    (pcn_2, rmh_2), (pcn_400, rmh_400) = rates[2], rates[400]
    assert abs(pcn_400 - pcn_2) < 0.05, rates  # each a mean of 20 000 rates: standard error < 0.004
    assert rmh_400 < 0.5 * rmh_2, rates


def test_metropolis_step_rejects_a_non_finite_proposal_and_keeps_the_callers_data():
    """``metropolis_step`` moves the caller's per-chain data with the position and never accepts a
    proposal whose log-density is not finite."""

    def at(x):  # -inf (an invalid region) for x > 0; the aux is the position's sign
        ld = jnp.where(x[0] > 0, -jnp.inf, -0.5 * jnp.sum(x * x))
        return samplers.SamplerState(x, ld, -x), jnp.sign(x[0])

    for kernel in samplers.MOVES:
        step = samplers.metropolis_step(kernel, at, 0.5)

        def chain(x0, key, step=step):
            state, aux = at(x0)

            def body(carry, k):
                st, a = carry
                st, a, info = step(k, st, a)
                return (st, a), info.is_accepted

            (state, aux), accepted = jax.lax.scan(body, (state, aux), jax.random.split(key, 30))
            return state.position, aux, accepted

        init = -jnp.abs(jax.random.normal(jax.random.key(34), (200, 2)))
        x, aux, accepted = jax.jit(jax.vmap(chain))(init, jax.random.split(jax.random.key(35), 200))
        assert np.all(np.asarray(x[:, 0]) <= 0), kernel
        assert np.array_equal(np.asarray(aux), np.sign(np.asarray(x[:, 0]))), kernel
        assert 0.05 < float(np.mean(accepted)) < 0.95, kernel


# --- the diagonal preconditioner ------------------------------------------------------------------

SCALED_SD = {"x": np.array([1e-2, 1e2]), "b": np.array([1e-3, 1.0, 1e1])}  # a diagonal Gaussian, spreads 1e-3 .. 1e2


def scaled_gaussian(p):
    return sum(-0.5 * jnp.sum(((p[k] - 0.5 * SCALED_SD[k]) / SCALED_SD[k]) ** 2) for k in SCALED_SD)


@pytest.mark.parametrize(
    "make,reference",
    [
        (lambda ld, c: samplers.langevin(ld, 0.2, noise=jnp.asarray(True), scale=c), blackjax_mala),
        (lambda ld, c: samplers.mala(ld, 0.2, scale=c), blackjax_mala),
        (lambda ld, c: samplers.langevin(ld, 0.2, noise=jnp.asarray(False), scale=c), samplers.gradient_step),
        (lambda ld, c: samplers.gradient_step(ld, 0.2, scale=c), samplers.gradient_step),
    ],
    ids=["langevin-noise", "mala", "langevin-no-noise", "gradient-step"],
)
def test_preconditioned_kernels_are_blackjax_mala_in_the_scaled_coordinates(make, reference):
    """With scales ``c``, MALA on ``p(x)`` (``x' = x + tau c^2 g + sqrt(2 tau) c xi`` and its correction)
    takes exactly the steps blackjax's MALA takes on ``p(c z)`` in ``z = x / c`` (same keys: the same
    accept decisions, positions equal to float rounding); the gradient step likewise."""
    c = samplers.unit_volume_scales(SCALED_SD)
    assert c is not None and np.prod(np.concatenate([c["x"], c["b"]]).astype(np.float64)) == pytest.approx(1.0, rel=1e-5)

    def in_z(z):
        return scaled_gaussian({k: z[k] * c[k] for k in z})

    x0 = {
        k: jnp.asarray(SCALED_SD[k], jnp.float32) * jax.random.normal(jax.random.key(40 + i), (64, len(SCALED_SD[k]))) * 3.0
        for i, k in enumerate(SCALED_SD)
    }
    z0 = {k: x0[k] / c[k] for k in x0}
    keys = jax.random.split(jax.random.key(41), 64)

    def chains(sampler, init):
        def chain(p0, k):
            state = sampler.init(p0)
            state, info = jax.lax.scan(lambda s, kk: sampler.step(kk, s), state, jax.random.split(k, 30))
            return state.position, info.is_accepted

        return jax.jit(jax.vmap(chain))(init, keys)

    (x, acc_x), (z, acc_z) = chains(make(scaled_gaussian, c), x0), chains(reference(in_z, 0.2), z0)
    assert np.array_equal(np.asarray(acc_x), np.asarray(acc_z))
    for k in x:
        np.testing.assert_allclose(np.asarray(x[k], np.float64) / c[k], np.asarray(z[k], np.float64), rtol=2e-4, atol=2e-4)
    assert 0.05 < float(np.mean(np.asarray(acc_x))) <= 1.0


def test_preconditioned_mala_log_ratio_is_the_exact_metropolis_hastings_ratio():
    """One move's log ratio ``log p(x') q(x | x') - log p(x) q(x' | x)`` with ``q(. | x) = N(x + tau C g(x),
    2 tau C)``, ``C = diag(c^2)``, computed in float64 from scipy's densities (normalising constants
    included: they cancel only because ``C`` is the same both ways)."""
    mean, sd = np.array([0.3, -2.0, 40.0]), np.array([0.05, 1.0, 30.0])
    c = np.array([0.1, 1.0, 10.0])
    tau = 0.3

    def ld(x):
        return -0.5 * jnp.sum(((x - mean) / sd) ** 2) - 0.1 * jnp.sum(x**4 / sd**4)  # not Gaussian: a curved drift

    def state(x):
        value, grad = jax.value_and_grad(ld)(jnp.asarray(x, jnp.float32))
        return samplers.SamplerState(jnp.asarray(x, jnp.float32), value, grad)

    def exact(x, y):
        def grad(u):
            return -(u - mean) / sd**2 - 0.4 * u**3 / sd**4

        def logp(u):
            return -0.5 * np.sum(((u - mean) / sd) ** 2) - 0.1 * np.sum(u**4 / sd**4)

        cov = np.diag(2 * tau * c**2)
        forward = stats.multivariate_normal(x + tau * c**2 * grad(x), cov).logpdf(y)
        backward = stats.multivariate_normal(y + tau * c**2 * grad(y), cov).logpdf(x)
        return logp(y) + backward - logp(x) - forward

    rng = np.random.default_rng(0)
    for _ in range(5):
        x = mean + sd * rng.normal(size=3)
        y = x + 0.3 * sd * rng.normal(size=3)
        x, y = x.astype(np.float32).astype(np.float64), y.astype(np.float32).astype(np.float64)
        got = float(samplers._mala_log_ratio(state(x), state(y), tau, jnp.asarray(c, jnp.float32)))
        assert got == pytest.approx(exact(x, y), rel=1e-4, abs=1e-3)
        # without the scale it is a different ratio (the check can tell them apart)
        assert abs(float(samplers._mala_log_ratio(state(x), state(y), tau)) - exact(x, y)) > 1e-2


@pytest.mark.parametrize("kernel,steps,step", [(samplers.mala, 200, 0.3), (samplers.rmh, 500, 0.3)])
def test_preconditioned_kernels_target_a_diagonal_gaussian_with_spreads_1e4_apart(kernel, steps, step):
    """With the target's spreads as scales both kernels sample ``N(m, diag(sd^2))``, ``sd`` = 1e-2 .. 1e2,
    at one tau (mean and covariance within 5 standard errors)."""
    sd = np.array([1e-2, 1.0, 1e2])
    mean = 0.7 * sd
    c = samplers.unit_volume_scales(sd)
    init = jnp.asarray(sd, jnp.float32) * jax.random.normal(jax.random.key(42), (CHAINS, 3)) * 3.0
    x, acc = run_chains(kernel, gaussian_logdensity(mean, np.diag(sd**2)), init, jax.random.key(43), steps, step, scale=c)
    assert 0.2 < float(acc.mean()) < 1.0
    check_mean_cov(np.asarray(x, np.float64) / sd, mean / sd, np.eye(3))


def test_unit_volume_scales():
    c = samplers.unit_volume_scales({"a": np.array([1e-2, 1.0]), "b": np.array([[1e2]])})
    assert c["a"].dtype == np.float32 and c["b"].shape == (1, 1)
    np.testing.assert_allclose(np.concatenate([c["a"], c["b"].ravel()]), [1e-2, 1.0, 1e2], rtol=1e-6)  # geometric mean 1 already
    np.testing.assert_allclose(samplers.unit_volume_scales(np.array([2.0, 8.0])), [0.5, 2.0], rtol=1e-6)
    assert samplers.unit_volume_scales({"a": np.full(3, 0.3), "b": np.array(0.3)}) is None  # all equal: the identity
    for bad in (np.array([1.0, 0.0]), np.array([1.0, np.inf]), np.array([-1.0, 1.0])):
        with pytest.raises(ValueError, match="finite and > 0"):
            samplers.unit_volume_scales(bad)
    with pytest.raises(ValueError, match="pcn"):
        samplers.metropolis_step("pcn", lambda p: (None, None), 0.1, scale=np.ones(2))
