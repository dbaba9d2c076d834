"""scripts/gpu_targets.sh (the scenarios' GPU measurements in one call) and its summary.

The summary is checked on a made-up scratch folder (timeouts, failed parts, a formation stress
test that exits 2 with one line, a part that never started); the script itself runs in its SMOKE
mode on the CPU with one cheap row (the whole smoke, every row, is the documented command in
scripts/README.md: minutes on 2 cores).
"""

import importlib.util
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "gpu_targets.sh"


@pytest.fixture(scope="module")
def targets():
    spec = importlib.util.spec_from_file_location("gpu_targets", ROOT / "scripts" / "gpu_targets.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write(path: Path, doc) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


def _timing(name, rc=0, wall=1.0, timed_out=False, timeout=60):
    return {"name": name, "rc": rc, "wall_s": wall, "timed_out": timed_out, "timeout_s": timeout, "t_start_s": 0.0, "command": "x"}


def test_summary_names_each_row_its_card_and_what_stopped_it(targets, tmp_path):
    work = tmp_path / "work"
    gpu = {"platform": "gpu", "kind": "NVIDIA H100 80GB HBM3", "count": 1}
    timings = [
        _timing("push_mala", rc=124, wall=330.0, timed_out=True, timeout=330),
        _timing("f16_mala", wall=52.5, timeout=330),
        _timing("round_search", wall=40.0, timeout=120),
        _timing("bench_push", wall=200.0, timeout=300),
        _timing("stress_bench", rc=124, wall=60.0, timed_out=True, timeout=60),
    ]
    work.mkdir()
    (work / "timings.jsonl").write_text("".join(json.dumps(t) + "\n" for t in timings))
    (work / "device.txt").write_text("NVIDIA H100 80GB HBM3, 81559 MiB, 550.54")
    # push: stopped after 3 rounds (the round log of an unfinished run)
    push = work / "runs" / "push-franka-mala-s0"
    _write(push / "run.json", {"config": {"rounds": 10}})
    (push / "rounds.jsonl").write_text(
        "".join(json.dumps({"k": k, "row": {"wall_time": w}}) + "\n" for k, w in enumerate([170.0, 7.0, 7.4]))
    )
    # f16: finished in 52.5 s
    f16 = work / "runs" / "f16-gcas-mala-s0"
    _write(f16 / "summary.json", {"config": {"rounds": 100}, "device": gpu, "wall_time_s": 50.0})
    np.savez(f16 / "history.npz", wall_time=np.array([30.0] + [0.2] * 99))
    _write(
        work / "bench" / "bench_round.json",
        {
            "device": gpu,
            "scenario": "search-6v10",
            "rows": [{"n_failures": 10, "round_s": 0.08, "compile_s": 9.0}, {"n_failures": 100, "round_s": 0.09, "compile_s": 9.5}],
        },
    )
    command = "scripts/bench_push.py --sizes 1,256,4096 --grad-sizes 256,4096 --modes forward,grad_design --cpu-episodes 5"
    rows = [
        {"backend": "mjx", "mode": "forward", "batch": 4096, "seconds": 0.3, "steps_per_s": 1.36e6, "first_call_s": 20.0},
        {"backend": "mjx", "mode": "grad_design", "batch": 256, "seconds": 0.5, "steps_per_s": 5.1e4, "first_call_s": 50.0},
    ]
    rows += [{"backend": "mujoco_cpu", "mode": f"m{i}", "batch": 1, "seconds": 0.25, "steps_per_s": 2000.0} for i in range(4)]
    _write(
        work / "bench" / "bench_push_gpu.json", {"device": {**gpu, "host": "h"}, "steps_per_episode": 100, "command": command, "rows": rows}
    )
    stress_rows = [
        {"scenario": "search-6v10", "samples": 100000, "batch": 10000, "cold_s": 4.2, "warm_s": 0.5, "compile_s": 1.3, "failure_rate": 0.3},
        {"scenario": "formation-5", "error": "JaxRuntimeError: cuSolver"},
    ]  # formation-10: the part's timeout came first
    _write(work / "bench" / "bench_stress.json", {"device": gpu, "rows": stress_rows})
    (work / "logs").mkdir()
    out = tmp_path / "out"
    args = [
        "summary",
        str(work),
        "--out",
        str(out),
        "--total-s",
        "480",
        "--smoke",
        "0",
        "--deadline-s",
        "500",
        "--stress-scenarios",
        "search-6v10 formation-5 formation-10",
    ]
    assert targets.main(args) == 0
    doc = json.loads((out / "summary.json").read_text())
    assert doc["device"].startswith("NVIDIA H100") and doc["smoke"] is False
    checks = {c["target"].split(" (")[0].split(",")[0]: c for c in doc["checks"]}
    assert all({"target", "limit_s", "measured_s", "status"} <= set(c) for c in doc["checks"])
    p = checks["push-franka MALA"]
    assert p["limit_s"] == 180 and p["measured_s"] == 330.0 and p["rounds_done"] == 3 and p["first_round_s"] == 170.0
    assert p["status"] == "not met (stopped by its timeout at 330 s; 3 of 10 rounds done, first round 170.0 s, later rounds median 7.2 s)"
    assert p["card"].startswith("NVIDIA H100 80GB HBM3, 81559 MiB, 550.54 (nvidia-smi")  # no device record: the machine's card
    f = checks["f16-gcas MALA"]
    assert (
        f["status"] == "met"
        and f["measured_s"] == 52.5
        and f["card"] == "NVIDIA H100 80GB HBM3 (gpu)"
        and f["later_rounds_median_s"] == 0.2
    )
    r = checks["search-6v10 round"]
    assert r["measured_s"] == 0.08 and r["status"] == "met" and r["round_s_by_n_y"] == {"10": 0.08, "100": 0.09}
    fwd = next(c for c in doc["checks"] if c["target"].startswith("MJX push episode throughput"))
    assert fwd["limit_s"] == round(4096 * 100 / 1e6, 8) and fwd["measured_s"] == 0.3 and fwd["status"].startswith("met (1.36e+06")
    grad = next(c for c in doc["checks"] if c["target"].startswith("push gradient rows"))
    assert grad["status"] == "not met (missing: grad_design B=4096: skipped by its --budget-s or failed)"
    cpu = next(c for c in doc["checks"] if "--cpu-episodes 5" in c["target"])
    assert cpu["status"] == "met" and cpu["measured_s"] == 1.0 and cpu["card"].startswith("host CPU")
    s = next(c for c in doc["checks"] if c["target"].startswith("search-6v10 stress test"))
    assert (
        s["status"].startswith("met (100000 samples; warm 0.5 s") and s["measured_s"] == 4.2 and s["card"] == "NVIDIA H100 80GB HBM3 (gpu)"
    )
    f5 = next(c for c in doc["checks"] if c["target"].startswith("formation-5 stress test"))
    assert f5["status"] == "not met (JaxRuntimeError: cuSolver)" and f5["measured_s"] is None
    f10 = next(c for c in doc["checks"] if c["target"].startswith("formation-10 stress test"))
    assert f10["status"] == "not measured (stopped by its timeout before this scenario)" and f10["card"] is None
    md = (out / "README.md").read_text()
    assert "| target | card | limit s | measured s | status |" in md and "NVIDIA H100 80GB HBM3 (gpu)" in md
    assert md.count("\n| ") >= len(doc["checks"]) + 1


def test_smoke_mode_runs_one_row_on_the_cpu(tmp_path):
    out, work = tmp_path / "out", tmp_path / "work"
    env = {
        **os.environ,
        "SMOKE": "1",
        "NO_WHEELS": "1",
        "PY": sys.executable,
        "ROWS": "stress",
        "STRESS_SCENARIOS": "toy-gaussian",
        "OUT": str(out),
        "WORK": str(work),
        "PYTHONPATH": str(ROOT),
        "DEADLINE_S": "400",
    }
    res = subprocess.run(["bash", str(SCRIPT)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    doc = json.loads((out / "benchmarks" / "gpu" / "summary.json").read_text())
    assert doc["smoke"] is True and doc["rows"] == ["stress"]
    by_status = {c["target"].split(": ", 1)[1].split(",")[0]: c["status"] for c in doc["checks"]}
    stress = next(c for c in doc["checks"] if "toy-gaussian stress test" in c["target"])
    assert stress["measured_s"] > 0 and stress["status"].split(" (")[0] in ("met", "not met") and stress["card"] == "cpu (cpu)"
    assert stress["samples"] == 2000 and stress["compiles_warm"] == 0  # the warm call compiled nothing
    assert by_status["push-franka MALA"] == "not measured (row not selected: ROWS)"
    with tarfile.open(out / "gpu_targets_logs.tar.gz") as tar:
        names = tar.getnames()
    assert {"work/timings.jsonl", "work/summary.json", "work/logs/stress_bench.log", "work/bench/bench_stress.json"} <= set(names)
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == ["README.md", "gpu_targets_logs.tar.gz", "summary.json"]


def test_summary_of_the_batch_row(targets, tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    rows = [_timing("batch_one", wall=60.0, timeout=200), _timing("batch_many", wall=100.0, timeout=200)]
    (work / "timings.jsonl").write_text("".join(json.dumps(t) + "\n" for t in rows))
    for where, cost in (("matrix_one", 1.25), ("matrix_batch", 1.25000001)):
        _write(
            work / where / "search-6v10" / "mala-s0" / "summary.json",
            {"final": {"test_cost_mean": cost}, "device": {"kind": "H200", "platform": "gpu"}},
        )
    out = tmp_path / "out"
    args = ["summary", str(work), "--out", str(out), "--rows", "batch", "--batch-scenario", "search-6v10", "--batch-seeds", "0,1,2,3"]
    assert targets.main(args) == 0
    check = json.loads((out / "summary.json").read_text())["checks"][-1]
    assert check["target"].startswith("matrix search-6v10 --methods mala --batch, 4 seeds")
    assert check["limit_s"] == 120.0 and check["measured_s"] == 100.0 and check["one_seed_s"] == 60.0
    assert check["status"] == "met (seed 0 agrees with the run alone)" and check["card"] == "H200 (gpu)"
