"""``mjx-robust estimate DIR``: estimate.json, the failure samples, the modes, modes.rrd, the
stress test's failures sorted into modes, and bad input (one line, exit code 2).

One tiny toy-gaussian run (``J >= 2``, P(failure) ~ 4 % for its design) is shared by the
tests of this file.
"""

import math

import jax
import numpy as np
import pytest

from mjx_robust import runfolder as io
from mjx_robust.cli import main
from mjx_robust.recording import entity_paths
from mjx_robust.runner import ESTIMATE_SAMPLES, MODES_RECORDING, estimate_run
from mjx_robust.scenarios import load

SMOKE = ["--set", "rounds=3", "--set", "substeps=3", "--set", "n_designs=3", "--set", "n_failures=3", "--set", "test_samples=8"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("estimate") / "run"
    assert main(["run", "toy-gaussian", "--seed", "3", "--out", str(out), "--quiet", *SMOKE]) == 0
    return out


def test_estimate_writes_its_results_and_agrees_with_plain_monte_carlo(run_dir, capsys):
    assert main(["estimate", str(run_dir), "--method", "mc", "--budget", "20000", "--no-record"]) == 0
    mc = io.read_json(run_dir / "estimate.json")
    assert mc["method"] == "mc" and mc["simulator_calls"] == 20000 and mc["interval_kind"] == "clopper-pearson"
    assert main(["estimate", str(run_dir), "--method", "smc", "--budget", "20000", "--set", "particles=400"]) == 0
    out = capsys.readouterr().out
    assert "smc estimate of P(failure)" in out and "estimate.json" in out
    smc = io.read_json(run_dir / "estimate.json")
    assert smc["method"] == "smc" and smc["options"] == {"particles": 400} and smc["simulator_calls"] <= 20000
    assert smc["converged"] and smc["interval"][0] <= smc["p"] <= smc["interval"][1]
    # two independent 95 % intervals of the same probability overlap (fails with probability < 0.3 %)
    assert smc["interval"][0] <= mc["interval"][1] and mc["interval"][0] <= smc["interval"][1], (smc["interval"], mc["interval"])
    assert abs(math.log(smc["p"] / mc["p"])) < 0.5
    # the failure samples: each fails for the run's design, with a positive weight and an ancestor
    arrays = io.read_npz(run_dir / ESTIMATE_SAMPLES)
    n = smc["n_failures"]
    assert n > 0 and arrays["failure_costs"].shape == (n,) and np.all(arrays["failure_costs"] >= 2.0)
    assert np.all(arrays["failure_weights"] > 0) and arrays["failure_groups"].shape == (n,)
    assert arrays["mode_labels"].shape == (n,)
    # modes: shares of a partition, representatives that fail, the largest first
    modes = smc["modes"]["generic"]
    shares = [m["share"] for m in modes["modes"]]
    assert modes["count"] == len(shares) >= 1 and abs(sum(shares) - 1) < 1e-9 and shares == sorted(shares, reverse=True)
    assert all(m["cost"] >= 2.0 and m["share_se"] >= 0 for m in modes["modes"])
    assert smc["predicted_failures"]["chains"] == 3
    paths = entity_paths(run_dir / MODES_RECORDING)
    assert "/modes/table" in paths and any(p.startswith("/after") for p in paths)


def test_is_uses_the_runs_predicted_failures_and_the_stress_test_sorts_failures_into_modes(run_dir):
    report = estimate_run(run_dir, method="is", budget=5000, record=False)
    assert report["method"] == "is" and report["is_proposal"]["count"] >= 1 and report["simulator_calls"] == 5000
    assert report["interval"][0] <= report["p"] <= report["interval"][1]
    # the modes the stress test uses: smc's failure samples (unweighted draws of the failure set;
    # is's, from 3 predicted failures, represent it less well)
    estimate_run(run_dir, method="smc", budget=20000, options={"particles": "400"}, record=False)
    assert main(["stress-test", str(run_dir), "--samples", "4000", "--no-before"]) == 0
    stress = io.read_json(run_dir / "stress_test.json")
    fm = stress["failure_modes"]
    assert fm["available"] and fm["source"].startswith("estimate.json (smc")
    failures = round(stress["failure_rate"] * 4000)
    assert fm["failures"] == failures > 0
    assert sum(fm["generic"]["counts"]) + fm["generic"]["unmatched"] == failures
    assert len(fm["assignments"]["index"]) == failures
    # the observed shares follow the estimate's (the stress test's samples are the prior's): total variation < 0.25
    tv = 0.5 * sum(abs(a - b) for a, b in zip(fm["generic"]["observed_shares"], fm["generic"]["predicted_shares"]))
    assert tv < 0.25, fm["generic"]
    assert fm["generic"]["unmatched"] <= 0.05 * failures
    # record rewrites modes.rrd from the estimate
    (run_dir / MODES_RECORDING).unlink(missing_ok=True)
    assert main(["record", str(run_dir)]) == 0
    assert "/modes/table" in entity_paths(run_dir / MODES_RECORDING)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--method", "bogus"], "unknown estimation method 'bogus'"),
        (["--budget", "0"], "--budget must be a positive"),
        (["--budget", "-3"], "--budget must be a positive"),
        (["--set", "particlez=3"], "has no option(s) ['particlez']"),
        (["--method", "smc", "--set", "moves=zero"], "moves (MCMC steps per level) must be a positive integer"),
    ],
)
def test_bad_options_exit_2_with_one_line(run_dir, args, needle, capsys):
    assert main(["estimate", str(run_dir), *args]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], lines


def test_a_folder_that_is_not_a_finished_run_exits_2(tmp_path, capsys):
    assert main(["estimate", str(tmp_path / "missing")]) == 2
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    (unfinished / "run.json").write_text("{}")
    assert main(["estimate", str(unfinished)]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 2 and "not a run folder" in lines[0] and "not a finished run" in lines[1] and "--resume" in lines[1]


def test_scenario_signatures_label_what_they_say():
    # 2 s games: the hiders' closest approaches are ~2-3 m; a sensing range at their median sees half of them
    scenario = load("search-6v10", duration=2.0)
    env, problem = scenario.params, scenario.problem
    x = problem.design_prior.sample(jax.random.key(0))
    ys = jax.vmap(problem.failure_prior.sample)(jax.random.split(jax.random.key(1), 16))
    approach = np.asarray(jax.vmap(lambda y: env.rollout(x, y).margins)(ys)) + env.sensing_range
    scenario = load("search-6v10", duration=2.0, sensing_range=float(np.median(approach)))
    env, label = scenario.params, scenario.spec.signature(scenario)
    got = np.asarray(jax.jit(jax.vmap(lambda y: label(x, y, None)))(ys))
    margins = np.asarray(jax.vmap(lambda y: env.rollout(x, y).margins)(ys))
    assert got.shape == (16, env.n_hide) and np.array_equal(got, (margins > 0).astype(int))
    assert 0 < got.mean() < 1  # some hiders escape, some are seen
    grid = load("grid-14", line_failure_prob=0.3)
    y = grid.problem.failure_prior.sample(jax.random.key(2))
    assert np.array_equal(np.asarray(grid.spec.signature(grid)(None, y, None)), np.asarray(y < 0).astype(int))


def test_the_summary_line_reads_a_non_finite_ess_written_as_null(monkeypatch, capsys):
    """An estimate that reached no failure has an infinite ESS, which estimate.json holds as null
    (the one JSON rule); the command's line reads it back as inf instead of failing to format it."""
    import mjx_robust.runner

    report = {"method": "smc", "p": 0.0, "interval": [0.0, 1e-4], "simulator_calls": 100, "ess": None, "wall_time_s": 0.1}
    monkeypatch.setattr(mjx_robust.runner, "estimate_run", lambda *args, **kwargs: report)
    assert main(["estimate", "some-run", "--method", "smc", "--no-modes", "--no-record"]) == 0
    assert "ESS inf" in capsys.readouterr().out
