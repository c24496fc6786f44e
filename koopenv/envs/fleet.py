"""The batched simulation behind both envs: N cars on one route, one decision period a step.

:class:`Fleet` holds the state of N independent episodes as arrays and advances those in a
mask by one decision period (``K`` samples of 0.025 s): advisory from the action, the seated
driver's force commands (closed form for Koopman seats, sample by sample otherwise), the stop
guard, the vehicle model (:mod:`koopenv.envs.physics`), violations, energy, reward and
observation. :class:`~koopenv.envs.speed_advisory.SpeedAdvisoryEnv` is a fleet of one (with a
scalar fast path for Koopman seats) and
:class:`~koopenv.envs.vector.SpeedAdvisoryVectorEnv` a fleet of N; every episode draws its
randomness from its own Generator, so env ``i`` of a fleet seeded ``seed + i`` is the single
env seeded ``seed + i``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from koopenv.advisory import DP_EQUIVALENCE_FACTOR
from koopenv.envs import models
from koopenv.envs.config import EnvConfig
from koopenv.envs.physics import DT_S, period_energy, step_speed_scalar
from koopenv.envs.seats import (
    STOP_ZONE_M,
    STOPPED_MPS,
    GuardParams,
    KoopmanSeat,
    PopulationSeat,
    StopGuard,
    attention_weight,
    make_seat,
    road_sensor,
)
from koopenv.vehicle import PACIFICA_HYBRID, grade_force_n, step_speed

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
DRIFT_SPEED_RATIO = (1.05, 1.25)
"""Range of the own speed an inattentive driver drifts to, as a fraction of the speed cap
[-] (the paper's driver 18 drifts to a higher speed)."""

OBS_NAMES = ("position", "speed", "tractive_force", "soc", "limit", "next_limit",
             "next_limit_distance", "stop_distance", "light_distance", "light_green",
             "light_yellow", "light_red", "light_time_to_change", "dp_0m", "dp_50m", "dp_100m",
             "dp_200m", "dp_400m", "last_advisory", "elapsed")
ONLINE_OBS_NAMES = ("model_speed_prediction", "model_force_prediction", "model_recent_error")


@dataclass
class StepResult:
    """Outputs of :meth:`Fleet.step` for the stepped envs (arrays over all N)."""

    reward: FloatArray
    terminated: NDArray[np.bool_]
    truncated: NDArray[np.bool_]
    terms: dict[str, FloatArray]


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
        self.rngs: list[np.random.Generator | None] = [None] * n
        self._alloc()

    # ------------------------------------------------------------------------------ set-up
    def _build_seats(self) -> None:
        cfg = self.cfg
        kw = dict(k_steps=self.k, dt=self.dt, route=self.route, vehicle=self.vehicle,
                  study_seed=cfg.study_seed)
        first = make_seat(cfg.driver, **kw)
        self.closed_form = bool(getattr(first, "closed_form", False))
        if isinstance(first, PopulationSeat):
            self.seats = [first] + [PopulationSeat(first.seats) for _ in range(self.n - 1)]
        elif isinstance(first, KoopmanSeat):
            self.seats = [first] * self.n  # stateless: shared
        else:
            self.seats = [first] + [make_seat(cfg.driver, **kw) for _ in range(self.n - 1)]
        self.guarded = np.array([bool(getattr(s, "guarded", True)) for s in self.seats])
        if self.closed_form:
            kseat = first.seats[0] if isinstance(first, PopulationSeat) else first
            self.template = kseat
            n_obs = kseat.force_rows.shape[1]
            self.rows = np.zeros((self.n, self.k, n_obs))
            self.gains = np.zeros((self.n, self.k))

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
        self.pred_v = z(n)
        self.pred_f = z(n)
        self.err2 = z(n)
        self.rls: list = [None] * n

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
            seat.reset(0.0, 0.0, rng)
        if kseat is not None:
            self.rows[i] = kseat.force_rows
            self.gains[i] = kseat.force_gain
        if cfg.drift:
            self.drift_t0[i] = rng.uniform(*cfg.drift_start_s)
            self.drift_t1[i] = self.drift_t0[i] + rng.uniform(*cfg.drift_duration_s)
            self.drift_rho[i] = rng.uniform(*DRIFT_SPEED_RATIO)
        self.w[i] = 1.0
        self.n_red[i] = self.n_stop[i] = 0
        self.speeding_s[i] = self.cost[i] = self.compliance[i] = self.ice_s[i] = 0.0
        self.arrived[i] = False
        mask = np.zeros(self.n, dtype=bool)
        mask[i] = True
        self.guard.reset(mask)
        self.v_adv[i] = self._base_advisory(self.s[i:i + 1], self.v[i:i + 1])[0]
        if self.online:
            self._reset_online(i)

    def _reset_online(self, i: int) -> None:
        from koopenv.drivers.rls import RLSKoopman

        model = models.koopman_population(self.route, self.cfg.study_seed)
        self.rls[i] = RLSKoopman(model, forgetting=self.cfg.rls_forgetting, update_every_s=1.0,
                                 dt=self.dt)
        self.err2[i] = 0.0
        self.pred_v[i], self.pred_f[i] = self._predict(i, self.v_adv[i])

    # ------------------------------------------------------------------------------ action
    def _base_advisory(self, s: FloatArray, v: FloatArray) -> FloatArray:
        look = s + np.maximum(v, PREVIEW_MIN_SPEED_MPS) * self.cfg.preview_s
        return np.asarray(self.profile.speed_at(look), dtype=float)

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
        v_adv = np.where(mask, self.advisory(action), self.v_adv)
        self.v_adv = v_adv
        u_seen = self._perceived(v_adv, mask)
        x_start = np.stack([self.v, self.f], axis=1)
        s0 = self.s.copy()
        f_plan = self._plan(u_seen, mask)
        trace_f, trace_v, trace_dt, vs, fs = self._integrate(f_plan, u_seen, mask)
        energy = period_energy(trace_f, trace_v, trace_dt, self.soc, self.vehicle,
                               DP_EQUIVALENCE_FACTOR)
        dt_used = trace_dt.sum(axis=1)
        self._last_dt = trace_dt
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
        gap = np.sum(np.abs(vs[:, 1:] - v_adv[:, None]) * trace_dt, axis=1)
        self.compliance = np.where(mask, gap / np.maximum(dt_used, 1e-9), self.compliance)
        if self.online:
            self._update_online(x_start, vs, fs, v_adv, mask, s0)
        terminated = mask & self.arrived
        truncated = mask & ~terminated & (self.t >= cfg.max_time_s - 1e-9)
        return StepResult(reward=reward, terminated=terminated, truncated=truncated,
                          terms=terms)

    def _perceived(self, v_adv: FloatArray, mask: NDArray[np.bool_]) -> FloatArray:
        if not self.cfg.drift:
            return v_adv
        attending = ~((self.t >= self.drift_t0) & (self.t < self.drift_t1))
        self.w = np.where(mask, attention_weight(self.w, attending.astype(float),
                                                 self.cfg.decision_period_s), self.w)
        own = self.drift_rho * np.asarray(self.route.speed_cap_at(self.s), dtype=float)
        return self.w * v_adv + (1.0 - self.w) * own

    def _plan(self, u_seen: FloatArray, mask: NDArray[np.bool_]) -> FloatArray | None:
        if not self.closed_form:
            return None
        psi = self.template.lift_scaled(self.v, self.f)
        kt = self.template
        return (np.einsum("nkj,nj->nk", self.rows, psi)
                + (u_seen * kt.inv_sv)[:, None] * self.gains) * kt.sf

    def _integrate(self, f_plan, u_seen, mask):
        """The sample loop: commands, guard, vehicle, lines crossed, speeding."""
        if self.n == 1 and f_plan is not None:
            return self._integrate_scalar(f_plan, bool(mask[0]))
        n, k, dt = self.n, self.k, self.dt
        veh = self.vehicle
        trace_f = np.zeros((n, k))
        trace_v = np.zeros((n, k))
        trace_dt = np.zeros((n, k))
        vs = np.zeros((n, k + 1))
        fs = np.zeros((n, k + 1))
        vs[:, 0] = self.v
        fs[:, 0] = self.f
        self._red_step = np.zeros(n)
        self._stop_step = np.zeros(n)
        self._speed_step = np.zeros(n)
        active = mask & ~self.arrived
        tol = self.cfg.speeding_tolerance_mps
        guarded = self.guarded
        for j in range(k):
            s, v = self.s, self.v
            grade = np.zeros(n) if self._grade_flat else self._grade_of(s)
            fg = grade_force_n(grade, veh)
            t_sig = self.t + self.clock
            if f_plan is not None:
                f_cmd = f_plan[:, j]
            else:
                f_cmd = self._generic_commands(u_seen, active, t_sig)
            # what the car can deliver (koopenv.drivers.human.vehicle_force_limits_n)
            f_cmd = np.clip(f_cmd, self._f_min, np.minimum(self._f_adh,
                                                             self._p_max / np.maximum(v, 1e-3)))
            cap = self.guard.force_cap(s, v, fg, t_sig, np.where(active, dt, 0.0))
            f_cmd = np.where(guarded, np.minimum(f_cmd, cap), f_cmd)
            v_new = step_speed(v, f_cmd, grade, dt, veh)
            s_new = s + 0.5 * dt * (v + v_new)
            v_new = np.where(active, v_new, v)
            s_new = np.where(active, s_new, s)
            f_new = np.where(active, f_cmd, self.f)
            ran_stop, ran_red = self.guard.passed(s, s_new, t_sig + dt)
            self._stop_step += ran_stop & active
            self._red_step += ran_red & active
            limit = self._grid_limit[np.clip(s.astype(np.int64), 0, self._grid_limit.size - 1)]
            dts = np.where(active, dt, 0.0)
            self._speed_step += np.maximum(0.5 * (v + v_new) - limit - tol, 0.0) * dts
            trace_f[:, j] = f_new
            trace_v[:, j] = 0.5 * (v + v_new)
            trace_dt[:, j] = dts
            self.s, self.v, self.f = s_new, v_new, f_new
            self.t = self.t + dts
            vs[:, j + 1] = v_new
            fs[:, j + 1] = f_new
            arrived_now = active & ((s_new >= self.length)
                                    | ((s_new >= self.length - FINISH_ZONE_M)
                                       & (v_new < STOPPED_MPS)))
            self.arrived |= arrived_now
            active = active & ~arrived_now
        self.n_red += self._red_step.astype(np.int64)
        self.n_stop += self._stop_step.astype(np.int64)
        self.speeding_s += self._speed_step
        return trace_f, trace_v, trace_dt, vs, fs

    def _integrate_scalar(self, f_plan, stepped: bool):
        """:meth:`_integrate` for one closed-form seat, on Python floats (same arithmetic)."""
        k, dt = self.k, self.dt
        veh, g, gp = self.vehicle, self.guard, self.guard.p
        a_rl, b_rl, c_rl = veh.road_load_a_n, veh.road_load_b_n_per_mps, veh.road_load_c_n_per_mps2
        inv_m = 1.0 / veh.m_eff_kg
        m_eff = veh.m_eff_kg
        plan = f_plan[0].tolist()
        if not hasattr(self, "_guard_lists"):
            self._guard_lists = tuple(x.tolist() for x in (g.stop_pos, g.light_pos, g.cycle,
                                                            g.green, g.yellow, g.offset))
        stop_pos, light_pos, cycle, green, yellow, offset = self._guard_lists
        n_lights = g.n_lights
        si, li = int(g.stop_idx[0]), int(g.light_idx[0])
        dwell, dec = float(g.dwell[0]), int(g.decision[0])
        s, v, f, t = float(self.s[0]), float(self.v[0]), float(self.f[0]), float(self.t[0])
        clock = float(self.clock[0])
        limits = self._limit_list
        n_lim = len(limits)
        grades, slopes = self._grade_list, self._slope_list
        n_grade = len(grades)
        mg = veh.mass_kg * veh.gravity_mps2
        f_min, f_adh, p_max = self._f_min, self._f_adh, self._p_max
        tol = self.cfg.speeding_tolerance_mps
        flat = self._grade_flat
        guarded = bool(self.guarded[0])
        inf = float("inf")
        standoff, b_env, k_env = gp.standoff_m, gp.stop_decel_mps2, gp.envelope_gain_per_s
        emerg, dwell_s, ythr = gp.emergency_decel_mps2, gp.dwell_s, gp.yellow_stop_decel_mps2
        length, finish = self.length, self.length - FINISH_ZONE_M
        trace_f = [0.0] * k
        trace_v = [0.0] * k
        trace_dt = [0.0] * k
        vs = [v] + [0.0] * k
        fs = [f] + [0.0] * k
        red = stop_runs = speed_exc = 0.0
        active = stepped and not bool(self.arrived[0])
        arrived = bool(self.arrived[0])

        def light_phase(li: int, t_sig: float) -> int:
            if li >= n_lights:
                return 0
            cyc = cycle[li]
            tau = (t_sig - offset[li]) % cyc
            if tau >= cyc:
                tau -= cyc
            if tau < green[li]:
                return 0
            return 1 if tau < green[li] + yellow[li] else 2

        for j in range(k):
            if not active:
                vs[j + 1], fs[j + 1] = v, f
                continue
            if flat:
                grade = 0.0
            else:
                gi = int(s)
                gi = 0 if gi < 0 else (gi if gi < n_grade else n_grade - 1)
                grade = grades[gi] + (s - gi) * slopes[gi]
            fg = mg * grade / math.sqrt(1.0 + grade * grade)
            t_sig = t + clock
            f_cmd = plan[j]
            f_hi = p_max / (v if v > 1e-3 else 1e-3)
            f_hi = f_adh if f_adh < f_hi else f_hi
            f_cmd = f_min if f_cmd < f_min else (f_hi if f_cmd > f_hi else f_cmd)
            # stop guard (StopGuard.force_cap on floats)
            d_stop = stop_pos[si] - s - standoff
            at_line = v < STOPPED_MPS and d_stop < STOP_ZONE_M
            dwell = dwell + dt if at_line else 0.0
            if at_line and dwell >= dwell_s:
                si += 1
                dwell = 0.0
                d_stop = stop_pos[si] - s - standoff
            phase = light_phase(li, t_sig)
            d_light = light_pos[li] - s - standoff
            if phase == 0 and dec == 1:
                dec = 0
            if phase == 1 and dec == 0:
                dec = 1 if v * v <= 2.0 * ythr * max(d_light, 0.1) else 2
            if phase == 2 and dec == 0:
                dec = 1
            if li >= n_lights:
                dec = 0
            d = min(d_stop, d_light if dec == 1 else inf)
            if guarded and d < inf:
                v_allow = math.sqrt(2.0 * b_env * max(d, 0.0))
                acc = k_env * (v_allow - v) - (b_env if d > 0.0 else 0.0)
                acc = max(acc, -emerg)
                f_rl = a_rl + v * (b_rl + c_rl * v) if v > 0.0 else 0.0
                cap = m_eff * acc + f_rl + fg
                if not v > 0.0 and cap < 0.0:
                    cap = 0.0
                if cap < f_cmd:
                    f_cmd = cap
            v_new = step_speed_scalar(v, f_cmd - fg, a_rl, b_rl, c_rl, inv_m, dt)
            s_new = s + 0.5 * dt * (v + v_new)
            # lines crossed (StopGuard.passed)
            if s_new > stop_pos[si]:
                si += 1
                dwell = 0.0
                stop_runs += 1.0
            if s_new > light_pos[li]:
                if light_phase(li, t_sig + dt) == 2:
                    red += 1.0
                li += 1
                dec = 0
            idx = int(s)
            limit = limits[0 if idx < 0 else (idx if idx < n_lim else n_lim - 1)]
            vmid = 0.5 * (v + v_new)
            excess = vmid - limit - tol
            if excess > 0.0:
                speed_exc += excess * dt
            trace_f[j], trace_v[j], trace_dt[j] = f_cmd, vmid, dt
            s, v, f = s_new, v_new, f_cmd
            t = t + dt
            vs[j + 1], fs[j + 1] = v, f
            if s_new >= length or (s_new >= finish and v_new < STOPPED_MPS):
                arrived = True
                active = False
        if li != g.light_idx[0]:
            g.light_idx[0] = li
            g.gather_light()
        g.stop_idx[0], g.dwell[0], g.decision[0] = si, dwell, dec
        self.s[0], self.v[0], self.f[0], self.t[0] = s, v, f, t
        self.arrived[0] = arrived
        self._red_step = np.array([red])
        self._stop_step = np.array([stop_runs])
        self._speed_step = np.array([speed_exc])
        self.n_red += int(red)
        self.n_stop += int(stop_runs)
        self.speeding_s += speed_exc
        return (np.array([trace_f]), np.array([trace_v]), np.array([trace_dt]), np.array([vs]),
                np.array([fs]))

    def _grade_of(self, s: FloatArray) -> FloatArray:
        """Grade at ``s`` from the 1 m table (same arithmetic as the scalar path)."""
        i = np.clip(s.astype(np.int64), 0, self._grade_tab.size - 1)
        return self._grade_tab[i] + (s - i) * self._grade_slope[i]

    def _generic_commands(self, u_seen, active, t_sig) -> FloatArray:
        f_cmd = self.f.copy()
        for i in np.flatnonzero(active):
            road = self.sensor.sense(t_sig[i:i + 1], self.s[i:i + 1], self.v[i:i + 1])
            f_cmd[i] = self.seats[i].step(u_seen[i:i + 1], road)[0]
        return f_cmd

    # ------------------------------------------------------------------------------ online
    def _predict(self, i: int, u: float) -> tuple[float, float]:
        """The online model's (v, F) after one period with the display held at ``u``."""
        model = self.rls[i].model
        a = model.A_scaled_
        b = model.B_scaled_[:, 0]
        n_obs = a.shape[0]
        aug = np.zeros((n_obs + 1, n_obs + 1))
        aug[:n_obs, :n_obs] = a
        aug[:n_obs, n_obs] = b
        aug[n_obs, n_obs] = 1.0
        power = np.linalg.matrix_power(aug, self.k)
        lift = model.lifting
        psi = lift.lift(np.array([self.v[i], self.f[i]]), scaled=True)
        z = np.append(psi, u / lift.speed_scale)
        out = power[:2] @ z
        with np.errstate(all="ignore"):
            pv = float(out[0] * lift.speed_scale)
            pf = float(out[1] * lift.force_scale)
        return (pv if np.isfinite(pv) else 0.0), (pf if np.isfinite(pf) else 0.0)

    def _update_online(self, x_start, vs, fs, v_adv, mask, s0) -> None:
        decay = np.exp(-1.0 / ERROR_MEMORY_STEPS)
        for i in np.flatnonzero(mask):
            # prediction of this period's response to what was displayed, from its start
            v_keep, f_keep = self.v[i], self.f[i]
            self.v[i], self.f[i] = x_start[i]
            pv, _ = self._predict(i, v_adv[i])
            self.v[i], self.f[i] = v_keep, f_keep
            err = pv - self.v[i]
            self.err2[i] = decay * self.err2[i] + (1.0 - decay) * err * err
            x = np.stack([vs[i], fs[i]], axis=1)
            moved = int(round(float(np.sum(self._last_dt_row(i))) / self.dt))
            x = x[: max(moved, 1) + 1]
            if len(x) >= 2:
                u = np.full(len(x), v_adv[i])
                self.rls[i].update_trajectory(x, u, input_is_previewed=True)
            self.pred_v[i], self.pred_f[i] = self._predict(i, v_adv[i])

    def _last_dt_row(self, i: int) -> FloatArray:
        return self._last_dt[i]

    # ------------------------------------------------------------------------------ output
    def observe(self, rng_noise: bool = True) -> NDArray[np.float32]:
        """Observations of all envs, (N, obs_dim) float32 within the bounds."""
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
            "driver": getattr(self.seats[i], "name", "custom") if not isinstance(
                self.seats[i], PopulationSeat) else self.seats[i].current.name,
        }
