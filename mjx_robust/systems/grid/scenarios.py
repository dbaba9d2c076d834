"""``grid-14`` and ``grid-57``: AC dispatch that stays within limits when transmission lines fail.

The paper's power-grid environment (appendix "AC Power Flow Problem Definition")
on the IEEE 14- and 57-bus cases from MATPOWER (as PYPOWER ships them):

* design ``x`` (dict, p.u.): generator real-power set-points ``gen_p``, voltage
  set-points ``gen_v`` at the slack and PV buses, dispatchable loads ``load_p``,
  ``load_q`` (down to ``1 - load_dispatchability`` of nominal); prior: smoothed
  uniform on the case's limits. 14-bus: 5 + 5 + 11 + 11 = 32; 57-bus: 7 + 7 + 42 + 42 = 98.
* exogenous ``y``: one state per line (20 / 80), admittance ``sigmoid(y) Y_nom``,
  ``y ~ N(mu, s^2)`` with ``P(y < 0) = line_failure_prob`` (paper 0.05, reference 0.01).
* cost: the paper's ``c_g`` -- generation cost (``gencost``, in ``cost_unit`` $/h) plus the
  unserved load charged at ``shed_price`` / ``shed_price_q`` (100 per p.u., i.e. $10,000 per
  MWh not served at the default unit; 0 gives the older cost without a load term, in which
  shedding load *lowered* J) -- plus ``penalty`` times the hinge violations of generator P and
  Q limits, load limits and bus voltage limits (see :mod:`mjx_robust.systems.grid.dispatch`).
  A power flow that does not converge costs ``nonconverged_cost`` (+inf: rejected by MCMC, a
  failure in the stress test).
* failure (a predicate on the cost's outputs): the power flow does not converge, or the total
  constraint violation is at least ``failure_violation`` p.u. (0.01 p.u. = 1 MW / 1 MVAr /
  0.01 p.u. of voltage by default); margin ``violation - failure_violation``. ``failure_level``
  (``c_g,max + penalty * failure_violation``, ``c_g,max`` bounding c_g over the design box) is
  kept as the cost scale: ``J`` at or above it implies the predicate.
* run configuration: the paper's Table "Hyperparameters", with tempering ``lambda_k = 1 -
  exp(-5 t_k)`` on (the table lists it; the reference left it off for power: ``--set
  tempering=0``). grid-57 departs from the paper's tau_x = 1e-6 (design acceptance 0.1-0.3 %:
  the design chains do not move, ``benchmarks/grid/README.md``): tau_x = 1e-7 and the mean over
  designs as a failure's score (``failure_aggregate = mean``), with which seed 0 converged;
  ``--set step_size_design=1e-6 --set failure_aggregate=min`` is the paper's.

The power flow runs in JAX's default float (float32 unless ``JAX_ENABLE_X64=1``);
float32 is accurate to about 1e-5 p.u., ample for the cost (see
``benchmarks/grid/README.md``).
"""

from __future__ import annotations

from mjx_robust.config import SMOKE_RUN
from mjx_robust.scenarios import ScenarioSpec
from mjx_robust.systems.grid.setup import GridParams, case_data, dims, dispatch_problem, make_problem

__all__ = ["SCENARIOS", "GridParams", "make_problem", "dispatch_problem", "case_data"]


def _signature(scenario):
    """Which lines are out: 1 for a line whose state y_l < 0 (admittance below half its nominal)."""
    del scenario

    def label(x, y, outputs):
        del x, outputs
        return (y < 0).astype("int32")

    return label


def _run(step_size_failure: float, **extra) -> dict:
    return {
        "rounds": 100,  # K
        "substeps": 10,  # M
        "n_designs": 10,
        "n_failures": 10,
        "step_size_design": 1e-6,  # tau_x (p.u. set-points)
        "step_size_failure": step_size_failure,  # tau_y
        "quench_rounds": 10,  # n_q
        "tempering": 5.0,  # the paper's table (the reference leaves it off for power)
        "stress_samples": 100_000,
        **extra,
    }


FAILURE = "limit violations of >= 0.01 p.u. in total, or a power flow that does not converge"

SMOKE = {**SMOKE_RUN, "n_failures": 3, "quench_rounds": 1, "before_rounds": 2}

SCENARIOS = [
    ScenarioSpec(
        name="grid-14",
        description="AC dispatch on IEEE 14-bus under line failures (gen P/|V|, loads P/Q; one state per line)",
        failure=FAILURE,
        params=GridParams(case="case14"),
        make_problem=make_problem,
        dims=dims,
        run=_run(1e-2),
        record="mjx_robust.systems.grid.record:record",
        validate="mjx_robust.systems.grid.validate:validate",
        smoke=SMOKE,
        signature=_signature,
    ),
    ScenarioSpec(
        name="grid-57",
        description="AC dispatch on IEEE 57-bus under line failures (gen P/|V|, loads P/Q; one state per line)",
        failure=FAILURE,
        params=GridParams(case="case57"),
        make_problem=make_problem,
        dims=dims,
        # tau_y: the paper gives 1e-2 or 1e-3 for 57 buses; 1e-2 left MALA's failure chains at 3-4 %
        # acceptance here (measured, 2 seeds), so 1e-3
        # tau_x = 1e-7 and the mean over designs: at the paper's 1e-6 the design chains do not move
        run=_run(1e-3, step_size_design=1e-7, failure_aggregate="mean"),
        record="mjx_robust.systems.grid.record:record",
        validate="mjx_robust.systems.grid.validate:validate",
        smoke=SMOKE,
        signature=_signature,
        paper_departures={
            "step_size_design": (1e-6, "at 1e-6 the design chains accept 0.1-0.3 % of moves and do not move (benchmarks/grid/README.md)"),
            "step_size_failure": (
                1e-2,
                "the paper's table gives 1e-2 (REFERENCE.md: 1e-2 or 1e-3); at 1e-2 MALA's failure chains accepted 3-4 % of moves (2 seeds)",
            ),
            "failure_aggregate": (
                "min",
                "with the mean over designs as a failure's score (and tau_x 1e-7) seed 0 converged (benchmarks/grid/README.md)",
            ),
        },
    ),
]
