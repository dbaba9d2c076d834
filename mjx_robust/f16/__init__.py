"""The F-16 ground-collision-avoidance benchmark in pure JAX (scenario ``f16-gcas``).

* :mod:`~mjx_robust.f16.model`: the 13-state plant (Morelli aerodynamics, engine, atmosphere).
* :mod:`~mjx_robust.f16.control`: the LQR low-level controller (16-state closed loop) and the GCAS autopilot.
* :mod:`~mjx_robust.f16.policy`: the design, a gated neural residual on the GCAS.
* :mod:`~mjx_robust.f16.sim`: RK4 simulation with early stop, and the paper's cost.
"""

from mjx_robust.f16.control import TRIM_REFERENCE, TRIM_STATE, GcasConfig, closed_loop_derivatives
from mjx_robust.f16.model import plant_derivatives
from mjx_robust.f16.policy import PolicyConfig, design_prior, zero_residual_design
from mjx_robust.f16.sim import EXOGENOUS, Flight, SimConfig, cost_from_flight, flight_cost, initial_state, simulate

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
