"""How often do prior designs tip, push through or get stuck, on MJX and on CPU MuJoCo, per object prior?

For each object-prior variant (``--variants``: ``name:key=lo,hi;key=lo,hi|name2:...``, keys of
:class:`~mjx_robust.systems.push.policy.ObjectPrior`), the first ``--designs`` designs of the
engine's initial population (seed ``--seed``, as ``mjx-robust run`` draws them) plan pushes for
``--objects`` fresh prior objects; every episode runs in MJX (batched, one compile for all
variants) and on CPU MuJoCo at validation's accurate settings (worker processes). Reports the
class rates (clear / tipped / stuck) per back end and the per-class agreement.

    python scripts/push_tipping.py --variants "paper:|bottle:radius=0.03,0.08" --out /tmp/tip.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

from mjx_robust.xla_cpu import cpu_xla_flags

os.environ["XLA_FLAGS"] = cpu_xla_flags(os.environ.get("XLA_FLAGS"))

import jax  # noqa: E402
import numpy as np  # noqa: E402


def _variant(text):
    name, _, rest = text.partition(":")
    from mjx_robust.cli import parse_sets

    return name.strip(), parse_sets(filter(None, rest.split(";")))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", default="paper:")
    ap.add_argument("--designs", type=int, default=3)
    ap.add_argument("--objects", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], help="scenario override for every variant")
    ap.add_argument("--no-cpu", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    from mjx_robust.cli import parse_sets
    from mjx_robust.config import RunConfig
    from mjx_robust.engine import Engine
    from mjx_robust.systems.push.episode import OUTCOMES
    from mjx_robust.systems.push.scenarios import make_problem, make_push
    from mjx_robust.systems.push.validate import compare, cpu_outcomes, mjx_outcomes, plans, sample_objects

    base = parse_sets(args.set)
    report = {"command": " ".join(sys.argv), "variants": {}}
    for text in args.variants.split("|"):
        name, over = _variant(text)
        params = {**base, **over}
        setup = make_push(params)
        problem = make_problem(params)
        eng = Engine(problem, RunConfig(n_designs=max(args.designs, 1), n_failures=2, rounds=1))
        designs = eng.init(jax.random.key(args.seed)).designs
        ys = sample_objects(setup, jax.random.fold_in(jax.random.key(args.seed), 0x71F), args.objects)
        rows = []
        for i in range(args.designs):
            design = jax.tree.map(lambda leaf, i=i: leaf[i], designs)
            pl = plans(setup, design, ys)
            t0 = time.perf_counter()
            mjx = mjx_outcomes(setup, pl, ys, batch=args.objects)
            t_mjx = time.perf_counter() - t0
            row = {"design": i, "plan_mean": pl.mean(axis=0).tolist(), "mjx_seconds": round(t_mjx, 1)}
            if not args.no_cpu:
                t0 = time.perf_counter()
                (cpu,) = cpu_outcomes(setup, [pl], ys, setup.params.cpu)
                row["cpu_seconds"] = round(time.perf_counter() - t0, 1)
                row.update(compare(setup, cpu, mjx))
            else:
                from mjx_robust.systems.push.episode import classify

                codes = classify(mjx, setup.episode.task)
                row["mjx"] = {f"{c}_rate": float(np.mean(codes == k)) for k, c in enumerate(OUTCOMES)}
            rows.append(row)
            print(name, json.dumps({k: row.get(k) for k in ("design", "cpu", "mjx", "class_agreement")}), flush=True)
        report["variants"][name] = {"overrides": over, "objects": args.objects, "rows": rows}
    report["machine"] = {"node": platform.node(), "cpus": os.cpu_count(), "load_after": os.getloadavg()}
    if args.out:
        tmp = args.out + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(report, fh, indent=1)
        os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
