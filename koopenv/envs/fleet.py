"""The batched simulation behind both envs: N cars on one route, one decision period a step.

:class:`Fleet` holds the state of N independent episodes as arrays and advances those in a
mask by one decision period (``K`` samples of 0.025 s): advisory from the action, the seated
driver's force commands (closed form for Koopman seats, sample by sample otherwise), the stop
guard, the vehicle model (:mod:`koopenv.envs.physics`), violations, energy, reward and
observation. :class:`~koopenv.envs.speed_advisory.SpeedAdvisoryEnv` is a fleet of one and
:class:`~koopenv.envs.vector.SpeedAdvisoryVectorEnv` a fleet of N; every episode draws its
randomness from its own Generator, so env ``i`` of a fleet seeded ``seed + i`` is the single
env seeded ``seed + i``.

The numpy code here (:meth:`Fleet._plan`, :meth:`Fleet._integrate`) is the reference. For
Koopman seats the period runs in the compiled kernel (:mod:`koopenv.envs.kernel`), which does
the same operations in the same order; a fleet of one also keeps its per-period bookkeeping
on Python floats. Tests check all paths give the same bits.
"""

from __future__ import annotations

import bisect
import math
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from koopenv.advisory import DP_EQUIVALENCE_FACTOR
from koopenv.drivers.advice_map import (
    CAP_LOOKAHEAD_MIN_SPEED_MPS,
    CAP_LOOKAHEAD_S,
    perceived_cap,
    take_advice,
)
from koopenv.drivers.advice_map import PARAM_NAMES as ADVICE_PARAMS
from koopenv.envs import kernel, models
from koopenv.envs.config import EnvConfig
from koopenv.envs.physics import DT_S, PeriodEnergy, SpeedStepper, period_energy
from koopenv.envs.seats import (
    CREEP_SPEED_MPS,
    STOP_ZONE_M,
    STOPPED_MPS,
    BatchSeat,
    GuardParams,
    KoopmanSeat,
    PopulationSeat,
    StopGuard,
    attention_weight,
    make_seat,
    road_sensor,
)
from koopenv.route.route import TURN_ZONE_HALF_M
from koopenv.units import MPS_PER_MPH
from koopenv.vehicle import PACIFICA_HYBRID, grade_force_n

FloatArray = NDArray[np.float64]

V_SCALE_MPS = 40.0
"""Speed normalisation of the observation [m/s] (above every urban limit)."""
F_SCALE_N = 10_000.0
"""Force normalisation of the observation [N] (about the minivan's peak tractive force)."""
D_SCALE_M = 1000.0
"""Distance normalisation of the observation [m]; farther reads as 1."""
T_SCALE_S = 120.0
"""Time-to-change normalisation of the observation [s] (longer than any signal cycle)."""
ERR_SCALE_MPS = 5.0
"""Normalisation of the online model's recent prediction error [m/s]."""
PREVIEW_DISTANCES_M = (0.0, 50.0, 100.0, 200.0, 400.0)
"""Distances ahead of the car at which the DP profile is shown [m]."""
PREVIEW_MIN_SPEED_MPS = 3.0
"""Speed used for the DP look-ahead when slower [m/s] (as the people's preview)."""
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

OBS_NAMES = ("position", "speed", "tractive_force", "soc", "limit", "next_limit",
             "next_limit_distance", "stop_distance", "light_distance", "light_green",
             "light_yellow", "light_red", "light_time_to_change", "dp_0m", "dp_50m", "dp_100m",
             "dp_200m", "dp_400m", "last_advisory", "elapsed")
ONLINE_OBS_NAMES = ("model_speed_prediction", "model_force_prediction", "model_recent_error")


class RunawayWarning(RuntimeWarning):
    """A seated driver went faster than the limit plus :data:`RUNAWAY_MARGIN_MPS`; its episode
    was truncated (once per fleet)."""


@dataclass
class StepResult:
    """Outputs of :meth:`Fleet.step` for the stepped envs (arrays over all N)."""

    reward: FloatArray
    terminated: NDArray[np.bool_]
    truncated: NDArray[np.bool_]
    terms: dict[str, FloatArray]


def _light_phase(li: int, t_sig: float, n_lights: int, cycle: list[float], green: list[float],
                 yellow: list[float], offset: list[float]) -> tuple[int, float]:
    """:meth:`StopGuard.phase` of one car on Python floats: (phase, time to change [s])."""
    if li >= n_lights:
        return 0, math.inf
    cyc = cycle[li]
    tau = (t_sig - offset[li]) % cyc
    if tau >= cyc:
        tau -= cyc
    g = green[li]
    gy = g + yellow[li]
    if tau < g:
        return 0, g - tau
    return (1, gy - tau) if tau < gy else (2, cyc - tau)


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
        self._grade_flat = not self.route.grade
        # grade on a 1 m table, linear between whole metres (exact where the grade points
        # lie on whole metres, as on the default route): one index per query
        metres = np.arange(int(np.ceil(self.length)) + 3, dtype=float)
        self._grade_tab = np.asarray(self.route.grade_at(metres), dtype=float)
        self._grade_slope = np.append(np.diff(self._grade_tab), 0.0)
        self._grade_list = self._grade_tab.tolist()
        self._slope_list = self._grade_slope.tolist()
        self._limit_list = self._grid_limit.tolist()
        self._recent_limit = self._trailing_max_limit(RUNAWAY_LOOKBACK_M)
        """The highest limit over the last :data:`RUNAWAY_LOOKBACK_M` on the 1 m table [m/s]
        (the runaway guard's yardstick; a metre's rounding is nothing against 15 mph)."""
        self._recent_limit_list = self._recent_limit.tolist()
        self._mg = self.vehicle.mass_kg * self.vehicle.gravity_mps2
        hill = np.flatnonzero((self._grade_tab != 0.0) | (self._grade_slope != 0.0))
        self._hill_span = ((float(hill[0]) - 1.0, float(hill[-1]) + 2.0) if hill.size
                           else (np.inf, -np.inf))
        self._fg_min = min(0.0, float(np.min(grade_force_n(self._grade_tab, self.vehicle))))
        self._fg_max = max(0.0, float(np.max(grade_force_n(self._grade_tab, self.vehicle))))
        self.max_cycle = max([x.cycle_s for x in self.route.traffic_lights] + [1.0])
        self._build_seats()
        from koopenv.drivers.human import DRIVE_AXLE_WEIGHT_SHARE, TYRE_ROAD_FRICTION

        weight = self.vehicle.mass_kg * self.vehicle.gravity_mps2
        self._f_min = -TYRE_ROAD_FRICTION * weight
        self._f_adh = TYRE_ROAD_FRICTION * DRIVE_AXLE_WEIGHT_SHARE * weight
        self._p_max = (self.vehicle.evt_efficiency * self.vehicle.engine_max_power_w
                       + self.vehicle.motor_max_power_w)
        self.online = config.online_model
        self.obs_dim = len(OBS_NAMES) + (len(ONLINE_OBS_NAMES) if self.online else 0)
        self.obs_low = np.zeros(self.obs_dim, dtype=np.float32)
        self.obs_low[OBS_NAMES.index("tractive_force")] = -1.0
        if self.online:
            self.obs_low[len(OBS_NAMES) + 1] = -1.0
        self.obs_high = np.ones(self.obs_dim, dtype=np.float32)
        self._obs_low_list = self.obs_low.astype(float).tolist()
        self._obs_high_list = self.obs_high.astype(float).tolist()
        self._preview_m = np.array(PREVIEW_DISTANCES_M)
        self.rngs: list[np.random.Generator | None] = [None] * n
        self._stepper = SpeedStepper(n, self.vehicle)
        self.guard_shortcut = True
        """Skip the stop guard for cars it provably leaves alone in a period (off: the
        reference per-sample guard everywhere; same results)."""
        self._road = None
        if self.closed_form:
            if kernel.available():
                self._road = kernel.make_road(self)
            else:
                kernel.warn_unavailable()
        self.use_kernel = self._road is not None
        """Run the periods of Koopman seats in the compiled kernel (:mod:`koopenv.envs.kernel`;
        off: the numpy reference path; same results)."""
        self._plain = not config.drift and not config.online_model
        self._mask_one = np.ones(1, dtype=bool)
        self._limit_starts_list = [float(x.start_m) for x in self.route.speed_limits]
        self._limit_values_list = [float(x.limit_mps) for x in self.route.speed_limits]
        self._turns = [(float(x.position_m), float(x.max_speed_mps)) for x in self.route.turns]
        self._zeros = np.zeros(n)
        self._full_dt = np.full((n, self.k), self.dt)
        self._full_dt.setflags(write=False)
        self._alloc()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_road"] = None  # compiled tables: rebuilt on unpickling
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.closed_form and kernel.available():
            self._road = kernel.make_road(self)
        self.use_kernel = self.use_kernel and self._road is not None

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

        Draws, in order: the signal-clock start, the population driver, the drift spell.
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
        mask = np.zeros(self.n, dtype=bool)
        mask[i] = True
        self.guard.reset(mask)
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
        look = s + np.maximum(v, PREVIEW_MIN_SPEED_MPS) * self.cfg.preview_s
        return np.asarray(self.profile.speed_at(look), dtype=float)

    def reference_advisory(self) -> FloatArray:
        """The DP reference of every env now [m/s]: the profile read ``preview_s`` ahead,
        what offset 0 shows."""
        return self._base_advisory(self.s, self.v)

    def advisory(self, action: FloatArray) -> FloatArray:
        """Displayed advisory [m/s] for actions in [-1, 1] at the current states."""
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        cap = np.asarray(self.route.speed_cap_at(self.s), dtype=float)
        if self.cfg.action_mode == "absolute":
            return 0.5 * (a + 1.0) * cap
        base = self._base_advisory(self.s, self.v)
        return np.clip(base + a * self.cfg.offset_range_mps, 0.0, cap)

    # ------------------------------------------------------------------------------ step
    def step(self, action: FloatArray, mask: NDArray[np.bool_]) -> StepResult:
        """Advance the envs in ``mask`` by one decision period.

        :param action: (N,) actions in [-1, 1] (others ignored)
        :param mask: (N,) envs to step
        """
        cfg = self.cfg
        if self.n == 1 and self.use_kernel and self._plain and mask[0]:
            return self._step_single(float(action[0]))
        v_adv = np.where(mask, self.advisory(action), self.v_adv)
        self.v_adv = v_adv
        u_seen = self._taken(self._perceived(v_adv, mask))
        if self.use_kernel:
            vs, fs, trace_dt, sums = self._period_kernel(u_seen, v_adv, mask)
            energy = PeriodEnergy(fuel_g=sums[:, 0], batt_j=sums[:, 1], eqf_g=sums[:, 2],
                                  dsoc=sums[:, 3], ice_s=sums[:, 4])
            self._red_step, self._stop_step, self._speed_step = sums[:, 5], sums[:, 6], sums[:, 7]
            self.n_red += self._red_step.astype(np.int64)
            self.n_stop += self._stop_step.astype(np.int64)
            self.speeding_s += self._speed_step
            dt_used, gap = sums[:, 8], sums[:, 9]
        else:
            f_plan = self._plan(u_seen, mask)
            trace_f, trace_v, trace_dt, vs, fs = self._integrate(f_plan, u_seen, mask)
            energy = period_energy(trace_f, trace_v, trace_dt, self.soc, self.vehicle,
                                   DP_EQUIVALENCE_FACTOR)
            dt_used = trace_dt.sum(axis=1)
            gap = np.sum(np.abs(vs[:, 1:] - v_adv[:, None]) * trace_dt, axis=1)
        self.last_period = (vs, fs, trace_dt)
        """Speeds [m/s] and forces [N] at the K + 1 sample instants of the last period, and
        the K sample durations [s] (0 after an arrival), (N, K + 1), (N, K + 1), (N, K)."""
        self.soc = np.clip(self.soc + energy.dsoc, 0.0, 1.0)
        self.fuel_g += energy.fuel_g
        self.batt_j += energy.batt_j
        self.eqf_g += energy.eqf_g
        self.ice_s += energy.ice_s
        stage = cfg.gamma * energy.eqf_g / self.mdot_norm + (1.0 - cfg.gamma) * dt_used
        red = self._red_step
        stop = self._stop_step
        speeding = self._speed_step
        terms = {"stage_cost": -stage, "red_light": -cfg.red_light_penalty * red,
                 "stop_sign": -cfg.stop_sign_penalty * stop,
                 "speeding": -cfg.speeding_penalty * speeding}
        reward = terms["stage_cost"] + terms["red_light"] + terms["stop_sign"] + terms["speeding"]
        reward = np.where(mask, reward, 0.0)
        self.cost += np.where(mask, stage, 0.0)
        self.compliance = np.where(mask, gap / np.maximum(dt_used, 1e-9), self.compliance)
        if self.online:
            self._update_online(vs, fs, v_adv, dt_used, mask)
        terminated = mask & self.arrived
        over = vs.max(axis=1) - self._recent_limit[np.minimum(
            self.s.astype(np.int64), self._recent_limit.size - 1)]
        self._flag_runaway(mask & ~terminated & (over > RUNAWAY_MARGIN_MPS))
        truncated = mask & ~terminated & ((self.t >= cfg.max_time_s - 1e-9) | self.runaway)
        return StepResult(reward=reward, terminated=terminated, truncated=truncated,
                          terms=terms)

    def _trailing_max_limit(self, lookback_m: float) -> FloatArray:
        """Per whole metre ``m`` of the route, the highest posted limit on ``[m - lookback_m,
        m + 1)`` [m/s]."""
        out = self._grid_limit.copy()
        starts = [seg.start_m for seg in self.route.speed_limits] + [self.length]
        for seg, end in zip(self.route.speed_limits, starts[1:], strict=True):
            lo, hi = int(math.floor(seg.start_m)), int(math.ceil(end + lookback_m))
            out[lo:hi + 1] = np.maximum(out[lo:hi + 1], seg.limit_mps)
        return out

    def _flag_runaway(self, rows: NDArray[np.bool_]) -> None:
        """Flag the rows whose driver ran away this period; warn once per fleet."""
        if not rows.any():
            return
        self.runaway |= rows
        if not self._warned_runaway:
            self._warned_runaway = True
            i = int(np.flatnonzero(rows)[0])
            warnings.warn(f"seated driver {self.info(i)['driver']!r} reached "
                          f"{self.v[i]:.1f} m/s, more than the limit + "
                          f"{RUNAWAY_MARGIN_MPS:.1f} m/s (15 mph), at {self.s[i]:.0f} m: a "
                          "model outside the states it was fitted on; the episode is "
                          "truncated (info['runaway'])", RunawayWarning, stacklevel=4)

    def _step_single(self, action: float) -> StepResult:
        """:meth:`step` of a fleet of one Koopman seat (no drift, no online model): the period
        in the kernel, the bookkeeping on Python floats, in the batched path's order (so the
        same bits; a test checks it)."""
        cfg = self.cfg
        s, v = float(self.s[0]), float(self.v[0])
        a = -1.0 if action < -1.0 else (1.0 if action > 1.0 else action)
        cap = self._cap_at(s)
        if cfg.action_mode == "absolute":
            v_adv = 0.5 * (a + 1.0) * cap
        else:
            look = s + (v if v > PREVIEW_MIN_SPEED_MPS else PREVIEW_MIN_SPEED_MPS) * cfg.preview_s
            base = float(self.profile.speed_at(np.array([look]))[0])
            v_adv = min(max(base + a * cfg.offset_range_mps, 0.0), cap)
        self.v_adv[0] = v_adv
        u = self.v_adv
        if self.mapped[0]:  # perceived_cap on Python floats (the same comparisons)
            ahead = s + (v if v > CAP_LOOKAHEAD_MIN_SPEED_MPS
                         else CAP_LOOKAHEAD_MIN_SPEED_MPS) * CAP_LOOKAHEAD_S
            seen = min(cap, self._cap_at(ahead))
            u = np.array([take_advice(v_adv, seen, self.advice_params[0])])
        vs, fs, trace_dt, sums = self._period_kernel(u, self.v_adv, self._mask_one)
        self.last_period = (vs, fs, trace_dt)
        fuel, batt, eqf, dsoc, ice, red, stop, speeding, dt_used, gap = sums[0].tolist()
        soc = float(self.soc[0]) + dsoc
        self.soc[0] = min(max(soc, 0.0), 1.0)
        self.fuel_g[0] += fuel
        self.batt_j[0] += batt
        self.eqf_g[0] += eqf
        self.ice_s[0] += ice
        self.n_red[0] += int(red)
        self.n_stop[0] += int(stop)
        self.speeding_s[0] += speeding
        stage = cfg.gamma * eqf / self.mdot_norm + (1.0 - cfg.gamma) * dt_used
        terms = (-stage, -cfg.red_light_penalty * red, -cfg.stop_sign_penalty * stop,
                 -cfg.speeding_penalty * speeding)
        reward = terms[0] + terms[1] + terms[2] + terms[3]
        self.cost[0] += stage
        self.compliance[0] = gap / (dt_used if dt_used > 1e-9 else 1e-9)
        terminated = bool(self.arrived[0])
        recent = self._recent_limit_list
        over = float(vs[0].max()) - recent[min(int(self.s[0]), len(recent) - 1)]
        if not terminated and over > RUNAWAY_MARGIN_MPS:
            self._flag_runaway(self._mask_one)
        truncated = not terminated and (float(self.t[0]) >= cfg.max_time_s - 1e-9
                                        or bool(self.runaway[0]))
        keys = ("stage_cost", "red_light", "stop_sign", "speeding")
        return StepResult(reward=np.array([reward]), terminated=np.array([terminated]),
                          truncated=np.array([truncated]),
                          terms={k: np.array([x]) for k, x in zip(keys, terms, strict=True)})

    def limit_at(self, s: float) -> float:
        """``route.speed_limit_at(s)`` on a Python float [m/s]."""
        values = self._limit_values_list
        i = bisect.bisect_right(self._limit_starts_list, s) - 1
        return values[0 if i < 0 else (i if i < len(values) else len(values) - 1)]

    def _cap_at(self, s: float) -> float:
        """``route.speed_cap_at(s)`` on a Python float (same comparisons)."""
        cap = self.limit_at(s)
        for pos, top in self._turns:
            if abs(s - pos) <= TURN_ZONE_HALF_M and top < cap:
                cap = top
        return cap

    def _perceived(self, v_adv: FloatArray, mask: NDArray[np.bool_]) -> FloatArray:
        if not self.cfg.drift:
            return v_adv
        attending = ~((self.t >= self.drift_t0) & (self.t < self.drift_t1))
        self.w = np.where(mask, attention_weight(self.w, attending.astype(float),
                                                 self.cfg.decision_period_s), self.w)
        own = self.drift_rho * np.asarray(self.route.speed_cap_at(self.s), dtype=float)
        return self.w * v_adv + (1.0 - self.w) * own

    def _taken(self, u_seen: FloatArray) -> FloatArray:
        """The advice the seated models take (their advice maps; others as seen)."""
        if not self.closed_form or not self.mapped.any():
            return u_seen
        cap = perceived_cap(self.route, self.s, self.v)
        return np.where(self.mapped, take_advice(u_seen, cap, self.advice_params), u_seen)

    def _plan(self, u_seen: FloatArray, mask: NDArray[np.bool_]) -> FloatArray | None:
        if not self.closed_form:
            return None
        psi = self.template.lift_scaled(self.v, self.f)
        kt = self.template
        # rows @ psi_0, summed over the observables in order (as the compiled kernel does)
        acc = self.rows[:, :, 0] * psi[:, 0:1]
        for j in range(1, psi.shape[1]):
            acc = acc + self.rows[:, :, j] * psi[:, j:j + 1]
        return (acc + (u_seen * kt.inv_sv)[:, None] * self.gains) * kt.sf

    def _period_kernel(self, u_seen: FloatArray, v_adv: FloatArray, mask: NDArray[np.bool_]):
        """One period of the closed-form seats in the compiled kernel, state updated in place.

        :return: ``(vs, fs, trace_dt, sums)``: speeds and forces at the K + 1 sample
            instants, sample durations, and the per-car sums of
            :data:`koopenv.envs.kernel.SUM_FIELDS`
        """
        n, k, g = self.n, self.k, self.guard
        vs, fs = np.empty((n, k + 1)), np.empty((n, k + 1))
        dts, sums = np.empty((n, k)), np.empty((n, len(kernel.SUM_FIELDS)))
        crossed = self._road.step(mask, u_seen, v_adv, self.rows, self.gains, self.s, self.v,
                                  self.f, self.t, self.clock, self.soc, self.arrived,
                                  g.stop_idx, g.light_idx, g.dwell, g.dwell_required,
                                  g.decision, self.guarded, vs, fs, dts, sums)
        if crossed:
            g.gather_light()
        return vs, fs, dts, sums

    def _integrate(self, f_plan, u_seen, mask):
        """The sample loop: commands, guard, vehicle, lines crossed, speeding.

        Arrays are (K, N) inside the loop (a sample is a contiguous row). The stop guard runs
        only on the cars it can affect within the period (:meth:`_guard_idle`); the others'
        guard state is advanced in closed form at the end. Speeding is integrated after the
        loop from the recorded samples, in the same order.
        """
        n, k, dt = self.n, self.k, self.dt
        active = mask & ~self.arrived
        all_active = bool(active.all())
        plan = None if f_plan is None else np.ascontiguousarray(f_plan.T)
        f_hi = (np.full(n, self._f_adh) if plan is None else
                np.minimum(np.maximum(f_plan.max(axis=1), self._f_min), self._f_adh))
        v_max, reach = self._period_bounds(f_hi)
        idle = (self._guard_idle(v_max, reach, f_hi) if self.guard_shortcut
                else np.zeros(n, dtype=bool))
        rows = np.flatnonzero(~idle)
        guard = self.guard.take(rows) if rows.size else None
        guarded_rows = self.guarded[rows]
        all_guarded = bool(guarded_rows.all())
        clock_rows = self.clock[rows]
        stop_rows = np.zeros(rows.size)
        red_rows = np.zeros(rows.size)
        ends = np.flatnonzero(active & (self.s + reach >= self.length - FINISH_ZONE_M - 1e-6))
        hill = self._on_hill(reach)
        zero = self._zeros
        vs_t = np.empty((k + 1, n))
        fs_t = np.empty((k + 1, n))
        s_t = np.empty((k, n))
        dt_t = None if all_active else np.empty((k, n))
        vs_t[0] = self.v
        fs_t[0] = self.f
        stepper = self._stepper
        half_dt = 0.5 * dt
        s, v, f, t = self.s, self.v, self.f, self.t.copy()
        for j in range(k):
            fg = self._grade_force(s) if hill else zero
            if plan is not None:
                f_cmd = plan[j]
            else:
                self.s, self.v, self.f = s, v, f
                f_cmd = self._generic_commands(u_seen, active, t + self.clock)
            # what the car can deliver (koopenv.drivers.human.vehicle_force_limits_n)
            f_top = np.maximum(v, 1e-3)
            np.divide(self._p_max, f_top, out=f_top)
            np.minimum(f_top, self._f_adh, out=f_top)
            f_cmd = np.clip(f_cmd, self._f_min, f_top)
            dts = dt if all_active else np.where(active, dt, 0.0)
            if guard is not None:
                s_r, v_r = s[rows], v[rows]
                t_sig = t[rows] + clock_rows
                floor, cap = guard.force_limits(
                    s_r, v_r, zero[:rows.size] if fg is zero else fg[rows], t_sig,
                    dts if all_active else dts[rows])
                f_r = f_cmd[rows]
                held = np.minimum(np.maximum(f_r, floor), cap)
                f_cmd[rows] = held if all_guarded else np.where(guarded_rows, held, f_r)
            v_new = stepper.step(v, f_cmd - fg if fg is not zero else f_cmd, dt)
            s_new = v + v_new
            np.multiply(s_new, half_dt, out=s_new)
            np.add(s_new, s, out=s_new)
            if all_active:
                f_new = f_cmd
            else:
                v_new = np.where(active, v_new, v)
                s_new = np.where(active, s_new, s)
                f_new = np.where(active, f_cmd, f)
                dt_t[j] = dts
            if guard is not None:
                ran_stop, ran_red = guard.passed(s_r, s_new[rows], t_sig + dt)
                act_r = True if all_active else active[rows]
                stop_rows += ran_stop & act_r
                red_rows += ran_red & act_r
            s_t[j] = s
            vs_t[j + 1] = v_new
            fs_t[j + 1] = f_new
            if j == k - 1:
                self._settle_idle_guard(idle, t)
            s, v, f = s_new, v_new, f_new
            t += dts
            if ends.size:
                s_e, v_e = s_new[ends], v_new[ends]
                now = active[ends] & ((s_e >= self.length)
                                      | ((s_e >= self.length - FINISH_ZONE_M)
                                         & (v_e < STOPPED_MPS)))
                if now.any():
                    self.arrived[ends[now]] = True
                    active = active.copy()
                    active[ends[now]] = False
                    if all_active:  # every car drove the samples so far
                        dt_t = np.empty((k, n))
                        dt_t[:j + 1] = dt
                    all_active = False
        self.s, self.v, self.f, self.t = s, v, f, t
        if guard is not None:
            self.guard.put(rows, guard)
        self._stop_step = np.zeros(n)
        self._red_step = np.zeros(n)
        self._stop_step[rows] = stop_rows
        self._red_step[rows] = red_rows
        vs = np.ascontiguousarray(vs_t.T)
        fs = np.ascontiguousarray(fs_t.T)
        trace_v = vs[:, :-1] + vs[:, 1:]
        np.multiply(trace_v, 0.5, out=trace_v)
        trace_dt = self._full_dt if dt_t is None else np.ascontiguousarray(dt_t.T)
        self._speed_step = self._speeding(s_t, vs_t, dt if dt_t is None else dt_t)
        self.n_red += self._red_step.astype(np.int64)
        self.n_stop += self._stop_step.astype(np.int64)
        self.speeding_s += self._speed_step
        return fs[:, 1:], trace_v, trace_dt, vs, fs

    def _period_bounds(self, f_hi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Upper bounds on each car's speed [m/s] and distance driven [m] over the period.

        Every RK4 stage slope is at most ``(F - m g sin(theta)) / m_eff`` (the road load is
        positive), so ``v`` grows by at most ``dt max(F_hi - F_g,min, 0) / m_eff`` a sample;
        small margins cover rounding.

        :param f_hi: largest force command of each car in the period [N]
        """
        period = self.k * self.dt
        a_max = np.maximum(f_hi - self._fg_min, 0.0) * (1.0 / self.vehicle.m_eff_kg)
        v_max = self.v + period * a_max
        v_max = v_max * (1.0 + 1e-12) + 1e-6
        return v_max, period * v_max + 1e-6

    def _period_min_speed(self, v_max: FloatArray) -> FloatArray:
        """Lower bound on each car's speed over the period [m/s]: no RK4 stage slope is below
        ``(F_min - F_rl(v_max) - F_g,max) / m_eff`` (the command is clipped at ``F_min``, the
        stage speeds stay below ``v_max``)."""
        veh = self.vehicle
        f_rl = veh.road_load_a_n + v_max * (veh.road_load_b_n_per_mps
                                            + veh.road_load_c_n_per_mps2 * v_max)
        a_lo = (self._f_min - f_rl - self._fg_max) / veh.m_eff_kg
        return self.v + self.k * self.dt * a_lo - 1e-6

    def _guard_idle(self, v_max: FloatArray, reach: FloatArray,
                    f_hi: FloatArray) -> NDArray[np.bool_]:
        """Cars whose stop guard provably does nothing this period but flip the light
        decision with the phase: no stop zone or line within reach, the car too fast for the creep
        floor throughout, the next light far
        enough that stopping at yellow is always possible, no go-decision pending, and (for
        guarded seats) the braking envelope's force above any command.

        The cap bound: with ``d >= d_min``, ``a >= k (sqrt(2 b d_min) - v_max) - b`` and
        ``F_rl >= 0``, so ``cap >= m_eff a + F_g,min``.
        """
        g, p = self.guard, self.guard.p
        base = self.s + reach + p.standoff_m
        d_stop = g.stop_pos[g.stop_idx] - base
        d_light = g.light_pos[g.light_idx] - base
        idle = (d_stop > STOP_ZONE_M + 1e-6) & (d_light > 1e-6) & (g.decision != 2)
        idle &= self._period_min_speed(v_max) > CREEP_SPEED_MPS + 1e-6  # no creep floor
        idle &= v_max * v_max < 2.0 * p.yellow_stop_decel_mps2 * d_light - 1e-6
        with np.errstate(invalid="ignore"):
            d_min = np.minimum(d_stop, d_light)
            a_lo = (p.envelope_gain_per_s * (np.sqrt(2.0 * p.stop_decel_mps2 * d_min) - v_max)
                    - p.stop_decel_mps2)
            cap_lo = self.vehicle.m_eff_kg * a_lo + self._fg_min
        idle &= ~self.guarded | (cap_lo > f_hi + 1.0)
        return idle

    def _settle_idle_guard(self, idle: NDArray[np.bool_], t_last: FloatArray) -> None:
        """Guard state of the idle cars after the period: no dwell, and (stopping at yellow
        being possible throughout) the decision 'stop' exactly while the light is not green,
        i.e. as the phase of the last sample says."""
        if not idle.any():
            return
        g = self.guard
        phase = g.phase_only(t_last + self.clock)
        g.dwell = np.where(idle, 0.0, g.dwell)
        g.decision = np.where(idle, phase != 0, g.decision).astype(np.int8)

    def _on_hill(self, reach: FloatArray) -> bool:
        """Whether any car may be where the grade is not zero this period."""
        if self._grade_flat:
            return False
        lo, hi = self._hill_span
        return bool(np.any((self.s + reach >= lo) & (self.s <= hi)))

    def _grade_force(self, s: FloatArray) -> FloatArray:
        """``m g sin(theta)`` at ``s`` (grade from the 1 m table; as grade_force_n)."""
        g = self._grade_of(s)
        return self._mg * g / np.sqrt(1.0 + g * g)

    def _speeding(self, s_t: FloatArray, vs_t: FloatArray, dts) -> FloatArray:
        """Integral of the speed above limit + tolerance over the period, per car [m]."""
        idx = s_t.astype(np.int64)
        np.clip(idx, 0, self._grid_limit.size - 1, out=idx)
        limit = self._grid_limit[idx]
        excess = vs_t[:-1] + vs_t[1:]
        np.multiply(excess, 0.5, out=excess)
        np.subtract(excess, limit, out=excess)
        np.subtract(excess, self.cfg.speeding_tolerance_mps, out=excess)
        np.maximum(excess, 0.0, out=excess)
        np.multiply(excess, dts, out=excess)
        total = np.zeros(self.n)
        for row in excess:  # sample by sample, as accumulated in the loop
            total += row
        return total

    def _grade_of(self, s: FloatArray) -> FloatArray:
        """Grade at ``s`` from the 1 m table (same arithmetic as the scalar path)."""
        i = np.clip(s.astype(np.int64), 0, self._grade_tab.size - 1)
        return self._grade_tab[i] + (s - i) * self._grade_slope[i]

    def _generic_commands(self, u_seen, active, t_sig) -> FloatArray:
        """Every row's command from the sample-by-sample seat, in one call (the others keep
        their force)."""
        road = self.sensor.sense(t_sig, self.s, self.v)
        return np.where(active, self.batch.step(u_seen, road, active), self.f)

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
    def observe(self, rng_noise: bool = True) -> NDArray[np.float32]:
        """Observations of all envs, (N, obs_dim) float32 within the bounds."""
        if self.n == 1 and not self.online:
            return self._observe_single()[None, :]
        s, v = self.s, self.v
        lim = self._grid_limit[np.clip(s.astype(np.int64), 0, self._grid_limit.size - 1)]
        nxt_pos, nxt_lim = self.route.next_speed_limit(s)
        g = self.guard
        d_stop = g.stop_pos[g.stop_idx] - s
        d_light = g.light_pos[g.light_idx] - s
        phase, ttc = g.phase(self.t + self.clock)
        dp = np.asarray(self.profile.speed_at(s[:, None] + np.array(PREVIEW_DISTANCES_M)))
        v_obs = v
        if self.cfg.obs_noise_mps > 0:
            v_obs = v + self.cfg.obs_noise_mps * self._noise()
        cols = [s / self.length, v_obs / V_SCALE_MPS, self.f / F_SCALE_N, self.soc,
                lim / V_SCALE_MPS, nxt_lim / V_SCALE_MPS, (nxt_pos - s) / D_SCALE_M,
                d_stop / D_SCALE_M, d_light / D_SCALE_M, (phase == 0) * 1.0,
                (phase == 1) * 1.0, (phase == 2) * 1.0, ttc / T_SCALE_S]
        cols += [dp[:, j] / V_SCALE_MPS for j in range(dp.shape[1])]
        cols += [self.v_adv / V_SCALE_MPS, self.t / self.cfg.max_time_s]
        if self.online:
            cols += [self.pred_v / V_SCALE_MPS, self.pred_f / F_SCALE_N,
                     np.sqrt(self.err2) / ERR_SCALE_MPS]
        obs = np.stack(cols, axis=1)
        obs = np.nan_to_num(obs, nan=0.0, posinf=1.0, neginf=-1.0)
        return np.clip(obs, self.obs_low, self.obs_high).astype(np.float32)

    def _observe_single(self) -> NDArray[np.float32]:
        """:meth:`observe` of a fleet of one on Python floats (same operations)."""
        s, v, t = float(self.s[0]), float(self.v[0]), float(self.t[0])
        idx = int(s)
        limits = self._limit_list
        lim = limits[0 if idx < 0 else (idx if idx < len(limits) else len(limits) - 1)]
        nxt_pos, nxt_lim = self._next_limit(s)
        g = self.guard
        stop_pos, light_pos, cycle, green, yellow, offset = self._guard_tables()
        si, li = int(g.stop_idx[0]), int(g.light_idx[0])
        phase, ttc = _light_phase(li, t + float(self.clock[0]), g.n_lights, cycle, green,
                                  yellow, offset)
        dp = self.profile.speed_at(s + self._preview_m).tolist()
        v_obs = v
        if self.cfg.obs_noise_mps > 0:
            rng = self.rngs[0]
            v_obs = v + self.cfg.obs_noise_mps * (rng.standard_normal() if rng is not None
                                                  else 0.0)
        cols = [s / self.length, v_obs / V_SCALE_MPS, float(self.f[0]) / F_SCALE_N,
                float(self.soc[0]), lim / V_SCALE_MPS, nxt_lim / V_SCALE_MPS,
                (nxt_pos - s) / D_SCALE_M, (stop_pos[si] - s) / D_SCALE_M,
                (light_pos[li] - s) / D_SCALE_M, 1.0 if phase == 0 else 0.0,
                1.0 if phase == 1 else 0.0, 1.0 if phase == 2 else 0.0, ttc / T_SCALE_S]
        cols += [x / V_SCALE_MPS for x in dp]
        cols += [float(self.v_adv[0]) / V_SCALE_MPS, t / self.cfg.max_time_s]
        low, high = self._obs_low_list, self._obs_high_list
        for i, x in enumerate(cols):  # nan_to_num, then clip to the bounds
            if x != x:
                x = 0.0
            x = low[i] if x < low[i] else (high[i] if x > high[i] else x)
            cols[i] = x
        return np.array(cols, dtype=np.float32)

    def _next_limit(self, s: float) -> tuple[float, float]:
        """``route.next_speed_limit(s)`` on a Python float."""
        starts, values = self._limit_starts_list, self._limit_values_list
        i = bisect.bisect_right(starts, s) - 1
        i = (0 if i < 0 else (i if i < len(values) else len(values) - 1)) + 1
        if s < 0.0:
            i = 0
        return ((starts[i], values[i]) if i < len(starts) else (math.inf, values[-1]))

    def _guard_tables(self) -> tuple[list[float], ...]:
        """The guard's line positions and light timings as lists (for the float paths)."""
        if not hasattr(self, "_guard_lists"):
            g = self.guard
            self._guard_lists = tuple(x.tolist() for x in (g.stop_pos, g.light_pos, g.cycle,
                                                            g.green, g.yellow, g.offset))
        return self._guard_lists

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

    def info(self, i: int, terms: dict[str, FloatArray] | None = None) -> dict:
        """The info dict of env ``i``."""
        zero = {"stage_cost": 0.0, "red_light": 0.0, "stop_sign": 0.0, "speeding": 0.0}
        rewards = zero if terms is None else {k: float(val[i]) for k, val in terms.items()}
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
                           "speeding_excess_m": float(self.speeding_s[i])},
            "runaway": bool(self.runaway[i]),
            "driver": getattr(self.seats[i], "name", "custom") if not isinstance(
                self.seats[i], PopulationSeat) else self.seats[i].current.name,
        }
