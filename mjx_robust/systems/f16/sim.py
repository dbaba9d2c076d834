"""Closed-loop GCAS simulation and the paper's cost.

One flight: the exogenous parameters ``y = (h, phi, theta, p, q)`` set the
initial altitude, roll, pitch and roll and pitch rates; every other state is
the trimmed level flight :data:`~mjx_robust.systems.f16.control.TRIM_STATE`. The
outer loop (GCAS + gated neural residual) runs at ``1/dt`` with a zero-order
hold; the 16-state closed loop (plant + LQR low-level controller) is
integrated at step ``dt`` with forward Euler by default — what the paper's
reference code does — or classical fourth-order Runge-Kutta
(``integrator="rk4"``). At dt = 0.01 s the two agree closely: on 1000 prior
initial conditions under the GCAS alone the median |J_euler - J_rk4| was
2e-5 and 2 of 1000 flights changed side of the failure level (both within a
hair of it); RK4 costs about 3x (forward) to 5x (gradient) as much.

The flight stops — the state freezes for the rest of the horizon — the first
time the aircraft reaches the ground (``h <= 0``), leaves the envelope in which
the aerodynamic model is valid (``-10 deg <= alpha <= 45 deg``,
``|beta| <= 30 deg``) or its state stops being finite. A ``done`` flag is
carried in the scan; once it is set, the step is evaluated on a safe
placeholder state (the trim state) and its result discarded with ``jnp.where``,
so the untaken branch never produces NaN or inf and gradients stay finite.

Cost (paper, appendix "F16 GCAS"): with ``h_t``, ``phi_t``, ... the states after
each of the ``T`` steps,

    J = ELU(200 - softmin_t h_t) / 10 + (1/T) sum_t [(phi/pi)^2 + (theta/pi)^2 + (alpha/pi)^2 + (beta/pi)^2]

where ``softmin_t h_t = -s log sum_t exp(-h_t / s)`` (temperature ``s`` in ft) and
roll and pitch are taken in (-pi, pi] (attitude is periodic; unwrapped, a flight
that passes through the Euler-angle singularity at theta = -90 deg — about 1 in
1000 prior samples starts beyond it — spins phi up to thousands of radians and
J to ~1e4-1e8, all of them crashes anyway).
Since the softmin is never above the true minimum and the second term is >= 0,
a flight that reaches the ground (min h <= 0) has ``J >= ELU(200)/10 = 20``:
**crash implies J >= 15**, the failure level. Conversely J >= 15 needs a
softmin altitude below about 50 ft (or, when crashing is excluded, angles far
beyond the envelope), so failure means "crashed or came within ~50 ft of the
ground".
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ConfigError
from mjx_robust.systems.f16.control import (
    GCAS_STANDBY,
    IDX,
    TRIM_STATE,
    GcasConfig,
    closed_loop_derivatives,
    gcas_next_mode,
    gcas_reference,
)
from mjx_robust.systems.f16.policy import PolicyConfig, gate, residual_reference

__all__ = [
    "SimConfig",
    "Flight",
    "EXOGENOUS",
    "initial_state",
    "rk4_step",
    "euler_step",
    "out_of_envelope",
    "simulate",
    "cost_from_flight",
    "wrap_angle",
    "flight_cost",
]

#: Names of the exogenous parameters, in order.
EXOGENOUS = ("h", "phi", "theta", "p", "q")
# x0 = trim * (1 - mask) + placement @ y: the exogenous coordinates put in place without a gather
_EXO_PLACEMENT = np.zeros((16, len(EXOGENOUS)))
_EXO_PLACEMENT[[IDX[n] for n in EXOGENOUS], np.arange(len(EXOGENOUS))] = 1.0
_TRIM_ELSEWHERE = TRIM_STATE * (1.0 - _EXO_PLACEMENT.sum(axis=1))

ALPHA_MIN, ALPHA_MAX, BETA_MAX = np.deg2rad(-10.0), np.deg2rad(45.0), np.deg2rad(30.0)


class SimConfig(NamedTuple):
    horizon_s: float = 15.0
    dt: float = 0.01
    softmin_temperature_ft: float = 1.0
    integrator: str = "euler"  # euler (forward Euler, as the paper's reference code) | rk4 (classical Runge-Kutta)
    remat: bool = True  # recompute each step in the backward pass (memory O(T * 16) instead of O(T * model))
    unroll: int = 1  # steps per iteration of the compiled loop (jax.lax.scan's unroll): fewer, larger loop bodies

    @property
    def steps(self) -> int:
        return int(round(self.horizon_s / self.dt))

    def check(self) -> None:
        if not (self.dt > 0 and self.horizon_s > 0):
            raise ConfigError(f"f16: horizon_s and dt must be > 0; got horizon_s={self.horizon_s}, dt={self.dt}")
        if self.steps < 1:
            raise ConfigError(f"f16: horizon_s / dt must give at least one step; got {self.horizon_s} / {self.dt}")
        if self.integrator not in INTEGRATORS:
            raise ConfigError(f"f16: integrator must be one of {', '.join(INTEGRATORS)}; got {self.integrator!r}")
        if not self.softmin_temperature_ft > 0:
            raise ConfigError(f"f16: softmin_temperature_ft must be > 0; got {self.softmin_temperature_ft}")
        if not (isinstance(self.unroll, int) and 1 <= self.unroll <= self.steps):
            raise ConfigError(f"f16: unroll must be an integer in [1, steps={self.steps}]; got {self.unroll!r}")


class Flight(NamedTuple):
    """A simulated flight; arrays have a leading time axis of ``T`` (the states after each step)."""

    states: jax.Array  # (T, 16)
    done: jax.Array  # (T,) bool: stopped at or before this step
    crashed: jax.Array  # (T,) bool: reached the ground at or before this step
    mode: jax.Array  # (T,) int: GCAS mode used for the step
    u_ref: jax.Array  # (T, 4) outer-loop reference applied during the step
    gate: jax.Array  # (T,) residual gate during the step


def initial_state(y):
    """The 16-state initial condition for ``y = (h, phi, theta, p, q)``: trim elsewhere."""
    y = jnp.asarray(y)
    return jnp.asarray(_TRIM_ELSEWHERE, y.dtype) + jnp.asarray(_EXO_PLACEMENT, y.dtype) @ y


def rk4_step(x, u_ref, dt):
    """One classical Runge-Kutta step of the closed loop with ``u_ref`` held.

    The four stages run as a 4-iteration scan over one copy of the derivative
    (the same arithmetic as writing them out, a quarter of the code to compile).
    """
    offsets = jnp.asarray([0.0, 0.5, 0.5, 1.0], x.dtype) * dt
    weights = jnp.asarray([1.0, 2.0, 2.0, 1.0], x.dtype) * (dt / 6.0)

    def stage(carry, ow):
        k_prev, acc = carry
        offset, weight = ow
        k = closed_loop_derivatives(x + offset * k_prev, u_ref).xdot
        return (k, acc + weight * k), None

    (_, increment), _ = jax.lax.scan(stage, (jnp.zeros_like(x), jnp.zeros_like(x)), (offsets, weights))
    return x + increment


def euler_step(x, u_ref, dt):
    """One forward-Euler step of the closed loop with ``u_ref`` held."""
    return x + dt * closed_loop_derivatives(x, u_ref).xdot


INTEGRATORS = {"rk4": rk4_step, "euler": euler_step}


def out_of_envelope(x):
    alpha, beta = x[IDX["alpha"]], x[IDX["beta"]]
    return (alpha < ALPHA_MIN) | (alpha > ALPHA_MAX) | (jnp.abs(beta) > BETA_MAX)


def simulate(
    design: Mapping[str, Any] | None,
    x0,
    sim: SimConfig = SimConfig(),
    policy: PolicyConfig = PolicyConfig(),
    gcas: GcasConfig = GcasConfig(),
) -> Flight:
    """Fly from ``x0`` for ``sim.steps`` steps under the GCAS plus ``design``'s residual
    (``design=None``: the reference GCAS alone)."""
    x0 = jnp.asarray(x0)
    dtype = x0.dtype
    safe = jnp.asarray(TRIM_STATE, dtype)
    dt = sim.dt
    integrate = INTEGRATORS[sim.integrator]

    def step(carry, _):
        x, done, crashed, mode, pull_start, t = carry
        mode, pull_start = gcas_next_mode(mode, pull_start, t, x, gcas)
        u_ref = gcas_reference(mode, x, gcas)
        if design is not None:
            x_ctrl = jnp.where(done, safe, x)
            u_ref = u_ref + residual_reference(design, x_ctrl, mode, policy)
            g = gate(design, x_ctrl[IDX["h"]], policy)
        else:
            g = jnp.zeros((), dtype)
        x_in = jnp.where(done, safe, x)
        u_in = jnp.where(done, jnp.zeros_like(u_ref), u_ref)
        x_new = integrate(x_in, u_in, dt)
        finite = jnp.all(jnp.isfinite(x_new))
        keep = done | ~finite
        x_next = jnp.where(keep, x, x_new)
        hit_ground = x_next[IDX["h"]] <= 0.0
        crashed_next = crashed | (~done & hit_ground)
        done_next = done | ~finite | hit_ground | out_of_envelope(x_next)
        out = (x_next, done_next, crashed_next, mode, u_ref, g)
        return (x_next, done_next, crashed_next, mode, pull_start, t + dt), out

    if sim.remat:
        step = jax.checkpoint(step)

    false = jnp.zeros((), bool)
    carry0 = (x0, false, false, jnp.asarray(GCAS_STANDBY, jnp.int32), jnp.zeros((), dtype), jnp.zeros((), dtype))
    _, (states, done, crashed, mode, u_ref, g) = jax.lax.scan(step, carry0, None, length=sim.steps, unroll=sim.unroll)
    return Flight(states, done, crashed, mode, u_ref, g)


def wrap_angle(angle):
    """``angle`` taken to (-pi, pi] (gradient 1 almost everywhere)."""
    return angle - 2 * np.pi * jnp.round(angle / (2 * np.pi))


def cost_from_flight(states, sim: SimConfig = SimConfig()):
    """The paper's cost of a flight's states (T, 16); see the module docstring."""
    s = sim.softmin_temperature_ft
    h = states[:, IDX["h"]]
    soft_min_h = -s * jax.nn.logsumexp(-h / s)
    assert (IDX["alpha"], IDX["beta"], IDX["phi"], IDX["theta"]) == (1, 2, 3, 4)
    # alpha and beta are bounded by the envelope; roll and pitch are taken in (-pi, pi]
    angles = jnp.concatenate([states[:, 1:3], wrap_angle(states[:, 3:5])], axis=-1) / np.pi
    return jax.nn.elu(200.0 - soft_min_h) / 10.0 + jnp.mean(jnp.sum(angles**2, axis=-1))


def flight_cost(
    design: Mapping[str, Any] | None,
    y,
    sim: SimConfig = SimConfig(),
    policy: PolicyConfig = PolicyConfig(),
    gcas: GcasConfig = GcasConfig(),
):
    """J(S(x, y)) for one design and one initial condition ``y = (h, phi, theta, p, q)``."""
    return flight_cost_and_outputs(design, y, sim, policy, gcas)[0]


def flight_cost_and_outputs(
    design: Mapping[str, Any] | None,
    y,
    sim: SimConfig = SimConfig(),
    policy: PolicyConfig = PolicyConfig(),
    gcas: GcasConfig = GcasConfig(),
):
    """``(J, {"crashed": bool, "min_h": ft})``: the cost, whether the flight reached the ground, its lowest altitude."""
    flight = simulate(design, initial_state(y), sim, policy, gcas)
    outputs = {"crashed": flight.crashed[-1], "min_h": jax.lax.stop_gradient(jnp.min(flight.states[:, IDX["h"]]))}
    return cost_from_flight(flight.states, sim), outputs
