"""The signal shield (agents.common.shield): a slowing offset only on the way to a red light."""

from __future__ import annotations

import numpy as np
import pytest

from agents.common.shield import SignalPlan, SignalShield, slowing_refused
from koopenv.envs.bookkeeping import D_SCALE_M, OBS_NAMES, T_SCALE_S, V_SCALE_MPS

COL = {n: i for i, n in enumerate(OBS_NAMES)}
PLAN = SignalPlan()  # the default route; its first light: 1,600 m, cycle 90 s, green 45 s
LIGHT_M = 1600.0


def obs_row(d_m=500.0, v_dp=15.0, phase="green", t_change_s=40.0, v=0.0, light_m=LIGHT_M):
    o = np.zeros(len(OBS_NAMES), dtype=np.float32)
    o[COL["position"]] = (light_m - d_m) / PLAN.length_m
    o[COL["speed"]] = v / V_SCALE_MPS
    o[COL["light_distance"]] = d_m / D_SCALE_M
    o[COL[f"light_{phase}"]] = 1.0
    o[COL["light_time_to_change"]] = t_change_s / T_SCALE_S
    o[COL["dp_0m"]] = v_dp / V_SCALE_MPS
    return o


def refused(rows, actions, margin_s=3.0, offset_range_mps=5.0):
    return slowing_refused(np.stack(rows), np.array(actions, dtype=float).reshape(-1, 1),
                           margin_s, offset_range_mps, PLAN).tolist()


def test_the_default_plan_is_the_default_route_s_signals():
    assert PLAN.position_m[0] == LIGHT_M and PLAN.cycle_s[0] == 90.0
    assert PLAN.green_s[0] == 45.0 and len(PLAN.position_m) == 6


def test_no_slowing_towards_a_green_the_dp_advice_makes():
    # DP: 500 m at 15 m/s = 33 s of a 40 s green; refused however little the slowing
    assert refused([obs_row(), obs_row()], [-0.8, -0.1]) == [True, True]


def test_slowing_towards_a_red_is_let_through_while_it_makes_the_next_green():
    # red for 40 s more (50 s into the cycle): DP arrival at 33 s is 83 s into it, red; the
    # next green runs 7-52 s after, until 85 s from now
    red = obs_row(phase="red", t_change_s=40.0)
    assert refused([red, red], [-0.8, -0.1]) == [False, False]  # 45 s, 34 s: <= 82 s
    # 0.9 x 12 m/s slower: 4.2 m/s, 119 s, past that green's end too
    assert refused([red], [-0.9], offset_range_mps=12.0) == [True]


def test_a_red_the_dp_advice_meets_only_just_is_not_counted_on():
    # green 32 s more: the DP arrival 33.3 s from now is 46.3 s into the cycle, 1.3 s after
    # the green's end
    just = obs_row(t_change_s=32.0)
    assert refused([just], [-0.8], margin_s=0.0) == [False]
    assert refused([just], [-0.8], margin_s=3.0) == [True]
    # green 13 s more: the DP arrival is 65.3 s into the cycle, 20.3 s after the green's end
    late = obs_row(t_change_s=13.0)
    assert refused([late], [-0.8], margin_s=20.0) == [False]
    assert refused([late], [-0.8], margin_s=21.0) == [True]


@pytest.mark.parametrize("row, action, want", [
    (obs_row(), 0.5, False),                       # speeding up is never refused
    (obs_row(), 0.0, False),                       # nor the DP advice
    (obs_row(phase="red", d_m=1500.0), -0.5, True),  # beyond the observation's reach
    (obs_row(phase="red", light_m=1700.0), -0.5, True),  # no light of the plan there
])
def test_everything_else_shows_the_dp_advice_when_slowing(row, action, want):
    assert refused([row], [action]) == [want]


def test_a_car_faster_than_the_advice_is_judged_at_its_own_speed():
    # 612 m, green 33 s more (12 s into the cycle): at the DP's 15.6 m/s 39.2 s, 51.2 s into
    # the cycle (6.2 s after the green's end); at the car's own 17 m/s 36 s, 48 s into it
    slow = obs_row(d_m=612.0, v_dp=15.6, t_change_s=33.0, v=14.0)
    fast = obs_row(d_m=612.0, v_dp=15.6, t_change_s=33.0, v=17.0)
    assert refused([slow, fast], [-0.38, -0.38], margin_s=4.0) == [False, True]


def test_the_shield_reads_the_env_s_lights_as_the_env_runs_them():
    """Over a trip, the light the observation shows is found in the plan and its time into
    the cycle is the env's clock's."""
    from koopenv.envs import SpeedAdvisoryEnv
    from koopenv.route.signals import GREEN, RED, YELLOW, time_into_cycle

    env = SpeedAdvisoryEnv(driver="koopman:17")
    obs, _ = env.reset(seed=5)
    fleet, lights = env.fleet, env.fleet.route.traffic_lights
    checked = 0
    for _ in range(400):
        d = obs[COL["light_distance"]] * D_SCALE_M
        if d < D_SCALE_M:
            k, known = PLAN.light_at(obs[COL["position"]] * PLAN.length_m + d)
            assert known
            x = lights[int(k)]
            phase = (GREEN if obs[COL["light_green"]] else
                     YELLOW if obs[COL["light_yellow"]] else RED)
            tau = time_into_cycle(phase, obs[COL["light_time_to_change"]] * T_SCALE_S,
                                  x.cycle_s, x.green_s, x.yellow_s)
            want = np.mod(fleet.t[0] + fleet.clock[0] - x.offset_s, x.cycle_s)
            assert abs(float(tau) - want) < 1e-3 or abs(abs(float(tau) - want) - x.cycle_s) < 1e-3
            checked += 1
        obs, *_ = env.step(np.zeros(1, np.float32))
    assert checked > 100


class Fixed:
    action_mode = "offset"

    def __init__(self, a):
        self.a = np.asarray(a, dtype=np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.a.copy(), state


def test_the_shield_shows_the_dp_advice_on_the_rows_at_risk_only():
    obs = np.stack([obs_row(), obs_row(phase="red"), obs_row()])
    inner = Fixed([[-0.8], [-0.8], [0.4]])
    shield = SignalShield(inner, 3.0, offset_range_mps=5.0)
    action, _ = shield.predict(obs)
    assert action.tolist() == [[0.0], [pytest.approx(-0.8)], [pytest.approx(0.4)]]
    assert shield.overridden == 1
    assert inner.a[0, 0] == pytest.approx(-0.8)  # the inner advisor's array is not written


def test_the_shield_takes_the_env_offset_range_and_signals_at_bind():
    import dataclasses

    import gymnasium as gym

    import koopenv  # noqa: F401  (registers the env)
    from koopenv.envs.models import resolve_route

    route = resolve_route(None)
    moved = dataclasses.replace(route, traffic_lights=tuple(
        dataclasses.replace(x, cycle_s=x.cycle_s + 10.0) for x in route.traffic_lights))
    env = gym.make("koopenv/SpeedAdvisory-v0", driver="koopman:18", offset_range_mps=2.0,
                   route=moved)
    shield = SignalShield(Fixed([[-0.8]]), 3.0)
    assert shield.plan.cycle_s[0] == 90.0
    shield.bind(env)
    assert shield.offset_range_mps == 2.0 and shield.plan.cycle_s[0] == 100.0


def test_a_route_without_lights_lets_no_slowing_through():
    import dataclasses

    from koopenv.envs.models import resolve_route

    bare = SignalPlan(dataclasses.replace(resolve_route(None), traffic_lights=()))
    row = obs_row(phase="red")
    assert slowing_refused(row[None], np.array([[-0.5]]), 3.0, 5.0, bare).tolist() == [True]


@pytest.mark.parametrize("margin", [-1.0, float("nan"), 0.0])
def test_a_bad_margin_is_refused(margin):
    with pytest.raises(ValueError, match="margin_s must be"):
        SignalShield(Fixed([[0.0]]), margin)


def test_an_absolute_advisor_is_refused():
    inner = Fixed([[0.0]])
    inner.action_mode = "absolute"
    with pytest.raises(ValueError, match="action mode is 'absolute'"):
        SignalShield(inner, 3.0)


def test_a_shielded_policy_rollout_equals_the_shield_around_the_unshielded_one(tmp_path):
    import torch
    from stable_baselines3 import PPO

    from agents.common.fidelity import rollout_rows
    from agents.training import PolicyAdvisor, TrainSettings, train, write_shield_margin

    st = TrainSettings(driver="18", timesteps=64, n_envs=2, n_steps=32, batch_size=64,
                       n_epochs=1, out=str(tmp_path), progress=False, warm_start="none",
                       log_std_init=0.0)
    path = train(st, max_time_s=300.0).policy_path
    slow = PPO.load(path, device="cpu")  # a policy that always slows by half the range
    with torch.no_grad():
        slow.policy.action_net.weight.zero_()
        slow.policy.action_net.bias.fill_(-0.5)
    slow.save(path)
    plain = PolicyAdvisor(path)
    assert plain.shield_margin_s == 0.0
    shield = SignalShield(plain, 20.0)
    by_hand = rollout_rows("koopman:18", None, [7], advisor=shield, max_time_s=300.0)[0]
    assert shield.overridden > 0
    write_shield_margin(path, 20.0)
    saved = PolicyAdvisor(path)
    assert saved.shield_margin_s == 20.0 and saved.hold_periods == plain.hold_periods
    got = rollout_rows("koopman:18", None, [7], advisor=saved, max_time_s=300.0)[0]
    assert got.J.tolist() == by_hand.J.tolist()
    with pytest.raises(ValueError, match="margin_s must be"):
        write_shield_margin(path, -2.0)


def test_a_shield_reading_another_route_s_plan_says_so_once():
    shield = SignalShield(Fixed([[-0.5]]), 3.0, offset_range_mps=5.0)
    foreign = obs_row(phase="red", light_m=1700.0)  # no light of the default route there
    with pytest.warns(RuntimeWarning, match="bind the advisor to the env"):
        action, _ = shield.predict(foreign[None])
    assert action.tolist() == [[0.0]]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        shield.predict(foreign[None])  # once is enough
        SignalShield(Fixed([[-0.5]]), 3.0).predict(obs_row(phase="red")[None])  # planned


def test_the_shipped_population_policy_lowers_the_study_people_s_mean_j():
    """The property the shield ships for (``results/transfer``: every study person's J
    lowered, seeds 3000-3009), on three other seeds: the mean change over the 18 people is
    a gain, and the shield acts on the way."""
    from agents.baselines import DPAdvisor
    from agents.common.fidelity import rollout_rows
    from agents.training import SHIPPED_POLICIES, PolicyAdvisor, shipped_policy
    from koopenv.drivers.human import HumanDriver, study_population

    people = study_population(18, 0)
    rows = [(p, seed) for p in people for seed in (6000, 6001, 6002)]
    seeds = [seed for _, seed in rows]

    def mean_j(advisor):
        driver = HumanDriver([p for p, _ in rows])
        return rollout_rows(driver, None, seeds, advisor=advisor)[0].J.to_numpy()

    margin = shipped_policy("population").shield_margin_s
    assert margin == 6.0
    unshielded = PolicyAdvisor(SHIPPED_POLICIES["population"], shield_margin_s=0.0)
    shield = SignalShield(unshielded, margin)  # as the zip's loader wraps it
    change = mean_j(shield) - mean_j(DPAdvisor())
    assert shield.overridden > 0
    assert change.mean() < -2.0
