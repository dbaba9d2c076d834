"""``cartpole-lqr`` and ``walker-stand``: dm-control suite models on the MJX builder.

See :mod:`mjx_robust.systems.suite.scenes` for the scenes, controllers, priors and failures; the
problems are built by :func:`mjx_robust.mjx.build` and validated on CPU MuJoCo by
:func:`mjx_robust.mjx.validate_designs`. Importing this module does not import MuJoCo.
"""

from __future__ import annotations

import dataclasses

from mjx_robust.errors import ConfigError
from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.suite.scenes import CartpoleScene, WalkerScene, cartpole_system, walker_system

__all__ = ["SCENARIOS", "CartpoleParams", "WalkerParams", "system_of"]


def _check(p) -> None:
    if p.cpu_substeps < 1:
        raise ConfigError(f"{type(p).__name__}: cpu_substeps must be >= 1; got {p.cpu_substeps}")
    if p.record_episodes < 0:
        raise ConfigError(f"{type(p).__name__}: record_episodes must be >= 0; got {p.record_episodes}")
    if p.physics_chunk < 1:
        raise ConfigError(f"{type(p).__name__}: physics_chunk must be >= 1; got {p.physics_chunk}")


@dataclasses.dataclass(frozen=True)
class CartpoleParams:
    """``cartpole-lqr``'s parameters: ``scene.*`` (:class:`CartpoleScene`) and the back ends'."""

    scene: CartpoleScene = CartpoleScene()
    cpu_substeps: int = 1  # CPU MuJoCo steps per control step in validation (1: MJX's discretisation)
    record_episodes: int = 2  # failures drawn per population (before / after), highest cost first
    physics_chunk: int = 16  # lanes per compiled episode call (host call on CPU)

    def __post_init__(self) -> None:
        _check(self)


@dataclasses.dataclass(frozen=True)
class WalkerParams:
    """``walker-stand``'s parameters: ``scene.*`` (:class:`WalkerScene`) and the back ends'."""

    scene: WalkerScene = WalkerScene()
    cpu_substeps: int = 1
    record_episodes: int = 2
    physics_chunk: int = 16

    def __post_init__(self) -> None:
        _check(self)


def system_of(params):
    """The :class:`~mjx_robust.mjx.MjxSystem` of a parameter set (built once per configuration)."""

    if isinstance(params, CartpoleParams):
        return cartpole_system(params.scene, params.physics_chunk)
    if isinstance(params, WalkerParams):
        return walker_system(params.scene, params.physics_chunk)
    raise ConfigError(f"suite scenarios take CartpoleParams or WalkerParams; got {type(params).__name__}")


def _problem(params):
    return system_of(params).problem


_RUN = {
    # gains in their own units: the paper's tau_x = 1e-2 moves a multiplier in [0, 2] by 0.14 per step
    "rounds": 10,
    "substeps": 5,
    "n_designs": 8,
    "n_failures": 8,
    "step_size_design": 1e-3,
    "step_size_failure": 1e-3,
    "quench_rounds": 0,
    "tempering": 10.0,
    "grad_clip": 10.0,
    "test_samples": 64,
    "stress_samples": 1000,
    "stress_batch": 256,
}
_SMOKE = {
    "rounds": 1,
    "substeps": 1,
    "n_designs": 2,
    "n_failures": 2,
    "test_samples": 4,
    "before_rounds": 0,
    "stress_samples": 8,
    "stress_batch": 8,
    "record_episodes": 1,
    "physics_chunk": 4,
}

SCENARIOS = [
    ScenarioSpec(
        name="cartpole-lqr",
        description="dm-control's cart-pole (MJX builder): LQR gain multipliers vs masses, damping, motor, initial state, a push",
        failure="J >= 1: the pole leans past 0.5 rad or the cart leaves +-1.6 m",
        params=CartpoleParams(),
        make_problem=_problem,
        dims=lambda p: (4, 7),
        run=dict(_RUN),
        record="mjx_robust.systems.suite.record:record",
        validate="mjx_robust.systems.suite.validate:validate",
        smoke={**_SMOKE, "duration": 0.2, "integrator": "euler"},
    ),
    ScenarioSpec(
        name="walker-stand",
        description="dm-control's planar walker stands (MJX builder): PD + ankle balance gains vs torso mass, foot friction, motors, a push",
        failure="J >= 1: the torso pitches past 0.5 rad or drops 0.25 m",
        params=WalkerParams(),
        make_problem=_problem,
        dims=lambda p: (4, 10),
        run={**_RUN, "step_size_design": 1e-3, "step_size_failure": 1e-3},
        record="mjx_robust.systems.suite.record:record",
        validate="mjx_robust.systems.suite.validate:validate",
        smoke={**_SMOKE, "duration": 0.05},
    ),
]
