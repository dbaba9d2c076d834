"""The suite family's set-up: :class:`CartpoleParams`, :class:`WalkerParams`, :class:`FingerParams`
and :class:`PushBoxParams` (the default configurations) and the :class:`~mjx_robust.mjx.MjxSystem` / :class:`~mjx_robust.problem.Problem` of a
parameter set (the scenarios are in :mod:`mjx_robust.systems.suite.scenarios`). Importing this
module does not import MuJoCo."""

from __future__ import annotations

import dataclasses

from mjx_robust.errors import ConfigError
from mjx_robust.systems.suite.contact import FingerScene, PushBoxScene, finger_system, push_box_system
from mjx_robust.systems.suite.scenes import CartpoleScene, WalkerScene, cartpole_system, walker_system

__all__ = ["CartpoleParams", "WalkerParams", "FingerParams", "PushBoxParams", "system_of", "make_problem"]


def _check(p) -> None:
    if p.cpu_substeps < 1:
        raise ConfigError(f"{type(p).__name__}: cpu_substeps must be >= 1; got {p.cpu_substeps}")
    if p.record_episodes < 0:
        raise ConfigError(f"{type(p).__name__}: record_episodes must be >= 0; got {p.record_episodes}")
    if p.physics_chunk < 1:
        raise ConfigError(f"{type(p).__name__}: physics_chunk must be >= 1; got {p.physics_chunk}")


@dataclasses.dataclass(frozen=True)
class BackEnds:
    """The back ends' settings every suite scene's parameters share (the scene comes with each)."""

    cpu_substeps: int = 1  # CPU MuJoCo steps per control step in validation (1: MJX's discretisation)
    record_episodes: int = 2  # failures drawn per population (before / after), highest cost first
    physics_chunk: int = 16  # lanes per compiled episode call (host call on CPU)

    def __post_init__(self) -> None:
        _check(self)


@dataclasses.dataclass(frozen=True)
class CartpoleParams(BackEnds):
    """``cartpole-lqr``'s parameters: ``scene.*`` (:class:`CartpoleScene`) and the back ends'."""

    scene: CartpoleScene = CartpoleScene()


@dataclasses.dataclass(frozen=True)
class WalkerParams(BackEnds):
    """``walker-stand``'s parameters: ``scene.*`` (:class:`WalkerScene`) and the back ends'."""

    scene: WalkerScene = WalkerScene()


@dataclasses.dataclass(frozen=True)
class FingerParams(BackEnds):
    """``finger-turn``'s parameters: ``scene.*`` (:class:`~mjx_robust.systems.suite.contact.FingerScene`) and the back ends'."""

    scene: FingerScene = FingerScene()


@dataclasses.dataclass(frozen=True)
class PushBoxParams(BackEnds):
    """``push-box``'s parameters: ``scene.*`` (:class:`~mjx_robust.systems.suite.contact.PushBoxScene`) and the back ends'."""

    scene: PushBoxScene = PushBoxScene()


def system_of(params):
    """The :class:`~mjx_robust.mjx.MjxSystem` of a parameter set (built once per configuration)."""

    if isinstance(params, CartpoleParams):
        return cartpole_system(params.scene, params.physics_chunk)
    if isinstance(params, WalkerParams):
        return walker_system(params.scene, params.physics_chunk)
    if isinstance(params, FingerParams):
        return finger_system(params.scene, params.physics_chunk)
    if isinstance(params, PushBoxParams):
        return push_box_system(params.scene, params.physics_chunk)
    raise ConfigError(f"suite scenarios take CartpoleParams, WalkerParams, FingerParams or PushBoxParams; got {type(params).__name__}")


def make_problem(params):
    """The problem of a suite parameter set (its system's)."""
    return system_of(params).problem
