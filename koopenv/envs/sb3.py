"""Stable-Baselines3 ``VecEnv`` over the batched speed-advisory fleet.

SB3 expects same-step autoreset: the step that ends an episode returns the *first*
observation of the next one, with the last one in ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]`` telling a time limit from a true end. This adapter does
exactly that over one :class:`~koopenv.envs.fleet.Fleet` (one array step for all N drivers).

Usage::

    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from koopenv.envs.sb3 import SB3SpeedAdvisoryVecEnv
    venv = SB3SpeedAdvisoryVecEnv(num_envs=16, driver="koopman:population")
    model = PPO("MlpPolicy", venv).learn(10_000)     # logs rollout/ep_rew_mean
    mean, std = evaluate_policy(model, SB3SpeedAdvisoryVecEnv(4, driver="koopman:population"))

On the step that ends an episode ``infos[i]`` holds :meth:`~koopenv.envs.fleet.Fleet.info`
of env ``i`` (fuel, battery, elapsed time, position, speed, advisory, cost, the reward's terms
``rewards`` and the counted ``violations``); on the other steps only ``{"driver": ...}``, unless
the adapter is built with ``full_infos=True`` (full dicts at every step cost a quarter of the
env's time in PPO training). On the step that ends an episode also

* ``terminal_observation``: the episode's last observation;
* ``TimeLimit.truncated``: True when the time limit ended it (not the arrival);
* ``episode``: ``{"r": return, "l": length, "t": seconds}`` as SB3's ``Monitor`` and
  ``VecMonitor`` write it: the undiscounted sum of the env's rewards over the episode, its
  number of steps, and the wall time since the adapter was built.

So the adapter needs no ``VecMonitor``: SB3 algorithms fill ``ep_info_buffer`` from these
infos, and ``env_is_wrapped(Monitor)`` is True, which is how ``evaluate_policy`` knows it may
take its returns from ``episode`` (it then counts what the env paid, whatever reward wrappers
sit on top, as with a ``Monitor`` applied first). Wrapping the adapter in ``VecMonitor`` still
works; ``VecMonitor`` warns that it overwrites these statistics (with the same numbers when
it wraps the adapter directly).

``render_mode="rgb_array"`` draws the head-up display of :mod:`koopenv.envs.render`:
``render()`` returns env 0's frame, like :class:`~koopenv.envs.vector.SpeedAdvisoryVectorEnv`
(so ``VecVideoRecorder`` films env 0), ``get_images()`` one frame per env.

``get_attr``/``set_attr``/``env_method`` answer per env, as over a ``DummyVecEnv`` of single
:class:`~koopenv.envs.speed_advisory.SpeedAdvisoryEnv`: ``np_random`` (env ``i``'s generator)
and the method ``render`` (env ``i``'s frame) differ between envs; every other attribute,
``spec`` (the registered EnvSpec with this adapter's keyword arguments, as ``gym.make``
records them, so ``gym.make(spec)`` builds a single env of the same configuration),
``render_mode``, ``metadata``, ``config`` and the spaces among them, is shared: it is set for
all envs at once, and a shared method runs once (:class:`ArrayVecEnv`).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from koopenv.envs.actions import ActionBox, check_actions, check_hold_periods
from koopenv.envs.config import EnvConfig
from koopenv.envs.fleet import Fleet
from koopenv.envs.registration import ENV_ID
from koopenv.envs.render import record_history
from koopenv.envs.speed_advisory import SpeedAdvisoryEnv

RENDER_MODES = ("rgb_array",)
"""Render modes of :class:`SB3SpeedAdvisoryVecEnv`."""
RENDER_FPS = SpeedAdvisoryEnv.metadata["render_fps"]
"""Frame rate of recorded videos [1/s], the single env's."""


class ArrayVecEnv(VecEnv):
    """An SB3 ``VecEnv`` whose N envs are one object (one array step for all).

    An attribute or method is that object's, the same for every index, unless a subclass
    names it per env (:meth:`_env_attr`, :meth:`_set_env_attr`); nothing is wrapped.
    Because a shared attribute cannot differ between envs, :meth:`set_attr` sets it only for
    all of them, and :meth:`env_method` calls a shared method once, whatever the indices.
    """

    _per_env_attrs: frozenset[str] = frozenset()
    """Attributes that differ between envs (read with :meth:`_env_attr`)."""

    def _indices(self, indices) -> list[int]:
        """``indices`` as a list, checked to lie in ``[0, num_envs)`` as a list of envs would.

        :param indices: None (all), an int or an iterable of ints
        :raises IndexError: on an index out of range
        """
        idx = [int(i) for i in self._get_indices(indices)]
        bad = [i for i in idx if not -self.num_envs <= i < self.num_envs]
        if bad:
            raise IndexError(f"env indices {bad} out of range for {self.num_envs} envs")
        return [i % self.num_envs for i in idx]

    def _env_attr(self, attr_name: str, i: int) -> Any:
        """Attribute ``attr_name`` of env ``i`` (one of :attr:`_per_env_attrs`)."""
        raise AttributeError(attr_name)

    def _set_env_attr(self, attr_name: str, value: Any, i: int) -> None:
        """Set attribute ``attr_name`` of env ``i`` (one of :attr:`_per_env_attrs`)."""
        raise AttributeError(attr_name)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The attribute's value in each env.

        :param attr_name: attribute name
        :param indices: envs to read (default all)
        :raises AttributeError: when the envs have no such attribute
        """
        idx = self._indices(indices)
        if attr_name in self._per_env_attrs:
            return [self._env_attr(attr_name, i) for i in idx]
        value = getattr(self, attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """Set the attribute in the envs.

        :param attr_name: attribute name
        :param value: new value
        :param indices: envs to set (default all); a shared attribute needs all of them
        :raises ValueError: to set a shared attribute in only some envs
        """
        idx = self._indices(indices)
        if attr_name in self._per_env_attrs:
            for i in idx:
                self._set_env_attr(attr_name, value, i)
            return
        if sorted(set(idx)) != list(range(self.num_envs)):
            raise ValueError(f"{type(self).__name__}.set_attr: {attr_name!r} is shared by all "
                             f"{self.num_envs} envs and cannot be set in envs {idx} only")
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        """The method's result in each env; a shared method runs once (its side effects, a
        reset for instance, concern all envs) and its result is given for each index.

        :param method_name: method name
        :param indices: envs to call (default all)
        """
        idx = self._indices(indices)
        result = getattr(self, method_name)(*args, **kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """False for every env: nothing is wrapped."""
        return [False for _ in self._indices(indices)]


class SB3SpeedAdvisoryVecEnv(ArrayVecEnv):
    """N speed-advisory episodes for SB3 (see the module docstring).

    :param num_envs: number of episodes
    :param config: base :class:`EnvConfig`; keyword arguments override its fields
    :param render_mode: None or ``"rgb_array"`` (the head-up display)
    :param full_infos: give every env the full info dict at every step; by default an env
        gets it at the step its episode ends (with ``episode``, ``terminal_observation``),
        and otherwise only ``{"driver": ...}``: SB3 reads infos at episode ends only, and
        building N full dicts every step was a quarter of the env's time in PPO training
    :param hold_periods: decision periods one step spans [-], an int >= 1: the action is
        shown for that many periods (advice held as the identification protocol holds it)
        and the step's reward is the sum of theirs. An episode that ends inside a step ends
        that step for its env (the other envs go on to the step's last period), so SB3 sees
        every end, and a discount ``gamma`` per period is ``gamma ** hold_periods`` per step
    """

    _per_env_attrs = frozenset({"np_random"})

    def __init__(self, num_envs: int = 1, config: EnvConfig | None = None, *,
                 render_mode: str | None = None, full_infos: bool = False,
                 hold_periods: int = 1, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode {render_mode!r} is not one of {list(RENDER_MODES)}")
        self.hold_periods = check_hold_periods(hold_periods, "hold_periods")
        self.config = EnvConfig.from_kwargs(config, **kwargs)
        self.fleet = Fleet(self.config, num_envs)
        self.render_mode = render_mode
        self.full_infos = full_infos
        # What gym.make(ENV_ID, ...) records for the single env, so gym.make(spec) rebuilds it
        make_kwargs = {**({} if config is None else {"config": config}), **kwargs}
        if render_mode is not None:
            make_kwargs["render_mode"] = render_mode
        self.spec = dataclasses.replace(gym.spec(ENV_ID), kwargs=make_kwargs)
        obs_space = spaces.Box(self.fleet.obs_low, self.fleet.obs_high, dtype=np.float32)
        super().__init__(num_envs, obs_space, ActionBox((1,)))
        # VecEnv sets render_modes; VecVideoRecorder reads the frame rate from here too
        self.metadata["render_fps"] = RENDER_FPS
        self._actions = np.zeros(num_envs)
        # env i gets seed + i, as seed() and the Gymnasium vector env do (the same seed in
        # every env would make N copies of one episode)
        self._seeds: list[int | None] = (
            [None] * num_envs if self.config.seed is None
            else [self.config.seed + i for i in range(num_envs)])
        self._started = False
        self._names = [self.fleet.driver_name(i) for i in range(num_envs)]
        """Each env's seat specification, as the short infos report it (set at resets)."""
        self._t_start = time.time()
        self._ep_returns = np.zeros(num_envs)
        self._steps = 0
        """Steps since the last :meth:`reset` of all envs; an episode's length is this less
        its start (one counter a step, not an array add)."""
        self._ep_starts = np.zeros(num_envs, dtype=np.int64)
        self._all = np.ones(num_envs, dtype=bool)
        self._renderer = None
        # One HUD trace per env, kept only when rendering (it costs a Python loop per step)
        self._histories: list[list[tuple[float, ...]]] = [
            [] for _ in range(num_envs)]

    def reset(self) -> np.ndarray:
        seeds = self._seeds
        for i in range(self.num_envs):
            seed = seeds[i]
            if seed is None and self._started and self.fleet.rngs[i] is not None:
                self.fleet.reset(i, self.fleet.rngs[i])
            else:
                self.fleet.reset(i, seeding.np_random(seed)[0])
            self._start_history(i)
        self._seeds = [None] * self.num_envs
        self._names = [self.fleet.driver_name(i) for i in range(self.num_envs)]
        self._started = True
        self._ep_returns[:] = 0.0
        self._steps = 0
        self._ep_starts[:] = 0
        self.reset_infos = [self.fleet.info(i) for i in range(self.num_envs)]
        return self.fleet.observe()

    def seed(self, seed: int | None = None):
        """Seed the next :meth:`reset`: env ``i`` gets ``seed + i``."""
        self._seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        return self._seeds

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = check_actions(actions, self.num_envs)

    def step_wait(self):
        n = self.num_envs
        infos: list[dict[str, Any] | None] = [None] * n
        rewards, done, truncated, res = self._held_periods(infos)
        obs = res.obs if res.obs is not None else self.fleet.observe()
        # The returned (float32) rewards are summed, so ``r`` is what a caller adding them gets
        rewards = rewards.astype(np.float32)
        self._ep_returns += rewards
        self._steps += 1
        ended = () if truncated is None else np.flatnonzero(done)
        for i in ended:
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(truncated[i])
            infos[i]["episode"] = {"r": float(self._ep_returns[i]),
                                   "l": self._steps - int(self._ep_starts[i]),
                                   "t": round(time.time() - self._t_start, 6)}
            self._ep_returns[i] = 0.0
            self._ep_starts[i] = self._steps
            self.fleet.reset(i, self.fleet.rngs[i])
            self._names[i] = self.fleet.driver_name(i)  # a population draws a new driver
            self._start_history(i)
        if self.full_infos:
            for i in np.flatnonzero(~done):
                infos[i] = self.fleet.info(i, res.term_rows)
        elif len(ended):
            infos = [{"driver": name} if info is None else info
                     for name, info in zip(self._names, infos, strict=True)]
        else:
            infos = [{"driver": name} for name in self._names]
        if len(ended):
            obs = self.fleet.observe_rows(obs, done)
        return obs, rewards, done, infos

    def _held_periods(self, infos: list) -> tuple:
        """The step's ``hold_periods`` periods: each env's summed reward, whether it ended,
        and whether by a time limit (None when no env ended: PPO's common step, spared the
        arrays); the last period's result. Fills ``infos`` of the envs that ended.

        Every env steps the first period, so only the later ones carry a mask (PPO's common
        case, one period a step, has none)."""
        done = truncated = None
        live = self._all
        for k in range(self.hold_periods):
            # observed once, after the step's last period (an env that ended earlier has not
            # moved since, so that is its terminal observation)
            res = self.fleet.step(self._actions, live, observe=k == self.hold_periods - 1)
            ended = res.terminated | res.truncated
            if k == 0:
                rewards = res.reward + 0.0  # 0.0 + r, as the masked sum adds the later ones
            else:
                rewards[live] += res.reward[live]
                ended &= live
            if self.render_mode is not None:
                for i in np.flatnonzero(live):
                    record_history(self._histories[i], self.fleet, i, res.reward[i])
            if np.count_nonzero(ended):  # 0.4 us at N = 16, ended.any() 1.4 us
                for i in np.flatnonzero(ended):
                    infos[i] = self.fleet.info(i, res.term_rows)
                cut = ended & res.truncated & ~res.terminated
                truncated = cut if truncated is None else truncated | cut
            done = ended if done is None else done | ended
            if k + 1 < self.hold_periods:
                live = ~done
                if not live.any():
                    break
        return rewards, done, truncated, res

    def _start_history(self, i: int) -> None:
        """Start env ``i``'s HUD trace at its episode's first state (when rendering)."""
        if self.render_mode is not None:
            self._histories[i] = []
            record_history(self._histories[i], self.fleet, i)

    def _env_attr(self, attr_name: str, i: int) -> Any:
        if attr_name == "np_random":  # None until the env's first reset
            return self.fleet.rngs[i]
        return super()._env_attr(attr_name, i)

    def _set_env_attr(self, attr_name: str, value: Any, i: int) -> None:
        if attr_name == "np_random":  # drawn from at the next autoreset on
            self.fleet.rngs[i] = value
            return
        super()._set_env_attr(attr_name, value, i)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        """The method's result in each env: ``render`` gives env ``i``'s frame; other methods
        are shared (see :meth:`ArrayVecEnv.env_method`).

        :param method_name: method name
        :param indices: envs to call (default all)
        """
        if method_name == "render":
            return [self._frame(i) for i in self._indices(indices)]
        return super().env_method(method_name, *args, indices=indices, **kwargs)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """Whether each env is wrapped in ``wrapper_class``: answered as for an env wrapped in
        SB3's ``Monitor``, whose ``episode`` statistics the adapter writes into its infos.

        :param wrapper_class: a ``gymnasium.Wrapper`` subclass
        :param indices: envs to ask about (default all)
        """
        wrapped = isinstance(wrapper_class, type) and issubclass(Monitor, wrapper_class)
        return [wrapped for _ in self._indices(indices)]

    def _frame(self, i: int) -> np.ndarray | None:
        """Env ``i``'s head-up display (None, with a warning, without a render mode)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; build the adapter with "
                            "render_mode='rgb_array'")
            return None
        if self._renderer is None:
            from koopenv.envs.render import HudRenderer  # pygame only when rendering

            self._renderer = HudRenderer(self.fleet.route, self.render_mode, fps=RENDER_FPS,
                                         traffic=self.fleet.traffic)
        return self._renderer.draw(self.fleet, i, self._histories[i])

    def get_images(self) -> list[np.ndarray | None]:
        """One head-up display frame per env (Nones, with a warning, without a render mode)."""
        if self.render_mode != "rgb_array":
            warnings.warn(f"The render mode is {self.render_mode}, but get_images() needs "
                          "'rgb_array'", stacklevel=2)
            return [None] * self.num_envs
        return [self._frame(i) for i in range(self.num_envs)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """Env 0's head-up display, as the Gymnasium vector env renders it.

        :param mode: None or the render mode; other modes (``"human"`` shows all envs tiled
            with OpenCV) go to SB3's ``VecEnv.render``
        """
        if self.render_mode == "rgb_array" and mode in (None, "rgb_array"):
            return self._frame(0)
        return super().render(mode=mode)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
