#!/usr/bin/env python
"""Per-scenario speed: compile time, steady round time, estimated full run, stress throughput.

    python scripts/bench_scenarios.py [--scenarios search-6v10-ref,grid-57,...] [--rounds 3]
        [--stress-samples 2000] [--compare REV] [--full-run] [--json PATH] [--md PATH]

For each scenario at its default (paper) size, one process (a fresh JAX) builds the
engine and runs ``--rounds + 1`` rounds of Algorithm 1 through ``Engine.step``
(the call a run makes, host transfer of the history row included):

* ``compile_s``: the first round's wall time minus the median steady round (tracing,
  lowering and XLA compile of the round function); ``backend_compile_s`` is what
  ``jax.monitoring`` reports as XLA compile time during that first round;
* ``round_s``: median wall time of the steady rounds, ``round_min_s`` their minimum;
* ``est_run_s``: ``compile_s + K * round_s``, the main loop of a full run (the
  "before repair" phase and the writing of results are not in it; ``--full-run``
  times a whole process);
* ``compile_cpu_s``, ``round_cpu_s``: the same in process CPU time (all threads), which a
  loaded machine inflates far less than wall time;
* ``stress_per_s``: cost evaluations per second of the stress test
  (``stress.stress_costs`` on ``--stress-samples`` prior samples, second call, so
  without its compile).

Scenario names are registry names, optionally with overrides after a colon
(``search-6v10:duration=50,tempering=0``); ``search-6v10-ref`` is search-6v10 at the
reference's launch settings (arena 6.4 x 4.0 m, 50 s, no tempering), as in the
``--full-run`` command below. The steady rounds are rounds 2.. of the run's kernel plan (sampling rounds,
quenching starts later).

``--compare REV`` checks out REV in a temporary ``git worktree`` and runs the same
measurements there, back to back with this tree's, with this script (it uses only APIs that
exist at 3f4af5a as well: ``scenarios.load``, ``Engine.init/test_set/step``,
``stress.stress_costs``), and prints the ratios REV / this tree.
``--full-run`` runs, per tree, the whole-process command

    mjx-robust run search-6v10 --method METHOD --seed 0 --out DIR --set width=6.4
        --set height=4.0 --set duration=50 --set tempering=0 --no-record

for each method of ``--full-run-methods`` (default mala) and prints the whole-process wall time.
Every table states the device and the load average (``os.getloadavg``) before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PRESETS = {"search-6v10-ref": ("search-6v10", {"width": "6.4", "height": "4.0", "duration": "50", "tempering": "0"})}
DEFAULT = "search-6v10-ref,search-6v10,search-12v20,formation-10,grid-57,f16-gcas"
FULL_RUN_SETS = ["width=6.4", "height=4.0", "duration=50", "tempering=0"]


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    if spec in PRESETS:
        name, sets = PRESETS[spec]
        return name, dict(sets)
    name, _, rest = spec.partition(":")
    from mjx_robust.cli import parse_sets

    return name, parse_sets(filter(None, rest.split(",")))


def load_avg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


# -- the worker: one scenario in this process ---------------------------------------
def worker(spec: str, rounds: int, stress_samples: int) -> dict:
    from mjx_robust import xla_cpu

    xla_cpu.apply()
    import jax

    import mjx_robust as mr
    from mjx_robust.engine import Engine
    from mjx_robust.stress import stress_costs

    compile_events = []

    def listener(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            compile_events.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listener)
    name, sets = parse_spec(spec)
    sc = mr.scenarios.load(name, **sets)
    cfg = sc.config
    eng = Engine(sc.problem, cfg)
    key = jax.random.key(0)
    state = eng.init(key)
    test = eng.test_set(key)
    jax.block_until_ready((state, test))
    n_before = len(compile_events)
    t0, c0 = time.perf_counter(), time.process_time()
    state, _ = eng.step(state, key, 0, test)
    first, first_cpu = time.perf_counter() - t0, time.process_time() - c0
    backend_compile = sum(compile_events[n_before:])
    times, cpu = [], []
    for k in range(1, min(rounds, cfg.rounds - 1) + 1):
        t0, c0 = time.perf_counter(), time.process_time()
        state, row = eng.step(state, key, k, test)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    steady = statistics.median(times) if times else float("nan")
    steady_cpu = statistics.median(cpu) if cpu else float("nan")
    design = jax.tree.map(lambda leaf: np.asarray(leaf)[0], state.designs)
    skey = jax.random.key(1)
    n = int(stress_samples)
    batch = min(n, int(getattr(cfg, "stress_batch", 10_000)))
    stress_costs(sc.problem, design, skey, batch, batch)  # compile
    t0 = time.perf_counter()
    stress_costs(sc.problem, design, skey, n, batch)
    stress_s = time.perf_counter() - t0
    dev = jax.devices()[0]
    return {
        "scenario": spec,
        "K": cfg.rounds,
        "M": cfg.substeps,
        "n_x": cfg.n_designs,
        "n_y": cfg.n_failures,
        "method": cfg.method,
        "first_round_s": first,
        "compile_s": max(first - steady, 0.0),
        "backend_compile_s": backend_compile,
        "round_s": steady,
        "compile_cpu_s": max(first_cpu - steady_cpu, 0.0),
        "round_cpu_s": steady_cpu,
        "round_min_s": min(times) if times else float("nan"),
        "round_s_all": times,
        "est_run_s": max(first - steady, 0.0) + cfg.rounds * steady,
        "stress_samples": n,
        "stress_per_s": n / stress_s,
        "device": f"{dev.platform}/{dev.device_kind}",
    }


SAME_RESULTS = [
    (
        "search-6v10",
        "mala",
        {"duration": "5", "rounds": "4", "quench_rounds": "2", "n_designs": "4", "n_failures": "4", "test_samples": "16"},
    ),
    (
        "search-6v10",
        "rmh",
        {"duration": "5", "rounds": "3", "quench_rounds": "0", "n_designs": "4", "n_failures": "4", "test_samples": "16"},
    ),
    (
        "search-6v10",
        "gd",
        {"duration": "5", "rounds": "3", "quench_rounds": "0", "n_designs": "4", "n_failures": "4", "test_samples": "16"},
    ),
    ("toy-gaussian", "mala", {"rounds": "6", "quench_rounds": "2"}),
    ("toy-gaussian", "dr", {"rounds": "4", "quench_rounds": "0"}),
]


def results_worker(index: int, path: str) -> None:
    """Run ``SAME_RESULTS[index]`` with seed 0 and save designs, failures and history (npz)."""
    from mjx_robust import xla_cpu

    xla_cpu.apply()
    import jax

    import mjx_robust as mr
    from mjx_robust.engine import Engine

    name, method, sets = SAME_RESULTS[index]
    sc = mr.scenarios.load(name, method=method, **sets)
    res = Engine(sc.problem, sc.config).run(jax.random.key(0))
    arrays = {f"design_{i}": np.asarray(v) for i, v in enumerate(jax.tree.leaves(res.designs))}
    arrays.update({f"failure_{i}": np.asarray(v) for i, v in enumerate(jax.tree.leaves(res.failures))})
    arrays.update({f"hist_{k}": np.asarray(v) for k, v in res.history.items() if k != "wall_time"})
    np.savez(path, **arrays)


def same_results(trees: list[tuple[str, Path]]) -> list[dict]:
    """Max differences of the final populations and histories between the two trees, per case."""
    rows = []
    for i, (name, method, sets) in enumerate(SAME_RESULTS):
        got = []
        for _, tree in trees:
            path = tempfile.mktemp(suffix=".npz")
            cmd = [sys.executable, str(Path(__file__).resolve()), "--results-worker", str(i), "--json", path]
            proc = subprocess.run(cmd, env={**os.environ, "PYTHONPATH": str(tree)}, cwd=tree, capture_output=True, text=True)
            if proc.returncode != 0:
                raise SystemExit(f"{name} {method} on {tree}: {proc.stderr.strip().splitlines()[-1:]}")
            got.append(dict(np.load(path)))
            os.unlink(path)
        a, b = got
        common = sorted(set(a) & set(b))
        a, b = {k: a[k] for k in common}, {k: b[k] for k in common}
        pop = max(float(np.max(np.abs(a[k] - b[k]))) for k in a if not k.startswith("hist_"))
        scale = max(float(np.max(np.abs(a[k]))) for k in a if not k.startswith("hist_"))
        hist = {k[5:]: float(np.nanmax(np.abs(a[k] - b[k]))) if np.any(np.isfinite(a[k])) else 0.0 for k in a if k.startswith("hist_")}
        same_best = bool(np.array_equal(a["hist_best_index"], b["hist_best_index"]))
        row = {"case": f"{name} {method} " + ",".join(f"{k}={v}" for k, v in sets.items()), "max_abs_population_diff": pop}
        row.update(population_scale=scale, same_best_index=same_best, max_abs_history_diff=max(hist.values()), history_diff=hist)
        print(
            f"  {row['case']}: population max |diff| {pop:.2e} (scale {scale:.2f}), history {row['max_abs_history_diff']:.2e}", flush=True
        )
        rows.append(row)
    return rows


def same_table(rows: list[dict], rev: str) -> str:
    lines = [f"### same seed, this tree against {rev}: final designs and failures, history", ""]
    lines += [
        "| case | max abs diff, populations | population scale | max abs diff, history rows | best index equal |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['max_abs_population_diff']:.2e} | {r['population_scale']:.2f} | {r['max_abs_history_diff']:.2e} | {r['same_best_index']} |"
        )
    return "\n".join(lines)


def run_tree(tree: Path, specs: list[str], rounds: int, stress_samples: int, timeout: float) -> list[dict]:
    """Each scenario in a fresh process with ``tree`` first on the path."""
    out = []
    env = {**os.environ, "PYTHONPATH": str(tree)}
    for spec in specs:
        with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
            path = f.name
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", spec, "--rounds", str(rounds)]
        cmd += ["--stress-samples", str(stress_samples), "--json", path]
        load0 = load_avg()
        try:
            proc = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, timeout=timeout)
            ok = proc.returncode == 0
            err = proc.stderr.strip().splitlines()[-1:] if not ok else []
        except subprocess.TimeoutExpired:
            ok, err = False, [f"timeout after {timeout} s"]
        row = json.loads(Path(path).read_text()) if ok else {"scenario": spec, "error": " ".join(err)}
        Path(path).unlink(missing_ok=True)
        row["load_before"], row["load_after"] = load0, load_avg()
        print(
            f"  [{tree.name}] {spec}: " + (f"compile {row['compile_s']:.1f} s, round {row['round_s']:.3f} s" if ok else row["error"]),
            flush=True,
        )
        out.append(row)
    return out


def full_run(tree: Path, method: str, timeout: float) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = Path(tempfile.mkdtemp(prefix="bench_full_"))
    cmd = [sys.executable, "-m", "mjx_robust.cli", "run", "search-6v10", "--method", method, "--seed", "0", "--out", str(out / "run")]
    for s in FULL_RUN_SETS:
        cmd += ["--set", s]
    cmd.append("--no-record")
    load0 = load_avg()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    row = {"method": method, "whole_process_s": wall, "rc": proc.returncode, "load_before": load0, "load_after": load_avg()}
    summary = out / "run" / "summary.json"
    if summary.exists():
        s = json.loads(summary.read_text())
        row.update(
            main_wall_time_s=s.get("main_wall_time_s"),
            wall_time_s=s.get("wall_time_s"),
            final_test_cost_mean=s["final"]["test_cost_mean"],
            device=f"{s['device']['platform']}/{s['device']['kind']}",
        )
        hist = np.load(out / "run" / "history.npz") if (out / "run" / "history.npz").exists() else None
        if hist is not None:
            row["round1_s"] = float(hist["wall_time"][0])
            row["round_median_s"] = float(np.median(hist["wall_time"][1:]))
    else:
        row["error"] = proc.stderr.strip().splitlines()[-1:] if proc.stderr else "no summary"
    shutil.rmtree(out, ignore_errors=True)
    print(f"  [{tree.name}] full run {method}: {wall:.1f} s (rc {proc.returncode})", flush=True)
    return row


def table(rows: list[dict], title: str) -> str:
    lines = [
        f"### {title}",
        "",
        "| scenario | K | compile s | XLA compile s | steady s/round | est. main loop s | compile CPU s | round CPU s | stress samples/s | device | load |",
    ]
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['scenario']} | | error: {r['error']} | | | | | | | | |")
            continue
        lines.append(
            f"| {r['scenario']} | {r['K']} | {r['compile_s']:.1f} | {r['backend_compile_s']:.1f} | {r['round_s']:.3f} | "
            f"{r['est_run_s']:.0f} | {r.get('compile_cpu_s', float('nan')):.1f} | {r.get('round_cpu_s', float('nan')):.3f} | "
            f"{r['stress_per_s']:.0f} | {r['device']} | {r['load_before'][0]}-{r['load_after'][0]} |"
        )
    return "\n".join(lines)


def ratio_table(base: list[dict], new: list[dict], rev: str) -> str:
    nan = float("nan")
    lines = [
        f"### ratio {rev} / this tree (higher = this tree faster)",
        "",
        "| scenario | compile | steady round | est. main loop | compile, CPU time | round, CPU time | stress throughput (this / rev) |",
    ]
    lines.append("|---|---|---|---|---|---|---|")
    for b, n in zip(base, new):
        if "error" in b or "error" in n:
            lines.append(f"| {n['scenario']} | n/a | n/a | n/a | n/a | n/a | n/a |")
            continue
        lines.append(
            f"| {n['scenario']} | {b['compile_s'] / max(n['compile_s'], 1e-9):.1f}x | {b['round_s'] / n['round_s']:.1f}x | "
            f"{b['est_run_s'] / n['est_run_s']:.1f}x | {b.get('compile_cpu_s', nan) / max(n.get('compile_cpu_s', nan), 1e-9):.1f}x | "
            f"{b.get('round_cpu_s', nan) / n.get('round_cpu_s', nan):.1f}x | {n['stress_per_s'] / b['stress_per_s']:.1f}x |"
        )
    return "\n".join(lines)


def full_table(rows: list[dict], title: str) -> str:
    lines = [f"### {title}: `mjx-robust run search-6v10 ... " + " ".join(f"--set {s}" for s in FULL_RUN_SETS) + " --no-record`", ""]
    lines += [
        "| tree | method | whole process s | main loop s | round 1 s | median round s | final test cost | device | load |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['tree']} | {r['method']} | {r['whole_process_s']:.1f} | {r.get('main_wall_time_s') or float('nan'):.1f} | "
            f"{r.get('round1_s', float('nan')):.2f} | {r.get('round_median_s', float('nan')):.3f} | {r.get('final_test_cost_mean', float('nan')):.3f} | "
            f"{r.get('device', '?')} | {r['load_before'][0]}-{r['load_after'][0]} |"
        )
    return "\n".join(lines)


def git(*args, cwd=ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", default=DEFAULT, help=f"comma-separated (default {DEFAULT}); 'none' for no scenario")
    ap.add_argument("--rounds", type=int, default=3, help="steady rounds timed after the first (default 3)")
    ap.add_argument("--stress-samples", type=int, default=2000)
    ap.add_argument("--compare", metavar="REV", help="also run on commit REV (temporary git worktree) and print ratios")
    ap.add_argument("--full-run", action="store_true", help="time the search-6v10 command end to end")
    ap.add_argument("--full-run-methods", default="mala", help="methods for --full-run (default mala; e.g. mala,rmh)")
    ap.add_argument("--timeout", type=float, default=3600, help="per process, seconds")
    ap.add_argument("--json", help="write all rows here")
    ap.add_argument("--md", help="write the tables here (markdown)")
    ap.add_argument("--same-results", action="store_true", help="with --compare: same seed on both trees, compare final populations")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--results-worker", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.results_worker is not None:
        results_worker(args.results_worker, args.json)
        return 0
    if args.worker:
        row = worker(args.worker, args.rounds, args.stress_samples)
        Path(args.json).write_text(json.dumps(row, indent=1))
        return 0

    specs = [] if args.scenarios == "none" else [s for s in args.scenarios.split(",") if s]
    here_rev = git("rev-parse", "--short", "HEAD") + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    trees = [(f"this ({here_rev})", ROOT)]
    tmp = None
    if args.compare:
        tmp = Path(tempfile.mkdtemp(prefix="bench_rev_"))
        rev = git("rev-parse", "--short", args.compare)
        git("worktree", "add", "--detach", str(tmp / rev), rev)
        trees.append((rev, tmp / rev))
    header = {
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "xla_flags_env": os.environ.get("XLA_FLAGS", ""),
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
    }
    results: dict = {"header": header, "trees": {}, "full_run": []}
    try:
        for label, tree in trees:
            print(f"{label}: {tree}", flush=True)
            results["trees"][label] = run_tree(tree, specs, args.rounds, args.stress_samples, args.timeout)
        if args.same_results and len(trees) == 2:
            results["same_results"] = same_results(trees)
        if args.full_run:
            for label, tree in trees:
                for method in args.full_run_methods.split(","):
                    results["full_run"].append({"tree": label, **full_run(tree, method, args.timeout)})
    finally:
        if tmp is not None:
            for _, tree in trees[1:]:
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True)
            shutil.rmtree(tmp, ignore_errors=True)
    parts = [f"host {header['host']}, {header['cpus']} CPUs, {header['date_utc']} UTC; command: `{header['command']}`"]
    labels = list(results["trees"])
    if specs:
        for label in labels:
            parts.append(table(results["trees"][label], label))
        if len(labels) == 2:
            parts.append(ratio_table(results["trees"][labels[1]], results["trees"][labels[0]], labels[1]))
    if results.get("same_results"):
        parts.append(same_table(results["same_results"], labels[1]))
    if results["full_run"]:
        parts.append(full_table(results["full_run"], "whole process"))
    text = "\n\n".join(parts) + "\n"
    print("\n" + text)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    if args.md:
        Path(args.md).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
