#!/usr/bin/env python
"""Where a round's time goes, for one scenario: the round against its pieces, and XLA options.

    python scripts/profile_engine.py SCENARIO [--set key=value ...] [--repeats 5]
        [--options '{"xla_backend_optimization_level": 1}' ...] [--trace DIR] [--json PATH]

Prints (all times: minimum over ``--repeats`` calls, after one warm-up call):

* the round function (``Engine._round``) compiled ahead of time: compile s and run s, once
  per ``--options`` dict (XLA compiler options for that executable alone; ``{}`` = defaults);
* the pieces of a round on the chains' current populations: the cost of every
  (design, failure) pair (values), the repair gradient (each design against every failure,
  what one design-chain step costs) and the predict gradient (each failure against every
  design), the test-set evaluation; and, from them, the round's estimate
  ``(M + 1) * (repair + predict gradient) + test`` against its measured time;
* with ``--trace DIR``, a ``jax.profiler`` trace of two steady rounds (open in Perfetto /
  TensorBoard).

The search-evasion lines of ``benchmarks/speed/README.md`` come from this script.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from mjx_robust import xla_cpu

xla_cpu.apply()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import mjx_robust as mr  # noqa: E402
from mjx_robust.engine import Engine  # noqa: E402

PRESETS = {"search-6v10-ref": ("search-6v10", {"width": "6.4", "height": "4.0", "duration": "50", "tempering": "0"})}


def timed(fn, *args, repeats=5):
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--options", action="append", default=None, help="JSON dict of XLA compiler options (repeatable)")
    ap.add_argument("--trace", help="write a jax.profiler trace of two steady rounds here")
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args(argv)
    name, sets = PRESETS.get(args.scenario, (args.scenario, {}))
    from mjx_robust.cli import parse_sets

    sets = {**sets, **parse_sets(args.set)}
    sc = mr.scenarios.load(name, **sets)
    cfg, problem = sc.config, sc.problem
    eng = Engine(problem, cfg)
    key = jax.random.key(0)
    state, test = eng.init(key), (eng.test_set(key), eng.validation_set(key))
    inputs = eng.round_inputs(key, 1)
    out = {"scenario": args.scenario, "sets": sets, "load": os.getloadavg(), "device": str(jax.devices()[0]), "options": []}
    print(f"{args.scenario}: n_x={cfg.n_designs} n_y={cfg.n_failures} M={cfg.substeps} test={cfg.test_samples}; load {os.getloadavg()}")

    for opts in [json.loads(o) for o in (args.options or ["{}"])]:
        fn = jax.jit(eng._round, compiler_options=opts or None)
        t0 = time.perf_counter()
        compiled = fn.lower(state, *inputs, *test).compile()
        compile_s = time.perf_counter() - t0
        run_s = timed(compiled, state, *inputs, *test, repeats=args.repeats)
        out["options"].append({"options": opts, "compile_s": compile_s, "round_s": run_s})
        print(f"  round, options {opts}: compile {compile_s:.2f} s, run {run_s:.4f} s", flush=True)

    xs, ys = state.designs, state.failures
    value = problem.value
    pair = jax.jit(lambda xs, ys: jax.vmap(lambda x: jax.vmap(lambda y: value(x, y))(ys))(xs))
    repair = jax.jit(jax.vmap(jax.grad(lambda x, ys: jnp.mean(jax.vmap(lambda y: value(x, y))(ys))), in_axes=(0, None)))
    predict = jax.jit(jax.vmap(jax.grad(lambda y, xs: jnp.min(jax.vmap(lambda x: value(x, y))(xs))), in_axes=(0, None)))
    best = jax.tree.map(lambda leaf: leaf[0], xs)
    test_fn = jax.jit(lambda x, ys: jax.vmap(lambda y: problem.evaluate(x, y))(ys))
    pieces = {
        "pair_values_s": timed(pair, xs, ys, repeats=args.repeats),
        "repair_grad_s": timed(repair, xs, ys, repeats=args.repeats),
        "predict_grad_s": timed(predict, ys, xs, repeats=args.repeats),
        "test_eval_s": timed(test_fn, best, test[0], repeats=args.repeats),
    }
    estimate = (cfg.substeps + 1) * (pieces["repair_grad_s"] + pieces["predict_grad_s"]) + pieces["test_eval_s"]
    pieces["estimate_round_s"] = estimate
    out["pieces"] = pieces
    for k, v in pieces.items():
        print(f"  {k}: {v:.4f}")
    if args.trace:
        compiled = jax.jit(eng._round).lower(state, *inputs, *test).compile()
        jax.block_until_ready(compiled(state, *inputs, *test))
        with jax.profiler.trace(args.trace):
            for _ in range(2):
                jax.block_until_ready(compiled(state, *inputs, *test))
        print(f"  trace in {args.trace}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
