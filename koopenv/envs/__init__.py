"""koopenv.envs: the speed-advisory Gymnasium environments.

- :class:`~koopenv.envs.speed_advisory.SpeedAdvisoryEnv` (``koopenv/SpeedAdvisory-v0``) and
  its configuration :class:`~koopenv.envs.config.EnvConfig`;
- :class:`~koopenv.envs.vector.SpeedAdvisoryVectorEnv`, the numpy-batched vector env, and
  :class:`~koopenv.envs.sb3.SB3SpeedAdvisoryVecEnv` for Stable-Baselines3;
- :mod:`~koopenv.envs.seats`: the driver's seat (batched driver interface, stop guard);
- :mod:`~koopenv.envs.models`: cached profiles and driver models; :mod:`~koopenv.envs.render`.
"""

from koopenv.envs.config import EnvConfig
from koopenv.envs.registration import ENV_ID, register_envs
from koopenv.envs.speed_advisory import SpeedAdvisoryEnv
from koopenv.envs.vector import SpeedAdvisoryVectorEnv

__all__ = ["ENV_ID", "EnvConfig", "SpeedAdvisoryEnv", "SpeedAdvisoryVectorEnv", "register_envs"]
