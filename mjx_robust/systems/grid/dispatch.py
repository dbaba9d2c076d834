"""Security-constrained AC dispatch: the design vector, its bounds, and the cost under line states.

The paper's problem (appendix "AC Power Flow Problem Definition"). The design
``x`` is a dict of p.u. arrays::

    gen_p   real-power set-point of each in-service generator whose PMIN < PMAX
    gen_v   |V| set-point of each voltage-controlled bus (slack and PV buses)
    load_p  real demand of each bus with PD != 0, dispatchable down to (1 - d) PD
    load_q  reactive demand of each bus with QD != 0, likewise

case14: 5 + 5 + 11 + 11 = 32; case57: 7 + 7 + 42 + 42 = 98 (the paper's counts: every
generator is at its own bus and every load bus has both PD and QD). The exogenous
``y`` is one real state per in-service line; the line's admittance (its whole pi
model) is ``sigmoid(y_l) Y_nom``, and ``y_l < 0`` (admittance below half) counts as
a failed line.

The cost is the paper's equation::

    J = c_g + L (v(P_g) + v(Q_g) + v(P_l) + v(Q_l) + v(|V|)),
    c_g = sum_g gencost_g(P_g) + c_P sum_l (|PD_l| - |P_l|) + c_Q sum_l (|QD_l| - |Q_l|),
    v(u; lo, hi) = sum [u - hi]_+ + [lo - u]_+          (p.u.)

with ``c_g`` in units of ``cost_unit`` $/h (default ``baseMVA^2 = 10^4`` $/h, which makes
the coefficients act on p.u. powers, as in the reference code): the ``gencost``
polynomials (model 2) of the generators' real outputs plus the **unserved load**, the
nominal demand ``PD``, ``QD`` less the dispatched ``P_l``, ``Q_l`` (p.u.), charged at
``shed_price`` (real, ``c_P``) and ``shed_price_q`` (reactive, ``c_Q``) per p.u. So c_g is a
function of P_g, P_l and Q_l, as the paper says. The default price, 100 per p.u. of real
load shed, is $10,000 per MWh unserved at ``baseMVA = 100`` and the default unit (1 p.u. =
100 MW for an hour = 100 x 10^4 $) -- a usual value-of-lost-load figure and the same
weight per p.u. as the constraint penalty L; reactive load is charged at the same price per
p.u. Without it, cutting load *lowered* J (the slack generator makes less, and violations
shrink): at the case dispatch dJ/dP_l = +12 to +22 per p.u. on case14 and +1 to +52 on
case57 (dJ/dQ_l up to +108 where a voltage limit is active); with the price every load
increase that stays within limits is cheaper than shedding it (see ``tests/test_grid_scenario.py``). Generator Q limits are
not enforced in the solve (MATPOWER's ``runpf`` default, ``ENFORCE_Q_LIMS = 0``):
a PV bus keeps its voltage and any Q beyond the limits is penalised here.

Slack models (``slack_model``):

* ``"generator"`` (default; MATPOWER's ``runpf``): the slack bus's first generator
  supplies whatever balances the network (losses included); its P enters ``c_g``
  and its P limits are penalised. Its entry in ``gen_p`` is then not used (kept so
  the design has the paper's size, the prior still bounds it).
* ``"grid"`` (the reference code's reading of the paper's "connection to the rest of
  the grid"): every generator produces its set-point and the slack injection is an
  external connection, free and unbounded; only its reactive part is charged to the
  slack generator's Q limits.

A power flow that does not converge (a mismatch above the tolerance after
``max_iter`` Newton steps, or a non-finite state) gives ``J = nonconverged_cost``
(default ``+inf``: the MCMC rejects it, the stress test counts it as a failure).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_robust import priors
from mjx_robust.errors import CaseDataError, ConfigError
from mjx_robust.systems.grid.case import Network
from mjx_robust.systems.grid.powerflow import PowerFlowResult, PowerFlowSolver, branch_flows, solve_dispatch

__all__ = ["DispatchProblem", "SLACK_MODELS", "line_state_prior", "line_failure_mean"]

SLACK_MODELS = ("generator", "grid")
DESIGN_KEYS = ("gen_p", "gen_v", "load_p", "load_q")


def line_failure_mean(p_fail: float) -> float:
    """Mean of a unit Gaussian with ``P(y < 0) = p_fail``: ``Phi^-1(1 - p_fail)``."""
    if not 0 < p_fail < 1:
        raise ConfigError(f"line failure probability must be in (0, 1); got {p_fail}")
    from scipy.stats import norm

    return float(norm.ppf(1.0 - p_fail))


def line_state_prior(n_line: int, p_fail: float, scale: float = 1.0) -> priors.Normal:
    """Independent ``N(mu, scale^2)`` line states with ``P(y_l < 0) = p_fail``."""
    return priors.Normal(scale * line_failure_mean(p_fail), scale, shape=(n_line,))


def _range(nominal: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    a, b = nominal, fraction * nominal
    return np.minimum(a, b), np.maximum(a, b)


@dataclasses.dataclass(frozen=True, eq=False)
class DispatchProblem:
    """The dispatch cost of one network; builds the design prior and evaluates ``J(x, y)``.

    Args:
      network: from :func:`~mjx_robust.systems.grid.load_case` (needs ``gencost``).
      penalty: ``L``, per p.u. of constraint violation.
      load_dispatchability: ``d``: loads may be cut to ``(1 - d)`` of nominal.
      cost_unit: $/h per unit of ``c_g``.
      slack_model: ``"generator"`` or ``"grid"`` (module docstring).
      nonconverged_cost: ``J`` of a power flow that does not converge.
      shed_price, shed_price_q: ``c_P``, ``c_Q``: cost units per p.u. of real / reactive load
        not served (the scenarios use 100; 0 here keeps the bare generation cost).
      max_iter, tol: Newton limits (tol ``None``: the dtype's default).
      prior_sharpness: wall steepness of the smoothed uniform design prior.
    """

    network: Network
    penalty: float = 100.0
    load_dispatchability: float = 0.3
    cost_unit: float | None = None
    slack_model: str = "generator"
    nonconverged_cost: float = math.inf
    shed_price: float = 0.0
    shed_price_q: float = 0.0
    max_iter: int = 20
    tol: float | None = None
    prior_sharpness: float = 50.0

    def __post_init__(self):
        net = self.network
        if net.cost_poly is None:
            raise CaseDataError(f"{net.name}: the dispatch cost needs a gencost table")
        if self.slack_model not in SLACK_MODELS:
            raise ConfigError(f"slack_model must be one of {', '.join(SLACK_MODELS)}; got {self.slack_model!r}")
        if not 0 <= self.load_dispatchability < 1:
            raise ConfigError(f"load_dispatchability must be in [0, 1); got {self.load_dispatchability}")
        if not (math.isfinite(self.penalty) and self.penalty >= 0):
            raise ConfigError(f"penalty must be finite and >= 0; got {self.penalty}")
        for name in ("shed_price", "shed_price_q"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ConfigError(f"{name} must be finite and >= 0; got {getattr(self, name)}")
        if self.cost_unit is not None and not (math.isfinite(self.cost_unit) and self.cost_unit > 0):
            raise ConfigError(f"cost_unit must be finite and > 0; got {self.cost_unit}")
        frac = 1.0 - self.load_dispatchability
        lp_lo, lp_hi = _range(net.pd, frac)
        lq_lo, lq_hi = _range(net.qd, frac)
        gp = np.flatnonzero(net.pmax > net.pmin)
        lp = np.flatnonzero(lp_hi > lp_lo)
        lq = np.flatnonzero(lq_hi > lq_lo)
        vc_lo, vc_hi = net.vmin[net.vc], net.vmax[net.vc]
        if np.any(vc_hi <= vc_lo):
            b = int(net.vc[np.flatnonzero(vc_hi <= vc_lo)[0]])
            raise CaseDataError(f"{net.name}: bus {net.bus_ids[b]} has VMIN = VMAX; its voltage set-point cannot be a design variable")
        put = object.__setattr__
        put(self, "gen_p_index", gp)  # rows of the in-service generator arrays
        put(self, "load_p_index", lp)  # bus indices
        put(self, "load_q_index", lq)
        put(
            self,
            "bounds",
            {
                "gen_p": (net.pmin[gp], net.pmax[gp]),
                "gen_v": (vc_lo, vc_hi),
                "load_p": (lp_lo[lp], lp_hi[lp]),
                "load_q": (lq_lo[lq], lq_hi[lq]),
            },
        )
        put(self, "_load_lo", (lp_lo, lq_lo))
        put(self, "_load_hi", (lp_hi, lq_hi))
        put(self, "solver", PowerFlowSolver(net, max_iter=self.max_iter, tol=self.tol))

    # -- design vector -------------------------------------------------------------------
    @property
    def unit(self) -> float:
        return self.network.base_mva**2 if self.cost_unit is None else float(self.cost_unit)

    def design_sizes(self) -> dict[str, int]:
        return {k: int(self.bounds[k][0].size) for k in DESIGN_KEYS}

    def design_prior(self) -> priors.Joint:
        return priors.Joint(
            {k: priors.SmoothUniform(lo, hi, sharpness=self.prior_sharpness) for k, (lo, hi) in self.bounds.items() if lo.size}
        )

    def nominal_design(self) -> dict[str, np.ndarray]:
        """The case's own dispatch, clipped into the design bounds (float32)."""
        net = self.network
        values = {
            "gen_p": net.pg0[self.gen_p_index],
            "gen_v": net.vm_set0,
            "load_p": net.pd[self.load_p_index],
            "load_q": net.qd[self.load_q_index],
        }
        return {k: np.clip(v, *self.bounds[k]).astype(np.float32) for k, v in values.items() if v.size}

    def set_points(self, x: dict[str, Any], dtype):
        """Full-length ``(pg, vg, pd, qd)`` arrays from a design dict."""
        net = self.network

        def part(key, base, index):
            base = jnp.asarray(base, dtype)
            if key not in x or index.size == 0:
                return base
            # static gather from concat(base, x): position of each entry
            where = np.arange(base.size)
            where[index] = base.size + np.arange(index.size)
            return jnp.concatenate([base, jnp.asarray(x[key], dtype)])[where]

        pg = part("gen_p", net.pg0, self.gen_p_index)
        vg = jnp.asarray(x["gen_v"], dtype) if "gen_v" in x else jnp.asarray(net.vm_set0, dtype)
        pd = part("load_p", net.pd, self.load_p_index)
        qd = part("load_q", net.qd, self.load_q_index)
        return pg, vg, pd, qd

    def set_points_numpy(self, x: dict[str, Any]) -> tuple[np.ndarray, ...]:
        """``set_points`` in float64 numpy (for the PYPOWER reference and for drawing)."""
        net = self.network
        pg, pd, qd = net.pg0.copy(), net.pd.copy(), net.qd.copy()
        vg = np.asarray(x["gen_v"], dtype=float) if "gen_v" in x else net.vm_set0.copy()
        for key, arr, index in (("gen_p", pg, self.gen_p_index), ("load_p", pd, self.load_p_index), ("load_q", qd, self.load_q_index)):
            if key in x and index.size:
                arr[index] = np.asarray(x[key], dtype=float)
        return pg, vg, pd, qd

    # -- evaluation ---------------------------------------------------------------------
    def line_multipliers(self, y):
        return jax.nn.sigmoid(jnp.asarray(y, self.solver.dtype))

    def evaluate(self, x: dict[str, Any], y, line_states=None) -> dict[str, Any]:
        """Everything about one operating point: the flow, the cost and its parts.

        ``y``: line states (admittance ``sigmoid(y)``); or pass ``line_states``
        (multipliers in [0, 1]) directly and ``y=None``.
        """
        net, dt = self.network, self.solver.dtype
        s = self.line_multipliers(y) if line_states is None else jnp.asarray(line_states, dt)
        pg, vg, pd, qd = self.set_points(x, dt)
        pf: PowerFlowResult = solve_dispatch(self.solver, s, pg, vg, pd, qd)
        gen_p = pf.gen_p if self.slack_model == "generator" else pg
        gen_q = pf.gen_q

        def hinge(u, lo, hi):
            return jax.nn.relu(u - jnp.asarray(hi, dt)) + jax.nn.relu(jnp.asarray(lo, dt) - u)

        lp_lo, lq_lo = self._load_lo
        lp_hi, lq_hi = self._load_hi
        parts = {
            "gen_p": jnp.sum(hinge(gen_p, net.pmin, net.pmax)),
            "gen_q": jnp.sum(hinge(gen_q, net.qmin, net.qmax)),
            "load_p": jnp.sum(hinge(pd, lp_lo, lp_hi)),
            "load_q": jnp.sum(hinge(qd, lq_lo, lq_hi)),
            "voltage": jnp.sum(hinge(pf.vm, net.vmin, net.vmax)),
        }
        violation = sum(parts.values())
        unserved_p = jnp.sum(jnp.abs(jnp.asarray(net.pd, dt)) - jnp.abs(pd))
        unserved_q = jnp.sum(jnp.abs(jnp.asarray(net.qd, dt)) - jnp.abs(qd))
        shed_cost = self.shed_price * unserved_p + self.shed_price_q * unserved_q
        gen_cost = self.generation_cost(gen_p) + shed_cost
        total = gen_cost + self.penalty * violation
        cost = jnp.where(pf.converged, total, jnp.asarray(self.nonconverged_cost, dt))
        return {
            "cost": cost,
            "generation_cost": gen_cost,
            "shed_cost": shed_cost,
            "unserved_load": (unserved_p, unserved_q),
            "violation": violation,
            "converged": pf.converged,
            "violations": parts,
            "gen_p": gen_p,
            "gen_q": gen_q,
            "line_states": s,
            "flow": pf,
        }

    def generation_cost(self, gen_p_pu) -> jax.Array:
        """Sum of the gencost polynomials at ``gen_p_pu`` (p.u.; the polynomials take MW), in ``cost_unit``."""
        net = self.network
        dt = gen_p_pu.dtype
        mw = gen_p_pu * net.base_mva
        poly = np.asarray(net.cost_poly)  # lowest order first
        total = jnp.zeros_like(mw)
        for k in range(poly.shape[1] - 1, -1, -1):  # Horner (no 0**0 in the derivative)
            total = total * mw + jnp.asarray(poly[:, k], dt)
        return jnp.sum(total) / jnp.asarray(self.unit, dt)

    def max_generation_cost(self) -> float:
        """An upper bound of ``c_g`` over the design box: each generator's cost maximised over [PMIN, PMAX],
        plus the price of shedding every load to its lower bound."""
        net = self.network
        frac = self.load_dispatchability
        total = self.unit * (
            self.shed_price * frac * float(np.sum(np.abs(net.pd))) + self.shed_price_q * frac * float(np.sum(np.abs(net.qd)))
        )
        for g in range(net.n_gen):
            grid = np.linspace(net.pmin[g], net.pmax[g], 1001) * net.base_mva
            total += float(np.max(np.polynomial.polynomial.polyval(grid, net.cost_poly[g])))
        return total / self.unit

    def cost(self, x, y) -> jax.Array:
        """``J(x, y)`` as a scalar."""
        return self.evaluate(x, y)["cost"]

    def line_loading(self, result: dict[str, Any]) -> jax.Array:
        """Apparent power through each line (max of both ends, p.u.)."""
        pf = result["flow"]
        pf_, qf, pt, qt = branch_flows(self.network, pf.vm, pf.va, result["line_states"])
        return jnp.maximum(jnp.hypot(pf_, qf), jnp.hypot(pt, qt))
