"""``SpeedAdvisoryVectorEnv``: N speed-advisory episodes stepped as numpy arrays.

A :class:`gymnasium.vector.VectorEnv` over one :class:`~koopenv.envs.fleet.Fleet`: one
array step advances all N drivers by a decision period. Conventions of Gymnasium 1.x:

* ``reset(seed=s)`` seeds env ``i`` with ``s + i`` (a list of seeds is taken as is), so env
  ``i`` is step for step the single :class:`~koopenv.envs.speed_advisory.SpeedAdvisoryEnv`
  reset with seed ``s + i``;
* autoreset ``NEXT_STEP``: the step that ends an episode returns its last observation; the
  next ``step`` resets that env (its action is ignored) and returns the first observation
  with reward 0 and ``terminated = truncated = False``;
* ``infos`` are dicts of arrays, each key ``k`` with a boolean mask ``_k`` (nested for
  ``rewards`` and ``violations``).

Reached by ``gym.make_vec("koopenv/SpeedAdvisory-v0", num_envs=N,
vectorization_mode="vector_entry_point", **config)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from koopenv.envs import bookkeeping, traffic
from koopenv.envs.actions import ActionBox, check_actions
from koopenv.envs.config import EnvConfig
from koopenv.envs.fleet import Fleet
from koopenv.envs.render import HistoryRow, record_history

INFO_KEYS = ("fuel_g", "battery_kwh", "eqf_g", "elapsed_s", "position_m", "speed_mps", "soc",
             "advisory_mps", "compliance_mps", "cost", "runaway",
             "driver_fault")
"""Scalar info entries, as arrays in the vector env's ``infos``."""


def _read_only(a: np.ndarray) -> np.ndarray:
    """``a``, made read-only (an info mask handed to several keys)."""
    a.flags.writeable = False
    return a


class SpeedAdvisoryVectorEnv(VectorEnv):
    """N speed-advisory episodes as arrays (see the module docstring).

    :param num_envs: number of episodes N
    :param render_mode: ``"rgb_array"`` renders env 0
    :param config: base :class:`EnvConfig`; keyword arguments override its fields
    :param max_episode_steps: an extra time limit in steps, if one is wanted (the
        registration sets none: the env's own is ``max_time_s``); the episode truncates at
        the earlier of the two
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None,
                 config: EnvConfig | None = None, max_episode_steps: int | None = None,
                 **kwargs: Any) -> None:
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.config = EnvConfig.from_kwargs(config, **kwargs)
        if max_episode_steps is not None:  # a caller's time limit, as TimeLimit would
            limit = max_episode_steps * self.config.decision_period_s
            self.config = dataclasses.replace(self.config,
                                              max_time_s=min(self.config.max_time_s, limit))
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.fleet = Fleet(self.config, num_envs)
        self.single_action_space = ActionBox((1,))
        self.single_observation_space = spaces.Box(self.fleet.obs_low, self.fleet.obs_high,
                                                   dtype=np.float32)
        self.action_space = ActionBox((num_envs, 1))
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.obs_names = self.fleet.obs_names
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._full = _read_only(np.ones(num_envs, dtype=bool))
        self._started = False
        self._renderer = None
        self._history: list[HistoryRow] = []

    def _seed_env(self, i: int, seed: int | None) -> None:
        rng, _ = seeding.np_random(seed)
        self.fleet.reset(i, rng)

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict | None = None):
        """Reset all envs (or those in ``options["reset_mask"]``).

        :param seed: int (env ``i`` gets ``seed + i``), list of seeds, or None
        :param options: may hold ``reset_mask`` (N,) bool
        """
        n = self.num_envs
        if seed is None and not self._started:
            seed = self.config.seed
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"reset: {len(seeds)} seeds for {n} envs")
        mask = np.ones(n, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
        for i in np.flatnonzero(mask):
            if seeds[i] is None and self._started and self.fleet.rngs[i] is not None:
                self.fleet.reset(i, self.fleet.rngs[i])
            else:
                self._seed_env(i, seeds[i])
        self._started = True
        self._autoreset[mask] = False
        self._history = []
        return self.fleet.observe(), self._infos(None, mask)

    def step(self, actions):
        """Step every env; envs that ended last step are reset instead (next-step autoreset)."""
        if not self._started:
            raise RuntimeError("SpeedAdvisoryVectorEnv.step: call reset() first")
        a = check_actions(actions, self.num_envs)
        to_reset = self._autoreset.copy()
        for i in np.flatnonzero(to_reset):
            self.fleet.reset(i, self.fleet.rngs[i])
        stepped = ~to_reset
        res = self.fleet.step(a, stepped, observe=True)
        self._autoreset = res.terminated | res.truncated
        obs = res.obs
        if self.render_mode is not None:  # the HUD's trace; nothing else reads it
            record_history(self._history, self.fleet, 0, res.reward[0])
        return (obs, res.reward.copy(), res.terminated.copy(), res.truncated.copy(),
                self._infos(res.term_rows, self._full))

    def _infos(self, term_rows, mask) -> dict:
        """The infos of a step (``term_rows`` the reward's terms, (n_terms, N)) or of a reset
        (None: terms 0) for the envs in ``mask``.

        Every ``_k`` mask is one read-only array: a copy per key was a tenth of the Python
        time of a step at N = 1024."""
        f = self.fleet
        mask = self._full if mask.all() else _read_only(mask.copy())
        info: dict[str, Any] = {
            "fuel_g": f.fuel_g.copy(), "battery_kwh": f.batt_j / 3.6e6, "eqf_g": f.eqf_g.copy(),
            "elapsed_s": f.t.copy(), "position_m": f.s.copy(), "speed_mps": f.v.copy(),
            "soc": f.soc.copy(), "advisory_mps": f.v_adv.copy(),
            "compliance_mps": f.compliance.copy(), "cost": f.cost.copy(),
            "runaway": f.runaway.copy(), "driver_fault": f.driver_fault.copy(),
        }
        if term_rows is None:
            term_rows = np.zeros((len(bookkeeping.TERM_NAMES), self.num_envs))
        elif mask is not self._full:
            term_rows = np.where(mask, term_rows, 0.0)
        rewards = dict(zip(bookkeeping.TERM_NAMES, term_rows, strict=True))
        full = self._full
        info["rewards"] = {**rewards, **{f"_{k}": full for k in rewards}}
        viol = {"red_light": f.n_red.copy(), "stop_sign": f.n_stop.copy(),
                "speeding_excess_m": f.speeding_s.copy(),
                "collisions": f.lead[:, traffic.L_COLLISIONS].astype(int)}
        info["violations"] = {**viol, **{f"_{k}": full for k in viol}}
        for key in list(info):
            info[f"_{key}"] = mask
        return info

    def render(self):
        """The head-up display of env 0 (``rgb_array``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode")
            return None
        from koopenv.envs.render import HudRenderer

        if self._renderer is None:
            self._renderer = HudRenderer(self.fleet.route, "rgb_array",
                                         traffic=self.fleet.traffic)
        return self._renderer.draw(self.fleet, 0, self._history)

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
