"""Formation control: sizes, priors, the closed-form cost of a still formation, gradients, the recording."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust.errors import ConfigError
from mjx_robust.recording import entity_paths
from mjx_robust.systems.formation.model import wind_force


@pytest.mark.parametrize("name,dims", [("formation-5", (30, 1228)), ("formation-10", (100, 1263))])
def test_sizes_and_paper_run_configuration(name, dims):
    sc = mr.scenarios.load(name)
    assert sc.problem.dims() == dims
    cfg = sc.config
    assert (cfg.n_designs, cfg.n_failures, cfg.rounds, cfg.substeps, cfg.quench_rounds) == (5, 5, 50, 5, 5)
    assert cfg.step_size_design == cfg.step_size_failure == 1e-3
    assert cfg.tempering == 5.0 and cfg.grad_clip == 10.0
    env = sc.params
    assert (env.steps, env.dt, env.radius, env.max_wind_force) == (600, 0.05, 0.5, 0.5)
    # the wind network is 2 -> 32 -> 32 -> 2 with biases: 1218 numbers, plus one per link
    assert dims[1] == 1218 + env.n * (env.n - 1) // 2


def test_link_prior_fails_two_percent_of_links_and_wind_saturates_at_half_a_newton():
    sc = mr.scenarios.load("formation-10")
    env = sc.params
    ys = jax.jit(lambda k: mr.priors.sample_n(sc.problem.failure_prior, k, 2000))(jax.random.key(0))
    links = np.asarray(ys["links"]).ravel()  # 2000 x 45 = 90000 links
    p = np.mean(links < 0)
    se = np.sqrt(0.02 * 0.98 / links.size)
    assert abs(p - 0.02) < 5 * se, (p, se)  # 5 standard errors
    # every wind force component is within the 0.5 N saturation, and strong winds do reach it
    pts = jax.random.uniform(jax.random.key(1), (64, 2), minval=-1.5, maxval=1.5)
    force = jax.jit(jax.vmap(lambda w: wind_force(w, pts, env.max_wind_force)))
    assert float(jnp.max(jnp.abs(force(jax.tree.map(lambda a: a[:200], ys["wind"]))))) <= 0.5
    big = jax.tree.map(lambda a: 50.0 * a[:1], ys["wind"])
    assert float(jnp.max(jnp.abs(force(big)))) > 0.49


def _still_formation(sc, env, *, strength_param=10.0):
    x = jnp.repeat(jnp.asarray(env.start())[:, None], env.n_free, axis=1)  # every control point at the start
    y = sc.problem.failure_prior.sample(jax.random.key(2))
    y = {"wind": y["wind"], "links": jnp.full_like(y["links"], strength_param)}
    return x, y


def test_a_still_formation_in_calm_air_gives_the_closed_form_cost():
    # no wind, drones told to stay at their starts (a column 0.5 m = R apart), links at full strength:
    # neighbours have a = sigmoid(0) = 1/2, others ~sigmoid(-15); lambda_2 of a path of 5 with weight 1/2
    # is (1/2) 2 (1 - cos(pi/5)); J = 10 |COM_0 - goal| + 1/(lambda_2 + 0.01) + log(T')/b (T' equal instants)
    sc = mr.scenarios.load("formation-5", max_wind_force=0.0)
    env = sc.params
    x, y = _still_formation(sc, env)
    rollout = jax.jit(env.rollout)
    r = rollout(x, y)
    np.testing.assert_allclose(np.asarray(r.positions[-1]), env.start(), atol=1e-6)
    lam = 0.5 * 2 * (1 - np.cos(np.pi / 5))
    np.testing.assert_allclose(np.asarray(r.connectivity), lam, rtol=1e-3)
    com = np.linalg.norm(env.start().mean(0) - env.goal())
    n_instants = len(env.connectivity_steps())
    expected = 10 * com + 1 / (lam + 0.01) + np.log(n_instants) / env.max_sharpness
    assert float(r.cost) == pytest.approx(expected, rel=1e-3)
    # a failed link (y < 0) between drones 2 and 3 cuts the path: lambda_2 collapses, J >= the failure level
    i, j = np.triu_indices(5, k=1)
    cut = int(np.nonzero((i == 2) & (j == 3))[0][0])
    y_cut = {"wind": y["wind"], "links": y["links"].at[cut].set(-3.0)}
    r_cut = rollout(x, y_cut)
    assert float(np.max(r_cut.connectivity)) < 0.01
    assert float(r_cut.cost) >= sc.problem.failure_level


def test_gradients_match_central_differences():
    """Directional derivatives along random directions, float64, a 4 s flight (80 steps), hard max: rtol 1e-5."""
    with jax.enable_x64(True):
        sc = mr.scenarios.load("formation-5", duration=4.0, max_sharpness=0.0, connectivity_every=1)
        cost = jax.jit(sc.problem.cost)
        grad = jax.jit(jax.grad(sc.problem.cost, argnums=(0, 1)))
        as64 = lambda t: jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), t)  # noqa: E731
        x = as64(sc.problem.design_prior.sample(jax.random.key(3)))
        y = as64(sc.problem.failure_prior.sample(jax.random.key(4)))
        gx, gy = grad(x, y)
        rng = np.random.default_rng(1)
        h = 1e-6
        for _ in range(3):
            vx = rng.normal(size=x.shape)
            vy = jax.tree.map(lambda a: rng.normal(size=a.shape), y)
            fd_x = (float(cost(x + h * vx, y)) - float(cost(x - h * vx, y))) / (2 * h)
            plus = jax.tree.map(lambda a, v: a + h * v, y, vy)
            minus = jax.tree.map(lambda a, v: a - h * v, y, vy)
            fd_y = (float(cost(x, plus)) - float(cost(x, minus))) / (2 * h)
            dot_y = sum(float(jnp.vdot(g, v)) for g, v in zip(jax.tree.leaves(gy), jax.tree.leaves(vy)))
            assert float(jnp.vdot(gx, vx)) == pytest.approx(fd_x, rel=1e-5, abs=1e-7)
            assert dot_y == pytest.approx(fd_y, rel=1e-5, abs=1e-7)


def test_cost_gradient_is_finite_when_the_laplacian_spectrum_repeats():
    # all 5 drones start at one point (a box of zero height) and fly the same path with equal links:
    # a complete graph with equal weights at every instant, lambda_2 = ... = lambda_5
    sc = mr.scenarios.load("formation-5", duration=1.0, max_wind_force=0.0)
    env = dataclasses.replace(sc.params, height=1.0 + 1e-9)
    assert np.ptp(env.start()[:, 1]) < 1e-6
    x = jnp.zeros((5, env.n_free, 2))
    y = sc.problem.failure_prior.sample(jax.random.key(5))
    y = {"wind": y["wind"], "links": jnp.full_like(y["links"], 2.0)}
    r = jax.jit(env.rollout)(x, y)
    assert float(r.connectivity.min()) > 4.0  # ~ 5 sigmoid(8) sigmoid(5): connected and repeated
    gx, gy = jax.jit(jax.grad(env.cost, argnums=(0, 1)))(x, y)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves((gx, gy)))
    assert float(jnp.linalg.norm(gy["links"])) > 0


def test_bad_parameters_raise_config_errors():
    with pytest.raises(ConfigError, match="at least 2 drones"):
        mr.scenarios.load("formation-5", n=1)
    with pytest.raises(ConfigError, match="link_failure_prob"):
        mr.scenarios.load("formation-5", link_failure_prob=0.7)
    with pytest.raises(ConfigError, match="connectivity_every"):
        mr.scenarios.load("formation-5", connectivity_every=0)


def test_recorder_draws_graph_wind_and_paths_before_and_after(tmp_path):
    # the recorder on its own (the engine's smoke run is covered by the scenario contract test)
    from mjx_robust.recording import recording
    from mjx_robust.scenarios import Artifacts

    spec = mr.scenarios.spec("formation-5")
    sc = mr.scenarios.load("formation-5", **spec.smoke)
    xs = mr.priors.sample_n(sc.problem.design_prior, jax.random.key(6), 2)
    ys = mr.priors.sample_n(sc.problem.failure_prior, jax.random.key(7), 3)
    art = Artifacts(initial_design=xs[0], before_failures=ys, design=xs[1], failures=ys, history={})
    with recording(tmp_path / "failures.rrd"):
        sc.record(art)
    paths = set(entity_paths(tmp_path / "failures.rrd"))
    for stage in ("before", "after"):
        for entity in ("goal", "planned", "wind", "graph/edges", "graph/drones", "lambda_2"):
            assert f"/{stage}/{entity}" in paths, (stage, entity, sorted(paths))
        assert {f"/{stage}/paths/failure_{k:02d}" for k in range(3)} <= paths
