"""A run compiles its programs once: the before-repair pass, the final costs and the results add no
compilation after the first round, every phase is timed in summary.json, and the persistent
compilation cache lets a second process skip the compiles."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust.engine import Engine, predict_failures
from mjx_robust.phases import PhaseClock, compile_events
from mjx_robust.priors import sample_n
from mjx_robust.runner import BEFORE_KEY_SALT, run_scenario

#: tiny toy-gaussian settings with a quench round (MALA switches kernels) and a before-repair pass
SETS = {
    "rounds": 3,
    "substeps": 2,
    "n_designs": 3,
    "n_failures": 4,
    "quench_rounds": 1,
    "test_samples": 8,
    "validation_samples": 16,
    "repair_prior_samples": 4,
    "before_rounds": 2,
}


def _eager_op(name: str) -> bool:
    """Whether a compiled program is one array operation run eagerly outside the engine's compiled
    functions (``jit(subtract)``, ``jit(broadcast_in_dim)``: a few milliseconds each), not a
    function of the run (``jit(_round)``, a cost evaluation, a second engine's round)."""
    inner = name[4:-1] if name.startswith("jit(") and name.endswith(")") else ""
    return inner == "stage" or hasattr(jax.numpy, inner) or hasattr(jax.lax, inner)


def _compiled(events):
    return [name for kind, name, _ in events if kind == "compile_s"]


@pytest.mark.parametrize("method", ["mala", "dr"])
def test_nothing_is_compiled_after_the_first_round(tmp_path, method):
    marks = []
    with compile_events() as events:

        def on_round(k, total, hist):
            marks.append(len(events))

        summary = run_scenario("toy-gaussian", tmp_path / method, method=method, seed=1, overrides=SETS, record=False, on_round=on_round)
    first, later = _compiled(events[: marks[0]]), _compiled(events[marks[0] :])
    assert "jit(_round)" in first and "jit(_initial_extras)" in first, first
    assert not _eager_op("jit(_round)") and not _eager_op("jit(costs)")  # the check below can fail
    assert all(_eager_op(name) for name in later), later  # no second round function, no cost evaluation, no engine
    phases = summary["phases"]
    assert set(phases) >= {"setup", "main rounds", "before repair", "results"}
    assert phases["main rounds"]["compiled"]["jit(_round)"]["count"] == 1
    assert sum(row["compiled"].get("jit(_round)", {"count": 0})["count"] for row in phases.values()) == 1
    for row in phases.values():
        assert row["wall_s"] >= row["trace_s"] + row["lower_s"] + row["compile_s"] - 1e-6
        assert row["execute_s"] >= 0


@pytest.fixture(scope="module")
def toy():
    """(scenario, engine) of the tiny settings, MALA: one compiled round for the tests below."""
    sc = mr.scenarios.load("toy-gaussian", **{**SETS, "method": "mala"})
    return sc, Engine(sc.problem, sc.config)


def test_before_repair_pass_samples_what_a_predict_only_engine_samples(toy):
    """The before-repair pass through the main engine's round (frozen design chains holding copies
    of the design) draws the failures that a separate predict-only engine draws, to float tolerance."""
    sc, engine = toy
    key = jax.random.key(5)
    state = engine.init(key)
    design = jax.tree.map(lambda leaf: np.asarray(leaf)[0], state.kept_design)
    key_b = jax.random.fold_in(key, BEFORE_KEY_SALT)
    failures, costs = engine.predict_for(design, key_b, 2, state=state)
    cfg = sc.config.replace(rounds=2, quench_rounds=1)
    alone = predict_failures(sc.problem, design, key_b, cfg)
    np.testing.assert_allclose(np.asarray(failures), np.asarray(alone.failures), rtol=1e-5, atol=1e-6)
    expect = jax.vmap(lambda y: sc.problem.value(design, y))(failures)
    np.testing.assert_allclose(costs, np.asarray(expect), rtol=1e-5, atol=1e-6)
    start = sample_n(sc.problem.failure_prior, engine._keys(key_b)["failures"], sc.config.n_failures)
    assert not np.allclose(np.asarray(failures), np.asarray(start))  # the failure chains moved


def test_a_frozen_round_moves_nothing(toy):
    sc, engine = toy
    key = jax.random.key(2)
    state = engine.init(key)
    frozen = ("none",) * sc.config.rounds
    inputs = engine.round_inputs(key, 0, plans=(frozen, frozen))
    new, _, out = engine._round_fn(state, *inputs, engine.test_set(key), engine.validation_set(key))
    np.testing.assert_array_equal(np.asarray(new.designs), np.asarray(state.designs))
    np.testing.assert_array_equal(np.asarray(new.failures), np.asarray(state.failures))
    np.testing.assert_array_equal(np.asarray(new.kept_design), np.asarray(state.kept_design))
    kept = jax.tree.map(lambda leaf: leaf[0], state.kept_design)
    expect = jax.vmap(lambda y: sc.problem.value(kept, y))(state.failures)
    np.testing.assert_allclose(np.asarray(out["kept_failure_costs"]), np.asarray(expect), rtol=1e-6)
    # and a moving round does move them (the check above could fail)
    moved, _, _ = engine._round_fn(state, *engine.round_inputs(key, 0), engine.test_set(key), engine.validation_set(key))
    assert not np.array_equal(np.asarray(moved.failures), np.asarray(state.failures))


def test_phase_clock_attributes_compiles_to_the_open_phase():
    clock = PhaseClock()
    with clock.phase("a"):
        jax.jit(lambda x: x * 3.0 + 1.0)(np.arange(7.0)).block_until_ready()
    with clock.phase("b"):
        pass
    rep = clock.report()
    assert rep["a"]["compiles"] >= 1 and rep["a"]["compile_s"] > 0
    assert rep["b"]["compiles"] == 0 and rep["b"]["compile_s"] == 0
    assert "a " in clock.line() and "compiling" in clock.line()


def test_second_process_reads_the_compiled_round_from_the_persistent_cache(tmp_path):
    """Two processes, the same run settings and seeds apart: the second reads the round (and
    the other programs worth caching) from the cache folder instead of compiling them."""
    cache = tmp_path / "cache"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("MJX_ROBUST_CACHE_DIR", None)
    summaries = []
    sets = [f"--set={k}={v}" for k, v in {**SETS, "rounds": 1, "before_rounds": 1}.items()]
    for seed in (0, 1):
        out = tmp_path / f"s{seed}"
        cmd = [
            sys.executable,
            "-m",
            "mjx_robust.cli",
            "run",
            "toy-gaussian",
            "--seed",
            str(seed),
            "--out",
            str(out),
            "--quiet",
            "--no-record",
        ]
        proc = subprocess.run([*cmd, *sets, "--cache-dir", str(cache)], env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        assert "time: setup" in proc.stdout  # the one line of phases
        summaries.append(json.loads((out / "summary.json").read_text()))
    first, second = (s["phases"]["main rounds"] for s in summaries)
    assert summaries[1]["compilation_cache"] == {"enabled": True, "dir": str(cache)}
    assert first["cache_hits"] == 0
    assert second["cache_hits"] >= 1  # the round at least (it compiles for well over the 1 s threshold here)
    assert any(Path(cache).iterdir())


def test_no_cache_leaves_the_folder_alone(tmp_path, monkeypatch):
    from mjx_robust import compile_cache
    from mjx_robust.cli import main

    before = jax.config.jax_compilation_cache_dir
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "never"))
    sets = [f"--set={k}={v}" for k, v in {**SETS, "rounds": 1, "before_rounds": 0}.items()]
    try:
        assert main(["run", "toy-gaussian", "--out", str(tmp_path / "r"), "--quiet", "--no-record", "--no-cache", *sets]) == 0
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
        compile_cache._reset()
    assert not (tmp_path / "never").exists()
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["compilation_cache"]["enabled"] is False


def test_bench_round_script_runs(tmp_path):
    """scripts/bench_round.py times the engine's own round (its call signature kept in step)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_round", Path(__file__).resolve().parents[1] / "scripts" / "bench_round.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "round.json"
    assert module.main(["--scenario", "toy-gaussian", "--sizes", "4", "--substeps", "2", "--repeats", "1", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["n_failures"] for r in rows] == [4] and rows[0]["round_s"] > 0
