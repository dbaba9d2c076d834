"""The push scene: a Franka-like arm, a table and a bottle-like object, for MJX and CPU MuJoCo.

The scene is composed with dm_control's PyMJCF from three shipped files
(``franka_like_arm.xml``, ``push_table.xml``, ``push_bottle.xml``): the composer gives the object
its free joint, declares the only two contact pairs (object-table, pusher-object) and sets the
physics options. :class:`PushScene` holds the compiled model, its MJX copy, the static indices,
the nominal pre-push configuration (solved with mink when the scene is built), and turns one
object's parameters into a model:

* in MJX, functionally (:meth:`PushScene.object_model`): the prism's vertices (in MJX's
  precomputed convex-mesh data) are scaled by ``(r, r, h)``, and the body's mass, centre of mass,
  inertia and contact weight, and the object-table friction are replaced, so that ``vmap`` over
  objects gives one model per sample with gradients with respect to every parameter;
* on the CPU, by recompiling an :class:`mujoco.MjSpec` with the mesh scaled
  (:meth:`PushScene.cpu_model`).

About the functional mesh scaling: MJX 3.17 collides a mesh through ``Model._impl.mesh_convex``
(a tuple of ``ConvexMesh``: vertices, face polygons as coordinates, face normals, edge indices),
precomputed by ``put_model``. These are JAX arrays in the model's PyTree, so they can be replaced
per sample. This is a private field: the code checks its layout when the scene is built and
:mod:`tests.test_push` compares it with ``put_model`` of a recompiled, scaled model. Scaling
by ``(r, r, h)`` along the prism's axes keeps every face normal (side normals are horizontal,
caps vertical), so only the coordinates change.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.assets import LazyModule, import_mjx, model_path
from mjx_robust.errors import ConfigError, ScenarioError

mujoco = LazyModule("mujoco")  # imported when a model is built (see mjx_robust.assets.LazyModule)

__all__ = ["SceneConfig", "PushScene", "ObjectParams", "build_mjcf", "scene", "N_SIDES", "ARM_DOFS"]

N_SIDES = 16  # the prism's sides
ARM_DOFS = 7
_ARM = "franka_like_arm/"
_OBJ = "push_bottle/"


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Geometry and physics options of the scene (plain data; SI units)."""

    # physics used by MJX (rollouts, gradients): Newton, 10 iterations and 8 line-search
    # iterations (5/8 gave the same gradients as 100/50 on one push, but wrong outcomes for
    # low-friction objects), and a sparse inertia
    # factorisation, which MJX does in plain JAX rather than with LAPACK (batched LAPACK kernels
    # of XLA:CPU deadlocked on 2 cores, see mjx_robust.systems.push). The conjugate-gradient solver is
    # not usable for gradients: its line search takes norms and square roots of vectors that
    # vanish at convergence, and the forward-mode tangents came out NaN.
    timestep: float = 0.01  # s
    solver: str = "newton"  # newton | cg
    iterations: int = 10  # constraint-solver iterations (5 let low-friction objects tumble: mjx_robust.systems.push.scenarios)
    ls_iterations: int = 8  # line-search iterations
    jacobian: str = "sparse"  # sparse | dense (inertia factorisation)
    # geometry
    tip_x: float = 0.6  # m, pusher tip's x at the pre-push configuration
    tip_z: float = 0.1  # m, pusher tip's height at the pre-push configuration
    tool_tilt_deg: float = 30.0  # the rod's angle from the vertical, leaning towards +x
    gap: float = 0.01  # m, free space between the pusher's surface and the object's near side
    pusher_radius: float = 0.012  # m (the capsule in franka_like_arm.xml)
    pusher_friction: float = 0.3  # pusher-object friction (fixed)
    # m: the object starts this far into the table. MJX's plane-convex collider looks for its
    # contact manifold among vertices with positive penetration; with the base exactly on the
    # plane it finds one point instead of four, and the object drops and rocks on the first step.
    initial_penetration: float = 2e-4
    torsional_friction: float = 0.005  # object-table, m
    rolling_friction: float = 0.0001  # object-table, m
    # how the differentiable episode enters a compiled computation (benchmarks/push/README.md,
    # "Compile time"): "host" runs it as one separately compiled function called back from the
    # caller's computation (jax.pure_callback), in chunks of physics_chunk (plan, object,
    # direction) lanes, so an engine round compiles the MJX episode once instead of once per call
    # site (8 in a MALA round); "inline" traces it into the caller; "auto": host on CPU, inline
    # on GPUs/TPUs.
    physics_call: str = "auto"  # auto | host | inline
    physics_chunk: int = 64  # lanes per call of the compiled episode (host mode; padded)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timestep) and 0 < self.timestep <= 0.02):
            raise ConfigError(f"push scene: timestep must be in (0, 0.02] s; got {self.timestep}")
        if self.solver not in ("cg", "newton"):
            raise ConfigError(f"push scene: solver must be cg or newton; got {self.solver!r}")
        if self.jacobian not in ("sparse", "dense"):
            raise ConfigError(f"push scene: jacobian must be sparse or dense; got {self.jacobian!r}")
        for name in ("iterations", "ls_iterations"):
            if getattr(self, name) < 1:
                raise ConfigError(f"push scene: {name} must be >= 1; got {getattr(self, name)}")
        if not 0.0 <= self.tool_tilt_deg <= 40.0:
            raise ConfigError(f"push scene: tool_tilt_deg must be in [0, 40] (the arm cannot reach flatter); got {self.tool_tilt_deg}")
        if not 0.5 <= self.tip_x <= 0.8:
            raise ConfigError(f"push scene: tip_x must be in [0.5, 0.8] m (reach of the arm); got {self.tip_x}")
        if not 0.015 <= self.tip_z <= 0.3:
            raise ConfigError(f"push scene: tip_z must be in [0.015, 0.3] m; got {self.tip_z}")
        if self.gap < 0:
            raise ConfigError(f"push scene: gap must be >= 0; got {self.gap}")
        if self.physics_call not in ("auto", "host", "inline"):
            raise ConfigError(f"push scene: physics_call must be auto, host or inline; got {self.physics_call!r}")
        if self.physics_chunk < 1:
            raise ConfigError(f"push scene: physics_chunk must be >= 1; got {self.physics_chunk}")


class ObjectParams(NamedTuple):
    """One object's physical parameters (SI units): height, radius, mass, friction, COM height."""

    h: Any
    r: Any
    m: Any
    mu: Any
    h_com: Any


def _tool_rotation(tilt_deg: float) -> np.ndarray:
    """World rotation of the pusher-tip frame: its z axis (the rod) points down, leaning to +x."""
    b = math.radians(tilt_deg)
    down = np.diag([1.0, -1.0, -1.0])  # the hand pointing straight down, its y axis along world -y
    rot_y = np.array([[math.cos(b), 0.0, -math.sin(b)], [0.0, 1.0, 0.0], [math.sin(b), 0.0, math.cos(b)]])  # by -b about y
    return rot_y @ down


def build_mjcf(config: SceneConfig, *, timestep: float | None = None, iterations: int | None = None, ls_iterations: int | None = None):
    """The scene as a PyMJCF root element (the arm, the table, the object and the contact pairs)."""
    with warnings.catch_warnings():  # dm_control's import probes for a display
        warnings.simplefilter("ignore")
        from dm_control import mjcf

    root = mjcf.RootElement(model="push_franka")
    root.compiler.angle = "radian"
    root.option.timestep = config.timestep if timestep is None else timestep
    root.option.iterations = config.iterations if iterations is None else iterations
    root.option.ls_iterations = config.ls_iterations if ls_iterations is None else ls_iterations
    root.option.integrator = "Euler"
    root.option.cone = "pyramidal"
    root.option.solver = {"cg": "CG", "newton": "Newton"}[config.solver]
    root.option.jacobian = config.jacobian
    root.visual.get_children("global").offwidth = 640

    table = mjcf.from_path(str(model_path("push_table.xml")))
    arm = mjcf.from_path(str(model_path("franka_like_arm.xml")))
    bottle = mjcf.from_path(str(model_path("push_bottle.xml")))
    root.attach(table)
    root.attach(arm)
    frame = root.attach(bottle)
    frame.add("freejoint", name="bottle_free")
    frame.pos = [0.8, 0.0, 0.075]

    top = table.find("geom", "table_top")
    obj = bottle.find("geom", "bottle_geom")
    pusher = arm.find("geom", "pusher")
    tf, rf = config.torsional_friction, config.rolling_friction
    root.contact.add("pair", name="object_table", geom1=top, geom2=obj, condim=3, friction=[0.5, 0.5, tf, rf, rf])
    pf = config.pusher_friction
    root.contact.add("pair", name="pusher_object", geom1=pusher, geom2=obj, condim=3, friction=[pf, pf, tf, rf, rf])
    return root


@functools.lru_cache(maxsize=8)
def _nominal_configuration(xml: str, tip: tuple[float, float, float], tilt_deg: float) -> tuple[float, ...]:
    """Joint angles putting the pusher tip at ``tip`` with the tool orientation (mink IK)."""
    import mink

    model = mujoco.MjModel.from_xml_string(xml)
    ready = np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])
    q0 = model.qpos0.copy()
    q0[:ARM_DOFS] = ready
    configuration = mink.Configuration(model)
    configuration.update(q0)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, _tool_rotation(tilt_deg).flatten())
    task = mink.FrameTask(_ARM + "pusher_tip", "site", position_cost=1.0, orientation_cost=1.0)
    task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), np.asarray(tip, float)))
    posture = mink.PostureTask(model, cost=1e-2)
    posture.set_target(q0)
    limits = [mink.ConfigurationLimit(model)]
    for _ in range(400):
        velocity = mink.solve_ik(configuration, [task, posture], 0.05, "daqp", damping=1e-3, limits=limits)
        configuration.integrate_inplace(velocity, 0.05)
    error = float(np.linalg.norm(task.compute_error(configuration)))
    if error > 5e-3:
        raise ScenarioError(f"push scene: inverse kinematics for the pre-push pose {tip} did not converge (error {error:.3g})")
    return tuple(float(v) for v in configuration.q[:ARM_DOFS])


class PushScene:
    """The compiled scene, its MJX copy and everything looked up once."""

    def __init__(self, config: SceneConfig | None = None):
        mjx = import_mjx()

        self.config = config or SceneConfig()
        cfg = self.config
        self.mjcf_root = build_mjcf(cfg)
        self.xml = self.mjcf_root.to_xml_string()
        self.assets = self.mjcf_root.get_assets()
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml, self.assets)
        m = self.mj_model

        # static indices
        self.site_tip = m.site(_ARM + "pusher_tip").id
        self.body_hand = m.body(_ARM + "hand").id
        self.body_object = m.body(_OBJ + "bottle").id
        self.geom_object = m.geom(_OBJ + "bottle_geom").id
        self.geom_pusher = m.geom(_ARM + "pusher").id
        self.geom_table = m.geom("push_table/table_top").id
        self.pair_table = m.pair("object_table").id
        self.pair_pusher = m.pair("pusher_object").id
        self.mesh_object = int(m.geom_dataid[self.geom_object])
        free = np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
        if free.size != 1 or m.body_weldid[self.body_object] != m.jnt_bodyid[free[0]]:
            raise ScenarioError("push scene: expected one free joint, the object's")
        jnt = int(free[0])
        self.qpos_object = int(m.jnt_qposadr[jnt])
        self.dof_object = int(m.jnt_dofadr[jnt])
        if self.qpos_object != ARM_DOFS or m.nu != ARM_DOFS:
            raise ScenarioError("push scene: expected the arm's 7 joints first, then the object's free joint")
        self.torque_limit = np.asarray(m.actuator_ctrlrange[:, 1], dtype=np.float64)
        self.arm_body_ids = [m.body(_ARM + n).id for n in ("link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand")]

        # unit prism: its vertices in the mesh frame and the frame's rotation in the body
        quat = m.geom_quat[self.geom_object]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        self.mesh_rotation = rot.reshape(3, 3)  # body <- mesh
        if np.linalg.norm(m.geom_pos[self.geom_object]) > 1e-9:
            raise ScenarioError("push scene: the unit prism must be centred on its body")

        # pre-push configuration
        tip = (cfg.tip_x, 0.0, cfg.tip_z)
        self.q_nominal = np.asarray(_nominal_configuration(self.xml, tip, cfg.tool_tilt_deg))
        self.tool_rotation = _tool_rotation(cfg.tool_tilt_deg)
        self.tip_start = np.asarray(tip)
        self.object_face_x = cfg.tip_x + cfg.pusher_radius + cfg.gap  # x of the object's near side

        # MJX copy and the layout check of its convex-mesh data
        self.mjx_model = mjx.put_model(m)
        convex = self.mjx_model._impl.mesh_convex[self.mesh_object]
        self.unit_vert = np.asarray(convex.vert)
        self.unit_face = np.asarray(convex.face)
        if self.unit_vert.shape != (2 * N_SIDES, 3) or self.unit_face.shape[-1] != 3:
            raise ScenarioError(f"push scene: unexpected MJX convex-mesh layout {self.unit_vert.shape} / {self.unit_face.shape}")

    # -- objects ---------------------------------------------------------------------
    @staticmethod
    def clip_object(obj: ObjectParams) -> ObjectParams:
        """Clip parameters to physically valid values (the priors keep samples well inside)."""
        h = jnp.clip(obj.h, 0.02, 0.6)
        r = jnp.clip(obj.r, 0.01, 0.4)
        return ObjectParams(
            h=h, r=r, m=jnp.clip(obj.m, 0.02, 5.0), mu=jnp.clip(obj.mu, 0.01, 2.0), h_com=jnp.clip(obj.h_com, 0.02 * h, 0.98 * h)
        )

    @staticmethod
    def object_inertia(obj: ObjectParams):
        """Principal inertia about the centre of mass: a solid cylinder of the object's size and mass."""
        xp = jnp if isinstance(obj.h, jax.Array) else np
        ixx = obj.m * (3 * obj.r**2 + obj.h**2) / 12.0
        return xp.stack([ixx, ixx, obj.m * obj.r**2 / 2.0])

    def mesh_scale_matrix(self, obj: ObjectParams):
        """Linear map scaling the unit prism to radius r, height h, in the mesh frame."""
        xp = jnp if isinstance(obj.h, jax.Array) else np
        rot = self.mesh_rotation
        scale = xp.stack([obj.r, obj.r, obj.h])
        return rot.T @ (scale[:, None] * rot)

    def object_qpos(self, obj: ObjectParams):
        """Free-joint position of the object standing on the table (``initial_penetration`` deep), near side at ``object_face_x``."""
        xp = jnp if isinstance(obj.h, jax.Array) else np
        z = obj.h / 2 - self.config.initial_penetration
        return xp.stack(
            [
                self.object_face_x + obj.r,
                xp.zeros_like(obj.h),
                z,
                xp.ones_like(obj.h),
                xp.zeros_like(obj.h),
                xp.zeros_like(obj.h),
                xp.zeros_like(obj.h),
            ]
        )

    def object_model(self, obj: ObjectParams, model=None):
        """The MJX model with one object's parameters (traceable; use under ``vmap``)."""
        m = self.mjx_model if model is None else model
        obj = self.clip_object(obj)
        b, g, p, k = self.body_object, self.geom_object, self.pair_table, self.mesh_object
        a = self.mesh_scale_matrix(obj)
        convex = m._impl.mesh_convex
        scaled = convex[k].replace(vert=jnp.asarray(self.unit_vert) @ a.T, face=jnp.asarray(self.unit_face) @ a.T)
        impl = m._impl.replace(mesh_convex=tuple(scaled if i == k else c for i, c in enumerate(convex)))
        inertia = self.object_inertia(obj)
        ipos = jnp.stack([0.0 * obj.h, 0.0 * obj.h, obj.h_com - obj.h / 2])
        # the contact weight mj_setConst gives the object's body: 1/m (translation), mean 1/I (rotation).
        # (dof_invweight0 of the free joint is left alone: MJX uses it for joint limits, friction
        # loss and joint equalities only, none of which the free joint has.)
        invweight = jnp.stack([1.0 / obj.m, jnp.mean(1.0 / inertia)])
        friction = jnp.stack([obj.mu, obj.mu, m.pair_friction[p, 2], m.pair_friction[p, 3], m.pair_friction[p, 4]])
        rbound = jnp.sqrt(2 * obj.r**2 + (obj.h / 2) ** 2)  # MuJoCo's: half the diagonal of the mesh's box
        return m.replace(
            _impl=impl,
            body_mass=m.body_mass.at[b].set(obj.m),
            body_inertia=m.body_inertia.at[b].set(inertia),
            body_ipos=m.body_ipos.at[b].set(ipos),
            body_invweight0=m.body_invweight0.at[b].set(invweight),
            pair_friction=m.pair_friction.at[p].set(friction),
            geom_rbound=m.geom_rbound.at[g].set(rbound),
        )

    def cpu_model(
        self,
        obj: ObjectParams,
        *,
        timestep: float | None = None,
        iterations: int | None = None,
        ls_iterations: int | None = None,
        tolerance: float | None = None,
        solver: str | None = None,
        jacobian: str | None = None,
    ) -> mujoco.MjModel:
        """A CPU MuJoCo model of the scene with one object (recompiled, mesh scaled)."""
        obj = ObjectParams(*(float(v) for v in self.clip_object(ObjectParams(*(jnp.asarray(v, jnp.float32) for v in obj)))))
        spec = mujoco.MjSpec.from_string(self.xml, self.assets)
        if timestep is not None:
            spec.option.timestep = timestep
        if iterations is not None:
            spec.option.iterations = iterations
        if ls_iterations is not None:
            spec.option.ls_iterations = ls_iterations
        if tolerance is not None:
            spec.option.tolerance = tolerance
        if solver is not None:
            spec.option.solver = {"cg": mujoco.mjtSolver.mjSOL_CG, "newton": mujoco.mjtSolver.mjSOL_NEWTON}[solver]
        if jacobian is not None:
            spec.option.jacobian = {
                "sparse": mujoco.mjtJacobian.mjJAC_SPARSE,
                "dense": mujoco.mjtJacobian.mjJAC_DENSE,
                "auto": mujoco.mjtJacobian.mjJAC_AUTO,
            }[jacobian]
        spec.mesh(_OBJ + "unit_prism").scale = [obj.r, obj.r, obj.h]
        body = spec.body(_OBJ + "bottle")
        body.mass = obj.m
        body.ipos = [0.0, 0.0, obj.h_com - obj.h / 2]
        body.inertia = list(self.object_inertia(obj))
        pair = spec.pair("object_table")
        friction = list(pair.friction)
        friction[0] = friction[1] = obj.mu
        pair.friction = friction
        return spec.compile()

    def initial_qpos(self, obj: ObjectParams):
        xp = jnp if isinstance(obj.h, jax.Array) else np
        return xp.concatenate([xp.asarray(self.q_nominal, dtype=xp.float32 if xp is jnp else float), self.object_qpos(obj)])


@functools.lru_cache(maxsize=4)
def scene(config: SceneConfig | None = None) -> PushScene:
    """The scene for ``config`` (built once per configuration)."""
    return PushScene(config or SceneConfig())
