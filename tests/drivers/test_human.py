"""Synthetic humans: parameters, population, and the batched driver's behaviour on small roads."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from koopenv.drivers.human import (
    DRIVER_18_EPISODE_S,
    STOP_ZONE_M,
    HumanDriver,
    HumanParams,
    sample_population,
    study_population,
    vehicle_force_limits_n,
)
from koopenv.drivers.road import RoadSensor
from koopenv.route import Route, SpeedLimit, StopSign, TrafficLight, Turn
from koopenv.vehicle import PACIFICA_HYBRID, step_speed, tractive_force_n

DT = 0.025
QUIET = HumanParams(noise_std_mps=0.0, fatigue_delay_rate=0.0, slow_tolerance_mps=1e9,
                    fast_tolerance_mps=1e9, limit_margin_mps=1e3)
"""A noise-free average person who takes any advice (no compliance limits), for exact checks
of following."""


class ConstantAdvisory:
    """An advisory with one speed before ``x_m`` and another after it."""

    def __init__(self, before: float, after: float | None = None, x_m: float = np.inf) -> None:
        self.before, self.after, self.x_m = before, before if after is None else after, x_m

    def speed_at(self, s_m):
        return np.where(np.asarray(s_m) < self.x_m, self.before, self.after)


def straight(length_m: float = 2000.0, limit_mps: float = 20.0, **elements) -> Route:
    return Route(name="test road", length_m=length_m,
                 speed_limits=(SpeedLimit(0.0, length_m, limit_mps),), **elements)


def drive(params, route, advisory, duration_s, *, v0=0.0, s0=0.0, seed=0):
    """Close the loop driver -> vehicle on ``route`` for ``duration_s``; traces (T, N)."""
    n = len(params)
    driver = HumanDriver(params, advisory=advisory, seed=seed)
    sensor = RoadSensor(route)
    v = np.full(n, float(v0))
    s = np.full(n, float(s0))
    driver.reset(v, np.zeros(n))
    out = {k: [] for k in ("t", "s", "v", "f", "phase", "light")}
    for k in range(int(round(duration_s / DT))):
        road = sensor.sense(k * DT, s, v)
        f = driver.step(advisory.speed_at(s), road)
        for key, val in (("t", np.full(n, k * DT)), ("s", s), ("v", v), ("f", f),
                         ("phase", road.light_phase), ("light", road.light_index)):
            out[key].append(np.array(val))
        v_next = step_speed(v, f, road.grade, DT)
        s = s + 0.5 * (v + v_next) * DT
        v = v_next
    return {k: np.array(val) for k, val in out.items()}


# --------------------------------------------------------------------------- parameters
def test_params_round_trip_and_unknown_keys():
    p = sample_population(1, seed=3)[0]
    assert HumanParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="unknown HumanParams keys.*valid keys"):
        HumanParams.from_dict({"reaction_delay": 0.5})


@pytest.mark.parametrize("change, field", [
    ({"throttle_tau_s": 0.0}, "throttle_tau_s"),
    ({"reaction_delay_s": 5.0}, "reaction_delay_s"),
    ({"style": "reckless"}, "style"),
    ({"inattention_start_s": (10.0,)}, "inattention_duration_s"),
    ({"emergency_decel_mps2": 1.0}, "emergency_decel_mps2"),
    ({"speed_offset_mps": float("nan")}, "speed_offset_mps"),
])
def test_params_reject_bad_values(change, field):
    with pytest.raises(ValueError, match=field):
        HumanParams(**change)


def test_population_deterministic_and_diverse():
    a, b = sample_population(40, seed=7), sample_population(40, seed=7)
    assert a == b
    assert sample_population(40, seed=8) != a
    assert {p.style for p in a} == {"cautious", "average", "assertive"}
    years = np.array([p.experience_years for p in a])
    assert years.min() < 3.0 and years.max() > 10.0
    assert any(p.rolling_stop_mps > 0 for p in a) and any(p.rolling_stop_mps == 0 for p in a)
    by_style = {s: np.mean([p.speed_offset_mps for p in a if p.style == s])
                for s in ("cautious", "assertive")}
    assert by_style["cautious"] < by_style["assertive"]


def test_study_population_drivers_17_and_18():
    people = study_population(18, seed=0)
    d17, d18 = people[16], people[17]
    assert d17.speed_gain == 1.0 and d17.speed_offset_mps == 0.0
    assert d17.inattention_start_s == () and d17.noise_std_mps <= 0.15
    t = np.arange(0.0, 800.0, DT)
    episode = d18.inattentive_at(t)
    assert episode[(t >= 515.0) & (t < 630.0)].all()
    assert not episode[(t < 515.0) | (t >= 630.0)].any()
    assert DRIVER_18_EPISODE_S == (515.0, 115.0)


# ------------------------------------------------------------------------------ driving
def test_reset_is_required():
    driver = HumanDriver([QUIET])
    road = RoadSensor(straight()).sense(0.0, np.zeros(1), np.zeros(1))
    with pytest.raises(RuntimeError, match="reset"):
        driver.step(np.ones(1), road)


def test_batch_equals_each_driver_alone():
    people = [dataclasses.replace(p, noise_std_mps=0.0) for p in sample_population(3, seed=1)]
    route = straight(1500.0, stop_signs=(StopSign(700.0),),
                     traffic_lights=(TrafficLight(1100.0, 60.0, 25.0, 4.0, 0.0),))
    adv = ConstantAdvisory(15.0)
    together = drive(people, route, adv, 60.0)
    for i, p in enumerate(people):
        alone = drive([p], route, adv, 60.0)
        np.testing.assert_array_equal(alone["v"][:, 0], together["v"][:, i])
        np.testing.assert_array_equal(alone["f"][:, 0], together["f"][:, i])


def test_steady_state_is_gain_times_advisory_plus_offset():
    p = dataclasses.replace(QUIET, speed_gain=1.04, speed_offset_mps=0.5)
    out = drive([p], straight(3000.0, limit_mps=25.0), ConstantAdvisory(15.0), 60.0)
    assert out["v"][-1, 0] == pytest.approx(1.04 * 15.0 + 0.5, abs=0.05)


def test_reaction_delay_in_samples():
    """Display-only advisory steps from 10 to 14 m/s: the force holds for exactly the delay."""
    p = dataclasses.replace(QUIET, reaction_delay_s=0.5)
    driver = HumanDriver([p])  # no profile: the shown value is what is perceived
    sensor = RoadSensor(straight(5000.0))
    v = np.array([10.0])
    s = np.zeros(1)
    driver.reset(v, tractive_force_n(v, 0.0))  # pedal already at the cruise force
    forces = []
    for k in range(200):
        shown = np.array([10.0 if k < 100 else 14.0])
        road = sensor.sense(k * DT, s, v)
        forces.append(driver.step(shown, road)[0])
        # hold the vehicle state so that only the advisory changes what the driver does
    forces = np.array(forces)
    lag = int(round(0.5 / DT))
    # the new reading is acted on exactly `lag` samples after it was seen
    np.testing.assert_allclose(forces[100:100 + lag], forces[99], rtol=0, atol=1e-9)
    assert forces[100 + lag] > forces[99] + 1.0


def test_preview_reacts_before_the_advisory_changes_under_the_car():
    p_far = dataclasses.replace(QUIET, preview_s=2.0, reaction_delay_s=0.3)
    p_near = dataclasses.replace(QUIET, preview_s=0.3, reaction_delay_s=0.3)
    adv = ConstantAdvisory(15.0, 8.0, x_m=400.0)
    out = drive([p_far, p_near], straight(1000.0), adv, 40.0, v0=15.0)
    cruise = out["f"][200]  # steady force at 15 m/s, well before the change
    after = np.arange(out["f"].shape[0]) > 200
    first_brake = [out["s"][np.argmax(after & (out["f"][:, i] < cruise[i] - 200.0)), i]
                   for i in range(2)]
    # the far-sighted driver starts slowing ~(2.0 - 0.3) s * 15 m/s earlier
    assert first_brake[1] - first_brake[0] > 15.0
    assert first_brake[0] < 400.0 - 15.0 * 1.5


def test_force_within_vehicle_limits_and_speed_nonnegative():
    people = sample_population(6, seed=2)
    route = straight(1200.0, stop_signs=(StopSign(500.0),))
    out = drive(people, route, ConstantAdvisory(30.0), 70.0)
    f_min, f_max = vehicle_force_limits_n(out["v"], PACIFICA_HYBRID)
    assert np.all(out["f"] >= f_min - 1e-9) and np.all(out["f"] <= f_max + 1e-9)
    assert np.all(out["v"] >= 0.0)


def test_full_stop_dwell_then_go():
    p = dataclasses.replace(QUIET, rolling_stop_mps=0.0, stop_dwell_s=2.0, stop_standoff_m=1.0)
    out = drive([p], straight(800.0, stop_signs=(StopSign(300.0),)), ConstantAdvisory(13.0),
                60.0)
    s, v = out["s"][:, 0], out["v"][:, 0]
    at_rest = (v == 0.0) & (s > 200.0) & (s <= 300.0)
    assert at_rest.any()
    assert 300.0 - 1.0 - STOP_ZONE_M <= s[at_rest].min() and s[at_rest].max() <= 300.0
    assert at_rest.sum() * DT >= 2.0
    assert s[-1] > 400.0  # and went on


def test_rolling_stop_stays_above_zero_below_line_speed():
    p = dataclasses.replace(QUIET, rolling_stop_mps=1.5)
    out = drive([p], straight(800.0, stop_signs=(StopSign(300.0),)), ConstantAdvisory(13.0),
                50.0)
    s, v = out["s"][:, 0], out["v"][:, 0]
    near = (s > 250.0) & (s <= 300.0)
    assert 0.5 < v[near].min() <= 1.5 + 0.3


def test_everyone_of_many_sampled_populations_finishes_the_route():
    """A person at rest short of a stop line always creeps up to it (a population of seed 1
    once had a rolling stopper standing 1.2 m short of the first stop sign for ever)."""
    from koopenv.advisory import solve_eco_driving
    from koopenv.data.study import simulate_drivers

    route = Route.default()
    people = [p for seed in range(1, 9) for p in sample_population(12, seed)]
    traces = simulate_drivers(people, route, solve_eco_driving(route), seed=3)
    assert all(tr["s_m"][-1] >= route.length_m - 6.0 for tr in traces)


def test_waits_at_red_and_goes_at_green():
    # red from t = 29 s to 60 s; the car reaches x = 400 m at ~13 m/s after ~35 s
    light = TrafficLight(400.0, 60.0, 25.0, 4.0, 0.0)
    out = drive([QUIET], straight(1000.0, traffic_lights=(light,)), ConstantAdvisory(12.0),
                80.0)
    s, v, t = out["s"][:, 0], out["v"][:, 0], out["t"][:, 0]
    crossing = np.argmax(s >= 400.0)
    assert t[crossing] >= 60.0  # crossed only after the red ended
    assert v[(t > 45.0) & (t < 59.0)].max() == 0.0  # waiting


@pytest.mark.parametrize("threshold, expect_go", [(1.0, True), (6.0, False)])
def test_dilemma_zone_decision(threshold, expect_go):
    """Yellow at t = 25 s when the car is ~30 m short at 15 m/s (needs ~3.9 m/s^2 to stop)."""
    light = TrafficLight(405.0, 60.0, 25.0, 3.0, 0.0)
    p = dataclasses.replace(QUIET, yellow_stop_decel_mps2=threshold, stop_standoff_m=0.5,
                            emergency_decel_mps2=7.0)
    out = drive([p], straight(900.0, limit_mps=20.0, traffic_lights=(light,)),
                ConstantAdvisory(15.0), 40.0, v0=15.0, s0=0.0)
    s, t = out["s"][:, 0], out["t"][:, 0]
    onset = np.argmax(t >= 25.0)
    assert 15.0 < 405.0 - s[onset] < 45.0
    crossed_before_green = bool((s[t < 60.0] >= 405.0).any())
    assert crossed_before_green == expect_go


def test_inattention_drifts_to_own_speed_and_back():
    p = dataclasses.replace(QUIET, preferred_speed_ratio=0.7, inattention_start_s=(30.0,),
                            inattention_duration_s=(40.0,))
    out = drive([p], straight(3000.0, limit_mps=20.0), ConstantAdvisory(18.0), 110.0)
    t, v = out["t"][:, 0], out["v"][:, 0]
    assert v[(t > 25.0) & (t < 30.0)].mean() == pytest.approx(18.0, abs=0.3)
    assert v[(t > 62.0) & (t < 70.0)].mean() == pytest.approx(14.0, abs=1.0)
    assert v[t > 100.0].mean() == pytest.approx(18.0, abs=0.5)


def test_inattentive_driver_still_slows_for_a_turn():
    p = dataclasses.replace(QUIET, preferred_speed_ratio=1.0, inattention_start_s=(0.0,),
                            inattention_duration_s=(1000.0,))
    route = straight(1500.0, limit_mps=20.0, turns=(Turn(800.0, 5.0),))
    out = drive([p], route, ConstantAdvisory(20.0), 100.0)
    s, v = out["s"][:, 0], out["v"][:, 0]
    assert v[(s > 790.0) & (s < 810.0)].max() < 5.0 + 1.5


# ---------------------------------------------------------------------------- road view
def test_road_sensor_agrees_with_the_route_queries():
    route = Route.default()
    rng = np.random.default_rng(0)
    s = np.concatenate([rng.uniform(0.0, route.length_m, 500), route.stop_positions_m,
                        route.light_positions_m, [0.0, route.length_m, 889.99, 890.0, 910.0]])
    t = rng.uniform(0.0, 900.0, s.size)
    road = RoadSensor(route).sense(t, s, np.ones(s.size))
    np.testing.assert_array_equal(road.cap_mps, route.speed_cap_at(s))
    np.testing.assert_array_equal(road.limit_mps, route.speed_limit_at(s))
    np.testing.assert_allclose(road.grade, route.grade_at(s), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(road.stop_pos_m, route.next_stop_sign(s))
    index, position = route.next_traffic_light(s)
    np.testing.assert_array_equal(road.light_index, index)
    np.testing.assert_array_equal(road.light_dist_m, position - s)
    phase, ttc = route.light_phase(index, t)
    np.testing.assert_array_equal(road.light_phase, phase)
    np.testing.assert_allclose(road.light_time_to_change_s, ttc, rtol=0, atol=1e-9)
    # the next change of the cap: the cap just after it differs, just before it does not
    # (checked at the random positions; exactly on a closed turn-zone edge is measure zero)
    ahead = np.isfinite(road.next_cap_dist_m) & (np.arange(s.size) < 500)
    x = s[ahead] + road.next_cap_dist_m[ahead]
    np.testing.assert_array_equal(route.speed_cap_at(x + 1e-6), road.next_cap_mps[ahead])
    np.testing.assert_array_equal(route.speed_cap_at(x - 1e-6), road.cap_mps[ahead])
