"""koopenv.vehicle: longitudinal, powertrain and battery model of the 2017 Pacifica Hybrid.

- :mod:`~koopenv.vehicle.params`: :class:`PHEVParams` (every figure with unit and source) and
  the default :data:`PACIFICA_HYBRID`.
- :mod:`~koopenv.vehicle.longitudinal`: ``m_eff dv/dt = F_tr - (A + B v + C v^2) - m g sin(theta)``.
- :mod:`~koopenv.vehicle.powertrain`: wheel power -> engine, motor, brakes, battery, fuel.
- :mod:`~koopenv.vehicle.cycle`: backward-facing simulation of speed traces, EPA cycles.
"""

from koopenv.vehicle.cycle import CycleResult, load_epa_cycle, simulate_cycle
from koopenv.vehicle.longitudinal import (
    acceleration_mps2,
    grade_force_n,
    road_load_force_n,
    step_speed,
    tractive_force_n,
)
from koopenv.vehicle.params import PACIFICA_HYBRID, PHEVParams
from koopenv.vehicle.powertrain import (
    PowerFlow,
    battery_current_a,
    battery_feasible,
    engine_fuel_power_w,
    engine_power_when_on_w,
    equivalent_fuel_rate_gps,
    open_circuit_voltage_v,
    power_flow,
    soc_rate_per_s,
)

__all__ = [
    "PACIFICA_HYBRID",
    "CycleResult",
    "PHEVParams",
    "PowerFlow",
    "acceleration_mps2",
    "battery_current_a",
    "battery_feasible",
    "engine_fuel_power_w",
    "engine_power_when_on_w",
    "equivalent_fuel_rate_gps",
    "grade_force_n",
    "load_epa_cycle",
    "open_circuit_voltage_v",
    "power_flow",
    "road_load_force_n",
    "simulate_cycle",
    "soc_rate_per_s",
    "step_speed",
    "tractive_force_n",
]
