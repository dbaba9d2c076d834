"""What a user of the MJX builder (mjx_robust.mjx) hits when something is wrong, on a one-joint pendulum.

Each mistake gets one line naming the problem: non-finite episodes (which part, where), the CPU
XLA flags set too late, an ``observe`` that returns None, fields, MJCF syntax errors; plus
scenarios registered without parameters and what ``mjx-robust validate`` prints. Episodes are
5 steps of a 1-joint model, so the two that compile cost a few seconds each.
"""

import json
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_robust as mr
from mjx_robust import mjx as mrx
from mjx_robust.errors import ConfigError, ProblemError

ROOT = Path(__file__).resolve().parents[1]

PENDULUM = """<mujoco><option timestep="0.01"/><worldbody>
<body name="pole" pos="0 0 1"><joint name="hinge" type="hinge" axis="0 1 0"/>
<geom name="rod" type="capsule" fromto="0 0 0 0 0 0.5" size="0.05" mass="1"/>
<site name="tip" pos="0 0 0.5"/></body></worldbody>
<actuator><motor name="torque" joint="hinge" ctrlrange="-1 1" ctrllimited="true"/></actuator>
<sensor><jointpos name="angle" joint="hinge"/></sensor></mujoco>"""


def _kw(**overrides):
    kw = dict(
        policy=lambda k, obs, t: jnp.clip(-k[0] * obs[0] - k[1] * obs[1], -1.0, 1.0)[None],
        design_prior=mr.priors.SmoothUniform(0.0, 10.0, (2,)),
        perturbations=[
            mrx.body_mass("pole", mr.priors.SmoothUniform(0.7, 1.3, ())),
            mrx.initial_qpos("hinge", mr.priors.Normal(0.0, 0.1, ())),
        ],
        cost=lambda tr: jnp.max(jnp.abs(tr.qpos[:, 0])),
        margin=lambda tr: jnp.max(jnp.abs(tr.qpos[:, 0])) - 0.3,
        steps=5,
        chunk=4,
    )
    kw.update(overrides)
    return kw


# -- 1: non-finite episodes ------------------------------------------------------------------------


def test_a_non_finite_observation_is_named_with_its_step_and_entries():
    """The observation's second entry is NaN from the first step: the check says observe(state), step 0,
    entry 1, before any engine round; building alone runs no episode."""
    system = mrx.build(PENDULUM, **_kw(observe=lambda s: jnp.concatenate([s.qpos, jnp.sqrt(-1.0 - s.qvel**2)])))
    with pytest.raises(ProblemError) as err:
        mr.predict_and_repair(system.problem, jax.random.key(0), rounds=1)
    msg = str(err.value)
    assert "\n" not in msg
    assert re.search(r"observe\(state\) is non-finite \(NaN at entries \[1\] of 2\) at control step 0", msg), msg
    assert "4 of 4 checked prior samples" in msg


def test_a_run_whose_cost_is_nan_everywhere_stops_with_one_line(tmp_path, capsys):
    """A cost that is NaN on every episode (the margin is fine) stops `mjx-robust run` with exit 2 and one
    line naming the cost, instead of finishing with failure-chain acceptance 0."""
    from mjx_robust.cli import main

    plugin = tmp_path / "nan_cost.py"
    plugin.write_text(
        "import dataclasses\n"
        "import jax.numpy as jnp\n"
        "import mjx_robust as mr\n"
        "from mjx_robust import mjx as mrx\n"
        f"XML = {PENDULUM!r}\n"
        "@dataclasses.dataclass(frozen=True)\n"
        "class P:\n"
        "    level: float = 0.3\n"
        "def make(p):\n"
        "    return mrx.build(XML, policy=lambda k, o, t: -jnp.dot(k, o)[None], design_prior=mr.priors.Normal(0.0, 1.0, (2,)),\n"
        "        perturbations=[mrx.body_mass('pole', mr.priors.SmoothUniform(0.7, 1.3, ()))], steps=5, chunk=4,\n"
        "        cost=lambda tr: jnp.log(-1.0 - jnp.abs(tr.qpos[0, 0])), margin=lambda tr: jnp.max(jnp.abs(tr.qpos)) - 0.3).problem\n"
        "mr.scenarios.register(mr.scenarios.ScenarioSpec(name='nan-cost', description='d', failure='f', params=P(),\n"
        "    make_problem=make, run={'rounds': 2, 'n_designs': 2, 'n_failures': 2, 'substeps': 1, 'test_samples': 2}), replace=True)\n"
    )
    code = main(["run", "nan-cost", "--import", str(plugin), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "cost(traj) is NaN on a finite trajectory" in err[0] and "prior sample" in err[0], err[0]
    assert not (tmp_path / "run" / "summary.json").exists()


# -- 2: the CPU XLA flags ----------------------------------------------------------------------------


def test_build_warns_when_jax_started_without_the_cpu_flags(monkeypatch):
    """This process's JAX back end exists already; with the flags absent from XLA_FLAGS, build says how to fix it."""
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.delenv("MJX_ROBUST_XLA_CPU_FLAGS", raising=False)
    with pytest.warns(UserWarning, match=r"without the XLA flags --xla_cpu_use_fusion_emitters=false.*xla_cpu\.apply\(\)"):
        mrx.build(PENDULUM, **_kw())


def test_build_applies_the_cpu_flags_itself_before_jax_starts():
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MJX_ROBUST_XLA_CPU_FLAGS")}
    code = "import os\nfrom mjx_robust.mjx.builder import cpu_flags\nprint(cpu_flags(), os.environ.get('XLA_FLAGS'))\n"
    out = subprocess.run([sys.executable, "-c", code], env={**env, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "True" and "--xla_cpu_use_fusion_emitters=false" in out.stdout


def _first_line(lines, pattern):
    return next(i for i, line in enumerate(lines) if re.search(pattern, line))


def test_the_example_applies_the_cpu_flags_before_any_jax_array():
    """The README's example and scenarios/own_mujoco_model.py call xla_cpu.apply() before the first
    import of jax.numpy (and so before any prior, jnp constant or build)."""
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Your own MuJoCo model") :]
    block = section[section.index("```python") : section.index("```", section.index("```python") + 3)].splitlines()
    script = (ROOT / "scenarios" / "own_mujoco_model.py").read_text().splitlines()
    for lines in (block, script):
        apply = _first_line(lines, r"^xla_cpu\.apply\(\)")
        assert apply < _first_line(lines, r"jax\.numpy|jnp\.|mr\.priors|mrx\.build")


# -- 4: an observe that returns None -------------------------------------------------------------------


def test_an_observe_returning_none_is_named_with_a_hint_about_fields():
    with pytest.raises(ProblemError, match=r"observe\(state\) returned None.*fields qpos, qvel, time.*fields="):
        mrx.build(PENDULUM, **_kw(observe=lambda s: s.sensordata))
    # with the field asked for, the same observe works
    system = mrx.build(PENDULUM, **_kw(observe=lambda s: jnp.concatenate([s.sensordata, s.qvel]), fields=("sensordata",)))
    assert system.fields == ("qpos", "qvel", "time", "sensordata")


# -- 5: a scenario without parameters -------------------------------------------------------------------


def _toy_problem(p):
    return mr.Problem(
        cost=lambda x, y: jnp.sum((x - y) ** 2),
        design_prior=mr.priors.Normal(0.0, 1.0, (2,)),
        failure_prior=mr.priors.Normal(0.0, 1.0, (2,)),
        failure_level=4.0,
        name="no-params",
    )


def _validate_toy(scenario, artifacts, backend, samples, seed):
    """Each design's cost in JAX ("mjx") and in NumPy ("cpu") on the same samples, as the builder's table."""
    from mjx_robust.mjx.cpu import compare

    ys = np.random.default_rng(seed).normal(size=(samples, 2))
    report = {"samples": samples}
    for label, x in (("initial", artifacts.initial_design), ("repaired", artifacts.design)):
        x = np.asarray(x, np.float64)
        j_np = np.sum((x - ys) ** 2, axis=1)
        j_jax = np.asarray(jax.vmap(scenario.problem.cost, in_axes=(None, 0))(jnp.asarray(x), jnp.asarray(ys)), np.float64)
        res = [{"cost": j, "margin": j - 4.0, "code": (j >= 4.0).astype(int)} for j in (j_np, j_jax)]
        report[label] = compare(types.SimpleNamespace(outcomes=("ok", "failed")), *res)
    return report


@pytest.fixture(scope="module")
def no_params(tmp_path_factory):
    """The toy scenario registered with params=None, and one finished tiny run of it (registry restored after)."""
    from mjx_robust.cli import main

    saved = dict(mr.scenarios._REGISTERED)
    spec = mr.scenarios.register(
        mr.scenarios.ScenarioSpec(
            name="no-params",
            description="d",
            failure="J >= 4",
            params=None,
            make_problem=_toy_problem,
            run={"rounds": 2, "substeps": 1, "n_designs": 2, "n_failures": 2, "test_samples": 4, "before_rounds": 0},
            validate=_validate_toy,
        )
    )
    out = tmp_path_factory.mktemp("no_params") / "run"
    code = main(["run", "no-params", "--out", str(out), "--quiet"])
    yield spec, out, code
    mr.scenarios._REGISTERED.clear()
    mr.scenarios._REGISTERED.update(saved)


def test_a_scenario_may_be_registered_without_parameters(no_params):
    spec, out, code = no_params
    assert spec.params == mr.scenarios.NoParams()
    sc = mr.scenarios.load("no-params", rounds=3)
    assert sc.config.rounds == 3 and sc.params_dict() == {}
    with pytest.raises(ConfigError, match="unknown key 'width'"):
        mr.scenarios.load("no-params", width=2)
    assert code == 0 and json.loads((out / "summary.json").read_text())["status"] == "complete"


# -- 6: what mjx-robust validate prints ----------------------------------------------------------------


def test_validate_prints_the_rates_the_agreement_and_where_the_file_is(no_params, capsys):
    from mjx_robust.cli import main

    _, out, code = no_params
    assert code == 0
    capsys.readouterr()
    assert main(["validate", str(out), "--samples", "200"]) == 0
    printed = capsys.readouterr().out
    report = json.loads((out / "validation.json").read_text())
    for label in ("initial", "repaired"):
        row = report[label]
        line = next(line for line in printed.splitlines() if line.strip().startswith(f"{label}:"))
        lo, hi = row["cpu"]["failure_rate_ci95"]
        assert f"cpu failure rate {row['cpu']['failure_rate']:.4g} [{lo:.4g}, {hi:.4g}]" in line, line
        assert f"class agreement {row['class_agreement']:.4g}" in line
        failed = row["class_agreement_per_class"]["failed"]
        assert f"failed: cpu {failed['cpu_count']}, mjx {failed['mjx_count']}" in printed
    assert printed.strip().splitlines()[-1] == f"written to {out / 'validation.json'}"


# -- 7: fields add to the defaults; MJCF syntax errors name the file; plurals ------------------------------


def test_fields_add_to_the_default_state_and_errors_name_the_file(tmp_path):
    system = mrx.build(PENDULUM, **_kw(fields=("xpos", "site_xpos")))  # the default observe reads qpos and qvel
    assert system.fields == ("qpos", "qvel", "time", "xpos", "site_xpos")
    broken = tmp_path / "broken.xml"
    broken.write_text(PENDULUM.replace("</mujoco>", ""))
    with pytest.raises(ProblemError, match=rf"MuJoCo cannot compile {re.escape(str(broken))}: XML"):
        mrx.build(str(broken), **_kw())
    with pytest.raises(ProblemError, match=r"MuJoCo cannot compile the MJCF string: XML"):
        mrx.build(PENDULUM.replace("</mujoco>", ""), **_kw())
    with pytest.raises(ProblemError, match=r"no body named 'cart'; its named bodies: world, pole"):
        mrx.build(PENDULUM, **_kw(perturbations=[mrx.body_mass("cart", mr.priors.SmoothUniform(0.7, 1.3, ()))]))


# -- 3: bodies, sites and sensors by name ----------------------------------------------------------------


def test_names_the_model_lacks_are_refused_when_the_system_is_built():
    with pytest.raises(
        ProblemError, match=r"traj\.body\('hand'\)\.xpos: the model has no body named 'hand'; its named bodies: world, pole"
    ):
        mrx.build(PENDULUM, **_kw(cost=lambda tr: jnp.max(tr.body("hand").xpos[:, 2])))
    with pytest.raises(ProblemError, match=r"traj\.sensor\('touch'\): the model has no sensor named 'touch'; its named sensors: angle"):
        mrx.build(PENDULUM, **_kw(margin=lambda tr: jnp.max(tr.sensor("touch")) - 1.0))
    with pytest.raises(ProblemError, match=r"traj\.site\('tip'\)\.xvel: a site has xpos, xmat"):
        mrx.build(PENDULUM, **_kw(outcome=lambda tr: jnp.int32(tr.site("tip").xvel[0, 0] > 0), outcomes=("a", "b")))


def test_named_quantities_are_recorded_on_both_back_ends():
    """The tip site, the pole body and the angle sensor by name, on MJX and on CPU MuJoCo: each is MuJoCo's
    value of the state at the start of the control step (qpos one step behind traj.qpos), and the two
    back ends agree."""
    from mjx_robust.mjx import cpu

    system = mrx.build(
        PENDULUM,
        **_kw(
            cost=lambda tr: jnp.max(tr.site("tip").xpos[:, 0]) + 0.0 * jnp.sum(tr.body("pole").xquat),
            margin=lambda tr: jnp.max(jnp.abs(tr.sensor("angle"))) - 0.3,
        ),
    )
    assert {r.key for r in system.named_records} == {"site:tip:xpos", "body:pole:xquat", "sensor:angle:value"}
    ys = cpu.sample_exogenous(system, jax.random.key(1), 3)
    x = jnp.asarray([0.5, 0.1])
    t_cpu, t_mjx = cpu.cpu_trajectories(system, x, ys), cpu.mjx_trajectories(system, x, ys)
    theta0 = np.asarray([system.initial_qpos_qvel(np, {k: v[i] for k, v in ys.items()})[0][0] for i in range(3)])
    before = np.concatenate([theta0[:, None], t_cpu.qpos[:, :-1, 0]], axis=1)  # the angle at the start of each step
    assert np.max(np.abs(before)) > 0.05
    assert np.allclose(t_cpu.sensor("angle")[..., 0], before, atol=1e-9)
    tip = np.stack([0.5 * np.sin(before), np.zeros_like(before), 1.0 + 0.5 * np.cos(before)], axis=-1)
    assert np.allclose(t_cpu.site("tip").xpos, tip, atol=1e-9)
    quat = np.stack([np.cos(before / 2), 0 * before, np.sin(before / 2), 0 * before], axis=-1)
    assert np.allclose(t_cpu.body("pole").xquat, quat, atol=1e-9)
    for get in (lambda t: t.site("tip").xpos, lambda t: t.body("pole").xquat, lambda t: t.sensor("angle")):
        assert get(t_mjx).shape == get(t_cpu).shape and np.allclose(get(t_mjx), get(t_cpu), atol=1e-4)
    with pytest.raises(ProblemError, match=r"traj\.body\('pole'\)\.xpos was not recorded"):
        _ = t_cpu.body("pole").xpos
