"""Any MJCF scene and controller as a :class:`~mjx_robust.Problem`: the MJX episode and its gradients.

:func:`build` compiles the model (an MJCF path or string, a ``mujoco.MjSpec`` or a
``mujoco.MjModel``), checks that MJX can load it, resolves the perturbations
(:mod:`mjx_robust.mjx.perturb`) and returns an :class:`MjxSystem`. One episode of design ``x``
against exogenous sample ``y``:

1. the model's perturbed copy and the initial state (``qpos0`` / rest, plus the ``qpos`` /
   ``qvel`` perturbations); with derived ``fields`` (``xpos``, ``sensordata``, ...) one
   ``forward`` first, so that they are filled at ``t = 0``;
2. ``steps`` times: ``obs = observe(state)``, ``u = policy(x, obs, t)`` (shape ``(nu,)``),
   ``ctrl = u``, the pushes active at this step in ``xfrc_applied``, then one ``mjx.step``
   (MuJoCo clamps ``ctrl`` to a limited actuator's ``ctrlrange``);
3. the :class:`Trajectory` (``qpos``, ``qvel`` after each step, the ``ctrl`` applied, and
   ``extra(state)`` after each step) goes to ``cost(traj)`` and ``margin(traj)`` (failure iff
   ``>= 0``), and ``outcome(traj)`` (an integer class, ``outcomes`` names them) for the
   validation table.

``state`` is a :class:`State` with the fields named in ``fields`` (``qpos``, ``qvel``,
``time`` by default) and ``None`` for the others; both back ends build it the same way.

**Gradients.** MJX's constraint solver is a ``lax.while_loop``, which reverse mode cannot pass,
while forward mode can (as in push-franka). With ``gradients="forward"`` the episode is a
``jax.custom_vjp`` whose forward pass runs one forward-mode lane per input the caller
differentiates (the design's entries when repairing, the exogenous sample's when predicting,
each lane recomputing the primal) and whose backward pass contracts the stored trajectory
tangents with the cotangent; reverse mode through ``cost`` and the priors composes with it.
The work is (dim x + dim y + 1) episodes per gradient: fine for gains and small policies;
for a large MLP design use ``gradients="none"`` and the gradient-free ``rmh`` method.

**Compilation.** On CPU (``physics_call="auto"``) the episode runs as a separately compiled
host call (``jax.pure_callback``) in chunks of ``chunk`` lanes of one compiled function, so
every call site of an engine round shares one compile of the episode (and one of its
forward-mode version); elsewhere it is inlined.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.flatten_util import ravel_pytree

from mjx_robust import priors
from mjx_robust.assets import import_mjx
from mjx_robust.errors import ProblemError
from mjx_robust.mjx.perturb import Bound, Perturbation, bind
from mjx_robust.problem import Problem

__all__ = ["State", "Trajectory", "MjxSystem", "build", "load_model", "FIELDS", "DERIVED_FIELDS"]

#: fields a controller may observe: integrated state (always fresh) ...
BASIC_FIELDS = ("qpos", "qvel", "time", "act")
#: ... and quantities of the last forward pass (position / velocity / sensor stages)
DERIVED_FIELDS = ("xpos", "xquat", "site_xpos", "subtree_com", "sensordata", "cvel")
FIELDS = BASIC_FIELDS + DERIVED_FIELDS


class State(NamedTuple):
    """What ``observe`` and ``extra`` see of the simulation (unrequested fields are ``None``)."""

    qpos: Any = None
    qvel: Any = None
    time: Any = None
    act: Any = None
    xpos: Any = None
    xquat: Any = None
    site_xpos: Any = None
    subtree_com: Any = None
    sensordata: Any = None
    cvel: Any = None


class Trajectory(NamedTuple):
    """One episode, per control step (leading axis ``steps``): the state after the step and the control applied."""

    qpos: Any
    qvel: Any
    ctrl: Any
    extra: Any = None


def _default_observe(state: State):
    return jnp.concatenate([state.qpos, state.qvel])


def load_model(model: Any, edit: Callable | None = None):
    """A compiled ``mujoco.MjModel`` from a path, an MJCF string, a ``MjSpec`` or a ``MjModel``.

    ``edit(spec)`` may change the ``MjSpec`` before it is compiled (disable a flag MJX lacks,
    change the solver); it needs a path, a string or a spec.
    """
    import mujoco

    if isinstance(model, mujoco.MjModel):
        if edit is not None:
            raise ProblemError("edit= needs the model as a path, an MJCF string or a MjSpec, not a compiled MjModel")
        return model
    try:
        if isinstance(model, mujoco.MjSpec):
            spec = model
        elif isinstance(model, (str, os.PathLike)) and not str(model).lstrip().startswith("<"):
            path = Path(model)
            if not path.is_file():
                raise ProblemError(f"MJCF file {str(path)!r} not found")
            spec = mujoco.MjSpec.from_file(str(path))
        elif isinstance(model, str):
            spec = mujoco.MjSpec.from_string(model)
        else:
            raise ProblemError(f"model must be an MJCF path or string, a mujoco.MjSpec or a mujoco.MjModel; got {type(model).__name__}")
        if edit is not None:
            edit(spec)
        return spec.compile()
    except ProblemError:
        raise
    except Exception as exc:  # MuJoCo's parser / compiler
        raise ProblemError(f"MuJoCo cannot compile the model: {' '.join(str(exc).split())}") from exc


def _put_model(mj_model, where: str):
    mjx = import_mjx()
    try:
        return mjx, mjx.put_model(mj_model)
    except NotImplementedError as exc:
        feature = " ".join(str(exc).split())
        hint = ""
        if "ENBL_ENERGY" in feature:
            hint = " (disable it: edit=lambda spec: setattr(spec.option, 'enableflags', spec.option.enableflags & ~mujoco.mjtEnableBit.mjENBL_ENERGY))"
        raise ProblemError(f"MJX cannot load {where}: it does not implement {feature}{hint}") from exc
    except Exception as exc:
        raise ProblemError(f"MJX cannot load {where}: {type(exc).__name__}: {' '.join(str(exc).split())}") from exc


@dataclasses.dataclass(frozen=True, eq=False)
class MjxSystem:
    """A MuJoCo scene, a controller and perturbations: the MJX episode, a CPU replay and a :class:`Problem`.

    Build it with :func:`build`. ``problem`` is the :class:`~mjx_robust.Problem`;
    :meth:`trajectory` runs one MJX episode (traceable); :mod:`mjx_robust.mjx.cpu` replays
    episodes on CPU MuJoCo and compares.
    """

    name: str
    mj_model: Any
    mjx_model: Any
    policy: Callable
    observe: Callable
    extra: Callable | None
    cost_fn: Callable
    margin_fn: Callable
    outcome_fn: Callable | None
    outcomes: tuple[str, ...]
    steps: int
    fields: tuple[str, ...]
    bound: tuple[Bound, ...]
    design_prior: Any
    failure_prior: Any
    failure_level: float | None
    gradients: str
    physics_call: str
    chunk: int
    where: str
    _cache: dict = dataclasses.field(default_factory=dict, repr=False)

    # -- shapes and flattening ---------------------------------------------------------
    @property
    def timestep(self) -> float:
        return float(self.mj_model.opt.timestep)

    @property
    def duration(self) -> float:
        return self.steps * self.timestep

    @property
    def needs_forward(self) -> bool:
        return any(f in DERIVED_FIELDS for f in self.fields)

    def _flat(self):
        if "flat" not in self._cache:
            x0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(self.design_prior.sample, jax.random.key(0)))
            y0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(self.failure_prior.sample, jax.random.key(0)))
            xf, unravel_x = ravel_pytree(x0)
            yf, unravel_y = ravel_pytree(y0)
            self._cache["flat"] = (xf.size, unravel_x, yf.size, unravel_y)
        return self._cache["flat"]

    def _record_shape(self):
        if "record" not in self._cache:
            nx, ux, ny, uy = self._flat()
            rec = jax.eval_shape(lambda xf, yf: self._episode_records(xf, yf, 1), jnp.zeros(nx), jnp.zeros(ny))
            one = jax.tree.map(lambda s: jnp.zeros(s.shape[1:], s.dtype), rec)
            flat, unravel = ravel_pytree(one)
            self._cache["record"] = (flat.size, unravel)
        return self._cache["record"]

    # -- the model of one sample ---------------------------------------------------------
    def perturbed_model(self, y):
        """The ``mjx.Model`` with the sample's model perturbations applied (traceable)."""
        m = self.mjx_model
        changes: dict[str, Any] = {}
        for b in self.bound:
            if b.spec.target != "model":
                continue
            arr = changes.get(b.spec.field, getattr(m, b.spec.field))
            changes[b.spec.field] = arr.at[b.index].set(b.values(jnp, y[b.name]).astype(arr.dtype))
        return m.replace(**changes) if changes else m

    def initial_qpos_qvel(self, xp, y):
        qpos = xp.asarray(self.mj_model.qpos0, dtype=xp.float32 if xp is jnp else np.float64)
        qvel = xp.zeros(self.mj_model.nv, dtype=qpos.dtype)
        for b in self.bound:
            if b.spec.target == "qpos":
                v = b.values(xp, y[b.name])
                qpos = qpos.at[b.index].set(v) if xp is jnp else _np_set(qpos, b.index, v)
            elif b.spec.target == "qvel":
                v = b.values(xp, y[b.name])
                qvel = qvel.at[b.index].set(v) if xp is jnp else _np_set(qvel, b.index, v)
        return qpos, qvel

    def applied_force(self, xp, y, k):
        """``xfrc_applied`` (nbody, 6) at control step ``k``."""
        f = xp.zeros((self.mj_model.nbody, 6), dtype=xp.float32 if xp is jnp else np.float64)
        for b in self.bound:
            if b.spec.target != "force":
                continue
            first, last = b.steps
            on = (k >= first) & (k < last)
            v = b.values(xp, y[b.name])
            if xp is jnp:
                f = f.at[b.index].set(jnp.where(on, v, 0.0))
            elif on:
                f = _np_set(f, b.index, v)
        return f

    def state_of(self, d) -> State:
        """The :class:`State` of an ``mjx.Data`` / ``mujoco.MjData`` (the requested fields)."""
        return State(**{f: getattr(d, f) for f in self.fields})

    def control(self, x, state: State, t):
        return jnp.asarray(self.policy(x, self.observe(state), t))

    # -- one episode in MJX --------------------------------------------------------------------
    def _episode_records(self, xf, yf, steps=None):
        mjx = _mjx()
        _, unravel_x, _, unravel_y = self._flat()
        x, y = unravel_x(xf), unravel_y(yf)
        m = self.perturbed_model(y)
        qpos, qvel = self.initial_qpos_qvel(jnp, y)
        d = mjx.make_data(m).replace(qpos=qpos, qvel=qvel)
        if self.needs_forward:
            d = mjx.forward(m, d)
        dt = self.timestep
        n = self.steps if steps is None else int(steps)

        def body(d, k):
            u = self.control(x, self.state_of(d), k.astype(jnp.float32) * dt)
            d = d.replace(ctrl=u.astype(d.ctrl.dtype), xfrc_applied=self.applied_force(jnp, y, k))
            d = mjx.step(m, d)
            st = self.state_of(d)
            extra = None if self.extra is None else self.extra(st)
            return d, Trajectory(d.qpos, d.qvel, u, extra)

        _, traj = jax.lax.scan(body, d, jnp.arange(n))
        return traj

    def _episode_flat(self, xf, yf):
        """The trajectory as a (steps, F) float32 array."""
        _, unravel = self._record_shape()
        traj = self._episode_records(xf, yf)
        return jax.vmap(lambda r: ravel_pytree(r)[0])(traj).astype(jnp.float32)

    def unflatten(self, flat) -> Trajectory:
        """A (..., steps, F) array of :meth:`_episode_flat` as a :class:`Trajectory`."""
        _, unravel = self._record_shape()
        lead = flat.shape[:-1]
        rows = flat.reshape(-1, flat.shape[-1])
        traj = jax.vmap(unravel)(rows) if isinstance(rows, jax.Array) else jax.vmap(unravel)(jnp.asarray(rows))
        return jax.tree.map(lambda a: a.reshape(*lead, *a.shape[1:]), traj)

    def _lane(self, xf, yf, dxf, dyf):
        return jax.jvp(self._episode_flat, (xf, yf), (dxf, dyf))

    # -- host calls ------------------------------------------------------------------------------
    def uses_host_call(self) -> bool:
        if self.physics_call == "auto":
            return jax.default_backend() == "cpu"
        return self.physics_call == "host"

    def _jitted(self, kind: str):
        fn = self._cache.get(("jit", kind))
        if fn is None:
            if kind == "primal":
                fn = jax.jit(jax.vmap(self._episode_flat))
            else:
                fn = jax.jit(jax.vmap(self._lane))
            self._cache[("jit", kind)] = fn
        return fn

    def host_primal(self, xs, ys) -> np.ndarray:
        """NumPy: flat trajectories of ``(..., dim x)`` designs against ``(..., dim y)`` samples, in chunks."""
        nx, _, ny, _ = self._flat()
        lead = np.broadcast_shapes(np.shape(xs)[:-1], np.shape(ys)[:-1])
        args = [np.broadcast_to(np.asarray(a, np.float32), (*lead, n)).reshape(-1, n) for a, n in ((xs, nx), (ys, ny))]
        return self._chunks("primal", args, lead)[0]

    def host_lanes(self, xs, ys, dxs, dys):
        nx, _, ny, _ = self._flat()
        lead = np.broadcast_shapes(np.shape(xs)[:-1], np.shape(ys)[:-1], np.shape(dxs)[:-1], np.shape(dys)[:-1])
        args = [
            np.broadcast_to(np.asarray(a, np.float32), (*lead, n)).reshape(-1, n) for a, n in ((xs, nx), (ys, ny), (dxs, nx), (dys, ny))
        ]
        return self._chunks("lanes", args, lead)

    def _chunks(self, kind, args, lead):
        f, _ = self._record_shape()
        n, c = args[0].shape[0], int(self.chunk)
        fn = self._jitted(kind)
        outs: list[list[np.ndarray]] = []
        for start in range(0, n, c):
            part = [a[start : start + c] for a in args]
            pad = c - part[0].shape[0]
            if pad:
                part = [np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) for a in part]
            res = fn(*part)
            res = res if isinstance(res, tuple) else (res,)
            outs.append([np.asarray(r)[: c - pad] for r in res])
        k = 1 if kind == "primal" else 2
        if n == 0:
            return tuple(np.zeros((*lead, self.steps, f), np.float32) for _ in range(k))
        return tuple(np.concatenate([o[i] for o in outs]).reshape(*lead, self.steps, f) for i in range(k))

    def _callback(self, kind, *args):
        f, _ = self._record_shape()
        lead = jnp.broadcast_shapes(*(a.shape[:-1] for a in args))
        shape = jax.ShapeDtypeStruct((*lead, self.steps, f), jnp.float32)
        if kind == "primal":
            return jax.pure_callback(lambda a, b: self.host_primal(a, b), shape, *args, vmap_method="broadcast_all")
        return jax.pure_callback(lambda *a: tuple(self.host_lanes(*a)), (shape, shape), *args, vmap_method="broadcast_all")

    # -- the episode as a differentiable function ---------------------------------------------------
    def flat_trajectory(self):
        """``fn(x_flat, y_flat) -> (steps, F)``, with the reverse-mode rule of the module doc."""
        if "traj_fn" in self._cache:
            return self._cache["traj_fn"]
        host = self.uses_host_call()
        nx, _, ny, _ = self._flat()

        def primal(xf, yf):
            return self._callback("primal", xf, yf) if host else self._episode_flat(xf, yf)

        if self.gradients == "none":
            self._cache["traj_fn"] = primal
            return primal

        @jax.custom_vjp
        def traj(xf, yf):
            return primal(xf, yf)

        def fwd(xf, yf):
            xv, yv = xf.value, yf.value
            rows = (list(range(nx)) if xf.perturbed else []) + (list(range(nx, nx + ny)) if yf.perturbed else [])
            if not rows:
                return primal(xv, yv), None
            eye = np.eye(nx + ny, dtype=np.float32)[rows]
            dx, dy = jnp.asarray(eye[:, :nx]), jnp.asarray(eye[:, nx:])
            xs = jnp.broadcast_to(xv, (len(rows), nx))
            ys = jnp.broadcast_to(yv, (len(rows), ny))
            if host:
                values, tangents = self._callback("lanes", xs, ys, dx, dy)
            else:
                values, tangents = jax.vmap(self._lane)(xs, ys, dx, dy)
            return values[0], (tangents, xf.perturbed, yf.perturbed)

        def bwd(res, g):
            if res is None or isinstance(g, SymbolicZero):
                return jnp.zeros(nx, jnp.float32), jnp.zeros(ny, jnp.float32)
            tangents, x_p, y_p = res
            grads = jnp.einsum("ktf,tf->k", tangents, g)
            gx = grads[:nx] if x_p else jnp.zeros(nx, jnp.float32)
            gy = (grads[nx:] if x_p else grads) if y_p else jnp.zeros(ny, jnp.float32)
            return gx, gy

        traj.defvjp(fwd, bwd, symbolic_zeros=True)
        self._cache["traj_fn"] = traj
        return traj

    def trajectory(self, x, y) -> Trajectory:
        """One MJX episode of design ``x`` against sample ``y`` (traceable, differentiable per ``gradients``)."""
        xf = ravel_pytree(x)[0].astype(jnp.float32)
        yf = ravel_pytree(y)[0].astype(jnp.float32)
        return self.unflatten(self.flat_trajectory()(xf, yf))

    def evaluate_trajectory(self, traj: Trajectory):
        """``(J, margin)`` of a trajectory (either back end's)."""
        return jnp.asarray(self.cost_fn(traj), jnp.float32), jnp.asarray(self.margin_fn(traj), jnp.float32)

    def classify(self, traj: Trajectory):
        """The outcome class (int) of a trajectory: ``outcome(traj)``, else 0 = ok, 1 = failed."""
        if self.outcome_fn is None:
            return jnp.where(self.margin_fn(traj) >= 0, 1, 0).astype(jnp.int32)
        return jnp.asarray(self.outcome_fn(traj), jnp.int32)

    def cost(self, x, y):
        """The Problem's cost: ``(J, margin)`` of one MJX episode."""
        return self.evaluate_trajectory(self.trajectory(x, y))

    @property
    def problem(self):
        if "problem" not in self._cache:
            self._cache["problem"] = Problem(
                cost=self.cost,
                design_prior=self.design_prior,
                failure_prior=self.failure_prior,
                failure_level=self.failure_level,
                failure_fn=lambda cost, margin: margin,
                has_aux=True,
                name=self.name,
            )
        return self._cache["problem"]

    # -- checks ------------------------------------------------------------------------------------
    def check(self) -> None:
        """Trace one step and the cost on prior-shaped inputs; raise :class:`ProblemError` on a mismatch."""
        x = jax.eval_shape(self.design_prior.sample, jax.random.key(0))
        nu = self.mj_model.nu
        st = State(**{f: jax.ShapeDtypeStruct(np.shape(getattr(_data_like(self), f)), jnp.float32) for f in self.fields})
        try:
            obs = jax.eval_shape(self.observe, st)
        except Exception as exc:
            raise ProblemError(
                f"{self.name}: observe(state) failed: {type(exc).__name__}: {exc} (the state has the fields {', '.join(self.fields)}; "
                "ask for others with fields=...)"
            ) from exc
        try:
            u = jax.eval_shape(self.policy, x, obs, jax.ShapeDtypeStruct((), jnp.float32))
        except Exception as exc:
            raise ProblemError(f"{self.name}: policy(design, obs, t) failed on prior-shaped inputs: {type(exc).__name__}: {exc}") from exc
        if not hasattr(u, "shape") or tuple(u.shape) != (nu,):
            got = tuple(u.shape) if hasattr(u, "shape") else type(u).__name__
            raise ProblemError(f"{self.name}: policy(design, obs, t) must return one control per actuator, shape ({nu},); got {got}")
        nx, _, ny, _ = self._flat()
        try:
            traj = jax.eval_shape(lambda a, b: self.unflatten(self._episode_flat(a, b)), jnp.zeros(nx), jnp.zeros(ny))
            j, m = jax.eval_shape(self.evaluate_trajectory, traj)
        except ProblemError:
            raise
        except Exception as exc:
            raise ProblemError(f"{self.name}: cost(traj) or margin(traj) failed: {type(exc).__name__}: {exc}") from exc
        if j.shape != () or m.shape != ():
            raise ProblemError(f"{self.name}: cost(traj) and margin(traj) must return scalars; got shapes {j.shape} and {m.shape}")
        if self.outcome_fn is not None:
            c = jax.eval_shape(self.classify, traj)
            if c.shape != ():
                raise ProblemError(f"{self.name}: outcome(traj) must return one integer class; got shape {c.shape}")


def _np_set(arr, index, v):
    arr = np.array(arr, copy=True)
    arr[index] = v
    return arr


def _mjx():
    return import_mjx()


def _data_like(system: MjxSystem):
    d = system._cache.get("data0")
    if d is None:
        d = _mjx().make_data(system.mjx_model)
        system._cache["data0"] = d
    return d


def build(
    model: Any,
    *,
    policy: Callable,
    design_prior: Any,
    perturbations: Sequence[Perturbation],
    cost: Callable,
    margin: Callable,
    duration: float | None = None,
    steps: int | None = None,
    observe: Callable | None = None,
    extra: Callable | None = None,
    outcome: Callable | None = None,
    outcomes: Sequence[str] | None = None,
    fields: Sequence[str] = ("qpos", "qvel", "time"),
    failure_level: float | None = None,
    edit: Callable | None = None,
    gradients: str = "forward",
    physics_call: str = "auto",
    chunk: int = 16,
    name: str = "mujoco",
) -> MjxSystem:
    """Turn a MuJoCo model and a controller into an :class:`MjxSystem` (``.problem`` is the Problem).

    Args:
      model: an MJCF path or string, a ``mujoco.MjSpec`` or a ``mujoco.MjModel``.
      policy: ``u = policy(design, obs, t)``, a JAX function returning ``(nu,)`` controls.
      design_prior: the prior of the design (any PyTree the policy takes).
      perturbations: the exogenous parameters (:mod:`mjx_robust.mjx.perturb`); ``y`` is the dict
        of their values, its prior the :class:`~mjx_robust.priors.Joint` of theirs.
      cost: ``J = cost(traj)`` (higher is worse) of a :class:`Trajectory`.
      margin: ``margin(traj)``, failure iff ``>= 0``.
      duration / steps: the episode length (seconds, rounded to steps of the model's timestep, or steps).
      observe: ``obs = observe(state)`` (default: ``concatenate([qpos, qvel])``).
      extra: optional ``extra(state)`` recorded after every step (``traj.extra``).
      outcome, outcomes: optional ``outcome(traj) -> int`` class and the classes' names, for the
        validation table (default: ``("ok", "failed")`` from the margin).
      fields: the :class:`State` fields the functions read (:data:`FIELDS`).
      failure_level: the cost level of a failure on tables (the margin decides).
      edit: ``edit(spec)`` changes the ``MjSpec`` before compiling (see :func:`load_model`).
      gradients: ``"forward"`` (see the module doc) or ``"none"``.
      physics_call: ``"auto"`` (host call on CPU), ``"host"`` or ``"inline"``.
      chunk: lanes per host-call chunk.
      name: the problem's name.
    """

    where = str(model) if isinstance(model, (str, os.PathLike)) and not str(model).lstrip().startswith("<") else "the model"
    mj_model = load_model(model, edit)
    _, mjx_model = _put_model(mj_model, where)
    if not callable(policy):
        raise ProblemError(f"policy must be callable (design, obs, t) -> ctrl; got {type(policy).__name__}")
    for fn, label in ((cost, "cost"), (margin, "margin")):
        if not callable(fn):
            raise ProblemError(f"{label} must be callable (traj) -> scalar; got {type(fn).__name__}")
    if (duration is None) == (steps is None):
        raise ProblemError("give the episode length as exactly one of duration= (seconds) or steps=")
    dt = float(mj_model.opt.timestep)
    n = int(steps) if steps is not None else int(round(float(duration) / dt))
    if n < 1:
        raise ProblemError(f"the episode must have at least one step of {dt} s; got {n}")
    fields = tuple(fields)
    bad = [f for f in fields if f not in FIELDS]
    if bad:
        raise ProblemError(f"unknown state fields {bad}; choose from {', '.join(FIELDS)}")
    if gradients not in ("forward", "none"):
        raise ProblemError(f"gradients must be 'forward' or 'none'; got {gradients!r}")
    if physics_call not in ("auto", "host", "inline"):
        raise ProblemError(f"physics_call must be 'auto', 'host' or 'inline'; got {physics_call!r}")
    if int(chunk) < 1:
        raise ProblemError(f"chunk must be >= 1; got {chunk}")
    perturbations = list(perturbations)
    if not perturbations:
        raise ProblemError("give at least one perturbation: the exogenous parameters the failures are made of")
    bound = tuple(bind(perturbations, mj_model, mjx_model, dt))
    if outcome is None:
        names = ("ok", "failed")
    else:
        names = tuple(outcomes or ())
        if not names:
            raise ProblemError("outcome= needs outcomes=(the names of its classes, in the order of their codes)")
    system = MjxSystem(
        name=name,
        mj_model=mj_model,
        mjx_model=mjx_model,
        policy=policy,
        observe=observe or _default_observe,
        extra=extra,
        cost_fn=cost,
        margin_fn=margin,
        outcome_fn=outcome,
        outcomes=names,
        steps=n,
        fields=fields,
        bound=bound,
        design_prior=design_prior,
        failure_prior=priors.Joint({b.name: b.spec.prior for b in bound}),
        failure_level=failure_level,
        gradients=gradients,
        physics_call=physics_call,
        chunk=int(chunk),
        where=where,
    )
    system.check()
    return system
