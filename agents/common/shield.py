"""A signal shield: a learned advisor may not trade the green ahead for a red.

What the population policy costs the people it hurts is time standing at red lights. Over
the study's 18 people (``scripts/transfer.py``'s seeds 3000-3009) its trips are 0-50 s
longer than under the DP advice for everyone, and for the people it helps the waits at red
lights *shrink* (by 6-25 s): it slows them to reach the lights on green. For the six people
it hurts most (drivers 2, 4, 8, 9, 14, 16: +13 to +27 in J), the waits *grow* by 14-30 s:
slowed on the way to a green the DP advice would have carried them through, they arrive
after it has turned. The surrogates place a person within some tens of metres, and the
policy, trained on them, times its slowing for the surrogate's arrival, not the person's.

The shield (in the spirit of Alshiekh, Bloem, Ehlers, Koenighofer, Niekum and Topcu,
"Safe Reinforcement Learning via Shielding", AAAI 2018: a rule between the learned policy
and the system that overrides only actions that break a specification) overrides a slowing
offset with the DP advice where the green ahead is within reach of the DP advice and the
slower advice would miss it, both judged with a margin:

    light ahead green and nearer than the observation's distance scale, offset a < 0,
    d / v_0 <= t_change + margin   (the DP advice may still make the green), and
    d / v_a >  t_change - margin   (the slower advice may not)

with ``d`` the distance to the light, ``t_change`` the time left of its green,
``v_0 = max(v_dp, v)`` the faster of the DP advice at the car (the observation's ``dp_0m``)
and the car's own speed, and ``v_a = v_0 + a * offset_range``. The car's speed counts because
people who drive faster than the advice make greens the DP speed would not (study person 4,
seed 3004: 17 m/s at an advice of 15.6 m/s, through the light at 1,597 m with a second of
green left); where in doubt the rule protects the green. It reads nothing but the
observation, so it works for any seat and in any vector env, and it never speeds anyone up:
where it acts it shows the DP advice.

The margin is chosen on the training surrogates, like everything else a shipped policy is
chosen by (:func:`agents.selection.choose_shield_margin`, run by ``scripts/select_policy.py``
for a population), and saved in the policy's zip (:data:`SHIELD_ATTR`);
:class:`agents.training.PolicyAdvisor` applies it wherever the zip is loaded. For the shipped
population policy its training surrogates chose 6 s (``docs/personalisation.md``, *The
signal shield*). A personalised policy is not shielded by default
(:func:`agents.selection.select_run_policy` says why).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopenv.envs.bookkeeping import D_SCALE_M, OBS_NAMES, T_SCALE_S, V_SCALE_MPS
from koopenv.envs.config import EnvConfig

SHIELD_ATTR = "signal_shield_margin_s"
"""Attribute of a trained SB3 model holding its shield margin [s] (absent or 0: unshielded);
saved in the zip and restored at load, as the hold is."""
SHIELD_MARGINS_S = (0.0, 3.0, 6.0, 9.0, 12.0)
"""Margins [s] the selection tries by default (0 with a policy that never slows near a green
is the unshielded policy)."""
MIN_SPEED_MPS = 0.5
"""Speed below which arrival times are taken at this speed [m/s] (a car at a standstill
reaches nothing, and the rule must not divide by zero)."""

_COL = {name: i for i, name in enumerate(OBS_NAMES)}


def check_margin(margin_s: Any, where: str) -> float:
    """A shield margin as a float [s].

    :param margin_s: the margin
    :param where: what to name in the error
    :raises ValueError: on a negative or non-finite margin
    """
    value = float(margin_s)
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"{where} must be a finite number >= 0, got {margin_s!r}")
    return value


def green_at_risk(obs: np.ndarray, action: np.ndarray, margin_s: float,
                  offset_range_mps: float) -> np.ndarray:
    """Rows whose slowing offset would miss a green the DP advice may make (module docstring).

    :param obs: observations ``(n, n_obs)``, the env's normalised columns first
        (:data:`koopenv.envs.bookkeeping.OBS_NAMES`)
    :param action: offsets ``(n, 1)`` in [-1, 1]
    :param margin_s: margin [s], >= 0
    :param offset_range_mps: the env's offset range [m/s]
    :return: boolean ``(n,)``
    """
    obs = np.atleast_2d(np.asarray(obs, dtype=float))
    a = np.asarray(action, dtype=float).reshape(len(obs), -1)[:, 0]
    d = obs[:, _COL["light_distance"]] * D_SCALE_M
    t_change = obs[:, _COL["light_time_to_change"]] * T_SCALE_S
    v_0 = np.maximum(np.maximum(obs[:, _COL["dp_0m"]], obs[:, _COL["speed"]]) * V_SCALE_MPS,
                     MIN_SPEED_MPS)
    v_a = np.maximum(v_0 + a * offset_range_mps, MIN_SPEED_MPS)
    ahead = (obs[:, _COL["light_green"]] > 0.5) & (d < D_SCALE_M)
    return (ahead & (a < 0) & (d / v_0 <= t_change + margin_s)
            & (d / v_a > t_change - margin_s))


class SignalShield:
    """An advisor whose slowing offsets are overridden where they would miss a green.

    :param advisor: an advisor in the ``offset`` action mode (SB3's ``predict``; ``bind``
        passed through)
    :param margin_s: margin [s], >= 0 (module docstring)
    :param offset_range_mps: the env's offset range [m/s] (the default env's if None)
    :raises ValueError: on a negative or non-finite margin, or an advisor in another mode
    """

    def __init__(self, advisor: Any, margin_s: float,
                 offset_range_mps: float | None = None) -> None:
        margin_s = check_margin(margin_s, "SignalShield: margin_s")
        mode = getattr(advisor, "action_mode", "offset")
        if mode != "offset":
            raise ValueError(f"SignalShield: shields offsets from the DP advice; the advisor's "
                             f"action mode is {mode!r}")
        self.advisor = advisor
        self.margin_s = margin_s
        self.offset_range_mps = float(EnvConfig().offset_range_mps if offset_range_mps is None
                                      else offset_range_mps)
        self.action_mode = "offset"
        self.overridden = 0
        """Actions replaced by the DP advice since construction [-]."""

    def bind(self, env: Any) -> None:
        """Start a new evaluation (binds the inner advisor if it binds); a SpeedAdvisory env
        sets the offset range to its own."""
        fleet = getattr(getattr(env, "unwrapped", env), "fleet", None)
        if fleet is not None:
            self.offset_range_mps = float(fleet.cfg.offset_range_mps)
        if hasattr(self.advisor, "bind"):
            self.advisor.bind(env)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """The inner advisor's ``predict``, with the shielded rows' offsets set to 0."""
        action, state = self.advisor.predict(observation, state, episode_start, deterministic)
        risk = green_at_risk(observation, action, self.margin_s, self.offset_range_mps)
        if not risk.any():
            return action, state
        action = np.array(action, copy=True)
        action.reshape(len(risk), -1)[risk] = 0.0
        self.overridden += int(risk.sum())
        return action, state
