#!/usr/bin/env python
"""Run a scenario for several methods and seeds, stress-test each, and tabulate.

    python scripts/run_matrix.py search-6v10 --methods mala,rmh,gd,dr --seeds 0,1,2,3 \
        [--set key=value ...] [--stress-samples 100000] [--runs runs] [--tag NAME]

Each (method, seed) goes to ``runs/SCENARIO[-TAG]/METHOD-sSEED``; finished runs are
skipped, interrupted ones resumed. Writes ``benchmarks/SCENARIO[-TAG]_matrix.json`` and
``.md`` (per run and per method over seeds) and prints the table.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_robust import xla_cpu  # noqa: E402

xla_cpu.apply()  # CPU work-arounds before JAX starts (mjx_robust/xla_cpu.py)

from mjx_robust import results as io  # noqa: E402
from mjx_robust.cli import parse_sets  # noqa: E402
from mjx_robust.errors import MjxRobustError  # noqa: E402
from mjx_robust.runner import RunFolder, device_info, run_scenario, stress_test_run  # noqa: E402


def one(scenario, method, seed, folder: Path, overrides, stress_samples, log):
    rf = RunFolder(folder)
    if not rf.summary.exists():
        resume = rf.request.exists()
        t0 = time.perf_counter()
        log(f"run {scenario} {method} seed {seed} -> {folder}{' (resume)' if resume else ''}")
        run_scenario(scenario, folder, method=method, seed=seed, overrides=overrides, resume=resume)
        log(f"  done in {time.perf_counter() - t0:.1f} s")
    summary = io.read_json(rf.summary)
    stress = None
    if stress_samples > 0:
        if rf.stress.exists():
            stress = io.read_json(rf.stress)
            if stress.get("samples") != stress_samples:
                stress = None
        if stress is None:
            log(f"  stress test {stress_samples} samples")
            stress = stress_test_run(folder, samples=stress_samples)
    return summary, stress


def row(method, seed, summary, stress):
    r = {
        "method": method,
        "seed": seed,
        "wall_time_s": summary["wall_time_s"],
        "test_cost_mean": summary["final"]["test_cost_mean"],
        "test_cost_max": summary["final"]["test_cost_max"],
        "predicted_min": summary["predicted_failure_costs"]["min"],
        "predicted_mean": summary["predicted_failure_costs"]["mean"],
        "predicted_worst": summary["predicted_failure_costs"]["max"],
    }
    if stress:
        obs = stress["observed"]
        r.update(
            {
                "observed_mean": obs["mean"],
                "observed_q50": obs["q50"],
                "observed_q99": obs["q99"],
                "observed_q99.9": obs["q99.9"],
                "observed_worst": obs["max"],
                "p_worse_than_predicted": stress.get("p_worse_than_predicted"),
                "failure_rate": stress.get("failure_rate"),
                "failure_rate_ci95": stress.get("failure_rate_ci95"),
                "stress_samples": stress["samples"],
            }
        )
    return r


COLUMNS = [
    ("method", "method", "{}"),
    ("seed", "seed", "{}"),
    ("test_cost_mean", "test mean", "{:.4g}"),
    ("predicted_worst", "pred. worst", "{:.4g}"),
    ("observed_q99", "obs. q99", "{:.4g}"),
    ("observed_worst", "obs. worst", "{:.4g}"),
    ("p_worse_than_predicted", "P(obs>pred)", "{:.4g}"),
    ("failure_rate", "fail rate", "{:.4g}"),
    ("wall_time_s", "wall s", "{:.1f}"),
]


def fmt(value, spec):
    if value is None:
        return "-"
    try:
        return spec.format(value)
    except (ValueError, TypeError):
        return str(value)


def markdown(rows, aggregate, title):
    lines = [f"### {title}", ""]
    lines.append("| " + " | ".join(c[1] for c in COLUMNS) + " |")
    lines.append("|" + "---|" * len(COLUMNS))
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(c[0]), c[2]) for c in COLUMNS) + " |")
    lines += ["", "Per method, mean over seeds [min, max]:", ""]
    keys = [c for c in COLUMNS if c[0] not in ("method", "seed")]
    lines.append("| method | " + " | ".join(c[1] for c in keys) + " |")
    lines.append("|---|" + "---|" * len(keys))
    for method, agg in aggregate.items():
        cells = []
        for key, _, spec in keys:
            a = agg.get(key)
            cells.append("-" if a is None else f"{fmt(a['mean'], spec)} [{fmt(a['min'], spec)}, {fmt(a['max'], spec)}]")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def aggregate_rows(rows):
    out = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == method]
        agg = {}
        for key in sel[0]:
            vals = [r.get(key) for r in sel]
            if all(isinstance(v, (int, float)) and v is not None for v in vals) and key != "seed":
                arr = np.asarray(vals, dtype=float)
                agg[key] = {"mean": float(arr.mean()), "min": float(arr.min()), "max": float(arr.max())}
        out[method] = agg
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("--methods", default="mala,rmh,gd,dr")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE")
    ap.add_argument("--stress-samples", type=int, default=100_000, help="0 = no stress test")
    ap.add_argument("--runs", default=str(ROOT / "runs"))
    ap.add_argument("--bench", default=str(ROOT / "benchmarks"))
    ap.add_argument("--tag", default="", help="suffix for the run and result names")
    args = ap.parse_args(argv)

    name = args.scenario + (f"-{args.tag}" if args.tag else "")
    methods = [m for m in args.methods.split(",") if m]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    try:
        overrides = parse_sets(args.set or [])
    except MjxRobustError as exc:
        print(f"run_matrix: error: {exc}", file=sys.stderr)
        return 2
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    rows = []
    t0 = time.perf_counter()
    try:
        for method in methods:
            for seed in seeds:
                folder = Path(args.runs) / name / f"{method}-s{seed}"
                summary, stress = one(args.scenario, method, seed, folder, overrides, args.stress_samples, log)
                rows.append(row(method, seed, summary, stress))
    except MjxRobustError as exc:
        print(f"run_matrix: error: {exc}", file=sys.stderr)
        return 2
    aggregate = aggregate_rows(rows)
    report = {
        "scenario": args.scenario,
        "tag": args.tag,
        "overrides": overrides,
        "methods": methods,
        "seeds": seeds,
        "device": device_info(),
        "config": io.read_json(Path(args.runs) / name / f"{methods[0]}-s{seeds[0]}" / "summary.json")["config"],
        "rows": rows,
        "per_method": aggregate,
        "runs_wall_time_s": float(sum(r["wall_time_s"] for r in rows)),  # the runs themselves, whenever they ran
        "this_call_wall_time_s": time.perf_counter() - t0,  # this invocation (skips finished runs)
    }
    bench = Path(args.bench)
    io.write_json(bench / f"{name}_matrix.json", report)
    dev = report["device"]
    title = f"{name}: stress test of each method's final design ({args.stress_samples} samples), device {dev['platform']}/{dev['kind']}"
    md = markdown(rows, aggregate, title)
    io.atomic_write_bytes(bench / f"{name}_matrix.md", md.encode())
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
