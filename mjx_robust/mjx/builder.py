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

``state`` is a :class:`State` with ``qpos``, ``qvel``, ``time`` and the fields ``fields`` adds,
``None`` for the others; both back ends build it the same way. The trajectory also gives bodies,
sites and sensors by name (``traj.body("hand").xpos``; :class:`Trajectory`), resolved at build time.

**Checks.** :func:`build` refuses structural mistakes in one line (names, shapes, MJX features,
MJCF errors naming the file, an ``observe`` returning None); :class:`MjxProblem` checks, when an
engine starts, that a few prior samples' episodes are finite (:func:`check_finite`). On CPU
:func:`build` applies :mod:`mjx_robust.xla_cpu`'s flags while JAX has not started, and warns
when it has without them (:func:`cpu_flags`).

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

import copy
import dataclasses
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax._src import xla_bridge
from jax.custom_derivatives import SymbolicZero
from jax.flatten_util import ravel_pytree

from mjx_robust import priors, xla_cpu
from mjx_robust.assets import import_mjx
from mjx_robust.errors import ProblemError
from mjx_robust.mjx.perturb import Bound, Perturbation, _object_id, bind
from mjx_robust.problem import Problem

__all__ = [
    "State",
    "Trajectory",
    "NamedRecord",
    "MjxSystem",
    "MjxProblem",
    "build",
    "load_model",
    "check_finite",
    "first_nonfinite_control",
    "FIELDS",
    "DEFAULT_FIELDS",
    "DERIVED_FIELDS",
    "NAMED",
]

#: fields a controller may observe: integrated state (always fresh) ...
BASIC_FIELDS = ("qpos", "qvel", "time", "act")
#: the fields every :class:`State` has; ``fields=`` adds to them
DEFAULT_FIELDS = ("qpos", "qvel", "time")
#: ... and quantities of the last forward pass (position / velocity / sensor stages)
DERIVED_FIELDS = ("xpos", "xquat", "site_xpos", "subtree_com", "sensordata", "cvel")
FIELDS = BASIC_FIELDS + DERIVED_FIELDS
CHECK_KEY_SALT = 0xC4EC  # the build-time check's samples: fold_in(key(0), salt)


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


#: what the name accessors of a :class:`Trajectory` give: kind -> {attribute: (mjData field, shape)}
NAMED = {
    "body": {"xpos": ("xpos", (3,)), "xquat": ("xquat", (4,)), "subtree_com": ("subtree_com", (3,)), "cvel": ("cvel", (6,))},
    "site": {"xpos": ("site_xpos", (3,)), "xmat": ("site_xmat", (3, 3))},
    "sensor": {"value": ("sensordata", None)},
}
_OBJ = {"body": "mjOBJ_BODY", "site": "mjOBJ_SITE", "sensor": "mjOBJ_SENSOR"}


class NamedRecord(NamedTuple):
    """One quantity a :class:`Trajectory` records by name: ``traj.body(name).attr`` and the like."""

    kind: str  # body, site or sensor
    name: str
    attr: str  # xpos, xquat, ... ("value" for a sensor)
    field: str  # the mjData / mjx.Data field
    index: Any  # a row (body, site) or a slice of sensordata
    shape: tuple[int, ...]

    @property
    def key(self) -> str:
        return f"{self.kind}:{self.name}:{self.attr}"

    def take(self, d):
        """The value in ``mjx.Data`` / ``mujoco.MjData`` ``d`` (``site_xmat`` as a 3 x 3 matrix in both)."""
        return getattr(d, self.field)[self.index].reshape(self.shape)


def resolve_named(mj_model, kind: str, name: str, attr: str) -> NamedRecord:
    """``traj.<kind>(name).<attr>`` against the compiled model; a :class:`ProblemError` names what is missing."""
    import mujoco

    call = f"traj.{kind}({name!r})" + ("" if kind == "sensor" else f".{attr}")
    if attr not in NAMED[kind]:
        raise ProblemError(f"{call}: a {kind} has {', '.join(NAMED[kind])}")
    i = _object_id(mujoco, mj_model, _OBJ[kind], name, call)
    field, shape = NAMED[kind][attr]
    if kind == "sensor":
        adr, dim = int(mj_model.sensor_adr[i]), int(mj_model.sensor_dim[i])
        return NamedRecord(kind, name, attr, field, slice(adr, adr + dim), (dim,))
    return NamedRecord(kind, name, attr, field, i, shape)


class _Probe:
    """The ``named`` of the trajectory that :meth:`MjxSystem.check` traces the cost with: it resolves
    each name asked for against the model (refusing unknown ones) and notes it, so that episodes
    record exactly what ``cost``, ``margin`` and ``outcome`` read."""

    def __init__(self, mj_model, steps: int):
        self.mj_model, self.steps, self.asked = mj_model, steps, {}

    def get(self, kind, name, attr):
        rec = resolve_named(self.mj_model, kind, name, attr)
        self.asked.setdefault(rec.key, rec)
        return jnp.zeros((self.steps, *rec.shape), jnp.float32)


class _Named:
    __slots__ = ("_traj", "_kind", "_name")

    def __init__(self, traj, kind, name):
        self._traj, self._kind, self._name = traj, kind, name

    def __getattr__(self, attr):
        return self._traj._named(self._kind, self._name, attr)

    def __repr__(self):
        return f"traj.{self._kind}({self._name!r})"


class Trajectory(NamedTuple):
    """One episode, per control step (leading axis ``steps``): the state after the step and the control applied.

    By name (resolved when the system is built: a name the model lacks is refused then):
    ``traj.body("hand").xpos`` (also ``xquat``, ``subtree_com``, ``cvel``),
    ``traj.site("tip").xpos`` (and ``xmat``, 3 x 3) and ``traj.sensor("touch")`` (its
    ``sensordata`` entries), each ``(steps, ...)``. These are MuJoCo's values after each control
    step, computed by the step's forward pass, i.e. from the state at the start of its last
    physics step (for ``xpos``: the pose one step before ``traj.qpos``), the same on both back ends.
    Only what ``cost``, ``margin`` and ``outcome`` read is recorded (``named``).
    """

    qpos: Any
    qvel: Any
    ctrl: Any
    extra: Any = None
    named: Any = None  # {NamedRecord.key: (steps, ...) array}

    def body(self, name: str) -> _Named:
        """``.xpos``, ``.xquat``, ``.subtree_com``, ``.cvel`` of the body called ``name``."""
        return _Named(self, "body", name)

    def site(self, name: str) -> _Named:
        """``.xpos``, ``.xmat`` of the site called ``name``."""
        return _Named(self, "site", name)

    def sensor(self, name: str):
        """The ``sensordata`` entries of the sensor called ``name``, ``(steps, dim)``."""
        return self._named("sensor", name, "value")

    def _named(self, kind, name, attr):
        if isinstance(self.named, _Probe):
            return self.named.get(kind, name, attr)
        key = f"{kind}:{name}:{attr}"
        if not self.named or key not in self.named:
            call = f"traj.{kind}({name!r})" + ("" if kind == "sensor" else f".{attr}")
            raise ProblemError(f"{call} was not recorded: trajectories record what cost, margin and outcome read when the system is built")
        return self.named[key]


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
    where = "the MJCF string"
    if isinstance(model, mujoco.MjSpec):
        where = "the MjSpec"
    elif isinstance(model, (str, os.PathLike)) and not str(model).lstrip().startswith("<"):
        where = str(model)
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
        raise ProblemError(f"MuJoCo cannot compile {where}: {' '.join(str(exc).split())}") from exc


def cpu_flags() -> bool:
    """Make sure MJX on CPU runs with :mod:`mjx_robust.xla_cpu`'s flags: add them to ``XLA_FLAGS``
    while JAX has no back end yet (returns True); once JAX's CPU client exists without them (a
    ``jnp`` array was made before, e.g. at import time), they can no longer act: warn, naming the
    fix, and return False. No effect off CPU."""
    if not xla_bridge.backends_are_initialized():
        xla_cpu.apply()
        return True
    if jax.default_backend() != "cpu":
        return True
    wanted = os.environ.get("MJX_ROBUST_XLA_CPU_FLAGS", xla_cpu.CPU_XLA_FLAGS).split()
    have = os.environ.get("XLA_FLAGS", "")
    missing = [f for f in wanted if f.split("=")[0] not in have]  # a flag set to another value is the user's choice
    if missing:
        warnings.warn(
            f"JAX's CPU back end started without the XLA flags {' '.join(missing)} (a JAX array existed before "
            "mjx_robust.mjx.build), so MJX episodes compile and run slower on CPU. "
            "Call mjx_robust.xla_cpu.apply() before anything creates a JAX array, e.g. first thing in your script.",
            UserWarning,
            stacklevel=3,
        )
        return False
    return True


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


@dataclasses.dataclass(frozen=True)
class MjxProblem(Problem):
    """The :class:`~mjx_robust.Problem` of an :class:`MjxSystem`: its :meth:`check` (which an
    :class:`~mjx_robust.engine.Engine` calls when it starts) also runs the episodes of a few prior
    samples and refuses non-finite observations, controls, states, costs or margins
    (:func:`check_finite`); building the system stays free of episode compiles."""

    finite_check: Callable | None = dataclasses.field(default=None, repr=False, compare=False)

    def check(self) -> None:
        super().check()
        if self.finite_check is not None:
            self.finite_check()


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
    check_samples: int = 4
    _cache: dict = dataclasses.field(default_factory=dict, repr=False)

    # -- shapes and flattening ---------------------------------------------------------
    @property
    def timestep(self) -> float:
        return float(self.mj_model.opt.timestep)

    @property
    def duration(self) -> float:
        return self.steps * self.timestep

    @property
    def named_records(self) -> tuple[NamedRecord, ...]:
        """What the trajectories record by name (found by :meth:`check` when the system is built)."""
        return self._cache.get("named", ())

    def _probe_names(self) -> None:
        """Trace ``cost``, ``margin`` and ``outcome`` on a stand-in trajectory: resolve the names they ask for."""
        nu = self.mj_model.nu
        probe = _Probe(self.mj_model, self.steps)
        st = State(**{f: jax.ShapeDtypeStruct(np.shape(getattr(_data_like(self), f)), jnp.float32) for f in self.fields})
        extra_shape = None if self.extra is None else jax.eval_shape(self.extra, st)

        def run():
            z = lambda *shape: jnp.zeros((self.steps, *shape), jnp.float32)  # noqa: E731
            ex = jax.tree.map(lambda a: jnp.zeros((self.steps, *a.shape), a.dtype), extra_shape)
            traj = Trajectory(z(self.mj_model.nq), z(self.mj_model.nv), z(nu), ex, probe)
            out = [self.cost_fn(traj), self.margin_fn(traj)]
            if self.outcome_fn is not None:
                out.append(self.outcome_fn(traj))
            return out

        try:
            jax.eval_shape(run)
        except ProblemError:
            raise
        except Exception:
            pass  # the errors of cost / margin themselves are reported by check() on the real trajectory
        self._cache["named"] = tuple(probe.asked.values())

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

    def cpu_model(self, y, substeps: int = 1):
        """CPU MuJoCo: a copy of the ``MjModel`` with sample ``y``'s model perturbations (NumPy values), and
        its ``MjData`` at the sample's initial state (``substeps`` > 1: a timestep that many times smaller)."""
        import mujoco

        base = self.mj_model
        m = copy.copy(base)
        for b in self.bound:
            if b.spec.target == "model":
                getattr(m, b.spec.field)[b.index] = b.values(np, y[b.name])
        if substeps > 1:
            m.opt.timestep = base.opt.timestep / substeps
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = self.initial_qpos_qvel(np, y)
        if self.needs_forward:
            mujoco.mj_forward(m, d)
        return m, d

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
            named = {r.key: r.take(d) for r in self.named_records} or None
            return d, Trajectory(d.qpos, d.qvel, u, extra, named)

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

    def evaluate_fn(self):
        """Jitted: ``(cost, margin, outcome class)`` of a batch of trajectories (leading axis)."""
        fn = self._cache.get("evaluate")
        if fn is None:
            fn = jax.jit(jax.vmap(lambda t: (*self.evaluate_trajectory(t), self.classify(t))))
            self._cache["evaluate"] = fn
        return fn

    def cost(self, x, y):
        """The Problem's cost: ``(J, margin)`` of one MJX episode."""
        return self.evaluate_trajectory(self.trajectory(x, y))

    @property
    def problem(self):
        if "problem" not in self._cache:
            self._cache["problem"] = MjxProblem(
                finite_check=self.check_finite,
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
    def check_finite(self) -> None:
        """:func:`check_finite` on ``check_samples`` prior samples, once (an engine calls it when it starts)."""
        if not self._cache.get("finite_checked"):
            check_finite(self, self.check_samples)
            self._cache["finite_checked"] = True

    def check(self) -> None:
        """Trace one step and the cost on prior-shaped inputs; raise :class:`ProblemError` on a mismatch
        (and on a name the model lacks in ``traj.body(...)``, ``traj.site(...)``, ``traj.sensor(...)``)."""
        self._probe_names()
        x = jax.eval_shape(self.design_prior.sample, jax.random.key(0))
        nu = self.mj_model.nu
        st = State(**{f: jax.ShapeDtypeStruct(np.shape(getattr(_data_like(self), f)), jnp.float32) for f in self.fields})
        hint = f"the state has the fields {', '.join(self.fields)}; the others are None unless fields= asks for them"
        try:
            obs = jax.eval_shape(self.observe, st)
        except Exception as exc:
            raise ProblemError(f"{self.name}: observe(state) failed: {type(exc).__name__}: {exc} ({hint})") from exc
        leaves = jax.tree.leaves(obs, is_leaf=lambda a: a is None)
        if obs is None or not leaves or any(a is None for a in leaves):
            got = "None" if obs is None else ("nothing" if not leaves else "a structure with None in it")
            raise ProblemError(f"{self.name}: observe(state) returned {got}, not an array for the policy ({hint})")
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


def _first(bad) -> int | None:
    """The first index along the leading axis where ``bad`` (steps, ...) is true, else None."""
    rows = np.flatnonzero(np.asarray(bad).reshape(np.shape(bad)[0], -1).any(axis=1))
    return int(rows[0]) if rows.size else None


def _entries(v) -> str:
    v = np.asarray(v).reshape(-1)
    bad = np.flatnonzero(~np.isfinite(v))
    kinds = sorted({"NaN" if np.isnan(v[i]) else "inf" for i in bad})
    shown = ", ".join(str(int(i)) for i in bad[:8]) + (", ..." if bad.size > 8 else "")
    return f"{'/'.join(kinds)} at entries [{shown}] of {v.size}"


def check_finite(system: MjxSystem, n: int, seed: int = 0) -> None:
    """``n`` MJX episodes of prior designs against prior samples: a :class:`ProblemError` naming the
    first part that is non-finite (the observation, the policy's controls, the simulation, the cost or
    the margin), the control step and the entries, in one line.

    The episodes run through :meth:`MjxSystem.host_primal`, the compiled function an engine round
    calls on CPU (so the check adds no compile there); only when a control is non-finite is the
    sample replayed on CPU MuJoCo to tell the observation from the policy.
    """
    if n < 1:
        return
    kx, ky = jax.random.split(jax.random.fold_in(jax.random.key(seed), CHECK_KEY_SALT))
    xs = jax.vmap(system.design_prior.sample)(jax.random.split(kx, n))
    ys = jax.vmap(system.failure_prior.sample)(jax.random.split(ky, n))
    xf = np.asarray(jax.vmap(lambda a: ravel_pytree(a)[0])(xs), np.float32)
    yf = np.asarray(jax.vmap(lambda a: ravel_pytree(a)[0])(ys), np.float32)
    traj = system.unflatten(jnp.asarray(system.host_primal(xf, yf)))
    cost, margin = system.evaluate_fn()(traj)[:2]
    cost, margin = np.asarray(cost), np.asarray(margin)
    problems = []
    for i in range(n):
        ctrl, qpos, qvel = (np.asarray(a[i]) for a in (traj.ctrl, traj.qpos, traj.qvel))
        k_u = _first(~np.isfinite(ctrl))
        k_s = _first(~(np.isfinite(qpos).all(axis=-1) & np.isfinite(qvel).all(axis=-1)))
        if k_u is not None and (k_s is None or k_u <= k_s):
            problems.append((i, "control", k_u, ctrl[k_u]))
        elif k_s is not None:
            problems.append((i, "simulation", k_s, np.concatenate([qpos[k_s], qvel[k_s]])))
        elif not np.isfinite(cost[i]):
            problems.append((i, "cost", None, cost[i]))
        elif not np.isfinite(margin[i]):
            problems.append((i, "margin", None, margin[i]))
    if not problems:
        return
    i, part, k, value = problems[0]
    x, y = jax.tree.map(lambda a: a[i], xs), jax.tree.map(lambda a: np.asarray(a[i]), ys)
    dt = system.timestep
    if part == "control":
        found = first_nonfinite_control(system, x, y, k + 1)
        if found is not None and found[0] == "observation":
            k, value = found[1], found[2]
            what = f"observe(state) is non-finite ({_entries(value)}) at control step {k} (t = {k * dt:.4g} s)"
        else:
            k, value = (found[1], found[2]) if found is not None else (k, value)
            what = f"policy(design, obs, t) is non-finite ({_entries(value)} of the controls) at control step {k} (t = {k * dt:.4g} s), from a finite observation"
    elif part == "simulation":
        what = f"the simulation is non-finite ({_entries(value)} of qpos and qvel) after control step {k} (t = {(k + 1) * dt:.4g} s), with finite controls"
    else:
        what = f"{part}(traj) is {'NaN' if np.isnan(value) else value} on a finite trajectory"
    raise ProblemError(
        f"{system.name}: {what}, in prior sample {i} ({len(problems)} of {n} checked prior samples non-finite): "
        "failure chains would reject every such proposal; fix it, or pass check_samples=0 to skip this check"
    )


def first_nonfinite_control(system: MjxSystem, x, y, steps: int):
    """Replay design ``x`` against one sample ``y`` on CPU MuJoCo for up to ``steps`` control steps:
    ``("observation", k, obs)`` or ``("policy", k, u)`` at the first step whose observation or control
    is non-finite, else None (what :func:`check_finite` reports)."""
    import mujoco

    y = {k: np.asarray(v, dtype=np.float64) for k, v in y.items()}
    m, d = system.cpu_model(y)
    observe = system._cache.setdefault("observe_jit", jax.jit(system.observe))
    policy = system._cache.setdefault("policy_jit", jax.jit(lambda x, obs, t: jnp.asarray(system.policy(x, obs, t))))
    x = jax.tree.map(jnp.asarray, x)
    dt = system.timestep
    for k in range(int(steps)):
        obs = observe(State(**{f: np.asarray(getattr(d, f), dtype=np.float32) for f in system.fields}))
        flat = np.concatenate([np.ravel(np.asarray(a)) for a in jax.tree.leaves(obs)] or [np.zeros(0)])
        if not np.all(np.isfinite(flat)):
            return ("observation", k, flat)
        u = np.asarray(policy(x, obs, np.float32(k * dt)), dtype=np.float64)
        if not np.all(np.isfinite(u)):
            return ("policy", k, u)
        d.ctrl[:] = u
        d.xfrc_applied[:] = system.applied_force(np, y, k)
        mujoco.mj_step(m, d)
    return None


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
    fields: Sequence[str] = (),
    failure_level: float | None = None,
    edit: Callable | None = None,
    gradients: str = "forward",
    physics_call: str = "auto",
    chunk: int = 16,
    check_samples: int = 4,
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
      fields: :class:`State` fields the functions read besides ``qpos``, ``qvel`` and ``time``,
        which every state has (:data:`FIELDS`; e.g. ``("xpos", "sensordata")``).
      failure_level: the cost level of a failure on tables (the margin decides).
      edit: ``edit(spec)`` changes the ``MjSpec`` before compiling (see :func:`load_model`).
      gradients: ``"forward"`` (see the module doc) or ``"none"``.
      physics_call: ``"auto"`` (host call on CPU), ``"host"`` or ``"inline"``.
      chunk: lanes per host-call chunk.
      check_samples: prior samples whose episodes must be finite (:func:`check_finite`: the
        observation, the controls, the simulation, the cost and the margin), checked once when an
        engine starts on the problem (``problem.check()``); 0 skips the check. On CPU it runs the
        compiled episode the engine's rounds call anyway; where the episode is inlined (GPUs) it
        compiles the episode once more.
      name: the problem's name.
    """

    cpu_flags()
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
    fields = (fields,) if isinstance(fields, str) else tuple(fields)
    bad = [f for f in fields if f not in FIELDS]
    fields = tuple(dict.fromkeys((*DEFAULT_FIELDS, *fields)))
    if bad:
        raise ProblemError(f"unknown state fields {bad}; choose from {', '.join(FIELDS)}")
    if gradients not in ("forward", "none"):
        raise ProblemError(f"gradients must be 'forward' or 'none'; got {gradients!r}")
    if physics_call not in ("auto", "host", "inline"):
        raise ProblemError(f"physics_call must be 'auto', 'host' or 'inline'; got {physics_call!r}")
    if int(chunk) < 1:
        raise ProblemError(f"chunk must be >= 1; got {chunk}")
    if int(check_samples) < 0:
        raise ProblemError(f"check_samples must be >= 0; got {check_samples}")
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
        check_samples=int(check_samples),
    )
    system.check()
    return system
