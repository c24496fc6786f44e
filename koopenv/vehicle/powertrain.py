"""Powertrain and battery: from wheel force and speed to fuel rate and battery power.

Quasi-static model of the eFlite power-split hybrid (engine + two motors + 16 kWh battery).
All quantities are powers [W]; ``p_batt_w`` is the battery *terminal* power, positive when
discharging.

Wheel side
    ``P_wheel = F_tr v``. Its positive part ``P_trac`` is traction demand, its negative part
    braking. Regeneration takes the share ``regen_fraction`` of the braking power, up to
    ``P_regen,max(v) = min(regen_max_power_w, regen_max_force_n v min(v / v_fade, 1))``
    (a power limit, a motor-torque limit, and a fade to zero at standstill); the friction
    brakes dissipate the rest (``p_brake_w >= 0``).

ICE-on operating rule (``ice_on`` true)
    The engine covers the traction demand through the eVT plus a charging bias, at no less
    than an efficient minimum load and no more than its rating::

        P_eng = clip(max(P_trac / eta_evt + P_charge, P_eng,min), 0, P_eng,max)

    Of that, ``P_ice,wheel = min(eta_evt P_eng, P_trac)`` reaches the wheels; the surplus
    ``P_eng - P_ice,wheel / eta_evt`` goes to the DC bus through the generator
    (``eta_gen``). The traction motor supplies what the engine does not
    (``P_trac - P_ice,wheel``) and takes the regenerated braking power. With ``ice_on`` false
    the motor alone drives (electric mode).

Electric drive
    ``P_motor,elec = P_motor / eta_m`` when driving, ``P_motor eta_m`` when regenerating, and
    the battery terminal power is ``P_batt = P_motor,elec - eta_gen P_surplus + P_aux``.

Engine fuel (Willans line with speed friction)
    Along the eVT's optimal operating line the fuel power is::

        P_fuel = P_idle + P_eng / e + P_speed (P_eng / P_best)^2,    mdot_f = P_fuel / Q_lhv

    an affine Willans line (Guzzella & Sciarretta, *Vehicle Propulsion Systems*, sec. 4.2)
    plus a quadratic term for the friction that grows with engine speed. Brake efficiency
    ``P_eng / P_fuel`` peaks at ``P_best`` (38.3 % with the defaults), within the 38-41 % of
    production hybrid Atkinson engines, and falls towards idle and rated power.

Battery (open-circuit voltage and internal resistance)
    ``P_batt = U_oc(SoC) I - R I^2``, so ``I = (U_oc - sqrt(U_oc^2 - 4 R P_batt)) / (2 R)``
    and ``dSoC/dt = -I / Q`` with ``Q`` the capacity [A s]. Chemical power ``U_oc I`` and
    ohmic loss ``R I^2`` are reported for the energy balance
    ``P_wheel = P_fuel + P_chem - losses``.

Feasibility
    ``feasible`` is false where the traction motor, generator or engine rating, the battery
    power limits, the battery's maximum-power point (``U_oc^2 < 4 R P_batt``) or the usable
    SoC window (no discharge at ``soc_min``, no charge at ``soc_max``) cannot be met. The
    power flow is still computed there (the demand is met on paper) so that callers can
    penalise rather than crash.

Equivalent fuel (ECMS): ``mdot_eqf = mdot_f + s P_batt / Q_lhv`` [g/s].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from koopenv.vehicle.params import PACIFICA_HYBRID, PHEVParams

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class PowerFlow:
    """Power flow through the powertrain at one (or an array of) operating point(s).

    All fields are arrays of the broadcast shape of the inputs of :func:`power_flow`.
    """

    p_wheel_w: FloatArray
    """Power at the wheels ``F_tr v`` [W] (negative while braking)."""
    p_engine_w: FloatArray
    """Engine brake power [W] (0 with the engine off)."""
    p_motor_w: FloatArray
    """Traction-motor mechanical power at the wheels [W] (negative when regenerating)."""
    p_batt_w: FloatArray
    """Battery terminal power [W] (positive when discharging)."""
    p_brake_w: FloatArray
    """Power dissipated by the friction brakes [W] (>= 0)."""
    fuel_rate_gps: FloatArray
    """Fuel mass flow [g/s]."""
    feasible: BoolArray
    """Whether every power limit (engine, motor, generator, battery, SoC window) is met."""
    drive_feasible: BoolArray
    """Whether the engine, motor and generator limits alone are met (battery not checked)."""
    p_fuel_w: FloatArray
    """Fuel power ``mdot_f Q_lhv`` [W]."""
    p_generator_w: FloatArray
    """Electrical power from the generator into the DC bus [W] (>= 0)."""
    p_batt_chem_w: FloatArray
    """Chemical power drawn from the battery ``U_oc I`` [W] (terminal power + ohmic loss)."""
    i_batt_a: FloatArray
    """Battery current [A] (positive when discharging)."""
    p_loss_engine_w: FloatArray
    """Engine losses ``P_fuel - P_eng`` [W]."""
    p_loss_drive_w: FloatArray
    """eVT, generator and motor/inverter losses [W]."""
    p_loss_batt_w: FloatArray
    """Battery ohmic loss ``R I^2`` [W]."""
    p_aux_w: FloatArray
    """Auxiliary electrical load [W]."""


def open_circuit_voltage_v(soc: ArrayLike, vehicle: PHEVParams = PACIFICA_HYBRID) -> FloatArray:
    """Pack open-circuit voltage [V] at state of charge ``soc`` (piecewise linear table).

    :param soc: state of charge [-].
    :param vehicle: vehicle parameters.
    """
    return np.interp(soc, vehicle.battery_ocv_soc, vehicle.battery_ocv_v)


def battery_current_a(
    p_batt_w: ArrayLike, soc: ArrayLike, vehicle: PHEVParams = PACIFICA_HYBRID
) -> FloatArray:
    """Battery current [A] (+ discharging) delivering terminal power ``p_batt_w`` at ``soc``.

    Solves ``P = U_oc I - R I^2`` on the physical (low-current) branch. Beyond the
    maximum-power point ``U_oc^2 / (4 R)`` the current is capped at ``U_oc / (2 R)``
    (:func:`power_flow` marks such points infeasible).

    :param p_batt_w: terminal power [W].
    :param soc: state of charge [-].
    :param vehicle: vehicle parameters.
    """
    u = open_circuit_voltage_v(soc, vehicle)
    r = vehicle.battery_resistance_ohm
    p = np.asarray(p_batt_w, dtype=float)
    disc = np.maximum(u * u - 4.0 * r * p, 0.0)
    # (u - sqrt(disc)) / 2r written in the cancellation-free form 2p / (u + sqrt(disc))
    return 2.0 * p / (u + np.sqrt(disc))


def soc_rate_per_s(
    p_batt_w: ArrayLike, soc: ArrayLike, vehicle: PHEVParams = PACIFICA_HYBRID
) -> FloatArray:
    """State-of-charge rate ``dSoC/dt = -I / Q`` [1/s] for terminal power ``p_batt_w``.

    :param p_batt_w: battery terminal power [W] (+ discharging).
    :param soc: state of charge [-].
    :param vehicle: vehicle parameters.
    """
    return -battery_current_a(p_batt_w, soc, vehicle) / vehicle.battery_capacity_as


def battery_feasible(
    p_batt_w: ArrayLike, soc: ArrayLike, vehicle: PHEVParams = PACIFICA_HYBRID
) -> BoolArray:
    """Whether the battery can deliver terminal power ``p_batt_w`` at ``soc``.

    Checks the discharge and charge power limits, the maximum-power point
    ``U_oc^2 >= 4 R P_batt`` and the usable window (no discharge at or below ``soc_min``, no
    charge at or above ``soc_max``).

    :param p_batt_w: terminal power [W] (+ discharging).
    :param soc: state of charge [-].
    :param vehicle: vehicle parameters.
    """
    p = np.asarray(p_batt_w, dtype=float)
    s = np.asarray(soc, dtype=float)
    u = open_circuit_voltage_v(s, vehicle)
    return _battery_ok(p, s, u * u - 4.0 * vehicle.battery_resistance_ohm * p, vehicle)


def _battery_ok(p: FloatArray, s: FloatArray, disc: FloatArray, vehicle: PHEVParams) -> BoolArray:
    """Battery feasibility given the discriminant ``U_oc^2 - 4 R P`` (shared by power_flow)."""
    ok = (p <= vehicle.battery_max_discharge_w) & (p >= -vehicle.battery_max_charge_w)
    ok &= disc >= 0.0
    ok &= (s > vehicle.soc_min) | (p <= 0.0)
    ok &= (s < vehicle.soc_max) | (p >= 0.0)
    return ok


def engine_fuel_power_w(p_engine_w: ArrayLike, vehicle: PHEVParams = PACIFICA_HYBRID) -> FloatArray:
    """Fuel power [W] of the running engine at brake power ``p_engine_w`` (Willans line).

    :param p_engine_w: engine brake power [W] (>= 0).
    :param vehicle: vehicle parameters.
    """
    p = np.asarray(p_engine_w, dtype=float)
    x = p / vehicle.engine_best_power_w
    return (vehicle.engine_idle_fuel_power_w + p / vehicle.engine_willans_efficiency
            + vehicle.engine_speed_friction_w * x * x)


def engine_power_when_on_w(
    p_trac_w: ArrayLike, vehicle: PHEVParams = PACIFICA_HYBRID
) -> FloatArray:
    """Engine brake power [W] chosen by the ICE-on operating rule for traction demand ``p_trac_w``.

    ``clip(max(P_trac / eta_evt + P_charge, P_eng,min), 0, P_eng,max)``.

    :param p_trac_w: positive part of the wheel power [W].
    :param vehicle: vehicle parameters.
    """
    p = np.asarray(p_trac_w, dtype=float)
    demand = p / vehicle.evt_efficiency + vehicle.engine_charge_power_w
    return np.clip(demand, vehicle.engine_min_power_w, vehicle.engine_max_power_w)


def power_flow(
    f_tr_n: ArrayLike,
    v_mps: ArrayLike,
    ice_on: ArrayLike,
    soc: ArrayLike,
    vehicle: PHEVParams = PACIFICA_HYBRID,
) -> PowerFlow:
    """Power flow for net wheel force ``f_tr_n`` at speed ``v_mps`` (see module docstring).

    All arguments broadcast against each other; the fields of the result have the broadcast
    shape.

    :param f_tr_n: net tractive force at the wheels [N].
    :param v_mps: speed [m/s] (>= 0).
    :param ice_on: engine on (bool or 0/1).
    :param soc: battery state of charge [-].
    :param vehicle: vehicle parameters.
    """
    f = np.asarray(f_tr_n, dtype=float)
    v = np.asarray(v_mps, dtype=float)
    ice = np.asarray(ice_on).astype(bool)
    soc_a = np.asarray(soc, dtype=float)
    shape = np.broadcast_shapes(f.shape, v.shape, ice.shape, soc_a.shape)

    p_wheel = np.broadcast_to(f * v, shape)
    p_trac = np.maximum(p_wheel, 0.0)
    p_braking = np.minimum(p_wheel, 0.0)
    speed = np.abs(v)
    fade = np.minimum(speed * (1.0 / vehicle.regen_fade_speed_mps), 1.0)
    regen_limit = np.minimum(vehicle.regen_max_power_w, vehicle.regen_max_force_n * speed * fade)
    p_regen = np.maximum(vehicle.regen_fraction * p_braking, -regen_limit)
    p_brake = p_regen - p_braking

    p_eng = np.where(ice, engine_power_when_on_w(p_trac, vehicle), 0.0)
    eta_evt = vehicle.evt_efficiency
    p_ice_wheel = np.minimum(eta_evt * p_eng, p_trac)
    p_surplus = p_eng - p_ice_wheel / eta_evt
    p_gen = vehicle.generator_efficiency * p_surplus
    p_motor = p_trac - p_ice_wheel + p_regen
    eta_m = vehicle.motor_efficiency
    p_motor_elec = np.where(p_motor >= 0.0, p_motor / eta_m, p_motor * eta_m)
    p_batt = p_motor_elec - p_gen + vehicle.aux_power_w

    u_oc = open_circuit_voltage_v(soc_a, vehicle)
    r = vehicle.battery_resistance_ohm
    disc = u_oc * u_oc - 4.0 * r * p_batt
    i_batt = 2.0 * p_batt / (u_oc + np.sqrt(np.maximum(disc, 0.0)))
    p_loss_batt = r * i_batt * i_batt

    p_fuel = np.where(ice, engine_fuel_power_w(p_eng, vehicle), 0.0)
    drive_ok = (p_motor <= vehicle.motor_max_power_w) & (p_gen <= vehicle.generator_max_power_w)
    feasible = drive_ok & _battery_ok(p_batt, soc_a, disc, vehicle)
    p_loss_drive = (
        p_ice_wheel * (1.0 / eta_evt - 1.0) + (p_surplus - p_gen) + np.abs(p_motor_elec - p_motor)
    )
    return PowerFlow(
        p_wheel_w=p_wheel,
        p_engine_w=p_eng,
        p_motor_w=p_motor,
        p_batt_w=p_batt,
        p_brake_w=p_brake,
        fuel_rate_gps=p_fuel / vehicle.fuel_lhv_j_per_g,
        feasible=feasible,
        drive_feasible=drive_ok,
        p_fuel_w=p_fuel,
        p_generator_w=p_gen,
        p_batt_chem_w=p_batt + p_loss_batt,
        i_batt_a=i_batt,
        p_loss_engine_w=p_fuel - p_eng,
        p_loss_drive_w=p_loss_drive,
        p_loss_batt_w=p_loss_batt,
        p_aux_w=np.broadcast_to(np.float64(vehicle.aux_power_w), shape),
    )


def equivalent_fuel_rate_gps(
    fuel_rate_gps: ArrayLike,
    p_batt_w: ArrayLike,
    equivalence_factor: float | ArrayLike | None = None,
    vehicle: PHEVParams = PACIFICA_HYBRID,
) -> FloatArray:
    """Equivalent fuel rate ``mdot_f + s P_batt / Q_lhv`` [g/s] (ECMS).

    :param fuel_rate_gps: fuel mass flow [g/s].
    :param p_batt_w: battery terminal power [W] (+ discharging; charging earns a credit).
    :param equivalence_factor: ``s`` [-]; ``None`` takes ``vehicle.equivalence_factor``.
    :param vehicle: vehicle parameters.
    """
    s = vehicle.equivalence_factor if equivalence_factor is None else equivalence_factor
    return np.asarray(fuel_rate_gps, dtype=float) + np.asarray(s, dtype=float) * np.asarray(
        p_batt_w, dtype=float
    ) / vehicle.fuel_lhv_j_per_g
