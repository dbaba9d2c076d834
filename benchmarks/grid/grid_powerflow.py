#!/usr/bin/env python
"""Our AC power flow against PYPOWER's runpf, and its cost under vmap.

    python benchmarks/grid/grid_powerflow.py [--x64] [--samples 1000] [--out benchmarks/grid/grid_powerflow_f32.json]

For case14 and case57: the nominal operating point, every single-line outage that
keeps the network connected, and up to 60 random connected double outages; the
largest differences in |V| (p.u.), angle (rad), slack injection (p.u.) and generator
Q (p.u.). Then the solve under jax.vmap over prior samples of the line states
(y ~ N(mu, 1), P(y < 0) = 0.05) at the case's own dispatch: convergence rate, Newton
iterations and wall time (compile excluded).
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import time

import numpy as np


def connected(net, off):
    import collections

    keep = np.ones(net.n_line, dtype=bool)
    keep[list(off)] = False
    adj = collections.defaultdict(list)
    for a, b in zip(net.line_from[keep], net.line_to[keep]):
        adj[a].append(b)
        adj[b].append(a)
    seen, todo = {net.slack}, [net.slack]
    while todo:
        a = todo.pop()
        for b in adj[a]:
            if b not in seen:
                seen.add(b)
                todo.append(b)
    return len(seen) == net.n_bus


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--x64", action="store_true", help="run the power flow in float64")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", bool(args.x64))
    import jax.numpy as jnp

    from mjx_robust.systems.grid import load_case, solve_power_flow
    from mjx_robust.systems.grid.case import BUS, GEN
    from mjx_robust.systems.grid.dispatch import line_state_prior
    from mjx_robust.systems.grid.reference import operating_case, runpf_quiet
    from mjx_robust.systems.grid.scenarios import case_data

    report = {
        "dtype": "float64" if args.x64 else "float32",
        "machine": f"{platform.node()} CPU ({jax.devices()[0].device_kind})",
        "cases": {},
    }
    for name in ("case14", "case57"):
        case = case_data(name)
        net = load_case(case, name)
        rng = np.random.default_rng(0)
        outages = [()] + [(l,) for l in range(net.n_line) if connected(net, (l,))]
        pairs = [p for p in itertools.combinations(range(net.n_line), 2) if connected(net, p)]
        outages += [tuple(pairs[i]) for i in rng.choice(len(pairs), size=min(60, len(pairs)), replace=False)]
        states = np.ones((len(outages), net.n_line))
        for i, off in enumerate(outages):
            states[i, list(off)] = 0.0
        solve = jax.jit(jax.vmap(lambda s, net=net: solve_power_flow(net, s)))
        ours = jax.device_get(solve(jnp.asarray(states)))
        err = {"vm": 0.0, "va": 0.0, "slack_p": 0.0, "slack_q": 0.0, "gen_q": 0.0}
        both_failed, disagree = [], []
        for i, off in enumerate(outages):
            res, ok = runpf_quiet(operating_case(case, net, states[i]))
            if not ok or not bool(ours.converged[i]):
                (both_failed if ok == bool(ours.converged[i]) else disagree).append(
                    [int(net.bus_ids[net.line_from[l]]) * 1000 + int(net.bus_ids[net.line_to[l]]) for l in off]
                )
                continue
            b = net.slack
            err["vm"] = max(err["vm"], float(np.max(np.abs(ours.vm[i] - res["bus"][:, BUS.VM]))))
            err["va"] = max(err["va"], float(np.max(np.abs(ours.va[i] - np.deg2rad(res["bus"][:, BUS.VA])))))
            slack_p = (res["gen"][net.gen_rows[net.slack_gen], GEN.PG] - res["bus"][b, BUS.PD]) / net.base_mva
            slack_q = (res["gen"][net.gen_rows[net.gen_bus == b], GEN.QG].sum() - res["bus"][b, BUS.QD]) / net.base_mva
            err["slack_p"] = max(err["slack_p"], abs(float(ours.slack_p[i]) - slack_p))
            err["slack_q"] = max(err["slack_q"], abs(float(ours.slack_q[i]) - slack_q))
            err["gen_q"] = max(err["gen_q"], float(np.max(np.abs(ours.gen_q[i] - res["gen"][net.gen_rows, GEN.QG] / net.base_mva))))
        entry = {
            "outage_cases": len(outages),
            "single": sum(len(o) == 1 for o in outages),
            "double": sum(len(o) == 2 for o in outages),
            "no_solution_both": both_failed,  # outages (from*1000+to) where neither solver converges
            "convergence_disagreements": disagree,
            "max_abs_error_vs_pypower": err,
        }
        # vmap over prior line states
        prior = line_state_prior(net.n_line, 0.05)
        ys = jax.vmap(prior.sample)(jax.random.split(jax.random.key(0), args.samples))
        batch = jax.jit(jax.vmap(lambda y, net=net: solve_power_flow(net, jax.nn.sigmoid(y))))
        t0 = time.perf_counter()
        out = jax.block_until_ready(batch(ys))
        compile_and_run = time.perf_counter() - t0
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(batch(ys))
            times.append(time.perf_counter() - t0)
        it = np.asarray(out.iterations)
        entry["vmap"] = {
            "samples": args.samples,
            "converged_fraction": float(np.mean(out.converged)),
            "iterations": {"min": int(it.min()), "mean": float(it.mean()), "max": int(it.max()), "histogram": np.bincount(it).tolist()},
            "max_mismatch": float(np.max(out.mismatch)),
            "compile_and_first_run_s": compile_and_run,
            "run_s_best_of_3": min(times),
        }
        report["cases"][name] = entry
        print(name, json.dumps(entry, indent=1))
    if args.out:
        from mjx_robust.runfolder import write_json

        write_json(args.out, report)


if __name__ == "__main__":
    main()
