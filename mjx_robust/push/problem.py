"""The push-franka problem: building it from plain parameters, and its cost ``J(x, y)``.

``make_push(params)`` returns a :class:`PushSetup` (scene, episode, policy and prior) and the
:class:`~mjx_robust.problem.Problem` whose cost runs one MJX episode per ``(x, y)``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Any

from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem
from mjx_robust.push.control import ControllerConfig
from mjx_robust.push.episode import PushEpisode, TaskConfig
from mjx_robust.push.policy import ObjectPrior, PolicyConfig, design_prior, plan
from mjx_robust.push.scene import ObjectParams, PushScene, SceneConfig, scene

__all__ = ["DEFAULT_PARAMS", "PushSetup", "make_push", "make_problem", "FAILURE_LEVEL"]

#: ``J >= 1``: the object tipped or did not move far enough.
FAILURE_LEVEL = 1.0

#: The scenario's parameters (plain data, SI units).
DEFAULT_PARAMS: dict[str, Any] = {
    # MJX physics (rollouts and gradients)
    "timestep": 0.01,  # s
    "solver": "newton",  # cg | newton (see mjx_robust.push.scene.SceneConfig)
    # 10, not 5: at 5 Newton iterations a low-friction object (mu < 0.25) slid off the pusher and
    # tumbled (tilt > 100 deg) where the accurate CPU solve (2 ms, 100 iterations) and MuJoCo at
    # 10 ms with 10 or more iterations had it clear: 4 of 60 validation objects; 0 of 60 at 10
    "solver_iterations": 10,
    "ls_iterations": 8,
    # episode phases (s)
    "t_descend": 0.3,
    "t_push": 0.5,
    "t_coast": 0.2,
    # failure definition
    "clear_distance": 0.05,  # m
    "tip_angle_deg": 20.0,
    # priors (the paper's; a bottle would rather be r ~ 0.03-0.05 m: see models/README.md)
    "height_low": 0.1,
    "height_high": 0.2,
    "radius_low": 0.1,
    "radius_high": 0.25,
    "mass_low": 0.1,
    "mass_high": 1.0,
    "friction_low": 0.1,
    "friction_high": 1.0,
    "com_low": 0.1,  # fraction of h
    "com_high": 0.9,
    "obs_noise_h": 0.1,  # m
    "obs_noise_r": 0.1,  # m
    # policy
    "hidden": 32,
    # steepness of the U(-1, 1) prior's walls on every weight (SmoothUniform sharpness, per box
    # width): 4 = the density halves at +-1 and falls by e every 0.5 beyond. With 50 (sharp walls)
    # a MALA proposal at tau = 1e-2 (noise 0.14 per weight) leaves the box in one of the 1,218
    # weights almost surely: acceptance 2e-12 on the prior alone, 0 in a CPU run (benchmarks/push.md)
    "design_wall_sharpness": 4.0,
    "z_min": 0.02,
    "z_max": 0.22,
    "f_min": 1.0,
    "f_max": 25.0,
    # CPU MuJoCo validation (accurate settings)
    "cpu_timestep": 0.002,  # s
    "cpu_iterations": 100,
    "cpu_ls_iterations": 50,
    # recording
    "record_episodes": 4,  # failure chains drawn per population (before / after), highest cost first
}


@dataclasses.dataclass(frozen=True)
class PushSetup:
    scene: PushScene
    episode: PushEpisode
    policy: PolicyConfig
    prior: ObjectPrior
    params: Mapping[str, Any]

    def plan(self, x, y):
        """``(z_push, F)`` of design ``x`` for the observations in ``y``."""
        return plan(x, y[5], y[6], self.policy)

    def cost(self, x, y):
        z, f = self.plan(x, y)
        return self.episode.cost((z, f), ObjectParams(*(y[i] for i in range(5))))


@functools.lru_cache(maxsize=8)
def _episode(scene_cfg: SceneConfig, controller: ControllerConfig, task: TaskConfig) -> PushEpisode:
    return PushEpisode(scene(scene_cfg), controller, task)


def make_push(params: Mapping[str, Any]) -> PushSetup:
    p = {**DEFAULT_PARAMS, **dict(params)}
    unknown = set(p) - set(DEFAULT_PARAMS)
    if unknown:
        raise ConfigError(f"push-franka: unknown parameters {sorted(unknown)}")
    scene_cfg = SceneConfig(
        timestep=float(p["timestep"]),
        solver=str(p["solver"]),
        iterations=int(p["solver_iterations"]),
        ls_iterations=int(p["ls_iterations"]),
    )
    try:
        controller = ControllerConfig(t_descend=float(p["t_descend"]), t_push=float(p["t_push"]), t_coast=float(p["t_coast"]))
    except ConfigError as exc:
        raise ConfigError(f"push-franka: {exc}") from exc
    task = TaskConfig(clear_distance=float(p["clear_distance"]), tip_angle_deg=float(p["tip_angle_deg"]))
    policy = PolicyConfig(
        hidden=int(p["hidden"]), z_min=float(p["z_min"]), z_max=float(p["z_max"]), f_min=float(p["f_min"]), f_max=float(p["f_max"])
    )
    prior = ObjectPrior(
        height=(float(p["height_low"]), float(p["height_high"])),
        radius=(float(p["radius_low"]), float(p["radius_high"])),
        mass=(float(p["mass_low"]), float(p["mass_high"])),
        friction=(float(p["friction_low"]), float(p["friction_high"])),
        com=(float(p["com_low"]), float(p["com_high"])),
        obs_noise_h=float(p["obs_noise_h"]),
        obs_noise_r=float(p["obs_noise_r"]),
    )
    for name in ("cpu_timestep",):
        if not 0 < float(p[name]) <= 0.02:
            raise ConfigError(f"push-franka: {name} must be in (0, 0.02] s; got {p[name]}")
    if not float(p["design_wall_sharpness"]) > 0:
        raise ConfigError(f"push-franka: design_wall_sharpness must be > 0; got {p['design_wall_sharpness']}")
    if int(p["record_episodes"]) < 0:
        raise ConfigError(f"push-franka: record_episodes must be >= 0; got {p['record_episodes']}")
    return PushSetup(scene=scene(scene_cfg), episode=_episode(scene_cfg, controller, task), policy=policy, prior=prior, params=p)


def make_problem(params: Mapping[str, Any]) -> Problem:
    setup = make_push(params)
    return Problem(
        cost=setup.cost,
        design_prior=design_prior(setup.policy, sharpness=float(setup.params["design_wall_sharpness"])),
        failure_prior=setup.prior,
        failure_level=FAILURE_LEVEL,
        name="push-franka",
    )
