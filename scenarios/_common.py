"""What the paper-experiment scripts share: their command line (not a second implementation:
everything else is :func:`mjx_robust.experiments.reproduce`)."""

from __future__ import annotations

import argparse
import sys

from mjx_robust import xla_cpu

xla_cpu.apply()  # CPU work-arounds before JAX starts (mjx_robust/xla_cpu.py)


def experiment(doc: str, scenarios: list[str], choices: list[str] | None = None, argv=None) -> int:
    from mjx_robust.cli import parse_sets
    from mjx_robust.errors import MjxRobustError
    from mjx_robust.experiments import reproduce

    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", default=",".join(scenarios), help=f"comma-separated, of {', '.join(choices or scenarios)}")
    ap.add_argument("--methods", default="mala,rmh,gd,dr")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--runs", default="runs", help="folder of the run folders (resumable)")
    ap.add_argument("--out", default=None, help="report folder (default: RUNS/report-NAME)")
    ap.add_argument("--quick", action="store_true", help="tiny sizes, to see it work in a minute")
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time (one process each)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="override for every run")
    args = ap.parse_args(argv)
    names = [s for s in args.scenarios.split(",") if s]
    out = args.out or f"{args.runs}/report-{names[0].split('-')[0]}{'-quick' if args.quick else ''}"
    try:
        reproduce(
            names,
            methods=args.methods,
            seeds=args.seeds,
            runs=args.runs,
            out=out,
            overrides=parse_sets(args.set or []),
            quick=args.quick,
            jobs=args.jobs,
            title=doc.strip().splitlines()[0],
        )
    except MjxRobustError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
