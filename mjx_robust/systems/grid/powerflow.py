"""AC power flow in JAX: Newton-Raphson in polar form, differentiable by the implicit function theorem.

Unknowns ``z = (theta at PV and PQ buses, |V| at PQ buses)``; equations: real-power
balance at PV and PQ buses, reactive-power balance at PQ buses (MATPOWER's
``newtonpf``). The bus admittance matrix is dense and rebuilt from per-line
multipliers ``s`` in ``[0, 1]``: line ``l``'s whole pi model (series admittance,
charging and tap) is scaled by ``s_l``, so ``s_l = 0`` removes it exactly, as
``BR_STATUS = 0`` does in MATPOWER.

The Newton loop is a ``lax.while_loop`` of at most ``max_iter`` iterations (10, as
MATPOWER) from the case's own voltages. It stops once ``max |mismatch| <= tol``
(p.u.; float64: MATPOWER's 1e-8); in float32 it goes on below ``tol`` until a step
no longer cuts the mismatch tenfold (the rounding floor, ~1e-5 p.u.) or it reaches
1e-6. ``converged`` means the final mismatch is ``<= tol`` and everything is finite.

The solve is a ``jax.custom_vjp`` whose backward pass is the implicit function
theorem at the solution, written out analytically (:class:`PowerFlowSolver`): one
transposed linear solve with the Jacobian, no derivative of the loop. It is exact at
a converged solution and meaningless at an unconverged one, which is why callers
must check ``converged`` (the dispatch cost maps it to +inf).

Precision: the solve runs in JAX's default float, float32 unless ``jax_enable_x64``
is on; it does not switch precision by itself (``jax.enable_x64`` cannot be
entered inside a traced function). Measured against PYPOWER's ``runpf`` on case14
and case57, nominal plus every connected single and 60 double outages
(``benchmarks/grid/grid_powerflow.py``): float64 agrees to 3e-14 (|V|, angle, slack and
generator injections); float32 to 1e-5 p.u. in |V|, 8e-6 rad, 2e-5 p.u. in the
injections. The 1e-6 validation therefore runs in float64; the MCMC scenarios run
in float32, where the cost is accurate to ~1e-3 (L = 100 times the error).
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from mjx_robust.errors import ConfigError
from mjx_robust.systems.grid.case import Network

__all__ = [
    "PowerFlowResult",
    "PowerFlowSolver",
    "solve_power_flow",
    "default_tol",
    "float_dtype",
    "solve_dispatch",
    "bus_injections",
    "admittance",
    "branch_flows",
    "generator_outputs",
]

#: mismatch tolerance (p.u.) for float64 (MATPOWER's default pf_tol) and float32 (above its noise floor)
TOL64 = 1e-8
TOL32 = 1e-4
STOP32 = 1e-6  # float32 keeps iterating below TOL32 until the mismatch stalls or reaches this


def float_dtype():
    """The float type the power flow runs in: float64 with ``jax_enable_x64``, else float32."""
    return jnp.result_type(float)


def default_tol(dtype=None) -> float:
    dtype = jnp.dtype(dtype or float_dtype())
    return TOL64 if dtype == jnp.float64 else TOL32


class PowerFlowResult(NamedTuple):
    """Solution of the AC power flow, in the case's bus and generator order (p.u., radians).

    ``vm``, ``va``: bus voltage magnitudes and angles; ``p``, ``q``: net injections at
    every bus (generation minus demand); ``slack_p``, ``slack_q``: the slack bus's net
    injection; ``gen_p``, ``gen_q``: in-service generators' outputs (the slack
    generator's P balances the network; Q of a bus is shared among its generators as
    MATPOWER does); ``converged``: mismatch ``<= tol`` and everything finite;
    ``iterations``: Newton iterations taken; ``mismatch``: final ``max |F|``.
    """

    vm: jax.Array
    va: jax.Array
    p: jax.Array
    q: jax.Array
    slack_p: jax.Array
    slack_q: jax.Array
    gen_p: jax.Array
    gen_q: jax.Array
    converged: jax.Array
    iterations: jax.Array
    mismatch: jax.Array


# ----------------------------------------------------------------------------------------
# network equations (pure functions of arrays; static indices come from the Network)
# ----------------------------------------------------------------------------------------
@lru_cache(maxsize=32)
def _incidence(net: Network) -> tuple[np.ndarray, np.ndarray]:
    """Line-bus incidence matrices ``Cf, Ct`` (n_line x n_bus, one-hot rows)."""
    cf = np.zeros((net.n_line, net.n_bus))
    ct = np.zeros((net.n_line, net.n_bus))
    cf[np.arange(net.n_line), net.line_from] = 1.0
    ct[np.arange(net.n_line), net.line_to] = 1.0
    return cf, ct


def admittance(net: Network, s: jax.Array, dtype) -> tuple[jax.Array, jax.Array]:
    """Dense ``G, B`` (real and imaginary bus admittance) with line ``l`` scaled by ``s[l]``.

    ``Y = Cf^T (diag(s yff) Cf + diag(s yft) Ct) + Ct^T (diag(s ytf) Cf + diag(s ytt) Ct) + diag(ysh)``
    (MATPOWER's ``makeYbus`` with dense incidence matrices: matrix products, no scatters).
    """
    cf_np, ct_np = _incidence(net)
    cf, ct = jnp.asarray(cf_np, dtype), jnp.asarray(ct_np, dtype)
    s = jnp.asarray(s, dtype)

    def part(attr):
        ff, ft, tf, tt = (jnp.asarray(getattr(getattr(net, k), attr), dtype) * s for k in ("yff", "yft", "ytf", "ytt"))
        return cf.T @ (ff[:, None] * cf + ft[:, None] * ct) + ct.T @ (tf[:, None] * cf + tt[:, None] * ct)

    g = part("real") + jnp.diag(jnp.asarray(net.gs, dtype))
    b = part("imag") + jnp.diag(jnp.asarray(net.bs, dtype))
    return g, b


def bus_injections(g, b, vm, va):
    """Net complex power injection ``S = V conj(Y V)`` as (P, Q)."""
    vr, vi = vm * jnp.cos(va), vm * jnp.sin(va)
    ir = g @ vr - b @ vi
    ii = b @ vr + g @ vi
    return vr * ir + vi * ii, vi * ir - vr * ii


def _jacobian_blocks(g, b, vm, va):
    """Full ``dP/dtheta, dP/d|V|, dQ/dtheta, dQ/d|V|`` (n x n each) and P, Q.

    With ``A_ik = V_i V_k (G_ik cos t_ik + B_ik sin t_ik)`` and
    ``C_ik = V_i V_k (G_ik sin t_ik - B_ik cos t_ik)``, ``t_ik = theta_i - theta_k``:
    ``P_i = sum_k A_ik``, ``Q_i = sum_k C_ik``, ``dP/dtheta = C - diag(Q)``,
    ``dQ/dtheta = diag(P) - A``, ``dP/d|V| = (A + diag(P)) / V_k``,
    ``dQ/d|V| = (C + diag(Q)) / V_k``. ``V_i V_k cos t_ik`` and ``V_i V_k sin t_ik``
    are outer products of the rectangular voltages (no n x n trigonometry).
    """
    vr, vi = vm * jnp.cos(va), vm * jnp.sin(va)
    vcos = vr[:, None] * vr[None, :] + vi[:, None] * vi[None, :]
    vsin = vi[:, None] * vr[None, :] - vr[:, None] * vi[None, :]
    a = g * vcos + b * vsin
    c = g * vsin - b * vcos
    p, q = jnp.sum(a, axis=1), jnp.sum(c, axis=1)
    dp_dt = c - jnp.diag(q)
    dq_dt = jnp.diag(p) - a
    dp_dv = (a + jnp.diag(p)) / vm[None, :]
    dq_dv = (c + jnp.diag(q)) / vm[None, :]
    return dp_dt, dp_dv, dq_dt, dq_dv, p, q


def _unit_line_flows(net: Network, vm, va):
    """``dS/ds``: power each line injects into its ends at full admittance, ``(Pf, Qf, Pt, Qt)`` per line.

    ``S_bus = sum_l s_l (S_f,l e_f + S_t,l e_t) + shunts``, so these are the columns of
    the (2n x n_line) derivative of the bus injections with respect to the multipliers.
    """
    dt = vm.dtype
    vr, vi = vm * jnp.cos(va), vm * jnp.sin(va)
    f, t = net.line_from, net.line_to

    def current(y_a, y_b):  # y_a V_f + y_b V_t, complex product in reals
        ar, ai = jnp.asarray(y_a.real, dt), jnp.asarray(y_a.imag, dt)
        br, bi = jnp.asarray(y_b.real, dt), jnp.asarray(y_b.imag, dt)
        re = ar * vr[f] - ai * vi[f] + br * vr[t] - bi * vi[t]
        im = ar * vi[f] + ai * vr[f] + br * vi[t] + bi * vr[t]
        return re, im

    def power(a, i_re, i_im):  # V_a conj(I)
        return vr[a] * i_re + vi[a] * i_im, vi[a] * i_re - vr[a] * i_im

    pf, qf = power(f, *current(net.yff, net.yft))
    pt, qt = power(t, *current(net.ytf, net.ytt))
    return pf, qf, pt, qt


class PowerFlowSolver:
    """Newton-Raphson power flow for one network, with an analytic implicit-function VJP.

    ``solver(vm_set, va_slack, p_spec, q_spec, line_states)`` solves one operating
    point (vmap it for many). Arguments: |V| set-points at the voltage-controlled
    buses ``net.vc`` (p.u.), the slack angle (rad), specified net injections at every
    bus (p.u.; P is used at PV and PQ buses, Q at PQ buses) and the line multipliers.
    Returns ``(vm, va, p, q, iterations, mismatch)``: voltages and net injections at
    every bus, Newton iterations taken, final ``max |F|``.

    Reverse mode: with ``u = (theta, |V|)`` at every bus and ``S = (P, Q)(u, s)``,
    the outputs are ``u`` and ``S``; ``z`` (the unknown part of ``u``) solves
    ``F = S[rows] - spec[rows] = 0``. Given output cotangents,
    ``u_bar = (va_bar, vm_bar) + J^T S_bar`` (``J = dS/du``, the full Jacobian),
    ``lambda = J_z^-T u_bar[z]``, and the parameters get ``u_bar`` at their own
    entries minus ``(dF/dparam)^T lambda``: columns of ``J`` for the set-points,
    ``-I`` for the specified injections, the unit line flows for ``s``. No derivative
    of the loop, no automatic differentiation of the equations.
    """

    def __init__(self, net: Network, max_iter: int = 10, tol: float | None = None, dtype=None):
        if max_iter < 1:
            raise ConfigError(f"power flow max_iter must be >= 1; got {max_iter}")
        self.net = net
        self.max_iter = int(max_iter)
        self.dtype = jnp.dtype(dtype or float_dtype())
        self.tol = float(default_tol(self.dtype) if tol is None else tol)
        if not self.tol > 0:
            raise ConfigError(f"power flow tol must be > 0; got {tol}")
        # float64 stops at tol (MATPOWER's criterion); float32 polishes past tol down to its
        # rounding floor: it stops when a step no longer cuts the mismatch tenfold
        self.stop_tol = self.tol if self.dtype == jnp.float64 else min(self.tol, STOP32)
        n = net.n_bus
        self.pvpq = np.concatenate([net.pv, net.pq]).astype(np.int64)
        self.pq = net.pq
        self.n_theta = self.pvpq.size
        # bus -> position in concat(vm_set at vc, vm at pq) and in concat(va_slack, va at pvpq)
        self._vm_perm = np.argsort(np.concatenate([net.vc, self.pq]))
        self._va_perm = np.argsort(np.concatenate([[net.slack], self.pvpq]))
        # equations: P at PV+PQ, Q at PQ (rows of [P; Q]); unknowns: theta at PV+PQ, |V| at PQ
        self._rows = np.concatenate([self.pvpq, n + self.pq])
        self._cols = self._rows.copy()
        self._solve = self._build()

    # -- the equations ---------------------------------------------------------------------
    def _voltages(self, z, vm_set, va_slack):
        """Full ``(vm, va)`` from the unknowns and the fixed values (static gathers)."""
        vm = jnp.concatenate([vm_set, z[self.n_theta :]])[self._vm_perm]
        va = jnp.concatenate([jnp.reshape(va_slack, (1,)), z[: self.n_theta]])[self._va_perm]
        return vm, va

    def _z0(self, vm_set, va_slack):
        """Newton start: the case's own voltages (as ``runpf``), shifted to the slack angle."""
        net, dt = self.net, self.dtype
        va0 = jnp.asarray(net.va0 - net.va0[net.slack], dt) + va_slack
        return jnp.concatenate([va0[self.pvpq], jnp.asarray(net.vm0[self.pq], dt)])

    def evaluate(self, z, params, gb):
        """At ``z``: voltages, injections ``p, q``, the full Jacobian ``d(P,Q)/d(theta,|V|)`` and ``F``."""
        vm_set, va_slack, p_spec, q_spec, _ = params
        vm, va = self._voltages(z, vm_set, va_slack)
        dp_dt, dp_dv, dq_dt, dq_dv, p, q = _jacobian_blocks(*gb, vm, va)
        full = jnp.block([[dp_dt, dp_dv], [dq_dt, dq_dv]])
        f = jnp.concatenate([p - p_spec, q - q_spec])[self._rows]
        return vm, va, p, q, full, f

    def residual(self, z, params):
        """``F(z; params)``: P mismatch at PV and PQ buses, Q mismatch at PQ buses (p.u.)."""
        gb = admittance(self.net, params[4], self.dtype)
        return self.evaluate(z, params, gb)[5]

    def jacobian_z(self, full):
        """``dF/dz`` from the full Jacobian."""
        return jnp.take(jnp.take(full, self._rows, axis=0), self._cols, axis=1)

    # -- Newton -----------------------------------------------------------------------------
    def _newton(self, params):
        gb = admittance(self.net, params[4], self.dtype)  # fixed during the solve
        tol = jnp.asarray(self.tol, self.dtype)
        stop = jnp.asarray(self.stop_tol, self.dtype)

        def at(z, k, previous):
            vm, va, p, q, full, f = self.evaluate(z, params, gb)
            return z, vm, va, p, q, full, jnp.max(jnp.abs(f)), previous, f, k

        def cond(carry):
            *_, fnorm, previous, f, k = carry
            # stop below stop_tol, or once within tol when a step no longer gains 10x (the float floor)
            stalled = (fnorm <= tol) & (fnorm > 0.1 * previous)
            return (k < self.max_iter) & (fnorm > stop) & ~stalled & jnp.isfinite(fnorm)

        def body(carry):
            z, _, _, _, _, full, fnorm, _, f, k = carry
            return at(z - jsl.lu_solve(jsl.lu_factor(self.jacobian_z(full)), f), k + 1, fnorm)

        z0 = self._z0(params[0], params[1])
        inf = jnp.asarray(jnp.inf, self.dtype)
        z, vm, va, p, q, full, fnorm, _, _, k = jax.lax.while_loop(cond, body, at(z0, jnp.asarray(0, jnp.int32), inf))
        return (vm, va, p, q, k.astype(self.dtype), fnorm), (full, vm, va)

    def _build(self):
        net, n = self.net, self.net.n_bus

        @jax.custom_vjp
        def solve(params):
            return self._newton(params)[0]

        def fwd(params):
            out, (full, vm, va) = self._newton(params)
            return out, (full, vm, va)

        def bwd(saved, cotangents):
            full, vm, va = saved
            vm_bar, va_bar, p_bar, q_bar, _, _ = cotangents  # iteration count and mismatch: no derivative
            s_bar_out = jnp.concatenate([p_bar, q_bar])
            u_bar = jnp.concatenate([va_bar, vm_bar]) + full.T @ s_bar_out  # (theta, |V|) at every bus
            lam = jsl.lu_solve(jsl.lu_factor(self.jacobian_z(full)), u_bar[self._cols], trans=1)
            dfdu = jnp.take(full, self._rows, axis=0)  # dF/du (rows of the equations)
            spec_bar = jnp.zeros(2 * n, self.dtype).at[self._rows].set(lam)  # F = S - spec
            vm_set_bar = u_bar[n + net.vc] - dfdu[:, n + net.vc].T @ lam
            va_slack_bar = u_bar[net.slack] - dfdu[:, net.slack] @ lam
            # dS/ds: unit line flows at both ends; w = S_bar - dF/dS^T lambda on [P; Q]
            w = s_bar_out - spec_bar
            pf, qf, pt, qt = _unit_line_flows(net, vm, va)
            f, t = net.line_from, net.line_to
            s_bar = w[f] * pf + w[n + f] * qf + w[t] * pt + w[n + t] * qt
            return ((vm_set_bar, va_slack_bar, spec_bar[:n], spec_bar[n:], s_bar),)

        solve.defvjp(fwd, bwd)
        return solve

    def __call__(self, vm_set, va_slack, p_spec, q_spec, line_states):
        dt = self.dtype
        params = tuple(jnp.asarray(a, dt) for a in (vm_set, va_slack, p_spec, q_spec, line_states))
        vm, va, p, q, iterations, mismatch = self._solve(params)
        return vm, va, p, q, jax.lax.stop_gradient(iterations).astype(jnp.int32), jax.lax.stop_gradient(mismatch)


def branch_flows(net: Network, vm, va, line_states):
    """Power entering each line at its from and to ends (p.u.): ``(pf, qf, pt, qt)``."""
    s = jnp.asarray(line_states, vm.dtype)
    return tuple(s * flow for flow in _unit_line_flows(net, vm, va))


def generator_outputs(net: Network, p, q, pd, qd, pg_set):
    """Generator outputs from the solved bus injections, as MATPOWER's ``pfsoln`` assigns them.

    P: the set-points, except the slack generator's, which is whatever balances the
    slack bus. Q: the bus's generation ``Q_inj + Qd`` shared among its generators in
    proportion to their Q ranges (equally where the ranges are equal), as MATPOWER does.
    """
    dt = p.dtype
    gb = net.gen_bus
    others = np.flatnonzero((gb == net.slack) & (np.arange(net.n_gen) != net.slack_gen))
    p_slack_gen = p[net.slack] + pd[net.slack] - jnp.sum(pg_set[others])
    gen_p = jnp.where(np.arange(net.n_gen) == net.slack_gen, p_slack_gen, pg_set)
    q_bus = (q + qd)[gb]
    count = np.bincount(gb, minlength=net.n_bus)[gb]
    if np.all(count == 1):
        return gen_p, q_bus
    qmin_bus = np.bincount(gb, weights=net.qmin, minlength=net.n_bus)[gb]
    qmax_bus = np.bincount(gb, weights=net.qmax, minlength=net.n_bus)[gb]
    eps = np.finfo(np.float64).eps
    split = jnp.asarray(net.qmin, dt) + (q_bus - jnp.asarray(qmin_bus, dt)) / jnp.asarray(qmax_bus - qmin_bus + eps, dt) * jnp.asarray(
        net.qmax - net.qmin, dt
    )
    equal = q_bus / jnp.asarray(count, dt)
    gen_q = jnp.where(count == 1, q_bus, jnp.where(qmin_bus == qmax_bus, equal, split))
    return gen_p, gen_q


def solve_power_flow(
    network: Network,
    line_states=None,
    *,
    gen_p=None,
    gen_v=None,
    load_p=None,
    load_q=None,
    max_iter: int = 10,
    tol: float | None = None,
) -> PowerFlowResult:
    """Solve the AC power flow of ``network``.

    Args:
      network: from :func:`mjx_robust.systems.grid.load_case`.
      line_states: multiplier in ``[0, 1]`` on each in-service line's admittance
        (``network.n_line``, branch-table order of the in-service branches); ``0``
        removes a line exactly. Default: all ones.
      gen_p: real-power set-points of the in-service generators (p.u.); the slack
        generator's entry is ignored (it balances the network). Default: the case's PG.
      gen_v: |V| set-points at the voltage-controlled buses ``network.vc``. Default: VG.
      load_p, load_q: demand at every bus (p.u.). Default: the case's PD, QD.
      max_iter, tol: Newton iteration limit and ``max |mismatch|`` tolerance (p.u.;
        default 1e-8 in float64, 1e-4 in float32).

    Works under ``jit``, ``vmap`` and ``grad`` (implicit-function gradients).
    """
    net = network
    solver = PowerFlowSolver(net, max_iter=max_iter, tol=tol)
    dt = solver.dtype
    s = jnp.ones(net.n_line, dt) if line_states is None else jnp.asarray(line_states, dt)
    if s.shape != (net.n_line,):
        raise ConfigError(f"line_states must have shape ({net.n_line},) for {net.name}; got {s.shape}")
    pg = jnp.asarray(net.pg0 if gen_p is None else gen_p, dt)
    vg = jnp.asarray(net.vm_set0 if gen_v is None else gen_v, dt)
    pd = jnp.asarray(net.pd if load_p is None else load_p, dt)
    qd = jnp.asarray(net.qd if load_q is None else load_q, dt)
    for what, arr, n in (("gen_p", pg, net.n_gen), ("gen_v", vg, net.vc.size), ("load_p", pd, net.n_bus), ("load_q", qd, net.n_bus)):
        if arr.shape != (n,):
            raise ConfigError(f"{what} must have shape ({n},) for {net.name}; got {arr.shape}")
    return solve_dispatch(solver, s, pg, vg, pd, qd)


def solve_dispatch(solver: PowerFlowSolver, s, pg, vg, pd, qd) -> PowerFlowResult:
    """The power flow for generator set-points and bus demands (p.u., full-length arrays)."""
    net, dt = solver.net, solver.dtype
    cg = np.zeros((net.n_bus, net.n_gen))
    cg[net.gen_bus, np.arange(net.n_gen)] = 1.0  # bus-generator incidence
    p_spec = jnp.asarray(cg, dt) @ pg - pd
    q_spec = jnp.asarray(cg @ net.qg0, dt) - qd
    va_slack = jnp.asarray(net.va0[net.slack], dt)
    vm, va, p, q, iterations, mismatch = solver(vg, va_slack, p_spec, q_spec, s)
    gen_p, gen_q = generator_outputs(net, p, q, pd, qd, pg)
    finite = jnp.all(jnp.isfinite(vm)) & jnp.all(jnp.isfinite(va)) & jnp.all(jnp.isfinite(p)) & jnp.all(jnp.isfinite(q))
    converged = finite & (mismatch <= solver.tol)
    return PowerFlowResult(
        vm=vm,
        va=va,
        p=p,
        q=q,
        slack_p=p[net.slack],
        slack_q=q[net.slack],
        gen_p=gen_p,
        gen_q=gen_q,
        converged=converged,
        iterations=iterations,
        mismatch=mismatch,
    )
