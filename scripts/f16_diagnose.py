#!/usr/bin/env python
"""Cheap diagnostics of f16-gcas repair: gradient drift against MALA noise, and short runs.

    python scripts/f16_diagnose.py steps [--set k=v ...] [--seed S]
    python scripts/f16_diagnose.py run --name NAME [--rounds-done 30] [--set k=v ...] [--seed S]

``steps``: for ``n_designs`` prior designs against ``n_failures`` prior initial
conditions, the norm of the gradient g of the repair objective ``mean_j J(x, y_j)``,
and the change of that objective under one MALA step split into its two parts:
the drift alone (``x - tau * g``) and the noise alone (``x + sqrt(2 tau) xi``, 4 draws),
plus the change of the prior's log-density under the noise (what the walls cost).

``run``: the first ``--rounds-done`` rounds of the scenario's configuration (the
tempering schedule of the full ``rounds``), then the best design against
``--eval`` fresh prior samples (failure rate and mean cost). Writes
``benchmarks/f16_diag/NAME.json`` and prints one line per round.

Every ``--set`` is a scenario parameter or a RunConfig key (as ``mjx-robust run``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_robust import results as io  # noqa: E402
from mjx_robust import scenarios  # noqa: E402
from mjx_robust.cli import parse_sets  # noqa: E402
from mjx_robust.engine import HISTORY_KEYS, Engine, _tree_index  # noqa: E402
from mjx_robust.f16 import policy  # noqa: E402
from mjx_robust.priors import sample_n  # noqa: E402
from mjx_robust.scenarios import f16 as f16_scenario  # noqa: E402


def load(sets):
    return scenarios.load("f16-gcas", **parse_sets(sets or []))


def cmd_steps(args):
    sc = load(args.set)
    problem, cfg = sc.problem, sc.config
    key = jax.random.key(args.seed)
    kx, ky, kn = jax.random.split(key, 3)
    xs = sample_n(problem.design_prior, kx, cfg.n_designs)
    ys = sample_n(problem.failure_prior, ky, cfg.n_failures)
    tau = cfg.step_size_design

    def objective(x):
        return jnp.mean(jax.vmap(lambda y: problem.cost(x, y))(ys))

    value_grad = jax.jit(jax.vmap(jax.value_and_grad(objective)))
    values = jax.jit(jax.vmap(objective))
    prior_lp = jax.jit(jax.vmap(problem.design_prior.log_prob))
    t0 = time.perf_counter()
    j0, g = value_grad(xs)
    gnorm = np.sqrt(sum(np.sum(np.asarray(leaf) ** 2, axis=tuple(range(1, leaf.ndim))) for leaf in jax.tree.leaves(g)))
    j_drift = values(jax.tree.map(lambda a, b: a - tau * b, xs, g))
    noise_dj, noise_dlp = [], []
    lp0 = prior_lp(xs)
    for i in range(4):
        leaves, tdef = jax.tree.flatten(xs)
        keys = jax.random.split(jax.random.fold_in(kn, i), len(leaves))
        moved = jax.tree.unflatten(tdef, [a + np.sqrt(2 * tau) * jax.random.normal(k, a.shape) for a, k in zip(leaves, keys)])
        noise_dj.append(np.asarray(values(moved) - j0))
        noise_dlp.append(np.asarray(prior_lp(moved) - lp0))
    noise_dj, noise_dlp = np.stack(noise_dj), np.stack(noise_dlp)
    out = {
        "sets": parse_sets(args.set or []),
        "tau": tau,
        "objective": np.asarray(j0).tolist(),
        "grad_norm": gnorm.tolist(),
        "drift_dJ": np.asarray(j_drift - j0).tolist(),
        "linear_drift_dJ": (-tau * gnorm**2).tolist(),
        "noise_dJ_mean": noise_dj.mean(0).tolist(),
        "noise_dJ_std": noise_dj.std(0).tolist(),
        "noise_dlogprior_mean": noise_dlp.mean(0).tolist(),
        "wall_time_s": time.perf_counter() - t0,
    }
    print(f"sets {out['sets']}  tau {tau}")
    print(f"  mean_j J              median {np.median(j0):8.3f}")
    print(f"  |grad|                median {np.median(gnorm):8.3f}  (min {gnorm.min():.3g}, max {gnorm.max():.3g})")
    print(f"  dJ drift  x - tau g   median {np.median(out['drift_dJ']):8.4f}  (linear -tau|g|^2: {np.median(out['linear_drift_dJ']):.4f})")
    print(
        f"  dJ noise  sqrt(2tau)xi median {np.median(out['noise_dJ_mean']):8.4f} +- {np.median(out['noise_dJ_std']):.4f} (std over draws)"
    )
    print(f"  d log prior (noise)   median {np.median(out['noise_dlogprior_mean']):8.4f}")
    if args.json:
        io.write_json(args.json, out)


def cmd_run(args):
    sc = load(args.set)
    problem, cfg = sc.problem, sc.config
    engine = Engine(problem, cfg)
    key = jax.random.key(args.seed)
    state = engine.init(key)
    test_ys = engine.test_set(key)
    hist = {k: [] for k in HISTORY_KEYS}
    n = min(args.rounds_done, cfg.rounds)
    t0 = time.perf_counter()
    evaluate = jax.jit(jax.vmap(lambda x, y: problem.cost(x, y), in_axes=(None, 0)))
    eval_ys = sample_n(problem.failure_prior, jax.random.fold_in(jax.random.key(12345), 0), args.eval)
    init_best = _tree_index(state.designs, 0)
    init_costs = np.asarray(evaluate(init_best, eval_ys))
    print(f"{args.name}: {parse_sets(args.set or [])}", flush=True)
    print(
        f"  initial chain 0 on {args.eval} fresh samples: mean J {init_costs.mean():.3f}, failure rate {np.mean(init_costs >= problem.failure_level):.3f}",
        flush=True,
    )
    for k in range(n):
        state, row = engine.step(state, key, k, test_ys)
        for name in HISTORY_KEYS:
            hist[name].append(row[name])
        print(
            f"  round {k + 1:3d} lam {row['lambda']:.2f} test J {row['test_cost_mean']:6.3f} fail {row['test_failure_rate']:.2f} "
            f"pred J {row['predicted_cost_mean']:6.2f} acc x {row['design_accept']:.3f} y {row['failure_accept']:.3f} "
            f"|g_x| {row['design_grad_norm']:9.3g} tau_x {row['step_size_design']:.2g} ({row['wall_time']:.1f} s)",
            flush=True,
        )
    host = jax.device_get(state)
    best = _tree_index(host.designs, int(host.best_index))
    costs = np.asarray(evaluate(best, eval_ys))
    chain_costs = np.stack([np.asarray(evaluate(_tree_index(host.designs, i), eval_ys)) for i in range(cfg.n_designs)])
    pol = f16_scenario.settings(sc.params)[1]
    out = {
        "name": args.name,
        "sets": parse_sets(args.set or []),
        "seed": args.seed,
        "rounds_done": n,
        "rounds": cfg.rounds,
        "history": hist,
        "eval_samples": args.eval,
        "initial_chain0_eval": {"mean": float(init_costs.mean()), "failure_rate": float(np.mean(init_costs >= problem.failure_level))},
        "final_eval": {"mean": float(costs.mean()), "failure_rate": float(np.mean(costs >= problem.failure_level))},
        "final_threshold_ft": float(policy.threshold_ft(best, pol)),
        "final_chains_eval": {
            "mean": chain_costs.mean(1).tolist(),
            "failure_rate": (chain_costs >= problem.failure_level).mean(1).tolist(),
        },
        "wall_time_s": time.perf_counter() - t0,
    }
    print(
        f"  final best on {args.eval} fresh samples: mean J {costs.mean():.3f}, failure rate {out['final_eval']['failure_rate']:.3f}, "
        f"threshold {out['final_threshold_ft']:.0f} ft; {out['wall_time_s']:.0f} s",
        flush=True,
    )
    print(
        "  final chains: mean J "
        + " ".join(f"{v:.2f}" for v in out["final_chains_eval"]["mean"])
        + " | failure rate "
        + " ".join(f"{v:.2f}" for v in out["final_chains_eval"]["failure_rate"]),
        flush=True,
    )
    path = Path(args.json) if args.json else ROOT / "benchmarks" / "f16_diag" / f"{args.name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    io.write_json(path, out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("steps")
    a.add_argument("--set", action="append")
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--json")
    b = sub.add_parser("run")
    b.add_argument("--name", required=True)
    b.add_argument("--set", action="append")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--rounds-done", type=int, default=30)
    b.add_argument("--eval", type=int, default=1000)
    b.add_argument("--json")
    args = ap.parse_args()
    {"steps": cmd_steps, "run": cmd_run}[args.cmd](args)


if __name__ == "__main__":
    main()
