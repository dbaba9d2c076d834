"""Stress test: a design against many prior samples of the exogenous parameters.

The samples are drawn one key per sample index (``fold_in(key, i)``), so the
numbers do not depend on the batch size or on how many devices share the work.
Batches of fixed size go through one compiled function, so the device's memory stays
bounded whatever ``n``; the host keeps each sample's cost and failure flag (for the
quantiles, the histograms and the failure-mode pass), so host memory grows with ``n``
(the README's size limits say by how much).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import sharding as shard_lib
from mjx_robust.config import STRESS_SAMPLES
from mjx_robust.estimate.intervals import wilson_interval
from mjx_robust.problem import Problem

__all__ = ["stress_test", "stress_costs", "wilson_interval", "histogram", "QUANTILES"]

QUANTILES = (50.0, 90.0, 99.0, 99.9)


def _quantile(values: np.ndarray, q: float) -> float:
    """Percentile ``q`` with +inf entries kept as +inf (no inf - inf interpolation)."""
    big = np.finfo(np.float64).max
    out = float(np.percentile(np.minimum(values, big), q))
    return math.inf if out >= big else out


_FNS: dict[tuple[int, int, Any], tuple[Problem, Any]] = {}  # (id(problem), batch, sharding) -> (problem, compiled function)
_FNS_KEPT = 8


def _batch_fn(problem: Problem, batch: int, sharding=None):
    """The jitted evaluation of ``batch`` prior samples, one per problem, batch size and sharding:
    the repaired design, the initial one and a later stress test of the same run share one compile."""
    key = (id(problem), int(batch), sharding)
    hit = _FNS.get(key)
    if hit is not None and hit[0] is problem:
        return hit[1]
    fn = _make_batch_fn(problem, batch, sharding)
    if len(_FNS) >= _FNS_KEPT:
        _FNS.pop(next(iter(_FNS)))
    _FNS[key] = (problem, fn)  # the problem is kept with its function, so its id is not reused meanwhile
    return fn


def _make_batch_fn(problem: Problem, batch: int, sharding=None):
    def costs(design, key, start):
        idx = start + jnp.arange(batch, dtype=jnp.uint32)
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(idx)
        if sharding is not None:
            keys = jax.lax.with_sharding_constraint(keys, sharding)
        ys = jax.vmap(problem.failure_prior.sample)(keys)
        return jax.vmap(lambda y: problem.evaluate(design, y))(ys)

    return jax.jit(costs)


def stress_costs(
    problem: Problem, design: Any, key: jax.Array, n: int, batch: int = 10_000, sharding=None
) -> tuple[np.ndarray, np.ndarray]:
    """Costs ``J(design, y_i)`` and failure flags for ``n`` prior samples ``y_i``, in batches of ``batch``."""
    batch = max(1, min(batch, n))
    if sharding is not None:
        count = sharding.mesh.size
        batch = int(math.ceil(batch / count) * count)
    fn = _batch_fn(problem, batch, sharding)
    if sharding is not None:
        design = shard_lib.put_replicated(design, sharding.mesh)
    costs, failed = [], []
    for start in range(0, n, batch):
        c, f = shard_lib.to_host(fn(design, key, jnp.uint32(start)))
        costs.append(c)
        failed.append(f)
    return np.concatenate(costs)[:n].astype(np.float64), np.concatenate(failed)[:n].astype(bool)


def _observed(costs: np.ndarray) -> dict[str, float]:
    nonfinite = ~np.isfinite(costs)
    worst = np.where(nonfinite, np.inf, costs)
    return {
        "mean": float(np.mean(costs[~nonfinite])) if (~nonfinite).any() else float("nan"),
        "min": float(np.min(worst)),
        **{f"q{q:g}": _quantile(worst, q) for q in QUANTILES},
        "max": float(np.max(worst)),
    }


def _rate(failed: np.ndarray) -> dict[str, Any]:
    fails, n = int(np.sum(failed)), int(failed.size)
    lo, hi = wilson_interval(fails, n)
    return {"failures": fails, "failure_rate": fails / n, "failure_rate_ci95": [lo, hi]}


def histogram(*cost_arrays: np.ndarray, bins: int = 60) -> dict[str, Any]:
    """Counts of the finite costs of each array on common edges (non-finite ones counted apart)."""
    finite = [c[np.isfinite(c)] for c in cost_arrays]
    pooled = np.concatenate([f for f in finite if f.size]) if any(f.size for f in finite) else np.zeros(1)
    lo, hi = float(pooled.min()), float(pooled.max())
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, bins + 1)
    return {
        "edges": edges.tolist(),
        "counts": [np.histogram(f, edges)[0].tolist() for f in finite],
        "nonfinite": [int((~np.isfinite(c)).sum()) for c in cost_arrays],
    }


def stress_test(
    problem: Problem,
    design: Any,
    key: jax.Array,
    *,
    n: int = STRESS_SAMPLES,
    batch: int = 10_000,
    predicted_failures: Any | None = None,
    baseline_design: Any | None = None,
    sharding=None,
    evaluated: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict[str, Any]:
    """Evaluate ``design`` on ``n`` prior samples and compare with its predicted failures.

    Returns a JSON-ready dict: cost on the predicted failures (min, mean, max), the
    observed quantiles and max, ``p_worse_than_predicted`` (the fraction of random
    samples whose cost exceeds the worst predicted failure), and the failure rate
    (the problem's failure: ``J >= failure_level`` or its predicate) with a 95 % Wilson
    interval. A non-finite cost counts as a failure and as worse than any prediction;
    their number is reported. With ``baseline_design`` (e.g. the design before repair)
    the same samples are evaluated for it too (``before_repair``), and ``histogram``
    holds both cost histograms on common bins. ``evaluated`` is ``stress_costs(problem,
    design, key, n, batch, sharding)`` when the caller has it already (it is not evaluated again).
    """
    costs, failed = evaluated if evaluated is not None else stress_costs(problem, design, key, n, batch, sharding)
    nonfinite = ~np.isfinite(costs)
    worst = np.where(nonfinite, np.inf, costs)
    report: dict[str, Any] = {"samples": int(n), "nonfinite": int(nonfinite.sum()), "observed": _observed(costs)}
    if predicted_failures is not None:
        pred = np.asarray(jax.vmap(lambda y: problem.value(design, y))(predicted_failures), dtype=np.float64)
        pred_worst = float(np.max(np.where(np.isfinite(pred), pred, np.inf)))
        report["predicted"] = {
            "count": int(pred.size),
            "min": float(np.min(pred)),
            "mean": float(np.mean(pred)),
            "max": pred_worst,
        }
        report["p_worse_than_predicted"] = float(np.mean(worst > pred_worst))
    if problem.defines_failure:
        report["failure_level"] = None if problem.failure_level is None else float(problem.failure_level)
        report["failure_predicate"] = problem.failure_fn is not None
        rate = _rate(failed)
        report["failure_rate"], report["failure_rate_ci95"] = rate["failure_rate"], rate["failure_rate_ci95"]
    hist_arrays = [costs]
    if baseline_design is not None:
        base_costs, base_failed = stress_costs(problem, baseline_design, key, n, batch, sharding)
        report["before_repair"] = {"observed": _observed(base_costs), "nonfinite": int((~np.isfinite(base_costs)).sum())}
        if problem.defines_failure:
            report["before_repair"].update(_rate(base_failed))
        hist_arrays.append(base_costs)
    h = histogram(*hist_arrays)
    report["histogram"] = {"edges": h["edges"], "after": h["counts"][0], "after_nonfinite": h["nonfinite"][0]}
    if baseline_design is not None:
        report["histogram"].update({"before": h["counts"][1], "before_nonfinite": h["nonfinite"][1]})
    return report
