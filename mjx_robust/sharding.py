"""Spreading populations and stress-test samples over JAX devices and processes.

One mesh axis, ``"chains"``, splits the leading (chain or sample) axis of every
population across devices; everything else (the other population as seen by a
chain, the test set, the best design) is replicated. XLA's partitioner then runs
each device's chains locally and all-gathers the other population for the
cross-evaluation of every design against every failure. No scheduler of ours:
just ``NamedSharding`` and ``jax.jit``.

Random keys do not depend on the layout: a round's key is split into one key per
chain (``jax.random.split(key, n)``) and a stress sample's key is
``fold_in(key, index)``, so N devices draw exactly the numbers one device draws;
results agree up to the order of floating-point reductions across devices.

Several processes (one per host or per GPU) join through
:func:`initialize_distributed` (``jax.distributed.initialize``); the mesh then
spans every process's devices, each process holds its own shards, and only
process 0 writes the run folder (:func:`is_writer`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mjx_robust.errors import ConfigError

__all__ = [
    "AXIS",
    "resolve_device_count",
    "make_mesh",
    "chain_sharding",
    "replicated",
    "put_population",
    "put_replicated",
    "to_host",
    "is_writer",
    "barrier",
    "initialize_distributed",
]

AXIS = "chains"


def _parse(spec: str | int) -> int | None:
    if isinstance(spec, int):
        return spec
    text = str(spec).strip().lower()
    if text == "all":
        return None
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"devices must be 'all' or a positive integer; got {spec!r}") from None
    if value < 1:
        raise ConfigError(f"devices must be 'all' or a positive integer; got {spec!r}")
    return value


def resolve_device_count(spec: str | int, sizes: Sequence[int]) -> int:
    """How many devices to split populations of ``sizes`` over.

    ``"all"`` takes the largest count, up to every device, that divides every size
    (so the paper's populations of 10 run on 2 or 5 of 8 devices rather than fail);
    an explicit ``N`` must divide every size, else a :class:`ConfigError` says so.
    """
    available = jax.device_count()
    wanted = _parse(spec)
    if wanted is None:
        for count in range(available, 0, -1):
            if all(size % count == 0 for size in sizes):
                return count
        return 1
    if wanted > available:
        raise ConfigError(f"devices={wanted} but only {available} JAX device(s) are visible")
    bad = [size for size in sizes if size % wanted]
    if bad:
        fits = [c for c in range(available, 0, -1) if all(s % c == 0 for s in sizes)]
        raise ConfigError(
            f"population size(s) {bad} not divisible by devices={wanted}; use a multiple of {wanted} chains or devices in {fits[:4]}"
        )
    return wanted


def make_mesh(count: int) -> Mesh | None:
    """A 1-D mesh over the first ``count`` devices (``None`` for one device)."""
    if count <= 1:
        return None
    devices = np.asarray(jax.devices()[:count])
    return Mesh(devices, (AXIS,))


def chain_sharding(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P(AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def _put(tree: Any, sharding: NamedSharding) -> Any:
    def put(leaf):
        host = np.asarray(leaf)
        if jax.process_count() == 1:
            return jax.device_put(host, sharding)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree.map(put, tree)


def put_population(tree: Any, mesh: Mesh | None) -> Any:
    """Place a population (leading axis = chains) split over the mesh."""
    if mesh is None:
        return tree
    return _put(jax.tree.map(lambda leaf: np.asarray(jax.device_get(leaf)) if _addressable(leaf) else leaf, tree), chain_sharding(mesh))


def put_replicated(tree: Any, mesh: Mesh | None) -> Any:
    if mesh is None:
        return tree
    return _put(jax.tree.map(lambda leaf: np.asarray(jax.device_get(leaf)), tree), replicated(mesh))


def _addressable(leaf) -> bool:
    return not isinstance(leaf, jax.Array) or leaf.is_fully_addressable


def to_host(tree: Any) -> Any:
    """NumPy copies of (possibly multi-process, sharded) arrays, on every process."""

    def get(leaf):
        if isinstance(leaf, jax.Array) and not leaf.is_fully_addressable:
            if leaf.is_fully_replicated:
                return np.asarray(leaf.addressable_data(0))
            return np.asarray(multihost_utils.process_allgather(leaf, tiled=True))
        return np.asarray(jax.device_get(leaf))

    return jax.tree.map(get, tree)


def barrier(name: str) -> None:
    """Wait until every process reaches this point (no-op with one process)."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def is_writer() -> bool:
    """Only process 0 writes files."""
    return jax.process_index() == 0


def initialize_distributed(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None) -> None:
    """Join a multi-process JAX run (``jax.distributed.initialize``).

    Arguments default to the environment variables ``MJX_ROBUST_COORDINATOR``
    (host:port of process 0), ``MJX_ROBUST_NUM_PROCESSES`` and
    ``MJX_ROBUST_PROCESS_ID``; on clusters JAX also detects SLURM / Open MPI / TPU
    settings by itself when all three are omitted. On CPU, cross-process collectives
    use gloo.
    """
    coordinator = coordinator or os.environ.get("MJX_ROBUST_COORDINATOR")
    if num_processes is None and "MJX_ROBUST_NUM_PROCESSES" in os.environ:
        num_processes = int(os.environ["MJX_ROBUST_NUM_PROCESSES"])
    if process_id is None and "MJX_ROBUST_PROCESS_ID" in os.environ:
        process_id = int(os.environ["MJX_ROBUST_PROCESS_ID"])
    if os.environ.get("JAX_PLATFORMS", "").startswith("cpu") or jax.config.jax_platforms == "cpu":
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
