"""``cartpole-lqr``, ``walker-stand``, ``finger-turn`` and ``push-box``: scenes on the MJX builder.

See :mod:`mjx_robust.systems.suite.scenes` and :mod:`mjx_robust.systems.suite.contact` for the scenes, controllers, priors and failures; the
problems are built by :func:`mjx_robust.mjx.build` and validated on CPU MuJoCo by
:func:`mjx_robust.mjx.validate_designs`. Importing this module does not import MuJoCo.
"""

from __future__ import annotations

from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.suite.setup import CartpoleParams, FingerParams, PushBoxParams, WalkerParams, make_problem, system_of

__all__ = ["SCENARIOS", "CartpoleParams", "WalkerParams", "FingerParams", "PushBoxParams", "system_of"]


_RUN = {
    # gains in their own units: the paper's tau_x = 1e-2 moves a multiplier in [0, 2] by 0.14 per step
    "rounds": 10,
    "substeps": 5,
    "n_designs": 8,
    "n_failures": 8,
    "step_size_design": 1e-3,
    "step_size_failure": 1e-3,
    "quench_rounds": 0,
    "tempering": 10.0,
    "grad_clip": 10.0,
    "test_samples": 64,
    "stress_samples": 1000,
    "stress_batch": 256,
}
_SMOKE = {
    "rounds": 1,
    "substeps": 1,
    "n_designs": 2,
    "n_failures": 2,
    "test_samples": 4,
    "before_rounds": 0,
    "stress_samples": 8,
    "stress_batch": 8,
    "record_episodes": 1,
    "physics_chunk": 4,
}


def _spec(*, run=None, **fields) -> ScenarioSpec:
    """A suite scene's spec: built by :func:`make_problem`, drawn and validated by the suite's own
    recorder and validator, at the suite's run settings (``run`` adds to them)."""
    return ScenarioSpec(
        make_problem=make_problem,
        run={**_RUN, **(run or {})},
        record="mjx_robust.systems.suite.record:record",
        validate="mjx_robust.systems.suite.validate:validate",
        **fields,
    )


SCENARIOS = [
    _spec(
        name="cartpole-lqr",
        description="dm-control's cart-pole (MJX builder): LQR gain multipliers vs masses, damping, motor, initial state, a push",
        failure="J >= 1: the pole leans past 0.5 rad or the cart leaves +-1.6 m",
        params=CartpoleParams(),
        dims=lambda p: (4, 7),
        smoke={**_SMOKE, "duration": 0.2, "integrator": "euler"},
    ),
    _spec(
        name="walker-stand",
        description="dm-control's planar walker stands (MJX builder): PD + ankle balance gains vs torso mass, foot friction, motors, a push",
        failure="J >= 1: the torso pitches past 0.5 rad or drops 0.25 m",
        params=WalkerParams(),
        dims=lambda p: (4, 10),
        run={"step_size_design": 1e-3, "step_size_failure": 1e-3},
        smoke={**_SMOKE, "duration": 0.05},
    ),
    _spec(
        name="finger-turn",
        description="dm-control's finger flicks its spinner to 1 rad (MJX builder, contacts): periodic PD motion vs damping, friction, mass, motors",
        failure="J >= 1: the spinner never reaches 1 rad within 2 s",
        params=FingerParams(),
        dims=lambda p: (5, 7),
        smoke={**_SMOKE, "duration": 0.05},
    ),
    _spec(
        name="push-box",
        description="a paddle pushes a free box along a line (MJX builder, contacts): push gains vs box mass, frictions, offset, a shove",
        failure="J >= 1: the box ends short of x = 0.38 m or more than 6 cm off the line",
        params=PushBoxParams(),
        dims=lambda p: (4, 6),
        smoke={**_SMOKE, "duration": 0.025},
    ),
]
