"""One pushing episode in MJX, its outcome, the cost, and exact gradients through the physics.

An episode takes a *plan* (push height ``z``, m; push force ``F``, N) and an *object*
(:class:`~mjx_robust.systems.push.scene.ObjectParams`), builds the object's MJX model functionally,
runs the controller of :mod:`mjx_robust.systems.push.control` for ``n_steps`` steps of ``mjx.step`` in
a ``lax.scan``, and measures two outcomes:

* ``tilt``: the largest tilt of the object's axis over the episode, as ``1 - cos(angle)``
  (``= 2 (q_x^2 + q_y^2)`` of its unit quaternion: smooth, unlike the angle at 0);
* ``displacement``: how far the centre of the object's base moved along the push (+x), m.

Cost (higher is worse; failure at ``J >= 1``)::

    J = max( min(tilt / (1 - cos(tip_angle)), 4),  2 - displacement / clear_distance )

The first term reaches 1 when the object tipped (its axis passed ``tip_angle``; it saturates at
4, about 41 degrees for the default 20, past which the object falls anyway), the second when it
did not move ``clear_distance`` (stuck, or missed: a push above the object's top). ``J`` is
continuous and differentiable almost everywhere, and never negative.

Gradients: MJX's constraint solver is a ``lax.while_loop`` (for ``iterations > 1``), which
reverse-mode autodiff cannot pass, while forward mode can. The physics only sees seven numbers
per episode (``z, F, h, r, m, mu, h_com``), so :meth:`PushEpisode.outcome_vjp` wraps the
episode in a ``jax.custom_vjp`` whose forward pass runs forward mode along the perturbed inputs
(two directions when only the design is differentiated, seven when the object is) and whose
backward pass multiplies the stored Jacobian by the cotangent. Reverse mode through the policy
network and the priors then composes with it, so ``jax.grad`` of the engine's log-densities is
exact (to float32 and the solver's tolerance).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from mjx_robust.assets import import_mjx
from mjx_robust.errors import ConfigError
from mjx_robust.systems.push.control import ControlConstants, ControllerConfig, control_law
from mjx_robust.systems.push.scene import ARM_DOFS, ObjectParams, PushScene

__all__ = ["TaskConfig", "Outcome", "PushEpisode", "cost_from_outcome", "classify", "OUTCOMES"]

#: Episode classes, in the order of their integer codes.
OUTCOMES = ("clear", "tipped", "stuck")


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """What counts as a failure."""

    clear_distance: float = 0.05  # m: the object must move at least this far along the push
    tip_angle_deg: float = 20.0  # the object tipped if its axis leaned further than this

    def __post_init__(self) -> None:
        if not (math.isfinite(self.clear_distance) and self.clear_distance > 0):
            raise ConfigError(f"push task: clear_distance must be > 0 m; got {self.clear_distance}")
        if not 0 < self.tip_angle_deg < 90:
            raise ConfigError(f"push task: tip_angle_deg must be in (0, 90); got {self.tip_angle_deg}")

    @property
    def tilt_level(self) -> float:
        return 1.0 - math.cos(math.radians(self.tip_angle_deg))


class Outcome(NamedTuple):
    tilt: Any  # max over the episode of 1 - cos(tilt angle)
    displacement: Any  # m, base centre along +x


#: The tipping term's ceiling (see the module doc).
TIP_CAP = 4.0


def cost_from_outcome(outcome: Outcome, task: TaskConfig):
    """``J = max(min(tilt / tilt_level, 4), 2 - displacement / clear_distance)``; failure at J >= 1."""
    xp = jnp if isinstance(outcome.tilt, jax.Array) else np
    tip = xp.minimum(outcome.tilt / task.tilt_level, TIP_CAP)
    return xp.maximum(tip, 2.0 - outcome.displacement / task.clear_distance)


def classify(outcome: Outcome, task: TaskConfig) -> np.ndarray:
    """0 = clear, 1 = tipped, 2 = stuck (tipping wins when both happen)."""
    tilt = np.asarray(outcome.tilt)
    disp = np.asarray(outcome.displacement)
    codes = np.where(disp < task.clear_distance, 2, 0)
    return np.where(tilt >= task.tilt_level, 1, codes).astype(np.int32)


def _quat_tilt(xp, quat):
    return 2.0 * (quat[..., 1] ** 2 + quat[..., 2] ** 2)


def _base_x(xp, pos, quat, h):
    """x of the base centre: body origin minus h/2 along the body's z axis."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    r02 = 2.0 * (x * z + w * y)
    return pos[..., 0] - 0.5 * h * r02


class PushEpisode:
    """The episode for a scene, controller and task (static configuration).

    One step is MuJoCo's ``mj_step`` split at its control point: position and velocity stages
    (kinematics, inertia, collisions, constraint rows, bias forces), then the controller reads
    the fresh quantities and sets ``ctrl``, then actuation, constrained acceleration and the
    Euler update. The CPU replay does the same with ``mj_step1`` / ``mj_step2``. Between steps
    only ``(qpos, qvel, qacc_warmstart)`` carries over; everything else is recomputed.
    """

    def __init__(self, scene: PushScene, controller: ControllerConfig | None = None, task: TaskConfig | None = None):
        mjx = import_mjx()

        self.scene = scene
        self.controller = controller or ControllerConfig()
        self.task = task or TaskConfig()
        dt = float(scene.mj_model.opt.timestep)
        self.timestep = dt
        self.n_steps = int(round(self.controller.duration / dt))
        if self.n_steps < 1:
            raise ConfigError(f"push episode: duration {self.controller.duration} s is shorter than one step of {dt} s")
        self.consts = ControlConstants(
            tip_start=np.asarray(scene.tip_start, np.float32),
            tool_rotation=np.asarray(scene.tool_rotation, np.float32),
            q_nominal=np.asarray(scene.q_nominal, np.float32),
            torque_limit=np.asarray(scene.torque_limit, np.float32),
        )
        self._data0 = mjx.make_data(scene.mjx_model)
        self._mjx = mjx
        # Compile-time structure (benchmarks/push/README.md, "Compile time"): the physics step,
        # its forward-mode (jvp) version and the two episode functions are jitted once per
        # episode object, so that every call site of an engine round (the samplers' value and
        # gradient, the log-densities, the test set) reuses one traced and lowered function
        # instead of tracing MJX's ~18,000-equation step again (30 s each on 2 cores).
        self._step_jit = jax.jit(self._step)
        self._step_jvp_jit = jax.jit(self._step_jvp)
        self._outcome_jit = jax.jit(self._outcome, static_argnames="n_steps")
        self._tangent_jit = jax.jit(self._outcome_and_tangent, static_argnames="n_steps")
        self._host_fns: dict = {}

    # -- one step ----------------------------------------------------------------
    def control(self, m, d, t, z_push, force):
        """The controller's torques from the position/velocity stages' results in ``d``."""
        sc = self.scene
        tip = d.site_xpos[sc.site_tip]
        rot = d.site_xmat[sc.site_tip].reshape(3, 3)
        jacp, jacr = self._mjx.jac(m, d, tip, sc.body_hand)
        n = ARM_DOFS
        mass = self._mjx.full_m(m, d)[:n, :n]  # the arm's block (the object is another tree)
        return control_law(
            jnp,
            t,
            z_push,
            force,
            tip,
            rot,
            jacp[:n].T,
            jacr[:n].T,
            mass,
            d.qpos[:n],
            d.qvel[:n],
            d.qfrc_bias[:n],
            self.consts,
            self.controller,
        )

    @staticmethod
    def _split(inputs):
        inputs = jnp.asarray(inputs, jnp.float32)
        return inputs[0], inputs[1], PushScene.clip_object(ObjectParams(*(inputs[i] for i in range(2, 7))))

    def initial_state(self, inputs):
        """``(qpos, qvel, qacc_warmstart)`` at the start, for ``inputs = (z, F, h, r, m, mu, h_com)``."""
        _, _, obj = self._split(inputs)
        nv = self.scene.mj_model.nv
        return (self.scene.initial_qpos(obj), jnp.zeros(nv, jnp.float32), jnp.zeros(nv, jnp.float32))

    def step(self, state, inputs, t):
        """One step from ``state`` at time ``t``; returns the new state and the object's tilt."""
        return self._step_jit(state, inputs, t)

    def _step_jvp(self, state, inputs, t, d_state, d_inputs):
        return jax.jvp(lambda s_, v_: self._step(s_, v_, t), (state, inputs), (d_state, d_inputs))

    def _step(self, state, inputs, t):
        mjx = self._mjx
        z_push, force, obj = self._split(inputs)
        m = self.scene.object_model(obj)
        qpos, qvel, warm = state
        d = self._data0.replace(qpos=qpos, qvel=qvel, qacc_warmstart=warm, time=t)
        d = mjx.fwd_position(m, d)
        d = mjx.fwd_velocity(m, d)
        d = d.replace(ctrl=self.control(m, d, t, z_push, force))
        d = mjx.fwd_actuation(m, d)
        d = mjx.fwd_acceleration(m, d)
        d = mjx.solve(m, d)
        d = mjx.euler(m, d)
        k0 = self.scene.qpos_object
        return (d.qpos, d.qvel, d.qacc_warmstart), _quat_tilt(jnp, d.qpos[k0 + 3 : k0 + 7])

    def _base(self, state, inputs):
        _, _, obj = self._split(inputs)
        k0 = self.scene.qpos_object
        qpos = state[0]
        return _base_x(jnp, qpos[k0 : k0 + 3], qpos[k0 + 3 : k0 + 7], obj.h)

    def _times(self, n_steps):
        steps = self.n_steps if n_steps is None else int(n_steps)
        return jnp.arange(steps, dtype=jnp.float32) * self.timestep

    # -- rollouts ----------------------------------------------------------------
    def rollout(self, plan, obj: ObjectParams, *, n_steps: int | None = None, keep_qpos: bool = False):
        """Run the episode; returns ``(Outcome, qpos after each step or None)`` (traceable)."""
        inputs = jnp.stack([jnp.asarray(v, jnp.float32) for v in (plan[0], plan[1], *obj)])
        s0 = self.initial_state(inputs)

        def body(carry, t):
            s, tilt_max = carry
            s, tilt = self.step(s, inputs, t)
            return (s, jnp.maximum(tilt_max, tilt)), (s[0] if keep_qpos else None)

        (s, tilt_max), traj = jax.lax.scan(body, (s0, jnp.zeros((), jnp.float32)), self._times(n_steps))
        return Outcome(tilt=tilt_max, displacement=self._base(s, inputs) - self._base(s0, inputs)), traj

    def outcome(self, inputs, *, n_steps: int | None = None):
        """The outcome as a 2-vector ``(tilt, displacement)`` of ``inputs = (z, F, h, r, m, mu, h_com)``."""
        return self._outcome_jit(jnp.asarray(inputs, jnp.float32), n_steps=n_steps)

    def _outcome(self, inputs, n_steps=None):
        inputs = jnp.asarray(inputs, jnp.float32)
        out, _ = self.rollout(inputs[:2], ObjectParams(*inputs[2:7]), n_steps=n_steps)
        return jnp.stack([out.tilt, out.displacement])

    def _outcome_and_tangent(self, inputs, direction, n_steps):
        """The outcome (2,) and its derivative along one direction (7,) -> (2,), forward mode."""
        s0, ds0 = jax.jvp(self.initial_state, (inputs,), (direction,))

        def body(carry, t):
            s, ds, tilt_max, dtilt_max = carry
            (s_new, tilt), (ds_new, dtilt) = self._step_jvp_jit(s, inputs, t, ds, direction)
            up = tilt > tilt_max
            return (s_new, ds_new, jnp.where(up, tilt, tilt_max), jnp.where(up, dtilt, dtilt_max)), None

        zero = jnp.zeros((), jnp.float32)
        (s, ds, tilt_max, dtilt_max), _ = jax.lax.scan(body, (s0, ds0, zero, zero), self._times(n_steps))

        def disp(s_end, s_start, v):
            return self._base(s_end, v) - self._base(s_start, v)

        d_val, d_dot = jax.jvp(disp, (s, s0, inputs), (ds, ds0, direction))
        return jnp.stack([tilt_max, d_val]), jnp.stack([dtilt_max, d_dot])

    def outcome_and_tangents(self, inputs, directions, *, n_steps: int | None = None):
        """Forward mode: the outcome (2,) and its derivatives along ``directions`` (k, 7) -> (k, 2).

        Each direction is its own lane of a ``vmap`` that recomputes the primal with it. Sharing
        one primal among the tangents (``vmap`` of ``jvp`` with an unbatched primal) is less work
        in principle, but XLA:CPU (jaxlib 0.10.2) ran that form of MJX's solver 20 to 500 times
        slower, erratically; tangents carried through the scan one step at a time (rather than
        ``jvp`` of the whole scan) also avoid a slow path of JAX's scan linearisation.
        """
        inputs = jnp.asarray(inputs, jnp.float32)
        directions = jnp.asarray(directions, jnp.float32)
        lanes = jnp.broadcast_to(inputs, directions.shape)
        values, tangents = jax.vmap(lambda v, e: self._tangent_jit(v, e, n_steps=n_steps))(lanes, directions)
        return values[0], tangents

    # -- the episode as one separately compiled host call (SceneConfig.physics_call) -------
    def uses_host_call(self) -> bool:
        mode = self.scene.config.physics_call
        if mode == "auto":
            return jax.default_backend() == "cpu"
        return mode == "host"

    def _lanes_fn(self, n_steps):
        """``fn(inputs (C, 7), directions (C, 7)) -> (outcomes (C, 2), tangents (C, 2))``, jitted once."""
        key = ("lanes", n_steps)
        fn = self._host_fns.get(key)
        if fn is None:
            fn = jax.jit(jax.vmap(lambda v, e: self._outcome_and_tangent(v, e, n_steps)))
            self._host_fns[key] = fn
        return fn

    def host_lanes(self, inputs, directions, n_steps=None):
        """NumPy: outcomes and tangents of ``(..., 7)`` input rows along ``(..., 7)`` directions.

        The rows are run in chunks of ``physics_chunk`` lanes of one compiled function (the last
        chunk padded by repeating its last row), whatever their number: every caller, whatever
        its batch shape, shares one compile.
        """
        inputs = np.asarray(inputs, np.float32)
        directions = np.broadcast_to(np.asarray(directions, np.float32), inputs.shape)
        lead = inputs.shape[:-1]
        a, d = inputs.reshape(-1, 7), directions.reshape(-1, 7)
        n, c = a.shape[0], int(self.scene.config.physics_chunk)
        fn = self._lanes_fn(n_steps)
        vals, tans = [], []
        for start in range(0, n, c):
            ca, cd = a[start : start + c], d[start : start + c]
            pad = c - ca.shape[0]
            if pad:
                ca = np.concatenate([ca, np.repeat(ca[-1:], pad, axis=0)])
                cd = np.concatenate([cd, np.zeros((pad, 7), np.float32)])
            v, t = fn(ca, cd)
            vals.append(np.asarray(v)[: c - pad])
            tans.append(np.asarray(t)[: c - pad])
        if n == 0:
            return np.zeros((*lead, 2), np.float32), np.zeros((*lead, 2), np.float32)
        return np.concatenate(vals).reshape(*lead, 2), np.concatenate(tans).reshape(*lead, 2)

    def _host_call(self, lanes, directions, n_steps):
        shape = jax.ShapeDtypeStruct(lanes.shape[:-1] + (2,), jnp.float32)
        return jax.pure_callback(
            lambda a, e: tuple(self.host_lanes(a, e, n_steps)),
            (shape, shape),
            lanes,
            directions,
            vmap_method="broadcast_all",
        )

    def outcome_vjp(self, n_steps: int | None = None):
        """:meth:`outcome` of ``(plan (2,), obj (5,))`` with a reverse-mode rule from forward mode.

        The backward pass multiplies the cotangent by the Jacobian computed in the forward pass
        (:meth:`outcome_and_tangents`). Only perturbed arguments get tangents: when the object is
        a constant (repairing designs) two directions are propagated, else seven. With the host
        call (:meth:`uses_host_call`) the episode runs as one separately compiled function (the
        primal through it too, with a zero direction).
        """
        host = self.uses_host_call()

        @jax.custom_vjp
        def outcome(plan, obj):
            v = jnp.concatenate([plan, obj])
            if host:
                values, _ = self._host_call(v[None], jnp.zeros((1, 7), jnp.float32), n_steps)
                return values[0]
            return self.outcome(v, n_steps=n_steps)

        def fwd(plan, obj):
            p, o = plan.value, obj.value
            eye = np.eye(7, dtype=np.float32)
            rows = ([0, 1] if plan.perturbed else []) + ([2, 3, 4, 5, 6] if obj.perturbed else [])
            v = jnp.concatenate([p, o])
            if not rows:
                return outcome(p, o), None
            if host:
                dirs = jnp.asarray(eye[rows])
                values, tangents = self._host_call(jnp.broadcast_to(v, dirs.shape), dirs, n_steps)
                value = values[0]
            else:
                value, tangents = self.outcome_and_tangents(v, eye[rows], n_steps=n_steps)
            return value, (tangents, plan.perturbed, obj.perturbed)

        def bwd(res, g):
            if res is None or isinstance(g, SymbolicZero):
                return jnp.zeros(2, jnp.float32), jnp.zeros(5, jnp.float32)
            tangents, plan_p, obj_p = res
            grads = tangents @ g  # one entry per propagated direction
            g_plan = grads[:2] if plan_p else jnp.zeros(2, jnp.float32)
            g_obj = (grads[2:] if plan_p else grads) if obj_p else jnp.zeros(5, jnp.float32)
            return g_plan, g_obj

        outcome.defvjp(fwd, bwd, symbolic_zeros=True)
        return outcome

    def cost(self, plan, obj: ObjectParams, *, differentiable: bool = True):
        """``J`` of one episode (see the module doc); differentiable in reverse mode."""
        p = jnp.stack([jnp.asarray(plan[0], jnp.float32), jnp.asarray(plan[1], jnp.float32)])
        o = jnp.stack([jnp.asarray(v, jnp.float32) for v in obj])
        tilt, disp = self.outcome_vjp()(p, o) if differentiable else self.outcome(jnp.concatenate([p, o]))
        return cost_from_outcome(Outcome(tilt, disp), self.task)
