#!/usr/bin/env python
"""Stress-test and round throughput against the number of devices.

    python scripts/bench_sharding.py [--devices 1,2,4] [--scenario search-6v10] [--samples 20000]
        [--chains 64] [--platform cpu] [--json PATH]

For each device count N, a fresh process (``--xla_force_host_platform_device_count=N`` on
CPU; the first N GPUs on a GPU host) times (a) a stress test of a prior-sampled design on
``--samples`` samples, split over the N devices, and (b) one steady round of Algorithm 1
with ``--chains`` designs and failures split over the N devices. Prints a table with
speed-up and scaling efficiency against one device and writes JSON (default
``benchmarks/bench_sharding_<platform>.json``). Results are checked to agree with the
one-device run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORKER = textwrap.dedent(
    """
    import json, sys, time, statistics
    import jax, numpy as np
    import mjx_robust as mr
    from mjx_robust import sharding
    from mjx_robust.engine import Engine
    from mjx_robust.stress import stress_costs

    args = json.loads(sys.argv[1])
    n_dev = args["devices"]
    assert jax.device_count() >= n_dev, (jax.device_count(), n_dev)
    sc = mr.scenarios.load(args["scenario"], **args["overrides"], n_designs=args["chains"], n_failures=args["chains"],
                           rounds=args["repeats"] + 1, quench_rounds=0, test_samples=32, devices=str(n_dev))
    key = jax.random.key(0)
    design = sc.problem.design_prior.sample(key)
    mesh = sharding.make_mesh(n_dev)
    spec = sharding.chain_sharding(mesh) if mesh is not None else None
    batch = args["samples"]
    t0 = time.perf_counter(); costs, _ = stress_costs(sc.problem, design, key, batch, batch=batch, sharding=spec); first = time.perf_counter() - t0
    times = []
    for _ in range(args["repeats"]):
        t0 = time.perf_counter(); costs, _ = stress_costs(sc.problem, design, key, batch, batch=batch, sharding=spec); times.append(time.perf_counter() - t0)
    stress_s = statistics.median(times)
    eng = Engine(sc.problem, sc.config)
    state = eng.init(key); test = eng.test_set(key)
    state, _ = eng.step(state, key, 0, test)
    rtimes = []
    for k in range(1, args["repeats"] + 1):
        t0 = time.perf_counter(); state, row = eng.step(state, key, k, test); rtimes.append(time.perf_counter() - t0)
    print(json.dumps({"devices": n_dev, "device_kind": jax.devices()[0].device_kind, "stress_s": stress_s,
                      "stress_samples_per_s": batch / stress_s, "round_s": statistics.median(rtimes),
                      "costs_checksum": float(np.sum(costs)), "test_cost_mean": row["test_cost_mean"],
                      "engine_devices": eng.device_count}))
    """
)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--devices", default="1,2,4")
    ap.add_argument("--scenario", default="search-6v10")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", default=[])
    ap.add_argument("--samples", type=int, default=20_000)
    ap.add_argument("--chains", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--platform", default="cpu", choices=("cpu", "gpu"))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from mjx_robust.cli import parse_sets

    overrides = parse_sets(args.set)
    rows = []
    for n in [int(s) for s in args.devices.split(",")]:
        env = dict(os.environ)
        flags = env.get("XLA_FLAGS", "")
        if args.platform == "cpu":
            env["JAX_PLATFORMS"] = "cpu"
            from mjx_robust.xla_cpu import cpu_xla_flags

            env["XLA_FLAGS"] = cpu_xla_flags(f"{flags} --xla_force_host_platform_device_count={n}")
        spec = {
            "devices": n,
            "scenario": args.scenario,
            "overrides": overrides,
            "samples": args.samples,
            "chains": args.chains,
            "repeats": args.repeats,
        }
        proc = subprocess.run(
            [sys.executable, "-c", WORKER, json.dumps(spec)], env=env, capture_output=True, text=True, cwd=ROOT, timeout=1800
        )
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            return 1
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    base = rows[0]
    print(
        f"scenario {args.scenario}, {args.samples} stress samples, {args.chains}+{args.chains} chains, platform {args.platform} ({base['device_kind']})"
    )
    print(f"{'devices':>8} {'stress s':>10} {'speed-up':>9} {'eff.':>6} {'round s':>10} {'speed-up':>9} {'eff.':>6} {'agrees':>7}")
    for r in rows:
        s_up = base["stress_s"] / r["stress_s"]
        r_up = base["round_s"] / r["round_s"]
        r["stress_speedup"], r["stress_efficiency"] = s_up, s_up / r["devices"]
        r["round_speedup"], r["round_efficiency"] = r_up, r_up / r["devices"]
        r["agrees_with_one_device"] = bool(
            abs(r["costs_checksum"] - base["costs_checksum"]) <= 1e-4 * max(1.0, abs(base["costs_checksum"]))
            and abs(r["test_cost_mean"] - base["test_cost_mean"]) <= 1e-4 * max(1.0, abs(base["test_cost_mean"]))
        )
        print(
            f"{r['devices']:>8} {r['stress_s']:>10.3f} {s_up:>9.2f} {s_up / r['devices']:>6.2f} {r['round_s']:>10.3f} "
            f"{r_up:>9.2f} {r_up / r['devices']:>6.2f} {str(r['agrees_with_one_device']):>7}"
        )
    from mjx_robust import runfolder as io
    from mjx_robust.runner import versions

    out = Path(args.json) if args.json else ROOT / "benchmarks" / "sharding" / f"bench_sharding_{args.platform}.json"
    io.write_json(
        out,
        {
            "scenario": args.scenario,
            "overrides": overrides,
            "samples": args.samples,
            "chains": args.chains,
            "platform": args.platform,
            "host_cpus": os.cpu_count(),
            "versions": versions(),
            "rows": rows,
        },
    )
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
