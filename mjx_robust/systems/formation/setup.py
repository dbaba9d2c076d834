"""The formation family's set-up: the :class:`~mjx_robust.problem.Problem` of a parameter set
(:class:`~mjx_robust.systems.formation.model.FormationEnv`, the default configuration; the scenarios are in
:mod:`mjx_robust.systems.formation.scenarios`)."""

from __future__ import annotations

from mjx_robust.problem import Problem
from mjx_robust.systems.formation.model import FormationEnv

__all__ = ["FormationEnv", "make_problem"]


def make_problem(env: FormationEnv):
    return Problem(
        cost=env.cost,
        design_prior=env.design_prior(),
        failure_prior=env.failure_prior(),
        failure_level=float(env.failure_level),
        name=f"formation-{env.n}",
    )
