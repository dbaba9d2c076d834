#!/usr/bin/env python
"""The paper's power-grid stress-test table from finished run folders.

    python benchmarks/grid_table.py grid-14 [--runs runs] [--methods mala,rmh,gd,dr] [--out benchmarks/grid-14_table.json]

Reads ``runs/SCENARIO/METHOD-sSEED/{summary,stress_test,populations}`` (from
``scripts/run_matrix.py``) and prints, per method (mean over seeds [min, max]):
worst case predicted (max cost over the final predicted failures), worst case
observed (max over the stress samples), P(observed worse than predicted), the
design's generation cost at the prior's mode of the line states (``y = mu``: every
line at ``sigmoid(mu)`` of its admittance; ``cost_unit`` $/h, 1e4 $/h by default) and
its total constraint violation there (p.u.), the stress-test failure rate, and the
final test cost. ``--finite-max`` recomputes the stress costs of the runs with samples that have no
power-flow solution, to report the worst finite cost next to their number.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("--runs", default=str(ROOT / "runs"))
    ap.add_argument("--methods", default="mala,rmh,gd,dr")
    ap.add_argument("--out", default=None)
    ap.add_argument("--finite-max", action="store_true", help="recompute the stress costs for the worst finite observed cost")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from mjx_robust import runfolder as io
    from mjx_robust.runner import STRESS_KEY_SALT, load_run
    from mjx_robust.systems.grid.scenarios import dispatch_problem
    from mjx_robust.stress import stress_costs

    rows = []
    for method in args.methods.split(","):
        for folder in sorted((Path(args.runs) / args.scenario).glob(f"{method}-s*")):
            if not (folder / "summary.json").exists() or not (folder / "stress_test.json").exists():
                continue
            summary, scenario, pops = load_run(folder)
            stress = io.read_json(folder / "stress_test.json")
            d = dispatch_problem(scenario.params)
            design = io.unflatten_tree(pops, "design", scenario.problem.design_shape())
            # at the prior's mode y = mu (every line at sigmoid(mu) = 84 % admittance for p = 0.05): the typical network
            mode = scenario.problem.failure_prior.loc
            typical = jax.jit(d.evaluate)(jax.tree.map(jnp.asarray, design), mode)
            worst = stress["observed"]["max"]
            worst = float("inf") if worst is None else float(worst)  # JSON null = a non-finite cost (no power-flow solution)
            finite_worst = worst
            if args.finite_max and stress["nonfinite"] > 0:  # else the max is already finite
                key = jax.random.fold_in(jax.random.key(int(stress["stress_seed"])), STRESS_KEY_SALT)
                costs = stress_costs(scenario.problem, design, key, int(stress["samples"]))
                finite_worst = float(np.max(costs[np.isfinite(costs)]))
            rows.append(
                {
                    "method": method,
                    "seed": summary["seed"],
                    "predicted_worst": float("inf")
                    if stress["predicted"]["max"] is None
                    else stress["predicted"]["max"],  # null: a predicted failure without a power-flow solution
                    "observed_worst": worst,
                    "observed_worst_finite": finite_worst,
                    "p_observed_worse": stress["p_worse_than_predicted"],
                    "generation_cost": float(typical["generation_cost"]),
                    "mode_violation_pu": float(typical["violation"]),
                    "failure_rate": stress["failure_rate"],
                    "nonfinite": stress["nonfinite"],
                    "observed_mean": stress["observed"]["mean"],
                    "observed_q99": stress["observed"]["q99"],
                    "test_cost_final": summary["final"]["test_cost_mean"],
                    "wall_time_s": summary["wall_time_s"],
                    "stress_samples": stress["samples"],
                    "failure_level": summary["failure_level"],
                }
            )
    if not rows:
        print(f"no finished, stress-tested runs under {args.runs}/{args.scenario}", file=sys.stderr)
        return 1
    keys = [
        "predicted_worst",
        "observed_q99",
        "observed_worst_finite",
        "nonfinite",
        "p_observed_worse",
        "generation_cost",
        "mode_violation_pu",
        "failure_rate",
        "test_cost_final",
        "wall_time_s",
    ]
    lines = [
        f"| method | seeds | {' | '.join(keys)} |",
        "|---|---|" + "---|" * len(keys),
    ]
    per_method = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == method]
        agg = {
            k: (float(np.mean([r[k] for r in sel])), float(np.min([r[k] for r in sel])), float(np.max([r[k] for r in sel]))) for k in keys
        }
        per_method[method] = agg
        cells = [f"{m:.4g} [{lo:.4g}, {hi:.4g}]" for m, lo, hi in agg.values()]
        lines.append(f"| {method} | {len(sel)} | " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    print(table)
    print("\nper run:")
    for r in rows:
        print(json.dumps(r))
    if args.out:
        io.write_json(args.out, {"scenario": args.scenario, "rows": rows, "per_method": per_method, "markdown": table})
    return 0


if __name__ == "__main__":
    sys.exit(main())
