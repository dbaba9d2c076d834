"""The toy's drawing: the design and its predicted failures, before and after repair (2-D)."""

from __future__ import annotations

import numpy as np

from mjx_robust.recording import cost_colors

__all__ = ["record"]


def record(scenario, artifacts) -> None:
    """Points in the plane of the first two coordinates, failures coloured by cost."""
    import rerun as rr

    cost = scenario.problem.value
    for stage, design, failures in (
        ("before", artifacts.initial_design, artifacts.before_failures),
        ("after", artifacts.design, artifacts.failures),
    ):
        x = np.asarray(design, dtype=np.float32)
        ys = np.asarray(failures, dtype=np.float32)
        costs = np.array([float(cost(x, y)) for y in ys])
        rr.log(f"{stage}/design", rr.Points2D(x[None, :2], radii=0.08, colors=[[30, 120, 255]]), static=True)
        rr.log(
            f"{stage}/failures",
            rr.Points2D(ys[:, :2], radii=0.05, colors=cost_colors(costs), labels=[f"J = {c:.3f}" for c in costs]),
            static=True,
        )
