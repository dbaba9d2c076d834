"""``mjx-robust validate RUN --backend cpu``: replay designs on CPU MuJoCo and compare with MJX.

For ``N`` fresh objects drawn from the failure prior, each design (the run's initial design
and its repaired design) plans a push from the noisy observations; the episode then runs

* on CPU MuJoCo at accurate settings (``cpu.timestep``, ``cpu.iterations``,
  ``cpu.ls_iterations``, MuJoCo's default tolerance), one compiled model per object, and
* in MJX at the scenario's settings, batched over the same objects,

and, to tell MJX-versus-MuJoCo differences from those of the settings, on CPU MuJoCo at MJX's
settings too; each episode is classified as *clear* (moved at least ``clear_distance``, never tilted past
``tip_angle_deg``), *tipped* or *stuck*. The report gives both back ends' failure rates (with
95 % Wilson intervals), the class agreement, the confusion matrix, and the differences of the
two outcomes.
"""

from __future__ import annotations

import concurrent.futures
import functools
import multiprocessing
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ConfigError
from mjx_robust.stress import wilson_interval
from mjx_robust.systems.push.cpu import CpuSettings, cpu_model, run_cpu_episode
from mjx_robust.systems.push.episode import OUTCOMES, Outcome, classify, cost_from_outcome
from mjx_robust.systems.push.scene import ObjectParams
from mjx_robust.systems.push.setup import PushSetup, make_push

__all__ = ["VALIDATION_KEY_SALT", "validate", "validate_designs", "batched_episode", "mjx_outcomes", "cpu_outcomes", "compare"]

VALIDATION_KEY_SALT = 0xC9D  # the objects come from fold_in(key(seed), salt)


def sample_objects(setup: PushSetup, key: jax.Array, n: int) -> np.ndarray:
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n, dtype=jnp.uint32))
    return np.asarray(jax.vmap(setup.prior.sample)(keys), dtype=np.float64)


def plans(setup: PushSetup, design: Any, ys: np.ndarray) -> np.ndarray:
    z, f = jax.jit(jax.vmap(lambda y: setup.plan(design, y)))(jnp.asarray(ys, jnp.float32))
    return np.stack([np.asarray(z), np.asarray(f)], axis=-1).astype(np.float64)


@functools.lru_cache(maxsize=16)
def batched_episode(episode):
    """``fn(inputs (B, 7)) -> (tilt (B,), displacement (B,), qpos (B, steps, nq))``, jitted once per episode."""

    def one(v):
        out, traj = episode.rollout(v[:2], ObjectParams(*(v[i] for i in range(2, 7))), keep_qpos=True)
        return out.tilt, out.displacement, traj

    return jax.jit(jax.vmap(one))


def mjx_outcomes(setup: PushSetup, plans_: np.ndarray, ys: np.ndarray, batch: int = 256) -> Outcome:
    """MJX outcomes of (plan, object) pairs, batched (the last batch padded to the same shape)."""
    fn = batched_episode(setup.episode)
    inputs = np.concatenate([plans_, ys[:, :5]], axis=1).astype(np.float32)
    n = inputs.shape[0]
    batch = max(1, min(batch, n))
    out = []
    for start in range(0, n, batch):
        chunk = inputs[start : start + batch]
        pad = batch - chunk.shape[0]
        if pad:
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], pad, axis=0)])
        tilt, disp, _ = fn(jnp.asarray(chunk))
        out.append(np.stack([np.asarray(tilt), np.asarray(disp)], axis=1)[: batch - pad])
    res = np.concatenate(out).astype(np.float64)
    return Outcome(tilt=res[:, 0], displacement=res[:, 1])


def validation_workers(n: int) -> int:
    """Worker processes for ``n`` CPU episodes: ``MJX_ROBUST_VALIDATE_WORKERS``, else one per core,
    at most one per 25 objects (a worker builds the scene first, a few seconds)."""
    env = os.environ.get("MJX_ROBUST_VALIDATE_WORKERS")
    if env is not None:
        try:
            want = int(env)
        except ValueError:
            raise ConfigError(f"MJX_ROBUST_VALIDATE_WORKERS must be an integer; got {env!r}") from None
    else:
        want = os.cpu_count() or 1
    return max(1, min(want, n // 25))


def _worker_init() -> None:
    # the workers only run CPU MuJoCo (and build the scene): keep JAX off any accelerator
    jax.config.update("jax_platforms", "cpu")


def _cpu_chunk(params, plans_by_design, ys, settings):
    return _cpu_outcomes_serial(make_push(params), plans_by_design, ys, settings)


def cpu_outcomes(
    setup: PushSetup, plans_by_design: list[np.ndarray], ys: np.ndarray, settings: CpuSettings, workers: int | None = None
) -> list[Outcome]:
    """CPU outcomes: one compiled model per object, shared by every design.

    The objects are split over ``workers`` processes (default :func:`validation_workers`); the
    episodes are independent and deterministic, so the result does not depend on the split.
    """
    workers = validation_workers(ys.shape[0]) if workers is None else max(1, int(workers))
    if workers == 1:
        return _cpu_outcomes_serial(setup, plans_by_design, ys, settings)

    bounds = np.linspace(0, ys.shape[0], workers + 1).astype(int)
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init) as pool:
        futures = [
            pool.submit(_cpu_chunk, setup.params, [pl[a:b] for pl in plans_by_design], ys[a:b], settings)
            for a, b in zip(bounds[:-1], bounds[1:])
        ]
        parts = [f.result() for f in futures]
    return [
        Outcome(
            tilt=np.concatenate([part[j].tilt for part in parts]),
            displacement=np.concatenate([part[j].displacement for part in parts]),
        )
        for j in range(len(plans_by_design))
    ]


def _cpu_outcomes_serial(setup: PushSetup, plans_by_design: list[np.ndarray], ys: np.ndarray, settings: CpuSettings) -> list[Outcome]:
    ep = setup.episode
    tilts = np.zeros((len(plans_by_design), ys.shape[0]))
    disps = np.zeros_like(tilts)
    for i, y in enumerate(ys):
        obj = ObjectParams(*(float(v) for v in y[:5]))
        model = cpu_model(ep, obj, settings)
        for j, plan in enumerate(plans_by_design):
            res = run_cpu_episode(ep, model, plan[i], obj)
            tilts[j, i] = res.outcome.tilt
            disps[j, i] = res.outcome.displacement
    return [Outcome(tilt=tilts[j], displacement=disps[j]) for j in range(len(plans_by_design))]


def _rates(codes: np.ndarray) -> dict[str, Any]:
    n = int(codes.size)
    fails = int(np.sum(codes != 0))
    out = {"failure_rate": fails / n, "failure_rate_ci95": list(wilson_interval(fails, n))}
    for c, name in enumerate(OUTCOMES):
        out[f"{name}_rate"] = float(np.mean(codes == c))
    return out


def compare(setup: PushSetup, cpu: Outcome, mjx: Outcome) -> dict[str, Any]:
    task = setup.episode.task
    c_cpu, c_mjx = classify(cpu, task), classify(mjx, task)
    confusion = np.zeros((3, 3), dtype=int)
    for a, b in zip(c_cpu, c_mjx):
        confusion[a, b] += 1
    j_cpu = cost_from_outcome(cpu, task)
    j_mjx = cost_from_outcome(mjx, task)
    return {
        "cpu": {**_rates(c_cpu), "cost_mean": float(np.mean(j_cpu))},
        "mjx": {**_rates(c_mjx), "cost_mean": float(np.mean(j_mjx))},
        "class_agreement": float(np.mean(c_cpu == c_mjx)),
        # per class that occurs: P(MJX says c | CPU says c) and P(CPU says c | MJX says c)
        "class_agreement_per_class": {
            name: {
                "cpu_count": int(np.sum(c_cpu == c)),
                "mjx_count": int(np.sum(c_mjx == c)),
                "given_cpu": float(np.mean(c_mjx[c_cpu == c] == c)) if np.any(c_cpu == c) else None,
                "given_mjx": float(np.mean(c_cpu[c_mjx == c] == c)) if np.any(c_mjx == c) else None,
            }
            for c, name in enumerate(OUTCOMES)
        },
        "failure_agreement": float(np.mean((c_cpu != 0) == (c_mjx != 0))),
        "confusion_cpu_rows_mjx_cols": {"labels": list(OUTCOMES), "counts": confusion.tolist()},
        "displacement_abs_diff_m": {
            "median": float(np.median(np.abs(cpu.displacement - mjx.displacement))),
            "q90": float(np.percentile(np.abs(cpu.displacement - mjx.displacement), 90)),
        },
        "tilt_deg_abs_diff": {
            "median": float(np.median(np.abs(_deg(cpu.tilt) - _deg(mjx.tilt)))),
            "q90": float(np.percentile(np.abs(_deg(cpu.tilt) - _deg(mjx.tilt)), 90)),
        },
    }


def _deg(tilt: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(1.0 - np.asarray(tilt), -1.0, 1.0)))


def validate_designs(setup: PushSetup, designs: dict[str, Any], n: int, seed: int, settings: CpuSettings | None = None) -> dict[str, Any]:
    p = setup.params
    settings = settings or p.cpu
    key = jax.random.fold_in(jax.random.key(seed), VALIDATION_KEY_SALT)
    ys = sample_objects(setup, key, n)
    names = list(designs)
    plan_list = [plans(setup, designs[k], ys) for k in names]
    t0 = time.perf_counter()
    mjx = [mjx_outcomes(setup, pl, ys) for pl in plan_list]
    t_mjx = time.perf_counter() - t0
    t0 = time.perf_counter()
    cpu = cpu_outcomes(setup, plan_list, ys, settings)
    t_cpu = time.perf_counter() - t0
    # the same C library at MJX's own settings: separates MJX-versus-MuJoCo differences from
    # those of the settings (timestep, solver iterations)
    t0 = time.perf_counter()
    cpu_like = cpu_outcomes(setup, plan_list, ys, CpuSettings.like_mjx())
    t_like = time.perf_counter() - t0
    report: dict[str, Any] = {
        "samples": int(n),
        "cpu_settings": {
            "timestep": settings.timestep,
            "solver": settings.solver,
            "iterations": settings.iterations,
            "ls_iterations": settings.ls_iterations,
            "jacobian": settings.jacobian,
            "tolerance": settings.tolerance if settings.tolerance is not None else "mujoco default (1e-8)",
            "integrator": "Euler",
        },
        "mjx_settings": {
            "timestep": setup.episode.timestep,
            "solver": setup.scene.config.solver,
            "iterations": int(setup.scene.mj_model.opt.iterations),
            "ls_iterations": int(setup.scene.mj_model.opt.ls_iterations),
            "jacobian": setup.scene.config.jacobian,
            "tolerance": float(setup.scene.mj_model.opt.tolerance),
        },
        "failure": {"clear_distance_m": setup.episode.task.clear_distance, "tip_angle_deg": setup.episode.task.tip_angle_deg},
        "mjx_seconds": t_mjx,
        "cpu_seconds": t_cpu,
        "cpu_mjx_settings_seconds": t_like,
        "cpu_workers": validation_workers(n),
    }
    task = setup.episode.task
    for k, pl, c, m, cl in zip(names, plan_list, cpu, mjx, cpu_like):
        codes_like, codes_mjx, codes_cpu = classify(cl, task), classify(m, task), classify(c, task)
        report[k] = {
            **compare(setup, c, m),
            "cpu_at_mjx_settings": {
                **_rates(codes_like),
                "class_agreement_with_mjx": float(np.mean(codes_like == codes_mjx)),
                "class_agreement_with_cpu": float(np.mean(codes_like == codes_cpu)),
            },
            "plan_mean": {"z_push_m": float(pl[:, 0].mean()), "force_n": float(pl[:, 1].mean())},
        }
    return report


def validate(scenario, artifacts, backend: str, samples: int, seed: int) -> dict[str, Any]:
    """The scenario's ``validate`` hook (see :class:`mjx_robust.scenarios.ScenarioSpec`)."""
    if backend != "cpu":
        raise ConfigError(f"push-franka: validation back end must be 'cpu' (MuJoCo's C library); got {backend!r}")
    setup = make_push(scenario.params)
    designs = {"initial": artifacts.initial_design, "repaired": artifacts.design}
    return validate_designs(setup, designs, samples, seed)
