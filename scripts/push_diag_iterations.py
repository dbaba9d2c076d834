#!/usr/bin/env python
"""push-franka diagnostic: outcome classes on CPU MuJoCo at 10 ms with 5/10/20/50 Newton iterations
against the accurate settings (2 ms, 100/50), for a run's repaired design on the first 60 validation
objects (why MJX uses 10 iterations: benchmarks/push.md).

    python scripts/push_diag_iterations.py RUN_DIR
"""

import sys

import jax
import numpy as np

from mjx_robust import xla_cpu

xla_cpu.apply()
from mjx_robust.push.cpu import CpuSettings, cpu_model, run_cpu_episode
from mjx_robust.push.episode import classify
from mjx_robust.push.problem import make_push
from mjx_robust.push.scene import ObjectParams
from mjx_robust.push.validate import VALIDATION_KEY_SALT, plans, sample_objects
from mjx_robust.runner import load_artifacts, load_run

summary, sc, pops = load_run(sys.argv[1])
art = load_artifacts(sc, summary, pops)
setup = make_push(sc.params)
n = 60
ys = sample_objects(setup, jax.random.fold_in(jax.random.key(0), VALIDATION_KEY_SALT), n)
pl = plans(setup, art.design, ys)


def st(it, ls=8):
    return CpuSettings(timestep=None, iterations=it, ls_iterations=ls, tolerance=None, solver=None, jacobian=None)


variants = {"5/8": st(5), "10/8": st(10), "20/8": st(20), "50/20": st(50, 20), "acc": CpuSettings()}
codes = {k: [] for k in variants}
for i in range(n):
    obj = ObjectParams(*ys[i, :5])
    for name, s in variants.items():
        r = run_cpu_episode(setup.episode, cpu_model(setup.episode, obj, s), pl[i], obj)
        codes[name].append(int(classify(r.outcome, setup.episode.task)))
acc = np.array(codes["acc"])
for k, v in codes.items():
    v = np.array(v)
    print(k, "fail rate", np.mean(v != 0), "agreement with accurate", np.mean(v == acc), "mu of disagreeing:", np.round(ys[v != acc, 3], 2))
