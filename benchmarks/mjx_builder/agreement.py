"""MJX against CPU MuJoCo, per outcome class, for fixed designs of a builder scene at its defaults.

    python benchmarks/mjx_builder/agreement.py SCENARIO OUT.json --samples N [--design NAME=v1,v2,...]...

Each design runs against the same N fresh samples (``mjx_robust.mjx.validate_designs``, seed 0:
``fold_in(key(0), 0xB17)`` per index) on both back ends at the model's own settings. Without
``--design`` the design is the centre of the prior box (every fraction 0.5). Writes the report
(with the wall time) as JSON; ``summarize.py --agreement OUT.json...`` prints the tables.
"""

from mjx_robust import xla_cpu

xla_cpu.apply()

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import mjx_robust as mr  # noqa: E402
from mjx_robust.jsonio import to_json  # noqa: E402
from mjx_robust.mjx import validate_designs  # noqa: E402
from mjx_robust.systems.suite.setup import system_of  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("out")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--design", action="append", default=[], help="NAME=v1,v2,... (the design's entries)")
    args = ap.parse_args(argv)
    spec = mr.scenarios.spec(args.scenario)
    system = system_of(spec.params)
    dx = spec.dims(spec.params)[0]
    designs = {}
    for item in args.design or [f"centre={','.join(['0.5'] * dx)}"]:
        name, _, values = item.partition("=")
        designs[name] = jnp.asarray([float(v) for v in values.split(",")], jnp.float32)
    t0 = time.perf_counter()
    report = validate_designs(system, designs, args.samples, args.seed)
    report.update(
        scenario=args.scenario,
        designs={k: np.asarray(v).tolist() for k, v in designs.items()},
        wall_time_s=time.perf_counter() - t0,
        machine=f"{platform.machine()} {platform.processor() or ''}".strip(),
    )
    with open(args.out, "w") as f:
        json.dump(to_json(report), f, indent=1)
    print(json.dumps({k: report[k]["class_agreement_per_class"] for k in designs}, indent=1))
    print(f"{args.scenario}: {args.samples} samples x {len(designs)} designs in {report['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
