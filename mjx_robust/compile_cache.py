"""JAX's persistent compilation cache for mjx_robust's commands.

A program compiled once is written to a folder and read back by any later process that compiles
the same program with the same shapes, flags and versions: a resumed run, the ``stress-test`` or
``validate`` after a ``run``, or the next seed of a matrix compile in seconds instead of minutes.

The command line turns it on by default (folder: ``$MJX_ROBUST_CACHE_DIR``, else
``~/.cache/mjx-robust/xla``); ``--cache-dir DIR`` chooses the folder and ``--no-cache`` (or
``MJX_ROBUST_CACHE_DIR=off``) turns it off. The library leaves JAX's configuration alone unless
:func:`enable` is called. Programs that call back into Python (``jax.pure_callback``: the push
scene's episode as a host call on CPU) are never cached by JAX; the functions they call are.

Entries are only written for programs whose compilation took at least
:data:`MIN_COMPILE_S` seconds, so the folder holds the expensive programs only. JAX does not
bound the folder's size: delete it whenever you like, nothing else is kept there.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from mjx_robust.errors import ConfigError

__all__ = ["enable", "disable", "status", "default_dir", "ENV", "MIN_COMPILE_S"]

ENV = "MJX_ROBUST_CACHE_DIR"
OFF = ("off", "none", "0", "false", "no")
MIN_COMPILE_S = 1.0  # programs that compile faster than this are not written

_state: dict[str, Any] = {"enabled": False, "dir": None}


def default_dir() -> Path | None:
    """``$MJX_ROBUST_CACHE_DIR`` (None when it says off), else ``~/.cache/mjx-robust/xla``."""
    env = os.environ.get(ENV, "").strip()
    if env.lower() in OFF:
        return None
    if env:
        return Path(env).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME", "") or Path.home() / ".cache") / "mjx-robust" / "xla"


def enable(path: str | os.PathLike | None = None, *, min_compile_s: float = MIN_COMPILE_S) -> Path | None:
    """Use the persistent compilation cache in ``path`` (default :func:`default_dir`); returns the
    folder, or None where the environment turns the cache off. Call it before the first compile:
    JAX decides once per process whether the cache is used (it is reset here for that)."""
    folder = Path(path).expanduser() if path is not None else default_dir()
    if folder is None:
        disable()
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            f"compilation cache: cannot create {folder}: {exc.strerror or exc} (choose another --cache-dir, or --no-cache)"
        ) from exc
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(f"compilation cache: {folder} is not writable (choose another --cache-dir, or --no-cache)")
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    _reset()
    _state.update(enabled=True, dir=str(folder))
    return folder


def disable() -> None:
    """Turn the persistent cache off for the rest of the process."""
    import jax

    jax.config.update("jax_compilation_cache_dir", None)
    _reset()
    _state.update(enabled=False, dir=None)


def status() -> dict[str, Any]:
    """``{"enabled": bool, "dir": str | None}`` (what ``summary.json`` records)."""
    import jax

    folder = jax.config.jax_compilation_cache_dir
    return {"enabled": bool(folder), "dir": str(folder) if folder else None}


def _reset() -> None:
    try:
        from jax._src import compilation_cache
    except ImportError:  # a JAX without it: the setting alone applies
        return
    getattr(compilation_cache, "reset_cache", lambda: None)()
