r"""What a decision period does around its samples, compiled: the display, the reward, the
observation.

:mod:`koopenv.envs.sample` moves the cars through the samples of a period; this module holds
the rules of the period itself, in one implementation for the single and the vector env
(compiled with numba, :mod:`koopenv.jit`; ``NUMBA_DISABLE_JIT=1`` runs them as Python):

* :func:`display`: the advisory shown for an action in [-1, 1] (``relative``: the DP profile
  read ``preview_s`` ahead plus ``action * offset_range``, clipped to ``[0, cap]``;
  ``absolute``: ``(action + 1) / 2 * cap``);
* :func:`taken_row`: what a seated model with an advice map takes of it
  (:func:`koopenv.drivers.advice_map.take_advice_row` at the cap it heeds,
  :func:`~koopenv.drivers.advice_map.perceived_cap_row`);
* :func:`settle`: the period's energy, violations and time into the episode's totals; the
  reward ``-(gamma eqf / mdot_norm + (1 - gamma) dt) - w_red n_red - w_stop n_stop -
  w_speed speeding - w_coll n_coll`` (collisions with the leader, 0 without traffic);
  compliance; arrival, time limit and the runaway guard;
* :func:`observe`: the observation table of :class:`koopenv.envs.speed_advisory.
  SpeedAdvisoryEnv` (normalised, clipped to its bounds, float32).

The numbers are those of the numpy code these functions replaced, operation for operation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from koopenv.drivers.advice_map import perceived_cap_row, take_advice_row
from koopenv.drivers.human import PREVIEW_MIN_SPEED_MPS  # the display reads ahead as people do
from koopenv.drivers.road import RoadTables, limit_and_cap
from koopenv.envs.sample import (
    SUM_BATT,
    SUM_COLLIDE,
    SUM_DSOC,
    SUM_DT,
    SUM_EQF,
    SUM_FUEL,
    SUM_GAP,
    SUM_ICE,
    SUM_RED,
    SUM_SPEEDING,
    SUM_STOP,
    Road,
    light_phase,
)
from koopenv.envs.traffic import GAP_SCALE_M, L_GAP, L_PRESENT, L_V, REL_SPEED_SCALE_MPS
from koopenv.jit import INLINE, JIT
from koopenv.npscalar import np_interp, np_maximum, np_minimum, searchsorted_right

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

OBS_NAMES = ("position", "speed", "tractive_force", "soc", "limit", "next_limit",
             "next_limit_distance", "stop_distance", "light_distance", "light_green",
             "light_yellow", "light_red", "light_time_to_change", "dp_0m", "dp_50m", "dp_100m",
             "dp_200m", "dp_400m", "last_advisory", "elapsed")
ONLINE_OBS_NAMES = ("model_speed_prediction", "model_force_prediction", "model_recent_error")

TERM_NAMES = ("stage_cost", "red_light", "stop_sign", "speeding", "collision")
"""The reward's terms, rows of :func:`settle`'s ``terms`` (``info["rewards"]``)."""



@njit(**INLINE)
def dp_reference_row(prof_s: np.ndarray, prof_v: np.ndarray, s: float, v: float,
                     preview_s: float) -> float:
    """The DP profile read ``preview_s`` ahead of a car at ``s`` [m], ``v`` [m/s] (no slower
    than :data:`~koopenv.drivers.human.PREVIEW_MIN_SPEED_MPS`): what offset 0 shows [m/s]."""
    return np_interp(s + np_maximum(v, PREVIEW_MIN_SPEED_MPS) * preview_s, prof_s, prof_v)


@njit(**JIT)
def dp_reference(prof_s: np.ndarray, prof_v: np.ndarray, s: np.ndarray, v: np.ndarray,
                 preview_s: float, out: np.ndarray) -> None:
    """:func:`dp_reference_row` of N cars into ``out`` [m/s]."""
    for i in range(s.shape[0]):
        out[i] = dp_reference_row(prof_s, prof_v, s[i], v[i], preview_s)


@njit(**INLINE)
def display_row(tables: RoadTables, prof_s: np.ndarray, prof_v: np.ndarray, action: float,
                s: float, v: float, absolute: bool, offset_range: float,
                preview_s: float) -> float:
    """The advisory shown to a car at ``s`` [m], ``v`` [m/s] for its action [m/s]
    (see :func:`display`)."""
    a = np_minimum(np_maximum(action, -1.0), 1.0)
    cap = limit_and_cap(tables, s)[1]
    if absolute:
        return 0.5 * (a + 1.0) * cap
    base = dp_reference_row(prof_s, prof_v, s, v, preview_s)
    return np_minimum(np_maximum(base + a * offset_range, 0.0), cap)


@njit(**JIT)
def display(sensor_tables: tuple, prof_s: np.ndarray, prof_v: np.ndarray,
            action: np.ndarray, s: np.ndarray, v: np.ndarray, mask: np.ndarray,
            absolute: bool, offset_range: float, preview_s: float, v_adv: np.ndarray) -> None:
    """The advisory shown to the cars in ``mask`` for their actions, into ``v_adv`` [m/s].

    :param sensor_tables: ``tuple(RoadSensor.tables)`` of the route (the cap)
    :param prof_s: the DP profile's positions [m]; ``prof_v`` its speeds [m/s]
    :param action: (N,) actions (clipped to [-1, 1])
    :param s: positions [m]; ``v`` speeds [m/s]
    :param absolute: ``action_mode == "absolute"``
    :param offset_range: advisory offset at ``|action| = 1`` [m/s]
    :param preview_s: look-ahead of the DP profile [s]
    """
    tables = RoadTables(*sensor_tables)
    for i in range(mask.shape[0]):
        if mask[i]:
            v_adv[i] = display_row(tables, prof_s, prof_v, action[i], s[i], v[i], absolute,
                                   offset_range, preview_s)


@njit(**INLINE)
def taken_row(tables: RoadTables, u_seen: float, s: float, mapped: bool,
              params: np.ndarray) -> float:
    """The advice a seated model at ``s`` [m] takes of ``u_seen`` [m/s]: through its advice
    map (``params``, :data:`koopenv.drivers.advice_map.PARAM_NAMES`) where ``mapped``, as seen
    elsewhere."""
    if not mapped:
        return u_seen
    return take_advice_row(u_seen, perceived_cap_row(tables, s), params[0], params[1],
                           params[2], params[3])


@njit(**INLINE)
def settle_row(i, sums, mask, vs, s, t, soc, fuel_g, batt_j, eqf_g, ice_s, n_red, n_stop,
               speeding_s, cost, compliance, arrived, runaway, recent_limit, weights, reward,
               terms, terminated, truncated) -> bool:
    """Car ``i``'s part of :func:`settle`; returns whether it ran away in this period."""
    gamma, mdot_norm, w_red, w_stop, w_speed, max_time, margin, w_coll = (
        weights[0], weights[1], weights[2], weights[3], weights[4], weights[5], weights[6],
        weights[7])
    x = sums[i]
    soc[i] = np_minimum(np_maximum(soc[i] + x[SUM_DSOC], 0.0), 1.0)
    fuel_g[i] += x[SUM_FUEL]
    batt_j[i] += x[SUM_BATT]
    eqf_g[i] += x[SUM_EQF]
    ice_s[i] += x[SUM_ICE]
    n_red[i] += int(x[SUM_RED])
    n_stop[i] += int(x[SUM_STOP])
    speeding_s[i] += x[SUM_SPEEDING]
    stage = gamma * x[SUM_EQF] / mdot_norm + (1.0 - gamma) * x[SUM_DT]
    terms[0, i] = -stage
    terms[1, i] = -w_red * x[SUM_RED]
    terms[2, i] = -w_stop * x[SUM_STOP]
    terms[3, i] = -w_speed * x[SUM_SPEEDING]
    terms[4, i] = -w_coll * x[SUM_COLLIDE]
    terminated[i] = False
    truncated[i] = False
    if not mask[i]:
        reward[i] = 0.0
        return False
    reward[i] = terms[0, i] + terms[1, i] + terms[2, i] + terms[3, i] + terms[4, i]
    cost[i] += stage
    compliance[i] = x[SUM_GAP] / np_maximum(x[SUM_DT], 1e-9)
    if arrived[i]:
        terminated[i] = True
        return False
    top = vs[i, 0]
    for j in range(1, vs.shape[1]):
        top = np_maximum(top, vs[i, j])
    ran = top - recent_limit[min(int(s[i]), recent_limit.shape[0] - 1)] > margin
    if ran:
        runaway[i] = True
    truncated[i] = t[i] >= max_time - 1e-9 or runaway[i]
    return ran


@njit(**JIT)
def settle(sums, mask, vs, s, t, soc, fuel_g, batt_j, eqf_g, ice_s, n_red, n_stop,
           speeding_s, cost, compliance, arrived, runaway, recent_limit, weights, reward,
           terms, terminated, truncated) -> int:
    """Add a period (``sums``, :data:`koopenv.envs.sample.SUM_FIELDS`) to the episodes'
    totals; the reward, its terms and the episode ends of the cars in ``mask``.

    :param vs: speeds at the period's sample instants [m/s], (N, K + 1)
    :param recent_limit: the highest limit of the last stretch per whole metre [m/s]
        (the runaway guard's yardstick, :data:`koopenv.envs.fleet.RUNAWAY_LOOKBACK_M`)
    :param weights: ``(gamma, mdot_norm, red_light_penalty, stop_sign_penalty,
        speeding_penalty, max_time_s, runaway_margin_mps, collision_penalty)``
    :param reward: out, (N,) (0 outside ``mask``); ``terms`` out, (len(TERM_NAMES), N) of
        :data:`TERM_NAMES`; ``terminated``, ``truncated`` out, (N,) bool
    :return: number of cars that ran away in this period (flagged in ``runaway``)
    """
    ran = 0
    for i in range(mask.shape[0]):
        ran += settle_row(i, sums, mask, vs, s, t, soc, fuel_g, batt_j, eqf_g, ice_s, n_red,
                          n_stop, speeding_s, cost, compliance, arrived, runaway, recent_limit,
                          weights, reward, terms, terminated, truncated)
    return ran


@njit(**INLINE)
def traffic_columns_row(lead: np.ndarray, v: float, out: np.ndarray) -> None:
    """The observation's traffic columns (:data:`koopenv.envs.traffic.TRAFFIC_OBS_NAMES`)
    of a car at ``v`` [m/s] with the leader state ``lead`` into ``out[:2]``: the gap over
    ``GAP_SCALE_M`` clipped to [0, 1] (1: no leader, or one farther) and the leader's speed
    less the car's over ``REL_SPEED_SCALE_MPS`` clipped to [-1, 1] (0: no leader)."""
    if lead[L_PRESENT] > 0.0:
        out[0] = np_minimum(np_maximum(lead[L_GAP] / GAP_SCALE_M, 0.0), 1.0)
        out[1] = np_minimum(np_maximum((lead[L_V] - v) / REL_SPEED_SCALE_MPS, -1.0), 1.0)
    else:
        out[0] = 1.0
        out[1] = 0.0


@njit(**JIT)
def traffic_columns(lead: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """:func:`traffic_columns_row` of N cars into ``out`` (N, 2)."""
    for i in range(v.shape[0]):
        traffic_columns_row(lead[i], v[i], out[i])


@njit(**INLINE)
def observe_row(out, i, road, sensor, prof_s, prof_v, preview_m, s, v_obs, f, soc, t, v_adv,
                stop_idx, light_idx, clock, extra, length, max_time, low, high,
                cols) -> None:
    """Car ``i``'s observation into ``out[i]`` (see :func:`observe`; ``road`` a
    :class:`~koopenv.envs.sample.Road`, ``sensor`` the :class:`~koopenv.drivers.road.
    RoadTables`, ``cols`` scratch of ``out.shape[1]``)."""
    n_grid = road.limits.shape[0]
    starts, limits = sensor.limit_starts, sensor.limit_values
    n_seg = starts.shape[0]
    si = s[i]
    idx = min(max(int(si), 0), n_grid - 1)
    # next limit strictly ahead (Route.next_speed_limit)
    nxt = 0
    if not si < 0.0:
        nxt = min(max(searchsorted_right(starts, si) - 1, 0), n_seg - 1) + 1
    nxt_pos = starts[nxt] if nxt < n_seg else math.inf
    nxt_lim = limits[nxt] if nxt < n_seg else limits[n_seg - 1]
    li = light_idx[i]
    phase, ttc = light_phase(road, li, t[i] + clock[i])
    cols[0] = si / length
    cols[1] = v_obs[i] / V_SCALE_MPS
    cols[2] = f[i] / F_SCALE_N
    cols[3] = soc[i]
    cols[4] = road.limits[idx] / V_SCALE_MPS
    cols[5] = nxt_lim / V_SCALE_MPS
    cols[6] = (nxt_pos - si) / D_SCALE_M
    cols[7] = (road.stop_pos[stop_idx[i]] - si) / D_SCALE_M
    cols[8] = (road.light_pos[li] - si) / D_SCALE_M
    cols[9] = 1.0 if phase == 0 else 0.0
    cols[10] = 1.0 if phase == 1 else 0.0
    cols[11] = 1.0 if phase == 2 else 0.0
    cols[12] = ttc / T_SCALE_S
    m = 13
    for d in range(preview_m.shape[0]):
        cols[m] = np_interp(si + preview_m[d], prof_s, prof_v) / V_SCALE_MPS
        m += 1
    cols[m] = v_adv[i] / V_SCALE_MPS
    cols[m + 1] = t[i] / max_time
    m += 2
    for e in range(extra.shape[1]):
        cols[m + e] = extra[i, e]
    for c in range(out.shape[1]):
        x = cols[c]
        if x != x:
            x = 0.0
        elif x == math.inf:
            x = 1.0
        elif x == -math.inf:
            x = -1.0
        out[i, c] = np.float32(np_minimum(np_maximum(x, low[c]), high[c]))


@njit(**JIT)
def observe(out, tables, sensor_tables, prof_s, prof_v, preview_m, s, v_obs, f, soc, t, v_adv,
            stop_idx, light_idx, clock, extra, length, max_time, low, high) -> None:
    """The observations of all cars into ``out`` (N, obs_dim) float32, within
    ``[low, high]`` (NaN reads 0, +-inf the bound).

    :param tables: ``tuple(road)`` of the fleet's :class:`~koopenv.envs.sample.Road`
    :param sensor_tables: ``tuple(RoadSensor.tables)``
    :param preview_m: distances of the DP preview [m]
    :param v_obs: the speeds the agent reads [m/s] (with the observation noise)
    :param extra: (N, E) already normalised columns appended (the online model's)
    """
    road = Road(*tables)
    sensor = RoadTables(*sensor_tables)
    cols = np.empty(out.shape[1])
    for i in range(out.shape[0]):
        observe_row(out, i, road, sensor, prof_s, prof_v, preview_m, s, v_obs, f, soc, t,
                    v_adv, stop_idx, light_idx, clock, extra, length, max_time, low, high, cols)
