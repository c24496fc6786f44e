"""The action space: Gymnasium's Box in every respect but the speed of its ``sample``."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import koopenv  # noqa: F401  (registers the env)
from koopenv.envs.actions import ActionBox
from koopenv.envs.vector import SpeedAdvisoryVectorEnv


@pytest.mark.parametrize("shape", [(1,), (5, 1)])
def test_samples_are_boxs_own_under_the_same_seed(shape):
    ours = ActionBox(shape, seed=11)
    box = spaces.Box(-1.0, 1.0, shape, np.float32, seed=11)
    assert ours == box and box == ours
    for _ in range(500):
        a, b = ours.sample(), box.sample()
        assert a.dtype == b.dtype == np.float32 and a.shape == shape
        np.testing.assert_array_equal(a, b)
        assert ours.contains(a)


def test_a_mask_is_refused_as_box_refuses_it():
    with pytest.raises(gym.error.Error, match="mask"):
        ActionBox().sample(mask=np.ones(1, dtype=np.int8))


def test_the_envs_spaces_and_a_pickled_copy():
    env = gym.make("koopenv/SpeedAdvisory-v0")
    assert isinstance(env.action_space, ActionBox)
    venv = SpeedAdvisoryVectorEnv(num_envs=3)
    assert isinstance(venv.action_space, ActionBox) and venv.action_space.shape == (3, 1)
    assert venv.single_action_space == env.action_space
    copy = pickle.loads(pickle.dumps(venv.action_space))
    copy.seed(2)
    venv.action_space.seed(2)
    np.testing.assert_array_equal(copy.sample(), venv.action_space.sample())


def test_a_batch_of_finite_floats_is_taken_as_float64_and_copied():
    from koopenv.envs.actions import check_actions

    for batch in (np.array([0.5, -1.0, 0.25], np.float32), np.array([[0.5], [-1.0], [0.25]])):
        out = check_actions(batch, 3)
        assert out.dtype == np.float64 and out.shape == (3,)
        assert np.array_equal(out, [0.5, -1.0, 0.25])
        batch[0] = 9.0  # the caller's array is not the env's
        assert out[0] == 0.5
