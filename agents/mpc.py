r"""Driver-aware model-predictive advisor: choose what to show from the online driver model.

Each decision the advisor scores ``n_candidates`` advisory plans over a horizon of ``H``
decision periods with the advisory system's own model of the seated driver -- the study's
population Koopman model kept current by RLS from the driver's measured ``(v, F)``
(:class:`koopenv.drivers.rls.RLSKoopman`, the env's ``online_model=True``) -- and shows the
first period of the cheapest plan.

Plans. Plan ``j`` holds one offset ``a_j`` in ``[-1, 1]`` from the DP profile over the
horizon, as the env's ``offset`` action mode would display it period by period:
``u_p = clip(v_dp(s_p + max(v_p, 3) * preview) + a_j * offset_range, 0, cap(s_p))`` at the
predicted position ``s_p`` of period ``p``.

Prediction. Within a period the display is constant, so the driver's response is the
Koopman seat's closed form (:mod:`koopenv.envs.seats`): from the lifted state at the period
start, ``x_{k+1} = C A^{k+1} psi_0 + C (\sum_{i \le k} A^i B) u`` for ``k = 0..K-1``
(scaled coordinates), re-lifted at every period start. The predicted speed is then held under
the stop guard's braking envelope ``v <= sqrt(2 b d)`` for the next unserved stop sign and for
the next light whenever its predicted phase at that period is yellow or red (the phase clock
is read from the observation). Force for energy and the next re-lift comes from the vehicle's
inverse dynamics of the predicted speed (:func:`koopenv.vehicle.tractive_force_n`), energy
from the env's ECMS energy model (:func:`koopenv.envs.physics.period_energy`, the per-sample
equations of :func:`koopenv.vehicle.power_flow`).

Cost of a plan (cost units = s, as the env's reward)::

    J_plan = sum_k [gamma mdot_eqf,k / mdot_norm + (1 - gamma)] dt          (stage cost)
           + p_speed sum_k max(v_k - v_lim - tol, 0) dt                      (speeding)
           + C_dp(s_H) + gamma / mdot_norm * E_kin(v_dp(s_H), v_H) / Q_lhv    (terminal)

``C_dp(s)`` is the DP profile's own cost-to-go from ``s`` (the rest of its J, priced by
:func:`koopenv.advisory.evaluate_profile_cost`), so progress along the route is worth what
the DP says it is; ``E_kin`` prices the kinetic-energy gap to the DP speed there (a deficit
must be bought back through the motor, ``/ eta_m``; a surplus is recovered only through
regeneration, ``* regen_fraction * eta_m``). The horizon is fixed in time, so the time term of
the stage cost is the same for every plan and the terminal cost carries the value of time.

Cost per decision: one closed-form matrix build (``K`` products of the ``n x n`` operator)
and ``H`` small matrix products over the candidates: a few ms (``scripts/bench_mpc.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.common import ADVICE_CHANGE_COST
from koopenv.advisory import evaluate_profile_cost
from koopenv.drivers.advice_map import perceived_cap
from koopenv.envs import models
from koopenv.envs.physics import period_energy
from koopenv.envs.seats import GuardParams
from koopenv.vehicle import PACIFICA_HYBRID, tractive_force_n

FloatArray = NDArray[np.float64]

# observation layout of SpeedAdvisory-v0 (its docstring's table)
_IDX = {"position": 0, "speed": 1, "force": 2, "soc": 3, "stop": 7, "light": 8, "green": 9,
        "yellow": 10, "red": 11, "ttc": 12, "advisory": 18, "elapsed": 19}
V_SCALE_MPS = 40.0
"""Speed normalisation of the observation [m/s] (the env's)."""
F_SCALE_N = 10_000.0
"""Force normalisation of the observation [N] (the env's)."""
D_SCALE_M = 1000.0
"""Distance normalisation of the observation [m] (the env's)."""
T_SCALE_S = 120.0
"""Normalisation of the light's time to change [s] (the env's)."""
PREVIEW_MIN_SPEED_MPS = 3.0
"""Speed used for the DP look-ahead when slower [m/s] (the env's)."""


@dataclass(frozen=True)
class MPCSettings:
    """Settings of :class:`MPCAdvisor`."""

    horizon_periods: int = 8
    """Prediction horizon in decision periods [-] (8 s at the default 1 s period)."""
    n_candidates: int = 9
    """Number of constant-offset plans, spread evenly over the action range [-1, 1] [-]."""
    stop_decel_mps2: float = GuardParams().stop_decel_mps2
    """Deceleration of the predicted braking envelope at stops [m/s^2] (the stop guard's)."""
    standoff_m: float = GuardParams().standoff_m
    """Where the predicted car stops, before the line [m] (the stop guard's)."""
    change_cost: float = ADVICE_CHANGE_COST
    """Price of a plan's change of the shown advice from the last shown one [cost units per
    m/s] (:data:`agents.common.ADVICE_CHANGE_COST`); 0 off."""


class MPCAdvisor:
    """Driver-aware model-predictive advisor (see the module docstring).

    Bind it to the env it advises (:meth:`bind`): it reads the env's configuration, DP
    profile and, with ``online_model=True``, the env's RLS model of each seated driver
    (driver ``i`` of ``env.unwrapped.fleet.rls``); without the online model it predicts with
    the offline population model. Given a fitted ``model`` of the person (e.g. the
    ``model.npz`` of ``scripts/personalise.py``), it predicts with that model instead, taking
    the advice through the model's advice map if it has one
    (:mod:`koopenv.drivers.advice_map`), and needs no online model.

    :param settings: horizon, candidates, stop envelope
    :param model: a fitted :class:`koopenv.drivers.koopman.KoopmanDriverModel`, or the path
        of one
    """

    name = "mpc"
    action_mode = "offset"
    online_model = True

    def __init__(self, settings: MPCSettings = MPCSettings(), *, model: Any = None) -> None:
        if settings.horizon_periods < 1 or settings.n_candidates < 2:
            raise ValueError("MPCSettings: need horizon_periods >= 1 and n_candidates >= 2")
        if model is not None:
            from koopenv.drivers.koopman import KoopmanDriverModel

            if not isinstance(model, KoopmanDriverModel):
                model = KoopmanDriverModel.load(model)
            if not model.is_fitted:
                raise ValueError("MPCAdvisor: the model is not fitted")
            self.online_model = False
        self.model = model
        self.settings = settings
        self.actions = np.linspace(-1.0, 1.0, settings.n_candidates)
        self.fleet = None
        self.decision_time_s: list[float] = []

    # ------------------------------------------------------------------ binding
    def bind(self, env: Any) -> MPCAdvisor:
        """Attach to a SpeedAdvisory env (single, vector or SB3 adapter); returns self."""
        fleet = getattr(getattr(env, "unwrapped", env), "fleet", None)
        if fleet is None:
            raise TypeError(f"MPCAdvisor.bind: {env!r} is not a SpeedAdvisory env (no fleet)")
        cfg = fleet.cfg
        if cfg.action_mode != "offset":
            raise ValueError("MPCAdvisor needs action_mode='offset'")
        self.fleet = fleet
        self.cfg = cfg
        self.route = fleet.route
        self.profile = fleet.profile
        self.k = fleet.k
        self.dt = fleet.dt
        self.mdot_norm = fleet.mdot_norm
        self.veh = PACIFICA_HYBRID
        self._offline = (self.model if self.model is not None
                         else models.koopman_population(self.route, cfg.study_seed))
        self._cost_to_go_table()
        self._lights = np.array([lt.position_m for lt in self.route.traffic_lights])
        return self

    def _cost_to_go_table(self) -> None:
        prof = self.profile
        s = np.asarray(getattr(prof, "s", np.linspace(0.0, self.route.length_m, 3701)))
        v = np.asarray(prof.speed_at(s), dtype=float)
        v[1:-1] = np.where((v[1:-1] == 0) & (v[:-2] == 0), 1e-3, v[1:-1])
        priced = evaluate_profile_cost(self.route, s, np.maximum(v, 0.0), gamma=self.cfg.gamma,
                                       soc0=self.cfg.soc0, mdot_norm_gps=self.mdot_norm)
        cum = np.concatenate(([0.0], np.cumsum(priced.stage)))
        self._ctg_s = s
        self._ctg = cum[-1] - cum

    # ------------------------------------------------------------------ model
    def _operator(self, i: int) -> tuple[FloatArray, FloatArray, Any]:
        """Scaled ``A``, ``B`` and lifting of the model of env ``i``'s driver."""
        rls = self.fleet.rls if self.fleet.online and self.model is None else None
        if rls is None:
            m = self._offline
            return m.A_scaled_, m.B_scaled_[:, 0], m.lifting
        lift = rls.lifting
        d = lift.scale
        a_si, b_si = rls.driver_operator(i)
        a_s = a_si * d[None, :] / d[:, None]
        b_s = b_si[:, 0] * lift.speed_scale / d
        return a_s, b_s, lift

    def _closed_form(self, a_s: FloatArray, b_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Rows ``C A^(k+1)`` (2, K, n) and gains ``C sum_{i<=k} A^i B`` (2, K)."""
        n = a_s.shape[0]
        rows = np.empty((2, self.k, n))
        gains = np.empty((2, self.k))
        power = np.eye(n)
        acc = np.zeros(n)
        for k in range(self.k):
            acc = a_s @ acc + b_s
            power = a_s @ power
            rows[:, k] = power[:2]
            gains[:, k] = acc[:2]
        return rows, gains

    # ------------------------------------------------------------------ prediction
    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3-style prediction ``(action, state)``; row ``i`` is env ``i`` of the bound env.

        :param observation: ``(obs_dim,)`` or ``(n, obs_dim)``
        :param state: unused, returned as is
        :param episode_start: unused
        :param deterministic: unused (the advisor is deterministic)
        """
        if self.fleet is None:
            raise RuntimeError("MPCAdvisor.predict: call bind(env) first")
        import time

        obs = np.asarray(observation, dtype=float)
        rows = obs[None] if obs.ndim == 1 else obs
        out = np.empty((len(rows), 1), dtype=np.float32)
        for i, row in enumerate(rows):
            t0 = time.perf_counter()
            out[i, 0] = self.decide(row, i)
            self.decision_time_s.append(time.perf_counter() - t0)
        return (out[0] if obs.ndim == 1 else out), state

    def decide(self, obs: FloatArray, i: int = 0) -> float:
        """The action for one observation of env ``i``: the cheapest plan's offset."""
        costs = self.plan_costs(obs, i)
        return float(self.actions[int(np.argmin(costs))])

    def plan_costs(self, obs: FloatArray, i: int = 0) -> FloatArray:
        """Predicted cost of every candidate plan (see the module docstring)."""
        cfg, st, veh = self.cfg, self.settings, self.veh
        length = self.route.length_m
        s0 = float(obs[_IDX["position"]]) * length
        v0 = float(obs[_IDX["speed"]]) * V_SCALE_MPS
        f0 = float(obs[_IDX["force"]]) * F_SCALE_N
        soc = float(obs[_IDX["soc"]])
        a_s, b_s, lift = self._operator(i)
        rows, gains = self._closed_form(a_s, b_s)
        rows2 = rows.reshape(2 * self.k, -1).T                     # (n_obs, 2K)
        stop_line = self._stop_line(obs, s0, v0)
        light = self._light_clock(obs, s0)
        nc, k, dt = len(self.actions), self.k, self.dt
        n_per = st.horizon_periods
        v = np.full(nc, v0)
        f = np.full(nc, f0)
        s = np.full(nc, s0)
        v_tr = np.empty((nc, n_per * k))
        f_tr = np.empty((nc, n_per * k))
        s_tr = np.empty((nc, n_per * k))
        offset = self.actions * cfg.offset_range_mps
        sv = lift.speed_scale
        for p in range(n_per):
            look = s + np.maximum(v, PREVIEW_MIN_SPEED_MPS) * cfg.preview_s
            cap = np.asarray(self.route.speed_cap_at(np.minimum(s, length)), dtype=float)
            u = np.clip(np.asarray(self.profile.speed_at(look)) + offset, 0.0, cap)
            if p == 0:
                change = st.change_cost * np.abs(u - float(obs[_IDX["advisory"]]) * V_SCALE_MPS)
            if self.model is not None and self.model.advice_map_ is not None:
                u = self.model.advice_map_(u, perceived_cap(self.route, s))
            psi = lift.lift_scaled(np.stack([v / sv, f / lift.force_scale], axis=1))
            x = psi @ rows2
            vk = np.maximum((x[:, :k] + (u / sv)[:, None] * gains[0]) * sv, 0.0)
            vk = self._envelope(vk, v, s, stop_line, light,
                                (p + 0.5) * cfg.decision_period_s)
            prev = np.concatenate([v[:, None], vk[:, :-1]], axis=1)
            vbar = 0.5 * (prev + vk)
            sk = s[:, None] + np.cumsum(vbar * dt, axis=1)
            grade = np.asarray(self.route.grade_at(np.minimum(sk, length)), dtype=float)
            fk = tractive_force_n(vbar, (vk - prev) / dt, grade, veh)
            sl = slice(p * k, (p + 1) * k)
            v_tr[:, sl], f_tr[:, sl], s_tr[:, sl] = vbar, fk, sk
            v, f, s = vk[:, -1], fk[:, -1], sk[:, -1]
        return self._cost(v_tr, f_tr, s_tr, v, s, soc) + change

    def _stop_line(self, obs: FloatArray, s0: float, v0: float) -> float:
        """Where the predicted car must stop for the next unserved stop sign [m] (inf: none)."""
        d = float(obs[_IDX["stop"]]) * D_SCALE_M
        if d >= D_SCALE_M - 1e-6:
            return np.inf
        line = s0 + d - self.settings.standoff_m
        # already at rest at the line: the guard releases it after its dwell
        if v0 < 0.5 and line - s0 < 3.0:
            return np.inf
        return line

    def _light_clock(self, obs: FloatArray, s0: float):
        """(stop line, phase start time in the cycle, green, yellow, cycle) or None."""
        d = float(obs[_IDX["light"]]) * D_SCALE_M
        if d >= D_SCALE_M - 1e-6 or self._lights.size == 0:
            return None
        j = int(np.argmin(np.abs(self._lights - (s0 + d))))
        lt = self.route.traffic_lights[j]
        ttc = float(obs[_IDX["ttc"]]) * T_SCALE_S
        if obs[_IDX["red"]] > 0.5:
            tau = lt.cycle_s - ttc
        elif obs[_IDX["yellow"]] > 0.5:
            tau = lt.green_s + lt.yellow_s - ttc
        else:
            tau = lt.green_s - ttc
        return (s0 + d - self.settings.standoff_m, tau, lt.green_s, lt.cycle_s)

    def _envelope(self, vk, v_start, s_start, stop_line, light, t_rel) -> FloatArray:
        """Predicted speeds under the braking envelope of the stops that bind this period."""
        line = np.full_like(s_start, stop_line)
        if light is not None:
            pos, tau, green, cycle = light
            if (tau + t_rel) % cycle >= green:      # yellow or red at this period
                line = np.minimum(line, pos)
        if not np.isfinite(line).any():
            return vk
        prev = np.concatenate([v_start[:, None], vk[:, :-1]], axis=1)
        sk = s_start[:, None] + np.cumsum(0.5 * (prev + vk) * self.dt, axis=1)
        allow = np.sqrt(2.0 * self.settings.stop_decel_mps2
                        * np.maximum(line[:, None] - sk, 0.0))
        return np.minimum(vk, np.where(np.isfinite(line)[:, None], allow, np.inf))

    def _cost(self, vbar, f, s_tr, v_end, s_end, soc) -> FloatArray:
        cfg, veh = self.cfg, self.veh
        nc = len(vbar)
        dt = np.full_like(vbar, self.dt)
        energy = period_energy(f, vbar, dt, np.full(nc, soc), veh, 1.0)
        stage = cfg.gamma * energy.eqf_g / self.mdot_norm + (1.0 - cfg.gamma) * dt.sum(axis=1)
        limit = np.asarray(self.route.speed_limit_at(np.minimum(s_tr, self.route.length_m)))
        speeding = cfg.speeding_penalty * np.sum(
            np.maximum(vbar - limit - cfg.speeding_tolerance_mps, 0.0) * dt, axis=1)
        s_end = np.minimum(s_end, self.route.length_m)
        ctg = np.interp(s_end, self._ctg_s, self._ctg)
        v_dp = np.asarray(self.profile.speed_at(s_end), dtype=float)
        e_gap = 0.5 * veh.m_eff_kg * (v_dp ** 2 - v_end ** 2)
        eta = veh.motor_efficiency
        e_gap = np.where(e_gap > 0.0, e_gap / eta, e_gap * eta * veh.regen_fraction)
        terminal = ctg + cfg.gamma / self.mdot_norm * e_gap / veh.fuel_lhv_j_per_g
        return stage + speeding + terminal

