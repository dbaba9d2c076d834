"""The F-16 ground-collision-avoidance benchmark in pure JAX (scenario ``f16-gcas``).

* :mod:`~mjx_robust.systems.f16.model`: the 13-state plant (Morelli aerodynamics, engine, atmosphere).
* :mod:`~mjx_robust.systems.f16.control`: the LQR low-level controller (16-state closed loop) and the GCAS autopilot.
* :mod:`~mjx_robust.systems.f16.policy`: the design, a gated neural residual on the GCAS.
* :mod:`~mjx_robust.systems.f16.sim`: simulation with early stop (forward Euler at 0.01 s by default, as the
  reference code; RK4 on request), and the paper's cost.
* :mod:`~mjx_robust.systems.f16.setup`: the parameters (:class:`F16Params`) and the problem;
  :mod:`~mjx_robust.systems.f16.scenarios`: the ``f16-gcas`` scenario;
  :mod:`~mjx_robust.systems.f16.record`: its rerun drawing.
"""

from mjx_robust.systems.f16.control import TRIM_REFERENCE, TRIM_STATE, GcasConfig, closed_loop_derivatives
from mjx_robust.systems.f16.model import plant_derivatives
from mjx_robust.systems.f16.policy import PolicyConfig, design_prior, zero_residual_design
from mjx_robust.systems.f16.sim import EXOGENOUS, Flight, SimConfig, cost_from_flight, flight_cost, initial_state, simulate

__all__ = [
    "plant_derivatives",
    "closed_loop_derivatives",
    "TRIM_STATE",
    "TRIM_REFERENCE",
    "GcasConfig",
    "PolicyConfig",
    "design_prior",
    "zero_residual_design",
    "SimConfig",
    "Flight",
    "EXOGENOUS",
    "initial_state",
    "simulate",
    "cost_from_flight",
    "flight_cost",
]
