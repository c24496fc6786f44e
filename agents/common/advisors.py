"""Advisors by name, as the evaluation script and the tests build them.

==============  ===================================================================
``dp``          :class:`agents.baselines.DPAdvisor` (the paper's system)
``speed_limit`` :class:`agents.baselines.SpeedLimitAdvisor`
``mpc``         :class:`agents.mpc.MPCAdvisor` with the env's online Koopman-RLS model
``mpc_offline`` the same with the offline population model (no RLS)
``ppo``         the personalised PPO policy of the seated study driver if one is shipped
                (``agents/policies/ppo_driver<id>.zip``), else the population policy
``ppo_pop``     the population PPO policy (``agents/policies/ppo_population.zip``)
==============  ===================================================================
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agents.common import driver_id

ADVISOR_NAMES = ("dp", "speed_limit", "mpc", "mpc_offline", "ppo", "ppo_pop")
"""Names :func:`make_advisor` knows."""


def personalised_policy_path(spec: str, policy_dir: Path | None = None) -> Path | None:
    """The shipped personalised policy of the seat's study driver, if there is one."""
    from agents.training import POLICY_DIR

    i = driver_id(spec)
    if i is None:
        return None
    path = (policy_dir or POLICY_DIR) / f"ppo_driver{i}.zip"
    return path if path.exists() else None


def make_advisor(name: str, spec: str, *, policy: str | Path | None = None,
                 population_policy: str | Path | None = None) -> Any:
    """Build advisor ``name`` for the seat ``spec`` (see the module docstring).

    :param name: one of :data:`ADVISOR_NAMES`
    :param spec: seat specification (``"koopman:18"``, ``"human:18"``, ...)
    :param policy: override the ``ppo`` policy file
    :param population_policy: override the population policy file
    :raises ValueError: for an unknown name
    """
    from agents.baselines import DPAdvisor, SpeedLimitAdvisor
    from agents.mpc import MPCAdvisor
    from agents.training import SHIPPED_POLICIES, PolicyAdvisor

    pop = Path(population_policy) if population_policy else SHIPPED_POLICIES["population"]
    if name == "dp":
        return DPAdvisor()
    if name == "speed_limit":
        return SpeedLimitAdvisor()
    if name == "mpc":
        return MPCAdvisor()
    if name == "mpc_offline":
        adv = MPCAdvisor()
        adv.online_model = False
        return adv
    if name == "ppo":
        path = Path(policy) if policy else (personalised_policy_path(spec) or pop)
        return PolicyAdvisor(path, name="ppo")
    if name == "ppo_pop":
        return PolicyAdvisor(pop, name="ppo_pop")
    raise ValueError(f"unknown advisor {name!r}; valid: {', '.join(ADVISOR_NAMES)}")
