"""The mjx-robust command line, run folders, kill-and-resume, and the stress test."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust import runfolder as io
from mjx_robust.cli import main
from mjx_robust.recording import entity_paths
from mjx_robust.stress import stress_costs, stress_test, wilson_interval

SMOKE = ["--set", "rounds=3", "--set", "substeps=3", "--set", "n_designs=3", "--set", "n_failures=3", "--set", "test_samples=8"]
VOLATILE = {"wall_time_s", "main_wall_time_s", "resumed_at_round", "device", "phases", "compilation_cache"}


def cli(*args):
    """Run the installed console script; returns (rc, stdout, stderr)."""
    exe = Path(sys.executable).with_name("mjx-robust")
    proc = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=300)
    return proc.returncode, proc.stdout, proc.stderr


@pytest.mark.parametrize("method", ["mala", "rmh", "gd", "dr"])
def test_every_method_runs_and_writes_results(tmp_path, method, capsys):
    out = tmp_path / method
    assert main(["run", "toy-gaussian", "--method", method, "--seed", "1", "--out", str(out), "--quiet", *SMOKE]) == 0
    summary = io.read_json(out / "summary.json")
    assert summary["method"] == method and summary["scenario"] == "toy-gaussian" and summary["seed"] == 1
    assert summary["config"]["rounds"] == 3 and "jax" in summary["versions"] and "mujoco" in summary["versions"]
    assert summary["device"]["platform"] == "cpu"
    hist = io.read_npz(out / "history.npz")
    assert hist["test_cost_mean"].shape == (3,)
    pops = io.read_npz(out / "populations.npz")
    assert pops["designs/0"].shape == (3, 2) and pops["failures/0"].shape == (3, 2)
    paths = entity_paths(out / "failures.rrd")
    assert "/curves/test_cost_mean" in paths
    assert not (out / "checkpoint.npz").exists()
    assert main(["stress-test", str(out), "--samples", "5000"]) == 0
    report = io.read_json(out / "stress_test.json")
    assert report["samples"] == 5000 and 0 <= report["p_worse_than_predicted"] <= 1
    lo, hi = report["failure_rate_ci95"]
    assert lo <= report["failure_rate"] <= hi


def test_record_rewrites_the_recording_of_a_run_made_without_one(tmp_path, capsys):
    out = tmp_path / "norec"
    assert main(["run", "toy-gaussian", "--out", str(out), "--quiet", "--no-record", *SMOKE]) == 0
    assert not (out / "failures.rrd").exists()
    assert main(["record", str(out)]) == 0
    assert "/curves/test_cost_mean" in entity_paths(out / "failures.rrd")


def test_console_script_run_then_stress_test(tmp_path):
    out = tmp_path / "run"
    rc, stdout, stderr = cli("run", "toy-gaussian", "--method", "mala", "--seed", "0", "--out", str(out), *SMOKE)
    assert rc == 0, stderr
    assert "test cost" in stdout
    rc, stdout, stderr = cli("stress-test", str(out), "--samples", "2000")
    assert rc == 0, stderr
    assert "P(worse than predicted)" in stdout
    rc, stdout, _ = cli("list")
    assert rc == 0 and "toy-gaussian" in stdout


@pytest.mark.parametrize(
    "args,needle",
    [
        (["run", "no-such-scenario", "--out", "{tmp}/a"], "unknown scenario 'no-such-scenario'"),
        (["run", "toy-gaussian", "--out", "{tmp}/b", "--set", "roundz=3"], "unknown key 'roundz'"),
        (["run", "toy-gaussian", "--out", "{tmp}/c", "--set", "rounds=three"], "rounds must be an integer"),
        (["run", "toy-gaussian", "--out", "{tmp}/d", "--set", "step_size_design=-0.1"], "step_size_design must be a positive"),
        (["run", "toy-gaussian", "--out", "{tmp}/e", "--set", "novalue"], "--set expects key=value"),
        (["stress-test", "{tmp}/missing"], "not a run folder"),
        (["run", "toy-gaussian", "--out", "{tmp}/f", "--method", "sgd"], "invalid choice"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, args, needle, capsys):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    with pytest.raises(SystemExit) if "sgd" in args else _nullcontext() as exc:
        rc = main(args)
    rc = exc.value.code if "sgd" in args else rc
    err = capsys.readouterr().err
    assert rc == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert needle in lines[0] and "Traceback" not in err


def test_unreadable_run_folder_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "summary.json").write_text("{not json")
    assert main(["stress-test", str(bad)]) == 2
    assert "not readable JSON" in capsys.readouterr().err


def test_refuses_to_overwrite_and_resume_mismatch(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "toy-gaussian", "--out", str(out), "--quiet", *SMOKE]) == 0
    assert main(["run", "toy-gaussian", "--out", str(out), "--quiet", *SMOKE]) == 2
    assert "already holds a finished run" in capsys.readouterr().err
    (out / "summary.json").unlink()
    assert main(["run", "toy-gaussian", "--out", str(out), "--quiet", "--seed", "5", "--resume", *SMOKE]) == 2
    assert "started with seed=0" in capsys.readouterr().err


def test_resume_starts_a_fresh_run_and_reports_a_finished_one(tmp_path, capsys):
    out = tmp_path / "q"
    assert main(["run", "toy-gaussian", "--out", str(out), "--quiet", "--resume", *SMOKE]) == 0
    first = io.read_json(out / "summary.json")
    assert main(["run", "toy-gaussian", "--out", str(out), "--quiet", "--resume", *SMOKE]) == 0
    assert io.read_json(out / "summary.json") == first  # not rerun, not rewritten
    # only the same run is reported: another seed or method is refused, not answered with this one
    capsys.readouterr()
    for other in (["--seed", "1"], ["--method", "rmh"]):
        assert main(["run", "toy-gaussian", "--out", str(out), "--quiet", "--resume", *SMOKE, *other]) == 2
        assert "it was started with" in capsys.readouterr().err
    assert io.read_json(out / "summary.json") == first


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _strip(summary):
    return {k: v for k, v in summary.items() if k not in VOLATILE}


def test_sigkill_mid_run_then_resume_gives_same_summary(tmp_path):
    args = [
        "toy-gaussian",
        "--method",
        "mala",
        "--seed",
        "3",
        "--quiet",
        "--no-record",
        "--set",
        "rounds=150",
        "--set",
        "substeps=20",
        "--set",
        "n_designs=64",
        "--set",
        "n_failures=256",
        "--set",
        "quench_rounds=10",
        "--set",
        "tempering=5",
        "--set",
        "test_samples=16",
        "--set",
        "before_rounds=2",
    ]
    killed = tmp_path / "killed"
    exe = Path(sys.executable).with_name("mjx-robust")
    proc = subprocess.Popen([str(exe), "run", *args, "--out", str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ck = killed / "checkpoint.npz"
    deadline = time.time() + 240
    done_rounds = 0
    while time.time() < deadline:
        if ck.exists():
            try:
                done_rounds = int(np.load(ck)["next_round"])
            except Exception:
                done_rounds = 0  # being replaced; atomic rename means the next read succeeds
            if done_rounds >= 10:
                break
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "summary.json").exists(), "the run finished before it could be killed; make it longer"
    assert 10 <= done_rounds < 150
    # the checkpoint left behind is a complete, readable file
    assert int(np.load(ck)["next_round"]) >= done_rounds

    assert main(["run", *args, "--out", str(killed), "--resume"]) == 0
    resumed = io.read_json(killed / "summary.json")
    assert resumed["resumed_at_round"] >= 10

    straight = tmp_path / "straight"
    assert main(["run", *args, "--out", str(straight)]) == 0
    uninterrupted = io.read_json(straight / "summary.json")
    assert _strip(resumed) == _strip(uninterrupted)
    h1, h2 = io.read_npz(killed / "history.npz"), io.read_npz(straight / "history.npz")
    for key in h1:
        if key != "wall_time":
            np.testing.assert_array_equal(h1[key], h2[key], err_msg=key)
    p1, p2 = io.read_npz(killed / "populations.npz"), io.read_npz(straight / "populations.npz")
    assert set(p1) == set(p2)
    for key in p1:
        np.testing.assert_array_equal(p1[key], p2[key], err_msg=key)


def test_stress_test_is_batch_independent_and_reports_correctly():
    sc = mr.scenarios.load("toy-gaussian")
    design = jnp.array([0.5, -0.5])
    key = jax.random.key(11)
    c1, f1 = stress_costs(sc.problem, design, key, 1000, batch=128)
    c2, f2 = stress_costs(sc.problem, design, key, 1000, batch=1000)
    np.testing.assert_array_equal(c1, c2)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(f1, c1 >= sc.problem.failure_level)
    failures = jnp.array([[3.0, 0.0], [0.0, 0.0]])
    rep = stress_test(sc.problem, design, key, n=1000, batch=300, predicted_failures=failures)
    worst = float(sc.problem.cost(design, failures[0]))
    assert rep["predicted"]["max"] == pytest.approx(worst, rel=1e-6)
    assert rep["p_worse_than_predicted"] == pytest.approx(np.mean(c1 > worst))
    assert rep["failure_rate"] == pytest.approx(np.mean(c1 >= sc.problem.failure_level))
    assert rep["observed"]["max"] == pytest.approx(c1.max())
    assert rep["observed"]["q99"] == pytest.approx(np.percentile(c1, 99))


def test_stress_test_counts_nonfinite_costs_as_failures():
    problem = mr.Problem(
        cost=lambda x, y: jnp.where(y[0] > 1.0, jnp.nan, y[0]),
        design_prior=mr.priors.Normal(0, 1, (1,)),
        failure_prior=mr.priors.Normal(0, 1, (1,)),
        failure_level=5.0,
    )
    rep = stress_test(problem, jnp.zeros(1), jax.random.key(0), n=4000, batch=1000)
    p = 1 - 0.8413447460685429  # P(y > 1)
    assert abs(rep["nonfinite"] - 4000 * p) < 5 * np.sqrt(4000 * p * (1 - p))  # 635 +- 5 x 23
    assert rep["failure_rate"] == pytest.approx(rep["nonfinite"] / 4000)
    assert rep["observed"]["max"] == float("inf")


def test_failure_predicate_replaces_the_level_in_stress_tests_and_history():
    # J = y0 (level 1.5 alone would give P = 0.067), but the predicate says "fails when |y1| > 1" (P = 0.317);
    # with has_aux the predicate reads the simulation's outputs, not the cost.
    problem = mr.Problem(
        cost=lambda x, y: (y[0] + 0.0 * x[0], {"y1": y[1]}),
        has_aux=True,
        failure_fn=lambda J, out: jnp.abs(out["y1"]) > 1.0,
        design_prior=mr.priors.Normal(0, 1, (1,)),
        failure_prior=mr.priors.Normal(0, 1, (2,)),
        failure_level=1.5,
    )
    n = 20_000
    costs, failed = stress_costs(problem, jnp.zeros(1), jax.random.key(3), n, batch=5000)
    rep = stress_test(problem, jnp.zeros(1), jax.random.key(3), n=n, batch=5000)
    p = 2 * 0.15865525393145707  # P(|N(0,1)| > 1)
    se = (p * (1 - p) / n) ** 0.5
    assert abs(rep["failure_rate"] - p) < 4 * se
    assert rep["failure_rate"] == pytest.approx(failed.mean())
    assert rep["failure_predicate"] is True
    # the level alone would give a different rate: the predicate is what is used
    assert abs(np.mean(costs >= 1.5) - rep["failure_rate"]) > 10 * se
    # the engine's history uses the same predicate
    result = mr.predict_and_repair(
        problem,
        jax.random.key(0),
        rounds=2,
        substeps=2,
        n_designs=2,
        n_failures=2,
        test_samples=4000,
        step_size_design=1e-3,
        step_size_failure=1e-3,
    )
    assert abs(result.history["test_failure_rate"][-1] - p) < 4 * (p * (1 - p) / 4000) ** 0.5


def test_wilson_interval():
    lo, hi = wilson_interval(0, 100)
    assert lo == 0.0 and 0.03 < hi < 0.04
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)


def test_stress_test_line_survives_non_finite_quantiles(monkeypatch, capsys, tmp_path):
    """A stress test whose upper quantiles are non-finite (stored as JSON null; grid power flows
    without a solution) is printed, not a TypeError traceback."""
    import mjx_robust.runner as runner_module

    report = {
        "samples": 20000,
        "nonfinite": 43,
        "observed": {"q50": 10.3, "q99": 28.8, "max": None},
        "predicted": {"max": 17.8},
        "p_worse_than_predicted": 0.0198,
        "failure_rate": 1.0,
        "failure_rate_ci95": [0.9998, 1.0],
        "before_repair": {"failure_rate": 1.0},
    }
    monkeypatch.setattr(runner_module, "stress_test_run", lambda *a, **k: report)
    assert main(["stress-test", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "max inf (43 non-finite)" in out and "failure rate 1 [0.9998, 1]" in out


def test_stress_test_uses_the_evaluation_it_is_given():
    """``evaluated`` (what stress_test_run computes once for the stress table and the mode pass) is
    used as is: a failure mask that the design's real costs would not give shows in the report."""
    from mjx_robust.stress import stress_costs, stress_test

    problem = mr.Problem(
        cost=lambda x, y: jnp.sum((y - x) ** 2),
        design_prior=mr.priors.Normal(0.0, 1.0, (1,)),
        failure_prior=mr.priors.Normal(0.0, 1.0, (1,)),
        failure_level=100.0,
    )
    key, design = jax.random.key(4), jnp.zeros(1)
    costs, failed = stress_costs(problem, design, key, 1000, 500)
    assert not failed.any()  # J >= 100 never happens for a standard normal
    fake = np.zeros(1000, bool)
    fake[:250] = True
    rep = stress_test(problem, design, key, n=1000, batch=500, evaluated=(costs, fake))
    assert rep["failure_rate"] == 0.25
    assert stress_test(problem, design, key, n=1000, batch=500)["failure_rate"] == 0.0
