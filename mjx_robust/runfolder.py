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
never a torn one; a file is only ever replaced if it is a regular file or a link (a device, a FIFO
or a folder in its place is refused), and only regular files are read (a FIFO would block). A
writer holds the folder's lock (:meth:`RunFolder.lock`, ``fcntl.flock`` on ``.lock``, released when
the process ends however it ends); a second writer is refused with the holder's pid. An ``.npz``
whose members would inflate past :data:`MAX_NPZ_BYTES` is refused before it is inflated, a JSON file
larger than :data:`MAX_JSON_BYTES` before it is read, one nested deeper than :data:`MAX_JSON_DEPTH`
before it is parsed, and a round log longer than its rounds can be before it is read (every limit
is in the section "Limits" below, the one place that states them). The
per-round checkpoint and round log are fsynced at most once a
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
import dataclasses
import errno
import fcntl
import io
import json
import math
import os
import re
import signal
import stat
import tempfile
import threading
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjx_robust.errors import ConfigError, RunDirError, RunFolderWarning
from mjx_robust.jsonio import to_json

__all__ = [
    "RunFolder",
    "RunFolderWarning",
    "atomic_write_bytes",
    "write_json",
    "read_json",
    "write_npz",
    "read_npz",
    "flatten_trees",
    "unflatten_tree",
    "jsonable",
    "state_arrays",
    "state_values",
    "Artifacts",
    "deferred_interrupt",
    "ensure_folder",
    "KNOWN_FILES",
    "file_mode",
    "fsync_dir",
    "check_output_path",
    "check_user_output",
    "finished_folders",
    "check_size",
    "check_run_sizes",
    "LIMITS",
    "HARD_LIMITS",
    "MAX_NPZ_BYTES",
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_ROUND_LINE_BYTES",
    "MAX_FOLDER_DEPTH",
    "LOCK_FILE",
]


#: the lock a writer holds (see :meth:`RunFolder.lock`)
LOCK_FILE = ".lock"

# -- limits: every size and depth limit of a run and of its files, in one place (README, "Run folders") --
#: the sizes a run may ask for, checked before anything is allocated or written; the soft ones are
#: lifted by ``MJX_ROBUST_NO_SIZE_LIMITS=1``, the hard ones (:data:`HARD_LIMITS`) are what the code can count
LIMITS = {
    "rounds": 10_000_000,
    "n_designs": 1_000_000,
    "n_failures": 1_000_000,
    "n_designs * n_failures": 100_000_000,  # the failure chains are scored against every design
    "test_samples": 10_000_000,
    "stress_samples": 100_000_000,  # the stress test keeps about 65 bytes of host memory per sample
    "stress_batch": 10_000_000,  # one batch of samples is on the device at once
    "budget": 1_000_000_000,
    "batch": 10_000_000,  # estimate --set batch= (mc, is): one batch of samples on the device at once
    "keep": 1_000_000,  # estimate --set keep= (mc, is): failure samples kept, each a point of y
    "particles": 10_000_000,  # estimate --set particles= (smc, subset): each a point of y, moved every level
}
#: what the code can count (int32 counters and sizes, uint32 sample indices), whatever the machine
HARD_LIMITS = {
    "stress_samples": 2**32 - 1,
    "stress_batch": 2**31 - 1,
    "budget": 2**31 - 1,
    "batch": 2**31 - 1,
    "keep": 2**31 - 1,
    "particles": 2**31 - 1,
}
_SPREAD = "spread the chains over devices (--devices) or processes (README, several processes)"
_HOW_BIGGER = {
    "rounds": "continue in a new run from this one's results instead",
    "n_designs": _SPREAD,
    "n_failures": _SPREAD,
    "n_designs * n_failures": _SPREAD,
    "test_samples": "estimate the failure rate afterwards with mjx-robust stress-test or estimate",
    "stress_samples": "run several stress tests (each holds its samples' costs in memory)",
    "stress_batch": "a smaller --batch costs no accuracy",
    "budget": "run several estimates with different --seed",
    "batch": "a smaller batch costs no accuracy",
    "keep": "the estimate itself uses every sample; keep only sets how many failures are stored for the modes",
    "particles": "more levels (a larger --budget) with fewer particles reach the same probabilities",
}

#: the most bytes an ``.npz`` may inflate to (all members together; ``MJX_ROBUST_MAX_NPZ_BYTES`` raises it)
MAX_NPZ_BYTES = 1 << 29
#: the most bytes a JSON file of a run may have (``summary.json`` lists a cost per failure chain,
#: about 24 bytes each as written at indent 2 (uniform float32 costs): some 24 MB for 10^6 chains;
#: ``MJX_ROBUST_MAX_JSON_BYTES`` raises it); checked from its size before it is read
MAX_JSON_BYTES = 1 << 27
#: the deepest nesting a JSON file of a run may have (the files written here nest at most 6 deep:
#: estimate.json measured on the toy);
#: checked before it is parsed (Python's parser and everything after it recurse per level)
MAX_JSON_DEPTH = 64
#: the longest line of ``rounds.jsonl`` (a round's history row: 817 bytes on the toy); a log of N rounds
#: may hold N + 2 lines (a torn and an extra one after a kill), so it is refused unread if larger
MAX_ROUND_LINE_BYTES = 1 << 16
#: how deep ``report`` and ``plot`` search a folder for run folders (a matrix is 2 deep)
MAX_FOLDER_DEPTH = 32


def check_size(name: str, value: int) -> int:
    """``value`` within :data:`LIMITS` (soft: ``MJX_ROBUST_NO_SIZE_LIMITS=1`` lifts it) and
    :data:`HARD_LIMITS`, else a ConfigError that names the limit and how to go bigger."""
    hard = HARD_LIMITS.get(name)
    if hard is not None and value > hard:
        raise ConfigError(f"{name}={value} is more than this version can count ({hard}); {_HOW_BIGGER[name]}")
    soft = LIMITS[name]
    if value > soft and os.environ.get("MJX_ROBUST_NO_SIZE_LIMITS", "") not in ("1", "true", "yes"):
        raise ConfigError(
            f"{name}={value} is more than the limit of {soft} (README, run folders: size limits); {_HOW_BIGGER[name]}, "
            "or lift the limit with MJX_ROBUST_NO_SIZE_LIMITS=1 if the machine has the memory"
        )
    return value


def check_run_sizes(cfg: Any) -> None:
    """A run configuration's sizes within :data:`LIMITS`, before anything is allocated or written."""
    for name in ("rounds", "n_designs", "n_failures", "test_samples", "stress_samples", "stress_batch"):
        check_size(name, int(getattr(cfg, name)))
    check_size("n_designs * n_failures", int(cfg.n_designs) * int(cfg.n_failures))


def _bytes_limit(variable: str, default: int) -> int:
    """``default``, or the number of bytes environment variable ``variable`` gives."""
    text = os.environ.get(variable, "").strip()
    if not text:
        return default
    try:
        value = int(float(text))
    except (ValueError, OverflowError):
        raise RunDirError(f"{variable} must be a number of bytes; got {text!r}") from None
    if value < 1:
        raise RunDirError(f"{variable} must be >= 1; got {text!r}")
    return value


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
    "estimate_failures.npz",
    "modes.rrd",
    LOCK_FILE,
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


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISLNK, "a symbolic link"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def check_output_path(path: str | os.PathLike, links: bool = True) -> Path:
    """``path`` may be replaced by a new file: it is absent or a regular file (or, with ``links``,
    a symbolic link: the link is replaced, never what it points to); else a RunDirError."""
    path = Path(path)
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return path
    except OSError as exc:
        raise RunDirError(f"cannot write {path}: {_why(exc)}") from exc
    if stat.S_ISREG(mode) or (links and stat.S_ISLNK(mode)):
        return path
    raise RunDirError(f"{path} is {_kind(mode)}, not a regular file: refusing to replace it (name a new or regular file)")


#: files whose presence makes a folder a run folder (its own files are never an output's target)
_RUN_MARKERS = ("run.json", "summary.json", "checkpoint.npz")


def check_user_output(path: str | os.PathLike, what: str = "--out") -> Path:
    """``path`` may receive a file a command writes for its user (``report --out``, ``sanity --json``,
    ``plot --out``): absent or a regular file (never a link, a device or a FIFO:
    :func:`check_output_path`), and not one of a run folder's own files (``RUN/summary.json``,
    also through a linked folder or ``..``): that would replace the run's data by a report."""
    path = check_output_path(path, links=False)
    if path.name in KNOWN_FILES or _is_temporary(path.name):
        folder = Path(os.path.realpath(path.parent))
        if any(os.path.lexists(folder / marker) for marker in _RUN_MARKERS):
            raise RunDirError(
                f"{what} {path} is {path.name} of the run folder {folder}: refusing to write over a run's own file "
                "(nothing was written; name a file outside the run folder)"
            )
    return path


def finished_folders(root: str | os.PathLike) -> list[Path]:
    """The finished run folders at or under ``root`` (searched without following links, at most
    :data:`MAX_FOLDER_DEPTH` folders deep: deeper is a RunDirError, not a recursion), sorted."""
    root = Path(root)
    found: list[Path] = []
    stack = [(root, 0)]
    while stack:
        folder, depth = stack.pop()
        if RunFolder(folder).is_finished():
            found.append(folder)
        try:
            with os.scandir(folder) as entries:
                subfolders = [Path(e.path) for e in entries if e.is_dir(follow_symlinks=False)]
        except OSError:  # unreadable: searched as far as it can be, as a glob would
            continue
        if subfolders and depth >= MAX_FOLDER_DEPTH:
            raise RunDirError(
                f"{root} holds folders more than {MAX_FOLDER_DEPTH} levels deep (e.g. {subfolders[0]}): "
                "refusing to search further for run folders; name the run folders, or a folder nearer them"
            )
        stack.extend((sub, depth + 1) for sub in subfolders)
    return sorted(found)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, durable: bool = True, links: bool = True) -> None:
    """Write ``data`` to ``path`` atomically and, unless ``durable=False``, durably: the file and then
    its folder are fsynced (without, the rename still protects against a killed process, not a power loss).

    Only a regular file (or, with ``links``, a symbolic link) is replaced: a device, FIFO or folder at
    ``path`` is refused (:func:`check_output_path`)."""
    path = Path(path)
    ensure_folder(path.parent)
    check_output_path(path, links=links)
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


#: Plain-JSON version of a value (numpy / JAX scalars and arrays, tuples; NaN and inf as null).
jsonable = to_json


def write_json(path: str | os.PathLike, data: Mapping[str, Any], links: bool = True) -> None:
    atomic_write_bytes(path, (json.dumps(jsonable(data), indent=2, sort_keys=False) + "\n").encode(), links=links)


def open_regular(path: str | os.PathLike):
    """``path`` opened for reading in binary mode if it is a regular file (links followed), else a
    RunDirError; a FIFO or a device is refused without blocking on it."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError as exc:
        raise RunDirError(f"{path} does not exist") from exc
    except OSError as exc:
        raise RunDirError(f"{path} is not readable ({_why(exc)})") from exc
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise RunDirError(f"{path} is {_kind(mode)}, not a regular file: not readable as a run file")
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return os.fdopen(fd, "rb")


_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')


def json_depth(raw: bytes) -> int:
    """How deep the arrays and objects of JSON text ``raw`` nest (brackets inside strings do not
    count), found without parsing it: a scan, not a recursion."""
    bare = _JSON_STRING.sub(b'""', raw)
    depth = deepest = 0
    chunk = 1 << 22
    for start in range(0, len(bare), chunk):
        a = np.frombuffer(bare, np.uint8, count=min(chunk, len(bare) - start), offset=start)
        steps = (a == ord("[")).astype(np.int64) + (a == ord("{")) - (a == ord("]")) - (a == ord("}"))
        levels = np.cumsum(steps) + depth
        deepest, depth = max(deepest, int(levels.max())), int(levels[-1])
    return deepest


def read_json(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON object in ``path``: a regular file of at most :func:`max_json_bytes` (checked from
    its size before reading) nested at most :data:`MAX_JSON_DEPTH` deep (checked before parsing)."""
    path = Path(path)
    limit = max_json_bytes()
    too_big = (
        f"more than the {limit} bytes a run's JSON file may have: refused unread (damaged?); "
        "if the file is yours, raise the limit with MJX_ROBUST_MAX_JSON_BYTES"
    )
    try:
        with open_regular(path) as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > limit:
                raise RunDirError(f"{path} is {size} bytes, {too_big}")
            raw = fh.read(limit + 1)
        if len(raw) > limit:  # it grew while being read
            raise RunDirError(f"{path} is {too_big}")
        depth = json_depth(raw)
        if depth > MAX_JSON_DEPTH:
            raise RunDirError(
                f"{path} nests {depth} levels deep, more than the {MAX_JSON_DEPTH} a run's JSON file may: "
                "refused before parsing (damaged, or not an mjx_robust file)"
            )
        data = json.loads(raw)
    except RunDirError:
        raise
    except OSError as exc:
        raise RunDirError(f"{path} is not readable ({_why(exc)})") from exc
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise RunDirError(f"{path} is not readable JSON ({exc.__class__.__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise RunDirError(f"{path} does not hold a JSON object")
    return data


def write_npz(path: str | os.PathLike, arrays: Mapping[str, Any], durable: bool = True) -> None:
    with deferred_interrupt():  # Ctrl-C while serialising waits too: the file in hand is written
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
        atomic_write_bytes(path, buf.getvalue(), durable=durable)


def max_npz_bytes() -> int:
    """The inflated size an ``.npz`` may have: :data:`MAX_NPZ_BYTES`, or ``MJX_ROBUST_MAX_NPZ_BYTES``."""
    return _bytes_limit("MJX_ROBUST_MAX_NPZ_BYTES", MAX_NPZ_BYTES)


def max_json_bytes() -> int:
    """The size a JSON file may have: :data:`MAX_JSON_BYTES`, or ``MJX_ROBUST_MAX_JSON_BYTES``."""
    return _bytes_limit("MJX_ROBUST_MAX_JSON_BYTES", MAX_JSON_BYTES)


def _check_npz_size(fh, path: Path, limit: int) -> None:
    """Refuse an archive whose members inflate past ``limit`` bytes (the zip headers' sizes and
    each array's own header: both are read before anything is inflated)."""
    with zipfile.ZipFile(fh) as archive:
        total_zip = total_npy = 0
        for info in archive.infolist():
            total_zip += info.file_size
            if total_zip > limit:
                break
            with archive.open(info) as member:
                version = np.lib.format.read_magic(member)
                read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                shape, _, dtype = read_header(member, max_header_size=10000)
                total_npy += int(np.prod(shape, dtype=object)) * dtype.itemsize
            if total_npy > limit:
                break
    total = max(total_zip, total_npy)
    if total > limit:
        raise RunDirError(
            f"{path} would inflate to more than {limit} bytes (at least {total}, by its headers): refused before inflating "
            "(a compression bomb?); if the file is yours, raise the limit with MJX_ROBUST_MAX_NPZ_BYTES"
        )


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of ``path`` (an ``.npz`` without pickles, at most :func:`max_npz_bytes` inflated)."""
    path = Path(path)
    limit = max_npz_bytes()
    try:
        with open_regular(path) as fh:
            _check_npz_size(fh, path, limit)
            fh.seek(0)
            with np.load(fh, allow_pickle=False) as data:
                if not hasattr(data, "files"):
                    raise ValueError("a single .npy array, not an .npz archive")
                return {k: data[k] for k in data.files}
    except RunDirError:
        raise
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


@dataclasses.dataclass(frozen=True)
class Artifacts:
    """What a recorder draws: the design and failures before and after repair.

    ``*_failures`` have a leading axis (one entry per failure chain). ``before``
    is the initial design with failures predicted for it alone; ``after`` is the
    repaired design with the run's final failures. ``history`` is the per-round
    history (see :data:`mjx_robust.engine.HISTORY_KEYS`).
    """

    initial_design: Any
    before_failures: Any
    design: Any
    failures: Any
    history: Mapping[str, Any]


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

    # -- the writer's lock ----------------------------------------------------------------
    @contextlib.contextmanager
    def lock(self, command: str = "mjx-robust") -> Iterator[None]:
        """Hold the folder's exclusive lock while writing it (creates the folder).

        An OS lock (``fcntl.flock``) on ``.lock`` in the folder: the kernel releases it when the
        process ends, killed or not, so a stale lock never blocks. A second writer gets a
        RunDirError naming the holder's pid at once (no waiting). The file holds the holder's pid
        and command, and is removed when the lock is released.
        """
        ensure_folder(self.path)
        path = self.path / LOCK_FILE
        while True:
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0), file_mode())
            except OSError as exc:
                if exc.errno == errno.ELOOP:
                    raise RunDirError(f"{path} is a symbolic link, not this folder's lock: remove it") from exc
                raise RunDirError(f"cannot write in {self.path}: {_why(exc)}") from exc
            try:
                if not stat.S_ISREG(os.fstat(fd).st_mode):
                    raise RunDirError(f"{path} is {_kind(os.fstat(fd).st_mode)}, not this folder's lock: remove it")
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError as exc:
                    if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                        raise RunDirError(f"cannot lock {path}: {_why(exc)}") from exc
                    raise RunDirError(
                        f"{self.path} is being written by another process ({_holder(fd)}); "
                        "wait for it to end (or stop it), one writer at a time"
                    ) from None
                try:  # the file locked is still the one at the path (a holder removes it when it lets go)
                    here, now = os.fstat(fd), os.stat(path)
                    same = (here.st_dev, here.st_ino) == (now.st_dev, now.st_ino)
                except FileNotFoundError:
                    same = False
            except BaseException:
                os.close(fd)
                raise
            if same:
                break
            os.close(fd)
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()} {command}\n".encode())
        except OSError:  # the pid is for the message only
            pass
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                os.unlink(path)
            os.close(fd)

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

    def read_history(self, required: bool = False) -> dict[str, np.ndarray]:
        """``history.npz``: one numeric 1-D array per key (``{}`` when absent, unless ``required``)."""
        if not required and not self.history.exists():
            return {}
        history = read_npz(self.history)
        for name, values in history.items():
            if values.ndim != 1 or values.dtype.kind not in "biuf":
                raise RunDirError(f"{self.history}: {name} must be a 1-D array of numbers, not {values.dtype}{list(values.shape)}")
        return history

    # -- checkpoints ---------------------------------------------------------------------
    def write_checkpoint(
        self,
        state: Any,
        next_round: int,
        elapsed: float,
        history: Mapping[str, Any] | None = None,
        durable: bool = True,
        identity: str | None = None,
    ) -> None:
        """The engine state after round ``next_round - 1`` (``durable``: see :func:`atomic_write_bytes`).

        The history goes to the round log (:meth:`append_round`), one line per round;
        ``history`` here is only for callers that keep no log (it is stored whole).
        ``identity``: the run's identity (``runner.run_identity``), checked on resume.
        """
        arrays = state_arrays(state)
        arrays["next_round"] = np.asarray(next_round)
        arrays["elapsed"] = np.asarray(elapsed)
        if identity is not None:
            arrays["run_identity"] = np.asarray(identity)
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
        # a log of `need` rounds holds `need` lines, and after a kill at most a torn and an extra one
        most = (need + 2) * MAX_ROUND_LINE_BYTES
        restart = f"remove {self.checkpoint} and {self.rounds.name} to restart the run from round 0"
        try:
            with open_regular(self.rounds) as fh:
                size = os.fstat(fh.fileno()).st_size
                if size > most:
                    raise RunDirError(
                        f"{self.rounds} is {size} bytes, more than a log of {need} rounds can be "
                        f"(at most {most}: {MAX_ROUND_LINE_BYTES} bytes a line): refused unread (damaged?); {restart}"
                    )
                lines = [fh.readline(MAX_ROUND_LINE_BYTES + 1) for _ in range(need)]
        except RunDirError as exc:
            if self.rounds.exists() or self.rounds.is_symlink():
                raise
            raise RunDirError(
                f"{self.rounds} is missing but {self.checkpoint.name} is at round {need}: "
                f"remove {self.checkpoint} to restart the run from round 0"
            ) from exc
        except OSError as exc:
            raise RunDirError(f"{self.rounds} is not readable ({_why(exc)})") from exc
        rows: list[dict[str, float]] = []
        for line in lines:
            if len(line) > MAX_ROUND_LINE_BYTES:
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
        self,
        problem: Any,
        history_keys,
        *,
        fields: Sequence[str],
        n_designs: int | None = None,
        n_failures: int | None = None,
        rounds: int | None = None,
        identity: str | None = None,
        same_run: Callable[[Mapping[str, Any]], bool] | None = None,
    ) -> tuple[dict[str, Any], int, dict[str, list[float]], float]:
        """``(state values, next_round, history, elapsed)`` of the last checkpoint, checked against
        ``problem``'s priors (and, when given, the population sizes, the number of rounds and the run's
        ``identity``: a checkpoint of another run is refused). The state values are :func:`state_values`
        of the engine state's ``fields``; :meth:`mjx_robust.engine.Engine.restore` builds the state.
        ``same_run(stored identity, parsed)``: whether a stored identity that differs from ``identity`` as
        text is still this run (the runner's rule for settings spelled or added differently)."""
        ck = read_npz(self.checkpoint)
        if identity is not None:
            check_identity(ck, identity, self.checkpoint, same_run)
        for key in ("next_round", "elapsed"):
            if key not in ck:
                raise RunDirError(f"{self.checkpoint} lacks {key!r}: not a checkpoint of this version")
        for key in ("next_round", "elapsed"):
            if ck[key].shape != () or ck[key].dtype.kind not in "iuf":
                raise RunDirError(f"{self.checkpoint}: {key} must be a number, not {ck[key].dtype}{list(ck[key].shape)}")
        start = int(ck["next_round"])
        if start < 0 or (rounds is not None and start > rounds) or float(ck["next_round"]) != start:
            raise RunDirError(f"{self.checkpoint}: next_round={ck['next_round']} is not a round of this run (0..{rounds})")
        state = state_values(ck, fields, problem, n_designs=n_designs, n_failures=n_failures, where=self.checkpoint)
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
        pops = self.read_populations()
        x_like, y_like = problem.design_shape(), problem.failure_shape()
        where = self.populations
        return Artifacts(
            initial_design=unflatten_tree(pops, "initial_design", x_like, where=where),
            before_failures=unflatten_tree(pops, "before_failures", y_like, lead=_lead(pops, "before_failures"), where=where),
            design=unflatten_tree(pops, "design", x_like, where=where),
            failures=unflatten_tree(pops, "failures", y_like, lead=_lead(pops, "failures"), where=where),
            history=self.read_history(required=True),  # a finished run has one: a recording without curves is not a recording
        )


_KIND_NAMES = {str: "a string", int: "an integer", Mapping: "a JSON object"}


def _holder(fd: int) -> str:
    """``pid N (command)`` from a held lock file, as far as it says."""
    try:
        text = os.pread(fd, 200, 0).decode(errors="replace").split()
    except OSError:
        text = []
    if text and text[0].isdigit():
        return f"pid {text[0]}" + (f", {' '.join(text[1:])}" if len(text) > 1 else "")
    return "pid unknown"


def _is_temporary(name: str) -> bool:
    return name.endswith(".tmp") and (name.startswith(".mjx_robust-write-check.") or any(name.startswith(f + ".") for f in KNOWN_FILES))


def _lead(arrays: Mapping[str, np.ndarray], name: str) -> int | None:
    """The population size of stored population ``name`` (its first leaf's leading axis)."""
    first = arrays.get(f"{name}/0")
    return int(first.shape[0]) if first is not None and first.ndim else None


#: the engine state's PyTree fields: name -> (which prior's structure, leading axis: a RunConfig
#: field or a number); every other field of ``EngineState`` is one array, stored under its name
STATE_TREES: dict[str, tuple[str, str | int]] = {
    "designs": ("design", "n_designs"),
    "failures": ("failure", "n_failures"),
    "kept_design": ("design", 1),
}


def state_arrays(state: Any) -> dict[str, np.ndarray]:
    """An engine state (on the host: :func:`mjx_robust.sharding.to_host`) as flat arrays: each field
    of ``EngineState`` in turn (PyTree fields as ``name/i`` leaves, :data:`STATE_TREES`; the others
    as one array each)."""
    arrays: dict[str, np.ndarray] = {}
    for name in state._fields:
        value = getattr(state, name)
        if name in STATE_TREES:
            arrays.update(flatten_trees({name: value}))
        elif jax.tree_util.treedef_is_leaf(jax.tree.structure(value)):
            arrays[name] = np.asarray(jax.device_get(value))
        else:  # a developer's error, not a user's: say where to declare it
            raise TypeError(f"EngineState.{name} is a PyTree: declare it in mjx_robust.runfolder.STATE_TREES")
    return arrays


def state_values(
    arrays: Mapping[str, np.ndarray],
    fields: Sequence[str],
    problem: Any,
    *,
    n_designs: int | None = None,
    n_failures: int | None = None,
    where: Any = None,
) -> dict[str, Any]:
    """The engine state's ``fields`` stored by :func:`state_arrays`, checked, as host arrays (PyTree
    fields with the structure of ``problem``'s priors); the engine builds its state from them
    (:meth:`mjx_robust.engine.Engine.restore`).

    Every population leaf must have the prior's dtype and shape behind a leading axis
    (``n_designs`` / ``n_failures`` when given, else the stored one); the step sizes
    must be positive and finite and ``best_index`` a design's index.
    """
    sizes = {
        "n_designs": n_designs if n_designs is not None else _lead(arrays, "designs"),
        "n_failures": n_failures if n_failures is not None else _lead(arrays, "failures"),
    }
    likes = {"design": problem.design_shape(), "failure": problem.failure_shape()}
    prefix = f"{where}: " if where is not None else ""
    values: dict[str, Any] = {}
    for name in fields:
        if name in STATE_TREES:
            prior, lead = STATE_TREES[name]
            values[name] = unflatten_tree(
                arrays, name, likes[prior], lead=sizes.get(lead, lead) if isinstance(lead, str) else lead, where=where
            )
        elif name in arrays:
            values[name] = arrays[name]
        else:
            raise RunDirError(f"{where} lacks {name!r}: not a checkpoint of this version")
    for key in ("step_size_design", "step_size_failure"):
        if key in values:
            value = np.asarray(values[key])
            if value.shape != () or value.dtype.kind not in "iuf" or not (math.isfinite(float(value)) and float(value) > 0):
                raise RunDirError(f"{prefix}{key} must be a positive finite number, not {values[key]!r}")
            values[key] = np.asarray(value, np.float32)
    if "best_index" in values:
        best, n_x = np.asarray(values["best_index"]), sizes["n_designs"]
        if best.shape != () or best.dtype.kind not in "iu" or not (n_x is None or 0 <= int(best) < n_x):
            raise RunDirError(f"{prefix}best_index must be a design's index (0..{n_x}), not {values['best_index']!r}")
        values["best_index"] = np.asarray(best, np.int32)
    for key, shape in (("kept_score", (2,)), ("kept_round", ()), ("scales", (2,))):
        if key in values and (np.shape(values[key]) != shape or np.asarray(values[key]).dtype.kind not in "iuf"):
            raise RunDirError(f"{prefix}{key} must be {'a number' if not shape else f'{shape[0]} numbers'}, not {values[key]!r}")
    if "scales" in values:
        scales = np.asarray(values["scales"], dtype=np.float64)
        if not (np.all(np.isfinite(scales)) and np.all(scales > 0)):
            raise RunDirError(f"{prefix}scales must be positive finite numbers, not {values['scales']!r}")
        values["scales"] = np.asarray(scales, np.float32)
    for key, dtype in (("kept_score", np.float32), ("kept_round", np.int32)):
        if key in values:
            values[key] = np.asarray(values[key], dtype)
    return values


def check_identity(
    arrays: Mapping[str, np.ndarray], identity: str, where: Path, same_run: Callable[[Mapping[str, Any]], bool] | None = None
) -> None:
    """Refuse a checkpoint that another run wrote: its stored ``run_identity`` (canonical JSON of
    the scenario, seed, configuration and parameters) must be ``identity``, or be accepted by
    ``same_run`` (given the parsed stored identity)."""
    restart = f"remove {where} and {where.with_name('rounds.jsonl').name} to restart the run from round 0, or choose another --out"
    stored = arrays.get("run_identity")
    if stored is None or stored.shape != () or stored.dtype.kind != "U":
        raise RunDirError(f"{where} does not say which run it belongs to (a checkpoint of an older version?): {restart}")
    stored = str(stored)
    if stored == identity:
        return
    try:
        parsed = json.loads(stored)
        was, now = flat_tree(parsed), flat_tree(json.loads(identity))
    except (ValueError, TypeError, AttributeError):
        raise RunDirError(f"{where}: its run identity is not readable (damaged?): {restart}") from None
    if same_run is not None and same_run(parsed):
        return
    diff = [k for k in sorted(set(was) | set(now)) if json.dumps(was.get(k, "(absent)")) != json.dumps(now.get(k, "(absent)"))]
    shown = "; ".join(f"{k}={_show(was.get(k, '(absent)'))}, not {_show(now.get(k, '(absent)'))}" for k in diff[:3])
    raise RunDirError(f"{where} belongs to another run (it was written with {shown or 'other settings'}): {restart}")


def flat_tree(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested JSON object as ``{dotted name: leaf}``."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, Mapping):
            out.update(flat_tree(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _show(value: Any) -> str:
    return json.dumps(value) if not isinstance(value, str) else repr(value)
