"""Route queries against hand computations on the hand-made route (see conftest.py)."""

import numpy as np
import pytest

from koopenv.route import GREEN, RED, TURN_ZONE_HALF_M, YELLOW, Route, SpeedLimit, StopSign

MPH = 0.44704
V25, V35, V45 = 25 * MPH, 35 * MPH, 45 * MPH


def test_speed_limit_new_segment_wins_at_boundary(hand_route):
    s = np.array([0.0, 299.999, 300.0, 699.999, 700.0, 1000.0])
    np.testing.assert_array_equal(hand_route.speed_limit_at(s), [V25, V25, V45, V45, V35, V35])


def test_speed_limit_clamps_outside_route_and_keeps_shape(hand_route):
    np.testing.assert_array_equal(hand_route.speed_limit_at([-5.0, 1e4]), [V25, V35])
    out = hand_route.speed_limit_at(np.full((2, 3), 500.0))
    assert out.shape == (2, 3)
    scalar = hand_route.speed_limit_at(150.0)
    assert np.ndim(scalar) == 0 and scalar == V25


def test_turn_caps_closed_zone_and_min_combination(hand_route):
    assert TURN_ZONE_HALF_M == 10.0
    s = np.array([289.99, 290.0, 300.0, 310.0, 310.01, 315.0, 315.01, 984.99, 985.0, 1000.0])
    expected = [V25, 10 * MPH, 10 * MPH, 10 * MPH, 15 * MPH, 15 * MPH, V45, V35, 12 * MPH,
                12 * MPH]
    np.testing.assert_array_equal(hand_route.speed_cap_at(s), expected)


def test_cap_never_exceeds_limit(hand_route):
    s = np.linspace(-10, 1010, 2041)
    assert np.all(hand_route.speed_cap_at(s) <= hand_route.speed_limit_at(s))


def test_max_speed_profile_zero_at_stop_grid_points(hand_route):
    grid = np.arange(0.0, 1000.0 + 1e-9, 2.0)
    vmax = hand_route.max_speed_profile(grid)
    zero = np.flatnonzero(vmax == 0.0)
    np.testing.assert_array_equal(grid[zero], [200.0, 1000.0])
    keep = np.ones(grid.size, bool)
    keep[zero] = False
    np.testing.assert_array_equal(vmax[keep], hand_route.speed_cap_at(grid)[keep])


def test_max_speed_profile_nearest_point_and_ties(hand_route):
    # 200 lies midway between 190 and 210: the earlier point stops; 1000 -> 995 is nearest.
    vmax = hand_route.max_speed_profile([0.0, 190.0, 210.0, 995.0])
    np.testing.assert_array_equal(vmax == 0.0, [False, True, False, True])
    vmax = hand_route.max_speed_profile([0.0, 150.0, 195.0, 400.0])
    np.testing.assert_array_equal(vmax == 0.0, [False, False, True, False])


def test_max_speed_profile_ignores_stops_outside_grid(hand_route):
    vmax = hand_route.max_speed_profile(np.linspace(300.0, 900.0, 61))
    assert np.all(vmax > 0.0)


@pytest.mark.parametrize("grid", [[0.0, 10.0, 5.0], [1.0, 1.0], [], [[0.0, 1.0]]])
def test_max_speed_profile_rejects_bad_grids(hand_route, grid):
    with pytest.raises(ValueError, match="s_grid_m"):
        hand_route.max_speed_profile(grid)


def test_grade_linear_between_points_constant_beyond(hand_route):
    s = [0.0, 100.0, 150.0, 200.0, 300.0, 400.0, 1000.0]
    np.testing.assert_allclose(hand_route.grade_at(s),
                               [0.0, 0.0, 0.01, 0.02, 0.005, -0.01, -0.01], rtol=0, atol=1e-15)


def test_next_stop_sign_at_exact_positions_and_past_the_last(hand_route):
    s = np.array([0.0, 199.999, 200.0, 200.001, 1000.0, 1000.1])
    np.testing.assert_array_equal(hand_route.next_stop_sign(s),
                                  [200.0, 200.0, 200.0, 1000.0, 1000.0, np.inf])
    assert hand_route.next_stop_sign(500.0) == 1000.0


def test_next_traffic_light_index_and_position(hand_route):
    idx, pos = hand_route.next_traffic_light(np.array([0.0, 500.0, 500.5, 800.0, 801.0]))
    np.testing.assert_array_equal(idx, [0, 0, 1, 1, -1])
    np.testing.assert_array_equal(pos, [500.0, 500.0, 800.0, 800.0, np.inf])
    assert idx.dtype.kind == "i"
    i, p = hand_route.next_traffic_light(600.0)
    assert (i, p) == (1, 800.0)


def test_next_speed_limit(hand_route):
    pos, lim = hand_route.next_speed_limit(np.array([-1.0, 0.0, 300.0, 699.0, 700.0, 1000.0]))
    np.testing.assert_array_equal(pos, [0.0, 300.0, 700.0, 700.0, np.inf, np.inf])
    np.testing.assert_array_equal(lim, [V25, V45, V35, V35, V35, V35])


# light 0: cycle 60, green 30, yellow 5, offset 10:
#   green [10, 40), yellow [40, 45), red [45, 70)
# light 1: cycle 90, green 40, yellow 4, offset -20:
#   green [-20, 20), yellow [20, 24), red [24, 70)
LIGHT_CASES = [
    (0, 10.0, GREEN, 30.0), (0, 39.5, GREEN, 0.5), (0, 40.0, YELLOW, 5.0), (0, 44.0, YELLOW, 1.0),
    (0, 45.0, RED, 25.0), (0, 69.5, RED, 0.5), (0, 70.0, GREEN, 30.0), (0, 0.0, RED, 10.0),
    (0, -50.0, GREEN, 30.0), (0, 10.0 + 600.0, GREEN, 30.0),
    (1, 0.0, GREEN, 20.0), (1, 20.0, YELLOW, 4.0), (1, 24.0, RED, 46.0), (1, 69.0, RED, 1.0),
    (1, 70.0, GREEN, 40.0), (1, -20.0, GREEN, 40.0),
]


@pytest.mark.parametrize(("index", "t", "phase", "ttc"), LIGHT_CASES)
def test_light_phase_hand_values(hand_route, index, t, phase, ttc):
    got_phase, got_ttc = hand_route.light_phase(index, t)
    assert (int(got_phase), float(got_ttc)) == (phase, pytest.approx(ttc, abs=1e-9))


def test_light_phase_durations_over_one_cycle(hand_route):
    t = np.arange(0.0, 60.0, 0.5)  # exactly one cycle of light 0
    phase, _ = hand_route.light_phase(0, t)
    assert np.bincount(phase, minlength=3).tolist() == [60, 10, 50]


def test_light_phase_changes_exactly_when_announced(hand_route):
    rng = np.random.default_rng(0)
    t = rng.uniform(-500.0, 500.0, 200)
    for index in (0, 1):
        phase, ttc = hand_route.light_phase(index, t)
        assert np.all((ttc > 0) & (ttc <= hand_route.traffic_lights[index].cycle_s))
        before, _ = hand_route.light_phase(index, t + ttc - 1e-6)
        after, _ = hand_route.light_phase(index, t + ttc + 1e-6)
        np.testing.assert_array_equal(before, phase)
        np.testing.assert_array_equal(after, (phase + 1) % 3)


def test_light_phase_broadcasts_and_no_light_is_green(hand_route):
    phase, ttc = hand_route.light_phase(np.array([0, 1, -1]), 0.0)
    np.testing.assert_array_equal(phase, [RED, GREEN, GREEN])
    np.testing.assert_array_equal(ttc, [10.0, 20.0, np.inf])
    phase, ttc = hand_route.light_phase(np.array([[0], [1]]), np.array([0.0, 40.0]))
    assert phase.shape == (2, 2)
    np.testing.assert_array_equal(phase, [[RED, YELLOW], [GREEN, RED]])


def test_light_without_red_cycles_green_yellow(hand_doc):
    hand_doc["traffic_lights"][0].update(green_s=55, yellow_s=5)
    r = Route.from_dict(hand_doc)
    phase, _ = r.light_phase(0, np.arange(0.0, 120.0, 0.5))
    assert RED not in phase and YELLOW in phase


@pytest.mark.parametrize("index", [2, -2, 0.5])
def test_light_phase_bad_index(hand_route, index):
    with pytest.raises(ValueError, match="index"):
        hand_route.light_phase(index, 0.0)


def test_route_without_stops_or_lights():
    r = Route("bare", 100.0, (SpeedLimit(0, 100, V25),))
    assert r.next_stop_sign(0.0) == np.inf
    idx, pos = r.next_traffic_light(np.array([0.0, 50.0]))
    np.testing.assert_array_equal(idx, [-1, -1])
    np.testing.assert_array_equal(pos, [np.inf, np.inf])
    assert r.light_phase(-1, 5.0) == (GREEN, np.inf)
    assert np.all(r.max_speed_profile(np.linspace(0, 100, 11)) == V25)


def test_min_travel_time_closed_form():
    """A 400 m stretch at 10 m/s from rest, a = d = 1 m/s^2: trapezoid speed profiles."""
    v, a = 10.0, 1.0
    r = Route("t", 400.0, (SpeedLimit(0, 400, v),))
    # accelerate 50 m (10 s), then cruise 350 m (35 s); no stop at the end
    assert r.min_travel_time_s(a, a, ds_m=0.5) == pytest.approx(45.0, rel=1e-3)
    r = Route("t", 400.0, (SpeedLimit(0, 400, v),), stop_signs=(StopSign(400.0),))
    # 50 m up, 300 m cruise, 50 m down: 10 + 30 + 10 s
    assert r.min_travel_time_s(a, a, ds_m=0.5) == pytest.approx(50.0, rel=1e-3)
    assert r.travel_time_at_cap_s(ds_m=1.0) == pytest.approx(40.0, rel=1e-9)


def test_max_speed_profile_grid_short_of_a_stop(hand_route):
    """A grid ending half a step or less before a stop still stops at its last point."""
    vmax = hand_route.max_speed_profile(np.arange(0.0, 1000.0, 3.0))  # ends at 999
    assert vmax[-1] == 0.0
    vmax = hand_route.max_speed_profile(np.arange(0.0, 1000.0, 2.0))  # ends a full step short
    assert vmax[-1] > 0.0
    vmax = hand_route.max_speed_profile(np.arange(0.0, 990.0, 10.0))  # ends at 980
    assert vmax[-1] > 0.0
    assert hand_route.max_speed_profile([200.0])[0] == 0.0
    assert hand_route.max_speed_profile([201.0])[0] > 0.0
