"""Rerun drawing of the suite scenes: the builder's (:func:`mjx_robust.mjx.record.record_designs`)."""

from __future__ import annotations

from mjx_robust.mjx.record import record_designs
from mjx_robust.systems.suite.setup import system_of

__all__ = ["record"]


def record(scenario, artifacts) -> None:
    """The worst ``record_episodes`` predicted failures before and after repair, replayed on CPU MuJoCo."""
    record_designs(system_of(scenario.params), artifacts, int(scenario.params.record_episodes))
