"""grid-14 / grid-57: sizes, priors, the cost's parts, the recorder and the PYPOWER validation hook."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from mjx_robust.errors import ConfigError
from mjx_robust.recording import entity_paths
from mjx_robust.scenarios import load
from mjx_robust.systems.grid import DispatchProblem, load_case
from mjx_robust.systems.grid.case import GEN
from mjx_robust.systems.grid.reference import runpf_quiet
from mjx_robust.systems.grid.scenarios import case_data, dispatch_problem


@pytest.mark.parametrize(
    "name,dims,sizes,tau_x,tau_y,aggregate",
    [
        ("grid-14", (32, 20), {"gen_p": 5, "gen_v": 5, "load_p": 11, "load_q": 11}, 1e-6, 1e-2, "min"),
        ("grid-57", (98, 80), {"gen_p": 7, "gen_v": 7, "load_p": 42, "load_q": 42}, 1e-7, 1e-3, "mean"),
    ],
)
def test_dimensions_match_the_paper(name, dims, sizes, tau_x, tau_y, aggregate):
    scenario = load(name)
    assert scenario.problem.dims() == dims
    assert dispatch_problem(scenario.params).design_sizes() == sizes
    cfg = scenario.config
    assert (cfg.rounds, cfg.substeps, cfg.n_designs, cfg.n_failures, cfg.quench_rounds) == (100, 10, 10, 10, 10)
    assert (cfg.step_size_design, cfg.step_size_failure) == (tau_x, tau_y)
    assert cfg.failure_aggregate == aggregate and cfg.tempering == 5.0  # the paper's table lists tempering


def test_shedding_load_raises_c_g_by_the_documented_price():
    """c_g = generation cost + 100 per p.u. of unserved load: shedding 0.05 p.u. of real (then reactive)
    load at a bus raises c_g by 100 x 0.05 plus the (small) change of the generation cost itself."""
    scenario = load("grid-14")
    with jax.enable_x64(True):
        d = dispatch_problem(scenario.params)
        bare = DispatchProblem(d.network, shed_price=0.0, shed_price_q=0.0)
        assert (d.shed_price, d.shed_price_q) == (100.0, 100.0)
        x = {k: jnp.asarray(v, jnp.float64) for k, v in d.nominal_design().items()}
        ones = jnp.ones(d.network.n_line)
        ev, ev_bare = jax.jit(lambda x: d.evaluate(x, None, ones)), jax.jit(lambda x: bare.evaluate(x, None, ones))
        base, base_bare = ev(x), ev_bare(x)
        assert abs(float(base["shed_cost"])) < 1e-5  # the nominal design serves every load (float32 rounding)
        for key in ("load_p", "load_q"):
            shed = dict(x, **{key: x[key].at[1].add(-0.05)})  # 0.05 p.u. less at the second load bus (within 70 %)
            delta = float(ev(shed)["generation_cost"] - base["generation_cost"])
            delta_bare = float(ev_bare(shed)["generation_cost"] - base_bare["generation_cost"])
            assert delta == pytest.approx(100.0 * 0.05 + delta_bare, abs=1e-9)
            assert delta > 4.9  # the generators' saving is a few hundredths at most
        # and the gradient: more load (within limits) now lowers J instead of raising it ...
        # (loads at 99 % of nominal: at 100 % the load limit's hinge has its kink)
        y, inside = jnp.full(d.network.n_line, 30.0), dict(x, load_p=0.99 * x["load_p"])
        assert np.all(np.asarray(jax.grad(d.cost)(inside, y)["load_p"]) < -70)
        # ... where without the price shedding was rewarded (dJ/dP_l = +12 to +22 per p.u.)
        assert np.all(np.asarray(jax.grad(bare.cost)(inside, y)["load_p"]) > 10)


def test_priors_bounds_and_line_failure_probability():
    scenario = load("grid-14")
    d = dispatch_problem(scenario.params)
    net = d.network
    lo, hi = d.bounds["load_p"]
    np.testing.assert_allclose(lo, 0.7 * net.pd[d.load_p_index])  # loads dispatchable down to 70 %
    np.testing.assert_allclose(hi, net.pd[d.load_p_index])
    np.testing.assert_allclose(d.bounds["gen_v"][0], net.vmin[net.vc])
    np.testing.assert_allclose(d.bounds["gen_p"][1], net.pmax)
    # P(y < 0) per line: 0.05 by default, 0.01 as the reference; 40,000 draws, 5 sigma tolerance
    for p_fail in (0.05, 0.01):
        prior = load("grid-14", line_failure_prob=p_fail).problem.failure_prior
        ys = np.asarray(jax.vmap(prior.sample)(jax.random.split(jax.random.key(0), 2000)))
        frac = float(np.mean(ys < 0))
        assert abs(frac - p_fail) <= 5 * np.sqrt(p_fail * (1 - p_fail) / ys.size)
        np.testing.assert_allclose(np.asarray(prior.loc), norm.ppf(1 - p_fail), rtol=1e-5)


def test_generation_cost_matches_matpower_totcost_at_the_case_dispatch():
    from pypower.totcost import totcost

    case = case_data("case14")
    res, ok = runpf_quiet(case)
    assert ok
    with jax.enable_x64(True):
        d = DispatchProblem(load_case(case, "case14"))
        net = d.network
        x = {"gen_p": net.pg0, "gen_v": net.vm_set0, "load_p": net.pd[d.load_p_index], "load_q": net.qd[d.load_q_index]}
        out = jax.jit(lambda x: d.evaluate(x, None, jnp.ones(net.n_line)))(x)  # the case's own (unclipped) dispatch
        expected = float(np.sum(totcost(case["gencost"], res["gen"][:, GEN.PG]))) / 1e4
        assert abs(float(out["generation_cost"]) - expected) < 1e-9
        # J = c_g + L * (sum of the hinge violations), exactly
        parts = {k: float(v) for k, v in out["violations"].items()}
        assert float(out["cost"]) == pytest.approx(float(out["generation_cost"]) + 100 * sum(parts.values()), rel=1e-12)


def test_hinge_penalties_and_slack_models():
    with jax.enable_x64(True):
        d = DispatchProblem(load_case(case_data("case14"), "case14"))
        x = {k: jnp.asarray(v, jnp.float64) for k, v in d.nominal_design().items()}
        ones = jnp.ones(d.network.n_line)
        evaluate = jax.jit(lambda x: d.evaluate(x, None, ones))
        base = evaluate(x)
        over = dict(x, load_p=x["load_p"].at[0].add(0.05))  # 5 MW above the load's nominal demand
        out = evaluate(over)
        assert float(out["violations"]["load_p"]) == pytest.approx(0.05, abs=1e-7)  # nominal_design is float32
        # generator model: the slack generator's set-point does nothing; grid model: it is what it costs
        g_gen = jax.jit(jax.grad(d.cost))(x, jnp.full(d.network.n_line, 30.0))
        assert float(g_gen["gen_p"][d.network.slack_gen]) == 0.0
        grid = DispatchProblem(d.network, slack_model="grid")
        g_grid = jax.jit(jax.grad(grid.cost))(x, jnp.full(d.network.n_line, 30.0))
        assert float(g_grid["gen_p"][d.network.slack_gen]) > 0.0
        assert float(base["gen_p"][0]) == pytest.approx(float(base["flow"].slack_p) + d.network.pd[d.network.slack], abs=1e-12)
    with pytest.raises(ConfigError, match="slack_model"):
        load("grid-14", slack_model="bus")
    with pytest.raises(ConfigError, match="unknown MATPOWER case"):
        load("grid-14", case="case15")


def test_failure_level_and_nonconvergence_cost():
    scenario = load("grid-14")
    d = dispatch_problem(scenario.params)
    assert scenario.problem.failure_level == pytest.approx(d.max_generation_cost() + 100 * 0.01)
    bare = DispatchProblem(d.network)
    assert 3.0 < bare.max_generation_cost() < 3.3  # case14: sum of each unit's cost at PMAX / 1e4
    # plus shedding every load to 70 %: 0.3 x 100 x (sum |PD| + sum |QD|) p.u.
    shed = 0.3 * 100 * (np.abs(d.network.pd).sum() + np.abs(d.network.qd).sum())
    assert d.max_generation_cost() == pytest.approx(bare.max_generation_cost() + shed)
    assert np.isinf(d.nonconverged_cost)


def test_failure_predicate_is_a_violation_of_a_hundredth_or_no_solution():
    scenario = load("grid-14")
    problem, d = scenario.problem, dispatch_problem(scenario.params)
    x = {k: jnp.asarray(v) for k, v in d.nominal_design().items()}
    healthy = jnp.full(d.network.n_line, 30.0)
    evaluate = jax.jit(problem.evaluate)
    out = jax.jit(problem.cost)(x, healthy)
    viol = float(out[1]["violation"])
    assert viol > 0.01  # the case dispatch itself exceeds Q limits by ~0.15 p.u.
    assert bool(evaluate(x, healthy)[1])
    # the same design with every generator Q limit met is no failure: move the gen_v set-points
    # so that Q stays in range is hard to do by hand, so read the margin instead
    margin = float(problem.margin(*out))
    assert margin == pytest.approx(viol - 0.01, rel=1e-5)
    # cut every line: no solution, J = inf, a failure
    cost, failed = evaluate(x, jnp.full(d.network.n_line, -30.0))
    assert not np.isfinite(float(cost)) and bool(failed)
    # a tiny violation (under 0.01 p.u.) with a cost above nothing: the predicate says no failure
    assert not bool(problem.failed(jnp.float32(5.0), {"violation": jnp.float32(0.005), "converged": jnp.bool_(True)}))
    assert bool(problem.failed(jnp.float32(5.0), {"violation": jnp.float32(0.0), "converged": jnp.bool_(False)}))


def test_recorder_draws_before_and_after_and_validation_matches_pypower(tmp_path):
    """The recorder's entities, and the PYPOWER replay of designs and failures (the CLI run itself is
    covered by the shared contract test with the smoke configuration)."""
    from mjx_robust.recording import recording
    from mjx_robust.scenarios import Artifacts
    from mjx_robust.systems.grid.validate import validate

    scenario = load("grid-14")
    d = dispatch_problem(scenario.params)
    problem = scenario.problem
    initial = problem.design_prior.sample(jax.random.key(0))
    design = {k: jnp.asarray(v) for k, v in d.nominal_design().items()}
    failures = jax.vmap(problem.failure_prior.sample)(jax.random.split(jax.random.key(1), 3))
    artifacts = Artifacts(initial_design=initial, before_failures=failures[:2], design=design, failures=failures, history={})
    with recording(tmp_path / "failures.rrd"):
        scenario.record(artifacts)
    paths = set(entity_paths(tmp_path / "failures.rrd"))
    for stage, n in (("before", 2), ("after", 3)):
        for part in ("lines", "buses", "summary"):
            assert f"/{stage}/design/{part}" in paths
            for i in range(n):
                assert f"/{stage}/failure_{i}/{part}" in paths
        assert f"/{stage}/failure_{n}/lines" not in paths
    report = validate(scenario, artifacts, "pypower", 3, 0)
    for stage, n in (("before", 2), ("after", 3)):
        assert report[stage]["samples"] == n + 3
        assert report[stage]["nonfinite_ours"] == report[stage]["nonfinite_pypower"]
        assert report[stage]["max_abs_cost_difference"] < 0.01  # float32 solve vs PYPOWER's float64
    with pytest.raises(ConfigError, match="PYPOWER"):
        validate(scenario, artifacts, "mjx", 1, 0)
