#!/usr/bin/env python
"""The cost of checkpointing every round (run-folder defect 7).

    python scripts/bench_checkpoint.py [--rounds 600,3000] [--dir runs/bench_checkpoint] [--json PATH]

Runs toy-gaussian's main loop (10 designs x 10 failures, 2 MCMC steps a round: cheap rounds,
so the checkpoint is what shows) three ways on one compiled engine and the same key:

* ``none``: no checkpoint (``Engine.run`` alone);
* ``whole``: the old scheme, the whole history so far stored in every round's checkpoint
  (``RunFolder.write_checkpoint(..., history=...)``): O(k) bytes written at round k;
* ``append-sync``: the round's history row appended to ``rounds.jsonl`` and the
  state-only checkpoint replaced, both fsynced every round (and the folder);
* ``append``: what ``mjx-robust run`` does now: the same, fsynced at most once a second
  (``runner.CHECKPOINT_SYNC_S``) and after the last round; the renames are atomic
  every round, so a killed process loses nothing either way.

For each: the main-loop seconds, the overhead against ``none``, and the median checkpoint
cost of the first and the last 100 rounds (flat for the append modes, growing for ``whole``).
The folder must be on a real disk (fsync on tmpfs is free). Writes JSON (default
``benchmarks/faults/bench_checkpoint.json``).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mjx_robust import xla_cpu  # noqa: E402

xla_cpu.apply()

import jax  # noqa: E402

import mjx_robust as mr  # noqa: E402
from mjx_robust import runfolder as io  # noqa: E402
from mjx_robust.engine import HISTORY_KEYS, Engine  # noqa: E402
from mjx_robust.runner import CHECKPOINT_SYNC_S, device_info, versions  # noqa: E402

MODES = ("none", "whole", "append-sync", "append")


def main_loop(engine: Engine, key, mode: str, folder: io.RunFolder) -> tuple[float, list[float]]:
    shutil.rmtree(folder.path, ignore_errors=True)
    folder.prepare()
    costs: list[float] = []
    t_start = time.perf_counter()
    last = [t_start]

    def checkpoint(k, state, hist):
        t0 = time.perf_counter()
        host = jax.device_get(state)
        if mode == "whole":
            folder.write_checkpoint(host, k + 1, time.perf_counter() - t_start, hist)
        elif mode == "append-sync":
            folder.append_round(k, {name: hist[name][-1] for name in HISTORY_KEYS})
            folder.write_checkpoint(host, k + 1, time.perf_counter() - t_start)
        elif mode == "append":  # as runner._run_main: fsync at most once a second
            durable = time.perf_counter() - last[0] >= CHECKPOINT_SYNC_S or k + 1 == engine.config.rounds
            folder.append_round(k, {name: hist[name][-1] for name in HISTORY_KEYS}, durable=durable)
            folder.write_checkpoint(host, k + 1, time.perf_counter() - t_start, durable=durable)
            if durable:
                last[0] = time.perf_counter()
        costs.append(time.perf_counter() - t0)

    t0 = time.perf_counter()
    engine.run(key, callback=None if mode == "none" else checkpoint)
    return time.perf_counter() - t0, costs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", default="600,3000")
    ap.add_argument("--dir", default=str(ROOT / "runs" / "bench_checkpoint"))
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "faults" / "bench_checkpoint.json"))
    args = ap.parse_args()
    key = jax.random.key(0)
    rows = []
    for rounds in [int(r) for r in args.rounds.split(",")]:
        sc = mr.scenarios.load("toy-gaussian", rounds=rounds, n_designs=10, n_failures=10, substeps=2, test_samples=16, quench_rounds=0)
        engine = Engine(sc.problem, sc.config)
        engine.run(key, start_round=rounds - 1)  # compiles the round
        row = {"rounds": rounds}
        for mode in MODES:
            seconds, costs = main_loop(engine, key, mode, io.RunFolder(Path(args.dir) / mode))
            row[mode] = {"main_loop_s": seconds}
            if costs:
                row[mode].update(
                    checkpoint_ms_first_100=1e3 * statistics.median(costs[:100]),
                    checkpoint_ms_last_100=1e3 * statistics.median(costs[-100:]),
                    checkpoint_total_s=sum(costs),
                )
        for mode in MODES[1:]:
            row[mode]["overhead_vs_none"] = row[mode]["main_loop_s"] / row["none"]["main_loop_s"] - 1
        rows.append(row)
        print(
            f"{rounds} rounds: none {row['none']['main_loop_s']:.2f} s; "
            + "; ".join(
                f"{m} {row[m]['main_loop_s']:.2f} s (+{100 * row[m]['overhead_vs_none']:.0f} %, "
                f"{row[m]['checkpoint_ms_first_100']:.2f} -> {row[m]['checkpoint_ms_last_100']:.2f} ms/round)"
                for m in MODES[1:]
            ),
            flush=True,
        )
    shutil.rmtree(args.dir, ignore_errors=True)
    fs = subprocess.run(["df", "-T", args.dir.rsplit("/", 1)[0]], capture_output=True, text=True).stdout.splitlines()[-1:]
    out = {
        "what": "main-loop time of toy-gaussian (10 x 10, substeps=2) with no checkpoint, the old whole-history checkpoint, and the append-only one",
        "command": "python scripts/bench_checkpoint.py --rounds " + args.rounds,
        "rows": rows,
        "filesystem": fs[0] if fs else None,
        "load_average_at_end": os.getloadavg(),
        "host_cpus": os.cpu_count(),
        "machine": f"{platform.node()} {device_info()['kind']}",
        "device": device_info(),
        "versions": versions(),
    }
    io.write_json(args.json, out)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
