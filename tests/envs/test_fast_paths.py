"""The env's ECMS energy (koopenv.envs.sample.car_energy) equals power_flow's equations written
out plainly, to the last bit."""

from __future__ import annotations

import numpy as np

from koopenv.envs.physics import period_energy
from koopenv.vehicle import PACIFICA_HYBRID as V
from koopenv.vehicle import open_circuit_voltage_v


def _reference_energy(f_n, v_mps, dt_s, soc, veh=V, s_eq=None):
    """The per-sample ECMS energy written out plainly (power_flow's operations, both modes
    evaluated everywhere, np.where selections)."""
    s_eq = veh.equivalence_factor if s_eq is None else s_eq
    q = veh.fuel_lhv_j_per_g
    p_wheel = f_n * v_mps
    p_trac = np.maximum(p_wheel, 0.0)
    p_braking = np.minimum(p_wheel, 0.0)
    speed = np.abs(v_mps)
    fade = np.minimum(speed * (1.0 / veh.regen_fade_speed_mps), 1.0)
    regen_limit = np.minimum(veh.regen_max_power_w, veh.regen_max_force_n * speed * fade)
    p_regen = np.maximum(veh.regen_fraction * p_braking, -regen_limit)
    eta_m, eta_evt = veh.motor_efficiency, veh.evt_efficiency
    p_mot_off = p_trac + p_regen
    pb_off = np.where(p_mot_off >= 0.0, p_mot_off / eta_m, p_mot_off * eta_m) + veh.aux_power_w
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
    u_oc = np.asarray(open_circuit_voltage_v(soc, veh), dtype=float)[:, None]
    soc_c = np.asarray(soc, dtype=float)[:, None]
    r = veh.battery_resistance_ohm

    def battery_ok(p):
        ok = (p <= veh.battery_max_discharge_w) & (p >= -veh.battery_max_charge_w)
        ok &= u_oc * u_oc - 4.0 * r * p >= 0.0
        ok &= (soc_c > veh.soc_min) | (p <= 0.0)
        ok &= (soc_c < veh.soc_max) | (p >= 0.0)
        return ok

    ok_off = (p_mot_off <= veh.motor_max_power_w) & battery_ok(pb_off)
    ok_on = ((p_mot_on <= veh.motor_max_power_w) & (p_gen <= veh.generator_max_power_w)
             & battery_ok(pb_on))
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
    return dict(fuel_g=fuel_g, batt_j=batt_j, eqf_g=fuel_g + k * batt_j,
                dsoc=-np.sum(i_batt * dt_s, axis=1) / veh.battery_capacity_as,
                ice_s=np.sum(on * dt_s, axis=1))


def test_period_energy_equals_the_plain_evaluation_bit_for_bit():
    rng = np.random.default_rng(3)
    for _ in range(30):
        n = int(rng.integers(1, 40))
        f = rng.uniform(-9000, 9000, (n, 40))
        v = np.where(rng.random((n, 40)) < 0.1, 0.0, rng.uniform(0, 30, (n, 40)))
        f[rng.random((n, 40)) < 0.1] = 0.0
        dt = np.where(rng.random((n, 40)) < 0.1, 0.0, 0.025)
        # SoC at and beyond the window's edges, and voltages low enough for the discriminant
        soc = rng.choice([0.0, 0.1, 0.15, 0.2, 0.4, 0.95, 0.97, 1.0], n)
        got = period_energy(f, v, dt, soc, V, 2.5)
        ref = _reference_energy(f, v, dt, soc, V, 2.5)
        for key, value in ref.items():
            np.testing.assert_array_equal(getattr(got, key), value, err_msg=key)
