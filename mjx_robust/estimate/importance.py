"""``is``: importance sampling from a defensive mixture of isotropic Gaussians in standard space."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import modes as modes_lib
from mjx_robust.errors import ConfigError, ProblemError
from mjx_robust.estimate.intervals import Z95, clopper_pearson_interval, lognormal_interval
from mjx_robust.estimate.model import _constrain, _Model
from mjx_robust.estimate.result import Estimate

__all__ = ["ImportanceProposal", "fit_proposal"]


class ImportanceProposal(NamedTuple):
    """A mixture of isotropic Gaussians in standard space, mixed with the prior:
    ``q(z) = a N(z; 0, I) + (1 - a) sum_k w_k N(z; mu_k, sigma_k^2 I)``."""

    log_weights: jax.Array  # (K,) log w_k
    means: jax.Array  # (K, d)
    sds: jax.Array  # (K,) sigma_k
    defensive: jax.Array  # a

    def log_density(self, z: jax.Array) -> jax.Array:
        d = z.shape[-1]
        half_log_2pi = 0.5 * d * math.log(2 * math.pi)
        diff = z[None, :] - self.means
        mix = -0.5 * jnp.sum(diff * diff, axis=1) / self.sds**2 - d * jnp.log(self.sds) - half_log_2pi + self.log_weights
        prior = -0.5 * jnp.sum(z * z) - half_log_2pi
        a = jnp.asarray(self.defensive, jnp.float32)
        return jnp.logaddexp(jnp.log(a) + prior, jnp.log1p(-a) + jax.scipy.special.logsumexp(mix))

    def sample(self, key: jax.Array) -> jax.Array:
        k_prior, k_comp, k_noise = jax.random.split(key, 3)
        d = self.means.shape[-1]
        xi = jax.random.normal(k_noise, (d,))
        c = jax.random.categorical(k_comp, self.log_weights)
        z_mix = self.means[c] + self.sds[c] * xi
        return jnp.where(jax.random.uniform(k_prior) < self.defensive, xi, z_mix)


def fit_proposal(
    z: np.ndarray,
    *,
    defensive: float = 0.1,
    scale: float = 1.0,
    components: int = 8,
    seed: int = 0,
    weights: np.ndarray | None = None,
    groups: np.ndarray | None = None,
) -> ImportanceProposal:
    """The ``is`` proposal from failure samples ``z`` (n, d) in standard space.

    The samples are grouped by :func:`mjx_robust.modes.cluster` (a diagonal Gaussian
    mixture, BIC choice of up to ``components`` groups). Each group gets a Gaussian at its
    mean with the isotropic spread ``sigma^2 = scale * max(1, tr(S) / d)`` (``S`` its sample
    covariance), weighted by its share; the prior takes ``defensive`` of the mass, which
    bounds every importance weight by ``1 / defensive``.

    Why isotropic and at least the prior's spread: a full covariance estimated from ``n``
    samples in ``d`` dimensions is wrong by ``O(sqrt(d / n))`` in every direction, and the
    weights' variance grows exponentially with the sum of those errors; and in a direction
    where the failure set is a half-space the conditional law has the prior's Gaussian
    tail, which a narrower proposal would miss. A shifted prior is the classical
    design-point proposal, whose relative variance does not grow with ``d``; ``tr(S) / d``
    above 1 widens it for failure sets that surround the origin (e.g. ``|y| >= r``).
    """
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or z.shape[0] < 1:
        raise ProblemError(f"is: the predicted failures must be a non-empty batch of samples; got shape {z.shape}")
    n, d = z.shape
    if not np.all(np.isfinite(z)):
        raise ProblemError("is: the predicted failures map to non-finite standard coordinates")
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    if n >= 4 and components > 1:
        n_eff = None if groups is None else float(len(np.unique(np.asarray(groups))))
        labels = modes_lib.cluster(z, k_max=min(components, n // 2), standardize=False, seed=seed, n_eff=n_eff).labels
    else:
        labels = np.zeros(n, dtype=int)
    log_w, means, sds = [], [], []
    for label in np.unique(labels):
        sel = labels == label
        members, mw = z[sel], w[sel]
        mean = np.average(members, axis=0, weights=mw)
        spread = float(np.average(np.sum((members - mean) ** 2, axis=1), weights=mw)) / d if members.shape[0] >= 2 else 1.0
        log_w.append(math.log(mw.sum() / w.sum()))
        means.append(mean)
        sds.append(math.sqrt(scale * max(1.0, spread)))
    while len(log_w) < components:  # padded to a fixed size (weight 0): one compiled estimator for any fit
        log_w.append(-math.inf)
        means.append(np.zeros(d))
        sds.append(1.0)
    return ImportanceProposal(
        jnp.asarray(log_w, jnp.float32), jnp.asarray(np.stack(means), jnp.float32), jnp.asarray(sds, jnp.float32), jnp.float32(defensive)
    )


def _is_core(model: _Model, proposal: ImportanceProposal, budget: int, opts: dict, sharding):
    n, batch, keep = budget, opts["batch"], min(opts["keep"], budget)
    batches = math.ceil(n / batch)
    d = model.dim

    def run(design, key, prop):
        def body(carry, b):
            stored, buf, buf_cost, buf_logw = carry
            idx = b * batch + jnp.arange(batch, dtype=jnp.uint32)
            keys = _constrain(jax.vmap(lambda i: jax.random.fold_in(key, i))(idx), sharding)
            zs = jax.vmap(prop.sample)(keys)
            log_q = jax.vmap(prop.log_density)(zs)
            log_w = -0.5 * jnp.sum(zs * zs, axis=1) - 0.5 * d * math.log(2 * math.pi) - log_q
            _, failed, cost = jax.vmap(lambda z: model.evaluate(design, z))(zs)
            valid = idx < n
            failed = failed & valid
            slot = stored + jnp.cumsum(failed) - 1
            slot = jnp.where(failed & (slot < keep), slot, keep)
            buf = buf.at[slot].set(zs, mode="drop")
            buf_cost = buf_cost.at[slot].set(cost, mode="drop")
            buf_logw = buf_logw.at[slot].set(log_w, mode="drop")
            out = (jnp.where(valid, log_w, -jnp.inf), failed)
            return (stored + jnp.sum(failed, dtype=jnp.int32), buf, buf_cost, buf_logw), out

        init = (jnp.int32(0), jnp.zeros((keep, d), jnp.float32), jnp.zeros(keep, jnp.float32), jnp.zeros(keep, jnp.float32))
        (stored, buf, buf_cost, buf_logw), (log_w, failed) = jax.lax.scan(body, init, jnp.arange(batches, dtype=jnp.uint32))
        return {
            "log_w": log_w.reshape(-1)[:n],
            "failed": failed.reshape(-1)[:n],
            "stored": stored,
            "samples": jax.vmap(model.to_y)(buf),
            "sample_costs": buf_cost,
            "sample_log_w": buf_logw,
        }

    return run


def _is_summary(raw: dict, budget: int, opts: dict) -> dict:
    log_w = np.asarray(raw["log_w"], dtype=np.float64)
    f = np.asarray(raw["failed"], dtype=bool)
    n = budget
    w = np.exp(log_w)  # bounded by 1 / defensive
    wf = w * f
    p = float(wf.mean())
    var = float(wf.var(ddof=1) / n) if n > 1 else math.inf
    sw = w.sum()
    p_sn = float(wf.sum() / sw) if sw > 0 else 0.0
    var_sn = float(np.sum(w * w * (f - p_sn) ** 2) / sw**2) if sw > 0 else math.inf
    se = math.sqrt(var)
    kish = float(sw**2 / np.sum(w * w)) if sw > 0 else 0.0
    ess_fail = float(wf.sum() ** 2 / np.sum(wf * wf)) if wf.sum() > 0 else 0.0
    kept = int(min(int(raw["stored"]), min(opts["keep"], budget)))
    diag = {
        "p_self_normalised": p_sn,
        "interval_self_normalised": [max(0.0, p_sn - Z95 * math.sqrt(var_sn)), min(1.0, p_sn + Z95 * math.sqrt(var_sn))],
        "std_error": se,
        "mean_weight": float(w.mean()),
        "ess_kish": kish,
        "ess_failures": ess_fail,
        "failures_drawn": int(f.sum()),
        "max_weight_share": float(wf.max() / wf.sum()) if wf.sum() > 0 else math.nan,
        "interval_lognormal": list(lognormal_interval(p, var)) if p > 0 else [0.0, math.nan],
        "proposal_components": opts["proposal_components"],
        "defensive": opts["defensive"],
    }
    interval, kind = (max(0.0, p - Z95 * se), min(1.0, p + Z95 * se)), "delta"
    if not f.any():
        # no failure drawn: the delta interval collapses to [0, 0]. The proposal is a defensive
        # mixture, a draw from the prior with probability `defensive`, so P(a draw fails) >= defensive * P;
        # the exact (Clopper-Pearson) bound for 0 of n bounds that rate, hence P
        interval = (0.0, min(1.0, clopper_pearson_interval(0, n)[1] / float(opts["defensive"])))
        kind = "clopper-pearson/defensive (no failure drawn)"
    return {
        "p": p,
        "interval": interval,
        "interval_kind": kind,
        "simulator_calls": n,
        "gradient_calls": 0,
        "ess": float(p * (1 - p) / var) if var > 0 else 0.0,
        "converged": True,
        "levels": {},
        "diagnostics": diag,
        "kept": kept,
        "weights": np.exp(np.asarray(raw["sample_log_w"], dtype=np.float64)[:kept]),
    }


def _is_setup(model: _Model, predicted_failures, budget: int, opts: dict, sharding):
    """``(core, extra arguments, options)`` of ``is``: the proposal fitted to ``predicted_failures``
    (failure samples ``y``, or an :class:`~mjx_robust.estimate.result.Estimate` with its weights and ancestry)."""
    if predicted_failures is None:
        raise ConfigError("is: needs predicted_failures (a batch of failure samples, e.g. a run's failure chains) to build its proposal")
    weights = groups = None
    if isinstance(predicted_failures, Estimate):  # another estimate's failure samples, with their weights and ancestry
        if predicted_failures.failures is None or predicted_failures.n_failures == 0:
            raise ConfigError("is: the estimate given as predicted_failures kept no failure samples")
        weights, groups = predicted_failures.failure_weights, predicted_failures.failure_groups
        predicted_failures = predicted_failures.failures
    z = np.asarray(jax.vmap(model.to_z)(predicted_failures))
    prop = fit_proposal(
        z,
        defensive=opts["defensive"],
        scale=opts["scale"],
        components=opts["components"],
        seed=opts["seed"],
        weights=weights,
        groups=groups,
    )
    core = _is_core(model, prop, budget, opts, sharding)
    extra = (prop,)
    opts = {**opts, "proposal_components": int(np.sum(np.isfinite(np.asarray(prop.log_weights))))}
    return core, extra, opts
