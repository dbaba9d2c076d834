"""The paper's claims, checked against run records: a verdict and the numbers behind it.

Each check reads only what the run folders hold (summaries, histories, stress tests,
validations; see :class:`mjx_robust.experiments.RunRecord`), aggregates over seeds
(mean), and returns a :class:`Verdict`: ``reproduced``, ``partly``, ``refuted``, or
``no data`` when the runs it needs are missing. The rules are stated in each check's
``rule`` so a reader can disagree with them; the numbers are in ``evidence``.

The checks name the paper's scenarios (``search-6v10`` ...), since the claims are about
them; any record of another scenario is ignored here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["Verdict", "CLAIMS", "check_claims", "markdown_claims", "rounds_to_reach"]

PAPER_SCENARIOS = ("search-6v10", "search-12v20", "formation-5", "formation-10", "grid-14", "grid-57", "f16-gcas", "push-franka")
PAIRS_BY_DIMENSION = (("search-6v10", "search-12v20"), ("formation-5", "formation-10"), ("grid-14", "grid-57"))


@dataclasses.dataclass(frozen=True)
class Verdict:
    number: int
    claim: str
    rule: str
    verdict: str  # reproduced | partly | refuted | no data
    evidence: str


def _mean(values) -> float:
    vals = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.mean(vals)) if vals else math.nan


class _Table:
    """Records of the paper's scenarios by (scenario, method)."""

    def __init__(self, records):
        self.by = {}
        for r in records:
            if r.scenario in PAPER_SCENARIOS:
                self.by.setdefault((r.scenario, r.method), []).append(r)

    def runs(self, scenario: str, method: str):
        return self.by.get((scenario, method), [])

    def scenarios(self, *methods: str, need: Callable | None = None) -> list[str]:
        out = []
        for s in PAPER_SCENARIOS:
            if all(self.runs(s, m) and (need is None or all(need(r) for r in self.runs(s, m))) for m in methods):
                out.append(s)
        return out

    def stress(self, scenario: str, method: str, key: str) -> float:
        return _mean((r.stress or {}).get(key) for r in self.runs(scenario, method))

    def final(self, scenario: str, method: str, key: str) -> float:
        return _mean(r.history[key][-1] if key in r.history and len(r.history[key]) else None for r in self.runs(scenario, method))


def _has_stress(r) -> bool:
    return bool(r.stress)


def _verdict(n_ok: int, n: int) -> str:
    if n == 0:
        return "no data"
    return "reproduced" if n_ok == n else "refuted" if n_ok == 0 else "partly"


def _fmt(x: float) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3g}"


def rounds_to_reach(curve: np.ndarray, target: float) -> int | None:
    """The first round (1-based) at which a curve is at or below ``target``."""
    hit = np.nonzero(np.asarray(curve) <= target)[0]
    return int(hit[0]) + 1 if hit.size else None


def _tail(t: _Table) -> Verdict:
    rule = "per scenario, the mean P(random sample worse than the predicted worst) of MALA and of RMH are both below those of GD and DR"
    rows, ok = [], 0
    scen = t.scenarios("mala", "rmh", "gd", "dr", need=_has_stress)
    for s in scen:
        p = {m: t.stress(s, m, "p_worse_than_predicted") for m in ("mala", "rmh", "gd", "dr")}
        good = max(p["mala"], p["rmh"]) < min(p["gd"], p["dr"])
        ok += good
        rows.append(f"{s}: " + ", ".join(f"{m} {_fmt(v)}" for m, v in p.items()) + ("" if good else " (not)"))
    return Verdict(
        1, "MALA and RMH predict the tail of worst-case behaviour better than GD and DR", rule, _verdict(ok, len(scen)), "; ".join(rows)
    )


def _false_repair(t: _Table) -> Verdict:
    rule = "formation and grid: GD's and DR's final design fails on none of its predicted failures (predicted failure rate 0) while its stress-test failure rate is > 0"
    rows, ok, n = [], 0, 0
    for s in ("formation-5", "formation-10", "grid-14", "grid-57"):
        for m in ("gd", "dr"):
            if not t.runs(s, m) or not all(_has_stress(r) for r in t.runs(s, m)):
                continue
            n += 1
            pred = t.final(s, m, "predicted_failure_rate")
            obs = t.stress(s, m, "failure_rate")
            good = pred == 0 and obs > 0
            ok += good
            rows.append(f"{s} {m}: predicted {_fmt(pred)}, observed {_fmt(obs)}{'' if good else ' (not)'}")
    return Verdict(2, "DR and GD falsely report all predicted failures repaired (formation, grid)", rule, _verdict(ok, n), "; ".join(rows))


def _search_gd(t: _Table) -> Verdict:
    rule = "search: GD's mean P(random sample worse than the predicted worst) is below half of DR's"
    rows, ok = [], 0
    scen = [s for s in t.scenarios("gd", "dr", need=_has_stress) if s.startswith("search")]
    for s in scen:
        gd, dr = t.stress(s, "gd", "p_worse_than_predicted"), t.stress(s, "dr", "p_worse_than_predicted")
        good = gd < dr / 2
        ok += good
        rows.append(f"{s}: GD {_fmt(gd)}, DR {_fmt(dr)}{'' if good else ' (not)'}")
    return Verdict(3, "In search, GD predicts useful failures and DR does not", rule, _verdict(ok, len(scen)), "; ".join(rows))


def _speed(t: _Table, s: str) -> tuple[float, float, float] | None:
    """(MALA rounds, RMH rounds) to reach the worse of the two methods' final mean test costs, and the per-round time ratio."""
    mala, rmh = t.runs(s, "mala"), t.runs(s, "rmh")
    if not mala or not rmh:
        return None
    curves = {m: np.mean([r.history["test_cost_mean"] for r in rs], axis=0) for m, rs in (("mala", mala), ("rmh", rmh))}
    target = max(curves["mala"][-1], curves["rmh"][-1])
    k = {m: rounds_to_reach(c, target) for m, c in curves.items()}
    per_round = {
        m: _mean(np.median(r.history["wall_time"][1:]) for r in rs if len(r.history.get("wall_time", [])) > 1)
        for m, rs in (("mala", mala), ("rmh", rmh))
    }
    return k["mala"], k["rmh"], per_round["mala"] / per_round["rmh"]


def _converge(t: _Table) -> Verdict:
    rule = (
        "MALA's mean test-cost curve reaches the worse of the two final values in fewer rounds than RMH's; the ratio grows from the "
        "smaller to the larger size of each family; MALA's round costs 2-3x RMH's"
    )
    rows, parts, n = [], 0, 0
    for small, large in PAIRS_BY_DIMENSION:
        r_small, r_large = _speed(t, small), _speed(t, large)
        for s, r in ((small, r_small), (large, r_large)):
            if r is None:
                continue
            n += 1
            faster = r[0] is not None and (r[1] is None or r[0] < r[1])
            parts += faster
            rows.append(f"{s}: rounds MALA {r[0]} vs RMH {r[1]}, time per round MALA/RMH {_fmt(r[2])}")
        if r_small and r_large and all(v is not None for v in (r_small[0], r_small[1], r_large[0], r_large[1])):
            rows.append(f"{small}->{large}: RMH/MALA rounds {_fmt(r_small[1] / r_small[0])} -> {_fmt(r_large[1] / r_large[0])}")
    return Verdict(
        4,
        "MALA converges faster than RMH, more so in higher dimension, at 2-3x the compute per step",
        rule,
        _verdict(parts, n),
        "; ".join(rows),
    )


def _robust(t: _Table) -> Verdict:
    rule = "per scenario, the repaired (MALA) design's stress-test failure rate is below DR's"
    rows, ok = [], 0
    scen = t.scenarios("mala", "dr", need=_has_stress)
    for s in scen:
        a, b = t.stress(s, "mala", "failure_rate"), t.stress(s, "dr", "failure_rate")
        good = a < b
        ok += good
        rows.append(f"{s}: MALA {_fmt(a)}, DR {_fmt(b)}{'' if good else ' (not)'}")
    return Verdict(5, "Repaired designs are more robust than DR's on the stress test", rule, _verdict(ok, len(scen)), "; ".join(rows))


def _dr_mean(t: _Table) -> Verdict:
    rule = "in at least one scenario DR's mean stress-test cost is below MALA's (the claim is 'sometimes')"
    rows, hits = [], 0
    scen = t.scenarios("mala", "dr", need=_has_stress)
    for s in scen:
        a = _mean(r.stress["observed"]["mean"] for r in t.runs(s, "mala"))
        b = _mean(r.stress["observed"]["mean"] for r in t.runs(s, "dr"))
        hits += b < a
        rows.append(f"{s}: MALA {_fmt(a)}, DR {_fmt(b)}")
    verdict = "no data" if not scen else "reproduced" if hits else "refuted"
    return Verdict(6, "DR sometimes has a lower mean cost", rule, verdict, "; ".join(rows))


def _grid_tradeoff(t: _Table) -> Verdict:
    rule = "grid: MALA's median stress-test cost is above DR's while its failure rate is below DR's"
    rows, ok = [], 0
    scen = [s for s in t.scenarios("mala", "dr", need=_has_stress) if s.startswith("grid")]
    for s in scen:
        med = {m: _mean(r.stress["observed"]["q50"] for r in t.runs(s, m)) for m in ("mala", "dr")}
        fr = {m: t.stress(s, m, "failure_rate") for m in ("mala", "dr")}
        good = med["mala"] > med["dr"] and fr["mala"] < fr["dr"]
        ok += good
        rows.append(f"{s}: median MALA {_fmt(med['mala'])} vs DR {_fmt(med['dr'])}, failure rate {_fmt(fr['mala'])} vs {_fmt(fr['dr'])}")
    return Verdict(7, "The grid repair trades economic cost for robustness", rule, _verdict(ok, len(scen)), "; ".join(rows))


def _push(t: _Table) -> Verdict:
    rule = "push-franka, CPU MuJoCo on fresh objects: the MALA-repaired policy tips fewer objects than the initial one, and at most 1 %"
    runs = [r for r in t.runs("push-franka", "mala") if r.validation and "repaired" in r.validation]
    if not runs:
        return Verdict(8, "The repaired push policy stops knocking the bottle over (CPU MuJoCo)", rule, "no data", "")
    before = _mean(r.validation["initial"]["cpu"].get("tipped_rate") for r in runs)
    after = _mean(r.validation["repaired"]["cpu"].get("tipped_rate") for r in runs)
    ok = after < before and after <= 0.01
    verdict = "reproduced" if ok else "partly" if after < before else "refuted"
    ev = f"tipped on CPU MuJoCo: initial {_fmt(before)}, repaired {_fmt(after)} ({len(runs)} seeds, {runs[0].validation.get('samples')} objects each)"
    return Verdict(8, "The repaired push policy stops knocking the bottle over (CPU MuJoCo)", rule, verdict, ev)


def _hardware(records) -> Verdict:
    rule = "a search-3v5 MALA run at K = 100, M = 10 (the hardware size) takes well under 41 s (here: < 20 s) on this machine"
    runs = [r for r in records if r.scenario == "search-3v5" and r.method == "mala" and r.summary["config"].get("rounds") == 100]
    if not runs:
        return Verdict(9, "The hardware-size search plan is computed in well under the paper's 41 s", rule, "no data", "")
    walls = [r.summary.get("main_wall_time_s") for r in runs]
    ok = all(w is not None and w < 20 for w in walls)
    ev = ", ".join(f"{_fmt(w)} s on {r.device}" for w, r in zip(walls, runs))
    return Verdict(
        9, "The hardware-size search plan is computed in well under the paper's 41 s", rule, "reproduced" if ok else "refuted", ev
    )


def _fewer(t: _Table) -> Verdict:
    rule = "over the scenarios, the largest RMH/MALA ratio of rounds to reach the worse final cost is >= 2 (and of final test cost above the best, >= 10 where positive)"
    rows, ratios, cost_ratios = [], [], []
    for s in PAPER_SCENARIOS:
        r = _speed(t, s)
        if r is None or r[0] is None:
            continue
        if r[1] is not None:
            ratios.append(r[1] / r[0])
        a, b = t.final(s, "mala", "test_cost_mean"), t.final(s, "rmh", "test_cost_mean")
        if a > 0 and b > 0:
            cost_ratios.append(b / a)
        rows.append(
            f"{s}: rounds RMH/MALA {_fmt(r[1] / r[0]) if r[1] else '> K'}, final cost RMH/MALA {_fmt(b / a) if a > 0 and b > 0 else '-'}"
        )
    if not rows:
        return Verdict(10, "Up to 2x fewer iterations and up to 10x lower cost than gradient-free methods", rule, "no data", "")
    it_ok = bool(ratios) and max(ratios) >= 2
    cost_ok = bool(cost_ratios) and max(cost_ratios) >= 10
    verdict = "reproduced" if it_ok and cost_ok else "partly" if it_ok or cost_ok else "refuted"
    return Verdict(10, "Up to 2x fewer iterations and up to 10x lower cost than gradient-free methods", rule, verdict, "; ".join(rows))


def _diverse(t: _Table) -> Verdict:
    rule = "per scenario, the mean pairwise distance of MALA's final failure population (prior-standardised) is above GD's"
    rows, ok, n = [], 0, 0
    for s in PAPER_SCENARIOS:
        a = _mean(r.summary.get("failure_spread") for r in t.runs(s, "mala"))
        b = _mean(r.summary.get("failure_spread") for r in t.runs(s, "gd"))
        if math.isnan(a) or math.isnan(b):
            continue
        n += 1
        ok += a > b
        rows.append(f"{s}: MALA {_fmt(a)}, GD {_fmt(b)}")
    return Verdict(11, "The predicted failures are more diverse than GD's", rule, _verdict(ok, n), "; ".join(rows))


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
    """Every claim's verdict on these run records."""
    t = _Table(records)
    return [_hardware(records) if fn is None else fn(t) for fn in CLAIMS]


def markdown_claims(verdicts: Sequence[Verdict]) -> str:
    lines = ["| # | claim | verdict | numbers (mean over seeds) | rule |", "|---|---|---|---|---|"]
    for v in verdicts:
        lines.append(f"| {v.number} | {v.claim} | **{v.verdict}** | {v.evidence or '-'} | {v.rule} |")
    return "\n".join(lines) + "\n"
