"""``toy-gaussian``: closed-form Gaussian posteriors (see :mod:`mjx_robust.systems.toy.model`)."""

from __future__ import annotations

from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.toy.model import ToyParams, make_problem

__all__ = ["SCENARIOS"]


SCENARIOS = [
    ScenarioSpec(
        name="toy-gaussian",
        description="closed-form Gaussian posteriors: y ~ N(0, I), J = a |y - x|^2 (tests, examples)",
        failure="J >= 2",
        params=ToyParams(),
        make_problem=make_problem,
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
        record="mjx_robust.systems.toy.record:record",
        # smoke: the quench round makes it the run tests/test_compiles.py counts compiles of (the
        # compilation cache then serves that test the round this run compiled)
        smoke={
            "rounds": 3,
            "quench_rounds": 1,
            "substeps": 3,
            "n_designs": 4,
            "n_failures": 4,
            "test_samples": 16,
            "validation_samples": 16,
            "repair_prior_samples": 2,
        },
    )
]
