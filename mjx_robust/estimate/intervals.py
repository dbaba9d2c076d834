"""95 % intervals: binomial (Clopper-Pearson, Wilson) and log-normal.

The project's one Wilson interval lives here (the stress test, the validators and the
estimators use it).
"""

from __future__ import annotations

import math

__all__ = ["Z95", "clopper_pearson_interval", "wilson_interval", "lognormal_interval"]

Z95 = 1.959963984540054


def clopper_pearson_interval(failures: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) binomial interval: covers with probability >= ``level`` for every ``p``."""
    from scipy.stats import beta

    if n <= 0:
        return (0.0, 1.0)
    a = (1.0 - level) / 2.0
    lo = 0.0 if failures == 0 else float(beta.ppf(a, failures, n - failures + 1))
    hi = 1.0 if failures == n else float(beta.ppf(1.0 - a, failures + 1, n - failures))
    return (lo, hi)


def wilson_interval(failures: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval for a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = failures / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if failures == 0 else max(0.0, centre - half)
    hi = 1.0 if failures == n else min(1.0, centre + half)
    return (lo, hi)


def lognormal_interval(p: float, variance: float, z: float = Z95) -> tuple[float, float]:
    """``p exp(+-z r)`` with ``r^2 = log(1 + variance / p^2)``: the 95 % interval of a
    log-normal estimate with that mean and variance (skewed right, as rare-event
    estimates are)."""
    if not (p > 0 and math.isfinite(p)):
        return (0.0, math.nan)
    r = math.sqrt(math.log1p(max(variance, 0.0) / (p * p)))
    return (p * math.exp(-z * r), min(1.0, p * math.exp(z * r)))
