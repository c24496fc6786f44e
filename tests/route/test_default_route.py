"""The shipped default route loads, round-trips and has the properties it claims."""

import json
from importlib import resources

import numpy as np

from koopenv.route import Route, mps_to_mph


def _default_doc():
    text = resources.files("koopenv.route").joinpath("data", "columbus_commute.json").read_text()
    return json.loads(text)


def test_default_loads_and_is_cached():
    r = Route.default()
    assert r is Route.default()
    assert r.length_m == 7400.0
    assert "synthetic" in r.name.lower() and "SYNTHETIC" in r.description
    assert "Columbus" in r.name


def test_default_file_is_in_canonical_form(tmp_path):
    """The shipped file is exactly what to_json writes, so edits show as clean diffs."""
    r = Route.default()
    assert r.to_dict() == _default_doc()
    assert Route.from_json(r.to_json(tmp_path / "d.json")) == r


def test_default_speed_limits():
    r = Route.default()
    mph = [mps_to_mph(x.limit_mps) for x in r.speed_limits]
    assert set(mph) == {25.0, 35.0, 45.0}
    longest_45 = max(x.end_m - x.start_m for x in r.speed_limits if mps_to_mph(x.limit_mps) == 45)
    assert longest_45 >= 1200.0


def test_default_stops_lights_turns():
    r = Route.default()
    assert 3 <= len(r.stop_signs) <= 5
    assert r.stop_signs[-1].position_m == r.length_m  # every trip ends at rest
    assert 5 <= len(r.traffic_lights) <= 7
    for light in r.traffic_lights:
        assert 60.0 <= light.cycle_s <= 120.0
        assert 3.0 <= light.yellow_s <= 5.0
        assert light.green_s >= 20.0 and light.red_s >= 20.0
    assert 3 <= len(r.turns) <= 4
    assert all(10.0 <= mps_to_mph(t.max_speed_mps) <= 15.0 for t in r.turns)


def test_default_is_flat_but_for_one_gentle_rise():
    r = Route.default()
    g = r.grade_at(np.linspace(0.0, r.length_m, 7401))
    assert np.max(np.abs(g)) == 0.01
    assert np.min(g) == 0.0
    climb_m = np.trapezoid(g, dx=1.0)
    assert 4.0 <= climb_m <= 6.0


def test_default_trip_takes_about_ten_to_twelve_minutes():
    """Quickest legal trip (lights green) plus the mean red wait of a random arrival,
    sum r^2 / (2 C) (Webster's uniform delay at zero saturation), brackets 10-12 min with
    a typical driver somewhat under the limits."""
    r = Route.default()
    t_min = r.min_travel_time_s()
    red_wait = sum(x.red_s**2 / (2 * x.cycle_s) for x in r.traffic_lights)
    assert 480.0 <= t_min <= 600.0
    assert 560.0 <= t_min + red_wait <= 660.0


def test_default_max_speed_profile_on_dp_grid():
    r = Route.default()
    grid = np.arange(0.0, r.length_m + 1.0, 2.0)
    vmax = r.max_speed_profile(grid)
    np.testing.assert_array_equal(grid[vmax == 0.0], [x.position_m for x in r.stop_signs])
    assert vmax.max() == 45 * 0.44704


def test_default_lights_show_every_phase():
    r = Route.default()
    t = np.arange(0.0, 600.0, 0.25)
    for i in range(len(r.traffic_lights)):
        phase, _ = r.light_phase(i, t)
        assert set(np.unique(phase)) == {0, 1, 2}
