"""The claims' rules tell a matrix where a claim holds from one where any one of its conditions fails.

Every test builds run records in memory (no JAX): :func:`world` is a synthetic four-seed matrix of
the paper's eight scenarios (and the hardware-size search plan) in which every claim holds; each
test changes one condition of one claim and checks that its verdict turns, while too few seeds
or overlapping seeds give *inconclusive* and missing runs give *untested*.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mjx_robust.config import paper_settings
from mjx_robust.experiments import RunRecord, markdown_report
from mjx_robust.paper.claims import (
    ALPHA,
    PAPER_SCENARIOS,
    check_claims,
    claims_by_variant,
    markdown_claims,
    rank_sum_p,
    rounds_to_reach,
    settings_variant,
    sign_p,
    tail_error,
)
from mjx_robust.paper.report import claims_markdown

K = 20
METHODS = ("mala", "rmh", "gd", "dr")
SEEDS = (0, 1, 2, 3)
TOOLKIT = {"repair_objective": "robust", "select": "validation", "adapt_step_size": "design", "quench_monotone": True}


def curve(reach: int, start: float = 5.0, final: float = 1.0) -> np.ndarray:
    """A test-cost curve that reaches ``final`` at round ``reach`` (1-based) and stays there."""
    head = np.linspace(start, final, reach) if reach > 1 else np.array([final])
    return np.concatenate([head, np.full(K - len(head), final)])


def base(scenario: str, method: str) -> dict:
    """The numbers of a run where every claim holds."""
    ours = method in ("mala", "rmh")
    fam = scenario.split("-")[0]
    large = scenario in ("search-12v20", "formation-10", "grid-57", "push-franka")
    p = {
        "pred": 10.0 if ours else (6.0 if method == "gd" and fam == "search" else 2.0),  # predicted worst (q99.9 = 10)
        "q50": 0.0,
        "q99": 5.0 if method == "mala" else 8.0,
        "q999": 10.0,
        "min": 3.0 if method == "mala" else 1.0,
        "mean": {"mala": 1.0, "rmh": 1.5, "gd": 2.0, "dr": 3.0}[method],
        "failure_rate": 0.01 if method == "mala" else 0.05,
        "before_rate": None,
        "pred_rate": 0.5 if ours else 0.0,
        "reach": 5 if method == "mala" else (19 if large else 14),
        "start": 5.0,
        "final": 1.0,
        "wall": 2.5 if method == "mala" else 1.0,
        "spread": 2.0 if method == "mala" else 1.0,
        "rounds": K,
        "substeps": 10,
    }
    if fam == "search":  # DR's repaired design has the lower mean cost (the paper: "but not relative to DR")
        p["mean"] = {"mala": -4.0, "rmh": -3.5, "gd": -3.0, "dr": -5.0}[method]
    if scenario == "f16-gcas" and method == "rmh":  # RMH ends 20x above MALA: "up to 10x lower cost"
        p["final"], p["start"], p["reach"] = 20.0, 40.0, K
    return p


def record(scenario: str, method: str, seed: int, p: dict, config: dict | None = None) -> RunRecord:
    history = {
        "test_cost_mean": curve(p["reach"], p["start"], p["final"]),
        "predicted_failure_rate": np.full(K, p["pred_rate"]),
        "wall_time": np.concatenate([[30.0], np.full(K - 1, p["wall"])]),  # round 1: compilation
    }
    fr = p["failure_rate"]
    stress = {
        "samples": 100_000,
        "observed": {"mean": p["mean"], "min": p["min"], "q50": p["q50"], "q99": p["q99"], "q99.9": p["q999"], "max": 12.0},
        "predicted": {"count": 10, "min": 0.0, "mean": 1.0, "max": p["pred"]},
        "p_worse_than_predicted": 0.001,
        "failure_rate": fr,
        "failure_rate_ci95": [max(0.0, fr - 0.005) if fr > 0 else 0.0, fr + 0.005],
    }
    if p["before_rate"] is not None:
        stress["before_repair"] = {"failure_rate": p["before_rate"]}
    summary = {
        "config": {"rounds": p["rounds"], "substeps": p["substeps"], **(config if config is not None else TOOLKIT)},
        "device": {"kind": "cpu", "host": "test"},
        "final": {},
        "predicted_failure_costs": {},
        "failure_spread": p["spread"],
        "main_wall_time_s": 12.0,
    }
    validation = None
    if scenario == "push-franka":
        validation = {
            "initial": {"cpu": {"tipped_rate": p.get("tip_before", 0.1)}},
            "repaired": {"cpu": {"tipped_rate": p.get("tip_after", 0.01)}},
        }
    coverage = p.get("coverage")
    return RunRecord(
        folder=Path(f"/x/{scenario}/{method}-s{seed}"),
        scenario=scenario,
        method=method,
        seed=seed,
        summary=summary,
        history=history,
        stress=stress,
        validation=validation,
        estimate=None,
        coverage=coverage,
    )


def world(change=None, seeds=SEEDS, methods=METHODS, scenarios=PAPER_SCENARIOS, hardware=True, config=None) -> list[RunRecord]:
    """The matrix where every claim holds; ``change(scenario, method, seed, p)`` edits a run's numbers."""
    recs = []
    for s in scenarios:
        for m in methods:
            for k in seeds:
                p = base(s, m)
                if change:
                    change(s, m, k, p)
                recs.append(record(s, m, k, p, config))
    if hardware:
        for k in seeds:
            p = {**base("search-3v5", "mala"), "rounds": 100, "before_rate": 0.2, "failure_rate": 0.1}
            p["coverage"] = {"initial_uncovered": 0.4, "uncovered": 0.3}
            if change:
                change("search-3v5", "mala", k, p)
            recs.append(record("search-3v5", "mala", k, p, config))
    return recs


def verdicts(records) -> dict[int, str]:
    return {v.number: v.verdict for v in check_claims(records)}


def refuted(records, number: int) -> set[tuple[str, str]]:
    """(where, condition) of the refuted parts of a claim: which condition turned it."""
    v = {x.number: x for x in check_claims(records)}[number]
    return {(p.where, p.condition) for p in v.parts if p.verdict == "refuted"}


def when(scenario=None, method=None, **values):
    """A ``change`` that sets ``values`` on the runs of ``scenario`` (None: all) and ``method``."""

    def change(s, m, k, p):
        if (scenario is None or s == scenario or (isinstance(scenario, tuple) and s in scenario)) and (method is None or m == method):
            p.update({key: (v(k) if callable(v) else v) for key, v in values.items()})

    return change


# -- the statistics ------------------------------------------------------------------------------
def test_rank_sum_and_sign_test_p_values():
    assert rank_sum_p([1, 2, 3, 4], [5, 6, 7, 8]) == pytest.approx(1 / 70)
    assert rank_sum_p([1, 2, 3, 5], [4, 6, 7, 8]) == pytest.approx(2 / 70)  # one pair out of order
    assert rank_sum_p([5, 6, 7, 8], [1, 2, 3, 4]) == pytest.approx(1.0)
    assert rank_sum_p([1, 1], [1, 1]) == pytest.approx(1.0)  # all tied: no evidence either way
    assert rank_sum_p([1.0, 2.0], [math.inf, math.inf]) == pytest.approx(1 / 6)
    assert sign_p(4, 4) == pytest.approx(1 / 16) and sign_p(3, 3) == pytest.approx(1 / 8) and sign_p(0, 4) == 1.0
    assert 1 / 16 <= ALPHA < 1 / 8  # four agreeing seeds decide a per-run property, three do not
    big = rank_sum_p(list(range(12)), list(range(12, 24)))  # normal approximation (2.7e6 splits)
    assert 0 < big < 1e-3


def test_tail_error_punishes_infinite_and_overshooting_predictions():
    p = base("grid-14", "mala")
    assert tail_error(record("grid-14", "mala", 0, p)) == 0.0
    assert tail_error(record("grid-14", "mala", 0, {**p, "pred": 30.0})) == pytest.approx(2.0)  # 3x the quantile
    assert tail_error(record("grid-14", "mala", 0, {**p, "pred": math.inf})) == math.inf
    assert tail_error(record("grid-14", "mala", 0, {**p, "pred": 2.0})) == pytest.approx(0.8)
    old = record("grid-14", "mala", 0, p)
    del old.stress["observed"]["q99.9"]  # a folder from before the quantile: no metric
    assert tail_error(old) is None


# -- every claim holds in the world; each condition alone turns it ---------------------------------
def test_every_claim_holds_in_the_world():
    assert verdicts(world()) == {n: "reproduced" for n in range(1, 12)}


def test_claim1_infinite_or_overshooting_prediction_does_not_win():
    # a +inf predicted worst makes P(sample worse than predicted) 0 -- the old rule's best score
    inf = world(when("grid-14", "mala", pred=math.inf))
    assert verdicts(inf)[1] == "refuted"
    assert verdicts(world(when("grid-14", "rmh", pred=lambda k: 30.0 + k)))[1] == "refuted"  # 2-5x the observed tail
    assert verdicts(world(when("search-6v10", "dr", pred=10.0)))[1] == "inconclusive"  # DR as good as MALA, RMH: a tie
    dr_better = world(lambda s, m, k, p: p.update(pred={"dr": 10.0, "rmh": 7.0}.get(m, p["pred"])) if s == "search-6v10" else None)
    assert verdicts(dr_better)[1] == "refuted"
    # search-6v10 is judged on its own pairs even where GD's runs are missing
    v = {x.number: x for x in check_claims([r for r in world() if not (r.scenario == "search-6v10" and r.method == "gd")])}[1]
    assert v.verdict == "inconclusive" and any(p.where == "search-6v10" and p.verdict == "reproduced" for p in v.parts)


def test_claim2_each_condition():
    assert refuted(world(when("grid-57", "gd", pred_rate=0.3)), 2) == {("grid-57", "gd: predicted failure rate 0")}  # GD sees failures left
    assert refuted(world(when("formation-5", "dr", failure_rate=0.0)), 2) == {("formation-5", "dr: stress failure rate > 0")}  # no tail


def test_claim3_each_condition():
    assert verdicts(world(when("search-12v20", "gd", pred=1.0)))[3] == "refuted"  # GD's predictions no better than DR's
    recs = world(when("search-6v10", "dr", pred=15.0))  # DR overshoots: its predictions reach the tail
    assert refuted(recs, 3) == {("search-6v10", "dr: predicted worst < observed 99.9 %")} and verdicts(recs)[1] == "reproduced"


def test_claim4_each_condition():
    # (a) MALA needs more rounds than RMH (formation-5) while still faster in wall time
    assert refuted(world(when("formation-5", "mala", reach=16, wall=0.5)), 4) == {("formation-5", "rounds to reach 1: mala < rmh")}
    # (b) a MALA round costs 3.5x RMH's (formation-10), every other condition still holding
    assert refuted(world(when("formation-10", "mala", wall=3.5)), 4) == {("formation-10", "round time mala <= 3x rmh")}
    # (c) fewer rounds but not compensating: 9 rounds of 3x against 10 of 1x
    assert refuted(world(when("formation-5", "mala", reach=9, wall=3.0)), 4) == {("formation-5", "time to target mala < rmh (s)")}

    # (d) the advantage shrinks with dimension
    def shrink(s, m, k, p):
        if s.startswith("grid"):
            p.update({"reach": 19 if s == "grid-14" else 14} if m == "rmh" else {"wall": 1.5} if m == "mala" else {})

    assert refuted(world(shrink), 4) == {("grid", "RMH/MALA rounds grid-14 < grid-57")}

    # MALA 13x slower per round with a shrinking speed-up: the old rule passed it
    def slow_mala(s, m, k, p):
        if m == "mala":
            p["wall"] = 13.0
        elif m == "rmh" and s in ("search-12v20", "formation-10", "grid-57"):
            p["reach"] = 6

    slow = world(slow_mala)
    assert verdicts(slow)[4] == "refuted"


def test_claim5_per_environment():
    assert refuted(world(when("search-6v10", "mala", mean=-2.0)), 5) == {("search-6v10", "mean cost mala < gd")}  # worse than GD
    assert verdicts(world(when("search-12v20", "dr", mean=0.0)))[5] == "refuted"  # MALA beats DR in search
    assert verdicts(world(when("formation-10", "dr", mean=0.5)))[5] == "refuted"  # DR better in formation
    assert verdicts(world(when("grid-14", "mala", failure_rate=0.2)))[5] == "refuted"  # less robust in grid
    assert refuted(world(when("grid-57", "mala", q99=9.0)), 5) == {
        ("grid-57", "q99 mala < gd"),
        ("grid-57", "q99 mala < dr"),
    }  # heavier tail


def test_claim6_and_claim7():
    some = world(when(tuple(s for s in PAPER_SCENARIOS if s != "search-12v20"), "dr", mean=10.0))
    assert verdicts(some)[6] == "reproduced"  # 'sometimes': search-12v20 alone shows it
    never = world(when(None, "dr", mean=10.0))
    assert verdicts(never)[6] == "refuted"
    assert verdicts(world(when("grid-57", "gd", min=4.0)))[7] == "refuted"


def test_claim8_and_claim9():
    assert verdicts(world(when("push-franka", "mala", tip_after=0.2)))[8] == "refuted"
    assert refuted(world(when("search-3v5", "mala", failure_rate=0.3)), 9) == {("search-3v5", "escape rate repaired < initial")}
    assert verdicts(world(when("search-3v5", "mala", coverage={"initial_uncovered": 0.3, "uncovered": 0.4})))[9] == "refuted"
    no_area = world(when("search-3v5", "mala", coverage=None))
    assert verdicts(no_area)[9] == "inconclusive"  # the escape rate alone does not settle it
    v = {x.number: x for x in check_claims(world())}[9]
    assert "12 s" in v.info and "41 s" in v.info and "20 s" not in v.rule  # a timing shown, no invented threshold


def test_claim10_up_to_and_untested():
    no10 = world(when("f16-gcas", "rmh", final=5.0, start=10.0))  # the largest cost ratio is 5x
    assert verdicts(no10)[10] == "refuted"

    def fast_rmh(s, m, k, p):  # RMH needs fewer than twice MALA's rounds everywhere
        if m == "rmh":
            p.update(reach=1 if s == "f16-gcas" else 8, start=p["final"] if s == "f16-gcas" else p["start"])

    assert verdicts(world(fast_rmh))[10] == "refuted"
    no_rmh = world(methods=("mala", "gd", "dr"))
    assert verdicts(no_rmh)[10] == "untested" and verdicts(no_rmh)[4] == "untested"
    # RMH only where it loses: the other scenarios are untested, not evidence against "up to"
    part = [r for r in world() if (r.method != "rmh" or r.scenario == "formation-5") and r.scenario != "f16-gcas"]
    assert verdicts(part)[10] == "inconclusive"


def test_claim11():
    assert verdicts(world(when("formation-10", "gd", spread=3.0)))[11] == "refuted"


# -- too few seeds, overlapping seeds, missing runs ------------------------------------------------
def test_one_seed_is_never_enough():
    v = verdicts(world(seeds=(0,)))
    assert all(x in ("inconclusive", "untested") for x in v.values())


def test_overlapping_seeds_are_inconclusive():
    v = verdicts(world(when("formation-5", "gd", spread=lambda k: (0.5, 3.0, 1.0, 2.5)[k])))
    assert v[11] == "inconclusive"
    assert verdicts(world(when("grid-14", "dr", min=lambda k: (1.0, 4.0, 1.0, 4.0)[k])))[7] == "inconclusive"


def test_missing_runs_are_untested():
    v = verdicts([record("toy-gaussian", "mala", 0, base("toy-gaussian", "mala"))])
    assert all(x == "untested" for x in v.values())
    only_grid = world(scenarios=("grid-14",), hardware=False)
    assert verdicts(only_grid)[9] == "untested" and verdicts(only_grid)[3] == "untested"
    assert verdicts(only_grid)[7] == "inconclusive"  # grid-57 untested


def test_table_counts_seeds_and_runs():
    vs = check_claims(world())
    v11 = vs[10]
    assert v11.seeds == 4 and v11.runs == 8 * 2 * 4  # MALA and GD, 8 scenarios, 4 seeds
    text = markdown_claims(vs)
    assert "| 11 | The predicted failures are more diverse than GD's | **reproduced** | 4 | 64 |" in text
    assert "> Compared to optimization-based falsification techniques" in text
    assert rounds_to_reach(np.array([3.0, 2.0, 1.0]), 2.0) == 2 and rounds_to_reach(np.array([3.0]), 1.0) is None


def test_settings_variants_get_a_table_each():
    paper = world(config=paper_settings(), hardware=False)
    toolkit = world(when("formation-10", "gd", spread=3.0), hardware=False)
    assert settings_variant(paper[0]) == "paper settings"
    assert settings_variant(toolkit[0]).startswith("toolkit settings (repair_objective=robust")
    old = record("grid-14", "mala", 0, base("grid-14", "mala"))
    del old.summary["config"]
    assert settings_variant(old) == "settings not recorded"
    # a folder from before the repair options: its engine ran the paper's Algorithm 1
    older = record("grid-14", "mala", 0, base("grid-14", "mala"), config={"adapt_step_size": False})
    assert settings_variant(older) == "paper settings"
    newer = record("grid-14", "mala", 0, base("grid-14", "mala"), config={"select": "validation"})
    assert settings_variant(newer) == "toolkit settings (select=validation)"
    by = claims_by_variant(paper + toolkit)
    assert list(by)[0] == "paper settings"
    assert {v.number: v.verdict for v in by["paper settings"]}[11] == "reproduced"
    assert {v.number: v.verdict for v in by[settings_variant(toolkit[0])]}[11] == "refuted"
    text = markdown_report(paper + toolkit, sections=[claims_markdown(paper + toolkit)])
    assert "### Claims: paper settings" in text and "### Claims: toolkit settings" in text
    # the defaults that depart from the paper, from the specs and config.paper_settings()
    assert "## Where our defaults differ from the paper" in text
    assert "| search-6v10 | `width` | `6.4` | `3.2` |" in text and "| grid-57 | `step_size_design` | `1e-07` | `1e-06` |" in text
    assert "| push-franka | `objects.radius` | `(0.05, 0.15)` | `(0.1, 0.25)` |" in text
    assert "| `repair_objective` | `robust` (every scenario) | `paper` |" in text


def test_the_runs_section_counts_each_settings_variant_and_says_why_runs_are_missing():
    """Each variant is its own matrix: a paper-settings run does not stand in for the defaults' run of the
    same (scenario, method, seed), and a reason keyed to one variant is not given for the other."""
    paper = [record("grid-14", "mala", s, base("grid-14", "mala"), config=paper_settings()) for s in (0, 1)]
    toolkit = [record("grid-14", "mala", 0, base("grid-14", "mala"))]
    expected = [("grid-14", "mala", s) for s in (0, 1)]
    reasons = {"paper|grid-14": "paper reason", "toolkit|grid-14/mala-s1": "toolkit reason"}
    text = markdown_report(paper + toolkit, expected=expected, missing_reasons=reasons)
    runs = text.split("## Runs", 1)[1]
    assert "- paper settings: 2 of 2 expected runs are here." in runs
    assert f"- {settings_variant(toolkit[0])}: 1 of 2 expected runs are here." in runs
    assert "| grid-14/mala-s1 | toolkit reason |" in runs and "paper reason" not in runs
    assert "Missing, paper settings" not in runs
