"""Registration of ``koopenv/SpeedAdvisory-v0`` with Gymnasium.

Gymnasium 1.x reads no package entry points, so ``import koopenv`` calls
:func:`register_envs`; ``gym.make("koopenv:koopenv/SpeedAdvisory-v0")`` imports ``koopenv``
first and therefore works in a fresh process (e.g. SB3 ``SubprocVecEnv`` workers started by
spawn or forkserver).
"""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "koopenv/SpeedAdvisory-v0"
"""The environment id."""


def register_envs() -> None:
    """Register the env ids (idempotent: a second call changes nothing)."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="koopenv.envs.speed_advisory:SpeedAdvisoryEnv",
        vector_entry_point="koopenv.envs.vector:SpeedAdvisoryVectorEnv",
    )  # no max_episode_steps: the env owns its time limit, max_time_s, whatever the period
