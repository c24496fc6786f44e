"""The eco-driving DP: constraints, optimality, trade-off behaviour."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from advisory_helpers import MPH, make_route

from koopenv.advisory import (
    DPConfig,
    build_grid,
    evaluate_profile_cost,
    kinematic_profile,
    profile_summary,
    reference_mdot_norm,
    solve_dp,
    solve_eco_driving,
    stage_cost,
    step_physics,
)
from koopenv.route import Route
from koopenv.vehicle import PACIFICA_HYBRID

TOL_V = 1e-9


@pytest.fixture(scope="module")
def mixed_profile(mixed_route):
    return solve_eco_driving(mixed_route, cache=False)


def assert_admissible(profile, route, cfg=None):
    """Every hard constraint of the programme, checked on the returned profile."""
    cfg = cfg or DPConfig()
    cap = np.asarray(route.max_speed_profile(profile.s))
    assert np.all(profile.v <= cap + TOL_V)
    assert np.all(profile.v <= np.asarray(route.speed_cap_at(profile.s)) + TOL_V)
    assert profile.v[0] == 0.0 and profile.v[-1] == 0.0
    for stop in route.stop_positions_m:
        k = int(np.argmin(np.abs(profile.s - stop)))
        assert profile.v[k] == 0.0, f"not stopped at the stop sign at {stop} m"
    a = (profile.v[1:] ** 2 - profile.v[:-1] ** 2) / (2 * np.diff(profile.s))
    np.testing.assert_allclose(a, profile.a, atol=1e-9)
    assert a.min() >= cfg.a_min_mps2 - 1e-9 and a.max() <= cfg.a_max_mps2 + 1e-9
    assert not np.any((profile.v[:-1] == 0) & (profile.v[1:] == 0)), "both-zero step"
    assert profile.soc[-1] >= cfg.soc_final_min
    assert np.isfinite(profile.J)


def test_obeys_caps_turns_stops_accel_and_final_soc(mixed_profile, mixed_route):
    assert_admissible(mixed_profile, mixed_route)
    # the turn zone (800 +- 10 m) is driven at or below 10 mph
    zone = np.abs(mixed_profile.s - 800.0) <= 10.0
    assert mixed_profile.v[zone].max() <= 10 * MPH + TOL_V
    # and the car actually drives: the trip is not a crawl
    assert mixed_profile.v.max() > 20 * MPH


def test_final_soc_constraint_binds_and_is_met():
    # 3 km at 35 mph needs ~2.5 % SoC electrically; only 1 % is allowed
    route = make_route(3000.0, [(0, 3000, 35)])
    free = solve_eco_driving(route, soc0=0.40, soc_final_min=0.26, cache=False)
    tight = solve_eco_driving(route, soc0=0.27, soc_final_min=0.26, cache=False)
    assert free.soc[0] - free.soc[-1] > 0.012          # the free plan would break the bound
    assert tight.soc[-1] >= 0.26
    assert tight.soc[-1] < 0.263                        # ... and the tight one uses what it may
    assert profile_summary(tight)["fuel_g"] > profile_summary(free)["fuel_g"]
    assert_admissible(tight, route, DPConfig(soc0=0.27, soc_final_min=0.26))


def test_reaches_45_mph_limit_on_long_straight_when_time_matters(straight_45):
    prof = solve_eco_driving(straight_45, gamma=0.2, cache=False)
    assert prof.v.max() >= (45 - 1) * MPH
    assert prof.v.max() <= 45 * MPH + TOL_V
    # and it cruises there, not just touches it
    assert np.mean(prof.v >= (45 - 1) * MPH) > 0.5


def _hand_made(route, s):
    return {
        "limit-following": kinematic_profile(route, s, a_accel_mps2=1.0, a_decel_mps2=-1.5),
        "90 % of limit": kinematic_profile(route, s, fraction=0.9, a_accel_mps2=1.0,
                                           a_decel_mps2=-1.5),
        "constant 25 mph": kinematic_profile(route, s, v_const_mps=25 * MPH,
                                             a_accel_mps2=1.0, a_decel_mps2=-1.5),
    }


@pytest.mark.parametrize("gamma", [0.5, 0.2])
def test_no_worse_than_hand_made_profiles(mixed_route, gamma):
    prof = solve_eco_driving(mixed_route, gamma=gamma, cache=False)
    own = evaluate_profile_cost(mixed_route, prof.s, prof.v, gamma=gamma)
    assert own.J <= prof.J + 1e-6          # free engine choice can only help the DP's profile
    for name, v in _hand_made(mixed_route, prof.s).items():
        other = evaluate_profile_cost(mixed_route, prof.s, v, gamma=gamma)
        assert np.all(other.feasible) and other.final_soc >= 0.26, name
        assert prof.J <= other.J, f"{name}: DP {prof.J:.3f} > hand-made {other.J:.3f}"


def test_gamma_trades_time_for_fuel():
    route = make_route(1500.0, [(0, 700, 35), (700, 1500, 45)], stops=[700.0])
    out = []
    for gamma in (0.9, 0.5, 0.1):
        p = solve_eco_driving(route, gamma=gamma, cache=False)
        s = profile_summary(p)
        out.append((s["trip_time_s"], s["eq_fuel_g"]))
    times, fuels = np.array(out).T
    assert np.all(np.diff(times) < 0), f"trip time should fall as gamma falls: {times}"
    assert np.all(np.diff(fuels) > 0), f"equivalent fuel should rise as gamma falls: {fuels}"


def test_value_function_matches_independent_pricing(mixed_profile, mixed_route):
    priced = evaluate_profile_cost(mixed_route, mixed_profile.s, mixed_profile.v,
                                   ice_on=mixed_profile.ice_on)
    assert priced.J == pytest.approx(mixed_profile.J, rel=1e-12)
    # the DP's own estimate (grid SoC, float32) agrees with the continuous pricing
    assert mixed_profile.J_dp == pytest.approx(priced.J, rel=1e-4)


def _brute_force_min(route, cfg):
    """Cheapest node path by enumerating every admissible node sequence (SoC is slack on a
    10 m trip, so the engine mode is chosen per step)."""
    grid = build_grid(route, cfg)
    n = grid.n_steps
    inner = np.array(list(itertools.product(range(grid.n_v), repeat=n - 1)))
    paths = np.hstack([np.zeros((len(inner), 1), int), inner, np.zeros((len(inner), 1), int)])
    step = np.diff(paths, axis=1)
    ok = (step.min(axis=1) >= grid.shifts.min()) & (step.max(axis=1) <= grid.shifts.max())
    ok &= np.all(paths <= grid.top, axis=1)
    ok &= ~np.any((paths[:, :-1] == 0) & (paths[:, 1:] == 0), axis=1)
    paths = paths[ok]
    v = np.sqrt(paths * grid.de)
    norm = reference_mdot_norm(PACIFICA_HYBRID, cfg.v_norm_mps, cfg.soc0)
    phys = step_physics(v[:, :-1], v[:, 1:], grid.ds_m, 0.0,
                        np.array([False, True])[:, None, None], cfg.soc0)
    cost = np.where(phys.feasible, stage_cost(phys.mdot_eqf_gps, phys.dt_s, cfg.gamma, norm),
                    np.inf).min(axis=0).sum(axis=1)
    best = int(np.argmin(cost))
    return float(cost[best]), paths[best], len(paths)


def test_dp_is_optimal_against_brute_force_on_tiny_route():
    # 10 m at 10 mph, 5 steps, a coarse speed grid (dE = 2 m^2/s^2): 11^4 candidate paths
    route = make_route(10.0, [(0, 10, 10)])
    cfg = DPConfig(dv2_m2ps2=2.0)
    sol = solve_dp(route, cfg)
    best, path, n_paths = _brute_force_min(route, cfg)
    assert n_paths > 100 and np.isfinite(best)
    assert sol.j_dp == pytest.approx(best, rel=1e-5)
    np.testing.assert_array_equal(sol.nodes, path)
    prof = solve_eco_driving(route, config=cfg, cache=False)
    assert prof.J == pytest.approx(best, rel=1e-9)


def test_traffic_lights_do_not_change_the_advisory(mixed_route):
    d = mixed_route.to_dict()
    d["traffic_lights"] = [{"position_m": 1000.0, "cycle_s": 60, "green_s": 30,
                            "yellow_s": 3, "offset_s": 0}]
    with_light = Route.from_dict(d)
    cfg = DPConfig(dv2_m2ps2=2.0)
    a = solve_eco_driving(mixed_route, config=cfg, cache=False)
    b = solve_eco_driving(with_light, config=cfg, cache=False)
    np.testing.assert_array_equal(a.v, b.v)


def test_options_set_config_fields_and_unknown_ones_are_listed(straight_45):
    prof = solve_eco_driving(straight_45, a_max_mps2=1.0, dv2_m2ps2=2.0, cache=False)
    assert prof.a.max() <= 1.0 + 1e-9
    assert prof.meta["config"]["a_max_mps2"] == 1.0
    with pytest.raises(ValueError, match="valid keys"):
        solve_eco_driving(straight_45, a_maximum=1.0, cache=False)


@pytest.mark.parametrize("kwargs, match", [
    ({"gamma": 1.5}, "gamma"),
    ({"gamma": -0.1}, "gamma"),
    ({"ds": 0.0}, "ds_m"),
    ({"ds": -2.0}, "ds_m"),
    ({"soc_final_min": 0.5}, "soc_final_min"),
    ({"soc0": 0.1, "soc_final_min": 0.1}, "soc_min"),
    ({"dv2_m2ps2": 50.0}, "dv2_m2ps2"),
    ({"a_min_mps2": 0.5}, "a_min_mps2"),
    ({"mdot_norm_gps": 0.0}, "mdot_norm_gps"),
])
def test_bad_parameters_raise(straight_45, kwargs, match):
    with pytest.raises(ValueError, match=match):
        solve_eco_driving(straight_45, cache=False, **kwargs)


def test_default_route_full_solve():
    route = Route.default()
    prof = solve_eco_driving(route, cache=False)
    assert_admissible(prof, route)
    assert prof.meta["grid"]["n_steps"] == 3700
    for name, v in _hand_made(route, prof.s).items():
        other = evaluate_profile_cost(route, prof.s, v)
        assert prof.J <= other.J, f"{name}: DP {prof.J:.3f} > hand-made {other.J:.3f}"


def test_gamma_zero_is_minimum_time_bang_bang(straight_45):
    # with time only, the optimum is full acceleration to the cap and full braking at the end
    route = make_route(600.0, [(0, 600, 45)], stops=[300.0])
    prof = solve_eco_driving(route, gamma=0.0, cache=False)
    g = prof.meta["grid"]
    a_hi = max(g["shifts"]) * g["a_quantum_mps2"]
    a_lo = min(g["shifts"]) * g["a_quantum_mps2"]
    v = kinematic_profile(route, prof.s, a_accel_mps2=a_hi, a_decel_mps2=a_lo)
    fastest = evaluate_profile_cost(route, prof.s, v, gamma=0.0)
    assert prof.J == pytest.approx(prof.t[-1], rel=1e-12)
    assert prof.t[-1] == pytest.approx(fastest.trip_time_s, rel=1e-9)


def test_fractional_soc_shift_matches_interpolation():
    from koopenv.advisory.dp import SOC_WALL_PENALTY, _exact_shift, _slopes

    rng = np.random.default_rng(0)
    j = np.cumsum(rng.random((6, 9)), axis=1)[:, ::-1].astype(np.float32)   # falling in SoC
    down, up = _slopes(j)
    d = rng.uniform(-0.99, 0.99, size=(6, 9)).astype(np.float32)
    slope_form = j + np.where(d < 0, d * down, d * up)
    np.testing.assert_allclose(_exact_shift(j, d), slope_form, rtol=1e-5, atol=1e-3)
    # whole-node shifts inside the grid land on nodes; below it the wall adds its penalty
    np.testing.assert_allclose(_exact_shift(j, np.full((6, 9), 2.0, np.float32))[:, :7],
                               j[:, 2:], rtol=1e-6)
    below = _exact_shift(j, np.full((6, 9), -3.0, np.float32))
    np.testing.assert_allclose(below[:, 0], j[:, 0] + 3 * SOC_WALL_PENALTY, rtol=1e-6)


def test_fine_soc_grid_uses_multi_node_shifts_and_stays_consistent():
    # dsoc = 2e-4: engine-charging steps at low speed move several SoC nodes per step
    route = make_route(300.0, [(0, 300, 25)], stops=[150.0])
    # the vehicle's charge-sustaining s (2.7) makes engine charging worthwhile
    cfg = DPConfig(soc0=0.30, soc_final_min=0.298, dsoc=2e-4, soc_grid_below=0.001,
                   soc_grid_above=0.004, dv2_m2ps2=2.0, equivalence_factor=None)
    prof = solve_eco_driving(route, config=cfg, cache=False)
    assert_admissible(prof, route, cfg)
    assert prof.ice_on.any()
    assert prof.J_dp == pytest.approx(prof.J, rel=2e-3)


def _dense_policy_solve(route, cfg):
    """Node path, engine modes and value of the recursion with the whole policy held densely,
    (n_steps, n_v, n_soc), as the solver stored it before it kept bands and recomputed."""
    from koopenv.advisory import dp

    grid = build_grid(route, cfg)
    norm = reference_mdot_norm(PACIFICA_HYBRID, cfg.v_norm_mps, cfg.soc0, cfg.equivalence_factor)
    tables = [dp.build_table(float(g), grid, cfg, PACIFICA_HYBRID, norm) for g in grid.grades]
    policy = np.zeros((grid.n_steps, grid.n_v, grid.soc.size), dtype=np.uint8)
    jn = dp.SOC_WALL_PENALTY * np.maximum(grid.i_req - np.arange(grid.soc.size), 0)
    jn = jn.astype(np.float32)[None, :]
    for k in range(grid.n_steps - 1, -1, -1):
        jn = dp._backward_step(jn, tables[grid.grade_index[k]], grid, int(grid.top[k]),
                               int(grid.top[k + 1]), policy[k])
    j_dp = float(np.interp(cfg.soc0, grid.soc, jn[0].astype(float)))
    nodes, ice = dp._forward(lambda k: policy[k], tables, grid, cfg)
    return nodes, ice, j_dp, policy.nbytes


@pytest.fixture(scope="module")
def mixed_dense(mixed_route):
    return _dense_policy_solve(mixed_route, DPConfig())


@pytest.mark.parametrize("budget, block", [(None, None), (0, 64), (100_000, 37)],
                         ids=["all kept", "all recomputed", "kept then recomputed"])
def test_compact_policy_gives_the_dense_solution_bit_for_bit(mixed_route, mixed_dense, budget,
                                                             block):
    cfg = DPConfig()
    nodes, ice, j_dp, dense_bytes = mixed_dense
    kwargs = {} if budget is None else {"policy_budget_bytes": budget, "block_steps": block}
    sol = solve_dp(mixed_route, cfg, **kwargs)
    np.testing.assert_array_equal(sol.nodes, nodes)
    np.testing.assert_array_equal(sol.ice_on, ice)
    assert sol.j_dp == j_dp
    n = sol.grid.n_steps
    if budget is None:
        assert sol.recomputed_steps == 0
        # only the feasible band 0..top_k of each step is stored
        band = int((sol.grid.top[:-1] + 1).sum()) * sol.grid.soc.size
        assert sol.policy_bytes == band < dense_bytes
    elif budget == 0:
        assert sol.recomputed_steps == n
    else:
        assert 0 < sol.recomputed_steps < n


def test_policy_memory_stays_within_budget_as_the_route_grows():
    budget, block = 200_000, 50
    sols = [solve_dp(make_route(length, [(0, length, 25)]), DPConfig(dv2_m2ps2=2.0),
                     policy_budget_bytes=budget, block_steps=block)
            for length in (600.0, 1200.0)]
    short, long = sols
    # a dense policy doubles with the route; the stored one stays at the budget plus a block
    row = short.grid.n_v * short.grid.soc.size
    for sol in sols:
        assert sol.policy_bytes <= budget + block * row
    assert long.policy_bytes == short.policy_bytes
    # the same steps from the start are kept; every further step is recomputed once
    assert long.recomputed_steps - short.recomputed_steps == long.grid.n_steps - short.grid.n_steps


@pytest.mark.parametrize("kwargs, match", [
    ({"policy_budget_bytes": -1}, "policy_budget_bytes"),
    ({"policy_budget_bytes": 1.5e6}, "policy_budget_bytes"),
    ({"block_steps": 0}, "block_steps"),
])
def test_bad_memory_settings_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        solve_dp(make_route(100.0, [(0, 100, 25)]), **kwargs)
