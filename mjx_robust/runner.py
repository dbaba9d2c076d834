"""Running a scenario into a run folder: checkpoints, resume, results, recording, stress test.

This is what ``mjx-robust run`` and ``mjx-robust stress-test`` call; it is also the
library entry for scripts (``run_scenario``, ``stress_test_run``).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import results as io
from mjx_robust import sharding
from mjx_robust.engine import HISTORY_KEYS, Engine, EngineState
from mjx_robust.errors import ConfigError, RunDirError
from mjx_robust.scenarios import Scenario, load
from mjx_robust.scenarios.base import Artifacts
from mjx_robust.stress import stress_test

__all__ = [
    "run_scenario",
    "stress_test_run",
    "validate_run",
    "record_run",
    "load_run",
    "load_artifacts",
    "versions",
    "device_info",
    "RunFolder",
]

STRESS_KEY_SALT = 0x57E55  # the stress test's samples come from fold_in(key(seed), salt)
BEFORE_KEY_SALT = 0xBEF0  # the "before repair" prediction's key


def versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "jax": jax.__version__}
    for name in ("jaxlib", "mujoco", "mujoco_mjx", "blackjax", "rerun"):
        try:
            if name == "mujoco_mjx":
                from importlib.metadata import version

                out[name] = version("mujoco-mjx")
            elif name == "rerun":
                from importlib.metadata import version

                out[name] = version("rerun-sdk")
            else:
                out[name] = __import__(name).__version__
        except Exception:  # not installed: leave it out
            pass
    from mjx_robust import __version__

    out["mjx_robust"] = __version__
    return out


def device_info() -> dict[str, Any]:
    devices = jax.devices()
    return {
        "platform": devices[0].platform,
        "kind": devices[0].device_kind,
        "count": len(devices),
        "processes": jax.process_count(),
        "host": platform.node(),
    }


class RunFolder:
    """Paths of a run folder."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    request = property(lambda self: self.path / "run.json")
    checkpoint = property(lambda self: self.path / "checkpoint.npz")
    history = property(lambda self: self.path / "history.npz")
    populations = property(lambda self: self.path / "populations.npz")
    summary = property(lambda self: self.path / "summary.json")
    stress = property(lambda self: self.path / "stress_test.json")
    validation = property(lambda self: self.path / "validation.json")
    recording = property(lambda self: self.path / "failures.rrd")


def _is_writer() -> bool:
    return sharding.is_writer()


def _state_arrays(state: EngineState) -> dict[str, np.ndarray]:
    state = sharding.to_host(state)
    arrays = io.flatten_trees({"designs": state.designs, "failures": state.failures})
    arrays["step_size_design"] = np.asarray(state.step_size_design)
    arrays["step_size_failure"] = np.asarray(state.step_size_failure)
    arrays["best_index"] = np.asarray(state.best_index)
    return arrays


def _load_state(arrays: Mapping[str, np.ndarray], scenario: Scenario) -> EngineState:
    x_like = scenario.problem.design_shape()
    y_like = scenario.problem.failure_shape()
    return EngineState(
        designs=jax.tree.map(jnp.asarray, io.unflatten_tree(arrays, "designs", x_like)),
        failures=jax.tree.map(jnp.asarray, io.unflatten_tree(arrays, "failures", y_like)),
        step_size_design=jnp.asarray(arrays["step_size_design"], jnp.float32),
        step_size_failure=jnp.asarray(arrays["step_size_failure"], jnp.float32),
        best_index=jnp.asarray(arrays["best_index"], jnp.int32),
    )


def _request(scenario_name: str, method: str | None, seed: int, overrides: Mapping[str, Any]) -> dict[str, Any]:
    return {"scenario": scenario_name, "method": method, "seed": int(seed), "overrides": {k: str(v) for k, v in overrides.items()}}


def run_scenario(
    scenario_name: str,
    out: str | os.PathLike,
    *,
    method: str | None = None,
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
    resume: bool = False,
    record: bool = True,
    on_round: Callable[[int, int, dict[str, list[float]]], None] | None = None,
) -> dict[str, Any]:
    """Run a scenario into folder ``out`` and return its summary.

    ``overrides`` are run-config keys or scenario parameters (strings are parsed).
    With ``resume=True`` an interrupted run in ``out`` continues from its last
    checkpoint; the request (scenario, method, seed, overrides) must match.
    ``on_round(k, K, history)`` is called after every round (progress display).
    """
    overrides = dict(overrides or {})
    if method is not None:
        overrides["method"] = method
    folder = RunFolder(out)
    request = _request(scenario_name, method, seed, overrides)
    scenario = load(scenario_name, **overrides)
    cfg = scenario.config

    if folder.path.exists() and not folder.path.is_dir():
        raise RunDirError(f"{folder.path} exists and is not a folder")
    if folder.summary.exists():
        if resume:
            return io.read_json(folder.summary)
        raise RunDirError(f"{folder.path} already holds a finished run (summary.json); choose another --out")
    if folder.request.exists():
        stored = io.read_json(folder.request)
        if not resume:
            raise RunDirError(f"{folder.path} holds an unfinished run; pass --resume to continue it, or choose another --out")
        for key in ("scenario", "method", "seed", "overrides"):
            if stored.get(key) != request[key]:
                raise RunDirError(f"cannot resume {folder.path}: it was started with {key}={stored.get(key)!r}, not {request[key]!r}")
    elif resume and folder.path.exists() and any(folder.path.iterdir()):
        raise RunDirError(f"cannot resume {folder.path}: it has no run.json")

    # every process has checked the folder before process 0 writes to it
    sharding.barrier("mjx_robust:run-folder-checked")
    if _is_writer():
        folder.path.mkdir(parents=True, exist_ok=True)
        if not folder.request.exists():
            io.write_json(folder.request, {**request, "config": cfg.to_dict(), "params": dict(scenario.params)})

    key = jax.random.key(seed)
    engine = Engine(scenario.problem, cfg)
    t_start = time.perf_counter()

    # -- main rounds, checkpointed --------------------------------------------------
    state, start_round, history, elapsed = None, 0, None, 0.0
    if folder.checkpoint.exists():
        ck = io.read_npz(folder.checkpoint)
        state = _load_state(ck, scenario)
        start_round = int(ck["next_round"])
        # a key added to the history after the checkpoint was written reads as NaN rounds
        history = {
            name: ck[f"history/{name}"].tolist() if f"history/{name}" in ck else [float("nan")] * start_round for name in HISTORY_KEYS
        }
        elapsed = float(ck["elapsed"])
    resumed_at = start_round

    def checkpoint(k: int, new_state: EngineState, hist: dict[str, list[float]]) -> None:
        arrays = _state_arrays(new_state)  # a collective when processes share the state: all take part
        if _is_writer():
            arrays["next_round"] = np.asarray(k + 1)
            arrays["elapsed"] = np.asarray(elapsed + time.perf_counter() - t_start)
            for name in HISTORY_KEYS:
                arrays[f"history/{name}"] = np.asarray(hist[name], dtype=np.float64)
            io.write_npz(folder.checkpoint, arrays)
        if on_round is not None:
            on_round(k, cfg.rounds, hist)

    if start_round < cfg.rounds or state is None:
        result = engine.run(key, state=state, start_round=start_round, history=history, callback=checkpoint)
    else:  # checkpoint of the last round exists: rebuild the result without running
        result = engine.run(key, state=state, start_round=cfg.rounds, history=history)
    main_wall = elapsed + time.perf_counter() - t_start

    # -- "before repair": failures predicted for the initial design alone -------------
    initial_design = jax.tree.map(lambda leaf: leaf[_initial_best(engine, result, key)], result.initial_designs)
    before_failures = None
    if cfg.method != "dr":
        before_rounds = cfg.rounds if cfg.before_rounds < 0 else cfg.before_rounds
        if before_rounds > 0:
            before_cfg = cfg.replace(rounds=before_rounds, quench_rounds=min(cfg.quench_rounds, before_rounds), n_designs=1)
            designs = jax.tree.map(lambda leaf: jnp.asarray(leaf)[None], initial_design)
            before = Engine(scenario.problem, before_cfg, mode="predict", designs=designs).run(jax.random.fold_in(key, BEFORE_KEY_SALT))
            before_failures = before.failures
    if before_failures is None:  # DR predicts nothing, and before_rounds=0 skips it: prior samples stand in
        before_failures = result.initial_failures

    problem = scenario.problem
    cost_of = jax.jit(jax.vmap(problem.value, in_axes=(None, 0)))
    pred_costs = np.asarray(cost_of(result.design, result.failures), dtype=np.float64)
    before_costs = np.asarray(cost_of(initial_design, before_failures), dtype=np.float64)

    if _is_writer():
        io.write_npz(folder.history, {k: v for k, v in result.history.items()})
        io.write_npz(
            folder.populations,
            {
                **io.flatten_trees(
                    {
                        "design": result.design,
                        "designs": result.designs,
                        "failures": result.failures,
                        "initial_design": initial_design,
                        "initial_designs": result.initial_designs,
                        "initial_failures": result.initial_failures,
                        "before_failures": before_failures,
                    }
                ),
                "failure_costs": pred_costs,
                "before_failure_costs": before_costs,
                "best_index": np.asarray(int(result.state.best_index)),
            },
        )
        if record:
            from mjx_robust.recording import recording

            artifacts = Artifacts(
                initial_design=initial_design,
                initial_failures=before_failures,
                design=result.design,
                failures=result.failures,
                history=result.history,
            )
            with recording(folder.recording, application_id="mjx_robust"):
                scenario.record(artifacts)

    hist = result.history
    summary = {
        "status": "complete",
        "scenario": scenario.name,
        "method": cfg.method,
        "seed": int(seed),
        "config": cfg.to_dict(),
        "params": dict(scenario.params),
        "overrides": request["overrides"],
        "dims": dict(zip(("design", "failure"), problem.dims())),
        "failure_level": problem.failure_level,
        "device": {**device_info(), "devices_used": engine.device_count},
        "versions": versions(),
        "wall_time_s": time.perf_counter() - t_start + elapsed,
        "main_wall_time_s": main_wall,
        "resumed_at_round": resumed_at if resumed_at else None,
        "final": {
            "test_cost_mean": hist["test_cost_mean"][-1],
            "test_cost_max": hist["test_cost_max"][-1],
            "test_failure_rate": hist["test_failure_rate"][-1],
        },
        "predicted_failure_costs": {
            "min": float(np.min(pred_costs)),
            "mean": float(np.mean(pred_costs)),
            "max": float(np.max(pred_costs)),
            "values": pred_costs.tolist(),
        },
        "before_repair_failure_costs": {
            "min": float(np.min(before_costs)),
            "mean": float(np.mean(before_costs)),
            "max": float(np.max(before_costs)),
        },
    }
    if _is_writer():
        io.write_json(folder.summary, summary)
        if folder.checkpoint.exists():
            folder.checkpoint.unlink()
    return io.jsonable(summary)


def _initial_best(engine: Engine, result, key) -> int:
    """The initial population's best design by its (untempered) posterior on the initial failures."""
    ld = jax.jit(jax.vmap(engine.repair_logdensity(result.initial_failures, 1.0)))(result.initial_designs)
    ld = np.where(np.isfinite(np.asarray(ld)), np.asarray(ld), -np.inf)
    return int(np.argmax(ld))


def load_run(path: str | os.PathLike) -> tuple[dict[str, Any], Scenario, dict[str, np.ndarray]]:
    """(summary, rebuilt scenario, populations arrays) of a finished run folder."""
    folder = RunFolder(path)
    if not folder.path.is_dir():
        raise RunDirError(f"{folder.path} is not a run folder (no such directory)")
    summary = io.read_json(folder.summary)
    try:
        overrides = dict(summary["overrides"])
        name = summary["scenario"]
    except (KeyError, TypeError) as exc:
        raise RunDirError(f"{folder.summary} lacks the scenario or overrides ({exc})") from exc
    scenario = load(name, **overrides)
    pops = io.read_npz(folder.populations)
    return summary, scenario, pops


def stress_test_run(
    path: str | os.PathLike,
    *,
    samples: int | None = None,
    batch: int | None = None,
    seed: int | None = None,
    devices: str | int = "all",
) -> dict[str, Any]:
    """Stress-test the design of a finished run; writes and returns ``stress_test.json``."""
    summary, scenario, pops = load_run(path)
    cfg = scenario.config
    n = cfg.stress_samples if samples is None else int(samples)
    if n < 1:
        raise ConfigError(f"--samples must be >= 1; got {n}")
    problem = scenario.problem
    design = io.unflatten_tree(pops, "design", problem.design_shape())
    failures = io.unflatten_tree(pops, "failures", problem.failure_shape())
    seed = int(summary["seed"]) if seed is None else int(seed)
    key = jax.random.fold_in(jax.random.key(seed), STRESS_KEY_SALT)
    t0 = time.perf_counter()
    count = sharding.resolve_device_count(devices, ())  # batches are padded to a multiple of the count
    mesh = sharding.make_mesh(count)
    spec = sharding.chain_sharding(mesh) if mesh is not None else None
    report = stress_test(problem, design, key, n=n, batch=batch or cfg.stress_batch, predicted_failures=failures, sharding=spec)
    report.update(
        {
            "scenario": summary["scenario"],
            "method": summary["method"],
            "run_seed": int(summary["seed"]),
            "stress_seed": seed,
            "wall_time_s": time.perf_counter() - t0,
            "device": {**device_info(), "devices_used": count},
        }
    )
    if _is_writer():
        io.write_json(RunFolder(path).stress, report)
    return io.jsonable(report)


def load_artifacts(scenario: Scenario, summary: Mapping[str, Any], pops: Mapping[str, np.ndarray]) -> Artifacts:
    """The before/after designs and failures of a finished run, as the recorder sees them."""
    problem = scenario.problem
    x_like, y_like = problem.design_shape(), problem.failure_shape()
    history = io.read_npz(Path(summary["_folder"]) / "history.npz") if "_folder" in summary else {}
    return Artifacts(
        initial_design=io.unflatten_tree(pops, "initial_design", x_like),
        initial_failures=io.unflatten_tree(pops, "before_failures", y_like),
        design=io.unflatten_tree(pops, "design", x_like),
        failures=io.unflatten_tree(pops, "failures", y_like),
        history=history,
    )


def validate_run(path: str | os.PathLike, *, backend: str = "cpu", samples: int = 1000, seed: int | None = None) -> dict[str, Any]:
    """Replay a finished run's initial and repaired designs on another back end.

    Delegates to the scenario's ``validate`` hook; writes ``validation.json``.
    """
    summary, scenario, pops = load_run(path)
    if scenario.spec.validate is None:
        raise ConfigError(f"scenario {scenario.name} has no validation on another back end")
    if samples < 1:
        raise ConfigError(f"--samples must be >= 1; got {samples}")
    summary = {**summary, "_folder": str(path)}
    artifacts = load_artifacts(scenario, summary, pops)
    seed = int(summary["seed"]) if seed is None else int(seed)
    t0 = time.perf_counter()
    report = scenario.spec.validate(scenario, artifacts, backend, int(samples), seed)
    report = {
        **report,
        "scenario": scenario.name,
        "method": summary["method"],
        "run_seed": int(summary["seed"]),
        "validation_seed": seed,
        "backend": backend,
        "wall_time_s": time.perf_counter() - t0,
    }
    if _is_writer():
        io.write_json(RunFolder(path).validation, report)
    return io.jsonable(report)


def record_run(path: str | os.PathLike) -> Path:
    """(Re)write ``failures.rrd`` of a finished run (e.g. one run elsewhere with ``--no-record``)."""
    from mjx_robust.recording import recording

    summary, scenario, pops = load_run(path)
    artifacts = load_artifacts(scenario, {**summary, "_folder": str(path)}, pops)
    folder = RunFolder(path)
    if _is_writer():
        with recording(folder.recording, application_id="mjx_robust"):
            scenario.record(artifacts)
    return folder.recording
