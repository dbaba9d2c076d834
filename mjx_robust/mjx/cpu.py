"""The same episodes on CPU MuJoCo (``mujoco.mj_step``), and the MJX-versus-CPU agreement table.

:func:`cpu_trajectories` replays a design against a batch of exogenous samples: one copy of the
``mujoco.MjModel`` per sample with the sample's model perturbations written into it, the same
initial state, and the episodes stepped in lockstep, so that the controller (the same JAX
``observe`` and ``policy``, jitted and vmapped over the batch) is called once per step for all
of them. Pushes are applied at the same control steps as in MJX. With ``substeps > 1`` each
control step is ``substeps`` MuJoCo steps of ``timestep / substeps`` (the control held): an
accurate reference rather than the same discretisation.

:func:`validate_designs` runs designs on both back ends against the same fresh samples and
reports, per design, each back end's failure rate (95 % Wilson interval), the outcome classes'
agreement (per class: ``given_cpu`` = P(MJX says c | CPU says c), ``given_mjx`` the converse),
the confusion matrix and the cost differences.
"""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ConfigError
from mjx_robust.mjx.builder import DERIVED_FIELDS, MjxSystem, State, Trajectory
from mjx_robust.stress import wilson_interval

__all__ = [
    "VALIDATION_KEY_SALT",
    "sample_exogenous",
    "cpu_trajectories",
    "mjx_trajectories",
    "compare",
    "summary_lines",
    "validate_designs",
]

VALIDATION_KEY_SALT = 0xB17  # the validation samples come from fold_in(key(seed), salt)


def sample_exogenous(system: MjxSystem, key: jax.Array, n: int) -> dict[str, np.ndarray]:
    """``n`` samples of ``y`` (leading axis), sample ``i`` from ``fold_in(key, i)``."""
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n, dtype=jnp.uint32))
    return jax.tree.map(np.asarray, jax.vmap(system.failure_prior.sample)(keys))


def _sample(ys, i):
    return {k: np.asarray(v[i], dtype=np.float64) for k, v in ys.items()}


def _n_of(ys) -> int:
    return int(np.shape(next(iter(ys.values())))[0])


def _jitted(system: MjxSystem, key: str, make):
    fn = system._cache.get(("cpu", key))
    if fn is None:
        fn = make()
        system._cache[("cpu", key)] = fn
    return fn


def cpu_trajectories(system: MjxSystem, x, ys, *, substeps: int = 1, keep_bodies: bool = False):
    """CPU MuJoCo trajectories of design ``x`` against samples ``ys`` (a dict with a leading axis).

    Returns a :class:`Trajectory` of NumPy arrays with leading axes ``(n, steps)``; with
    ``keep_bodies`` also ``(xpos, xquat)`` of every body after each control step (drawing).
    """
    import mujoco

    if int(substeps) < 1:
        raise ConfigError(f"substeps must be >= 1; got {substeps}")
    n, steps, sub = _n_of(ys), system.steps, int(substeps)
    base = system.mj_model
    models, datas = [], []
    for i in range(n):
        m, d = system.cpu_model(_sample(ys, i), sub)
        models.append(m)
        datas.append(d)
    samples = [_sample(ys, i) for i in range(n)]
    control = _jitted(system, "control", lambda: jax.jit(jax.vmap(system.control, in_axes=(None, 0, None))))
    extra = None
    if system.extra is not None:
        extra = _jitted(system, "extra", lambda: jax.jit(jax.vmap(system.extra)))
    nq, nv, nu = base.nq, base.nv, base.nu
    qpos = np.zeros((n, steps, nq))
    qvel = np.zeros((n, steps, nv))
    ctrl = np.zeros((n, steps, nu))
    extras = []
    records = system.named_records
    named = {r.key: np.zeros((n, steps, *r.shape)) for r in records}
    bodies = (np.zeros((n, steps, base.nbody, 3)), np.zeros((n, steps, base.nbody, 4))) if keep_bodies else None
    x = jax.tree.map(jnp.asarray, x)

    def gather() -> State:
        return State(**{f: np.stack([np.asarray(getattr(d, f), dtype=np.float32) for d in datas]) for f in system.fields})

    dt = float(base.opt.timestep)
    for k in range(steps):
        u = np.asarray(control(x, gather(), np.float32(k * dt)), dtype=np.float64)
        for i, (m, d) in enumerate(zip(models, datas)):
            d.ctrl[:] = u[i]
            d.xfrc_applied[:] = system.applied_force(np, samples[i], k)
            for _ in range(sub):
                mujoco.mj_step(m, d)
            qpos[i, k], qvel[i, k], ctrl[i, k] = d.qpos, d.qvel, u[i]
            for r in records:
                named[r.key][i, k] = r.take(d)
            if keep_bodies:
                bodies[0][i, k], bodies[1][i, k] = d.xpos, d.xquat
        if extra is not None:
            extras.append(jax.tree.map(np.asarray, extra(gather())))
    ex = None
    if extra is not None:
        ex = jax.tree.map(lambda *a: np.stack(a, axis=1), *extras)
    traj = Trajectory(qpos, qvel, ctrl, ex, named or None)
    return (traj, bodies) if keep_bodies else traj


def mjx_trajectories(system: MjxSystem, x, ys) -> Trajectory:
    """MJX trajectories of design ``x`` against samples ``ys`` (chunks of one compiled episode)."""
    xf = np.asarray(jax.flatten_util.ravel_pytree(jax.tree.map(jnp.asarray, x))[0], np.float32)
    yf = np.stack([np.asarray(jax.flatten_util.ravel_pytree(jax.tree.map(jnp.asarray, _sample(ys, i)))[0]) for i in range(_n_of(ys))])
    flat = system.host_primal(xf[None], yf.astype(np.float32))
    return jax.tree.map(np.asarray, system.unflatten(jnp.asarray(flat)))


def evaluate(system: MjxSystem, traj: Trajectory) -> dict[str, np.ndarray]:
    """Cost, margin and outcome class of each trajectory (leading axis)."""
    fn = system.evaluate_fn()
    t32 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), traj)
    cost, margin, code = fn(t32)
    return {"cost": np.asarray(cost, np.float64), "margin": np.asarray(margin, np.float64), "code": np.asarray(code)}


def _rates(names, codes: np.ndarray, failed: np.ndarray) -> dict[str, Any]:
    n = int(codes.size)
    k = int(np.sum(failed))
    out = {"failure_rate": k / n, "failures": k, "failure_rate_ci95": list(wilson_interval(k, n))}
    for c, name in enumerate(names):
        out[f"{name}_rate"] = float(np.mean(codes == c))
    return out


def compare(system: MjxSystem, cpu: dict[str, np.ndarray], mjx: dict[str, np.ndarray]) -> dict[str, Any]:
    """The agreement table of two back ends' :func:`evaluate` results on the same samples."""
    names = system.outcomes
    k = len(names)
    c_cpu, c_mjx = cpu["code"], mjx["code"]
    f_cpu, f_mjx = ~(cpu["margin"] < 0), ~(mjx["margin"] < 0)  # NaN margins fail
    confusion = np.zeros((k, k), dtype=int)
    for a, b in zip(c_cpu, c_mjx):
        if 0 <= a < k and 0 <= b < k:
            confusion[a, b] += 1
    diff = np.abs(cpu["cost"] - mjx["cost"])
    return {
        "cpu": {**_rates(names, c_cpu, f_cpu), "cost_mean": float(np.mean(cpu["cost"]))},
        "mjx": {**_rates(names, c_mjx, f_mjx), "cost_mean": float(np.mean(mjx["cost"]))},
        "class_agreement": float(np.mean(c_cpu == c_mjx)),
        "class_agreement_per_class": {
            name: {
                "cpu_count": int(np.sum(c_cpu == c)),
                "mjx_count": int(np.sum(c_mjx == c)),
                "given_cpu": float(np.mean(c_mjx[c_cpu == c] == c)) if np.any(c_cpu == c) else None,
                "given_mjx": float(np.mean(c_cpu[c_mjx == c] == c)) if np.any(c_mjx == c) else None,
            }
            for c, name in enumerate(names)
        },
        "failure_agreement": float(np.mean(f_cpu == f_mjx)),
        "confusion_cpu_rows_mjx_cols": {"labels": list(names), "counts": confusion.tolist()},
        "cost_abs_diff": {
            "median": float(np.nanmedian(diff)),
            "q90": float(np.nanpercentile(diff, 90)),
            "max": float(np.nanmax(diff)),
        },
    }


def _rate(row: dict[str, Any]) -> str:
    lo, hi = row.get("failure_rate_ci95", (float("nan"), float("nan")))
    return f"{row['failure_rate']:.4g} [{lo:.4g}, {hi:.4g}]"


def summary_lines(report: dict[str, Any]) -> list[str]:
    """What ``mjx-robust validate`` prints of a validation report, one line per design and per class:
    each back end's failure rate with its 95 % interval, the class agreement, and per class the
    counts and P(other back end says c | this one says c). Entries of other shapes are skipped."""
    lines = []
    for label, row in report.items():
        if not (isinstance(row, dict) and "class_agreement" in row):
            continue
        backends = [k for k, v in row.items() if isinstance(v, dict) and "failure_rate" in v]
        rates = ", ".join(f"{k} failure rate {_rate(row[k])}" for k in backends)
        lines.append(f"  {label}: {rates}; class agreement {row['class_agreement']:.4g}")
        for name, c in (row.get("class_agreement_per_class") or {}).items():
            given = ", ".join(
                f"P(mjx says it | cpu does) {c['given_cpu']:.4g}" if k == "given_cpu" else f"P(cpu says it | mjx does) {c['given_mjx']:.4g}"
                for k in ("given_cpu", "given_mjx")
                if c.get(k) is not None
            )
            lines.append(f"    {name}: cpu {c['cpu_count']}, mjx {c['mjx_count']}" + (f"; {given}" if given else ""))
    return lines


def validate_designs(system: MjxSystem, designs: dict[str, Any], n: int, seed: int, *, substeps: int = 1) -> dict[str, Any]:
    """Each design on MJX and on CPU MuJoCo against the same ``n`` fresh samples (see the module doc)."""
    if int(n) < 1:
        raise ConfigError(f"--samples must be >= 1; got {n}")
    key = jax.random.fold_in(jax.random.key(int(seed)), VALIDATION_KEY_SALT)
    ys = sample_exogenous(system, key, int(n))
    m = system.mj_model
    report: dict[str, Any] = {
        "samples": int(n),
        "episode": {"steps": system.steps, "timestep_s": system.timestep, "duration_s": system.duration},
        "settings": {
            "mjx": {"timestep": system.timestep, "solver": int(m.opt.solver), "iterations": int(m.opt.iterations)},
            "cpu": {"timestep": system.timestep / int(substeps), "substeps_per_control_step": int(substeps), "solver": int(m.opt.solver)},
            "integrator": str(np.asarray(m.opt.integrator)),
        },
        "outcomes": list(system.outcomes),
        "derived_fields_forward": bool(any(f in DERIVED_FIELDS for f in system.fields)),
    }
    seconds = {"mjx": 0.0, "cpu": 0.0}
    for label, x in designs.items():
        t0 = time.perf_counter()
        res_mjx = evaluate(system, mjx_trajectories(system, x, ys))
        seconds["mjx"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        res_cpu = evaluate(system, cpu_trajectories(system, x, ys, substeps=substeps))
        seconds["cpu"] += time.perf_counter() - t0
        report[label] = compare(system, res_cpu, res_mjx)
    report["mjx_seconds"], report["cpu_seconds"] = seconds["mjx"], seconds["cpu"]
    return report
