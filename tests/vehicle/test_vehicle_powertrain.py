"""Powertrain: regen limits, battery model, engine rule, energy balance, vectorisation."""

import dataclasses

import numpy as np
import pytest

from koopenv.vehicle import (
    PACIFICA_HYBRID,
    PHEVParams,
    battery_current_a,
    engine_fuel_power_w,
    engine_power_when_on_w,
    equivalent_fuel_rate_gps,
    open_circuit_voltage_v,
    power_flow,
    soc_rate_per_s,
)

P = PACIFICA_HYBRID
FIELDS = [f.name for f in dataclasses.fields(power_flow(0.0, 0.0, False, 0.5))]


def grid_flow():
    f = np.linspace(-1.5e4, 1.0e4, 100)[:, None, None]
    v = np.linspace(0.0, 40.0, 100)[None, :, None]
    ice = np.array([False, True])[None, None, :]
    return f, v, ice, power_flow(f, v, ice, 0.4)


def test_vectorised_equals_scalar_calls():
    f, v, ice, pf = grid_flow()
    assert pf.p_batt_w.shape == (100, 100, 2)
    for name in FIELDS:
        assert getattr(pf, name).shape == (100, 100, 2), name
    scalar = {name: np.empty((100, 100, 2)) for name in FIELDS}
    for i in range(100):
        for j in range(100):
            for k in range(2):
                one = power_flow(float(f[i, 0, 0]), float(v[0, j, 0]), bool(ice[0, 0, k]), 0.4)
                for name in FIELDS:
                    scalar[name][i, j, k] = getattr(one, name)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(pf, name), scalar[name], err_msg=name)


def test_energy_balance_pointwise():
    _, _, _, pf = grid_flow()
    rhs = (pf.p_fuel_w + pf.p_batt_chem_w - pf.p_loss_engine_w - pf.p_loss_drive_w
           - pf.p_loss_batt_w - pf.p_aux_w - pf.p_brake_w)
    np.testing.assert_allclose(rhs, pf.p_wheel_w, rtol=0, atol=1e-9 * 1.0e5)
    for name in ("p_loss_engine_w", "p_loss_drive_w", "p_loss_batt_w", "p_brake_w"):
        assert np.all(getattr(pf, name) >= -1e-9), name


def test_regen_limited_and_friction_brakes_non_negative():
    f, v, _, pf = grid_flow()
    off = pf.p_motor_w[..., 0]
    braking = (f * v)[..., 0] < 0.0
    regen = -np.minimum(off, 0.0)
    assert np.all(pf.p_brake_w >= 0.0)
    assert np.all(regen <= P.regen_max_power_w + 1e-9)
    vv = np.broadcast_to(v[..., 0], off.shape)
    assert np.all(regen <= P.regen_max_force_n * vv + 1e-9)
    # regeneration plus friction braking add up to the braking demand
    np.testing.assert_allclose((off - pf.p_brake_w[..., 0])[braking], (f * v)[..., 0][braking])
    # hard braking at speed saturates at the power limit, the rest goes to the friction brakes
    hard = power_flow(-1.5e4, 30.0, False, 0.5)
    assert -hard.p_motor_w == pytest.approx(P.regen_max_power_w)
    assert hard.p_brake_w == pytest.approx(1.5e4 * 30.0 - P.regen_max_power_w)
    # at standstill nothing is regenerated
    assert power_flow(-1.0e3, 0.0, False, 0.5).p_motor_w == 0.0


def test_electric_mode_burns_no_fuel_and_engine_rule_when_on():
    pf = power_flow(2000.0, 15.0, False, 0.5)
    assert pf.fuel_rate_gps == 0.0 and pf.p_engine_w == 0.0
    assert pf.p_batt_w == pytest.approx(30e3 / P.motor_efficiency + P.aux_power_w)
    # engine covers the demand through the eVT plus the charging bias, at least the minimum
    low, high = power_flow(500.0, 10.0, True, 0.5), power_flow(3000.0, 20.0, True, 0.5)
    assert low.p_engine_w == pytest.approx(P.engine_min_power_w)
    assert high.p_engine_w == pytest.approx(60e3 / P.evt_efficiency + P.engine_charge_power_w)
    assert high.p_motor_w == pytest.approx(0.0, abs=1e-9)
    assert low.p_batt_w < 0.0 and high.p_batt_w < 0.0  # surplus charges the battery
    assert engine_power_when_on_w(1e6) == P.engine_max_power_w


def test_engine_efficiency_peak_in_atkinson_range():
    p = np.linspace(1e3, P.engine_max_power_w, 2000)
    eff = p / engine_fuel_power_w(p)
    assert 0.38 <= eff.max() <= 0.40
    assert p[np.argmax(eff)] == pytest.approx(P.engine_best_power_w, rel=0.01)


def test_feasibility_limits():
    assert not power_flow(1.0e4, 12.0, False, 0.5).feasible  # 120 kW > motor limit
    assert power_flow(1.0e4, 12.0, True, 0.5).feasible  # engine helps
    assert not power_flow(500.0, 10.0, False, P.soc_min).feasible  # no discharge at the floor
    assert power_flow(500.0, 10.0, True, P.soc_min).feasible  # engine charges there
    assert not power_flow(-3.0e3, 10.0, False, P.soc_max).feasible  # no charge when full


def test_battery_current_solves_terminal_power():
    p = np.linspace(-6e4, 1.2e5, 50)
    soc = np.linspace(0.1, 0.95, 50)
    i = battery_current_a(p, soc)
    u = open_circuit_voltage_v(soc)
    np.testing.assert_allclose(u * i - P.battery_resistance_ohm * i * i, p, rtol=1e-10, atol=1e-6)
    np.testing.assert_allclose(soc_rate_per_s(p, soc), -i / P.battery_capacity_as)
    assert soc_rate_per_s(1e4, 0.5) < 0.0 < soc_rate_per_s(-1e4, 0.5)


def test_equivalent_fuel_rate():
    q = P.fuel_lhv_j_per_kg / 1000.0
    expected = 1.0 + P.equivalence_factor * 2e4 / q
    assert equivalent_fuel_rate_gps(1.0, 2.0e4) == pytest.approx(expected)
    assert equivalent_fuel_rate_gps(1.0, -2.0e4, 3.0) == pytest.approx(1.0 - 3.0 * 2e4 / q)


def test_params_from_dict_and_validation():
    v = PHEVParams.from_dict({"aux_power_w": 1500.0})
    assert v.aux_power_w == 1500.0 and v.mass_kg == P.mass_kg
    assert PHEVParams.from_dict(P.to_dict()) == P
    with pytest.raises(ValueError, match="valid keys"):
        PHEVParams.from_dict({"mass": 2000.0})
    with pytest.raises(ValueError, match="motor_efficiency"):
        dataclasses.replace(P, motor_efficiency=1.2)
    with pytest.raises(ValueError, match="soc_min"):
        dataclasses.replace(P, soc_min=0.9, soc_max=0.5)
    assert P.m_eff_kg == pytest.approx(P.mass_kg * P.rotating_inertia_factor)
