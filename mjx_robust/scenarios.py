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
reads the listing generated from the specs (:mod:`mjx_robust.builtin_listing`) and imports no
scenario module, JAX or MuJoCo.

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
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mjx_robust.builtin_listing import LISTING
from mjx_robust.config import RunConfig, as_dict, fields_of, override
from mjx_robust.errors import ConfigError, ScenarioError

if TYPE_CHECKING:
    from mjx_robust.runfolder import Artifacts

__all__ = [
    "Artifacts",
    "NoParams",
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
    "LazyRef",
    "listings",
    "listing_source",
]


#: Built-in scenarios: name -> the family module whose ``SCENARIOS`` defines it (imported on first
#: use). Each spec states its own description, failure and dimensions; ``mjx-robust list`` shows
#: them from :mod:`mjx_robust.builtin_listing`, generated from the specs
#: (``python scripts/scenario_listing.py``), so that listing imports no family.
BUILTIN: dict[str, str] = {
    "toy-gaussian": "mjx_robust.systems.toy.scenarios",
    "search-3v5": "mjx_robust.systems.search.scenarios",
    "search-6v10": "mjx_robust.systems.search.scenarios",
    "search-12v20": "mjx_robust.systems.search.scenarios",
    "formation-5": "mjx_robust.systems.formation.scenarios",
    "formation-10": "mjx_robust.systems.formation.scenarios",
    "grid-14": "mjx_robust.systems.grid.scenarios",
    "grid-57": "mjx_robust.systems.grid.scenarios",
    "f16-gcas": "mjx_robust.systems.f16.scenarios",
    "push-franka": "mjx_robust.systems.push.scenarios",
    "cartpole-lqr": "mjx_robust.systems.suite.scenarios",
    "walker-stand": "mjx_robust.systems.suite.scenarios",
    "finger-turn": "mjx_robust.systems.suite.scenarios",
    "push-box": "mjx_robust.systems.suite.scenarios",
}


def __getattr__(name: str) -> Any:
    if name == "Artifacts":  # lives with the run folder; re-exported here for recorders and plugins
        from mjx_robust.runfolder import Artifacts

        return Artifacts
    raise AttributeError(f"module 'mjx_robust.scenarios' has no attribute {name!r}")


@dataclasses.dataclass(frozen=True)
class LazyRef:
    """A function named by ``"package.module:attribute"``, imported when first called (a spec's
    recorder or validator: the family's module is imported only when a run records or validates)."""

    target: str

    def __post_init__(self) -> None:
        module, _, attr = self.target.partition(":")
        if not module or not attr or any(not part.isidentifier() for part in (*module.split("."), *attr.split("."))):
            raise ScenarioError(f"a lazy reference is 'package.module:function'; got {self.target!r}")

    def resolve(self) -> Callable:
        module_name, _, attr = self.target.partition(":")
        try:
            value: Any = importlib.import_module(module_name)
            for part in attr.split("."):
                value = getattr(value, part)
        except Exception as exc:
            raise ScenarioError(f"{self.target} failed to load ({type(exc).__name__}: {exc})") from exc
        if not callable(value):
            raise ScenarioError(f"{self.target} is not callable")
        return value

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.resolve()(*args, **kwargs)


ENTRY_POINT_GROUP = "mjx_robust.scenarios"


@dataclasses.dataclass(frozen=True)
class NoParams:
    """The parameters of a scenario registered with ``params=None``: none (``make_problem`` gets this)."""


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """A registered scenario: what it is, and how to build it.

    Attributes:
      name: registry name (``search-6v10``).
      description: one line for ``mjx-robust list``.
      failure: what counts as a failure, in words (``mjx-robust list``, the README).
      params: the scenario's parameters, a frozen dataclass (nested dataclasses and
        NamedTuples allowed) whose values are the defaults; overrides are applied
        through it and typed by its fields. ``None``: the scenario has none
        (:class:`NoParams`; only run-config keys can be overridden).
      make_problem: ``params -> Problem``.
      run: the paper's :class:`RunConfig` values for this scenario.
      dims: optional ``params -> (dim x, dim y)`` computed without building the
        problem, so that listing scenarios builds nothing.
      record: optional ``(scenario, artifacts) -> None``, called with a rerun
        recording open; draws the failure modes (the cost curves are always logged). A
        ``"package.module:function"`` string names it lazily (:class:`LazyRef`).
      validate: optional ``(scenario, artifacts, backend, samples, seed) -> dict``:
        replays the initial and repaired designs on another simulator back end (a string
        names it lazily, as ``record``).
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
    record: Callable[[Scenario, Artifacts], None] | str | None = None
    validate: Callable[..., dict] | str | None = None
    smoke: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    signature: Callable[[Scenario], Callable] | None = None
    # where a default departs from the paper: {parameter or run key: (the paper's value, why ours differs)};
    # the report's "Where our defaults differ from the paper" lists them (the core's repair settings,
    # shared by every scenario, come from config.paper_settings() and are not repeated here)
    paper_departures: Mapping[str, tuple[Any, str]] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.name or any(c.isspace() for c in self.name):
            raise ScenarioError(f"scenario names are non-empty and have no spaces; got {self.name!r}")
        if self.params is None:
            object.__setattr__(self, "params", NoParams())
        if not (dataclasses.is_dataclass(self.params) and not isinstance(self.params, type)):
            raise ScenarioError(
                f"scenario {self.name}: params must be a dataclass instance (the default config) or None; got {type(self.params).__name__}"
            )
        if not callable(self.make_problem):
            raise ScenarioError(f"scenario {self.name}: make_problem must be callable")
        for key in ("record", "validate"):
            value = getattr(self, key)
            if isinstance(value, str):
                object.__setattr__(self, key, LazyRef(value))
            elif value is not None and not callable(value):
                raise ScenarioError(f"scenario {self.name}: {key} must be callable or 'package.module:function'")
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
        from mjx_robust import recording  # loads the run folder, so JAX: not for mjx-robust list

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
    module_name = BUILTIN[name]
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise ScenarioError(f"scenario {name}: its module {module_name} failed to import ({type(exc).__name__}: {exc})") from exc
    for item in getattr(module, "SCENARIOS", ()):
        if BUILTIN.get(item.name) == module_name:
            _LOADED[item.name] = item
    if name not in _LOADED:
        raise ScenarioError(f"scenario {name}: module {module_name} does not define it in SCENARIOS")
    return _LOADED[name]


def specs() -> list[ScenarioSpec]:
    """Every scenario's spec, sorted by name (imports every scenario module; builds nothing)."""
    return [spec(n) for n in names()]


def listings() -> list[dict[str, Any]]:
    """What ``mjx-robust list`` shows, for every scenario: built-ins from :mod:`mjx_robust.builtin_listing`
    (generated from their specs: no family is imported), registered ones from their spec."""
    out = []
    for n in names():
        if n in _REGISTERED:
            out.append(_REGISTERED[n].listing())
        elif n in LISTING:
            out.append({"name": n, **LISTING[n]})
        else:  # a built-in the generated listing does not know yet: ask its spec
            out.append(spec(n).listing())
    return out


def listing_source() -> str:
    """The source of :mod:`mjx_robust.builtin_listing`, from the built-in specs (imports every family)."""
    rows = []
    for n in sorted(BUILTIN):
        entry = {k: v for k, v in spec(n).listing().items() if k != "name"}
        rows.append(f"    {n!r}: {entry!r},")
    return (
        '"""What ``mjx-robust list`` shows of the built-in scenarios, without importing their families.\n\n'
        "Generated from the scenarios' specs by ``python scripts/scenario_listing.py``; do not edit\n"
        '(``tests/test_layout.py`` checks that it matches the specs).\n"""\n\n'
        "# fmt: off\n"
        "LISTING = {\n" + "\n".join(rows) + "\n}\n"
    )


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
