"""The contract every registered scenario keeps (run with its tiny `smoke` configuration).

For each scenario: it builds; the priors' samples have the advertised dimensions; the
cost and its gradients with respect to both arguments jit and are finite on prior
samples; the cost is a float scalar; and a full `mjx-robust run` of the smoke
configuration writes every result file, including a recording that rerun's reader opens.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust import runfolder as io
from mjx_robust.builtin_listing import LISTING
from mjx_robust.recording import entity_paths
from mjx_robust.runner import run_scenario

SPECS = mr.scenarios.specs()
NAMES = [s.name for s in SPECS]


def test_registry_is_not_empty_and_names_are_unique():
    assert "toy-gaussian" in NAMES
    assert len(NAMES) == len(set(NAMES))
    assert NAMES == sorted(mr.scenarios.BUILTIN)


@pytest.mark.parametrize("name", NAMES)
def test_listing_matches_the_built_scenario(name):
    """What `mjx-robust list` shows without importing anything (generated from the spec) is what the scenario builds."""
    entry = LISTING[name]
    spec = mr.scenarios.spec(name)
    assert spec.description == entry["description"] and spec.failure == entry["failure"]
    assert spec.dims is not None and tuple(spec.dims(spec.params)) == (entry["dim_x"], entry["dim_y"])
    assert mr.scenarios.load(name).problem.dims() == (entry["dim_x"], entry["dim_y"])


@pytest.mark.parametrize("name", NAMES)
def test_cost_and_gradients_are_finite_on_prior_samples(name):
    spec = mr.scenarios.spec(name)
    sc = mr.scenarios.load(name, **spec.smoke)
    assert sc.problem.failure_level is not None, "every scenario states its failure level"
    dx, dy = sc.problem.dims()
    assert dx > 0 and dy > 0
    kx, ky = jax.random.split(jax.random.key(0))
    xs = mr.priors.sample_n(sc.problem.design_prior, kx, 2)
    ys = mr.priors.sample_n(sc.problem.failure_prior, ky, 2)
    f = jax.jit(jax.vmap(jax.value_and_grad(sc.problem.value, argnums=(0, 1))))
    value, (gx, gy) = f(xs, ys)
    assert value.shape == (2,) and jnp.issubdtype(value.dtype, jnp.floating)
    assert np.all(np.isfinite(np.asarray(value))), value
    for g in jax.tree.leaves((gx, gy)):
        assert np.all(np.isfinite(np.asarray(g))), f"{name}: non-finite gradient"
    lp = jax.vmap(sc.problem.design_prior.log_prob)(xs), jax.vmap(sc.problem.failure_prior.log_prob)(ys)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in lp)


@pytest.mark.parametrize("name", NAMES)
def test_smoke_run_writes_every_result(name, tmp_path):
    spec = mr.scenarios.spec(name)
    out = tmp_path / name
    smoke = dict(spec.smoke)
    method = smoke.pop("method", "mala")  # a scenario whose MJX round compiles for minutes picks a lighter method
    summary = run_scenario(name, out, method=method, seed=0, overrides=smoke)
    assert summary["status"] == "complete" and summary["scenario"] == name
    for f in ("run.json", "summary.json", "history.npz", "populations.npz", "failures.rrd"):
        assert (out / f).exists(), f
    hist = io.read_npz(out / "history.npz")
    assert np.all(np.isfinite(hist["test_cost_mean"]))
    assert "/curves/test_cost_mean" in entity_paths(out / "failures.rrd")
