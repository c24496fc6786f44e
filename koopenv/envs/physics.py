r"""Vehicle physics of one decision period, batched: speed, position, stops and energy.

Every seated driver only commands a net tractive force ``F_tr``; what happens to the car is
computed here from :mod:`koopenv.vehicle`, so speed, position and energy stay physically
consistent whoever sits in the seat.

**Speed.** :func:`koopenv.vehicle.step_speed` (RK4 on
``m_eff dv/dt = F_tr - (A + B v + C v^2) - m g sin(theta)``, never negative, held at rest
below the breakaway force) with ``dt = 0.025 s``; position by the trapezoid
``s += (v_k + v_{k+1}) dt / 2``, as in the study's simulator (:mod:`koopenv.data.study`).
:func:`step_speed_scalar` is the same arithmetic on Python floats for the single-env fast
path (a test checks the two agree to rounding).

**Energy management (ECMS).** Each 40 Hz sample the engine runs in the mode, off or on, with
the smaller equivalent fuel rate ``mdot_f + s P_batt / Q_lhv`` among the feasible ones (the
engine is on when neither is feasible, it relieves the battery most). With the DP's
equivalence factor ``s`` this is the per-sample minimiser of the fuel term of the reward.
:func:`period_energy` evaluates :func:`koopenv.vehicle.power_flow`'s equations (regeneration
share and limits, the ICE-on operating rule, Willans fuel line, OCV-R battery) on the
``(N, K)`` samples of a period in one pass; a test checks it against ``power_flow``,
``equivalent_fuel_rate_gps`` and ``soc_rate_per_s``. The battery's open-circuit voltage and
SoC window are read at the SoC of the period's start (the SoC moves < 1e-3 in a second).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from koopenv.vehicle import PACIFICA_HYBRID, PHEVParams, open_circuit_voltage_v

FloatArray = NDArray[np.float64]

DT_S = 0.025
"""Driver/vehicle sample time [s] (40 Hz, the study's rate; DESIGN.md)."""


def step_speed_scalar(v: float, net: float, a: float, b: float, c: float, inv_m: float,
                      dt: float) -> float:
    """:func:`koopenv.vehicle.step_speed` on Python floats (same operations, same order).

    :param v: speed [m/s] (>= 0)
    :param net: ``F_tr - m g sin(theta)`` [N]
    :param a: road-load A [N]
    :param b: road-load B [N/(m/s)]
    :param c: road-load C [N/(m/s)^2]
    :param inv_m: ``1 / m_eff`` [1/kg]
    :param dt: step [s]
    :return: speed after ``dt`` [m/s]
    """
    if v <= 0.0 and net <= a:
        return 0.0
    v0 = v if v > 0.0 else 0.0
    k1 = (net - a - v0 * (b + c * v0)) * inv_m
    v1 = v0 + 0.5 * dt * k1
    v1 = v1 if v1 > 0.0 else 0.0
    k2 = (net - a - v1 * (b + c * v1)) * inv_m
    v2 = v0 + 0.5 * dt * k2
    v2 = v2 if v2 > 0.0 else 0.0
    k3 = (net - a - v2 * (b + c * v2)) * inv_m
    v3 = v0 + dt * k3
    v3 = v3 if v3 > 0.0 else 0.0
    k4 = (net - a - v3 * (b + c * v3)) * inv_m
    out = v0 + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return out if out > 0.0 else 0.0


@dataclass(frozen=True)
class PeriodEnergy:
    """Energy of one period per vehicle (arrays of shape (N,))."""

    fuel_g: FloatArray
    """Fuel burnt [g]."""
    batt_j: FloatArray
    """Energy out of the battery terminals [J] (negative when charged)."""
    eqf_g: FloatArray
    """Equivalent fuel ``sum (mdot_f + s P_batt / Q_lhv) dt`` [g]."""
    dsoc: FloatArray
    """SoC change [-]."""
    ice_s: FloatArray
    """Time with the engine on [s]."""


def period_energy(f_n: FloatArray, v_mps: FloatArray, dt_s: FloatArray, soc: FloatArray,
                  vehicle: PHEVParams = PACIFICA_HYBRID,
                  equivalence_factor: float | None = None) -> PeriodEnergy:
    """Fuel, battery energy, equivalent fuel and SoC change of ``(N, K)`` samples.

    :param f_n: net tractive force of each sample [N], (N, K)
    :param v_mps: mean speed of each sample [m/s], (N, K)
    :param dt_s: duration of each sample [s] (0 for samples after the trip ended), (N, K)
    :param soc: SoC at the start of the period [-], (N,)
    :param vehicle: vehicle parameters
    :param equivalence_factor: ECMS ``s``; None takes the vehicle's
    """
    veh = vehicle
    s_eq = veh.equivalence_factor if equivalence_factor is None else equivalence_factor
    q = veh.fuel_lhv_j_per_g
    p_wheel = f_n * v_mps
    p_trac = np.maximum(p_wheel, 0.0)
    p_braking = np.minimum(p_wheel, 0.0)
    speed = np.abs(v_mps)
    fade = np.minimum(speed * (1.0 / veh.regen_fade_speed_mps), 1.0)
    regen_limit = np.minimum(veh.regen_max_power_w, veh.regen_max_force_n * speed * fade)
    p_regen = np.maximum(veh.regen_fraction * p_braking, -regen_limit)
    eta_m = veh.motor_efficiency
    eta_evt = veh.evt_efficiency
    # engine off: the motor covers traction and takes the regenerated power
    p_mot_off = p_trac + p_regen
    pb_off = np.where(p_mot_off >= 0.0, p_mot_off / eta_m, p_mot_off * eta_m) + veh.aux_power_w
    # engine on: the ICE-on operating rule of koopenv.vehicle.powertrain
    p_eng = np.clip(p_trac / eta_evt + veh.engine_charge_power_w, veh.engine_min_power_w,
                    veh.engine_max_power_w)
    p_ice_wheel = np.minimum(eta_evt * p_eng, p_trac)
    p_gen = veh.generator_efficiency * (p_eng - p_ice_wheel / eta_evt)
    p_mot_on = p_trac - p_ice_wheel + p_regen
    pb_on = (np.where(p_mot_on >= 0.0, p_mot_on / eta_m, p_mot_on * eta_m) - p_gen
             + veh.aux_power_w)
    x = p_eng / veh.engine_best_power_w
    fuel_on = (veh.engine_idle_fuel_power_w + p_eng / veh.engine_willans_efficiency
               + veh.engine_speed_friction_w * x * x) / q
    # feasibility at the period's SoC
    u_oc = np.asarray(open_circuit_voltage_v(soc, veh), dtype=float)[:, None]
    soc_c = np.asarray(soc, dtype=float)[:, None]
    r = veh.battery_resistance_ohm
    ok_off = (p_mot_off <= veh.motor_max_power_w) & _battery_ok(pb_off, soc_c, u_oc, veh)
    ok_on = ((p_mot_on <= veh.motor_max_power_w) & (p_gen <= veh.generator_max_power_w)
             & _battery_ok(pb_on, soc_c, u_oc, veh))
    k = s_eq / q
    cost_off = np.where(ok_off, k * pb_off, np.inf)
    cost_on = np.where(ok_on, fuel_on + k * pb_on, np.inf)
    on = (cost_on < cost_off) | ~(ok_on | ok_off)
    p_batt = np.where(on, pb_on, pb_off)
    fuel_rate = np.where(on, fuel_on, 0.0)
    disc = np.maximum(u_oc * u_oc - 4.0 * r * p_batt, 0.0)
    i_batt = 2.0 * p_batt / (u_oc + np.sqrt(disc))
    fuel_g = np.sum(fuel_rate * dt_s, axis=1)
    batt_j = np.sum(p_batt * dt_s, axis=1)
    return PeriodEnergy(
        fuel_g=fuel_g, batt_j=batt_j, eqf_g=fuel_g + k * batt_j,
        dsoc=-np.sum(i_batt * dt_s, axis=1) / veh.battery_capacity_as,
        ice_s=np.sum(on * dt_s, axis=1))


def _battery_ok(p: FloatArray, soc: FloatArray, u_oc: FloatArray, veh: PHEVParams) -> NDArray:
    """The battery feasibility rule of :func:`koopenv.vehicle.battery_feasible`."""
    ok = (p <= veh.battery_max_discharge_w) & (p >= -veh.battery_max_charge_w)
    ok &= u_oc * u_oc - 4.0 * veh.battery_resistance_ohm * p >= 0.0
    ok &= (soc > veh.soc_min) | (p <= 0.0)
    ok &= (soc < veh.soc_max) | (p >= 0.0)
    return ok
