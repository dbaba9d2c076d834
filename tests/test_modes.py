"""Failure modes: four separated failure regions of known shares, found from an estimator's samples.

The toy (``mjx_robust.systems.toy.rare.four_regions_design``, d = 100, y ~ N(0, I)) fails
when ``y_1 >= t_1``, ``y_1 <= -t_2``, ``y_2 >= t_3`` or ``y_2 <= -t_4`` with probabilities
4, 3, 2 and 1 e-5 (shares 0.4, 0.3, 0.2, 0.1; corners are negligible at 1e-9). The samples
come from ``smc`` (100 repeats, one compiled call). Tolerances:

* the share standard error (over ancestor groups, ``modes.share_standard_errors``) is
  honest: of the 400 z-scores ``(share - truth) / se`` (4 regions x 100 repeats) at least
  90 % lie within 1.96 (95 % if calibrated; below 90 % has probability < 1e-4);
* the mean share over the 100 repeats is within 3 standard errors of the truth (the
  particles do not drift towards one region);
* the modes found by the generic mixture are 4, each purely one region, with a share
  within 3 of its own standard errors of the truth.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import truncnorm

from mjx_robust import modes
from mjx_robust.estimate import estimate_repeats
from mjx_robust.systems.toy import rare

D = 100
REPEATS = 100
PROBLEM = rare.rare_event_problem(D)
DESIGN, P_TRUE, SHARES = rare.four_regions_design(D, (4e-5, 3e-5, 2e-5, 1e-5))
SMC = {"particles": 700, "moves": 5}  # as in test_estimate: the same compiled estimator
_RUNS = []


def smc_runs():
    if not _RUNS:
        _RUNS.extend(estimate_repeats(PROBLEM, DESIGN, jax.random.key(7), "smc", 100_000, REPEATS, keep_samples=True, **SMC))
    return _RUNS


def region_samples(region: int, n: int, seed: int) -> np.ndarray:
    """Exact draws from the prior conditioned on one region (truncated normal on its coordinate)."""
    rng = np.random.default_rng(seed)
    y = rng.standard_normal((n, D))
    t = float(np.asarray(DESIGN["offsets"])[region])
    coord, sign = (0, 1.0) if region == 0 else (0, -1.0) if region == 1 else (1, 1.0) if region == 2 else (1, -1.0)
    y[:, coord] = sign * truncnorm.rvs(t, np.inf, size=n, random_state=rng)
    return y.astype(np.float32)


def test_estimator_shares_and_their_standard_errors_are_honest():
    res = smc_runs()
    assert np.mean([r.covers(P_TRUE) for r in res]) >= 0.90
    z, shares = [], []
    for r in res:
        labels = rare.region_of(DESIGN, np.asarray(r.failures))
        assert np.all(labels >= 0)  # every kept sample fails
        s, se = modes.share_standard_errors(labels, 4, r.failure_weights, r.failure_groups)
        shares.append(s)
        z.extend((s - SHARES) / np.maximum(se, 1e-12))
    z = np.asarray(z)
    assert np.mean(np.abs(z) <= 1.96) >= 0.90, np.mean(np.abs(z) <= 1.96)
    shares = np.asarray(shares)
    sem = shares.std(0) / np.sqrt(REPEATS)
    assert np.all(np.abs(shares.mean(0) - SHARES) <= 3 * sem), (shares.mean(0), SHARES, sem)


@pytest.mark.parametrize("repeat", [0, 1, 2])
def test_generic_modes_find_the_four_regions(repeat):
    r = smc_runs()[repeat]
    found = r.modes(prior=PROBLEM.failure_prior, seed=repeat)
    assert found.method == "gmm" and found.count == 4, found.bic
    truth = rare.region_of(DESIGN, np.asarray(r.failures))
    for j, mode in enumerate(found.modes):
        members = truth[found.labels == j]
        region = np.bincount(members, minlength=4).argmax()
        assert np.mean(members == region) >= 0.95  # each mode is one region
        assert abs(mode.share - SHARES[region]) <= 3 * mode.share_se, (j, mode.share, SHARES[region], mode.share_se)
        assert rare.region_of(DESIGN, np.asarray(mode.representative)[None])[0] == region
        assert mode.cost >= 0  # the representative fails
    # observed failures (exact draws from each region) are assigned to that region's mode
    region_to_mode = {int(np.bincount(truth[found.labels == j], minlength=4).argmax()): j for j in range(4)}
    for region in range(4):
        assigned = found.assign(region_samples(region, 200, seed=region))
        assert np.mean(assigned == region_to_mode[region]) >= 0.99
    far = np.zeros((1, D), np.float32)
    far[0, 5] = 40.0  # unlike every mode
    assert found.assign(far)[0] == -1


def test_one_region_is_one_mode():
    """BIC answers k = 1 for one (non-Gaussian: truncated) failure region."""
    design, _ = rare.linear_design(D, 1e-6)
    rng = np.random.default_rng(0)
    t = float(np.asarray(design["offsets"])[0])
    a = np.ones(D) / np.sqrt(D)
    y = rng.standard_normal((600, D))
    y += np.outer(truncnorm.rvs(t, np.inf, size=600, random_state=rng) - y @ a, a)  # the a-component from the tail
    found = modes.find_modes(y.astype(np.float32), prior=PROBLEM.failure_prior, problem=PROBLEM, design=design)
    assert found.count == 1 and found.modes[0].share == 1.0
    assert found.modes[0].cost >= 0


def test_signature_modes():
    """A per-scenario signature (here: which region fails, from the simulated margins) names the modes."""
    r = smc_runs()[0]

    def signature(x, y, outputs):
        del outputs
        return jnp.argmax(x["normals"] @ y - x["offsets"])

    found = modes.find_modes(
        r.failures, weights=r.failure_weights, groups=r.failure_groups, signature=signature, problem=PROBLEM, design=DESIGN
    )
    assert found.method == "signature" and found.count == 4
    for mode in found.modes:
        assert abs(mode.share - SHARES[mode.label]) <= 3 * mode.share_se
    for region in range(4):
        assigned = found.assign(region_samples(region, 50, seed=10 + region))
        assert np.all([found.modes[j].label for j in assigned] == np.full(50, region))
    assert modes.Modes.to_dict(found)["count"] == 4


def test_bad_input():
    with pytest.raises(modes.ProblemError, match="non-finite"):
        modes.cluster(np.array([[0.0, np.nan]]))
    with pytest.raises(modes.ConfigError, match="signature needs problem and design"):
        modes.find_modes(np.zeros((3, 2)), signature=lambda x, y, o: 0)
    with pytest.raises(modes.ProblemError, match="weights"):
        modes.find_modes(np.zeros((3, 2)), weights=np.array([1.0, -1.0, 1.0]))
