"""How many ways does it fail: group failure samples into distinct modes.

Two ways to name a mode:

* **generic** (:func:`cluster`): a Gaussian mixture with diagonal covariances, fitted by EM
  on the flattened, standardised samples, with the number of components ``k = 1 ..
  k_max`` chosen by the Bayesian information criterion ``BIC = -2 log L + p log n``
  (``p = 2 k d + k - 1``). Unlike a silhouette score, BIC can answer ``k = 1``: one
  Gaussian-looking cloud is one mode.
* **signature** (``signature=fn``): a scenario-specific discrete label ``fn(x, y, outputs)``
  (e.g. which hiders escape, which lines are out, tipped vs not cleared), computed by
  simulating each sample once; each distinct label is a mode.

Per mode :func:`find_modes` reports its share of the failures (weighted, e.g. by
importance weights), the share's standard error, a representative (the medoid: the
member closest to all others in standardised coordinates) and its cost. The returned
:class:`Modes` can :meth:`~Modes.assign` new failures (e.g. the stress test's observed
ones) to the modes, or to ``-1`` when a failure is unlike every mode.

**Standard errors.** Samples from ``smc`` / ``subset`` share ancestors, so they are not
independent: pass their ``groups`` (the generation-0 ancestor of each sample,
:attr:`Estimate.failure_groups <mjx_robust.estimate.Estimate>`) and the share's
variance is estimated over ancestor groups, ``sum_g (sum_{i in g} w_i (1{i in m} - s))^2 /
(sum_i w_i)^2`` (the delta method on Lee & Whiteley's estimator; with one sample per
group it is the usual weighted binomial variance).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from mjx_robust.errors import ConfigError, ProblemError
from mjx_robust.priors import missing_standard_map

__all__ = ["Clustering", "Mode", "Modes", "cluster", "find_modes", "map_in_batches", "share_standard_errors", "signature_key", "EVAL_BATCH"]

PyTree = Any

#: An assigned failure whose squared standardised distance to its mode exceeds the
#: chi-square quantile at this level (d degrees of freedom) belongs to no mode (-1).
UNMATCHED_LEVEL = 1e-4

#: Samples per compiled call when failure samples are simulated (signatures, costs): a
#: bounded batch whatever their number (a vmapped eigen-decomposition of 1e5 samples at once
#: is beyond cuSolver's batched solver, for one).
EVAL_BATCH = 10_000


# --- a diagonal Gaussian mixture, by EM --------------------------------------------------------------


def _log_gauss(x: np.ndarray, means: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """(n, k) log N(x_i; mu_k, diag var_k), by matrix products (no (n, k, d) array)."""
    prec = 1.0 / variances  # (k, d)
    quad = (x * x) @ prec.T - 2.0 * x @ (means * prec).T + np.sum(means * means * prec, axis=1)[None]
    return -0.5 * (quad + np.sum(np.log(2 * np.pi * variances), axis=1)[None])


def _sq_dist(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    return np.maximum(np.sum(x * x, 1)[:, None] - 2.0 * x @ c.T + np.sum(c * c, 1)[None], 0.0)


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return np.squeeze(m, axis) + np.log(np.sum(np.exp(a - m), axis=axis))


def _kmeans_pp(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    n = x.shape[0]
    centres = [x[rng.integers(n)]]
    d2 = np.sum((x - centres[0]) ** 2, axis=1)
    for _ in range(1, k):
        total = d2.sum()
        idx = rng.integers(n) if total <= 0 else rng.choice(n, p=d2 / total)
        centres.append(x[idx])
        d2 = np.minimum(d2, np.sum((x - x[idx]) ** 2, axis=1))
    return np.stack(centres)


def _em(x: np.ndarray, k: int, rng: np.random.Generator, max_iter: int, floor: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """One EM run from a k-means++ start: (log-likelihood, weights, means, variances)."""
    n, d = x.shape
    means = _kmeans_pp(x, k, rng)
    # start from hard k-means assignments
    for _ in range(10):
        lab = np.argmin(_sq_dist(x, means), axis=1)
        means = np.stack([x[lab == j].mean(0) if np.any(lab == j) else means[j] for j in range(k)])
    variances = np.stack([x[lab == j].var(0) if np.sum(lab == j) > 1 else np.ones(d) for j in range(k)])
    variances = np.maximum(variances, floor)
    weights = np.array([max(np.mean(lab == j), 1.0 / n) for j in range(k)])
    weights /= weights.sum()
    prev = -np.inf
    ll = -np.inf
    for _ in range(max_iter):
        logp = _log_gauss(x, means, variances) + np.log(weights)[None]
        norm = _logsumexp(logp, axis=1)
        ll = float(norm.sum())
        resp = np.exp(logp - norm[:, None])
        nk = resp.sum(0) + 1e-12
        weights = nk / n
        means = (resp.T @ x) / nk[:, None]
        variances = np.maximum((resp.T @ (x * x)) / nk[:, None] - means * means, floor)
        if ll - prev < 1e-6 * abs(ll) + 1e-9:
            break
        prev = ll
    return ll, weights, means, variances


@dataclasses.dataclass(frozen=True)
class Clustering:
    """A fitted diagonal Gaussian mixture on the leading principal directions of standardised features.

    ``labels`` are the fitted samples' components; ``bic`` maps each tried ``k`` to its
    BIC; ``center`` and ``scale`` standardise raw features, ``basis`` (d, m) projects them
    on the ``m`` directions kept, ``residual_variance`` is the mean variance left outside them.
    """

    k: int
    labels: np.ndarray
    weights: np.ndarray
    means: np.ndarray
    variances: np.ndarray
    center: np.ndarray
    scale: np.ndarray
    basis: np.ndarray
    residual_variance: float
    bic: dict[int, float]

    def standardise(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.center) / self.scale

    def project(self, x: np.ndarray) -> np.ndarray:
        return self.standardise(x) @ self.basis

    def predict(self, x: np.ndarray, unmatched: float | None = UNMATCHED_LEVEL) -> np.ndarray:
        """The most probable component of each raw feature row; ``-1`` where the row is unlike
        its component: its squared standardised distance to it (within the kept directions)
        or its squared distance outside them (relative to ``residual_variance``) exceeds the
        chi-square ``1 - unmatched`` quantile (``None``: never)."""
        u = self.standardise(x)
        v = u @ self.basis
        logp = _log_gauss(v, self.means, self.variances) + np.log(self.weights)[None]
        lab = np.argmax(logp, axis=1)
        if unmatched is None:
            return lab
        from scipy.stats import chi2

        m, d = self.basis.shape[1], u.shape[1]
        dist = np.sum((v - self.means[lab]) ** 2 / self.variances[lab], axis=1)
        bad = dist > chi2.isf(unmatched, m)
        if d > m and self.residual_variance > 0:
            resid = np.sum(u * u, axis=1) - np.sum(v * v, axis=1)
            bad |= resid / self.residual_variance > chi2.isf(unmatched, d - m)
        return np.where(bad, -1, lab)


def _principal_directions(u: np.ndarray, max_dims: int, n_eff: float) -> tuple[np.ndarray, float]:
    """The directions whose variance stands out of the noise: ``(basis (d, m), residual variance)``.

    Noise is the median eigenvalue ``s`` of the covariance; a direction is kept when its
    eigenvalue exceeds the Marchenko-Pastur edge ``s (1 + sqrt(d / n_eff))^2`` of pure noise
    from ``n_eff`` independent samples (at least one, at most ``max_dims``). Clusters separate along such directions, while
    the many directions where every mode looks alike would only add BIC penalty.
    """
    n, d = u.shape
    if d <= 2:
        return np.eye(d), 0.0
    cov = np.cov(u, rowvar=False, bias=True).reshape(d, d)
    vals, vecs = np.linalg.eigh(cov)
    vals, vecs = vals[::-1], vecs[:, ::-1]
    noise = max(float(np.median(vals)), 1e-12)
    m = int(np.clip(np.sum(vals > noise * (1.0 + math.sqrt(d / n_eff)) ** 2), 1, max_dims))
    return vecs[:, :m], float(np.mean(vals[m:])) if m < d else 0.0


def cluster(
    x: np.ndarray,
    *,
    k_max: int = 8,
    standardize: bool = True,
    seed: int = 0,
    restarts: int = 3,
    max_iter: int = 200,
    variance_floor: float = 1e-4,
    max_dims: int = 10,
    n_eff: float | None = None,
) -> Clustering:
    """Fit diagonal Gaussian mixtures with ``k = 1 .. k_max`` components; keep the lowest BIC.

    The standardised features are first projected on their principal directions that
    stand out of the noise (:func:`_principal_directions`, at most ``max_dims``).

    Args:
      x: (n, d) features.
      standardize: centre and scale each column (by its mean and standard deviation;
        constant columns keep scale 1); ``False`` only centres (for coordinates already
        standardised, e.g. the prior's standard-normal ones).
      seed: seeds the k-means++ starts (numpy), so the result is reproducible.
      restarts: EM runs per ``k``; the best log-likelihood is kept. The search stops after
        two consecutive ``k`` that worsen the BIC.
      variance_floor: smallest component variance, in standardised units.
      n_eff: the number of effectively independent samples when they are correlated (e.g.
        the ancestor groups of SMC particles, which sit in clumps a mixture would otherwise
        fit one by one): the log-likelihood is scaled by ``n_eff / n`` and the penalty uses
        ``log n_eff``.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 1:
        raise ProblemError(f"modes: need a (samples, features) array with at least one sample; got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ProblemError("modes: the samples contain non-finite values")
    if not (isinstance(k_max, (int, np.integer)) and k_max >= 1):
        raise ConfigError(f"modes: k_max must be a positive integer; got {k_max!r}")
    n, d = x.shape
    center = x.mean(0)
    scale = x.std(0) if standardize else np.ones(d)
    scale = np.where(scale > 1e-12 * (1 + np.abs(center)), scale, 1.0)
    u = (x - center) / scale
    n_info = float(n if n_eff is None else min(max(n_eff, 2.0), n))
    basis, residual = _principal_directions(u, max_dims, n_info) if n > 2 else (np.eye(d), 0.0)
    v = u @ basis
    dv = v.shape[1]
    rng = np.random.default_rng(seed)
    best: dict[int, tuple] = {}
    bic: dict[int, float] = {}
    for k in range(1, min(k_max, n) + 1):
        runs = [_em(v, k, rng, max_iter, variance_floor) for _ in range(1 if k == 1 else restarts)]
        ll, w, m, var = max(runs, key=lambda r: r[0])
        params = 2 * k * dv + (k - 1)
        bic[k] = -2.0 * ll * (n_info / n) + params * math.log(n_info)
        best[k] = (w, m, var)
        if k >= 3 and bic[k] > bic[k - 1] > bic[k - 2]:  # two worsening steps in a row: stop looking
            break
    k = min(bic, key=bic.get)
    w, m, var = best[k]
    logp = _log_gauss(v, m, var) + np.log(w)[None]
    labels = np.argmax(logp, axis=1)
    # relabel by size (largest first), dropping empty components
    order = [j for j in np.argsort(-np.bincount(labels, minlength=k)) if np.any(labels == j)]
    remap = {old: new for new, old in enumerate(order)}
    labels = np.array([remap[j] for j in labels])
    w, m, var = w[order] / w[order].sum(), m[order], var[order]
    return Clustering(len(order), labels, w, m, var, center, scale, basis, residual, bic)


# --- modes -------------------------------------------------------------------------------------------


def share_standard_errors(
    labels: np.ndarray, n_modes: int, weights: np.ndarray | None = None, groups: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(shares, standard errors)`` of each mode among weighted samples, clustered by ``groups``."""
    labels = np.asarray(labels)
    w = np.ones(labels.size) if weights is None else np.asarray(weights, dtype=np.float64)
    total = w.sum()
    shares = np.array([w[labels == j].sum() / total for j in range(n_modes)])
    g = np.arange(labels.size) if groups is None else np.unique(np.asarray(groups), return_inverse=True)[1]
    ses = []
    for j, s in enumerate(shares):
        psi = w * ((labels == j) - s)
        by_group = np.bincount(g, weights=psi)
        ses.append(math.sqrt(np.sum(by_group**2)) / total)
    return shares, np.array(ses)


@dataclasses.dataclass(frozen=True)
class Mode:
    """One failure mode: its share of the failures, a representative and its cost."""

    label: Any  # the component index (generic) or the signature value
    share: float
    share_se: float
    count: int
    representative: PyTree  # one failure sample y (no leading axis)
    representative_index: int  # into the samples given to find_modes
    cost: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "label": _plain(self.label),
            "share": self.share,
            "share_se": self.share_se,
            "count": self.count,
            "representative": jax.tree.map(lambda leaf: np.asarray(leaf).tolist(), self.representative),
            "representative_index": self.representative_index,
            "cost": self.cost,
        }


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


@dataclasses.dataclass(frozen=True)
class Modes:
    """Distinct failure modes, largest share first.

    Attributes:
      modes: the modes.
      method: ``"gmm"`` or ``"signature"``.
      labels: for each sample given, the index of its mode in ``modes``.
      bic: BIC by number of components (``gmm``; empty for signatures).
    """

    modes: tuple[Mode, ...]
    method: str
    labels: np.ndarray
    bic: dict[int, float]
    _assigner: Callable[[PyTree], np.ndarray] = dataclasses.field(repr=False, compare=False)

    @property
    def count(self) -> int:
        return len(self.modes)

    def assign(self, samples: PyTree, features: np.ndarray | None = None) -> np.ndarray:
        """The mode index of each failure in ``samples`` (leading axis); ``-1``: none of them.

        ``features``: their coordinates in the space the modes were found in, when
        :func:`find_modes` was given ``features`` (else they are computed from the samples).
        """
        return np.asarray(self._assigner(samples, features), dtype=int)

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "count": self.count,
            "bic": {str(k): float(v) for k, v in self.bic.items()},
            "modes": [m.to_dict() for m in self.modes],
        }


def _has_map(prior) -> bool:
    return prior is not None and not missing_standard_map(prior)


def _feature_map(prior) -> Callable[[PyTree], np.ndarray]:
    """Samples -> feature rows: the prior's standard coordinates when it has the map, else flattened."""
    if not _has_map(prior):
        return _features
    to_z = jax.jit(jax.vmap(lambda y: ravel_pytree(prior.to_standard(y))[0]))
    return lambda samples: np.asarray(map_in_batches(to_z, samples, EVAL_BATCH), dtype=np.float64)


def _features(samples: PyTree) -> np.ndarray:
    leaves = jax.tree.leaves(samples)
    if not leaves:
        raise ProblemError("modes: no samples")
    n = int(np.shape(leaves[0])[0])
    return np.concatenate([np.asarray(leaf, dtype=np.float64).reshape(n, -1) for leaf in leaves], axis=1)


def _medoid(u: np.ndarray, members: np.ndarray, limit: int = 2000, rng: np.random.Generator | None = None) -> int:
    """Index (into ``u``) of the member with the least total distance to the others (on a subsample if large)."""
    idx = members
    if idx.size > limit:
        idx = (rng or np.random.default_rng(0)).choice(members, limit, replace=False)
    pts = u[idx]
    d = np.sqrt(np.maximum(np.sum(pts * pts, 1)[:, None] + np.sum(pts * pts, 1)[None] - 2 * pts @ pts.T, 0.0))
    return int(idx[np.argmin(d.sum(1))])


def find_modes(
    samples: PyTree,
    *,
    features: np.ndarray | None = None,
    prior=None,
    costs: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    groups: np.ndarray | None = None,
    k_max: int = 8,
    standardize: bool = True,
    seed: int = 0,
    signature: Callable[[PyTree, PyTree, PyTree], Any] | None = None,
    problem=None,
    design: PyTree | None = None,
    batch: int = EVAL_BATCH,
) -> Modes:
    """Group failure samples ``y`` (a PyTree, leading axis = samples) into modes.

    Args:
      samples: failure samples (e.g. ``Estimate.failures`` or a run's failure chains).
      features: (n, f) coordinates to cluster, already standardised (e.g. the samples'
        standard-normal coordinates ``z``); else ``prior.to_standard(y)`` when ``prior``
        (the failure prior) has the map, else the flattened samples, column-standardised.
      costs: their costs ``J`` (the representative's is reported); computed with
        ``problem`` and ``design`` when omitted and those are given, else NaN.
      weights: relative weights (``Estimate.failure_weights``); equal when omitted.
      groups: ancestor labels for clustered standard errors (``Estimate.failure_groups``).
      k_max, standardize, seed: for the generic mixture (:func:`cluster`).
      signature: ``(x, y, outputs) -> label`` (a scalar or small integer array, jittable):
        each distinct label is a mode; needs ``problem`` and ``design`` (it simulates each
        sample once, ``outputs`` being ``None`` unless ``problem.has_aux``).
      batch: samples per compiled simulation call (here and in :meth:`Modes.assign`):
        the samples are simulated in fixed-size batches (:func:`map_in_batches`).
    """
    to_features = _feature_map(prior)
    x = np.asarray(features, dtype=np.float64) if features is not None else to_features(samples)
    standardize = standardize and features is None and not _has_map(prior)
    n = x.shape[0]
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ProblemError(f"modes: weights must be {n} finite non-negative numbers with a positive sum")
    if groups is not None and np.shape(groups) != (n,):
        raise ProblemError(f"modes: groups must give one label per sample ({n}); got shape {np.shape(groups)}")
    if (signature is not None or costs is None) and problem is not None and design is None:
        raise ConfigError("modes: a problem needs its design to simulate the samples")
    simulate = None
    if problem is not None:
        simulate = _simulator(problem, design, signature, batch)
    if signature is not None:
        if simulate is None:
            raise ConfigError("modes: signature needs problem and design (each sample is simulated once for its outputs)")
        sim_costs, sig = simulate(samples)
        if costs is None:
            costs = sim_costs
        keys = [signature_key(s) for s in sig]
        mass: dict[Any, float] = {}
        for i, k in enumerate(keys):  # one pass (many samples may carry many distinct labels)
            mass[k] = mass.get(k, 0.0) + w[i]
        distinct = sorted(mass, key=lambda k: (-mass[k], str(k)))
        index = {k: j for j, k in enumerate(distinct)}
        labels = np.array([index[k] for k in keys])
        mode_labels = distinct
        bic: dict[int, float] = {}
        center = x.mean(0)
        scale = np.where(x.std(0) > 0, x.std(0), 1.0)
        u = (x - center) / scale

        def assigner(new, new_features=None):
            del new_features
            _, new_sig = simulate(new)
            new_keys = [signature_key(s) for s in new_sig]
            return np.array([index.get(k, -1) for k in new_keys])

        method = "signature"
    else:
        rng = np.random.default_rng(seed)
        fit_x = x
        if weights is not None and n > 1:  # fit on a weighted resample; shares use the weights
            fit_x = x[rng.choice(n, size=min(n, 4000), p=w / w.sum())]
        n_eff = None
        if groups is not None:
            n_eff = float(len(np.unique(np.asarray(groups))))
        if weights is not None:
            kish = w.sum() ** 2 / np.sum(w * w)
            n_eff = kish if n_eff is None else min(n_eff, kish)
        if n_eff is not None:
            n_eff *= fit_x.shape[0] / n  # the fit may use a resample
        clus = cluster(fit_x, k_max=k_max, standardize=standardize, seed=seed, n_eff=n_eff)
        labels = clus.predict(x, unmatched=None)
        used = [j for j in range(clus.k) if np.any(labels == j)]
        order = sorted(used, key=lambda j: -w[labels == j].sum())
        remap = {old: new for new, old in enumerate(order)}
        labels = np.array([remap[j] for j in labels])
        mode_labels = list(range(len(order)))
        bic = clus.bic
        u = clus.standardise(x)

        def assigner(new, new_features=None):
            if features is not None and new_features is None and not _has_map(prior):
                raise ConfigError("modes: these modes were found from given features; assign needs the new samples' features too")
            lab = clus.predict(to_features(new) if new_features is None else np.asarray(new_features, dtype=np.float64))
            return np.array([remap.get(int(j), -1) for j in lab])

        method = "gmm"
    if costs is None:
        costs = simulate(samples)[0] if simulate is not None else np.full(n, np.nan)
    costs = np.asarray(costs, dtype=np.float64)
    shares, ses = share_standard_errors(labels, len(mode_labels), w, groups)
    rng = np.random.default_rng(seed)
    modes = []
    for j, label in enumerate(mode_labels):
        members = np.flatnonzero(labels == j)
        rep = _medoid(u, members, rng=rng)
        modes.append(
            Mode(
                label=label,
                share=float(shares[j]),
                share_se=float(ses[j]),
                count=int(members.size),
                representative=jax.tree.map(lambda leaf, rep=rep: np.asarray(leaf)[rep], samples),
                representative_index=rep,
                cost=float(costs[rep]),
            )
        )
    return Modes(tuple(modes), method, labels, bic, assigner)


def map_in_batches(fn: Callable[[PyTree], PyTree], samples: PyTree, batch: int) -> PyTree:
    """``fn`` (batched: leading axis in, leading axis out) on ``samples`` in batches of at most ``batch``, as numpy.

    Every call gets exactly ``min(batch, n)`` samples (the last batch is padded with copies
    of its first sample, whose results are dropped), so a jitted ``fn`` compiles once and no
    call is larger than ``batch`` whatever ``n``.
    """
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ConfigError(f"modes: batch must be a positive integer; got {batch!r}")
    leaves = jax.tree.leaves(samples)
    if not leaves:
        raise ProblemError("modes: no samples")
    n = int(np.shape(leaves[0])[0])
    size = max(1, min(int(batch), n))
    host = jax.tree.map(np.asarray, samples)
    outs = []
    for start in range(0, n, size):
        stop = min(start + size, n)

        def take(leaf, start=start, stop=stop):
            part = leaf[start:stop]
            if stop - start < size:
                part = np.concatenate([part, np.repeat(part[:1], size - (stop - start), axis=0)])
            return part

        out = fn(jax.tree.map(take, host))
        outs.append(jax.tree.map(lambda leaf, k=stop - start: np.asarray(leaf)[:k], out))
    if not outs:
        return jax.tree.map(lambda leaf: np.asarray(leaf)[:0], fn(jax.tree.map(lambda leaf: leaf[:0], host)))
    return jax.tree.map(lambda *parts: np.concatenate(parts), *outs)


def signature_key(label: Any) -> Any:
    """A hashable key of one sample's signature value (a tuple for an array, else a Python scalar):
    the ``label`` of its mode in signature :class:`Modes`."""
    return tuple(np.atleast_1d(label).tolist()) if np.ndim(label) else np.asarray(label).item()


def _simulator(problem, design, signature, batch: int = EVAL_BATCH):
    """A jitted ``samples -> (costs, signatures)`` (signatures None without ``signature``), in batches of ``batch``."""

    def one(y):
        out = problem.cost(design, y)
        cost, outputs = (out[0], out[1]) if problem.has_aux else (out, None)
        sig = signature(design, y, outputs) if signature is not None else jnp.int32(0)
        return jnp.asarray(cost, jnp.float32), sig

    fn = jax.jit(jax.vmap(one))

    def simulate(samples):
        cost, sig = map_in_batches(fn, samples, batch)
        return np.asarray(cost, dtype=np.float64), np.asarray(sig)

    return simulate
