"""Advisors in traffic: a policy trained without it runs blind to the leader, and the
evaluation's metrics gain the gap statistics."""

from __future__ import annotations

import numpy as np

from agents.common import METRIC_COLUMNS, run_episodes
from agents.training import shipped_policy
from koopenv.envs import SpeedAdvisoryEnv


def test_a_policy_trained_without_traffic_sees_the_observation_without_its_columns():
    from agents.training import SHIPPED_POLICIES, PolicyAdvisor

    # unshielded, so that the shield's override (it reads the columns too) does not hide what
    # the policy itself is shown
    policy = PolicyAdvisor(SHIPPED_POLICIES["population"], shield_margin_s=0.0)
    env = SpeedAdvisoryEnv(driver="koopman:17", traffic=True)
    obs, _ = env.reset(seed=3)
    for _ in range(40):
        obs, *_ = env.step(np.zeros(1, dtype=np.float32))
    assert obs.shape == (22,)
    blind, _ = policy.model.predict(obs[:20], deterministic=True)
    action, _ = policy.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, blind)
    assert shipped_policy("population").predict(obs)[0].shape == (1,)  # shielded, it runs too


def test_episodes_in_traffic_report_the_gap_statistics():
    from agents.baselines import DPAdvisor

    eps = run_episodes(DPAdvisor(), "human:17", [7, 8], traffic=True)
    for ep in eps:
        m = ep.metrics
        assert m["collisions"] == 0 and m["min_gap_m"] > 0 and m["following_s"] > 0
        assert set(METRIC_COLUMNS) <= set(m)
    free = run_episodes(DPAdvisor(), "human:17", [7])[0].metrics
    assert "collisions" not in free
