#!/usr/bin/env python
"""Run many scenario runs at once on one machine: CPU lanes, GPU lanes, a stress-test lane.

    python scripts/device_batch.py --runs /tmp/runs --deadline-s 520 --cpu-workers 13 \\
        --cpu "search-6v10:mala,rmh,gd,dr:1,2,3" --cpu "formation-10:mala,rmh:0,1,2,3" \\
        --gpu "search-6v10@gpu:mala:0" --stress 100000 [--stress-1e6 DIR ...] [--gpu-cmd "CMD"]

A job spec is ``SCENARIO[@TAG]:METHODS:SEEDS[:key=value,key=value]``; each (method, seed)
runs ``mjx-robust run SCENARIO --method M --seed S --out RUNS/SCENARIO[-TAG]/M-sS --resume
--no-record --quiet`` (the layout of ``scripts/run_matrix.py``, which then builds the tables
from the same folders without rerunning anything).

* CPU lane: ``--cpu-workers`` processes at a time, each pinned to JAX's CPU back end with
  one intra-op thread (so 13 runs use 13 cores rather than fighting over all of them).
* GPU lane: the ``--gpu`` jobs and ``--gpu-cmd`` commands, one after another, on the GPU.
* Stress lane: one process on the GPU that stress-tests every run as soon as it has its
  ``summary.json`` (``--stress`` samples; skipped where ``stress_test.json`` already has them).

At ``--deadline-s`` every job still running gets SIGINT (the CLI checkpoints each round and
exits), then SIGKILL 15 s later; a later call with the same ``--runs`` resumes them. Logs go
to ``RUNS/_logs``; ``RUNS/_batch.json`` lists every job's state and wall time. The JAX
persistent compilation cache (``/tmp/mjx_robust_jaxcache``) lets runs of one scenario that differ only in
seed compile once.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def parse_job(spec: str) -> list[dict]:
    parts = spec.split(":")
    if len(parts) not in (3, 4):
        raise SystemExit(f"device_batch: error: bad job spec {spec!r} (SCENARIO[@TAG]:METHODS:SEEDS[:k=v,...])")
    name, methods, seeds = parts[:3]
    sets = [s for s in parts[3].split(",") if s] if len(parts) == 4 else []
    scenario, _, tag = name.partition("@")
    folder = scenario + (f"-{tag}" if tag else "")
    return [
        {"scenario": scenario, "method": m, "seed": int(s), "sets": sets, "folder": f"{folder}/{m}-s{s}"}
        for m in methods.split(",")
        if m
        for s in seeds.split(",")
        if s
    ]


def run_cmd(job: dict, runs: Path) -> list[str]:
    cmd = [sys.executable, "-m", "mjx_robust.cli", "run", job["scenario"], "--method", job["method"], "--seed", str(job["seed"])]
    cmd += ["--out", str(runs / job["folder"]), "--resume", "--no-record", "--quiet"]
    for s in job["sets"]:
        cmd += ["--set", s]
    return cmd


class Lane:
    def __init__(self, name: str, width: int, env: dict, runs: Path):
        self.name, self.width, self.env, self.runs = name, width, env, runs
        self.queue: list[dict] = []
        self.running: list[tuple[dict, subprocess.Popen, float]] = []

    def start_more(self, log):
        while self.queue and len(self.running) < self.width:
            job = self.queue.pop(0)
            logf = open(self.runs / "_logs" / (job["id"] + ".log"), "ab")
            proc = subprocess.Popen(job["cmd"], env=self.env, stdout=logf, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True)
            self.running.append((job, proc, time.time()))
            job["state"] = "running"
            log(f"{self.name}: start {job['id']}")

    def reap(self, log):
        still = []
        for job, proc, t0 in self.running:
            rc = proc.poll()
            if rc is None:
                still.append((job, proc, t0))
                continue
            job["rc"], job["wall_s"] = rc, round(time.time() - t0, 1)
            job["state"] = "done" if rc == 0 else ("stopped" if rc == 130 else "failed")
            log(f"{self.name}: {job['state']} {job['id']} rc {rc} in {job['wall_s']} s")
        self.running = still

    def stop(self, log):
        for job, proc, t0 in self.running:
            try:
                os.killpg(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        t_end = time.time() + 15
        while self.running and time.time() < t_end:
            self.reap(log)
            time.sleep(0.5)
        for job, proc, t0 in self.running:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            job["state"], job["wall_s"] = "stopped", round(time.time() - t0, 1)
            log(f"{self.name}: stopped {job['id']} at the deadline (resumable)")
        self.running = []
        for job in self.queue:
            job["state"] = "not started"


STRESS_WORKER = r"""
import json, sys, time
from pathlib import Path
from mjx_robust import xla_cpu
xla_cpu.apply()
from mjx_robust.runner import stress_test_run
runs, samples, stop_file = Path(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
extra = [(Path(p), int(n)) for p, n in (a.split("=") for a in sys.argv[4:])]
done = set()
def pending():
    for p, n in extra:
        if (p / "summary.json").exists() and (p, n) not in done:
            yield p, n
    for s in sorted(runs.glob("*/*/summary.json")):
        d = s.parent
        if (d, samples) in done:
            continue
        st = d / "stress_test.json"
        if st.exists() and json.loads(st.read_text()).get("samples") == samples:
            done.add((d, samples)); continue
        yield d, samples
while True:
    todo = list(pending())
    if not todo:
        if stop_file.exists():
            break
        time.sleep(2); continue
    d, n = todo[0]
    t0 = time.time()
    st = d / "stress_test.json"
    is_extra = (d, n) in extra
    keep = st.read_bytes() if (is_extra and st.exists()) else None
    try:
        r = stress_test_run(d, samples=n)
        if is_extra:  # an extra test goes to stress_test_nN.json; stress_test.json stays as it was
            st.replace(d / f"stress_test_n{n}.json")
            if keep is not None:
                st.write_bytes(keep)
        print(f"stress {d} {n}: fail rate {r.get('failure_rate')} P(obs>pred) {r.get('p_worse_than_predicted')} {time.time()-t0:.1f} s", flush=True)
    except Exception as exc:
        print(f"stress {d} {n}: FAILED {type(exc).__name__}: {exc}", flush=True)
    done.add((d, n))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", required=True)
    ap.add_argument("--deadline-s", type=float, required=True)
    ap.add_argument("--cpu-workers", type=int, default=max(1, (os.cpu_count() or 2) - 3))
    ap.add_argument("--cpu", action="append", default=[], metavar="JOBSPEC")
    ap.add_argument("--gpu", action="append", default=[], metavar="JOBSPEC")
    ap.add_argument("--gpu-cmd", action="append", default=[], metavar="CMD", help="a shell command for the GPU lane (after the --gpu runs)")
    ap.add_argument(
        "--gpu-first", action="append", default=[], metavar="CMD", help="a shell command for the GPU lane (before the --gpu runs)"
    )
    ap.add_argument("--stress", type=int, default=100_000, help="stress-test samples for every finished run (0 = none)")
    ap.add_argument("--stress-extra", action="append", default=[], metavar="DIR=N", help="also stress-test this run folder with N samples")
    args = ap.parse_args(argv)

    runs = Path(args.runs)
    (runs / "_logs").mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    deadline = t_start + args.deadline_s

    def log(msg):
        print(f"[batch {time.time() - t_start:6.1f} s] {msg}", flush=True)

    base = dict(os.environ)
    base.setdefault("JAX_COMPILATION_CACHE_DIR", "/tmp/mjx_robust_jaxcache")
    base.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    base.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
    base.setdefault("PYTHONUNBUFFERED", "1")
    base.setdefault("RERUN_ANALYTICS", "0")
    cpu_env = dict(base, JAX_PLATFORMS="cpu")
    cpu_env["XLA_FLAGS"] = (base.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    cpu_env["OMP_NUM_THREADS"] = "1"
    gpu_env = dict(base)

    cpu = Lane("cpu", args.cpu_workers, cpu_env, runs)
    gpu = Lane("gpu", 1, gpu_env, runs)
    jobs = []
    for lane, specs in ((cpu, args.cpu), (gpu, args.gpu)):
        for spec in specs:
            for job in parse_job(spec):
                if (runs / job["folder"] / "summary.json").exists():
                    continue
                job.update(id=job["folder"].replace("/", "__"), cmd=run_cmd(job, runs), lane=lane.name, state="queued")
                lane.queue.append(job)
                jobs.append(job)
    for i, c in enumerate(args.gpu_first):
        job = {"id": f"gpu-first-{i}", "cmd": ["bash", "-c", c], "lane": "gpu", "state": "queued"}
        gpu.queue.insert(i, job)
        jobs.append(job)
    for i, c in enumerate(args.gpu_cmd):
        job = {"id": f"gpu-cmd-{i}", "cmd": ["bash", "-c", c], "lane": "gpu", "state": "queued"}
        gpu.queue.append(job)
        jobs.append(job)

    stop_file = runs / "_stress_stop"
    stop_file.unlink(missing_ok=True)
    stress = None
    if args.stress > 0 or args.stress_extra:
        logf = open(runs / "_logs" / "stress.log", "ab")
        stress = subprocess.Popen(
            [sys.executable, "-c", STRESS_WORKER, str(runs), str(max(args.stress, 1)), str(stop_file), *args.stress_extra],
            env=gpu_env,
            stdout=logf,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            start_new_session=True,
        )
        log(f"stress lane started ({args.stress} samples per finished run)")

    def write_state():
        state = {"elapsed_s": round(time.time() - t_start, 1), "jobs": [{k: v for k, v in j.items() if k != "cmd"} for j in jobs]}
        tmp = runs / "_batch.json.tmp"
        tmp.write_text(json.dumps(state, indent=1))
        tmp.replace(runs / "_batch.json")

    log(f"{len(cpu.queue)} CPU jobs on {cpu.width} workers, {len(gpu.queue)} GPU jobs; deadline {args.deadline_s:.0f} s")
    while time.time() < deadline:
        for lane in (cpu, gpu):
            lane.reap(log)
            lane.start_more(log)
        write_state()
        if not (cpu.queue or cpu.running or gpu.queue or gpu.running):
            break
        time.sleep(1)
    for lane in (cpu, gpu):
        lane.reap(log)
        lane.stop(log)
    if stress is not None:
        stop_file.touch()
        left = deadline + 10 - time.time()
        try:
            stress.wait(timeout=max(left, 5))
        except subprocess.TimeoutExpired:
            os.killpg(stress.pid, signal.SIGINT)
            try:
                stress.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(stress.pid, signal.SIGKILL)
            log("stress lane stopped at the deadline")
    write_state()
    counts = {}
    for j in jobs:
        counts[j["state"]] = counts.get(j["state"], 0) + 1
    log(f"end: {counts}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
