"""Running a scenario into a run folder, and the commands that read a finished run.

``run_scenario`` is what ``mjx-robust run`` calls: it checks the request against the
folder, runs Algorithm 1 with a checkpoint after every round, predicts failures for
the initial design ("before repair"), writes the results and the recording, and
returns the summary. ``stress_test_run``, ``validate_run`` and ``record_run`` read a
finished run back (the folder format itself is :mod:`mjx_robust.runfolder`'s).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import secrets
import time
import warnings
from collections.abc import Callable, Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import compile_cache, sharding
from mjx_robust import runfolder as io
from mjx_robust.config import ESTIMATE_BUDGET, parse_value, run_default
from mjx_robust.engine import HISTORY_KEYS, Engine, EngineState, RunResult
from mjx_robust.errors import ConfigError, RunDirError, ScenarioError
from mjx_robust.estimate import METHODS, estimate
from mjx_robust.estimate.model import option_kind
from mjx_robust.modes import find_modes, map_in_batches, signature_key
from mjx_robust.phases import PhaseClock
from mjx_robust.priors import missing_standard_map
from mjx_robust.recording import recording
from mjx_robust.runfolder import Artifacts, RunFolder, check_run_sizes, check_size
from mjx_robust.scenarios import Scenario, import_plugins, load, names
from mjx_robust.stress import stress_costs, stress_test

__all__ = [
    "run_scenario",
    "stress_test_run",
    "validate_run",
    "record_run",
    "estimate_run",
    "failure_modes_report",
    "observed_failure_modes",
    "load_run",
    "check_seed",
    "versions",
    "device_info",
    "RunFolder",
]

STRESS_KEY_SALT = 0x57E55  # the stress test's samples come from fold_in(key(seed), salt)
BEFORE_KEY_SALT = 0xBEF0  # the "before repair" prediction's key


def versions() -> dict[str, str]:
    """Versions of the packages a result depends on."""

    out = {"python": platform.python_version()}
    for dist in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "blackjax", "rerun-sdk", "mjx_robust"):
        try:
            out[dist.replace("-", "_")] = version(dist)
        except PackageNotFoundError:  # not installed: leave it out
            pass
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


CHECKPOINT_SYNC_S = 1.0  # the per-round checkpoint is fsynced when this long has passed since the last fsync
SEED_RANGE = (-(2**63), 2**63 - 1)  # what jax.random.key takes


def check_seed(seed: Any, what: str = "--seed") -> int:
    """``seed`` as an int JAX can key with, or a ConfigError."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(f"{what} must be an integer; got {seed!r}")
    seed = int(seed)
    if not SEED_RANGE[0] <= seed <= SEED_RANGE[1]:
        raise ConfigError(f"{what} must be an integer in [-2**63, 2**63 - 1]; got {seed}")
    return seed


def _request(scenario_name: str, method: str | None, seed: int, overrides: Mapping[str, Any]) -> dict[str, Any]:
    # no plugin list: a run folder never names code to execute (plugins come from --import or
    # MJX_ROBUST_IMPORT, every time)
    return {"scenario": scenario_name, "method": method, "seed": int(seed), "overrides": {k: str(v) for k, v in overrides.items()}}


def run_identity(scenario: Scenario, seed: int) -> str:
    """What a checkpoint must belong to: canonical JSON of the scenario, seed, configuration and
    parameters (floats exactly: NaN, Infinity and -Infinity are told apart). ``rounds`` is left out
    when the rounds before the last one do not depend on it (no tempering, no quench), so such a
    run can be lengthened or shortened on resume."""

    config = scenario.config.to_dict()
    if _rounds_free(config):
        config.pop("rounds", None)
    body = {"scenario": scenario.name, "seed": int(seed), "config": config, "params": scenario.params_dict()}
    return json.dumps(body, sort_keys=True, allow_nan=True, default=str)


def _rounds_free(config: Mapping[str, Any]) -> bool:
    """Whether the rounds before the last do not depend on ``rounds`` (no tempering, no quench
    rounds): such an unfinished run may be lengthened or shortened on resume."""
    return not config.get("tempering") and not config.get("quench_rounds")


def _plain(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples -> lists, non-finite -> null)."""

    return json.loads(json.dumps(io.jsonable(value)))


def _check_same_run(stored: Mapping[str, Any], where: Path, folder: Path, scenario: Scenario, seed: int, unfinished: bool = False) -> None:
    """Refuse to resume or report a stored run that is not the one asked for: scenario, seed and the
    full configuration and parameters are compared (not the command line: ``--method mala`` and the
    scenario's default mala are the same run). An ``unfinished`` run without tempering or quench
    rounds may be resumed with other ``rounds`` (:func:`_rounds_free`; the checkpoint's identity
    leaves them out too); a finished one is the run of its own rounds."""
    for key in ("scenario", "seed", "config", "params"):
        if key not in stored:
            raise RunDirError(f"cannot resume {folder}: {where.name} lacks {key!r} (damaged, or not an mjx_robust run)")
    if stored["scenario"] != scenario.name:
        raise RunDirError(f"cannot resume {folder}: it was started with scenario={stored['scenario']!r}, not {scenario.name!r}")
    if stored["seed"] != seed:
        raise RunDirError(f"cannot resume {folder}: it was started with seed={stored['seed']!r}, not {seed!r}")
    for part in ("config", "params"):
        if not isinstance(stored[part], Mapping):
            raise RunDirError(f"cannot resume {folder}: {where.name}: {part} is not a JSON object")
    differs = record_difference(stored, scenario.config, scenario.params_dict(), rounds_free=unfinished)
    if differs is not None:
        raise RunDirError(f"cannot resume {folder}: it was started with {differs}")


def record_difference(stored: Mapping[str, Any], config, params: Mapping[str, Any], rounds_free: bool = False) -> str | None:
    """How a folder's recorded ``config`` and ``params`` differ from a run's (``name=stored, not now``),
    or None where they are the same run: leaf by leaf, a value spelled the way an older version wrote
    it counts as its reading now, and a setting added since (absent from the record) counts as
    the same where its value is the one that behaves as before (:data:`ABSENT_MEANS`). With
    ``rounds_free`` (an unfinished run) ``rounds`` may differ where neither record tempers or quenches."""
    for part, now in (("config", config.to_dict()), ("params", params)):
        was = stored.get(part)
        if not isinstance(was, Mapping):
            return f"no {part} record"
        was, now = io.flat_tree(was), io.flat_tree(_plain(now))
        for name in sorted(set(was) | set(now)):
            if part == "config" and name == "rounds" and rounds_free and _rounds_free(was) and _rounds_free(now):
                continue  # an unfinished run without tempering or quench rounds may be lengthened or shortened
            before, after = was.get(name, _ABSENT), now.get(name, _ABSENT)
            if before is _ABSENT and ABSENT_MEANS.get(part, {}).get(name, _ABSENT) == after:
                continue  # a setting this version added, at the value that behaves as the version that wrote the folder
            if part == "config" and before is not _ABSENT and after is not _ABSENT and _config_value(config, name, before) == after:
                continue  # the same setting spelled as an older version wrote it (adapt_step_size=false is 'none')
            if before != after:
                return f"{name}={'(absent)' if before is _ABSENT else repr(before)}, not {'(absent)' if after is _ABSENT else repr(after)}"
    return None


_ABSENT = object()

#: Settings added after run folders were written: the value that behaves as the version before them,
#: so a folder that lacks the key resumes (or reports) under it. Dotted names for nested parameters.
ABSENT_MEANS: dict[str, dict[str, Any]] = {
    "config": {},
    "params": {"sim.unroll": 1},  # f16-gcas: jax.lax.scan's unroll (the same arithmetic)
}


def _config_value(config, name: str, value: Any) -> Any:
    """``value`` of run-config key ``name`` as this version stores it (None where it does not read)."""
    try:
        return _plain(config.replace(**{name: value}).to_dict()[name])
    except (ConfigError, TypeError, ValueError, KeyError):
        return None


def _holds_rounds(folder: RunFolder) -> bool:
    """Whether an unfinished folder holds anything computed (a checkpoint, a round, results)."""
    return any(p.exists() or p.is_symlink() for p in (folder.checkpoint, folder.rounds, folder.populations, folder.history, folder.summary))


def _check_folder(folder: RunFolder, scenario: Scenario, seed: int, resume: bool) -> dict[str, Any] | None:
    """Refuse a folder the request cannot use; returns the finished summary to report, if any.

    Reads only: nothing is written before every check (request, folder) has passed. A folder
    that holds only ``run.json`` (a start that failed before its first round) holds nothing to
    lose: any request may start there again.
    """
    path = folder.path
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{path} exists and is not a folder")
    if not path.exists():
        return None
    try:
        names = {p.name for p in path.iterdir()}
    except OSError as exc:
        raise RunDirError(f"cannot read folder {path}: {exc.strerror or exc}") from exc
    if folder.is_finished():
        if not resume:
            raise RunDirError(f"{path} already holds a finished run (summary.json); choose another --out")
        summary = folder.read_summary()
        _check_same_run(summary, folder.summary, path, scenario, seed)
        folder.read_populations()  # the results it reports are there and readable
        io.read_npz(folder.history)
        return summary
    if folder.request.exists() and not _holds_rounds(folder):
        return None  # a start that failed before its first round: nothing to resume, nothing to lose
    if folder.request.exists():
        stored = io.read_json(folder.request)
        if not resume:
            raise RunDirError(f"{path} holds an unfinished run; pass --resume to continue it, or choose another --out")
        _check_same_run(stored, folder.request, path, scenario, seed, unfinished=True)
        if not folder.checkpoint.exists() and (folder.populations.exists() or folder.history.exists()):
            raise RunDirError(
                f"{path} holds results (populations.npz / history.npz) but neither summary.json nor checkpoint.npz: "
                "damaged; nothing was changed, move it away or choose another --out"
            )
        return None
    foreign = folder.foreign_files()
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise RunDirError(f"{path} is not empty and not a run folder (it holds {shown}); choose a new or empty --out")
    ours = sorted(n for n in names if n in io.KNOWN_FILES and n != io.LOCK_FILE)
    if ours:
        raise RunDirError(f"{path} holds {', '.join(ours)} but no run.json (damaged?); nothing was changed, choose another --out")
    return None


def same_run(scenario: Scenario, seed: int) -> Callable[[Mapping[str, Any]], bool]:
    """Whether a checkpoint's stored identity (:func:`run_identity`, parsed) is this unfinished run by
    :func:`record_difference`'s rule, where its text differs (a setting spelled or added since)."""

    def accepts(stored: Mapping[str, Any]) -> bool:
        if stored.get("scenario") != scenario.name or stored.get("seed") != seed:
            return False
        return record_difference(stored, scenario.config, scenario.params_dict(), rounds_free=True) is None

    return accepts


def resume_point(
    engine: Engine, folder: RunFolder, cfg, identity: str | None = None, same: Callable[[Mapping[str, Any]], bool] | None = None
) -> tuple[Any, int, dict | None, float]:
    """Where a run stands: ``(state, next round, history, seconds spent)`` from the folder's checkpoint
    (checked against the run's sizes and identity), or ``(None, 0, None, 0.0)`` for a fresh run."""
    if not folder.checkpoint.exists():
        return None, 0, None, 0.0
    values, start_round, history, elapsed = folder.read_checkpoint(
        engine.problem,
        HISTORY_KEYS,
        fields=EngineState._fields,
        n_designs=cfg.n_designs,
        n_failures=cfg.n_failures,
        rounds=cfg.rounds,
        identity=identity,
        same_run=same,
    )
    return engine.restore(values), start_round, history, elapsed


def _run_main(
    engine: Engine, folder: RunFolder, key, cfg, on_round, identity: str | None = None, same=None
) -> tuple[RunResult, float, int]:
    """The K rounds, checkpointed after each; resumes from the folder's checkpoint if there is one.

    Every round appends its history row to the round log and then replaces the checkpoint
    (the state only: its size does not grow with the rounds). Returns the result, the
    seconds spent before this process resumed (0 for a fresh run) and the round it resumed at.
    """
    t_start = time.perf_counter()
    state, start_round, history, elapsed = resume_point(engine, folder, cfg, identity, same)
    if sharding.is_writer():  # the log holds exactly the checkpoint's rounds (drops a torn or extra line)
        folder.reset_rounds([{name: history[name][i] for name in HISTORY_KEYS} for i in range(start_round)] if start_round else None)

    last_sync = [time.perf_counter()]

    def checkpoint(k: int, new_state, hist: dict[str, list[float]]) -> None:
        arrays_state = sharding.to_host(new_state)  # a collective when processes share the state: all take part
        _check_step_sizes(arrays_state, k, cfg)  # before the checkpoint: the last one written can resume
        if sharding.is_writer():
            now = time.perf_counter()
            # a kill loses nothing either way (atomic renames); fsync, for a power loss, at most once a second
            durable = now - last_sync[0] >= CHECKPOINT_SYNC_S or k + 1 == cfg.rounds
            folder.append_round(k, {name: hist[name][-1] for name in HISTORY_KEYS}, durable=durable)
            folder.write_checkpoint(arrays_state, k + 1, elapsed + now - t_start, durable=durable, identity=identity)
            if durable:
                last_sync[0] = time.perf_counter()
        if on_round is not None:
            on_round(k, cfg.rounds, hist)

    # a checkpoint of the last round rebuilds the result without running (start_round == rounds)
    result = engine.run(key, state=state, start_round=start_round, history=history, callback=checkpoint)
    return result, elapsed, start_round


def _check_step_sizes(state, k: int, cfg) -> None:
    """Stop a run whose step sizes left float32's positive range (step-size adaptation without a
    bound can drive tau to 0 or inf): no checkpoint of such a state is written."""
    for name in ("step_size_design", "step_size_failure"):
        value = float(np.asarray(getattr(state, name, 1.0)))
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(
                f"round {k}: {name} became {value} (float32) after step-size adaptation; the run cannot go on "
                f"(adapt_rate={cfg.adapt_rate}): start again in a new --out with a smaller adapt_rate or adapt_step_size=false"
            )


def _before_repair(scenario: Scenario, engine: Engine, result: RunResult, key) -> tuple[Any, Any, np.ndarray]:
    """The initial design (the initial population's kept design: its best on the validation set,
    or by its posterior with select=posterior), the failures predicted for it alone (prior
    samples for DR, or with before_rounds=0) and its cost on each of them.

    The prediction runs through the main run's compiled round (:meth:`Engine.predict_for`), and
    the costs come out of it: this phase compiles nothing of its own."""
    cfg = scenario.config
    initial_design = result.initial_design
    rounds = cfg.rounds if cfg.before_rounds < 0 else cfg.before_rounds
    if cfg.method == "dr" or rounds == 0:  # DR predicts nothing; before_rounds=0 skips it: prior samples stand in
        state = result.state._replace(
            kept_design=jax.tree.map(lambda leaf: np.asarray(leaf)[None], initial_design), failures=result.initial_failures
        )
        return initial_design, result.initial_failures, engine.final_costs(state, key)
    failures, costs = engine.predict_for(initial_design, jax.random.fold_in(key, BEFORE_KEY_SALT), rounds, state=result.state)
    return initial_design, failures, costs


def failure_spread(problem, failures) -> float | None:
    """Mean pairwise distance of a failure population in the prior's standard-normal space
    (a diversity measure: 0 when every chain sits on one point), or None without the map."""

    if missing_standard_map(problem.failure_prior):
        return None
    z = jax.vmap(lambda y: jnp.concatenate([jnp.ravel(v) for v in jax.tree.leaves(problem.failure_prior.to_standard(y))]))(failures)
    z = np.asarray(z, dtype=np.float64)
    n = z.shape[0]
    if n < 2:
        return None
    d = np.sqrt(np.maximum(((z[:, None, :] - z[None, :, :]) ** 2).sum(-1), 0.0))
    return float(d[np.triu_indices(n, 1)].mean())


def _cost_stats(costs: np.ndarray, values: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {"min": float(np.min(costs)), "mean": float(np.mean(costs)), "max": float(np.max(costs))}
    if values:
        out["values"] = costs.tolist()
    return out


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
    imports: list[str] | tuple[str, ...] = (),
    engine: Engine | None = None,
) -> dict[str, Any]:
    """Run a scenario into folder ``out`` and return its summary.

    ``overrides`` are run-config keys or scenario parameters (strings are parsed).
    With ``resume=True`` an interrupted run in ``out`` continues from its last
    checkpoint; the request (scenario, method, seed, overrides) must match.
    ``on_round(k, K, history)`` is called after every round (progress display).
    ``imports`` are modules that register user scenarios (never recorded in the folder: a folder
    names no code to execute; later commands need ``--import`` again). ``engine``: an
    :class:`Engine` of the same problem and configuration whose compiled functions the run reuses
    (``matrix --batch`` passes its own to every seed's before-repair pass and results).
    """
    # everything is checked (request, seed, devices, sizes, folder) before the folder is touched
    seed = check_seed(seed)
    import_plugins(list(imports))
    overrides = dict(overrides or {})
    if method is not None:
        overrides["method"] = method
    folder = RunFolder(out)
    request = _request(scenario_name, method, seed, overrides)
    clock = PhaseClock()
    with clock.phase("setup"):
        scenario = load(scenario_name, **overrides)
        cfg = scenario.config
        check_run_sizes(cfg)
        if engine is None:
            engine = Engine(scenario.problem, cfg)  # resolves --devices
        elif engine.config != cfg:
            raise ConfigError(f"run_scenario: the engine given was built for another configuration than {scenario_name}'s")
    key = jax.random.key(seed)
    finished = _check_folder(folder, scenario, seed, resume)
    if finished is not None:
        return io.jsonable(finished)
    request["device_counts"] = [engine.device_count]  # run.json: the device counts the run's rounds ran on

    sharding.barrier("mjx_robust:run-folder-checked")  # every process has checked the folder before process 0 writes
    with folder.lock("mjx-robust run") if sharding.is_writer() else contextlib.nullcontext():
        if sharding.is_writer():
            finished = _check_folder(folder, scenario, seed, resume)  # again, now that no other writer can change it
            if finished is not None:
                return io.jsonable(finished)
            folder.prepare()  # checks it is writable, removes temporaries of a killed run
            if folder.request.exists() and _holds_rounds(folder):
                request = _resumed_request(folder, request)
            io.write_json(folder.request, {**request, "config": cfg.to_dict(), "params": scenario.params_dict()})
        return _run_and_write(scenario, engine, folder, key, seed, request, record, on_round, clock)


def _resumed_request(folder: RunFolder, request: dict[str, Any]) -> dict[str, Any]:
    """The request of a run resumed in ``folder`` (its ``run.json`` already checked to be this run's):
    the device counts it ran on so far, with this process's when it differs (said in one warning:
    the result is then no longer bit-identical to an uninterrupted run's)."""
    stored = io.read_json(folder.request)
    counts = stored.get("device_counts")
    counts = [int(c) for c in counts if isinstance(c, int) and not isinstance(c, bool)] if isinstance(counts, list) else []
    now = request["device_counts"][-1]
    if counts and counts[-1] != now and folder.checkpoint.exists():
        warnings.warn(
            f"{folder.path} ran on {counts[-1]} device(s) and resumes on {now}: its result may then differ from an "
            "uninterrupted run's in the last float digits (reductions in another order), so it is not bit-identical; "
            f"resume on {counts[-1]} device(s) (--devices; XLA_FLAGS on CPU) to keep bit-identity",
            io.RunFolderWarning,
            stacklevel=3,
        )
    if counts and counts[-1] == now:
        return {**request, "device_counts": counts}
    return {**request, "device_counts": [*counts, now]}


def _run_and_write(
    scenario: Scenario, engine: Engine, folder: RunFolder, key, seed: int, request, record: bool, on_round, clock: PhaseClock | None = None
):
    """The rounds (from the checkpoint, if any), the "before repair" prediction, the results and
    the recording; ``summary.json`` last. The caller holds the folder's lock. ``clock`` times
    the phases (``summary.json``'s ``phases``)."""
    cfg = scenario.config
    clock = clock if clock is not None else PhaseClock()
    t_start = time.perf_counter()
    with clock.phase("main rounds"):
        result, earlier, resumed_at = _run_main(
            engine, folder, key, cfg, on_round, identity=run_identity(scenario, seed), same=same_run(scenario, seed)
        )
    if earlier:
        clock.add("main rounds (earlier processes)", earlier)
    main_wall = earlier + time.perf_counter() - t_start
    with clock.phase("before repair"):
        initial_design, before_failures, before_costs = _before_repair(scenario, engine, result, key)

    problem = scenario.problem
    pred_costs = result.failure_costs
    artifacts = Artifacts(
        initial_design=initial_design,
        before_failures=before_failures,
        design=result.design,
        failures=result.failures,
        history=result.history,
    )
    if sharding.is_writer():
        with clock.phase("results"):
            _write_results(folder, result, initial_design, before_failures, pred_costs, before_costs)
    if sharding.is_writer() and record:
        try:
            with clock.phase("recording"):
                _write_recording(folder, scenario, artifacts)
        except RunDirError as exc:
            raise RunDirError(
                f"{exc}; the run's results are checkpointed: free the space and run the same command with --resume "
                "(or --resume --no-record, then mjx-robust record)"
            ) from exc

    hist = result.history
    summary = {
        "status": "complete",
        "scenario": scenario.name,
        "method": cfg.method,
        "seed": int(seed),
        "config": cfg.to_dict(),
        "params": scenario.params_dict(),
        "overrides": request["overrides"],
        "dims": dict(zip(("design", "failure"), problem.dims())),
        "failure_level": problem.failure_level,
        "failure": scenario.spec.failure,
        "device": {**device_info(), "devices_used": engine.device_count, "device_counts": request.get("device_counts")},
        "versions": versions(),
        "wall_time_s": earlier + time.perf_counter() - t_start,
        "main_wall_time_s": main_wall,
        "resumed_at_round": resumed_at or None,
        "final": {name: hist[name][-1] for name in ("test_cost_mean", "test_cost_max", "test_failure_rate")},
        "predicted_failure_costs": _cost_stats(pred_costs, values=True),
        "before_repair_failure_costs": _cost_stats(before_costs),
        "failure_spread": failure_spread(problem, result.failures),
        "selection": result.selection,
        "phases": clock.report(),
        "compilation_cache": compile_cache.status(),
    }
    if sharding.is_writer():
        io.write_json(folder.summary, summary)
        for done in (folder.checkpoint, folder.rounds):
            if done.exists():
                done.unlink()
    return io.jsonable(summary)


def _write_results(folder: RunFolder, result: RunResult, initial_design, before_failures, pred_costs, before_costs) -> None:
    """``history.npz`` and ``populations.npz`` of a run."""
    io.write_npz(folder.history, dict(result.history))
    trees = {
        "design": result.design,
        "designs": result.designs,
        "failures": result.failures,
        "initial_design": initial_design,
        "initial_designs": result.initial_designs,
        "initial_failures": result.initial_failures,
        "before_failures": before_failures,
    }
    io.write_npz(
        folder.populations,
        {
            **io.flatten_trees(trees),
            "failure_costs": np.asarray(pred_costs, dtype=np.float64),
            "before_failure_costs": np.asarray(before_costs, dtype=np.float64),
            "best_index": np.asarray(int(result.state.best_index)),
        },
    )


def _write_recording(folder: RunFolder, scenario: Scenario, artifacts: Artifacts) -> None:
    with recording(folder.recording, application_id="mjx_robust"):
        scenario.record(artifacts)


def load_run(path: str | os.PathLike) -> tuple[dict[str, Any], Scenario, RunFolder]:
    """(summary, rebuilt scenario, folder) of a finished run."""
    folder = RunFolder(path)
    summary = folder.read_summary()
    # a folder names no code to execute: its scenario must be registered already (built in,
    # an entry point, --import or MJX_ROBUST_IMPORT); summary.json's "imports" of older versions is ignored

    if summary["scenario"] not in names():
        raise ScenarioError(
            f"{folder.summary}: scenario {summary['scenario']!r} is not registered: pass --import MODULE (the module or .py file "
            "that registers it; or set MJX_ROBUST_IMPORT) — a run folder never names code to run"
        )
    scenario = load(summary["scenario"], **dict(summary["overrides"]))
    return summary, scenario, folder


def _writing(path: str | os.PathLike, command: str):
    """The folder's writer lock for ``command`` on a finished run (checked to be one first, so that
    no lock file is made in a folder that is not a run's); a no-op on processes that do not write."""
    folder = RunFolder(path)
    folder.read_summary()
    return folder.lock(f"mjx-robust {command}") if sharding.is_writer() else contextlib.nullcontext()


def stress_test_run(
    path: str | os.PathLike,
    *,
    samples: int | None = None,
    batch: int | None = None,
    seed: int | None = None,
    devices: str | int = "all",
    before: bool = True,
    modes: bool = True,
) -> dict[str, Any]:
    """Stress-test the design of a finished run, holding the folder's lock (:func:`_stress_test_run`)."""
    if samples is not None and int(samples) >= 1:
        check_size("stress_samples", int(samples))
    if batch is not None and int(batch) >= 1:
        check_size("stress_batch", int(batch))
    with _writing(path, "stress-test"):
        return _stress_test_run(path, samples=samples, batch=batch, seed=seed, devices=devices, before=before, modes=modes)


def _stress_test_run(
    path: str | os.PathLike,
    *,
    samples: int | None = None,
    batch: int | None = None,
    seed: int | None = None,
    devices: str | int = "all",
    before: bool = True,
    modes: bool = True,
) -> dict[str, Any]:
    """Stress-test the design of a finished run; writes and returns ``stress_test.json``.

    With ``before`` the initial design (before repair) is tested on the same samples too.
    With ``modes`` each observed failure is assigned to a failure mode
    (:func:`observed_failure_modes`, ``failure_modes``; the samples are evaluated once for both).
    """
    if samples is not None and int(samples) < 1:
        raise ConfigError(f"--samples must be >= 1; got {samples}")
    if batch is not None and int(batch) < 1:
        raise ConfigError(f"--batch must be >= 1; got {batch}")
    clock = PhaseClock()
    with clock.phase("setup"):
        summary, scenario, folder = load_run(path)
    cfg = scenario.config
    n = int(run_default(samples, cfg, "stress_samples"))
    batch = int(run_default(batch, cfg, "stress_batch"))
    check_size("stress_samples", n)
    check_size("stress_batch", batch)
    problem = scenario.problem
    pops = folder.read_populations()
    where = folder.populations
    design = io.unflatten_tree(pops, "design", problem.design_shape(), where=where)
    failures = io.unflatten_tree(pops, "failures", problem.failure_shape(), lead=io._lead(pops, "failures"), where=where)
    initial = io.unflatten_tree(pops, "initial_design", problem.design_shape(), where=where) if before else None
    seed = check_seed(summary["seed"] if seed is None else seed, "the stress seed")
    if sharding.is_writer():
        folder.prepare()  # a read-only folder fails now, not after the samples
    key = jax.random.fold_in(jax.random.key(seed), STRESS_KEY_SALT)
    t0 = time.perf_counter()
    count = sharding.resolve_device_count(devices, ())  # batches are padded to a multiple of the count
    mesh = sharding.make_mesh(count)
    spec = sharding.chain_sharding(mesh) if mesh is not None else None
    with clock.phase("stress test"):
        evaluated = stress_costs(problem, design, key, n, batch, spec)
        report = stress_test(
            problem,
            design,
            key,
            n=n,
            batch=batch,
            predicted_failures=failures,
            baseline_design=initial,
            sharding=spec,
            evaluated=evaluated,
        )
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
    if modes and problem.defines_failure:
        t1 = time.perf_counter()
        with clock.phase("failure modes"):
            report["failure_modes"] = observed_failure_modes(scenario, folder, design, key, n, batch, spec, failed=evaluated[1])
        report["failure_modes"]["wall_time_s"] = time.perf_counter() - t1
    report["phases"] = clock.report()
    if sharding.is_writer():
        io.write_json(folder.stress, report)
    return io.jsonable(report)


def validate_run(path: str | os.PathLike, *, backend: str = "cpu", samples: int = 1000, seed: int | None = None) -> dict[str, Any]:
    """Replay a finished run's designs on another back end, holding the folder's lock (:func:`_validate_run`)."""
    with _writing(path, "validate"):
        return _validate_run(path, backend=backend, samples=samples, seed=seed)


def _validate_run(path: str | os.PathLike, *, backend: str = "cpu", samples: int = 1000, seed: int | None = None) -> dict[str, Any]:
    """Replay a finished run's initial and repaired designs on another back end (``validation.json``)."""
    summary, scenario, folder = load_run(path)
    if scenario.spec.validate is None:
        raise ConfigError(f"scenario {scenario.name} has no validation on another back end")
    if samples < 1:
        raise ConfigError(f"--samples must be >= 1; got {samples}")
    artifacts = folder.artifacts(scenario.problem)
    seed = check_seed(summary["seed"] if seed is None else seed, "--seed")
    if sharding.is_writer():
        folder.prepare()  # a read-only folder fails now, not after the replay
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
    if sharding.is_writer():
        io.write_json(folder.validation, report)
    return io.jsonable(report)


def record_run(path: str | os.PathLike) -> Path:
    """(Re)write ``failures.rrd`` of a finished run (e.g. one run elsewhere with ``--no-record``).

    A failed write (a full disk, a file-size limit) is a RunDirError and leaves the old recording."""
    with _writing(path, "record"):
        summary, scenario, folder = load_run(path)
        artifacts = folder.artifacts(scenario.problem)
        if sharding.is_writer():
            folder.prepare()
            _write_recording(folder, scenario, artifacts)
            _rewrite_modes_recording(folder, scenario)
        return folder.recording


# --- failure probability and failure modes of a finished run (mjx-robust estimate) ----------------

ESTIMATE_KEY_SALT = 0xE57  # the estimate's key: fold_in(key(seed), salt)
ESTIMATE_SAMPLES = "estimate_failures.npz"  # the estimator's failure samples, their weights and modes
MODES_RECORDING = "modes.rrd"  # one representative failure per mode, drawn by the scenario's recorder


def parse_estimate_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """``--set key=value`` estimator options, each read as the type the estimators give it
    (:func:`mjx_robust.config.parse_value`); ``none`` is None. A string that does not read as its
    type, or a name no estimator takes, is kept as given: the estimator's checks say what is wrong."""
    out: dict[str, Any] = {}
    for key, value in options.items():
        kind = option_kind(key)
        if not isinstance(value, str) or kind is None:
            out[key] = value
        elif value.strip().lower() in ("none", "null"):
            out[key] = None
        else:
            try:
                out[key] = parse_value(key, value.strip(), kind)
            except ConfigError:
                out[key] = value
    return out


def _signature_fn(scenario: Scenario):
    """The scenario's failure signature ``(x, y, outputs) -> label``, or None (ScenarioSpec.signature)."""
    make = getattr(scenario.spec, "signature", None)
    return None if make is None else make(scenario)


def failure_modes_report(scenario: Scenario, design, samples, *, costs=None, weights=None, groups=None, seed: int = 0):
    """Failure modes of failure samples ``y`` (leading axis): the generic mixture on the
    prior's standard coordinates and, where the scenario has one, its signature.

    Returns ``(report, generic Modes, signature Modes or None)``; the report is JSON-ready.
    """

    problem = scenario.problem
    n = int(np.shape(jax.tree.leaves(samples)[0])[0])
    if n == 0:
        raise ConfigError("modes: no failure samples to group")
    # the clustering's numpy seed must be >= 0: a negative run seed maps to seed mod 2**64 (>= 0 seeds unchanged)
    common = {"prior": problem.failure_prior, "costs": costs, "weights": weights, "groups": groups, "seed": int(seed) % 2**64}
    generic = find_modes(samples, k_max=min(8, n), **common)
    report: dict[str, Any] = {"samples": n, "generic": generic.to_dict()}
    sig_fn, by_signature = _signature_fn(scenario), None
    if sig_fn is not None:
        by_signature = find_modes(samples, signature=sig_fn, problem=problem, design=design, **common)
        report["signature"] = {**by_signature.to_dict(), "meaning": getattr(scenario.spec.signature, "__doc__", None)}
    return report, generic, by_signature


def _failing(problem, design, samples):
    """The samples that fail for ``design`` (and their costs)."""
    failed_of = jax.jit(jax.vmap(lambda y: problem.evaluate(design, y), in_axes=0))
    costs, failed = failed_of(samples)
    mask = np.asarray(failed, dtype=bool)
    idx = np.flatnonzero(mask)
    return jax.tree.map(lambda leaf: np.asarray(leaf)[idx], samples), np.asarray(costs, dtype=np.float64)[idx]


def _write_modes_recording(folder: RunFolder, scenario: Scenario, artifacts: Artifacts, modes_report: Mapping[str, Any], reps) -> Path:
    """``modes.rrd``: the scenario's drawing with one representative failure per mode as its
    failures (before: the initial design against them; after: the repaired design), and a
    table of the modes (share, standard error, cost) under ``modes/table``."""
    import rerun as rr

    path = folder.path / MODES_RECORDING
    lines = ["| mode | share | s.e. | samples | cost of representative |", "|---|---|---|---|---|"]
    for i, m in enumerate(modes_report["modes"]):
        lines.append(f"| {i} ({m['label']}) | {m['share']:.3f} | {m['share_se']:.3f} | {m['count']} | {m['cost']:.4g} |")
    with recording(path, application_id="mjx_robust"):
        rr.log("modes/table", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)
        if scenario.spec.record is not None:
            scenario.record(
                Artifacts(
                    initial_design=artifacts.initial_design,
                    before_failures=reps,
                    design=artifacts.design,
                    failures=reps,
                    history=artifacts.history,
                )
            )
    return path


def _representatives(modes) -> Any:
    reps = [m.representative for m in modes.modes]
    return jax.tree.map(lambda *leaves: np.stack([np.asarray(v) for v in leaves]), *reps)


def estimate_run(
    path: str | os.PathLike,
    *,
    method: str = "smc",
    budget: int = ESTIMATE_BUDGET,
    seed: int | None = None,
    devices: str | int = "all",
    options: Mapping[str, Any] | None = None,
    modes: bool = True,
    record: bool = True,
) -> dict[str, Any]:
    """The failure probability of a finished run's design, holding the folder's lock (:func:`_estimate_run`)."""

    if method not in METHODS:
        raise ConfigError(f"unknown estimation method {method!r}; choose one of {', '.join(METHODS)}")
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget <= 0:
        raise ConfigError(f"--budget must be a positive number of simulator calls; got {budget!r}")
    check_size("budget", int(budget))
    for name, value in parse_estimate_options(options or {}).items():  # sizes the estimator allocates
        if name in ("batch", "keep", "particles") and isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            check_size(name, int(value))
    unfinished = RunFolder(path)
    if unfinished.path.is_dir() and not unfinished.is_finished():
        hint = " (it holds an unfinished run: finish it with mjx-robust run --resume)" if unfinished.request.exists() else ""
        raise RunDirError(f"{unfinished.path} is not a finished run: no summary.json{hint}")
    with _writing(path, "estimate"):
        return _estimate_run(path, method=method, budget=budget, seed=seed, devices=devices, options=options, modes=modes, record=record)


def _estimate_run(
    path: str | os.PathLike,
    *,
    method: str = "smc",
    budget: int = ESTIMATE_BUDGET,
    seed: int | None = None,
    devices: str | int = "all",
    options: Mapping[str, Any] | None = None,
    modes: bool = True,
    record: bool = True,
) -> dict[str, Any]:
    """The failure probability of a finished run's repaired design, with its interval
    (:func:`mjx_robust.estimate.estimate`), and the failure modes; writes ``estimate.json``,
    the estimator's failure samples (``estimate_failures.npz``) and, with ``record``,
    ``modes.rrd`` (one representative per mode).

    ``is`` builds its proposal from the run's predicted failures (the final failure chains
    that fail for the repaired design; all chains when none does). ``options`` are the
    method's (``mjx_robust.estimate.estimate``; strings are parsed). The modes are those of
    the estimator's failure samples (weighted, with their ancestor groups) and, apart, of
    the run's predicted failures.
    """

    if method not in METHODS:
        raise ConfigError(f"unknown estimation method {method!r}; choose one of {', '.join(METHODS)}")
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget <= 0:
        raise ConfigError(f"--budget must be a positive number of simulator calls; got {budget!r}")
    unfinished = RunFolder(path)
    if unfinished.path.is_dir() and not unfinished.is_finished():
        hint = " (it holds an unfinished run: finish it with mjx-robust run --resume)" if unfinished.request.exists() else ""
        raise RunDirError(f"{unfinished.path} is not a finished run: no summary.json{hint}")
    summary, scenario, folder = load_run(path)
    problem = scenario.problem
    if not problem.defines_failure:
        raise ConfigError(f"scenario {scenario.name} defines no failure; there is no failure probability to estimate")
    opts = parse_estimate_options(options or {})
    artifacts = folder.artifacts(problem)
    design = artifacts.design
    seed = check_seed(summary["seed"] if seed is None else seed, "--seed")
    if sharding.is_writer():
        folder.prepare()  # a read-only folder fails now, not after the estimate
    key = jax.random.fold_in(jax.random.key(seed), ESTIMATE_KEY_SALT)
    predicted, predicted_costs = _failing(problem, design, artifacts.failures)
    n_predicted = int(predicted_costs.size)
    proposal = None
    if method == "is":
        proposal = predicted if n_predicted > 0 else artifacts.failures
    count = sharding.resolve_device_count(devices, ())
    mesh = sharding.make_mesh(count)
    spec = sharding.chain_sharding(mesh) if mesh is not None else None
    t0 = time.perf_counter()
    est = estimate(problem, design, key, method, int(budget), predicted_failures=proposal, sharding=spec, **opts)
    report: dict[str, Any] = {
        "scenario": summary["scenario"],
        "run_method": summary["method"],
        "run_seed": int(summary["seed"]),
        "estimate_seed": seed,
        "failure": scenario.spec.failure,
        **est.to_dict(samples=False),
        "options": opts,
        "is_proposal": None
        if method != "is"
        else {"source": "predicted failures" if n_predicted else "all failure chains (none fails)", "count": _count(proposal)},
        "predicted_failures": {"chains": int(np.shape(jax.tree.leaves(artifacts.failures)[0])[0]), "failing": n_predicted},
        "device": {**device_info(), "devices_used": count},
    }
    arrays: dict[str, Any] = {}
    reps = None
    if est.n_failures > 0:
        arrays.update(io.flatten_trees({"failures": est.failures}))
        arrays.update({"failure_costs": est.failure_costs, "failure_weights": est.failure_weights})
        if est.failure_groups is not None:
            arrays["failure_groups"] = np.asarray(est.failure_groups)
    if modes:
        if est.n_failures > 0:
            rep, generic, by_sig = failure_modes_report(
                scenario, design, est.failures, costs=est.failure_costs, weights=est.failure_weights, groups=est.failure_groups, seed=seed
            )
            report["modes"] = {"source": f"{method} failure samples", **rep}
            arrays["mode_labels"] = generic.labels
            if by_sig is not None:
                arrays["signature_labels"] = by_sig.labels
            shown = by_sig if by_sig is not None else generic
            reps = (_representatives(shown), report["modes"]["signature" if by_sig is not None else "generic"])
        if n_predicted > 0:
            rep, generic, by_sig = failure_modes_report(scenario, design, predicted, costs=predicted_costs, seed=seed)
            report["predicted_modes"] = {"source": "run's predicted failures", **rep}
            if reps is None:
                shown = by_sig if by_sig is not None else generic
                reps = (_representatives(shown), report["predicted_modes"]["signature" if by_sig is not None else "generic"])
    report["wall_time_s"] = time.perf_counter() - t0
    # estimate_failures.npz and estimate.json carry one id: if a write fails between them (a full
    # disk), the files of two estimates are never taken for one (_reference_modes)
    report["samples_id"] = secrets.token_hex(8)
    arrays = {**arrays, "estimate_id": np.asarray(report["samples_id"])} if arrays else arrays
    if sharding.is_writer():
        if arrays:
            io.write_npz(folder.path / ESTIMATE_SAMPLES, arrays)
        elif (folder.path / ESTIMATE_SAMPLES).exists():
            (folder.path / ESTIMATE_SAMPLES).unlink()  # an earlier estimate's samples would not match this one
        if record and reps is not None:
            report["modes_recording"] = str(_write_modes_recording(folder, scenario, artifacts, reps[1], reps[0]).name)
        elif (folder.path / MODES_RECORDING).exists() or (folder.path / MODES_RECORDING).is_symlink():
            (folder.path / MODES_RECORDING).unlink()  # an earlier estimate's modes: this one has none (or no recording)
        io.write_json(folder.estimate, report)
    return io.jsonable(report)


def _count(samples) -> int:
    return 0 if samples is None else int(np.shape(jax.tree.leaves(samples)[0])[0])


ASSIGNMENTS_SHOWN = 10_000  # observed failures listed one by one in stress_test.json (the counts cover all)


def _reference_modes(scenario: Scenario, folder: RunFolder, design, artifacts):
    """The modes the stress test sorts its failures into: those of the folder's estimate
    (``mjx-robust estimate``) when there is one, else of the run's predicted failures."""
    problem = scenario.problem
    stored = folder.path / ESTIMATE_SAMPLES
    mismatch = ""
    if stored.exists() and folder.estimate.exists():
        est = io.read_json(folder.estimate)
        arrays = io.read_npz(stored)
        stored_id = arrays.get("estimate_id")
        if stored_id is None or stored_id.shape != () or str(stored_id) != est.get("samples_id"):
            mismatch = f" ({ESTIMATE_SAMPLES} does not belong to estimate.json, e.g. a write that failed: run mjx-robust estimate again)"
        elif "failure_costs" in arrays and arrays["failure_costs"].size:
            samples = io.unflatten_tree(arrays, "failures", problem.failure_shape(), lead=io._lead(arrays, "failures"), where=stored)
            _, generic, by_sig = failure_modes_report(
                scenario,
                design,
                samples,
                costs=arrays["failure_costs"],
                weights=arrays["failure_weights"],
                groups=arrays.get("failure_groups"),
                seed=int(est.get("estimate_seed", 0)),
            )
            return f"estimate.json ({est.get('method')} failure samples)", generic, by_sig
    predicted, costs = _failing(problem, design, artifacts.failures)
    if costs.size == 0:
        return None, None, None
    _, generic, by_sig = failure_modes_report(scenario, design, predicted, costs=costs)
    return "the run's predicted failures" + mismatch, generic, by_sig


def _mode_counts(modes, assigned: np.ndarray) -> dict[str, Any]:
    counts = [int(np.sum(assigned == j)) for j in range(modes.count)]
    total = max(int(assigned.size), 1)
    return {
        "method": modes.method,
        "labels": [io.jsonable(m.to_dict()["label"]) for m in modes.modes],
        "predicted_shares": [m.share for m in modes.modes],
        "counts": counts,
        "observed_shares": [c / total for c in counts],
        "unmatched": int(np.sum(assigned < 0)),
    }


MODE_FIT_SAMPLES = 4000  # observed failures the mixture of their own modes is fitted on (a random subset; all are assigned)
SIGNATURE_KINDS_SHOWN = 20  # observed signatures listed with their counts in stress_test.json (the rest are summed)


def observed_failure_modes(
    scenario: Scenario, folder: RunFolder, design, key, n: int, batch: int, spec=None, failed: np.ndarray | None = None
) -> dict[str, Any]:
    """Which failure mode each failure observed by the stress test falls in.

    The stress test's samples are ``failure_prior.sample(fold_in(key, i))``
    (:mod:`mjx_robust.stress`); the failing ones are drawn again from their indices and
    checked to fail. Then:

    * ``own``: the modes of the observed failures themselves (the generic mixture of
      :func:`mjx_robust.modes.find_modes`, fitted on at most :data:`MODE_FIT_SAMPLES` of them,
      every failure assigned), and which of them hold the reference modes' representatives;
    * ``observed_signature``: where the scenario has a signature, every observed failure's
      signature, the most frequent first;
    * ``generic`` / ``signature``: the failures assigned to the reference modes
      (:func:`_reference_modes`, the run's prediction): by the generic mixture (``-1``,
      unmatched: unlike every mode) and by signature (``-1``: a signature no predicted mode has);
    * ``summary``: one line in words (what ``mjx-robust stress-test`` prints).

    ``available`` is False, with ``why``, where there are no reference modes (the observed
    failures still get modes of their own and the summary) or the pass could not be done.

    Every simulation runs in batches of at most ``batch`` samples (the stress test's), so the
    pass is bounded whatever the number of failures; an accelerator that fails it anyway
    (a runtime error, e.g. of its linear-algebra library) is replaced by the host CPU
    (``computed_on``), and where that fails too the result says why (``available: False``).
    ``failed``: the stress test's failure mask of those samples when the caller has it (else
    they are evaluated here).
    """
    args = (scenario, folder, design, key, n, batch, spec, failed)
    try:
        return _observed_failure_modes(*args)
    except jax.errors.JaxRuntimeError as exc:
        platform_name = jax.devices()[0].platform
        first = _first_line(exc)
        if platform_name == "cpu":
            return {"available": False, "why": f"the failure-mode pass failed on the CPU: {first}"}
        try:
            cpu = jax.devices("cpu")[0]
        except RuntimeError:
            return {
                "available": False,
                "why": f"the failure-mode pass failed on the {platform_name} and no CPU device is available: {first}",
            }
        with jax.default_device(cpu):
            try:
                out = _observed_failure_modes(scenario, folder, design, key, n, batch, None, failed)
            except jax.errors.JaxRuntimeError as again:
                return {
                    "available": False,
                    "why": f"the failure-mode pass failed on the {platform_name} ({first}) and on the CPU ({_first_line(again)})",
                }
        out["computed_on"] = f"cpu (on the {platform_name}: {first})"
        return out


def _first_line(exc: BaseException) -> str:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return (lines[0] if lines else type(exc).__name__)[:300]


def _observed_failure_modes(scenario: Scenario, folder: RunFolder, design, key, n: int, batch: int, spec, failed) -> dict[str, Any]:
    problem = scenario.problem
    batch = max(1, int(batch))
    artifacts = folder.artifacts(problem)
    source, generic, by_sig = _reference_modes(scenario, folder, design, artifacts)
    if failed is None:
        _, failed = stress_costs(problem, design, key, n, batch, spec)
    idx = np.flatnonzero(failed)
    # available: whether there are reference modes to sort the failures into (their own modes are found either way)
    out: dict[str, Any] = {"available": generic is not None, "source": source, "failures": int(idx.size)}
    if generic is None:
        out["why"] = "no predicted failure fails for this design and there is no estimate with failure samples"
    if idx.size == 0:
        out["summary"] = "no failures to sort into modes"
        return out

    sig_fn = _signature_fn(scenario)

    def draw_one(i):  # one simulation per failure: its sample, cost, failure flag and signature
        y = problem.failure_prior.sample(jax.random.fold_in(key, i))
        res = problem.cost(design, y)
        cost, outputs = (res[0], res[1]) if problem.has_aux else (res, None)
        label = sig_fn(design, y, outputs) if sig_fn is not None else jnp.int32(0)
        return y, jnp.asarray(cost, jnp.float32), problem.failed(cost, outputs), label

    ys, costs, again, labels = map_in_batches(jax.jit(jax.vmap(draw_one)), jnp.asarray(idx, dtype=jnp.uint32), batch)
    if not bool(np.all(again)):
        return {"available": False, "why": "the stress test's samples could not be drawn again from their indices"}
    costs = np.asarray(costs, dtype=np.float64)
    keys = [signature_key(s) for s in labels] if sig_fn is not None else None

    def assign(modes, samples):  # in batches of the stress test's size
        return np.asarray(map_in_batches(modes.assign, samples, batch), dtype=int)

    shown = idx[:ASSIGNMENTS_SHOWN]
    out["assignments"] = {"index": shown.tolist()}
    if generic is not None:
        gen = assign(generic, ys)
        out["generic"] = _mode_counts(generic, gen)
        out["generic"]["reference_samples"] = int(generic.labels.size)
        out["assignments"]["generic"] = gen[: shown.size].tolist()
    if by_sig is not None and keys is not None:  # as by_sig.assign(ys) would, from the signatures computed above
        index = {m.label: j for j, m in enumerate(by_sig.modes)}
        sig = np.array([index.get(k, -1) for k in keys], dtype=int)
        out["signature"] = _mode_counts(by_sig, sig)
        out["assignments"]["signature"] = sig[: shown.size].tolist()

    # the observed failures' own modes: a mixture fitted to (a subset of) them
    rng = np.random.default_rng(0)
    fit = np.sort(rng.choice(idx.size, MODE_FIT_SAMPLES, replace=False)) if idx.size > MODE_FIT_SAMPLES else np.arange(idx.size)
    fit_ys = jax.tree.map(lambda leaf: np.asarray(leaf)[fit], ys)
    own = find_modes(fit_ys, prior=problem.failure_prior, costs=costs[fit], k_max=min(8, fit.size), batch=batch)
    own_labels = assign(own, ys)
    out["own"] = {
        **_mode_counts(own, own_labels),
        "fitted_on": int(fit.size),
        "costs_of_representatives": [m.cost for m in own.modes],
    }
    if generic is not None:
        held = assign(own, _representatives(generic))
        out["own"]["reference_modes_in"] = held.tolist()  # the own mode of each reference mode's representative
        hit = sorted({int(j) for j in held if j >= 0})
        out["own"]["share_in_reference_modes"] = float(np.isin(own_labels, hit).mean()) if hit else 0.0
    if keys is not None:
        tally: dict[Any, int] = {}
        for k in keys:
            tally[k] = tally.get(k, 0) + 1
        kinds = sorted(tally, key=lambda k: (-tally[k], str(k)))
        predicted = {m.label for m in by_sig.modes} if by_sig is not None else set()
        top = kinds[:SIGNATURE_KINDS_SHOWN]
        out["observed_signature"] = {
            "meaning": _signature_meaning(scenario),
            "kinds": len(kinds),
            "labels": [io.jsonable(_as_label(k)) for k in top],
            "counts": [tally[k] for k in top],
            "predicted": [k in predicted for k in top],
            "other": int(idx.size - sum(tally[k] for k in top)),
        }
    out["summary"] = _modes_summary(out)
    return out


def _as_label(label: Any) -> Any:
    return list(label) if isinstance(label, tuple) else label


def _signature_meaning(scenario: Scenario) -> str:
    """The signature's meaning in a few words: its docstring up to the first colon or full stop."""
    doc = " ".join((getattr(scenario.spec.signature, "__doc__", None) or "").split())
    for stop in (":", ". "):
        doc = doc.split(stop)[0]
    return doc.strip().rstrip(".") or "signature"


def _counts_text(counts: list[int], kinds: int, total: int, shown: int = 6) -> str:
    """``[a, b, c, +r in k more]``: the largest counts of ``kinds`` kinds of ``total`` samples."""
    head = counts[:shown]
    more = f", +{total - sum(head)} in {kinds - len(head)} more" if kinds > len(head) else ""
    return "[" + ", ".join(str(c) for c in head) + more + "]"


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def _modes_summary(fm: Mapping[str, Any]) -> str:
    """The failure-mode part of the stress test's line, in words."""
    total = fm["failures"]
    own = fm["own"]
    parts = [f"failures by mode {own['counts']}" + (f" (+{own['unmatched']} unlike any)" if own["unmatched"] else "")]
    parts[0] += f" (modes of the {total} observed failures themselves)"
    sig = fm.get("observed_signature")
    if sig is not None:
        meaning = sig["meaning"][:1].lower() + sig["meaning"][1:]
        kinds = f"{sig['kinds']} kind{'s' if sig['kinds'] != 1 else ''}"
        parts.append(f"by {meaning}: {kinds} {_counts_text(sig['counts'], sig['kinds'], total)}")
    if fm.get("source") is None:
        parts.append(f"no predicted modes to compare with ({fm.get('why', 'none')})")
        return "; ".join(parts)
    pred = []
    if "signature" in fm:
        matched = total - fm["signature"]["unmatched"]
        pred.append(f"{_pct(matched / total)} have a signature the prediction has")
    gen = fm["generic"]
    inside = (total - gen["unmatched"]) / total
    pred.append(f"{_pct(inside)} lie within a mode of the prediction")
    count = gen["reference_samples"]
    text = f"{fm['source']} ({count} sample{'s' if count != 1 else ''}): " + ", ".join(pred)
    held = own.get("share_in_reference_modes")
    if inside < 0.5 and held is not None:
        if held >= 0.5:
            text += f"; its modes lie where {_pct(held)} of the failures are but are too narrow to hold them"
        else:
            text += f"; its modes lie where only {_pct(held)} of the failures are: most failures are elsewhere"
    parts.append(text)
    return "; ".join(parts)


def _rewrite_modes_recording(folder: RunFolder, scenario: Scenario) -> Path | None:
    """``modes.rrd`` again from the folder's estimate (``mjx-robust record``), if it has one."""
    if not folder.estimate.exists():
        return None
    problem = scenario.problem
    artifacts = folder.artifacts(problem)
    source, generic, by_sig = _reference_modes(scenario, folder, artifacts.design, artifacts)
    if generic is None:
        return None
    shown = by_sig if by_sig is not None else generic
    return _write_modes_recording(folder, scenario, artifacts, shown.to_dict(), _representatives(shown))
