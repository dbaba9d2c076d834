"""``toy-gaussian``: closed-form Gaussian posteriors (see :mod:`mjx_robust.systems.toy.model`)."""

from __future__ import annotations

from mjx_robust.scenarios import ScenarioSpec, listed
from mjx_robust.systems.toy.model import ToyParams

__all__ = ["SCENARIOS"]


def _make_problem(params):
    from mjx_robust.systems.toy.model import make_problem

    return make_problem(params)


def _record(scenario, artifacts):
    from mjx_robust.systems.toy.record import record

    record(scenario, artifacts)


SCENARIOS = [
    ScenarioSpec(
        name="toy-gaussian",
        **listed("toy-gaussian"),
        params=ToyParams(),
        make_problem=_make_problem,
        dims=lambda p: (p.dim, p.dim),
        run={
            "rounds": 20,
            "substeps": 10,
            "n_designs": 10,
            "n_failures": 10,
            "step_size_design": 0.05,
            "step_size_failure": 0.05,
            "quench_rounds": 0,
        },
        record=_record,
        smoke={
            "rounds": 3,
            "substeps": 3,
            "n_designs": 4,
            "n_failures": 4,
            "test_samples": 16,
            "validation_samples": 16,
            "repair_prior_samples": 2,
        },
    )
]
