#!/usr/bin/env python
"""The paper's hardware protocol on the hardware-size search-evasion game (3 seekers, 5 hiders).

1. Hold an initial search pattern fixed and predict the hiders' evasion paths against it
   (``predict_failures``): the failure modes of the unrepaired plan.
2. Predict and repair (``predict_and_repair``): a search pattern that leaves fewer hiding places,
   with the failures predicted against it.
3. Stress-test both plans on random hider paths, and write a rerun recording that draws both.

    python scenarios/hardware_search.py [--rounds 30] [--seed 0] [--out runs/hardware_search]

The paper ran K = 100 rounds (its plan took 41 s); ``--rounds 100`` reproduces that budget.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

import mjx_robust as mr
from mjx_robust import runfolder as io
from mjx_robust.recording import recording
from mjx_robust.scenarios import Artifacts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stress-samples", type=int, default=10_000)
    ap.add_argument("--out", default="runs/hardware_search")
    args = ap.parse_args(argv)
    out = Path(args.out)

    scenario = mr.scenarios.load("search-3v5", rounds=args.rounds, quench_rounds=min(25, args.rounds // 4))
    problem, config = scenario.problem, scenario.config
    key = jax.random.key(args.seed)
    k_plan, k_predict, k_repair, k_stress = jax.random.split(key, 4)
    initial_plan = problem.design_prior.sample(k_plan)

    t0 = time.perf_counter()
    before = mr.predict_failures(problem, initial_plan, k_predict, config)
    t_predict = time.perf_counter() - t0
    t0 = time.perf_counter()
    after = mr.predict_and_repair(problem, k_repair, config)
    t_repair = time.perf_counter() - t0

    report = {
        "scenario": scenario.name,
        "rounds": args.rounds,
        "seed": args.seed,
        "predict_only_wall_s": t_predict,
        "predict_and_repair_wall_s": t_repair,
        "initial_plan": mr.stress_test(problem, initial_plan, k_stress, n=args.stress_samples, predicted_failures=before.failures),
        "repaired_plan": mr.stress_test(problem, after.design, k_stress, n=args.stress_samples, predicted_failures=after.failures),
    }
    io.write_json(out / "hardware_search.json", report)
    with recording(out / "failures.rrd"):
        scenario.record(Artifacts(initial_plan, before.failures, after.design, after.failures, after.history))
    for name in ("initial_plan", "repaired_plan"):
        r = report[name]
        print(
            f"{name:14s} predicted worst {r['predicted']['max']:+.3f}  observed q99 {r['observed']['q99']:+.3f}  "
            f"failure rate {r['failure_rate']:.3f}"
        )
    print(f"predict-only {t_predict:.1f} s, predict-and-repair {t_repair:.1f} s -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
