"""Scenario registry: ``load(name, **overrides)`` builds a ready-to-run scenario.

A scenario is a :class:`Problem` plus the paper's run configuration for it, its
own parameters (sizes, horizons, physical constants) and, optionally, a recorder
that draws its failure modes in rerun. Scenario modules live in this package and
each exposes ``SCENARIOS``: a list of :class:`ScenarioSpec`. They are found by
scanning the package, so adding a scenario means adding a module, nothing else.

Overrides may name any :class:`~mjx_robust.config.RunConfig` field or any of
the scenario's own parameters; anything else is a :class:`ConfigError`.
"""

from __future__ import annotations

import importlib
import pkgutil
from functools import lru_cache
from typing import Any

from mjx_robust.errors import ScenarioError
from mjx_robust.scenarios.base import Scenario, ScenarioSpec, split_overrides

__all__ = ["Scenario", "ScenarioSpec", "load", "names", "spec", "specs"]

_SKIP = {"base"}


@lru_cache(maxsize=1)
def _registry() -> dict[str, ScenarioSpec]:
    found: dict[str, ScenarioSpec] = {}
    for info in pkgutil.iter_modules(__path__):
        if info.name in _SKIP or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        for item in getattr(module, "SCENARIOS", ()):
            if item.name in found:
                raise ScenarioError(f"scenario {item.name!r} is defined twice")
            found[item.name] = item
    return dict(sorted(found.items()))


def specs() -> list[ScenarioSpec]:
    """Every registered scenario's spec, sorted by name."""
    return list(_registry().values())


def names() -> list[str]:
    return list(_registry())


def spec(name: str) -> ScenarioSpec:
    registry = _registry()
    if name not in registry:
        raise ScenarioError(f"unknown scenario {name!r}; known scenarios: {', '.join(registry)}")
    return registry[name]


def load(name: str, **overrides: Any) -> Scenario:
    """Build scenario ``name`` with ``overrides`` (run-config keys or scenario parameters)."""
    item = spec(name)
    run_overrides, params = split_overrides(item, overrides)
    return item.build(params, run_overrides)
