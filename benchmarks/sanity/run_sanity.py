"""The sanity table of every scenario (benchmarks/sanity/README.md).

    PYTHONPATH=$PWD python benchmarks/sanity/run_sanity.py --samples 10000 --out benchmarks/sanity/sanity_cpu_n1e4.json

Each scenario's row is ``mjx_robust.paper.sanity.sanity`` at its defaults (the run's initial design for
seed 0); the grid cases get a second row for the case's own dispatch (``nominal_design``), and the
search cases in the paper's 3.2 x 2.0 m arena one each (the option the defaults replaced). The JSON
is rewritten after every row.
"""

from __future__ import annotations

import argparse
import os
import platform

import jax

from mjx_robust.paper import sanity
from mjx_robust.runfolder import write_json

ROWS = [
    ("search-3v5", {}, None),
    ("grid-14", {}, None),
    ("grid-14", {}, "nominal"),
    ("search-6v10", {}, None),
    ("search-6v10", {"width": 3.2, "height": 2.0}, None),
    ("formation-5", {}, None),
    ("grid-57", {}, None),
    ("grid-57", {}, "nominal"),
    ("search-12v20", {}, None),
    ("search-12v20", {"width": 3.2, "height": 2.0}, None),
    ("formation-10", {}, None),
    ("f16-gcas", {}, None),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--grad-points", type=int, default=3)
    ap.add_argument("--only", default="", help="comma-separated scenario names (default: all rows)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    only = {s for s in args.only.split(",") if s}
    meta = {"host": platform.node(), "jax": jax.__version__, "device": str(jax.devices()[0]), "samples": args.samples}
    rows = []
    print(sanity.MARKDOWN_HEADER, flush=True)
    for name, over, design in ROWS:
        if only and name not in only:
            continue
        x = None
        if design == "nominal":
            from mjx_robust import scenarios
            from mjx_robust.systems.grid.scenarios import dispatch_problem

            x = dispatch_problem(scenarios.load(name, **over).params).nominal_design()
        row = sanity.sanity(name, n=args.samples, grad_points=args.grad_points, overrides=over, design=x, design_label=design or "initial")
        row["load_after"] = os.getloadavg()
        rows.append(row)
        print(sanity.markdown_row(row), flush=True)
        write_json(args.out, {"meta": meta, "band": list(sanity.BAND), "rows": rows})


if __name__ == "__main__":
    main()
