"""Stage cost and profile pricing: closed forms and clear errors."""

from __future__ import annotations

import numpy as np
import pytest
from advisory_helpers import MPH, make_route

from koopenv.advisory import (
    DP_EQUIVALENCE_FACTOR,
    V_NORM_MPS,
    evaluate_profile_cost,
    kinematic_profile,
    reference_mdot_norm,
    stage_cost,
    step_physics,
)
from koopenv.vehicle import PACIFICA_HYBRID, equivalent_fuel_rate_gps, power_flow


def test_stage_cost_closed_form():
    assert stage_cost(0.8, 2.0, 0.5, 0.4) == pytest.approx((0.5 * 2.0 + 0.5) * 2.0)
    assert stage_cost(123.0, 3.0, 0.0, 0.4) == pytest.approx(3.0)      # time only
    assert stage_cost(0.2, 3.0, 1.0, 0.4) == pytest.approx(1.5)        # fuel only
    np.testing.assert_allclose(stage_cost(np.array([0.4, 0.0]), np.array([1.0, 2.0]), 0.3, 0.4),
                               [1.0, 1.4])


def test_reference_norm_is_ev_cruise_at_35_mph():
    pf = power_flow(PACIFICA_HYBRID.road_load_a_n + PACIFICA_HYBRID.road_load_b_n_per_mps
                    * V_NORM_MPS + PACIFICA_HYBRID.road_load_c_n_per_mps2 * V_NORM_MPS**2,
                    V_NORM_MPS, False, 0.4)
    expected = float(equivalent_fuel_rate_gps(pf.fuel_rate_gps, pf.p_batt_w,
                                              DP_EQUIVALENCE_FACTOR))
    assert reference_mdot_norm() == pytest.approx(expected, rel=1e-12)
    # s = 1: the battery's ~6.9 kW at 35 mph priced at its energy content, 6.9e3 / 42.8e3 g/s
    assert float(pf.fuel_rate_gps) == 0.0 and 0.1 < expected < 0.3


def test_cruise_at_reference_speed_costs_one_unit_per_second_for_any_gamma():
    route = make_route(1000.0, [(0, 1000, 45)])
    s = np.linspace(0.0, 1000.0, 501)
    v = np.full_like(s, V_NORM_MPS)
    for gamma in (0.0, 0.3, 1.0):
        c = evaluate_profile_cost(route, s, v, gamma=gamma, ice_on=np.zeros(500, bool))
        assert c.J == pytest.approx(1000.0 / V_NORM_MPS, rel=1e-3)   # OCV drift only
        assert c.trip_time_s == pytest.approx(1000.0 / V_NORM_MPS, rel=1e-12)


def test_gamma_zero_prices_trip_time_exactly():
    route = make_route(200.0, [(0, 200, 25)], stops=[100.0])
    s = np.linspace(0.0, 200.0, 101)
    v = kinematic_profile(route, s)
    c = evaluate_profile_cost(route, s, v, gamma=0.0)
    expected = np.sum(2 * np.diff(s) / (v[:-1] + v[1:]))
    assert c.J == pytest.approx(expected, rel=1e-12)
    assert c.t_s[-1] == pytest.approx(expected, rel=1e-12)


def test_step_physics_work_equals_force_times_distance():
    phys = step_physics(np.array([0.0, 5.0, 10.0]), np.array([2.0, 5.0, 8.0]), 2.0, 0.01,
                        False, 0.4)
    np.testing.assert_allclose(phys.dt_s, [2.0, 0.4, 2 * 2.0 / 18.0])
    np.testing.assert_allclose(phys.a_mps2, [1.0, 0.0, -9.0])
    # the motor's wheel power over dt is the wheel work F ds
    wheel = phys.p_motor_w * phys.dt_s
    np.testing.assert_allclose(wheel[:2], phys.f_tr_n[:2] * 2.0, rtol=1e-12)


def test_free_mode_choice_is_never_worse_than_ev_only():
    route = make_route(2000.0, [(0, 2000, 45)], grade=[(0, 0.0), (1000, 0.04)])
    s = np.linspace(0.0, 2000.0, 1001)
    v = kinematic_profile(route, s, a_accel_mps2=1.5)
    free = evaluate_profile_cost(route, s, v)
    ev = evaluate_profile_cost(route, s, v, ice_on=np.zeros(1000, bool))
    assert free.J <= ev.J
    assert np.all(free.stage <= ev.stage + 1e-12)


def test_profile_errors_are_clear():
    route = make_route(100.0, [(0, 100, 25)])
    s = np.linspace(0.0, 100.0, 51)
    v = np.full_like(s, 5.0)
    v[10:12] = 0.0
    with pytest.raises(ValueError, match="both ends of step 10"):
        evaluate_profile_cost(route, s, v)
    with pytest.raises(ValueError, match="same length"):
        evaluate_profile_cost(route, s, v[:-1])
    with pytest.raises(ValueError, match="increasing"):
        evaluate_profile_cost(route, s[::-1], np.full_like(s, 5.0))
    with pytest.raises(ValueError, match=">= 0"):
        evaluate_profile_cost(route, s, np.full_like(s, -1.0))
    with pytest.raises(ValueError, match="gamma"):
        evaluate_profile_cost(route, s, np.full_like(s, 5.0), gamma=2.0)
    with pytest.raises(ValueError, match="one entry per step"):
        evaluate_profile_cost(route, s, np.full_like(s, 5.0), ice_on=np.zeros(3, bool))


def test_infeasible_profile_costs_infinity():
    route = make_route(100.0, [(0, 100, 45)])
    s = np.array([0.0, 2.0, 4.0])
    v = np.array([0.0, 20.0, 20.0])        # 100 m/s^2: far beyond the motor
    c = evaluate_profile_cost(route, s, v)
    assert not c.feasible[0] and c.J == float("inf")


def test_kinematic_profile_respects_caps_stops_and_rates():
    route = make_route(1000.0, [(0, 1000, 35)], stops=[500.0], turns=[(800.0, 10)])
    s = np.linspace(0.0, 1000.0, 501)
    v = kinematic_profile(route, s, fraction=0.9, a_accel_mps2=1.0, a_decel_mps2=-1.5)
    assert np.all(v <= 0.9 * np.asarray(route.speed_cap_at(s)) + 1e-12)
    assert v[0] == v[250] == v[-1] == 0.0
    a = np.diff(v**2) / (2 * np.diff(s))
    assert a.max() <= 1.0 + 1e-9 and a.min() >= -1.5 - 1e-9
    const = kinematic_profile(route, s, v_const_mps=25 * MPH)
    assert const.max() == pytest.approx(25 * MPH)
