"""The benchmark's controllers: the LQR low-level (inner-loop) controller and the GCAS autopilot.

**Low-level controller** (Heidlauf et al. 2018). It tracks an outer-loop
reference ``u_ref = (Nz, ps, Ny+r, throttle)`` — normal load factor (g, zero
in 1-g flight), stability-axis roll rate (rad/s), side-force-plus-yaw-rate and
a throttle offset — with LQR gains designed about a 502 ft/s, 1000 ft trim
point, with three tracking integrators. Together with the 13-state plant this
gives the benchmark's 16-state closed loop; its state derivative is
:func:`closed_loop_derivatives`.

**GCAS autopilot** (the benchmark's reference ground-collision avoidance).
A three-mode machine: *standby* (``u_ref = 0``) until the aircraft is below
the flight deck (1000 ft) with its nose below the horizon; then *roll* the
wings level with a PD law on roll (``ps = -4 phi - 2 p``) until
``|phi| < 5 deg`` and ``|p| < 10 deg/s``; then *pull* at 5 g until the path
angle ``theta - alpha`` is positive and at least 2 s have passed, then back to
standby. The mode is discrete state carried by the simulator (a scan carry),
advanced once per control step; the law is a pure function of (mode, state).

Everything here is pure JAX for one aircraft.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from mjx_robust.systems.f16.model import plant_derivatives

__all__ = [
    "FULL_STATES",
    "IDX",
    "TRIM_STATE",
    "TRIM_REFERENCE",
    "low_level_control",
    "closed_loop_derivatives",
    "ClosedLoopOutputs",
    "GcasConfig",
    "GCAS_STANDBY",
    "GCAS_ROLL",
    "GCAS_PULL",
    "gcas_next_mode",
    "gcas_reference",
]

#: The 16 closed-loop states: the plant's 13, then the low-level controller's integrators
#: of the Nz, ps and Ny+r tracking errors.
FULL_STATES = ("vt", "alpha", "beta", "phi", "theta", "psi", "p", "q", "r", "pn", "pe", "h", "pow", "int_nz", "int_ps", "int_nyr")
IDX = {name: i for i, name in enumerate(FULL_STATES)}

#: A trimmed steady level flight (502 ft/s at 3600 ft) of the closed loop, with
#: :data:`TRIM_REFERENCE` as outer-loop command: every derivative but d(pn)/dt = vt is ~0.
TRIM_STATE = np.array(
    [
        5.02087232e02,
        3.17104739e-02,
        3.81559052e-10,
        1.20344518e-08,
        3.17104739e-02,
        0.0,
        -8.98301794e-12,
        1.01512007e-11,
        3.78297644e-10,
        0.0,
        0.0,
        3.60002011e03,
        7.64291231e00,
        2.51838260e-03,
        -1.06352405e-11,
        6.53983409e-10,
    ]
)
TRIM_REFERENCE = np.array([-5.02734948e-04, -6.16608611e-20, -1.10228341e-08, -2.18080950e-02])

# --- LQR low-level controller ("old" gains of the benchmark) --------------------------------
# Longitudinal: elevator from (alpha, q, int_nz). Lateral: aileron, rudder from
# (beta, p, r, int_ps, int_nyr). All about the equilibrium below.
_K_LONG = np.array([[-156.8801506723475, -31.037008068526642, -38.72983346216317]])
_K_LAT = np.array(
    [
        [37.84483, -25.40956, -6.82876, -332.88343, -17.15997],
        [-23.91233, 5.69968, -21.63431, 64.49490, -88.36203],
    ]
)
_LONG_STATES = ("alpha", "q", "int_nz")
_LAT_STATES = ("beta", "p", "r", "int_ps", "int_nyr")
_LONG_IDX = tuple(IDX[n] for n in _LONG_STATES)
_LAT_IDX = tuple(IDX[n] for n in _LAT_STATES)
# equilibrium of the LQR design: 502 ft/s, alpha = theta = 0.0389 rad, 1000 ft, power 9.0567
_X_EQUIL = np.zeros(16)
_X_EQUIL[[IDX["vt"], IDX["alpha"], IDX["theta"], IDX["h"], IDX["pow"]]] = [502.0, 0.0389, 0.0389, 1000.0, 9.0567]
_U_EQUIL = np.array([0.1395, -0.7496, 0.0, 0.0])  # throttle, elevator, aileron, rudder (deg)
_U_MIN = np.array([0.0, -25.0, -21.5, -30.0])
_U_MAX = np.array([1.0, 25.0, 21.5, 30.0])


class ClosedLoopOutputs(NamedTuple):
    xdot: jnp.ndarray  # (16,)
    u: jnp.ndarray  # (4,) throttle, elevator, aileron, rudder (deg) after saturation
    nz: jnp.ndarray
    ps: jnp.ndarray
    ny_r: jnp.ndarray


def low_level_control(x, u_ref):
    """Surface and throttle commands ``(throttle, de, da, dr)`` (degrees), saturated at the
    actuator limits, and the controller's state deviation ``(alpha, q, int_nz, beta, p, r, int_ps, int_nyr)``.
    """
    dtype = x.dtype
    dx = x - jnp.asarray(_X_EQUIL, dtype)
    long = jnp.stack([dx[i] for i in _LONG_IDX])
    lat = jnp.stack([dx[i] for i in _LAT_IDX])
    elevator = -(jnp.asarray(_K_LONG, dtype) @ long)
    aileron_rudder = -(jnp.asarray(_K_LAT, dtype) @ lat)
    u = jnp.concatenate([u_ref[3:4], elevator, aileron_rudder]) + jnp.asarray(_U_EQUIL, dtype)
    u = jnp.clip(u, jnp.asarray(_U_MIN, dtype), jnp.asarray(_U_MAX, dtype))
    return u, jnp.concatenate([long, lat])


def closed_loop_derivatives(x, u_ref):
    """Derivative of the 16-state closed loop (plant + low-level controller) for the
    outer-loop reference ``u_ref = (Nz, ps, Ny+r, throttle)``."""
    u, dev = low_level_control(x, u_ref)
    plant = plant_derivatives(x[:13], u)
    alpha_dev, p_dev, r_dev = dev[0], dev[4], dev[5]
    # stability-axis roll rate, as the benchmark computes it: from the deviations
    ps = p_dev * jnp.cos(alpha_dev) + r_dev * jnp.sin(alpha_dev)
    ny_r = plant.ny + r_dev
    int_dot = jnp.stack([plant.nz - u_ref[0], ps - u_ref[1], ny_r - u_ref[2]])
    return ClosedLoopOutputs(jnp.concatenate([plant.xdot, int_dot]), u, plant.nz, ps, ny_r)


# --- GCAS autopilot ------------------------------------------------------------------------
GCAS_STANDBY, GCAS_ROLL, GCAS_PULL = 0, 1, 2


class GcasConfig(NamedTuple):
    """The reference GCAS's settings (Heidlauf et al. 2018)."""

    flight_deck_ft: float = 1000.0  # activates below this altitude
    eps_phi: float = np.deg2rad(5.0)  # |roll| below which the wings count as level
    eps_p: float = np.deg2rad(10.0)  # |roll rate| below which the roll is finished
    path_goal: float = 0.0  # path angle (theta - alpha) above which the nose is high enough
    k_prop: float = 4.0  # roll PD gains
    k_der: float = 2.0
    nz_pull: float = 5.0  # g commanded during the pull
    min_pull_time: float = 2.0  # s


def _wrap_to_level(angle):
    """Angle minus the nearest multiple of 2 pi (what counts as 'level')."""
    return angle - 2 * np.pi * jnp.round(angle / (2 * np.pi))


def gcas_next_mode(mode, pull_start, t, x, cfg: GcasConfig = GcasConfig()):
    """Advance the GCAS mode machine once; returns ``(mode, pull_start_time)``."""
    nose_high = _wrap_to_level(x[IDX["theta"]] - x[IDX["alpha"]]) > cfg.path_goal
    below_deck = x[IDX["h"]] < cfg.flight_deck_ft
    wings_level = jnp.abs(_wrap_to_level(x[IDX["phi"]])) < cfg.eps_phi
    roll_slow = jnp.abs(x[IDX["p"]]) < cfg.eps_p
    start_roll = (mode == GCAS_STANDBY) & ~nose_high & below_deck
    start_pull = (mode == GCAS_ROLL) & wings_level & roll_slow
    end_pull = (mode == GCAS_PULL) & nose_high & (t >= pull_start + cfg.min_pull_time)
    new_mode = jnp.where(start_roll, GCAS_ROLL, jnp.where(start_pull, GCAS_PULL, jnp.where(end_pull, GCAS_STANDBY, mode)))
    return new_mode.astype(jnp.int32), jnp.where(start_pull, t, pull_start)


def gcas_reference(mode, x, cfg: GcasConfig = GcasConfig()):
    """The GCAS's outer-loop reference ``(Nz, ps, Ny+r, throttle)`` in ``mode``."""
    phi, p = x[IDX["phi"]], x[IDX["p"]]
    ps_roll = -_wrap_to_level(phi) * cfg.k_prop - p * cfg.k_der
    nz = jnp.where(mode == GCAS_PULL, cfg.nz_pull, 0.0)
    ps = jnp.where(mode == GCAS_ROLL, ps_roll, 0.0)
    zero = jnp.zeros_like(phi)
    return jnp.stack([nz + zero, ps, zero, zero])
