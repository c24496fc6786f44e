"""Closed-loop fidelity machinery (agents.common.fidelity)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.common.fidelity import compare_seats, speed_rmse_along_route


def _trace(s, v):
    return {"s_m": np.asarray(s, dtype=float), "v_mps": np.asarray(v, dtype=float)}


def test_speed_rmse_along_route_is_zero_for_one_trace_and_the_gap_for_a_shifted_one():
    s = np.linspace(0.0, 500.0, 101)
    a = _trace(s, 10.0 + np.sin(s / 50.0))
    assert speed_rmse_along_route(a, a) == 0.0
    b = _trace(s, 10.0 + np.sin(s / 50.0) + 1.5)
    assert speed_rmse_along_route(a, b) == pytest.approx(1.5)


def test_speed_rmse_compares_by_position_not_time():
    # the same speed profile along the route, but one car waits 30 s at rest at 200 m
    s = np.linspace(0.0, 400.0, 81)
    v = 5.0 + s / 100.0
    wait = np.concatenate([s[:41], np.full(30, s[40]), s[41:]])
    v_wait = np.concatenate([v[:41], np.zeros(30), v[41:]])
    v_wait[40] = v[40]  # it arrives at 200 m at the same speed, then stands
    assert speed_rmse_along_route(_trace(s, v), _trace(wait, v_wait)) == pytest.approx(0.0)


def test_speed_rmse_rejects_traces_shorter_than_a_grid_step():
    with pytest.raises(ValueError, match="less than one grid step"):
        speed_rmse_along_route(_trace([0.0, 2.0], [1.0, 1.0]), _trace([0.0, 2.0], [1.0, 1.0]))


def test_compare_seats_runs_both_seats_under_the_same_advice():
    table, traces = compare_seats([17], [0.5], [3], record_driver=17, max_time_s=60.0)
    assert list(table.offset) == [0.0, 0.5]
    assert set(traces) == {("koopman", 0.0), ("human", 0.0), ("koopman", 0.5), ("human", 0.5)}
    ref = table[table.offset == 0.0].iloc[0]
    assert ref.dJ_koopman == 0.0 and ref.dJ_human == 0.0 and np.isnan(ref.same_sign)
    moved = table[table.offset == 0.5].iloc[0]
    assert moved.same_sign in (0.0, 1.0)
    assert moved.dJ_koopman == pytest.approx(moved.J_koopman - ref.J_koopman)
    assert np.all(table.speed_rmse_mph >= 0.0) and np.all(np.isfinite(table.J_diff))
