"""Baseline advisors with Stable-Baselines3's ``predict`` signature.

* :class:`DPAdvisor` -- the paper's system: the eco-driving DP profile shown unchanged. In the
  env's ``offset`` action mode the advisory is ``clip(v_dp(s_look) + a * offset_range, 0, cap)``,
  so the action ``a = 0`` *is* the DP profile at the look-ahead position.
* :class:`SpeedLimitAdvisor` -- the posted limit (lowered in turn zones, the env's speed cap).
  In the ``absolute`` action mode ``v_adv = (a + 1) / 2 * cap(s)``, so ``a = 1`` shows the cap,
  which never exceeds the posted limit.

Both ignore the observation; each declares the ``action_mode`` its env must be built with
(:func:`agents.common.make_env` reads it).
"""

from __future__ import annotations

from typing import Any

import numpy as np


class ConstantActionAdvisor:
    """An advisor that always takes one action (the shared machinery of the baselines).

    :param action: the action in [-1, 1], or one action per env of a vector env
    :param action_mode: the env ``action_mode`` the action is meant for
    """

    name = "constant"

    def __init__(self, action: float | Any, action_mode: str) -> None:
        values = np.asarray(action, dtype=float)
        if values.ndim > 1 or not np.all((values >= -1.0) & (values <= 1.0)):
            raise ValueError(f"action must be in [-1, 1] (one, or one per env), got {action!r}")
        self.action = float(values) if values.ndim == 0 else values
        self.action_mode = action_mode

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3-style prediction: ``(action, state)``; batched if ``observation`` is 2-D.

        :param observation: ``(obs_dim,)`` or ``(n, obs_dim)``
        :param state: recurrent state (unused, returned as is)
        :param episode_start: episode-start flags (unused)
        :param deterministic: unused (the advisor is deterministic)
        :raises ValueError: per-env actions for another number of envs
        """
        obs = np.asarray(observation)
        shape = (obs.shape[0], 1) if obs.ndim == 2 else (1,)
        if np.ndim(self.action) and np.size(self.action) != shape[0]:
            raise ValueError(f"{np.size(self.action)} per-env actions for {shape[0]} envs")
        return np.broadcast_to(np.asarray(self.action, dtype=np.float32).reshape(-1, 1)
                               if np.ndim(self.action) else np.float32(self.action),
                               shape).copy(), state


class DPAdvisor(ConstantActionAdvisor):
    """Show the eco-driving DP profile unchanged (offset mode, action 0)."""

    name = "dp"

    def __init__(self) -> None:
        super().__init__(0.0, "offset")


class SpeedLimitAdvisor(ConstantActionAdvisor):
    """Show the posted speed limit, lowered in turn zones (absolute mode, action 1)."""

    name = "speed_limit"

    def __init__(self) -> None:
        super().__init__(1.0, "absolute")
