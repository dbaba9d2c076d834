"""Power grids: MATPOWER case data, a differentiable AC power flow, and the dispatch cost.

>>> from pypower.api import case14
>>> from mjx_robust.systems.grid import load_case, solve_power_flow
>>> net = load_case(case14())
>>> result = solve_power_flow(net)             # the case's own dispatch, every line in
>>> result.vm, result.va, result.slack_p, result.converged

``solve_power_flow(net, line_states)`` scales each in-service line's admittance by
its entry (0 removes the line exactly); it works under ``jit``, ``vmap`` and
``grad`` (gradients by the implicit function theorem at the solution). It runs in
JAX's default float: float64 with ``jax_enable_x64`` (agrees with PYPOWER to about
1e-14), else float32 (about 1e-5). See :mod:`mjx_robust.systems.grid.powerflow`.
"""

from mjx_robust.systems.grid.case import Network, load_case
from mjx_robust.systems.grid.dispatch import DispatchProblem, line_state_prior
from mjx_robust.systems.grid.layout import spring_layout
from mjx_robust.systems.grid.powerflow import PowerFlowResult, PowerFlowSolver, branch_flows, solve_power_flow

__all__ = [
    "Network",
    "load_case",
    "PowerFlowResult",
    "PowerFlowSolver",
    "solve_power_flow",
    "branch_flows",
    "DispatchProblem",
    "line_state_prior",
    "spring_layout",
]
