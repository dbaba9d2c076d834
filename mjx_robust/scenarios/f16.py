"""``f16-gcas``: repair a neural residual on the F-16 ground-collision avoidance autopilot.

The paper's appendix "F16 GCAS Problem Definition": the benchmark's F-16
(Morelli aerodynamics, engine, LQR low-level controller; 16 states) under the
reference GCAS autopilot plus a neural residual that acts below a learned
altitude threshold (:mod:`mjx_robust.f16`). The exogenous parameters are the
initial altitude, roll, pitch, roll rate and pitch rate,

    h ~ N(1500, 200) ft, phi ~ N(0, pi/8), theta ~ N(-pi/5, pi/8), p ~ N(0, pi/8), q ~ N(0, pi/8)

(independent; the prior is a Normal on the 5-vector, so each coordinate has its
own random draw), the others from trim. 15 s at dt = 0.01 s (forward Euler, as
the reference code; RK4 on request), stopped at ground
contact or on leaving the model's envelope. ``J >= 15`` is a failure; every
crash has ``J >= 20`` (see :mod:`mjx_robust.f16.sim`).

Option ``whiten_failures``: with it, ``y`` is the standardised 5-vector
``z ~ N(0, I)`` and the initial condition is ``loc + scale * z``; the paper's
step size ``tau_y = 1e-4`` then moves every coordinate by the same fraction of
its prior width (in physical units it moves the altitude by ~0.01 ft a step).
Off by default (the paper's parametrisation).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import priors
from mjx_robust.errors import ConfigError
from mjx_robust.f16 import control
from mjx_robust.f16 import policy as policy_mod
from mjx_robust.f16 import sim as sim_mod
from mjx_robust.problem import Problem
from mjx_robust.scenarios.base import ScenarioSpec

__all__ = ["SCENARIOS", "make_problem", "settings", "Y_LOC", "Y_SCALE", "initial_conditions", "record"]

#: Prior of y = (h [ft], phi, theta, p, q [rad, rad/s]).
Y_LOC = np.array([1500.0, 0.0, -np.pi / 5, 0.0, 0.0])
Y_SCALE = np.array([200.0, np.pi / 8, np.pi / 8, np.pi / 8, np.pi / 8])

PARAMS: dict[str, Any] = {
    "horizon_s": 15.0,  # s
    "dt": 0.01,  # s, RK4 step and control period
    "integrator": "euler",  # euler (the reference code's) | rk4
    "softmin_temperature_ft": 1.0,  # ft, temperature of the log-sum-exp minimum of the altitude
    "remat": True,  # recompute steps in the backward pass (bounded memory)
    "hidden": 32,  # units in each of the two hidden layers
    "prior_box": 1.0,  # every design parameter ~ U(-B, B) (see mjx_robust.f16.policy for the defaults' reasons)
    "weight_gain": 4.0,  # hidden layers: real weight = parameter * gain / sqrt(fan_in)
    "output_gain": 0.5,  # the same for the output layer (small: a prior residual is a small correction)
    "wall_sharpness": 4.0,  # steepness of the prior box's walls, in 1 / box width
    "threshold_low_ft": 500.0,  # range of the residual's altitude threshold (held there outside the box)
    "threshold_high_ft": 2000.0,
    "switch_width_ft": 50.0,  # width of the sigmoid gate on the threshold
    "scale_nz": 3.0,  # g: full-scale residual Nz command
    "scale_ps": 1.0,  # rad/s
    "scale_ny_r": 0.5,
    "scale_throttle": 0.5,
    "flight_deck_ft": 1000.0,  # GCAS activation altitude
    "nz_pull": 5.0,  # g, GCAS pull-up command
    "whiten_failures": False,  # y = standardised initial condition (see module docstring)
    "failure_level": 15.0,
}


def settings(params: Mapping[str, Any]):
    """(SimConfig, PolicyConfig, GcasConfig) from scenario parameters."""
    sim = sim_mod.SimConfig(
        horizon_s=float(params["horizon_s"]),
        dt=float(params["dt"]),
        integrator=str(params["integrator"]),
        softmin_temperature_ft=float(params["softmin_temperature_ft"]),
        remat=bool(params["remat"]),
    )
    sim.check()
    pol = policy_mod.PolicyConfig(
        hidden=int(params["hidden"]),
        prior_box=float(params["prior_box"]),
        weight_gain=float(params["weight_gain"]),
        output_gain=float(params["output_gain"]),
        wall_sharpness=float(params["wall_sharpness"]),
        threshold_low_ft=float(params["threshold_low_ft"]),
        threshold_high_ft=float(params["threshold_high_ft"]),
        switch_width_ft=float(params["switch_width_ft"]),
        scale_nz=float(params["scale_nz"]),
        scale_ps=float(params["scale_ps"]),
        scale_ny_r=float(params["scale_ny_r"]),
        scale_throttle=float(params["scale_throttle"]),
    )
    pol.check()
    if not params["flight_deck_ft"] >= 0:
        raise ConfigError(f"f16-gcas: flight_deck_ft must be >= 0; got {params['flight_deck_ft']}")
    gcas = control.GcasConfig(flight_deck_ft=float(params["flight_deck_ft"]), nz_pull=float(params["nz_pull"]))
    return sim, pol, gcas


def initial_conditions(y, params: Mapping[str, Any]):
    """Physical (h, phi, theta, p, q) of exogenous sample(s) ``y`` (undoes whitening)."""
    if params.get("whiten_failures", False):
        return jnp.asarray(Y_LOC, jnp.float32) + jnp.asarray(Y_SCALE, jnp.float32) * y
    return y


def make_problem(params: Mapping[str, Any]) -> Problem:
    sim, pol, gcas = settings(params)
    whiten = bool(params["whiten_failures"])
    if whiten:
        failure_prior = priors.Normal(0.0, 1.0, shape=(5,))
    else:
        failure_prior = priors.Normal(Y_LOC, Y_SCALE)

    def cost(x, y):
        return sim_mod.flight_cost(x, initial_conditions(y, params), sim, pol, gcas)

    return Problem(
        cost=cost,
        design_prior=policy_mod.design_prior(pol),
        failure_prior=failure_prior,
        failure_level=float(params["failure_level"]),
        name="f16-gcas",
    )


# --- recording --------------------------------------------------------------------------
def _flights(scenario, design, ys):
    sim, pol, gcas = settings(scenario.params)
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

    from mjx_robust.recording import cost_colors

    sim, pol, _ = settings(scenario.params)
    level = scenario.problem.failure_level
    rr.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for phase, design, ys in (
        ("before", artifacts.initial_design, artifacts.initial_failures),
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


SCENARIOS = [
    ScenarioSpec(
        name="f16-gcas",
        description="F-16 ground collision avoidance: GCAS + gated neural residual (~1.7k params) vs initial (h, phi, theta, p, q); J >= 15 = crash",
        params=PARAMS,
        run={
            "rounds": 100,
            "substeps": 5,
            "n_designs": 10,
            "n_failures": 10,
            "step_size_design": 1e-2,
            "step_size_failure": 1e-4,
            "quench_rounds": 0,
            "tempering": 10.0,
        },
        make_problem=make_problem,
        record=record,
        smoke={
            "horizon_s": 1.0,
            "rounds": 3,
            "substeps": 2,
            "n_designs": 2,
            "n_failures": 2,
            "test_samples": 8,
            "stress_samples": 64,
            "stress_batch": 64,
            "before_rounds": 1,
        },
    )
]
