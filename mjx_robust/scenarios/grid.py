"""``grid-14`` and ``grid-57``: AC dispatch that stays within limits when transmission lines fail.

The paper's power-grid environment (appendix "AC Power Flow Problem Definition")
on the IEEE 14- and 57-bus cases from MATPOWER (as PYPOWER ships them):

* design ``x`` (dict, p.u.): generator real-power set-points ``gen_p``, voltage
  set-points ``gen_v`` at the slack and PV buses, dispatchable loads ``load_p``,
  ``load_q`` (down to ``1 - load_dispatchability`` of nominal); prior: smoothed
  uniform on the case's limits. 14-bus: 5 + 5 + 11 + 11 = 32; 57-bus: 7 + 7 + 42 + 42 = 98.
* exogenous ``y``: one state per line (20 / 80), admittance ``sigmoid(y) Y_nom``,
  ``y ~ N(mu, s^2)`` with ``P(y < 0) = line_failure_prob`` (paper 0.05, reference 0.01).
* cost: generation cost (``gencost``, in ``cost_unit`` $/h) plus ``penalty`` times the
  hinge violations of generator P and Q limits, load limits and bus voltage limits
  (see :mod:`mjx_robust.grid.dispatch`). A power flow that does not converge costs
  ``nonconverged_cost`` (+inf: rejected by MCMC, a failure in the stress test).
* failure: ``J >= c_g,max + penalty * failure_violation`` where ``c_g,max`` bounds the
  generation cost over the design box; so a failure has a total constraint
  violation of at least ``failure_violation`` p.u. (0.01 p.u. = 1 MW / 1 MVAr /
  0.01 p.u. of voltage by default), and usually more.

The power flow runs in JAX's default float (float32 unless ``JAX_ENABLE_X64=1``);
float32 is accurate to about 1e-5 p.u., ample for the cost (see
``benchmarks/grid.md``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from functools import lru_cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust.errors import ConfigError
from mjx_robust.grid.case import Network, load_case
from mjx_robust.grid.dispatch import SLACK_MODELS, DispatchProblem, line_state_prior
from mjx_robust.grid.layout import spring_layout
from mjx_robust.problem import Problem
from mjx_robust.scenarios.base import Artifacts, Scenario, ScenarioSpec

__all__ = ["SCENARIOS", "make_problem", "dispatch_problem", "case_data"]


def case_data(name: str) -> dict:
    """A MATPOWER case from PYPOWER by name (``case14``, ``case57``, ``case118``, ...)."""
    import pypower.api

    if not re.fullmatch(r"case\w+", name) or not callable(getattr(pypower.api, name, None)):
        known = sorted(n for n in dir(pypower.api) if re.fullmatch(r"case\w+", n) and n != "caseformat")
        raise ConfigError(f"unknown MATPOWER case {name!r}; PYPOWER ships: {', '.join(known)}")
    return getattr(pypower.api, name)()


@lru_cache(maxsize=8)
def _network(name: str) -> Network:
    return load_case(case_data(name), name=name)


def dispatch_problem(params: Mapping[str, Any]) -> DispatchProblem:
    """The :class:`DispatchProblem` a parameter set describes."""
    if params["slack_model"] not in SLACK_MODELS:
        raise ConfigError(f"slack_model must be one of {', '.join(SLACK_MODELS)}; got {params['slack_model']!r}")
    tol = float(params["pf_tol"])
    return DispatchProblem(
        _network(str(params["case"])),
        penalty=float(params["penalty"]),
        load_dispatchability=float(params["load_dispatchability"]),
        cost_unit=float(params["cost_unit"]),
        slack_model=str(params["slack_model"]),
        nonconverged_cost=float(params["nonconverged_cost"]),
        max_iter=int(params["pf_max_iter"]),
        tol=tol if tol > 0 else None,
    )


def make_problem(params: Mapping[str, Any]) -> Problem:
    dispatch = dispatch_problem(params)
    p_fail = float(params["line_failure_prob"])
    scale = float(params["line_state_scale"])
    if not (math.isfinite(scale) and scale > 0):
        raise ConfigError(f"line_state_scale must be > 0; got {scale}")
    delta = float(params["failure_violation"])
    if not (math.isfinite(delta) and delta > 0):
        raise ConfigError(f"failure_violation must be > 0 (p.u.); got {delta}")
    net = dispatch.network
    level = dispatch.max_generation_cost() + dispatch.penalty * delta

    def cost(x, y):
        # the engine runs float32; under JAX_ENABLE_X64 the power flow itself runs in float64
        return dispatch.cost(x, y).astype(jnp.float32)

    return Problem(
        cost=cost,
        design_prior=dispatch.design_prior(),
        failure_prior=line_state_prior(net.n_line, p_fail, scale),
        failure_level=level,
        name=f"grid-{net.n_bus}",
    )


# -- drawing --------------------------------------------------------------------------------------
def _snapshot_fn(dispatch: DispatchProblem):
    """One compiled function giving what a drawing needs, for a design and line multipliers."""

    def snapshot(x, s):
        r = dispatch.evaluate(x, None, s)
        return {
            "cost": r["cost"],
            "generation_cost": r["generation_cost"],
            "violation": r["violation"],
            "violations": r["violations"],
            "vm": r["flow"].vm,
            "converged": r["flow"].converged,
            "iterations": r["flow"].iterations,
            "loading": dispatch.line_loading(r),
        }

    return jax.jit(snapshot)


def _draw(prefix: str, dispatch: DispatchProblem, snapshot, pos: np.ndarray, x, y, label: str) -> None:
    import rerun as rr

    from mjx_robust.recording import cost_colors

    net = dispatch.network
    ones = np.ones(net.n_line, dtype=np.float32)
    s = ones if y is None else (1.0 / (1.0 + np.exp(-np.asarray(y, dtype=np.float64)))).astype(np.float32)
    intact = jax.device_get(snapshot(x, ones))
    result = jax.device_get(snapshot(x, s))
    loading = np.asarray(result["loading"], dtype=float)
    rated = (net.rate_a > 0) & (net.rate_a < 9000)  # MATPOWER's 9900 means "no rating"
    reference = max(float(np.max(intact["loading"])), 1e-9)
    ratio = np.where(rated, loading * net.base_mva / np.where(rated, net.rate_a, 1.0), loading / reference)
    failed = s < 0.5
    strips = np.stack([pos[net.line_from], pos[net.line_to]], axis=1)
    colors = cost_colors(ratio, lo=0.0, hi=max(1.0, float(np.nanmax(ratio))))
    colors[failed] = (90, 90, 90)
    radii = np.where(failed, 0.002, 0.004 + 0.004 * np.clip(ratio, 0, 2))
    labels = [
        f"{net.bus_ids[a]}-{net.bus_ids[b]} {'FAILED ' if bad else ''}s={sv:.2f} loading={r:.2f}"
        for a, b, bad, sv, r in zip(net.line_from, net.line_to, failed, s, ratio)
    ]
    rr.log(f"{prefix}/lines", rr.LineStrips2D(strips, colors=colors, radii=radii, labels=labels, show_labels=False))
    vm = np.asarray(result["vm"], dtype=float)
    over = np.maximum(vm - net.vmax, 0) + np.maximum(net.vmin - vm, 0)
    bus_colors = np.where(over[:, None] > 1e-6, np.array([230, 40, 40]), np.array([40, 160, 70])).astype(np.uint8)
    is_gen = np.zeros(net.n_bus, dtype=bool)
    is_gen[net.gen_bus] = True
    rr.log(
        f"{prefix}/buses",
        rr.Points2D(
            pos,
            colors=bus_colors,
            radii=np.where(is_gen, 0.02, 0.012),
            labels=[f"{b}{' G' if g else ''} |V|={v:.3f}" for b, g, v in zip(net.bus_ids, is_gen, vm)],
        ),
    )
    parts = {k: float(v) for k, v in result["violations"].items()}
    failed_names = [
        f"{net.bus_ids[a]}-{net.bus_ids[b]} (s={sv:.3f})" for a, b, sv, bad in zip(net.line_from, net.line_to, s, failed) if bad
    ]
    text = "\n".join(
        [
            f"# {label}",
            f"cost J = {float(result['cost']):.4f} (generation {float(result['generation_cost']):.4f}, "
            f"violation {float(result['violation']):.4f} p.u. x L = {dispatch.penalty:g})",
            f"power flow converged: {bool(result['converged'])} ({int(result['iterations'])} Newton iterations)",
            "violations (p.u.): " + ", ".join(f"{k} {v:.4f}" for k, v in parts.items()),
            f"failed lines (admittance below 50 %): {', '.join(failed_names) if failed_names else 'none'}",
            "line colour: loading relative to the intact network's most loaded line (blue low, red high); grey = failed",
            "bus colour: red = voltage outside [VMIN, VMAX]; large dots = generator buses",
        ]
    )
    rr.log(f"{prefix}/summary", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))


def record(scenario: Scenario, artifacts: Artifacts) -> None:
    """Draw the network for the design and each predicted failure, before and after repair.

    Entities: ``{before,after}/design/{lines,buses,summary}`` (the design on the intact
    network) and ``{before,after}/failure_{i}/...`` (the design under predicted failure i).
    """
    dispatch = dispatch_problem(scenario.params)
    snapshot = _snapshot_fn(dispatch)
    pos = spring_layout(dispatch.network)
    for stage, design, failures in (
        ("before", artifacts.initial_design, artifacts.initial_failures),
        ("after", artifacts.design, artifacts.failures),
    ):
        x = jax.tree.map(jnp.asarray, design)
        _draw(f"{stage}/design", dispatch, snapshot, pos, x, None, f"{stage} repair: design on the intact network")
        ys = np.asarray(failures)
        for i in range(ys.shape[0]):
            _draw(f"{stage}/failure_{i}", dispatch, snapshot, pos, x, ys[i], f"{stage} repair: predicted failure {i}")


# -- validation against PYPOWER -------------------------------------------------------------------
def validate(scenario: Scenario, artifacts: Artifacts, backend: str, samples: int, seed: int) -> dict:
    """Replay the initial and repaired designs with PYPOWER's ``runpf`` (``--backend pypower`` or ``cpu``).

    For the predicted failures and ``samples`` prior samples of the line states, the
    cost is recomputed from PYPOWER's solution of the same operating point (line
    multipliers as scaled branch impedances) and compared with ours.
    """
    from mjx_robust.grid.reference import reference_evaluation

    if backend not in ("pypower", "cpu"):
        raise ConfigError(f"grid scenarios validate against PYPOWER: --backend pypower (or cpu); got {backend!r}")
    problem = scenario.problem
    dispatch = dispatch_problem(scenario.params)
    case = case_data(str(scenario.params["case"]))
    prior_ys = np.asarray(jax.vmap(problem.failure_prior.sample)(jax.random.split(jax.random.key(seed), samples)))
    ours_fn = jax.jit(jax.vmap(problem.cost, in_axes=(None, 0)))
    report: dict[str, Any] = {}
    for stage, design, failures in (
        ("before", artifacts.initial_design, artifacts.initial_failures),
        ("after", artifacts.design, artifacts.failures),
    ):
        ys = np.concatenate([np.asarray(failures), prior_ys])
        ours = np.asarray(ours_fn(jax.tree.map(jnp.asarray, design), jnp.asarray(ys)), dtype=float)
        design_np = {k: np.asarray(v, dtype=float) for k, v in design.items()}
        theirs = np.array([reference_evaluation(dispatch, case, design_np, 1.0 / (1.0 + np.exp(-y)))["cost"] for y in ys.astype(float)])
        both = np.isfinite(ours) & np.isfinite(theirs)
        diff = np.abs(ours - theirs)[both]
        report[stage] = {
            "samples": int(ys.shape[0]),
            "predicted_failures": int(np.asarray(failures).shape[0]),
            "max_abs_cost_difference": float(diff.max()) if diff.size else None,
            "mean_abs_cost_difference": float(diff.mean()) if diff.size else None,
            "nonfinite_ours": int((~np.isfinite(ours)).sum()),
            "nonfinite_pypower": int((~np.isfinite(theirs)).sum()),
            "failure_rate_ours": float(np.mean(~np.isfinite(ours) | (ours >= problem.failure_level))),
            "failure_rate_pypower": float(np.mean(~np.isfinite(theirs) | (theirs >= problem.failure_level))),
        }
    return report


# -- registry -------------------------------------------------------------------------------------
def _params(case: str) -> dict[str, Any]:
    return {
        "case": case,  # MATPOWER case name in pypower.api
        "line_failure_prob": 0.05,  # P(y_l < 0) per line (paper 0.05; reference code 0.01)
        "line_state_scale": 1.0,  # std of the line state y_l
        "penalty": 100.0,  # L, per p.u. of constraint violation
        "load_dispatchability": 0.3,  # loads may be cut to 70 % of nominal
        "cost_unit": 1e4,  # $/h per unit of generation cost (baseMVA^2, as in the reference code)
        "slack_model": "generator",  # generator (MATPOWER: slack generator balances) | grid (free external connection)
        "failure_violation": 0.01,  # p.u.; failure level = max generation cost + penalty * this
        "nonconverged_cost": math.inf,  # J of a power flow that does not converge (inf: rejected)
        "pf_max_iter": 10,  # Newton iterations (MATPOWER's default)
        "pf_tol": 0.0,  # max |mismatch| p.u.; 0 = default (1e-8 in float64, 1e-4 in float32)
    }


def _run(step_size_failure: float) -> dict[str, Any]:
    return {
        "rounds": 100,  # K
        "substeps": 10,  # M
        "n_designs": 10,
        "n_failures": 10,
        "step_size_design": 1e-6,  # tau_x (p.u. set-points)
        "step_size_failure": step_size_failure,  # tau_y
        "quench_rounds": 10,  # n_q
        "tempering": 0.0,  # the reference leaves tempering off for power
        "stress_samples": 100_000,
    }


_SMOKE = {
    "rounds": 3,
    "substeps": 2,
    "n_designs": 2,
    "n_failures": 3,
    "quench_rounds": 1,
    "test_samples": 8,
    "stress_samples": 64,
    "stress_batch": 64,
    "before_rounds": 2,
}

SCENARIOS = [
    ScenarioSpec(
        name="grid-14",
        description="AC dispatch on IEEE 14-bus under line failures (x 32: gen P/|V|, loads P/Q; y 20 line states)",
        params=_params("case14"),
        run=_run(1e-2),
        make_problem=make_problem,
        record=record,
        validate=validate,
        smoke=_SMOKE,
    ),
    ScenarioSpec(
        name="grid-57",
        description="AC dispatch on IEEE 57-bus under line failures (x 98: gen P/|V|, loads P/Q; y 80 line states)",
        params=_params("case57"),
        # tau_y: the paper gives 1e-2 or 1e-3 for 57 buses; 1e-2 left MALA's failure chains at 3-4 %
        # acceptance here (measured, 2 seeds), so 1e-3
        run=_run(1e-3),
        make_problem=make_problem,
        record=record,
        validate=validate,
        smoke=_SMOKE,
    ),
]
