"""The identification protocol and record_trips: trips driven in the env, logged in the schema."""

import numpy as np
import pytest

from koopenv.data import validate_log
from koopenv.data.fitting import fit_study_model
from koopenv.data.protocol import (
    HOLD_RANGE_S,
    CapAdvisor,
    IdentificationProtocol,
    PiecewiseOffsetAdvisor,
    ScaledProfileAdvisor,
)
from koopenv.data.recording import record_trips
from koopenv.route import Route, SpeedLimit, StopSign


@pytest.fixture(scope="module")
def short_route():
    return Route(name="short", length_m=900.0,
                 speed_limits=(SpeedLimit(0.0, 500.0, 11.2), SpeedLimit(500.0, 900.0, 15.6)),
                 stop_signs=(StopSign(400.0), StopSign(900.0)))


@pytest.fixture(scope="module")
def trips(short_route):
    advisors = [PiecewiseOffsetAdvisor(3), ScaledProfileAdvisor(0.8), CapAdvisor()]
    return record_trips("human:17", advisors, [5, 6], route=short_route, driver_id=17)


def test_schedule_holds_each_offset_8_to_20_s_over_the_whole_range():
    adv = PiecewiseOffsetAdvisor(11)
    holds = np.diff(adv.change_s)
    assert HOLD_RANGE_S[0] <= holds.min() and holds.max() <= HOLD_RANGE_S[1]
    assert adv.levels.min() < -0.8 and adv.levels.max() > 0.8
    t = np.array([0.0, adv.change_s[1] - 1e-6, adv.change_s[1]])
    a = adv.action_at(t, np.zeros(3), 5.0)
    assert a[0] == a[1] == adv.levels[0] and a[2] == adv.levels[1]
    assert np.array_equal(PiecewiseOffsetAdvisor(11).levels, adv.levels)


def test_protocol_trips_are_seeded_and_named():
    p = IdentificationProtocol(seed=2)
    names = [a.name for a, _ in p.trips(4)]
    assert len(names) == 6 and names[-1] == "speed_limit" and names[-2].startswith("scaled:")
    assert [a.name for a, _ in p.trips(4)] == names
    assert [a.name for a, _ in p.trips(5)] != names
    with pytest.raises(ValueError, match="n_offset_trips"):
        IdentificationProtocol(n_offset_trips=-1)


def test_record_trips_gives_schema_logs_with_what_was_shown(trips, short_route):
    assert len(trips) == 6
    assert list(trips.trips.advisor) == ["offsets:3"] * 2 + ["scaled:0.800"] * 2 + \
        ["speed_limit"] * 2
    assert trips.trip_keys(17) == [1, 2, 3, 4, 5, 6] and trips.driver_ids == [17]
    for key in trips:
        df = validate_log(trips[key], source=f"trip {key}")
        assert (df.driver_id == 17).all()
        assert df.s_m.iloc[-1] >= short_route.length_m - 5.0  # the trip was finished
        cap = np.asarray(short_route.speed_cap_at(df.s_m.to_numpy()))
        assert np.all(df.v_ref_mps <= cap.max() + 1e-9) and np.all(df.v_ref_mps >= 0.0)
        assert np.all(df.v_mps >= 0.0)
    # the cap advisor showed the cap: 11.2 m/s on the first segment
    first = trips[5]
    assert np.allclose(first.v_ref_mps[(first.s_m > 50) & (first.s_m < 350)], 11.2, atol=1e-9)
    # a scaled-profile trip and the cap trip differ in what was shown
    assert not np.allclose(trips[3].v_ref_mps.iloc[:2000], trips[5].v_ref_mps.iloc[:2000])


def test_recorded_trips_are_deterministic(trips, short_route):
    again = record_trips("human:17", [ScaledProfileAdvisor(0.8)], [5], route=short_route,
                         driver_id=17)
    assert again[1].equals(trips[3])


def test_recorded_trips_fit_a_model(trips, short_route):
    model = fit_study_model(trips, [17], preview_s=1.0, route=short_route)
    assert model.is_fitted and model.spectral_radius_ <= 1.0
    with pytest.raises(ValueError, match="not in the study"):
        fit_study_model(trips, [3], route=short_route)


def test_record_trips_rejects_empty_input(short_route):
    with pytest.raises(ValueError, match="at least one advisor"):
        record_trips("human:17", [], [1], route=short_route)
    with pytest.raises(ValueError, match=">= 1"):
        record_trips("human:17", [CapAdvisor()], [1], route=short_route, driver_id=0)


def test_trips_recorded_with_traffic_follow_their_leaders_and_stay_in_the_schema(short_route):
    from koopenv.data.schema import validate_log

    adv = [ScaledProfileAdvisor(1.0)]
    free = record_trips("human:17", adv, [5], route=short_route, driver_id=17)
    busy = record_trips("human:17", adv, [5], route=short_route, driver_id=17, traffic=True)
    log_free, log_busy = (s[s.trip_keys(17)[0]] for s in (free, busy))
    validate_log(log_busy)
    assert list(log_busy.columns) == list(log_free.columns) + ["lead_gap_m"]
    n = min(len(log_free), len(log_busy))
    assert not np.array_equal(log_busy["v_mps"].to_numpy()[:n], log_free["v_mps"].to_numpy()[:n])
    gap = log_busy["lead_gap_m"].to_numpy()
    assert np.isfinite(gap).any() and np.isnan(gap).any()  # leaders come and go
    assert np.nanmin(gap) > 0.0


def test_the_fit_leaves_out_the_samples_spent_following(short_route):
    from koopenv.data import following_mask
    from koopenv.data.fitting import advisory_segments

    busy = record_trips("human:17", [ScaledProfileAdvisor(1.0)], [5], route=short_route,
                        driver_id=17, traffic=True)
    log = busy[busy.trip_keys(17)[0]]
    following = following_mask(log)
    assert following.any() and not following.all()
    x_all, _ = advisory_segments(log.drop(columns="lead_gap_m"), short_route)
    x_cut, _ = advisory_segments(log, short_route)
    kept = sum(len(x) for x in x_cut)
    assert kept <= sum(len(x) for x in x_all) - following.sum() + 2 * len(x_cut)
    assert kept > 0
