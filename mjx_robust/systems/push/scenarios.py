"""``push-franka``: a Franka-like arm pushes a bottle-like object out of the way (MJX, full contact).

The paper's pushing task (appendix "Pushing Problem Definition"), with the closed-form
quasi-static check replaced by a simulation of the whole arm and object in MuJoCo MJX. See
:mod:`mjx_robust.systems.push` for the scene, the controller, the cost and the gradients, and
``models/README.md`` for the models.

:class:`PushParams` is the scenario's configuration (nested: ``scene.*``, ``controller.*``,
``task.*``, ``policy.*``, ``objects.*``, ``cpu.*``; unique leaf names such as ``t_push`` work
alone); ``make_push(params)`` returns a :class:`PushSetup` (scene, episode, policy and prior)
and :func:`make_problem` the :class:`~mjx_robust.problem.Problem` whose cost runs one MJX
episode per ``(x, y)``. Importing this module does not import MuJoCo.
"""

from __future__ import annotations

from mjx_robust.config import SMOKE_RUN
from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.push.policy import n_parameters
from mjx_robust.systems.push.setup import FAILURE_LEVEL, PushParams, PushSetup, make_problem, make_push, push_params

__all__ = ["SCENARIOS", "PushParams", "PushSetup", "push_params", "make_push", "make_problem", "FAILURE_LEVEL"]

SCENARIOS = [
    ScenarioSpec(
        name="push-franka",
        description="Franka-like arm pushes a bottle (MJX contact scene): policy MLP (noisy h, r) -> push height, force",
        failure="J >= 1: the object tips or is not pushed clear",
        params=PushParams(),
        make_problem=make_problem,
        dims=lambda p: (n_parameters(p.policy), 7),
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
            # the validation set and the prior samples of the repair set are MJX episodes too
            "validation_samples": 128,
            "repair_prior_samples": 16,
            "stress_samples": 10_000,
            "stress_batch": 1_000,
        },
        record="mjx_robust.systems.push.record:record",
        validate="mjx_robust.systems.push.validate:validate",
        paper_departures={
            "objects.radius": (
                (0.1, 0.25),
                "U(0.1, 0.25) m gives squat drums that never tipped in the full-contact scene (0 of 3,000 CPU episodes); "
                "with U(0.05, 0.15) prior designs tip 6-11 % of the objects",
            ),
            "step_size_failure": (
                1e-2,
                "the objects' parameters are SI values with ranges of 0.1-0.9 (h: 0.1 m): at 1e-2 MALA accepts 0.4 % of "
                "prior-only moves, at 1e-4 76 %",
            ),
            "stress_samples": (
                100_000,
                "each sample is a full-contact MJX episode where the paper's check was closed-form; `--set "
                "stress_samples=100000` is the paper's size",
            ),
        },
        smoke={
            # MALA, the paper's method: on CPU the episode is one host call (scene.physics_call),
            # compiled once per process and shared with the contract test's cost-and-gradient
            # check (same episode, same chunk), so the smoke round compiles no MJX code of its
            # own (it was 748 s of XLA:CPU compilation with the episode inlined at 8 call sites)
            **SMOKE_RUN,
            "t_descend": 0.02,
            "t_push": 0.03,
            "t_coast": 0.0,
            "record_episodes": 1,
            "rounds": 2,
            "test_samples": 4,
            "validation_samples": 4,
            "before_rounds": 0,  # one engine compile less (minutes on 2 CPU cores); the CPU runs use it too
            "stress_samples": 8,
            "stress_batch": 8,
        },
    )
]
