"""Share of random (seeker plan, hider plan) pairs in which some hider escapes, per arena and horizon.

    PYTHONPATH=$PWD python benchmarks/search/escape_rates.py --n 2000 --out benchmarks/search/escape_rates.json

Both plans are drawn from the scenario's priors (uniform over the arena); a hider escapes when its
exact closest approach to every seeker over the game exceeds the sensing range r.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import numpy as np

import mjx_robust as mr
from mjx_robust.stress import wilson_interval

CASES = [
    ("search-3v5", {}),
    ("search-3v5", {"duration": 50.0}),
    ("search-6v10", {"width": 3.2, "height": 2.0, "duration": 100.0}),
    ("search-6v10", {"width": 3.2, "height": 2.0, "duration": 50.0}),
    ("search-6v10", {"width": 6.4, "height": 4.0, "duration": 100.0}),
    ("search-6v10", {"width": 6.4, "height": 4.0, "duration": 50.0}),
    ("search-12v20", {"width": 3.2, "height": 2.0, "duration": 100.0}),
    ("search-12v20", {"width": 12.8, "height": 4.0, "duration": 100.0}),
    ("search-12v20", {"width": 12.8, "height": 4.0, "duration": 50.0}),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=250)
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    rows = []
    for name, over in CASES:
        sc = mr.scenarios.load(name, **over)
        pb, env = sc.problem, sc.params
        fn = jax.jit(
            jax.vmap(
                lambda k, pb=pb: pb.cost(
                    pb.design_prior.sample(jax.random.fold_in(k, 0)), pb.failure_prior.sample(jax.random.fold_in(k, 1))
                )
            )
        )
        t0 = time.time()
        js, closest = [], []
        for start in range(0, args.n, args.batch):
            keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(np.arange(start, min(args.n, start + args.batch)))
            j, out = fn(keys)
            js.append(np.asarray(j))
            closest.append(np.asarray(out["closest"]))
        j, c = np.concatenate(js), np.concatenate(closest)
        esc = c > env.sensing_range
        k = int(esc.any(axis=1).sum())
        row = {
            "scenario": name,
            "width": env.width,
            "height": env.height,
            "duration": env.duration,
            "r": env.sensing_range,
            "pairs": int(j.size),
            "any_escapes": k,
            "rate": k / j.size,
            "ci95": wilson_interval(k, j.size),
            "mean_escaping_hiders": float(esc.sum(1).mean()),
            "J_mean": float(j.mean()),
            "J_ge_0_rate": float((j >= 0).mean()),
            "seconds": round(time.time() - t0, 1),
        }
        print(json.dumps(row), flush=True)
        rows.append(row)
    if args.out:
        meta = {"host": platform.node(), "jax": jax.__version__, "device": str(jax.devices()[0]), "load": os.getloadavg(), "n": args.n}
        tmp = args.out + ".tmp"
        with open(tmp, "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=1)
        os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
