"""The CPU MuJoCo replay of a contact scene (finger-turn: dm-control's finger flicking its spinner)
catches a difference planted on the MJX side only: the spinner capsules' friction raised in the
mjx.Model (MuJoCo takes the larger of the two geoms' frictions, so the fingertip's contact with the
spinner grips harder), while the honest system agrees with CPU MuJoCo.

0.6 s episodes (60 steps of 10 ms): the fingertip reaches the spinner within about 0.2 s.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_robust.mjx import cpu
from mjx_robust.systems.suite.contact import FingerScene, finger_system

SCENE = FingerScene(duration=0.6)
DESIGN = jnp.asarray([0.5, 0.5, 0.5, 0.75, 0.8])


@pytest.fixture(scope="module")
def honest():
    return finger_system(SCENE, 4)


def test_the_cpu_replay_catches_a_friction_changed_on_the_mjx_side_only(honest):
    model = honest.mj_model
    ys = cpu.sample_exogenous(honest, jax.random.key(0), 4)
    caps = np.array([model.geom("cap1").id, model.geom("cap2").id])
    assert np.all(model.geom_friction[caps, 0] < 0.5)  # the fingertip's friction (0.4 to 1.2) is the contact's
    planted_model = honest.mjx_model.replace(geom_friction=honest.mjx_model.geom_friction.at[caps, 0].set(3.0))
    planted = dataclasses.replace(honest, mjx_model=planted_model, _cache={})
    t_cpu = cpu.cpu_trajectories(honest, DESIGN, ys)
    r_cpu = cpu.evaluate(honest, t_cpu)
    turned = t_cpu.qpos[:, -1, 2] - t_cpu.qpos[:, 0, 2]
    assert np.all(np.abs(turned) > 0.05), turned  # the finger touched and turned the spinner in every episode
    for system, close in ((honest, True), (planted, False)):
        t_mjx = cpu.mjx_trajectories(system, DESIGN, ys)
        table = cpu.compare(honest, r_cpu, cpu.evaluate(honest, t_mjx))
        gap = np.abs(t_mjx.qpos[:, -1, 2] - t_cpu.qpos[:, -1, 2])  # the spinner's final angle, rad
        if close:
            assert np.max(gap) < 1e-3 and table["cost_abs_diff"]["max"] < 1e-3, (gap, table["cost_abs_diff"])
        else:
            assert np.median(gap) > 0.02 and table["cost_abs_diff"]["median"] > 0.01, (gap, table["cost_abs_diff"])
