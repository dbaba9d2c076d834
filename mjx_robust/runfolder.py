"""Run folders: the one module that knows their format (paths, atomic I/O, checkpoints, loading).

Layout of a run folder::

    run.json           what was asked (scenario, method, seed, overrides, full config)
    checkpoint.npz     engine state after the last finished round (removed once done)
    history.npz        per-round history (one array per key)
    populations.npz    final designs and failures, the best design, initial populations,
                       and the failures predicted for the initial design ("before")
    summary.json       the outcome (written last: its presence means the run finished)
    stress_test.json   after ``mjx-robust stress-test``
    validation.json    after ``mjx-robust validate``
    estimate.json      after ``mjx-robust estimate``
    failures.rrd       the rerun recording

Every file is written to a temporary name in the same folder and renamed into
place, so a crash leaves either the old file or the new one, never a torn one.
PyTrees are stored as their leaves, ``<name>/<i>``, in flatten order; the tree
structure is rebuilt from the problem's priors when loading, and the leaf paths
are kept in ``<name>/__paths__`` for people reading the file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjx_robust.errors import RunDirError

__all__ = [
    "RunFolder",
    "atomic_write_bytes",
    "write_json",
    "read_json",
    "write_npz",
    "read_npz",
    "flatten_trees",
    "unflatten_tree",
    "jsonable",
    "state_arrays",
    "load_state",
]


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def jsonable(value: Any) -> Any:
    """Plain-JSON version of ``value`` (numpy scalars/arrays, tuples; NaN/inf as null)."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_json(path: str | os.PathLike, data: Mapping[str, Any]) -> None:
    atomic_write_bytes(path, (json.dumps(jsonable(data), indent=2, sort_keys=False) + "\n").encode())


def read_json(path: str | os.PathLike) -> dict[str, Any]:
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = json.load(fh)
    except FileNotFoundError as exc:
        raise RunDirError(f"{path} does not exist") from exc
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RunDirError(f"{path} is not readable JSON ({exc.__class__.__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise RunDirError(f"{path} does not hold a JSON object")
    return data


def write_npz(path: str | os.PathLike, arrays: Mapping[str, Any]) -> None:
    import io

    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    atomic_write_bytes(path, buf.getvalue())


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except FileNotFoundError as exc:
        raise RunDirError(f"{path} does not exist") from exc
    except (OSError, ValueError, EOFError) as exc:
        raise RunDirError(f"{path} is not a readable .npz file ({exc})") from exc


def flatten_trees(trees: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """``{name: pytree}`` -> flat arrays ``name/i`` plus ``name/__paths__``."""
    out: dict[str, np.ndarray] = {}
    for name, tree in trees.items():
        if tree is None:
            continue
        leaves_with_paths, _ = jax.tree_util.tree_flatten_with_path(tree)
        for i, (_path, leaf) in enumerate(leaves_with_paths):
            out[f"{name}/{i}"] = np.asarray(jax.device_get(leaf))
        out[f"{name}/__paths__"] = np.asarray([jax.tree_util.keystr(p) for p, _ in leaves_with_paths], dtype=str)
    return out


def unflatten_tree(arrays: Mapping[str, np.ndarray], name: str, like: Any) -> Any:
    """Rebuild PyTree ``name`` with the structure of ``like`` (e.g. a prior sample)."""
    treedef = jax.tree.structure(like)
    n = treedef.num_leaves
    try:
        leaves = [arrays[f"{name}/{i}"] for i in range(n)]
    except KeyError as exc:
        raise RunDirError(f"stored {name!r} does not match the problem's structure (missing leaf {exc})") from exc
    if f"{name}/{n}" in arrays:
        raise RunDirError(f"stored {name!r} has more leaves than the problem's structure ({n})")
    return jax.tree.unflatten(treedef, leaves)


class RunFolder:
    """A run folder: its files, and reading and writing them.

    ``RunFolder(path).summary`` etc. are the paths; the methods read and write the
    engine state (checkpoint), the results and the reports, always atomically.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    request = property(lambda self: self.path / "run.json")
    checkpoint = property(lambda self: self.path / "checkpoint.npz")
    history = property(lambda self: self.path / "history.npz")
    populations = property(lambda self: self.path / "populations.npz")
    summary = property(lambda self: self.path / "summary.json")
    stress = property(lambda self: self.path / "stress_test.json")
    validation = property(lambda self: self.path / "validation.json")
    estimate = property(lambda self: self.path / "estimate.json")
    recording = property(lambda self: self.path / "failures.rrd")

    # -- state ---------------------------------------------------------------------------
    def is_finished(self) -> bool:
        return self.summary.exists()

    def read_summary(self) -> dict[str, Any]:
        """``summary.json`` of a finished run, checked for the keys every command needs."""
        if not self.path.is_dir():
            raise RunDirError(f"{self.path} is not a run folder (no such directory)")
        summary = read_json(self.summary)
        missing = [k for k in ("scenario", "method", "seed", "overrides") if k not in summary]
        if missing:
            raise RunDirError(f"{self.summary} lacks {', '.join(missing)}: not a finished mjx_robust run")
        if not isinstance(summary["overrides"], Mapping):
            raise RunDirError(f"{self.summary}: overrides must be a JSON object")
        return summary

    def read_populations(self) -> dict[str, np.ndarray]:
        return read_npz(self.populations)

    def read_history(self) -> dict[str, np.ndarray]:
        return read_npz(self.history) if self.history.exists() else {}

    # -- checkpoints ---------------------------------------------------------------------
    def write_checkpoint(self, state: Any, next_round: int, elapsed: float, history: Mapping[str, Any]) -> None:
        """The engine state after round ``next_round - 1`` and the history so far."""
        arrays = state_arrays(state)
        arrays["next_round"] = np.asarray(next_round)
        arrays["elapsed"] = np.asarray(elapsed)
        for name, values in history.items():
            arrays[f"history/{name}"] = np.asarray(values, dtype=np.float64)
        write_npz(self.checkpoint, arrays)

    def read_checkpoint(self, problem: Any, history_keys) -> tuple[Any, int, dict[str, list[float]], float]:
        """``(state, next_round, history, elapsed)`` of the last checkpoint, shaped like ``problem``'s priors."""
        ck = read_npz(self.checkpoint)
        for key in ("next_round", "elapsed", "step_size_design", "step_size_failure", "best_index"):
            if key not in ck:
                raise RunDirError(f"{self.checkpoint} lacks {key!r}: not a checkpoint of this version")
        state = load_state(ck, problem)
        start = int(ck["next_round"])
        # a key added to the history after the checkpoint was written reads as NaN rounds
        history = {name: ck[f"history/{name}"].tolist() if f"history/{name}" in ck else [float("nan")] * start for name in history_keys}
        return state, start, history, float(ck["elapsed"])

    # -- results -------------------------------------------------------------------------
    def artifacts(self, problem: Any) -> Any:
        """The before/after designs and failures of a finished run, as a recorder sees them."""
        from mjx_robust.scenarios import Artifacts

        pops = self.read_populations()
        x_like, y_like = problem.design_shape(), problem.failure_shape()
        return Artifacts(
            initial_design=unflatten_tree(pops, "initial_design", x_like),
            before_failures=unflatten_tree(pops, "before_failures", y_like),
            design=unflatten_tree(pops, "design", x_like),
            failures=unflatten_tree(pops, "failures", y_like),
            history=self.read_history(),
        )


def state_arrays(state: Any) -> dict[str, np.ndarray]:
    """An engine state as flat arrays (designs/i, failures/i, step sizes, best index)."""
    from mjx_robust import sharding

    state = sharding.to_host(state)
    arrays = flatten_trees({"designs": state.designs, "failures": state.failures})
    arrays["step_size_design"] = np.asarray(state.step_size_design)
    arrays["step_size_failure"] = np.asarray(state.step_size_failure)
    arrays["best_index"] = np.asarray(state.best_index)
    return arrays


def load_state(arrays: Mapping[str, np.ndarray], problem: Any) -> Any:
    """The engine state stored by :func:`state_arrays`, with the structure of ``problem``'s priors."""
    import jax.numpy as jnp

    from mjx_robust.engine import EngineState

    return EngineState(
        designs=jax.tree.map(jnp.asarray, unflatten_tree(arrays, "designs", problem.design_shape())),
        failures=jax.tree.map(jnp.asarray, unflatten_tree(arrays, "failures", problem.failure_shape())),
        step_size_design=jnp.asarray(arrays["step_size_design"], jnp.float32),
        step_size_failure=jnp.asarray(arrays["step_size_failure"], jnp.float32),
        best_index=jnp.asarray(arrays["best_index"], jnp.int32),
    )
