#!/usr/bin/env python
"""Throughput of the push-franka episode: MJX batched (forward, with gradients) and CPU MuJoCo.

For each batch size B, B random (policy, object) pairs run one full episode each:

* ``forward``: ``vmap`` of the cost, physics steps per second = B x steps / time;
* ``grad_design``: ``vmap`` of ``value_and_grad`` w.r.t. the policy weights (2 forward-mode
  directions through the physics, as in the repair step);
* ``grad_all``: w.r.t. the weights and the object (7 directions, as in the prediction step).

Gradient rows count physics steps of the primal episode (B x steps), not the tangent lanes.
CPU MuJoCo runs the same scene and controller with ``mj_step1`` / ``mj_step2`` from Python (one
core), at the MJX settings and at validation's accurate settings, and also ``mj_step`` alone with
a constant control (the C library's raw speed). Each compiled function is timed after a first (compiling) call: median of
``--repeats`` calls. Sizes are run in the order given (``--sizes``, then ``--grad-sizes``); a measurement is skipped when its
estimate (the mode's last compile time plus its call time scaled by the batch) would pass
``--budget-s``. The CPU MuJoCo rows come first.

    python scripts/bench_push.py --sizes 1,4,16 --out /tmp/bench          # CPU, quick
    python scripts/bench_push.py --sizes 1,16,256,4096 --budget-s 150     # GPU

Writes ``bench_push_<platform>.json`` under ``--out`` (default: $OUT, else benchmarks/).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from mjx_robust import xla_cpu

xla_cpu.apply()  # XLA:CPU work-arounds (mjx_robust/xla_cpu.py); they do not touch the GPU back end

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def _timed(fn, args, repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times))


def bench_mjx(problem, steps, sizes, modes, repeats, budget, key, grad_sizes=None, emit=lambda rows: None):
    rows = []
    fns = {
        "forward": jax.vmap(problem.cost),
        "grad_design": jax.vmap(jax.value_and_grad(problem.cost, argnums=0)),
        "grad_all": jax.vmap(jax.value_and_grad(problem.cost, argnums=(0, 1))),
    }
    t_start = time.perf_counter()
    seen: dict[str, tuple[int, float, float]] = {}  # mode -> (batch, compile s, s per call) of its last row
    all_sizes = list(dict.fromkeys([*sizes, *(grad_sizes or ())]))  # in the order given (extremes first, when time is short)
    for b in all_sizes:
        if time.perf_counter() - t_start > budget:
            print(f"budget of {budget:.0f} s spent: skipping batch sizes from {b}", flush=True)
            break
        kx, ky = jax.random.split(jax.random.fold_in(key, b))
        xs = jax.vmap(problem.design_prior.sample)(jax.random.split(kx, b))
        ys = jax.vmap(problem.failure_prior.sample)(jax.random.split(ky, b))
        for mode in modes:
            wanted = (b in sizes) if (mode == "forward" or grad_sizes is None) else (b in grad_sizes)
            if not wanted:
                continue
            spent = time.perf_counter() - t_start
            if mode in seen:  # this mode's last compile time, and its call time scaled by the batch (at least)
                b0, c0, t0 = seen[mode]
                estimate = c0 + (repeats + 1) * t0 * max(1.0, b / b0)
            elif seen:  # a mode not compiled yet: gradients compiled ~3x longer than the forward pass on CPU
                estimate = (3.0 if mode != "forward" else 1.0) * max(c for _, c, _ in seen.values())
            else:
                estimate = 0.0
            if spent + estimate > budget:
                print(
                    f"budget of {budget:.0f} s: skipping {mode} at B={b} (estimated {estimate:.0f} s, {budget - spent:.0f} s left)",
                    flush=True,
                )
                continue
            fn = jax.jit(fns[mode])
            first, t = _timed(fn, (xs, ys), repeats)
            seen[mode] = (b, max(first - t, 0.0), t)
            row = {
                "backend": "mjx",
                "mode": mode,
                "batch": b,
                "steps": steps,
                "seconds": t,
                "first_call_s": first,
                "steps_per_s": b * steps / t,
                "episodes_per_s": b / t,
            }
            rows.append(row)
            emit(rows)
            print(f"mjx  {mode:12s} B={b:5d}  {row['steps_per_s']:12.0f} steps/s  ({t:.4f} s/call, first call {first:.1f} s)", flush=True)
    return rows


def bench_cpu(setup, problem, episodes, key):
    """CPU MuJoCo, one core: whole episodes (Python controller between mj_step1 and mj_step2)
    at the MJX settings and at validation's accurate settings, and raw ``mj_step``."""
    import mujoco

    from mjx_robust.systems.push.cpu import CpuSettings, cpu_model, run_cpu_episode
    from mjx_robust.systems.push.scene import ObjectParams

    ep = setup.episode
    kx, ky = jax.random.split(key)
    x = problem.design_prior.sample(kx)
    ys = np.asarray(jax.vmap(problem.failure_prior.sample)(jax.random.split(ky, episodes)), np.float64)
    plans = [np.asarray(setup.plan(x, jnp.asarray(y, jnp.float32)), np.float64) for y in ys]
    accurate = setup.params.cpu  # validation's accurate settings (a CpuSettings)
    rows = []
    for label, settings in (("mjx_settings", CpuSettings.like_mjx()), ("accurate_settings", accurate)):
        t0 = time.perf_counter()
        models = [cpu_model(ep, ObjectParams(*y[:5]), settings) for y in ys]
        t_compile = time.perf_counter() - t0
        t0 = time.perf_counter()
        steps = 0
        for y, plan, model in zip(ys, plans, models):
            res = run_cpu_episode(ep, model, plan, ObjectParams(*y[:5]))
            steps += int(round(ep.controller.duration / res.timestep))
        t_ctrl = time.perf_counter() - t0
        rows.append(
            {
                "backend": "mujoco_cpu",
                "mode": f"episode_python_controller_{label}",
                "batch": 1,
                "steps": steps,
                "timestep": float(models[0].opt.timestep),
                "seconds": t_ctrl,
                "steps_per_s": steps / t_ctrl,
                "episodes_per_s": episodes / t_ctrl,
                "model_compile_s_per_object": t_compile / episodes,
            }
        )
        model = models[0]
        data = mujoco.MjData(model)
        data.qpos[:] = np.asarray(setup.scene.initial_qpos(ObjectParams(*ys[0][:5])), float)
        n_raw = 20_000
        t0 = time.perf_counter()
        for _ in range(n_raw):
            mujoco.mj_step(model, data)
        t_raw = time.perf_counter() - t0
        rows.append(
            {
                "backend": "mujoco_cpu",
                "mode": f"mj_step_only_{label}",
                "batch": 1,
                "steps": n_raw,
                "timestep": float(model.opt.timestep),
                "seconds": t_raw,
                "steps_per_s": n_raw / t_raw,
            }
        )
    for r in rows:
        print(f"cpu  {r['mode']:44s} {r['steps_per_s']:12.0f} steps/s", flush=True)
    return rows


def main(argv=None) -> int:
    from mjx_robust import runfolder as results
    from mjx_robust.runner import device_info, versions
    from mjx_robust.systems.push.scenarios import make_problem, make_push

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--sizes", default=None, help="batch sizes, comma-separated (default: 1,4,16,64 on CPU; 1,4,16,64,256,1024,4096 on GPU)"
    )
    ap.add_argument("--modes", default="forward,grad_design,grad_all")
    ap.add_argument("--grad-sizes", default=None, help="batch sizes for the gradient modes (default: all of --sizes)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budget-s", type=float, default=600.0, help="stop starting new batch sizes after this many seconds")
    ap.add_argument("--cpu-episodes", type=int, default=20, help="CPU MuJoCo episodes (0: skip)")
    ap.add_argument("--set", action="append", default=[], help="scenario parameter key=value (e.g. t_coast=0.1)")
    ap.add_argument("--out", default=None, help="output folder (default: $OUT, else benchmarks/)")
    args = ap.parse_args(argv)

    platform = jax.devices()[0].platform
    sizes = args.sizes or ("1,4,16,64" if platform == "cpu" else "1,4,16,64,256,1024,4096")
    sizes = [int(s) for s in sizes.split(",") if s]
    modes = [m for m in args.modes.split(",") if m]
    from mjx_robust.cli import parse_sets

    params = {k: float(v) if "." in v or "e" in v else int(v) for k, v in parse_sets(args.set).items()}
    setup = make_push(params)
    problem = make_problem(params)
    steps = setup.episode.n_steps
    key = jax.random.key(0)
    print(
        f"push-franka bench on {platform} ({jax.devices()[0].device_kind}); {steps} steps of {setup.episode.timestep} s per episode",
        flush=True,
    )
    out = Path(args.out or os.environ.get("OUT") or Path(__file__).resolve().parents[1] / "benchmarks")
    path = out / f"bench_push_{platform}.json"
    report = {
        "scenario": "push-franka",
        "params": params,
        "steps_per_episode": steps,
        "timestep": setup.episode.timestep,
        "device": device_info(),
        "versions": versions(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "command": " ".join(sys.argv),
        "rows": [],
    }

    def emit(rows_so_far):  # rewritten after every row, so a run stopped by a timeout keeps what it measured
        results.write_json(path, {**report, "rows": list(rows_so_far)})

    grad_sizes = None if args.grad_sizes is None else [int(s) for s in args.grad_sizes.split(",") if s]
    rows = []
    if args.cpu_episodes > 0:  # first: cheap, and the reference the MJX rows are compared with
        rows += bench_cpu(setup, problem, args.cpu_episodes, key)
        emit(rows)
    rows += bench_mjx(
        problem, steps, sizes, modes, args.repeats, args.budget_s, key, grad_sizes=grad_sizes, emit=lambda mjx_rows: emit(rows + mjx_rows)
    )
    emit(rows)
    print("\n| backend | mode | batch | steps/s | s/call |\n|---|---|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['backend']} | {r['mode']} | {r['batch']} | {r['steps_per_s']:.0f} | {r['seconds'] if r['backend'] == 'mujoco_cpu' else r['seconds']:.4f} |"
        )
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
