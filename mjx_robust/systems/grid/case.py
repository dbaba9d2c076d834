"""MATPOWER case data -> a :class:`Network` the power flow and the dispatch cost run on.

The input is a case as PYPOWER returns it (``pypower.api.case14()``): a dict with
``baseMVA``, ``bus``, ``gen``, ``branch`` and optionally ``gencost``, in MATPOWER's
column layout and units (MW, MVAr, degrees, p.u. impedances on ``baseMVA``). Bus
numbers may be any distinct positive integers, in any order; everything in the
:class:`Network` is indexed by the bus's row in the case's ``bus`` table ("bus
order"), and results come back in that order.

Modelled as MATPOWER models them (``makeYbus``, ``bustypes``, ``pfsoln``):

* each in-service branch is a pi model: series admittance ``1/(r + jx)``, total
  charging susceptance ``b`` split between both ends, and an off-nominal tap
  ``tau`` (0 in the data means 1) with phase shift ``theta`` (degrees) on the
  *from* side: ``Yff = (ys + jb/2)/|t|^2``, ``Yft = -ys/conj(t)``,
  ``Ytf = -ys/t``, ``Ytt = ys + jb/2`` with ``t = tau exp(j theta)``;
* bus shunts ``(Gs + jBs)/baseMVA``;
* a PV bus (type 2) without an in-service generator is a PQ bus; the voltage
  set-point of a bus with several generators is that of the last one in the table
  (as MATPOWER's ``runpf`` assigns it);
* out-of-service branches (``BR_STATUS = 0``) and generators (``GEN_STATUS <= 0``)
  are left out entirely.

Not supported, and refused with :class:`~mjx_robust.errors.CaseDataError`: isolated
buses (type 4), more than one slack bus, piecewise-linear generator costs (model 1),
reactive-power cost rows, zero-impedance branches, and any bus not connected to the
slack bus through in-service branches (an island).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from mjx_robust.errors import CaseDataError

__all__ = ["Network", "load_case", "BUS", "GEN", "BRANCH", "GENCOST"]


class _Columns:
    def __init__(self, **cols: int):
        self.__dict__.update(cols)
        self.count = max(cols.values()) + 1


# MATPOWER column indices (0-based), as documented in MATPOWER's caseformat.
BUS = _Columns(I=0, TYPE=1, PD=2, QD=3, GS=4, BS=5, AREA=6, VM=7, VA=8, BASE_KV=9, ZONE=10, VMAX=11, VMIN=12)
GEN = _Columns(BUS=0, PG=1, QG=2, QMAX=3, QMIN=4, VG=5, MBASE=6, STATUS=7, PMAX=8, PMIN=9)
BRANCH = _Columns(F_BUS=0, T_BUS=1, R=2, X=3, B=4, RATE_A=5, RATE_B=6, RATE_C=7, TAP=8, SHIFT=9, STATUS=10)
GENCOST = _Columns(MODEL=0, STARTUP=1, SHUTDOWN=2, NCOST=3)
PQ, PV, REF, NONE = 1, 2, 3, 4
POLYNOMIAL, PIECEWISE_LINEAR = 2, 1


@dataclasses.dataclass(frozen=True, eq=False)
class Network:
    """A validated MATPOWER case, in per unit, indexed by bus row ("bus order").

    Buses (``n_bus``): ``bus_ids`` (the case's bus numbers), ``slack`` (index),
    ``pv`` and ``pq`` (index arrays, sorted), ``pd``/``qd`` (demand, p.u.),
    ``gs``/``bs`` (shunts, p.u.), ``vmin``/``vmax``, ``vm0``/``va0`` (the case's
    voltages, p.u. and radians: the Newton start), ``vc`` (voltage-controlled
    buses: slack and PV, sorted) and ``vm_set0`` (their set-points).

    Generators (``n_gen``, in service only, in table order): ``gen_rows`` (rows in
    the case's ``gen`` table), ``gen_bus`` (bus index), ``pg0``/``qg0``, limits
    ``pmin``/``pmax``/``qmin``/``qmax`` (p.u.), ``cost_poly`` (``n_gen x d``
    polynomial coefficients, lowest order first, $/h with P in MW; ``None`` without
    ``gencost``), ``slack_gen`` (the generator that balances the network: the first
    in-service one at the slack bus).

    Lines (``n_line``, in-service branches only, in table order): ``line_rows``
    (rows in the case's ``branch`` table), ``line_from``/``line_to`` (bus indices),
    ``yff``/``yft``/``ytf``/``ytt`` (complex pi-model entries at full admittance),
    ``rate_a`` (MVA; 0 = unlimited).
    """

    name: str
    base_mva: float
    bus_ids: np.ndarray
    bus_type: np.ndarray
    slack: int
    pv: np.ndarray
    pq: np.ndarray
    pd: np.ndarray
    qd: np.ndarray
    gs: np.ndarray
    bs: np.ndarray
    vmin: np.ndarray
    vmax: np.ndarray
    vm0: np.ndarray
    va0: np.ndarray
    vc: np.ndarray
    vm_set0: np.ndarray
    gen_rows: np.ndarray
    gen_bus: np.ndarray
    pg0: np.ndarray
    qg0: np.ndarray
    pmin: np.ndarray
    pmax: np.ndarray
    qmin: np.ndarray
    qmax: np.ndarray
    cost_poly: np.ndarray | None
    slack_gen: int
    line_rows: np.ndarray
    line_from: np.ndarray
    line_to: np.ndarray
    yff: np.ndarray
    yft: np.ndarray
    ytf: np.ndarray
    ytt: np.ndarray
    rate_a: np.ndarray

    @property
    def n_bus(self) -> int:
        return int(self.bus_ids.size)

    @property
    def n_gen(self) -> int:
        return int(self.gen_rows.size)

    @property
    def n_line(self) -> int:
        return int(self.line_rows.size)

    def bus_index(self, bus_id: int) -> int:
        """Row of bus number ``bus_id``."""
        hits = np.flatnonzero(self.bus_ids == int(bus_id))
        if hits.size != 1:
            raise CaseDataError(f"{self.name}: no bus numbered {bus_id}")
        return int(hits[0])

    def ybus(self, line_states: np.ndarray | None = None) -> np.ndarray:
        """Dense complex bus admittance matrix (numpy), lines scaled by ``line_states``."""
        s = np.ones(self.n_line) if line_states is None else np.asarray(line_states, dtype=float)
        y = np.zeros((self.n_bus, self.n_bus), dtype=complex)
        f, t = self.line_from, self.line_to
        np.add.at(y, (f, f), s * self.yff)
        np.add.at(y, (f, t), s * self.yft)
        np.add.at(y, (t, f), s * self.ytf)
        np.add.at(y, (t, t), s * self.ytt)
        y[np.diag_indices(self.n_bus)] += self.gs + 1j * self.bs
        return y

    def __repr__(self) -> str:
        return f"Network({self.name!r}: {self.n_bus} buses, {self.n_gen} generators, {self.n_line} lines)"


def _table(case: Mapping[str, Any], key: str, columns: int, *, required: bool = True) -> np.ndarray | None:
    if key not in case:
        if required:
            raise CaseDataError(f"case data has no {key!r} table (need baseMVA, bus, gen, branch)")
        return None
    try:
        table = np.array(case[key], dtype=float, copy=True)
    except (TypeError, ValueError) as exc:
        raise CaseDataError(f"case table {key!r} is not numeric: {exc}") from exc
    if table.ndim == 1 and table.size:
        table = table[None, :]
    if table.ndim != 2 or table.shape[0] == 0:
        raise CaseDataError(f"case table {key!r} must be a non-empty 2-D array, got shape {table.shape}")
    if table.shape[1] < columns:
        raise CaseDataError(f"case table {key!r} needs at least {columns} columns (MATPOWER format), got {table.shape[1]}")
    return table


def _require_finite(table: np.ndarray, key: str, cols: list[int]) -> None:
    bad = ~np.isfinite(table[:, cols])
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise CaseDataError(f"case table {key!r} has a non-finite value at row {row}, column {cols[col]}")


def _check_connected(n_bus: int, slack: int, f: np.ndarray, t: np.ndarray, bus_ids: np.ndarray) -> None:
    adjacency: list[list[int]] = [[] for _ in range(n_bus)]
    for a, b in zip(f.tolist(), t.tolist()):
        adjacency[a].append(b)
        adjacency[b].append(a)
    seen = np.zeros(n_bus, dtype=bool)
    seen[slack] = True
    queue = deque([slack])
    while queue:
        a = queue.popleft()
        for b in adjacency[a]:
            if not seen[b]:
                seen[b] = True
                queue.append(b)
    if not seen.all():
        islanded = bus_ids[~seen].astype(int).tolist()
        shown = ", ".join(map(str, islanded[:10])) + (" ..." if len(islanded) > 10 else "")
        raise CaseDataError(
            f"bus(es) {shown} are not connected to the slack bus {int(bus_ids[slack])} through in-service branches "
            f"(islanded; {len(islanded)} bus(es)); remove them or restore a branch"
        )


def _gencost(gencost: np.ndarray, gen_on: np.ndarray, n_gen_table: int) -> np.ndarray:
    if gencost.shape[0] == 2 * n_gen_table:
        raise CaseDataError("gencost has reactive-power cost rows (2 x n_gen rows); reactive costs are not supported")
    if gencost.shape[0] != n_gen_table:
        raise CaseDataError(f"gencost has {gencost.shape[0]} rows but gen has {n_gen_table}; need one cost row per generator")
    rows = gencost[gen_on]
    models = rows[:, GENCOST.MODEL]
    if np.any(models == PIECEWISE_LINEAR):
        g = int(gen_on[np.flatnonzero(models == PIECEWISE_LINEAR)[0]])
        raise CaseDataError(f"gencost row {g} is piecewise linear (model 1); only polynomial costs (model 2) are supported")
    if np.any(models != POLYNOMIAL):
        g = int(gen_on[np.flatnonzero(models != POLYNOMIAL)[0]])
        raise CaseDataError(f"gencost row {g} has unknown cost model {gencost[g, GENCOST.MODEL]:g}; only model 2 (polynomial) is supported")
    ncost = rows[:, GENCOST.NCOST]
    if np.any(ncost < 1) or np.any(ncost != np.round(ncost)):
        raise CaseDataError(f"gencost NCOST must be a positive integer, got {ncost.tolist()}")
    ncost = ncost.astype(int)
    width = int(ncost.max())
    if gencost.shape[1] < GENCOST.NCOST + 1 + width:
        raise CaseDataError(f"gencost has {gencost.shape[1]} columns but NCOST needs {GENCOST.NCOST + 1 + width}")
    poly = np.zeros((rows.shape[0], width))
    for g, n in enumerate(ncost):
        coeffs = rows[g, GENCOST.NCOST + 1 : GENCOST.NCOST + 1 + n]  # highest order first
        if not np.all(np.isfinite(coeffs)):
            raise CaseDataError(f"gencost row {int(gen_on[g])} has non-finite coefficients")
        poly[g, :n] = coeffs[::-1]
    return poly


def load_case(case: Mapping[str, Any], name: str | None = None) -> Network:
    """Validate MATPOWER case data (as PYPOWER returns it) and build a :class:`Network`.

    Raises :class:`~mjx_robust.errors.CaseDataError` naming the problem for malformed
    or unsupported data: a branch or generator at a missing bus, duplicate bus
    numbers, no (or several) slack buses, a slack bus without an in-service
    generator, islanded buses, zero-impedance branches, isolated (type 4) buses,
    non-polynomial costs.
    """
    if not isinstance(case, Mapping):
        raise CaseDataError(f"case data must be a dict (as pypower.api.case14() returns), got {type(case).__name__}")
    name = name or str(case.get("name", "case"))
    try:
        base_mva = float(case["baseMVA"])
    except KeyError as exc:
        raise CaseDataError("case data has no 'baseMVA'") from exc
    except (TypeError, ValueError) as exc:
        raise CaseDataError(f"baseMVA must be a number, got {case['baseMVA']!r}") from exc
    if not (np.isfinite(base_mva) and base_mva > 0):
        raise CaseDataError(f"baseMVA must be finite and > 0, got {base_mva}")

    bus = _table(case, "bus", BUS.count)
    gen = _table(case, "gen", GEN.count)
    branch = _table(case, "branch", BRANCH.count - 2)  # ANGMIN/ANGMAX are optional
    gencost = _table(case, "gencost", GENCOST.NCOST + 2, required=False)
    _require_finite(bus, "bus", [BUS.I, BUS.TYPE, BUS.PD, BUS.QD, BUS.GS, BUS.BS, BUS.VM, BUS.VA, BUS.VMAX, BUS.VMIN])
    _require_finite(gen, "gen", [GEN.BUS, GEN.PG, GEN.QG, GEN.VG, GEN.STATUS])
    _require_finite(branch, "branch", [BRANCH.F_BUS, BRANCH.T_BUS, BRANCH.R, BRANCH.X, BRANCH.B, BRANCH.TAP, BRANCH.SHIFT, BRANCH.STATUS])

    # -- buses ----------------------------------------------------------------------
    ids = bus[:, BUS.I]
    if np.any(ids != np.round(ids)) or np.any(ids < 1):
        raise CaseDataError(f"bus numbers must be positive integers; got {ids[(ids != np.round(ids)) | (ids < 1)][:5].tolist()}")
    bus_ids = ids.astype(np.int64)
    uniq, counts = np.unique(bus_ids, return_counts=True)
    if np.any(counts > 1):
        raise CaseDataError(f"bus number(s) {uniq[counts > 1].tolist()} appear more than once in the bus table")
    index_of = {int(b): i for i, b in enumerate(bus_ids)}
    n_bus = bus_ids.size

    def lookup(numbers: np.ndarray, what: str) -> np.ndarray:
        out = np.empty(numbers.size, dtype=np.int64)
        for k, number in enumerate(numbers):
            if number != np.round(number) or int(number) not in index_of:
                raise CaseDataError(f"{what} row {k} refers to bus {number:g}, which is not in the bus table")
            out[k] = index_of[int(number)]
        return out

    types = bus[:, BUS.TYPE]
    if not np.all(np.isin(types, (PQ, PV, REF, NONE))):
        bad = np.flatnonzero(~np.isin(types, (PQ, PV, REF, NONE)))[0]
        raise CaseDataError(f"bus {bus_ids[bad]} has type {types[bad]:g}; MATPOWER bus types are 1 (PQ), 2 (PV), 3 (slack), 4 (isolated)")
    if np.any(types == NONE):
        iso = bus_ids[types == NONE].tolist()
        raise CaseDataError(f"bus(es) {iso} are isolated (type 4); isolated buses are not supported, remove them from the case")

    # -- generators -----------------------------------------------------------------
    gen_bus_all = lookup(gen[:, GEN.BUS], "gen")
    gen_on = np.flatnonzero(gen[:, GEN.STATUS] > 0)
    if gen_on.size == 0:
        raise CaseDataError("no generator is in service (GEN_STATUS > 0)")
    gen_bus = gen_bus_all[gen_on]
    _require_finite(gen[gen_on], "gen (in service)", [GEN.QMAX, GEN.QMIN, GEN.PMAX, GEN.PMIN])
    has_gen = np.zeros(n_bus, dtype=bool)
    has_gen[gen_bus] = True

    slack_rows = np.flatnonzero(types == REF)
    if slack_rows.size == 0:
        raise CaseDataError("case has no slack bus (bus type 3); exactly one is needed")
    if slack_rows.size > 1:
        raise CaseDataError(f"case has {slack_rows.size} slack buses ({bus_ids[slack_rows].tolist()}); only one is supported")
    slack = int(slack_rows[0])
    if not has_gen[slack]:
        raise CaseDataError(f"slack bus {bus_ids[slack]} has no in-service generator")
    bus_type = np.where((types == PV) & ~has_gen, PQ, types).astype(np.int64)
    pv = np.flatnonzero(bus_type == PV)
    pq = np.flatnonzero(bus_type == PQ)
    vc = np.sort(np.concatenate([[slack], pv])).astype(np.int64)

    vm0 = bus[:, BUS.VM].copy()
    vm_set = vm0.copy()
    for g in range(gen_on.size):  # later generators at a bus override earlier ones, as in runpf
        vm_set[gen_bus[g]] = gen[gen_on[g], GEN.VG]
    if np.any(vm_set[vc] <= 0):
        raise CaseDataError(f"generator voltage set-points must be > 0; bus(es) {bus_ids[vc][vm_set[vc] <= 0].tolist()}")
    vm0[vc] = vm_set[vc]
    vm0 = np.where(vm0 > 0, vm0, 1.0)
    slack_gen = int(np.flatnonzero(gen_bus == slack)[0])

    # -- branches -------------------------------------------------------------------
    f_all = lookup(branch[:, BRANCH.F_BUS], "branch (from bus)")
    t_all = lookup(branch[:, BRANCH.T_BUS], "branch (to bus)")
    line_rows = np.flatnonzero(branch[:, BRANCH.STATUS] != 0)
    if line_rows.size == 0:
        raise CaseDataError("no branch is in service")
    br = branch[line_rows]
    f, t = f_all[line_rows], t_all[line_rows]
    if np.any(f == t):
        k = int(line_rows[np.flatnonzero(f == t)[0]])
        raise CaseDataError(f"branch row {k} connects bus {bus_ids[f_all[k]]} to itself")
    z = br[:, BRANCH.R] + 1j * br[:, BRANCH.X]
    if np.any(z == 0):
        k = int(line_rows[np.flatnonzero(z == 0)[0]])
        raise CaseDataError(f"branch row {k} ({bus_ids[f_all[k]]}-{bus_ids[t_all[k]]}) has zero impedance (r = x = 0)")
    ys = 1.0 / z
    bc = br[:, BRANCH.B]
    tap = np.where(br[:, BRANCH.TAP] != 0, br[:, BRANCH.TAP], 1.0) * np.exp(1j * np.pi / 180.0 * br[:, BRANCH.SHIFT])
    ytt = ys + 0.5j * bc
    yff = ytt / (tap * np.conj(tap))
    yft = -ys / np.conj(tap)
    ytf = -ys / tap
    rate_a = np.where(np.isfinite(br[:, BRANCH.RATE_A]), br[:, BRANCH.RATE_A], 0.0)
    _check_connected(n_bus, slack, f, t, bus_ids)

    cost_poly = None if gencost is None else _gencost(gencost, gen_on, gen.shape[0])

    vmin, vmax = bus[:, BUS.VMIN].copy(), bus[:, BUS.VMAX].copy()
    if np.any(vmax < vmin):
        b = int(np.flatnonzero(vmax < vmin)[0])
        raise CaseDataError(f"bus {bus_ids[b]} has VMAX {vmax[b]} < VMIN {vmin[b]}")
    pmin, pmax = gen[gen_on, GEN.PMIN] / base_mva, gen[gen_on, GEN.PMAX] / base_mva
    qmin, qmax = gen[gen_on, GEN.QMIN] / base_mva, gen[gen_on, GEN.QMAX] / base_mva
    for what, lo, hi in (("PMIN/PMAX", pmin, pmax), ("QMIN/QMAX", qmin, qmax)):
        if np.any(hi < lo):
            g = int(gen_on[np.flatnonzero(hi < lo)[0]])
            raise CaseDataError(f"generator row {g} has {what} with max < min")

    return Network(
        name=name,
        base_mva=base_mva,
        bus_ids=bus_ids,
        bus_type=bus_type,
        slack=slack,
        pv=pv.astype(np.int64),
        pq=pq.astype(np.int64),
        pd=bus[:, BUS.PD] / base_mva,
        qd=bus[:, BUS.QD] / base_mva,
        gs=bus[:, BUS.GS] / base_mva,
        bs=bus[:, BUS.BS] / base_mva,
        vmin=vmin,
        vmax=vmax,
        vm0=vm0,
        va0=bus[:, BUS.VA] * np.pi / 180.0,
        vc=vc,
        vm_set0=vm_set[vc],
        gen_rows=gen_on.astype(np.int64),
        gen_bus=gen_bus.astype(np.int64),
        pg0=gen[gen_on, GEN.PG] / base_mva,
        qg0=gen[gen_on, GEN.QG] / base_mva,
        pmin=pmin,
        pmax=pmax,
        qmin=qmin,
        qmax=qmax,
        cost_poly=cost_poly,
        slack_gen=slack_gen,
        line_rows=line_rows.astype(np.int64),
        line_from=f.astype(np.int64),
        line_to=t.astype(np.int64),
        yff=yff,
        yft=yft,
        ytf=ytf,
        ytt=ytt,
        rate_a=rate_a,
    )
