"""The env's fast paths equal their reference paths to the last bit."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.envs import SpeedAdvisoryEnv, SpeedAdvisoryVectorEnv
from koopenv.envs.physics import SpeedStepper, period_energy
from koopenv.vehicle import PACIFICA_HYBRID as V
from koopenv.vehicle import grade_force_n, open_circuit_voltage_v, step_speed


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


def test_speed_stepper_equals_step_speed_bit_for_bit():
    rng = np.random.default_rng(4)
    stepper = SpeedStepper(500)
    for _ in range(100):
        v = np.where(rng.random(500) < 0.2, 0.0, rng.uniform(0, 35, 500))
        f = np.where(rng.random(500) < 0.2, rng.uniform(0, 200, 500),
                     rng.uniform(-9000, 9000, 500))
        grade = rng.uniform(-0.06, 0.06, 500)
        np.testing.assert_array_equal(stepper.step(v, f - grade_force_n(grade), 0.025),
                                      step_speed(v, f, grade, 0.025))


def test_koopman_lift_equals_the_monomials():
    env = SpeedAdvisoryEnv(driver="koopman:17")
    seat = env.fleet.template
    rng = np.random.default_rng(5)
    v = np.where(rng.random(2000) < 0.1, 0.0, rng.uniform(0, 35, 2000))
    f = np.where(rng.random(2000) < 0.1, 0.0, rng.uniform(-9000, 9000, 2000))
    vs, fs = v * seat.inv_sv, f * seat.inv_sf
    cols = [vs ** a * fs ** b for a, b in seat.exponents]
    if seat.include_constant:
        cols.append(np.ones_like(vs))
    # repeated products against pow(): within rounding
    np.testing.assert_array_max_ulp(seat.lift_scaled(v, f), np.stack(cols, axis=-1), maxulp=4)


def _guard_state(fleet):
    g = fleet.guard
    return np.concatenate([g.stop_idx, g.light_idx, g.dwell, g.decision]).astype(float)


def _run_single(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out, rewards = [obs], []
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out.append(obs)
        rewards.append([r, te, tr, info["fuel_g"], info["soc"], info["compliance_mps"],
                        info["violations"]["red_light"], info["violations"]["stop_sign"],
                        info["violations"]["speeding_excess_m"], *_guard_state(env.fleet)])
        if te or tr:
            break
    return np.array(out), np.array(rewards, dtype=float)


def _reference(fleet):
    """Switch a fleet to its numpy reference path without the guard shortcut."""
    fleet.use_kernel = False
    fleet.guard_shortcut = False


@pytest.mark.parametrize("kw", [dict(driver="koopman:17"),
                                dict(driver="koopman:population", action_mode="absolute"),
                                dict(driver="koopman:17", obs_noise_mps=0.2),
                                dict(driver="koopman:18", drift=True, online_model=True)])
def test_compiled_kernel_equals_numpy_reference_single_and_vector(kw):
    """A single Koopman env (compiled kernel, float bookkeeping) equals the same env on the
    numpy reference path without the guard shortcut, and a vector env (kernel) equals the
    reference vector env and N single envs, over a drive with stops and lights."""
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (400, 1)).astype(np.float32)
    if kw.get("action_mode") == "absolute":
        actions[:] = 1.0  # always the cap: the guard alone stops the car
    fast = SpeedAdvisoryEnv(max_time_s=400.0, **kw)
    ref = SpeedAdvisoryEnv(max_time_s=400.0, **kw)
    _reference(ref.fleet)
    assert fast.fleet.use_kernel
    for seed in (2, 9):
        a = _run_single(fast, seed, actions)
        b = _run_single(ref, seed, actions)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    n = 3
    venv = SpeedAdvisoryVectorEnv(n, max_time_s=400.0, **kw)
    vref = SpeedAdvisoryVectorEnv(n, max_time_s=400.0, **kw)
    _reference(vref.fleet)
    assert venv.fleet.use_kernel
    o1, _ = venv.reset(seed=4)
    o2, _ = vref.reset(seed=4)
    singles = [SpeedAdvisoryEnv(max_time_s=400.0, **kw) for _ in range(n)]
    o3 = np.array([e.reset(seed=4 + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(o1, o3)
    for a in actions:
        act = np.repeat(a[None, :], n, axis=0)
        r1 = venv.step(act)
        r2 = vref.step(act)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        for key in ("fuel_g", "soc", "compliance_mps", "speed_mps", "position_m"):
            np.testing.assert_array_equal(r1[4][key], r2[4][key])
        np.testing.assert_array_equal(_guard_state(venv.fleet), _guard_state(vref.fleet))
        if (r1[2] | r1[3]).any():
            break
        for i, env in enumerate(singles):
            o, r, *_ = env.step(act[i])
            np.testing.assert_array_equal(r1[0][i], o)
            assert r1[1][i] == r
    assert venv.fleet.guard.stop_idx.max() > 0  # the drive reached a stop
