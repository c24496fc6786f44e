"""The signal shield (agents.common.shield): a slowing offset may not trade a green for a red."""

from __future__ import annotations

import numpy as np
import pytest

from agents.common.shield import SignalShield, green_at_risk
from koopenv.envs.bookkeeping import D_SCALE_M, OBS_NAMES, T_SCALE_S, V_SCALE_MPS

COL = {n: i for i, n in enumerate(OBS_NAMES)}


def obs_row(d_m=500.0, v_dp=15.0, phase="green", t_change_s=40.0, v=0.0):
    o = np.zeros(len(OBS_NAMES))
    o[COL["speed"]] = v / V_SCALE_MPS
    o[COL["light_distance"]] = min(d_m / D_SCALE_M, 1.0)
    o[COL[f"light_{phase}"]] = 1.0
    o[COL["light_time_to_change"]] = t_change_s / T_SCALE_S
    o[COL["dp_0m"]] = v_dp / V_SCALE_MPS
    return o


def test_a_slowing_that_misses_the_green_the_dp_advice_makes_is_at_risk():
    # DP: 500 m at 15 m/s = 33 s of a 40 s green; offset -0.8 x 5 m/s: 11 m/s, 45 s > 40 - 3
    row = obs_row()
    assert green_at_risk(row[None], np.array([[-0.8]]), 3.0, 5.0).tolist() == [True]
    # a small slowing still makes it (500 / 14.5 = 34.5 s <= 37 s)
    assert green_at_risk(row[None], np.array([[-0.1]]), 3.0, 5.0).tolist() == [False]


@pytest.mark.parametrize("row, action", [
    (obs_row(), 0.5),                              # speeding up is never overridden
    (obs_row(phase="red"), -0.8),                  # no green to lose
    (obs_row(d_m=2000.0), -0.8),                   # beyond the observation's reach
    (obs_row(t_change_s=10.0), -0.8),              # the DP advice misses it too (33 s > 13 s)
])
def test_no_green_at_stake_no_override(row, action):
    assert not green_at_risk(row[None], np.array([[action]]), 3.0, 5.0).any()


def test_a_car_faster_than_the_advice_makes_greens_the_dp_speed_would_not():
    # 612 m at the DP's 15.6 m/s is 39.2 s, past a 33 s green + 6 s; at the car's 17 m/s, 36 s
    slow = obs_row(d_m=612.0, v_dp=15.6, t_change_s=33.0, v=14.0)
    fast = obs_row(d_m=612.0, v_dp=15.6, t_change_s=33.0, v=17.0)
    got = green_at_risk(np.stack([slow, fast]), np.array([[-0.38], [-0.38]]), 6.0, 5.0)
    assert got.tolist() == [False, True]


def test_a_wider_margin_protects_the_marginal_greens():
    # DP arrival 33.3 s against a 32 s green: lost already with 0 s, at stake with 3 s
    row = obs_row(t_change_s=32.0)
    assert not green_at_risk(row[None], np.array([[-0.8]]), 0.0, 5.0).any()
    assert green_at_risk(row[None], np.array([[-0.8]]), 3.0, 5.0).all()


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


def test_the_shield_takes_the_env_offset_range_at_bind():
    import gymnasium as gym

    import koopenv  # noqa: F401  (registers the env)

    env = gym.make("koopenv/SpeedAdvisory-v0", driver="koopman:18", offset_range_mps=2.0)
    shield = SignalShield(Fixed([[-0.8]]), 3.0)
    shield.bind(env)
    assert shield.offset_range_mps == 2.0


@pytest.mark.parametrize("margin", [-1.0, float("nan")])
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
