"""Run configuration: plain data, validated, overridable by ``key=value`` strings.

:class:`RunConfig` holds everything Algorithm 1 needs besides the problem. Each
scenario supplies the paper's values as its defaults; ``--set key=value`` on the
command line (or keyword overrides in :func:`mjx_robust.scenarios.load`) change them.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any

from mjx_robust.errors import ConfigError

__all__ = [
    "RunConfig",
    "METHODS",
    "STRESS_SAMPLES",
    "MATRIX_METHODS",
    "MATRIX_SEEDS",
    "ESTIMATE_BUDGET",
    "SMOKE_RUN",
    "QUICK_STRESS_SAMPLES",
    "run_default",
    "config_defaults",
    "matrix_defaults",
    "paper_settings",
    "settings_variant",
    "parse_value",
    "override",
    "fields_of",
    "as_dict",
]

#: The paper's methods, each a configuration of one engine.
METHODS = ("mala", "rmh", "gd", "dr")
#: Prior samples of a stress test where the scenario sets none (RunConfig.stress_samples; sanity). A
#: stress test, ``matrix`` and ``reproduce`` take each run's own value (:func:`run_default`).
STRESS_SAMPLES = 100_000
#: Stress samples of ``mjx-robust reproduce --quick`` where the scenario's smoke size sets none.
QUICK_STRESS_SAMPLES = 1_000
#: The experiment matrix: every method, seeds 0-3 (``mjx-robust matrix`` / ``reproduce``,
#: :mod:`mjx_robust.experiments`, the scripts; ``mjx-robust defaults`` prints them).
MATRIX_METHODS = METHODS
MATRIX_SEEDS = (0, 1, 2, 3)
#: Simulator calls at most of one ``mjx-robust estimate``.
ESTIMATE_BUDGET = 100_000
#: The run settings of a scenario's tiny smoke size (``ScenarioSpec.smoke``: the contract test, the
#: compile test, ``reproduce --quick``) that the families share; each adds its own parameters and
#: overrides what it needs otherwise (``{**SMOKE_RUN, "n_failures": 3}``).
SMOKE_RUN = {
    "rounds": 3,
    "substeps": 2,
    "n_designs": 2,
    "n_failures": 2,
    "test_samples": 8,
    "validation_samples": 8,
    "repair_prior_samples": 2,
    "stress_samples": 64,
    "stress_batch": 64,
}
AGGREGATES = ("min", "softmin", "mean")
QUENCH_TARGETS = ("both", "design", "failure")
REPAIR_OBJECTIVES = ("robust", "paper")
SELECTIONS = ("validation", "posterior")
ADAPT_TARGETS = ("design", "both", "failure", "none")
PRECONDITIONERS = ("prior", "none")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Configuration of one predict-and-repair run (Algorithm 1).

    Budget: ``rounds`` x ``substeps`` MCMC steps for each of ``n_designs`` design
    chains and ``n_failures`` failure chains; every method spends the same.
    """

    method: str = "mala"  # mala | rmh | gd | dr
    rounds: int = 10  # K: rounds of repair-then-predict
    substeps: int = 10  # M: MCMC steps per chain per round
    n_designs: int = 10  # n_x: design chains
    n_failures: int = 10  # n_y: failure chains
    step_size_design: float = 1e-2  # tau for designs (MALA: x + tau*grad + sqrt(2 tau)*xi)
    step_size_failure: float = 1e-2  # tau for failures
    quench_rounds: int = 0  # n_q: last rounds with the noise off (gradient steps)
    quench: str = "both"  # which populations quench: both | design | failure
    tempering: float = 0.0  # c in lambda_k = 1 - exp(-c t_k), t = linspace(0, 1, K); 0 = no tempering
    grad_clip: float = 0.0  # clip the log-density gradient to this global L2 norm; 0 = off
    failure_aggregate: str = "min"  # how a failure scores against the designs: min (paper) | softmin | mean
    softmin_sharpness: float = 0.05  # for failure_aggregate=softmin (the reference code's 0.05 is close to a mean)
    # -- how the repair aims (see docs/README "Methods"; the paper's exact method: repair_objective=paper,
    #    select=posterior, adapt_step_size=none, quench_monotone=false, design_preconditioner=none) ----
    repair_objective: str = (
        "robust"  # robust: standardised J + failure hinge over predicted failures and prior samples | paper: mean J over predicted failures
    )
    repair_prior_samples: int = 64  # robust: fresh prior samples per round added to the repair set (0: the predicted failures only)
    repair_sharpness: float = 10.0  # robust: inverse temperature of the design posterior, in nats per standard deviation of J
    failure_weight: float = 3.0  # robust: weight of the failure hinge (margin in standard deviations) against J; 0 = J alone
    select: str = "validation"  # validation: return the best design so far on held-out prior samples (never worse than the initial one) | posterior: the final chain with the best tempered posterior (paper)
    validation_samples: int = 1024  # fixed held-out prior samples for select=validation (never seen by the chains)
    adapt_step_size: str = "design"  # which populations adapt tau toward target_accept within each round: design | both | failure | none (true = both, false = none)
    target_accept_mala: float = 0.57  # target acceptance rate for MALA when adapting
    target_accept_rmh: float = 0.234  # target acceptance rate for RMH when adapting
    adapt_rate: float = 0.5  # per MCMC step and chain: log tau += adapt_rate * (acceptance - target)
    design_preconditioner: str = "prior"  # the design chains' per-coordinate step (MALA, RMH, quench / GD / DR gradient steps): prior (M^-1 = diag(c^2), c = the design prior's standard deviations over their geometric mean) | none (one tau for every coordinate, the paper)
    quench_monotone: bool = True  # noise-free gradient steps (quench, GD, DR) are kept only if they do not lower the log-density (a kept step grows the chain's step by 20 %, a refused one halves it)
    test_samples: int = 100  # fixed prior samples for the per-round test cost
    stress_samples: int = STRESS_SAMPLES  # samples in the stress test
    stress_batch: int = 10_000  # samples per compiled batch in the stress test (bounds memory)
    before_rounds: int = -1  # rounds of predict-only against the initial design, for "before repair"; -1 = rounds
    devices: str = "all"  # local devices to split the chains over: "all" (largest count dividing both populations) or N

    # -- validation --------------------------------------------------------------
    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)}; got {self.method!r}")
        if isinstance(self.adapt_step_size, bool) or str(self.adapt_step_size).lower() in (
            "true",
            "false",
            "1",
            "0",
            "yes",
            "no",
            "on",
            "off",
        ):
            on = (
                self.adapt_step_size
                if isinstance(self.adapt_step_size, bool)
                else str(self.adapt_step_size).lower() in ("true", "1", "yes", "on")
            )
            object.__setattr__(self, "adapt_step_size", "both" if on else "none")
        for name, allowed in (
            ("repair_objective", REPAIR_OBJECTIVES),
            ("select", SELECTIONS),
            ("adapt_step_size", ADAPT_TARGETS),
            ("design_preconditioner", PRECONDITIONERS),
        ):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {', '.join(allowed)}; got {getattr(self, name)!r}")
        if self.repair_prior_samples < 0:
            raise ConfigError(f"repair_prior_samples must be >= 0; got {self.repair_prior_samples}")
        for name in ("repair_sharpness", "failure_weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0; got {value}")
        if self.repair_objective == "robust" and self.repair_sharpness <= 0:
            raise ConfigError("repair_sharpness must be > 0 with repair_objective=robust")
        for name in (
            "rounds",
            "substeps",
            "n_designs",
            "n_failures",
            "test_samples",
            "stress_samples",
            "stress_batch",
            "validation_samples",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1; got {getattr(self, name)}")
        if self.quench_rounds < 0 or self.quench_rounds > self.rounds:
            raise ConfigError(f"quench_rounds must be in [0, rounds={self.rounds}]; got {self.quench_rounds}")
        for name in ("step_size_design", "step_size_failure"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive finite number; got {value}")
        for name in ("tempering", "grad_clip", "softmin_sharpness", "adapt_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0; got {value}")
        if self.failure_aggregate not in AGGREGATES:
            raise ConfigError(f"failure_aggregate must be one of {', '.join(AGGREGATES)}; got {self.failure_aggregate!r}")
        if self.failure_aggregate == "softmin" and self.softmin_sharpness <= 0:
            raise ConfigError("softmin_sharpness must be > 0 with failure_aggregate=softmin")
        if self.quench not in QUENCH_TARGETS:
            raise ConfigError(f"quench must be one of {', '.join(QUENCH_TARGETS)}; got {self.quench!r}")
        for name in ("target_accept_mala", "target_accept_rmh"):
            if not 0 < getattr(self, name) < 1:
                raise ConfigError(f"{name} must be in (0, 1); got {getattr(self, name)}")
        from mjx_robust.sharding import _parse

        _parse(self.devices)
        if self.before_rounds < -1:
            raise ConfigError(f"before_rounds must be >= 0, or -1 for 'rounds'; got {self.before_rounds}")

    # -- construction ----------------------------------------------------------
    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    def replace(self, **overrides: Any) -> RunConfig:
        """A copy with ``overrides`` applied; values may be strings (parsed by field type)."""
        return override(self, overrides, what="run config")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunConfig:
        return cls().replace(**dict(data))


def run_default(value: Any, run: RunConfig | Mapping[str, Any], name: str) -> Any:
    """``value``, or where it is None the run's own ``name`` (``run``: its :class:`RunConfig` or the
    ``config`` of its ``run.json``). The one place where an option left out on the command line
    (``stress-test --samples``, ``matrix`` / ``reproduce --stress-samples``) becomes the run's value,
    which is the scenario's unless ``--set`` changed it."""
    if value is not None:
        return value
    if isinstance(run, RunConfig):
        return getattr(run, name)
    if name not in run:
        raise ConfigError(f"the run's configuration has no {name!r}")
    return run[name]


def config_defaults() -> dict[str, Any]:
    """Every :class:`RunConfig` field's default (before a scenario's own values), without building one."""
    return {f.name: f.default for f in dataclasses.fields(RunConfig)}


def matrix_defaults() -> dict[str, str]:
    """The experiment matrix's defaults as command-line strings (what ``mjx-robust defaults`` prints);
    ``stress_samples`` is that of a scenario that sets none."""
    return {
        "methods": ",".join(MATRIX_METHODS),
        "seeds": ",".join(map(str, MATRIX_SEEDS)),
        "stress_samples": str(STRESS_SAMPLES),
    }


def paper_settings() -> dict[str, Any]:
    """The run-config values that turn off what the toolkit adds to the paper's Algorithm 1
    (the repair objective, validation selection, step-size adaptation, monotone quenching, the design
    chains' preconditioner)."""
    return {
        "repair_objective": "paper",
        "select": "posterior",
        "adapt_step_size": "none",
        "quench_monotone": False,
        "design_preconditioner": "none",
    }


def _norm_setting(key: str, value: Any) -> Any:
    if key == "adapt_step_size" and isinstance(value, bool):
        return "both" if value else "none"
    return value


def settings_variant(config: Mapping[str, Any] | None) -> str:
    """Which repair settings a run used, from the ``config`` its summary records, as a label: ``paper
    settings`` when it has every value of :func:`paper_settings`, else the values where it departs."""
    cfg = config if isinstance(config, Mapping) else {}
    paper = paper_settings()
    if not cfg:
        return "settings not recorded"
    # a key absent from a recorded config is an option the run's version did not have: before them
    # the engine ran the paper's Algorithm 1 (paper_settings() reproduces those runs bit for bit)
    cfg = {**{k: v for k, v in paper.items() if k not in cfg}, **cfg}
    differ = {k: cfg[k] for k in paper if _norm_setting(k, cfg[k]) != _norm_setting(k, paper[k])}
    if not differ:
        return "paper settings"
    return "toolkit settings (" + ", ".join(f"{k}={v}" for k, v in differ.items()) + ")"


def _is_node(obj: Any) -> bool:
    """A config node: a dataclass instance or a NamedTuple."""
    return (dataclasses.is_dataclass(obj) and not isinstance(obj, type)) or (isinstance(obj, tuple) and hasattr(obj, "_fields"))


def _node_fields(obj: Any) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(obj)) if dataclasses.is_dataclass(obj) else tuple(obj._fields)


def _node_replace(obj: Any, values: Mapping[str, Any]) -> Any:
    return dataclasses.replace(obj, **values) if dataclasses.is_dataclass(obj) else obj._replace(**values)


def fields_of(obj: Any, prefix: str = "") -> dict[str, tuple[Any, Any]]:
    """Every leaf of a (nested) config as ``{dotted.name: (type, value)}``."""
    hints = typing.get_type_hints(type(obj))
    out: dict[str, tuple[Any, Any]] = {}
    for name in _node_fields(obj):
        value = getattr(obj, name)
        if _is_node(value):
            out.update(fields_of(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = (hints.get(name, type(value)), value)
    return out


def as_dict(obj: Any) -> dict[str, Any]:
    """A (nested) config as plain nested dicts (tuples stay tuples)."""
    return {name: as_dict(v) if _is_node(v := getattr(obj, name)) else v for name in _node_fields(obj)}


def _resolve(key: str, leaves: Mapping[str, Any], what: str) -> str:
    """A key is a dotted path, or a leaf name that is unique in the tree."""
    if key in leaves:
        return key
    matches = [path for path in leaves if path.rsplit(".", 1)[-1] == key]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise ConfigError(f"{what}: key {key!r} is ambiguous; say which: {', '.join(sorted(matches))}")
    raise ConfigError(f"{what}: unknown key {key!r}; known keys: {', '.join(sorted(leaves))}")


def override(obj: Any, overrides: Mapping[str, Any], *, what: str = "config") -> Any:
    """A copy of the frozen config ``obj`` with ``overrides`` applied.

    Keys are field names, dotted paths into nested configs (``sim.dt``) or, where unique in
    the tree, bare leaf names (``dt``). Values may be strings (from ``--set``): they are
    parsed by the field's type. Unknown or ambiguous keys and ill-typed values raise
    :class:`ConfigError`; the config's own checks (``__post_init__``) then run as usual.
    """
    if not overrides:
        return obj
    leaves = fields_of(obj)
    nested: dict[str, Any] = {}
    for key, value in overrides.items():
        path = _resolve(str(key), leaves, what)
        kind, _ = leaves[path]
        nested[path] = parse_value(path, value, kind)
    return _apply(obj, nested)


def _apply(obj: Any, values: Mapping[str, Any]) -> Any:
    direct = {k: v for k, v in values.items() if "." not in k}
    children: dict[str, dict[str, Any]] = {}
    for k, v in values.items():
        if "." in k:
            head, rest = k.split(".", 1)
            children.setdefault(head, {})[rest] = v
    for head, sub in children.items():
        direct[head] = _apply(getattr(obj, head), sub)
    try:
        return _node_replace(obj, direct)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{type(obj).__name__}: {exc}") from exc


FLOAT32_MAX = 3.4028234663852886e38  # the engine computes in float32
FLOAT32_TINY = 1.1754943508222875e-38  # float32's smallest normal number


def _finite_float32(key: str, number: float, given: Any) -> float:
    """``number`` if it is finite and float32 holds it (0, or a magnitude in [FLOAT32_TINY, FLOAT32_MAX]),
    else a ConfigError: nan, inf and -inf were all stored as null in run.json, and a step size
    of 1e-46 became 0.0 in float32."""
    shown = repr(given) if len(repr(given)) <= 60 else repr(given)[:57] + "..."
    if not math.isfinite(number):
        raise ConfigError(f"{key} must be a finite number; got {shown}")
    if number != 0 and not FLOAT32_TINY <= abs(number) <= FLOAT32_MAX:
        raise ConfigError(
            f"{key}={shown} is outside float32's range (magnitudes {FLOAT32_TINY:.4g} to {FLOAT32_MAX:.4g}, or 0): "
            "the engine computes in float32, where it would become 0 or inf"
        )
    return number


def parse_value(key: str, value: Any, kind: type) -> Any:
    """Coerce ``value`` (possibly a command-line string) to ``kind``, or raise ConfigError."""
    if kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("0", "false", "no", "off"):
            return False
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise ConfigError(f"{key} must be a boolean (true/false); got {value!r}")
    if kind is int:
        if isinstance(value, bool):
            raise ConfigError(f"{key} must be an integer; got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value.replace("_", ""))
            except ValueError:
                try:
                    as_float = float(value)
                except ValueError:
                    as_float = math.nan
                if math.isfinite(as_float) and as_float.is_integer():
                    return int(as_float)
        raise ConfigError(f"{key} must be an integer; got {value!r}")
    if kind is float:
        if isinstance(value, bool):
            raise ConfigError(f"{key} must be a number; got {value!r}")
        number = None
        if isinstance(value, (int, float)):
            try:
                number = float(value)
            except OverflowError:
                raise ConfigError(f"{key} must be a finite number within float32's range; got a {len(str(value))}-digit integer") from None
        elif isinstance(value, str):
            # no words for numbers: "none"/"off" once read as 0.0 (failure_level=none made every sample fail)
            try:
                number = float(value.strip().lower())
            except ValueError:
                pass
        if number is None:
            raise ConfigError(f"{key} must be a number; got {value!r}")
        return _finite_float32(key, number, value)
    if kind is str:
        if isinstance(value, str):
            return value
        if isinstance(value, bool):  # a switch stored as a boolean by an older version (adapt_step_size)
            return "true" if value else "false"
        raise ConfigError(f"{key} must be a string; got {value!r}")
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType) and type(None) in args:  # X | None
        if value is None or (isinstance(value, str) and value.strip().lower() == "none"):
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return parse_value(key, value, inner)
    if origin is tuple:
        items = (
            [v.strip() for v in value.split(",")] if isinstance(value, str) else list(value) if isinstance(value, (list, tuple)) else None
        )
        if items is None:
            raise ConfigError(f"{key} must be a comma-separated tuple; got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(parse_value(key, v, args[0]) for v in items)
        if args and len(items) != len(args):
            raise ConfigError(f"{key} must have {len(args)} comma-separated values; got {value!r}")
        return tuple(parse_value(key, v, a) for v, a in zip(items, args or [type(v) for v in items]))
    return value
