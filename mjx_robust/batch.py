"""Several seeds of one scenario and method in one compiled program (``mjx-robust matrix --batch``).

Separate runs of a scenario differ only in their seed: the same engine, the same compiled
round, other random keys. Here the seeds are a leading axis of the engine's state: one
``jax.jit(jax.vmap(round))`` advances every run by one round, so a GPU serves S runs at the
cost of about one and the CPU compiles the round once instead of S times.

Each run keeps its own folder, written as a separate run writes it: after every batched round
each seed's folder gets its round-log row and checkpoint (so an interrupted batch resumes, batched
or run by run, with ``mjx-robust run --resume``), and after the last round the ordinary
:func:`mjx_robust.runner.run_scenario` finishes each folder from its checkpoint (the
before-repair phase, the results, the summary). The results equal separate runs' to float
tolerance (vmapped arithmetic may sum in another order). A row's ``wall_time`` is the batch's
round time, and ``summary.json`` says which runs shared the batch (``batch``). The before-repair
phase is each run's own (run_scenario's predict engine, compiled once per run): only the main
rounds are batched.

What it uses of :class:`mjx_robust.engine.Engine`: ``Engine(problem, config)``, ``init(key)``,
``place(state)``, ``round_inputs(key, k)``, the data sets ``test_set(key)`` and
``validation_set(key)``, the raw round ``_round(state, *round_inputs, *data sets) ->
(state, diagnostics)`` (vmapped here; the call :meth:`Engine.run` makes), ``mesh`` (None: one
device), and that the state is a pytree whose leaves all carry the run (no leaf shared between
seeds). Of :mod:`mjx_robust.runner`: ``_check_folder``, ``_request``, ``run_scenario`` (which
finishes a folder whose checkpoint is at the last round), ``resume_point``, ``run_identity``,
``check_run_sizes`` and ``_check_step_sizes``; of :mod:`mjx_robust.runfolder`, ``RunFolder.lock``.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import runfolder as io
from mjx_robust import runner, sharding
from mjx_robust.engine import HISTORY_KEYS, Engine
from mjx_robust.errors import ConfigError, RunDirError
from mjx_robust.runfolder import RunFolder
from mjx_robust.scenarios import import_plugins, load

__all__ = ["run_batch", "batched_round"]

CHECKPOINT_SYNC_S = 1.0  # the per-round checkpoints are fsynced at most once a second (as a single run's)


def _stack(trees: Sequence[Any]) -> Any:
    return jax.tree.map(lambda *leaves: jnp.stack([jnp.asarray(v) for v in leaves]), *trees)


def _same(a: Any, b: Any) -> bool:
    def data(v):
        v = jnp.asarray(v) if not isinstance(v, jax.Array) else v
        return np.asarray(jax.random.key_data(v) if jnp.issubdtype(v.dtype, jax.dtypes.prng_key) else v)

    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(data(x), data(y)) for x, y in zip(la, lb))


def batched_round(engine: Engine, keys: Sequence[jax.Array], k: int) -> tuple[Callable, tuple[Any, ...], tuple[int | None, ...]]:
    """``(compiled vmapped round, round k's arguments, their in_axes)`` for runs keyed ``keys``.

    An argument of ``round_inputs`` that is the same for every run (lambda, the kernel
    indices) is passed once (axis None), one that differs (the round key) is stacked (axis 0);
    the state and the data sets (:func:`data_sets`) are always stacked.
    """
    per_run = [engine.round_inputs(key, k) for key in keys]
    axes = tuple(None if all(_same(p[j], per_run[0][j]) for p in per_run[1:]) else 0 for j in range(len(per_run[0])))
    args = tuple(per_run[0][j] if axes[j] is None else _stack([p[j] for p in per_run]) for j in range(len(axes)))
    n_sets = len(data_sets(engine, keys[0]))
    fn = jax.jit(jax.vmap(engine._round, in_axes=(0, *axes, *([0] * n_sets))))
    return fn, args, axes


def data_sets(engine: Engine, key: jax.Array) -> tuple[Any, ...]:
    """The fixed data sets a run passes to every round after ``round_inputs`` (as :meth:`Engine.run` does)."""
    return (engine.test_set(key), engine.validation_set(key))


def _round_args(engine: Engine, keys: Sequence[jax.Array], k: int, axes: tuple[int | None, ...]) -> tuple[Any, ...]:
    per_run = [engine.round_inputs(key, k) for key in keys]
    out = []
    for j, axis in enumerate(axes):
        if axis is None:
            if not all(_same(p[j], per_run[0][j]) for p in per_run[1:]):
                raise RuntimeError(f"batch: argument {j} of round {k} differs between the runs but was shared at the first round")
            out.append(per_run[0][j])
        else:
            out.append(_stack([p[j] for p in per_run]))
    return tuple(out)


def run_batch(
    scenario_name: str,
    folders: Sequence[str | os.PathLike],
    seeds: Sequence[int],
    *,
    method: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    record: bool = False,
    imports: Sequence[str] = (),
    log: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Run seeds ``seeds`` of one scenario (and method) into ``folders``, their rounds batched; returns the summaries.

    Finished folders are reported as they are; unfinished ones with a checkpoint continue from
    it (runs at the same round are batched together). The request is checked as
    :func:`~mjx_robust.runner.run_scenario` checks it, before any folder is written.
    """

    seeds = [runner.check_seed(s) for s in seeds]
    if len(folders) != len(seeds) or not seeds:
        raise ConfigError(f"batch: need one folder per seed; got {len(folders)} folders for {len(seeds)} seeds")
    if len({os.path.abspath(f) for f in folders}) != len(folders):
        raise ConfigError("batch: the runs need distinct folders")
    if jax.process_count() > 1:
        raise ConfigError("batch: runs several seeds in one process; it does not combine with several processes")
    imports = import_plugins(list(imports))
    base = dict(overrides or {})
    request_overrides = {**base, **({"method": method} if method is not None else {})}
    scenario = load(scenario_name, **request_overrides)
    cfg = scenario.config
    runner.check_run_sizes(cfg)
    engine = Engine(scenario.problem, cfg)
    if engine.mesh is not None:
        raise ConfigError(
            f"batch: the runs share one device (the seeds are the batch axis); this configuration uses {engine.device_count}: "
            "pass --set devices=1"
        )
    run_folders = [RunFolder(f) for f in folders]

    def ident(seed: int) -> dict[str, str]:
        return {"identity": runner.run_identity(scenario, seed)}

    summaries: dict[int, dict[str, Any]] = {}
    todo: list[int] = []
    for i, (folder, seed) in enumerate(zip(run_folders, seeds)):
        finished = runner._check_folder(folder, scenario, seed, resume=True)
        if finished is not None:
            summaries[i] = io.jsonable(finished)
        else:
            todo.append(i)
    with contextlib.ExitStack() as locks:
        for i in todo:
            locks.enter_context(run_folders[i].lock("mjx-robust matrix --batch"))
        for i in todo:  # again, now that no other writer can change them
            if runner._check_folder(run_folders[i], scenario, seeds[i], resume=True) is not None:
                raise RunDirError(f"{run_folders[i].path} was finished by another process meanwhile; run the same command again")
        batch_info = _batched_rounds(
            runner, engine, scenario, cfg, run_folders, seeds, todo, scenario_name, method, request_overrides, ident, log
        )

    for i in todo:  # the before-repair phase, the results and the summary, as a separate run writes them
        summary = runner.run_scenario(
            scenario_name,
            run_folders[i].path,
            method=method,
            seed=seeds[i],
            overrides=base,
            resume=True,
            record=record,
            imports=imports,
            engine=engine,  # one compile of the round for every seed's before-repair pass and results
        )
        summary = {**summary, "resumed_at_round": batch_info[i]["from_round"] or None, "batch": batch_info[i]}
        io.write_json(run_folders[i].summary, summary)
        summaries[i] = io.jsonable(summary)
    return [summaries[i] for i in range(len(seeds))]


def _batched_rounds(runner, engine, scenario, cfg, run_folders, seeds, todo, scenario_name, method, request_overrides, ident, log):
    """The main rounds of the runs ``todo``, batched by the round they stand at, checkpointed per run after
    each; returns each run's batch (its seeds, its index in it, the round it started at, its time)."""
    # where each unfinished run stands: fresh, or its checkpoint
    starts: dict[int, tuple[Any, int, dict[str, list[float]], float]] = {}
    for i in todo:
        state, start_round, history, elapsed = runner.resume_point(
            engine, run_folders[i], cfg, **ident(seeds[i]), same=runner.same_run(scenario, seeds[i])
        )
        starts[i] = (state, start_round, history if history is not None else {name: [] for name in HISTORY_KEYS}, elapsed)
    for i in todo:
        folder = run_folders[i]
        folder.prepare()
        if not folder.request.exists():
            request = runner._request(scenario_name, method, seeds[i], request_overrides)
            io.write_json(folder.request, {**request, "config": cfg.to_dict(), "params": scenario.params_dict()})

    groups: dict[int, list[int]] = {}
    for i in todo:
        groups.setdefault(starts[i][1], []).append(i)
    batch_info: dict[int, dict[str, Any]] = {}
    for start, members in sorted(groups.items()):
        keys = [jax.random.key(seeds[i]) for i in members]
        states = [engine.init(key) if starts[i][0] is None else engine.place(starts[i][0]) for i, key in zip(members, keys)]
        state = _stack(states)
        sets = [data_sets(engine, key) for key in keys]
        tests = tuple(_stack([s[j] for s in sets]) for j in range(len(sets[0])))
        hist = {i: {name: list(starts[i][2][name]) for name in HISTORY_KEYS} for i in members}
        t0 = time.perf_counter()
        last_sync = time.perf_counter()
        fn = axes = None
        if log is not None and start < cfg.rounds:
            log(f"batch of {len(members)} runs (seeds {', '.join(str(seeds[i]) for i in members)}) from round {start}")
        for k in range(start, cfg.rounds):
            t_round = time.perf_counter()
            if fn is None:
                fn, args, axes = batched_round(engine, keys, k)
            else:
                args = _round_args(engine, keys, k, axes)
            state, diag, _ = fn(state, *args, *tests)
            host_state, host_diag = sharding.to_host(state), sharding.to_host(diag)
            now = time.perf_counter()
            durable = now - last_sync >= CHECKPOINT_SYNC_S or k + 1 == cfg.rounds
            for b, i in enumerate(members):
                row = {name: float(np.asarray(v)[b]) for name, v in host_diag.items()}
                row["round"] = float(k + 1)
                row["wall_time"] = now - t_round
                for name in HISTORY_KEYS:
                    hist[i][name].append(row[name])
                folder = run_folders[i]
                mine = jax.tree.map(lambda leaf, b=b: leaf[b], host_state)
                runner._check_step_sizes(mine, k, cfg)  # before the checkpoint, as a single run does
                folder.append_round(k, {name: row[name] for name in HISTORY_KEYS}, durable=durable)
                folder.write_checkpoint(mine, k + 1, starts[i][3] + now - t0, durable=durable, **ident(seeds[i]))
            if durable:
                last_sync = time.perf_counter()
        for b, i in enumerate(members):
            batch_info[i] = {
                "seeds": [seeds[j] for j in members],
                "index": b,
                "from_round": start,
                "main_wall_time_s": time.perf_counter() - t0,
            }
    return batch_info
