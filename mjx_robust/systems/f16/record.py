"""The F-16's rerun drawing: 3-D flight paths over the ground and altitude over time."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.recording import cost_colors
from mjx_robust.systems.f16 import control
from mjx_robust.systems.f16 import policy as policy_mod
from mjx_robust.systems.f16 import sim as sim_mod
from mjx_robust.systems.f16.setup import initial_conditions

__all__ = ["record"]


def _flights(scenario, design, ys):
    p = scenario.params
    sim, pol, gcas = p.sim, p.policy, p.gcas
    ys = jnp.atleast_2d(jnp.asarray(ys))
    x0 = jax.vmap(sim_mod.initial_state)(initial_conditions(ys, scenario.params))
    fly = jax.jit(jax.vmap(lambda s: sim_mod.simulate(design, s, sim, pol, gcas)))
    flights = fly(x0)
    costs = jax.jit(jax.vmap(lambda st: sim_mod.cost_from_flight(st, sim)))(flights.states)
    states = np.concatenate([np.asarray(x0)[:, None], np.asarray(flights.states)], axis=1)
    return states, np.asarray(flights.crashed[:, -1]), np.asarray(flights.done[:, -1]), np.asarray(costs)


def record(scenario, artifacts) -> None:
    """3-D flight paths over the ground, and altitude over time, before and after repair."""
    import rerun as rr

    sim, pol = scenario.params.sim, scenario.params.policy
    level = scenario.problem.failure_level
    rr.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for phase, design, ys in (
        ("before", artifacts.initial_design, artifacts.before_failures),
        ("after", artifacts.design, artifacts.failures),
    ):
        if ys is None:
            continue
        states, crashed, done, costs = _flights(scenario, design, ys)
        colors = cost_colors(costs, lo=0.0, hi=max(level * 1.5, float(np.nanmax(costs)) if np.isfinite(costs).any() else level))
        # east, north, up (ft)
        paths = states[:, :, [control.IDX["pe"], control.IDX["pn"], control.IDX["h"]]]
        extent = float(np.nanmax(np.abs(paths[:, :, :2]))) if paths.size else 1000.0
        extent = max(extent, 1000.0) * 1.1
        rr.log(
            f"{phase}/ground",
            rr.Boxes3D(centers=[[0.0, extent / 2, -5.0]], half_sizes=[[extent, extent, 5.0]], colors=[[90, 140, 70]], fill_mode="solid"),
            static=True,
        )
        labels = [
            f"J={c:.2f}{' crash' if k else (' stopped (envelope)' if d else '')} h0={s[0, control.IDX['h']]:.0f}ft"
            for c, k, d, s in zip(costs, crashed, done, states)
        ]
        rr.log(f"{phase}/flights", rr.LineStrips3D(list(paths), colors=colors, labels=labels), static=True)
        rr.log(f"{phase}/start", rr.Points3D(paths[:, 0], colors=colors, radii=15.0), static=True)
        rr.log(f"{phase}/end", rr.Points3D(paths[:, -1], colors=colors, radii=15.0), static=True)
        times = np.arange(states.shape[1]) * sim.dt
        for i, h in enumerate(states[:, :, control.IDX["h"]]):
            rr.send_columns(
                f"{phase}/altitude/{i}",
                indexes=[rr.TimeColumn("flight_time", duration=times)],
                columns=rr.Scalars.columns(scalars=h.astype(np.float64)),
            )
        rr.log(
            f"{phase}/summary",
            rr.TextDocument(
                f"{phase} repair: {len(costs)} predicted failures, {int(crashed.sum())} crash, "
                f"costs {', '.join(f'{c:.2f}' for c in costs)}; residual threshold "
                f"{float(policy_mod.threshold_ft(design, pol)):.0f} ft"
            ),
            static=True,
        )
