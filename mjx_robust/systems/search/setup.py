"""The search family's set-up: the :class:`~mjx_robust.problem.Problem` of a parameter set
(:class:`~mjx_robust.systems.search.model.SearchEnv`, the default configuration; the scenarios are in
:mod:`mjx_robust.systems.search.scenarios`)."""

from __future__ import annotations

from mjx_robust import priors
from mjx_robust.problem import Problem
from mjx_robust.systems.search.model import SearchEnv

__all__ = ["SearchEnv", "make_problem", "dims"]


def make_problem(env: SearchEnv):
    """The :class:`~mjx_robust.Problem` of a search game: uniform priors over the arena."""

    lo, hi = env.bounds()
    sharp = float(env.prior_sharpness)
    return Problem(
        cost=env.cost_and_outputs,
        has_aux=True,
        failure_fn=env.failure_margin,
        surrogate_fn=env.soft_failure_margin,
        design_prior=priors.SmoothUniform(lo, hi, shape=(env.n_seek, env.n_control, 2), sharpness=sharp),
        failure_prior=priors.SmoothUniform(lo, hi, shape=(env.n_hide, env.n_control, 2), sharpness=sharp),
        failure_level=float(env.failure_level),
        name=f"search-{env.n_seek}v{env.n_hide}",
    )


def dims(env: SearchEnv) -> tuple[int, int]:
    return env.n_seek * env.n_control * 2, env.n_hide * env.n_control * 2
