"""The speed-advisory environment ``koopenv/SpeedAdvisory-v0``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from koopenv.envs.actions import ActionBox, check_actions
from koopenv.envs.config import EnvConfig
from koopenv.envs.fleet import Fleet
from koopenv.envs.render import HistoryRow, record_history


class SpeedAdvisoryEnv(gym.Env):
    r"""
    ## Description

    A 2017 Chrysler Pacifica Hybrid (a plug-in hybrid minivan, :mod:`koopenv.vehicle`) drives
    the synthetic 7.4 km Columbus-like urban commute (:meth:`koopenv.route.Route.default`:
    25/35/45 mph limits, stop signs, fixed-time signals, turns). The agent is the speed-
    advisory system: every decision period (1 s) it sets the speed shown on the head-up
    display. A driver sits in the loop and responds to what is shown at 40 Hz, by default the
    Koopman EDMD model (Ozkan et al., ``paper/koopman_driver_rls.tex``) of study driver 17;
    synthetic people, IDM or a lab's own model can take the seat (``driver=``). The driver
    only commands a tractive force; the vehicle model makes speed, position, fuel and battery
    energy, and a stop guard makes every model driver obey stop signs and red lights as people
    do, and keeps it from standing still where nothing holds it (:mod:`koopenv.envs.seats`).
    The task: show advice that makes *this* driver's trip
    cheap in the eco-driving DP's own currency (energy and time).

    ## Action Space

    ``Box(-1, 1, (1,), float32)`` (:class:`koopenv.envs.actions.ActionBox`, which samples
    faster). With ``action_mode="offset"`` (default) the displayed
    advisory is ``v_adv = clip(v_dp(s_look) + a * offset_range_mps, 0, cap(s))``, where
    ``v_dp`` is the DP eco profile, ``s_look = s + max(v, 3 m/s) * preview_s`` and ``cap`` the
    speed limit lowered in turn zones; ``a = 0`` is the paper's system (show the DP profile).
    With ``action_mode="absolute"``: ``v_adv = (a + 1) / 2 * cap(s)``. The advisory is held for
    the decision period.

    ## Observation Space

    ``Box(low, high, (20,), float32)`` (23 with ``online_model=True``, 2 more with
    ``traffic=True``); every entry is normalised and clipped to its bounds:

    | idx | observation                          | unit / scale          | min | max |
    |-----|--------------------------------------|-----------------------|-----|-----|
    | 0   | position along the route             | m / route length      | 0   | 1   |
    | 1   | speed (``+ obs_noise_mps`` noise)    | m/s / 40              | 0   | 1   |
    | 2   | net tractive force                   | N / 10 000            | -1  | 1   |
    | 3   | battery state of charge              | fraction              | 0   | 1   |
    | 4   | posted speed limit here              | m/s / 40              | 0   | 1   |
    | 5   | next speed limit                     | m/s / 40              | 0   | 1   |
    | 6   | distance to the next limit change    | m / 1000 (far = 1)    | 0   | 1   |
    | 7   | distance to the next unserved stop   | m / 1000 (none = 1)   | 0   | 1   |
    | 8   | distance to the next traffic light   | m / 1000 (none = 1)   | 0   | 1   |
    | 9   | that light is green                  | 0/1                   | 0   | 1   |
    | 10  | that light is yellow                 | 0/1                   | 0   | 1   |
    | 11  | that light is red                    | 0/1                   | 0   | 1   |
    | 12  | time until its phase changes         | s / 120               | 0   | 1   |
    | 13-17 | DP profile 0, 50, 100, 200, 400 m ahead | m/s / 40          | 0   | 1   |
    | 18  | last displayed advisory              | m/s / 40              | 0   | 1   |
    | 19  | elapsed time                         | s / ``max_time_s``    | 0   | 1   |
    | 20  | online model: speed after one period if the display is held | m/s / 40 | 0 | 1 |
    | 21  | online model: force after one period | N / 10 000            | -1  | 1   |
    | 22  | online model: recent RMS speed error | m/s / 5               | 0   | 1   |
    | +0  | traffic: gap to the leader, bumper to bumper | m / 100 (none or farther = 1) | 0 | 1 |
    | +1  | traffic: leader's speed less the car's | m/s / 40 (none = 0) | -1  | 1   |

    The traffic columns (``traffic=True``, :mod:`koopenv.envs.traffic`) come last: 20-21, or
    23-24 with the online model.

    The online model (``online_model=True``) is the advisory system's own model of its
    driver: the study's population Koopman model updated by RLS (:class:`koopenv.drivers.rls.
    RLSKoopman`, one block update per decision period, forgetting ``rls_forgetting``,
    covariance bounded by the paper's ``P0``) from the seated
    driver's measured ``(v, F)``; its error is that of its one-period speed prediction for
    what was displayed, averaged over about 10 periods.

    ## Rewards

    ``r = -c - p_red n_red - p_stop n_stop - p_speed * int max(v - v_lim - tol, 0) dt
    - p_coll n_coll`` where
    ``c = gamma * m_eqf / mdot_norm + (1 - gamma) * T`` is the DP's stage cost over the step
    (:mod:`koopenv.advisory.cost`; ``m_eqf`` the equivalent fuel [g] of the period, ``T`` its
    driven time [s], same ``gamma`` and ``mdot_norm`` as the DP), so the undiscounted return
    of a completed trip is ``-(J + penalties)`` and compares with the profile's ``J``. The
    terms are in ``info["rewards"]`` (``stage_cost``, ``red_light``, ``stop_sign``,
    ``speeding``, ``collision``: ``n_coll`` collisions with the leader, ``traffic=True``
    only, ``collision_penalty`` each). The engine mode each sample is the one with the
    smaller equivalent fuel rate (ECMS with the DP's equivalence factor,
    koopenv.advisory.DP_EQUIVALENCE_FACTOR).

    ## Starting State

    At rest (``v = 0``, ``F = 0``) at the start of the route with ``SoC = soc0`` (0.40, the
    DP's). Drawn from the episode's seed: the signal clocks' start in ``[0, longest cycle)``
    (``random_signal_phase``), the study driver for ``koopman:population``, the
    inattentive spell for ``drift=True``, and the plan of lead vehicles for ``traffic=True``
    (where each pulls in and turns off, its gap, its wanted speed; ``docs/traffic.md``).

    ## Traffic

    With ``traffic=True`` IDM leaders (highway-env's formula and constants) drive ahead of
    the car in stretches, stopping at the stop signs and lights; every seat's force command
    is capped by the gap guard (IDM's interaction with the leader at the seat's time
    headway); ``info["traffic"]`` holds the leader's gap and speed and the episode's gap
    statistics, collisions included (:mod:`koopenv.envs.traffic`).

    ## Episode End

    Terminates when the car reaches the end of the route; truncates at ``max_time_s``
    (1500 s by default, whatever the decision period: the env owns its time limit, so
    the registration sets no ``max_episode_steps``). A seated driver that goes faster than
    the limit plus 15 mph has left the states its model was fitted on: the episode is then
    truncated with ``info["runaway"] = True`` and a ``RunawayWarning``
    (:data:`koopenv.envs.fleet.RUNAWAY_MARGIN_MPS`). A driver object that commands a force
    that is not a finite number coasts at 0 N for that sample and its episode is truncated
    with ``info["driver_fault"] = True`` and a ``DriverFaultWarning``.

    An action that is not a finite number (``nan``, ``inf``, ``None``, a string) or has a
    wrong shape raises :class:`koopenv.envs.actions.InvalidActionError` (a ``ValueError``)
    before anything changes, so the episode can go on with a good action.

    ## Arguments

    ``gym.make("koopenv/SpeedAdvisory-v0", render_mode=None, **config)`` where ``config``
    are the fields of :class:`koopenv.envs.config.EnvConfig` (unknown or ill-typed keys are
    errors listing the valid ones): ``route``, ``driver`` (``"koopman:<id>"``,
    ``"koopman:population"``, ``"human:<id>"``, ``"idm"``, a fitted ``KoopmanDriverModel`` or
    an object implementing the batched driver interface, see ``docs/driver_interface.md``),
    ``profile``, ``study_seed``, ``decision_period_s``, ``action_mode``, ``offset_range_mps``,
    ``preview_s``, ``gamma``, ``mdot_norm_gps``, the penalty weights, ``max_time_s``,
    ``soc0``, ``random_signal_phase``, ``online_model``, ``rls_forgetting``, ``drift``,
    ``drift_start_s``, ``drift_duration_s``, ``traffic``, ``obs_noise_mps``, ``seed``.
    ``render_mode``: ``"rgb_array"`` or ``"human"`` (the head-up display,
    :mod:`koopenv.envs.render`; with ``traffic`` highway-env's top-down view below it,
    :mod:`koopenv.envs.topdown`).

    ## Vectorized Environment

    ``gym.make_vec("koopenv/SpeedAdvisory-v0", num_envs=N,
    vectorization_mode="vector_entry_point")`` gives :class:`koopenv.envs.vector.
    SpeedAdvisoryVectorEnv`: N episodes as numpy arrays, Gymnasium's next-step autoreset,
    env ``i`` seeded ``seed + i`` equal to this env seeded ``seed + i``;
    :class:`koopenv.envs.sb3.SB3SpeedAdvisoryVecEnv` is the same for Stable-Baselines3.

    ## Version History

    * v0: initial version. Within v0 (koopenv 0.1.0, before a first release): the time limit
      is the env's own ``max_time_s`` (the registration set ``max_episode_steps=1500``,
      which cut episodes with other decision periods short); a seated driver above the
      limit + 15 mph is truncated and flagged (``info["runaway"]``); an invalid action
      raises :class:`~koopenv.envs.actions.InvalidActionError` instead of being cast; a
      driver object's non-finite force truncates its episode (``info["driver_fault"]``)
      instead of being replaced by 0 N for good; guarded seats keep under the cap + 15 mph
      at turns and lower limits; in a drift spell a seat's own speed is blended in after its
      advice map, not passed through it; lead vehicles (``traffic``, default off, so every
      earlier episode is unchanged); with traffic a leader pulls in at a decision period's
      start (it used to at any sample) and a collision costs ``collision_penalty``
      (``info["rewards"]["collision"]``, ``info["violations"]["collisions"]``); the action
      space is an :class:`~koopenv.envs.actions.ActionBox`, a ``Box(-1, 1, (1,), float32)``
      that equals Gymnasium's and samples the same actions under a seed, faster.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, config: EnvConfig | None = None,
                 **kwargs: Any) -> None:
        self.config = EnvConfig.from_kwargs(config, **kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of "
                             f"{self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.fleet = Fleet(self.config, 1)
        self.action_space = ActionBox((1,))
        self.observation_space = spaces.Box(self.fleet.obs_low, self.fleet.obs_high,
                                            dtype=np.float32)
        self.obs_names = self.fleet.obs_names
        self._mask = np.ones(1, dtype=bool)
        self._history: list[HistoryRow] = []
        self._renderer = None
        self._started = False
        self._first_seed = self.config.seed

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and not self._started:
            seed = self._first_seed
        super().reset(seed=seed)
        self._started = True
        self.fleet.reset(0, self.np_random)
        self._history = []
        if self.render_mode is not None:  # the HUD's trace; nothing else reads it
            record_history(self._history, self.fleet)
        obs = self.fleet.observe()[0]
        if self.render_mode == "human":
            self.render()
        return obs, self.fleet.info(0)

    def step(self, action):
        if not self._started:
            raise RuntimeError("SpeedAdvisoryEnv.step: call reset() first")
        a = check_actions(action, 1)
        res = self.fleet.step(a, self._mask, observe=True)
        if self.render_mode is not None:
            record_history(self._history, self.fleet, 0, res.reward[0])
        obs = res.obs[0]
        info = self.fleet.info(0, res.term_rows)
        if self.render_mode == "human":
            self.render()
        return obs, float(res.reward[0]), bool(res.terminated[0]), bool(res.truncated[0]), info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; set render_mode="
                            "'rgb_array' or 'human' in gym.make")
            return None
        from koopenv.envs.render import HudRenderer

        if self._renderer is None:
            self._renderer = HudRenderer(self.fleet.route, self.render_mode,
                                         fps=self.metadata["render_fps"],
                                         traffic=self.fleet.traffic)
        return self._renderer.draw(self.fleet, 0, self._history)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
