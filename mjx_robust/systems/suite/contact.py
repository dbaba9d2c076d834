"""Two contact-rich scenes on the builder: dm-control's finger turning its spinner, and a box pushed by a paddle.

**finger-turn.** dm-control's ``finger.xml`` (the package's file, with two edits: its spinner
capsules' sliding friction lowered to 0.1 so that the fingertip's, which MuJoCo combines with
theirs by the maximum, is the one the perturbation moves; and MuJoCo's default pyramidal friction
cone instead of the file's elliptic one, whose MJX forward-mode tangents are NaN: the gradients
of every episode were NaN with it). The two-link finger flicks a free-spinning, damped hinge with
friction loss; the spinner must turn to ``turn`` rad (absolute hinge angle) within ``duration``.
The controller is a joint PD (``kp = 1``, ``kd = 0.1`` in control units, clipped to ``[-1, 1]``)
towards a periodic finger motion ``q* = (cx + ax sin(2 pi f t), cy + ay cos(2 pi f t))``; the design
is ``(cx, cy, ax, ay, f)``, each as its fraction of its range. Exogenous: the hinge's damping and
friction loss, the fingertip's friction, the spinner's mass, each motor's strength and the
spinner's initial angle. ``J = clip(1 + (turn - max_t angle) / turn, 0, CAP)``, failure iff
``J >= 1`` (the spinner never reached ``turn``); classes ``turned``, ``short`` (it turned by at
least ``missed_below`` from its first angle), ``missed``.

**push-box.** A flat paddle on two slide joints (10 N motors) pushes a 0.1 m cube (a free body,
four corners on the floor) from x = 0.1 m to past ``reach`` along the x axis, written here
(:data:`PUSH_BOX_XML`). The controller keeps the paddle behind the box on the line to the goal
``(goal_x, 0)``, pushing along it: ``f = kp (behind - p) - kd p_dot + push u tanh(d / 0.05) +
lateral ((behind - p) . n) n`` (``u`` the unit vector to the goal, ``n`` its normal), clipped; the
design is ``(kp, kd, push, lateral)`` as fractions of their ranges. Exogenous: the box's mass, the
floor's and the paddle's friction, the paddle's initial sideways offset and a horizontal shove on
the box. Failure: at the end the box has not passed ``reach`` or is more than ``lateral_tol``
off the line (``traj.body("box").xpos``); ``J = min(CAP, max((reach - x) / 0.1 + 1, |y| / lateral_tol))``;
classes ``delivered``, ``short``, ``off_line``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax.numpy as jnp
import numpy as np

from mjx_robust import mjx as mrx
from mjx_robust import priors
from mjx_robust.errors import ConfigError
from mjx_robust.priors import SmoothUniform
from mjx_robust.systems.suite.scenes import CAP, suite_xml

__all__ = ["FingerScene", "PushBoxScene", "finger_system", "push_box_system", "PUSH_BOX_XML"]


def _positive(obj, *names):
    for n in names:
        v = getattr(obj, n)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{type(obj).__name__}: {n} must be a finite number > 0; got {v}")


def _intervals(obj, *names, lo_bound=0.0):
    for n in names:
        lo, hi = getattr(obj, n)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo_bound <= lo < hi):
            raise ConfigError(f"{type(obj).__name__}: {n} must be (low, high) with {lo_bound} <= low < high; got {(lo, hi)}")


def _box(ranges):
    lo = np.array([r[0] for r in ranges], np.float32)
    hi = np.array([r[1] for r in ranges], np.float32)
    return lo, hi


# -- finger-turn ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FingerScene:
    """The finger's episode, controller box, exogenous ranges and failure (SI units, rad)."""

    duration: float = 2.0  # s (200 steps of the model's 10 ms)
    turn: float = 1.0  # rad: the spinner must reach this hinge angle
    missed_below: float = 0.2  # rad: turned less than this from its first angle: "missed"
    cx_range: tuple[float, float] = (-0.6, 0.6)  # rad, proximal centre of the motion
    cy_range: tuple[float, float] = (0.0, 1.0)  # rad, distal centre
    ax_range: tuple[float, float] = (0.2, 1.0)  # rad, proximal amplitude
    ay_range: tuple[float, float] = (0.2, 1.0)  # rad, distal amplitude
    f_range: tuple[float, float] = (1.0, 3.5)  # Hz
    hinge_damping_scale: tuple[float, float] = (0.5, 2.0)  # x the model's 0.5 N m s/rad
    hinge_friction_scale: tuple[float, float] = (0.5, 2.0)  # x the model's 0.1 N m friction loss
    tip_friction: tuple[float, float] = (0.4, 1.2)  # x the fingertip's 1.0
    spinner_mass_scale: tuple[float, float] = (0.7, 1.5)
    motor_scale: tuple[float, float] = (0.6, 1.1)
    angle0_std: float = 0.3  # rad, the spinner's initial angle ~ N(0, std)
    sharpness: float = 50.0

    def __post_init__(self) -> None:
        _positive(self, "duration", "turn", "missed_below", "angle0_std", "sharpness")
        _intervals(self, "ay_range", "ax_range", "f_range", "hinge_damping_scale", "hinge_friction_scale")
        _intervals(self, "tip_friction", "spinner_mass_scale", "motor_scale")
        _intervals(self, "cx_range", "cy_range", lo_bound=-math.inf)


def _finger_edit(spec) -> None:
    """The spinner capsules' sliding friction to 0.1, and MuJoCo's default pyramidal friction cone
    instead of the file's elliptic one (MJX's elliptic cone gives NaN forward-mode tangents)."""
    import mujoco

    for name in ("cap1", "cap2"):
        spec.geom(name).friction[0] = 0.1
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL


@functools.lru_cache(maxsize=4)
def finger_system(scene: FingerScene, chunk: int = 16):
    """The finger-turn :class:`~mjx_robust.mjx.MjxSystem` of ``scene`` (built once per configuration)."""

    u = functools.partial(lambda lo, hi, s: SmoothUniform(float(lo), float(hi), (), sharpness=s), s=scene.sharpness)
    lo, hi = _box([scene.cx_range, scene.cy_range, scene.ax_range, scene.ay_range, scene.f_range])

    def policy(design, obs, t):
        cx, cy, ax, ay, f = lo + (hi - lo) * design
        phase = 2.0 * jnp.pi * f * t
        target = jnp.stack([cx + ax * jnp.sin(phase), cy + ay * jnp.cos(phase)])
        return jnp.clip(1.0 * (target - obs[0:2]) - 0.1 * obs[3:5], -1.0, 1.0)

    def deficit(traj):
        return (scene.turn - jnp.max(traj.qpos[:, 2])) / scene.turn

    def outcome(traj):
        turned = jnp.max(traj.qpos[:, 2]) >= scene.turn
        moved = jnp.max(traj.qpos[:, 2] - traj.qpos[0, 2]) >= scene.missed_below
        return jnp.where(turned, 0, jnp.where(moved, 1, 2))

    return mrx.build(
        suite_xml("finger"),
        edit=_finger_edit,
        policy=policy,
        design_prior=priors.SmoothUniform(0.0, 1.0, (5,), sharpness=scene.sharpness),
        perturbations=[
            mrx.joint_damping("hinge", u(*scene.hinge_damping_scale), mode="scale", name="hinge_damping"),
            mrx.model_field("dof_frictionloss", "hinge", u(*scene.hinge_friction_scale), name="hinge_friction"),
            mrx.geom_friction("fingertip", u(*scene.tip_friction), name="tip_friction"),
            mrx.body_mass("spinner", u(*scene.spinner_mass_scale), name="spinner_mass"),
            mrx.actuator_gain("proximal", u(*scene.motor_scale), name="proximal_motor"),
            mrx.actuator_gain("distal", u(*scene.motor_scale), name="distal_motor"),
            mrx.initial_qpos("hinge", priors.Normal(0.0, 1.0, ()), name="angle0", unit=scene.angle0_std),
        ],
        cost=lambda traj: jnp.clip(1.0 + deficit(traj), 0.0, CAP),
        margin=deficit,
        outcome=outcome,
        outcomes=("turned", "short", "missed"),
        duration=scene.duration,
        failure_level=1.0,
        chunk=chunk,
        name="finger-turn",
    )


# -- push-box ------------------------------------------------------------------------------------------

#: the push scene: a paddle (slides x, y; no floor contact) and a free 0.1 m cube on a floor
PUSH_BOX_XML = """<mujoco model="push-box">
  <option timestep="0.005" iterations="50" ls_iterations="10"/>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" friction="0.5 0.005 0.0001" contype="1" conaffinity="1"/>
    <body name="paddle" pos="0 0 0.05">
      <joint name="px" type="slide" axis="1 0 0" damping="1"/>
      <joint name="py" type="slide" axis="0 1 0" damping="1"/>
      <geom name="paddle" type="box" size="0.01 0.08 0.03" mass="0.5" friction="0.5 0.005 0.0001" contype="2" conaffinity="2"/>
    </body>
    <body name="box" pos="0.1 0 0.05">
      <freejoint name="box"/>
      <geom name="box" type="box" size="0.05 0.05 0.05" mass="0.5" friction="0.2 0.005 0.0001" contype="3" conaffinity="3"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="px" gear="10" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="fy" joint="py" gear="10" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


@dataclasses.dataclass(frozen=True)
class PushBoxScene:
    """The push's episode, controller box, exogenous ranges and failure (SI units)."""

    duration: float = 2.0  # s (400 steps of 5 ms)
    goal_x: float = 0.45  # m, the point the controller pushes towards (on the x axis)
    reach: float = 0.38  # m: the box must end past x = reach ...
    lateral_tol: float = 0.06  # m: ... and within this of the x axis
    kp_range: tuple[float, float] = (1.0, 8.0)  # control units per m
    kd_range: tuple[float, float] = (0.1, 1.0)  # per m/s
    push_range: tuple[float, float] = (0.3, 1.0)  # control units along the line to the goal
    lateral_range: tuple[float, float] = (0.0, 10.0)  # per m of sideways error
    box_mass_scale: tuple[float, float] = (0.7, 1.5)  # x 0.5 kg
    floor_friction_scale: tuple[float, float] = (0.6, 1.4)  # x 0.5
    paddle_friction_scale: tuple[float, float] = (0.5, 1.5)  # x 0.5
    offset0_std: float = 0.02  # m, the paddle's initial sideways offset ~ N(0, std)
    shove_std: float = 1.5  # N, a horizontal force on the box ~ N(0, std) per axis ...
    shove_start: float = 0.3  # s ...
    shove_duration: float = 0.2  # s
    sharpness: float = 50.0

    def __post_init__(self) -> None:
        _positive(self, "duration", "goal_x", "reach", "lateral_tol", "offset0_std", "shove_std", "shove_duration", "sharpness")
        _intervals(self, "kp_range", "kd_range", "push_range", "lateral_range")
        _intervals(self, "box_mass_scale", "floor_friction_scale", "paddle_friction_scale")
        if self.shove_start < 0:
            raise ConfigError(f"PushBoxScene: shove_start must be >= 0; got {self.shove_start}")


@functools.lru_cache(maxsize=4)
def push_box_system(scene: PushBoxScene, chunk: int = 16):
    """The push-box :class:`~mjx_robust.mjx.MjxSystem` of ``scene`` (built once per configuration)."""

    u = functools.partial(lambda lo, hi, s: SmoothUniform(float(lo), float(hi), (), sharpness=s), s=scene.sharpness)
    lo, hi = _box([scene.kp_range, scene.kd_range, scene.push_range, scene.lateral_range])
    goal = jnp.asarray([scene.goal_x, 0.0], jnp.float32)

    def policy(design, obs, t):
        kp, kd, push, lateral = lo + (hi - lo) * design
        p, b, pv = obs[0:2], obs[2:4], obs[9:11]  # qpos: paddle (2), box (3 + 4); qvel: paddle (2), ...
        e = goal - b
        dist = jnp.sqrt(jnp.sum(e**2) + 1e-8)
        along = e / dist
        normal = jnp.stack([-along[1], along[0]])
        err = b - 0.065 * along - p  # to the point behind the box
        f = kp * err - kd * pv + push * along * jnp.tanh(dist / 0.05) + lateral * jnp.dot(err, normal) * normal
        return jnp.clip(f, -1.0, 1.0)

    def ratios(traj):
        end = traj.body("box").xpos[-1]
        return (scene.reach - end[0]) / 0.1 + 1.0, jnp.abs(end[1]) / scene.lateral_tol

    def outcome(traj):
        short, off = ratios(traj)
        return jnp.where(off >= 1.0, 2, jnp.where(short >= 1.0, 1, 0))

    return mrx.build(
        PUSH_BOX_XML,
        policy=policy,
        design_prior=priors.SmoothUniform(0.0, 1.0, (4,), sharpness=scene.sharpness),
        perturbations=[
            mrx.body_mass("box", u(*scene.box_mass_scale), name="box_mass"),
            mrx.geom_friction("floor", u(*scene.floor_friction_scale), name="floor_friction"),
            mrx.geom_friction("paddle", u(*scene.paddle_friction_scale), name="paddle_friction"),
            mrx.initial_qpos("py", priors.Normal(0.0, 1.0, ()), name="offset0", unit=scene.offset0_std),
            mrx.push(
                "box",
                priors.Normal(0.0, 1.0, (2,)),
                start=scene.shove_start,
                duration=scene.shove_duration,
                name="shove",
                unit=scene.shove_std,
            ),
        ],
        cost=lambda traj: jnp.minimum(jnp.maximum(*ratios(traj)), CAP),
        margin=lambda traj: jnp.maximum(*ratios(traj)) - 1.0,
        outcome=outcome,
        outcomes=("delivered", "short", "off_line"),
        duration=scene.duration,
        failure_level=1.0,
        chunk=chunk,
        name="push-box",
    )
