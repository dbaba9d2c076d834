"""Where push-franka's compile time goes: trace, lower and XLA compile of its MJX functions.

For each case the function is jitted and taken through JAX's ahead-of-time stages
(``trace`` -> ``lower`` -> ``compile``), each timed; the HLO instruction counts before
(StableHLO ops of the lowering) and after XLA's optimisation (instructions of the compiled
module) are counted. Cases (``--cases``, comma-separated):

* ``step``: one physics step (``PushEpisode.step``) alone;
* ``primal``: the batched episode's outcome (``--batch`` episodes);
* ``grad2`` / ``grad7``: the batched value and gradient of the cost w.r.t. the design only
  (2 forward-mode directions) / w.r.t. design and object (7 directions);
* ``lanes``: the host call's compiled episode (``physics_call=host``: ``physics_chunk`` lanes of
  value and one tangent), the only MJX compile of a round in that mode;
* ``round``: the engine's whole round (``Engine._round``) at ``--round-size`` K,M,n (MALA,
  the scenario's defaults otherwise).

``--steps`` sets the episode length(s) (comma-separated, to see compile time against length).
Writes one JSON (``--out``) with every row, the machine and its load.

    python scripts/push_compile_profile.py --cases step,primal,grad2,grad7 --out /tmp/prof.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import time

from mjx_robust.xla_cpu import cpu_xla_flags

os.environ["XLA_FLAGS"] = cpu_xla_flags(os.environ.get("XLA_FLAGS"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402


def _count_ops(text: str) -> int:
    return sum(1 for line in text.splitlines() if re.match(r"\s*(ROOT )?%?[\w.\-]+ = ", line))


def _count_stablehlo(text: str) -> int:
    return sum(1 for line in text.splitlines() if "= stablehlo." in line or "stablehlo.while" in line)


def profile(name, fn, args, extra=None, run=True):
    t0 = time.perf_counter()
    traced = (fn if hasattr(fn, "trace") else jax.jit(fn)).trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    t4 = t5 = t3
    if run:
        jax.block_until_ready(compiled(*args))
        t4 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        t5 = time.perf_counter()
    try:
        hlo_after = _count_ops(compiled.as_text())
    except Exception:  # pragma: no cover - as_text may be unavailable
        hlo_after = None
    row = {
        "case": name,
        "trace_s": round(t1 - t0, 2),
        "lower_s": round(t2 - t1, 2),
        "compile_s": round(t3 - t2, 2),
        "first_run_s": round(t4 - t3, 3) if run else None,
        "run_s": round(t5 - t4, 3) if run else None,
        "jaxpr_eqns": len(traced.jaxpr.eqns) if hasattr(traced, "jaxpr") else None,
        "stablehlo_ops": _count_stablehlo(lowered.as_text()),
        "hlo_ops_optimized": hlo_after,
        **(extra or {}),
    }
    print(json.dumps(row), flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="step,primal,grad2,grad7")
    ap.add_argument("--steps", default="100", help="episode length(s) in steps, comma-separated")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--iterations", default=None, help="solver iterations override(s), comma-separated")
    ap.add_argument("--round-size", default="10,10,10", help="K,M,n for the round case")
    ap.add_argument("--round-method", default="mala")
    ap.add_argument("--set", action="append", default=[], help="scenario override key=value")
    ap.add_argument("--no-run", dest="run", action="store_false", help="compile only (no executions)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    from mjx_robust.cli import parse_sets
    from mjx_robust.config import RunConfig
    from mjx_robust.engine import Engine
    from mjx_robust.systems.push.scenarios import make_problem, make_push

    overrides = parse_sets(args.set)
    rows = []
    iters = [None] if args.iterations is None else [int(v) for v in args.iterations.split(",")]
    for it in iters:
        ov = dict(overrides)
        if it is not None:
            ov["iterations"] = it
        setup = make_push(ov)
        problem = make_problem(ov)
        ep = setup.episode
        for n_steps in (int(s) for s in args.steps.split(",")):
            extra = {"n_steps": n_steps, "iterations": setup.scene.mj_model.opt.iterations, "batch": args.batch}
            inputs = jnp.tile(jnp.asarray([[0.05, 12.0, 0.15, 0.15, 0.5, 0.4, 0.06]], jnp.float32), (args.batch, 1))
            key_x, key_y = jax.random.split(jax.random.key(0))
            xs = jax.vmap(problem.design_prior.sample)(jax.random.split(key_x, args.batch))
            ys = jax.vmap(problem.failure_prior.sample)(jax.random.split(key_y, args.batch))
            for case in args.cases.split(","):
                if case == "step":
                    s0 = ep.initial_state(inputs[0])
                    rows.append(profile("step", lambda s, v, ep=ep: ep.step(s, v, jnp.float32(0.1)), (s0, inputs[0]), extra))
                elif case == "primal":
                    rows.append(profile("primal", jax.vmap(lambda v, ep=ep, n=n_steps: ep.outcome(v, n_steps=n)), (inputs,), extra))
                elif case in ("grad2", "grad7"):

                    def cost(x, y, n_steps=n_steps, setup=setup, ep=ep):
                        z, f = setup.plan(x, y)
                        from mjx_robust.systems.push.episode import Outcome, cost_from_outcome

                        p = jnp.stack([z, f])
                        o = y[:5]
                        tilt, disp = ep.outcome_vjp(n_steps)(p, o)
                        return cost_from_outcome(Outcome(tilt, disp), ep.task)

                    argnums = 0 if case == "grad2" else (0, 1)
                    fn = jax.vmap(jax.value_and_grad(cost, argnums=argnums))
                    rows.append(profile(case, fn, (xs, ys), extra))
                elif case == "lanes":  # the host call's compiled episode (physics_call=host)
                    c = setup.scene.config.physics_chunk
                    lanes = jnp.tile(inputs[:1], (c, 1))
                    dirs = jnp.tile(jnp.eye(7, dtype=jnp.float32)[:1], (c, 1))
                    rows.append(profile("lanes", ep._lanes_fn(n_steps), (lanes, dirs), {**extra, "chunk": c}, run=args.run))
                elif case == "round":
                    k_, m_, n_ = (int(v) for v in args.round_size.split(","))
                    cfg = RunConfig(
                        method=args.round_method,
                        rounds=k_,
                        substeps=m_,
                        n_designs=n_,
                        n_failures=n_,
                        test_samples=100,
                        step_size_failure=1e-4,
                    )
                    eng = Engine(problem, cfg)
                    key = jax.random.key(0)
                    state = eng.init(key)
                    test_ys = eng.test_set(key)
                    rargs = (state, *eng.round_inputs(key, 0), test_ys, eng.validation_set(key))
                    info = {**extra, "K_M_n": args.round_size, "method": args.round_method, "host_call": ep.uses_host_call()}
                    rows.append(profile("round", eng._round, rargs, info, run=args.run))
                else:
                    raise SystemExit(f"unknown case {case}")
    if args.out:
        doc = {
            "command": " ".join(sys.argv),
            "machine": {"node": platform.node(), "cpus": os.cpu_count(), "load_after": os.getloadavg(), "jax": jax.__version__},
            "xla_flags": os.environ.get("XLA_FLAGS"),
            "rows": rows,
        }
        tmp = args.out + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(doc, fh, indent=1)
        os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
