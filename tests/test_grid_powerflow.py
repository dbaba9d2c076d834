"""The JAX AC power flow against PYPOWER's runpf, its gradients, and case-data validation.

Accuracy claims are checked in float64 (``jax.enable_x64``: |V| within 1e-6 p.u.,
angles within 1e-6 rad, slack injection within 1e-5 p.u. -- the solver actually
agrees to ~1e-13) and, separately, in the library's default float32 at its own
stated tolerances (5e-5 p.u. / rad, 1e-4 p.u. for injections).
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_robust.errors import CaseDataError
from mjx_robust.systems.grid import DispatchProblem, branch_flows, load_case, solve_power_flow
from mjx_robust.systems.grid.case import BRANCH, BUS, GEN
from mjx_robust.systems.grid.dispatch import line_state_prior
from mjx_robust.systems.grid.reference import operating_case, reference_evaluation, runpf_quiet
from mjx_robust.systems.grid.scenarios import case_data

TOL_VM, TOL_VA, TOL_SLACK = 1e-6, 1e-6, 1e-5  # float64 (the brief's)
TOL32_V, TOL32_S = 5e-5, 1e-4  # float32: |V| and angle; injections


def _connected(net, off):
    keep = np.ones(net.n_line, dtype=bool)
    keep[list(off)] = False
    adj = {i: set() for i in range(net.n_bus)}
    for a, b in zip(net.line_from[keep], net.line_to[keep]):
        adj[a].add(b)
        adj[b].add(a)
    seen, todo = {net.slack}, [net.slack]
    while todo:
        for b in adj[todo.pop()] - seen:
            seen.add(b)
            todo.append(b)
    return len(seen) == net.n_bus


def _outages(net, n_double, seed=0):
    """Nominal, every single outage and ``n_double`` random double outages keeping the network connected."""
    rng = np.random.default_rng(seed)
    singles = [(l,) for l in range(net.n_line) if _connected(net, (l,))]
    pairs = [p for p in itertools.combinations(range(net.n_line), 2) if _connected(net, p)]
    doubles = [pairs[i] for i in rng.choice(len(pairs), n_double, replace=False)]
    return [()] + singles + doubles


def _reference(case, net, states):
    """PYPOWER results for each row of line states (branch status 0 where the state is 0)."""
    out = []
    for s in states:
        res, ok = runpf_quiet(operating_case(case, net, s))
        out.append((res, ok))
    return out


def _compare(net, ours, refs, tol_v, tol_a, tol_s):
    compared = 0
    for i, (res, ok) in enumerate(refs):
        assert bool(ours.converged[i]) == ok, f"convergence disagrees with PYPOWER for state row {i}"
        if not ok:
            continue
        compared += 1
        np.testing.assert_allclose(ours.vm[i], res["bus"][:, BUS.VM], rtol=0, atol=tol_v)
        np.testing.assert_allclose(ours.va[i], np.deg2rad(res["bus"][:, BUS.VA]), rtol=0, atol=tol_a)
        b = net.slack
        slack_p = (res["gen"][net.gen_rows[net.slack_gen], GEN.PG] - res["bus"][b, BUS.PD]) / net.base_mva
        slack_q = (res["gen"][net.gen_rows[net.gen_bus == b], GEN.QG].sum() - res["bus"][b, BUS.QD]) / net.base_mva
        assert abs(float(ours.slack_p[i]) - slack_p) <= tol_s
        assert abs(float(ours.slack_q[i]) - slack_q) <= tol_s
        np.testing.assert_allclose(ours.gen_q[i], res["gen"][net.gen_rows, GEN.QG] / net.base_mva, rtol=0, atol=tol_s)
        np.testing.assert_allclose(ours.gen_p[i], res["gen"][net.gen_rows, GEN.PG] / net.base_mva, rtol=0, atol=tol_s)
    return compared


@pytest.mark.parametrize("name,n_double", [("case14", 25), ("case57", 25)])
def test_matches_runpf_nominal_single_and_double_outages_float64(name, n_double):
    case = case_data(name)
    with jax.enable_x64(True):
        net = load_case(case, name)
        outages = _outages(net, n_double)
        states = np.ones((len(outages), net.n_line))
        for i, off in enumerate(outages):
            states[i, list(off)] = 0.0  # exact removal: the line's whole pi model times 0
        ours = jax.device_get(jax.jit(jax.vmap(lambda s: solve_power_flow(net, s)))(jnp.asarray(states)))
        assert ours.vm.dtype == np.float64
    compared = _compare(net, ours, _reference(case, net, states), TOL_VM, TOL_VA, TOL_SLACK)
    assert compared >= len(outages) - 8  # a few double outages of case57 have no solution (both agree)


def test_matches_runpf_in_float32_at_stated_tolerance():
    case = case_data("case14")
    net = load_case(case, "case14")
    outages = _outages(net, 10, seed=1)
    states = np.ones((len(outages), net.n_line), dtype=np.float32)
    for i, off in enumerate(outages):
        states[i, list(off)] = 0.0
    ours = jax.device_get(jax.jit(jax.vmap(lambda s: solve_power_flow(net, s)))(jnp.asarray(states)))
    assert ours.vm.dtype == np.float32
    assert _compare(net, ours, _reference(case, net, states), TOL32_V, TOL32_V, TOL32_S) == len(outages)


def test_very_negative_line_state_matches_branch_status_zero():
    """y = -40 gives admittance sigmoid(-40) ~ 4e-18 of nominal: indistinguishable from removal in float64."""
    case = case_data("case14")
    with jax.enable_x64(True):
        net = load_case(case, "case14")
        problem = DispatchProblem(net)
        x = problem.nominal_design()
        y = np.full(net.n_line, 6.0)
        y[[3, 11]] = -40.0
        ours = jax.jit(problem.evaluate)(x, jnp.asarray(y))
        ref = reference_evaluation(problem, case, x, np.where(y < 0, 0.0, 1.0 / (1.0 + np.exp(-y))))
    assert ref["converged"] and bool(ours["flow"].converged)
    np.testing.assert_allclose(ours["flow"].vm, ref["vm"], atol=TOL_VM)
    np.testing.assert_allclose(ours["flow"].va, ref["va"], atol=TOL_VA)
    assert abs(float(ours["cost"]) - ref["cost"]) < 1e-6


def test_fractional_line_states_match_scaled_branches_in_pypower():
    """A multiplier s is exact in MATPOWER data as r/s, x/s, b*s: PYPOWER solves the same network."""
    case = case_data("case57")
    with jax.enable_x64(True):
        net = load_case(case, "case57")
        problem = DispatchProblem(net)
        x = problem.nominal_design()
        ys = np.asarray(jax.vmap(line_state_prior(net.n_line, 0.2).sample)(jax.random.split(jax.random.key(4), 4)), dtype=float)
        ours = jax.device_get(jax.jit(jax.vmap(lambda y: problem.evaluate(x, y)))(jnp.asarray(ys)))
    for i, y in enumerate(ys):
        ref = reference_evaluation(problem, case, x, 1.0 / (1.0 + np.exp(-y)))
        assert ref["converged"] and bool(ours["flow"].converged[i])
        np.testing.assert_allclose(ours["flow"].vm[i], ref["vm"], atol=TOL_VM)
        np.testing.assert_allclose(ours["flow"].va[i], ref["va"], atol=TOL_VA)
        np.testing.assert_allclose(ours["gen_q"][i], ref["gen_q"], atol=TOL_SLACK)
        assert abs(float(ours["cost"][i]) - ref["cost"]) < 1e-6 * max(1.0, abs(ref["cost"]))


def _modified_case14():
    """case14 with renumbered, shuffled buses, an out-of-service branch and generator, and two gens on one bus."""
    case = case_data("case14")
    numbers = {int(b): 100 + 7 * int(b) for b in case["bus"][:, BUS.I]}  # non-consecutive
    renum = np.vectorize(lambda b: numbers[int(b)])
    case["bus"][:, BUS.I] = renum(case["bus"][:, BUS.I])
    case["gen"][:, GEN.BUS] = renum(case["gen"][:, GEN.BUS])
    case["branch"][:, BRANCH.F_BUS] = renum(case["branch"][:, BRANCH.F_BUS])
    case["branch"][:, BRANCH.T_BUS] = renum(case["branch"][:, BRANCH.T_BUS])
    case["bus"] = case["bus"][np.random.default_rng(0).permutation(14)]  # bus table out of order
    case["branch"][6, BRANCH.STATUS] = 0  # out of service (4-5)
    # split generator 2 (bus 2) into two units with different Q ranges, plus an offline unit
    g2 = case["gen"][1].copy()
    a, b = g2.copy(), g2.copy()
    a[GEN.PG], a[GEN.QMAX], a[GEN.QMIN] = 25.0, 30.0, -10.0
    b[GEN.PG], b[GEN.QMAX], b[GEN.QMIN] = 15.0, 20.0, -30.0
    off = case["gen"][3].copy()
    off[GEN.STATUS] = 0
    case["gen"] = np.vstack([case["gen"][:1], a, case["gen"][2:], b, off])
    case["gencost"] = np.vstack(
        [case["gencost"][:1], case["gencost"][1:2], case["gencost"][2:], case["gencost"][1:2], case["gencost"][3:4]]
    )
    return case


def test_renumbered_case_with_status_columns_and_shared_bus_matches_runpf():
    case = _modified_case14()
    res, ok = runpf_quiet(case)
    assert ok
    with jax.enable_x64(True):
        net = load_case(case, "case14-modified")
        assert net.n_gen == 6 and net.n_line == 19
        ours = solve_power_flow(net)
    # results come back in the case's own (shuffled) bus order
    np.testing.assert_allclose(ours.vm, res["bus"][:, BUS.VM], atol=TOL_VM)
    np.testing.assert_allclose(ours.va, np.deg2rad(res["bus"][:, BUS.VA]), atol=TOL_VA)
    np.testing.assert_allclose(ours.gen_q, res["gen"][net.gen_rows, GEN.QG] / net.base_mva, atol=TOL_SLACK)
    np.testing.assert_allclose(ours.gen_p, res["gen"][net.gen_rows, GEN.PG] / net.base_mva, atol=TOL_SLACK)
    shared = net.gen_bus == net.gen_bus[1]
    assert shared.sum() == 2 and not np.isclose(ours.gen_q[shared][0], ours.gen_q[shared][1])


def test_branch_flows_match_runpf_float64():
    """Power into each line at both ends (MATPOWER's PF, QF, PT, QT columns), with a line halved."""
    case = case_data("case57")
    with jax.enable_x64(True):
        net = load_case(case, "case57")
        s = np.ones(net.n_line)
        s[10] = 0.5
        r = solve_power_flow(net, s)
        flows = np.stack([np.asarray(f) for f in branch_flows(net, r.vm, r.va, s)], axis=1) * net.base_mva
    res, ok = runpf_quiet(operating_case(case, net, s))
    assert ok
    np.testing.assert_allclose(flows, res["branch"][net.line_rows][:, 13:17], atol=1e-6)  # MW / MVAr


def test_vmap_over_1000_line_state_samples_converges():
    """Prior line states (P(y < 0) = 0.05) at the case's dispatch: every solve converges; iterations reported."""
    for name, bound in (("case14", 5), ("case57", 6)):
        net = load_case(case_data(name), name)
        ys = jax.vmap(line_state_prior(net.n_line, 0.05).sample)(jax.random.split(jax.random.key(0), 1000))
        out = jax.jit(jax.vmap(lambda y, net=net: solve_power_flow(net, jax.nn.sigmoid(y))))(ys)
        it = np.asarray(out.iterations)
        print(f"{name}: 1000 samples, Newton iterations min {it.min()} mean {it.mean():.2f} max {it.max()}")
        assert bool(jnp.all(out.converged))
        assert it.max() <= bound
        assert float(jnp.max(out.mismatch)) <= 1e-4


def test_nonconvergence_is_flagged_and_costs_inf():
    net = load_case(case_data("case14"), "case14")
    problem = DispatchProblem(net)
    x = problem.nominal_design()
    s = np.ones(net.n_line, dtype=np.float32)
    radial = [l for l in range(net.n_line) if not _connected(net, (l,))][0]  # 7-8: bus 8 hangs on it
    s[radial] = 0.0
    out = jax.jit(lambda s: problem.evaluate(x, None, s))(jnp.asarray(s))
    assert not bool(out["flow"].converged) and np.isinf(float(out["cost"]))
    heavy = jax.jit(lambda pd, qd: solve_power_flow(net, load_p=pd, load_q=qd))(jnp.asarray(net.pd * 8), jnp.asarray(net.qd * 8))
    assert not bool(heavy.converged) and int(heavy.iterations) == 10


def _interior_design(problem):
    nominal = problem.nominal_design()
    return {k: 0.7 * v + 0.3 * 0.5 * (problem.bounds[k][0] + problem.bounds[k][1]) for k, v in nominal.items()}


def _perturbations(x, y, checks, h):
    """Batched (x, y) pairs: for each check (key, i), +h then -h on that entry."""
    xs = {k: [] for k in x}
    ys = []
    for key, i in checks:
        for sign in (1.0, -1.0):
            for k in x:
                xs[k].append(x[k].at[i].add(sign * h) if k == key else x[k])
            ys.append(y.at[i].add(sign * h) if key == "y" else y)
    return {k: jnp.stack(v) for k, v in xs.items()}, jnp.stack(ys)


def test_cost_gradient_matches_central_differences_float64():
    """Implicit-function gradients of J against central differences (h = 1e-5): rtol 1e-4, atol 1e-4 * max|g|."""
    h = 1e-5
    for name in ("case14", "case57"):
        with jax.enable_x64(True):
            problem = DispatchProblem(load_case(case_data(name), name), tol=1e-11)
            x = {k: jnp.asarray(v, jnp.float64) for k, v in _interior_design(problem).items()}
            y = jnp.asarray(line_state_prior(problem.network.n_line, 0.05).sample(jax.random.key(3)), jnp.float64)
            gx, gy = jax.jit(jax.grad(problem.cost, argnums=(0, 1)))(x, y)
            rng = np.random.default_rng(1)
            checks = [(k, int(i)) for k in x for i in rng.choice(x[k].size, min(4, x[k].size), replace=False)]
            checks += [("y", int(i)) for i in rng.choice(y.size, 6, replace=False)]
            costs = np.asarray(jax.jit(jax.vmap(problem.cost))(*_perturbations(x, y, checks, h)))
        for n, (key, i) in enumerate(checks):
            fd = (costs[2 * n] - costs[2 * n + 1]) / (2 * h)
            g, scale = (gy[i], np.max(np.abs(gy))) if key == "y" else (gx[key][i], np.max(np.abs(gx[key])))
            assert abs(float(g) - fd) <= 1e-4 * abs(fd) + 1e-4 * float(scale), (name, key, i, float(g), fd)


def test_power_flow_gradient_wrt_line_states_matches_differences_float64():
    """d(weighted |V| + slack P + generator Q)/d(line multipliers), every line, vs central differences."""
    h = 1e-6
    with jax.enable_x64(True):
        net = load_case(case_data("case14"), "case14")

        def out(s):
            r = solve_power_flow(net, s, tol=1e-12)
            return jnp.sum(r.vm * jnp.arange(1, net.n_bus + 1)) + r.slack_p + jnp.sum(r.gen_q)

        s0 = jnp.linspace(0.6, 1.0, net.n_line)
        g = jax.jit(jax.grad(out))(s0)
        eye = h * jnp.eye(net.n_line)
        plus, minus = jax.jit(jax.vmap(out))(jnp.concatenate([s0 + eye, s0 - eye])).reshape(2, -1)
    np.testing.assert_allclose(np.asarray(g), np.asarray(plus - minus) / (2 * h), rtol=1e-5, atol=1e-7)


def test_float32_gradient_close_to_float64_gradient():
    """The default float32 gradient at the same point agrees with float64 to 2 % of its norm."""
    net = load_case(case_data("case14"), "case14")
    problem = DispatchProblem(net)
    x = _interior_design(problem)
    y = np.asarray(line_state_prior(net.n_line, 0.05).sample(jax.random.key(5)), dtype=np.float64)
    grad = jax.jit(jax.grad(problem.cost, argnums=(0, 1)))
    g32 = grad({k: jnp.asarray(v, jnp.float32) for k, v in x.items()}, jnp.asarray(y, jnp.float32))
    with jax.enable_x64(True):
        p64 = DispatchProblem(load_case(case_data("case14"), "case14"))
        g64 = jax.jit(jax.grad(p64.cost, argnums=(0, 1)))({k: jnp.asarray(v, jnp.float64) for k, v in x.items()}, jnp.asarray(y))
    flat32 = np.concatenate([np.ravel(a) for a in jax.tree.leaves(g32)])
    flat64 = np.concatenate([np.ravel(a) for a in jax.tree.leaves(g64)])
    assert flat32.dtype == np.float32 and flat64.dtype == np.float64
    assert np.linalg.norm(flat32 - flat64) <= 0.02 * np.linalg.norm(flat64)


# -- malformed and unsupported case data ---------------------------------------------------------
def _case14():
    return case_data("case14")


def test_branch_to_missing_bus_is_named():
    case = _case14()
    case["branch"][4, BRANCH.T_BUS] = 99
    with pytest.raises(CaseDataError, match="branch.*row 4.*bus 99"):
        load_case(case)


def test_generator_at_missing_bus_is_named():
    case = _case14()
    case["gen"][2, GEN.BUS] = 42
    with pytest.raises(CaseDataError, match="gen row 2.*bus 42"):
        load_case(case)


def test_no_slack_bus():
    case = _case14()
    case["bus"][0, BUS.TYPE] = 2
    with pytest.raises(CaseDataError, match="no slack bus"):
        load_case(case)


def test_two_slack_buses():
    case = _case14()
    case["bus"][1, BUS.TYPE] = 3
    with pytest.raises(CaseDataError, match="2 slack buses"):
        load_case(case)


def test_slack_without_generator():
    case = _case14()
    case["gen"][0, GEN.STATUS] = 0
    with pytest.raises(CaseDataError, match="slack bus 1 has no in-service generator"):
        load_case(case)


def test_islanded_bus_is_named():
    case = _case14()
    # bus 8 hangs on branch 7-8 alone: take it out of service
    row = int(np.flatnonzero((case["branch"][:, 0] == 7) & (case["branch"][:, 1] == 8))[0])
    case["branch"][row, BRANCH.STATUS] = 0
    with pytest.raises(CaseDataError, match=r"bus\(es\) 8 are not connected to the slack bus 1.*islanded"):
        load_case(case)


def test_isolated_type_duplicate_numbers_zero_impedance_and_pwl_cost():
    case = _case14()
    case["bus"][5, BUS.TYPE] = 4
    with pytest.raises(CaseDataError, match="isolated"):
        load_case(case)
    case = _case14()
    case["bus"][5, BUS.I] = 3
    with pytest.raises(CaseDataError, match="appear more than once"):
        load_case(case)
    case = _case14()
    case["branch"][2, [BRANCH.R, BRANCH.X]] = 0.0
    with pytest.raises(CaseDataError, match="zero impedance"):
        load_case(case)
    case = _case14()
    case["gencost"][3, 0] = 1  # piecewise linear
    with pytest.raises(CaseDataError, match="piecewise linear"):
        load_case(case)
    case = _case14()
    del case["bus"]
    with pytest.raises(CaseDataError, match="no 'bus' table"):
        load_case(case)
