"""The MJX builder (mjx_robust.mjx) on its smallest scene, dm-control's cart-pole, on CPU.

Short episodes and a handful of samples; the compiled episode (and its forward-mode version)
is shared by the tests through one module-scoped system. Bad input must fail at build time
with a ProblemError naming the problem (and with one line and exit 2 at the command line).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust import mjx as mrx
from mjx_robust.errors import ProblemError
from mjx_robust.mjx import cpu
from mjx_robust.systems.suite.scenes import CartpoleScene, cartpole_system, no_energy, suite_xml

# 0.5 s = 50 steps of 10 ms, Euler steps rather than the XML's RK4 (a quarter of the program to
# compile); the push at 0.1-0.2 s; a 4 N push standard deviation, so that a weak controller lets
# the pole fall within the episode
SCENE = CartpoleScene(duration=0.5, push_start=0.1, push_duration=0.1, push_std=4.0, integrator="euler")


@pytest.fixture(scope="module")
def system():
    return cartpole_system(SCENE, 4)


@pytest.fixture(scope="module")
def samples(system):
    return cpu.sample_exogenous(system, jax.random.key(3), 8)


def _basic(**overrides):
    """build() arguments for the cart-pole with one perturbation (overridable)."""
    kw = dict(
        edit=no_energy,
        policy=lambda k, obs, t: -jnp.dot(k, obs)[None],
        design_prior=mr.priors.Normal(0.0, 1.0, (4,)),
        perturbations=[mrx.body_mass("pole_1", mr.priors.SmoothUniform(0.5, 2.0, ()))],
        cost=lambda traj: jnp.max(jnp.abs(traj.qpos[:, 1])),
        margin=lambda traj: jnp.max(jnp.abs(traj.qpos[:, 1])) - 0.5,
        steps=5,
    )
    kw.update(overrides)
    return kw


def test_problem_shapes_and_priors(system):
    problem = system.problem
    assert problem.dims() == (4, 7)
    y = problem.failure_prior.sample(jax.random.key(0))
    assert set(y) == {"pole_mass", "cart_mass", "hinge_damping", "motor", "angle0", "angvel0", "push"}
    assert system.steps == 50 and system.bound[-1].steps == (10, 20)  # the push's control steps


def test_perturbations_reach_the_model_and_the_state(system):
    y = {
        "pole_mass": 2.0,
        "cart_mass": 0.5,
        "hinge_damping": 0.4,
        "motor": 0.8,
        "angle0": 1.0,
        "angvel0": -1.0,
        "push": np.array([2.0]),
    }
    y = {k: jnp.asarray(v, jnp.float32) for k, v in y.items()}
    m = system.perturbed_model(y)
    base = system.mj_model
    pole, cart = base.body("pole_1").id, base.body("cart").id
    assert np.isclose(float(m.body_mass[pole]), 2.0 * base.body_mass[pole])
    assert np.isclose(float(m.body_mass[cart]), 0.5 * base.body_mass[cart])
    assert np.isclose(float(m.dof_damping[base.joint("hinge_1").dofadr[0]]), 0.4 * SCENE.hinge_damping_max)
    assert np.isclose(float(m.actuator_gainprm[0, 0]), 0.8 * base.actuator_gainprm[0, 0])
    qpos, qvel = system.initial_qpos_qvel(jnp, y)
    assert np.isclose(float(qpos[1]), SCENE.angle0_std) and np.isclose(float(qvel[1]), -SCENE.angvel0_std)
    f_on, f_off = system.applied_force(jnp, y, 10), system.applied_force(jnp, y, 20)
    assert np.isclose(float(f_on[pole, 0]), 2.0 * SCENE.push_std) and float(jnp.abs(f_off).sum()) == 0.0


def test_mjx_and_cpu_mujoco_agree(system, samples):
    """The same episodes on both back ends: trajectories close, and the same outcome classes."""
    lqr, weak = jnp.ones(4), jnp.full(4, 0.15)
    codes = []
    for design in (lqr, weak):
        t_mjx = cpu.mjx_trajectories(system, design, samples)
        t_cpu = cpu.cpu_trajectories(system, design, samples)
        assert t_mjx.qpos.shape == t_cpu.qpos.shape == (8, 50, 2)
        assert np.max(np.abs(t_mjx.qpos - t_cpu.qpos)) < 1e-3
        assert np.allclose(t_mjx.ctrl, t_cpu.ctrl, atol=1e-3)
        r_mjx, r_cpu = cpu.evaluate(system, t_mjx), cpu.evaluate(system, t_cpu)
        assert np.array_equal(r_mjx["code"], r_cpu["code"])
        assert np.allclose(r_mjx["cost"], r_cpu["cost"], atol=1e-3)
        codes.append(r_cpu["code"])
    # the weak gain lets more poles fall than the LQR gain (the failures mean something)
    assert np.sum(codes[1] == 1) > np.sum(codes[0] == 1)
    # the Problem's cost, batched by vmap as the engine does, is the MJX episode's
    cost, failed = jax.jit(jax.vmap(system.problem.evaluate, in_axes=(None, 0)))(weak, samples)
    assert np.allclose(np.asarray(cost), r_mjx["cost"], atol=1e-5)
    assert np.array_equal(np.asarray(failed), r_mjx["margin"] >= 0)
    table = cpu.compare(system, r_cpu, r_mjx)
    assert table["class_agreement"] == 1.0 and sum(map(sum, table["confusion_cpu_rows_mjx_cols"]["counts"])) == 8
    lo, hi = table["cpu"]["failure_rate_ci95"]
    assert lo <= table["cpu"]["failure_rate"] <= hi


def test_forward_mode_gradients_match_finite_differences(system):
    """jax.grad of the Problem's cost in the design and in the exogenous sample (forward mode inside
    a custom_vjp, batched by vmap as the engine does) against central differences."""
    problem = system.problem
    x = jnp.full(4, 0.8)
    base = {"pole_mass": 1.2, "cart_mass": 1.0, "hinge_damping": 0.5, "motor": 1.0, "angle0": 0.3, "angvel0": -0.2, "push": [0.1]}
    ys = {k: jnp.asarray(np.stack([np.asarray(v, np.float32), 0.8 * np.asarray(v, np.float32)])) for k, v in base.items()}
    value = jax.jit(jax.vmap(problem.value, in_axes=(None, 0)))
    # smooth episodes: J is the peak |theta| ratio (below the failure level, not capped) and the motor never saturates
    traj = cpu.mjx_trajectories(system, x, jax.tree.map(np.asarray, ys))
    assert np.all(np.asarray(value(x, ys)) < 1.0) and np.max(np.abs(traj.ctrl)) < 0.95
    gx, gy = jax.jit(jax.vmap(jax.grad(problem.value, argnums=(0, 1)), in_axes=(None, 0)))(x, ys)
    eps = 1e-3
    fd_x = np.stack([(value(x.at[i].add(eps), ys) - value(x.at[i].add(-eps), ys)) / (2 * eps) for i in range(4)], axis=1)
    assert np.allclose(np.asarray(gx), fd_x, rtol=0.05, atol=2e-3), (gx, fd_x)
    for k in ("pole_mass", "angle0", "push"):
        up = {**ys, k: ys[k] + eps}
        down = {**ys, k: ys[k] - eps}
        fd_y = (value(x, up) - value(x, down)) / (2 * eps)
        assert np.allclose(np.asarray(gy[k]).reshape(2, -1), np.asarray(fd_y).reshape(2, -1), rtol=0.05, atol=2e-3), (k, gy[k], fd_y)
    assert np.linalg.norm(np.asarray(gx)) > 0 and np.linalg.norm(np.asarray(gy["angle0"])) > 0


def test_validate_designs_reports_per_class_agreement(system):
    report = mrx.validate_designs(system, {"lqr": jnp.ones(4)}, 8, seed=0)
    row = report["lqr"]
    assert set(row["class_agreement_per_class"]) == {"balanced", "fell", "off_track"}
    counts = row["confusion_cpu_rows_mjx_cols"]["counts"]
    assert sum(map(sum, counts)) == 8 and report["samples"] == 8


# -- bad input ---------------------------------------------------------------------------------------


def test_unknown_names_are_named():
    path = suite_xml("cartpole")
    with pytest.raises(ProblemError, match="no body named 'pole_2'.*pole_1"):
        mrx.build(path, **_basic(perturbations=[mrx.body_mass("pole_2", mr.priors.Normal(1.0, 0.1, ()))]))
    with pytest.raises(ProblemError, match="no geom named 'wheel'"):
        mrx.build(path, **_basic(perturbations=[mrx.geom_friction("wheel", mr.priors.Normal(1.0, 0.1, ()))]))
    with pytest.raises(ProblemError, match="no actuator named 'motor'.*slide"):
        mrx.build(path, **_basic(perturbations=[mrx.actuator_gain("motor", mr.priors.Normal(1.0, 0.1, ()))]))
    with pytest.raises(ProblemError, match="no joint named 'elbow'"):
        mrx.build(path, **_basic(perturbations=[mrx.initial_qpos("elbow", mr.priors.Normal(0.0, 0.1, ()))]))


def test_fields_mjx_does_not_support_are_refused():
    path = suite_xml("cartpole")
    with pytest.raises(ProblemError, match="'flex_damping' is not part of mjx.Model"):
        mrx.build(path, **_basic(perturbations=[mrx.model_field("flex_damping", "cart", mr.priors.Normal(1.0, 0.1, ()))]))
    with pytest.raises(ProblemError, match="'geom_type' is static in mjx.Model"):
        mrx.build(path, **_basic(perturbations=[mrx.model_field("geom_type", "cart", mr.priors.Normal(1.0, 0.1, ()))]))
    with pytest.raises(ProblemError, match="samples have shape \\(3,\\).*\\(1,\\)"):
        mrx.build(path, **_basic(perturbations=[mrx.body_mass("cart", mr.priors.Normal(1.0, 0.1, (3,)))]))


def test_a_model_mjx_cannot_load_names_the_feature():
    with pytest.raises(ProblemError, match="MJX cannot load .*cartpole.xml.*ENBL_ENERGY"):
        mrx.build(suite_xml("cartpole"), **_basic(edit=None))
    with pytest.raises(ProblemError, match="MJX cannot load .*(CYLINDER|BOX).*collisions"):
        mrx.build(suite_xml("dog"), **_basic(edit=None, perturbations=[mrx.body_mass("torso", mr.priors.Normal(1.0, 0.1, ()))]))
    with pytest.raises(ProblemError, match="not found"):
        mrx.build("/nonexistent/model.xml", **_basic())


def test_a_controller_of_the_wrong_shape_is_refused():
    path = suite_xml("cartpole")
    with pytest.raises(ProblemError, match=r"one control per actuator, shape \(1,\); got \(4,\)"):
        mrx.build(path, **_basic(policy=lambda k, obs, t: -k * obs))
    with pytest.raises(ProblemError, match="must return scalars"):
        mrx.build(path, **_basic(cost=lambda traj: traj.qpos[:, 1]))
    with pytest.raises(ProblemError, match="observe\\(state\\) failed.*fields qpos, qvel, time"):
        mrx.build(path, **_basic(observe=lambda s: s.xpos[1]))


def test_bad_input_at_the_command_line_is_one_line_and_exit_2(tmp_path, capsys):
    from mjx_robust.cli import main

    plugin = tmp_path / "bad_scene.py"
    plugin.write_text(
        "import dataclasses\n"
        "import jax.numpy as jnp\n"
        "import mjx_robust as mr\n"
        "from mjx_robust import mjx as mrx\n"
        "from mjx_robust.systems.suite.scenes import no_energy, suite_xml\n"
        "@dataclasses.dataclass(frozen=True)\n"
        "class P:\n"
        "    body: str = 'pole_9'\n"
        "def make(p):\n"
        "    return mrx.build(suite_xml('cartpole'), edit=no_energy, policy=lambda k, o, t: -jnp.dot(k, o)[None],\n"
        "        design_prior=mr.priors.Normal(0.0, 1.0, (4,)), perturbations=[mrx.body_mass(p.body, mr.priors.Normal(1.0, 0.1, ()))],\n"
        "        cost=lambda tr: jnp.max(tr.qpos), margin=lambda tr: jnp.max(tr.qpos) - 1.0, steps=5).problem\n"
        "mr.scenarios.register(mr.scenarios.ScenarioSpec(name='bad-cartpole', description='d', failure='f', params=P(), make_problem=make), replace=True)\n"
    )
    code = main(["run", "bad-cartpole", "--import", str(plugin), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "no body named 'pole_9'" in err[0] and err[0].startswith("mjx-robust: error:")
    assert not (tmp_path / "run" / "summary.json").exists()


def test_the_mlp_helper_maps_into_the_control_range():
    model = mrx.load_model(suite_xml("cartpole"), edit=no_energy)
    policy, prior = mrx.mlp(model, 4, hidden=(8,))
    w = prior.sample(jax.random.key(0))
    u = policy(w, jnp.ones(4) * 10.0, 0.0)
    assert u.shape == (1,) and -1.0 <= float(u[0]) <= 1.0
    assert np.isfinite(float(prior.log_prob(w)))
    assert dataclasses.is_dataclass(SCENE)


def test_an_episode_is_drawn_with_its_bodies(system, samples, tmp_path):
    import rerun as rr

    from mjx_robust.mjx.record import log_episode
    from mjx_robust.recording import entity_paths, recording

    path = tmp_path / "episode.rrd"
    with recording(path):
        out = log_episode(rr, "after/episode_0", system, jnp.ones(4), {k: v[0] for k, v in samples.items()})
    assert out["outcome"] in system.outcomes and np.isfinite(out["cost"])
    paths = entity_paths(path)
    assert {"/after/episode_0/bodies/cart", "/after/episode_0/bodies/pole_1", "/after/episode_0/info"} <= set(paths)
