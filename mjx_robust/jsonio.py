"""The project's one JSON converter: numpy / JAX values, ``inf`` and ``nan`` to plain JSON.

Every JSON file the project writes (the run folder's ``run.json``, ``summary.json``,
``stress.json``, ``estimate.json``, ...) goes through :func:`to_json`, so a value reads back
the same way whichever file holds it. The rule for non-finite floats is the run-folder
store's: ``inf``, ``-inf`` and ``nan`` are written as ``null`` (strict JSON, which has no
non-finite numbers; every reader takes ``null`` for "a non-finite number"). ``estimate.json``
files written before this rule hold the strings ``"inf"`` / ``"-inf"`` there; nothing reads
those fields as numbers, so they still load. Where ``nan``, ``inf`` and ``-inf`` must be told
apart (a checkpoint's identity), the writer encodes them itself.

A leaf module: it imports nothing of mjx_robust (and JAX only if a JAX array is given).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["to_json"]


def to_json(value: Any) -> Any:
    """``value`` as plain JSON data: mappings (keys as strings), lists for tuples and arrays,
    Python ints / floats / bools for numpy and JAX scalars, ``None`` for a non-finite float."""
    if isinstance(value, Mapping):
        return {str(k): to_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_json(value.tolist())
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if type(value).__module__.startswith("jax"):  # a jax.Array: imported lazily, JAX is not needed otherwise
        import jax

        if isinstance(value, jax.Array):
            return to_json(np.asarray(value))
    return value
