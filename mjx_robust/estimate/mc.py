"""``mc``: plain Monte Carlo on prior samples, with exact Clopper-Pearson and Wilson intervals."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.estimate.intervals import clopper_pearson_interval, wilson_interval
from mjx_robust.estimate.model import _constrain, _Model
from mjx_robust.problem import Problem


def _mc_core(problem: Problem, model: _Model, budget: int, opts: dict, sharding):
    n, batch, keep = budget, opts["batch"], min(opts["keep"], budget)
    batches = math.ceil(n / batch)
    prior = problem.failure_prior
    y_proto = jax.tree.map(lambda s: jnp.zeros((keep, *s.shape), s.dtype), problem.failure_shape())

    def run(design, key):
        def body(carry, b):
            count, stored, buf, buf_cost = carry
            idx = b * batch + jnp.arange(batch, dtype=jnp.uint32)
            keys = _constrain(jax.vmap(lambda i: jax.random.fold_in(key, i))(idx), sharding)
            ys = jax.vmap(prior.sample)(keys)
            failed, cost = jax.vmap(lambda y: model.evaluate_y(design, y))(ys)
            failed = failed & (idx < n)
            slot = stored + jnp.cumsum(failed) - 1
            slot = jnp.where(failed & (slot < keep), slot, keep)  # keep = out of range: dropped
            buf = jax.tree.map(lambda b_, y: b_.at[slot].set(y, mode="drop"), buf, ys)
            buf_cost = buf_cost.at[slot].set(cost, mode="drop")
            return (count + jnp.sum(failed, dtype=jnp.int32), stored + jnp.sum(failed, dtype=jnp.int32), buf, buf_cost), None

        init = (jnp.int32(0), jnp.int32(0), y_proto, jnp.zeros(keep, jnp.float32))
        (count, _, buf, buf_cost), _ = jax.lax.scan(body, init, jnp.arange(batches, dtype=jnp.uint32))
        return {"failures": count, "samples": buf, "sample_costs": buf_cost}

    return run


def _mc_summary(raw: dict, budget: int, opts: dict) -> dict:
    k, n = int(raw["failures"]), budget
    p = k / n
    kept = min(k, min(opts["keep"], budget))
    return {
        "p": p,
        "interval": clopper_pearson_interval(k, n),
        "interval_kind": "clopper-pearson",
        "simulator_calls": n,
        "gradient_calls": 0,
        "ess": float(n),
        "converged": True,
        "levels": {},
        "diagnostics": {"failures": k, "samples": n, "wilson": list(wilson_interval(k, n))},
        "kept": kept,
        "weights": np.ones(kept),
    }
