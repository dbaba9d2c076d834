"""Two dm-control suite scenes on the builder: the cart-pole (LQR) and the planar walker standing (PD).

Neither model was written here: both are the XML files the ``dm-control`` package ships
(``dm_control/suite/cartpole.xml``, ``walker.xml``), loaded unchanged except that the cart-pole's
``energy`` flag, which MJX does not implement, is switched off (it only computes energies for
the suite's rewards).

**cartpole-lqr.** The balance task: the pole starts near upright. The controller is
``u = -(g * K) s`` on ``s = (x, theta, xdot, thetadot)`` clipped to the motor's ``[-1, 1]``
(x 10 N of gear), with ``K`` the discrete LQR gain of the nominal model at the upright
(:func:`mjx_robust.mjx.lqr_gain`) and the design ``g`` (4,) a per-state multiplier of it
in ``[0, 4]``. Exogenous (each coordinate of ``y`` of scale about 1: the initial state and the
push are standard normals times their scale, the damping a fraction of its range): pole and cart mass, hinge damping, the motor's strength, the initial
angle and angular velocity, and a push on the pole. Failure: the pole leans more than
``fall_angle`` at some step ("fell"), or the cart leaves ``+-track`` ("off_track").
``J = max_t max(|theta| / fall_angle, |x| / track)``, capped at 3; failure iff J >= 1.

**walker-stand.** The planar walker (dm-control's) stands still from its upright ``qpos0``,
feet on the floor. The controller is a joint PD towards that posture plus a balance term at
the ankles, ``tau = kp (0 - q) - kd qdot + [ankles] (kb pitch + db pitch_rate)``, divided by
the gear and clipped to ``[-1, 1]``; the design is ``(kp, kd, kb, db)``, each as its fraction of
its range (``kp = kp_lo + (kp_hi - kp_lo) x_0``, ...).
Exogenous: torso mass, foot friction, the strength of each leg's motors, and a push on the
torso. Failure: the torso pitches more than ``fall_pitch`` or drops more than ``fall_drop``
below its standing height ("fell"); ``J = max_t max(|pitch| / fall_pitch, drop / fall_drop)``,
capped at 3.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os

import jax.numpy as jnp
import numpy as np

from mjx_robust import mjx as mrx
from mjx_robust import priors
from mjx_robust.errors import ConfigError
from mjx_robust.priors import SmoothUniform

__all__ = ["suite_xml", "CartpoleScene", "WalkerScene", "cartpole_system", "walker_system", "CAP"]

#: the cost's ceiling (a fallen pole or body): J = min(J, CAP)
CAP = 3.0


def suite_xml(name: str) -> str:
    """The path of ``dm_control/suite/<name>.xml`` (the dm-control package's own file)."""
    try:
        import dm_control
    except ImportError as exc:  # pragma: no cover - a dependency
        raise ConfigError("the dm-control package is needed for the suite scenes (pip install dm-control)") from exc
    path = os.path.join(os.path.dirname(dm_control.__file__), "suite", f"{name}.xml")
    if not os.path.isfile(path):
        raise ConfigError(f"dm-control ships no suite model {name}.xml at {path}")
    return path


def _positive(obj, *names):
    for n in names:
        v = getattr(obj, n)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{type(obj).__name__}: {n} must be a finite number > 0; got {v}")


def _interval(obj, name, lo_bound=0.0):
    lo, hi = getattr(obj, name)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo_bound <= lo < hi):
        raise ConfigError(f"{type(obj).__name__}: {name} must be (low, high) with {lo_bound} <= low < high; got {(lo, hi)}")


def no_energy(spec) -> None:
    """``edit=`` for the builder: switch off the ``energy`` flag (not implemented in MJX)."""
    import mujoco

    spec.option.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)


def _uniform(lo, hi, sharpness):
    return SmoothUniform(float(lo), float(hi), (), sharpness=sharpness)


@dataclasses.dataclass(frozen=True)
class CartpoleScene:
    """The cart-pole's episode, controller, exogenous ranges and failure (SI units)."""

    duration: float = 3.0  # s (300 steps of the model's 0.01 s, RK4)
    fall_angle: float = 0.5  # rad: the pole fell if it leaned further
    track: float = 1.6  # m: the cart must stay within +-track (the rail's limit is 1.8)
    q_weights: tuple[float, float, float, float] = (1.0, 10.0, 0.1, 0.1)  # LQR state weights (x, theta, xdot, thetadot)
    r_weight: float = 1.0  # LQR control weight (ctrl units)
    gain_range: tuple[float, float] = (0.0, 4.0)  # the design: per-state multiplier of the LQR gain
    pole_mass_scale: tuple[float, float] = (0.7, 2.0)  # x the model's 0.1 kg
    cart_mass_scale: tuple[float, float] = (0.5, 1.5)  # x 1 kg
    hinge_damping_max: float = 0.05  # N m s/rad, hinge damping ~ U(0, max) (the model's: 2e-6)
    motor_scale: tuple[float, float] = (0.7, 1.2)  # x the motor's gain
    angle0_std: float = 0.05  # rad, initial pole angle ~ N(0, std)
    angvel0_std: float = 0.2  # rad/s
    push_start: float = 1.0  # s
    push_duration: float = 0.2  # s
    push_std: float = 0.7  # N, horizontal push on the pole's centre of mass ~ N(0, std)
    sharpness: float = 50.0  # SmoothUniform wall steepness of the ranges above
    integrator: str = "model"  # "model": the XML's RK4; "euler": Euler steps (a smaller program to compile, tests)

    def __post_init__(self) -> None:
        if self.integrator not in ("model", "euler"):
            raise ConfigError(f"CartpoleScene: integrator must be 'model' or 'euler'; got {self.integrator!r}")
        _positive(
            self, "duration", "fall_angle", "track", "r_weight", "angle0_std", "angvel0_std", "push_duration", "push_std", "sharpness"
        )
        _positive(self, "hinge_damping_max")
        for n in ("gain_range", "pole_mass_scale", "cart_mass_scale", "motor_scale"):
            _interval(self, n)
        if self.push_start < 0:
            raise ConfigError(f"CartpoleScene: push_start must be >= 0; got {self.push_start}")
        if len(self.q_weights) != 4 or min(self.q_weights) < 0:
            raise ConfigError(f"CartpoleScene: q_weights must be 4 numbers >= 0; got {self.q_weights}")


@dataclasses.dataclass(frozen=True)
class WalkerScene:
    """The standing walker's episode, controller box, exogenous ranges and failure (SI units)."""

    duration: float = 1.0  # s (400 steps of the model's 2.5 ms)
    fall_pitch: float = 0.5  # rad: fell if the torso pitched further
    fall_drop: float = 0.25  # m: fell if the torso dropped further below its standing height
    kp_range: tuple[float, float] = (20.0, 300.0)  # N m/rad, joint stiffness
    kd_range: tuple[float, float] = (1.0, 30.0)  # N m s/rad
    kb_range: tuple[float, float] = (-100.0, 100.0)  # N m/rad, ankle torque per rad of torso pitch
    db_range: tuple[float, float] = (-20.0, 20.0)  # N m s/rad
    torso_mass_scale: tuple[float, float] = (0.7, 1.5)
    foot_friction_scale: tuple[float, float] = (0.3, 1.5)  # x the model's 0.7
    motor_scale: tuple[float, float] = (0.6, 1.2)  # each leg's motors
    push_start: float = 0.2  # s
    push_duration: float = 0.2  # s
    push_std: float = 30.0  # N, horizontal push on the torso ~ N(0, std)
    sharpness: float = 50.0

    def __post_init__(self) -> None:
        _positive(self, "duration", "fall_pitch", "fall_drop", "push_duration", "push_std", "sharpness")
        for n in ("kp_range", "kd_range", "torso_mass_scale", "foot_friction_scale", "motor_scale"):
            _interval(self, n)
        for n in ("kb_range", "db_range"):
            _interval(self, n, lo_bound=-math.inf)
        if self.push_start < 0:
            raise ConfigError(f"WalkerScene: push_start must be >= 0; got {self.push_start}")


def _peak(ratio_a, ratio_b):
    j = jnp.max(jnp.maximum(ratio_a, ratio_b))
    return jnp.minimum(j, CAP), j - 1.0


# -- cart-pole ---------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=4)
def cartpole_system(scene: CartpoleScene, chunk: int = 16):
    """The cart-pole :class:`~mjx_robust.mjx.MjxSystem` of ``scene`` (built once per configuration)."""

    path = suite_xml("cartpole")

    def edit(spec):
        no_energy(spec)
        if scene.integrator == "euler":
            import mujoco

            spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER

    nominal = mrx.load_model(path, edit=edit)
    k_lqr = mrx.lqr_gain(nominal, np.zeros(2), np.zeros(1), scene.q_weights, [scene.r_weight])  # (1, 4)
    k_lqr = jnp.asarray(k_lqr[0], jnp.float32)
    u = functools.partial(_uniform, sharpness=scene.sharpness)

    def policy(gain, obs, t):
        return jnp.clip(-jnp.dot(gain * k_lqr, obs), -1.0, 1.0)[None]

    def ratios(traj):
        return jnp.abs(traj.qpos[:, 1]) / scene.fall_angle, jnp.abs(traj.qpos[:, 0]) / scene.track

    def cost(traj):
        return _peak(*ratios(traj))[0]

    def margin(traj):
        return _peak(*ratios(traj))[1]

    def outcome(traj):
        a, x = ratios(traj)
        fell, off = jnp.max(a) >= 1.0, jnp.max(x) >= 1.0
        return jnp.where(fell, 1, jnp.where(off, 2, 0))

    lo, hi = scene.gain_range
    std_normal = priors.Normal(0.0, 1.0, ())
    return mrx.build(
        path,
        edit=edit,
        policy=policy,
        design_prior=priors.SmoothUniform(lo, hi, (4,), sharpness=scene.sharpness),
        perturbations=[
            mrx.body_mass("pole_1", u(*scene.pole_mass_scale), name="pole_mass"),
            mrx.body_mass("cart", u(*scene.cart_mass_scale), name="cart_mass"),
            mrx.joint_damping("hinge_1", u(0.0, 1.0), name="hinge_damping", unit=scene.hinge_damping_max),
            mrx.actuator_gain("slide", u(*scene.motor_scale), name="motor"),
            mrx.initial_qpos("hinge_1", std_normal, name="angle0", unit=scene.angle0_std),
            mrx.initial_qvel("hinge_1", std_normal, name="angvel0", unit=scene.angvel0_std),
            mrx.push(
                "pole_1",
                priors.Normal(0.0, 1.0, (1,)),
                start=scene.push_start,
                duration=scene.push_duration,
                name="push",
                unit=scene.push_std,
            ),
        ],
        cost=cost,
        margin=margin,
        outcome=outcome,
        outcomes=("balanced", "fell", "off_track"),
        duration=scene.duration,
        failure_level=1.0,
        chunk=chunk,
        name="cartpole-lqr",
    )


# -- walker --------------------------------------------------------------------------------------------

_WALKER_JOINTS = ("right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle")
_WALKER_GEAR = np.array([100.0, 50.0, 20.0, 100.0, 50.0, 20.0], np.float32)
_ANKLES = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 1.0], np.float32)


@functools.lru_cache(maxsize=4)
def walker_system(scene: WalkerScene, chunk: int = 16):
    """The standing walker's :class:`~mjx_robust.mjx.MjxSystem` (built once per configuration)."""

    path = suite_xml("walker")
    u = functools.partial(_uniform, sharpness=scene.sharpness)
    lo = np.array([scene.kp_range[0], scene.kd_range[0], scene.kb_range[0], scene.db_range[0]])
    hi = np.array([scene.kp_range[1], scene.kd_range[1], scene.kb_range[1], scene.db_range[1]])

    def policy(design, obs, t):
        q, qd = obs[3:9], obs[12:18]
        pitch, pitch_rate = obs[2], obs[11]
        kp, kd, kb, db = (lo + (hi - lo) * design).astype(jnp.float32)
        tau = -kp * q - kd * qd + _ANKLES * (kb * pitch + db * pitch_rate)
        return jnp.clip(tau / _WALKER_GEAR, -1.0, 1.0)

    def ratios(traj):
        return jnp.abs(traj.qpos[:, 2]) / scene.fall_pitch, -traj.qpos[:, 0] / scene.fall_drop

    def cost(traj):
        return _peak(*ratios(traj))[0]

    def margin(traj):
        return _peak(*ratios(traj))[1]

    def outcome(traj):
        return jnp.where(margin(traj) >= 0, 1, 0)

    legs = [mrx.actuator_gain(a, u(*scene.motor_scale), name=f"{a}_motor") for a in _WALKER_JOINTS]
    return mrx.build(
        path,
        policy=policy,
        design_prior=priors.SmoothUniform(0.0, 1.0, (4,), sharpness=scene.sharpness),
        perturbations=[
            mrx.body_mass("torso", u(*scene.torso_mass_scale), name="torso_mass"),
            mrx.geom_friction("right_foot", u(*scene.foot_friction_scale), name="right_foot_friction"),
            mrx.geom_friction("left_foot", u(*scene.foot_friction_scale), name="left_foot_friction"),
            *legs,
            mrx.push(
                "torso",
                priors.Normal(0.0, 1.0, (1,)),
                start=scene.push_start,
                duration=scene.push_duration,
                name="push",
                unit=scene.push_std,
            ),
        ],
        cost=cost,
        margin=margin,
        outcome=outcome,
        outcomes=("standing", "fell"),
        duration=scene.duration,
        failure_level=1.0,
        chunk=chunk,
        name="walker-stand",
    )
