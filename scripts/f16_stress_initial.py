#!/usr/bin/env python
"""Stress-test the *initial* designs of f16-gcas runs, and the reference GCAS alone.

    python scripts/f16_stress_initial.py [--runs runs/f16-gcas] [--samples 100000]
        [--out benchmarks/f16_initial_stress.json]

For every finished run folder under ``--runs`` this evaluates the run's initial
design (``populations.npz: initial_design``, the best of the initial prior
population, i.e. the controller before repair) against ``--samples`` prior
initial conditions — the same samples ``mjx-robust stress-test`` draws for that
run's seed — and compares it with the failures predicted for it
(``before_failures``). It also stress-tests the reference GCAS with no residual
once (seed 0's samples). Writes one JSON with every report and prints a table.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_robust import results as io  # noqa: E402
from mjx_robust.f16 import policy  # noqa: E402
from mjx_robust.runner import STRESS_KEY_SALT, RunFolder, load_run  # noqa: E402
from mjx_robust.scenarios import f16 as f16_scenario  # noqa: E402
from mjx_robust.stress import stress_test  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=str(ROOT / "runs" / "f16-gcas"))
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "f16_initial_stress.json"))
    args = ap.parse_args()

    reports = {}
    folders = sorted(p for p in Path(args.runs).glob("*") if RunFolder(p).summary.exists())
    for folder in folders:
        summary, scenario, pops = load_run(folder)
        problem = scenario.problem
        design = io.unflatten_tree(pops, "initial_design", problem.design_shape())
        predicted = None
        if "before_failures/0" in pops:
            predicted = io.unflatten_tree(pops, "before_failures", problem.failure_shape())
        key = jax.random.fold_in(jax.random.key(int(summary["seed"])), STRESS_KEY_SALT)
        t0 = time.perf_counter()
        rep = stress_test(problem, design, key, n=args.samples, batch=args.batch, predicted_failures=predicted)
        rep["wall_time_s"] = time.perf_counter() - t0
        rep["threshold_ft"] = float(policy.threshold_ft(design, f16_scenario.settings(scenario.params)[1]))
        reports[folder.name] = rep
        print(
            f"{folder.name}: initial design failure rate {rep['failure_rate']:.4f} "
            f"(95% CI {rep['failure_rate_ci95'][0]:.4f}-{rep['failure_rate_ci95'][1]:.4f}), "
            f"observed worst {rep['observed']['max']:.2f}, predicted worst {rep.get('predicted', {}).get('max', float('nan')):.2f}",
            flush=True,
        )

    # the reference GCAS alone: the residual's output layer set to zero
    from mjx_robust.scenarios import load

    scenario = load("f16-gcas")
    pol = f16_scenario.settings(scenario.params)[1]
    key = jax.random.fold_in(jax.random.key(0), STRESS_KEY_SALT)
    t0 = time.perf_counter()
    rep = stress_test(scenario.problem, policy.zero_residual_design(pol), key, n=args.samples, batch=args.batch)
    rep["wall_time_s"] = time.perf_counter() - t0
    reports["gcas-only"] = rep
    print(
        f"reference GCAS alone: failure rate {rep['failure_rate']:.4f} "
        f"(95% CI {rep['failure_rate_ci95'][0]:.4f}-{rep['failure_rate_ci95'][1]:.4f}), observed worst {rep['observed']['max']:.2f}"
    )
    io.write_json(args.out, {"samples": args.samples, "reports": reports})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
