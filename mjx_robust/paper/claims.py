"""The paper's claims, judged against run records: one verdict per claim, the test behind it.

Each claim is the paper's own sentence (``quote``), split into the conditions it states, per
environment where the paper speaks per environment. Each condition in each environment is a
:class:`Part` with its own test over seeds:

* a comparison of two methods: an exact one-sided rank-sum (Mann-Whitney) permutation test
  over the runs' per-seed values, at level :data:`ALPHA`, needing :data:`MIN_SEEDS` runs on
  each side;
* a property of each run (e.g. "its predicted failure rate is 0"): a one-sided sign test over
  the runs, at level :data:`ALPHA`.

A part is ``reproduced`` when its test rejects the opposite at ``ALPHA``, ``refuted`` when the
test in the other direction does, ``inconclusive`` when the seed-to-seed spread covers both,
and ``untested`` when the runs (or the numbers) it needs are missing. A claim over several
environments is reproduced only when every part is; refuted when any part is; untested when
every part is; otherwise inconclusive. A claim the paper states as "up to" or "sometimes"
(some environment) is reproduced when any part is, refuted only when every part is refuted.

Nothing here reads a folder: the records are :class:`mjx_robust.experiments.RunRecord`; the
report adds what needs a simulator (a search plan's uncovered area) before calling
:func:`check_claims`. Runs made with different repair settings are judged apart
(:func:`settings_variant`, :func:`claims_by_variant`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from itertools import combinations
from typing import Any

import numpy as np

from mjx_robust import config

__all__ = [
    "ALPHA",
    "MIN_SEEDS",
    "Part",
    "Verdict",
    "check_claims",
    "claims_by_variant",
    "settings_variant",
    "markdown_claims",
    "rounds_to_reach",
    "tail_error",
    "rank_sum_p",
    "sign_p",
    "PAPER_SCENARIOS",
]

#: The level of every one-sided test (4 seeds against 4: complete separation has p = 1/70,
#: one pair out of order 2/70; a sign test over 4 seeds that all agree has p = 1/16).
ALPHA = 0.1
#: Runs needed on each side of a comparison (with 1, no spread is seen at all).
MIN_SEEDS = 2

PAPER_SCENARIOS = ("search-6v10", "search-12v20", "formation-5", "formation-10", "grid-14", "grid-57", "f16-gcas", "push-franka")
FAMILIES = {
    "search": ("search-6v10", "search-12v20"),
    "formation": ("formation-5", "formation-10"),
    "grid": ("grid-14", "grid-57"),
}
#: The paper's hardware search plan: 3 seekers, 5 hiders, K = 100, M = 10, "taking 41 s".
HARDWARE = {"scenario": "search-3v5", "rounds": 100, "substeps": 10, "paper_seconds": 41.0}

VERDICTS = ("reproduced", "refuted", "inconclusive", "untested")


@dataclasses.dataclass(frozen=True)
class Part:
    """One condition of a claim in one environment, and its test."""

    where: str
    condition: str
    verdict: str
    p: float | None  # one-sided p of the claimed direction (None: untested / no test)
    numbers: str
    seeds: int
    runs: int
    ids: frozenset = frozenset()  # the (scenario, method, seed) of the runs behind it


@dataclasses.dataclass(frozen=True)
class Verdict:
    number: int
    claim: str
    quote: str
    rule: str
    verdict: str  # reproduced | refuted | inconclusive | untested
    evidence: str
    seeds: int = 0  # distinct seeds behind the tested parts
    runs: int = 0  # distinct runs behind the tested parts
    parts: tuple[Part, ...] = ()
    info: str = ""  # numbers shown but not judged (e.g. a timing)


# -- statistics -------------------------------------------------------------------------------
def _u(xs: Sequence[float], ys: Sequence[float]) -> float:
    """Pairs (x, y) with x > y, ties counted one half."""
    return float(sum((x > y) + 0.5 * (x == y) for x in xs for y in ys))


def rank_sum_p(a: Sequence[float], b: Sequence[float]) -> float:
    """One-sided p-value that ``a`` tends to lie below ``b``: the exact permutation distribution of
    the Mann-Whitney statistic (ties counted one half; infinities compare as numbers), or its
    normal approximation when there are more than 20,000 splits."""
    a, b = [float(v) for v in a], [float(v) for v in b]
    n, m = len(a), len(b)
    if n == 0 or m == 0:
        raise ValueError("rank_sum_p needs values on both sides")
    obs = _u(a, b)
    pooled = a + b
    total = math.comb(n + m, n)
    if total <= 20_000:
        idx = range(n + m)
        count = 0
        for chosen in combinations(idx, n):
            keep = set(chosen)
            count += _u([pooled[i] for i in chosen], [pooled[i] for i in idx if i not in keep]) <= obs + 1e-9
        return count / total
    mu, sd = n * m / 2.0, math.sqrt(n * m * (n + m + 1) / 12.0)
    return 0.5 * math.erfc(-((obs + 0.5 - mu) / sd) / math.sqrt(2.0))


def sign_p(k: int, n: int) -> float:
    """One-sided sign-test p-value of ``k`` or more of ``n`` runs holding (each 1/2 under the null)."""
    return sum(math.comb(n, i) for i in range(k, n + 1)) / 2.0**n


def _key_ids(key) -> list[tuple[str, str, int]]:
    """A value's key: one run's (scenario, method, seed), or a tuple of them (a value of a pair of runs)."""
    return [key] if isinstance(key[0], str) else list(key)


def _ids(pairs) -> frozenset:
    return frozenset(i for k, _ in pairs for i in _key_ids(k))


def _clean(values) -> list[tuple[Any, float]]:
    out = []
    for seed, v in values:
        if v is None:
            continue
        v = float(v)
        if math.isnan(v):
            continue
        out.append((seed, v))
    return out


def _g(x: float | None) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.3g}"


def _summ(vals: Sequence[float]) -> str:
    """Mean [min, max] of per-seed values."""
    if not vals:
        return "-"
    arr = np.asarray(vals, dtype=float)
    if len(arr) == 1:
        return _g(arr[0])
    mean = float(np.mean(arr)) if np.all(np.isfinite(arr)) else (math.inf if np.any(arr == math.inf) else float(np.mean(arr)))
    return f"{_g(mean)} [{_g(float(arr.min()))}, {_g(float(arr.max()))}]"


def compare(where: str, condition: str, a, b, names: tuple[str, str], scale: float = 1.0) -> Part:
    """``a`` below ``scale * b``? ``a`` and ``b``: (seed, value) pairs; a rank-sum test at ALPHA."""
    a, b = _clean(a), _clean(b)
    ids = _ids(a + b)
    seeds, runs = len({i[2] for i in ids}), len(ids)
    av, bv = [v for _, v in a], [v * scale for _, v in b]
    numbers = f"{names[0]} {_summ(av)} ({len(av)}) vs {names[1]} {_summ(bv)} ({len(bv)})"
    if not a or not b:
        return Part(where, condition, "untested", None, numbers + ": runs missing", seeds, runs, ids)
    p_yes, p_no = rank_sum_p(av, bv), rank_sum_p(bv, av)
    if min(len(a), len(b)) < MIN_SEEDS:
        verdict = "inconclusive"
    else:
        verdict = "reproduced" if p_yes <= ALPHA else "refuted" if p_no <= ALPHA else "inconclusive"
    return Part(where, condition, verdict, p_yes, f"{numbers}, p = {p_yes:.3g}", seeds, runs, ids)


def per_run(where: str, condition: str, flags, numbers: str = "") -> Part:
    """Does a property hold on every run? (seed, bool or None) pairs; a sign test at ALPHA."""
    flags = [(s, bool(f)) for s, f in flags if f is not None]
    n, k = len(flags), sum(f for _, f in flags)
    shown = f"holds on {k} of {n} seeds" + (f" ({numbers})" if numbers else "")
    if n == 0:
        return Part(where, condition, "untested", None, (numbers + ": " if numbers else "") + "runs missing", 0, 0)
    p_yes, p_no = sign_p(k, n), sign_p(n - k, n)
    verdict = "reproduced" if p_yes <= ALPHA else "refuted" if p_no <= ALPHA else "inconclusive"
    ids = _ids(flags)
    return Part(where, condition, verdict, p_yes, f"{shown}, p = {p_yes:.3g}", len({i[2] for i in ids}), len(ids), ids)


def untested(where: str, condition: str, why: str) -> Part:
    return Part(where, condition, "untested", None, why, 0, 0)


def _join(parts: Sequence[Part], decisive: str, needed: str) -> str:
    """``untested`` when nothing was tested; ``decisive`` if any part is; ``needed`` if every part is; else inconclusive."""
    vs = [p.verdict for p in parts]
    if not vs or all(v == "untested" for v in vs):
        return "untested"
    if decisive in vs:
        return decisive
    if all(v == needed for v in vs):
        return needed
    return "inconclusive"


def _all(parts: Sequence[Part]) -> str:
    """Every part must hold: one refuted part refutes the claim."""
    return _join(parts, decisive="refuted", needed="reproduced")


def _any(parts: Sequence[Part]) -> str:
    """One part suffices ('sometimes'): one reproduced part reproduces the claim."""
    return _join(parts, decisive="reproduced", needed="refuted")


def _combine(verdicts: Sequence[str]) -> str:
    """Conditions joined by 'and', each already reduced to a verdict."""
    return _all([Part("", "", v, None, "", 0, 0) for v in verdicts])


# -- reading records ----------------------------------------------------------------------------
class _Table:
    """Records by (scenario, method), one per seed (the first of any repeat)."""

    def __init__(self, records):
        self.by: dict[tuple[str, str], dict[int, Any]] = {}
        for r in records:
            self.by.setdefault((r.scenario, r.method), {}).setdefault(int(r.seed), r)

    def runs(self, scenario: str, method: str) -> list:
        return list(self.by.get((scenario, method), {}).values())

    def values(self, scenario: str, method: str, fn: Callable[[Any], float | None]) -> list[tuple[Any, float | None]]:
        """(key, fn(run)) of each run; the key is the run's (scenario, method, seed)."""
        return [(_key(r), fn(r)) for r in self.runs(scenario, method)]

    def pair(self, scenario: str, m1: str, m2: str) -> list[tuple[Any, Any, Any]]:
        """(key, run of m1, run of m2) of each seed both methods have; the key names both runs."""
        a, b = self.by.get((scenario, m1), {}), self.by.get((scenario, m2), {})
        return [((_key(a[s]), _key(b[s])), a[s], b[s]) for s in sorted(set(a) & set(b))]


def _key(r) -> tuple[str, str, int]:
    return (r.scenario, r.method, int(r.seed))


def _num(v: Any) -> float | None:
    """A JSON number; null (how a non-finite number is written) is +inf."""
    if v is None:
        return math.inf
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def _stress_get(r, *path: str) -> float | None:
    d = r.stress
    if not d:
        return None
    for key in path[:-1]:
        d = d.get(key)
        if not isinstance(d, Mapping):
            return None
    return _num(d[path[-1]]) if path[-1] in d else None


def tail_error(r) -> float | None:
    """|predicted worst - observed 99.9 % quantile| / (observed 99.9 % - observed median) of a run's
    stress test: 0 when the prediction sits on the tail, 1 when it is off by the tail's whole
    length, +inf for an infinite prediction of a finite tail (or the reverse). None when the
    stress test lacks the 99.9 % quantile (older folders) or the prediction."""
    pred, q = _stress_get(r, "predicted", "max"), _stress_get(r, "observed", "q99.9")
    if pred is None or q is None:
        return None
    if math.isinf(pred) or math.isinf(q):
        return 0.0 if pred == q else math.inf
    q50 = _stress_get(r, "observed", "q50")
    scale = q - q50 if q50 is not None and math.isfinite(q50) and q - q50 > 0 else max(abs(q), 1e-12)
    return abs(pred - q) / scale


def _config(r) -> Mapping[str, Any]:
    cfg = r.summary.get("config")
    return cfg if isinstance(cfg, Mapping) else {}


def _p_worse(r) -> float | None:
    return None if not r.stress or r.stress.get("p_worse_than_predicted") is None else float(r.stress["p_worse_than_predicted"])


def _last(r, key: str) -> float | None:
    h = r.history.get(key)
    try:
        arr = np.asarray(h, dtype=float)
    except (TypeError, ValueError):
        return None
    return float(arr[-1]) if h is not None and arr.ndim == 1 and arr.size else None


def _failure_rate(r) -> float | None:
    return None if not r.stress or r.stress.get("failure_rate") is None else float(r.stress["failure_rate"])


def _round_time(r) -> float | None:
    if _last(r, "wall_time") is None:
        return None
    w = np.asarray(r.history["wall_time"], dtype=float)
    return float(np.median(w[1:])) if len(w) > 1 else None  # round 1 holds the compilation


def rounds_to_reach(curve: np.ndarray, target: float) -> int | None:
    """The first round (1-based) at which a curve is at or below ``target``."""
    hit = np.nonzero(np.asarray(curve) <= target)[0]
    return int(hit[0]) + 1 if hit.size else None


def _target(t: _Table, s: str) -> float | None:
    """The worse of MALA's and RMH's final mean (over seeds) test cost: what both reach."""
    finals = {}
    for m in ("mala", "rmh"):
        vals = [v for _, v in _clean(t.values(s, m, lambda r: _last(r, "test_cost_mean")))]
        if not vals:
            return None
        finals[m] = float(np.mean(vals))
    return max(finals.values())


def _rounds(r, target: float) -> float | None:
    if _last(r, "test_cost_mean") is None:
        return None
    curve = np.asarray(r.history["test_cost_mean"], dtype=float)
    k = rounds_to_reach(curve, target)
    return float(len(curve) + 1 if k is None else k)  # not reached: one past the last round


def _time_to(r, target: float) -> float | None:
    k, per = _rounds(r, target), _round_time(r)
    if k is None or per is None:
        return None
    w = np.array(r.history["wall_time"], dtype=float)
    w[0] = per  # not the compilation
    return float(np.sum(w[: int(k)])) + (per if k > len(w) else 0.0)


# -- the claims -----------------------------------------------------------------------------------
def _verdict(number, claim, quote, rule, parts, verdict, info="") -> Verdict:
    tested = [p for p in parts if p.verdict != "untested"]
    ev = "; ".join(f"{p.where}: {p.condition}: {p.numbers} -> {p.verdict}" for p in parts)
    ids = frozenset().union(*(p.ids for p in tested)) if tested else frozenset()
    seeds, runs = len({i[2] for i in ids}), len(ids)
    return Verdict(number, claim, quote, rule, verdict, ev, seeds, runs, tuple(parts), info)


def _tail(t: _Table) -> Verdict:
    quote = (
        "We find that both DR and GD often fail to predict failure modes that accurately cover the tail of worst-case "
        "behaviors [...] Only our method (with both gradient-free and gradient-based MCMC) accurately predicts the "
        "worst-case performance of the optimized design."
    )
    rule = (
        "per scenario of the stress-test figure (all eight), for each of MALA and RMH against each of GD and DR: the tail "
        "error |predicted worst - observed 99.9 % quantile| / (observed 99.9 % - median) over seeds is lower (rank-sum test); "
        "P(random sample worse than the predicted worst) is shown, not judged (a +inf or overshooting prediction wins it)"
    )
    parts = []
    for s in PAPER_SCENARIOS:
        for ours in ("mala", "rmh"):
            for base in ("gd", "dr"):
                parts.append(
                    compare(s, f"tail error {ours} < {base}", t.values(s, ours, tail_error), t.values(s, base, tail_error), (ours, base))
                )
    info = "; ".join(
        f"{s}: " + ", ".join(f"{m} {_summ([v for _, v in _clean(t.values(s, m, _p_worse))])}" for m in ("mala", "rmh", "gd", "dr"))
        for s in PAPER_SCENARIOS
        if any(t.runs(s, m) for m in ("mala", "rmh", "gd", "dr"))
    )
    return _verdict(
        1,
        "MALA and RMH predict the worst case of the repaired design better than GD and DR",
        quote,
        rule,
        parts,
        _all(parts),
        ("P(sample worse than predicted), mean [min, max]: " + info) if info else "",
    )


def _false_repair(t: _Table) -> Verdict:
    quote = (
        "in the formation and power grid examples, both DR and GD falsely indicate that all predicted failures have been "
        "successfully repaired, despite a long tail of possible failures in both cases."
    )
    rule = (
        "formation-5/10 and grid-14/57, GD and DR each: (a) the final design fails on none of its predicted failures (last "
        "round's predicted failure rate 0) and (b) its stress-test failure rate is above 0 (95 % Wilson interval above 0); "
        "each a sign test over seeds"
    )
    parts = []
    for s in ("formation-5", "formation-10", "grid-14", "grid-57"):
        for m in ("gd", "dr"):
            runs = t.runs(s, m)
            pred = [(_key(r), _last(r, "predicted_failure_rate")) for r in runs]
            parts.append(per_run(s, f"{m}: predicted failure rate 0", [(k, None if v is None else v == 0) for k, v in pred], _values(pred)))
            obs = [(_key(r), (r.stress or {}).get("failure_rate_ci95")) for r in runs]
            rates = [(_key(r), _failure_rate(r)) for r in runs]
            parts.append(
                per_run(s, f"{m}: stress failure rate > 0", [(k, None if ci is None else ci[0] > 0) for k, ci in obs], _values(rates))
            )
    return _verdict(2, "DR and GD falsely report every predicted failure repaired (formation, grid)", quote, rule, parts, _all(parts))


def _values(pairs) -> str:
    vals = [v for _, v in _clean(pairs)]
    return _summ(vals) if vals else ""


def _dr_short(r) -> bool | None:
    pred, q = _stress_get(r, "predicted", "max"), _stress_get(r, "observed", "q99.9")
    return None if pred is None or q is None else pred < q


def _search_gd(t: _Table) -> Verdict:
    quote = "In the search example, adversarial GD is able to predict a set of useful failure modes, but DR fails to do so."
    rule = (
        "search-6v10 and search-12v20: (a) GD's tail error (see claim 1) is below DR's (rank-sum test); (b) DR's predicted "
        "worst falls short of the observed 99.9 % quantile (sign test over seeds)"
    )
    parts = []
    for s in FAMILIES["search"]:
        parts.append(compare(s, "tail error gd < dr", t.values(s, "gd", tail_error), t.values(s, "dr", tail_error), ("gd", "dr")))
        parts.append(per_run(s, "dr: predicted worst < observed 99.9 %", t.values(s, "dr", _dr_short)))
    return _verdict(3, "In search, GD predicts useful failures and DR does not", quote, rule, parts, _all(parts))


def _converge(t: _Table) -> Verdict:
    quote = (
        "we see a clear pattern in the formation control, search-evasion, and power grid examples where gradient-based MCMC "
        "converges much faster, and this advantage is greater on higher-dimensional problems (second row), compensating for "
        "the additional time needed to compute the gradients (typically a 2-3x increase in runtime)"
    )
    rule = (
        "each size of search, formation and grid, with target = the worse of MALA's and RMH's final mean test cost: (a) MALA "
        "needs fewer rounds than RMH to reach it (rank-sum test; not reached = K + 1); (b) MALA's median round time is at most "
        "3x RMH's (the sentence's 2-3x; sign test over seeds paired by seed number); (c) MALA reaches it in less wall time "
        "('compensating'; rank-sum test). Per family: (d) the per-seed RMH/MALA ratio of rounds is larger at the larger size "
        "(rank-sum test). The sentence also says the methods 'perform similarly on the formation problem'; formation is "
        "judged as in its list of clear patterns"
    )
    parts = []
    for fam, (small, large) in FAMILIES.items():
        ratios = {}
        for s in (small, large):
            target = _target(t, s)
            if target is None:
                for c in ("rounds mala < rmh", "round time mala <= 3x rmh", "time to target mala < rmh"):
                    parts.append(untested(s, c, "MALA or RMH runs missing"))
                ratios[s] = []
                continue
            parts.append(
                compare(
                    s,
                    f"rounds to reach {_g(target)}: mala < rmh",
                    t.values(s, "mala", lambda r, tg=target: _rounds(r, tg)),
                    t.values(s, "rmh", lambda r, tg=target: _rounds(r, tg)),
                    ("mala", "rmh"),
                )
            )
            pairs = t.pair(s, "mala", "rmh")
            tr = [(k, _ratio(_round_time(a), _round_time(b))) for k, a, b in pairs]
            parts.append(
                per_run(s, "round time mala <= 3x rmh", [(k, None if v is None else v <= 3.0) for k, v in tr], "MALA/RMH " + _values(tr))
            )
            parts.append(
                compare(
                    s,
                    "time to target mala < rmh (s)",
                    t.values(s, "mala", lambda r, tg=target: _time_to(r, tg)),
                    t.values(s, "rmh", lambda r, tg=target: _time_to(r, tg)),
                    ("mala", "rmh"),
                )
            )
            ratios[s] = [(k, _ratio(_rounds(b, target), _rounds(a, target))) for k, a, b in pairs]
        parts.append(compare(fam, f"RMH/MALA rounds {small} < {large}", ratios[small], ratios[large], (small, large)))
    return _verdict(
        4, "MALA converges faster than RMH, more so in higher dimension, at 2-3x the compute per round", quote, rule, parts, _all(parts)
    )


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return a / b


def _obs(key: str) -> Callable[[Any], float | None]:
    return lambda r: _stress_get(r, "observed", key)


def _robust(t: _Table) -> Verdict:
    quote = (
        "On the search problem, our method finds designs with slightly improved performance relative to GD (but not relative "
        "to DR, since DR is not optimizing against a challenging set of predicted failure modes). On the formation problem, "
        "our method is able to find substantially higher-performance designs than either baseline method. On the power grid "
        "problem, [...] our method's designs are substantially more robust than the baselines, with much lighter tails in the "
        "cost distribution."
    )
    rule = (
        "'our method' = MALA; rank-sum tests over seeds of stress-test numbers. search-6v10/12v20: (a) MALA's mean cost below "
        "GD's; (b) DR's mean cost below MALA's ('not relative to DR'). formation-5/10: MALA's mean cost below GD's and below "
        "DR's. grid-14/57: MALA's failure rate below GD's and DR's, and its 99 % quantile below GD's and DR's ('lighter "
        "tails'). 'slightly' and 'substantially' are not quantified by the paper and not judged"
    )
    mean = _obs("mean")
    parts = []
    for s in FAMILIES["search"]:
        parts.append(compare(s, "mean cost mala < gd", t.values(s, "mala", mean), t.values(s, "gd", mean), ("mala", "gd")))
        parts.append(compare(s, "mean cost dr < mala", t.values(s, "dr", mean), t.values(s, "mala", mean), ("dr", "mala")))
    for s in FAMILIES["formation"]:
        for b in ("gd", "dr"):
            parts.append(compare(s, f"mean cost mala < {b}", t.values(s, "mala", mean), t.values(s, b, mean), ("mala", b)))
    for s in FAMILIES["grid"]:
        for b in ("gd", "dr"):
            parts.append(
                compare(s, f"failure rate mala < {b}", t.values(s, "mala", _failure_rate), t.values(s, b, _failure_rate), ("mala", b))
            )
            parts.append(compare(s, f"q99 mala < {b}", t.values(s, "mala", _obs("q99")), t.values(s, b, _obs("q99")), ("mala", b)))
    return _verdict(
        5, "The repaired designs' performance and robustness against GD and DR, per environment", quote, rule, parts, _all(parts)
    )


def _dr_mean(t: _Table) -> Verdict:
    quote = "We observe that DR sometimes finds solutions that achieve lower average cost than those found by our method."
    rule = "in some scenario (any of the eight), DR's mean stress-test cost is below MALA's (rank-sum test over seeds)"
    mean = _obs("mean")
    parts = [compare(s, "mean cost dr < mala", t.values(s, "dr", mean), t.values(s, "mala", mean), ("dr", "mala")) for s in PAPER_SCENARIOS]
    return _verdict(6, "DR sometimes has a lower mean cost", quote, rule, parts, _any(parts))


def _grid_tradeoff(t: _Table) -> Verdict:
    quote = (
        "On the power grid problem, our method finds designs that incur a higher best-case cost, since this problem includes a "
        "tradeoff between economic cost and robustness"
    )
    rule = "grid-14 and grid-57: MALA's best-case (minimum) stress-test cost is above GD's and above DR's (rank-sum tests over seeds)"
    low = _obs("min")
    parts = [
        compare(s, f"best-case cost {b} < mala", t.values(s, b, low), t.values(s, "mala", low), (b, "mala"))
        for s in FAMILIES["grid"]
        for b in ("gd", "dr")
    ]
    return _verdict(7, "The grid repair pays a higher best-case cost (economic cost for robustness)", quote, rule, parts, _all(parts))


def _cpu_tipped(r, which: str) -> float | None:
    v = r.validation or {}
    try:
        return float(v[which]["cpu"]["tipped_rate"])
    except (KeyError, TypeError, ValueError):
        return None


def _push(t: _Table) -> Verdict:
    quote = (
        "(Right, top) An initial manipulation policy knocks over the object. (Right, bottom) The repaired manipulation policy "
        "pushes without knocking the bottle over."
    )
    rule = (
        "push-franka, CPU MuJoCo validation on fresh objects: the MALA-repaired policy tips a smaller fraction of objects than "
        "the run's initial policy (sign test over seeds, each seed its own pair); the paper shows one hardware push, so no "
        "tip rate is required to be 0"
    )
    runs = [r for r in t.runs("push-franka", "mala")]
    flags, shown = [], []
    for r in runs:
        a, b = _cpu_tipped(r, "initial"), _cpu_tipped(r, "repaired")
        flags.append((_key(r), None if a is None or b is None else b < a))
        if a is not None and b is not None:
            shown.append(f"s{r.seed} {_g(a)} -> {_g(b)}")
    parts = [per_run("push-franka", "tipped rate repaired < initial", flags, ", ".join(shown))]
    return _verdict(8, "The repaired push policy knocks fewer objects over (CPU MuJoCo)", quote, rule, parts, _all(parts))


def _hardware(records) -> Verdict:
    quote = (
        "(Center) HW results for an optimized search pattern leaves fewer hiding places. [...] Trajectories for the hiders "
        "and seekers were planned offline using our method (with $K=100$ rounds and $M=10$ substeps per round, taking 41 s)"
    )
    rule = (
        "search-3v5 MALA runs at K = 100, M = 10, per seed against the run's initial plan: (a) the stress test's escape rate "
        "(some hider undetected) is lower after repair; (b) the fraction of the arena no seeker ever comes within sensing range "
        "of is lower after repair; each a sign test over seeds. The planning time is shown next to the paper's 41 s, not judged"
    )
    h = HARDWARE
    runs = {}
    for r in records:
        cfg = _config(r)
        if r.scenario == h["scenario"] and r.method == "mala" and cfg.get("rounds") == h["rounds"] and cfg.get("substeps") == h["substeps"]:
            runs.setdefault(int(r.seed), r)
    esc, cov, es, cs = [], [], [], []
    for k, r in sorted(runs.items()):
        after = _failure_rate(r)
        before_repair = (r.stress or {}).get("before_repair")
        before = _num(before_repair.get("failure_rate")) if isinstance(before_repair, Mapping) and "failure_rate" in before_repair else None
        esc.append((_key(r), None if after is None or before is None else after < before))
        if after is not None and before is not None:
            es.append(f"s{k} {_g(before)} -> {_g(after)}")
        c = getattr(r, "coverage", None)
        c = c if isinstance(c, Mapping) else {}
        a, b = c.get("initial_uncovered"), c.get("uncovered")
        cov.append((_key(r), None if a is None or b is None else b < a))
        if a is not None and b is not None:
            cs.append(f"s{k} {_g(a)} -> {_g(b)}")
    parts = [
        per_run(h["scenario"], "escape rate repaired < initial", esc, ", ".join(es)),
        per_run(h["scenario"], "uncovered area repaired < initial", cov, ", ".join(cs)),
    ]
    walls = [(_num(r.summary["main_wall_time_s"]) if "main_wall_time_s" in r.summary else None, r.device) for r in runs.values()]
    info = (
        "planning time (the run's main loop) "
        + ", ".join(f"{_g(w)} s on {d}" for w, d in walls)
        + f"; the paper: {h['paper_seconds']:g} s on its authors' machine"
        if walls
        else ""
    )
    return _verdict(9, "The repaired hardware-size search plan leaves fewer hiding places", quote, rule, parts, _all(parts), info)


def _fewer(t: _Table) -> Verdict:
    quote = (
        "our use of differentiable simulation yields solutions that have up to 10x lower cost and requires up to 2x fewer "
        "iterations to converge relative to gradient-free techniques."
    )
    rule = (
        "'up to' = in some scenario (any of the eight, MALA against RMH, rank-sum tests over seeds): (a) 10x MALA's final test "
        "cost is below RMH's (only where every final cost is > 0: a ratio of costs needs a zero); (b) 2x MALA's rounds to reach "
        "the worse final mean cost (claim 4) is below RMH's. Refuted only when every scenario is tested and refuted"
    )
    cost_parts, it_parts = [], []
    for s in PAPER_SCENARIOS:
        fm = t.values(s, "mala", lambda r: _last(r, "test_cost_mean"))
        fr = t.values(s, "rmh", lambda r: _last(r, "test_cost_mean"))
        vals = [v for _, v in _clean(fm + fr)]
        if not t.runs(s, "mala") or not t.runs(s, "rmh"):
            cost_parts.append(untested(s, "10x mala final cost < rmh", "MALA or RMH runs missing"))
            it_parts.append(untested(s, "2x mala rounds < rmh", "MALA or RMH runs missing"))
            continue
        if vals and min(vals) > 0:
            scaled = [(k, v * 10.0) for k, v in _clean(fm)]
            cost_parts.append(compare(s, "10x mala final cost < rmh", scaled, fr, ("10 x mala", "rmh")))
        else:
            cost_parts.append(untested(s, "10x mala final cost < rmh", "final costs not all > 0 (" + _values(fm + fr) + ")"))
        target = _target(t, s)
        rm = [(k, None if v is None else 2.0 * v) for k, v in t.values(s, "mala", lambda r, tg=target: _rounds(r, tg))]
        it_parts.append(
            compare(
                s, f"2x mala rounds to {_g(target)} < rmh", rm, t.values(s, "rmh", lambda r, tg=target: _rounds(r, tg)), ("2 x mala", "rmh")
            )
        )
    verdict = _combine([_any(cost_parts), _any(it_parts)])
    return _verdict(
        10, "Up to 10x lower cost and up to 2x fewer iterations than gradient-free MCMC", quote, rule, cost_parts + it_parts, verdict
    )


def _diverse(t: _Table) -> Verdict:
    quote = (
        "Compared to optimization-based falsification techniques, our method predicts a more diverse, representative set of failure modes"
    )
    rule = (
        "per scenario (all eight): the mean pairwise distance of MALA's final failure population (prior-standardised, "
        "summary 'failure_spread') is above GD's (rank-sum test over seeds); 'representative' is claim 1"
    )
    spread = lambda r: None if r.summary.get("failure_spread") is None else _num(r.summary["failure_spread"])  # noqa: E731
    parts = [
        compare(s, "failure spread gd < mala", t.values(s, "gd", spread), t.values(s, "mala", spread), ("gd", "mala"))
        for s in PAPER_SCENARIOS
    ]
    return _verdict(11, "The predicted failures are more diverse than GD's", quote, rule, parts, _all(parts))


CLAIMS: tuple[Callable, ...] = (
    _tail,
    _false_repair,
    _search_gd,
    _converge,
    _robust,
    _dr_mean,
    _grid_tradeoff,
    _push,
    None,
    _fewer,
    _diverse,
)


def check_claims(records: Sequence) -> list[Verdict]:
    """Every claim's verdict on these run records (judge one settings variant at a time: :func:`claims_by_variant`)."""
    t = _Table(records)
    return [_hardware(records) if fn is None else fn(t) for fn in CLAIMS]


# -- settings variants ----------------------------------------------------------------------------
def settings_variant(record) -> str:
    """Which repair settings a run used, as a label (:func:`mjx_robust.config.settings_variant` of its config)."""
    return config.settings_variant(_config(record))


def claims_by_variant(records: Sequence) -> dict[str, list[Verdict]]:
    """The claims judged separately on each settings variant's records (paper settings first)."""
    groups: dict[str, list] = {}
    for r in records:
        groups.setdefault(settings_variant(r), []).append(r)
    order = sorted(groups, key=lambda k: (k != "paper settings", k.startswith("settings not recorded"), k))
    return {k: check_claims(groups[k]) for k in order}


# -- markdown ----------------------------------------------------------------------------------------
def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_claims(verdicts: Sequence[Verdict], heading_level: int = 3) -> str:
    """The claims table (verdict, seeds and runs behind it, parts by verdict), then each claim's quote,
    rule and parts."""
    lines = [
        f"Tests: one-sided, level {ALPHA:g}; a comparison needs {MIN_SEEDS} runs on each side. Parts: reproduced / refuted / "
        "inconclusive / untested.",
        "",
        "| # | claim | verdict | seeds | runs | parts (rep / ref / inc / unt) |",
        "|---|---|---|---|---|---|",
    ]
    for v in verdicts:
        counts = " / ".join(str(sum(p.verdict == k for p in v.parts)) for k in VERDICTS)
        lines.append(f"| {v.number} | {_cell(v.claim)} | **{v.verdict}** | {v.seeds} | {v.runs} | {counts} |")
    lines.append("")
    h = "#" * heading_level
    for v in verdicts:
        lines += [f"{h} Claim {v.number}: {v.claim} — **{v.verdict}**", "", f"> {v.quote}", "", f"Rule: {v.rule}.", ""]
        if v.info:
            lines += [f"Shown, not judged: {v.info}.", ""]
        tested = [p for p in v.parts if p.verdict != "untested"]
        if tested:
            lines += ["| where | condition | verdict | seeds | runs | numbers: mean [min, max] (runs), p |", "|---|---|---|---|---|---|"]
            lines += [f"| {p.where} | {_cell(p.condition)} | {p.verdict} | {p.seeds} | {p.runs} | {_cell(p.numbers)} |" for p in tested]
            lines.append("")
        missing = [p for p in v.parts if p.verdict == "untested"]
        if missing:
            lines += ["Untested: " + "; ".join(f"{p.where} ({p.condition})" for p in missing) + ".", ""]
    return "\n".join(lines) + "\n"
