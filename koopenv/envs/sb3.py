"""Stable-Baselines3 ``VecEnv`` over the batched speed-advisory fleet.

SB3 expects same-step autoreset: the step that ends an episode returns the *first*
observation of the next one, with the last one in ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]`` telling a time limit from a true end. This adapter does
exactly that over one :class:`~koopenv.envs.fleet.Fleet` (one array step for all N drivers).

Usage::

    from stable_baselines3 import PPO
    from koopenv.envs.sb3 import SB3SpeedAdvisoryVecEnv
    venv = SB3SpeedAdvisoryVecEnv(num_envs=16, driver="koopman:population")
    PPO("MlpPolicy", venv).learn(10_000)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from koopenv.envs.actions import check_actions
from koopenv.envs.config import EnvConfig
from koopenv.envs.fleet import Fleet


class ArrayVecEnv(VecEnv):
    """An SB3 ``VecEnv`` whose N envs are one object (one array step for all): attributes and
    methods are that object's, the same for every index, and nothing is wrapped."""

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        return [getattr(self, method_name)(*args, **kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class SB3SpeedAdvisoryVecEnv(ArrayVecEnv):
    """N speed-advisory episodes for SB3 (see the module docstring).

    :param num_envs: number of episodes
    :param config: base :class:`EnvConfig`; keyword arguments override its fields
    """

    def __init__(self, num_envs: int = 1, config: EnvConfig | None = None,
                 **kwargs: Any) -> None:
        self.config = EnvConfig.from_kwargs(config, **kwargs)
        self.fleet = Fleet(self.config, num_envs)
        self.render_mode = None
        obs_space = spaces.Box(self.fleet.obs_low, self.fleet.obs_high, dtype=np.float32)
        super().__init__(num_envs, obs_space, spaces.Box(-1.0, 1.0, (1,), np.float32))
        self._actions = np.zeros(num_envs)
        self._seeds: list[int | None] = [self.config.seed] * num_envs
        self._started = False

    def reset(self) -> np.ndarray:
        seeds = self._seeds
        for i in range(self.num_envs):
            seed = seeds[i]
            if seed is None and self._started and self.fleet.rngs[i] is not None:
                self.fleet.reset(i, self.fleet.rngs[i])
            else:
                self.fleet.reset(i, seeding.np_random(seed)[0])
        self._seeds = [None] * self.num_envs
        self._started = True
        self.reset_infos = [self.fleet.info(i) for i in range(self.num_envs)]
        return self.fleet.observe()

    def seed(self, seed: int | None = None):
        """Seed the next :meth:`reset`: env ``i`` gets ``seed + i``."""
        self._seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        return self._seeds

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = check_actions(actions, self.num_envs)

    def step_wait(self):
        res = self.fleet.step(self._actions, np.ones(self.num_envs, dtype=bool))
        obs = self.fleet.observe()
        done = res.terminated | res.truncated
        infos = [self.fleet.info(i, res.terms) for i in range(self.num_envs)]
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(res.truncated[i] and not res.terminated[i])
            self.fleet.reset(i, self.fleet.rngs[i])
        if done.any():
            obs = self.fleet.observe_rows(obs, done)
        return obs, res.reward.astype(np.float32), done, infos

    def close(self) -> None:
        return None
