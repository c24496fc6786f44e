"""IDM: agreement with highway-env's IDMVehicle.acceleration, stop lines, batched driver."""

import itertools

import numpy as np
import pytest

from koopenv.drivers.idm import IDMDriver, IDMParams, idm_acceleration, stop_line_gap_m

hw_road = pytest.importorskip("highway_env.road.road")
hw_lane = pytest.importorskip("highway_env.road.lane")
hw_behavior = pytest.importorskip("highway_env.vehicle.behavior")
hw_kinematics = pytest.importorskip("highway_env.vehicle.kinematics")

SPEEDS = [0.0, 0.005, 3.0, 12.0, 25.0]
DESIRED = [0.0, 0.004, 8.0, 15.0, 30.0]
GAPS = [0.5, 10.0, 30.0, 120.0]
LEAD_SPEEDS = [0.0, 10.0, 28.0]


def one_lane_road(speed_limit):
    net = hw_road.RoadNetwork()
    lane = hw_lane.StraightLane([0.0, 0.0], [10_000.0, 0.0], speed_limit=speed_limit)
    net.add_lane("a", "b", lane)
    return hw_road.Road(network=net, np_random=np.random.default_rng(0)), lane


def highway_env_acceleration(v, v_des, gap, v_lead, speed_limit=1e6):
    road, lane = one_lane_road(speed_limit)
    ego = hw_behavior.IDMVehicle(road, lane.position(100.0, 0.0), heading=lane.heading_at(100.0),
                                 speed=v, enable_lane_change=False)
    ego.target_speed = v_des  # the constructor would replace a target of 0 by the own speed
    road.vehicles.append(ego)
    front = None
    if np.isfinite(gap):
        front = hw_kinematics.Vehicle(road, lane.position(100.0 + gap, 0.0),
                                      heading=lane.heading_at(100.0 + gap), speed=v_lead)
        road.vehicles.append(front)
        assert road.neighbour_vehicles(ego)[0] is front  # the one-lane road sees the leader
    return ego.acceleration(ego, front_vehicle=front)


def test_agrees_with_highway_env_with_a_leader():
    cases = list(itertools.product(SPEEDS, DESIRED, GAPS, LEAD_SPEEDS))
    ref = np.array([highway_env_acceleration(*c) for c in cases])
    v, v_des, gap, v_lead = map(np.array, zip(*cases, strict=True))
    ours = idm_acceleration(v, v_des, gap, v_lead)  # batched in one call
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-9)


def test_agrees_with_highway_env_on_a_free_road_and_with_a_limit():
    cases = list(itertools.product(SPEEDS, DESIRED))
    for limit in (1e6, 13.0):
        ref = np.array([highway_env_acceleration(v, d, np.inf, 0.0, limit) for v, d in cases])
        v, v_des = map(np.array, zip(*cases, strict=True))
        lim = None if limit > 1e5 else limit
        np.testing.assert_allclose(idm_acceleration(v, v_des, speed_limit_mps=lim), ref,
                                   rtol=1e-12, atol=1e-9)


def test_free_road_equilibrium_at_desired_speed():
    assert idm_acceleration(15.0, 15.0) == pytest.approx(0.0, abs=1e-12)
    assert idm_acceleration(10.0, 15.0) > 0 > idm_acceleration(20.0, 15.0)


def force_double(v, a, grade):
    return 2000.0 * np.asarray(a) + 150.0 + 0.0 * np.asarray(v)


def test_driver_halts_at_a_stop_line():
    drv = IDMDriver(force_fn=force_double)
    drv.reset(np.array([15.0, 8.0]), np.zeros(2))
    line = np.array([120.0, 60.0])  # distance of each car's line ahead [m]
    pos = np.zeros(2)

    class Road:
        lead_speed_mps = 0.0
        grade = 0.0

    road = Road()
    for _ in range(int(60 / drv.dt)):
        road.gap_m = stop_line_gap_m(line - pos)
        v_before = drv.v_mps.copy()
        drv.step(np.array([15.0, 15.0]), road)
        pos += 0.5 * (v_before + drv.v_mps) * drv.dt
    np.testing.assert_allclose(drv.v_mps, 0.0, atol=0.05)
    assert np.all(pos <= line) and np.all(pos > line - 1.5)  # at the line, not over it


def test_driver_command_is_clipped_and_speed_nonnegative():
    p = IDMParams()
    drv = IDMDriver(p, force_fn=force_double)
    drv.reset(np.array([20.0]), np.zeros(1))

    class Close:
        gap_m = 1.0
        lead_speed_mps = 0.0

    a = drv.acceleration(np.array([20.0]), Close())
    assert a[0] == -p.acc_max_mps2
    f = drv.step(np.array([20.0]), Close())
    np.testing.assert_allclose(f, 2000.0 * -6.0 + 150.0)
    for _ in range(200):
        drv.step(np.array([20.0]), Close())
    assert np.all(drv.v_mps >= 0.0)


def test_simulate_matches_step_loop():
    drv = IDMDriver(force_fn=force_double)
    u = np.linspace(5.0, 20.0, 80)
    xs = drv.simulate(np.array([3.0, 500.0]), u)
    assert xs.shape == (81, 2) and xs[0].tolist() == [3.0, 500.0]
    drv2 = IDMDriver(force_fn=force_double)
    drv2.reset([3.0], [500.0])
    v = [drv2.step(u[k:k + 1]) and drv2.v_mps[0] for k in range(80)]
    np.testing.assert_allclose(xs[1:, 0], v)


def test_bad_params():
    with pytest.raises(ValueError):
        IDMParams(comfort_acc_min_mps2=1.0)


def test_driver_serves_a_stop_sign_and_red_light_from_road_ahead():
    """With RoadAhead-like input: halt at the stop sign, go on, halt at the red light."""
    from types import SimpleNamespace

    drv = IDMDriver(force_fn=force_double)
    drv.reset(np.array([12.0]), np.zeros(1))
    s, stop, light = np.zeros(1), 150.0, 400.0
    halted_at = []
    for _ in range(int(120 / drv.dt)):
        road = SimpleNamespace(
            grade=np.zeros(1), stop_pos_m=np.array([stop if s[0] <= stop else np.inf]),
            stop_dist_m=np.array([stop - s[0] if s[0] <= stop else np.inf]),
            light_dist_m=np.array([light - s[0] if s[0] <= light else np.inf]),
            light_phase=np.array([2]))
        v = drv.v_mps.copy()
        drv.step(np.array([12.0]), road)
        s += 0.5 * (v + drv.v_mps) * drv.dt
        if drv.v_mps[0] < 0.1 and (not halted_at or abs(s[0] - halted_at[-1]) > 5):
            halted_at.append(s[0])
    assert len(halted_at) == 2
    assert np.all(np.array(halted_at) <= [stop, light])
    np.testing.assert_allclose(halted_at, [stop, light], atol=1.5)
