"""Batched envs: equal to single envs, autoreset, SB3 adapter, random episodes at scale."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from koopenv.envs import SpeedAdvisoryEnv, SpeedAdvisoryVectorEnv
from koopenv.envs.registration import ENV_ID, register_envs
from koopenv.envs.sb3 import SB3SpeedAdvisoryVecEnv


class NoisyLag:
    """A one-row custom driver with noise from its Generator (stepped per row by the env)."""

    def reset(self, v0_mps, f0_n, *, rng=None):
        self.rng = rng

    def step(self, v_adv_mps, road):
        a = np.clip(0.5 * (v_adv_mps - road.v_mps), -2.0, 1.5)
        return 2000.0 * (a + 0.1 * self.rng.standard_normal(a.shape)) + 300.0


class BatchedNoRowReset:
    """A batched driver without ``reset_rows``: rows are started on a fresh copy."""

    batched = True

    def reset(self, v0_mps, f0_n, *, rng=None):
        self.t = np.zeros(np.shape(v0_mps)[0])
        self.rng = rng

    def step(self, v_adv_mps, road):
        self.t = self.t + 0.025
        a = np.clip(0.5 * (v_adv_mps - road.v_mps), -2.0, 1.5) * np.minimum(self.t / 5.0, 1.0)
        return 2000.0 * a + 300.0


@pytest.mark.parametrize("kw", [dict(driver="koopman:population", drift=True),
                                dict(driver="idm", max_time_s=40.0),
                                dict(driver="human:18", max_time_s=40.0, obs_noise_mps=0.2),
                                dict(driver=NoisyLag(), max_time_s=30.0),
                                dict(driver="koopman:17", online_model=True, max_time_s=50.0)])
def test_make_vec_equals_n_single_envs_step_for_step(kw):
    register_envs()
    n = 3
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    assert isinstance(venv.unwrapped, SpeedAdvisoryVectorEnv)
    envs = [SpeedAdvisoryEnv(**kw) for _ in range(n)]
    obs, _ = venv.reset(seed=11)
    singles = [e.reset(seed=11 + i)[0] for i, e in enumerate(envs)]
    np.testing.assert_array_equal(obs, np.array(singles))
    rng = np.random.default_rng(0)
    pending = np.zeros(n, dtype=bool)
    for _ in range(90):
        act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        obs, rew, term, trunc, info = venv.step(act)
        for i, env in enumerate(envs):
            if pending[i]:  # next-step autoreset: this step was a reset
                o = env.reset()[0]
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, _ = env.step(act[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r and term[i] == te and trunc[i] == tr
        pending = term | trunc
    assert "rewards" in info and info["fuel_g"].shape == (n,)


def test_sb3_adapter_same_step_autoreset():
    from stable_baselines3.common.vec_env import VecEnv

    venv = SB3SpeedAdvisoryVecEnv(num_envs=4, driver="koopman:population", max_time_s=5.0)
    assert isinstance(venv, VecEnv)
    venv.seed(0)
    obs = venv.reset()
    assert obs.shape == (4, 20)
    for _ in range(5):
        obs, rew, done, infos = venv.step(np.zeros((4, 1), np.float32))
    assert done.all()
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert all(info["terminal_observation"].shape == (20,) for info in infos)
    assert np.all(obs[:, 19] == 0.0)  # elapsed time of the fresh episodes


def _check_batch(obs, rew, fleet):
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    assert np.all(fleet.v >= 0.0)
    assert np.all((fleet.soc >= 0.0) & (fleet.soc <= 1.0))


def test_a_thousand_random_episodes_over_random_seats():
    rng = np.random.default_rng(0)
    episodes = 0
    plans = [("koopman:population", 960, 20.0, dict(drift=True)),
             ("human:5", 16, 12.0, {}), ("idm", 16, 12.0, {}),
             ("koopman:4", 16, 12.0, dict(online_model=True))]
    for driver, n, t_max, extra in plans:
        venv = SpeedAdvisoryVectorEnv(n, driver=driver, max_time_s=t_max, **extra)
        obs, _ = venv.reset(seed=int(rng.integers(1 << 30)))
        done_once = np.zeros(n, dtype=bool)
        while not done_once.all():
            obs, rew, term, trunc, _ = venv.step(rng.uniform(-1, 1, (n, 1)))
            _check_batch(obs, rew, venv.fleet)
            done_once |= term | trunc
        episodes += n
    assert episodes >= 1000


def test_batched_driver_without_row_reset_is_stepped_once_per_sample_and_deterministic():
    def run():
        venv = SpeedAdvisoryVectorEnv(num_envs=4, driver=BatchedNoRowReset(), max_time_s=20.0)
        obs, _ = venv.reset(seed=3)
        out = []
        for k in range(45):  # two autoresets of every env
            obs, rew, *_ = venv.step(np.full((4, 1), 0.1 * (k % 3), np.float32))
            out.append(rew.copy())
        return np.array(out), venv
    a, venv = run()
    b, _ = run()
    np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(a)) and venv.fleet.batch.driver.t.shape == (4,)
    # after an autoreset a row starts again from its own clock
    assert venv.fleet.batch.driver.t.max() <= 20.0 + 1e-9
