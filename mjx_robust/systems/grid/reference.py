"""PYPOWER as the independent reference: the same operating point as a MATPOWER case for ``runpf``.

A line multiplier ``s`` in (0, 1] is expressed exactly in MATPOWER data by scaling
the branch: ``r/s, x/s`` (series admittance ``s/(r + jx)``) and ``b s`` (charging),
tap and shift unchanged; ``s = 0`` is ``BR_STATUS = 0``. So a fractional line state
is a plain case that ``runpf`` solves with its own code.
"""

from __future__ import annotations

import contextlib
import copy
import io
from collections.abc import Mapping
from typing import Any

import numpy as np

from mjx_robust.systems.grid.case import BRANCH, BUS, GEN, Network

__all__ = ["operating_case", "runpf_quiet", "reference_evaluation"]


def operating_case(case: Mapping[str, Any], net: Network, line_states=None, *, pg=None, vg=None, pd=None, qd=None) -> dict:
    """A copy of ``case`` with set-points (p.u., full-length as in ``set_points``) and line states applied."""
    out = {k: (np.array(v, dtype=float, copy=True) if isinstance(v, np.ndarray) else copy.deepcopy(v)) for k, v in case.items()}
    base = net.base_mva
    if pg is not None:
        out["gen"][net.gen_rows, GEN.PG] = np.asarray(pg, dtype=float) * base
    if vg is not None:
        vg = np.asarray(vg, dtype=float)
        for bus, value in zip(net.vc, vg):
            out["gen"][net.gen_rows[net.gen_bus == bus], GEN.VG] = value
    if pd is not None:
        out["bus"][:, BUS.PD] = np.asarray(pd, dtype=float) * base
    if qd is not None:
        out["bus"][:, BUS.QD] = np.asarray(qd, dtype=float) * base
    if line_states is not None:
        s = np.asarray(line_states, dtype=float)
        rows = net.line_rows
        br = out["branch"]
        off = s <= 0
        on = ~off
        br[rows[off], BRANCH.STATUS] = 0
        br[rows[on], BRANCH.R] = br[rows[on], BRANCH.R] / s[on]
        br[rows[on], BRANCH.X] = br[rows[on], BRANCH.X] / s[on]
        br[rows[on], BRANCH.B] = br[rows[on], BRANCH.B] * s[on]
    return out


def runpf_quiet(case: Mapping[str, Any], **options: Any) -> tuple[dict, bool]:
    """PYPOWER ``runpf`` with all output silenced (Newton, Q limits not enforced)."""
    from pypower.api import ppoption, runpf

    opt = ppoption(VERBOSE=0, OUT_ALL=0, PF_ALG=1, ENFORCE_Q_LIMS=0, **options)
    with contextlib.redirect_stdout(io.StringIO()):
        result, success = runpf(case, opt)
    return result, bool(success)


def reference_evaluation(problem, case: Mapping[str, Any], x: Mapping[str, Any], line_states) -> dict[str, Any]:
    """The dispatch cost of ``x`` under ``line_states``, with the flow solved by PYPOWER (float64 numpy)."""
    net = problem.network
    pg, vg, pd, qd = problem.set_points_numpy(x)
    res, ok = runpf_quiet(operating_case(case, net, line_states, pg=pg, vg=vg, pd=pd, qd=qd))
    base = net.base_mva
    vm = res["bus"][:, BUS.VM]
    gen_p = res["gen"][net.gen_rows, GEN.PG] / base if problem.slack_model == "generator" else pg
    gen_q = res["gen"][net.gen_rows, GEN.QG] / base

    def hinge(u, lo, hi):
        return np.maximum(u - hi, 0.0) + np.maximum(lo - u, 0.0)

    (lp_lo, lq_lo), (lp_hi, lq_hi) = problem._load_lo, problem._load_hi
    violation = (
        hinge(gen_p, net.pmin, net.pmax).sum()
        + hinge(gen_q, net.qmin, net.qmax).sum()
        + hinge(pd, lp_lo, lp_hi).sum()
        + hinge(qd, lq_lo, lq_hi).sum()
        + hinge(vm, net.vmin, net.vmax).sum()
    )
    mw = gen_p * base
    gen_cost = sum(float(np.polynomial.polynomial.polyval(mw[g], net.cost_poly[g])) for g in range(net.n_gen)) / problem.unit
    gen_cost += problem.shed_price * float(np.sum(np.abs(net.pd) - np.abs(pd))) + problem.shed_price_q * float(
        np.sum(np.abs(net.qd) - np.abs(qd))
    )  # unserved load (see dispatch.py)
    cost = gen_cost + problem.penalty * violation if ok else problem.nonconverged_cost
    return {
        "cost": float(cost),
        "generation_cost": gen_cost,
        "violation": float(violation),
        "converged": ok,
        "vm": vm,
        "va": np.deg2rad(res["bus"][:, BUS.VA]),
        "gen_p": gen_p,
        "gen_q": gen_q,
    }
