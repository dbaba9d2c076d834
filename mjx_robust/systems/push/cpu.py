"""The same episode on CPU MuJoCo (``mujoco.mj_step``), for validation and for drawing.

The controller is :func:`mjx_robust.systems.push.control.control_law` with ``numpy``, called between
``mj_step1`` (position and velocity stages) and ``mj_step2`` (actuation, constraint solve,
Euler update): the split the MJX episode makes inside its own step, so both back ends feed the
controller the same fresh quantities. Each object gets its own compiled model (the prism scaled by
``(r, r, h)`` through the mesh's ``scale``, see :meth:`PushScene.cpu_model`), which all the
designs replayed on that object share.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from mjx_robust.assets import LazyModule
from mjx_robust.systems.push.control import control_law
from mjx_robust.systems.push.episode import Outcome, PushEpisode, _base_x, _quat_tilt
from mjx_robust.systems.push.scene import ARM_DOFS, ObjectParams

mujoco = LazyModule("mujoco")  # imported when a model is built (see mjx_robust.assets.LazyModule)

__all__ = ["CpuSettings", "cpu_model", "run_cpu_episode", "CpuEpisode"]


@dataclasses.dataclass(frozen=True)
class CpuSettings:
    """CPU solver settings; ``None`` keeps the scene's (MJX's) value."""

    timestep: float | None = 0.002
    iterations: int | None = 100
    ls_iterations: int | None = 50
    tolerance: float | None = None  # None: MuJoCo's default (1e-8)
    solver: str | None = "newton"  # MuJoCo's default solver
    jacobian: str | None = "auto"

    @classmethod
    def like_mjx(cls) -> CpuSettings:
        """The MJX settings (the scene's timestep, solver, iterations and tolerance)."""
        return cls(timestep=None, iterations=None, ls_iterations=None, tolerance=None, solver=None, jacobian=None)


def cpu_model(episode: PushEpisode, obj: ObjectParams, settings: CpuSettings) -> mujoco.MjModel:
    return episode.scene.cpu_model(
        obj,
        timestep=settings.timestep,
        iterations=settings.iterations,
        ls_iterations=settings.ls_iterations,
        tolerance=settings.tolerance,
        solver=settings.solver,
        jacobian=settings.jacobian,
    )


@dataclasses.dataclass
class CpuEpisode:
    outcome: Outcome
    qpos: np.ndarray | None  # (steps, nq) after each step, when kept
    xpos: np.ndarray | None  # (steps, nbody, 3) body positions (drawing), when kept
    xquat: np.ndarray | None  # (steps, nbody, 4)
    timestep: float


def run_cpu_episode(
    episode: PushEpisode,
    model: mujoco.MjModel,
    plan: Sequence[float],
    obj: ObjectParams,
    *,
    n_steps: int | None = None,
    keep: bool = False,
    qpos0: np.ndarray | None = None,
) -> CpuEpisode:
    """Run one episode with ``mj_step`` on ``model`` (from :func:`cpu_model`)."""
    sc = episode.scene
    obj = ObjectParams(*(float(v) for v in obj))
    clipped = sc.clip_object(ObjectParams(*(np.float32(v) for v in obj)))
    h = float(clipped.h)
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(sc.initial_qpos(ObjectParams(*(float(v) for v in clipped))), dtype=float) if qpos0 is None else qpos0
    dt = float(model.opt.timestep)
    steps = int(round(episode.controller.duration / dt)) if n_steps is None else int(n_steps)
    k0 = sc.qpos_object
    x_start = float(_base_x(np, data.qpos[k0 : k0 + 3], data.qpos[k0 + 3 : k0 + 7], h))
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    mass = np.zeros((model.nv, model.nv))
    n = ARM_DOFS
    z_push, force = float(plan[0]), float(plan[1])
    consts, cfg = episode.consts, episode.controller
    tilt_max = 0.0
    qpos = np.zeros((steps, model.nq)) if keep else None
    xpos = np.zeros((steps, model.nbody, 3)) if keep else None
    xquat = np.zeros((steps, model.nbody, 4)) if keep else None
    for k in range(steps):
        mujoco.mj_step1(model, data)
        tip = data.site_xpos[sc.site_tip].copy()
        rot = data.site_xmat[sc.site_tip].reshape(3, 3)
        mujoco.mj_jac(model, data, jacp, jacr, tip, sc.body_hand)
        mujoco.mj_fullM(model, data, mass)
        data.ctrl[:] = control_law(
            np,
            k * dt,
            z_push,
            force,
            tip,
            rot,
            jacp[:, :n],
            jacr[:, :n],
            mass[:n, :n],
            data.qpos[:n],
            data.qvel[:n],
            data.qfrc_bias[:n],
            consts,
            cfg,
        )
        mujoco.mj_step2(model, data)
        tilt_max = max(tilt_max, float(_quat_tilt(np, data.qpos[k0 + 3 : k0 + 7])))
        if keep:
            qpos[k] = data.qpos
    if keep:  # body poses of each state, on a separate MjData (the episode's data stays untouched)
        pose = mujoco.MjData(model)
        for k in range(steps):
            pose.qpos[:] = qpos[k]
            mujoco.mj_kinematics(model, pose)
            xpos[k] = pose.xpos
            xquat[k] = pose.xquat
    x_end = _base_x(np, data.qpos[k0 : k0 + 3], data.qpos[k0 + 3 : k0 + 7], h)
    return CpuEpisode(Outcome(tilt=tilt_max, displacement=float(x_end - x_start)), qpos, xpos, xquat, dt)
