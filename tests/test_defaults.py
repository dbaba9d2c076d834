"""Every default is stated once: the command line's defaults are the library's, and the scripts read them.

Each test compares two places that could drift apart (an argparse default and a library
signature, the matrix constants and a shell script), so changing one side only fails here.
No JAX compile: signatures, parsers and file contents only.
"""

from __future__ import annotations

import argparse
import inspect
import re
from pathlib import Path

import pytest

from mjx_robust import config
from mjx_robust.cli import build_parser, main, parse_sets
from mjx_robust.config import MATRIX_METHODS, MATRIX_SEEDS, METHODS, STRESS_SAMPLES, RunConfig

ROOT = Path(__file__).resolve().parents[1]


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def _options(sub: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {a.dest: a for a in sub._actions if a.option_strings and a.dest != "help"}


def _same(cli_default, lib_default) -> bool:
    """A CLI default (possibly a comma-separated string) against a library default (possibly a tuple)."""
    if isinstance(cli_default, str) and isinstance(lib_default, (tuple, list)):
        return tuple(type(lib_default[0])(v) for v in cli_default.split(",")) == tuple(lib_default)
    return cli_default == lib_default and type(cli_default) is type(lib_default)


def test_every_config_field_round_trips_through_set_from_the_runconfig_defaults():
    defaults = config.config_defaults()
    assert set(defaults) == set(RunConfig.field_names()) and len(defaults) > 20
    assert defaults == RunConfig().to_dict()  # the defaults the CLI shows are those of a built config
    # `--set KEY=VALUE` for every field, with the default as the command line would spell it, changes nothing
    args = build_parser().parse_args(["run", "toy-gaussian", "--out", "unused"] + [f"--set={k}={v}" for k, v in defaults.items()])
    assert RunConfig().replace(**parse_sets(args.set)) == RunConfig()


def test_paper_settings_name_runconfig_fields_whose_defaults_are_the_toolkits():
    """Each of the toolkit's additions to Algorithm 1 is one RunConfig field, on by default (its default is
    not the paper's value) and turned off by ``paper_settings()``, which the scripts' paper variant passes on."""
    defaults, paper = config.config_defaults(), config.paper_settings()
    assert set(paper) <= set(defaults)
    assert {"repair_objective", "select", "adapt_step_size", "quench_monotone", "design_preconditioner"} == set(paper)
    assert all(defaults[k] != v for k, v in paper.items()), {k: (defaults[k], v) for k, v in paper.items()}
    assert RunConfig().replace(**{k: str(v).lower() for k, v in paper.items()}) == RunConfig(**paper)  # as --set strings


def test_a_scenario_config_is_the_runconfig_defaults_plus_its_own_values_plus_set():
    from mjx_robust import scenarios

    spec = scenarios.spec("toy-gaussian")
    loaded = scenarios.load("toy-gaussian", **parse_sets(["rounds=3"])).config.to_dict()
    expected = {**config.config_defaults(), **dict(spec.run), "rounds": 3}
    assert loaded == expected


# CLI options that mirror a RunConfig field under another name, and one that only shares a name
CONFIG_ALIASES = {("stress-test", "samples"): "stress_samples", ("sanity", "samples"): "stress_samples"}
NOT_CONFIG = {("estimate", "method")}  # the estimator (mc, is, smc, subset), not the run's method


def test_cli_options_that_mirror_config_fields_have_their_defaults():
    defaults = config.config_defaults()
    checked = set()
    for name, sub in _subcommands().items():
        for dest, action in _options(sub).items():
            field = CONFIG_ALIASES.get((name, dest), dest)
            if field not in defaults or (name, dest) in NOT_CONFIG:
                continue
            checked.add(f"{name} --{dest}")
            # None: the command takes the scenario's (or the run's) value, which starts from RunConfig
            assert action.default is None or _same(action.default, defaults[field]), (name, dest, action.default, defaults[field])
    assert {"run --method", "run --devices", "stress-test --samples", "stress-test --devices", "matrix --stress_samples"} <= checked
    assert _subcommands()["run"]._option_string_actions["--method"].choices == METHODS


def _library_functions():
    from mjx_robust import experiments, runner
    from mjx_robust.paper import sanity

    return {
        "run": (runner.run_scenario, {}),
        "stress-test": (runner.stress_test_run, {}),
        "estimate": (runner.estimate_run, {}),
        "validate": (runner.validate_run, {}),
        "matrix": (experiments.run_matrix, {}),
        "reproduce": (experiments.reproduce, {}),
        "sanity": (sanity.sanity, {"samples": "n"}),
    }


# the CLI passes None on, and the library turns it into its own default
NONE_IS_LIBRARY_DEFAULT = {("matrix", "tag")}


@pytest.mark.parametrize("name", sorted(_library_functions()))
def test_cli_defaults_are_the_library_functions_defaults(name):
    function, renames = _library_functions()[name]
    params = {p.name: p.default for p in inspect.signature(function).parameters.values() if p.default is not inspect.Parameter.empty}
    compared = []
    for dest, action in _options(_subcommands()[name]).items():
        param = renames.get(dest, dest)
        if param not in params or isinstance(action, argparse._AppendAction):
            continue
        if action.default is None and (name, dest) in NONE_IS_LIBRARY_DEFAULT:
            continue
        assert _same(action.default, params[param]), f"{name} --{dest}: CLI {action.default!r}, library {params[param]!r}"
        compared.append(dest)
    assert len(compared) >= 2, compared  # the mapping still finds the options


def test_the_matrix_defaults_are_one_set():
    from mjx_robust import experiments, runner, stress
    from mjx_robust.estimate import estimate
    from mjx_robust.paper import sanity

    for function in (experiments.run_matrix, experiments.reproduce, experiments.expected_runs):
        params = inspect.signature(function).parameters
        assert params["methods"].default == MATRIX_METHODS and params["seeds"].default == MATRIX_SEEDS
    # None: each run's own stress_samples, in the matrix, reproduce and the stress test alike
    for function in (experiments.run_matrix, experiments.reproduce, runner.stress_test_run):
        params = inspect.signature(function).parameters
        assert params["stress_samples" if "stress_samples" in params else "samples"].default is None, function
    for name, dest in (("matrix", "stress_samples"), ("reproduce", "stress_samples"), ("stress-test", "samples")):
        assert _options(_subcommands()[name])[dest].default is None, name
    assert config.config_defaults()["stress_samples"] == STRESS_SAMPLES
    assert inspect.signature(stress.stress_test).parameters["n"].default == STRESS_SAMPLES
    assert inspect.signature(sanity.sanity).parameters["n"].default == STRESS_SAMPLES
    assert set(MATRIX_METHODS) == set(METHODS)
    # the estimate budget: the CLI's, the runner's and the estimator's
    assert _options(_subcommands()["estimate"])["budget"].default == config.ESTIMATE_BUDGET
    assert inspect.signature(runner.estimate_run).parameters["budget"].default == config.ESTIMATE_BUDGET
    assert inspect.signature(estimate).parameters["budget"].default == config.ESTIMATE_BUDGET


def test_a_missing_stress_size_is_the_runs_own(tmp_path):
    # push-franka sets 10,000 stress samples (each one a contact episode); the matrix takes that, not
    # the 100,000 of a scenario that says nothing, from the config its run folder stores
    from mjx_robust import experiments, scenarios
    from mjx_robust.errors import ConfigError
    from mjx_robust.runfolder import RunFolder, write_json

    push = {**config.config_defaults(), **scenarios.spec("push-franka").run}
    assert push["stress_samples"] == 10_000 != STRESS_SAMPLES
    folder = RunFolder(tmp_path / "mala-s0")
    folder.path.mkdir()
    write_json(folder.request, {"scenario": "push-franka", "seed": 0, "config": push})
    assert experiments._stress_samples(folder, None) == 10_000
    assert experiments._stress_samples(folder, 500) == 500
    write_json(folder.stress, {"samples": 10_000})
    assert experiments._stress_done(folder, experiments._stress_samples(folder, None))
    # the same resolution for a built config, and a clear error for a config without the key
    assert config.run_default(None, RunConfig(stress_samples=7), "stress_samples") == 7
    assert config.run_default(3, RunConfig(stress_samples=7), "stress_samples") == 3
    with pytest.raises(ConfigError, match="stress_samples"):
        config.run_default(None, {}, "stress_samples")


def test_the_smoke_sizes_share_one_set_of_run_settings():
    from mjx_robust import scenarios

    shared = [s.name for s in scenarios.specs() if all(k in s.smoke for k in config.SMOKE_RUN)]
    # every family whose smoke size is the shared one starts from config.SMOKE_RUN (toy-gaussian and
    # the MJX builder's suite are smaller or larger in nearly every key and keep their own)
    assert {"f16-gcas", "formation-5", "grid-14", "search-6v10", "push-franka"} <= set(shared)
    for family in ("f16", "formation", "grid", "search", "push"):
        text = (ROOT / "mjx_robust" / "systems" / family / "scenarios.py").read_text()
        assert "SMOKE_RUN" in text and '"repair_prior_samples": 2' not in text, family


def test_mjx_robust_defaults_prints_them(capsys):
    assert main(["defaults"]) == 0
    printed = dict(line.split("=", 1) for line in capsys.readouterr().out.splitlines())
    assert printed == {
        "methods": ",".join(MATRIX_METHODS),
        "seeds": ",".join(map(str, MATRIX_SEEDS)),
        "stress_samples": str(STRESS_SAMPLES),
    }
    assert main(["defaults", "seeds"]) == 0
    assert tuple(int(s) for s in capsys.readouterr().out.strip().split(",")) == MATRIX_SEEDS
    with pytest.raises(SystemExit) as exc:
        main(["defaults", "nonsense"])
    assert exc.value.code == 2


# the scripts that run the matrix or its report, and the scenario scripts
SCRIPTS = [
    "scripts/gpu_matrix.sh",
    "scripts/gpu_targets.sh",
    "scripts/paper_report.sh",
    *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "scenarios").glob("*.py")),
]


def _literals() -> dict[str, str]:
    """Regexes of the defaults as a script would spell them (today's values and the constants')."""
    seeds = {",".join(map(str, MATRIX_SEEDS)), "0,1,2,3"}
    methods = {",".join(MATRIX_METHODS), " ".join(MATRIX_METHODS), "mala,rmh,gd,dr", "mala rmh gd dr"}
    stress = {str(STRESS_SAMPLES), f"{STRESS_SAMPLES:_}", "100000", "100_000"}
    out = {f"seeds {s}": rf"(?<![\d,]){re.escape(s)}(?![\d,])" for s in seeds}
    out.update({f"methods {m}": re.escape(m) for m in methods})
    out.update({f"stress samples {n}": rf"(?<![\d_.]){re.escape(n)}(?![\d_])" for n in stress})
    out["stress samples 1e5"] = r"(?<![\d.])1e5(?![\d])"
    return out


@pytest.mark.parametrize("script", SCRIPTS)
def test_scripts_do_not_hard_code_the_matrix_defaults(script):
    text = (ROOT / script).read_text()
    for what, pattern in _literals().items():
        found = re.search(pattern, text)
        assert found is None, (
            f"{script} hard-codes the matrix's {what} (line {text[: found.start()].count(chr(10)) + 1}); read `mjx-robust defaults`"
        )


def test_the_shell_scripts_read_the_defaults_from_the_cli():
    assert "mjx_robust.cli defaults methods" in (ROOT / "scripts/gpu_matrix.sh").read_text()
    assert "mjx_robust.cli defaults seeds" in (ROOT / "scripts/gpu_matrix.sh").read_text()
    assert "defaults stress_samples" in (ROOT / "scripts/gpu_targets.sh").read_text()
