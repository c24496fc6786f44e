"""Closed-loop fidelity machinery (agents.common.fidelity)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from agents.baselines import ConstantActionAdvisor, DPAdvisor
from agents.common import make_env, run_episode
from agents.common.fidelity import (
    RUNAWAY_MARGIN_MPS,
    AlternatingOffsetAdvisor,
    acceptance,
    add_effects,
    compare_fast_advice,
    compare_seats,
    fast_advice_summary,
    rollout_rows,
    runaway_check,
    speed_rmse_along_route,
)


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
    table, traces = compare_seats([17], [0.5], [3, 4], max_time_s=60.0)
    assert list(table.offset) == [0.0, 0.0, 0.5, 0.5]
    assert set(traces) == {(17, a, s) for a in (0.0, 0.5) for s in (3, 4)}
    ref = table[table.offset == 0.0].iloc[0]
    assert ref.dJ_surrogate == 0.0 and ref.dJ_person == 0.0 and np.isnan(ref.same_sign)
    moved = table[(table.offset == 0.5) & (table.seed == ref.seed)].iloc[0]
    assert moved.same_sign in (0.0, 1.0)
    assert moved.dJ_surrogate == pytest.approx(moved.J_surrogate - ref.J_surrogate)
    assert np.all(table.speed_rmse_mph >= 0.0) and np.all(np.isfinite(table.J_diff))


def test_vector_rollouts_equal_single_env_episodes():
    """One vector env of (action, seed) rows gives each row's single-env episode."""
    table, _ = rollout_rows("koopman:17", [0.3, -0.3], [5, 6], max_time_s=80.0)
    for _, row in table.iterrows():
        ep = run_episode(ConstantActionAdvisor(row.action, "offset"),
                         make_env(ConstantActionAdvisor(0.0, "offset"), "koopman:17",
                                  max_time_s=80.0), int(row.seed))
        assert row.J == pytest.approx(ep.metrics["J"], rel=1e-12)
        assert row.trip_time_s == pytest.approx(ep.metrics["trip_time_s"])


def test_rollout_rows_with_an_advisor_equals_its_constant_action():
    a, _ = rollout_rows("koopman:17", [0.0, 0.0], [5, 6], max_time_s=40.0)
    b, _ = rollout_rows("koopman:17", None, [5, 6], advisor=DPAdvisor(), max_time_s=40.0)
    np.testing.assert_allclose(a.J, b.J, rtol=1e-12)


def test_rollout_rows_rejects_misaligned_rows():
    with pytest.raises(ValueError, match="actions for"):
        rollout_rows("koopman:17", [0.0], [1, 2])


def _table(d_person, d_surr, j_person=600.0, j_surr=600.0):
    rows = []
    for i, (dp, ds) in enumerate(zip(d_person, d_surr, strict=True)):
        for a, jp, js in ((0.0, j_person, j_surr), (0.5, j_person + dp, j_surr + ds)):
            rows.append({"driver": i + 1, "offset": a, "seed": 0, "J_person": jp,
                         "J_surrogate": js, "finished_surrogate": True,
                         "over_limit_surrogate_mps": 1.0, "over_cap_surrogate_mps": 1.0})
    return add_effects(pd.DataFrame(rows))


def test_acceptance_figures_of_a_known_table():
    acc = acceptance(_table([10.0, -10.0, 20.0, 2.0], [12.0, -8.0, -5.0, -1.0],
                            j_surr=612.0))
    assert acc["n_cases"] == 3  # |2.0| < MIN_EFFECT is left out of the sign count
    assert acc["same_sign"] == pytest.approx(2 / 3)
    expect = np.corrcoef([10.0, -10.0, 20.0, 2.0], [12.0, -8.0, -5.0, -1.0])[0, 1]
    assert acc["correlation"] == pytest.approx(expect)
    assert acc["dp_ratio_median"] == pytest.approx(0.02)
    assert not acc["passed"]
    good = acceptance(_table([10.0, -10.0, 20.0, 5.0], [11.0, -9.0, 19.0, 6.0]))
    assert good["passed"] and good["same_sign"] == 1.0 and good["correlation"] > 0.99
    fast_turns = _table([10.0, -10.0, 20.0, 5.0], [11.0, -9.0, 19.0, 6.0]).assign(
        over_cap_surrogate_mps=RUNAWAY_MARGIN_MPS + 0.5)  # a turn 15.5 mph over its cap
    assert not acceptance(fast_turns)["passed"]


def test_runaway_check_flags_a_model_far_above_the_limit():
    out = runaway_check([17], [1.0], [3], max_time_s=60.0)
    assert out.columns.tolist() == ["driver", "max_over_limit_mps", "max_over_cap_mps",
                                    "worst_offset", "all_finished", "ok"]
    assert out.max_over_limit_mps.iloc[0] < RUNAWAY_MARGIN_MPS
    assert out.max_over_cap_mps.iloc[0] >= out.max_over_limit_mps.iloc[0]  # cap <= limit


def test_the_speed_over_the_cap_is_read_at_every_sample_of_a_period():
    from agents.common import period_over_cap
    from koopenv.route import Route

    route = Route.default()
    turn = route.turns[0]
    vs = np.full((2, 41), 20.0)            # 20 m/s for 40 samples of 25 ms: 20 m
    dts = np.full((2, 40), 0.025)
    # the first ends on the turn zone's edge, the second 1 m short of it
    s0 = turn.position_m - 10.0 - 20.0 + np.array([0.0, -1.0])
    over = period_over_cap(route, s0, vs, dts)
    limit = float(route.speed_limit_at(s0[1]))
    np.testing.assert_allclose(over, [20.0 - turn.max_speed_mps, 20.0 - limit])


def test_alternating_advisor_switches_sign_every_hold_periods_from_each_bind():
    adv = AlternatingOffsetAdvisor(0.4, 2)
    got = [float(adv.predict(np.zeros((3, 5)))[0][0, 0]) for _ in range(6)]
    assert got == pytest.approx([0.4, 0.4, -0.4, -0.4, 0.4, 0.4])
    adv.bind(None)
    assert adv.predict(np.zeros(5))[0].shape == (1, 1)
    assert float(adv.predict(np.zeros(5))[0][0, 0]) == pytest.approx(0.4)


@pytest.mark.parametrize("amplitude, hold", [(1.5, 1), (0.4, 0), (0.4, 1.5)])
def test_alternating_advisor_rejects_bad_settings(amplitude, hold):
    with pytest.raises(ValueError, match="AlternatingOffsetAdvisor"):
        AlternatingOffsetAdvisor(amplitude, hold)


def test_fast_advice_effects_are_against_the_dp_rows_of_the_same_seat_and_seed():
    table, _ = compare_seats([17], [], [3, 4], max_time_s=60.0)
    fast = compare_fast_advice([17], [3, 4], table, advice=((0.4, 1),), max_time_s=60.0)
    assert list(fast.seed) == [3, 4] and set(fast.advisor) == {"+-0.4/1"}
    for _, row in fast.iterrows():
        ref = table[(table.offset == 0.0) & (table.seed == row.seed)].iloc[0]
        assert row.dJ_person == pytest.approx(row.J_person - ref.J_person)
        assert row.dJ_surrogate == pytest.approx(row.J_surrogate - ref.J_surrogate)
    # the alternating rows are the same episodes as the advisor run alone
    alone, _ = rollout_rows("human:17", None, [3, 4], advisor=AlternatingOffsetAdvisor(0.4, 1),
                            max_time_s=60.0)
    np.testing.assert_allclose(fast.J_person, alone.J, rtol=1e-12)
    summary = fast_advice_summary(fast)
    assert set(summary) == {"same_sign", "n_cases", "correlation", "mean_dJ_surrogate",
                            "mean_dJ_person"}


def test_the_fidelity_script_reports_fast_advice_beside_the_acceptance(tmp_path, load_script):
    import json

    mod = load_script("closed_loop_fidelity")
    acc = mod.main(["--drivers", "17", "--offsets", "0.3", "--seeds", "3",
                    "--runaway-offsets", "1", "--out", str(tmp_path)])
    saved = json.loads((tmp_path / "fidelity.json").read_text())
    assert saved["fast_advice"] == pytest.approx(acc["fast_advice"], nan_ok=True)
    fast = pd.read_csv(tmp_path / "fast_advice.csv")
    assert len(fast) == 2 and set(fast.advisor) == {"+-0.4/1", "+-0.4/3"}
    text = (tmp_path / "fidelity.md").read_text()
    assert "## Fast-changing advice (not in the acceptance)" in text
    assert "## Answer to a held step of the advice (not in the acceptance)" in text
    step = pd.read_csv(tmp_path / "step_response.csv")
    assert set(step.seat) == {"person", "surrogate"} and set(step.driver) == {17}
    assert (tmp_path / "step_response.png").stat().st_size > 0


def test_the_effect_split_gives_time_and_fuel_changes_and_the_fuel_ratio(load_script):
    mod = load_script("closed_loop_fidelity")
    rows = []
    for driver, k in ((1, 1.0), (2, 2.0), (3, 3.0)):
        for off, d_time, d_fuel in ((0.0, 0.0, 0.0), (-0.3, 50.0, -4.0)):
            for seed in (0, 1):
                rows.append({"driver": driver, "offset": off, "seed": seed,
                             "trip_time_s_person": 600 + d_time + seed,
                             "trip_time_s_surrogate": 610 + d_time + seed,
                             "eq_fuel_g_person": 100 + k * d_fuel,
                             "eq_fuel_g_surrogate": 90 + 1.5 * k * d_fuel})
    split = mod.effect_split(pd.DataFrame(rows))
    r = split.iloc[0]
    assert r.offset == -0.3 and r.d_time_person == 50.0 == r.d_time_surrogate
    assert r.d_fuel_person == pytest.approx(-8.0) and r.d_fuel_surrogate == pytest.approx(-12.0)
    assert r.fuel_ratio == pytest.approx(1.5) and r.fuel_corr == pytest.approx(1.0)
    assert "| -0.30 | +50.0 | +50.0 | -8.00 | -12.00 | 1.50 | 1.00 |" in "\n".join(
        mod.effect_split_lines(split))


def test_the_fidelity_script_measures_candidate_models_from_a_folder(tmp_path, load_script):
    from koopenv.envs import models

    mod = load_script("closed_loop_fidelity")
    folder = tmp_path / "candidates"
    folder.mkdir()
    models.koopman_driver(17).save(folder / "driver17.npz")
    args = ["--drivers", "17", "--offsets", "0.3", "--seeds", "3", "--runaway-offsets", "1",
            "--no-fast-advice", "--no-step-response"]
    seat = mod.main([*args, "--out", str(tmp_path / "seat")])
    cand = mod.main([*args, "--models", str(folder), "--out", str(tmp_path / "cand")])
    assert cand["dp_ratio_median"] == seat["dp_ratio_median"]  # the same model, from its file
    assert pd.read_csv(tmp_path / "cand" / "fidelity.csv").J_surrogate.tolist() == \
        pd.read_csv(tmp_path / "seat" / "fidelity.csv").J_surrogate.tolist()
    assert f"--models {folder}" in (tmp_path / "cand" / "fidelity.md").read_text()
    with pytest.raises(SystemExit, match="driver18.npz"):
        mod.main(["--drivers", "18", "--models", str(folder), "--out", str(tmp_path / "x")])
