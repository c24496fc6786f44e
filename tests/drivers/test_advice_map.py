"""The advice a person takes (koopenv.drivers.advice_map)."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.drivers.advice_map import (
    CAP_ENVELOPE_DECEL_MPS2,
    PARAM_NAMES,
    AdviceMap,
    perceived_cap,
    take_advice,
)
from koopenv.route import Route

MAP = AdviceMap(wish_ratio=1.1, full_cut_mps=2.0, far_share=0.25, above_share=0.5)


def test_small_cuts_are_taken_in_full_and_the_rest_in_its_share():
    cap = 20.0
    wish = 22.0
    assert MAP(wish - 1.5, cap) == pytest.approx(wish - 1.5)
    assert MAP(wish - 2.0, cap) == pytest.approx(wish - 2.0)
    # a cut of 10 m/s: 2 in full, 8 at a quarter
    assert MAP(wish - 10.0, cap) == pytest.approx(wish - 2.0 - 0.25 * 8.0)


def test_advice_above_the_wish_is_taken_in_its_share():
    assert MAP(26.0, 20.0) == pytest.approx(22.0 + 0.5 * 4.0)


def test_the_map_is_continuous_and_non_decreasing():
    v = np.linspace(0.0, 35.0, 3501)
    u = MAP(v, 20.0)
    assert np.all(np.diff(u) >= -1e-12)
    assert np.max(np.abs(np.diff(u))) < 0.011  # no jump larger than the grid step


def test_rows_of_parameters_broadcast():
    params = np.array([MAP.as_array(), [1.0, 20.0, 1.0, 1.0]])
    out = take_advice(np.array([10.0, 10.0]), np.array([20.0, 20.0]), params)
    assert out[0] == pytest.approx(MAP(10.0, 20.0))
    assert out[1] == pytest.approx(10.0)  # a full cut of up to 20 m/s: the advice as shown


def test_round_trips_and_clear_errors():
    assert AdviceMap.from_dict(MAP.to_dict()) == MAP
    assert AdviceMap.from_array(MAP.as_array()) == MAP
    assert list(MAP.to_dict()) == list(PARAM_NAMES)
    with pytest.raises(ValueError, match="wish_ratio"):
        AdviceMap(wish_ratio=5.0, full_cut_mps=1.0, far_share=0.5, above_share=1.0)
    with pytest.raises(ValueError, match="far_share"):
        AdviceMap(wish_ratio=1.0, full_cut_mps=1.0, far_share=float("nan"), above_share=1.0)
    with pytest.raises(ValueError, match="missing keys"):
        AdviceMap.from_dict({"wish_ratio": 1.0})
    with pytest.raises(ValueError, match="needs 4 values"):
        AdviceMap.from_array([1.0, 2.0])


def test_the_perceived_cap_is_lowered_ahead_of_a_lower_cap_under_a_braking_envelope():
    route = Route.default()
    s = np.arange(0.0, route.length_m, 5.0)
    here = np.asarray(route.speed_cap_at(s))
    seen = perceived_cap(route, s)
    # brute force on a fine grid ahead: the lowest sqrt(cap(x)^2 + 2 b (x - s))
    b = CAP_ENVELOPE_DECEL_MPS2
    grid = np.arange(0.0, route.length_m + 0.25, 0.25)
    cap = np.asarray(route.speed_cap_at(grid))
    brute = np.array([min(h, np.min(np.sqrt(cap[grid > x] ** 2 + 2.0 * b * (grid[grid > x] - x)),
                                    initial=np.inf)) for x, h in zip(s, here, strict=True)])
    np.testing.assert_allclose(seen, brute, atol=0.15)  # the grid's 0.25 m step
    assert np.all(seen <= here)
    assert np.any(seen < here - 3.0)  # the default route's turns are seen well ahead
