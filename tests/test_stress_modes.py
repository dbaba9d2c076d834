"""The stress test's failure-mode pass: bounded batches (a vmapped eigen-decomposition of
every observed failure at once crashed cuSolver at 1e5 samples), equal results whatever the batch,
the observed failures' own modes and the line in words, and a failing device.

All on the shared tiny toy-gaussian run (``finished_run``), whose problem is wrapped so that each
compiled call of its cost reports how many samples it got.
"""

import dataclasses
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_robust import modes as modes_lib
from mjx_robust import runfolder as io
from mjx_robust import runner
from mjx_robust.cli import main

N = 20_000  # stress samples; the design fails on a few hundred of them (about 1.7 %)
BATCH = 64


def _spied(scenario, sizes: list[int]):
    """``scenario`` with a cost that appends the batch size of each call to ``sizes``, and a signature."""
    problem = scenario.problem
    inner = problem.cost

    def record(value):
        sizes.append(int(np.shape(value)[0]) if np.ndim(value) else 1)
        return value

    def cost(x, y):
        out = inner(x, y)
        j = out[0] if problem.has_aux else out
        j = jax.pure_callback(record, jax.ShapeDtypeStruct(jnp.shape(j), jnp.result_type(j)), j, vmap_method="expand_dims")
        return (j, out[1]) if problem.has_aux else j

    def signature(scenario):
        """Which side of zero the first coordinate is on: 1 above."""

        def label(x, y, outputs):
            return (jax.tree.leaves(y)[0].reshape(-1)[0] > 0).astype("int32")

        return label

    spec = dataclasses.replace(scenario.spec, signature=signature)
    return dataclasses.replace(scenario, problem=dataclasses.replace(problem, cost=cost), spec=spec)


def _pass(folder_path, batch, sizes):
    summary, scenario, folder = runner.load_run(folder_path)
    scenario = _spied(scenario, sizes)
    problem = scenario.problem
    pops = folder.read_populations()
    design = io.unflatten_tree(pops, "design", problem.design_shape(), where=folder.populations)
    key = jax.random.fold_in(jax.random.key(int(summary["seed"])), runner.STRESS_KEY_SALT)
    return runner.observed_failure_modes(scenario, folder, design, key, N, batch)


@pytest.fixture(scope="module")
def passes(finished_run, tmp_path_factory):
    run = tmp_path_factory.mktemp("stress_modes") / "run"
    shutil.copytree(finished_run, run)
    # reference modes: those of plain Monte Carlo's failure samples (none of the run's predicted failures fails);
    # they are simulated in batches of modes.EVAL_BATCH (failure_modes_report), the stress samples in BATCH
    runner.estimate_run(run, method="mc", budget=3000, record=False)  # ~50 samples: fewer than BATCH
    small, whole = [], []
    return run, _pass(run, BATCH, small), small, _pass(run, N, whole), whole


def test_every_simulation_of_the_mode_pass_gets_at_most_one_batch(passes):
    _, fm, sizes, _, _ = passes
    assert fm["available"] and fm["failures"] > 2 * BATCH, fm.get("failures")  # so one call of all would exceed a batch
    assert sizes and max(sizes) <= BATCH, sorted(set(sizes))


def test_results_do_not_depend_on_the_batch(passes):
    _, small, _, whole, whole_sizes = passes
    assert max(whole_sizes) > BATCH  # the comparison is with unbatched calls
    for key in ("failures", "source", "generic", "signature", "own", "observed_signature", "assignments", "summary"):
        assert small[key] == whole[key], key


def test_observed_failures_get_modes_of_their_own_and_a_line_in_words(passes):
    _, fm, _, _, _ = passes
    own, total = fm["own"], fm["failures"]
    assert sum(own["counts"]) + own["unmatched"] == total and own["unmatched"] <= 0.01 * total
    sig = fm["observed_signature"]
    # the test's signature (first coordinate above zero) splits the observed failures in at most two kinds, all counted
    assert sig["kinds"] <= 2 and sum(sig["counts"]) + sig["other"] == total and sig["other"] == 0
    assert sig["meaning"] == "Which side of zero the first coordinate is on"
    assert fm["summary"].startswith(f"failures by mode {own['counts']}") and "which side of zero" in fm["summary"]
    assert fm["source"].startswith("estimate.json (mc") and fm["generic"]["reference_samples"] > 10
    assert f"({fm['generic']['reference_samples']} samples)" in fm["summary"]
    # the reference samples are draws of the same failure set: most observed failures fall in their modes
    assert fm["generic"]["unmatched"] <= 0.2 * total and fm["signature"]["unmatched"] == 0


def test_map_in_batches_pads_the_last_batch_and_keeps_the_order():
    calls = []

    def fn(tree):
        calls.append(tree["a"].shape[0])
        return {"twice": 2 * tree["a"], "sum": tree["a"].sum(axis=1)}

    a = np.arange(23 * 2).reshape(23, 2)
    out = modes_lib.map_in_batches(fn, {"a": a}, 5)
    assert calls == [5] * 5
    np.testing.assert_array_equal(out["twice"], 2 * a)
    np.testing.assert_array_equal(out["sum"], a.sum(axis=1))
    calls.clear()
    assert modes_lib.map_in_batches(fn, {"a": a}, 100)["twice"].shape == (23, 2) and calls == [23]
    with pytest.raises(modes_lib.ConfigError, match="batch must be a positive integer"):
        modes_lib.map_in_batches(fn, {"a": a}, 0)


def test_a_device_that_fails_the_pass_leaves_the_stress_test_with_the_reason(passes, monkeypatch, capsys):
    run = passes[0]

    def broken(*args, **kwargs):
        raise jax.errors.JaxRuntimeError("INTERNAL: gpusolverDnSsyevjBatched_bufferSize failed: cuSolver invalid value error")

    monkeypatch.setattr(runner, "_observed_failure_modes", broken)
    assert main(["stress-test", str(run), "--samples", "500", "--no-before"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "no failure modes: the failure-mode pass failed on the CPU: INTERNAL: gpusolverDnSsyevjBatched" in out[0]
    fm = io.read_json(run / "stress_test.json")["failure_modes"]
    assert fm["available"] is False and "cuSolver invalid value error" in fm["why"]


def test_an_accelerator_that_fails_the_pass_is_replaced_by_the_cpu(passes, monkeypatch):
    run, small = passes[0], passes[1]
    real_devices, real_pass = jax.devices, runner._observed_failure_modes
    platforms = []

    class FakeGpu:
        platform = "gpu"

    def devices(backend=None):
        return real_devices(backend) if backend is not None else [FakeGpu()]

    def flaky(*args):
        platforms.append(jax.config.jax_default_device)
        if len(platforms) == 1:
            raise jax.errors.JaxRuntimeError("INTERNAL: cuSolver invalid value error")
        return real_pass(*args)

    monkeypatch.setattr(runner, "_observed_failure_modes", flaky)
    monkeypatch.setattr(jax, "devices", devices)
    sizes = []
    fm = _pass(run, BATCH, sizes)
    monkeypatch.undo()
    assert len(platforms) == 2 and platforms[1] is not None and platforms[1].platform == "cpu"
    assert fm["computed_on"].startswith("cpu (on the gpu: INTERNAL: cuSolver invalid value error")
    assert fm["own"] == small["own"] and max(sizes) <= BATCH


def test_a_stress_test_the_device_cannot_do_exits_2_with_one_line(passes, monkeypatch, capsys):
    def broken(*args, **kwargs):
        raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate 1 TiB\nmore detail")

    monkeypatch.setattr(runner, "stress_test_run", broken)
    assert main(["stress-test", str(passes[0]), "--batch", "100000"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "the stress test failed on the device: RESOURCE_EXHAUSTED" in err[0] and "--batch" in err[0], err


def _fm(**kw):
    base = {
        "failures": 100,
        "source": "the run's predicted failures",
        "own": {"counts": [60, 40], "unmatched": 0, "share_in_reference_modes": 0.9},
        "generic": {"unmatched": 95, "reference_samples": 1},
    }
    return {**base, **kw}


def test_the_line_says_why_the_prediction_holds_few_failures():
    narrow = runner._modes_summary(_fm())
    assert narrow.startswith("failures by mode [60, 40] (modes of the 100 observed failures themselves)")
    assert "the run's predicted failures (1 sample): 5% lie within a mode of the prediction" in narrow
    assert narrow.endswith("its modes lie where 90% of the failures are but are too narrow to hold them")
    missed = runner._modes_summary(_fm(own={"counts": [60, 40], "unmatched": 0, "share_in_reference_modes": 0.4}))
    assert missed.endswith("its modes lie where only 40% of the failures are: most failures are elsewhere")
    held = runner._modes_summary(_fm(generic={"unmatched": 10, "reference_samples": 30}, signature={"unmatched": 20}))
    assert held.endswith("(30 samples): 80% have a signature the prediction has, 90% lie within a mode of the prediction")
    sig = {"meaning": "Which hiders escape", "kinds": 9, "counts": [50, 20, 10, 5, 5, 4, 3], "other": 0}
    none = runner._modes_summary(_fm(source=None, why="no predicted failure fails", observed_signature=sig))
    assert "; by which hiders escape: 9 kinds [50, 20, 10, 5, 5, 4, +6 in 3 more]; " in none
    assert none.endswith("no predicted modes to compare with (no predicted failure fails)")


def test_without_reference_modes_the_failures_still_get_their_own(finished_run, tmp_path):
    run = shutil.copytree(finished_run, tmp_path / "run")  # none of its predicted failures fails, no estimate
    fm = _pass(run, BATCH, [])
    assert fm["available"] is False and fm["source"] is None and "no predicted failure fails" in fm["why"]
    assert fm["failures"] > 0 and sum(fm["own"]["counts"]) + fm["own"]["unmatched"] == fm["failures"]
    assert "generic" not in fm and fm["summary"].endswith(f"no predicted modes to compare with ({fm['why']})")
