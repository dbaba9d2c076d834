"""The pushing controller: task-space impedance and force control with gravity compensation.

One control law serves both back ends: :func:`control_law` is written against an array module
(``jax.numpy`` for MJX, ``numpy`` for CPU MuJoCo), and each back end feeds it the same
quantities read from its own data (pusher-tip position and orientation, the tip's Jacobians,
joint positions and velocities, and ``qfrc_bias``, all as the last ``mj_step`` left them).

An episode has three phases (times in seconds from the start):

1. *descend* ``[0, t_descend)``: the tip moves from the pre-push height to the push height
   along a smoothstep, holding its x position; the object settles on the table.
2. *push* ``[t_descend, t_descend + t_push)``: the x axis switches (over ``t_ramp``) from
   position holding to force control: a force ``F`` pushes the tip towards the object, a
   damper limits its free speed to ``F / push_damping``, and the force fades out before the
   tip has travelled ``travel`` (the arm's reach). Height, lateral
   position and orientation stay under impedance control.
3. *coast* (until ``t_descend + t_push + t_coast``): the push force ramps off, the tip is
   damped to a stop, and the object slides to rest.

Throughout, a one-sided spring keeps the tip from passing ``travel`` beyond its start (near
full stretch the arm is close to singular).

Joint torques: ``tau = J^T (Lambda a* + f_push) + qfrc_bias + K_q (q_nom - q) - D_q qdot``,
clipped to the actuators' limits (87 / 12 N m). ``J`` is the tip's 6 x 7 Jacobian,
``Lambda = (J M^-1 J^T)^-1`` its operational-space inertia (``M``: the arm's joint-space
inertia, armature included), ``a*`` the impedance law's desired acceleration (position and
orientation springs and dampers), ``f_push = (w(t) F - c v_x, 0, 0, 0, 0, 0)`` the push force and its damper;
``qfrc_bias`` (gravity and Coriolis) is the gravity compensation and the weak joint-space term
holds the null-space posture. Scaling the gains by ``Lambda`` keeps the explicit loop stable at
MJX's 10 ms step (with constant gains, the tip's lightest direction, about 0.6 kg here, would
limit the damping to about 100 N s/m).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np

from mjx_robust.errors import ConfigError

__all__ = ["ControllerConfig", "ControlConstants", "control_law", "smoothstep", "phase_weights", "solve_spd"]


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains and phase durations (s) of the pushing controller.

    Task-space gains are per unit of the tip's operational-space inertia (accelerations), so
    the loop behaves the same whatever the arm's posture; the push force is in newtons.
    """

    t_descend: float = 0.3  # s, move to the push height
    t_push: float = 0.5  # s, push
    t_coast: float = 0.2  # s, let the object slide to rest
    t_ramp: float = 0.05  # s, switch between position holding and force control
    kp: float = 400.0  # 1/s^2, tip position stiffness (y, z; x while holding)
    kd: float = 36.0  # 1/s, tip velocity damping (y, z; x while holding)
    push_damping: float = 30.0  # N s/m, x damping during the push: the free speed is F / push_damping
    travel: float = 0.25  # m, the push force fades out as the tip nears this distance beyond its start
    kr: float = 400.0  # 1/s^2, orientation stiffness
    dr: float = 36.0  # 1/s, angular damping
    kq: float = 2.0  # N m/rad, posture stiffness (joint space)
    dq: float = 0.5  # N m s/rad, joint damping

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"push controller: {f.name} must be a finite number >= 0; got {value}")
        if self.t_push <= 0 or self.t_ramp <= 0:
            raise ConfigError("push controller: t_push and t_ramp must be > 0")

    @property
    def duration(self) -> float:
        return self.t_descend + self.t_push + self.t_coast


class ControlConstants(NamedTuple):
    """Static quantities of the scene the control law needs (NumPy arrays)."""

    tip_start: np.ndarray  # (3,) pre-push tip position
    tool_rotation: np.ndarray  # (3, 3) target tip orientation (world <- tip)
    q_nominal: np.ndarray  # (7,) pre-push joint angles
    torque_limit: np.ndarray  # (7,)


def smoothstep(xp: Any, s):
    """``3 s^2 - 2 s^3`` on ``s`` clipped to [0, 1] (C1, flat at both ends)."""
    s = xp.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def solve_spd(xp: Any, a, b):
    """``a^-1 b`` for a small symmetric positive definite ``a`` (n, n) and ``b`` (n, k).

    An unrolled Cholesky factorisation in plain array arithmetic (n is static): no LAPACK call,
    so a batch of them never reaches XLA:CPU's threaded batched LAPACK kernels (see
    :mod:`mjx_robust.systems.push`), and the same code runs under NumPy.
    """
    if xp is np:  # NumPy: LAPACK is fine (and faster than the unrolled loops)
        return np.linalg.solve(a, b)
    n = a.shape[0]
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        diag = a[j, j] - sum((low[j][k] * low[j][k] for k in range(j)), 0.0)
        low[j][j] = xp.sqrt(xp.maximum(diag, 1e-12))
        for i in range(j + 1, n):
            low[i][j] = (a[i, j] - sum((low[i][k] * low[j][k] for k in range(j)), 0.0)) / low[j][j]
    y = []
    for i in range(n):
        y.append((b[i] - sum((low[i][k] * y[k] for k in range(i)), 0.0)) / low[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((low[k][i] * x[k] for k in range(i + 1, n)), 0.0)) / low[i][i]
    return xp.stack(x)


def phase_weights(xp: Any, t, cfg: ControllerConfig):
    """(descent progress, push started, push force weight) at time ``t``, each in [0, 1]."""
    descent = smoothstep(xp, t / max(cfg.t_descend, 1e-9))
    on = smoothstep(xp, (t - cfg.t_descend) / cfg.t_ramp)
    off = smoothstep(xp, (t - cfg.t_descend - cfg.t_push) / cfg.t_ramp)
    return descent, on, on * (1.0 - off)


def control_law(
    xp: Any, t, z_push, force, tip_pos, tip_rot, jacp, jacr, mass, q, qdot, bias, consts: ControlConstants, cfg: ControllerConfig
):
    """Joint torques (7,) for the arm.

    Args:
      xp: ``numpy`` or ``jax.numpy``.
      t: time since the episode began (s).
      z_push, force: the plan (push height, m; push force, N).
      tip_pos (3,), tip_rot (3, 3): the pusher tip's position and orientation (world).
      jacp, jacr (3, 7): the tip's translational and rotational Jacobians over the arm's joints.
      mass (7, 7): the arm's joint-space inertia.
      q, qdot, bias (7,): arm joint angles, velocities and ``qfrc_bias``.
    """
    descent, started, push = phase_weights(xp, t, cfg)
    x0, y0, z0 = (float(v) for v in consts.tip_start)
    v = jacp @ qdot
    w = jacr @ qdot
    z_ref = z0 + (z_push - z0) * descent
    x_end = x0 + cfg.travel
    coast = started * (1.0 - push)  # after the push: stop the tip
    wall = xp.maximum(tip_pos[0] - x_end, 0.0)  # never past the end of travel (the arm's reach)
    ax = (1.0 - started) * (cfg.kp * (x0 - tip_pos[0]) - cfg.kd * v[0]) - coast * cfg.kd * v[0] - cfg.kp * wall
    ay = cfg.kp * (y0 - tip_pos[1]) - cfg.kd * v[1]
    az = cfg.kp * (z_ref - tip_pos[2]) - cfg.kd * v[2]
    target = consts.tool_rotation
    # orientation error: 1/2 sum_i r_i x r_i* (small-angle rotation vector taking tip_rot to target)
    err = 0.5 * (xp.cross(tip_rot[:, 0], target[:, 0]) + xp.cross(tip_rot[:, 1], target[:, 1]) + xp.cross(tip_rot[:, 2], target[:, 2]))
    alpha = cfg.kr * err - cfg.dr * w
    jac = xp.concatenate([jacp, jacr], axis=0)  # (6, 7)
    minv_jt = solve_spd(xp, mass, jac.T)  # (7, 6); no LAPACK under JAX (see solve_spd)
    lam = solve_spd(xp, jac @ minv_jt + 1e-6 * xp.eye(6), xp.eye(6))  # (J M^-1 J^T)^-1
    accel = xp.concatenate([xp.stack([ax, ay, az]), alpha])
    room = smoothstep(xp, (x_end - tip_pos[0]) / 0.03)  # 1 until 3 cm before the end of travel
    fx = push * (room * force - cfg.push_damping * v[0])
    wrench = lam @ accel + xp.concatenate([xp.stack([fx]), xp.zeros(5, dtype=accel.dtype)])
    tau = jac.T @ wrench + bias + cfg.kq * (consts.q_nominal - q) - cfg.dq * qdot
    limit = consts.torque_limit
    return xp.clip(tau, -limit, limit)
