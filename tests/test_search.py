"""Search-evasion: sizes, the physics that could fail, the cost's meaning and gradient, the recording."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust import cli
from mjx_robust.errors import ConfigError
from mjx_robust.recording import entity_paths


@pytest.mark.parametrize("name,dims", [("search-6v10", (60, 100)), ("search-12v20", (120, 200)), ("search-3v5", (30, 50))])
def test_sizes_and_paper_run_configuration(name, dims):
    sc = mr.scenarios.load(name)
    assert sc.problem.dims() == dims
    cfg = sc.config
    assert (cfg.n_designs, cfg.n_failures, cfg.rounds, cfg.substeps, cfg.quench_rounds) == (10, 10, 100, 10, 25)
    assert cfg.step_size_design == cfg.step_size_failure == 1e-2
    assert cfg.tempering == 5.0 and cfg.grad_clip == 10.0
    assert sc.problem.failure_fn is not None and sc.problem.has_aux  # the paper's "any hider escapes"
    env = sc.params
    arena = {"search-6v10": (6.4, 4.0), "search-12v20": (12.8, 4.0), "search-3v5": (3.2, 2.0)}[name]
    assert (env.width, env.height, env.steps, env.max_speed) == (*arena, 1000, 0.2)
    assert env.sensing_range == (0.25 if name == "search-3v5" else 0.5)


def test_speed_cap_holds_on_every_step_of_a_full_game():
    sc = mr.scenarios.load("search-6v10")
    env = sc.params
    x = sc.problem.design_prior.sample(jax.random.key(0))
    y = sc.problem.failure_prior.sample(jax.random.key(1))
    r = jax.jit(env.rollout)(x, y)
    for path, start in ((r.seekers, env.seeker_start()), (r.hiders, env.hider_start())):
        path = np.concatenate([start[None], np.asarray(path)], axis=0)
        speed = np.linalg.norm(np.diff(path, axis=0), axis=-1) / env.dt
        assert speed.shape == (1000, path.shape[1])
        assert speed.max() <= env.max_speed * (1 + 1e-5), speed.max()
        assert speed.max() > 0.99 * env.max_speed  # the cap is reached, so the check is not vacuous


def test_cost_is_the_sum_of_smooth_closest_approaches_minus_the_range():
    sc = mr.scenarios.load("search-6v10")
    env = sc.params
    x = sc.problem.design_prior.sample(jax.random.key(2))
    y = sc.problem.failure_prior.sample(jax.random.key(3))
    r = jax.jit(env.rollout)(x, y)
    d = np.linalg.norm(np.asarray(r.hiders)[:, :, None] - np.asarray(r.seekers)[:, None], axis=-1)  # (T, hide, seek)
    closest = d.min(axis=(0, 2))
    slack = np.log(env.steps * env.n_seek) / env.sharpness  # the softmin lies within this below the min
    margins = np.asarray(r.margins)
    assert np.all(margins <= closest - env.sensing_range + 1e-4)
    assert np.all(margins >= closest - env.sensing_range - slack - 1e-4)
    cost, outputs = sc.problem.cost(x, y)
    assert float(cost) == pytest.approx(margins.sum(), rel=1e-5, abs=1e-5)
    np.testing.assert_allclose(np.asarray(outputs["closest"]), closest, rtol=1e-5, atol=1e-6)  # the exact minimum


def test_robots_that_stay_at_their_starts_give_the_closed_form_cost():
    # every control point at the robot's start: nobody moves, so each distance is constant over
    # the T steps and J = sum_i [-(1/b) log(T sum_j exp(-b d_ij)) - r]
    sc = mr.scenarios.load("search-3v5", duration=10.0)
    env = sc.params
    s0, h0 = env.seeker_start(), env.hider_start()
    x = jnp.repeat(jnp.asarray(s0)[:, None], env.n_control, axis=1)
    y = jnp.repeat(jnp.asarray(h0)[:, None], env.n_control, axis=1)
    d = np.linalg.norm(h0[:, None] - s0[None], axis=-1).astype(np.float64)
    b = env.sharpness
    expected = np.sum(
        -(np.log(env.steps) + np.log(np.sum(np.exp(-b * (d - d.min(1, keepdims=True))), axis=1)) - b * d.min(1)) / b - env.sensing_range
    )
    assert float(jax.jit(sc.problem.value)(x, y)) == pytest.approx(expected, rel=1e-5)
    assert expected > 0  # 2.8 m apart with r = 0.25: every hider escapes, so J >= 0 is a failure


def test_failure_is_exactly_one_hider_escaping_in_a_hand_built_game():
    """Seekers stay at their starts; four hiders drive onto seeker 0 and one stays home, 2.8 m away.

    Exactly one hider escapes, so the game is a failure, although J (the sum of margins) has four
    hiders found; sending the fifth hider to a seeker as well makes it no failure."""
    sc = mr.scenarios.load("search-3v5", duration=30.0)  # 0.2 m/s covers the 2.8 m in 14 s
    env, problem = sc.params, sc.problem
    s0, h0 = env.seeker_start(), env.hider_start()
    x = jnp.repeat(jnp.asarray(s0)[:, None], env.n_control, axis=1)
    targets = np.repeat(s0[:1], env.n_hide, axis=0)
    targets[2] = h0[2]  # hider 2 stays where it starts
    y = jnp.repeat(jnp.asarray(targets)[:, None], env.n_control, axis=1)
    cost, outputs = jax.jit(problem.cost)(x, y)
    closest = np.asarray(outputs["closest"])
    escaped = closest > env.sensing_range
    assert escaped.tolist() == [False, False, True, False, False]
    assert closest[2] == pytest.approx(np.linalg.norm(h0[2] - s0, axis=-1).min(), rel=1e-5)  # nobody moved towards it
    assert np.all(closest[~escaped] < 0.01)  # the others reached seeker 0
    assert float(problem.margin(cost, outputs)) == pytest.approx(closest[2] - env.sensing_range, rel=1e-5)
    assert bool(jax.jit(problem.evaluate)(x, y)[1])
    # all five hiders driven onto seeker 0: every one is found, no failure
    y_all = jnp.repeat(jnp.asarray(np.repeat(s0[:1], env.n_hide, axis=0))[:, None], env.n_control, axis=1)
    cost_all, failed_all = jax.jit(problem.evaluate)(x, y_all)
    assert not bool(failed_all)
    # the older "on average" failure (J >= 0) calls the one-escapee game a failure only because
    # hider 2's 2.65 m outweighs the others' -0.25 m each; failure=sum is still there
    legacy = mr.scenarios.load("search-3v5", duration=30.0, failure="sum").problem
    assert bool(legacy.evaluate(x, y)[1]) == (float(cost) >= 0)
    with pytest.raises(ConfigError, match="failure"):
        mr.scenarios.load("search-3v5", failure="all")


def test_gradients_match_central_differences():
    """Directional derivatives along random directions, float64, a 20 s game (200 steps): rtol 1e-5."""
    with jax.enable_x64(True):
        sc = mr.scenarios.load("search-6v10", duration=20.0)
        cost = jax.jit(sc.problem.value)
        grad = jax.jit(jax.grad(sc.problem.value, argnums=(0, 1)))
        x = jnp.asarray(sc.problem.design_prior.sample(jax.random.key(4)), jnp.float64)
        y = jnp.asarray(sc.problem.failure_prior.sample(jax.random.key(5)), jnp.float64)
        gx, gy = grad(x, y)
        rng = np.random.default_rng(0)
        h = 1e-6
        for _ in range(3):
            vx = rng.normal(size=x.shape)
            vy = rng.normal(size=y.shape)
            fd_x = (float(cost(x + h * vx, y)) - float(cost(x - h * vx, y))) / (2 * h)
            fd_y = (float(cost(x, y + h * vy)) - float(cost(x, y - h * vy))) / (2 * h)
            assert float(jnp.vdot(gx, vx)) == pytest.approx(fd_x, rel=1e-5, abs=1e-7)
            assert float(jnp.vdot(gy, vy)) == pytest.approx(fd_y, rel=1e-5, abs=1e-7)
        assert float(jnp.linalg.norm(gx)) > 0 and float(jnp.linalg.norm(gy)) > 0


def test_bad_parameters_raise_config_errors():
    with pytest.raises(ConfigError, match="width"):
        mr.scenarios.load("search-6v10", width=-1.0)
    with pytest.raises(ConfigError, match="gain\\*dt"):
        mr.scenarios.load("search-6v10", gain=20.0)
    with pytest.raises(ConfigError, match="unknown key"):
        mr.scenarios.load("search-6v10", n_seekers=3)


def test_cli_smoke_run_records_before_and_after_entities(tmp_path):
    spec = mr.scenarios.spec("search-6v10")
    out = tmp_path / "run"
    sets = [item for k, v in spec.smoke.items() for item in ("--set", f"{k}={v}")]
    assert cli.main(["run", "search-6v10", "--method", "mala", "--seed", "0", "--out", str(out), "--quiet", *sets]) == 0
    paths = set(entity_paths(out / "failures.rrd"))
    n_fail = spec.smoke["n_failures"]
    for stage in ("before", "after"):
        for entity in ("arena", "seekers/planned", "seekers/path", "sensing", "hiders/now"):
            assert f"/{stage}/{entity}" in paths, (stage, entity, sorted(paths))
        assert {f"/{stage}/hiders/failure_{k:02d}" for k in range(n_fail)} <= paths
    assert "/curves/test_cost_mean" in paths
