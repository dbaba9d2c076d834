"""Where the package's data files are, installed or in a checkout."""

from __future__ import annotations

import contextlib
import importlib
import io
import sys
from pathlib import Path

from mjx_robust.errors import MjxRobustError

__all__ = ["models_dir", "model_path", "import_mjx", "LazyModule"]

# mujoco.mjx prints these on import when its optional Warp back end is absent (never used here)
_MJX_IMPORT_NOISE = ("Failed to import warp", "Failed to import mujoco_warp")


class LazyModule:
    """A module imported on first attribute access.

    The push scene's modules name ``mujoco`` at the top but need it only when a scene is
    built, so that reading scenario specs (``mjx-robust list``) never imports MuJoCo.
    """

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr: str):
        return getattr(importlib.import_module(self._name), attr)


def import_mjx():
    """``mujoco.mjx``, imported without its "Failed to import warp" lines on stdout."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            from mujoco import mjx
    finally:
        sys.stdout.write("".join(line for line in buf.getvalue().splitlines(keepends=True) if not line.startswith(_MJX_IMPORT_NOISE)))
    return mjx


def models_dir() -> Path:
    """The folder of the shipped MJCF models (``models/`` in a checkout).

    Installed, the models are the package ``mjx_robust.models``; in a bare checkout
    on ``PYTHONPATH`` (no install) they are the repository's ``models/`` folder.
    """
    try:
        import mjx_robust.models as models
    except ImportError:
        return Path(__file__).resolve().parents[1] / "models"
    return Path(models.__file__).resolve().parent


def model_path(name: str) -> Path:
    path = models_dir() / name
    if not path.exists():
        raise MjxRobustError(f"model file {name!r} not found in {models_dir()}")
    return path
