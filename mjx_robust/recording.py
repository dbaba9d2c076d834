"""Rerun recordings of runs: helpers shared by the scenarios' recorders.

A recording is written to a file with no viewer (``rr.save``); open it with
``rerun failures.rrd``. The run's history is always logged as time series under
``curves/...`` on the ``round`` timeline; a scenario's recorder adds its own
drawing of the failure modes, typically under ``before/...`` and ``after/...``.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mjx_robust.errors import RunDirError
from mjx_robust.runfolder import atomic_write_bytes, check_output_path

__all__ = ["recording", "log_history", "cost_colors", "entity_paths", "CURVES"]

#: History entries logged as curves.
CURVES = (
    "test_cost_mean",
    "test_cost_max",
    "predicted_cost_mean",
    "predicted_cost_max",
    "test_failure_rate",
    "predicted_failure_rate",
    "design_accept",
    "failure_accept",
)


@contextlib.contextmanager
def recording(path: str | os.PathLike, application_id: str = "mjx_robust") -> Iterator[Any]:
    """Open a rerun recording for ``path``; on exit it is written atomically.

    The recording is streamed into memory (rerun's binary stream), not through rerun's file
    writer, which only logs its errors (a full disk or a file-size limit gave a torn file, or
    a hang): the bytes are checked (not empty) and written with
    :func:`mjx_robust.runfolder.atomic_write_bytes`, so a failed write is a RunDirError and
    the previous file at ``path`` stays as it was.
    """
    import rerun as rr

    path = Path(path)
    check_output_path(path)  # a device or FIFO in its place is refused before the drawing
    rec = rr.RecordingStream(application_id)
    stream = rec.binary_stream()
    with rec:
        yield rec
    rec.flush()
    data = stream.read(flush=True)
    rec.disconnect()
    if not data:
        raise RunDirError(f"cannot write {path}: rerun produced an empty recording")
    atomic_write_bytes(path, bytes(data))


def log_history(history: Mapping[str, Any]) -> None:
    """Log the per-round curves on the ``round`` timeline."""
    import rerun as rr

    rounds = np.asarray(history.get("round", []), dtype=np.int64)
    for name in CURVES:
        values = np.asarray(history.get(name, []), dtype=np.float64)
        if values.size == 0 or not np.isfinite(values).any():
            continue
        rr.send_columns(
            f"curves/{name}",
            indexes=[rr.TimeColumn("round", sequence=rounds[: values.size])],
            columns=rr.Scalars.columns(scalars=values),
        )


def cost_colors(costs: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """RGB colours (uint8, N x 3) from blue (low cost) to red (high cost)."""
    costs = np.asarray(costs, dtype=np.float64)
    finite = np.isfinite(costs)
    lo = float(np.min(costs[finite])) if lo is None and finite.any() else (lo or 0.0)
    hi = float(np.max(costs[finite])) if hi is None and finite.any() else (hi or 1.0)
    t = np.clip((np.where(finite, costs, hi) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    red = (40 + 215 * t).astype(np.uint8)
    blue = (255 - 215 * t).astype(np.uint8)
    green = (60 * (1 - np.abs(2 * t - 1))).astype(np.uint8)
    return np.stack([red, green, blue], axis=-1)


def entity_paths(path: str | os.PathLike) -> list[str]:
    """The entity paths stored in a recording file, read back with rerun's own reader."""
    from rerun.chunk import RrdReader

    return list(RrdReader(str(path)).store().schema().entity_paths())
