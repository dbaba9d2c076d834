#!/usr/bin/env python
"""Time one round of Algorithm 1 against the population size.

    python scripts/bench_round.py [--scenario toy-gaussian] [--sizes 10,100,1000,10000]
        [--mode both|failures] [--substeps 10] [--repeats 3] [--set key=value ...] [--json PATH]

``--mode both``: n designs and n failures (every design meets every failure: n^2 cost
evaluations per MCMC step). ``--mode failures``: 10 designs and n failures (a
prediction-heavy population, n x 10 evaluations per step). For each size: the compile
time of the round (first call minus a steady call), the median steady time of one
round over ``--repeats`` calls, chain-steps per second and cost evaluations per second
(each counted with its gradient). Prints a table, writes JSON (default
``benchmarks/bench_round_<platform>_<scenario>_<mode>.json``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mjx_robust import xla_cpu  # noqa: E402

xla_cpu.apply()  # CPU work-arounds before JAX starts (mjx_robust/xla_cpu.py)

import jax  # noqa: E402

import mjx_robust as mr  # noqa: E402
from mjx_robust import runfolder as io  # noqa: E402
from mjx_robust.engine import Engine  # noqa: E402
from mjx_robust.runner import device_info, versions  # noqa: E402


def block(tree):
    jax.tree.map(lambda x: x.block_until_ready() if hasattr(x, "block_until_ready") else x, tree)


def time_size(scenario_name, n, mode, substeps, repeats, overrides):
    n_x = n if mode == "both" else 10
    settings = {"quench_rounds": 0, "test_samples": 100, **overrides}  # timing the sampling rounds
    settings.update(n_designs=n_x, n_failures=n, substeps=substeps, rounds=repeats + 1)
    sc = mr.scenarios.load(scenario_name, **settings)
    eng = Engine(sc.problem, sc.config)
    key = jax.random.key(0)
    state = eng.init(key)
    test, val = eng.test_set(key), eng.validation_set(key)
    block(state)
    t0 = time.perf_counter()
    state, _, _ = eng._round_fn(state, *eng.round_inputs(key, 0), test, val)
    block(state)
    first = time.perf_counter() - t0
    times = []
    for k in range(1, repeats + 1):
        t0 = time.perf_counter()
        state, diag, _ = eng._round_fn(state, *eng.round_inputs(key, k), test, val)
        block((state, diag))
        times.append(time.perf_counter() - t0)
    steady = statistics.median(times)
    chain_steps = (n_x + n) * substeps
    evals = 2 * n_x * n * substeps  # repair: each design against every failure; predict: each failure against every design
    return {
        "n_designs": n_x,
        "n_failures": n,
        "substeps": substeps,
        "compile_s": max(first - steady, 0.0),
        "round_s": steady,
        "round_s_all": times,
        "chain_steps_per_s": chain_steps / steady,
        "cost_evals_per_s": evals / steady,
        "devices_used": eng.device_count,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="toy-gaussian")
    ap.add_argument("--sizes", default="10,100,1000,10000")
    ap.add_argument("--mode", choices=("both", "failures"), default="both")
    ap.add_argument("--substeps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--set", action="append", metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    ap.add_argument("--max-seconds", type=float, default=120.0, help="stop growing sizes once a round takes longer")
    args = ap.parse_args(argv)
    from mjx_robust.cli import parse_sets

    overrides = parse_sets(args.set or [])
    dev = device_info()
    rows = []
    print(
        f"device: {dev['platform']} / {dev['kind']} x{dev['count']}; scenario {args.scenario}; mode {args.mode}; M={args.substeps}",
        flush=True,
    )
    print(f"{'n_x':>6} {'n_y':>6} {'compile s':>10} {'round s':>10} {'chain-steps/s':>14} {'evals/s':>12}", flush=True)
    out = (
        Path(args.json) if args.json else ROOT / "benchmarks" / "round" / f"bench_round_{dev['platform']}_{args.scenario}_{args.mode}.json"
    )
    for n in [int(s) for s in args.sizes.split(",")]:
        row = time_size(args.scenario, n, args.mode, args.substeps, args.repeats, overrides)
        rows.append(row)
        # rewritten after every size, so a run stopped by a timeout keeps what it measured
        doc = {"device": dev, "versions": versions(), "scenario": args.scenario, "mode": args.mode, "overrides": overrides, "rows": rows}
        io.write_json(out, doc)
        print(
            f"{row['n_designs']:>6} {row['n_failures']:>6} {row['compile_s']:>10.2f} {row['round_s']:>10.4f} "
            f"{row['chain_steps_per_s']:>14.4g} {row['cost_evals_per_s']:>12.4g}",
            flush=True,
        )
        if row["round_s"] > args.max_seconds:
            print(f"stopping: a round took {row['round_s']:.1f} s > {args.max_seconds} s", flush=True)
            break
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
