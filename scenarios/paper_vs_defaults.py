#!/usr/bin/env python
"""The paper's exact Algorithm 1 against the toolkit's defaults, on one scenario and seed.

The toolkit adds four things to the paper's method: the robust repair objective, selection on
held-out prior samples, step-size adaptation and monotone quenching
(``mjx_robust.config.paper_settings()`` turns them off). This runs the scenario twice from the
same seed, once each way, stress-tests both repaired designs (and the initial design, the same
for both) on the same prior samples, and prints the failure rates with their 95 % intervals.

    python scenarios/paper_vs_defaults.py                    # toy-gaussian at its own budget
    python scenarios/paper_vs_defaults.py --scenario search-6v10 --set rounds=100 --stress-samples 20000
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
    ap.add_argument("--method", default=None, help="mala, rmh, gd or dr (default: the scenario's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stress-samples", type=int, default=10_000, help="prior samples of each stress test (default 10000)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for both runs (repeatable)")
    ap.add_argument("--out", default="runs/paper_vs_defaults", help="folder of the two run folders")
    args = ap.parse_args(argv)

    from mjx_robust.cli import parse_sets
    from mjx_robust.config import paper_settings
    from mjx_robust.errors import MjxRobustError
    from mjx_robust.runner import run_scenario, stress_test_run

    settings = {"defaults": {}, "paper": paper_settings()}
    rows = {}
    try:
        for label, extra in settings.items():
            folder = Path(args.out) / f"{args.scenario}-{label}-s{args.seed}"
            overrides = {**parse_sets(args.set), **extra}
            run_scenario(args.scenario, folder, method=args.method, seed=args.seed, overrides=overrides, resume=True, record=False)
            rows[label] = stress_test_run(folder, samples=args.stress_samples, modes=False)
    except MjxRobustError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    before = rows["defaults"].get("before_repair", {})
    if "failure_rate" not in before:
        print(f"{args.scenario} defines no failure: compare the runs' test costs in {args.out}")
        return 0
    print(f"{args.scenario} seed {args.seed}, {args.stress_samples} prior samples, failure rate [95 % interval]:")
    print(f"  {'initial design':22s} {before['failure_rate']:.4g} {_interval(before)}")
    for label, report in rows.items():
        print(f"  {'repaired (' + label + ')':22s} {report['failure_rate']:.4g} {_interval(report)}")
    print(f"run folders: {args.out}")
    return 0


def _interval(report) -> str:
    lo, hi = report.get("failure_rate_ci95") or (float("nan"), float("nan"))
    return f"[{lo:.4g}, {hi:.4g}]"


if __name__ == "__main__":
    sys.exit(main())
