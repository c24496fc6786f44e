"""The synthetic study: shape, physics, stops and lights, diversity, energy, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.data import (
    COLUMN_NAMES,
    DT_S,
    SCHEMA_VERSION,
    compliance_rmse_mps,
    compute_energy,
    generate_study,
    kinematic_profile,
    signal_stop_mask,
)
from koopenv.route import Route, SpeedLimit, StopSign, TrafficLight, mph_to_mps, mps_to_mph
from koopenv.vehicle import PACIFICA_HYBRID, power_flow, soc_rate_per_s


def test_shape_columns_and_meta(study, route):
    assert len(study) == 18 and list(study) == list(range(1, 19))
    for i, log in study.items():
        assert list(log.columns) == list(COLUMN_NAMES)
        assert (log["driver_id"] == i).all()
        np.testing.assert_allclose(np.diff(log["t_s"]), DT_S)
        assert log["ice_on"].dtype == bool
    assert study[18]["v_mps"].size == len(study[18])
    for key in ("seed", "route_name", "sample_rate_hz", "schema_version", "advisory", "soc0"):
        assert key in study.meta
    assert study.meta["schema_version"] == SCHEMA_VERSION
    assert study.meta["route_name"] == route.name
    assert set(study.params) == set(study)


def test_total_duration_near_the_papers(study):
    hours = study.total_duration_s / 3600.0
    assert 3.4 * 0.85 <= hours <= 3.4 * 1.15


def test_every_driver_reaches_the_end(study, route):
    for log in study.values():
        assert log["s_m"].iloc[-1] >= route.length_m - 5.0
        assert log["s_m"].iloc[0] == 0.0 and log["v_mps"].iloc[0] == 0.0


def test_speeds_within_zero_and_limit_plus_10_mph(study, route):
    for log in study.values():
        v = log["v_mps"].to_numpy()
        limit = np.asarray(route.speed_limit_at(log["s_m"].to_numpy()))
        assert v.min() >= 0.0
        assert np.all(v <= limit + mph_to_mps(10.0))


def test_accelerations_in_human_range(study):
    pooled = np.concatenate([log["a_mps2"].to_numpy() for log in study.values()])
    assert np.percentile(pooled, 1) >= -4.0 and np.percentile(pooled, 99) <= 3.0
    for log in study.values():
        a = log["a_mps2"].to_numpy()
        assert np.percentile(a, 1) >= -4.0 and np.percentile(a, 99) <= 3.0


def test_stop_signs_full_or_rolling_as_the_person_does(study, route):
    for i, log in study.items():
        p = study.params[i]
        s, v = log["s_m"].to_numpy(), log["v_mps"].to_numpy()
        for pos in route.stop_positions_m:
            near = (s >= pos - 30.0) & (s <= pos)
            lowest = v[near].min()
            if p.rolling_stop_mps == 0.0:
                assert lowest == 0.0, f"driver {i} did not stop at {pos} m"
            else:
                assert lowest <= p.rolling_stop_mps + 0.3, f"driver {i} rolled fast at {pos}"
                assert lowest <= mph_to_mps(5.0)


def test_no_red_light_running_unless_the_dilemma_rule_said_go(study, route):
    lights = route.traffic_lights
    for i, log in study.items():
        p = study.params[i]
        s, v, t = (log[c].to_numpy() for c in ("s_m", "v_mps", "t_s"))
        for j, light in enumerate(lights):
            k = int(np.argmax(s >= light.position_m))
            if s[k] < light.position_m:
                continue  # finished before it (cannot happen on the default route)
            phase, ttc = route.light_phase(j, t[k])
            if phase != 2:
                continue
            red_s = light.cycle_s - light.green_s - light.yellow_s
            t_yellow = t[k] - (red_s - ttc) - light.yellow_s
            ky = int(np.ceil(t_yellow / DT_S - 1e-9))
            d = light.position_m - s[ky] - p.stop_standoff_m
            needed = v[ky] ** 2 / (2.0 * max(d, 0.1))
            assert needed > p.yellow_stop_decel_mps2, (
                f"driver {i} crossed light {j} on red although it could have stopped at yellow")


def test_people_wait_at_red_lights_somewhere(study, route):
    held = [signal_stop_mask(log, route).any() for log in study.values()]
    assert sum(held) >= 9  # the advisory ignores signals, so most people meet some red


def test_compliance_spreads_over_a_few_mph(study, route):
    summary = study.summary()
    rmse = summary["rmse_mph"]
    assert 0.5 < rmse.min() < 2.5 and rmse.max() < 10.0
    assert rmse.max() - rmse.min() > 2.0
    assert summary.set_index("driver_id").loc[17, "rmse_mph"] <= rmse.median()
    trip = summary["trip_time_s"]
    assert trip.max() - trip.min() > 60.0
    assert trip.nunique() == len(trip)


def test_driver_18_drifts_inside_its_episode(study, route):
    log = study[18]
    inside = study.params[18].inattentive_at(log["t_s"].to_numpy())
    following = ~signal_stop_mask(log, route)
    assert (inside & following).sum() > 40 * 30  # at least 30 s of the episode to compare
    rmse_in = compliance_rmse_mps(log, inside & following)
    rmse_out = compliance_rmse_mps(log, ~inside & following)
    assert rmse_in > 1.8 * rmse_out
    assert mps_to_mph(rmse_in - rmse_out) > 1.5


def test_energy_columns_follow_the_vehicle_model(study):
    log = study[17]
    assert log["soc"].iloc[0] == 0.40 and log["fuel_g"].iloc[0] == 0.0
    assert np.all(np.diff(log["fuel_g"]) >= 0.0)
    assert log["soc"].iloc[-1] < 0.40
    # the fixed-point sweeps give the step-by-step forward-Euler trace
    v, f = log["v_mps"].to_numpy()[:4000], log["f_tr_n"].to_numpy()[:4000]
    soc = np.empty(v.size)
    soc[0] = 0.40
    for k in range(v.size - 1):
        elec = power_flow(f[k], v[k], False, soc[k])
        ice = (not bool(elec.feasible) and f[k] * v[k] > 0) or soc[k] <= PACIFICA_HYBRID.soc_min
        flow = power_flow(f[k], v[k], ice, soc[k])
        soc[k + 1] = soc[k] + DT_S * float(soc_rate_per_s(flow.p_batt_w, soc[k]))
    np.testing.assert_allclose(log["soc"].to_numpy()[:4000], soc, rtol=0, atol=1e-12)


def test_engine_starts_only_when_the_electric_path_cannot_drive():
    v = np.array([10.0, 10.0, 25.0, 5.0])
    f = np.array([1000.0, -3000.0, 5000.0, 0.0])  # 10 kW, braking, 125 kW (> motor), idle
    energy = compute_energy(v, f, soc0=0.40)
    np.testing.assert_array_equal(energy["ice_on"], [False, False, True, False])
    assert energy["fuel_g"][-1] > 0.0


def _short_route() -> Route:
    return Route(name="short", length_m=900.0,
                 speed_limits=(SpeedLimit(0.0, 900.0, mph_to_mps(30.0)),),
                 stop_signs=(StopSign(300.0), StopSign(900.0)),
                 traffic_lights=(TrafficLight(600.0, 40.0, 18.0, 3.5, 5.0),))


def test_deterministic_by_seed():
    route = _short_route()
    prof = kinematic_profile(route)
    a = generate_study(4, seed=5, route=route, profile=prof)
    b = generate_study(4, seed=5, route=route, profile=prof)
    c = generate_study(4, seed=6, route=route, profile=prof)
    assert a.equals(b)
    assert a.params == b.params
    assert not all(a[k].equals(c[k]) for k in a)


def test_params_must_match_the_driver_count():
    route = _short_route()
    with pytest.raises(ValueError, match="n_drivers"):
        generate_study(3, route=route, profile=kinematic_profile(route),
                       params=())
