"""The scenario registry: lazy, explicit, extensible from outside the package; typed overrides."""

import dataclasses
import json
import subprocess
import sys
import textwrap
import time

import pytest

import mjx_robust as mr
from mjx_robust.cli import main
from mjx_robust.config import override
from mjx_robust.errors import ConfigError, ScenarioError

PLUGIN = textwrap.dedent(
    '''
    """A user's scenario, registered from outside mjx_robust."""
    import dataclasses

    import jax.numpy as jnp

    import mjx_robust as mr


    @dataclasses.dataclass(frozen=True)
    class Params:
        dim: int = 2
        offset: float = 1.0


    def make_problem(p):
        return mr.Problem(
            cost=lambda x, y: jnp.sum((x - y - p.offset) ** 2),
            design_prior=mr.priors.Normal(0.0, 1.0, (p.dim,)),
            failure_prior=mr.priors.Normal(0.0, 1.0, (p.dim,)),
            failure_level=6.0,
        )


    mr.register(
        mr.ScenarioSpec(
            name="my-quadratic",
            description="a user's quadratic",
            failure="J >= 6",
            params=Params(),
            make_problem=make_problem,
            dims=lambda p: (p.dim, p.dim),
            run={"rounds": 2, "substeps": 2, "n_designs": 2, "n_failures": 2, "test_samples": 8},
        ),
        replace=True,
    )
    '''
)


def test_a_scenario_registered_from_a_file_outside_the_package_lists_runs_and_stress_tests(tmp_path, capsys):
    plugin = tmp_path / "my_scenarios.py"
    plugin.write_text(PLUGIN)
    assert main(["list", "--json", "--import", str(plugin)]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["my-quadratic"]["dim_x"] == 2 and rows["my-quadratic"]["failure"] == "J >= 6"
    assert "toy-gaussian" in rows
    out = tmp_path / "run"
    assert main(["run", "my-quadratic", "--import", str(plugin), "--out", str(out), "--set", "offset=0.5", "--quiet", "--no-record"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    # a run folder names no code to run: a later command imports the plugin again itself
    assert "imports" not in summary and summary["params"]["offset"] == 0.5
    assert "imports" not in json.loads((out / "run.json").read_text())
    assert main(["stress-test", str(out), "--samples", "200", "--import", str(plugin)]) == 0
    assert json.loads((out / "stress_test.json").read_text())["samples"] == 200


def test_listing_imports_no_scenario_module_jax_or_mujoco_and_is_quick():
    code = (
        "import sys, time; t = time.perf_counter(); from mjx_robust.cli import main; main(['list']); "
        "print('loaded:' + ','.join(m for m in ('mujoco', 'jax', 'mjx_robust.systems') if m in sys.modules))"
    )
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    *table, loaded = proc.stdout.strip().split("\n")
    assert loaded == "loaded:", f"list imported {loaded}"
    assert sum(1 for line in table if line and not line.startswith(" ")) == len(mr.scenarios.BUILTIN) + 1  # header + one per scenario
    assert wall < 3.0, f"mjx-robust list took {wall:.2f} s"


def test_a_module_that_fails_to_import_is_an_error_that_names_it(monkeypatch):
    monkeypatch.setitem(mr.scenarios.BUILTIN, "broken-scenario", "mjx_robust.systems.no_such_family")
    with pytest.raises(ScenarioError, match="mjx_robust.systems.no_such_family"):
        mr.scenarios.spec("broken-scenario")
    with pytest.raises(ScenarioError, match="known scenarios: .*toy-gaussian"):
        mr.scenarios.spec("no-such-scenario")


def test_registering_twice_needs_replace():
    spec = dataclasses.replace(mr.scenarios.spec("toy-gaussian"), name="toy-twice")
    mr.register(spec, replace=True)
    with pytest.raises(ScenarioError, match="already registered"):
        mr.register(spec)
    with pytest.raises(ScenarioError, match="already registered"):
        mr.register(dataclasses.replace(spec, name="toy-gaussian"))


def test_overrides_are_typed_by_the_parameter_dataclass():
    sc = mr.scenarios.load("f16-gcas", dt="0.02", **{"gcas.nz_pull": "4"}, rounds="7")
    assert sc.params.sim.dt == 0.02 and sc.params.gcas.nz_pull == 4.0 and sc.config.rounds == 7
    with pytest.raises(ConfigError, match="unknown key 'roundz' for scenario f16-gcas; known keys: .*rounds"):
        mr.scenarios.load("f16-gcas", roundz=3)
    with pytest.raises(ConfigError, match="must be a number"):
        mr.scenarios.load("search-6v10", width="wide")
    with pytest.raises(ConfigError, match="must be an integer"):
        mr.scenarios.load("search-6v10", n_seek="2.5")
    with pytest.raises(ConfigError, match="ambiguous.*cpu.timestep.*scene.timestep"):
        override(mr.scenarios.spec("push-franka").params, {"timestep": 0.005})
    pushed = override(mr.scenarios.spec("push-franka").params, {"objects.radius": "0.03,0.05", "scene.timestep": "0.005"})
    assert pushed.objects.radius == (0.03, 0.05) and pushed.scene.timestep == 0.005 and pushed.cpu.timestep == 0.002
    with pytest.raises(ConfigError, match="radius"):
        override(mr.scenarios.spec("push-franka").params, {"objects.radius": "0.05,0.03"})  # low > high: the class's own check


def test_a_recorder_or_validator_named_by_string_is_imported_when_used():
    toy = mr.scenarios.spec("toy-gaussian")
    assert isinstance(toy.record, mr.scenarios.LazyRef) and toy.record.target == "mjx_robust.systems.toy.record:record"
    from mjx_robust.systems.toy.record import record

    assert toy.record.resolve() is record
    lazy = dataclasses.replace(toy, name="toy-lazy", validate="mjx_robust.systems.no_such_family.validate:validate")
    with pytest.raises(ScenarioError, match="mjx_robust.systems.no_such_family.validate:validate failed to load"):
        lazy.validate(None, None, "cpu", 1, 0)
    with pytest.raises(ScenarioError, match="package.module:function"):
        dataclasses.replace(toy, name="toy-bad", record="not a reference")
    with pytest.raises(ScenarioError, match="record must be callable"):
        dataclasses.replace(toy, name="toy-bad", record=3)
