"""``push-franka``: a Franka-like arm pushes a bottle-like object out of the way (MJX, full contact).

The paper's pushing task (appendix "Pushing Problem Definition"), with the closed-form
quasi-static check replaced by a simulation of the whole arm and object in MuJoCo MJX. See
:mod:`mjx_robust.push` for the scene, the controller, the cost and the gradients, and
``models/README.md`` for the models.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mjx_robust.scenarios.base import ScenarioSpec

__all__ = ["SCENARIOS"]


def _make_problem(params: Mapping[str, Any]):
    from mjx_robust.push.problem import make_problem

    return make_problem(params)


def _record(scenario, artifacts) -> None:
    from mjx_robust.push.record import record

    record(scenario, artifacts)


def _validate(scenario, artifacts, backend: str, samples: int, seed: int) -> dict:
    from mjx_robust.push.validate import validate

    return validate(scenario, artifacts, backend, samples, seed)


def _params() -> dict[str, Any]:
    from mjx_robust.push.problem import DEFAULT_PARAMS

    return dict(DEFAULT_PARAMS)


SCENARIOS = [
    ScenarioSpec(
        name="push-franka",
        description="Franka-like arm pushes a bottle (MJX contact scene): policy MLP (noisy h, r) -> push height, force; fails if it tips or stays",
        params=_params(),
        run={
            "rounds": 10,
            "substeps": 10,
            "n_designs": 10,
            "n_failures": 10,
            "step_size_design": 1e-2,
            # tau_y: the objects' parameters are in SI units with ranges of 0.1-0.9 (h: 0.1 m), so
            # the paper's 1e-2 (noise 0.14 per coordinate) leaves the prior box on most proposals:
            # MALA acceptance on the prior alone 0.4 % at 1e-2, 26 % at 1e-3, 76 % at 1e-4
            "step_size_failure": 1e-4,
            "quench_rounds": 0,
            "tempering": 10.0,
            "grad_clip": 10.0,
            "test_samples": 100,
            "stress_samples": 10_000,
            "stress_batch": 1_000,
        },
        make_problem=_make_problem,
        record=_record,
        validate=_validate,
        smoke={
            # DR compiles one design kernel and no failure kernels: the MALA smoke round (four
            # kernels around the MJX episode) took 748 s of XLA:CPU compilation on 2 cores.
            # MALA on push-franka is exercised by tests/test_push.py's gradients and by the runs.
            "method": "dr",
            "t_descend": 0.02,
            "t_push": 0.03,
            "t_coast": 0.0,
            "record_episodes": 1,
            "rounds": 2,
            "substeps": 2,
            "n_designs": 2,
            "n_failures": 2,
            "test_samples": 4,
            "before_rounds": 0,  # one engine compile less (minutes on 2 CPU cores); the CPU runs use it too
            "stress_samples": 8,
            "stress_batch": 8,
        },
    )
]
