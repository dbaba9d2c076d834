"""Run folders: the one module that knows their format (paths, atomic I/O, checkpoints, loading).

Layout of a run folder::

    run.json           what was asked (scenario, method, seed, overrides, full config)
    checkpoint.npz     engine state after the last finished round (removed once done)
    history.npz        per-round history (one array per key)
    populations.npz    final designs and failures, the best design, initial populations,
                       and the failures predicted for the initial design ("before")
    rounds.jsonl       one line per finished round of an unfinished run (its history so far;
                       appended, so a checkpoint costs the same at round 3,000 as at round 3;
                       removed once done)
    summary.json       the outcome (written last: its presence means the run finished)
    stress_test.json   after ``mjx-robust stress-test``
    validation.json    after ``mjx-robust validate``
    estimate.json      after ``mjx-robust estimate``
    failures.rrd       the rerun recording

Every file is written to a temporary name in the same folder, fsynced, renamed into
place and the folder fsynced, so a crash leaves either the old file or the new one,
never a torn one (the per-round checkpoint and round log are fsynced at most once a
second and after the last round: a killed process loses no finished round, a power
loss at most the last second of them); a temporary left by a kill is removed by the next command that
writes (:meth:`RunFolder.prepare`). Ctrl-C during a write is held until the file is
in place. New files get ``0o666 & ~umask``. Every read error (missing, unreadable,
truncated, damaged, wrong shapes) is a :class:`~mjx_robust.errors.RunDirError`
naming the file.
PyTrees are stored as their leaves, ``<name>/<i>``, in flatten order; the tree
structure is rebuilt from the problem's priors when loading, and the leaf paths
are kept in ``<name>/__paths__`` for people reading the file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import tempfile
import threading
import zlib
from collections.abc import Iterator, Mapping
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
    "deferred_interrupt",
    "ensure_folder",
    "KNOWN_FILES",
    "file_mode",
    "fsync_dir",
]

#: every file a run folder may hold (temporaries of these are cleaned up)
KNOWN_FILES = (
    "run.json",
    "checkpoint.npz",
    "rounds.jsonl",
    "history.npz",
    "populations.npz",
    "summary.json",
    "stress_test.json",
    "validation.json",
    "estimate.json",
    "failures.rrd",
)


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) until the block ends, then raise ``KeyboardInterrupt``.

    Only in the main thread and only while SIGINT has Python's default handler;
    elsewhere the block runs as is.
    """
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode of a new file: ``0o666`` less the process's umask."""
    return 0o666 & ~_umask()


def _why(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


def ensure_folder(path: str | os.PathLike) -> Path:
    """Create folder ``path`` (and its parents) or raise a RunDirError saying why not."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"cannot create folder {path}: {_why(exc)}") from exc
    return path


def fsync_dir(path: Path) -> None:
    """fsync folder ``path`` (makes a rename in it durable); best effort."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # e.g. a platform without directory fds: the rename is done, only its durability is weaker
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, durable: bool = True) -> None:
    """Write ``data`` to ``path`` atomically and, unless ``durable=False``, durably: the file and then
    its folder are fsynced (without, the rename still protects against a killed process, not a power loss)."""
    path = Path(path)
    ensure_folder(path.parent)
    with deferred_interrupt():
        try:
            fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        except OSError as exc:
            raise RunDirError(f"cannot write {path}: {_why(exc)}") from exc
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                if durable:
                    os.fsync(fh.fileno())
            os.chmod(tmp, file_mode())
            os.replace(tmp, path)
        except BaseException as exc:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            if isinstance(exc, OSError):
                raise RunDirError(f"cannot write {path}: {_why(exc)}") from exc
            raise
        if durable:
            fsync_dir(path.parent)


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
    except OSError as exc:
        raise RunDirError(f"{path} is not readable ({_why(exc)})") from exc
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise RunDirError(f"{path} is not readable JSON ({exc.__class__.__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise RunDirError(f"{path} does not hold a JSON object")
    return data


def write_npz(path: str | os.PathLike, arrays: Mapping[str, Any], durable: bool = True) -> None:
    import io

    with deferred_interrupt():  # Ctrl-C while serialising waits too: the file in hand is written
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
        atomic_write_bytes(path, buf.getvalue(), durable=durable)


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise ValueError("a single .npy array, not an .npz archive")
            return {k: data[k] for k in data.files}
    except FileNotFoundError as exc:
        raise RunDirError(f"{path} does not exist") from exc
    except OSError as exc:
        raise RunDirError(f"{path} is not readable ({_why(exc)})") from exc
    except Exception as exc:  # BadZipFile (truncated, bad CRC), ValueError (damaged header), EOFError, zlib.error, KeyError
        raise RunDirError(f"{path} is not a readable .npz file, damaged or truncated ({exc.__class__.__name__}: {exc})") from exc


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


def unflatten_tree(arrays: Mapping[str, np.ndarray], name: str, like: Any, lead: int | None = None, where: Any = None) -> Any:
    """Rebuild PyTree ``name`` with the structure of ``like`` (e.g. a prior sample).

    With ``like`` leaves that have a shape and dtype (arrays, ``ShapeDtypeStruct``),
    each stored leaf must have that dtype and the shape ``like``'s, with a leading
    axis of ``lead`` when given (a population); ``where`` names the file in errors.
    """
    where = f"{where}: " if where is not None else ""
    treedef = jax.tree.structure(like)
    n = treedef.num_leaves
    try:
        leaves = [arrays[f"{name}/{i}"] for i in range(n)]
    except KeyError as exc:
        raise RunDirError(f"{where}stored {name!r} does not match the problem's structure (missing leaf {exc})") from exc
    if f"{name}/{n}" in arrays:
        raise RunDirError(f"{where}stored {name!r} has more leaves than the problem's structure ({n})")
    for i, (leaf, ref) in enumerate(zip(leaves, jax.tree.leaves(like))):
        if not hasattr(ref, "shape") or not hasattr(ref, "dtype"):
            continue
        shape = tuple(ref.shape) if lead is None else (int(lead), *ref.shape)
        if tuple(leaf.shape) != shape or np.dtype(leaf.dtype) != np.dtype(ref.dtype):
            raise RunDirError(
                f"{where}stored {name}/{i} is {leaf.dtype}{list(leaf.shape)}, the scenario's priors give {np.dtype(ref.dtype)}{list(shape)}"
            )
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
    rounds = property(lambda self: self.path / "rounds.jsonl")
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

    def foreign_files(self) -> list[str]:
        """Names in the folder that no run writes (the folder is someone else's if any)."""
        if not self.path.is_dir():
            return []
        ours = set(KNOWN_FILES)
        return sorted(p.name for p in self.path.iterdir() if p.name not in ours and not _is_temporary(p.name))

    def prepare(self) -> None:
        """Before writing: the folder exists and is writable (checked by writing a file, so a
        read-only folder fails here, not after the computation), and temporaries left by a
        killed process are removed."""
        ensure_folder(self.path)
        try:
            fd, probe = tempfile.mkstemp(prefix=".mjx_robust-write-check.", suffix=".tmp", dir=self.path)
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise RunDirError(f"cannot write in {self.path}: {_why(exc)}") from exc
        for p in self.path.iterdir():
            if _is_temporary(p.name) and p.is_file():
                with contextlib.suppress(OSError):
                    p.unlink()

    def read_summary(self) -> dict[str, Any]:
        """``summary.json`` of a finished run, checked for the keys (and their types) every command needs."""
        if not self.path.is_dir():
            raise RunDirError(f"{self.path} is not a run folder (no such directory)")
        summary = read_json(self.summary)
        missing = [k for k in ("scenario", "method", "seed", "overrides", "config", "final") if k not in summary]
        if missing:
            raise RunDirError(f"{self.summary} lacks {', '.join(missing)}: not a finished mjx_robust run")
        types = {"scenario": str, "method": str, "seed": int, "overrides": Mapping, "config": Mapping, "final": Mapping}
        for key, kind in types.items():
            if not isinstance(summary[key], kind) or isinstance(summary[key], bool):
                raise RunDirError(f"{self.summary}: {key} must be {_KIND_NAMES[kind]}, not {summary[key]!r}")
        return summary

    def read_populations(self) -> dict[str, np.ndarray]:
        return read_npz(self.populations)

    def read_history(self) -> dict[str, np.ndarray]:
        return read_npz(self.history) if self.history.exists() else {}

    # -- checkpoints ---------------------------------------------------------------------
    def write_checkpoint(
        self, state: Any, next_round: int, elapsed: float, history: Mapping[str, Any] | None = None, durable: bool = True
    ) -> None:
        """The engine state after round ``next_round - 1`` (``durable``: see :func:`atomic_write_bytes`).

        The history goes to the round log (:meth:`append_round`), one line per round;
        ``history`` here is only for callers that keep no log (it is stored whole).
        """
        arrays = state_arrays(state)
        arrays["next_round"] = np.asarray(next_round)
        arrays["elapsed"] = np.asarray(elapsed)
        for name, values in (history or {}).items():
            arrays[f"history/{name}"] = np.asarray(values, dtype=np.float64)
        write_npz(self.checkpoint, arrays, durable=durable)

    def append_round(self, k: int, row: Mapping[str, float], durable: bool = True) -> None:
        """Append round ``k``'s history row to the round log (fsynced when ``durable``; Ctrl-C is held).

        Each line is ``{"k": k, "row": {...}, "crc": CRC-32 of the rest}``, so a torn or
        damaged line is recognised; floats are written exactly (NaN/Infinity as Python's
        ``json`` writes them).
        """
        body = json.dumps({"k": int(k), "row": {name: float(v) for name, v in row.items()}}, sort_keys=True)
        line = json.dumps({"k": int(k), "row": json.loads(body)["row"], "crc": zlib.crc32(body.encode())}, sort_keys=True) + "\n"
        with deferred_interrupt():
            try:
                new = not self.rounds.exists()
                with open(self.rounds, "ab") as fh:
                    fh.write(line.encode())
                    fh.flush()
                    if durable:
                        os.fsync(fh.fileno())
                if new:
                    os.chmod(self.rounds, file_mode())
                    fsync_dir(self.path)
            except OSError as exc:
                raise RunDirError(f"cannot write {self.rounds}: {_why(exc)}") from exc

    def reset_rounds(self, rows: list[Mapping[str, float]] | None = None) -> None:
        """Replace the round log by ``rows`` (rounds 0..len-1), atomically; none: remove it."""
        if not rows:
            if self.rounds.exists():
                try:
                    self.rounds.unlink()
                except OSError as exc:
                    raise RunDirError(f"cannot remove {self.rounds}: {_why(exc)}") from exc
            return
        lines = []
        for k, row in enumerate(rows):
            body = json.dumps({"k": k, "row": {name: float(v) for name, v in row.items()}}, sort_keys=True)
            lines.append(json.dumps({"k": k, "row": json.loads(body)["row"], "crc": zlib.crc32(body.encode())}, sort_keys=True) + "\n")
        atomic_write_bytes(self.rounds, "".join(lines).encode())

    def read_rounds(self, need: int) -> list[dict[str, float]]:
        """The first ``need`` rows of the round log (a torn last line after a kill is ignored)."""
        if need == 0:
            return []
        try:
            raw = self.rounds.read_bytes()
        except FileNotFoundError as exc:
            raise RunDirError(
                f"{self.rounds} is missing but {self.checkpoint.name} is at round {need}: "
                f"remove {self.checkpoint} to restart the run from round 0"
            ) from exc
        except OSError as exc:
            raise RunDirError(f"{self.rounds} is not readable ({_why(exc)})") from exc
        rows: list[dict[str, float]] = []
        for line in raw.split(b"\n"):
            if len(rows) == need:
                break
            try:
                entry = json.loads(line.decode())
                body = json.dumps({"k": entry["k"], "row": entry["row"]}, sort_keys=True)
                ok = entry["k"] == len(rows) and entry["crc"] == zlib.crc32(body.encode()) and isinstance(entry["row"], dict)
            except (ValueError, KeyError, TypeError):
                ok = False
            if not ok:
                break
            rows.append({name: float(v) for name, v in entry["row"].items()})
        if len(rows) < need:
            raise RunDirError(
                f"{self.rounds} holds {len(rows)} intact rounds, {self.checkpoint.name} is at round {need} (damaged?): "
                f"remove {self.checkpoint} and {self.rounds.name} to restart the run from round 0"
            )
        return rows

    def read_checkpoint(
        self, problem: Any, history_keys, *, n_designs: int | None = None, n_failures: int | None = None, rounds: int | None = None
    ) -> tuple[Any, int, dict[str, list[float]], float]:
        """``(state, next_round, history, elapsed)`` of the last checkpoint, checked against ``problem``'s
        priors (and, when given, the population sizes and the number of rounds)."""
        ck = read_npz(self.checkpoint)
        for key in ("next_round", "elapsed", "step_size_design", "step_size_failure", "best_index"):
            if key not in ck:
                raise RunDirError(f"{self.checkpoint} lacks {key!r}: not a checkpoint of this version")
        for key in ("next_round", "elapsed", "step_size_design", "step_size_failure", "best_index"):
            if ck[key].shape != () or ck[key].dtype.kind not in "iuf":
                raise RunDirError(f"{self.checkpoint}: {key} must be a number, not {ck[key].dtype}{list(ck[key].shape)}")
        start = int(ck["next_round"])
        if start < 0 or (rounds is not None and start > rounds) or float(ck["next_round"]) != start:
            raise RunDirError(f"{self.checkpoint}: next_round={ck['next_round']} is not a round of this run (0..{rounds})")
        state = load_state(ck, problem, n_designs=n_designs, n_failures=n_failures, where=self.checkpoint)
        if any(f"history/{name}" in ck for name in history_keys):  # a checkpoint that stores its history whole
            history = {name: ck[f"history/{name}"].tolist() if f"history/{name}" in ck else [float("nan")] * start for name in history_keys}
            if any(len(v) != start for v in history.values()):
                raise RunDirError(f"{self.checkpoint}: its history does not have {start} rounds")
        else:
            rows = self.read_rounds(start)
            # a key added to the history after the log was written reads as NaN rounds
            history = {name: [row.get(name, float("nan")) for row in rows] for name in history_keys}
        elapsed = float(ck["elapsed"])
        return state, start, history, elapsed if math.isfinite(elapsed) and elapsed >= 0 else 0.0

    # -- results -------------------------------------------------------------------------
    def artifacts(self, problem: Any) -> Any:
        """The before/after designs and failures of a finished run, as a recorder sees them."""
        from mjx_robust.scenarios import Artifacts

        pops = self.read_populations()
        x_like, y_like = problem.design_shape(), problem.failure_shape()
        where = self.populations
        return Artifacts(
            initial_design=unflatten_tree(pops, "initial_design", x_like, where=where),
            before_failures=unflatten_tree(pops, "before_failures", y_like, lead=_lead(pops, "before_failures"), where=where),
            design=unflatten_tree(pops, "design", x_like, where=where),
            failures=unflatten_tree(pops, "failures", y_like, lead=_lead(pops, "failures"), where=where),
            history=read_npz(self.history),  # a finished run has one: a recording without curves is not a recording
        )


_KIND_NAMES = {str: "a string", int: "an integer", Mapping: "a JSON object"}


def _is_temporary(name: str) -> bool:
    return name.endswith(".tmp") and (name.startswith(".mjx_robust-write-check.") or any(name.startswith(f + ".") for f in KNOWN_FILES))


def _lead(arrays: Mapping[str, np.ndarray], name: str) -> int | None:
    """The population size of stored population ``name`` (its first leaf's leading axis)."""
    first = arrays.get(f"{name}/0")
    return int(first.shape[0]) if first is not None and first.ndim else None


def state_arrays(state: Any) -> dict[str, np.ndarray]:
    """An engine state as flat arrays (designs/i, failures/i, step sizes, best index)."""
    from mjx_robust import sharding

    state = sharding.to_host(state)
    arrays = flatten_trees({"designs": state.designs, "failures": state.failures, "kept_design": state.kept_design})
    for name in ("step_size_design", "step_size_failure", "best_index", "kept_score", "kept_round", "scales"):
        arrays[name] = np.asarray(getattr(state, name))
    return arrays


def load_state(
    arrays: Mapping[str, np.ndarray], problem: Any, *, n_designs: int | None = None, n_failures: int | None = None, where: Any = None
) -> Any:
    """The engine state stored by :func:`state_arrays`, with the structure of ``problem``'s priors.

    Every population leaf must have the prior's dtype and shape behind a leading axis
    (``n_designs`` / ``n_failures`` when given, else the stored one); the step sizes
    must be positive and finite and ``best_index`` a design's index.
    """
    import jax.numpy as jnp

    from mjx_robust.engine import EngineState

    n_x = n_designs if n_designs is not None else _lead(arrays, "designs")
    n_y = n_failures if n_failures is not None else _lead(arrays, "failures")
    designs = unflatten_tree(arrays, "designs", problem.design_shape(), lead=n_x, where=where)
    failures = unflatten_tree(arrays, "failures", problem.failure_shape(), lead=n_y, where=where)
    prefix = f"{where}: " if where is not None else ""
    for key in ("step_size_design", "step_size_failure"):
        value = np.asarray(arrays[key], dtype=np.float64)
        if value.shape != () or not (math.isfinite(float(value)) and float(value) > 0):
            raise RunDirError(f"{prefix}{key} must be a positive finite number, not {arrays[key]!r}")
    best = np.asarray(arrays["best_index"])
    if best.shape != () or best.dtype.kind not in "iu" or not (n_x is None or 0 <= int(best) < n_x):
        raise RunDirError(f"{prefix}best_index must be a design's index (0..{n_x}), not {arrays['best_index']!r}")
    for key, shape in (("kept_score", (2,)), ("kept_round", ()), ("scales", (2,))):
        if key not in arrays:
            raise RunDirError(f"{prefix}lacks {key!r}: not a checkpoint of this version (start the run again in a new folder)")
        if np.shape(arrays[key]) != shape or np.asarray(arrays[key]).dtype.kind not in "iuf":
            raise RunDirError(f"{prefix}{key} must be {'a number' if not shape else f'{shape[0]} numbers'}, not {arrays[key]!r}")
    scales = np.asarray(arrays["scales"], dtype=np.float64)
    if not (np.all(np.isfinite(scales)) and np.all(scales > 0)):
        raise RunDirError(f"{prefix}scales must be positive finite numbers, not {arrays['scales']!r}")
    kept = unflatten_tree(arrays, "kept_design", problem.design_shape(), lead=1, where=where)
    return EngineState(
        designs=jax.tree.map(jnp.asarray, designs),
        failures=jax.tree.map(jnp.asarray, failures),
        step_size_design=jnp.asarray(arrays["step_size_design"], jnp.float32),
        step_size_failure=jnp.asarray(arrays["step_size_failure"], jnp.float32),
        best_index=jnp.asarray(arrays["best_index"], jnp.int32),
        kept_design=jax.tree.map(jnp.asarray, kept),
        kept_score=jnp.asarray(arrays["kept_score"], jnp.float32),
        kept_round=jnp.asarray(arrays["kept_round"], jnp.int32),
        scales=jnp.asarray(arrays["scales"], jnp.float32),
    )
