"""The batched simulation behind both envs: N cars on one route, one decision period a step.

:class:`Fleet` holds the state of N independent episodes as arrays and advances those in a
mask by one decision period (``K`` samples of 0.025 s): the display from the action, the
seated driver's force commands (closed form for Koopman seats, compiled for the synthetic
people, sample by sample for other driver objects), the stop guard, the vehicle, violations,
energy, reward and observation. :class:`~koopenv.envs.speed_advisory.SpeedAdvisoryEnv` is a
fleet of one and :class:`~koopenv.envs.vector.SpeedAdvisoryVectorEnv` a fleet of N; every
episode draws its randomness from its own Generator, so env ``i`` of a fleet seeded
``seed + i`` is the single env seeded ``seed + i``.

The rules themselves are written once and compiled (numba): a sample in
:mod:`koopenv.envs.sample`, the display, reward and observation in
:mod:`koopenv.envs.bookkeeping`. The fleet holds the state and picks the step: closed form,
display to observation in one compiled call (:func:`~koopenv.envs.closed_form.
closed_form_step`), people
(:func:`~koopenv.envs.sample.person_period`) or a driver object asked once per sample
(:meth:`Fleet._period_by_sample`). ``NUMBA_DISABLE_JIT=1`` runs the same code as Python,
the reference the tests compare against.
"""

from __future__ import annotations

import bisect
import math
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from koopenv.advisory import DP_EQUIVALENCE_FACTOR
from koopenv.drivers.advice_map import PARAM_NAMES as ADVICE_PARAMS
from koopenv.envs import bookkeeping, models, sample, traffic
from koopenv.envs.bookkeeping import (
    ERR_SCALE_MPS,
    F_SCALE_N,
    OBS_NAMES,
    ONLINE_OBS_NAMES,
    PREVIEW_DISTANCES_M,
    V_SCALE_MPS,
)
from koopenv.envs.closed_form import bind_state, closed_form_step, step_scratch
from koopenv.envs.config import EnvConfig
from koopenv.envs.physics import DT_S
from koopenv.envs.seats import (
    BatchSeat,
    GuardParams,
    KoopmanSeat,
    PopulationSeat,
    StopGuard,
    attention_weight,
    make_seat,
    road_sensor,
    speed_bound_table,
)
from koopenv.units import MPS_PER_MPH
from koopenv.vehicle import PACIFICA_HYBRID

FloatArray = NDArray[np.float64]

ERROR_MEMORY_STEPS = 10.0
"""Time constant of the online model's recent error, in decision periods [-]."""
FINISH_ZONE_M = 5.0
"""A car at rest within this distance of the route's end has arrived [m] (the route ends at
a stop line; :data:`koopenv.data.study.FINISH_ZONE_M`)."""
RUNAWAY_MARGIN_MPS = 15.0 * MPS_PER_MPH
"""Speed above the posted speed limit beyond which a seated driver has left its domain [m/s]
(15 mph). No person in the study comes near it under any advice (people do not take advice
above the limit); a fitted model driven outside the states it was fitted on can. The episode is
then truncated and flagged (``info["runaway"]``, :class:`RunawayWarning`), never continued as a
silent 150 mph trip. The limit is the highest one posted over the last
:data:`RUNAWAY_LOOKBACK_M`, so a car still slowing after a lower limit began is not a
runaway."""
RUNAWAY_LOOKBACK_M = 250.0
"""How far back a higher posted limit still counts for the runaway guard [m]: about what a car
coasting at 0.6 m/s^2 needs to come down from 45 to 25 mph ((20.1^2 - 11.2^2) / 1.2 = 232 m).
Design choice."""
DRIFT_SPEED_RATIO = (1.05, 1.25)
"""Range of the own speed an inattentive driver drifts to, as a fraction of the speed cap
[-] (the paper's driver 18 drifts to a higher speed)."""



def leader_target(caps_mps: FloatArray) -> FloatArray:
    """The leaders' target speed per whole metre [m/s]: the speed cap ``caps_mps`` on its
    braking envelope (:mod:`koopenv.envs.traffic`)."""
    return speed_bound_table(caps_mps, np.full(caps_mps.shape, np.inf), margin_mps=0.0,
                             decel_mps2=traffic.TARGET_DECEL_MPS2)


class RunawayWarning(RuntimeWarning):
    """A seated driver went faster than the limit plus :data:`RUNAWAY_MARGIN_MPS`; its episode
    was truncated (once per fleet)."""


class DriverFaultWarning(RuntimeWarning):
    """A driver object commanded a force that is not a finite number; its episode was
    truncated (once per fleet)."""


@dataclass
class StepResult:
    """Outputs of :meth:`Fleet.step` for the stepped envs (arrays over all N)."""

    reward: FloatArray
    terminated: NDArray[np.bool_]
    truncated: NDArray[np.bool_]
    term_rows: FloatArray
    """The reward's terms, (n_terms, N), rows in the order of
    :data:`koopenv.envs.bookkeeping.TERM_NAMES`."""
    obs: NDArray[np.float32] | None = None
    """The observations after the step, (N, obs_dim), with ``step(..., observe=True)``."""

    @property
    def terms(self) -> dict[str, FloatArray]:
        """The reward's terms by name, (N,) each."""
        return dict(zip(bookkeeping.TERM_NAMES, self.term_rows, strict=True))


class Fleet:
    """N speed-advisory episodes as arrays (see the module docstring).

    :param config: the environment configuration
    :param n: number of episodes
    """

    def __init__(self, config: EnvConfig, n: int) -> None:
        self.cfg = config
        self.n = n
        self.route = models.resolve_route(config.route)
        self.profile = config.profile if config.profile is not None else models.dp_profile(
            self.route, config.soc0, config.gamma)
        self.vehicle = PACIFICA_HYBRID
        self.k = config.substeps
        self.dt = DT_S
        self.length = self.route.length_m
        self.mdot_norm = config.mdot_norm_gps or models.mdot_norm(config.soc0)
        self.guard = StopGuard(self.route, n, GuardParams(), self.vehicle)
        self.sensor = road_sensor(self.route)
        self._grid_limit = np.asarray(self.route.speed_limit_at(
            np.arange(int(np.ceil(self.length)) + 2, dtype=float)), dtype=float)
        # grade on a 1 m table, linear between whole metres (exact where the grade points
        # lie on whole metres, as on the default route): one index per query
        metres = np.arange(int(np.ceil(self.length)) + 3, dtype=float)
        self._grade_tab = np.asarray(self.route.grade_at(metres), dtype=float)
        self._grade_slope = np.append(np.diff(self._grade_tab), 0.0)
        self._recent_limit = self._trailing_max_limit(RUNAWAY_LOOKBACK_M)
        """The highest limit over the last :data:`RUNAWAY_LOOKBACK_M` on the 1 m table [m/s]
        (the runaway guard's yardstick; a metre's rounding is nothing against 15 mph)."""
        self.max_cycle = max([x.cycle_s for x in self.route.traffic_lights] + [1.0])
        self._build_seats()
        g = self.guard
        caps = np.asarray(self.route.speed_cap_at(np.arange(self._grid_limit.size,
                                                             dtype=float)), dtype=float)
        self.road = sample.make_road(
            grade=self._grade_tab, slope=self._grade_slope, limits=self._grid_limit,
            stop_pos=g.stop_pos, light_pos=g.light_pos, cycle=g.cycle, green=g.green,
            yellow=g.yellow, offset=g.offset, length_m=self.length,
            finish_zone_m=FINISH_ZONE_M, tolerance_mps=config.speeding_tolerance_mps,
            guard=g.p, equivalence_factor=DP_EQUIVALENCE_FACTOR, vehicle=self.vehicle,
            lifting=self.template if self.closed_form else None,
            bound=speed_bound_table(caps, self._recent_limit + RUNAWAY_MARGIN_MPS,
                                    margin_mps=RUNAWAY_MARGIN_MPS,
                                    decel_mps2=g.p.stop_decel_mps2),
            lead_target=leader_target(caps) if config.traffic else None)
        """The route, vehicle and guard as the compiled sample rules read them
        (:mod:`koopenv.envs.sample`)."""
        self.tables = tuple(self.road)
        """:attr:`road` as the plain tuple the compiled functions take."""
        self._people = self._compiled_people()
        """The seat's synthetic people when their periods run compiled (None: the seat is
        stepped sample by sample, :meth:`_period_by_sample`)."""
        self._sensor_tables = tuple(self.sensor.tables)
        self.online = config.online_model
        self.traffic = config.traffic
        n_online = len(ONLINE_OBS_NAMES) if self.online else 0
        self.obs_names = (OBS_NAMES + (ONLINE_OBS_NAMES if self.online else ())
                          + (traffic.TRAFFIC_OBS_NAMES if self.traffic else ()))
        """The observation's columns, in order."""
        self.obs_dim = len(self.obs_names)
        self.obs_low = np.zeros(self.obs_dim, dtype=np.float32)
        self.obs_low[OBS_NAMES.index("tractive_force")] = -1.0
        if self.online:
            self.obs_low[len(OBS_NAMES) + 1] = -1.0
        if self.traffic:
            self.obs_low[len(OBS_NAMES) + n_online:] = traffic.TRAFFIC_OBS_LOW
        self.lead = traffic.empty_lead(n)
        """Each car's leader (:data:`koopenv.envs.traffic.LEAD_FIELDS`), updated in place."""
        self.plan = np.zeros((n, traffic.plan_rows(self.length) if self.traffic else 0,
                              len(traffic.PLAN_FIELDS)))
        """Each episode's leaders (:data:`koopenv.envs.traffic.PLAN_FIELDS`; no rows without
        traffic)."""
        self.track = np.full((n, len(sample.TRACK_FIELDS) if self.traffic else 0, self.k + 1),
                             np.inf)
        """Each car's last period at its K + 1 sample instants (:data:`koopenv.envs.sample.
        TRACK_FIELDS`: the leader's front and speed, the car's position; no rows without
        traffic), updated in place; :meth:`leader_gaps` reads the gaps off it."""
        self.obs_high = np.ones(self.obs_dim, dtype=np.float32)
        self._preview_m = np.array(PREVIEW_DISTANCES_M)
        self._prof_s = np.ascontiguousarray(self.profile.s, dtype=float)
        self._prof_v = np.ascontiguousarray(self.profile.v, dtype=float)
        self._weights = np.array([config.gamma, self.mdot_norm, config.red_light_penalty,
                                  config.stop_sign_penalty, config.speeding_penalty,
                                  config.max_time_s, RUNAWAY_MARGIN_MPS,
                                  config.collision_penalty])
        """The reward's and the episode end's numbers, as :func:`koopenv.envs.bookkeeping.
        settle` takes them."""
        self._no_extra = np.zeros((n, 0))
        self._traffic_cols = np.zeros((n, len(traffic.TRAFFIC_OBS_NAMES)))
        """The observation's traffic columns (:func:`koopenv.envs.bookkeeping.
        traffic_columns`), scratch."""
        self._ones = np.ones(n)
        self._bound: tuple | None = None
        """The closed-form step's bound state (:meth:`_bind_closed_form`), made at the first
        step (the guard's arrays exist from the first reset)."""
        self._period_out: tuple = ()
        """The closed-form step's period tracks and sums, made with :attr:`_bound` and
        written in place every step (:attr:`last_period`)."""
        self._observe_in_kernel = not config.online_model and config.obs_noise_mps <= 0
        """Whether the closed-form step makes the observation (no RLS update or noise
        between the period and the observation)."""
        self._limit_starts_list = [float(x.start_m) for x in self.route.speed_limits]
        self._limit_values_list = [float(x.limit_mps) for x in self.route.speed_limits]
        self.rngs: list[np.random.Generator | None] = [None] * n
        self._alloc()

    # ------------------------------------------------------------------------------ set-up
    def _build_seats(self) -> None:
        cfg = self.cfg
        kw = dict(k_steps=self.k, dt=self.dt, route=self.route, vehicle=self.vehicle,
                  study_seed=cfg.study_seed)
        first = make_seat(cfg.driver, n=self.n, **kw)
        self.closed_form = bool(getattr(first, "closed_form", False))
        self.batch = first if isinstance(first, BatchSeat) else None
        """The sample-by-sample seat of every env (None for the closed-form seats)."""
        if isinstance(first, PopulationSeat):
            self.seats = [first] + [PopulationSeat(first.seats) for _ in range(self.n - 1)]
        else:
            self.seats = [first] * self.n  # Koopman: stateless; BatchSeat: holds every row
        self.guarded = np.array([bool(getattr(s, "guarded", True)) for s in self.seats])
        self.guard.dwell_required = np.where(self.guarded, self.guard.p.dwell_s, 0.0)
        if self.closed_form:
            kseat = first.seats[0] if isinstance(first, PopulationSeat) else first
            self.template = kseat
            n_obs = kseat.force_rows.shape[1]
            self.rows = np.zeros((self.n, self.k, n_obs))
            self.gains = np.zeros((self.n, self.k))
            self.advice_params = np.zeros((self.n, len(ADVICE_PARAMS)))
            """Each env's seated advice map (:mod:`koopenv.drivers.advice_map`), rows of
            :data:`~koopenv.drivers.advice_map.PARAM_NAMES`; see :attr:`mapped`."""
            self.mapped = np.zeros(self.n, dtype=bool)
            """Envs whose seated model takes the advice through a map."""

    def _compiled_people(self) -> object | None:
        """The seat's :class:`~koopenv.drivers.human.HumanDriver` if its periods can run
        compiled: shown the advisory itself (no profile of its own) and noise drawn ahead
        for a whole period (``K <= NOISE_BLOCK``)."""
        from koopenv.drivers.human import NOISE_BLOCK, HumanDriver

        driver = getattr(self.batch, "driver", None)
        if (type(driver) is HumanDriver and driver.advisory is None
                and self.k <= NOISE_BLOCK and driver.dt_s == self.dt):
            return driver
        return None

    def _alloc(self) -> None:
        n = self.n
        z = np.zeros
        self.t = z(n)
        self.s = z(n)
        self.v = z(n)
        self.f = z(n)
        self.soc = np.full(n, self.cfg.soc0)
        self.fuel_g = z(n)
        self.batt_j = z(n)
        self.eqf_g = z(n)
        self.v_adv = z(n)
        self.clock = z(n)
        self.w = np.ones(n)
        self.u_taken = z(n)
        """The input each seat was driven by in the last period [m/s]: the displayed advice
        through the seat's advice map, blended towards the own speed in a drift spell."""
        self.drift_t0 = np.full(n, np.inf)
        self.drift_t1 = np.full(n, -np.inf)
        self.drift_rho = np.ones(n)
        self.n_red = np.zeros(n, dtype=np.int64)
        self.n_stop = np.zeros(n, dtype=np.int64)
        self.speeding_s = z(n)
        self.cost = z(n)
        self.compliance = z(n)
        self.ice_s = z(n)
        self.arrived = np.zeros(n, dtype=bool)
        self.runaway = np.zeros(n, dtype=bool)
        """Whose episode was truncated by the runaway guard (:data:`RUNAWAY_MARGIN_MPS`)."""
        self._warned_runaway = False
        self.driver_fault = np.zeros(n, dtype=bool)
        """Whose driver object commanded a non-finite force (the sample coasts at 0 N and the
        episode is truncated at the period's end, :class:`DriverFaultWarning`)."""
        self._warned_fault = False
        self.pred_v = z(n)
        self.pred_f = z(n)
        self.err2 = z(n)
        self.rls = None
        """The online model of every env: one batched :class:`koopenv.drivers.rls.RLSKoopman`
        (driver ``i`` is env ``i``), built at the first reset."""
        self._powers = None

    # ------------------------------------------------------------------------------ reset
    def reset(self, index: int, rng: np.random.Generator) -> None:
        """Start a new episode in env ``index`` with Generator ``rng``.

        Draws, in order: the signal-clock start, the population driver, the drift spell,
        and with traffic the seed of the episode's leaders (:func:`koopenv.envs.traffic.
        draw_plan`).
        """
        cfg = self.cfg
        self.rngs[index] = rng
        i = index
        self.t[i] = self.s[i] = self.v[i] = self.f[i] = 0.0
        self.soc[i] = cfg.soc0
        self.fuel_g[i] = self.batt_j[i] = self.eqf_g[i] = 0.0
        self.clock[i] = rng.uniform(0.0, self.max_cycle) if cfg.random_signal_phase else 0.0
        seat = self.seats[i]
        if isinstance(seat, PopulationSeat):
            kseat = seat.draw(rng)
        elif isinstance(seat, KoopmanSeat):
            kseat = seat
        else:
            kseat = None
            seat.reset_row(i, rng)
        if kseat is not None:
            self.rows[i] = kseat.force_rows
            self.gains[i] = kseat.force_gain
            self.mapped[i] = kseat.advice_params is not None
            if self.mapped[i]:
                self.advice_params[i] = kseat.advice_params
        if cfg.drift:
            self.drift_t0[i] = rng.uniform(*cfg.drift_start_s)
            self.drift_t1[i] = self.drift_t0[i] + rng.uniform(*cfg.drift_duration_s)
            self.drift_rho[i] = rng.uniform(*DRIFT_SPEED_RATIO)
        self.w[i] = 1.0
        self.n_red[i] = self.n_stop[i] = 0
        self.speeding_s[i] = self.cost[i] = self.compliance[i] = self.ice_s[i] = 0.0
        self.arrived[i] = False
        self.runaway[i] = False
        self.driver_fault[i] = False
        mask = np.zeros(self.n, dtype=bool)
        mask[i] = True
        self.guard.reset(mask)
        traffic.clear_lead(self.lead, mask, traffic.person_headway_s(
            self.driver_name(i), cfg.study_seed) if self.traffic else traffic.DEFAULT_HEADWAY_S)
        if self.traffic:
            plan_rng = np.random.default_rng(rng.integers(2 ** 63))
            self.plan[i] = traffic.draw_plan(plan_rng, self.length)
        self.v_adv[i] = self._base_advisory(self.s[i:i + 1], self.v[i:i + 1])[0]
        if self.online:
            self._reset_online(i)

    def _reset_online(self, i: int) -> None:
        if self.rls is None:
            from koopenv.drivers.rls import RLSKoopman

            model = models.koopman_population(self.route, self.cfg.study_seed)
            # one batched RLS for the fleet, refreshed once per decision period; P bounded by
            # the paper's P0 = 1 / lambda: the setting under which the online update tracked
            # driver 18's inattention at every horizon (results/paper/rls_ablation.md)
            self.rls = RLSKoopman(model, forgetting=self.cfg.rls_forgetting,
                                  update_every_s=self.cfg.decision_period_s, dt=self.dt,
                                  p_max=1.0 / self.cfg.rls_forgetting, n_drivers=self.n)
            size = model.A_scaled_.shape[0] + 1
            self._powers = np.zeros((self.n, size, size))
        row = np.array([i])
        self.rls.reset_drivers(row)
        self._powers[row] = self._online_powers(row)
        self.err2[i] = 0.0
        pv, pf = self._predict(row, self.v[row], self.f[row], self.v_adv[row])
        self.pred_v[i], self.pred_f[i] = pv[0], pf[0]

    # ------------------------------------------------------------------------------ action
    def _base_advisory(self, s: FloatArray, v: FloatArray) -> FloatArray:
        out = np.empty(s.shape[0])
        bookkeeping.dp_reference(self._prof_s, self._prof_v, np.ascontiguousarray(s),
                                 np.ascontiguousarray(v), self.cfg.preview_s, out)
        return out

    def reference_advisory(self) -> FloatArray:
        """The DP reference of every env now [m/s]: the profile read ``preview_s`` ahead,
        what offset 0 shows."""
        return self._base_advisory(self.s, self.v)

    def advisory(self, action: FloatArray) -> FloatArray:
        """Displayed advisory [m/s] for actions in [-1, 1] at the current states
        (:func:`koopenv.envs.bookkeeping.display`)."""
        out = np.empty(self.n)
        self._display(np.broadcast_to(np.asarray(action, dtype=float), (self.n,)),
                      np.ones(self.n, dtype=bool), out)
        return out

    def _display(self, action: FloatArray, mask: NDArray[np.bool_], out: FloatArray) -> None:
        cfg = self.cfg
        bookkeeping.display(self._sensor_tables, self._prof_s, self._prof_v,
                            np.ascontiguousarray(action, dtype=float), self.s, self.v, mask,
                            cfg.action_mode == "absolute", cfg.offset_range_mps, cfg.preview_s,
                            out)

    # ------------------------------------------------------------------------------ step
    def step(self, action: FloatArray, mask: NDArray[np.bool_], *,
             observe: bool = False) -> StepResult:
        """Advance the envs in ``mask`` by one decision period.

        :param action: (N,) actions in [-1, 1] (others ignored)
        :param mask: (N,) envs to step
        :param observe: also return the observations after the step (``StepResult.obs``),
            as :meth:`observe` would make them
        """
        if self.traffic:  # the leaders' periods first, for every seat kind
            g = self.guard
            sample.leader_periods(self.tables, mask & ~self.arrived, self.lead, self.plan,
                                  self.s, self.v, self.t, self.clock, g.stop_idx, g.light_idx,
                                  self.track)
        if self.closed_form:
            return self._step_closed_form(action, mask, observe)
        n = self.n
        self._display(action, mask, self.v_adv)
        v_adv = self.v_adv
        # the advice map is how a person weighs *advice* against their wish; the own speed of
        # an inattentive spell is their wish itself, so it is blended in after the map
        w, own = self._attention(mask)
        u_seen = v_adv if w is None else w * v_adv + (1.0 - w) * own
        self.u_taken = u_seen
        vs, fs, trace_dt, sums = self._period_by_sample(u_seen, v_adv, mask)
        self.last_period = (vs, fs, trace_dt)
        """Speeds [m/s] and forces [N] at the K + 1 sample instants of the last period, and
        the K sample durations [s] (0 after an arrival), (N, K + 1), (N, K + 1), (N, K); the
        next step may write them in place, so copy what is kept."""
        reward, terms = np.empty(n), np.empty((len(bookkeeping.TERM_NAMES), n))
        terminated, truncated = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        before = self.runaway.copy()
        ran = bookkeeping.settle(sums, mask, vs, self.s, self.t, self.soc, self.fuel_g,
                                 self.batt_j, self.eqf_g, self.ice_s, self.n_red, self.n_stop,
                                 self.speeding_s, self.cost, self.compliance, self.arrived,
                                 self.runaway, self._recent_limit, self._weights, reward, terms,
                                 terminated, truncated)
        if ran:
            self._warn_runaway(self.runaway & ~before)
        truncated |= mask & self.driver_fault & ~terminated
        if self.online:
            self._update_online(vs, fs, v_adv, sums[:, sample.SUM_DT], mask)
        return StepResult(reward=reward, terminated=terminated, truncated=truncated,
                          term_rows=terms,
                          obs=self.observe() if observe else None)

    def _step_closed_form(self, action: FloatArray, mask: NDArray[np.bool_],
                          observe: bool) -> StepResult:
        """:meth:`step` of closed-form seats: one compiled call
        (:func:`koopenv.envs.closed_form.closed_form_step`), the online model and observation
        noise after it."""
        n, k = self.n, self.k
        if self._bound is None:
            self._bound = self._bind_closed_form()
            # the period's tracks and sums are read within the step (last_period's readers
            # copy what they keep), so they are written in place: fewer allocations a step
            self._period_out = (np.empty((n, k + 1)), np.empty((n, k + 1)), np.empty((n, k)),
                                np.empty((n, len(sample.SUM_FIELDS))))
        w, own = self._attention(mask)
        blend = w is not None
        vs, fs, dts, sums = self._period_out
        reward, terms = np.empty(n), np.empty((len(bookkeeping.TERM_NAMES), n))
        terminated, truncated = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        in_kernel = observe and self._observe_in_kernel
        obs = np.empty((n, self.obs_dim), dtype=np.float32)
        self.u_taken = np.empty(n)
        before = self.runaway.copy()
        ones = self._ones  # stand-ins for w and own without a blend
        ran = closed_form_step(self._bound, np.ascontiguousarray(action, dtype=float), mask,
                               blend, w if blend else ones, own if blend else ones, in_kernel,
                               self.u_taken, vs, fs, dts, sums, reward, terms, terminated,
                               truncated, obs)
        self.last_period = (vs, fs, dts)
        if ran:
            self._warn_runaway(self.runaway & ~before)
        if self.online:
            self._update_online(vs, fs, self.v_adv, sums[:, sample.SUM_DT], mask)
        if observe and not in_kernel:
            obs = self.observe()
        return StepResult(reward=reward, terminated=terminated, truncated=truncated,
                          term_rows=terms,
                          obs=obs if observe else None)

    def _bind_closed_form(self) -> tuple:
        """The state :func:`koopenv.envs.closed_form.closed_form_step` reads and updates, bound
        once (every array is updated in place for the fleet's life)."""
        g, cfg = self.guard, self.cfg
        return bind_state(
            tables=self.tables, sensor_tables=self._sensor_tables, prof_s=self._prof_s,
            prof_v=self._prof_v, preview_m=self._preview_m,
            absolute=cfg.action_mode == "absolute", offset_range=cfg.offset_range_mps,
            preview_s=cfg.preview_s, mapped=self.mapped, advice=self.advice_params,
            rows=self.rows, gains=self.gains, s=self.s, v=self.v, f=self.f, t=self.t,
            clock=self.clock, soc=self.soc, arrived=self.arrived, stop_idx=g.stop_idx,
            light_idx=g.light_idx, dwell=g.dwell, dwell_req=g.dwell_required,
            decision=g.decision, guarded=self.guarded, lead=self.lead, track=self.track,
            v_adv=self.v_adv, fuel_g=self.fuel_g,
            batt_j=self.batt_j, eqf_g=self.eqf_g, ice_s=self.ice_s, n_red=self.n_red,
            n_stop=self.n_stop, speeding_s=self.speeding_s, cost=self.cost,
            compliance=self.compliance, runaway=self.runaway, recent_limit=self._recent_limit,
            weights=self._weights,
            extra=self._traffic_cols if self.traffic else self._no_extra, length=self.length,
            low=self.obs_low, high=self.obs_high,
            scratch=step_scratch(self.k, self.road.expo.shape[0], self.obs_dim))

    def _trailing_max_limit(self, lookback_m: float) -> FloatArray:
        """Per whole metre ``m`` of the route, the highest posted limit on ``[m - lookback_m,
        m + 1)`` [m/s]."""
        out = self._grid_limit.copy()
        starts = [seg.start_m for seg in self.route.speed_limits] + [self.length]
        for seg, end in zip(self.route.speed_limits, starts[1:], strict=True):
            lo, hi = int(math.floor(seg.start_m)), int(math.ceil(end + lookback_m))
            out[lo:hi + 1] = np.maximum(out[lo:hi + 1], seg.limit_mps)
        return out

    def _warn_runaway(self, rows: NDArray[np.bool_]) -> None:
        """Warn (once per fleet) that the drivers in ``rows`` ran away this period."""
        if not self._warned_runaway:
            self._warned_runaway = True
            i = int(np.flatnonzero(rows)[0])
            warnings.warn(f"seated driver {self.info(i)['driver']!r} reached "
                          f"{self.v[i]:.1f} m/s, more than the limit + "
                          f"{RUNAWAY_MARGIN_MPS:.1f} m/s (15 mph), at {self.s[i]:.0f} m: a "
                          "model outside the states it was fitted on; the episode is "
                          "truncated (info['runaway'])", RunawayWarning, stacklevel=4)

    def _flag_driver_fault(self, rows: NDArray[np.bool_], forces: FloatArray) -> None:
        """Flag ``rows`` whose driver commanded the non-finite ``forces``; warn once."""
        self.driver_fault |= rows
        if not self._warned_fault:
            self._warned_fault = True
            i = int(np.flatnonzero(rows)[0])
            warnings.warn(f"driver {self.driver_name(i)!r} commanded a force of {forces[0]} N "
                          f"at {self.t[i]:.2f} s, {self.s[i]:.0f} m: that sample coasts at 0 N "
                          "and the episode is truncated (info['driver_fault'])",
                          DriverFaultWarning, stacklevel=4)

    def limit_at(self, s: float) -> float:
        """``route.speed_limit_at(s)`` on a Python float [m/s]."""
        values = self._limit_values_list
        i = bisect.bisect_right(self._limit_starts_list, s) - 1
        return values[0 if i < 0 else (i if i < len(values) else len(values) - 1)]

    def _attention(self, mask: NDArray[np.bool_]) -> tuple[FloatArray | None, FloatArray | None]:
        """With ``drift=True``: the attention weights after this period's update (envs in
        ``mask``) and the own speeds the input is blended towards [m/s]; else ``(None,
        None)``. A seat is driven by ``w * taken + (1 - w) * own``, ``taken`` the advice
        through its map."""
        if not self.cfg.drift:
            return None, None
        attending = ~((self.t >= self.drift_t0) & (self.t < self.drift_t1))
        self.w = np.where(mask, attention_weight(self.w, attending.astype(float),
                                                 self.cfg.decision_period_s), self.w)
        own = self.drift_rho * np.asarray(self.route.speed_cap_at(self.s), dtype=float)
        return self.w, own

    def _period_by_sample(self, u_seen: FloatArray, v_adv: FloatArray,
                          mask: NDArray[np.bool_]):
        """One period of a sample-by-sample seat: every 25 ms the driver object is asked for
        all its rows' commands at once, then :func:`koopenv.envs.sample.commanded_sample`
        applies them; :func:`koopenv.envs.sample.settle_period` adds up the period.

        :return: ``(vs, fs, trace_dt, sums)``: speeds and forces at the K + 1 sample
            instants, sample durations, and the per-car :data:`koopenv.envs.sample.SUM_FIELDS`
        """
        n, k, g = self.n, self.k, self.guard
        if self._people is not None:
            return self._period_people(u_seen, v_adv, mask)
        vs, fs = np.empty((n, k + 1)), np.empty((n, k + 1))
        dts, tf, tv = np.empty((n, k)), np.empty((n, k)), np.empty((n, k))
        counts = np.zeros((n, len(sample.COUNT_FIELDS)))
        sums = np.empty((n, len(sample.SUM_FIELDS)))
        vs[:, 0] = self.v
        fs[:, 0] = self.f
        started = mask & ~self.arrived
        active = started.copy()
        track = self.track  # the leaders' periods are in it (step)
        for j in range(k):
            road = self.sensor.sense(self.t + self.clock, self.s, self.v)
            f_cmd = np.where(active, self.batch.step(u_seen, road, active), self.f)
            bad = active & ~np.isfinite(f_cmd)
            if bad.any():  # a driver object's bug: coast this sample, end the episode
                self._flag_driver_fault(bad, f_cmd[bad])
                f_cmd[bad] = 0.0
            sample.commanded_sample(self.tables, j, f_cmd, active, self.s, self.v, self.f, self.t,
                                    self.clock, g.stop_idx, g.light_idx, g.dwell, g.decision,
                                    self.guarded, g.dwell_required, self.arrived, self.lead,
                                    track, vs, fs, dts, tf, tv, counts)
        sample.settle_period(self.tables, started, tf, tv, dts, self.soc, v_adv, counts,
                             self.lead, track, vs, sums)
        return vs, fs, dts, sums

    def _period_people(self, u_seen: FloatArray, v_adv: FloatArray, mask: NDArray[np.bool_]):
        """One period of the synthetic people, compiled (:func:`koopenv.envs.sample.
        person_period`; the same numbers as :meth:`_period_by_sample`).

        :return: as :meth:`_period_by_sample`
        """
        n, k, g = self.n, self.k, self.guard
        vs, fs = np.empty((n, k + 1)), np.empty((n, k + 1))
        dts, sums = np.empty((n, k)), np.empty((n, len(sample.SUM_FIELDS)))
        sample.person_period(self.road, self._people, self._sensor_tables, mask, u_seen, v_adv,
                             self.s, self.v, self.f, self.t, self.clock, self.soc, self.arrived,
                             g.stop_idx, g.light_idx, g.dwell, g.dwell_required, g.decision,
                             self.guarded, self.lead, self.track, vs, fs, dts, sums)
        return vs, fs, dts, sums

    # ------------------------------------------------------------------------------ online
    def _online_powers(self, rows: NDArray[np.int64]) -> FloatArray:
        """``[[A, B], [0, 1]]^K`` of the online model of envs ``rows`` (scaled): the period map
        of the lifted state and the held display, computed once per model update."""
        a, b = self.rls.scaled_operator(rows)
        n_obs = a.shape[1]
        aug = np.zeros((len(rows), n_obs + 1, n_obs + 1))
        aug[:, :n_obs, :n_obs] = a
        aug[:, :n_obs, n_obs] = b
        aug[:, n_obs, n_obs] = 1.0
        return np.linalg.matrix_power(aug, self.k)

    def _predict(self, rows: NDArray[np.int64], v: FloatArray, f: FloatArray,
                 u: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The online model's (v, F) after one period from ``(v, f)`` with the display held
        at ``u``, for envs ``rows`` (0 where the prediction is not finite)."""
        lift = self.rls.lifting
        psi = lift.lift(np.stack([v, f], axis=1), scaled=True)
        z = np.concatenate([psi, (u / lift.speed_scale)[:, None]], axis=1)
        out = (self._powers[rows][:, :2] @ z[:, :, None])[:, :, 0]
        with np.errstate(all="ignore"):
            pv = out[:, 0] * lift.speed_scale
            pf = out[:, 1] * lift.force_scale
        return np.where(np.isfinite(pv), pv, 0.0), np.where(np.isfinite(pf), pf, 0.0)

    def _update_online(self, vs: FloatArray, fs: FloatArray, v_adv: FloatArray,
                       dt_used: FloatArray, mask: NDArray[np.bool_]) -> None:
        """Score the online model's prediction of the period just driven, feed it the period,
        predict the next one.

        :param vs: speeds at the K + 1 sample instants [m/s], (N, K + 1) (``vs[:, 0]`` the
            period's start)
        :param fs: forces at the same instants [N], (N, K + 1)
        :param v_adv: the advisory displayed over the period [m/s], (N,)
        :param dt_used: time driven in the period [s], (N,)
        :param mask: (N,) envs stepped
        """
        rows = np.flatnonzero(mask)
        if not rows.size:
            return
        decay = np.exp(-1.0 / ERROR_MEMORY_STEPS)
        # prediction of this period's response to what was displayed, from its start
        pv, _ = self._predict(rows, vs[rows, 0], fs[rows, 0], v_adv[rows])
        err = pv - self.v[rows]
        self.err2[rows] = decay * self.err2[rows] + (1.0 - decay) * err * err
        # a whole period is one RLS block; a car's last, shorter one (it arrived) would only
        # be buffered, and its episode ends
        moved = np.rint(dt_used[rows] / self.dt).astype(np.int64)
        full = rows[moved == self.k]
        if full.size:
            x = np.stack([vs[full], fs[full]], axis=2)
            u = np.repeat(v_adv[full][:, None], self.k + 1, axis=1)
            self.rls.update_trajectory(x, u, input_is_previewed=True, drivers=full)
            self._powers[full] = self._online_powers(full)
        self.pred_v[rows], self.pred_f[rows] = self._predict(rows, self.v[rows], self.f[rows],
                                                            v_adv[rows])

    # ------------------------------------------------------------------------------ output
    def observe(self) -> NDArray[np.float32]:
        """Observations of all envs, (N, obs_dim) float32 within the bounds
        (:func:`koopenv.envs.bookkeeping.observe`)."""
        v_obs = self.v
        if self.cfg.obs_noise_mps > 0:
            v_obs = self.v + self.cfg.obs_noise_mps * self._noise()
        extra = self._no_extra
        if self.online:
            extra = np.stack([self.pred_v / V_SCALE_MPS, self.pred_f / F_SCALE_N,
                              np.sqrt(self.err2) / ERR_SCALE_MPS], axis=1)
        if self.traffic:
            bookkeeping.traffic_columns(self.lead, self.v, self._traffic_cols)
            extra = np.concatenate([extra, self._traffic_cols], axis=1)
        g = self.guard
        out = np.empty((self.n, self.obs_dim), dtype=np.float32)
        bookkeeping.observe(out, self.tables, self._sensor_tables, self._prof_s, self._prof_v,
                            self._preview_m, self.s, v_obs, self.f, self.soc, self.t, self.v_adv,
                            g.stop_idx, g.light_idx, self.clock, extra, self.length,
                            self.cfg.max_time_s, self.obs_low, self.obs_high)
        return out

    def observe_rows(self, obs: NDArray[np.float32], rows: NDArray[np.bool_]) -> NDArray:
        """``obs`` with the rows in ``rows`` replaced by fresh observations (after a reset).

        Noise is drawn only for those rows, as a single env's reset would.
        """
        saved = self.rngs
        self.rngs = [r if rows[i] else None for i, r in enumerate(saved)]
        try:
            fresh = self.observe()
        finally:
            self.rngs = saved
        out = obs.copy()
        out[rows] = fresh[rows]
        return out

    def _noise(self) -> FloatArray:
        return np.array([r.standard_normal() if r is not None else 0.0 for r in self.rngs])

    def info(self, i: int, term_rows: FloatArray | None = None) -> dict:
        """The info dict of env ``i``.

        :param i: the env
        :param term_rows: the step's reward terms (:attr:`StepResult.term_rows`); None: zeros
            (after a reset)
        """
        values = [0.0] * len(bookkeeping.TERM_NAMES) if term_rows is None else \
            term_rows[:, i].tolist()
        rewards = dict(zip(bookkeeping.TERM_NAMES, values, strict=True))
        return {
            "rewards": rewards,
            "fuel_g": float(self.fuel_g[i]),
            "battery_kwh": float(self.batt_j[i]) / 3.6e6,
            "eqf_g": float(self.eqf_g[i]),
            "elapsed_s": float(self.t[i]),
            "position_m": float(self.s[i]),
            "speed_mps": float(self.v[i]),
            "soc": float(self.soc[i]),
            "advisory_mps": float(self.v_adv[i]),
            "compliance_mps": float(self.compliance[i]),
            "cost": float(self.cost[i]),
            "violations": {"red_light": int(self.n_red[i]), "stop_sign": int(self.n_stop[i]),
                           "speeding_excess_m": float(self.speeding_s[i]),
                           "collisions": int(self.lead[i, traffic.L_COLLISIONS])},
            "runaway": bool(self.runaway[i]),
            "driver_fault": bool(self.driver_fault[i]),
            "driver": self.driver_name(i),
            **({"traffic": self.traffic_info(i)} if self.traffic else {}),
        }

    def leader_gaps(self) -> FloatArray:
        """Bumper-to-bumper gap to each car's leader at the last period's K + 1 sample
        instants [m], (N, K + 1); ``nan`` without a leader there (and without traffic)."""
        if not self.traffic:
            return np.full((self.n, self.k + 1), np.nan)
        lead_s = self.track[:, sample.TR_LEAD_S]
        gap = lead_s - traffic.LEADER_LENGTH_M - self.track[:, sample.TR_CAR_S]
        return np.where(np.isfinite(lead_s), gap, np.nan)

    def traffic_info(self, i: int) -> dict:
        """Env ``i``'s leader now and its episode's gap statistics (``info["traffic"]``)."""
        lead = self.lead[i]
        present = bool(lead[traffic.L_PRESENT])
        follow = float(lead[traffic.L_FOLLOW_S])
        return {
            "leader": present,
            "gap_m": float(lead[traffic.L_GAP]) if present else math.inf,
            "leader_speed_mps": float(lead[traffic.L_V]) if present else math.nan,
            "headway_s": float(lead[traffic.L_HEADWAY]),
            "collisions": int(lead[traffic.L_COLLISIONS]),
            "min_gap_m": float(lead[traffic.L_MIN_GAP]),
            "following_s": follow,
            "mean_gap_m": float(lead[traffic.L_GAP_INT]) / follow if follow > 0 else math.nan,
        }

    def driver_name(self, i: int) -> str:
        """The seat specification of env ``i``'s driver (the drawn one for a population)."""
        seat = self.seats[i]
        return seat.current.name if isinstance(seat, PopulationSeat) else getattr(
            seat, "name", "custom")
