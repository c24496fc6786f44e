"""A signal shield: a learned advisor may slow a car only on its way to a red light.

What the population policy costs the people it hurts is time, lost two ways. Slowed on the
way to a green the DP advice would have carried them through, they arrive after it has
turned (the surrogates place a person within some tens of metres, not within the few
seconds a green's end is decided by); and slowed on open road, they lose more time than the
fuel they save is worth: the surrogates save about twice the people's fuel by slowing
(``docs/personalisation.md``, *People it was never fitted to*). Both are errors of the
surrogates the policy was trained on, and no retrain on them removed either. Slowing pays
off whatever the driver where the car would stand at a red anyway: reaching the line as the
light turns green instead saves the stop and the start (the idea of green light optimal
speed advisory, GLOSA: Katsaros, Kernchen, Dianati and Rieck, "Performance study of a Green
Light Optimized Speed Advisory (GLOSA) application using an integrated cooperative ITS
simulation platform", IWCMC 2011).

The shield (in the spirit of Alshiekh, Bloem, Ehlers, Koenighofer, Niekum and Topcu,
"Safe Reinforcement Learning via Shielding", AAAI 2018: a rule between the learned policy
and the system that overrides only actions that break a specification) therefore lets a
slowing offset ``a < 0`` through only where

    a light is ahead, nearer than the observation's distance scale,
    tau_0 = (tau + d / v_0) mod C >= g + margin     (the DP advice meets it red), and
    d / v_a <= d / v_0 + (C - tau_0) + g - margin   (the slower advice still makes the
                                                     green after that red)

and shows the DP advice (offset 0) everywhere else. ``d`` is the distance to the light,
``v_0 = max(v_dp, v)`` the faster of the DP advice at the car (the observation's ``dp_0m``)
and the car's own speed (people who drive faster than the advice make greens the DP speed
would not; where in doubt the rule protects the green), ``v_a = v_0 + a * offset_range``,
and ``tau`` the light's time into its cycle of length ``C`` with green ``g``, read back from
the phase and time to change the observation shows (:func:`koopenv.route.signals.
time_into_cycle`). The cycle's lengths are the route's signal plan, as a speed advisory
gets them from the signals' SPaT messages: the shield takes them from the env at ``bind``
(the default route's until then). It never speeds anyone up and never touches a faster
offset.

A first form of the rule let everything through but a slowing that would miss a green the
DP advice makes; on the study's people it left three raised by more than two paired standard
errors, all three from time lost on open road or at a later light; the second lowers every
study person's J (``docs/personalisation.md``, *What the harm is made of, and the signal
shield* and *Slowing only towards a red*).

The margin is chosen on the training surrogates, like everything else a shipped policy is
chosen by (:func:`agents.selection.choose_shield_margin`, run by ``scripts/select_policy.py``
for a population), and saved in the policy's zip (:data:`SHIELD_ATTR`; 0 means no shield);
:class:`agents.training.PolicyAdvisor` applies it wherever the zip is loaded. A personalised
policy is not shielded by default (:func:`agents.selection.select_run_policy` says why).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopenv.envs.bookkeeping import D_SCALE_M, OBS_NAMES, T_SCALE_S, V_SCALE_MPS
from koopenv.envs.config import EnvConfig
from koopenv.envs.models import resolve_route
from koopenv.route.signals import GREEN, RED, YELLOW, time_into_cycle

SHIELD_ATTR = "signal_shield_margin_s"
"""Attribute of a trained SB3 model holding its shield margin [s] (absent or 0: unshielded);
saved in the zip and restored at load, as the hold is."""
SHIELD_MARGINS_S = (0.0, 3.0, 6.0, 9.0, 12.0)
"""Margins [s] the selection tries by default (0: the policy unshielded)."""
MIN_SPEED_MPS = 0.5
"""Speed below which arrival times are taken at this speed [m/s] (a car at a standstill
reaches nothing, and the rule must not divide by zero)."""
LIGHT_MATCH_M = 1.0
"""Largest difference between the position the observation puts the light ahead at and a
light of the plan for the two to be one light [m] (float32 observations place it within
millimetres)."""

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


class SignalPlan:
    """The fixed-time signals of a route, as the shield reads them ahead.

    :param route: a :class:`koopenv.route.Route`, a route file, or None (the default route)
    """

    def __init__(self, route: Any = None) -> None:
        route = resolve_route(route)
        lights = route.traffic_lights
        self.length_m = float(route.length_m)
        """The route's length [m] (the observation's position is a share of it)."""
        self.position_m = np.array([x.position_m for x in lights], dtype=float)
        """Stop line of each light [m], increasing."""
        self.cycle_s = np.array([x.cycle_s for x in lights], dtype=float)
        """Cycle length of each light [s]; ``green_s``, ``yellow_s`` likewise."""
        self.green_s = np.array([x.green_s for x in lights], dtype=float)
        self.yellow_s = np.array([x.yellow_s for x in lights], dtype=float)

    def light_at(self, position_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(index of the light at each position, whether there is one within
        :data:`LIGHT_MATCH_M`)."""
        position_m = np.asarray(position_m, dtype=float)
        if not len(self.position_m):
            return np.zeros(position_m.shape, dtype=int), np.zeros(position_m.shape, bool)
        right = np.clip(np.searchsorted(self.position_m, position_m), 0,
                        len(self.position_m) - 1)
        left = np.maximum(right - 1, 0)
        nearer = np.where(np.abs(self.position_m[left] - position_m)
                          < np.abs(self.position_m[right] - position_m), left, right)
        return nearer, np.abs(self.position_m[nearer] - position_m) <= LIGHT_MATCH_M


def light_ahead(obs: np.ndarray, plan: SignalPlan) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray]:
    """(distance to the light ahead [m], its index in ``plan``, whether ``plan`` has a light
    there) of each row of ``obs`` ``(n, n_obs)``."""
    d = obs[:, _COL["light_distance"]] * D_SCALE_M
    light, known = plan.light_at(obs[:, _COL["position"]] * plan.length_m + d)
    return d, light, known


def slowing_refused(obs: np.ndarray, action: np.ndarray, margin_s: float,
                    offset_range_mps: float, plan: SignalPlan) -> np.ndarray:
    """Rows whose slowing offset the shield replaces by the DP advice (module docstring).

    :param obs: observations ``(n, n_obs)``, the env's normalised columns first
        (:data:`koopenv.envs.bookkeeping.OBS_NAMES`)
    :param action: offsets ``(n, 1)`` in [-1, 1]
    :param margin_s: margin [s], >= 0
    :param offset_range_mps: the env's offset range [m/s]
    :param plan: the route's signals
    :return: boolean ``(n,)``
    """
    obs = np.atleast_2d(np.asarray(obs, dtype=float))
    return _refused(obs, action, margin_s, offset_range_mps, plan, *light_ahead(obs, plan))


def _refused(obs: np.ndarray, action: np.ndarray, margin_s: float, offset_range_mps: float,
             plan: SignalPlan, d: np.ndarray, light: np.ndarray, known: np.ndarray
             ) -> np.ndarray:
    """:func:`slowing_refused` of 2-D ``obs`` whose :func:`light_ahead` is ``d, light,
    known``."""
    a = np.asarray(action, dtype=float).reshape(len(obs), -1)[:, 0]
    near = known & (d < D_SCALE_M)
    if not near.any():
        return a < 0
    phase = np.where(obs[:, _COL["light_green"]] > 0.5, GREEN,
                     np.where(obs[:, _COL["light_yellow"]] > 0.5, YELLOW, RED))
    cycle, green = plan.cycle_s[light], plan.green_s[light]
    tau = time_into_cycle(phase, obs[:, _COL["light_time_to_change"]] * T_SCALE_S, cycle,
                          green, plan.yellow_s[light])
    v_0 = np.maximum(np.maximum(obs[:, _COL["dp_0m"]], obs[:, _COL["speed"]]) * V_SCALE_MPS,
                     MIN_SPEED_MPS)
    v_a = np.maximum(v_0 + a * offset_range_mps, MIN_SPEED_MPS)
    t_0 = d / v_0
    tau_0 = np.mod(tau + t_0, cycle)
    red_for_dp = tau_0 >= green + margin_s
    makes_next_green = d / v_a <= t_0 + (cycle - tau_0) + green - margin_s
    return (a < 0) & ~(near & red_for_dp & makes_next_green)


class SignalShield:
    """An advisor whose slowing offsets are shown only on the way to a red light (module
    docstring); elsewhere the DP advice is shown.

    :param advisor: an advisor in the ``offset`` action mode (SB3's ``predict``; ``bind``
        passed through)
    :param margin_s: margin [s], > 0 (0 is no shield: use the advisor itself)
    :param offset_range_mps: the env's offset range [m/s] (the default env's if None)
    :param route: the route whose signal plan is read (the default route if None; ``bind``
        takes the env's)
    :raises ValueError: on a margin that is not a finite number > 0, or an advisor in
        another mode
    """

    def __init__(self, advisor: Any, margin_s: float,
                 offset_range_mps: float | None = None, route: Any = None) -> None:
        margin_s = check_margin(margin_s, "SignalShield: margin_s")
        if margin_s == 0:
            raise ValueError("SignalShield: margin_s must be > 0 (a margin of 0 is no shield: "
                             "use the advisor itself)")
        mode = getattr(advisor, "action_mode", "offset")
        if mode != "offset":
            raise ValueError(f"SignalShield: shields offsets from the DP advice; the advisor's "
                             f"action mode is {mode!r}")
        self.advisor = advisor
        self.margin_s = margin_s
        self.offset_range_mps = float(EnvConfig().offset_range_mps if offset_range_mps is None
                                      else offset_range_mps)
        self.plan = SignalPlan(route)
        """The signals read ahead (:class:`SignalPlan`)."""
        self.action_mode = "offset"
        self.overridden = 0
        """Actions replaced by the DP advice since construction [-]."""
        self._warned = False

    def bind(self, env: Any) -> None:
        """Start a new evaluation (binds the inner advisor if it binds); a SpeedAdvisory env
        sets the offset range and the signal plan to its own."""
        fleet = getattr(getattr(env, "unwrapped", env), "fleet", None)
        if fleet is not None:
            self.offset_range_mps = float(fleet.cfg.offset_range_mps)
            self.plan = SignalPlan(fleet.route)
        if hasattr(self.advisor, "bind"):
            self.advisor.bind(env)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """The inner advisor's ``predict``, with the refused rows' offsets set to 0."""
        action, state = self.advisor.predict(observation, state, episode_start, deterministic)
        obs = np.atleast_2d(np.asarray(observation, dtype=float))
        d, light, known = light_ahead(obs, self.plan)
        risk = _refused(obs, action, self.margin_s, self.offset_range_mps, self.plan, d, light,
                        known)
        if not self._warned:
            self._warn_if_unplanned(obs, d, known)
        if not risk.any():
            return action, state
        action = np.array(action, copy=True)
        action.reshape(len(risk), -1)[risk] = 0.0
        self.overridden += int(risk.sum())
        return action, state

    def _warn_if_unplanned(self, obs: np.ndarray, d: np.ndarray, known: np.ndarray) -> None:
        """Warn once where the observation shows a light within reach that the plan lacks:
        the env runs another route than the one bound (or the default one)."""
        lost = (d < D_SCALE_M) & ~known
        if lost.any():
            import warnings

            i = int(np.flatnonzero(lost)[0])
            at = obs[i, _COL["position"]] * self.plan.length_m + d[i]
            warnings.warn(f"SignalShield: the observation shows a light at {at:.0f} m, which "
                          f"the signal plan read (a route of {self.plan.length_m:.0f} m) does "
                          f"not have; bind the advisor to the env it advises "
                          f"(advisor.bind(env)) so that it reads that route's signals. Until "
                          f"then no slowing is shown there.", RuntimeWarning, stacklevel=3)
            self._warned = True
