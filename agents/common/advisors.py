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

from agents.common.hold import HeldAdvisor
from koopenv.envs.seat_specs import parse_seat

__all__ = ["ADVISOR_META", "ADVISOR_NAMES", "HeldAdvisor", "load_advisor", "make_advisor",
           "personalised_policy_path", "policy_advisor", "policy_label"]

ADVISOR_META = "advisor.json"
"""Name of the description written beside a personalised advisor (``scripts/personalise.py``):
its ``action_mode``, the model it was trained against, the settings."""

ADVISOR_NAMES = ("dp", "speed_limit", "mpc", "mpc_offline", "ppo", "ppo_pop")
"""Names :func:`make_advisor` knows."""


def personalised_policy_path(spec: str, policy_dir: Path | None = None) -> Path | None:
    """The shipped personalised policy of the seat's study driver, if there is one."""
    from agents.training import POLICY_DIR

    i = parse_seat(spec, allow_bare_id=True).driver_id
    if i is None:
        return None
    path = (policy_dir or POLICY_DIR) / f"ppo_driver{i}.zip"
    return path if path.exists() else None


def make_advisor(name: str, spec: str, *, policy: str | Path | None = None,
                 population_policy: str | Path | None = None) -> Any:
    """Build advisor ``name`` for the seat ``spec`` (see the module docstring).

    A ``name`` outside :data:`ADVISOR_NAMES` with a ``policy`` is that learned policy under
    the label ``name`` (:func:`policy_advisor`): how ``scripts/evaluate.py --policy`` runs
    a policy of one's own.

    :param name: one of :data:`ADVISOR_NAMES`, or a label for ``policy``
    :param spec: seat specification (``"koopman:18"``, ``"human:18"``, ...)
    :param policy: override the ``ppo`` policy file; with a ``name`` outside
        :data:`ADVISOR_NAMES`, the policy (zip or folder) to run under that label
    :param population_policy: override the population policy file
    :raises ValueError: for an unknown name without a policy, or a damaged policy file
    :raises FileNotFoundError: for a policy that does not exist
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
        return _with_algo(PolicyAdvisor(path, name="ppo"))
    if name == "ppo_pop":
        return _with_algo(PolicyAdvisor(pop, name="ppo_pop"))
    if policy is not None:
        return policy_advisor(policy, name)
    raise ValueError(f"unknown advisor {name!r}; valid: {', '.join(ADVISOR_NAMES)} (or any "
                     "label with a policy file)")


def policy_label(path: str | Path) -> str:
    """The default label of a policy: the zip's file stem, or the folder's name."""
    path = Path(path)
    return path.name if path.is_dir() else path.stem


def policy_advisor(path: str | Path, name: str | None = None) -> Any:
    """A learned policy (an SB3 zip, PPO or SAC, or ``scripts/personalise.py``'s folder:
    :func:`load_advisor`) labelled ``name`` (default :func:`policy_label`), with ``algo`` the
    SB3 class it loaded as (``"PPO"``, ``"SAC"``)."""
    advisor = load_advisor(path)
    advisor.name = name or policy_label(path)
    return _with_algo(advisor)


def _with_algo(advisor: Any) -> Any:
    """``advisor`` with ``algo``: the class name of its loaded SB3 model."""
    advisor.algo = type(advisor.model).__name__
    return advisor


def load_advisor(path: str | Path) -> Any:
    """A trained advisor from ``scripts/personalise.py``'s folder or any SB3 zip.

    The returned object has SB3's ``predict`` (deterministic by default, and held for the
    ``hold_periods`` decision periods it was trained with) and the ``action_mode`` it was
    trained in, ready for
    ``gym.make("koopenv/SpeedAdvisory-v0", driver=..., action_mode=advisor.action_mode)``.

    :param path: a folder holding ``advisor.zip`` (and :data:`ADVISOR_META`), or an SB3 zip
        (its action mode read from a ``.json`` of the same name beside it, else ``"offset"``)
    :raises FileNotFoundError: nothing loadable at ``path``
    :raises ValueError: naming the file: a truncated or damaged zip
        (:func:`agents.training.checkpoint_problem`), a description that is not JSON or
        names an unknown action mode, or an absolute action mode for a shielded policy
    """
    import json

    from agents.training import PolicyAdvisor, checkpoint_problem

    path = Path(path)
    if path.is_dir():
        zip_path, meta_path = path / "advisor.zip", path / ADVISOR_META
    else:
        zip_path, meta_path = path, path.with_suffix(".json")
    if not zip_path.is_file():
        raise FileNotFoundError(f"load_advisor: no advisor at {path} (expected a folder with "
                                "advisor.zip, as scripts/personalise.py writes, or an SB3 zip)")
    problem = checkpoint_problem(zip_path)
    if problem is not None:
        raise ValueError(f"load_advisor: {zip_path}: {problem}")
    try:
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    except (ValueError, UnicodeDecodeError) as err:
        raise ValueError(f"load_advisor: {meta_path}: not a readable advisor description "
                         f"({err})") from err
    if not isinstance(meta, dict):
        raise ValueError(f"load_advisor: {meta_path}: expected a JSON object, got "
                         f"{type(meta).__name__}")
    mode = meta.get("action_mode", "offset")
    if mode not in ("offset", "absolute"):
        raise ValueError(f"{meta_path}: action_mode {mode!r} is not 'offset' or 'absolute'")
    advisor = PolicyAdvisor(zip_path, name=meta.get("name", zip_path.stem))
    if mode != "offset" and advisor.shield_margin_s:
        raise ValueError(f"load_advisor: {meta_path} says action_mode {mode!r}, but "
                         f"{zip_path} carries a signal shield ({advisor.shield_margin_s:g} s), "
                         "which shields offsets from the DP advice (agents.common.shield)")
    advisor.action_mode = mode
    advisor.meta = meta
    return advisor
