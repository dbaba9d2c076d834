"""The scenario registry: ``load(name, **overrides)`` builds a ready-to-run scenario.

A scenario is a :class:`~mjx_robust.problem.Problem` plus the paper's run configuration
for it, its own parameters (one frozen dataclass per system family, which *is* the
default configuration) and, optionally, a recorder that draws its failure modes in
rerun and a validator on a second simulator back end.

The registry is explicit and lazy: each built-in name maps to the module that defines
it (``mjx_robust.systems.<family>.scenarios``), imported the first time the scenario
is asked for. A module that fails to import is an error that names it. Users add
their own scenarios with :func:`register` (from any package or file); the command
line imports such modules with ``--import MODULE`` (or ``MJX_ROBUST_IMPORT``), and
installed packages can declare them under the entry-point group
``mjx_robust.scenarios``. Listing the scenarios (:func:`listings`, ``mjx-robust list``)
reads :data:`BUILTIN` and imports no scenario module, JAX or MuJoCo.

Overrides may name any :class:`~mjx_robust.config.RunConfig` field or any of the
scenario's parameters (a field name, a dotted path into a nested parameter, or a leaf
name that is unique in the tree); anything else is a :class:`ConfigError`.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

from mjx_robust.config import RunConfig, as_dict, fields_of, override
from mjx_robust.errors import ConfigError, ScenarioError

__all__ = [
    "Artifacts",
    "ScenarioSpec",
    "Scenario",
    "register",
    "load",
    "spec",
    "specs",
    "names",
    "split_overrides",
    "import_plugins",
    "BUILTIN",
    "Listing",
    "listed",
    "listings",
]


class Listing(NamedTuple):
    """What ``mjx-robust list`` shows of a built-in scenario, known without importing its module."""

    module: str  # the module whose ``SCENARIOS`` defines it
    description: str
    failure: str  # what counts as a failure, in words
    dims: tuple[int, int]  # (dim x, dim y) at the defaults (the contract test checks them)


_SEARCH = "mjx_robust.systems.search.scenarios"
_SEARCH_FAILURE = "some hider escapes: its closest approach to every seeker exceeds the sensing range r"
_FORMATION = "mjx_robust.systems.formation.scenarios"
_FORMATION_FAILURE = "J >= 20: the comm graph's lambda_2 collapses or the goal is missed"
_GRID = "mjx_robust.systems.grid.scenarios"
_GRID_FAILURE = "limit violations of >= 0.01 p.u. in total, or a power flow that does not converge"

#: Built-in scenarios: name -> where they are defined and what ``list`` shows.
BUILTIN: dict[str, Listing] = {
    "toy-gaussian": Listing(
        "mjx_robust.systems.toy.scenarios",
        "closed-form Gaussian posteriors: y ~ N(0, I), J = a |y - x|^2 (tests, examples)",
        "J >= 2",
        (2, 2),
    ),
    "search-3v5": Listing(
        _SEARCH, "search-evasion at the hardware size: 3 seekers vs 5 hiders, 3.2 x 2.0 m, r = 0.25 m", _SEARCH_FAILURE, (30, 50)
    ),
    "search-6v10": Listing(_SEARCH, "search-evasion, 6 seekers vs 10 hiders, Bezier paths, 6.4 x 4.0 m, 100 s", _SEARCH_FAILURE, (60, 100)),
    "search-12v20": Listing(
        _SEARCH, "search-evasion, 12 seekers vs 20 hiders, Bezier paths, 12.8 x 4.0 m, 100 s", _SEARCH_FAILURE, (120, 200)
    ),
    "formation-5": Listing(
        _FORMATION, "5 drones fly to a goal in an MLP wind field, keeping lambda_2 of their comm graph up", _FORMATION_FAILURE, (30, 1228)
    ),
    "formation-10": Listing(
        _FORMATION, "10 drones fly to a goal in an MLP wind field, keeping lambda_2 of their comm graph up", _FORMATION_FAILURE, (100, 1263)
    ),
    "grid-14": Listing(
        _GRID, "AC dispatch on IEEE 14-bus under line failures (gen P/|V|, loads P/Q; one state per line)", _GRID_FAILURE, (32, 20)
    ),
    "grid-57": Listing(
        _GRID, "AC dispatch on IEEE 57-bus under line failures (gen P/|V|, loads P/Q; one state per line)", _GRID_FAILURE, (98, 80)
    ),
    "f16-gcas": Listing(
        "mjx_robust.systems.f16.scenarios",
        "F-16 ground collision avoidance: GCAS + gated neural residual vs initial (h, phi, theta, p, q)",
        "crash: the flight reaches the ground (every crash has J >= 20)",
        (1701, 5),
    ),
    "push-franka": Listing(
        "mjx_robust.systems.push.scenarios",
        "Franka-like arm pushes a bottle (MJX contact scene): policy MLP (noisy h, r) -> push height, force",
        "J >= 1: the object tips or is not pushed clear",
        (1218, 7),
    ),
    "cartpole-lqr": Listing(
        "mjx_robust.systems.suite.scenarios",
        "dm-control's cart-pole (MJX builder): LQR gain multipliers vs masses, damping, motor, initial state, a push",
        "J >= 1: the pole leans past 0.5 rad or the cart leaves +-1.6 m",
        (4, 7),
    ),
    "walker-stand": Listing(
        "mjx_robust.systems.suite.scenarios",
        "dm-control's planar walker stands (MJX builder): PD + ankle balance gains vs torso mass, foot friction, motors, a push",
        "J >= 1: the torso pitches past 0.5 rad or drops 0.25 m",
        (4, 10),
    ),
}


def listed(name: str) -> dict[str, str]:
    """``description`` and ``failure`` of a built-in scenario, for its module's :class:`ScenarioSpec`."""
    entry = BUILTIN[name]
    return {"description": entry.description, "failure": entry.failure}


ENTRY_POINT_GROUP = "mjx_robust.scenarios"


@dataclasses.dataclass(frozen=True)
class Artifacts:
    """What a recorder draws: the design and failures before and after repair.

    ``*_failures`` have a leading axis (one entry per failure chain). ``before``
    is the initial design with failures predicted for it alone; ``after`` is the
    repaired design with the run's final failures. ``history`` is the per-round
    history (see :data:`mjx_robust.engine.HISTORY_KEYS`).
    """

    initial_design: Any
    before_failures: Any
    design: Any
    failures: Any
    history: Mapping[str, Any]


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """A registered scenario: what it is, and how to build it.

    Attributes:
      name: registry name (``search-6v10``).
      description: one line for ``mjx-robust list``.
      failure: what counts as a failure, in words (``mjx-robust list``, the README).
      params: the scenario's parameters, a frozen dataclass (nested dataclasses and
        NamedTuples allowed) whose values are the defaults; overrides are applied
        through it and typed by its fields.
      make_problem: ``params -> Problem``.
      run: the paper's :class:`RunConfig` values for this scenario.
      dims: optional ``params -> (dim x, dim y)`` computed without building the
        problem, so that listing scenarios builds nothing.
      record: optional ``(scenario, artifacts) -> None``, called with a rerun
        recording open; draws the failure modes (the cost curves are always logged).
      validate: optional ``(scenario, artifacts, backend, samples, seed) -> dict``:
        replays the initial and repaired designs on another simulator back end.
      smoke: overrides (parameters and run keys) giving a tiny version that compiles
        and runs in seconds on 2 CPU cores (contract and CLI tests).
      signature: optional ``scenario -> ((x, y, outputs) -> label)``: a discrete label
        of a failure (a small jittable integer array, e.g. which hiders escape, which
        lines are out); each distinct label is a failure mode (:mod:`mjx_robust.modes`).
        Its docstring says what the label means (``estimate.json``).
    """

    name: str
    description: str
    failure: str
    params: Any
    make_problem: Callable[[Any], Any]
    run: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    dims: Callable[[Any], tuple[int, int]] | None = None
    record: Callable[[Scenario, Artifacts], None] | None = None
    validate: Callable[..., dict] | None = None
    smoke: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    signature: Callable[[Scenario], Callable] | None = None
    # where a default departs from the paper: {parameter or run key: (the paper's value, why ours differs)};
    # the report's "Where our defaults differ from the paper" lists them (the core's repair settings,
    # shared by every scenario, come from config.paper_settings() and are not repeated here)
    paper_departures: Mapping[str, tuple[Any, str]] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.name or any(c.isspace() for c in self.name):
            raise ScenarioError(f"scenario names are non-empty and have no spaces; got {self.name!r}")
        if not (dataclasses.is_dataclass(self.params) and not isinstance(self.params, type)):
            raise ScenarioError(
                f"scenario {self.name}: params must be a dataclass instance (the default config); got {type(self.params).__name__}"
            )
        if not callable(self.make_problem):
            raise ScenarioError(f"scenario {self.name}: make_problem must be callable")
        clash = {path.rsplit(".", 1)[-1] for path in fields_of(self.params)} & set(RunConfig.field_names())
        if clash:
            raise ScenarioError(f"scenario {self.name}: parameter names {sorted(clash)} clash with run-config keys")
        RunConfig().replace(**dict(self.run))  # the paper's settings must be valid run-config values

    def build(self, params: Any = None, run_overrides: Mapping[str, Any] | None = None) -> Scenario:
        params = self.params if params is None else params
        config = RunConfig().replace(**dict(self.run)).replace(**dict(run_overrides or {}))
        return Scenario(name=self.name, problem=self.make_problem(params), config=config, params=params, spec=self)

    def listing(self) -> dict[str, Any]:
        """What ``mjx-robust list`` shows: name, dims (``None`` if unknown without building), failure, description."""
        dx, dy = self.dims(self.params) if self.dims is not None else (None, None)
        return {"name": self.name, "dim_x": dx, "dim_y": dy, "failure": self.failure, "description": self.description}


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A built scenario: the problem, its run configuration and parameters."""

    name: str
    problem: Any
    config: RunConfig
    params: Any
    spec: ScenarioSpec

    def params_dict(self) -> dict[str, Any]:
        return as_dict(self.params)

    def record(self, artifacts: Artifacts) -> None:
        """Draw the failure modes into the current rerun recording."""
        from mjx_robust import recording

        recording.log_history(artifacts.history)
        if self.spec.record is not None:
            self.spec.record(self, artifacts)


_REGISTERED: dict[str, ScenarioSpec] = {}
_LOADED: dict[str, ScenarioSpec] = {}
_PLUGINS_DONE: set[str] = set()


def register(item: ScenarioSpec, *, replace: bool = False) -> ScenarioSpec:
    """Add a scenario to the registry (e.g. from your own package); returns it.

    A name that is already registered (or built in) is an error unless ``replace``.
    """
    if not isinstance(item, ScenarioSpec):
        raise ScenarioError(f"register() takes a ScenarioSpec; got {type(item).__name__}")
    if not replace and (item.name in _REGISTERED or item.name in BUILTIN):
        raise ScenarioError(f"scenario {item.name!r} is already registered; pass replace=True to replace it")
    _REGISTERED[item.name] = item
    _LOADED.pop(item.name, None)
    return item


def import_plugins(modules: list[str] | tuple[str, ...] = ()) -> list[str]:
    """Import modules that register scenarios: names or ``.py`` paths, from ``modules``,
    ``MJX_ROBUST_IMPORT`` (comma-separated) and the ``mjx_robust.scenarios`` entry points.

    Returns what was imported (for run folders, so that later commands import it again).
    """
    wanted = [m for m in modules if m]
    wanted += [m.strip() for m in os.environ.get("MJX_ROBUST_IMPORT", "").split(",") if m.strip()]
    done = []
    for target in wanted:
        if target in _PLUGINS_DONE:
            done.append(target)
            continue
        path = Path(target)
        try:
            if target.endswith(".py"):
                if not path.is_file():
                    raise ScenarioError(f"--import {target}: no such file")
                name = f"mjx_robust_plugin_{abs(hash(str(path.resolve())))}"
                module_spec = importlib.util.spec_from_file_location(name, path)
                module = importlib.util.module_from_spec(module_spec)
                sys.modules[name] = module
                module_spec.loader.exec_module(module)
            else:
                importlib.import_module(target)
        except ScenarioError:
            raise
        except Exception as exc:
            raise ScenarioError(f"importing scenario module {target!r} failed: {type(exc).__name__}: {exc}") from exc
        _PLUGINS_DONE.add(target)
        done.append(target)
    if "entry-points" not in _PLUGINS_DONE:
        _PLUGINS_DONE.add("entry-points")
        from importlib.metadata import entry_points

        for ep in entry_points(group=ENTRY_POINT_GROUP):
            try:
                ep.load()
            except Exception as exc:
                raise ScenarioError(f"scenario entry point {ep.name!r} ({ep.value}) failed to load: {type(exc).__name__}: {exc}") from exc
    return done


def names() -> list[str]:
    """Every scenario name (built in and registered), sorted."""
    return sorted(set(BUILTIN) | set(_REGISTERED))


def spec(name: str) -> ScenarioSpec:
    """The spec of scenario ``name``, importing its module on first use."""
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name in _LOADED:
        return _LOADED[name]
    if name not in BUILTIN:
        raise ScenarioError(f"unknown scenario {name!r}; known scenarios: {', '.join(names())}")
    module_name = BUILTIN[name].module
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise ScenarioError(f"scenario {name}: its module {module_name} failed to import ({type(exc).__name__}: {exc})") from exc
    for item in getattr(module, "SCENARIOS", ()):
        if item.name in BUILTIN and BUILTIN[item.name].module == module_name:
            _LOADED[item.name] = item
    if name not in _LOADED:
        raise ScenarioError(f"scenario {name}: module {module_name} does not define it in SCENARIOS")
    return _LOADED[name]


def specs() -> list[ScenarioSpec]:
    """Every scenario's spec, sorted by name (imports every scenario module; builds nothing)."""
    return [spec(n) for n in names()]


def listings() -> list[dict[str, Any]]:
    """What ``mjx-robust list`` shows, for every scenario: built-ins from :data:`BUILTIN` (no module
    is imported), registered ones from their spec."""
    out = []
    for n in names():
        if n in _REGISTERED:
            out.append(_REGISTERED[n].listing())
        else:
            e = BUILTIN[n]
            out.append({"name": n, "dim_x": e.dims[0], "dim_y": e.dims[1], "failure": e.failure, "description": e.description})
    return out


def split_overrides(item: ScenarioSpec, overrides: Mapping[str, Any]) -> tuple[dict[str, Any], Any]:
    """Split ``overrides`` into run-config keys and the scenario's (overridden) parameters."""
    run_keys = set(RunConfig.field_names())
    run = {k: v for k, v in overrides.items() if k in run_keys}
    param_overrides = {k: v for k, v in overrides.items() if k not in run_keys}
    try:
        params = override(item.params, param_overrides, what=f"scenario {item.name}")
    except ConfigError as exc:
        if "unknown key" in str(exc):
            known = sorted(run_keys | set(fields_of(item.params)))
            bad = next(
                k
                for k in param_overrides
                if k not in fields_of(item.params) and not any(p.endswith("." + k) for p in fields_of(item.params))
            )
            raise ConfigError(f"unknown key {bad!r} for scenario {item.name}; known keys: {', '.join(known)}") from None
        raise
    return run, params


def load(name: str, **overrides: Any) -> Scenario:
    """Build scenario ``name`` with ``overrides`` (run-config keys or scenario parameters)."""
    item = spec(name)
    run_overrides, params = split_overrides(item, overrides)
    return item.build(params, run_overrides)
