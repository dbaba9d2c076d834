"""In-process stress-test time per scenario: ``mjx_robust.stress_test`` of a design and the
initial design on the same N fresh prior samples, timed cold (compile included) and warm.

    python scripts/bench_stress.py [--scenarios search-6v10,grid-14,...] [--samples 100000] [--batch B] [--json PATH]

The design is a draw of the scenario's design prior (what a stress test of a real run costs
does not depend on which design it is, only on the scenario and the sizes); the "initial
design" is a second draw. Per scenario: ``cold_s`` (the first call: tracing, compiling and
running), ``warm_s`` (the same call again), the compile seconds JAX reported
(:mod:`mjx_robust.phases`), samples per second warm, and the failure rate (a check that the
call computed something). The batch is the scenario's ``stress_batch`` unless ``--batch`` is given.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_robust import xla_cpu  # noqa: E402

xla_cpu.apply()

import jax  # noqa: E402

import mjx_robust as mr  # noqa: E402
from mjx_robust.phases import PhaseClock  # noqa: E402
from mjx_robust.runner import device_info, versions  # noqa: E402

DEFAULT_SCENARIOS = "search-6v10,search-12v20,grid-14,grid-57,formation-5,formation-10,f16-gcas"


def one(name: str, samples: int, batch: int | None, seed: int) -> dict:
    sc = mr.scenarios.load(name)
    problem, cfg = sc.problem, sc.config
    b = int(batch or cfg.stress_batch)
    key = jax.random.key(seed)
    design = problem.design_prior.sample(jax.random.fold_in(key, 1))
    initial = problem.design_prior.sample(jax.random.fold_in(key, 2))
    clock = PhaseClock()
    times = {}
    for label in ("cold", "warm"):
        t0 = time.perf_counter()
        with clock.phase(label):
            rep = mr.stress_test(problem, design, jax.random.fold_in(key, 3), n=samples, batch=b, baseline_design=initial)
        times[label] = time.perf_counter() - t0
    phases = clock.report()
    return {
        "scenario": name,
        "samples": samples,
        "batch": b,
        "cold_s": round(times["cold"], 3),
        "warm_s": round(times["warm"], 3),
        "compile_s": round(phases["cold"]["trace_s"] + phases["cold"]["lower_s"] + phases["cold"]["compile_s"], 3),
        "compiles_cold": phases["cold"]["compiles"],
        "compiles_warm": phases["warm"]["compiles"],
        "warm_samples_per_s": round(2 * samples / times["warm"]),  # two designs on the same samples
        "failure_rate": rep.get("failure_rate"),
        "before_failure_rate": rep.get("before_repair", {}).get("failure_rate"),
        "phases": phases,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", default=DEFAULT_SCENARIOS)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    doc = {"device": device_info(), "versions": versions(), "command": " ".join(sys.argv), "rows": []}
    print(f"device: {doc['device']['platform']} / {doc['device']['kind']}", flush=True)
    for name in [s for s in args.scenarios.split(",") if s]:
        try:
            row = one(name, args.samples, args.batch, args.seed)
        except Exception as exc:  # a scenario that fails is a row that says so; the others still run
            row = {"scenario": name, "error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:300] if str(exc) else ''}"}
        doc["rows"].append(row)
        shown = {k: v for k, v in row.items() if k != "phases"}
        print(json.dumps(shown), flush=True)
        if args.json:
            tmp = Path(args.json + ".tmp")
            tmp.write_text(json.dumps(doc, indent=1, default=str))
            os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
