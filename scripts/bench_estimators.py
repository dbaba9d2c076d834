"""Benchmark the failure-probability estimators on rare events with known probabilities.

For each method (mc, is, smc, subset), dimension d and event (``a . y >= t`` at
P = 1e-2 ... 1e-8, and the chi-square tail ``|y|^2 >= r^2`` at the same P), runs
``--repeats`` independent estimates in one compiled call (``estimate_repeats``) with the
same simulator-call budget, and prints a table of the mean relative error
``|p / P - 1|``, the relative bias, the coverage of the 95 % intervals, the simulator
calls and the wall time per estimate. ``is`` builds its proposal from the failure
samples of one ``smc`` run on the same event (its calls are reported, not charged).

    nice -n 10 python scripts/bench_estimators.py --out benchmarks/estimators

writes ``results.json`` (every cell, plus machine and load) into ``--out``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from mjx_robust import xla_cpu

xla_cpu.apply()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from mjx_robust import runfolder as io  # noqa: E402
from mjx_robust.estimate import estimate, estimate_repeats  # noqa: E402
from mjx_robust.systems.toy import rare  # noqa: E402

METHODS = ("mc", "is", "smc", "subset")


def load() -> list[float]:
    try:
        return [float(v) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return []


def cells(dims, probs, kinds):
    for d in dims:
        for kind in kinds:
            for p in probs:
                yield d, kind, p


def run_cell(method, d, kind, p, budget, repeats, key, options):
    problem = rare.rare_event_problem(d)
    design, p_true = rare.linear_design(d, p) if kind == "linear" else rare.sphere_design(d, p)
    extra, pf_calls = {}, 0
    if method == "is":
        pf = estimate(problem, design, jax.random.fold_in(key, 999), "smc", budget, **options.get("smc", {}))
        if pf.n_failures == 0:
            return {"skipped": "the smc run for the proposal found no failure"}
        extra["predicted_failures"], pf_calls = pf, pf.simulator_calls
    t0 = time.perf_counter()
    res = estimate_repeats(problem, design, key, method, budget, repeats, **extra, **options.get(method, {}))
    total = time.perf_counter() - t0
    ps = np.array([r.p for r in res])
    return {
        "p_true": p_true,
        "mean_relative_error": float(np.mean(np.abs(ps / p_true - 1))),
        "relative_bias": float(ps.mean() / p_true - 1),
        "relative_sd": float(ps.std() / p_true),
        "claimed_relative_sd": float(
            np.median(
                [r.diagnostics.get("relative_std_error", r.diagnostics.get("std_error", 0) / r.p if r.p > 0 else np.nan) for r in res]
            )
        ),
        "coverage": float(np.mean([r.covers(p_true) for r in res])),
        "zero_estimates": int(np.sum(ps == 0)),
        "calls_mean": float(np.mean([r.simulator_calls for r in res])),
        "calls_max": int(max(r.simulator_calls for r in res)),
        "gradient_calls_mean": float(np.mean([r.gradient_calls for r in res])),
        "converged": float(np.mean([r.converged for r in res])),
        "wall_per_estimate_s": float(res[0].wall_time),
        "compile_s": float(res[0].compile_time * repeats),
        "total_s": total,
        "proposal_calls": pf_calls,
    }


def fmt_table(rows) -> str:
    head = "| method | d | event | P | mean rel. error | rel. bias | coverage | calls | wall / estimate (s) |"
    out = [head, "|" + "---|" * 9]
    for r in rows:
        c = r["result"]
        if "skipped" in c:
            out.append(f"| {r['method']} | {r['d']} | {r['kind']} | {r['p']:.0e} | skipped: {c['skipped']} | | | | |")
            continue
        out.append(
            f"| {r['method']} | {r['d']} | {r['kind']} | {r['p']:.0e} | {c['mean_relative_error']:.3f} | {c['relative_bias']:+.3f} | "
            f"{c['coverage']:.2f} | {c['calls_mean']:.0f} | {c['wall_per_estimate_s']:.3f} |"
        )
    return "\n".join(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--dims", nargs="+", type=int, default=[2, 10, 100])
    parser.add_argument("--probs", nargs="+", type=float, default=[1e-2, 1e-4, 1e-6, 1e-8])
    parser.add_argument("--kinds", nargs="+", default=["linear", "sphere"], choices=["linear", "sphere"])
    parser.add_argument("--budget", type=int, default=100_000, help="simulator calls per estimate")
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="folder for results.json")
    args = parser.parse_args(argv)
    options = {"smc": {}, "subset": {}, "is": {}, "mc": {}}
    info = {
        "command": "python scripts/bench_estimators.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
        "load_before": load(),
        "budget": args.budget,
        "repeats": args.repeats,
    }
    rows = []
    key = jax.random.key(args.seed)
    for i, (d, kind, p) in enumerate(cells(args.dims, args.probs, args.kinds)):
        for method in args.methods:
            result = run_cell(method, d, kind, p, args.budget, args.repeats, jax.random.fold_in(key, i), options)
            row = {"method": method, "d": d, "kind": kind, "p": p, "result": result}
            rows.append(row)
            print(fmt_table([row]).splitlines()[-1], flush=True)
            if args.out is not None:  # after every cell, so a long run can be read (and stopped) midway
                args.out.mkdir(parents=True, exist_ok=True)
                io.write_json(args.out / "results.json", {**info, "cells": rows, "complete": False})
    info["load_after"] = load()
    info["cells"] = rows
    print()
    print(fmt_table(rows))
    print(f"\nload average before {info['load_before']}, after {info['load_after']}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        io.write_json(args.out / "results.json", {**info, "complete": True})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
