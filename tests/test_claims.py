"""The claims table reads the numbers it says it reads, and its verdicts follow its rules."""

from pathlib import Path

import numpy as np

from mjx_robust.claims import check_claims, markdown_claims, rounds_to_reach
from mjx_robust.experiments import RunRecord


def record(scenario, method, seed, *, p_worse=0.1, failure_rate=0.1, mean=1.0, q50=1.0, pred_rate=0.0, curve=(3.0, 2.0, 1.0), wall=1.0):
    history = {
        "test_cost_mean": np.asarray(curve, dtype=float),
        "predicted_failure_rate": np.full(len(curve), pred_rate),
        "wall_time": np.full(len(curve), wall),
    }
    stress = {"p_worse_than_predicted": p_worse, "failure_rate": failure_rate, "observed": {"mean": mean, "q50": q50}}
    summary = {"config": {"rounds": len(curve)}, "device": {"kind": "cpu", "host": "test"}, "final": {}, "predicted_failure_costs": {}}
    return RunRecord(Path(f"/x/{scenario}/{method}-s{seed}"), scenario, method, seed, summary, history, stress, None, None)


def verdicts(records):
    return {v.number: v for v in check_claims(records)}


def test_tail_claim_follows_p_worse_than_predicted():
    good = {"mala": 0.01, "rmh": 0.02, "gd": 0.2, "dr": 0.5}
    recs = [record("search-6v10", m, s, p_worse=p) for m, p in good.items() for s in range(2)]
    assert verdicts(recs)[1].verdict == "reproduced"
    recs += [record("grid-14", m, 0, p_worse=p) for m, p in {"mala": 0.3, "rmh": 0.02, "gd": 0.2, "dr": 0.5}.items()]
    v = verdicts(recs)[1]
    assert v.verdict == "partly" and "grid-14" in v.evidence and "(not)" in v.evidence
    bad = [record("search-6v10", m, 0, p_worse=p) for m, p in {"mala": 0.6, "rmh": 0.7, "gd": 0.1, "dr": 0.2}.items()]
    assert verdicts(bad)[1].verdict == "refuted"


def test_claims_without_their_runs_say_no_data():
    v = verdicts([record("toy-gaussian", "mala", 0)])
    assert all(x.verdict == "no data" for x in v.values())


def test_false_repair_and_convergence_claims():
    recs = []
    for m in ("gd", "dr"):
        recs.append(record("grid-14", m, 0, pred_rate=0.0, failure_rate=0.05))
    assert verdicts(recs)[2].verdict == "reproduced"
    recs[0] = record("grid-14", "gd", 0, pred_rate=0.4, failure_rate=0.05)
    assert verdicts(recs)[2].verdict == "partly"
    # MALA reaches RMH's final cost in 2 rounds, RMH needs 4; each MALA round costs 2.5x
    fast = [
        record("formation-5", "mala", 0, curve=(5, 1.5, 1.0, 1.0), wall=2.5),
        record("formation-5", "rmh", 0, curve=(5, 4, 3, 1.5), wall=1.0),
    ]
    v = verdicts(fast)
    assert v[4].verdict == "reproduced" and "rounds MALA 2 vs RMH 4" in v[4].evidence and "2.5" in v[4].evidence
    assert v[10].verdict in ("partly", "reproduced") and "rounds RMH/MALA 2" in v[10].evidence
    assert rounds_to_reach(np.array([3.0, 2.0, 1.0]), 2.0) == 2 and rounds_to_reach(np.array([3.0]), 1.0) is None
    assert "| 4 |" in markdown_claims(check_claims(fast))
