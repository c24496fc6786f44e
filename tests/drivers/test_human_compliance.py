"""Compliance of the synthetic people, and batches whose rows drive trips of their own."""

import dataclasses

import numpy as np
import pytest

from koopenv.drivers.human import (
    COMPLIANCE_TABLE,
    HumanDriver,
    HumanParams,
    sample_population,
    study_population,
)
from koopenv.drivers.road import RoadSensor
from koopenv.route import Route, SpeedLimit
from koopenv.vehicle import step_speed

DT = 0.025
CAP = 20.0


def steady_speed(p: HumanParams, advice: float, duration_s: float = 90.0) -> float:
    """Speed after ``duration_s`` of constant advice on a straight road with limit CAP."""
    route = Route(name="straight", length_m=5000.0,
                  speed_limits=(SpeedLimit(0.0, 5000.0, CAP),))
    driver = HumanDriver([dataclasses.replace(p, noise_std_mps=0.0)])
    sensor = RoadSensor(route)
    v, s = np.zeros(1), np.zeros(1)
    driver.reset(v, np.zeros(1))
    for k in range(int(duration_s / DT)):
        road = sensor.sense(k * DT, s, v)
        f = driver.step(np.array([advice]), road)
        v_new = step_speed(v, f, road.grade, DT)
        s, v = s + 0.5 * (v + v_new) * DT, v_new
    return float(v[0])


BASE = HumanParams(fatigue_delay_rate=0.0, wish_speed_ratio=1.0, slow_tolerance_mps=5.0,
                   fast_tolerance_mps=2.0, limit_margin_mps=1.0)


def test_small_cuts_are_taken_nearly_in_full():
    v = steady_speed(BASE, CAP - 1.0)
    expect = CAP - 5.0 * np.tanh(1.0 / 5.0)  # 0.987 m/s of the 1 m/s cut
    assert v == pytest.approx(expect, abs=0.05)


def test_the_share_taken_falls_as_advice_moves_away_from_the_wish():
    cuts = np.array([1.0, 4.0, 8.0, 12.0])
    taken = np.array([CAP - steady_speed(BASE, CAP - c) for c in cuts])
    share = taken / cuts
    assert np.all(np.diff(share) < 0)
    assert np.all(np.diff(taken) > 0)           # slower advice still slows a little more
    assert taken[-1] < BASE.slow_tolerance_mps  # never more than the tolerance below the wish


def test_advice_above_the_limit_is_not_followed():
    v = steady_speed(BASE, CAP + 8.0)
    assert v <= CAP + BASE.limit_margin_mps + 0.05
    # above the wish but below the limit: taken up to the fast tolerance
    slow = dataclasses.replace(BASE, wish_speed_ratio=0.7)
    v2 = steady_speed(slow, CAP)
    assert 0.7 * CAP < v2 < 0.7 * CAP + slow.fast_tolerance_mps + 0.05


def test_compliance_fields_come_from_their_own_stream():
    """Adding compliance left every earlier field of the population as it was drawn."""
    people = sample_population(30, seed=4)
    for name in COMPLIANCE_TABLE:
        values = np.array([getattr(p, name) for p in people])
        assert values.std() > 0.3
    by_style = {s: np.mean([p.slow_tolerance_mps for p in people if p.style == s])
                for s in ("cautious", "assertive") if any(p.style == s for p in people)}
    if len(by_style) == 2:
        assert by_style["cautious"] > by_style["assertive"]
    assert all(p.wish_speed_ratio == p.preferred_speed_ratio for p in people)
    d18 = study_population(18)[17]
    assert d18.preferred_speed_ratio < d18.wish_speed_ratio  # slows when inattentive


def test_bad_compliance_values_are_errors():
    with pytest.raises(ValueError, match="slow_tolerance_mps"):
        HumanParams(slow_tolerance_mps=0.0)
    with pytest.raises(ValueError, match="limit_margin_mps"):
        HumanParams(limit_margin_mps=-1.0)


# ------------------------------------------------------------------------ rows of a batch
def _drive_rows(driver, n_steps, active_of=None, advice=15.0):
    route = Route(name="straight", length_m=5000.0, speed_limits=(SpeedLimit(0.0, 5000.0, CAP),))
    sensor = RoadSensor(route)
    n = driver.n
    v, s = np.zeros(n), np.zeros(n)
    out = []
    for k in range(n_steps):
        road = sensor.sense(k * DT, s, v)
        act = None if active_of is None else active_of(k)
        f = driver.step(np.full(n, advice), road, active=act)
        v_new = step_speed(v, f, road.grade, DT)
        if act is not None:
            v_new = np.where(act, v_new, v)
        s, v = s + 0.5 * (v + v_new) * DT, v_new
        out.append(f.copy())
    return np.array(out)


def test_a_row_of_a_batch_is_the_person_driven_alone():
    people = study_population(18)[14:18]
    batch = HumanDriver(people)
    batch.reset_rows(np.arange(4), 0.0, 0.0,
                     rngs=[np.random.default_rng(s) for s in (5, 6, 7, 8)])
    fb = _drive_rows(batch, 1200)
    alone = HumanDriver([people[2]])
    alone.reset(np.zeros(1), np.zeros(1), rng=np.random.default_rng(7))
    fa = _drive_rows(alone, 1200)
    np.testing.assert_array_equal(fb[:, 2], fa[:, 0])


def test_inactive_rows_keep_their_state_and_reset_rows_leaves_the_others():
    people = study_population(18)[15:18]
    a = HumanDriver(people)
    a.reset(np.zeros(3), np.zeros(3), rng=np.random.default_rng(1))
    b = HumanDriver(people)
    b.reset(np.zeros(3), np.zeros(3), rng=np.random.default_rng(1))
    # b's row 1 sits out the first 300 samples: afterwards it is where a's row 1 was at 0
    fa = _drive_rows(a, 900)
    fb = _drive_rows(b, 1200, active_of=lambda k: np.array([True, k >= 300, True]))
    np.testing.assert_array_equal(fb[300:, 1], fa[:, 1])
    np.testing.assert_array_equal(fb[:900, 0], fa[:, 0])
    # restarting row 0 does not touch row 2
    a.reset_rows(np.array([0]), 0.0, 0.0, rngs=[np.random.default_rng(9)])
    assert a.time_s[0] == 0.0 and a.time_s[2] == pytest.approx(900 * DT)


def test_reset_rows_checks_its_generators():
    d = HumanDriver(study_population(18)[:2])
    with pytest.raises(ValueError, match="Generators"):
        d.reset_rows(np.array([0, 1]), 0.0, 0.0, rngs=[np.random.default_rng(0)])
