"""Controller helpers: an MLP policy with its weight prior, and an LQR gain from CPU MuJoCo.

* :func:`mlp` returns ``(policy, design_prior)``: ``u = policy(weights, obs, t)`` is a tanh MLP
  whose output is mapped into each actuator's ``ctrlrange`` (``[-1, 1]`` where unlimited), the
  design is its list of ``{"w", "b"}`` layers with a smooth-uniform prior on every weight.
* :func:`lqr_gain` linearises the model about a state and control with MuJoCo's finite
  differences (``mjd_transitionFD``; an RK4 model is linearised with Euler steps) and solves the discrete Riccati equation (SciPy), giving
  ``K`` for ``u = u0 - K (s - s0)`` with ``s = (qpos-difference, qvel)``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from mjx_robust import priors
from mjx_robust.errors import ProblemError

__all__ = ["mlp", "lqr_gain"]


def mlp(mj_model, obs_dim: int, hidden: Sequence[int] = (32, 32), *, bound: float = 1.0, sharpness: float = 4.0):
    """A tanh MLP policy ``obs (obs_dim,) -> ctrl (nu,)`` and the prior of its weights.

    ``bound``: each weight's prior is ``SmoothUniform(-bound / sqrt(fan_in), +bound / sqrt(fan_in))``.
    """

    nu = int(mj_model.nu)
    if nu < 1:
        raise ProblemError("mlp: the model has no actuators")
    if int(obs_dim) < 1:
        raise ProblemError(f"mlp: obs_dim must be >= 1; got {obs_dim}")
    sizes = [int(obs_dim), *(int(h) for h in hidden), nu]
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        lim = bound / np.sqrt(a)
        layers.append(
            {
                "w": priors.SmoothUniform(-lim, lim, (a, b), sharpness=sharpness),
                "b": priors.SmoothUniform(-lim, lim, (b,), sharpness=sharpness),
            }
        )
    limited = np.asarray(mj_model.actuator_ctrllimited, bool)
    rng = np.asarray(mj_model.actuator_ctrlrange, np.float32)
    lo = np.where(limited, rng[:, 0], -1.0).astype(np.float32)
    hi = np.where(limited, rng[:, 1], 1.0).astype(np.float32)

    def policy(weights, obs, t):
        h = jnp.asarray(obs, jnp.float32)
        if h.shape != (sizes[0],):
            raise ProblemError(f"mlp policy: expected observations of shape ({sizes[0]},); got {h.shape}")
        for layer in weights:
            h = jnp.tanh(h @ layer["w"] + layer["b"])
        return lo + (hi - lo) * 0.5 * (h + 1.0)

    return policy, priors.Joint(layers)


def lqr_gain(mj_model, qpos: np.ndarray, ctrl: np.ndarray, q_weights: Sequence[float], r_weights: Sequence[float], eps: float = 1e-6):
    """The discrete-time LQR gain ``K`` (nu, 2 nv) of ``mj_model`` about ``(qpos, qvel = 0, ctrl)``."""

    import mujoco
    import scipy.linalg

    m = mj_model
    if int(m.opt.integrator) == int(mujoco.mjtIntegrator.mjINT_RK4):  # mjd_transitionFD has no RK4: linearise with Euler
        m = copy.copy(m)
        m.opt.integrator = int(mujoco.mjtIntegrator.mjINT_EULER)
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.ctrl[:] = ctrl
    mujoco.mj_forward(m, d)
    nx = 2 * m.nv + m.na
    a = np.zeros((nx, nx))
    b = np.zeros((nx, m.nu))
    mujoco.mjd_transitionFD(m, d, eps, True, a, b, None, None)
    q = np.diag(np.asarray(q_weights, float))
    r = np.diag(np.asarray(r_weights, float))
    if q.shape != (nx, nx) or r.shape != (m.nu, m.nu):
        raise ProblemError(f"lqr_gain: need {nx} state weights and {m.nu} control weights; got {len(q_weights)} and {len(r_weights)}")
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
