"""What a scenario module provides, and the object ``load`` returns."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from mjx_robust.config import RunConfig, parse_value
from mjx_robust.errors import ConfigError
from mjx_robust.problem import Problem

__all__ = ["ScenarioSpec", "Scenario", "Artifacts", "split_overrides"]


@dataclasses.dataclass(frozen=True)
class Artifacts:
    """What a recorder draws: the design and failures before and after repair.

    ``*_failures`` have a leading axis (one entry per failure chain). ``before``
    is the initial design with failures predicted for it alone; ``after`` is the
    repaired design with the run's final failures. ``history`` is the per-round
    history (see :data:`mjx_robust.engine.HISTORY_KEYS`).
    """

    initial_design: Any
    initial_failures: Any
    design: Any
    failures: Any
    history: Mapping[str, Any]


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """A registered scenario.

    Attributes:
      name: registry name (``search-6v10``).
      description: one line for ``mjx-robust list``.
      params: the scenario's own parameters and their defaults (plain data; the
        type of each default is the type an override must have).
      run: the paper's :class:`RunConfig` values for this scenario.
      make_problem: ``params -> Problem``.
      record: optional ``(scenario, artifacts) -> None``, called with a rerun
        recording open; draws the failure modes. Without one, the cost curves are
        logged.
      smoke: overrides (scenario params and run keys) giving a tiny version of the
        scenario that compiles and runs in seconds on 2 CPU cores: the shared
        contract test and the CLI tests use it.
      validate: optional ``(scenario, artifacts, backend, samples, seed) -> dict``:
        replays the initial and repaired designs on another simulator back end
        (``mjx-robust validate``); the dict is written to ``validation.json``.
    """

    name: str
    description: str
    params: Mapping[str, Any]
    run: Mapping[str, Any]
    make_problem: Callable[[Mapping[str, Any]], Problem]
    record: Callable[[Scenario, Artifacts], None] | None = None
    validate: Callable[..., dict] | None = None
    smoke: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def build(self, params: Mapping[str, Any] | None = None, run_overrides: Mapping[str, Any] | None = None) -> Scenario:
        merged = dict(self.params)
        merged.update(params or {})
        config = RunConfig().replace(**dict(self.run)).replace(**dict(run_overrides or {}))
        problem = self.make_problem(merged)
        return Scenario(name=self.name, problem=problem, config=config, params=merged, spec=self)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A built scenario: the problem, its run configuration and parameters."""

    name: str
    problem: Problem
    config: RunConfig
    params: Mapping[str, Any]
    spec: ScenarioSpec

    def record(self, artifacts: Artifacts) -> None:
        """Draw the failure modes into the current rerun recording."""
        from mjx_robust import recording

        recording.log_history(artifacts.history)
        if self.spec.record is not None:
            self.spec.record(self, artifacts)


def split_overrides(spec: ScenarioSpec, overrides: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split ``overrides`` into run-config keys and scenario parameters (parsed by type)."""
    run_keys = set(RunConfig.field_names())
    run: dict[str, Any] = {}
    params: dict[str, Any] = {}
    for key, value in overrides.items():
        if key in run_keys:
            run[key] = value
        elif key in spec.params:
            default = spec.params[key]
            kind = type(default) if default is not None else str
            params[key] = parse_value(key, value, kind)
        else:
            known = sorted(run_keys | set(spec.params))
            raise ConfigError(f"unknown key {key!r} for scenario {spec.name}; known keys: {', '.join(known)}")
    return run, params
