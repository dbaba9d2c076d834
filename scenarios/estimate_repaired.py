#!/usr/bin/env python
"""How likely the repaired design is to fail, by rare-event estimation, and its failure modes to replay.

Predicts and repairs a scenario into a run folder, then estimates the repaired design's
probability of failure twice with the same budget of simulator calls: by plain Monte Carlo
and by sequential Monte Carlo towards the failure set (``mjx_robust.estimate``). The SMC
estimate's failures are sorted into failure modes, and one representative of each is drawn
in ``modes.rrd`` in the run folder (open it with ``rerun``).

    python scenarios/estimate_repaired.py                    # toy-gaussian, 20,000 calls each
    python scenarios/estimate_repaired.py --scenario search-3v5 --budget 50000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mjx_robust import xla_cpu

xla_cpu.apply()  # CPU work-arounds before JAX starts (mjx_robust/xla_cpu.py)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="toy-gaussian", help="a name from `mjx-robust list` (default toy-gaussian)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=int, default=20_000, help="simulator calls of each estimate (default 20000)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for the run (repeatable)")
    ap.add_argument("--out", default=None, help="run folder (default runs/estimate_repaired/SCENARIO-sSEED)")
    args = ap.parse_args(argv)

    from mjx_robust.cli import parse_sets
    from mjx_robust.errors import MjxRobustError
    from mjx_robust.runner import estimate_run, run_scenario

    folder = Path(args.out or f"runs/estimate_repaired/{args.scenario}-s{args.seed}")
    try:
        run_scenario(args.scenario, folder, seed=args.seed, overrides=parse_sets(args.set), resume=True, record=False)
        mc = estimate_run(folder, method="mc", budget=args.budget, modes=False, record=False)
        smc = estimate_run(folder, method="smc", budget=args.budget, record=True)  # estimate.json and modes.rrd
    except MjxRobustError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"P(failure) of the repaired design of {args.scenario} seed {args.seed} [95 % interval]:")
    for r in (mc, smc):
        lo, hi = r["interval"]
        print(f"  {r['method']:4s} {r['p']:.4g} [{lo:.4g}, {hi:.4g}]  ({r['simulator_calls']} simulator calls, {r['wall_time_s']:.1f} s)")
    modes = smc.get("modes")
    if modes:
        print(f"  {modes['generic']['count']} failure mode(s) among the SMC failures; one of each drawn in {folder / 'modes.rrd'}")
    else:
        print("  no failures among the SMC samples: no failure modes to draw")
    return 0


if __name__ == "__main__":
    sys.exit(main())
