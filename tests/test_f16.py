"""F-16 GCAS scenario: the dynamics against an independent implementation, the GCAS, the
early stop, the cost's crash guarantee, gradients against finite differences, the recorder.

Compiled functions are shared across tests (module-level caches) so that the whole file
stays within a few compilations.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_robust import scenarios
from mjx_robust.errors import ConfigError
from mjx_robust.systems.f16 import control, policy, sim
from mjx_robust.systems.f16 import scenarios as f16_scenario
from mjx_robust.systems.f16.control import IDX

REFERENCE = Path(__file__).with_name("test_f16_reference.json")

GCAS_ONLY_15S = sim.SimConfig()  # the paper's 15 s at dt = 0.01, forward Euler
POLICY = policy.PolicyConfig(threshold_low_ft=0.0, threshold_high_ft=2000.0)  # default box and gains


@functools.cache
def _fly_many(cfg: sim.SimConfig):
    """Jitted: GCAS-only flights from a batch of initial states."""
    return jax.jit(jax.vmap(lambda x0: sim.simulate(None, x0, cfg)))


@functools.cache
def _cost_many(cfg: sim.SimConfig):
    return jax.jit(jax.vmap(lambda states: sim.cost_from_flight(states, cfg)))


def _x0(h, phi, theta, p, q, dtype=jnp.float32):
    return sim.initial_state(jnp.asarray([h, phi, theta, p, q], dtype))


# --- dynamics ------------------------------------------------------------------------------
def test_closed_loop_matches_jax_f16_reference_values():
    """Our 16-state closed loop against derivatives computed by the jax-f16 package
    (scripts/f16_reference_values.py): the trim point and 40 states across the envelope
    (afterburner, saturated surfaces, extrapolated tables). Tolerance: 1e-9 relative (float64)."""
    data = json.loads(REFERENCE.read_text())
    with jax.enable_x64(True):
        states = jnp.asarray(data["states"], jnp.float64)
        refs = jnp.asarray(data["u_ref"], jnp.float64)
        out = jax.jit(jax.vmap(control.closed_loop_derivatives))(states, refs)
        xdot = np.asarray(out.xdot)
        expected = np.asarray(data["xdot"])
        scale = np.maximum(np.abs(expected), 1e-6)
        assert np.max(np.abs(xdot - expected) / scale) < 1e-9
        np.testing.assert_allclose(np.asarray(out.nz), data["nz"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(out.ps), data["ps"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(out.ny_r), data["ny_r"], rtol=1e-9, atol=1e-12)


def test_closed_loop_matches_jax_f16_live():
    """Live comparison with jax-f16 (an optional, independent implementation), on fresh
    random perturbations of the trim state. Tolerance: 1e-9 relative (float64)."""
    pytest.importorskip("jax_f16")
    if not hasattr(jnp, "fix"):
        jnp.fix = jnp.trunc  # jax-f16 0.0.2 calls jnp.fix, removed in JAX 0.10 (same function)
    from jax_f16.highlevel.controlled_f16 import controlled_f16

    rng = np.random.default_rng(7)
    n = 16
    x = np.tile(control.TRIM_STATE, (n, 1))
    x[:, 0] += rng.normal(0, 80, n)
    x[:, 1] = rng.uniform(-0.17, 0.78, n)
    x[:, 2] = rng.uniform(-0.5, 0.5, n)
    x[:, 3:9] += rng.normal(0, 0.5, (n, 6))
    x[:, 11] = rng.uniform(0, 20_000, n)
    x[:, 12] = rng.uniform(0, 100, n)
    x[:, 13:] = rng.normal(0, 0.3, (n, 3))
    u = np.column_stack([rng.normal(0, 3, n), rng.normal(0, 1, n), rng.normal(0, 0.3, n), rng.uniform(0, 1, n)])
    with jax.enable_x64(True):
        ref = np.asarray(jax.jit(jax.vmap(lambda a, b: controlled_f16(a, b).xd))(jnp.asarray(x), jnp.asarray(u)))
        ours = np.asarray(jax.jit(jax.vmap(lambda a, b: control.closed_loop_derivatives(a, b).xdot))(jnp.asarray(x), jnp.asarray(u)))
    assert np.max(np.abs(ours - ref) / np.maximum(np.abs(ref), 1e-6)) < 1e-9


def test_trim_state_is_an_equilibrium():
    """At the published trim point every derivative but d(pn)/dt = vt vanishes (|.| < 1e-6)."""
    with jax.enable_x64(True):
        xdot = np.asarray(control.closed_loop_derivatives(jnp.asarray(control.TRIM_STATE), jnp.asarray(control.TRIM_REFERENCE)).xdot)
    pn = IDX["pn"]
    assert abs(xdot[pn] - control.TRIM_STATE[IDX["vt"]]) < 1e-6
    assert np.max(np.abs(np.delete(xdot, pn))) < 1e-6


# --- GCAS and the simulator -----------------------------------------------------------------------
def test_gcas_rolls_wings_level_then_pulls_up():
    """Banked 60 deg and diving below the flight deck: standby -> roll -> pull, in that order;
    the wings are level (< 5 deg) when the pull starts, and the aircraft recovers."""
    x0 = jnp.stack([_x0(900.0, np.deg2rad(60.0), np.deg2rad(-20.0), 0.0, 0.0)])
    flight = jax.tree.map(lambda a: np.asarray(a[0]), _fly_many(GCAS_ONLY_15S)(x0))
    modes = flight.mode
    assert modes[0] == control.GCAS_ROLL  # nose low and below 1000 ft at t = 0
    first_pull = int(np.argmax(modes == control.GCAS_PULL))
    assert first_pull > 0 and np.all(modes[:first_pull] == control.GCAS_ROLL)
    assert abs(flight.states[first_pull - 1, IDX["phi"]]) < np.deg2rad(5.0)
    assert not flight.crashed[-1] and not flight.done[-1]
    h = flight.states[:, IDX["h"]]
    assert h.min() > 0 and h[-1] > h.min()  # bottomed out and climbed
    path_angle = flight.states[:, IDX["theta"]] - flight.states[:, IDX["alpha"]]
    assert path_angle.max() > 0


def test_rk4_and_euler_agree_on_a_recovery():
    """The two integrators at dt = 0.01 s fly the same GCAS recovery (a 900 -> ~1700 ft
    pull-up) to within 6 ft of altitude (measured: 4.2 ft, at the end) and 0.2 deg of pitch
    over 15 s."""
    x0 = jnp.stack([_x0(900.0, np.deg2rad(60.0), np.deg2rad(-20.0), 0.0, 0.0)])
    euler = np.asarray(_fly_many(GCAS_ONLY_15S)(x0).states[0])
    rk4 = np.asarray(_fly_many(GCAS_ONLY_15S._replace(integrator="rk4"))(x0).states[0])
    assert np.max(np.abs(euler[:, IDX["h"]] - rk4[:, IDX["h"]])) < 6.0
    assert np.max(np.abs(euler[:, IDX["theta"]] - rk4[:, IDX["theta"]])) < np.deg2rad(0.2)


def test_crash_freezes_the_state_and_costs_at_least_15():
    """Inverted and diving at 300 ft: the flight reaches the ground, the state freezes from
    then on, and J >= 20 (> the failure level 15), as the module docstring argues."""
    x0 = jnp.stack([_x0(300.0, np.pi, -np.pi / 3, 0.0, 0.0), _x0(1500.0, 0.0, 0.0, 0.0, 0.0)])
    flights = _fly_many(GCAS_ONLY_15S)(x0)
    costs = np.asarray(_cost_many(GCAS_ONLY_15S)(flights.states))
    crashed = np.asarray(flights.crashed[:, -1])
    assert crashed.tolist() == [True, False]
    states = np.asarray(flights.states[0])
    k = int(np.argmax(np.asarray(flights.crashed[0])))
    assert states[k, IDX["h"]] <= 0.0 < states[k - 1, IDX["h"]]
    assert np.all(states[k:] == states[k])  # frozen
    assert costs[0] >= 20.0
    assert costs[1] < 1.0  # level flight at 1500 ft


def test_failure_predicate_is_the_crash_flag():
    """f16-gcas fails iff the flight reaches the ground; failure=level keeps J >= 15 (which also
    counts a near miss). 5 s flights of the zero-residual design (the GCAS alone)."""
    ys = jnp.array([[300.0, np.pi, -np.pi / 3, 0.0, 0.0], [1500.0, 0.0, 0.0, 0.0, 0.0], [1200.0, 0.0, -1.2, 0.0, 0.0]])
    problem = scenarios.load("f16-gcas", horizon_s=5.0).problem
    level = scenarios.load("f16-gcas", horizon_s=5.0, failure="level").problem
    assert level.failure_fn is None and problem.failure_fn is not None
    design = jax.tree.map(jnp.zeros_like, problem.design_shape())
    cost, outputs = jax.jit(jax.vmap(problem.cost, in_axes=(None, 0)))(design, ys)
    crashed = np.asarray(outputs["crashed"])
    assert crashed[0] and not crashed[1]  # inverted and diving at 300 ft; level at 1500 ft
    failed = np.asarray(jax.vmap(problem.failed)(cost, outputs))
    np.testing.assert_array_equal(failed, crashed)
    np.testing.assert_array_equal(np.asarray(jax.vmap(level.failed)(cost, outputs)), np.asarray(cost) >= 15.0)
    assert np.all(np.asarray(outputs["min_h"])[crashed] <= 0.0) and np.all(np.asarray(outputs["min_h"])[~crashed] > 0.0)
    with pytest.raises(ConfigError, match="failure"):
        scenarios.load("f16-gcas", failure="stall")


def test_cost_takes_roll_and_pitch_modulo_two_pi():
    """A flight that has rolled a full turn costs the same as one that has not."""
    cfg = sim.SimConfig(horizon_s=0.1)
    states = jnp.tile(_x0(900.0, 0.3, -0.4, 0.0, 0.0), (10, 1))
    turned = states.at[:, IDX["phi"]].add(2 * np.pi).at[:, IDX["theta"]].add(-2 * np.pi)
    assert float(sim.cost_from_flight(turned, cfg)) == pytest.approx(float(sim.cost_from_flight(states, cfg)), abs=1e-6)


def test_crash_implies_failure_on_prior_samples():
    """On 400 prior initial conditions (GCAS alone): every crash has J >= 20, and every
    J >= 15 has come within 60 ft of the ground (the failure level means 'crashed or nearly')."""
    problem = scenarios.load("f16-gcas").problem
    ys = jax.vmap(problem.failure_prior.sample)(jax.random.split(jax.random.key(3), 400))
    x0 = jax.vmap(sim.initial_state)(ys)
    flights = _fly_many(GCAS_ONLY_15S)(x0)
    costs = np.asarray(_cost_many(GCAS_ONLY_15S)(flights.states))
    crashed = np.asarray(flights.crashed[:, -1])
    min_h = np.asarray(flights.states[:, :, IDX["h"]].min(axis=1))
    assert np.all(np.isfinite(costs))
    assert 0.05 < crashed.mean() < 0.8  # the reference GCAS alone is not safe (paper)
    assert np.all(costs[crashed] >= 20.0)
    assert np.all(min_h[costs >= 15.0] < 60.0)


@functools.cache
def _grad_fn(horizon_s: float):
    cfg = sim.SimConfig(horizon_s=horizon_s)

    def cost(design, x0):
        return sim.cost_from_flight(sim.simulate(design, x0, cfg, POLICY).states, cfg)

    return jax.jit(cost), jax.jit(jax.value_and_grad(cost, argnums=(0, 1)))


def test_envelope_exit_stops_with_finite_gradients():
    """Starting at alpha = 50 deg (outside the model's envelope): the flight stops at the first
    step, the state stays frozen, and the cost's gradients are finite (no NaN leaks from the
    discarded branch)."""
    design = policy.design_prior(POLICY).sample(jax.random.key(0))
    x0 = _x0(1500.0, 0.1, -0.2, 0.0, 0.0).at[IDX["alpha"]].set(np.deg2rad(50.0))
    flight = sim.simulate(design, x0, sim.SimConfig(horizon_s=0.5), POLICY)
    assert bool(flight.done[0]) and not bool(flight.crashed[-1])
    assert np.all(np.asarray(flight.states) == np.asarray(flight.states[0]))
    _, grad = _grad_fn(0.5)
    value, (g_design, g_x0) = grad(design, x0)
    assert np.isfinite(float(value))
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree.leaves((g_design, g_x0)))


def test_gradients_match_finite_differences():
    """Directional derivatives of J (1 s flight, float64) along random directions of the design
    (all 1701 parameters, threshold included) and of the initial condition, against central
    differences with step 1e-6. Tolerance: 1e-5 relative. The flight starts wings-level below
    the flight deck, so the GCAS switches to roll then pull in its first two steps whatever
    the perturbation, and the 250 ft start keeps the ELU altitude term active."""
    with jax.enable_x64(True):
        key = jax.random.key(1)
        design = policy.design_prior(POLICY).sample(key)
        design = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), design)
        b, lo, hi = POLICY.prior_box, POLICY.threshold_low_ft, POLICY.threshold_high_ft
        assert lo < 250.0 < hi
        design["threshold"] = jnp.asarray(-b + 2 * b * (250.0 - lo) / (hi - lo), jnp.float64)  # 250 ft: the gate is half open
        y = jnp.asarray([250.0, 0.0, -0.3, 0.0, 0.05], jnp.float64)
        x0 = sim.initial_state(y)
        value_fn, grad_fn = _grad_fn(1.0)
        _, (g_design, g_x0) = grad_fn(design, x0)
        g_thr = float(g_design["threshold"])
        assert abs(g_thr) > 1e-4  # the smooth gate gives the threshold a gradient

        eps = 1e-6
        rng = np.random.default_rng(0)
        for trial in range(2):
            v = jax.tree.map(lambda a: jnp.asarray(rng.normal(size=a.shape)), design)
            plus = jax.tree.map(lambda a, b: a + eps * b, design, v)
            minus = jax.tree.map(lambda a, b: a - eps * b, design, v)
            fd = (float(value_fn(plus, x0)) - float(value_fn(minus, x0))) / (2 * eps)
            ad = sum(float(jnp.vdot(a, b)) for a, b in zip(jax.tree.leaves(g_design), jax.tree.leaves(v)))
            assert abs(fd - ad) <= 1e-5 * max(abs(ad), 1e-3), (trial, fd, ad)
        # the initial condition: directions in (h, phi, theta, p, q)
        for direction in (np.array([1.0, 0, 0, 0, 0]), np.array([0.0, 0.01, 1.0, 0.01, 1.0])):
            dy = jnp.asarray(direction * np.array([100.0, 1.0, 1.0, 1.0, 1.0]))
            fd = (float(value_fn(design, sim.initial_state(y + eps * dy))) - float(value_fn(design, sim.initial_state(y - eps * dy)))) / (
                2 * eps
            )
            ad = float(np.dot(np.asarray(g_x0)[[IDX[n] for n in sim.EXOGENOUS]], np.asarray(dy)))
            assert abs(fd - ad) <= 1e-5 * max(abs(ad), 1e-3), (direction, fd, ad)


# --- the scenario ---------------------------------------------------------------------------
def test_scenario_problem_and_priors():
    sc = scenarios.load("f16-gcas")
    problem = sc.problem
    assert problem.dims() == (1701, 5)
    assert problem.failure_level == 15.0
    cfg = sc.config
    assert (cfg.rounds, cfg.substeps, cfg.n_designs, cfg.n_failures, cfg.quench_rounds) == (100, 5, 10, 10, 0)
    assert (cfg.step_size_design, cfg.step_size_failure, cfg.tempering) == (1e-2, 1e-4, 10.0)
    # y ~ N(loc, scale) with independent coordinates (each its own random draw)
    ys = np.asarray(jax.vmap(problem.failure_prior.sample)(jax.random.split(jax.random.key(0), 4000)))
    loc = np.array([1500.0, 0.0, -np.pi / 5, 0.0, 0.0])
    scale = np.array([200.0] + [np.pi / 8] * 4)
    z = (ys - loc) / scale
    assert np.all(np.abs(z.mean(0)) < 4 / np.sqrt(4000))  # 4 standard errors
    assert np.all(np.abs(z.std(0) - 1) < 0.05)
    corr = np.corrcoef(z.T) - np.eye(5)
    assert np.max(np.abs(corr)) < 4 / np.sqrt(4000)
    # the design prior: every normalised parameter in [-B, B]; the threshold maps to [low, high] ft
    b = float(sc.params.policy.prior_box)
    lo, hi = float(sc.params.policy.threshold_low_ft), float(sc.params.policy.threshold_high_ft)
    pol = sc.params.policy
    design = problem.design_prior.sample(jax.random.key(1))
    assert set(design) == {"w1", "b1", "w2", "b2", "w3", "b3", "threshold"}
    assert all(float(jnp.max(jnp.abs(v))) <= b for v in design.values())
    assert float(policy.threshold_ft({"threshold": jnp.asarray(-b)}, pol)) == pytest.approx(lo, abs=1e-3)
    assert float(policy.threshold_ft({"threshold": jnp.asarray(b)}, pol)) == pytest.approx(hi, rel=1e-6)
    assert float(policy.threshold_ft({"threshold": jnp.asarray(0.0)}, pol)) == pytest.approx((lo + hi) / 2, rel=1e-6)
    # outside the box (the soft walls' tails) the threshold is held at the range ends
    assert float(policy.threshold_ft({"threshold": jnp.asarray(-3 * b)}, pol)) == pytest.approx(lo, abs=1e-3)
    assert float(policy.threshold_ft({"threshold": jnp.asarray(3 * b)}, pol)) == pytest.approx(hi, rel=1e-6)


def _random_states(n, key):
    """Flight states around trim (attitudes, rates, speed perturbed), 300 +- 100 ft high (below
    any threshold: the gate is open), and random GCAS modes."""
    k1, k2 = jax.random.split(key)
    x = np.tile(np.asarray(control.TRIM_STATE, np.float32), (n, 1))
    dz = np.asarray(jax.random.normal(k1, (n, 8)))
    for j, (name, s) in enumerate(
        [("vt", 50.0), ("alpha", 0.1), ("phi", 1.0), ("theta", 0.5), ("p", 0.5), ("q", 0.3), ("r", 0.1), ("h", 0.0)]
    ):
        x[:, IDX[name]] += s * dz[:, j]
    x[:, IDX["h"]] = 300.0 + 100.0 * dz[:, 7]
    return jnp.asarray(x), jax.random.randint(k2, (n,), 0, 3)


def test_prior_residual_is_small_but_the_box_holds_a_strong_one():
    """The default prior: a prior design's residual is a small correction to the GCAS (RMS of
    the ungated output below 25 % of full scale over 128 prior designs x 64 states), while the
    box contains designs whose residual reaches more than half of full scale (the output layer
    aligned with one state's hidden features)."""
    sc = scenarios.load("f16-gcas")
    pol = sc.params.policy
    b = pol.prior_box
    xs, modes = _random_states(64, jax.random.key(3))
    designs = jax.vmap(sc.problem.design_prior.sample)(jax.random.split(jax.random.key(4), 128))
    designs["threshold"] = jnp.full((128,), b)  # gate open at these altitudes: compare the raw output
    scales = np.array([pol.scale_nz, pol.scale_ps, pol.scale_ny_r, pol.scale_throttle])
    res = jax.vmap(lambda d: jax.vmap(lambda x, m: policy.residual_reference(d, x, m, pol))(xs, modes))(designs)
    gates = np.asarray(jax.vmap(lambda h: policy.gate({"threshold": jnp.asarray(b)}, h, pol))(xs[:, IDX["h"]]))
    frac = np.asarray(res) / scales / gates[None, :, None]  # tanh output in [-1, 1]
    rms = float(np.sqrt(np.mean(frac**2)))
    assert 0.005 < rms < 0.25, rms
    # one design from the same box with the output layer aligned with state 0's hidden features
    d = jax.tree.map(lambda a: a[0], designs)
    z = policy.features(xs[0], modes[0])
    z = jnp.tanh(policy._layer(z, d["w1"], d["b1"], pol))
    z = jnp.tanh(policy._layer(z, d["w2"], d["b2"], pol))
    d["w3"] = jnp.tile(b * jnp.sign(z)[:, None], (1, 4))
    d["b3"] = jnp.full((4,), b)
    strong = np.asarray(policy.residual_reference(d, xs[0], modes[0], pol)) / scales / gates[0]
    assert np.all(strong > 0.5), strong


def test_whitened_failures_map_to_the_paper_prior():
    """With whiten_failures, y is standard normal and the initial condition is loc + scale * y."""

    sc = scenarios.load("f16-gcas", whiten_failures=True)
    z = sc.problem.failure_prior.sample(jax.random.key(2))
    assert sc.problem.failure_prior.loc.tolist() == [0.0] * 5
    phys = np.asarray(f16_scenario.initial_conditions(z, sc.params))
    np.testing.assert_allclose(phys, f16_scenario.Y_LOC + f16_scenario.Y_SCALE * np.asarray(z), rtol=1e-6)


def test_zero_residual_design_is_the_reference_gcas():
    """A design with a zero output layer flies exactly like the GCAS alone."""
    cfg = sim.SimConfig(horizon_s=0.5)
    x0 = _x0(700.0, 0.4, -0.5, 0.2, 0.1)
    a = sim.simulate(None, x0, cfg).states
    b = sim.simulate(policy.zero_residual_design(POLICY), x0, cfg, POLICY).states
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize(
    "override, message",
    [
        ({"integrator": "midpoint"}, "integrator"),
        ({"threshold_low_ft": 500.0, "threshold_high_ft": 100.0}, "threshold_high_ft"),
        ({"dt": 0.0}, "dt"),
        ({"softmin_temperature_ft": -1.0}, "softmin_temperature_ft"),
        ({"output_gain": 0.0}, "output_gain"),
        ({"weight_gain": -1.0}, "weight_gain"),
    ],
)
def test_bad_parameters_raise(override, message):
    with pytest.raises(ConfigError, match=message):
        scenarios.load("f16-gcas", **override)


def test_recorder_draws_flights_before_and_after(tmp_path):
    from mjx_robust.recording import entity_paths, recording
    from mjx_robust.scenarios import Artifacts

    sc = scenarios.load("f16-gcas", horizon_s=2.0)
    prior = sc.problem.design_prior
    ys = jnp.asarray([[600.0, 1.0, -0.8, 0.0, 0.0], [1500.0, 0.0, -0.2, 0.0, 0.0]], jnp.float32)
    artifacts = Artifacts(
        initial_design=prior.sample(jax.random.key(0)),
        before_failures=ys,
        design=prior.sample(jax.random.key(1)),
        failures=ys[::-1],
        history={"round": np.arange(1, 3), "test_cost_mean": np.array([5.0, 3.0])},
    )
    path = tmp_path / "f16.rrd"
    with recording(path):
        sc.record(artifacts)
    paths = set(entity_paths(path))
    for phase in ("before", "after"):
        for leaf in ("flights", "ground", "start", "end", "altitude/0", "altitude/1", "summary"):
            assert f"/{phase}/{leaf}" in paths, (phase, leaf, sorted(paths))
    assert "/curves/test_cost_mean" in paths
