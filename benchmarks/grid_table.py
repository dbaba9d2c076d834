#!/usr/bin/env python
"""The paper's power-grid stress-test table from finished run folders.

    python benchmarks/grid_table.py grid-14 [--runs runs] [--methods mala,rmh,gd,dr] [--out benchmarks/grid-14_table.json]

Reads ``runs/SCENARIO/METHOD-sSEED/{summary,stress_test,populations}`` (from
``scripts/run_matrix.py``) and prints, per method (mean over seeds [min, max]):
worst case predicted (max cost over the final predicted failures), worst case
observed (max over the stress samples), P(observed worse than predicted), the
design's generation cost on the intact network (``cost_unit`` $/h; 1e4 $/h by
default) and its total constraint violation there (p.u.), the stress-test failure
rate, and the final test cost.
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
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from mjx_robust import results as io
    from mjx_robust.runner import load_run
    from mjx_robust.scenarios.grid import dispatch_problem

    rows = []
    for method in args.methods.split(","):
        for folder in sorted((Path(args.runs) / args.scenario).glob(f"{method}-s*")):
            if not (folder / "summary.json").exists() or not (folder / "stress_test.json").exists():
                continue
            summary, scenario, pops = load_run(folder)
            stress = io.read_json(folder / "stress_test.json")
            d = dispatch_problem(scenario.params)
            design = io.unflatten_tree(pops, "design", scenario.problem.design_shape())
            intact = jax.jit(lambda x: d.evaluate(x, None, jnp.ones(d.network.n_line)))(jax.tree.map(jnp.asarray, design))
            rows.append(
                {
                    "method": method,
                    "seed": summary["seed"],
                    "predicted_worst": stress["predicted"]["max"],
                    "observed_worst": stress["observed"]["max"],
                    "p_observed_worse": stress["p_worse_than_predicted"],
                    "generation_cost": float(intact["generation_cost"]),
                    "intact_violation_pu": float(intact["violation"]),
                    "failure_rate": stress["failure_rate"],
                    "nonfinite": stress["nonfinite"],
                    "observed_mean": stress["observed"]["mean"],
                    "test_cost_final": summary["final"]["test_cost_mean"],
                    "wall_time_s": summary["wall_time_s"],
                    "stress_samples": stress["samples"],
                    "failure_level": summary["failure_level"],
                }
            )
    if not rows:
        print(f"no finished, stress-tested runs under {args.runs}/{args.scenario}", file=sys.stderr)
        return 1
    keys = ["predicted_worst", "observed_worst", "p_observed_worse", "generation_cost", "intact_violation_pu", "failure_rate", "test_cost_final", "wall_time_s"]
    lines = [
        f"| method | seeds | {' | '.join(keys)} |",
        "|---|---|" + "---|" * len(keys),
    ]
    per_method = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == method]
        agg = {k: (float(np.mean([r[k] for r in sel])), float(np.min([r[k] for r in sel])), float(np.max([r[k] for r in sel]))) for k in keys}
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
