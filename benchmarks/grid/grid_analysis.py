#!/usr/bin/env python
"""Why P(observed worse than predicted) is what it is: a decomposition per run.

    python benchmarks/grid/grid_analysis.py grid-14 [--runs runs] [--methods mala,rmh,gd,dr]
        [--tag NAME] [--out benchmarks/grid/grid-14_analysis.json] [--quench-demo]

For each finished, stress-tested run folder it recomputes the stress-test costs
(same key as ``mjx-robust stress-test``, so ``p_worse`` must reproduce
``stress_test.json``) and splits the samples that are "worse than the worst
predicted failure" into

* ``p_worse_noviol``: worse although the sample has no constraint violation at all,
  i.e. only its generation cost is higher (the slack generator covers the line
  losses, which change with the line states);
* ``p_worse_viol``: worse and with a violation > 0 (finite cost);
* ``p_nonconverged``: no power-flow solution (cost +inf).

It also reports ``P(J > pred_worst + d)`` for margins ``d`` (in the cost's unit,
1e4 $/h by default: 1e-3 = $10/h) and, for the predicted failures on the final
design: their violations (p.u.), the lowest line state (``y``; the line's
admittance is ``sigmoid(y)`` of nominal) and their distance from the prior's mode.

``--quench-demo``: from the final MALA design population of each seed, start 10
failure chains at the 10 costliest of 1,000 prior samples (cost aggregated over the
designs as the engine does) and run ``quench_rounds * substeps`` steps of the
engine's own kernels on ``log p(y) + min_i J(x_i, y)`` with the designs held fixed:
the quench (noise-free gradient steps, step ``tau_y``) and, for contrast, MALA with
the same step; reports the failures' cost on the best design, their distance from
the prior's mode and their lowest line state, at the start and after each.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mjx_robust import xla_cpu

xla_cpu.apply()

MARGINS = (1e-3, 1e-2, 0.1, 1.0)


def analyse(folder: Path):
    import jax
    import jax.numpy as jnp

    from mjx_robust import runfolder as io
    from mjx_robust.runner import STRESS_KEY_SALT, load_run
    from mjx_robust.stress import stress_costs
    from mjx_robust.systems.grid.scenarios import dispatch_problem

    summary, scenario, run = load_run(folder)
    pops = run.read_populations()
    stress = io.read_json(folder / "stress_test.json")
    problem = scenario.problem
    d = dispatch_problem(scenario.params)
    design = jax.tree.map(jnp.asarray, io.unflatten_tree(pops, "design", problem.design_shape()))
    failures = jnp.asarray(io.unflatten_tree(pops, "failures", problem.failure_shape()))
    mu = np.asarray(problem.failure_prior.loc)
    n = int(stress["samples"])
    key = jax.random.fold_in(jax.random.key(int(stress["stress_seed"])), STRESS_KEY_SALT)

    # the stress samples' costs and violations (same keys as stress_costs)
    costs, _ = stress_costs(problem, design, key, n)
    ev = jax.jit(jax.vmap(lambda y: d.evaluate(design, y), in_axes=0))
    viol = np.empty(n)
    batch = 10_000
    for start in range(0, n, batch):
        idx = start + jnp.arange(min(batch, n - start), dtype=jnp.uint32)
        ys = jax.vmap(lambda i: problem.failure_prior.sample(jax.random.fold_in(key, i)))(idx)
        viol[start : start + idx.shape[0]] = np.asarray(ev(ys)["violation"])

    pred = jax.vmap(lambda y: d.evaluate(design, y))(failures)
    pred_viol = np.asarray(pred["violation"], np.float64)
    # the stress test's own threshold (the predicted costs here differ from it by float32 rounding, ~1e-7)
    pred_worst = float(stress["predicted"]["max"]) if stress["predicted"]["max"] is not None else float("inf")
    fin = np.isfinite(costs)
    worse = ~fin | (costs > pred_worst)
    y_fail = np.asarray(failures)
    mode = d.evaluate(design, jnp.asarray(mu))
    out = {
        "run": f"{folder.parent.name}/{folder.name}",
        "method": summary["method"],
        "seed": summary["seed"],
        "pred_worst": pred_worst,
        "mode_cost": float(mode["cost"]),
        "p_worse": float(worse.mean()),
        "p_worse_stress_json": stress.get("p_worse_than_predicted"),
        "p_worse_noviol": float((worse & fin & (viol <= 0)).mean()),
        "p_worse_viol": float((worse & fin & (viol > 0)).mean()),
        "p_nonconverged": float((~fin).mean()),
        "p_worse_by": {f"{m:g}": float((~fin | (costs > pred_worst + m)).mean()) for m in MARGINS},
        "p_any_violation": float((~fin | (viol > 0)).mean()),
        "observed_q50": float(np.median(costs[fin])),
        "observed_worst_finite": float(np.max(costs[fin])),
        "nonfinite": int((~fin).sum()),
        "pred_violations_pu": pred_viol.tolist(),
        "pred_n_violating": int(np.sum(pred_viol > 0)),
        "pred_min_line_state": float(y_fail.min()),
        "pred_mean_dist_from_mode": float(np.mean(np.linalg.norm(y_fail - mu, axis=1))),
        "prior_mean_dist_from_mode": float(np.sqrt(y_fail.shape[1] - 0.5)),  # E|z| for z ~ N(0, I_d), approx.
    }
    return out


def quench_demo(folder: Path, n_prior: int = 1000, seed: int = 0):
    import jax
    import jax.numpy as jnp

    from mjx_robust import runfolder as io
    from mjx_robust import samplers
    from mjx_robust.engine import Engine
    from mjx_robust.priors import sample_n
    from mjx_robust.runner import load_run

    summary, scenario, run = load_run(folder)
    pops = run.read_populations()
    problem, cfg = scenario.problem, scenario.config
    designs = jax.tree.map(jnp.asarray, io.unflatten_tree(pops, "designs", problem.design_shape()))
    design = jax.tree.map(jnp.asarray, io.unflatten_tree(pops, "design", problem.design_shape()))
    engine = Engine(problem, cfg)
    ld = engine.predict_logdensity(designs, 1.0)
    ys = sample_n(problem.failure_prior, jax.random.key(1000 + seed), n_prior)
    agg = jax.jit(jax.vmap(lambda y: jnp.min(jax.vmap(lambda x: problem.cost(x, y))(designs))))(ys)
    agg = np.where(np.isfinite(np.asarray(agg)), np.asarray(agg), -np.inf)
    start = ys[np.argsort(-agg)[:10]]
    tau = cfg.step_size_failure
    steps = cfg.quench_rounds * cfg.substeps
    mu = np.asarray(problem.failure_prior.loc)
    best_cost = jax.jit(jax.vmap(lambda y: problem.cost(design, y)))

    def chains(kernel_name):
        sampler = samplers.KERNELS[kernel_name](ld, tau, None)  # the engine's own kernels

        def one(y0, k):
            state = sampler.init(y0)
            state, _ = jax.lax.scan(lambda st, kk: sampler.step(kk, st), state, jax.random.split(k, steps))
            return state.position

        return jax.jit(jax.vmap(one))(start, jax.random.split(jax.random.key(2000 + seed), start.shape[0]))

    c0 = np.asarray(best_cost(start))
    out = {
        "run": f"{folder.parent.name}/{folder.name}",
        "steps": steps,
        "tau": tau,
        "start": {
            "cost_max": float(np.max(c0)),
            "cost_mean": float(np.mean(c0)),
            "dist_from_mode": float(np.mean(np.linalg.norm(np.asarray(start) - mu, axis=1))),
            "min_line_state": float(np.min(start)),
        },
    }
    for name, label in (("grad", "quench"), ("mala", "mala")):
        y = np.asarray(chains(name))
        c = np.asarray(best_cost(jnp.asarray(y)))
        out[label] = {
            "cost_max": float(np.max(c)),
            "cost_mean": float(np.mean(c)),
            "dist_from_mode": float(np.mean(np.linalg.norm(y - mu, axis=1))),
            "min_line_state": float(np.min(y)),
        }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("--runs", default="runs", help="the run folders' root (default: runs/ in the current directory)")
    ap.add_argument("--methods", default="mala,rmh,gd,dr")
    ap.add_argument("--tag", default="")
    ap.add_argument("--out", default=None)
    ap.add_argument("--quench-demo", action="store_true")
    args = ap.parse_args(argv)

    from mjx_robust import runfolder as io

    name = args.scenario + (f"-{args.tag}" if args.tag else "")
    rows, demos = [], []
    for method in args.methods.split(","):
        for folder in sorted((Path(args.runs) / name).glob(f"{method}-s*")):
            if not (folder / "stress_test.json").exists():
                continue
            r = analyse(folder)
            rows.append(r)
            print(json.dumps({k: v for k, v in r.items() if k != "pred_violations_pu"}), flush=True)
            if args.quench_demo and method == "mala":
                q = quench_demo(folder, seed=int(r["seed"]))
                demos.append(q)
                print("quench demo:", json.dumps(q), flush=True)
    keys = [
        "pred_worst",
        "mode_cost",
        "observed_q50",
        "p_worse",
        "p_worse_noviol",
        "p_worse_viol",
        "p_nonconverged",
        "p_any_violation",
        "pred_n_violating",
        "pred_min_line_state",
        "pred_mean_dist_from_mode",
    ]
    lines = ["| method | " + " | ".join(keys) + " | P(J > pred + 0.01) |", "|---|" + "---|" * (len(keys) + 1)]
    per_method = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == method]
        agg = {
            k: (float(np.mean([r[k] for r in sel])), float(np.min([r[k] for r in sel])), float(np.max([r[k] for r in sel]))) for k in keys
        }
        m01 = [r["p_worse_by"]["0.01"] for r in sel]
        agg["p_worse_by_0.01"] = (float(np.mean(m01)), float(np.min(m01)), float(np.max(m01)))
        per_method[method] = agg
        lines.append(f"| {method} | " + " | ".join(f"{m:.4g} [{lo:.4g}, {hi:.4g}]" for m, lo, hi in agg.values()) + " |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        io.write_json(args.out, {"scenario": name, "rows": rows, "per_method": per_method, "quench_demo": demos, "markdown": table})
    return 0


if __name__ == "__main__":
    sys.exit(main())
