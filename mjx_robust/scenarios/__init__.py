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

__all__ = ["Scenario", "ScenarioSpec", "load", "names", "spec", "specs", "broken_modules"]

_SKIP = {"base"}
_BROKEN: dict[str, str] = {}


@lru_cache(maxsize=1)
def _registry() -> dict[str, ScenarioSpec]:
    found: dict[str, ScenarioSpec] = {}
    for info in pkgutil.iter_modules(__path__):
        if info.name in _SKIP or info.name.startswith("_"):
            continue
        try:
            module = importlib.import_module(f"{__name__}.{info.name}")
        except Exception as exc:  # one broken module must not hide the others
            _BROKEN[info.name] = f"{type(exc).__name__}: {exc}"
            continue
        for item in getattr(module, "SCENARIOS", ()):
            if item.name in found:
                raise ScenarioError(f"scenario {item.name!r} is defined twice")
            found[item.name] = item
    return dict(sorted(found.items()))


def broken_modules() -> dict[str, str]:
    """Scenario modules that failed to import, with the error (the contract test requires none)."""
    _registry()
    return dict(_BROKEN)


def specs() -> list[ScenarioSpec]:
    """Every registered scenario's spec, sorted by name."""
    return list(_registry().values())


def names() -> list[str]:
    return list(_registry())


def spec(name: str) -> ScenarioSpec:
    registry = _registry()
    if name not in registry:
        extra = f" (modules that failed to import: {', '.join(f'{m}: {e}' for m, e in _BROKEN.items())})" if _BROKEN else ""
        raise ScenarioError(f"unknown scenario {name!r}; known scenarios: {', '.join(registry)}{extra}")
    return registry[name]


def load(name: str, **overrides: Any) -> Scenario:
    """Build scenario ``name`` with ``overrides`` (run-config keys or scenario parameters)."""
    item = spec(name)
    run_overrides, params = split_overrides(item, overrides)
    return item.build(params, run_overrides)
