"""The push family's set-up: :class:`PushParams` (the default configuration), the scene, episode,
policy and prior of a parameter set (:func:`make_push`) and its :class:`~mjx_robust.problem.Problem`
(the scenario is in :mod:`mjx_robust.systems.push.scenarios`). Importing this module does not
import MuJoCo."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any

from mjx_robust.config import override
from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem
from mjx_robust.systems.push.control import ControllerConfig
from mjx_robust.systems.push.cpu import CpuSettings
from mjx_robust.systems.push.episode import PushEpisode, TaskConfig
from mjx_robust.systems.push.policy import ObjectPrior, PolicyConfig, design_prior, plan
from mjx_robust.systems.push.scene import ObjectParams, PushScene, SceneConfig, scene

__all__ = ["PushParams", "PushSetup", "push_params", "make_push", "make_problem", "FAILURE_LEVEL"]

#: ``J >= 1``: the object tipped or did not move far enough.
FAILURE_LEVEL = 1.0


@dataclasses.dataclass(frozen=True)
class PushParams:
    """The push-franka scenario's parameters (SI units); the defaults are the scenario's.

    * ``scene``: MJX physics (timestep, Newton solver with 10 iterations: at 5 a low-friction
      object, mu < 0.25, slid off the pusher and tumbled where the accurate CPU solve had it
      clear, 4 of 60 validation objects; 0 of 60 at 10) and geometry;
    * ``controller``: the pushing controller's gains and phases (t_descend, t_push, t_coast);
    * ``task``: the failure definition (clear_distance, tip_angle_deg);
    * ``policy``: the planning MLP and the feasible plan box;
    * ``objects``: the object prior (the paper's ranges; a bottle would rather be r ~ 0.03-0.05 m,
      see models/README.md);
    * ``cpu``: CPU MuJoCo's accurate settings for validation.
    """

    scene: SceneConfig = SceneConfig()
    controller: ControllerConfig = ControllerConfig()
    task: TaskConfig = TaskConfig()
    policy: PolicyConfig = PolicyConfig()
    objects: ObjectPrior = ObjectPrior()
    cpu: CpuSettings = CpuSettings()
    # steepness of the U(-1, 1) prior's walls on every weight (SmoothUniform sharpness, per box
    # width): 4 = the density halves at +-1 and falls by e every 0.5 beyond. With 50 (sharp walls)
    # a MALA proposal at tau = 1e-2 (noise 0.14 per weight) leaves the box in one of the 1,218
    # weights almost surely: acceptance 2e-12 on the prior alone, 0 in a CPU run (benchmarks/push)
    design_wall_sharpness: float = 4.0
    record_episodes: int = 4  # failure chains drawn per population (before / after), highest cost first

    def __post_init__(self) -> None:
        if self.cpu.timestep is not None and not 0 < self.cpu.timestep <= 0.02:
            raise ConfigError(f"push-franka: cpu.timestep must be in (0, 0.02] s; got {self.cpu.timestep}")
        if not (math.isfinite(self.design_wall_sharpness) and self.design_wall_sharpness > 0):
            raise ConfigError(f"push-franka: design_wall_sharpness must be > 0; got {self.design_wall_sharpness}")
        if self.record_episodes < 0:
            raise ConfigError(f"push-franka: record_episodes must be >= 0; got {self.record_episodes}")


@dataclasses.dataclass(frozen=True)
class PushSetup:
    scene: PushScene
    episode: PushEpisode
    policy: PolicyConfig
    prior: ObjectPrior
    params: PushParams

    def plan(self, x, y):
        """``(z_push, F)`` of design ``x`` for the observations in ``y``."""
        return plan(x, y[5], y[6], self.policy)

    def cost(self, x, y):
        z, f = self.plan(x, y)
        return self.episode.cost((z, f), ObjectParams(*(y[i] for i in range(5))))


@functools.lru_cache(maxsize=8)
def _episode(scene_cfg: SceneConfig, controller: ControllerConfig, task: TaskConfig) -> PushEpisode:
    return PushEpisode(scene(scene_cfg), controller, task)


def push_params(params: PushParams | Mapping[str, Any] | None = None) -> PushParams:
    """:class:`PushParams`, or the defaults with a mapping of overrides applied (``{"t_push": 0.4}``)."""
    if params is None:
        return PushParams()
    if isinstance(params, PushParams):
        return params
    if isinstance(params, Mapping):
        return override(PushParams(), params, what="push-franka")
    raise ConfigError(f"push-franka: parameters must be PushParams or a mapping; got {type(params).__name__}")


def make_push(params: PushParams | Mapping[str, Any] | None = None) -> PushSetup:
    """Scene, episode, policy and prior of a parameter set (builds the MJX scene)."""
    p = push_params(params)
    return PushSetup(scene=scene(p.scene), episode=_episode(p.scene, p.controller, p.task), policy=p.policy, prior=p.objects, params=p)


def make_problem(params: PushParams | Mapping[str, Any] | None = None):
    params = push_params(params)
    setup = make_push(params)
    return Problem(
        cost=setup.cost,
        design_prior=design_prior(setup.policy, sharpness=float(params.design_wall_sharpness)),
        failure_prior=setup.prior,
        failure_level=FAILURE_LEVEL,
        name="push-franka",
    )
