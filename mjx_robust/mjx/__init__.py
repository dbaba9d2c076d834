"""Bring your own MuJoCo model: an MJCF scene, a controller and named perturbations become a Problem.

>>> import mjx_robust as mr
>>> from mjx_robust import mjx as mrx
>>> from mjx_robust.systems.suite.scenes import no_energy, suite_xml
>>> system = mrx.build(
...     suite_xml("cartpole"), edit=no_energy,  # dm_control/suite/cartpole.xml, its energy flag off (MJX lacks it)
...     policy=lambda k, obs, t: -obs @ k, design_prior=mr.priors.Normal(0.0, 1.0, (4, 1)),
...     perturbations=[mrx.body_mass("pole_1", mr.priors.SmoothUniform(0.5, 2.0))],
...     cost=lambda traj: jnp.max(jnp.abs(traj.qpos[:, 1])), margin=lambda traj: jnp.max(jnp.abs(traj.qpos[:, 1])) - 0.5,
...     duration=3.0)
>>> system.problem          # an mjx_robust.Problem; its cost runs the MJX episode
>>> mrx.validate_designs(system, {"mine": design}, n=1000, seed=0)   # the same episodes on CPU MuJoCo

Modules: :mod:`~mjx_robust.mjx.builder` (:func:`build`, the episode, gradients),
:mod:`~mjx_robust.mjx.perturb` (the perturbations), :mod:`~mjx_robust.mjx.cpu` (CPU MuJoCo replay
and the agreement table), :mod:`~mjx_robust.mjx.control` (MLP and LQR helpers),
:mod:`~mjx_robust.mjx.record` (rerun drawing). Importing this package imports JAX but not MuJoCo.
"""

from mjx_robust.mjx.builder import FIELDS, MjxProblem, MjxSystem, State, Trajectory, build, load_model
from mjx_robust.mjx.control import lqr_gain, mlp
from mjx_robust.mjx.cpu import cpu_trajectories, mjx_trajectories, validate_designs
from mjx_robust.mjx.perturb import (
    Perturbation,
    actuator_gain,
    body_mass,
    geom_friction,
    initial_qpos,
    initial_qvel,
    joint_damping,
    model_field,
    push,
)

__all__ = [
    "FIELDS",
    "MjxProblem",
    "MjxSystem",
    "State",
    "Trajectory",
    "build",
    "load_model",
    "lqr_gain",
    "mlp",
    "cpu_trajectories",
    "mjx_trajectories",
    "validate_designs",
    "Perturbation",
    "actuator_gain",
    "body_mass",
    "geom_friction",
    "initial_qpos",
    "initial_qvel",
    "joint_damping",
    "model_field",
    "push",
]
