"""Fixed 2-D bus positions for drawing a network: a seeded spring layout computed once.

Fruchterman-Reingold forces (attraction ``d^2 / k`` along lines, repulsion
``k^2 / d`` between all buses) with a cooling step, started from a circle jittered
by a fixed seed, so the same network always gets the same picture. Positions are
scaled into ``[0, 1]^2``.
"""

from __future__ import annotations

import numpy as np

from mjx_robust.systems.grid.case import Network

__all__ = ["spring_layout"]


def spring_layout(net: Network, iterations: int = 300, seed: int = 0) -> np.ndarray:
    """``(n_bus, 2)`` positions in ``[0, 1]^2`` (deterministic for a given network and seed)."""
    n = net.n_bus
    rng = np.random.default_rng(seed)
    angle = 2 * np.pi * np.arange(n) / n
    pos = np.stack([np.cos(angle), np.sin(angle)], axis=1) + 0.05 * rng.standard_normal((n, 2))
    edges = np.unique(np.sort(np.stack([net.line_from, net.line_to], axis=1), axis=1), axis=0)
    k = np.sqrt(4.0 / n)
    step = 0.1
    for _ in range(iterations):
        delta = pos[:, None, :] - pos[None, :, :]
        dist = np.maximum(np.linalg.norm(delta, axis=-1), 1e-3)
        np.fill_diagonal(dist, np.inf)
        force = np.sum(delta / dist[..., None] * (k * k / dist)[..., None], axis=1)
        d = pos[edges[:, 0]] - pos[edges[:, 1]]
        length = np.maximum(np.linalg.norm(d, axis=1), 1e-3)
        pull = d / length[:, None] * (length * length / k)[:, None]
        np.add.at(force, edges[:, 0], -pull)
        np.add.at(force, edges[:, 1], pull)
        norm = np.maximum(np.linalg.norm(force, axis=1), 1e-9)
        pos = pos + force / norm[:, None] * np.minimum(norm, step)[:, None]
        step *= 0.985
    pos = pos - pos.min(axis=0)
    return pos / max(float(pos.max()), 1e-9)
