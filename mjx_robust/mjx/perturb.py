"""Exogenous parameters as named perturbations of a MuJoCo model and its initial state.

Each :class:`Perturbation` names one exogenous parameter (its key in ``y``), its prior, and
where it acts: a field of the model (``body_mass``, ``geom_friction``, ``actuator_gainprm``,
``dof_damping``, or any other numeric field MJX keeps as an array), the initial ``qpos`` /
``qvel`` of a joint, or an external force on a body during a time window
(``xfrc_applied``). Per sample, the value is written into a copy of the model the way MuJoCo
Playground's domain-randomisation functions do (``model.replace(body_mass=...at[i].set(...))``
in MJX, plain assignment on a copy of the ``mujoco.MjModel`` on the CPU), with ``mode``
``"scale"`` (multiply the compiled value), ``"add"`` or ``"set"``. Nothing derived from the
field is recomputed (``body_invweight0``, ``body_subtreemass``), in either back end, so both
simulate the same numbers.

The helpers (:func:`body_mass`, :func:`geom_friction`, :func:`actuator_gain`,
:func:`joint_damping`, :func:`initial_qpos`, :func:`initial_qvel`, :func:`push`,
:func:`model_field`) only describe; :func:`bind` resolves names against a compiled model and
raises :class:`~mjx_robust.errors.ProblemError` for an unknown name, a field MJX does not
have or keeps static, or a prior whose shape does not fit.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ProblemError

__all__ = [
    "Perturbation",
    "Bound",
    "bind",
    "body_mass",
    "geom_friction",
    "actuator_gain",
    "joint_damping",
    "initial_qpos",
    "initial_qvel",
    "push",
    "model_field",
]

MODES = ("scale", "add", "set")
# field prefix -> the kind of object its rows belong to (mujoco.mjtObj name) and its count
_PREFIX_OBJ = {
    "body": "mjOBJ_BODY",
    "geom": "mjOBJ_GEOM",
    "actuator": "mjOBJ_ACTUATOR",
    "jnt": "mjOBJ_JOINT",
    "dof": "mjOBJ_JOINT",  # dof fields are addressed by their joint's name
    "site": "mjOBJ_SITE",
    "tendon": "mjOBJ_TENDON",
    "pair": "mjOBJ_PAIR",
    "cam": "mjOBJ_CAMERA",
    "light": "mjOBJ_LIGHT",
    "eq": "mjOBJ_EQUALITY",
}


@dataclasses.dataclass(frozen=True)
class Perturbation:
    """One exogenous parameter: ``y[name] ~ prior`` applied at ``target``.

    Attributes:
      name: its key in the exogenous sample ``y``.
      prior: its prior (``sample``/``log_prob``; :mod:`mjx_robust.priors`).
      target: ``"model"`` (a model field), ``"qpos"`` / ``"qvel"`` (the initial state of a
        joint) or ``"force"`` (``xfrc_applied`` of a body during ``window``).
      field: the model field (``target="model"``).
      obj: the name of the body, geom, actuator, joint, ... it acts on.
      column: the field's column (``None``: the whole row).
      mode: ``"scale"`` (value times the compiled one), ``"add"`` or ``"set"``.
      window: ``(start, duration)`` in seconds (``target="force"``).
      unit: the sample is multiplied by this before it is applied (a prior in units of
        ``unit``: ``Normal(0, 1)`` with ``unit=60`` is a 60 N push scale), so that every
        coordinate of ``y`` can have a scale near 1 for the samplers' common step size.
    """

    name: str
    prior: Any
    target: str
    obj: str
    field: str | None = None
    column: int | None = None
    mode: str = "scale"
    window: tuple[float, float] | None = None
    unit: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.unit) and self.unit != 0):
            raise ProblemError(f"perturbation {self.name}: unit must be finite and non-zero; got {self.unit}")
        if not isinstance(self.name, str) or not self.name:
            raise ProblemError(f"perturbation name must be a non-empty string; got {self.name!r}")
        if self.mode not in MODES:
            raise ProblemError(f"perturbation {self.name}: mode must be one of {', '.join(MODES)}; got {self.mode!r}")
        if self.target not in ("model", "qpos", "qvel", "force"):
            raise ProblemError(f"perturbation {self.name}: unknown target {self.target!r}")
        for method in ("sample", "log_prob"):
            if not callable(getattr(self.prior, method, None)):
                raise ProblemError(f"perturbation {self.name}: its prior {self.prior!r} has no .{method}()")


def model_field(
    field: str, obj: str, prior, *, column: int | None = None, mode: str = "scale", name: str | None = None, unit: float = 1.0
) -> Perturbation:
    """Any numeric per-object field of the model (``geom_solref``, ``body_gravcomp``, ...)."""
    return Perturbation(name or f"{field}[{obj}]", prior, "model", obj, field=field, column=column, mode=mode, unit=unit)


def body_mass(body: str, prior, *, mode: str = "scale", name: str | None = None) -> Perturbation:
    """The mass of ``body`` (its inertia is left alone, as in MuJoCo Playground)."""
    return model_field("body_mass", body, prior, mode=mode, name=name or f"{body}_mass")


def geom_friction(geom: str, prior, *, mode: str = "scale", name: str | None = None) -> Perturbation:
    """The sliding friction of ``geom`` (column 0 of ``geom_friction``)."""
    return model_field("geom_friction", geom, prior, column=0, mode=mode, name=name or f"{geom}_friction")


def actuator_gain(actuator: str, prior, *, mode: str = "scale", name: str | None = None) -> Perturbation:
    """The gain of a motor (``actuator_gainprm[:, 0]``; for a position servo also change its
    ``actuator_biasprm`` column 1 with :func:`model_field`)."""
    return model_field("actuator_gainprm", actuator, prior, column=0, mode=mode, name=name or f"{actuator}_gain")


def joint_damping(joint: str, prior, *, mode: str = "set", name: str | None = None, unit: float = 1.0) -> Perturbation:
    """The damping of every degree of freedom of ``joint`` (``dof_damping``)."""
    return model_field("dof_damping", joint, prior, mode=mode, name=name or f"{joint}_damping", unit=unit)


def initial_qpos(joint: str, prior, *, mode: str = "add", name: str | None = None, unit: float = 1.0) -> Perturbation:
    """The initial position of a hinge or slide ``joint`` (relative to the model's ``qpos0``)."""
    return Perturbation(name or f"{joint}_qpos0", prior, "qpos", joint, mode=mode, unit=unit)


def initial_qvel(joint: str, prior, *, mode: str = "add", name: str | None = None, unit: float = 1.0) -> Perturbation:
    """The initial velocity of ``joint``'s degrees of freedom (from rest)."""
    return Perturbation(name or f"{joint}_qvel0", prior, "qvel", joint, mode=mode, unit=unit)


def push(body: str, prior, *, start: float, duration: float, name: str | None = None, unit: float = 1.0) -> Perturbation:
    """An external force and torque on ``body``'s centre of mass (world frame; the prior's 1 to 6
    values are the first entries of ``(fx, fy, fz, tx, ty, tz)``, N and N m), applied from ``start`` for ``duration`` seconds (``xfrc_applied``)."""
    if not (np.isfinite(start) and np.isfinite(duration) and start >= 0 and duration > 0):
        raise ProblemError(f"push on {body}: need start >= 0 and duration > 0; got start={start}, duration={duration}")
    return Perturbation(name or f"{body}_push", prior, "force", body, mode="set", window=(float(start), float(duration)), unit=unit)


@dataclasses.dataclass(frozen=True)
class Bound:
    """A perturbation resolved against a compiled model: where its value goes."""

    spec: Perturbation
    index: tuple  # NumPy index into the field (rows, and the column if any)
    base: np.ndarray  # the compiled values at ``index`` (float64)
    shape: tuple[int, ...]  # the prior's sample shape
    steps: tuple[int, int] | None = None  # [first, last) control step of a force

    @property
    def name(self) -> str:
        return self.spec.name

    def values(self, xp, value):
        """The new values at ``index`` for a sample ``value`` of the prior."""
        v = xp.asarray(value) * self.spec.unit
        base = self.base.astype(np.float32) if xp is jnp else self.base
        if self.spec.mode == "scale":
            return base * v
        if self.spec.mode == "add":
            return base + v
        return xp.broadcast_to(v, base.shape) if xp is jnp else np.broadcast_to(v, base.shape)


_PLURAL = {"body": "bodies", "equality": "equalities"}


def _object_id(mujoco, model, kind: str, name: str, what: str) -> int:
    obj = getattr(mujoco.mjtObj, kind)
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        count = {
            "mjOBJ_BODY": model.nbody,
            "mjOBJ_GEOM": model.ngeom,
            "mjOBJ_ACTUATOR": model.nu,
            "mjOBJ_JOINT": model.njnt,
            "mjOBJ_SITE": model.nsite,
            "mjOBJ_TENDON": model.ntendon,
            "mjOBJ_PAIR": model.npair,
            "mjOBJ_CAMERA": model.ncam,
            "mjOBJ_LIGHT": model.nlight,
            "mjOBJ_EQUALITY": model.neq,
            "mjOBJ_SENSOR": model.nsensor,
        }[kind]
        known = [mujoco.mj_id2name(model, obj, j) for j in range(count)]
        known = [k for k in known if k]
        kind_word = kind[6:].lower()
        listed = ", ".join(known[:20]) + (" ..." if len(known) > 20 else "")
        raise ProblemError(
            f"{what}: the model has no {kind_word} named {name!r}; its named {_PLURAL.get(kind_word, kind_word + 's')}: {listed or '(none)'}"
        )
    return i


def _sample_shape(p: Perturbation) -> tuple[int, ...]:
    return tuple(jax.eval_shape(p.prior.sample, jax.random.key(0)).shape)


def _joint_dofs(model, j: int) -> np.ndarray:
    nd = {0: 6, 1: 3, 2: 1, 3: 1}[int(model.jnt_type[j])]
    return model.jnt_dofadr[j] + np.arange(nd)


def bind(perturbations, mj_model, mjx_model, timestep: float) -> list[Bound]:
    """Resolve each perturbation's names against the compiled model; check fields and shapes."""
    import mujoco

    out, seen = [], set()
    for p in perturbations:
        if not isinstance(p, Perturbation):
            raise ProblemError(f"perturbations must be Perturbation objects (mjx_robust.mjx.body_mass, ...); got {type(p).__name__}")
        if p.name in seen:
            raise ProblemError(f"two perturbations are named {p.name!r}; each needs its own key in y")
        seen.add(p.name)
        what = f"perturbation {p.name}"
        shape = _sample_shape(p)
        steps = None
        if p.target == "model":
            field = p.field
            if not hasattr(mj_model, field):
                raise ProblemError(f"{what}: mujoco.MjModel has no field {field!r}")
            mjx_value = getattr(mjx_model, field, None)
            if mjx_value is None or isinstance(mjx_value, str) or not hasattr(mjx_value, "shape"):
                raise ProblemError(f"{what}: field {field!r} is not part of mjx.Model, so MJX does not simulate it; it cannot be perturbed")
            if not isinstance(mjx_value, jax.Array):
                raise ProblemError(
                    f"{what}: field {field!r} is static in mjx.Model (a NumPy array fixed at compile time), so MJX "
                    "cannot change it per sample"
                )
            if not jnp.issubdtype(mjx_value.dtype, jnp.floating):
                raise ProblemError(f"{what}: field {field!r} is not a float field ({mjx_value.dtype})")
            prefix = field.split("_", 1)[0]
            if prefix not in _PREFIX_OBJ:
                raise ProblemError(f"{what}: field {field!r} is not a per-object field (body_, geom_, actuator_, dof_, jnt_, ...)")
            i = _object_id(mujoco, mj_model, _PREFIX_OBJ[prefix], p.obj, what)
            rows = _joint_dofs(mj_model, i) if prefix == "dof" else np.array([i])
            arr = np.asarray(getattr(mj_model, field))
            if arr.ndim == 1:
                if p.column is not None:
                    raise ProblemError(f"{what}: field {field!r} has one value per object; column must be None")
                index = (rows,)
            else:
                if p.column is not None and not 0 <= p.column < arr.shape[1]:
                    raise ProblemError(f"{what}: column {p.column} is out of range for {field!r} ({arr.shape[1]} columns)")
                index = (rows, p.column) if p.column is not None else (rows, slice(None))
        elif p.target in ("qpos", "qvel"):
            j = _object_id(mujoco, mj_model, "mjOBJ_JOINT", p.obj, what)
            if p.target == "qpos":
                if int(mj_model.jnt_type[j]) not in (2, 3):
                    raise ProblemError(f"{what}: initial_qpos takes a hinge or slide joint; {p.obj!r} is a free or ball joint")
                index = (np.array([mj_model.jnt_qposadr[j]]),)
                arr = np.asarray(mj_model.qpos0)
            else:
                index = (_joint_dofs(mj_model, j),)
                arr = np.zeros(mj_model.nv)
        else:  # force
            b = _object_id(mujoco, mj_model, "mjOBJ_BODY", p.obj, what)
            if len(shape) != 1 or not 1 <= shape[0] <= 6:
                raise ProblemError(
                    f"{what}: a push's prior must give 1 to 6 values (fx, fy, fz, tx, ty, tz, in that order); its samples have shape {shape}"
                )
            index = (np.array([b]), slice(0, shape[0]))
            arr = np.zeros((mj_model.nbody, 6))
            start, duration = p.window
            first = int(round(start / timestep))
            steps = (first, max(first + 1, int(round((start + duration) / timestep))))
        base = np.asarray(arr[index], dtype=np.float64)
        try:
            np.broadcast_to(np.zeros(shape), base.shape)
        except ValueError:
            raise ProblemError(
                f"{what}: its prior's samples have shape {shape}, which does not broadcast to the {base.shape} values it perturbs"
            ) from None
        out.append(Bound(p, index, base, shape, steps))
    return out
