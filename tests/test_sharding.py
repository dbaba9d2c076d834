"""Populations and stress tests split over several devices and processes (CPU devices here)."""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import mjx_robust as mr
from mjx_robust import sharding

EXE = str(Path(sys.executable).with_name("mjx-robust"))
ARGS = [
    "run",
    "toy-gaussian",
    "--method",
    "mala",
    "--seed",
    "2",
    "--quiet",
    "--no-record",
    "--set",
    "rounds=6",
    "--set",
    "substeps=5",
    "--set",
    "n_designs=8",
    "--set",
    "n_failures=12",
    "--set",
    "quench_rounds=2",
    "--set",
    "test_samples=32",
    "--set",
    "before_rounds=2",
]


def env_with(devices: int) -> dict:
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices} " + os.environ.get("XLA_FLAGS", "")
    return env


def run_cli(args, devices=1, timeout=300):
    proc = subprocess.run([EXE, *args], env=env_with(devices), capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def compare(a, b, rtol=1e-5):
    assert a["final"].keys() == b["final"].keys()
    for key in a["final"]:
        assert a["final"][key] == pytest.approx(b["final"][key], rel=rtol, abs=1e-6), key
    assert a["predicted_failure_costs"]["values"] == pytest.approx(b["predicted_failure_costs"]["values"], rel=rtol, abs=1e-6)
    assert a["before_repair_failure_costs"] == pytest.approx(b["before_repair_failure_costs"], rel=rtol, abs=1e-6)


@pytest.fixture(scope="module")
def single_device_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("one") / "run"
    run_cli([*ARGS, "--out", str(out)], devices=1)
    run_cli(["stress-test", str(out), "--samples", "20000", "--batch", "3000"], devices=1)
    return out


def test_four_devices_give_the_single_device_result(single_device_run, tmp_path):
    out = tmp_path / "four"
    run_cli([*ARGS, "--out", str(out)], devices=4)
    one = json.loads((single_device_run / "summary.json").read_text())
    four = json.loads((out / "summary.json").read_text())
    assert one["device"]["devices_used"] == 1
    assert four["device"]["devices_used"] == 4 and four["device"]["count"] == 4
    compare(one, four)
    run_cli(["stress-test", str(out), "--samples", "20000", "--batch", "3000"], devices=4)
    s1 = json.loads((single_device_run / "stress_test.json").read_text())
    s4 = json.loads((out / "stress_test.json").read_text())
    assert s4["device"]["devices_used"] == 4
    assert s1["observed"] == pytest.approx(s4["observed"], rel=1e-5, abs=1e-9)  # float32 costs, fused differently
    assert s1["failure_rate"] == s4["failure_rate"]


def test_populations_really_are_split_across_devices():
    code = textwrap.dedent(
        """
        import jax, mjx_robust as mr
        from mjx_robust.engine import Engine
        sc = mr.scenarios.load("toy-gaussian", n_designs=8, n_failures=4, rounds=2, substeps=2, test_samples=8)
        eng = Engine(sc.problem, sc.config)
        key = jax.random.key(0)
        st = eng.init(key)
        st, _ = eng.step(st, key, 0, eng.test_set(key))
        print(eng.device_count, len(st.designs.sharding.device_set), st.designs.addressable_shards[0].data.shape[0],
              len(st.failures.sharding.device_set))
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], env=env_with(4), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    count, design_devices, shard_rows, failure_devices = map(int, proc.stdout.split())
    assert count == 4 and design_devices == 4 and shard_rows == 2 and failure_devices == 4


def test_device_count_resolution():
    # one visible device in this process
    assert sharding.resolve_device_count("all", (10, 10)) == 1
    with pytest.raises(mr.ConfigError, match="only 1 JAX device"):
        sharding.resolve_device_count("3", (9, 9))
    with pytest.raises(mr.ConfigError, match="devices must be 'all' or a positive integer"):
        mr.RunConfig(devices="many")


def test_indivisible_population_is_rejected_with_a_clear_message(tmp_path):
    proc = subprocess.run(
        [EXE, *ARGS, "--out", str(tmp_path / "x"), "--devices", "4", "--set", "n_designs=6"],
        env=env_with(4),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2
    assert "not divisible by devices=4" in proc.stderr and "Traceback" not in proc.stderr
    # "all" picks the largest count that divides both populations (6 and 12 on 4 devices -> 3)
    out = tmp_path / "auto"
    run_cli([*ARGS, "--out", str(out), "--set", "n_designs=6"], devices=4)
    assert json.loads((out / "summary.json").read_text())["device"]["devices_used"] == 3


def free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_process_distributed_run_agrees(single_device_run, tmp_path):
    out = tmp_path / "mp"
    port = free_port()
    procs = [
        subprocess.Popen(
            [EXE, *ARGS, "--out", str(out), "--coordinator", f"localhost:{port}", "--num-processes", "2", "--process-id", str(i)],
            env=env_with(2),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["device"]["processes"] == 2 and summary["device"]["devices_used"] == 4
    compare(json.loads((single_device_run / "summary.json").read_text()), summary)
    assert not list(out.glob("*.tmp"))  # only process 0 wrote, atomically
