r"""Vehicle physics of one decision period, batched: speed, position, stops and energy.

Every seated driver only commands a net tractive force ``F_tr``; what happens to the car is
computed here from :mod:`koopenv.vehicle`, so speed, position and energy stay physically
consistent whoever sits in the seat.

**Speed.** :func:`koopenv.vehicle.step_speed` (RK4 on
``m_eff dv/dt = F_tr - (A + B v + C v^2) - m g sin(theta)``, never negative, held at rest
below the breakaway force) with ``dt = 0.025 s``; position by the trapezoid
``s += (v_k + v_{k+1}) dt / 2``, as in the study's simulator (:mod:`koopenv.data.study`).
:class:`SpeedStepper` is the same on preallocated arrays for the batched path (a test checks
it equals ``step_speed`` bit for bit), and ``_kernel.c`` the same in C
(:mod:`koopenv.envs.kernel`).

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


class SpeedStepper:
    """:func:`koopenv.vehicle.step_speed` for batches of N, with preallocated work arrays.

    Same operations in the same order as ``step_speed`` (so the same bits), with the road-load
    constant folded into the net force once per sample and without the allocations.

    :param n: batch size
    :param vehicle: vehicle parameters
    """

    def __init__(self, n: int, vehicle: PHEVParams = PACIFICA_HYBRID) -> None:
        self.a = vehicle.road_load_a_n
        self.b = vehicle.road_load_b_n_per_mps
        self.c = vehicle.road_load_c_n_per_mps2
        self.inv_m = 1.0 / vehicle.m_eff_kg
        self._na = np.empty(n)
        self._k = [np.empty(n) for _ in range(4)]
        self._vs = np.empty(n)
        self._tmp = np.empty(n)

    def _accel(self, v: FloatArray, out: FloatArray) -> FloatArray:
        # (net - A - v (B + C v)) / m_eff, as step_speed's accel
        tmp = self._tmp
        np.multiply(v, self.c, out=tmp)
        np.add(tmp, self.b, out=tmp)
        np.multiply(tmp, v, out=tmp)
        np.subtract(self._na, tmp, out=out)
        np.multiply(out, self.inv_m, out=out)
        return out

    def step(self, v: FloatArray, net: FloatArray, dt: float) -> FloatArray:
        """Speed after ``dt`` [m/s] (a new array).

        :param v: speeds [m/s], (N,), >= 0
        :param net: ``F_tr - m g sin(theta)`` [N], (N,)
        :param dt: step [s]
        """
        v0 = np.maximum(v, 0.0)
        np.subtract(net, self.a, out=self._na)
        k1, k2, k3, k4 = self._k
        vs = self._vs
        self._accel(v0, k1)
        np.multiply(k1, 0.5 * dt, out=vs)
        np.add(vs, v0, out=vs)
        np.maximum(vs, 0.0, out=vs)
        self._accel(vs, k2)
        np.multiply(k2, 0.5 * dt, out=vs)
        np.add(vs, v0, out=vs)
        np.maximum(vs, 0.0, out=vs)
        self._accel(vs, k3)
        np.multiply(k3, dt, out=vs)
        np.add(vs, v0, out=vs)
        np.maximum(vs, 0.0, out=vs)
        self._accel(vs, k4)
        # v0 + dt / 6 (k1 + 2 k2 + 2 k3 + k4)
        np.multiply(k2, 2.0, out=k2)
        np.add(k1, k2, out=k1)
        np.multiply(k3, 2.0, out=k3)
        np.add(k1, k3, out=k1)
        np.add(k1, k4, out=k1)
        np.multiply(k1, dt / 6.0, out=k1)
        out = np.add(v0, k1)
        np.maximum(out, 0.0, out=out)
        standing = v0 <= 0.0
        if standing.any():  # held at rest below the breakaway force
            out[standing & (net <= self.a)] = 0.0
        return out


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


def period_energy(f_n: FloatArray, v_mps: FloatArray, dt_s: FloatArray | float, soc: FloatArray,
                  vehicle: PHEVParams = PACIFICA_HYBRID,
                  equivalence_factor: float | None = None) -> PeriodEnergy:
    """Fuel, battery energy, equivalent fuel and SoC change of ``(N, K)`` samples.

    The arithmetic is that of :func:`koopenv.vehicle.power_flow`, operation for operation
    (so the result is the same to the last bit whatever the batch size); checks that cannot
    fail for the batch at hand are skipped (the SoC window when no car is at its edge, the
    battery's power discriminant when the discharge limit already implies it).

    :param f_n: net tractive force of each sample [N], (N, K)
    :param v_mps: mean speed of each sample [m/s], (N, K)
    :param dt_s: duration of each sample [s] (0 for samples after the trip ended), (N, K),
        or one duration for all
    :param soc: SoC at the start of the period [-], (N,)
    :param vehicle: vehicle parameters
    :param equivalence_factor: ECMS ``s``; None takes the vehicle's
    """
    veh = vehicle
    s_eq = veh.equivalence_factor if equivalence_factor is None else equivalence_factor
    q = veh.fuel_lhv_j_per_g
    eta_m = veh.motor_efficiency
    eta_evt = veh.evt_efficiency
    p_wheel = f_n * v_mps
    p_trac = np.maximum(p_wheel, 0.0)
    p_regen = np.minimum(p_wheel, 0.0, out=p_wheel)          # braking power, then regen
    np.multiply(p_regen, veh.regen_fraction, out=p_regen)
    speed = np.abs(v_mps)
    fade = np.multiply(speed, 1.0 / veh.regen_fade_speed_mps)
    np.minimum(fade, 1.0, out=fade)
    limit = np.multiply(speed, veh.regen_max_force_n, out=speed)
    np.multiply(limit, fade, out=limit)
    np.minimum(limit, veh.regen_max_power_w, out=limit)
    np.negative(limit, out=limit)
    np.maximum(p_regen, limit, out=p_regen)
    # A sample either drives (p_regen = 0) or brakes (p_trac = 0), so the motor's electric
    # power p / eta_m (motoring) or p eta_m (generating) is p_trac' / eta_m + p_regen eta_m
    # with no selection; each term is the one power_flow computes, the other adds a zero.
    regen_elec = np.multiply(p_regen, eta_m, out=limit)
    # engine off: the motor covers traction and takes the regenerated power
    pb_off = np.divide(p_trac, eta_m)
    np.add(pb_off, regen_elec, out=pb_off)
    np.add(pb_off, veh.aux_power_w, out=pb_off)
    # engine on: the ICE-on operating rule of koopenv.vehicle.powertrain
    p_eng = np.divide(p_trac, eta_evt)
    np.add(p_eng, veh.engine_charge_power_w, out=p_eng)
    np.clip(p_eng, veh.engine_min_power_w, veh.engine_max_power_w, out=p_eng)
    p_ice_wheel = np.multiply(p_eng, eta_evt)
    np.minimum(p_ice_wheel, p_trac, out=p_ice_wheel)
    p_drive_on = np.subtract(p_trac, p_ice_wheel)               # >= 0: motor's traction share
    p_gen = np.divide(p_ice_wheel, eta_evt, out=p_ice_wheel)
    np.subtract(p_eng, p_gen, out=p_gen)
    np.multiply(p_gen, veh.generator_efficiency, out=p_gen)
    pb_on = np.divide(p_drive_on, eta_m)
    np.add(pb_on, regen_elec, out=pb_on)
    np.subtract(pb_on, p_gen, out=pb_on)
    np.add(pb_on, veh.aux_power_w, out=pb_on)
    x = np.divide(p_eng, veh.engine_best_power_w)
    fuel_on = np.divide(p_eng, veh.engine_willans_efficiency, out=p_eng)
    np.add(fuel_on, veh.engine_idle_fuel_power_w, out=fuel_on)
    friction = np.multiply(x, veh.engine_speed_friction_w)
    np.multiply(friction, x, out=friction)
    np.add(fuel_on, friction, out=fuel_on)
    np.divide(fuel_on, q, out=fuel_on)
    # feasibility at the period's SoC (motor power: p_mot_off = p_trac + p_regen and
    # p_mot_on = p_drive_on + p_regen, one term being zero, and the limit is positive)
    u_oc = np.asarray(open_circuit_voltage_v(soc, veh), dtype=float)[:, None]
    soc_c = np.asarray(soc, dtype=float)[:, None]
    r = veh.battery_resistance_ohm
    u2 = u_oc * u_oc
    ok_off = p_trac <= veh.motor_max_power_w
    ok_off &= _battery_ok(pb_off, soc_c, u2, veh)
    ok_on = p_drive_on <= veh.motor_max_power_w
    ok_on &= p_gen <= veh.generator_max_power_w
    ok_on &= _battery_ok(pb_on, soc_c, u2, veh)
    # ECMS: the engine runs where only it is feasible, where it is cheaper, or where
    # neither is (the comparison of power_flow's costs with inf for infeasible modes)
    k = s_eq / q
    cost_off = np.multiply(pb_off, k, out=x)
    cost_on = np.multiply(pb_on, k, out=p_drive_on)
    np.add(cost_on, fuel_on, out=cost_on)
    on = cost_on < cost_off
    on &= ok_on
    on |= ~ok_off
    if on.any():
        p_batt = np.where(on, pb_on, pb_off)
        fuel_rate = np.multiply(fuel_on, on, out=fuel_on)   # 0 where the engine is off
    else:
        p_batt = pb_off
        fuel_rate = None
    disc = np.multiply(p_batt, 4.0 * r, out=pb_on)
    np.subtract(u2, disc, out=disc)
    np.maximum(disc, 0.0, out=disc)
    np.sqrt(disc, out=disc)
    np.add(disc, u_oc, out=disc)
    i_batt = np.multiply(p_batt, 2.0, out=cost_off)
    np.divide(i_batt, disc, out=i_batt)
    n = p_batt.shape[0]
    if fuel_rate is None:
        fuel_g = np.zeros(n)
        ice_s = np.zeros(n)
    else:
        fuel_g = np.sum(np.multiply(fuel_rate, dt_s, out=fuel_rate), axis=1)
        ice_s = np.sum(on * dt_s, axis=1)
    batt_j = np.sum(np.multiply(p_batt, dt_s, out=p_batt), axis=1)
    return PeriodEnergy(
        fuel_g=fuel_g, batt_j=batt_j, eqf_g=fuel_g + k * batt_j,
        dsoc=-np.sum(np.multiply(i_batt, dt_s, out=i_batt), axis=1) / veh.battery_capacity_as,
        ice_s=ice_s)


def _battery_ok(p: FloatArray, soc: FloatArray, u2: FloatArray, veh: PHEVParams) -> NDArray:
    """The battery feasibility rule of :func:`koopenv.vehicle.battery_feasible`.

    :param u2: squared open-circuit voltage [V^2], (N, 1)
    """
    ok = p <= veh.battery_max_discharge_w
    ok &= p >= -veh.battery_max_charge_w
    four_r = 4.0 * veh.battery_resistance_ohm
    # u^2 - 4 R p >= 0 follows from p <= the discharge limit where 4 R p_max <= u^2
    # (rounding is monotonic), so it is checked only when some car's voltage is that low
    if not np.all(four_r * veh.battery_max_discharge_w <= u2):
        ok &= u2 - four_r * p >= 0.0
    low = soc <= veh.soc_min
    if low.any():
        ok &= ~low | (p <= 0.0)
    high = soc >= veh.soc_max
    if high.any():
        ok &= ~high | (p >= 0.0)
    return ok
