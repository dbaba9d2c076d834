"""push-franka: the MJX scene against CPU MuJoCo, its gradients, validation and recording.

Compile budget: two compiled MJX functions for the whole module (a batched forward rollout
that keeps the trajectory, and the episode's lanes of value and tangent that the cost's
gradient calls on CPU, ``scene.physics_call``), each compiled once. The episode used here lasts
2 s (200 steps of 10 ms) so that the rollout comparison covers 200 steps. The host call runs its
lanes in chunks of 8 here (the scenario's 64 would pad the chunking test's 12 rows to 128 lanes of
200-step episodes; the chunk size only sets the batch of one call).
"""

from __future__ import annotations

import os

from mjx_robust.xla_cpu import cpu_xla_flags

# XLA:CPU's fusion emitters make MJX ~1000x slower (see mjx_robust.systems.push); this only has an
# effect if no JAX computation ran in this process yet.
os.environ["XLA_FLAGS"] = cpu_xla_flags(os.environ.get("XLA_FLAGS"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco.mjx._src import collision_driver  # noqa: E402

from mjx_robust.errors import ConfigError  # noqa: E402
from mjx_robust.systems.push.cpu import CpuSettings, cpu_model, run_cpu_episode  # noqa: E402
from mjx_robust.systems.push.episode import Outcome, classify, cost_from_outcome  # noqa: E402
from mjx_robust.systems.push.scenarios import make_problem, make_push  # noqa: E402
from mjx_robust.systems.push.scene import ObjectParams  # noqa: E402
from mjx_robust.systems.push.validate import batched_episode  # noqa: E402

# a 2 s episode: descend 0.3 s, push 0.5 s, coast 1.2 s -> 200 steps; the host call's chunk: 8 lanes
PARAMS = {"t_descend": 0.3, "t_push": 0.5, "t_coast": 1.2, "physics_chunk": 8}
N_STEPS = 200
CHUNK = PARAMS["physics_chunk"]

# (z, F) plans and (h, r, m, mu, h_com) objects: a clean push, a weak push, a high hard push on a
# tall heavy high-friction object (tips), and a push above the top (misses)
CASES = np.array(
    [
        [0.05, 12.0, 0.15, 0.15, 0.5, 0.4, 0.06],
        [0.04, 3.0, 0.12, 0.2, 0.8, 0.9, 0.05],
        [0.18, 22.0, 0.2, 0.1, 1.0, 1.0, 0.17],
        [0.21, 10.0, 0.12, 0.15, 0.3, 0.5, 0.05],
    ],
    dtype=np.float32,
)


@pytest.fixture(scope="module")
def setup():
    return make_push(PARAMS)


@pytest.fixture(scope="module")
def mjx_runs(setup):
    """MJX outcomes and trajectories of CASES (one compile)."""
    fn = batched_episode(setup.episode)
    tilt, disp, traj = fn(jnp.asarray(CASES))
    return Outcome(np.asarray(tilt, np.float64), np.asarray(disp, np.float64)), np.asarray(traj, np.float64)


@pytest.fixture(scope="module")
def cpu_runs(setup):
    """The same cases on CPU MuJoCo at MJX's settings, trajectories kept."""
    out = []
    for row in CASES.astype(np.float64):
        obj = ObjectParams(*row[2:])
        model = cpu_model(setup.episode, obj, CpuSettings.like_mjx())
        out.append(run_cpu_episode(setup.episode, model, row[:2], obj, keep=True))
    return out


def test_scene_contact_pairs_are_the_two_declared_and_supported_by_mjx(setup):
    m = setup.scene.mj_model
    pairs = {(int(a), int(b)) for a, b, _ in collision_driver.geom_pairs(m)}
    sc = setup.scene
    expected = {
        tuple(sorted(p, key=lambda g: (m.geom_type[g], g))) for p in [(sc.geom_table, sc.geom_object), (sc.geom_pusher, sc.geom_object)]
    }
    assert pairs == expected
    for a, b in pairs:
        assert collision_driver.has_collision_fn(m.geom_type[a], m.geom_type[b])
    assert m.geom_type[sc.geom_object] == mujoco.mjtGeom.mjGEOM_MESH  # not a cylinder (SDF path)


def test_functional_object_model_equals_put_model_of_the_recompiled_scene(setup):
    """Scaling MJX's convex-mesh data per sample gives what put_model of a scaled, recompiled model gives."""
    from mujoco import mjx

    sc = setup.scene
    for row in ([0.15, 0.12, 0.4, 0.6, 0.05], [0.2, 0.25, 1.0, 0.1, 0.18]):
        obj = ObjectParams(*row)
        ref_mj = sc.cpu_model(obj)
        ref = mjx.put_model(ref_mj)
        got = sc.object_model(ObjectParams(*(jnp.float32(v) for v in row)))
        c_ref = ref._impl.mesh_convex[sc.mesh_object]
        c_got = got._impl.mesh_convex[sc.mesh_object]

        def rows(a):
            a = np.asarray(a, np.float64).reshape(-1, 3)
            return a[np.lexsort(np.round(a, 5).T)]

        np.testing.assert_allclose(rows(c_got.vert), rows(c_ref.vert), atol=1e-6)
        np.testing.assert_allclose(np.asarray(c_got.face), np.asarray(c_ref.face), atol=1e-6)
        np.testing.assert_allclose(np.asarray(c_got.face_normal), np.asarray(c_ref.face_normal), atol=1e-6)
        b = sc.body_object
        for field, tol in (
            ("body_mass", 1e-6),
            ("body_ipos", 1e-6),
            ("body_inertia", 1e-7),
            ("pair_friction", 1e-6),
            ("geom_rbound", 1e-6),
        ):
            np.testing.assert_allclose(np.asarray(getattr(got, field)), np.asarray(getattr(ref, field)), rtol=1e-5, atol=tol, err_msg=field)
        # contact weight of the object's body (the one contacts use); relative 1e-5
        np.testing.assert_allclose(np.asarray(got.body_invweight0)[b], np.asarray(ref.body_invweight0)[b], rtol=1e-5)


def test_mjx_matches_cpu_mujoco_after_one_step_and_200_steps(setup, mjx_runs, cpu_runs):
    """Same settings (10 ms, Newton 10/8 iterations), same controller: float32 MJX against float64 MuJoCo.

    Tolerances: after one step, every coordinate within 1e-5 (rad or m); after 200 steps (2 s,
    pushes of up to 15 cm), the arm's joints within 0.02 rad, the object's position within 1 cm
    and its tilt within 1.5 degrees (for the object that fell over: the same class, below).
    """
    _, traj = mjx_runs
    k0 = setup.scene.qpos_object
    for i, cpu in enumerate(cpu_runs):
        assert cpu.qpos.shape[0] == N_STEPS
        np.testing.assert_allclose(traj[i, 0], cpu.qpos[0], atol=1e-5, err_msg=f"case {i}, step 1")
        end_mjx, end_cpu = traj[i, -1], cpu.qpos[-1]
        if i == 2:  # the fall itself is chaotic
            continue
        np.testing.assert_allclose(end_mjx[:k0], end_cpu[:k0], atol=0.02, err_msg=f"case {i}: arm after 200 steps")
        np.testing.assert_allclose(end_mjx[k0 : k0 + 3], end_cpu[k0 : k0 + 3], atol=0.01, err_msg=f"case {i}: object position")
        tilt = [np.degrees(np.arccos(np.clip(1 - 2 * (q[k0 + 4] ** 2 + q[k0 + 5] ** 2), -1, 1))) for q in (end_mjx, end_cpu)]
        assert abs(tilt[0] - tilt[1]) < 1.5, f"case {i}: tilt {tilt}"


def test_outcomes_cover_clear_tipped_and_stuck_and_agree_across_back_ends(setup, mjx_runs, cpu_runs):
    task = setup.episode.task
    mjx_codes = classify(mjx_runs[0], task)
    cpu_codes = classify(Outcome(np.array([c.outcome.tilt for c in cpu_runs]), np.array([c.outcome.displacement for c in cpu_runs])), task)
    assert mjx_codes.tolist() == [0, 2, 1, 2]  # clear, stuck (weak), tipped, stuck (over the top)
    assert cpu_codes.tolist() == mjx_codes.tolist()


# a push whose cost is set by the displacement (moves ~6 cm: J = 2 - d / 0.05 ~ 0.7)
FD_CASE = np.array([0.05, 8.0, 0.15, 0.15, 0.5, 0.6, 0.06], np.float32)


def _logit(p):
    return float(np.log(p / (1 - p)))


def _constant_design(problem, setup, z, f):
    """Policy weights whose output is the plan (z, f) whatever the observations (only b3 nonzero)."""
    pol = setup.policy
    x = jax.tree.map(jnp.zeros_like, problem.design_prior.sample(jax.random.key(0)))
    b3 = jnp.asarray([_logit((z - pol.z_min) / (pol.z_max - pol.z_min)), _logit((f - pol.f_min) / (pol.f_max - pol.f_min))], jnp.float32)
    return {**x, "b3": b3}


@pytest.fixture(scope="module")
def cost_grads(setup):
    """Value and gradient of the cost w.r.t. the policy weights and y for 6 (x, y) pairs (one compile).

    Pair 0 is FD_CASE with a constant-plan policy; pairs 1-5 are random prior draws.
    """
    problem = make_problem(PARAMS)
    key_x, key_y = jax.random.split(jax.random.key(5))
    xs = jax.vmap(problem.design_prior.sample)(jax.random.split(key_x, 6))
    ys = jax.vmap(problem.failure_prior.sample)(jax.random.split(key_y, 6))
    x0 = _constant_design(problem, setup, float(FD_CASE[0]), float(FD_CASE[1]))
    xs = jax.tree.map(lambda a, b: a.at[0].set(b), xs, x0)
    ys = ys.at[0].set(jnp.concatenate([jnp.asarray(FD_CASE[2:]), jnp.asarray([0.15, 0.15])]))
    fn = jax.jit(jax.vmap(jax.value_and_grad(problem.cost, argnums=(0, 1))))
    values, (gx, gy) = fn(xs, ys)
    return problem, xs, ys, np.asarray(values), gx, np.asarray(gy)


def test_cost_gradients_are_finite_for_random_objects_and_policies(cost_grads):
    _, _, _, values, gx, gy = cost_grads
    assert np.all(np.isfinite(values))
    for leaf in jax.tree.leaves(gx):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert np.all(np.isfinite(gy))
    # the object's parameters and the policy's weights matter to the cost somewhere in the batch
    assert np.any(np.abs(gy[:, :5]) > 1e-6)
    assert np.any(np.abs(np.asarray(gx["w3"])) > 1e-6)


def test_host_lanes_chunking_keeps_rows_and_tangents_are_linear(setup, cost_grads):
    """The host call's chunking (``physics_chunk`` lanes, last chunk padded) returns each row's own result.

    The same 4 (plan, object) rows repeated 3 times (12 rows: a full chunk of 8 and a padded one,
    in two calls of the compiled lanes) come back in the caller's shape, and rows 8-11 (the padded
    chunk, their direction doubled) give the outcomes of rows 0-3 (a full chunk) and twice their
    tangents (forward mode is linear). Rows are compared at the same lanes of their chunks: a
    row's lane within one call can move its last float bits (rows 60-63 of one 64-lane call
    differed from rows 0-3 by 1e-5 relative). Uses the lanes the cost's gradient compiled.
    """
    ep = setup.episode
    assert ep.uses_host_call()  # CPU: the episode is one separately compiled function
    assert ep.scene.config.physics_chunk == CHUNK == 2 * len(CASES)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=CASES.shape).astype(np.float32)
    big_in = np.broadcast_to(CASES, (3, *CASES.shape))
    big_dir = np.broadcast_to(dirs, (3, *CASES.shape)).copy()
    big_dir[2] *= 2.0  # rows 8-11: the padded chunk
    v, t = ep.host_lanes(big_in, big_dir)
    assert v.shape == t.shape == (3, 4, 2)
    np.testing.assert_allclose(v[2], v[0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(t[2], 2.0 * t[0], rtol=1e-4, atol=1e-6)
    assert np.all(np.isfinite(v[1])) and np.all(np.isfinite(t[1]))
    assert np.any(np.abs(t[0]) > 1e-6)  # a tangent that is all zeros would pass the linearity check


def _theil_sen(x, y):
    i, k = np.triu_indices(len(x), 1)
    return float(np.median((y[k] - y[i]) / (x[k] - x[i])))


def test_cost_gradient_agrees_with_a_regression_slope_on_a_smooth_push(setup, cost_grads):
    """dJ/dF (through the policy's output bias) and dJ/dmu against robust slopes of J.

    The contact outcome is rough at small scales (on CPU MuJoCo in float64, J(mu) is not even
    monotonic between steps of 0.005, and single MJX episodes jump), so the reference is the
    Theil-Sen slope (median of pairwise slopes) of J at 8 points over F +- 1 N and mu +- 0.08,
    from the forward rollout. Stated tolerances: the same sign, and within 50 % of the slope for
    F; for mu, the rougher one, within a factor of 4 (measured: autodiff 1.25, Theil-Sen slope
    0.45, least-squares slopes 0.44 to 1.1 depending on the window, central differences on CPU
    MuJoCo 0.8 to 1.4 depending on the step, with 5 solver iterations; with 10, autodiff 1.29 and
    Theil-Sen 0.23 on a +-0.045 window: benchmarks/push/README.md, scripts/push_gradcheck.py).
    """
    _, xs, ys, values, gx, gy = cost_grads
    task = setup.episode.task
    fn = batched_episode(setup.episode)
    offsets_f = np.linspace(-1.0, 1.0, 8)
    offsets_mu = np.linspace(-0.08, 0.08, 8)
    pert = np.stack([FD_CASE] * 16)
    pert[:8, 1] += offsets_f
    pert[8:, 5] += offsets_mu
    j = []
    for k in range(0, 16, 4):  # the compiled batch size is 4
        tilt, disp, _ = fn(jnp.asarray(pert[k : k + 4]))
        j.append(cost_from_outcome(Outcome(np.asarray(tilt, np.float64), np.asarray(disp, np.float64)), task))
    j = np.concatenate(j)
    slope_f = _theil_sen(offsets_f, j[:8])
    slope_mu = _theil_sen(offsets_mu, j[8:])
    pol = setup.policy
    sig = (FD_CASE[1] - pol.f_min) / (pol.f_max - pol.f_min)
    ad_f = float(np.asarray(gx["b3"])[0, 1]) / ((pol.f_max - pol.f_min) * sig * (1 - sig))
    ad_mu = float(gy[0, 3])
    assert 0.5 < values[0] < 1.0  # the displacement term sets the cost
    assert slope_f < 0 and slope_mu > 0  # pushing harder lowers the cost, more friction raises it
    assert np.sign(ad_f) == np.sign(slope_f) and abs(ad_f - slope_f) <= 0.5 * abs(slope_f), (ad_f, slope_f)
    assert np.sign(ad_mu) == np.sign(slope_mu) and 0.25 <= ad_mu / slope_mu <= 4.0, (ad_mu, slope_mu)


# -- validation, recording, configuration -------------------------------------------------


@pytest.fixture(scope="module")
def scenario_and_artifacts(setup):
    from mjx_robust.scenarios import Artifacts, load

    scenario = load("push-franka", record_episodes=2, **PARAMS)
    problem = scenario.problem
    over_the_top = _constant_design(problem, setup, 0.215, 10.0)  # the tip passes above every object
    low_and_firm = _constant_design(problem, setup, 0.05, 20.0)
    failures = np.asarray(jax.vmap(problem.failure_prior.sample)(jax.random.split(jax.random.key(3), 4)))
    artifacts = Artifacts(initial_design=over_the_top, before_failures=failures, design=low_and_firm, failures=failures, history={})
    return scenario, artifacts


def test_validate_replays_both_designs_on_cpu_and_compares_with_mjx(scenario_and_artifacts):
    scenario, artifacts = scenario_and_artifacts
    report = scenario.spec.validate(scenario, artifacts, "cpu", 4, 0)
    assert report["samples"] == 4 and report["cpu_settings"]["timestep"] == 0.002
    initial, repaired = report["initial"], report["repaired"]
    assert initial["cpu"]["stuck_rate"] == 1.0 and initial["mjx"]["stuck_rate"] == 1.0
    assert initial["class_agreement"] == 1.0
    assert repaired["cpu"]["failure_rate"] < initial["cpu"]["failure_rate"]
    # CPU MuJoCo at MJX's own settings: also stuck everywhere for the push over the top
    assert initial["cpu_at_mjx_settings"]["stuck_rate"] == 1.0 and initial["cpu_at_mjx_settings"]["class_agreement_with_mjx"] == 1.0
    for part in (initial, repaired):
        assert 0.0 <= part["class_agreement"] <= 1.0
        assert sum(map(sum, part["confusion_cpu_rows_mjx_cols"]["counts"])) == 4
        lo, hi = part["cpu"]["failure_rate_ci95"]
        assert lo <= part["cpu"]["failure_rate"] <= hi
    with pytest.raises(ConfigError, match="back end"):
        scenario.spec.validate(scenario, artifacts, "gpu", 4, 0)


def test_recorder_draws_the_arm_and_the_object_before_and_after(scenario_and_artifacts, tmp_path):
    from mjx_robust.recording import entity_paths, recording

    scenario, artifacts = scenario_and_artifacts
    path = tmp_path / "failures.rrd"
    with recording(path):
        scenario.record(artifacts)
    paths = set(entity_paths(path))
    for stage in ("before", "after"):
        for body in ("link1", "link4", "hand", "bottle"):
            assert f"/{stage}/episode_0/bodies/{body}" in paths
        assert f"/{stage}/episode_1/info" in paths
    assert "/before/episode_2/info" not in paths  # record_episodes=2


def test_bad_parameters_raise_config_errors():
    for bad, match in (
        ({"scene.timestep": 0.05}, "timestep"),
        ({"timestep": 0.005}, "ambiguous"),  # scene.timestep or cpu.timestep
        ({"radius": "0.3,0.2"}, "radius"),
        ({"nonsense": 1}, "unknown"),
        ({"clear_distance": 0.0}, "clear_distance"),
        ({"z_min": 0.3}, "z_min"),
        ({"t_push": 0.0}, "t_push"),
    ):
        with pytest.raises(ConfigError, match=match):
            make_push(bad)


def test_object_prior_samples_stay_in_their_ranges():
    from mjx_robust.systems.push.policy import ObjectPrior

    prior = ObjectPrior()
    ys = np.asarray(jax.vmap(prior.sample)(jax.random.split(jax.random.key(1), 4000)))
    h, r, m, mu, h_com, h_obs, r_obs = ys.T
    assert h.min() >= 0.1 and h.max() <= 0.2 and r.min() >= 0.05 and r.max() <= 0.15  # r: see ObjectPrior.radius
    assert m.min() >= 0.1 and m.max() <= 1.0 and mu.min() >= 0.1 and mu.max() <= 1.0
    frac = h_com / h
    assert frac.min() >= 0.1 and frac.max() <= 0.9
    # observation noise 0.1 m: the sample standard deviation within 5 % (4000 samples: s.e. ~1.1 %)
    assert np.std(h_obs - h) == pytest.approx(0.1, rel=0.05) and np.std(r_obs - r) == pytest.approx(0.1, rel=0.05)
    lp_in = float(prior.log_prob(jnp.asarray(ys[0])))
    outside = ys[0].copy()
    outside[4] = 0.95 * outside[0]  # COM above 0.9 h
    assert np.isfinite(lp_in) and float(prior.log_prob(jnp.asarray(outside))) < lp_in - 1.0
