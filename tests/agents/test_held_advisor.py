"""An advisor held for several decision periods (agents.common.advisors.HeldAdvisor)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.common.advisors import HeldAdvisor


class Counting:
    """Acts with the number of its calls, and records what it was bound to."""

    action_mode = "absolute"

    def __init__(self):
        self.calls = 0
        self.bound = None

    def bind(self, env):
        self.bound = env

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        return np.full((len(observation), 1), float(self.calls), np.float32), None


def test_the_action_is_held_for_the_periods_and_asked_for_again_after():
    inner = Counting()
    held = HeldAdvisor(inner, 3)
    obs = np.zeros((2, 5))
    got = [float(held.predict(obs)[0][0, 0]) for _ in range(7)]
    assert got == [1, 1, 1, 2, 2, 2, 3]
    assert inner.calls == 3


def test_bind_starts_a_new_hold_and_passes_through():
    inner = Counting()
    held = HeldAdvisor(inner, 4)
    held.predict(np.zeros((1, 5)))
    held.predict(np.zeros((1, 5)))
    held.bind("env")
    assert inner.bound == "env"
    held.predict(np.zeros((1, 5)))
    assert inner.calls == 2  # asked again at the new start
    assert held.action_mode == "absolute"


def test_a_hold_of_one_is_the_advisor_itself_in_an_episode():
    from agents.common import run_episodes
    from agents.training import SHIPPED_POLICIES, PolicyAdvisor

    policy = PolicyAdvisor(SHIPPED_POLICIES["personalised_17"])
    a = run_episodes(policy, "idm", [7], max_time_s=60.0)[0].metrics
    b = run_episodes(HeldAdvisor(policy, 1), "idm", [7], max_time_s=60.0)[0].metrics
    c = run_episodes(HeldAdvisor(policy, 8), "idm", [7], max_time_s=60.0)[0].metrics
    assert a["J"] == b["J"]
    assert a["J"] != c["J"]


@pytest.mark.parametrize("periods", [0, -2, 1.5, True, "8"])
def test_a_hold_that_is_not_a_positive_int_is_refused(periods):
    with pytest.raises(ValueError, match="periods must be an int >= 1"):
        HeldAdvisor(Counting(), periods)


def test_rows_restart_their_hold_at_their_own_episode_start():
    inner = Counting()
    held = HeldAdvisor(inner, 3)
    obs = np.zeros((2, 5))
    first = held.predict(obs)[0][:, 0].tolist()
    second = held.predict(obs, episode_start=np.array([False, True]))[0][:, 0].tolist()
    assert first == [1, 1]
    assert second == [1, 2]  # row 1 restarted and took the new answer; row 0 still holds
    third = held.predict(obs)[0][:, 0].tolist()
    fourth = held.predict(obs)[0][:, 0].tolist()
    # row 0 is due at its 4th call, the inner advisor's 3rd; row 1 (restarted) holds on
    assert third == [1, 2] and fourth == [3, 2]


def test_a_single_observation_is_one_row():
    class Single(Counting):
        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            self.calls += 1
            return np.full(1, float(self.calls), np.float32), None

    held = HeldAdvisor(Single(), 2)
    got = [float(held.predict(np.zeros(20))[0][0]) for _ in range(5)]
    assert got == [1, 1, 2, 2, 3]


def test_a_held_policy_starts_a_new_hold_in_each_episode_of_one_env():
    from agents.common import make_env, run_episode

    class Single(Counting):
        action_mode = "offset"

        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            self.calls += 1
            return np.zeros(1, np.float32), None

    inner = Single()
    held = HeldAdvisor(inner, 7)
    env = make_env(held, "idm", max_time_s=10.0)  # 10 decisions: asked at 0 and 7
    run_episode(held, env, seed=1)
    assert inner.calls == 2
    run_episode(held, env, seed=2)  # without the episode start the hold would run on
    assert inner.calls == 4


def test_a_shipped_policy_is_held_8_periods_and_the_bare_network_says_so():
    from stable_baselines3 import PPO

    from agents.training import HOLD_ATTR, SHIPPED_POLICIES, PolicyAdvisor

    for path in SHIPPED_POLICIES.values():
        assert PolicyAdvisor(path).hold_periods == 8
        assert getattr(PPO.load(path, device="cpu"), HOLD_ATTR) == 8
