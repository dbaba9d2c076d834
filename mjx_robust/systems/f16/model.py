"""The F-16 plant of the GCAS verification benchmark: 13 states, 4 surface/throttle inputs.

This is the model of Heidlauf et al. (2018), "Verification challenges in F-16
ground collision avoidance and other automated maneuvers" (ARCH), in the
Morelli (1998) polynomial aerodynamics variant, with the Stevens & Lewis
engine (throttle gearing, first-order power lag, thrust tables), their
standard-atmosphere air-data computer, the rate-damping table that the
benchmark adds on top of the aerodynamic polynomials, and the rigid-body
equations of Stevens & Lewis, appendix A. Equations and numbers are the
published ones; the code is ours, written for JAX: pure, differentiable, one
aircraft per call (batch with ``jax.vmap``), float32 or float64 (whatever the
inputs are).

Plant state ``x`` (13):

=====  =====  ========================================  ==========
index  name   meaning                                   unit
=====  =====  ========================================  ==========
0      vt     true air speed                            ft/s
1      alpha  angle of attack                           rad
2      beta   sideslip angle                            rad
3      phi    roll (Euler)                              rad
4      theta  pitch (Euler)                             rad
5      psi    yaw (Euler)                               rad
6      p      body roll rate                            rad/s
7      q      body pitch rate                           rad/s
8      r      body yaw rate                             rad/s
9      pn     north position                            ft
10     pe     east position                             ft
11     h      altitude                                  ft
12     pow    engine power level                        percent (0-100)
=====  =====  ========================================  ==========

Input ``u`` (4): throttle (0..1), elevator, aileron, rudder (degrees).

The model's aerodynamics are fitted for ``-10 deg <= alpha <= 45 deg`` and
``|beta| <= 30 deg``; outside that box it still evaluates (polynomials and
linearly extrapolated tables) but means nothing, which is why the simulator
stops there (:mod:`mjx_robust.systems.f16.sim`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "PLANT_STATES",
    "PlantOutputs",
    "plant_derivatives",
    "aero_coefficients",
    "damping_coefficients",
    "air_data",
    "engine_thrust",
    "power_command",
    "power_rate",
    "CONSTANTS",
]

PLANT_STATES = ("vt", "alpha", "beta", "phi", "theta", "psi", "p", "q", "r", "pn", "pe", "h", "pow")

#: Airframe constants (Stevens & Lewis F-16 model; feet, slugs, seconds).
CONSTANTS = {
    "s": 300.0,  # wing area, ft^2
    "b": 30.0,  # span, ft
    "cbar": 11.32,  # mean aerodynamic chord, ft
    "rm": 1.57e-3,  # 1 / mass, 1/slug
    "xcg": 0.35,  # centre of gravity, fraction of cbar
    "xcg_ref": 0.35,  # reference c.g. of the aerodynamic data
    "he": 160.0,  # engine angular momentum, slug ft^2/s
    "g": 32.17,  # gravity, ft/s^2
    "xa": 15.0,  # accelerometer ahead of the c.g. (pilot station), ft
    # inertia combinations c1..c9 of Stevens & Lewis (moment equations)
    "c1": -0.770,
    "c2": 0.02755,
    "c3": 1.055e-4,
    "c4": 1.642e-6,
    "c5": 0.9604,
    "c6": 1.759e-2,
    "c7": 1.792e-5,
    "c8": -0.7336,
    "c9": 1.587e-5,
}

# --- Morelli (1998) global polynomial aerodynamics --------------------------------------
# Each coefficient function is a sum of monomials c * alpha^i * beta^j * de^k (angles in rad);
# a term is (c, i, j, k).
_MORELLI: dict[str, tuple[tuple[float, int, int, int], ...]] = {
    "Cx0": (
        (-1.943367e-2, 0, 0, 0),
        (2.136104e-1, 1, 0, 0),
        (-2.903457e-1, 0, 0, 2),
        (-3.348641e-3, 0, 0, 1),
        (-2.060504e-1, 1, 0, 1),
        (6.988016e-1, 2, 0, 0),
        (-9.035381e-1, 3, 0, 0),
    ),
    "Cxq": ((4.833383e-1, 0, 0, 0), (8.644627, 1, 0, 0), (1.131098e1, 2, 0, 0), (-7.422961e1, 3, 0, 0), (6.075776e1, 4, 0, 0)),
    "Cyp": ((-1.006733e-1, 0, 0, 0), (8.679799e-1, 1, 0, 0), (4.260586, 2, 0, 0), (-6.923267, 3, 0, 0)),
    "Cyr": ((8.071648e-1, 0, 0, 0), (1.189633e-1, 1, 0, 0), (4.177702, 2, 0, 0), (-9.162236, 3, 0, 0)),
    # Cz0 = Cz_alpha(alpha) * (1 - beta^2) + f5 * de: the alpha polynomial, then f5 separately
    "Cz_alpha": (
        (-1.378278e-1, 0, 0, 0),
        (-4.211369, 1, 0, 0),
        (4.775187, 2, 0, 0),
        (-1.026225e1, 3, 0, 0),
        (8.399763, 4, 0, 0),
    ),
    "Czq": ((-3.054956e1, 0, 0, 0), (-4.132305e1, 1, 0, 0), (3.292788e2, 2, 0, 0), (-6.848038e2, 3, 0, 0), (4.080244e2, 4, 0, 0)),
    "Cl0": (
        (-1.05853e-1, 0, 1, 0),
        (-5.776677e-1, 1, 1, 0),
        (-1.672435e-2, 2, 1, 0),
        (1.357256e-1, 0, 2, 0),
        (2.172952e-1, 1, 2, 0),
        (3.464156, 3, 1, 0),
        (-2.835451, 4, 1, 0),
        (-1.098104, 2, 2, 0),
    ),
    "Clp": ((-4.126806e-1, 0, 0, 0), (-1.189974e-1, 1, 0, 0), (1.247721, 2, 0, 0), (-7.391132e-1, 3, 0, 0)),
    "Clr": ((6.250437e-2, 0, 0, 0), (6.067723e-1, 1, 0, 0), (-1.101964, 2, 0, 0), (9.100087, 3, 0, 0), (-1.192672e1, 4, 0, 0)),
    "Clda": (
        (-1.463144e-1, 0, 0, 0),
        (-4.07391e-2, 1, 0, 0),
        (3.253159e-2, 0, 1, 0),
        (4.851209e-1, 2, 0, 0),
        (2.978850e-1, 1, 1, 0),
        (-3.746393e-1, 2, 1, 0),
        (-3.213068e-1, 3, 0, 0),
    ),
    "Cldr": (
        (2.635729e-2, 0, 0, 0),
        (-2.192910e-2, 1, 0, 0),
        (-3.152901e-3, 0, 1, 0),
        (-5.817803e-2, 1, 1, 0),
        (4.516159e-1, 2, 1, 0),
        (-4.928702e-1, 3, 1, 0),
        (-1.579864e-2, 0, 2, 0),
    ),
    "Cm0": (
        (-2.029370e-2, 0, 0, 0),
        (4.660702e-2, 1, 0, 0),
        (-6.012308e-1, 0, 0, 1),
        (-8.062977e-2, 1, 0, 1),
        (8.320429e-2, 0, 0, 2),
        (5.018538e-1, 2, 0, 1),
        (6.378864e-1, 0, 0, 3),
        (4.226356e-1, 1, 0, 2),
    ),
    "Cmq": (
        (-5.19153, 0, 0, 0),
        (-3.554716, 1, 0, 0),
        (-3.598636e1, 2, 0, 0),
        (2.247355e2, 3, 0, 0),
        (-4.120991e2, 4, 0, 0),
        (2.411750e2, 5, 0, 0),
    ),
    "Cn0": (
        (2.993363e-1, 0, 1, 0),
        (6.594004e-2, 1, 1, 0),
        (-2.003125e-1, 0, 2, 0),
        (-6.233977e-2, 1, 2, 0),
        (-2.107885, 2, 1, 0),
        (2.141420, 2, 2, 0),
        (8.476901e-1, 3, 1, 0),
    ),
    "Cnp": ((2.677652e-2, 0, 0, 0), (-3.298246e-1, 1, 0, 0), (1.926178e-1, 2, 0, 0), (4.013325, 3, 0, 0), (-4.404302, 4, 0, 0)),
    "Cnr": ((-3.698756e-1, 0, 0, 0), (-1.167551e-1, 1, 0, 0), (-7.641297e-1, 2, 0, 0)),
    "Cnda": (
        (-3.348717e-2, 0, 0, 0),
        (4.276655e-2, 1, 0, 0),
        (6.573646e-3, 0, 1, 0),
        (3.535831e-1, 1, 1, 0),
        (-1.373308, 2, 1, 0),
        (1.237582, 3, 1, 0),
        (2.302543e-1, 2, 0, 0),
        (-2.512876e-1, 3, 0, 0),
        (1.588105e-1, 0, 3, 0),
        (-5.199526e-1, 1, 3, 0),
    ),
    "Cndr": (
        (-8.115894e-2, 0, 0, 0),
        (-1.156580e-2, 1, 0, 0),
        (2.514167e-2, 0, 1, 0),
        (2.038748e-1, 1, 1, 0),
        (-3.337476e-1, 2, 1, 0),
        (1.004297e-1, 2, 0, 0),
    ),
}
# Linear control terms of the side and normal force.
_CY_BETA, _CY_DA, _CY_DR = -1.145916, 6.016057e-2, 1.642479e-1
_CZ_DE = -4.354000e-1

# --- Rate-damping table (Stevens & Lewis), added to the polynomials by the benchmark ---------
# Rows: alpha = -10, -5, ..., 45 deg (12 points). Columns: the nine damping derivatives
# CXq, CYr, CYp, CZq, Clr, Clp, Cmq, Cnr, Cnp.
_DAMP_ALPHA0_DEG, _DAMP_DALPHA_DEG = -10.0, 5.0
_DAMP = np.array(
    [
        [-0.267, 0.882, -0.108, -8.80, -0.126, -0.360, -7.21, -0.380, 0.061],
        [-0.110, 0.852, -0.108, -25.8, -0.026, -0.359, -0.540, -0.363, 0.052],
        [0.308, 0.876, -0.188, -28.9, 0.063, -0.443, -5.23, -0.378, 0.052],
        [1.34, 0.958, 0.110, -31.4, 0.113, -0.420, -5.26, -0.386, -0.012],
        [2.08, 0.962, 0.258, -31.2, 0.208, -0.383, -6.11, -0.370, -0.013],
        [2.91, 0.974, 0.226, -30.7, 0.230, -0.375, -6.64, -0.453, -0.024],
        [2.76, 0.819, 0.344, -27.7, 0.319, -0.329, -5.69, -0.550, 0.050],
        [2.05, 0.483, 0.362, -28.2, 0.437, -0.294, -6.00, -0.582, 0.150],
        [1.50, 0.590, 0.611, -29.0, 0.680, -0.230, -6.20, -0.595, 0.130],
        [1.49, 1.21, 0.529, -29.8, 0.100, -0.210, -6.40, -0.637, 0.158],
        [1.83, -0.493, 0.298, -38.3, 0.447, -0.120, -6.60, -1.02, 0.240],
        [1.21, -1.04, -2.27, -35.3, -0.330, -0.100, -6.00, -0.840, 0.150],
    ]
)

# --- Engine: thrust tables (lbf), Stevens & Lewis -----------------------------------------
# Rows: Mach 0, 0.2, ..., 1.0. Columns: altitude 0, 10k, ..., 50k ft.
_THRUST_IDLE = np.array(
    [
        [1060, 670, 880, 1140, 1500, 1860],
        [635, 425, 690, 1010, 1330, 1700],
        [60, 25, 345, 755, 1130, 1525],
        [-1020, -170, -300, 350, 910, 1360],
        [-2700, -1900, -1300, -247, 600, 1100],
        [-3600, -1400, -595, -342, -200, 700],
    ],
    dtype=float,
)
_THRUST_MIL = np.array(
    [
        [12680, 9150, 6200, 3950, 2450, 1400],
        [12680, 9150, 6313, 4040, 2470, 1400],
        [12610, 9312, 6610, 4290, 2600, 1560],
        [12640, 9839, 7090, 4660, 2840, 1660],
        [12390, 10176, 7750, 5320, 3250, 1930],
        [11680, 9848, 8050, 6100, 3800, 2310],
    ],
    dtype=float,
)
_THRUST_MAX = np.array(
    [
        [20000, 15000, 10800, 7000, 4000, 2500],
        [21420, 15700, 11225, 7323, 4435, 2600],
        [22700, 16860, 12250, 8154, 5000, 2835],
        [24240, 18910, 13760, 9285, 5700, 3215],
        [26070, 21075, 15975, 11115, 6860, 3950],
        [28886, 23319, 18300, 13484, 8642, 5057],
    ],
    dtype=float,
)
_THRUST_DMACH, _THRUST_DALT_FT = 0.2, 10_000.0
_THRUST_TABLES = np.stack([_THRUST_IDLE, _THRUST_MIL, _THRUST_MAX])


class PlantOutputs(NamedTuple):
    """The plant's state derivative and the accelerations the low-level controller needs."""

    xdot: jnp.ndarray  # (13,)
    nz: jnp.ndarray  # normal load factor at the pilot, g, zero in 1-g flight, positive pulling up
    ny: jnp.ndarray  # lateral load factor at the pilot, g


# --------------------------------------------------------------------------------------
def _segment(value, origin, spacing, n_points):
    """Index of the grid segment holding ``value`` (clamped to the end segments) and the
    fractional position in it (outside the grid it runs past 0 or 1: linear extrapolation)."""
    s = (value - origin) / spacing
    i = jnp.clip(jnp.floor(s), 0, n_points - 2)
    return i.astype(jnp.int32), s - i


def _monomial_tables():
    """The distinct monomials (i, j, k) of the Morelli model and the coefficient matrix
    (one row per coefficient function), so that all functions are one product."""
    monomials = sorted({(i, j, k) for terms in _MORELLI.values() for _, i, j, k in terms})
    column = {m: n for n, m in enumerate(monomials)}
    coeffs = np.zeros((len(_MORELLI), len(monomials)))
    for row, terms in enumerate(_MORELLI.values()):
        for c, i, j, k in terms:
            coeffs[row, column[(i, j, k)]] += c
    return np.array(monomials, dtype=np.int32).T, coeffs, {name: row for row, name in enumerate(_MORELLI)}


_MONO_EXP, _MONO_COEF, _MONO_ROW = _monomial_tables()
_MAX_POWER = int(_MONO_EXP.max())


def _powers(v, n):
    """(1, v, v^2, ..., v^n)."""
    out = [jnp.ones_like(v), v]
    for _ in range(n - 1):
        out.append(out[-1] * v)
    return jnp.stack(out[: n + 1])


def damping_coefficients(alpha_deg):
    """The nine rate-damping derivatives, linearly interpolated (and extrapolated) in alpha."""
    table = jnp.asarray(_DAMP, dtype=jnp.result_type(alpha_deg, float))
    i, t = _segment(alpha_deg, _DAMP_ALPHA0_DEG, _DAMP_DALPHA_DEG, table.shape[0])
    rows = jax.lax.dynamic_slice(table, (i, jnp.zeros_like(i)), (2, table.shape[1]))
    return rows[0] + t * (rows[1] - rows[0])


def aero_coefficients(alpha, beta, de, da, dr, p, q, r, vt):
    """Body-axis force and moment coefficients (Cx, Cy, Cz, Cl, Cm, Cn) of the Morelli model.

    Angles and deflections in radians, rates in rad/s, ``vt`` in ft/s. The
    benchmark's rate-damping table is *not* included here (see :func:`plant_derivatives`).
    """
    k = CONSTANTS
    b, cbar = k["b"], k["cbar"]
    phat, qhat, rhat = p * b / (2 * vt), q * cbar / (2 * vt), r * b / (2 * vt)
    dtype = jnp.result_type(alpha, float)
    basis = _powers(alpha, _MAX_POWER)[_MONO_EXP[0]] * _powers(beta, _MAX_POWER)[_MONO_EXP[1]] * _powers(de, _MAX_POWER)[_MONO_EXP[2]]
    values = jnp.asarray(_MONO_COEF, dtype) @ basis
    m = {name: values[row] for name, row in _MONO_ROW.items()}
    cz0 = m["Cz_alpha"] * (1 - beta**2) + _CZ_DE * de
    cy0 = _CY_BETA * beta + _CY_DA * da + _CY_DR * dr
    cx = m["Cx0"] + m["Cxq"] * qhat
    cy = cy0 + m["Cyp"] * phat + m["Cyr"] * rhat
    cz = cz0 + m["Czq"] * qhat
    cl = m["Cl0"] + m["Clp"] * phat + m["Clr"] * rhat + m["Clda"] * da + m["Cldr"] * dr
    dx = k["xcg_ref"] - k["xcg"]
    cm = m["Cm0"] + m["Cmq"] * qhat + cz * dx
    cn = m["Cn0"] + m["Cnp"] * phat + m["Cnr"] * rhat + m["Cnda"] * da + m["Cndr"] * dr - cy * dx * (cbar / b)
    return cx, cy, cz, cl, cm, cn


def air_data(vt, h):
    """Mach number and dynamic pressure (lbf/ft^2) in the standard atmosphere of Stevens & Lewis."""
    rho0 = 2.377e-3  # sea-level density, slug/ft^3
    tfac = 1.0 - 0.703e-5 * h
    temperature = jnp.where(h >= 35_000.0, 390.0, 519.0 * tfac)  # Rankine
    rho = rho0 * tfac**4.14
    mach = vt / jnp.sqrt(1.4 * 1716.3 * temperature)
    return mach, 0.5 * rho * vt * vt


def power_command(throttle):
    """Commanded power level (percent) of a throttle setting in [0, 1] (the gear has a kink at 0.77)."""
    return jnp.where(throttle <= 0.77, 64.94 * throttle, 217.38 * throttle - 117.38)


def _reciprocal_time_constant(dp):
    return jnp.where(dp <= 25.0, 1.0, jnp.where(dp >= 50.0, 0.1, 1.9 - 0.036 * dp))


def power_rate(power, command):
    """Engine power lag: d(power)/dt; the afterburner (power >= 50) responds at rate 5/s."""
    cmd_ab, pow_ab = command >= 50.0, power >= 50.0
    target = jnp.where(cmd_ab, jnp.where(pow_ab, command, 60.0), jnp.where(pow_ab, 40.0, command))
    rate = jnp.where(pow_ab, 5.0, _reciprocal_time_constant(target - power))
    return rate * (target - power)


def engine_thrust(power, h, mach):
    """Thrust (lbf) from the idle / military / maximum tables, bilinear in (Mach, altitude)."""
    tables = jnp.asarray(_THRUST_TABLES, jnp.result_type(power, float))  # (3, mach, altitude)
    h = jnp.where(h < 0.0, 0.01, h)
    i, th = _segment(h, 0.0, _THRUST_DALT_FT, tables.shape[2])
    j, tm = _segment(mach, 0.0, _THRUST_DMACH, tables.shape[1])
    patch = jax.lax.dynamic_slice(tables, (jnp.zeros_like(j), j, i), (3, 2, 2))  # corners of the cell
    along_h = patch[:, :, 0] + th * (patch[:, :, 1] - patch[:, :, 0])
    t_idle, t_mil, t_max = along_h[:, 0] + tm * (along_h[:, 1] - along_h[:, 0])
    below = t_idle + (t_mil - t_idle) * power * 0.02
    above = t_mil + (t_max - t_mil) * (power - 50.0) * 0.02
    return jnp.where(power < 50.0, below, above)


def plant_derivatives(x, u):
    """State derivative of the 13-state plant for input ``u = (throttle, elevator, aileron, rudder)``
    (throttle in [0, 1], surfaces in degrees). Returns :class:`PlantOutputs`.
    """
    k = CONSTANTS
    vt, alpha, beta, phi, theta, psi, p, q, r = (x[i] for i in range(9))
    h, power = x[11], x[12]
    throttle, de_deg, da_deg, dr_deg = u[0], u[1], u[2], u[3]

    mach, qbar = air_data(vt, h)
    power_dot = power_rate(power, power_command(throttle))
    thrust = engine_thrust(power, h, mach)

    rad = np.pi / 180.0
    cx, cy, cz, cl, cm, cn = aero_coefficients(alpha, beta, de_deg * rad, da_deg * rad, dr_deg * rad, p, q, r, vt)

    # the benchmark's damping terms, on top of the polynomial model's own rate terms
    d = damping_coefficients(alpha / rad)
    half_over_vt = 0.5 / vt
    b2v = k["b"] * half_over_vt
    cq = k["cbar"] * q * half_over_vt
    dx = k["xcg_ref"] - k["xcg"]
    cx = cx + cq * d[0]
    cy = cy + b2v * (d[1] * r + d[2] * p)
    cz = cz + cq * d[3]
    cl = cl + b2v * (d[4] * r + d[5] * p)
    cm = cm + cq * d[6] + cz * dx
    cn = cn + b2v * (d[7] * r + d[8] * p) - cy * dx * k["cbar"] / k["b"]

    # body-axis velocity
    cb = jnp.cos(beta)
    u_b = vt * jnp.cos(alpha) * cb
    v_b = vt * jnp.sin(beta)
    w_b = vt * jnp.sin(alpha) * cb
    sth, cth = jnp.sin(theta), jnp.cos(theta)
    sph, cph = jnp.sin(phi), jnp.cos(phi)
    sps, cps = jnp.sin(psi), jnp.cos(psi)

    qs = qbar * k["s"]
    qsb = qs * k["b"]
    g = k["g"]
    ay = k["rm"] * qs * cy
    az = k["rm"] * qs * cz

    # forces (body axes)
    udot = r * v_b - q * w_b - g * sth + k["rm"] * (qs * cx + thrust)
    vdot = p * w_b - r * u_b + g * cth * sph + ay
    wdot = q * u_b - p * v_b + g * cth * cph + az
    uw2 = u_b * u_b + w_b * w_b
    vt_dot = (u_b * udot + v_b * vdot + w_b * wdot) / vt
    alpha_dot = (u_b * wdot - w_b * udot) / uw2
    beta_dot = (vt * vdot - v_b * vt_dot) * cb / uw2

    # Euler-angle kinematics
    q_sph_r_cph = q * sph + r * cph
    phi_dot = p + (sth / cth) * q_sph_r_cph
    theta_dot = q * cph - r * sph
    psi_dot = q_sph_r_cph / cth

    # moments
    c = [k[f"c{n}"] for n in range(1, 10)]
    he = k["he"]
    p_dot = (c[1] * p + c[0] * r + c[3] * he) * q + qsb * (c[2] * cl + c[3] * cn)
    q_dot = (c[4] * p - c[6] * he) * r + c[5] * (r * r - p * p) + qs * k["cbar"] * c[6] * cm
    r_dot = (c[7] * p - c[1] * r + c[8] * he) * q + qsb * (c[3] * cl + c[8] * cn)

    # navigation: body velocity rotated to north / east / up
    pn_dot = u_b * cth * cps + v_b * (sph * cps * sth - cph * sps) + w_b * (cph * sth * cps + sph * sps)
    pe_dot = u_b * cth * sps + v_b * (sph * sps * sth + cph * cps) + w_b * (cph * sth * sps - sph * cps)
    h_dot = u_b * sth - v_b * sph * cth - w_b * cph * cth

    xdot = jnp.stack([vt_dot, alpha_dot, beta_dot, phi_dot, theta_dot, psi_dot, p_dot, q_dot, r_dot, pn_dot, pe_dot, h_dot, power_dot])
    # load factors measured at the pilot station, xa ahead of the c.g.
    nz = -(az - k["xa"] * q_dot) / g - 1.0
    ny = (ay + k["xa"] * r_dot) / g
    return PlantOutputs(xdot, nz, ny)
