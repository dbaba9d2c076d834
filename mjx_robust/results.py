"""Run folders: atomic JSON/NPZ writes, PyTree storage without pickles, checkpoints.

Layout of a run folder::

    run.json           what was asked (scenario, method, seed, overrides, full config)
    checkpoint.npz     engine state after the last finished round (removed once done)
    history.npz        per-round history (one array per key)
    populations.npz    final designs and failures, the best design, initial populations,
                       and the failures predicted for the initial design ("before")
    summary.json       the outcome (written last: its presence means the run finished)
    stress_test.json   after ``mjx-robust stress-test``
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
    "atomic_write_bytes",
    "write_json",
    "read_json",
    "write_npz",
    "read_npz",
    "flatten_trees",
    "unflatten_tree",
    "jsonable",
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
        for i, (path, leaf) in enumerate(leaves_with_paths):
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
