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

    :param action: the action in [-1, 1]
    :param action_mode: the env ``action_mode`` the action is meant for
    """

    name = "constant"

    def __init__(self, action: float, action_mode: str) -> None:
        if not -1.0 <= action <= 1.0:
            raise ValueError(f"action must be in [-1, 1], got {action!r}")
        self.action = float(action)
        self.action_mode = action_mode

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3-style prediction: ``(action, state)``; batched if ``observation`` is 2-D.

        :param observation: ``(obs_dim,)`` or ``(n, obs_dim)``
        :param state: recurrent state (unused, returned as is)
        :param episode_start: episode-start flags (unused)
        :param deterministic: unused (the advisor is deterministic)
        """
        obs = np.asarray(observation)
        shape = (obs.shape[0], 1) if obs.ndim == 2 else (1,)
        return np.full(shape, self.action, dtype=np.float32), state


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
